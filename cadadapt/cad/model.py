"""The CAD model as read: faces carried as exact NURBS, components, shared edges.

:func:`cadadapt.cad.load_cad` returns a :class:`CadModel` whose ``faces[i]`` is face ``i``
of the contract's numbering (``TopExp.MapShapes_s`` order over the shape as
read). Each :class:`Face` holds its exact NURBS definition as numpy arrays,
the trimmed face's (u, v) bounds, a vectorised point-in-face test in (u, v)
and :meth:`Face.evaluate`. OCCT handles stay private (``_occ_face``,
``_shape``) and never cross the public API; what needs them is done here,
through :mod:`~cadadapt.cad.kernel` (:meth:`Face.project_occt`,
:meth:`CadModel.write_brep`, :meth:`CadModel.save_step`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from . import kernel, topology
from ..coerce import as_points, as_uv
from ..errors import ComponentError
from ..tolerances import DEFAULT_TOLERANCES, Tolerances
from .evaluate import SplineSurface, full_knots, wrap_periodic

log = logging.getLogger(__name__)

__all__ = ["Face", "CadModel"]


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
    # True once with_poles has moved the poles: _occ_face still carries the
    # surface as read (its trimming and orientation stand, its geometry not).
    _moved: bool = field(default=False, repr=False)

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
                      _spline=self.spline.with_poles(poles), _moved=True)
        return new

    def project_occt(self, points) -> tuple[np.ndarray, np.ndarray]:
        """OCCT's projection of points onto this face's untrimmed surface.

        ``GeomAPI_ProjectPointOnSurf``, one call per point: the slow
        reference for :func:`cadadapt.cad.project.project_to_face`, and its
        fallback where Newton's method gives up. A face moved by
        :meth:`with_poles` is projected onto its current surface.

        Parameters
        ----------
        points : (N, 3) float

        Returns
        -------
        distance : (N,) float
            Distance to the nearest projection; ``inf`` where OCCT finds none.
        uv : (N, 2) float
            Its (u, v); NaN where OCCT finds none.
        """
        points = as_points(points)
        if self._moved or self._occ_face is None:
            return kernel.project_on_surface(kernel.bspline_surface(self), points)
        return kernel.occt_project(self._occ_face, points)

    def _reversed(self) -> bool:
        return kernel.is_reversed(self._occ_face)

    # ------------------------------------------------------------ trimming
    def _trim_loops(self):
        if self._loops is None:
            loops, sag = kernel.face_loops(self._occ_face, self.tolerances.trim_samples)
            self._loops = (loops, sag)
        return self._loops

    def wrap(self, uv) -> np.ndarray:
        """Periodic parameters brought into the face's own (u, v) range.

        A periodic direction wraps into [umin, umin + period) of
        :attr:`uv_bounds`, so a face across the surface's seam keeps
        contiguous parameters (the evaluator wraps into the knot range
        instead). Returns a new (M, 2) array.
        """
        return wrap_periodic(as_uv(uv), self.uv_bounds[0::2], self.period)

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
            result[idx] = kernel.classify_exact(self._occ_face, uv[idx], max(tol, 1e-12 * extent))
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
    edge_tolerance : float
        The largest OCCT tolerance of the model's edges and vertices (model
        units): how far apart its faces may be where they meet. A vertex on
        an edge is on both faces only to this accuracy.
    units : str
        The model's length unit (``"mm"``, ``"inch"``, ``"m"``...): the
        file's own unless ``load_cad(..., units=)`` asked for another.
    file_units : str
        The file's own length unit.
    resolution : float or None
        The accuracy the file states (model units): STEP's
        UNCERTAINTY_MEASURE_WITH_UNIT, IGES's minimum resolution (global
        parameter 19); None when it states none.
    warnings : list of str
        What the read tolerated (a metadata entity OCCT's check flagged,
        units the file does not give), one line each.
    corner_points : (V, 3) float
        The model's vertices where three or more faces meet.
    corner_faces : list of tuple of int
        The faces around each of them.
    tolerances : Tolerances
    timings_s : dict
        Wall times of the loading steps.
    deformed_faces : tuple of int
        Faces whose poles a deformation moved (empty for a model as read;
        see :func:`cadadapt.adaptation.deform.deform_cad`).
    held_sides : dict of int to list of (int, int)
        Per deformed face, the iso-parametric boundaries whose pole rows were
        held to keep the component watertight (:meth:`iso_sides`).
    """

    path: str
    format: str
    faces: list[Face]
    components: dict[str, list[int]]
    component_source: str
    shared_edges: list[tuple[int, int]]
    bbox: np.ndarray
    edge_tolerance: float = 0.0
    units: str = "mm"
    file_units: str = "mm"
    resolution: float | None = None
    warnings: list = field(default_factory=list)
    corner_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    corner_faces: list = field(default_factory=list, repr=False)
    tolerances: Tolerances = DEFAULT_TOLERANCES
    timings_s: dict = field(default_factory=dict)
    deformed_faces: tuple = ()
    held_sides: dict = field(default_factory=dict)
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

    @property
    def edge_accuracy(self) -> float:
        """How far apart two faces may be where they meet, as the file
        leaves them (model units): the largest of OCCT's edge and vertex
        tolerances and the resolution the file states. What "on an edge"
        means for a vertex of this model."""
        return max(self.edge_tolerance, self.resolution or 0.0)

    def iso_sides(self, face: int, neighbours) -> list[tuple[int, int]]:
        """Iso-parametric boundaries of ``face`` along which it shares an edge
        with any face of ``neighbours``: a list of (direction, end), direction
        0 for u, 1 for v, end 0 (minimum) or 1 (maximum). Holding the poles of
        such a boundary row keeps that edge closed under a pole move."""
        f = self.faces[face]
        if self._edge_uv is None:
            topo_shape, topo_faces = self._topo
            self._edge_uv = topology.shared_edge_uv(topo_shape, topo_faces)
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
        Component names are written as XCAF face names, and the numbers in
        the model's units (labelled with them).
        """
        from ..files import atomic_path, refuse_inputs
        from .read import STEP_SUFFIXES
        from .step import write_step_with_surfaces
        from ..errors import GridWriteError

        target = Path(path)
        if target.suffix.lower() not in STEP_SUFFIXES:
            raise GridWriteError(f"{path}: the deformed CAD is written as STEP (.step or .stp)")
        refuse_inputs(target, inputs, GridWriteError)
        surfaces = {i: kernel.bspline_surface(self.faces[i]) for i in self.deformed_faces}
        with atomic_path(target, error=GridWriteError) as tmp:
            write_step_with_surfaces(self._shape, surfaces, self.components, str(tmp),
                                     self.tolerances.absolute("on_cad", self.size), units=self.units)

    def write_brep(self, path, *, tolerances: Tolerances | None = None) -> None:
        """Write the model as read, in the form gmsh should mesh, as OCCT BRep.

        The shape is the NURBS form cadadapt evaluates: when any face is not
        a B-spline or a plane, the whole shape is converted at once (so
        edges stay shared and each face gets the surface of its
        :class:`Face`); an IGES model of several faces, which arrives
        unsewn, is sewn. gmsh's parametric coordinates on the written faces
        are then cadadapt's (u, v). Deformed poles are not written (see
        :meth:`save_step`).

        Parameters
        ----------
        path : str or os.PathLike
            The ``.brep`` file to write.
        tolerances : Tolerances, optional
            For the sewing tolerance; the model's own by default.

        Raises
        ------
        OSError
            OCCT could not write the file.
        """
        tolerances = self.tolerances if tolerances is None else tolerances
        shape = self._shape
        if any(f.surface_type not in ("bspline", "plane") for f in self.faces):
            shape = kernel.nurbs_shape(shape)
        if self.format == "iges" and self.n_faces > 1:
            shape, _ = topology.sew(kernel.map_faces(shape), tolerances.absolute("sewing", self.size))
        kernel.write_brep(shape, str(path))

    def summary(self) -> dict:
        """What ``cadadapt inspect`` reports, as JSON-ready Python values."""
        return {
            "path": self.path,
            "format": self.format,
            "n_faces": self.n_faces,
            "units": self.units,
            "file_units": self.file_units,
            "model_size": self.size,
            "edge_tolerance": self.edge_tolerance,
            "resolution": self.resolution,
            "warnings": list(self.warnings),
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
