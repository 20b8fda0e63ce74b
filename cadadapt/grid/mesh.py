"""Surface grids by gmsh's OCC kernel, with the CAD association filled in.

The CAD is handed to gmsh as the NURBS form cadadapt evaluates (analytic
faces converted over the whole shape, so edges stay shared; unsewn IGES
faces sewn), so gmsh's own parametric coordinates are cadadapt's (u, v).
gmsh surfaces are matched to the contract's face numbering by geometry,
never by order: S(u, v) of the candidate face must reproduce gmsh's point at
gmsh's parameters.

gmsh leaves nodes on curves about 1e-8 L off the surfaces (its edge
tolerance): every vertex on two faces is re-solved on both with
:func:`cadadapt.intersection.solve_pairs`, and every other vertex is put at
S(u, v), so each vertex lies on its face(s) to round-off.
"""

from __future__ import annotations

import contextlib
import logging
import math
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UserInputError
from ..files import temporary_folder
from ..progress import stage
from ..resources import check_memory
from ..cad.pairs import nearest_common_points, solve_points
from .carrier import SLOTS, SurfaceGrid, uv_on_face
from .cells import normal_signs, unwrap_corners
from .curvature import CURVATURE_ELEMENTS, CURVE_BAND, curvature_samples, curve_bounds, face_bounds
from ..tolerances import DEFAULT_TOLERANCES, Tolerances

log = logging.getLogger(__name__)

__all__ = ["SurfaceMesh", "mesh_surface", "VolumeMesh", "mesh_volume"]


@dataclass(frozen=True, eq=False)
class SurfaceMesh:
    """A gmsh surface grid of a CAD, association included.

    Attributes
    ----------
    grid : SurfaceGrid
        Triangles oriented with the faces' outward normals; every vertex on
        its face(s) to round-off.
    triangle_face : (M,) int32
        Face of each triangle (cell data ``cad_cell_face`` in pyvista).
    stats : dict
        Sizes used, counts, timings, worst CAD deviation.
    """

    grid: SurfaceGrid
    triangle_face: np.ndarray
    stats: dict

    def to_pyvista(self):
        """The grid as a ``pyvista.UnstructuredGrid`` with the association
        arrays and the cell data ``cad_cell_face``."""
        out = self.grid.to_pyvista()
        out.cell_data["cad_cell_face"] = self.triangle_face
        return out


@contextlib.contextmanager
def gmsh_session(threads: int = 1):
    """A gmsh session, silent (its terminal output would break ``--json``),
    with ``threads`` threads; finalised on exit, whatever happens."""
    import gmsh

    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.Verbosity", 1)
        gmsh.option.setNumber("General.NumThreads", int(threads))
        yield gmsh
    finally:
        gmsh.finalize()


def _match_surfaces(gmsh, cad, tol: float) -> dict[int, int]:
    """gmsh surface tag -> face index, by evaluating both at gmsh's (u, v)."""
    mapping = {}
    taken = set()
    for _, tag in gmsh.model.getEntities(2):
        lo, hi = gmsh.model.getParametrizationBounds(2, tag)
        s = np.linspace(0.1, 0.9, 5)
        uv = np.array([[lo[0] + a * (hi[0] - lo[0]), lo[1] + b * (hi[1] - lo[1])] for a in s for b in s])
        inside = np.array([gmsh.model.isInside(2, tag, list(p), parametric=True) for p in uv], dtype=bool)
        xyz = np.asarray(gmsh.model.getValue(2, tag, uv.ravel().tolist())).reshape(-1, 3)
        matches = []
        for face in cad.faces:
            dev = np.linalg.norm(face.evaluate(uv) - xyz, axis=1).max()
            if dev <= tol:
                matches.append(face.index)
        if len(matches) > 1 and inside.any():
            matches = [f for f in matches if cad.faces[f].contains(uv[inside]).all()]
        matches = [f for f in matches if f not in taken] if len(matches) > 1 else matches
        if len(matches) != 1:
            raise UserInputError(f"{cad.path}: gmsh surface {tag} matches faces {matches or 'none'} "
                                 "by geometry; cannot map gmsh's surfaces to the face numbering")
        mapping[tag] = matches[0]
        taken.add(matches[0])
    missing = sorted(set(range(cad.n_faces)) - taken)
    if missing:
        raise UserInputError(f"{cad.path}: gmsh did not import faces {missing}")
    return mapping


def _face_sizes(gmsh, mapping: dict, face_sizes: dict | None) -> float | None:
    """Set the size on the boundary points of the faces in ``face_sizes``
    (face index -> size): a small component inside a large one (a wing in a
    far-field sphere) gets elements of its own scale. Returns the smallest."""
    if not face_sizes:
        return None
    by_face = {f: t for t, f in mapping.items()}
    for f, size in face_sizes.items():
        pts = gmsh.model.getBoundary([(2, by_face[int(f)])], combined=False, oriented=False, recursive=True)
        gmsh.model.mesh.setSize([p for p in pts if p[0] == 0], float(size))
    return float(min(face_sizes.values()))


#: Default element size of a face: its extent (bounding-box diagonal) over
#: this, so a wing in a far-field sphere gets elements of its own scale.
FACE_EXTENT_DIVISIONS = 30.0
#: Fewest vertices a face should get; faces below it are named in a warning.
MIN_FACE_VERTICES = 50
#: What the per-face floor aims at, as a multiple of the fewest vertices
#: asked for (the count of a small face is rough).
_FLOOR_MARGIN = 1.6
#: A face's floored size stays above its extent over this: a sliver face
#: (a thin trailing edge) is resolved across by its edges, not refined
#: until its area holds the floor.
THIN_FACE_DIVISIONS = 400.0
#: Edge spacing of a face at most this many times its mean width (2 area /
#: perimeter): a strip one triangle across (a blunt trailing edge) then has
#: no angle below about 18 degrees (base s, height w: atan(2 w / s)),
#: where its extent's size left 3-degree slivers (the F6's trailing edge,
#: 0.2-0.55 wide, had its edge spacing at 4.8).
THIN_FACE_WIDTHS = 3.0
#: With a size or a vertex count asked for (``--size``, ``--vertices``) a
#: thin face's size is bounded by this many mean widths (its own size and
#: its neighbours' grading: the vertices a count has to spare) ...
THIN_FACE_WIDTHS_ASKED = 6.0
#: ... and its curves' spacing by this many local widths (the distance to
#: the face's curve across): a strip one triangle across whose two sides'
#: nodes do not face each other has its smallest angle near atan(w / s),
#: 10.3 degrees here (10.45 measured on the F6's trailing edge at 5,000
#: vertices, 0.55 wide at the root, 0.22 at the tip, where 6 mean widths
#: alone left 5.7-degree slivers; 4 local widths gave the M6 in its sphere
#: 5,854 vertices for 5,000, 5.5 gave 5,731).
THIN_LOCAL_WIDTHS = 5.5
#: Edge spacing next to a short curve at most this many times its length
#: over 2: gmsh gives every curve at least two segments, and a thin face's
#: end (the F6's trailing edge at the tip, 0.22 long, halved) between
#: long edges at the face's spacing made 9.5-degree triangles.
SHORT_CURVE_SEGMENTS = 3.0
#: Spacing near a face's corner at most this many times the corner's width
#: (its distance to the face's curves not ending at it), growing by GRADING:
#: where a face narrows to a wedge at a corner the short curve there does
#: not span (the AileM6's root section, whose trailing-edge curves, 4.6
#: long, meet at 14 degrees, 1.1 across at their ends), a spacing of 1.5
#: curve lengths along the wedge left a 9.1-degree triangle.
CORNER_WIDTHS = 1.5
#: Samples per curve for the corner widths (the distance to a polyline
#: through them).
_CORNER_SAMPLES = 200
#: Edge spacing at least this many times the file's edge tolerance (closer
#: curve nodes are one point of the CAD).
MIN_SPACING_OVER_EDGE_TOLERANCE = 5.0
#: ... except on a face that holds fewer than the floor of vertices at
#: that spacing (a sliver only a few tolerances wide: the ONERA M6 IGES's
#: tip faces 10 and 11, 5.4 edge tolerances across, got 39 and 36):
#: down to this many, still well above the merge radius (one tolerance).
MIN_FLOOR_SPACING_OVER_EDGE_TOLERANCE = 2.5
#: Growth of the element size per unit distance from a curve finer than
#: the faces around it.
GRADING = 0.25
#: A face's curvature bound is not below its size without it over this:
#: a face curved all over is finer, but not without end (a pipe's bend
#: of radius 0.1 its length).
CURVATURE_DIVISIONS = 8.0
#: Area of a vertex's share of equilateral triangles of side h: sqrt(3)/2 h^2.
_AREA_PER_VERTEX = math.sqrt(3.0) / 2.0


@dataclass(frozen=True)
class FaceGeometry:
    """What the sizing needs of each face, indexed by face.

    Attributes
    ----------
    area : (F,) float
        Surface area (gmsh's OCC mass).
    extent : (F,) float
        Diagonal of the face's bounding box.
    curves : list of (F) lists of int
        gmsh curve tags bounding each face.
    curve_length : dict of int to float
        Length of each curve.
    curve_ends : dict of int to set of int
        gmsh point tags at the ends of each curve.
    width : (F,) float
        Mean width, 2 area / perimeter (a strip's width).
    """

    area: np.ndarray
    extent: np.ndarray
    curves: list
    curve_length: dict
    curve_ends: dict
    width: np.ndarray


def _face_geometry(gmsh, cad, mapping: dict[int, int]) -> FaceGeometry:
    area = np.zeros(cad.n_faces)
    curves: list = [[] for _ in range(cad.n_faces)]
    for tag, f in mapping.items():
        area[f] = gmsh.model.occ.getMass(2, tag)
        curves[f] = [int(c) for c in gmsh.model.getAdjacencies(2, tag)[1]]
    extent = np.array([float(np.linalg.norm(np.subtract(*face.bbox[::-1]))) for face in cad.faces])
    length = {int(c): float(gmsh.model.occ.getMass(1, c)) for _, c in gmsh.model.getEntities(1)}
    ends = {c: {int(t) for d, t in gmsh.model.getBoundary([(1, c)], combined=False, oriented=False) if d == 0}
            for c in length}
    perimeter = np.array([sum(length[c] for c in cs) for cs in curves])
    return FaceGeometry(area, extent, curves, length, ends, 2.0 * area / np.maximum(perimeter, 1e-300))


def resolve_size_on(cad, size_on) -> dict[int, float]:
    """Face index -> element size from ``size_on``.

    Parameters
    ----------
    cad : CadModel
    size_on : mapping, optional
        Keys name faces: a component name (``"wing"``), a face list as text
        (``"4,5,6"``, ``"4-6"``), a face index or a sequence of indices;
        values are element sizes in model units. A face named twice takes
        the smaller size.

    Returns
    -------
    dict of int to float
    """
    out: dict[int, float] = {}
    for key, value in dict(size_on or {}).items():
        try:
            h = float(value)
        except (TypeError, ValueError):
            raise UserInputError(f"--size-on {key}={value}: the size is not a number") from None
        if not (math.isfinite(h) and h > 0):
            raise UserInputError(f"--size-on {key}={value}: the size must be a positive length")
        if isinstance(key, str) and key.strip() in cad.components:
            faces = list(cad.components[key.strip()])
        elif isinstance(key, str):
            faces = []
            for part in key.split(","):
                m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
                if m is None:
                    raise UserInputError(f"--size-on {key}={value}: {key.strip()!r} is neither a component "
                                         f"({', '.join(sorted(cad.components)) or 'none'}) nor a face list "
                                         "such as 4,5,6 or 4-6")
                faces.extend(range(int(m.group(1)), int(m.group(2) or m.group(1)) + 1))
        else:
            faces = [int(k) for k in np.atleast_1d(np.asarray(key)).ravel()]
        bad = [f for f in faces if not 0 <= f < cad.n_faces]
        if bad or not faces:
            raise UserInputError(f"--size-on {key}={value}: faces {bad or 'none'} are not faces of {cad.path} "
                                 f"(0-{cad.n_faces - 1})")
        for f in faces:
            out[f] = min(h, out.get(f, math.inf))
    return out


def _size_for_count(geometry: FaceGeometry, count: float, edge_factor: float) -> np.ndarray:
    """The size at which each face would hold ``count`` vertices: its area
    over a vertex's share of triangles plus its perimeter at the edge size,
    A / (sqrt(3)/2 h^2) + P / (ef h) = count, solved for h (F,). A sliver
    (a thin trailing edge) holds its vertices on its edges, so its size is
    not driven down by its small area."""
    a = geometry.area / _AREA_PER_VERTEX
    b = np.array([sum(geometry.curve_length[c] for c in cs) for cs in geometry.curves]) / edge_factor
    # 1 / h is the positive root of a x^2 + b x - count = 0 (a stable form).
    x = 2.0 * count / (b + np.sqrt(b * b + 4.0 * a * count))
    return 1.0 / np.maximum(x, 1e-300)


def plan_face_sizes(geometry: FaceGeometry, base, *, edge_tolerance: float, edge_factor: float,
                    given=None, min_vertices: int = MIN_FACE_VERTICES, thin_faces: float = 0.0, relax=None,
                    bend=None):
    """Element size of every face: ``base`` (the default extent / 30, the
    user's size or the size a vertex count gives), made finer where the
    face would get fewer than about 80 vertices (counting the ones on its
    edges), but not below its extent / 400, and (``thin_faces``) fine
    enough that its edge spacing is at most ``thin_faces`` of its mean
    widths (a thin face's triangles across it keep their angles), and
    at most its curvature bound ``bend`` (but not below ``base`` /
    :data:`CURVATURE_DIVISIONS`); never below 5 edge tolerances at its
    edges (2.5 on the faces ``relax``).

    Parameters
    ----------
    geometry : FaceGeometry
    base : (F,) float
    given : dict of int to float, optional
        Sizes the user gave for faces (``size_on``): taken as they are
        (no floor; a face left with few vertices is named in a warning).
    min_vertices : int
        The floor: sizes aim at 1.6 times this many vertices per face; 0
        sizes by ``base`` alone.
    thin_faces : float
        Bound every face's size by this many of its mean widths (2 area /
        perimeter) over ``edge_factor`` (:data:`THIN_FACE_WIDTHS`); 0
        leaves the sizes as they are.
    edge_tolerance : float
        The file's edge tolerance (model units).
    edge_factor : float
        Size at the edges as a fraction of the face's.
    relax : sequence of int, optional
        Faces whose edge spacing may go down to 2.5 edge tolerances: a
        meshing at 5 left them below the floor (a sliver a few
        tolerances wide).
    bend : (F,) float, optional
        Each face's curvature bound, 2 pi / (N k_f)
        (:func:`cadadapt.grid.curvature.face_bounds`).

    Returns
    -------
    (F,) float
    """
    base = np.asarray(base, dtype=float)
    h = base.copy()
    lowest = np.full(len(h), MIN_SPACING_OVER_EDGE_TOLERANCE * edge_tolerance / edge_factor)
    if min_vertices > 0:
        floor = _size_for_count(geometry, _FLOOR_MARGIN * min_vertices, edge_factor)
        h = np.minimum(h, np.maximum(floor, geometry.extent / THIN_FACE_DIVISIONS))
    if bend is not None:
        h = np.minimum(h, np.maximum(bend, base / CURVATURE_DIVISIONS))
    if relax is not None:
        lowest[np.asarray(relax, dtype=int)] = MIN_FLOOR_SPACING_OVER_EDGE_TOLERANCE * edge_tolerance / edge_factor
    if thin_faces > 0:
        h = np.minimum(h, float(thin_faces) * geometry.width / edge_factor)
    for f, hf in (given or {}).items():
        h[f] = hf
    return np.maximum(h, lowest)


def estimate_vertices(geometry: FaceGeometry, h, edge_factor: float, bent: dict | None = None) -> int:
    """About how many vertices the sizes ``h`` (F,) give: each face's area
    over a vertex's share of triangles at its size, plus, along each of
    its curves (length l, size h_c, the finest of the curve's faces), the
    band of the edge refinement (ef h_c to h_c over 4 h_c: about 13 l /
    h_c) and the grading from h_c up to the face's h (l / (sqrt(3)/2 g)
    (1 / h_c - 1 / h)), or, at a curve ``bent`` holds at spacing s out to
    d (curve -> (s, d)) if more, l d / (sqrt(3)/2 s^2) and the grading
    from s; a face holds at most its area at the edge size."""
    h = np.asarray(h, dtype=float)
    bent = bent or {}
    curve_h: dict[int, float] = {}
    for f, cs in enumerate(geometry.curves):
        for c in cs:
            curve_h[c] = min(curve_h.get(c, math.inf), h[f])
    n = 0.0
    for f, cs in enumerate(geometry.curves):
        face = geometry.area[f] / (_AREA_PER_VERTEX * h[f] ** 2)
        for c in cs:
            length, hc = geometry.curve_length[c], curve_h[c]
            edge = 13.0 * length / hc + length / (_AREA_PER_VERTEX * GRADING) * max(1.0 / hc - 1.0 / h[f], 0.0)
            if c in bent and bent[c][0] < hc:
                s, d = bent[c]
                edge = max(edge, length * d / (_AREA_PER_VERTEX * s * s)
                           + length / (_AREA_PER_VERTEX * GRADING) * max(1.0 / s - 1.0 / h[f], 0.0))
            face += edge
        finest = min((curve_h[c] for c in cs), default=h[f])
        n += min(face, geometry.area[f] / (_AREA_PER_VERTEX * (edge_factor * finest) ** 2))
    return int(min(n, 1e18))


def _corner_widths(gmsh, mapping: dict[int, int], geometry: FaceGeometry, floor: float,
                   skip=()) -> dict[int, float]:
    """Width of each face corner (gmsh point tag -> length): the smallest
    distance from the point to a curve of one of its faces that does not
    end at it (to a polyline through the curve's samples). A curve not
    longer than ``floor`` (a degenerate edge) and a curve passing within
    ``floor`` of the point (one point of the CAD) count as ending at it.
    Only corners narrower than their curves are of interest: a rectangle's
    corner has its shorter side as width. The faces ``skip`` (sizes the
    user gave) have no corners here."""
    ends = geometry.curve_ends
    poly: dict[int, np.ndarray] = {}
    for c, length in geometry.curve_length.items():
        if length > floor:
            lo, hi = gmsh.model.getParametrizationBounds(1, c)
            t = np.linspace(lo[0], hi[0], _CORNER_SAMPLES)
            poly[c] = np.asarray(gmsh.model.getValue(1, c, t), dtype=float).reshape(-1, 3)
    width: dict[int, float] = {}
    skip = set(int(f) for f in skip)
    for tag, f in mapping.items():
        if f in skip:
            continue
        corners = set().union(*(ends[c] for c in geometry.curves[f])) if geometry.curves[f] else set()
        for p in corners:
            x = np.asarray(gmsh.model.getValue(0, p, []), dtype=float)
            for c in geometry.curves[f]:
                if p in ends[c] or c not in poly:
                    continue
                a, b = poly[c][:-1], poly[c][1:]
                ab = b - a
                t = np.clip(np.einsum("ij,ij->i", x - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300),
                            0.0, 1.0)
                d = float(np.linalg.norm(a + t[:, None] * ab - x, axis=1).min())
                if d > floor:
                    width[p] = min(width.get(p, math.inf), d)
    return width


def _graded(field, distance: int, size: float, big: float, start: float) -> int:
    """A Threshold field on ``distance``: ``size`` out to ``start``, then
    growing by GRADING per unit distance up to ``big``; its tag."""
    t = field.add("Threshold")
    field.setNumber(t, "InField", distance)
    field.setNumber(t, "SizeMin", size)
    field.setNumber(t, "SizeMax", big)
    field.setNumber(t, "DistMin", start)
    field.setNumber(t, "DistMax", start + (big - size) / GRADING)
    return t


def _set_face_fields(gmsh, mapping: dict[int, int], geometry: FaceGeometry, h, edge_factor: float,
                     min_size: float, floor: float | None = None, given=(), thin=(),
                     bent: dict | None = None) -> None:
    """Background size field for per-face sizes ``h`` (F,): each face's
    own size inside it, and at every curve the finest size of its faces
    times ``edge_factor`` (at most 1.5 times a short curve's length: its
    two segments' neighbours), growing away from the curve at the rate the
    uniform sizing has (from ef H at H / 2 to H at 4 H), into every face
    it reaches: a coarse far field grades from a fine wing's edges.
    ``min_size`` is gmsh's smallest size, lowered to half a short curve's
    size, when ``floor`` is given (the bounds at short curves and narrow
    corners): no size below it (5 edge tolerances: closer curve nodes are
    one point of the CAD), and a curve not longer than it is a point. The
    faces ``given`` (the user's ``size_on``) keep their sizes: their
    corners and the short curves of theirs alone set no bound. On each
    curve of the faces ``thin`` the spacing is at most
    :data:`THIN_LOCAL_WIDTHS` times the distance to the face's curves that
    share no end with it (the face's local width). ``bent`` (curve ->
    spacing s, distance d) holds a curve its faces bend sharply across at
    s out to d, growing by GRADING beyond (the curvature's curve bound,
    :func:`cadadapt.grid.curvature.curve_bounds`)."""
    h = np.asarray(h, dtype=float)
    big = float(h.max())
    gmsh.option.setNumber("Mesh.MeshSizeMax", big)
    # gmsh's own curvature sizing stalls (cadadapt.grid.curvature): the
    # faces' and curves' curvature bounds are in ``h`` and ``bent``.
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    # The sizes interpolated from the boundary would spread a fine edge's
    # size over a whole coarse face; the grading below does it by distance.
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    field = gmsh.model.mesh.field
    for tag in list(field.list()):
        field.remove(int(tag))
    given = set(int(f) for f in given)
    curve_h: dict[int, float] = {}
    bounded: set = set()                 # curves of a face whose size is not the user's
    for tag, f in mapping.items():
        for c in geometry.curves[f]:
            curve_h[c] = min(curve_h.get(c, math.inf), float(h[f]))
            if f not in given:
                bounded.add(c)
    if floor is not None:
        for c, hc in curve_h.items():
            # A short curve's two segments set the spacing around it (a
            # degenerate one, a point, sets none).
            length = geometry.curve_length[c]
            if length > floor and c in bounded:
                curve_h[c] = min(hc, max(0.5 * SHORT_CURVE_SEGMENTS * length, floor) / edge_factor)
        finest = min(curve_h.values(), default=big)
        # Not below the floor, but for a sliver face the per-face floor
        # of vertices sized down to MIN_FLOOR_SPACING_OVER_EDGE_TOLERANCE.
        min_size = max(min(min_size, 0.5 * edge_factor * finest), min(floor, edge_factor * float(h.min())))
    gmsh.option.setNumber("Mesh.MeshSizeMin", min_size)
    # Curves grouped by size (bins of 2^(1/4), each at its finest): a few
    # distance fields, not one per curve.
    groups: dict[int, list] = {}
    for c, hc in sorted(curve_h.items()):
        groups.setdefault(int(math.floor(4.0 * math.log2(hc))), []).append(c)
    parts = []
    for _, cs in sorted(groups.items()):
        hg = min(curve_h[c] for c in cs)
        d = field.add("Distance")
        field.setNumbers(d, "CurvesList", cs)
        field.setNumber(d, "Sampling", 100)
        # At the curve: the uniform sizing's refinement, ef h at h / 2 to h
        # at 4 h (nothing beyond) ...
        t = field.add("Threshold")
        field.setNumber(t, "InField", d)
        field.setNumber(t, "SizeMin", edge_factor * hg)
        field.setNumber(t, "SizeMax", hg)
        field.setNumber(t, "DistMin", 0.5 * hg)
        field.setNumber(t, "DistMax", 4.0 * hg)
        field.setNumber(t, "StopAtDistMax", 1)
        parts.append(t)
        if hg < big:
            # ... then h grows by GRADING per unit distance up to the largest
            # size, into the coarser faces around.
            parts.append(_graded(field, d, hg, big, 4.0 * hg))
    if floor is not None:
        # Near a corner narrower than its curves' spacing: CORNER_WIDTHS
        # widths there, growing by GRADING (a few point fields, by size).
        points: dict[int, list] = {}
        for p, w in sorted(_corner_widths(gmsh, mapping, geometry, floor, skip=given).items()):
            s = max(CORNER_WIDTHS * w, floor)
            if s < big:
                points.setdefault(int(math.floor(4.0 * math.log2(s))), []).append((p, s))
        for _, ps in sorted(points.items()):
            s = min(x for _, x in ps)
            d = field.add("Distance")
            field.setNumbers(d, "PointsList", [p for p, _ in ps])
            parts.append(_graded(field, d, s, big, 0.5 * s))
    if thin:
        ends = geometry.curve_ends
        for f in thin:
            width = float(geometry.width[f])
            long = [c for c in geometry.curves[f] if geometry.curve_length[c] > (floor or 0.0)]
            for c in long:
                across = [o for o in long if o != c and not ends[o] & ends[c]]
                if not across:
                    continue
                d = field.add("Distance")
                field.setNumbers(d, "CurvesList", across)
                # Samples half a mean width apart: the distance to the
                # nearest is the width to about 3 %.
                field.setNumber(d, "Sampling", int(min(max(2.0 * geometry.curve_length[across[0]] / width, 100),
                                                       20000)))
                e = field.add("MathEval")
                field.setString(e, "F", f"{THIN_LOCAL_WIDTHS!r}*F{d}")
                r = field.add("Restrict")
                field.setNumber(r, "InField", e)
                field.setNumbers(r, "CurvesList", [c])
                parts.append(r)
    if bent:
        # A curve its faces bend sharply across (a leading edge) at its
        # curvature spacing s = 2 pi / (N k) out to 1.5 / k (the bend of a
        # circular arc's first 86 degrees), then growing by GRADING;
        # curves grouped by s as above.
        bins: dict[int, list] = {}
        for c, (s, _) in sorted(bent.items()):
            if c in bounded and s < curve_h.get(c, 0.0):
                bins.setdefault(int(math.floor(4.0 * math.log2(s))), []).append(c)
        for _, cs in sorted(bins.items()):
            s = max(min(bent[c][0] for c in cs), min_size)
            d = field.add("Distance")
            field.setNumbers(d, "CurvesList", cs)
            # Samples along the curves a spacing apart: the distance is
            # the curve's to within the spacing held.
            field.setNumber(d, "Sampling", int(min(max(max(geometry.curve_length[c] for c in cs) / s, 100),
                                                   20000)))
            parts.append(_graded(field, d, s, big, min(bent[c][1] for c in cs)))
    for tag, f in sorted(mapping.items()):
        if h[f] < big:
            k = field.add("Constant")
            field.setNumbers(k, "SurfacesList", [tag])
            field.setNumber(k, "IncludeBoundary", 1)
            field.setNumber(k, "VIn", float(h[f]))
            field.setNumber(k, "VOut", big)
            parts.append(k)
    m = field.add("Min")
    field.setNumbers(m, "FieldsList", parts)
    field.setAsBackgroundMesh(m)


def _curvature_bounds(gmsh, cad, geometry: FaceGeometry, h, elements: int, edge_factor: float,
                      min_size: float):
    """The faces' and curves' curvature bounds at ``elements`` (N) per 2 pi
    (:mod:`cadadapt.grid.curvature`), for faces sized ``h`` (F,) without
    them: (F,) sizes (inf where flat) and curve -> (spacing s, distance
    held 1.5 / k). A curve's spacing is not below 5 edge tolerances nor
    its finest face's size over :data:`CURVATURE_DIVISIONS`."""
    samples = curvature_samples(cad, h, elements)
    bend = face_bounds(samples, cad.n_faces, elements)
    h = np.minimum(h, np.maximum(bend, h / CURVATURE_DIVISIONS))
    faces_of: dict[int, list] = {}
    for f, cs in enumerate(geometry.curves):
        for c in cs:
            faces_of.setdefault(c, []).append(f)
    lines = {}
    for c, length in geometry.curve_length.items():
        if length > min_size and c in faces_of:
            # Points half a band apart (each stands for that length; the
            # distance to them is the curve's to a quarter of the band).
            band = CURVE_BAND * float(min(h[f] for f in faces_of[c]))
            lo, hi = gmsh.model.getParametrizationBounds(1, c)
            t = np.linspace(lo[0], hi[0], int(min(max(2.0 * length / band, 20), 20000)))
            lines[c] = np.asarray(gmsh.model.getValue(1, c, t), dtype=float).reshape(-1, 3)
    bent = {}
    for c, s in curve_bounds(samples, lines, faces_of, h, elements).items():
        hc = float(min(h[f] for f in faces_of[c]))
        if s < hc:
            bent[c] = (max(s, min_size, hc / CURVATURE_DIVISIONS), 1.5 * elements * s / (2.0 * math.pi))
    return bend, bent


def _set_sizes(gmsh, h: float, edge_factor: float, smallest: float | None = None) -> None:
    gmsh.option.setNumber("Mesh.MeshSizeMax", h)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 1)
    gmsh.option.setNumber("Mesh.MeshSizeMin", min(h, smallest or h) * edge_factor * 0.5)
    for tag in list(gmsh.model.mesh.field.list()):
        gmsh.model.mesh.field.remove(int(tag))
    curves = [t for _, t in gmsh.model.getEntities(1)]
    gmsh.model.mesh.field.add("Distance", 1)
    gmsh.model.mesh.field.setNumbers(1, "CurvesList", curves)
    gmsh.model.mesh.field.setNumber(1, "Sampling", 100)
    gmsh.model.mesh.field.add("Threshold", 2)
    gmsh.model.mesh.field.setNumber(2, "InField", 1)
    gmsh.model.mesh.field.setNumber(2, "SizeMin", h * edge_factor)
    gmsh.model.mesh.field.setNumber(2, "SizeMax", h)
    gmsh.model.mesh.field.setNumber(2, "DistMin", 0.5 * h)
    gmsh.model.mesh.field.setNumber(2, "DistMax", 4.0 * h)
    gmsh.model.mesh.field.setAsBackgroundMesh(2)


def _generate(gmsh, size, edge_factor, smallest=None) -> int:
    """Mesh all surfaces at element size ``size``; return the vertex count."""
    gmsh.model.mesh.clear()
    _set_sizes(gmsh, size, edge_factor, smallest)
    with stage("mesh", f"gmsh meshing {len(gmsh.model.getEntities(2))} faces at size {size:.4g}"):
        gmsh.model.mesh.generate(2)
    return len(gmsh.model.mesh.getNodes()[0])


def _generate_faces(gmsh, mapping, geometry, h, edge_factor, min_size, floor=None, given=(),
                    thin=(), bent=None) -> int:
    """Mesh all surfaces at the per-face sizes ``h`` (F,) and the curves'
    curvature spacings ``bent``; return the vertex count."""
    gmsh.model.mesh.clear()
    _set_face_fields(gmsh, mapping, geometry, h, edge_factor, min_size, floor, given, thin, bent)
    with stage("mesh", f"gmsh meshing {len(mapping)} faces at sizes {h.min():.4g} to {h.max():.4g}"):
        gmsh.model.mesh.generate(2)
    return len(gmsh.model.mesh.getNodes()[0])


def _interior_nodes(gmsh, mapping, faces) -> int:
    """Nodes inside the surfaces of ``faces`` (their edges left out)."""
    by_face = {f: t for t, f in mapping.items()}
    return sum(len(gmsh.model.mesh.getNodes(2, by_face[int(f)], includeBoundary=False)[0]) for f in faces)


def _extract(gmsh, mapping: dict[int, int]):
    """Nodes, triangles and (face, uv) of every node on every surface."""
    tags, coords, _ = gmsh.model.mesh.getNodes()
    tags = np.asarray(tags, dtype=np.int64)
    order = np.argsort(tags)
    tags, coords = tags[order], np.asarray(coords).reshape(-1, 3)[order]
    # Only nodes that belong to triangles make the grid (isolated curve or
    # point nodes do not exist after a 2D mesh, but be safe).
    node_face, node_idx, node_uv, tris = [], [], [], []
    for stag, face in mapping.items():
        ntags, _, param = gmsh.model.mesh.getNodes(2, stag, includeBoundary=True, returnParametricCoord=True)
        ntags = np.asarray(ntags, dtype=np.int64)
        node_idx.append(np.searchsorted(tags, ntags))
        node_uv.append(np.asarray(param).reshape(-1, 2))
        node_face.append(np.full(len(ntags), face, dtype=np.int32))
        etypes, _, enodes = gmsh.model.mesh.getElements(2, stag)
        for et, en in zip(etypes, enodes):
            if et != 2:
                raise RuntimeError(f"gmsh produced element type {et} on surface {stag}; expected triangles")
            tri = np.searchsorted(tags, np.asarray(en, dtype=np.int64)).reshape(-1, 3)
            tris.append(np.c_[tri, np.full(len(tri), face)])
    tris = np.vstack(tris)
    return coords, tris[:, :3], tris[:, 3], np.concatenate(node_idx), np.concatenate(node_face), np.vstack(node_uv)


def _associate_nodes(n, node_idx, node_face, node_uv):
    """The (face, uv) slots of each node: every surface gmsh lists it on,
    up to three (a node inside a face has one, on a curve two, at a model
    vertex where three faces meet three), in face order.

    Returns
    -------
    faces : (n, 3) int32
    uv : (n, 3, 2) float
    n_faces : (n,) int
        How many distinct faces each node is on (more than 3 where more meet).
    """
    faces = np.full((n, SLOTS), -1, dtype=np.int32)
    uv = np.full((n, SLOTS, 2), np.nan)
    order = np.lexsort((node_face, node_idx))
    idx, face, par = node_idx[order], node_face[order], node_uv[order]
    # One entry per (node, face): a node on a closed face's own seam is
    # listed once per surface by gmsh anyway.
    new = np.r_[True, (idx[1:] != idx[:-1]) | (face[1:] != face[:-1])]
    idx, face, par = idx[new], face[new], par[new]
    start = np.r_[True, idx[1:] != idx[:-1]]
    rank = np.arange(len(idx)) - np.maximum.accumulate(np.where(start, np.arange(len(idx)), 0))
    n_faces = np.bincount(idx, minlength=n)
    keep = rank < SLOTS
    faces[idx[keep], rank[keep]] = face[keep]
    uv[idx[keep], rank[keep]] = par[keep]
    return faces, uv, n_faces


#: How far a vertex on two or three faces may move from gmsh's node when
#: it is re-solved onto its faces, over the larger of the node's own
#: distance to them and the file's tolerance of the edge between them
#: (plus 1e-9 L): farther, the solve slid it along the edge.
SNAP_REACH = 2.0


def _snap_to_cad(cad, points, faces, uv, tolerances):
    """Put every vertex on its face(s): S(u, v) on one face, the common point
    of its faces on an edge or at a corner (gmsh's curve nodes are off by its
    tolerance). ``uv`` is updated in place.

    The common point is found by Newton with minimum-norm steps
    (:func:`solve_points`), which closes a crossing edge's gap by moving the
    node about that gap. Where the faces are tangent (the ONERA M6's
    trailing-edge faces, a fuselage's smooth sections) or the file leaves
    them a gap apart along the edge (its edge tolerance), no exact common
    point is near and the steps slide the node along the edge, as far as
    the whole span; slid nodes then merge with their neighbours. A node the
    solve carried farther than :data:`SNAP_REACH` times the larger of its
    distance to its faces and the edge's own OCCT tolerance (plus 1e-9 L)
    is put at the common point nearest gmsh's node instead
    (:func:`nearest_common_points`, within that reach): on its faces to the
    file's accuracy of that edge (``*_max_spread_over_edge_tolerance``
    reports it).
    """
    pts = points.copy()
    n_faces = (faces >= 0).sum(axis=1)
    one = np.flatnonzero(n_faces == 1)
    for f in np.unique(faces[one, 0]):
        sel = one[faces[one, 0] == f]
        pts[sel] = cad.faces[f].evaluate(uv[sel, 0])
    info = {}
    for k in (2, 3):
        many = np.flatnonzero(n_faces == k)
        if not len(many):
            continue
        fs, uv0, node = faces[many, :k], uv[many, :k].copy(), points[many]
        # Newton is quadratic here: solving far below the tolerance costs one
        # more iteration and leaves the vertices at round-off from every face.
        tol = 1e-4 * tolerances.absolute("intersection", cad.size)
        sol = solve_points(cad, fs, uv0, tol=tol, max_iter=tolerances.newton_max_iter)
        new_pts, new_uv, spread_ = sol.points.copy(), sol.uv.copy(), sol.residual.copy()
        # The edge's own accuracy (OCCT's tolerance, the largest over the
        # vertex's pairs of faces) and gmsh's node's distance to its faces.
        edge_tol = np.zeros(len(many))
        off = np.zeros(len(many))
        for a in range(k):
            for b in range(a + 1, k):
                edge_tol = np.maximum(edge_tol, cad.pair_tolerance(fs[:, a], fs[:, b]))
            for f in np.unique(fs[:, a]):
                sel = fs[:, a] == f
                off[sel] = np.maximum(off[sel], np.linalg.norm(cad.faces[f].evaluate(uv0[sel, a]) - node[sel],
                                                               axis=1))
        reach = SNAP_REACH * np.maximum(off, edge_tol) + 1e-9 * cad.size
        slid = np.flatnonzero(np.linalg.norm(new_pts - node, axis=1) > reach)
        if len(slid):
            near = nearest_common_points(cad, fs[slid], uv0[slid], node[slid], tol=tol, radius=reach[slid])
            new_pts[slid], new_uv[slid], spread_[slid] = near.points, near.uv, near.residual
        pts[many] = new_pts
        uv[many, :k] = new_uv
        name = "edge" if k == 2 else "corner"
        info.update({f"{name}_max_residual": float(spread_.max()),
                     f"{name}_max_spread_over_edge_tolerance": float((spread_ / np.maximum(edge_tol, 1e-300)).max()),
                     f"{name}_max_iterations": int(sol.iterations.max()),
                     f"{name}_kept_near_gmsh": int(len(slid)),
                     f"{name}_gap_before": float(np.linalg.norm(node - new_pts, axis=1).max())})
        if len(slid):
            log.info("mesh: %d %s vertices at the common point nearest gmsh's node (tangent faces or faces "
                     "the file leaves apart: the re-solve slid them along the edge)", len(slid), name)
    return pts, info


def _split_shared_chords(cad, tris, tri_face, faces, uv):
    """Split every edge that is interior to two faces' meshes.

    Where two faces meet at a sharp angle near a degenerate point (the
    fuselage tail and the symmetry plane), each face's mesh may join the
    same two seam vertices by a chord: the edge then has four triangles.
    Each face gets its own mid-vertex, at the chord's (u, v) mid-point on
    that face, so the grid is manifold again and every vertex is on the CAD.

    Returns the new triangles, their faces, and the (face, uv) of the added
    vertices (numbered after the existing ones, in order).
    """
    n0 = len(faces)
    new_face: list[int] = []
    new_uv: list[np.ndarray] = []

    def uv_on(v, f):
        if v >= n0:
            return new_uv[v - n0]
        return uv_on_face(faces, uv, f, np.array([v]))[0]

    for _ in range(5):
        e = np.sort(np.vstack([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
        owner = np.tile(np.arange(len(tris)), 3)
        uniq, inv, counts = np.unique(e, axis=0, return_inverse=True, return_counts=True)
        bad = np.flatnonzero(counts > 2)
        if not len(bad):
            break
        inv = inv.ravel()
        add, add_face, drop = [], [], []
        for b in bad:
            a, c = (int(x) for x in uniq[b])
            ts = owner[inv == b]
            for f in np.unique(tri_face[ts]):
                tf = ts[tri_face[ts] == f]
                if len(tf) != 2:
                    continue
                m = n0 + len(new_face)
                new_face.append(int(f))
                face = cad.faces[f]
                ends = unwrap_corners(face.wrap(np.array([uv_on(a, f), uv_on(c, f)]))[None], face.period)[0]
                new_uv.append(face.wrap(ends.mean(axis=0)[None])[0])
                for t in tf:
                    k = [int(v) for v in tris[t]]
                    # Replacing one end by the mid-vertex keeps the orientation.
                    add += [[m if v == c else v for v in k], [m if v == a else v for v in k]]
                    add_face += [f, f]
                    drop.append(t)
        keep = np.setdiff1d(np.arange(len(tris)), drop)
        tris = np.vstack([tris[keep], np.asarray(add, dtype=tris.dtype)])
        tri_face = np.concatenate([tri_face[keep], np.asarray(add_face, dtype=tri_face.dtype)])
    return tris, tri_face, np.asarray(new_face, dtype=np.int32), np.asarray(new_uv).reshape(-1, 2)


def _merge_coincident(points, faces, uv, tris, tri_face, radius: float):
    """Merge vertices closer than ``radius`` (a degenerate edge of the CAD,
    where gmsh puts a curve node on a model vertex): each cluster keeps its
    vertex with the most faces, takes the union of their faces (up to
    three), and the triangles collapsed by the merge are dropped.

    Returns
    -------
    points, faces, uv, tris, tri_face, n_merged
        With the vertices renumbered (kept ones in their order).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    if not len(pairs):
        return points, faces, uv, tris, tri_face, 0
    n = len(points)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    n_faces = (faces >= 0).sum(axis=1)
    # The representative of each cluster: the most faces, then the lowest index.
    order = np.lexsort((np.arange(n), -n_faces, label))
    first = np.r_[True, label[order][1:] != label[order][:-1]]
    rep_of_label = np.empty(label.max() + 1, dtype=np.int64)
    rep_of_label[label[order][first]] = order[first]
    rep = rep_of_label[label]
    faces, uv = faces.copy(), uv.copy()
    for v in np.flatnonzero(rep != np.arange(n)):
        r = rep[v]
        for f, fuv in zip(faces[v], uv[v]):
            free = np.flatnonzero(faces[r] < 0)
            if f >= 0 and f not in faces[r] and len(free):
                faces[r, free[0]], uv[r, free[0]] = f, fuv
    keep = rep == np.arange(n)
    new_index = np.cumsum(keep) - 1
    tris = new_index[rep[tris]]
    alive = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 2] != tris[:, 0])
    return points[keep], faces[keep], uv[keep], tris[alive], tri_face[alive], int((~keep).sum())


def _orient(cad, points, tris, tri_face, faces, uv):
    """Flip triangles whose normal opposes the face's outward normal."""
    flip = normal_signs(cad, points, tris, faces, uv, triangle_face=tri_face) < 0
    out = tris.copy()
    out[flip] = out[flip][:, ::-1]
    return out


def mesh_surface(cad, *, size: float | None = None, vertices: int | None = None,
                 edge_factor: float = 0.35, curvature: int | None = None, max_passes: int = 4,
                 face_sizes: dict | None = None, size_on=None, min_face_vertices: int = MIN_FACE_VERTICES,
                 cell_bounds: bool = True, tolerances: Tolerances = DEFAULT_TOLERANCES) -> SurfaceMesh:
    """Triangulate every face of ``cad`` with gmsh, association included.

    Sizing: with neither ``size`` nor ``vertices``, each face's element
    size is its own extent (bounding-box diagonal) / 30, so a small body in
    a large far field is resolved at its own scale; with ``size`` every face
    has H; with ``vertices`` H is the size that gives about N vertices,
    spread by area. In every case a face that would get fewer than about 80
    vertices (1.6 ``min_face_vertices``) is made finer (not below its extent / 400), ``size_on`` sets
    the size of the faces it names as given, no size puts curve nodes
    closer than 5 edge tolerances,
    and the size grows from each edge's finest face into its neighbours
    (a far field grades from the wing). The count is estimated before gmsh
    runs, and a grid that does not fit in memory is refused at once.

    Parameters
    ----------
    cad : CadModel
    size : float, optional
        Target element size H (model units) away from edges.
    vertices : int, optional
        Target vertex count N instead of a size: the size is adjusted over a
        few passes until the count is within 5 % (or ``max_passes`` runs out).
    edge_factor : float
        Size near every CAD edge (intersections, leading/trailing edges, tip)
        as a fraction of H.
    curvature : int, optional
        N, elements per 2 pi of the faces' curvature, from the exact
        surfaces (:mod:`cadadapt.grid.curvature`): each face's size is at
        most 2 pi / (N k), k exceeded on a tenth of its area (not below its
        size without it / :data:`CURVATURE_DIVISIONS`), and a curve its
        faces bend sharply across (a leading edge) is spaced at most that
        along a quarter of its length, out to 1.5 / k, then graded (not
        below its finest face's size / 8 nor 5 edge tolerances). Default:
        :data:`~cadadapt.grid.curvature.CURVATURE_ELEMENTS` (16) with the
        default sizes, 0 (off) with ``size`` or ``vertices``, where the
        bounds would bind on most faces (the coarse F6 at size 60: 5 times
        the vertices, 10 times the time); 0 turns it off. gmsh's
        ``Mesh.MeshSizeFromCurvature`` is never used (it stalled on the
        bundled F6: a curvature spike in the wing's last 0.01 mm before
        its trailing edge put whole curves at the smallest size).
    face_sizes : dict of int to float, optional
        Size at the corner points of given faces (gmsh point sizes; the
        interior follows by interpolation). ``size_on`` is the stronger form.
    size_on : mapping, optional
        Element size on named faces: keys a component name, a face list
        (``"4,5,6"``, ``"4-6"``), a face index or a sequence of indices
        (:func:`resolve_size_on`); values sizes in model units.
    min_face_vertices : int
        The floor of vertices per face (default 50): a face sized to fewer
        is made finer, and one left below it is named in a warning. 0 sizes
        by area alone (a wing in a far field then gets almost nothing).
    cell_bounds : bool
        Bound the spacing at thin faces (:data:`THIN_FACE_WIDTHS` mean
        widths), next to short curves
        (:data:`SHORT_CURVE_SEGMENTS`) and at narrow corners
        (:data:`CORNER_WIDTHS`), so that no triangle is far below 10
        degrees; a vertex count is met with them (the faces at H take what
        they leave). The faces ``size_on`` names keep their sizes (a sliver
        there is named in a warning). False sizes by H (and the floor)
        alone, as gmsh would.
    tolerances : Tolerances

    Returns
    -------
    SurfaceMesh
        Conforming across shared edges (one vertex per location), every
        vertex on its face(s) to about 1e-10 L. ``stats`` holds the sizes,
        the estimate, the vertices of each face and the faces below
        :data:`MIN_FACE_VERTICES` (also named in a warning).
    """
    if size is not None and vertices is not None:
        raise UserInputError("give --size or --vertices, not both")
    if size is not None and not (np.isfinite(size) and size > 0):
        raise UserInputError(f"--size must be a positive length, got {size}")
    if vertices is not None and not (int(vertices) >= 20):
        raise UserInputError(f"--vertices must be at least 20, got {vertices}")
    if vertices is not None:
        check_memory(int(vertices), "--vertices")
    overrides = resolve_size_on(cad, size_on)
    option = "--size" if size is not None else "--vertices" if vertices is not None else "the default sizes"
    if overrides:
        option += " with --size-on"
    t0 = time.perf_counter()
    # One thread: gmsh's parallel surface meshing gives a different grid
    # from run to run; the same input and options must give the same grid.
    with temporary_folder("cadadapt-mesh-") as tmp, gmsh_session(threads=1) as gmsh:
        brep = str(Path(tmp) / "model.brep")
        # The NURBS form cadadapt evaluates, sewn where the file is not.
        cad.write_brep(brep, tolerances=tolerances)
        gmsh.model.add("cadadapt")
        gmsh.model.occ.importShapes(brep)
        gmsh.model.occ.synchronize()
        mapping = _match_surfaces(gmsh, cad, 1e-9 * cad.size)
        smallest = _face_sizes(gmsh, mapping, face_sizes)
        geometry = _face_geometry(gmsh, cad, mapping)
        area = float(geometry.area.sum())

        default = size is None and vertices is None
        thin = (THIN_FACE_WIDTHS if default else THIN_FACE_WIDTHS_ASKED) if cell_bounds else 0.0

        def thin_faces(h):
            """Faces at their thin-face bound (a size or a count asked for:
            their curves are spaced by their local widths)."""
            if default or not cell_bounds:
                return []
            at = h <= THIN_FACE_WIDTHS_ASKED * geometry.width / edge_factor * (1 + 1e-12)
            return [f for f in np.flatnonzero(at).tolist() if f not in overrides]

        bend = None                      # (F,) the faces' curvature bounds
        bent: dict = {}                  # curve -> (spacing, distance held)

        def plan(h, relax=None):
            base = np.broadcast_to(np.asarray(h, dtype=float), (cad.n_faces,))
            return plan_face_sizes(geometry, base, edge_tolerance=cad.edge_tolerance, edge_factor=edge_factor,
                                   given=overrides, min_vertices=int(min_face_vertices), thin_faces=thin,
                                   relax=relax, bend=bend)

        min_size = MIN_SPACING_OVER_EDGE_TOLERANCE * cad.edge_tolerance
        if curvature is None:
            curvature = CURVATURE_ELEMENTS if default else 0
        if curvature:
            with stage("mesh", "sampling the faces' curvature"):
                bend, bent = _curvature_bounds(gmsh, cad, geometry, plan(size or geometry.extent
                                                                          / FACE_EXTENT_DIVISIONS),
                                               int(curvature), edge_factor, min_size)
            bend = np.where(np.isin(np.arange(cad.n_faces), list(overrides)), np.inf, bend)
            log.info("mesh: curvature (%d elements per 2 pi) bounds %d faces and %d curves", int(curvature),
                     int(np.isfinite(bend).sum()), len(bent))

        if default:
            estimate = estimate_vertices(geometry, plan(geometry.extent / FACE_EXTENT_DIVISIONS), edge_factor, bent)
        elif size is not None:
            estimate = estimate_vertices(geometry, plan(size), edge_factor, bent)
        else:
            estimate = int(vertices)
        log.info("mesh: about %s vertices expected (%s)", f"{estimate:,}", option)
        # Refused before gmsh meshes (a size too small for the memory).
        check_memory(estimate, option)
        gmsh.option.setNumber("Mesh.Algorithm", 6)
        gmsh.option.setNumber("Mesh.MaxNumThreads2D", 1)
        gmsh.option.setNumber("Mesh.RandomSeed", 1)
        # The bounds at short curves and narrow corners (at that floor).
        bound = min_size if cell_bounds else None
        target = int(vertices) if vertices is not None else None
        passes = []
        if default:
            h = plan(geometry.extent / FACE_EXTENT_DIVISIONS)
            t1 = time.perf_counter()
            n = _generate_faces(gmsh, mapping, geometry, h, edge_factor,
                                max(0.5 * edge_factor * float(h.min()), min_size), bound, overrides, bent=bent)
            passes.append({"size": float(h.max()), "vertices": n, "seconds": time.perf_counter() - t1})
            log.info("gmsh: per-face sizes %.4g to %.4g, %d vertices", h.min(), h.max(), n)
            # A face left below the floor at the 5-tolerance spacing bound (a
            # sliver a few tolerances wide) is meshed again down to 2.5.
            lowest = MIN_SPACING_OVER_EDGE_TOLERANCE * cad.edge_tolerance / edge_factor
            relax = [f for t, f in sorted(mapping.items()) if f not in overrides and h[f] <= lowest * (1 + 1e-12)
                     and len(gmsh.model.mesh.getNodes(2, t, includeBoundary=True)[0]) < min_face_vertices]
            if relax:
                h = plan(geometry.extent / FACE_EXTENT_DIVISIONS, relax)
                t1 = time.perf_counter()
                n = _generate_faces(gmsh, mapping, geometry, h, edge_factor,
                                    max(0.5 * edge_factor * float(h.min()), min_size), bound, overrides, bent=bent)
                passes.append({"size": float(h.max()), "vertices": n, "seconds": time.perf_counter() - t1})
                log.info("gmsh: faces %s below %d vertices at 5 edge tolerances, meshed again at 2.5: %d vertices",
                         ", ".join(map(str, sorted(relax))), min_face_vertices, n)
        else:
            calibrating = size is None
            if calibrating:
                # A cheap calibration pass at a coarse size, meshed as the
                # passes are (the per-face fields grade a curve's size into
                # its faces by distance, the uniform sizing extends it from
                # the boundary: 4x the vertices at one H, so a calibration
                # by the one and passes by the other never met the count:
                # F6 at 220,000 went 60k, 53k, 849k, 236k, 53k): the vertex
                # count scales as 1 / H^2, so one pass predicts the size.
                size = math.sqrt(2.0 * area / (math.sqrt(3.0) * 0.5 * max(target or 20000, 20) / 16.0))
            tried: list = []                     # (1 / H^2, vertices) of each pass

            def generate(size):
                """Mesh at base size H = ``size``; the vertex count and the
                faces at their own size (floor, thin, --size-on)."""
                h = plan(size)
                own = np.flatnonzero(h != size)
                if len(own) or cell_bounds or bent:
                    low = 0.5 * edge_factor * min(float(h.min()), smallest or math.inf)
                    n = _generate_faces(gmsh, mapping, geometry, h, edge_factor,
                                        max(low, min_size) if cell_bounds
                                        else max(low, min(min_size, edge_factor * float(h.min()))),
                                        bound, overrides, thin_faces(h), bent)
                else:
                    n = _generate(gmsh, size, edge_factor, smallest)
                return n, own, h

            best = None                          # (miss, H) of the closest pass
            for k in range((max_passes if target is not None else 1) + calibrating):
                t1 = time.perf_counter()
                n, own, h = generate(size)
                if calibrating and k == 0:
                    log.info("gmsh calibration: H = %.4g gives %d vertices", size, n)
                else:
                    passes.append({"size": size, "vertices": n, "seconds": time.perf_counter() - t1})
                    log.info("gmsh pass %d: H = %.4g, %d vertices (%d faces at their own size)", k + 1 - calibrating,
                             size, n, len(own))
                    if target is None or abs(n - target) <= 0.05 * target:
                        break
                    if best is None or abs(n - target) < best[0]:
                        best = (abs(n - target), size)
                # Only the faces at H follow H (as 1 / H^2) ...
                fixed = _interior_nodes(gmsh, mapping, own) if len(own) and not (calibrating and k == 0) else 0
                if target - fixed <= 0.1 * target:
                    # The floor of vertices per face (or the sizes given)
                    # needs more than the count asked: said, not hidden.
                    log.warning("mesh: the faces at their own size (the floor of %d vertices a face, --size-on) "
                                "hold %s of the %s vertices asked for: the grid has %s", min_face_vertices,
                                f"{fixed:,}", f"{target:,}", f"{n:,}")
                    break
                if not (calibrating and k == 0):
                    tried.append((size ** -2, n))
                x = size ** -2 * max(target - fixed, 1) / max(n - fixed, 1)
                if len(tried) >= 2:
                    # ... but the bounds at thin faces, short curves and
                    # corners add vertices on faces at H too (their edges,
                    # their grading): after two passes the count is taken
                    # as linear in 1 / H^2 through the last two.
                    (x0, n0), (x1, n1) = tried[-2], tried[-1]
                    if n1 != n0 and (n1 - n0) / (x1 - x0) > 0:
                        x = min(max(x1 + (target - n1) * (x1 - x0) / (n1 - n0), 0.25 * x1), 4.0 * x1)
                size = x ** -0.5
            else:
                if target is not None and best is not None and best[0] < abs(n - target):
                    # The passes ran out farther from the count than an
                    # earlier one: that one's grid, and said.
                    t1, size = time.perf_counter(), best[1]
                    n, _, h = generate(size)
                    passes.append({"size": size, "vertices": n, "seconds": time.perf_counter() - t1})
                if target is not None and abs(n - target) > 0.05 * target:
                    log.warning("mesh: %s vertices after %d passes, %s asked for (--vertices)", f"{n:,}",
                                max_passes, f"{target:,}")
        coords, tris, tri_face, node_idx, node_face, node_uv = _extract(gmsh, mapping)
    faces, uv, nfaces = _associate_nodes(len(coords), node_idx, node_face, node_uv)
    if np.any(faces[:, 0] < 0):
        raise RuntimeError(f"{int((faces[:, 0] < 0).sum())} gmsh nodes belong to no surface")
    if np.any(nfaces > SLOTS):
        log.warning("%d vertices lie on more than %d faces; they keep the first %d", int((nfaces > SLOTS).sum()),
                    SLOTS, SLOTS)
    tris, tri_face, add_face, add_uv = _split_shared_chords(cad, tris, tri_face, faces, uv)
    if len(add_face):
        k = len(add_face)
        faces = np.concatenate([faces, np.full((k, SLOTS), -1, dtype=np.int32)])
        uv = np.concatenate([uv, np.full((k, SLOTS, 2), np.nan)])
        faces[-k:, 0], uv[-k:, 0] = add_face, add_uv
        coords = np.vstack([coords, np.full((k, 3), np.nan)])   # set on the CAD next
        nfaces = np.concatenate([nfaces, np.ones(k, dtype=nfaces.dtype)])
    points, info = _snap_to_cad(cad, coords, faces, uv, tolerances)
    info["n_split_chords"] = int(len(add_face))
    # Vertices closer than the file's own edge tolerance are one point of the
    # CAD (gmsh puts several curve nodes on a degenerate edge, a sharp
    # trailing edge's tip): one vertex, or slivers below the CAD's accuracy.
    points, faces, uv, tris, tri_face, info["n_merged_vertices"] = _merge_coincident(
        points, faces, uv, tris, tri_face, max(tolerances.absolute("on_cad", cad.size), cad.edge_tolerance))
    if info["n_merged_vertices"]:
        log.info("mesh: %d vertices coincident with another (degenerate CAD edges) merged",
                 info["n_merged_vertices"])
    tris = _orient(cad, points, tris, tri_face, faces, uv)
    grid = SurfaceGrid.from_arrays(points, tris, *(a for k in range(SLOTS) for a in (faces[:, k], uv[:, k])))
    dev = cad_deviation(cad, grid)
    a = grid.association.faces
    per_face = np.bincount(a[a >= 0], minlength=cad.n_faces)
    few = np.flatnonzero(per_face < min_face_vertices)
    if len(few):
        log.warning("mesh: faces %s get fewer than %d vertices (%s); give them a size with --size-on %s=H",
                    ", ".join(map(str, few)), min_face_vertices, ", ".join(map(str, per_face[few])),
                    ",".join(map(str, few)))
    quality = cell_report(cad, grid, tri_face)
    if overrides:
        # The sizes given are kept, slivers or not: said, not overridden.
        angle = min_angles(grid)
        bad = np.flatnonzero((angle < SLIVER_DEG) & np.isin(tri_face, list(overrides)))
        if len(bad):
            names = sorted(set(int(f) for f in tri_face[bad]))
            log.warning("mesh: %d triangles below %g degrees (smallest %.2f) on faces %s, at the sizes --size-on "
                        "gives them (kept as given); a finer size there, or the default sizes, avoid them",
                        len(bad), SLIVER_DEG, float(angle[bad].min()), ", ".join(map(str, names)))
    stats = {
        "size": size, "curvature_elements": int(curvature), "face_sizes": [float(x) for x in h],
        "estimated_vertices": estimate,
        "vertices_per_face": per_face.tolist(), "faces_below_min_vertices": few.tolist(), "passes": passes, "n_vertices": len(points), "n_triangles": len(tris),
        "n_edge_vertices": int((grid.association.n_faces == 2).sum()),
        "n_corner_vertices": int((grid.association.n_faces == 3).sum()),
        "n_vertices_on_more_than_3_faces": int((nfaces > SLOTS).sum()), "max_cad_deviation": dev,
        "max_cad_deviation_over_L": dev / cad.size, "quality": quality, **info,
        "seconds": time.perf_counter() - t0,
    }
    log.info("mesh: %d vertices, %d triangles, max CAD deviation %.2e L, smallest angle %.2f deg, %.1f s",
             len(points), len(tris), dev / cad.size, stats["quality"]["min_angle_deg"], stats["seconds"])
    return SurfaceMesh(grid, tri_face.astype(np.int32), stats)


#: A triangle with an angle below this (degrees) is a sliver: the cells'
#: bound of issue 17, and the warning on faces sized by ``size_on``.
SLIVER_DEG = 10.0


def min_angles(grid) -> np.ndarray:
    """Smallest angle of every cell of ``grid`` (SurfaceGrid), degrees (M,),
    by VTK's measure."""
    from .cells import cell_measures, to_unstructured

    return cell_measures(to_unstructured(grid.points, grid.types, grid.cells), ("min_angle",))["min_angle"]


def cell_report(cad, grid, triangle_face) -> dict:
    """The cells' quality, by VTK's measure (not gmsh's): the smallest
    angle of every triangle, its minimum and 1st percentile, how many
    triangles have one below 20 and below 10 degrees, the worst triangle's
    face and centre, and the pairs of vertices closer than 1e-9 L.

    Parameters
    ----------
    cad : CadModel
    grid : SurfaceGrid
    triangle_face : (M,) int

    Returns
    -------
    dict
    """
    from scipy.spatial import cKDTree

    angle = min_angles(grid)
    worst = int(np.argmin(angle))
    return {
        "min_angle_deg": float(angle[worst]), "p01_min_angle_deg": float(np.percentile(angle, 1)),
        "n_below_20_deg": int((angle < 20.0).sum()), "n_below_10_deg": int((angle < 10.0).sum()),
        "worst_triangle": {"index": worst, "face": int(triangle_face[worst]),
                           "centre": grid.points[grid.triangles[worst]].mean(axis=0).tolist()},
        "n_coincident_vertex_pairs": int(len(cKDTree(grid.points).query_pairs(1e-9 * cad.size))),
    }


def cad_deviation(cad, grid) -> float:
    """Largest |S(u, v) - x| over every vertex of ``grid`` (SurfaceGrid) and
    each of its faces."""
    faces, uv = grid.association.faces, grid.association.uv
    worst = 0.0
    for slot in range(faces.shape[1]):
        for f in np.unique(faces[:, slot][faces[:, slot] >= 0]):
            sel = faces[:, slot] == f
            d = np.linalg.norm(cad.faces[f].evaluate(uv[sel, slot]) - grid.points[sel], axis=1)
            worst = max(worst, float(d.max()))
    return worst


@dataclass
class VolumeMesh:
    """A tetrahedral grid of the space around a half model and its wall.

    Attributes
    ----------
    points : (N, 3) float
    tets : (M, 4) int
    wall_triangles : (K, 3) int
        The boundary triangles on the body (indices into ``points``): the
        surface grid the volume was generated with.
    """

    points: np.ndarray
    tets: np.ndarray
    wall_triangles: np.ndarray

    def to_pyvista(self, with_wall: bool = True):
        """The volume as a pyvista grid (tets, then the wall triangles as
        2-D cells, as a gmsh file carries them); and the wall as a surface
        grid of its own vertices, with the volume node of each."""
        import pyvista as pv

        tri, tet = pv.CellType.TRIANGLE, pv.CellType.TETRA
        cells = {tet: self.tets, **({tri: self.wall_triangles} if with_wall else {})}
        volume = pv.UnstructuredGrid(cells, self.points)
        nodes, local = np.unique(self.wall_triangles, return_inverse=True)
        wall = pv.UnstructuredGrid({tri: local.reshape(-1, 3)}, self.points[nodes])
        return volume, wall, nodes


def mesh_volume(cad_path, *, body_size: float, far_size: float, grading: float | None = None,
                threads: int = 1) -> VolumeMesh:
    """Tetrahedra in a box around a half model (symmetry plane y = 0), by gmsh.

    The box spans 1.5 times the model in x, 1.3 times in y (from y = 0) and
    4 times in z; the cells grow from ``body_size`` on the body to
    ``far_size`` over ``grading`` (default: a third of the model's x extent).

    Parameters
    ----------
    cad_path : path
        STEP or IGES file of the model (gmsh reads it through its own OCCT).
    body_size, far_size : float
        Cell sizes on the body and away from it (model units).
    threads : int
        gmsh threads (1: the same grid on every run).
    """
    with gmsh_session(threads) as gmsh:
        occ = gmsh.model.occ
        body = occ.importShapes(str(cad_path))
        occ.synchronize()
        b = np.asarray(gmsh.model.getBoundingBox(-1, -1))
        lo, hi = b[:3], b[3:]
        ext = hi - lo
        box = occ.addBox(lo[0] - 0.25 * ext[0], 0.0, lo[2] - 1.5 * ext[2], 1.5 * ext[0], 1.3 * ext[1], 4.0 * ext[2])
        occ.cut([(3, box)], body)
        occ.synchronize()
        eps = 1e-3 * ext.max()
        wall = [t for _, t in gmsh.model.getEntities(2)
                if (np.asarray(gmsh.model.getBoundingBox(2, t))[:3] >= lo - eps).all()
                and (np.asarray(gmsh.model.getBoundingBox(2, t))[3:] <= hi + eps).all()]
        gmsh.option.setNumber("Mesh.MeshSizeMax", far_size)
        gmsh.option.setNumber("Mesh.MeshSizeMin", 0.1 * body_size)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
        if threads > 1:
            gmsh.option.setNumber("Mesh.Algorithm3D", 10)            # HXT, parallel
        f = gmsh.model.mesh.field
        f.add("Distance", 1)
        f.setNumbers(1, "SurfacesList", wall)
        f.setNumber(1, "Sampling", 60)
        f.add("Threshold", 2)
        f.setNumber(2, "InField", 1)
        f.setNumber(2, "SizeMin", body_size)
        f.setNumber(2, "SizeMax", far_size)
        f.setNumber(2, "DistMin", 0.0)
        f.setNumber(2, "DistMax", grading if grading is not None else ext[0] / 3)
        f.setAsBackgroundMesh(2)
        with stage("mesh", "gmsh meshing the volume"):
            gmsh.model.mesh.generate(3)
        tags, xyz, _ = gmsh.model.mesh.getNodes()
        index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
        index[tags.astype(np.int64)] = np.arange(len(tags))
        types, _, nodes = gmsh.model.mesh.getElements(3)
        tets = np.concatenate([index[np.asarray(n, dtype=np.int64)].reshape(-1, 4)
                               for t, n in zip(types, nodes) if t == 4])
        tris = []
        for s in wall:
            types, _, nodes = gmsh.model.mesh.getElements(2, s)
            tris += [index[np.asarray(n, dtype=np.int64)].reshape(-1, 3) for t, n in zip(types, nodes) if t == 2]
        return VolumeMesh(np.asarray(xyz, dtype=float).reshape(-1, 3), tets, np.concatenate(tris))
