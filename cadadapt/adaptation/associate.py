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
the CAD layer says the foot point is on the trimmed face. A vertex within
tolerance of two faces (a seam or an intersection) gets both. OCCT's
projector is the fallback for the few vertices no candidate explains.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..coerce import as_points
from ..errors import NotOnCadError
from ..cad.pairs import solve_pairs
from ..cad.project import project_to_face
from ..tolerances import DEFAULT_TOLERANCES, Tolerances

log = logging.getLogger(__name__)

__all__ = ["Inversion", "invert_points", "project_to_face"]


@dataclass
class Inversion:
    """The association of a set of points with the CAD.

    Attributes
    ----------
    cad_face, cad_face2 : (N,) int32
        First and second face (-1 where none).
    cad_uv, cad_uv2 : (N, 2) float
        Parameters on them (NaN where no face).
    distance, distance2 : (N,) float
        |S(u, v) - P| on each (inf where no face), model units.
    stats : dict
        Counts, worst distances, the vertices on no face, timings.
    """

    cad_face: np.ndarray
    cad_uv: np.ndarray
    cad_face2: np.ndarray
    cad_uv2: np.ndarray
    distance: np.ndarray
    distance2: np.ndarray
    stats: dict = field(default_factory=dict)

    @property
    def off_cad(self) -> np.ndarray:
        """Indices of the vertices on no face."""
        return np.flatnonzero(self.cad_face < 0)

    @property
    def association(self):
        """The result as the pipeline's :class:`~cadadapt.grid.carrier.Association`."""
        from ..grid.carrier import SLOTS, Association

        n = len(self.cad_face)
        faces = np.full((n, SLOTS), -1, dtype=np.int32)
        uv = np.full((n, SLOTS, 2), np.nan)
        faces[:, 0], faces[:, 1] = self.cad_face, self.cad_face2
        uv[:, 0], uv[:, 1] = self.cad_uv, self.cad_uv2
        return Association.from_slots(faces, uv)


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
    """

    trees: list
    uv: list
    boxes: np.ndarray
    radius: np.ndarray

    @classmethod
    def build(cls, cad, per_span: int = 4, min_per_dir: int = 48, spacing: float = 5e-3) -> "SeedTree":
        trees, uvs, radius = [], [], []
        for f in cad.faces:
            # Samples at most ``spacing * L`` apart (a large plane next to a
            # finely sampled fuselage must still seed its own vertices).
            extent = np.linalg.norm(f.bbox[1] - f.bbox[0])
            grid_uv = _raster(f, per_span, max(min_per_dir, int(np.ceil(extent / (spacing * cad.size)))))
            n_u = len(np.unique(grid_uv[:, 0]))
            xyz = f.evaluate(grid_uv).reshape(n_u, -1, 3)
            step_u = np.linalg.norm(np.diff(xyz, axis=0), axis=2).max(initial=0.0)
            step_v = np.linalg.norm(np.diff(xyz, axis=1), axis=2).max(initial=0.0)
            radius.append(0.5 * np.hypot(step_u, step_v))
            inside = f.contains(grid_uv, tol=1e-3 * max(f.uv_bounds[1] - f.uv_bounds[0], f.uv_bounds[3] - f.uv_bounds[2]),
                                exact=False)
            keep = inside if inside.any() else np.ones(len(grid_uv), dtype=bool)
            trees.append(cKDTree(xyz.reshape(-1, 3)[keep]))
            uvs.append(grid_uv[keep])
        return cls(trees, uvs, np.stack([f.bbox for f in cad.faces]), np.asarray(radius))

    def candidates(self, points, margin):
        """(point index, face, seed uv) for every face that may hold the point.

        A face is a candidate where its box (grown by ``margin``) holds the
        point and its nearest sample is within twice the samples' covering
        radius plus ``margin`` (farther, the surface cannot come within
        ``margin`` of the point); the seed is that nearest sample.
        """
        pid, face, uv = [], [], []
        for f, (tree, fuv) in enumerate(zip(self.trees, self.uv)):
            lo, hi = self.boxes[f, 0] - margin, self.boxes[f, 1] + margin
            sel = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))
            if len(sel):
                d, k = tree.query(points[sel], distance_upper_bound=2.0 * self.radius[f] + margin)
                ok = np.isfinite(d)
                pid.append(sel[ok])
                face.append(np.full(int(ok.sum()), f, dtype=np.int32))
                uv.append(fuv[k[ok]])
        if not pid:
            return np.zeros(0, int), np.zeros(0, np.int32), np.zeros((0, 2))
        return np.concatenate(pid), np.concatenate(face), np.vstack(uv)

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
# The whole inversion
# ----------------------------------------------------------------------------

def invert_points(cad, points, *, tolerances: Tolerances = DEFAULT_TOLERANCES, seeds: str = "kdtree",
                  seed_tree: SeedTree | None = None, refuse: bool = True) -> Inversion:
    """Associate points with the CAD: face(s) and (u, v) of every point.

    Parameters
    ----------
    cad : CadModel
    points : (N, 3) float
    tolerances : Tolerances
        ``association`` (relative to L): a point within it of a face lies on
        that face; within it of two faces it gets both. ``off_cad_fraction``:
        the largest fraction of points allowed on no face.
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
    tol = tolerances.absolute("association", cad.size)
    tree = seed_tree or SeedTree.build(cad)
    t_seed = time.perf_counter()
    pid, cf, cuv = tree.candidates(points, margin=max(tol, 1e-9 * cad.size))
    if seeds == "polyhedron":
        cuv = _polyhedron_seeds(cad, points[pid], cf)
    elif seeds != "kdtree":
        raise ValueError(f"seeds must be 'kdtree' or 'polyhedron', got {seeds!r}")
    t_newton = time.perf_counter()
    uv = np.empty_like(cuv)
    dist = np.empty(len(pid))
    inside = np.empty(len(pid), dtype=bool)
    for f in np.unique(cf):
        sel = np.flatnonzero(cf == f)
        face = cad.faces[f]
        uv[sel], dist[sel] = project_to_face(face, points[pid[sel]], cuv[sel], max_iter=tolerances.newton_max_iter,
                                             tol_dist=1e-15 * cad.size)
        # A foot point may leave the trimmed face by about the vertex's own
        # distance from it (noise, the mesher's edge tolerance), in (u, v).
        u0, u1, v0, v1 = face.uv_bounds
        uv_per_length = max(u1 - u0, v1 - v0) / max(np.linalg.norm(face.bbox[1] - face.bbox[0]), 1e-300)
        inside[sel] = face.contains(uv[sel], tol=2.0 * tol * uv_per_length)
    valid = inside & (dist <= tol)
    t_pick = time.perf_counter()
    result = _pick_two(n, pid[valid], cf[valid], uv[valid], dist[valid])
    # A second face only where the vertex is about as close to it as to the
    # first: on a seam both distances are round-off (or both the noise of
    # the grid); a vertex merely near an edge is much closer to its own face.
    near_only = result.distance2 > 10.0 * result.distance + 1e-9 * cad.size
    result.cad_face2[near_only], result.cad_uv2[near_only], result.distance2[near_only] = -1, np.nan, np.inf
    # Fallback: OCCT's projector on the candidate faces of the points no
    # candidate explained (rare: a seed far off on a strongly curved face).
    missing = np.flatnonzero(result.cad_face < 0)
    n_fallback = 0
    if len(missing):
        n_fallback = _occt_fallback(cad, points, missing, pid, cf, tol, result)
    _pair_edges(cad, points, result, tolerances)
    off = result.off_cad
    result.stats = {
        "n_vertices": n,
        "n_on_two_faces": int((result.cad_face2 >= 0).sum()),
        "n_off_cad": int(len(off)),
        "off_cad_vertices": off[:100].tolist(),
        "max_distance": float(result.distance[result.cad_face >= 0].max(initial=0.0)),
        "max_distance_over_L": float(result.distance[result.cad_face >= 0].max(initial=0.0)) / cad.size,
        "off_cad_nearest_distance_over_L": float(tree.nearest_distance(points[off]).min()) / cad.size if len(off) else 0.0,
        "n_occt_fallback": n_fallback,
        "n_candidates": int(len(pid)),
        "tolerance": tol,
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


def _pick_two(n, pid, face, uv, dist) -> Inversion:
    """The nearest valid face of each point, and the nearest other one."""
    cad_face = np.full(n, -1, dtype=np.int32)
    cad_face2 = np.full(n, -1, dtype=np.int32)
    cad_uv = np.full((n, 2), np.nan)
    cad_uv2 = np.full((n, 2), np.nan)
    d1 = np.full(n, np.inf)
    d2 = np.full(n, np.inf)
    order = np.lexsort((dist, pid))
    pid, face, uv, dist = pid[order], face[order], uv[order], dist[order]
    first = np.r_[True, pid[1:] != pid[:-1]] if len(pid) else np.zeros(0, bool)
    cad_face[pid[first]], cad_uv[pid[first]], d1[pid[first]] = face[first], uv[first], dist[first]
    rest = ~first
    r_pid = pid[rest]
    once = np.r_[True, r_pid[1:] != r_pid[:-1]] if len(r_pid) else np.zeros(0, bool)
    sel = np.flatnonzero(rest)[once]
    cad_face2[pid[sel]], cad_uv2[pid[sel]], d2[pid[sel]] = face[sel], uv[sel], dist[sel]
    return Inversion(cad_face, cad_uv, cad_face2, cad_uv2, d1, d2)


def _occt_fallback(cad, points, missing, pid, cf, tol, result) -> int:
    found = 0
    cand = {}
    for p, f in zip(pid.tolist(), cf.tolist()):
        cand.setdefault(p, []).append(f)
    for p in missing.tolist():
        best = []
        for f in cand.get(p, []):
            d, uv = cad.faces[f].project_occt(points[p:p + 1])
            if d[0] <= tol and cad.faces[f].contains(uv)[0]:
                best.append((d[0], f, uv[0]))
        best.sort(key=lambda t: t[0])
        if best:
            found += 1
            result.distance[p], result.cad_face[p], result.cad_uv[p] = best[0]
            if len(best) > 1:
                result.distance2[p], result.cad_face2[p], result.cad_uv2[p] = best[1]
    return found


def _pair_edges(cad, points, result, tolerances):
    """Vertices on two faces: make both parameter pairs give one point.

    Each foot point is within the association tolerance of the vertex; for
    the later stages the two must agree to the intersection tolerance, so
    they are re-solved together, starting from the two projections."""
    two = np.flatnonzero(result.cad_face2 >= 0)
    if not len(two):
        return
    sol = solve_pairs(cad, result.cad_face[two], result.cad_uv[two], result.cad_face2[two], result.cad_uv2[two],
                      tol=1e-4 * tolerances.absolute("intersection", cad.size), max_iter=tolerances.newton_max_iter)
    # Keep the re-solved pair only where it stays at the vertex (a true seam
    # or intersection point); elsewhere the vertex is merely near both.
    moved = np.linalg.norm(sol.points - points[two], axis=1)
    keep = sol.converged & (moved <= 10.0 * np.maximum(result.distance[two], result.distance2[two]) + 1e-9 * cad.size)
    k = two[keep]
    result.cad_uv[k], result.cad_uv2[k] = sol.uv_a[keep], sol.uv_b[keep]
    result.distance[k] = result.distance2[k] = moved[keep]
    # Elsewhere (the CAD's own gap along that edge is wider than the target)
    # each face keeps the vertex's foot point on it.
