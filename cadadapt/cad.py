"""CAD input: load IGES/STEP through OCCT into faces carried as exact NURBS.

:func:`load_cad` returns a :class:`CadModel` whose ``faces[i]`` is face ``i``
of the contract's numbering (``TopExp.MapShapes_s`` order over the shape as
read). Each :class:`Face` holds its exact NURBS definition as numpy arrays,
the trimmed face's (u, v) bounds, a vectorised point-in-face test in (u, v)
and :meth:`Face.evaluate`. OCCT handles stay private (``_occ_face``,
``_shape``) and never cross the public API.
"""

from __future__ import annotations

import logging
import re
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from . import _occt
from ._arrays import as_uv
from ._io import check_input_file
from .errors import CadReadError, ComponentError
from .evaluate import SplineSurface, full_knots
from .tolerances import DEFAULT_TOLERANCES, Tolerances

log = logging.getLogger(__name__)

__all__ = ["Face", "CadModel", "load_cad", "parse_component_spec", "CAD_SUFFIXES"]

STEP_SUFFIXES = (".stp", ".step")
IGES_SUFFIXES = (".igs", ".iges")
CAD_SUFFIXES = STEP_SUFFIXES + IGES_SUFFIXES


@dataclass(eq=False)
class Face:
    """One face of the CAD model as an exact NURBS surface with its trimming.

    (u, v) everywhere in cadadapt are the parameters of this NURBS form. For
    B-spline faces and planes they are the file's own; a converted curved
    analytic face (sphere, cylinder, revolution...) has the same geometry but
    rational parameters in place of angles.

    Attributes
    ----------
    index : int
        Face number in the contract's numbering.
    surface_type : str
        Type of the surface as read (``"bspline"``, ``"plane"``, ``"sphere"``,
        ``"revolution"``...). Non-B-spline faces were converted exactly by OCCT.
    degree : (int, int)
        Degrees (p, q) in u and v.
    knots_u, knots_v : (ku,), (kv,) float
        Distinct knots; ``mults_u``, ``mults_v`` their multiplicities.
    poles : (nu, nv, 3) float
        Control points.
    weights : (nu, nv) float or None
        Weights, None for a polynomial (non-rational) surface.
    periodic : (bool, bool)
        Periodicity of the surface as read. Poles and knots are stored in
        clamped form over one period; parameters are wrapped on evaluation.
    surface_bounds : (4,) float
        (u0, u1, v0, v1) of the whole underlying surface.
    uv_bounds : (4,) float
        (umin, umax, vmin, vmax) of the trimmed face.
    bbox : (2, 3) float
        Bounding box of the trimmed face.
    component : str or None
        Name of the component the face belongs to.
    """

    index: int
    surface_type: str
    degree: tuple[int, int]
    knots_u: np.ndarray
    mults_u: np.ndarray
    knots_v: np.ndarray
    mults_v: np.ndarray
    poles: np.ndarray
    weights: np.ndarray | None
    periodic: tuple[bool, bool]
    surface_bounds: tuple[float, float, float, float]
    uv_bounds: tuple[float, float, float, float]
    bbox: np.ndarray
    component: str | None = None
    tolerances: Tolerances = field(default=DEFAULT_TOLERANCES, repr=False)
    _occ_face: object = field(default=None, repr=False)
    _spline: SplineSurface | None = field(default=None, repr=False)
    _loops: tuple | None = field(default=None, repr=False)

    # ------------------------------------------------------------ geometry
    @property
    def rational(self) -> bool:
        return self.weights is not None

    @property
    def n_poles(self) -> tuple[int, int]:
        return tuple(int(n) for n in self.poles.shape[:2])

    @property
    def full_knots_u(self) -> np.ndarray:
        return full_knots(self.knots_u, self.mults_u)

    @property
    def full_knots_v(self) -> np.ndarray:
        return full_knots(self.knots_v, self.mults_v)

    @property
    def period(self) -> tuple[float | None, float | None]:
        u0, u1, v0, v1 = self.surface_bounds
        return (u1 - u0 if self.periodic[0] else None, v1 - v0 if self.periodic[1] else None)

    @property
    def spline(self) -> SplineSurface:
        """The evaluator (built once, on first use)."""
        if self._spline is None:
            self._spline = SplineSurface(self.full_knots_u, self.full_knots_v, self.degree,
                                         self.poles, self.weights, self.period)
        return self._spline

    def evaluate(self, uv, order: int = 0):
        """Surface point and derivatives at parameters ``uv``.

        Parameters
        ----------
        uv : (M, 2) float
            Parameters on this face's surface (a single pair is accepted).
        order : {0, 1, 2}
            0: points; 1: (S, Su, Sv); 2: (S, Su, Sv, Suu, Suv, Svv).

        Returns
        -------
        (M, 3) float, or a tuple of (M, 3) float arrays
            Exact values of the NURBS surface, eq. (1), equal to OCCT's
            ``BRepAdaptor_Surface`` D0/D1/D2 to round-off.
        """
        return self.spline.evaluate(as_uv(uv), order)

    def normal(self, uv) -> np.ndarray:
        """(M, 3) unit normals, oriented as the face (outward on a solid)."""
        _, su, sv = self.evaluate(uv, 1)
        n = np.cross(su, sv)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        return -n if self._reversed() else n

    def with_poles(self, poles) -> "Face":
        """This face with other control points (same knots, weights,
        trimming in (u, v)): a deformed copy. The box grows by the largest
        pole move (the convex-hull property bounds the surface's motion)."""
        poles = np.asarray(poles, dtype=float)
        if poles.shape != self.poles.shape:
            raise ValueError(f"face {self.index}: poles must have shape {self.poles.shape}, got {poles.shape}")
        move = float(np.linalg.norm(poles - self.poles, axis=-1).max(initial=0.0))
        new = replace(self, poles=poles, bbox=self.bbox + np.array([[-move], [move]]),
                      _spline=self.spline.with_poles(poles))
        return new

    def _reversed(self) -> bool:
        return self._occ_face is not None and self._occ_face.Orientation() == _occt.TopAbs_REVERSED

    # ------------------------------------------------------------ trimming
    def _trim_loops(self):
        if self._loops is None:
            loops, sag = _occt.face_loops(self._occ_face, self.tolerances.trim_samples)
            self._loops = (loops, sag)
        return self._loops

    def wrap(self, uv) -> np.ndarray:
        """Periodic parameters brought into the face's own (u, v) range."""
        uv = as_uv(uv).copy()
        for k, per in enumerate(self.period):
            if per:
                lo = self.uv_bounds[2 * k]
                uv[:, k] = lo + np.mod(uv[:, k] - lo, per)
        return uv

    def contains(self, uv, tol: float | None = None, exact: bool = True) -> np.ndarray:
        """Vectorised point-in-face test in (u, v), trimming included.

        Points clearly inside or outside are decided by the even-odd rule on
        the trimming loops sampled as polygons; those within the polygons'
        chord error of a loop go to OCCT's exact classifier
        (``BRepTopAdaptor_FClass2d``), so the answer is exact everywhere.

        Parameters
        ----------
        uv : (M, 2) float
        tol : float, optional
            Points this close to a loop (in (u, v) units) count as inside;
            defaults to ``tolerances.trim_boundary`` times the face's (u, v)
            extent.
        exact : bool
            Refine the points near a loop with OCCT's classifier (one call
            per such point); without it the polygon's answer stands, which
            is right up to the polygon's chord error (enough for seeding).

        Returns
        -------
        (M,) bool
        """
        uv = self.wrap(uv)
        umin, umax, vmin, vmax = self.uv_bounds
        extent = max(umax - umin, vmax - vmin)
        if tol is None:
            tol = self.tolerances.trim_boundary * extent
        inside = ((uv[:, 0] >= umin - tol) & (uv[:, 0] <= umax + tol)
                  & (uv[:, 1] >= vmin - tol) & (uv[:, 1] <= vmax + tol))
        loops, sag = self._trim_loops()
        if not loops or not inside.any():
            return inside
        cand = np.flatnonzero(inside)
        odd, near = _even_odd(uv[cand], loops, band=2.0 * sag + tol)
        result = np.zeros(len(uv), dtype=bool)
        result[cand] = odd | (near & ~exact)
        if exact and near.any():
            idx = cand[near]
            result[idx] = _occt.classify_exact(self._occ_face, uv[idx], max(tol, 1e-12 * extent))
        return result


def _even_odd(uv: np.ndarray, loops: list[np.ndarray], band: float):
    """Even-odd rule over all loops, and which points lie within ``band`` of
    a loop (those the polygon cannot decide).

    The crossing test is matplotlib's ``Path.contains_points`` (compiled);
    nearness is screened with a KD-tree over the loops' vertices (a point
    farther than ``band`` plus half the longest segment from every vertex is
    farther than ``band`` from every segment) and only the rest are measured
    against the segments.
    """
    from matplotlib.path import Path as MplPath

    odd = np.zeros(len(uv), dtype=bool)
    for loop in loops:
        odd ^= MplPath(loop, closed=False).contains_points(uv)
    a = np.vstack(loops)
    b = np.vstack([np.roll(loop, -1, axis=0) for loop in loops])
    half = 0.5 * float(np.linalg.norm(b - a, axis=1).max())
    d_vertex, _ = cKDTree(a).query(uv, distance_upper_bound=band + half)
    maybe = np.flatnonzero(np.isfinite(d_vertex))
    near = np.zeros(len(uv), dtype=bool)
    for s in range(0, len(maybe), 4096):
        idx = maybe[s:s + 4096]
        p = uv[idx, None, :]
        ab = (b - a)[None]
        t = np.clip(np.einsum("mkj,mkj->mk", p - a[None], ab)
                    / np.maximum(np.einsum("mkj,mkj->mk", ab, ab), 1e-300), 0.0, 1.0)
        d = np.linalg.norm(p - (a[None] + t[..., None] * ab), axis=2).min(axis=1)
        near[idx] = d <= band
    return odd, near


@dataclass(eq=False)
class CadModel:
    """A CAD model as read: faces in contract order, components, shared edges.

    Attributes
    ----------
    path : str
        File the model was read from.
    format : str
        ``"step"`` or ``"iges"``.
    faces : list of Face
        ``faces[i]`` is face ``i`` of the contract's numbering.
    components : dict of str to list of int
        Named groups of face indices.
    component_source : str
        Where the components came from: ``"file"``, ``"connectivity"`` or
        ``"user"`` (or a mix such as ``"user+file"``).
    shared_edges : list of (int, int)
        Pairs of faces sharing an edge (after sewing for unsewn files).
    bbox : (2, 3) float
        Bounding box of the whole model.
    tolerances : Tolerances
    timings_s : dict
        Wall times of the loading steps.
    """

    path: str
    format: str
    faces: list[Face]
    components: dict[str, list[int]]
    component_source: str
    shared_edges: list[tuple[int, int]]
    bbox: np.ndarray
    tolerances: Tolerances = DEFAULT_TOLERANCES
    timings_s: dict = field(default_factory=dict)
    _shape: object = field(default=None, repr=False)
    _topo: tuple = field(default=None, repr=False)
    _edge_uv: dict | None = field(default=None, repr=False)

    @property
    def size(self) -> float:
        """Model size L: the diagonal of the bounding box (model units)."""
        return float(np.linalg.norm(self.bbox[1] - self.bbox[0]))

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def held_sides(self, face: int, neighbours) -> list[tuple[int, int]]:
        """Iso-parametric boundaries of ``face`` along which it shares an edge
        with any face of ``neighbours``: a list of (direction, end), direction
        0 for u, 1 for v, end 0 (minimum) or 1 (maximum). Holding the poles of
        such a boundary row keeps that edge closed under a pole move."""
        f = self.faces[face]
        if self._edge_uv is None:
            topo_shape, topo_faces = self._topo
            self._edge_uv = _occt.shared_edge_uv(topo_shape, topo_faces)
        u0, u1, v0, v1 = f.surface_bounds
        sides = set()
        for j in neighbours:
            uv = self._edge_uv.get((face, int(j)))
            if uv is None:
                continue
            for d, (lo, hi) in enumerate(((u0, u1), (v0, v1))):
                tol = 1e-7 * (hi - lo)
                if np.all(np.abs(uv[:, d] - lo) <= tol):
                    sides.add((d, 0))
                if np.all(np.abs(uv[:, d] - hi) <= tol):
                    sides.add((d, 1))
        return sorted(sides)

    def component_of(self, face: int) -> str | None:
        return self.faces[face].component

    def face_ids(self, faces=None, component: str | None = None) -> list[int]:
        """Face indices named by a face list or a component name (one of them)."""
        if (faces is None) == (component is None):
            raise ComponentError("give either faces or component, not both or neither")
        if component is not None:
            if component not in self.components:
                raise ComponentError(f"no component named {component!r}; the CAD has "
                                     f"{sorted(self.components) or 'none'}")
            return list(self.components[component])
        ids = [int(f) for f in np.atleast_1d(faces)]
        for f in ids:
            if not 0 <= f < self.n_faces:
                raise ComponentError(f"face {f} does not exist; the CAD has faces 0..{self.n_faces - 1}")
        return ids

    def save_step(self, path, *, inputs=()) -> None:
        """Write the model (deformed faces included) as STEP, atomically.

        The deformed faces get their new NURBS surfaces; the trimming is the
        original one in (u, v) and the edges' 3D curves are rebuilt from it,
        so the faces' boundaries follow their deformed surfaces, but the
        intersection edges between components are not re-computed (the
        adapted grid's intersection vertices are the new intersection).
        Component names are written as XCAF face names.
        """
        from ._io import atomic_path, refuse_inputs
        from .errors import GridWriteError

        target = Path(path)
        if target.suffix.lower() not in STEP_SUFFIXES:
            raise GridWriteError(f"{path}: the deformed CAD is written as STEP (.step or .stp)")
        refuse_inputs(target, inputs, GridWriteError)
        surfaces = {i: _occt.bspline_surface(self.faces[i]) for i in getattr(self, "deformed_faces", [])}
        with atomic_path(target) as tmp:
            _occt.write_step_with_surfaces(self._shape, surfaces, self.components, str(tmp),
                                           self.tolerances.absolute("on_cad", self.size))

    def summary(self) -> dict:
        """What ``cadadapt inspect`` reports, as JSON-ready Python values."""
        return {
            "path": self.path,
            "format": self.format,
            "n_faces": self.n_faces,
            "model_size": self.size,
            "bbox": self.bbox.tolist(),
            "components": {k: list(v) for k, v in self.components.items()},
            "component_source": self.component_source,
            "faces": [{
                "index": f.index,
                "surface_type": f.surface_type,
                "degree": list(f.degree),
                "n_poles": list(f.n_poles),
                "rational": f.rational,
                "periodic": list(f.periodic),
                "uv_bounds": list(f.uv_bounds),
                "surface_bounds": list(f.surface_bounds),
                "bbox": f.bbox.tolist(),
                "component": f.component,
            } for f in self.faces],
            "shared_edges": [list(p) for p in self.shared_edges],
        }


# ----------------------------------------------------------------------------
# Loading
# ----------------------------------------------------------------------------

def parse_component_spec(spec: str) -> tuple[str, list[int]]:
    """Parse ``"wing=4,5,6"`` (ranges ``4-6`` allowed) into ``("wing", [4, 5, 6])``."""
    name, sep, rest = spec.partition("=")
    name = name.strip()
    if not sep or not name or not rest.strip():
        raise ComponentError(f"--component {spec!r}: expected NAME=i,j,k (e.g. wing=4,5,6)")
    ids: list[int] = []
    for part in rest.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if m is None:
            raise ComponentError(f"--component {spec!r}: {part.strip()!r} is not a face index or range")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        ids.extend(range(lo, hi + 1))
    return name, ids


def _check_file(path: Path) -> str:
    """Guard a CAD file before OCCT sees it; return ``"step"`` or ``"iges"``.

    OCCT answers some broken files with a partial model (a truncated IGES
    file gives the faces before the cut) or worse, so the obvious faults are
    caught here, each with its own message.
    """
    check_input_file(path)
    suffix = path.suffix.lower()
    if suffix not in CAD_SUFFIXES:
        raise CadReadError(path, f"unsupported suffix {path.suffix!r}: expected one of "
                           f"{', '.join(CAD_SUFFIXES)} (case-insensitive)")
    size = path.stat().st_size
    if size == 0:
        raise CadReadError(path, "empty file")
    with open(path, "rb") as fh:
        head = fh.read(8192)
        fh.seek(max(0, size - 8192))
        tail = fh.read()
    if b"\x00" in head or b"\x00" in tail:
        raise CadReadError(path, "binary content (NUL bytes): garbled, or not an IGES/STEP text file")
    text = head.decode("latin-1")
    looks_step = text.lstrip().upper().startswith("ISO-10303-21")
    looks_iges = _looks_like_iges(text)
    kind = "step" if suffix in STEP_SUFFIXES else "iges"
    if kind == "step" and not looks_step:
        if looks_iges:
            raise CadReadError(path, "wrong format: this is an IGES file with a STEP suffix; rename it to .igs")
        raise CadReadError(path, "not a STEP file: it does not start with 'ISO-10303-21;' (garbled or wrong format)")
    if kind == "iges" and looks_step:
        raise CadReadError(path, "wrong format: this is a STEP file with an IGES suffix; rename it to .stp")
    # Anything else about an IGES file (unpadded lines, truncation, bad
    # entities) is for the tolerant parser to judge.
    if kind == "step" and b"END-ISO-10303-21" not in tail.upper():
        raise CadReadError(path, "truncated STEP file: no 'END-ISO-10303-21;' at its end")
    return kind


def _looks_like_iges(text: str) -> bool:
    lines = [ln.rstrip("\r\n") for ln in text.splitlines()[:5] if ln.strip()]
    return bool(lines) and all(len(ln) >= 73 and ln[72].upper() in "SGDPTC" for ln in lines)


def _read_shape(path: Path, kind: str, tolerances: Tolerances):
    """OCCT read of the file: shape, named groups (STEP), faces."""
    if kind == "iges":
        from . import _iges

        # The parser finds truncation and malformed entities (naming the
        # line) that OCCT reads past in silence; it is pure Python, so it
        # runs here, before the isolated OCCT read.
        _iges.bspline_surfaces(_iges.parse_iges(path))
    try:
        shape, groups, fails = _occt.read_isolated(str(path), kind)
        if fails:
            raise CadReadError(path, _occt.describe_fails(fails))
    except _occt.ChildInputError as err:
        raise CadReadError(path, str(err).removeprefix(f"{path}: ")) from None
    except _occt.OcctCrashed as err:
        raise CadReadError(path, f"OCCT's {kind.upper()} reader crashed on this file ({err}): it is "
                           "garbled or truncated; re-export it from the CAD system") from err
    except _occt.OcctReadFailed as err:
        raise CadReadError(path, f"OCCT's {kind.upper()} reader refused it, {err}; re-export "
                           "the file from the CAD system") from err
    faces = _occt.map_faces(shape)
    if not faces:
        raise CadReadError(path, f"OCCT found no faces in this {kind.upper()} file (only curves or "
                           "points?); export surfaces or solids")
    return shape, groups, faces


def load_cad(path, components: dict | None = None, *, tolerances: Tolerances = DEFAULT_TOLERANCES) -> CadModel:
    """Load an IGES or STEP file through OCCT.

    Parameters
    ----------
    path : str or os.PathLike
        ``.igs``/``.iges``/``.stp``/``.step`` (suffix case-insensitive).
    components : dict of str to (list of int or str), optional
        User-defined components, e.g. ``{"wing": [4, 5, 6]}`` or
        ``{"wing": "4-6"}``; they override the file's names for those faces.
    tolerances : Tolerances

    Returns
    -------
    CadModel

    Raises
    ------
    InputFileNotFound, CadReadError, ComponentError
    """
    t0 = time.perf_counter()
    path = Path(path)
    kind = _check_file(path)
    shape, file_groups, occ_faces = _read_shape(path, kind, tolerances)
    t_read = time.perf_counter() - t0

    bbox = _occt.bounding_box(shape)
    size = float(np.linalg.norm(bbox[1] - bbox[0])) or 1.0

    # Shared edges and connectivity: unsewn files (IGES, loose STEP faces)
    # have no shared edges until sewn; sewing also gives their shells.
    needs_sewing = kind == "iges" or not _occt.connected_groups(shape, occ_faces)
    topo_shape, topo_faces = shape, occ_faces
    if needs_sewing and len(occ_faces) > 1:
        topo_shape, topo_faces = _occt.sew(shape, occ_faces, tolerances.absolute("sewing", size))
    shared = _occt.shared_edge_pairs(topo_shape, topo_faces)

    nurbs = []
    for i, occ_face in enumerate(occ_faces):
        try:
            nurbs.append(_occt.face_nurbs(occ_face))
        except Exception as err:
            raise CadReadError(path, f"face {i}: OCCT could not give its NURBS form ({err}); "
                               "re-export the surface as a B-spline") from err
    if kind == "iges":
        file_groups = _iges_groups(path, nurbs)
    comps, source = _components(path, kind, file_groups, topo_shape, topo_faces, components, len(occ_faces))
    owner = {f: name for name, ids in comps.items() for f in ids}

    faces = []
    for i, nd in enumerate(nurbs):
        faces.append(Face(
            index=i, surface_type=nd.surface_type, degree=nd.degree,
            knots_u=nd.knots_u, mults_u=nd.mults_u, knots_v=nd.knots_v, mults_v=nd.mults_v,
            poles=nd.poles, weights=nd.weights, periodic=nd.periodic,
            surface_bounds=nd.surface_bounds, uv_bounds=nd.uv_bounds,
            bbox=_occt.bounding_box(occ_faces[i]), component=owner.get(i),
            tolerances=tolerances, _occ_face=nd.face))
    model = CadModel(path=str(path), format=kind, faces=faces, components=comps,
                     component_source=source, shared_edges=shared, bbox=bbox,
                     tolerances=tolerances, _shape=shape, _topo=(topo_shape, topo_faces))
    model.timings_s = {"read": t_read, "total": time.perf_counter() - t0}
    log.info("loaded %s: %d faces, %d components, L = %.6g", path, len(faces), len(comps), size)
    return model


def _iges_groups(path, nurbs) -> dict[str, list[int]]:
    """Components from the entity labels of an IGES file's trimmed surfaces.

    Each face is matched to the 128 surface it was made from by its poles
    (the same numbers OCCT read), and gets the label of the 144 (or 143)
    entity that uses it; a face no 128 explains (a plane written as 108)
    takes the one labelled surface entity left, if exactly one is. Unless
    every face gets a label this way, the file's labels are not used.
    """
    from . import _iges

    try:
        iges = _iges.parse_iges(path)
        surfaces = _iges.bspline_surfaces(iges)
    except Exception:  # the labels are a convenience; the read itself succeeded
        return {}
    label_of = {e.de: e.label for e in iges.entities if e.entity_type in (143, 144) and e.label}
    if not label_of:
        return {}
    scale = iges.unit_mm or 1.0
    names: dict[int, str] = {}
    used = set()
    for i, nd in enumerate(nurbs):
        for s in surfaces:
            owners = [d for d in s["used_by"] if d in label_of]
            poles = np.asarray(s["poles"], float) * scale
            if owners and poles.shape == nd.poles.shape and np.allclose(poles, nd.poles, rtol=0,
                                                                         atol=1e-9 * (1 + np.abs(poles).max())):
                names[i] = label_of[owners[0]]
                used.add(owners[0])
                break
    missing = [i for i in range(len(nurbs)) if i not in names]
    left = [d for d in label_of if d not in used and not any(d in s["used_by"] for s in surfaces)]
    if len(missing) == 1 and len(left) == 1:
        names[missing[0]] = label_of[left[0]]
    if len(names) != len(nurbs):
        return {}
    groups: dict[str, list[int]] = {}
    for i, name in sorted(names.items()):
        groups.setdefault(name, []).append(i)
    return groups


def _components(path, kind, file_groups, topo_shape, topo_faces, user, n_faces):
    """Components by precedence: user, then file names, then connectivity."""
    comps: dict[str, list[int]] = {}
    source = []
    if file_groups:
        comps = {k: list(v) for k, v in file_groups.items()}
        source.append("file")
    else:
        groups = _occt.connected_groups(topo_shape, topo_faces)
        if len(groups) == 1:
            comps = {"body": groups[0]}
        else:
            comps = {f"body{k}": g for k, g in enumerate(groups)}
        if comps:
            source.append("connectivity")
    if user:
        taken = set()
        parsed = {}
        for name, ids in user.items():
            if isinstance(ids, str):
                ids = parse_component_spec(f"{name}={ids}")[1]
            ids = [int(i) for i in ids]
            for i in ids:
                if not 0 <= i < n_faces:
                    raise ComponentError(f"{path}: component {name!r} names face {i}, but the file "
                                         f"has faces 0..{n_faces - 1}")
            parsed[str(name)] = sorted(set(ids))
            taken |= set(ids)
        comps = {k: [i for i in v if i not in taken] for k, v in comps.items() if k not in parsed}
        comps = {k: v for k, v in comps.items() if v}
        comps.update(parsed)
        source.insert(0, "user")
    return comps, "+".join(source) or "none"
