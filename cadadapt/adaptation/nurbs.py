"""NURBS adaptation of a surface grid to a deformed CAD (the paper's method 1).

The grid carries (u, v) on its faces (two pairs on edges). After the poles
move:

1. every vertex is re-evaluated from its (u, v) on the deformed surfaces;
2. the vertices of the moving intersection (two faces of different
   components) are re-solved on both surfaces, eq. (4)-(6) then a
   quadratic finish, and kept spread along the new intersection curve as
   they were along the old one;
3. the grid of every face the intersection touches is smoothed in that
   face's (u, v) by the spring analogy, eq. (8)-(10), with the intersection
   and the face's other edges as Dirichlet values;
4. the result is checked: distance of every vertex to its deformed face(s),
   intersection residual, inverted and covered cells, quality.

:class:`Adapter` keeps what a repeated deformation can reuse: the
association, the intersection set and its ordering, and the smoothing
factorisations, so an optimisation loop pays only for the update.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..coerce import as_face_ids, as_points
from .deform import deform_cad
from ..errors import AdaptationInvalid
from ..cad.pairs import alternating_newton, parameter_bounds, solve_pairs
from ..cad.project import project_to_face
from .smooth import FaceSmoother, grid_edges
from ..tolerances import DEFAULT_TOLERANCES, Tolerances

log = logging.getLogger(__name__)

__all__ = ["Adapter", "AdaptResult"]


@dataclass
class AdaptResult:
    """Adapted grid arrays, the deformed CAD and the report.

    Attributes
    ----------
    points : (N, 3) float
    cad_face, cad_face2 : (N,) int32
    cad_uv, cad_uv2 : (N, 2) float
    cad : CadModel
        The deformed CAD.
    report : dict
        The contract's report.
    """

    points: np.ndarray
    cad_face: np.ndarray
    cad_uv: np.ndarray
    cad_face2: np.ndarray
    cad_uv2: np.ndarray
    cad: object
    report: dict
    cells: np.ndarray = field(repr=False, default=None)
    #: (N,) distance of every vertex to its deformed face(s), by projection.
    cad_distance: np.ndarray = field(repr=False, default=None)

    @property
    def valid(self) -> bool:
        return bool(self.report["valid"])


def _chains(idx, edges):
    """Order the intersection vertices ``idx`` into chains along grid edges.

    Returns a list of index arrays (each a chain, closed or open)."""
    in_set = set(idx.tolist())
    nbr: dict = {i: [] for i in in_set}
    mask = np.zeros(int(max(edges.max(initial=-1), idx.max(initial=-1))) + 1, dtype=bool)
    mask[idx] = True
    # Only the few edges along the intersection go through Python.
    for a, b in edges[mask[edges[:, 0]] & mask[edges[:, 1]]].tolist():
        nbr[a].append(b)
        nbr[b].append(a)
    seen = set()
    chains = []
    # Open chains start at an end (one neighbour); closed loops anywhere.
    starts = [i for i in in_set if len(nbr[i]) == 1] + sorted(in_set)
    for s in starts:
        if s in seen:
            continue
        chain = [s]
        seen.add(s)
        cur = s
        while True:
            nxt = [j for j in nbr[cur] if j not in seen]
            if not nxt:
                break
            cur = nxt[0]
            chain.append(cur)
            seen.add(cur)
        chains.append(np.asarray(chain))
    return chains


def _reached_bound(cad, faces, uv_old, uv_new) -> np.ndarray:
    """(n,) bool: a parameter of ``uv_new`` is on a bound of its face's
    range (periodic directions have none) that ``uv_old`` was not on."""
    out = np.zeros(len(faces), dtype=bool)
    for f in np.unique(faces):
        sel = np.flatnonzero(faces == f)
        lo, hi = parameter_bounds(cad.faces[f])
        # Near it, not on it: the quadratic finish moves a clamped parameter
        # a little back inside.
        eps = 1e-4 * np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        new_lo, new_hi = uv_new[sel] <= lo + eps, uv_new[sel] >= hi - eps
        old_lo, old_hi = uv_old[sel] <= lo + eps, uv_old[sel] >= hi - eps
        out[sel] = np.any((new_lo & ~old_lo) | (new_hi & ~old_hi), axis=1)
    return out


def _in_order(points, points0):
    """Indices of a chain's vertices that keep their order along it.

    A segment whose direction reverses against the undeformed chain marks a
    vertex gone back along the curve; of its two ends the one that moved
    least like the rest of the chain is dropped, until no segment reverses.
    The chain's two ends are always kept.

    Parameters
    ----------
    points, points0 : (n, 3) float
        The chain's vertices after and before.
    """
    keep = list(range(len(points)))
    motion = np.linalg.norm(points - points0, axis=1)
    typical = float(np.median(motion))
    while len(keep) > 2:
        p, p0 = points[keep], points0[keep]
        back = np.flatnonzero(np.einsum("ij,ij->i", np.diff(p, axis=0), np.diff(p0, axis=0)) <= 0)
        if not len(back):
            break
        i = int(back[0])
        cand = [j for j in (i, i + 1) if 0 < j < len(keep) - 1]
        if not cand:
            break
        drop = max(cand, key=lambda j: abs(motion[keep[j]] - typical))
        del keep[drop]
    return np.asarray(keep)


def _fractions(points, chain):
    seg = np.linalg.norm(np.diff(points[chain], axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    return s / s[-1] if s[-1] > 0 else s


class Adapter:
    """Reusable NURBS adaptation of one associated surface grid.

    Parameters
    ----------
    cad : CadModel
        The undeformed CAD the grid is associated with.
    points : (N, 3) float
    cells : (M, 3) or (M, 4) int
        Surface cells (triangles or quads).
    cad_face, cad_uv, cad_face2, cad_uv2 : the association arrays
    tolerances : Tolerances
    smoothing : bool
        Factorise the spring systems of the faces the intersection touches
        (the NURBS method needs them; the RBF method does not).
    """

    method = "nurbs"

    def __init__(self, cad, points, cells, cad_face, cad_uv, cad_face2, cad_uv2, *,
                 tolerances: Tolerances = DEFAULT_TOLERANCES, smoothing: bool = True):
        t0 = time.perf_counter()
        self.cad = cad
        self.tol = tolerances
        self.points0 = as_points(points)
        self.cells = np.asarray(cells, dtype=np.int64)
        self.face = as_face_ids(cad_face)
        self.face2 = as_face_ids(cad_face2, "cad_face2")
        self.uv = np.array(cad_uv, dtype=float)
        self.uv2 = np.array(cad_uv2, dtype=float)
        if np.any(self.face < 0):
            raise AdaptationInvalid(f"{int((self.face < 0).sum())} vertices carry no face: associate the grid first")
        comp = {f.index: f.component for f in cad.faces}
        c1 = np.array([comp[f] for f in self.face.tolist()], dtype=object)
        c2 = np.array([comp.get(f) if f >= 0 else None for f in self.face2.tolist()], dtype=object)
        self.component = c1
        # The moving intersection: vertices on two faces of different components.
        self.inter = np.flatnonzero((self.face2 >= 0) & (c1 != c2))
        self.edges = grid_edges(self.cells)
        # Chains per face pair: the (u, v) of one chain live on the same two faces.
        pair = np.sort(np.c_[self.face[self.inter], self.face2[self.inter]], axis=1)
        self.chains = []
        for key in np.unique(pair, axis=0):
            self.chains += _chains(self.inter[np.all(pair == key, axis=1)], self.edges)
        self.fractions0 = [_fractions(self.points0, ch) for ch in self.chains]
        # Faces whose grid the intersection touches get a smoother each.
        touched = sorted(set(self.face[self.inter].tolist()) | set(self.face2[self.inter].tolist()))
        self.smoothers = {f: self._smoother(f) for f in touched} if smoothing else {}
        self.quality_before = None
        self.orientation0 = self._orientation(cad, self.points0, self.uv, self.uv2)
        self.timings = {"setup": time.perf_counter() - t0}

    # ------------------------------------------------------------------ set-up
    def _on_face(self, f):
        """Grid indices of the vertices with (u, v) on face f, and those (u, v)."""
        a = np.flatnonzero(self.face == f)
        b = np.flatnonzero(self.face2 == f)
        idx = np.r_[a, b]
        uv = np.vstack([self.uv[a], self.uv2[b]])
        order = np.argsort(idx)
        return idx[order], uv[order]

    def _smoother(self, f):
        idx, uv = self._on_face(f)
        mask = np.zeros(len(self.points0), dtype=bool)
        mask[idx] = True
        e = self.edges[mask[self.edges[:, 0]] & mask[self.edges[:, 1]]]
        # Free: vertices on this face only. Dirichlet: edges of the face
        # (seams, the intersection, corners).
        free = self.face2[idx] < 0
        return FaceSmoother.build(f, idx, self.cad.faces[f].wrap(uv), free, e)

    def _orientation(self, cad, points, uv, uv2):
        """Sign of each triangle's normal against its face's CAD normal."""
        tri = self.cells[:, :3]
        n_tri = np.cross(points[tri[:, 1]] - points[tri[:, 0]], points[tri[:, 2]] - points[tri[:, 0]])
        sign = np.zeros(len(tri))
        # The face of a cell: the first face all its vertices carry.
        fa, fb = self.face[tri], self.face2[tri]
        for f in np.unique(fa):
            has = np.all((fa == f) | (fb == f), axis=1)
            sel = np.flatnonzero(has & (sign == 0))
            if not len(sel):
                continue
            corner = tri[sel]
            cuv = np.where((self.face[corner] == f)[..., None], uv[corner], uv2[corner])
            centre = cad.faces[f].wrap(cuv.reshape(-1, 2)).reshape(-1, 3, 2).mean(axis=1)
            normal = cad.faces[f].normal(centre)
            s = np.sign(np.einsum("ij,ij->i", n_tri[sel], normal))
            sign[sel] = np.where(s == 0, 1.0, s)
        return sign

    # --------------------------------------------------------------- adapting
    def adapt(self, deformations=None, *, deformed_cad=None, check: bool = True) -> AdaptResult:
        """Adapt the grid to ``deformations`` (or to an already deformed CAD)."""
        t = {}
        t0 = time.perf_counter()
        dcad = deformed_cad if deformed_cad is not None else deform_cad(self.cad, deformations or [])
        t["deform"] = time.perf_counter() - t0
        uv, uv2 = self.uv.copy(), self.uv2.copy()
        # The intersections that move: those with a deformed face on one side.
        moved = np.asarray(getattr(dcad, "deformed_faces", []), dtype=int)
        self._moving = self.inter[np.isin(self.face[self.inter], moved) | np.isin(self.face2[self.inter], moved)]

        t1 = time.perf_counter()
        inter_info = self._intersection(dcad, uv, uv2)
        t["intersection"] = time.perf_counter() - t1

        t2 = time.perf_counter()
        outside = self._smooth(dcad, uv, uv2)
        t["smooth"] = time.perf_counter() - t2

        t3 = time.perf_counter()
        points = self._evaluate(dcad, uv, uv2)
        t["evaluate"] = time.perf_counter() - t3
        result = AdaptResult(points, self.face.copy(), uv, self.face2.copy(), uv2, dcad, {}, self.cells)
        if check:
            t4 = time.perf_counter()
            result.report = self.report(result, inter_info, outside)
            t["check"] = time.perf_counter() - t4
        t["total"] = time.perf_counter() - t0
        result.report.setdefault("timings_s", {}).update(t)
        return result

    def _intersection(self, dcad, uv, uv2):
        idx = self._moving
        info = {"n_vertices": int(len(idx)), "max_residual": 0.0, "max_iterations": 0, "converged": True}
        if not len(idx):
            return info
        tol = self.tol.absolute("intersection", dcad.size)
        fa, fb = self.face[idx], self.face2[idx]
        # Eq. (4)-(6) with the deformed face's pair held first: the vertex
        # follows the component that moved, and the fixed component's (u, v)
        # come to it (the other order would slide it back along the curve).
        moved = np.asarray(getattr(dcad, "deformed_faces", []), dtype=int)
        swap = np.isin(fa, moved) & ~np.isin(fb, moved)
        ff, fm = np.where(swap, fb, fa), np.where(swap, fa, fb)
        uf, um = np.where(swap[:, None], uv2[idx], uv[idx]), np.where(swap[:, None], uv[idx], uv2[idx])
        predicted = self._eval_pairs(dcad, np.arange(len(idx)), um, fm)    # where the moved face takes it
        tol_slide = 1e-4 * dcad.size
        uf, um, _, it_alt = alternating_newton(dcad, ff, uf, fm, um, tol=1e-3 * dcad.size, max_iter=8)
        ua, ub = np.where(swap[:, None], um, uf), np.where(swap[:, None], uf, um)
        sol = solve_pairs(dcad, fa, ua, fb, ub, tol=1e-2 * tol, max_iter=self.tol.newton_max_iter)
        # Where the two surfaces meet at a shallow angle (a wing's trailing
        # edge on the fuselage), alternating projections zig-zag along the
        # curve and can slide a vertex far along it or to the end of a face
        # (seen: a trailing-edge corner sent to the leading edge, both ends
        # of a 0.5 mm trailing-edge chain sent to one point). The
        # minimum-norm Newton from the old parameters does not slide. The
        # alternating result is kept where it is sound (it follows the moved
        # component exactly, e.g. under a rigid motion); a vertex takes the
        # direct one where the alternating scheme reached a bound of a face's
        # parameters it did not start on, or took it much farther from where
        # the moved face carries it.
        direct = solve_pairs(dcad, fa, uv[idx], fb, uv2[idx], tol=1e-2 * tol, max_iter=self.tol.newton_max_iter)
        far = (np.linalg.norm(sol.points - predicted, axis=1)
               > 3.0 * np.linalg.norm(direct.points - predicted, axis=1) + tol_slide)
        slid = (far | _reached_bound(dcad, fa, uv[idx], sol.uv_a) | _reached_bound(dcad, fb, uv2[idx], sol.uv_b)
                | (sol.residual > tol))
        take = slid & (direct.residual <= tol) & ~(_reached_bound(dcad, fa, uv[idx], direct.uv_a)
                                                   | _reached_bound(dcad, fb, uv2[idx], direct.uv_b))
        if take.any():
            log.debug("%d intersection vertices re-solved from their old parameters (the alternating scheme "
                      "slid them along the curve)", int(take.sum()))
        for name in ("uv_a", "uv_b", "points"):
            getattr(sol, name)[take] = getattr(direct, name)[take]
        sol.residual[take], sol.iterations[take] = direct.residual[take], direct.iterations[take]
        uv[idx], uv2[idx] = sol.uv_a, sol.uv_b
        # Keep the vertices spread along the new curve as along the old one.
        pos = np.zeros((len(self.points0), 3))
        pos[idx] = sol.points
        seeds_a, seeds_b, targets = [], [], []
        for chain, s0 in zip(self.chains, self.fractions0):
            if len(chain) < 3 or not np.isin(chain[0], idx):
                continue
            # The new curve as the solved vertices draw it, without those the
            # Newton sent back along the chain (out of order: a polyline
            # through them doubles back, and its fractions would fold cells).
            sub = chain[_in_order(pos[chain], self.points0[chain])]
            s = _fractions(pos, sub)
            k = np.searchsorted(s, s0[1:-1], side="right").clip(1, len(sub) - 1)
            w = ((s0[1:-1] - s[k - 1]) / np.maximum(s[k] - s[k - 1], 1e-300))[:, None]
            inner = chain[1:-1]
            # Interpolate (u, v) on the same face: a grid from another tool
            # may list a vertex's two faces in either order along one chain.
            first = self.face[chain[0]]
            ua = np.where((self.face == first)[:, None], uv, uv2)
            ub = np.where((self.face == first)[:, None], uv2, uv)
            sa = (1 - w) * ua[sub[k - 1]] + w * ua[sub[k]]
            sb = (1 - w) * ub[sub[k - 1]] + w * ub[sub[k]]
            flip = (self.face[inner] != first)[:, None]
            seeds_a.append(np.where(flip, sb, sa))
            seeds_b.append(np.where(flip, sa, sb))
            targets.append(inner)
        iters = sol.iterations.max(initial=0)
        if targets:
            tgt = np.concatenate(targets)
            sol2 = solve_pairs(dcad, self.face[tgt], np.vstack(seeds_a), self.face2[tgt], np.vstack(seeds_b),
                               tol=1e-2 * tol, max_iter=self.tol.newton_max_iter)
            uv[tgt], uv2[tgt] = sol2.uv_a, sol2.uv_b
            iters = max(iters, sol2.iterations.max(initial=0))
        r = np.linalg.norm(self._eval_pairs(dcad, idx, uv, self.face) - self._eval_pairs(dcad, idx, uv2, self.face2),
                           axis=1)
        n_fallback = 0
        if np.any(r > tol):
            n_fallback = self._occt_fallback(dcad, idx[r > tol], uv, uv2, tol)
            r = np.linalg.norm(self._eval_pairs(dcad, idx, uv, self.face)
                               - self._eval_pairs(dcad, idx, uv2, self.face2), axis=1)
        info["n_occt_fallback"] = n_fallback
        info.update(max_residual=float(r.max()), max_iterations=int(it_alt + iters),
                    converged=bool(r.max() <= tol), alternating_iterations=int(it_alt))
        return info

    def _occt_fallback(self, dcad, bad, uv, uv2, tol) -> int:
        """Vertices the Newton left off the intersection (large motions):
        put them on OCCT's surface-surface intersection (GeomAPI_IntSS) of
        their two deformed surfaces, at the curve point nearest to them, and
        re-solve from there. Returns how many were placed; where the
        surfaces no longer intersect nothing is placed (the report says so)."""
        from ..cad import occt as _occt

        placed = 0
        for fa, fb in sorted(set(zip(self.face[bad].tolist(), self.face2[bad].tolist()))):
            sel = bad[(self.face[bad] == fa) & (self.face2[bad] == fb)]
            lines = _occt.intersection_polylines(dcad.faces[fa], dcad.faces[fb], 1e-3 * tol)
            if not lines:
                continue
            curve = np.vstack(lines)
            mid = 0.5 * (dcad.faces[fa].evaluate(uv[sel]) + dcad.faces[fb].evaluate(uv2[sel]))
            _, k = cKDTree(curve).query(mid)
            target = curve[k]
            ua, _ = project_to_face(dcad.faces[fa], target, uv[sel])
            ub, _ = project_to_face(dcad.faces[fb], target, uv2[sel])
            sol = solve_pairs(dcad, np.full(len(sel), fa), ua, np.full(len(sel), fb), ub,
                              tol=1e-2 * tol, max_iter=self.tol.newton_max_iter)
            ok = sol.residual <= tol
            uv[sel[ok]], uv2[sel[ok]] = sol.uv_a[ok], sol.uv_b[ok]
            placed += int(ok.sum())
        if placed:
            log.info("%d intersection vertices placed on OCCT's surface-surface intersection", placed)
        return placed

    @staticmethod
    def _eval_pairs(cad, idx, uv, faces):
        out = np.empty((len(idx), 3))
        for f in np.unique(faces[idx]):
            sel = faces[idx] == f
            out[sel] = cad.faces[f].evaluate(uv[idx][sel])
        return out

    def _smooth(self, dcad, uv, uv2):
        """Eq. (8)-(10) on every touched face; returns vertices pushed out of
        their face's (u, v) range (they would have to cross a patch edge)."""
        outside = []
        for f, sm in self.smoothers.items():
            idx = sm.vertices
            cur = np.where((self.face[idx] == f)[:, None], uv[idx], uv2[idx])
            old = np.where((self.face[idx] == f)[:, None], self.uv[idx], self.uv2[idx])
            face = dcad.faces[f]
            delta = face.wrap(cur) - face.wrap(old)
            per = face.period
            for k in range(2):
                if per[k]:
                    delta[:, k] = (delta[:, k] + 0.5 * per[k]) % per[k] - 0.5 * per[k]
            moving = np.isin(idx[~sm.free], self._moving)
            d_free = sm.displace(face.wrap(old[~sm.free]), delta[~sm.free], moving, face.wrap(old[sm.free]))
            free_idx = idx[sm.free]
            new = old[sm.free] + d_free
            on_first = self.face[free_idx] == f
            uv[free_idx[on_first]] = new[on_first]
            uv2[free_idx[~on_first]] = new[~on_first]
            if len(new):
                u0, u1, v0, v1 = face.surface_bounds
                bad = ((~np.array([bool(per[0])] * len(new)) & ((new[:, 0] < u0) | (new[:, 0] > u1)))
                       | (~np.array([bool(per[1])] * len(new)) & ((new[:, 1] < v0) | (new[:, 1] > v1))))
                outside.extend(free_idx[bad].tolist())
        return np.asarray(sorted(outside), dtype=int)

    def _evaluate(self, dcad, uv, uv2):
        """Positions from (u, v): one face, or the middle of both pairs."""
        p1 = np.empty_like(self.points0)
        for f in np.unique(self.face):
            sel = self.face == f
            p1[sel] = dcad.faces[f].evaluate(uv[sel])
        two = np.flatnonzero(self.face2 >= 0)
        if len(two):
            p2 = self._eval_pairs(dcad, two, uv2, self.face2)
            p1[two] = 0.5 * (p1[two] + p2)
        return p1

    # ----------------------------------------------------------------- checks
    def report(self, res: AdaptResult, inter_info, outside, *, exempt=()) -> dict:
        """The contract's report of an adapted grid.

        ``exempt``: components whose distance to the CAD is reported but
        does not make the grid invalid (the paper's plain RBF, which moves
        fixed components off their CAD on purpose)."""
        dcad = res.cad
        L = dcad.size
        per_face = {}
        dist = np.zeros(len(res.points))
        for faces, uvs in ((res.cad_face, res.cad_uv), (res.cad_face2, res.cad_uv2)):
            for f in np.unique(faces[faces >= 0]):
                sel = np.flatnonzero(faces == f)
                # Independently of the (u, v) that placed the vertex: its
                # distance to the deformed surface, by projection.
                _, d = project_to_face(dcad.faces[f], res.points[sel], uvs[sel], tol_dist=1e-15 * L)
                per_face[int(f)] = max(per_face.get(int(f), 0.0), float(d.max()))
                dist[sel] = np.maximum(dist[sel], d)
        res.cad_distance = dist
        comp_of = {f.index: f.component for f in dcad.faces}
        moved_comps = {comp_of[int(f)] for f in getattr(dcad, "deformed_faces", [])}
        per_component = {}
        for f, d in per_face.items():
            per_component[comp_of[f]] = max(per_component.get(comp_of[f], 0.0), d)
        worst = max((d for c, d in per_component.items() if c not in exempt), default=0.0)
        # Gaps: vertices on two faces of one component (seams) whose pairs
        # no longer meet, e.g. a deformed patch beside an undeformed one.
        seam = np.flatnonzero(res.cad_face2 >= 0)
        seam = seam[~np.isin(seam, self._moving)]
        gap = 0.0
        if len(seam):
            # The opening, not the CAD's own gap: what the deformation added.
            after = np.linalg.norm(self._eval_pairs(dcad, seam, res.cad_uv, res.cad_face)
                                   - self._eval_pairs(dcad, seam, res.cad_uv2, res.cad_face2), axis=1)
            before = np.linalg.norm(self._eval_pairs(self.cad, seam, self.uv, self.face)
                                    - self._eval_pairs(self.cad, seam, self.uv2, self.face2), axis=1)
            gap = float(np.maximum(after - before, 0.0).max())
        orient = self._orientation(dcad, res.points, res.cad_uv, res.cad_uv2)
        n_inverted = int(np.sum(orient * self.orientation0 < 0))
        n_covered = self._covered(res)
        if self.quality_before is None:
            self.quality_before = cell_quality(self.points0, self.cells)
        q_after = cell_quality(res.points, self.cells)
        tol_cad = self.tol.on_cad * 10 * L            # 1e-9 L
        tol_int = self.tol.absolute("intersection", L)
        reasons, notes = [], []
        for c in exempt:
            if per_component.get(c, 0.0) > tol_cad:
                notes.append(f"component {c} is {per_component[c] / L:.1e} L off its CAD "
                             "(not re-projected, as asked)")
        if worst > tol_cad:
            reasons.append(f"a vertex is {worst / L:.1e} L off its deformed face (limit {tol_cad / L:.0e} L)")
        if inter_info.get("exempt"):
            notes.append(f"intersection vertices {inter_info['max_residual'] / L:.1e} L off the fixed "
                         "component (not re-solved, as asked)")
        elif inter_info["max_residual"] > 1e-3 * L:
            reasons.append(f"the components no longer meet: intersection vertices are {inter_info['max_residual'] / L:.1e} L "
                           "from any common point of their two faces (the surfaces do not intersect there)")
        elif inter_info["max_residual"] > tol_int:
            reasons.append(f"intersection residual {inter_info['max_residual'] / L:.1e} L (limit {tol_int / L:.0e} L)")
        if n_inverted:
            reasons.append(f"{n_inverted} inverted cells")
        if n_covered:
            reasons.append(f"{n_covered} vertices of a fixed component covered by the moved one")
        if len(outside):
            reasons.append(f"{len(outside)} vertices would cross a patch boundary (outside their face's range)")
        if gap > tol_cad:
            reasons.append(f"an edge between two faces of one component opened by {gap / L:.1e} L")
        return {
            "method": self.method,
            "n_vertices": int(len(res.points)),
            "n_cells": int(len(self.cells)),
            "model_size": L,
            "deformed_faces": list(getattr(dcad, "deformed_faces", [])),
            "moved_components": sorted(moved_comps),
            "intersection": inter_info,
            "cad_deviation": {"max": max(per_face.values(), default=0.0),
                              "max_over_L": max(per_face.values(), default=0.0) / L,
                              "per_face": per_face, "per_component": per_component,
                              # The fixed components' own line (the paper's RBF moves them off).
                              "moved_max": max((d for c, d in per_component.items() if c in moved_comps), default=0.0),
                              "fixed_max": max((d for c, d in per_component.items() if c not in moved_comps),
                                               default=0.0)},
            "quality": {"before": self.quality_before, "after": q_after, "n_inverted": n_inverted},
            "n_covered": n_covered,
            "n_outside_face": int(len(outside)),
            "max_gap": gap,
            "valid": not reasons,
            "reasons": reasons,
            "notes": notes,
        }

    def _covered(self, res) -> int:
        """Vertices of the fixed side lying inside the new intersection loop
        on their face (the region the moved component now covers)."""
        from matplotlib.path import Path as MplPath

        covered = 0
        moved = set(getattr(res.cad, "deformed_faces", []))
        for chain in self.chains:
            if len(chain) < 3:
                continue
            fa, fb = self.face[chain[0]], self.face2[chain[0]]
            for f, uvs in ((fa, res.cad_uv), (fb, res.cad_uv2)):
                if f in moved:
                    continue
                loop_uv = np.where((res.cad_face[chain] == f)[:, None], res.cad_uv[chain], res.cad_uv2[chain])
                loop_uv0 = np.where((self.face[chain] == f)[:, None], self.uv[chain], self.uv2[chain])
                idx = np.flatnonzero((self.face == f) & (self.face2 < 0))
                if not len(idx):
                    continue
                # Vertices outside the old loop must stay outside the new one.
                before = MplPath(loop_uv0).contains_points(self.uv[idx])
                after = MplPath(loop_uv).contains_points(res.cad_uv[idx])
                covered += int(np.sum(after & ~before))
        return covered


def cell_quality(points, cells) -> dict:
    """Minimum angle (deg) and scaled Jacobian of the cells (VTK's measures,
    through pyvista's ``cell_quality``), and their worst values."""
    import pyvista as pv

    k = cells.shape[1]
    ctype = pv.CellType.TRIANGLE if k == 3 else pv.CellType.QUAD
    grid = pv.UnstructuredGrid(np.hstack([np.full((len(cells), 1), k), cells]).ravel(),
                               np.full(len(cells), ctype, dtype=np.uint8), points)
    q = grid.cell_quality(["min_angle", "scaled_jacobian"])
    ma, sj = np.asarray(q.cell_data["min_angle"]), np.asarray(q.cell_data["scaled_jacobian"])
    return {"min_angle_deg": float(ma.min()), "mean_min_angle_deg": float(ma.mean()),
            "min_scaled_jacobian": float(sj.min()), "p01_min_angle_deg": float(np.percentile(ma, 1))}
