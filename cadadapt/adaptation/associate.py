"""Point inversion: the face(s) and (u, v) of every grid vertex (section 2.3).

For each vertex P the parameters minimise ``|S(u, v) - P|^2`` (eq. 7). The
initial value decides robustness at kinks, sharp trailing edges and
collapsed poles, so seeding comes first:

* ``"kdtree"`` (default): a KD-tree over a dense sample of every face, drawn
  at the knot-span mid-values refined a few times (the paper's "raster of
  knot mid-values", made cheap by the tree), keeping only samples inside
  the trimmed face; the nearest samples give candidate faces and seeds;
* ``"polyhedron"``: the nearest control point of each face's control net,
  seeded at its Greville abscissae (the paper's control-polyhedron seed).

Then a vectorised Gauss-Newton / Levenberg-Marquardt on all (vertex,
candidate face) pairs of one face at once, bounded to the surface's
parameter range; candidates are kept only where the point-in-face test of
the CAD layer says the foot point is on the trimmed face, the trimming
measured as a length at the foot point (|Su|, |Sv|). A vertex on an edge or
at a corner gets all its faces (up to three): where the common point of the
faces nearest to it lies within its own accuracy (its distance, the edge's
OCCT tolerance, the grid's precision; :func:`_join_faces`). OCCT's projector
is the fallback for the few vertices no candidate explains.

:func:`component_distances` is the same machinery turned into a measure:
the fresh distance of points to the nearest trimmed face of each component,
which the validity check uses (:mod:`cadadapt.adaptation.check`).
"""

from __future__ import annotations

import logging
import time
import weakref
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..coerce import as_points
from ..errors import NotOnCadError
from ..cad.pairs import PointSolution, nearest_common_points
from ..grid.carrier import SLOTS
from ..cad.project import project_to_face
from ..tolerances import DEFAULT_TOLERANCES, Tolerances
from .slots import groups

log = logging.getLogger(__name__)

__all__ = ["Inversion", "invert_points", "project_to_face", "SeedTree", "component_distances", "coordinate_precision",
           "grid_accuracy"]


@dataclass
class Inversion:
    """The association of a set of points with the CAD.

    Attributes
    ----------
    faces : (N, 3) int32
        Faces of each point, slot by slot (-1 where none): one inside a
        face, two on an edge, three at a corner.
    uv : (N, 3, 2) float
        Parameters on them (NaN where no face).
    distances : (N, 3) float
        |S(u, v) - P| on each (inf where no face), model units.
    stats : dict
        Counts, worst distances, the vertices on no face, timings.
    """

    faces: np.ndarray
    uv: np.ndarray
    distances: np.ndarray
    stats: dict = field(default_factory=dict)

    @property
    def off_cad(self) -> np.ndarray:
        """Indices of the vertices on no face."""
        return np.flatnonzero(self.faces[:, 0] < 0)

    # The contract's names of the slots.
    cad_face = property(lambda self: self.faces[:, 0])
    cad_face2 = property(lambda self: self.faces[:, 1])
    cad_face3 = property(lambda self: self.faces[:, 2])
    cad_uv = property(lambda self: self.uv[:, 0])
    cad_uv2 = property(lambda self: self.uv[:, 1])
    cad_uv3 = property(lambda self: self.uv[:, 2])
    distance = property(lambda self: self.distances[:, 0])
    distance2 = property(lambda self: self.distances[:, 1])

    @property
    def association(self):
        """The result as the pipeline's :class:`~cadadapt.grid.carrier.Association`."""
        from ..grid.carrier import Association

        return Association.from_slots(self.faces, self.uv)


# ----------------------------------------------------------------------------
# Seeds
# ----------------------------------------------------------------------------

def _raster(face, per_span: int, min_per_dir: int) -> np.ndarray:
    """(u, v) samples at knot-span mid-values, refined ``per_span`` times."""
    def axis(knots, lo, hi):
        ks = np.unique(np.clip(knots, lo, hi))
        if len(ks) < 2:
            ks = np.array([lo, hi])
        t = (np.arange(per_span) + 0.5) / per_span
        pts = (ks[:-1, None] + t[None, :] * np.diff(ks)[:, None]).ravel()
        if len(pts) < min_per_dir:
            pts = lo + (np.arange(min_per_dir) + 0.5) / min_per_dir * (hi - lo)
        return np.concatenate([[lo], pts, [hi]])

    umin, umax, vmin, vmax = face.uv_bounds
    us, vs = axis(face.knots_u, umin, umax), axis(face.knots_v, vmin, vmax)
    uu, vv = np.meshgrid(us, vs, indexing="ij")
    return np.c_[uu.ravel(), vv.ravel()]


def _face_samples(face, grid_uv, n_u, keep):
    """KD-tree over a face's raster samples ``grid_uv`` (kept ones), and the
    samples' covering radius (half the largest cell diagonal)."""
    xyz = face.evaluate(grid_uv).reshape(n_u, -1, 3)
    step_u = np.linalg.norm(np.diff(xyz, axis=0), axis=2).max(initial=0.0)
    step_v = np.linalg.norm(np.diff(xyz, axis=1), axis=2).max(initial=0.0)
    return cKDTree(xyz.reshape(-1, 3)[keep]), 0.5 * float(np.hypot(step_u, step_v))


#: SeedTree.of's trees, per CAD model (weakly: gone with the model).
_SEED_TREES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


@dataclass
class SeedTree:
    """KD-trees over samples of every face (built once per CAD, reusable).

    Attributes
    ----------
    trees : list of cKDTree
        One per face, over the face's samples.
    uv : list of (m_f, 2) float
        The samples' parameters.
    boxes : (F, 2, 3) float
        Each face's bounding box.
    radius : (F,) float
        Covering radius of each face's samples: every point of the surface
        is within about this distance of a sample.
    rasters : list of ((k_f, 2) float, int, (k_f,) bool)
        Each face's whole raster, its count in u and which samples are kept
        (inside the trimmed face): what :meth:`deformed` re-evaluates.
    """

    trees: list
    uv: list
    boxes: np.ndarray
    radius: np.ndarray
    rasters: list

    @classmethod
    def build(cls, cad, per_span: int = 4, min_per_dir: int = 48, spacing: float = 5e-3) -> "SeedTree":
        trees, uvs, radius, rasters = [], [], [], []
        for f in cad.faces:
            # Samples at most ``spacing * L`` apart (a large plane next to a
            # finely sampled fuselage must still seed its own vertices).
            extent = np.linalg.norm(f.bbox[1] - f.bbox[0])
            grid_uv = _raster(f, per_span, max(min_per_dir, int(np.ceil(extent / (spacing * cad.size)))))
            n_u = len(np.unique(grid_uv[:, 0]))
            inside = f.contains(grid_uv, tol=1e-3 * max(f.uv_bounds[1] - f.uv_bounds[0], f.uv_bounds[3] - f.uv_bounds[2]),
                                exact=False)
            keep = inside if inside.any() else np.ones(len(grid_uv), dtype=bool)
            tree, r = _face_samples(f, grid_uv, n_u, keep)
            trees.append(tree)
            radius.append(r)
            uvs.append(grid_uv[keep])
            rasters.append((grid_uv, n_u, keep))
        return cls(trees, uvs, np.stack([f.bbox for f in cad.faces]), np.asarray(radius), rasters)

    @classmethod
    def of(cls, cad) -> "SeedTree":
        """:meth:`build` with the default sampling, once per model: kept
        with ``cad`` for as long as it lives (a model as read never changes;
        a deformed one is another model), so the association and every
        set-up on one CAD share it."""
        tree = _SEED_TREES.get(cad)
        if tree is None:
            tree = _SEED_TREES[cad] = cls.build(cad)
        return tree

    def deformed(self, dcad) -> "SeedTree":
        """The samples of ``dcad``, the CAD these were built on with some
        faces' poles moved (``dcad.deformed_faces``): only those faces are
        evaluated again, at the same (u, v)."""
        trees, radius = list(self.trees), self.radius.copy()
        for f in dcad.deformed_faces:
            grid_uv, n_u, keep = self.rasters[f]
            trees[f], radius[f] = _face_samples(dcad.faces[f], grid_uv, n_u, keep)
        return SeedTree(trees, self.uv, np.stack([f.bbox for f in dcad.faces]), radius, self.rasters)

    def candidates(self, points, margin, faces=None, return_distance: bool = False):
        """(point index, face, seed uv) for every face that may hold the point.

        A face is a candidate where its box (grown by ``margin``) holds the
        point and its nearest sample is within twice the samples' covering
        radius plus ``margin`` (farther, the surface cannot come within
        ``margin`` of the point); the seed is that nearest sample.

        Parameters
        ----------
        points : (N, 3) float
        margin : float or (F,) float
            Per face where an array.
        faces : iterable of int, optional
            Only these faces (default: all).
        return_distance : bool
            Also return each candidate's distance to its nearest sample.
        """
        margin = np.broadcast_to(np.asarray(margin, dtype=float), (len(self.trees),))
        pid, face, uv, dist = [], [], [], []
        for f in (range(len(self.trees)) if faces is None else faces):
            tree, fuv = self.trees[f], self.uv[f]
            lo, hi = self.boxes[f, 0] - margin[f], self.boxes[f, 1] + margin[f]
            # Coordinate by coordinate: np.all over the short axis of an
            # (N, 3) array is several times slower than three comparisons.
            sel = np.flatnonzero((points[:, 0] >= lo[0]) & (points[:, 0] <= hi[0]) & (points[:, 1] >= lo[1])
                                 & (points[:, 1] <= hi[1]) & (points[:, 2] >= lo[2]) & (points[:, 2] <= hi[2]))
            if len(sel):
                d, k = tree.query(points[sel], distance_upper_bound=2.0 * self.radius[f] + margin[f])
                ok = np.isfinite(d)
                pid.append(sel[ok])
                face.append(np.full(int(ok.sum()), f, dtype=np.int32))
                uv.append(fuv[k[ok]])
                dist.append(d[ok])
        if not pid:
            out = np.zeros(0, int), np.zeros(0, np.int32), np.zeros((0, 2))
            return out + (np.zeros(0),) if return_distance else out
        out = np.concatenate(pid), np.concatenate(face), np.vstack(uv)
        return out + (np.concatenate(dist),) if return_distance else out

    def nearest_distance(self, points) -> np.ndarray:
        """Distance of each point to the nearest sample of any face."""
        d = np.full(len(points), np.inf)
        for tree in self.trees:
            d = np.minimum(d, tree.query(points)[0])
        return d


def _greville(knots, degree):
    n = len(knots) - degree - 1
    return np.array([knots[i + 1:i + degree + 1].mean() for i in range(n)]) if degree else knots[:-1]


def _polyhedron_seeds(cad, points, faces):
    """Per (point, face): the Greville (u, v) of the face's nearest pole."""
    seeds = np.empty((len(points), 2))
    for f in np.unique(faces):
        sel = faces == f
        face = cad.faces[f]
        gu, gv = _greville(face.full_knots_u, face.degree[0]), _greville(face.full_knots_v, face.degree[1])
        nu, nv = face.n_poles
        _, k = cKDTree(face.poles.reshape(-1, 3)).query(points[sel])
        seeds[sel] = np.c_[gu[k // nv], gv[k % nv]]
    return seeds


# ----------------------------------------------------------------------------
# The input's accuracy
# ----------------------------------------------------------------------------

def coordinate_precision(points) -> np.ndarray:
    """(N,) how finely the grid's coordinates resolve a position: the
    rounding of float32 where every coordinate is a float32 value (STL,
    single-precision formats and meshers: about 6e-8 of the coordinate), of
    float64 otherwise (model units)."""
    points = np.asarray(points, dtype=float)
    single = bool(len(points)) and np.array_equal(points.astype(np.float32).astype(float), points)
    eps = 2.0 ** -24 if single else 2.0 ** -53
    return np.sqrt(3.0) * eps * np.abs(points).max(axis=1, initial=0.0)


def grid_accuracy(points, nearest, cap: float, normals=None) -> np.ndarray:
    """(N,) how far each vertex may be from the point of the CAD it stands
    for, as the grid itself shows (model units).

    The coordinates' precision (:func:`coordinate_precision`); where the
    vertices sit off the CAD at the level of float32 rounding although the
    file holds doubles (a mesher computing in float32, a unit conversion
    after it), a few float32 steps of each vertex's coordinates (that noise
    goes along the surface as much as across it, and with each coordinate's
    size, so the distance across alone would under-state it); and at least
    three times the grid's median distance from the CAD. Never above ``cap``.

    Parameters
    ----------
    points : (N, 3) float
    nearest : (N,) float
        Each vertex's distance to its nearest face (inf where none).
    cap : float
    normals : (N, 3) float, optional
        The unit normal at each vertex's foot point: float32 noise across
        the surface is then compared with what rounding each coordinate
        gives across it (a wing's normal is mostly along its thinnest
        coordinate); without them, with the largest coordinate.
    """
    points = np.asarray(points, dtype=float)
    prec = coordinate_precision(points)
    seen = np.isfinite(nearest)
    if not seen.any():
        return np.minimum(prec, cap)
    size = np.abs(points).max(axis=1, initial=0.0)
    across = size if normals is None else np.linalg.norm(np.nan_to_num(normals) * points, axis=1)
    step = 2.0 ** -24 * np.maximum(across, 1e-300)
    if float(np.median(nearest[seen] / step[seen])) >= 0.05:
        prec = np.maximum(prec, np.sqrt(3.0) * 2.0 ** -21 * size)
    typical = 3.0 * float(np.median(nearest[seen]))
    return np.minimum(np.maximum(prec, typical), cap)


def _metric(face, uv, normal: bool = False):
    """(m, 2) |Su|, |Sv| at each (u, v): lengths per unit of each parameter
    (and the (m, 3) unit normals with ``normal``)."""
    _, su, sv = face.evaluate(uv, 1)
    metric = np.c_[np.linalg.norm(su, axis=1), np.linalg.norm(sv, axis=1)]
    if not normal:
        return metric
    n = np.cross(su, sv)
    return metric, n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


# ----------------------------------------------------------------------------
# The whole inversion
# ----------------------------------------------------------------------------

def invert_points(cad, points, *, tolerances: Tolerances = DEFAULT_TOLERANCES, seeds: str = "kdtree",
                  seed_tree: SeedTree | None = None, refuse: bool = True) -> Inversion:
    """Associate points with the CAD: face(s) and (u, v) of every point.

    A point is on a face when its foot point there is within the
    association tolerance (or twice the face's edge tolerance, if larger)
    and inside the trimmed face, the trimming measured as a length at the
    foot point (|Su|, |Sv|) with a band of twice the association tolerance.
    A point is on the edge of two faces (or at the corner of three) when
    the common point of those faces nearest to it is within its *own*
    accuracy of it: twice its distance to the faces, plus their edge's OCCT
    tolerance, plus the grid's precision (float32 coordinates, the grid's
    typical distance from the CAD), plus 1e-9 L; the common point lies on
    the trimmed faces to the same band. Such a point gets all its faces,
    with (u, v) of the common point where the faces meet (to 1e-14 L), of
    its foot point on each where the file leaves them apart.

    Parameters
    ----------
    cad : CadModel
    points : (N, 3) float
    tolerances : Tolerances
        ``association`` (relative to L): how far a point may be from its
        face. ``off_cad_fraction``: the largest fraction of points allowed
        on no face.
    seeds : {"kdtree", "polyhedron"}
    seed_tree : SeedTree, optional
        Reuse the samples of an earlier call on the same CAD.
    refuse : bool
        Raise :class:`NotOnCadError` when too many points are on no face.

    Returns
    -------
    Inversion
    """
    t0 = time.perf_counter()
    points = as_points(points)
    n = len(points)
    L = cad.size
    tol = tolerances.absolute("association", L)
    floor = 1e-9 * L
    own_tol = cad.pair_tolerance(np.arange(cad.n_faces), np.arange(cad.n_faces))
    tol_face = np.maximum(tol, 2.0 * own_tol)                      # (F,) how far a point may be from a face
    tree = seed_tree or SeedTree.of(cad)
    t_seed = time.perf_counter()
    pid, cf, cuv = tree.candidates(points, margin=max(float(tol_face.max()), floor))
    if seeds == "polyhedron":
        cuv = _polyhedron_seeds(cad, points[pid], cf)
    elif seeds != "kdtree":
        raise ValueError(f"seeds must be 'kdtree' or 'polyhedron', got {seeds!r}")
    t_newton = time.perf_counter()
    prec = coordinate_precision(points)
    uv = np.empty_like(cuv)
    dist = np.empty(len(pid))
    metric = np.empty((len(pid), 2))
    normal = np.empty((len(pid), 3))
    for f in np.unique(cf):
        sel = np.flatnonzero(cf == f)
        face = cad.faces[f]
        uv[sel], dist[sel] = project_to_face(face, points[pid[sel]], cuv[sel], max_iter=tolerances.newton_max_iter,
                                             tol_dist=1e-15 * L, retry_within=tol_face[f])
        metric[sel], normal[sel] = _metric(face, uv[sel], normal=True)
    near = dist <= tol_face[cf]
    valid = np.zeros(len(pid), dtype=bool)
    # On the trimmed face to twice the association tolerance, at the foot
    # point's own scale (a face's (u, v) per length varies across it).
    for f in np.unique(cf[near]):
        sel = np.flatnonzero(near & (cf == f))
        band = 2.0 * tol + own_tol[f] + 2.0 * prec[pid[sel]]
        valid[sel] = cad.faces[f].contains(uv[sel], tol=band, metric=metric[sel])
    # The grid's own accuracy: its coordinates' precision, float32 noise,
    # its typical distance from the CAD.
    order = np.flatnonzero(valid)[np.lexsort((dist[valid], pid[valid]))]
    head = order[np.r_[True, pid[order][1:] != pid[order][:-1]]] if len(order) else order
    nearest = np.full(n, np.inf)
    nearest[pid[head]] = dist[head]
    foot_normal = np.full((n, 3), np.nan)
    foot_normal[pid[head]] = normal[head]
    accuracy = grid_accuracy(points, nearest, tol, foot_normal)
    # Prefer a face whose trimming holds the foot point to the point's own
    # accuracy: near an edge the foot on the neighbour may be inside the loose
    # band yet a little closer (a tangent seam, a noisy vertex).
    tight = np.zeros(len(pid), dtype=bool)
    for f in np.unique(cf[valid]):
        sel = np.flatnonzero(valid & (cf == f))
        band = 2.0 * dist[sel] + own_tol[f] + 2.0 * accuracy[pid[sel]] + floor
        tight[sel] = cad.faces[f].contains(uv[sel], tol=band, metric=metric[sel], exact=False)
    t_pick = time.perf_counter()
    result, others = _pick(n, pid[valid], cf[valid], uv[valid], dist[valid], tight[valid])
    n_fallback = 0
    missing = np.flatnonzero(result.faces[:, 0] < 0)
    if len(missing):
        # OCCT's projector on the candidate faces of the points no candidate
        # explained (rare: a seed far off on a strongly curved face).
        n_fallback = _occt_fallback(cad, points, missing, pid, cf, tol_face, 2.0 * tol + own_tol, prec, result)
    counts = _join_faces(cad, points, result, others, accuracy, tolerances)
    off = result.off_cad
    off_nearest = _nearest_untrimmed(n, off, pid, dist, tree, points)
    first = result.faces[:, 0] >= 0
    result.stats = {
        "n_vertices": n,
        "n_on_two_faces": int(((result.faces >= 0).sum(axis=1) == 2).sum()),
        "n_on_three_faces": int(((result.faces >= 0).sum(axis=1) == 3).sum()),
        "n_off_cad": int(len(off)),
        "off_cad_vertices": off[:100].tolist(),
        "max_distance": float(result.distance[first].max(initial=0.0)),
        "max_distance_over_L": float(result.distance[first].max(initial=0.0)) / L,
        "off_cad_nearest_distance_over_L": off_nearest / L,
        "grid_accuracy_over_L": float(np.median(accuracy)) / L if n else 0.0,
        "grid_precision": "float32" if n and prec.max() > 2.0 ** -30 * np.abs(points).max() else "float64",
        "n_occt_fallback": n_fallback,
        "n_candidates": int(len(pid)),
        "tolerance": tol,
        **counts,
        "timings_s": {"seed_tree": t_seed - t0, "seed": t_newton - t_seed, "newton": t_pick - t_newton,
                      "total": time.perf_counter() - t0},
    }
    if refuse and len(off) > tolerances.off_cad_fraction * n:
        from .mismatch import units_hint

        hint = units_hint(cad, points, tolerances, seed_tree=tree)
        raise NotOnCadError(
            f"{len(off)} of {n} vertices ({100.0 * len(off) / n:.2g} %) are farther than "
            f"{tolerances.association:.1e} L from every face (the nearest of them "
            f"{result.stats['off_cad_nearest_distance_over_L']:.2e} L away): "
            + (f"in other units than the CAD? {hint}" if hint else
               "is this grid of this CAD, in the same units and position?"))
    if len(off):
        log.warning("%d of %d vertices are on no face (listed in the report)", len(off), n)
    return result


def _nearest_untrimmed(n, off, pid, dist, tree, points) -> float:
    """The smallest distance of the vertices on no face to any candidate
    face's surface (trimming ignored), else to the nearest sample."""
    if not len(off):
        return 0.0
    best = np.full(n, np.inf)
    np.minimum.at(best, pid, dist)
    d = best[off]
    d = np.where(np.isfinite(d), d, tree.nearest_distance(points[off]))
    return float(d.min())


def _pick(n, pid, face, uv, dist, tight):
    """Per point, its valid candidate faces ordered: those whose trimming
    holds the foot to the point's accuracy first, then by distance. The
    first fills slot 0; the others are the candidates for an edge or a
    corner (checked by :func:`_join_faces`).

    Returns
    -------
    Inversion
        Slot 0 only.
    others : tuple of arrays
        (point, face, uv, distance) of the other candidates.
    """
    faces = np.full((n, SLOTS), -1, dtype=np.int32)
    uvs = np.full((n, SLOTS, 2), np.nan)
    d = np.full((n, SLOTS), np.inf)
    order = np.lexsort((dist, ~tight, pid))
    pid, face, uv, dist = pid[order], face[order], uv[order], dist[order]
    first = np.r_[True, pid[1:] != pid[:-1]] if len(pid) else np.zeros(0, dtype=bool)
    faces[pid[first], 0], uvs[pid[first], 0], d[pid[first], 0] = face[first], uv[first], dist[first]
    rest = ~first
    return Inversion(faces, uvs, d), (pid[rest], face[rest], uv[rest], dist[rest])


def _occt_fallback(cad, points, missing, pid, cf, tol_face, band, prec, result) -> int:
    found = 0
    cand = {}
    for p, f in zip(pid.tolist(), cf.tolist()):
        cand.setdefault(p, []).append(f)
    for p in missing.tolist():
        best = []
        for f in cand.get(p, []):
            face = cad.faces[f]
            d, uv = face.project_occt(points[p:p + 1])
            if d[0] <= tol_face[f] and face.contains(uv, tol=band[f] + 2.0 * prec[p], metric=_metric(face, uv))[0]:
                best.append((d[0], f, uv[0]))
        best.sort(key=lambda t: t[0])
        if best:
            found += 1
            result.distances[p, 0], result.faces[p, 0], result.uv[p, 0] = best[0]
    return found


def _join_faces(cad, points, result, others, accuracy, tolerances) -> dict:
    """Give a point its other candidate faces only where it is on their edge
    (or corner) with its first face, with the common point's parameters.

    The common point Q of the faces nearest to the point P is found from the
    foot points (:func:`~cadadapt.cad.pairs.nearest_common_points`, k = 2
    or 3). P is on the edge when Q is within P's own accuracy of it: twice
    P's distance to the nearest of them, plus twice the edge's OCCT tolerance (each
    face's boundary is within it of the edge), plus twice the grid's
    accuracy, plus 1e-9 L; the faces meet at Q to the same band (a file
    whose faces are apart at the edge: Q is then the mid-point of their
    nearest points); and Q is on every trimmed face to that band. A point
    merely near another face (a tangent seam's neighbour beyond the seam,
    the other side of a thin trailing edge) has no common point near it and
    keeps its one face. Of several edges, the two whose Q is nearest make a
    corner if the three faces have a common point within the band (else the
    nearer edge stays).

    Where the faces meet (to 1e-14 L) and the file's tolerance of their edge
    is within the vertex's own accuracy (1e-9 L at least), the point gets
    Q's parameters on each; elsewhere (the file leaves the faces apart by
    more), its foot point on each (each slot's point as close to the vertex
    as that face allows).

    Returns
    -------
    dict
        ``n_edge_candidates``, ``n_edges_joined``, ``n_corners_joined``,
        ``n_joined_apart`` (edges or corners whose faces the file leaves apart).
    """
    L = cad.size
    floor = 1e-9 * L
    target = 1e-4 * tolerances.absolute("intersection", L)
    opid, oface, ouv, odist = others

    def test(idx, fs, uvs, ds):
        """Points ``idx`` on faces ``fs`` (m, k) from feet ``uvs``: which are on them."""
        k = fs.shape[1]
        e = np.zeros(len(idx))
        for a in range(k):
            for b in range(a + 1, k):
                e = np.maximum(e, cad.pair_tolerance(fs[:, a], fs[:, b]))
        e = 2.0 * e
        acc = 2.0 * accuracy[idx] + floor
        # The point's own distance: to its nearest face (a far candidate must
        # not widen the band it is tested with).
        band = 2.0 * ds.min(axis=1) + e + acc
        sol = nearest_common_points(cad, fs, uvs, points[idx], tol=target, radius=band)
        q = np.linalg.norm(sol.points - points[idx], axis=1)
        ok = (q <= band) & (sol.residual <= e + acc)
        for j in range(k):
            for f in np.unique(fs[ok, j]):
                sel = np.flatnonzero(ok & (fs[:, j] == f))
                face = cad.faces[f]
                # Undecided within the polygon's chord error counts as on the
                # face: Q is then at the face's boundary, as an edge point is
                # (OCCT's classifier samples the loops too, no finer).
                ok[sel] = face.contains(sol.uv[sel, j], tol=e[sel] + acc[sel], metric=_metric(face, sol.uv[sel, j]),
                                        exact=False)
        return ok, q, sol

    faces, uv, d = result.faces, result.uv, result.distances
    keep = faces[opid, 0] >= 0
    opid, oface, ouv, odist = opid[keep], oface[keep], ouv[keep], odist[keep]
    ok, q, sol2 = test(opid, np.c_[faces[opid, 0], oface], np.stack([uv[opid, 0], ouv], axis=1),
                       np.c_[d[opid, 0], odist])
    # The accepted edges of each point, nearest common point first.
    acc_idx = np.flatnonzero(ok)
    acc_idx = acc_idx[np.lexsort((q[acc_idx], opid[acc_idx]))]
    pts_of = opid[acc_idx]
    start = np.r_[True, pts_of[1:] != pts_of[:-1]] if len(pts_of) else np.zeros(0, dtype=bool)
    rank = np.arange(len(pts_of)) - np.maximum.accumulate(np.where(start, np.arange(len(pts_of)), 0))
    best = acc_idx[rank == 0]                          # one per point with an edge
    second = acc_idx[rank == 1]                        # a second edge: maybe a corner
    new_faces = np.full_like(faces, -1)
    new_uv = np.full_like(uv, np.nan)
    new_d = np.full_like(d, np.inf)
    new_faces[:, 0], new_uv[:, 0], new_d[:, 0] = faces[:, 0], uv[:, 0], d[:, 0]

    def put(idx, fs, sol, feet, feet_d):
        """Points ``idx`` on faces ``fs``: Q's parameters where the faces
        meet, the foot points (again from Q's, the first projection may
        have stopped in another local minimum) where they stay apart."""
        # Q where the faces meet there and the file says they do to the
        # vertex's own accuracy; where the file allows them a wider gap the
        # point where the untrimmed surfaces happen to cross is no nearer the
        # vertex's true place than its foot point on each face.
        e = np.zeros(len(idx))
        for a in range(fs.shape[1]):
            for b in range(a + 1, fs.shape[1]):
                e = np.maximum(e, cad.pair_tolerance(fs[:, a], fs[:, b]))
        met = sol.converged & (e <= np.maximum(accuracy[idx], floor))
        for j in range(fs.shape[1]):
            new_faces[idx, j] = fs[:, j]
            new_uv[idx, j] = np.where(met[:, None], sol.uv[:, j], feet[:, j])
            for f in np.unique(fs[~met, j]):
                sel = np.flatnonzero(~met & (fs[:, j] == f))
                fuv, fd = project_to_face(cad.faces[f], points[idx[sel]], sol.uv[sel, j], tol_dist=1e-15 * L)
                better = fd < feet_d[sel, j]
                new_uv[idx[sel[better]], j] = fuv[better]
        return int((~met).sum())

    n_corners = 0
    apart = 0
    corner_pts = np.zeros(0, dtype=int)
    if len(second):
        # Corners: of the point's first face and the faces of its accepted
        # edges (the four nearest), every three; the three whose common
        # point is nearest the point win (at a corner of more than three
        # faces, a degenerate trailing-edge tip, the model's vertices of
        # different triples may lie apart by the edge tolerance).
        from itertools import combinations

        rows, trip = [], []
        for p in np.unique(opid[second]).tolist():
            mine = acc_idx[pts_of == p][:3]
            cands = [(int(faces[p, 0]), uv[p, 0], d[p, 0])] + [(int(oface[c]), ouv[c], odist[c]) for c in mine]
            for combo in combinations(range(len(cands)), 3):
                rows.append(p)
                trip.append([cands[c] for c in combo])
        cp = np.asarray(rows)
        fs3 = np.array([[t[0] for t in tr] for tr in trip], dtype=np.int64)
        uv3 = np.array([[t[1] for t in tr] for tr in trip], dtype=float)
        d3 = np.array([[t[2] for t in tr] for tr in trip], dtype=float)
        ok3, q3, sol3 = test(cp, fs3, uv3, d3)
        sel = np.flatnonzero(ok3)
        sel = sel[np.lexsort((q3[sel], cp[sel]))]
        sel = sel[np.r_[True, cp[sel][1:] != cp[sel][:-1]]] if len(sel) else sel
        corner_pts = cp[sel]
        n_corners = int(len(sel))
        apart += put(corner_pts, fs3[sel], PointSolution(sol3.uv[sel], sol3.points[sel], sol3.residual[sel],
                                                          sol3.iterations[sel], [], target), uv3[sel], d3[sel])
    edge = best[~np.isin(opid[best], corner_pts)]
    ep = opid[edge]
    sol_e = PointSolution(sol2.uv[edge], sol2.points[edge], sol2.residual[edge], sol2.iterations[edge], [], target)
    apart += put(ep, np.c_[faces[ep, 0], oface[edge]], sol_e, np.stack([uv[ep, 0], ouv[edge]], axis=1),
                 np.c_[d[ep, 0], odist[edge]])
    # Distances of each slot's point from the vertex (what the slot holds).
    for slot in range(1, faces.shape[1]):
        for f in np.unique(new_faces[:, slot][new_faces[:, slot] >= 0]):
            sel = np.flatnonzero(new_faces[:, slot] == f)
            new_d[sel, slot] = np.linalg.norm(cad.faces[f].evaluate(new_uv[sel, slot]) - points[sel], axis=1)
    joined = np.flatnonzero(new_faces[:, 1] >= 0)
    for f in np.unique(new_faces[joined, 0]):
        sel = joined[new_faces[joined, 0] == f]
        new_d[sel, 0] = np.linalg.norm(cad.faces[f].evaluate(new_uv[sel, 0]) - points[sel], axis=1)
    result.faces, result.uv, result.distances = new_faces, new_uv, new_d
    return {"n_edge_candidates": int(len(np.unique(opid))), "n_edges_joined": int(len(edge)),
            "n_corners_joined": n_corners, "n_joined_apart": apart}


def component_distances(cad, points, tree: SeedTree, components, member, band, *, seeds=None, witness=None,
                        accept=None, trimmed=None, beyond=None, tolerances: Tolerances = DEFAULT_TOLERANCES):
    """Fresh distance of each point to each of its components: the nearest
    trimmed face of the component, found without any (u, v) the point carries.

    For each component, the faces whose samples come near a member point
    (:meth:`SeedTree.candidates`) are projected onto from their nearest
    sample (:func:`project_to_face`); a foot counts where the trimmed face
    holds it to ``band`` (a length at the foot point's metric; polygon test,
    the undecided counting as inside); the smallest distance wins. This is
    the measure the validity check trusts: a vertex that an association left
    on one side of a junction is still measured against the other.

    The band decides which faces a point may be on, not how far it is from
    them: on a face whose trimming stands (``trimmed``), a foot outside the
    trimming (exactly: OCCT's classifier near the loops) is no point of the
    face, and the distance is to the face's boundary instead
    (:meth:`~cadadapt.cad.model.Face.trimmed_distance`): a vertex moved off a
    sharp edge along the other face's normal has its foot on the first
    face's extension, as near as the move is small (2e-17 L for a move of
    1e-8 L at a 90-degree edge), and is that far off the face's edge.

    Parameters
    ----------
    cad : CadModel
        The CAD to measure against (deformed or not; ``tree`` its samples).
    points : (N, 3) float
    tree : SeedTree
    components : sequence of list of int
        The faces of each component.
    member : (N, C) bool
        Which components each point is measured against.
    band : (F,) float
        Per face, how far outside its trimming a foot may be (model units):
        wider on faces whose trimming a deformation made stale (the moving
        junction's).
    seeds : (face, uv), optional
        (N, C) int and (N, C, 2) float: an earlier call's nearest faces and
        foot points (the input's, on the undeformed CAD), which seed the
        projection onto those faces instead of the nearest sample (fewer
        iterations; the faces measured are still every candidate's).
    witness : (faces, uv) or (faces, uv, derivatives), optional
        (N, K) int and (N, K, 2) float: points the caller holds on some
        faces (an association's slots). Where a slot's face is of the
        component and its (u, v) inside that trimmed face (to ``band``),
        |P - S(u, v)| bounds the distance from above: it is taken without a
        projection where it is at most ``accept``; elsewhere the fresh
        measure runs and the smaller stands. A witness can only show a point
        on its component, never hide that it is off: a component the slots
        do not name, or name with a point too far, is measured afresh.
        ``derivatives`` (3, N, K, 3): S, Su, Sv of the slots on ``cad``,
        when the caller evaluated them
        (:func:`~cadadapt.adaptation.slots.slot_derivatives`).
    accept : (N, C) float, optional
        Where a witness is at most this, it stands without the fresh
        measure, which could lower the distance by up to as much. Default
        0: only a witness that puts the point exactly on S(u, v) stands
        alone. An association's (u, v) need not be the vertex's foot point
        (where two faces meet at a shallow angle, their common point that
        :func:`~cadadapt.adaptation.setup.settle_edges` gives an edge vertex
        may lie along the edge from it: 7.7e-6 L at the ONERA M6's wing tip,
        whose foot point is 3e-11 L away), so taking every witness would
        state the input's distance as that far off; the check then counts
        a measure that high as the input's own and allows as much.
    trimmed : (F,) bool, optional
        The faces whose trimming stands (default all); on the others a foot
        within ``band`` of the trimming counts where it falls.
    beyond : (N,) float, optional
        How far from each point a component is of no interest: faces whose
        samples show them farther than this (beyond their covering radius,
        and band where their trimming does not stand) are not projected
        onto, so a component that far off comes out inf, or at some
        distance above ``beyond`` (which of its faces is then nearest is not
        known). Default: every distance exact.

    Returns
    -------
    distance : (N, C) float
        NaN where not a member; inf where no face of the component holds a
        foot point.
    face : (N, C) int
        The nearest face (-1 where none).
    uv : (N, C, 2) float
        The foot point on it (NaN where none).
    """
    points = as_points(points)
    n, c = member.shape
    L = cad.size
    dist = np.full((n, c), np.nan)
    nearest = np.full((n, c), -1, dtype=np.int64)
    foot = np.full((n, c, 2), np.nan)
    band = np.asarray(band, dtype=float)
    trimmed = np.ones(cad.n_faces, dtype=bool) if trimmed is None else np.asarray(trimmed, dtype=bool)
    # Near a loop, the boundary's distance stands without OCCT's classifier
    # where it exceeds the foot's by no more than this.
    slack = 0.1 * tolerances.absolute("on_cad", L)
    for k, comp_faces in enumerate(components):
        idx = np.flatnonzero(member[:, k])
        if not len(idx):
            continue
        w_d, w_face, w_uv = _witness(cad, points, idx, comp_faces, witness, band, trimmed, slack)
        if witness is not None:
            ok = np.isfinite(w_d) & (w_d <= (0.0 if accept is None else accept[idx, k]))
            dist[idx[ok], k], nearest[idx[ok], k], foot[idx[ok], k] = w_d[ok], w_face[ok], w_uv[ok]
            idx, w_d, w_face, w_uv = idx[~ok], w_d[~ok], w_face[~ok], w_uv[~ok]
            if not len(idx):
                continue
        pid, cf, cuv, dsample = tree.candidates(points[idx], margin=band, faces=comp_faces, return_distance=True)
        if beyond is not None:
            # The same bound as for the faces below that cannot be nearer
            # (a face's points are within twice the covering radius of its
            # nearest sample); no band on a face whose trimming stands, where
            # a foot beyond it is measured to the boundary, never nearer.
            near = dsample - 2.0 * tree.radius[cf] <= beyond[idx[pid]] + np.where(trimmed[cf], slack, band[cf])
            pid, cf, cuv, dsample = pid[near], cf[near], cuv[near], dsample[near]
        # First the most likely face of each point (the earlier call's, else
        # the one with the nearest sample); then only the faces that can be
        # nearer: the surface is within twice the samples' covering radius
        # of its nearest sample, so a face whose nearest sample is farther
        # than that beyond the distance found cannot hold a nearer point.
        likely = np.zeros(len(pid), dtype=bool)
        if seeds is not None:
            again = seeds[0][idx[pid], k] == cf
            cuv[again] = seeds[1][idx[pid[again]], k]
            likely = again.copy()
        order = np.lexsort((dsample, ~likely, pid))
        head = order[np.r_[True, pid[order][1:] != pid[order][:-1]]] if len(pid) else order
        d = np.full(len(pid), np.inf)
        fuv = np.full((len(pid), 2), np.nan)
        done = np.zeros(len(pid), dtype=bool)

        def measure(which):
            for f, g in groups(cf[which]):
                sel = which[g]
                face = cad.faces[f]
                fuv[sel], fd = project_to_face(face, points[idx[pid[sel]]], cuv[sel],
                                               max_iter=tolerances.newton_max_iter, tol_dist=1e-15 * L,
                                               retry_within=band[f])
                if beyond is not None:
                    # A foot this far off the surface is as far off the
                    # trimmed face: its trimming need not be asked.
                    far = fd > beyond[idx[pid[sel]]] + band[f]
                    d[sel[far]] = np.inf
                    sel, fd = sel[~far], fd[~far]
                d[sel] = _on_face(face, points[idx[pid[sel]]], fuv[sel], fd, _metric(face, fuv[sel]), band[f],
                                  trimmed[f], slack)
            done[which] = True

        measure(head)
        found = np.full(len(idx), np.inf)
        found[pid[head]] = d[head]
        rest = np.flatnonzero(~done & (dsample - 2.0 * tree.radius[cf] <= found[pid] + band[cf]))
        measure(rest)
        order = np.lexsort((d, pid))
        first = order[np.r_[True, pid[order][1:] != pid[order][:-1]]] if len(pid) else order
        first = first[np.isfinite(d[first])]
        dist[idx, k], nearest[idx, k], foot[idx, k] = w_d, w_face, w_uv
        better = d[first] < w_d[pid[first]]
        first = first[better]
        dist[idx[pid[first]], k] = d[first]
        nearest[idx[pid[first]], k] = cf[first]
        foot[idx[pid[first]], k] = fuv[first]
    return dist, nearest, foot


def _on_face(face, points, uv, d, metric, band: float, trimmed: bool, slack: float) -> np.ndarray:
    """Distances ``d`` = |P - S(u, v)| of ``points`` whose (u, v) the face
    holds to ``band`` (inf for the others); on a face whose trimming stands
    (``trimmed``), a (u, v) beyond its exact trimming measured to the face's
    boundary instead (:meth:`~cadadapt.cad.model.Face.trimmed_distance`)."""
    inside = face.contains(uv, tol=band, metric=metric, exact=False)
    d = np.array(d, dtype=float)
    if trimmed and inside.any():
        d[inside] = face.trimmed_distance(points[inside], uv[inside], d[inside], slack, metric[inside])
    return np.where(inside, d, np.inf)


def _witness(cad, points, idx, comp_faces, witness, band, trimmed, slack):
    """Per point of ``idx``: the smallest |P - S(u, v)| over its witness
    slots on faces of the component whose (u, v) the trimmed face holds
    to ``band`` (inf where none), with that face and (u, v); on the
    ``trimmed`` faces, where the trimming does not hold (u, v) exactly, the
    distance to the face's boundary instead."""
    n = len(idx)
    w_d = np.full(n, np.inf)
    w_face = np.full(n, -1, dtype=np.int64)
    w_uv = np.full((n, 2), np.nan)
    if witness is None:
        return w_d, w_face, w_uv
    faces, uv = witness[:2]
    ours = set(np.asarray(comp_faces).tolist())
    for slot in range(faces.shape[1]):
        # A point an earlier slot put exactly on its face has its smallest
        # distance: a later slot could only tie it (and ties keep the first).
        for f, sel in groups(np.where(w_d > 0.0, faces[idx, slot], -1)):
            if f not in ours:
                continue
            face = cad.faces[f]
            u = uv[idx[sel], slot]
            # One evaluation gives the point and the metric of the trimming test.
            x, su, sv = face.evaluate(u, 1) if len(witness) < 3 else witness[2][:, idx[sel], slot]
            d = np.linalg.norm(x - points[idx[sel]], axis=1)
            metric = np.c_[np.linalg.norm(su, axis=1), np.linalg.norm(sv, axis=1)]
            d = _on_face(face, points[idx[sel]], u, d, metric, band[f], trimmed[f], slack)
            better = d < w_d[sel]
            w_d[sel[better]], w_face[sel[better]], w_uv[sel[better]] = d[better], f, u[better]
    return w_d, w_face, w_uv
