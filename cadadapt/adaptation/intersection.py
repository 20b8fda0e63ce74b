"""The moving intersection: its vertices, their chains, and the re-solve after
a deformation (eq. 4-6 of the paper, then a quadratic finish).

A *junction* vertex lies on two faces of different components (the wing on
the fuselage, the wing on the symmetry plane). After the poles move, each
junction vertex with a deformed face on one side must be put back on both
deformed surfaces:

1. the alternating projections of eq. (4)-(6), the deformed face's pair
   held first, so the vertex follows the component that moved;
2. the minimum-norm Newton of :func:`cadadapt.cad.pairs.solve_pairs` from
   there (quadratic), or from the old parameters where the alternating
   scheme slid the vertex along the curve;
3. the chain's vertices re-spaced along the new curve as they were along
   the old one;
4. OCCT's surface-surface intersection for what is still off (large motions).

:class:`Junction` holds what does not change from one deformation to the
next; :func:`solve` does the rest on a working copy of the (u, v) slots.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..cad.pairs import alternating_newton, beyond, parameter_bounds, solve_pairs
from ..cad.project import project_to_face

log = logging.getLogger(__name__)

__all__ = ["Junction", "solve"]


def _chains(idx, edges):
    """Order the junction vertices ``idx`` into chains along grid edges.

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


def _fractions(points, chain):
    """Arc-length fractions (0 to 1) of a chain's vertices."""
    seg = np.linalg.norm(np.diff(points[chain], axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    return s / s[-1] if s[-1] > 0 else s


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


def _reached_bound(cad, faces, uv_old, uv_new) -> np.ndarray:
    """(n,) bool: a parameter of ``uv_new`` is at a bound of its face's
    range (periodic directions have none) that ``uv_old`` was not at."""
    out = np.zeros(len(faces), dtype=bool)
    for f in np.unique(faces):
        sel = np.flatnonzero(faces == f)
        lo, hi = parameter_bounds(cad.faces[f])
        # Near it, not on it: the quadratic finish moves a clamped parameter
        # a little back inside.
        eps = 1e-4 * np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        new_lo, new_hi = beyond(uv_new[sel], lo, hi, eps)
        old_lo, old_hi = beyond(uv_old[sel], lo, hi, eps)
        out[sel] = np.any((new_lo & ~old_lo) | (new_hi & ~old_hi), axis=1)
    return out


def _pair_points(cad, faces, uv, idx, slot):
    from .setup import evaluate_slot

    return evaluate_slot(cad, faces, uv, slot, idx)


@dataclass(frozen=True, eq=False)
class Junction:
    """The junction vertices of a grid and their chains (fixed by the grid).

    Attributes
    ----------
    vertices : (n,) int
        Vertices on two faces of different components.
    chains : list of (k,) int arrays
        The vertices of each face pair ordered along grid edges.
    fractions : list of (k,) float arrays
        Each chain's undeformed arc-length fractions.
    """

    vertices: np.ndarray
    chains: list
    fractions: list

    @classmethod
    def build(cls, grid, face_component) -> "Junction":
        """The junction of ``grid`` (SurfaceGrid) for the components
        ``face_component`` ((F,) object: the component of each face)."""
        faces = grid.association.faces
        c1 = face_component[faces[:, 0]]
        two = faces[:, 1] >= 0
        c2 = np.full(len(faces), None, dtype=object)
        c2[two] = face_component[faces[two, 1]]
        idx = np.flatnonzero(two & (c1 != c2))
        # Chains per face pair: the (u, v) of one chain live on the same two faces.
        pair = np.sort(faces[idx][:, :2], axis=1)
        chains = []
        for key in np.unique(pair, axis=0):
            chains += _chains(idx[np.all(pair == key, axis=1)], grid.edges)
        return cls(idx, chains, [_fractions(grid.points, ch) for ch in chains])


def solve(setup, dcad, uv: np.ndarray, moving: np.ndarray) -> dict:
    """Re-solve the moving junction vertices on the deformed CAD, in place.

    Parameters
    ----------
    setup : Setup
    dcad : CadModel
        The deformed CAD.
    uv : (N, 3, 2) float
        Working (u, v) slots; the moving vertices' first two slots are
        rewritten.
    moving : (n,) int
        Junction vertices with a deformed face on one side.

    Returns
    -------
    dict
        ``n_vertices, max_residual, max_iterations, converged,
        alternating_iterations, n_occt_fallback`` (model units).
    """
    idx = moving
    info = {"n_vertices": int(len(idx)), "max_residual": 0.0, "max_iterations": 0, "converged": True}
    if not len(idx):
        return info
    faces = setup.grid.association.faces
    tol = setup.tolerances.absolute("intersection", dcad.size)
    max_iter = setup.tolerances.newton_max_iter
    fa, fb = faces[idx, 0], faces[idx, 1]
    ua0, ub0 = uv[idx, 0].copy(), uv[idx, 1].copy()
    # Eq. (4)-(6) with the deformed face's pair held first: the vertex
    # follows the component that moved, and the fixed component's (u, v)
    # come to it (the other order would slide it back along the curve).
    deformed = np.asarray(dcad.deformed_faces, dtype=int)
    swap = np.isin(fa, deformed) & ~np.isin(fb, deformed)
    ff, fm = np.where(swap, fb, fa), np.where(swap, fa, fb)
    uf, um = np.where(swap[:, None], ub0, ua0), np.where(swap[:, None], ua0, ub0)
    predicted = np.empty((len(idx), 3))                    # where the moved face takes it
    for f in np.unique(fm):
        sel = fm == f
        predicted[sel] = dcad.faces[int(f)].evaluate(um[sel])
    tol_slide = 1e-4 * dcad.size
    uf, um, _, it_alt = alternating_newton(dcad, ff, uf, fm, um, tol=1e-3 * dcad.size, max_iter=8)
    ua, ub = np.where(swap[:, None], um, uf), np.where(swap[:, None], uf, um)
    sol = solve_pairs(dcad, fa, ua, fb, ub, tol=1e-2 * tol, max_iter=max_iter)
    # Where the two surfaces meet at a shallow angle (a wing's trailing
    # edge on the fuselage), alternating projections zig-zag along the
    # curve and can slide a vertex far along it or to the end of a face
    # (seen: a trailing-edge corner sent to the leading edge, both ends of a
    # 0.5 mm trailing-edge chain sent to one point). The minimum-norm Newton
    # from the old parameters does not slide. The alternating result is kept
    # where it is sound (it follows the moved component exactly, e.g. under
    # a rigid motion); a vertex takes the direct one where the alternating
    # scheme reached a bound of a face's parameters it did not start on, or
    # took it much farther from where the moved face carries it.
    direct = solve_pairs(dcad, fa, ua0, fb, ub0, tol=1e-2 * tol, max_iter=max_iter)
    far = (np.linalg.norm(sol.points - predicted, axis=1)
           > 3.0 * np.linalg.norm(direct.points - predicted, axis=1) + tol_slide)
    slid = (far | _reached_bound(dcad, fa, ua0, sol.uv_a) | _reached_bound(dcad, fb, ub0, sol.uv_b)
            | (sol.residual > tol))
    take = slid & (direct.residual <= tol) & ~(_reached_bound(dcad, fa, ua0, direct.uv_a)
                                               | _reached_bound(dcad, fb, ub0, direct.uv_b))
    if take.any():
        log.debug("%d intersection vertices re-solved from their old parameters (the alternating scheme "
                  "slid them along the curve)", int(take.sum()))
    for name in ("uv_a", "uv_b", "points"):
        getattr(sol, name)[take] = getattr(direct, name)[take]
    sol.residual[take], sol.iterations[take] = direct.residual[take], direct.iterations[take]
    uv[idx, 0], uv[idx, 1] = sol.uv_a, sol.uv_b
    iters = int(sol.iterations.max(initial=0))
    iters = max(iters, _respace(setup, dcad, uv, idx, sol.points, tol))
    r = _residual(dcad, faces, uv, idx)
    n_fallback = 0
    if np.any(r > tol):
        n_fallback = occt_fallback(setup, dcad, idx[r > tol], uv, tol)
        r = _residual(dcad, faces, uv, idx)
    info["n_occt_fallback"] = n_fallback
    info.update(max_residual=float(r.max()), max_iterations=int(it_alt + iters),
                converged=bool(r.max() <= tol), alternating_iterations=int(it_alt))
    return info


def _residual(dcad, faces, uv, idx) -> np.ndarray:
    """|P - Q| of vertices ``idx`` between their first two slots."""
    return np.linalg.norm(_pair_points(dcad, faces, uv, idx, 0) - _pair_points(dcad, faces, uv, idx, 1), axis=1)


def _respace(setup, dcad, uv, idx, solved_points, tol) -> int:
    """Keep the vertices spread along the new curve as along the old one
    (in place); returns the Newton iterations it took."""
    faces = setup.grid.association.faces
    points0 = setup.grid.points
    junction = setup.junction
    pos = np.zeros((len(points0), 3))
    pos[idx] = solved_points
    seeds_a, seeds_b, targets = [], [], []
    for chain, s0 in zip(junction.chains, junction.fractions):
        if len(chain) < 3 or not np.isin(chain[0], idx):
            continue
        # The new curve as the solved vertices draw it, without those the
        # Newton sent back along the chain (out of order: a polyline
        # through them doubles back, and its fractions would fold cells).
        sub = chain[_in_order(pos[chain], points0[chain])]
        s = _fractions(pos, sub)
        k = np.searchsorted(s, s0[1:-1], side="right").clip(1, len(sub) - 1)
        w = ((s0[1:-1] - s[k - 1]) / np.maximum(s[k] - s[k - 1], 1e-300))[:, None]
        inner = chain[1:-1]
        # Interpolate (u, v) on the same face: a grid from another tool
        # may list a vertex's two faces in either order along one chain.
        first = faces[chain[0], 0]
        flip_sub = (faces[sub, 0] != first)[:, None]
        ua = np.where(flip_sub, uv[sub, 1], uv[sub, 0])
        ub = np.where(flip_sub, uv[sub, 0], uv[sub, 1])
        sa = (1 - w) * ua[k - 1] + w * ua[k]
        sb = (1 - w) * ub[k - 1] + w * ub[k]
        flip = (faces[inner, 0] != first)[:, None]
        seeds_a.append(np.where(flip, sb, sa))
        seeds_b.append(np.where(flip, sa, sb))
        targets.append(inner)
    if not targets:
        return 0
    tgt = np.concatenate(targets)
    sol = solve_pairs(dcad, faces[tgt, 0], np.vstack(seeds_a), faces[tgt, 1], np.vstack(seeds_b),
                      tol=1e-2 * tol, max_iter=setup.tolerances.newton_max_iter)
    uv[tgt, 0], uv[tgt, 1] = sol.uv_a, sol.uv_b
    return int(sol.iterations.max(initial=0))


def occt_fallback(setup, dcad, bad, uv, tol) -> int:
    """Vertices the Newton left off the intersection (large motions): put
    them on OCCT's surface-surface intersection of their two deformed
    surfaces, at the curve point nearest to them, and re-solve from there
    (in place). Returns how many were placed; where the surfaces no longer
    intersect nothing is placed (the report says so)."""
    from ..cad import surface_intersection

    faces = setup.grid.association.faces
    placed = 0
    for fa, fb in sorted(set(zip(faces[bad, 0].tolist(), faces[bad, 1].tolist()))):
        sel = bad[(faces[bad, 0] == fa) & (faces[bad, 1] == fb)]
        lines = surface_intersection(dcad.faces[fa], dcad.faces[fb], 1e-3 * tol)
        if not lines:
            continue
        curve = np.vstack(lines)
        mid = 0.5 * (dcad.faces[fa].evaluate(uv[sel, 0]) + dcad.faces[fb].evaluate(uv[sel, 1]))
        _, k = cKDTree(curve).query(mid)
        target = curve[k]
        ua, _ = project_to_face(dcad.faces[fa], target, uv[sel, 0])
        ub, _ = project_to_face(dcad.faces[fb], target, uv[sel, 1])
        sol = solve_pairs(dcad, np.full(len(sel), fa), ua, np.full(len(sel), fb), ub,
                          tol=1e-2 * tol, max_iter=setup.tolerances.newton_max_iter)
        ok = sol.residual <= tol
        uv[sel[ok], 0], uv[sel[ok], 1] = sol.uv_a[ok], sol.uv_b[ok]
        placed += int(ok.sum())
    if placed:
        log.info("%d intersection vertices placed on OCCT's surface-surface intersection", placed)
    return placed
