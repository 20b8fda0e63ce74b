"""Crossing patches: vertices handed to the neighbouring face of their
component (issue 12, point 2; the question the paper's section 5 leaves open).

A component split into several faces (a fuselage in two patches, the split
just aft of the wing) has seams the junction may have to cross: a wing moved
aft carries its trailing edge onto the next patch. Face by face, the
adaptation cannot follow (a vertex's (u, v) reach the bound of its face's
range, and the report refuses with ``n_outside_face``). Here instead:

1. a junction vertex whose fixed-side (u, v) reached a bound of its face, or
   did not converge there, is re-solved on the same moved face(s) and a
   neighbour across a *glued* seam (:func:`glued_neighbours`), seeded by
   projecting the point where the moved face carries it onto the neighbour;
   it is handed over only where that converges and the neighbour's trimmed
   face holds the point (:func:`hand_over_junction`);
2. the fixed component's grid around it is smoothed over the union of the
   touched faces and their glued neighbours at once, by the springs of
   eq. (8)-(10) in 3-D displacement form (the charts glued along the seams:
   the seam's own vertices are free), then every free vertex is projected
   back onto the component, on its own face or on the neighbour whose
   trimmed face holds the foot point (:func:`smooth_glued`).

Both only run where the face-by-face path would refuse, so every result it
gives stays as it was. The working copy of the face slots that this changes
goes on to the positions, the checks and the result's association.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial import cKDTree

from ..cad.pairs import beyond, parameter_bounds, solve_points, surface_range
from ..cad.project import project_to_face
from .smooth import FaceSmoother

log = logging.getLogger(__name__)

__all__ = ["glued_neighbours", "glued_union", "hand_over_junction", "smooth_glued", "GLUE_ANGLE_DEG"]

#: Largest fold angle of a seam whose two faces are smoothed as one chart: a
#: tangent split of one smooth surface. A folded seam (a cap on its body)
#: is a feature line the grid must keep, so it stays a Dirichlet boundary.
GLUE_ANGLE_DEG = 5.0


def glued_neighbours(cad, face: int) -> list:
    """Faces of ``face``'s component across a tangent seam (fold angle below
    :data:`GLUE_ANGLE_DEG`): where its vertices may be handed over."""
    out = []
    for e in cad.edges_of(face, kind="seam"):
        g = e.other(face)
        if (g != face and np.isfinite(e.angle_deg) and e.angle_deg <= GLUE_ANGLE_DEG
                and cad.faces[g].component == cad.faces[face].component and g not in out):
            out.append(int(g))
    return out


def glued_union(cad, faces) -> list:
    """``faces`` and every face reached from them across glued seams, sorted."""
    todo, seen = [int(f) for f in faces], set()
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        todo.extend(glued_neighbours(cad, f))
    return sorted(seen)


def _metric_tol(face, uv, length):
    """(n, 2) |Su|, |Sv| at ``uv`` (``length`` is then measured on the surface)."""
    _, su, sv = face.evaluate(uv, 1)
    return np.c_[np.linalg.norm(su, axis=1), np.linalg.norm(sv, axis=1)]


def _seed_on(dcad, face: int, points, tree_cache: dict):
    """(u, v) seeds of ``points`` on ``face``: its nearest sample inside the
    trimmed face (the deformed surface's, when it moved)."""
    if face not in tree_cache:
        uv = dcad.face_samples(face, 48)
        tree_cache[face] = (cKDTree(dcad.faces[face].evaluate(uv)), uv)
    tree, uv = tree_cache[face]
    _, k = tree.query(points)
    return uv[k]


def _holds(face, uv, tol_len) -> np.ndarray:
    """The trimmed face holds (u, v), to ``tol_len`` on the surface."""
    if not len(uv):
        return np.zeros(0, dtype=bool)
    return face.contains(uv, tol=tol_len, metric=_metric_tol(face, uv, tol_len))


def _at_bound(face, uv_old, uv_new) -> np.ndarray:
    """(n,) a parameter of ``uv_new`` is at a bound of the face's range that
    ``uv_old`` was not at (as :func:`cadadapt.adaptation.intersection._reached_bound`)."""
    lo, hi = parameter_bounds(face)
    eps = 1e-4 * np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    new_lo, new_hi = beyond(uv_new, lo, hi, eps)
    old_lo, old_hi = beyond(uv_old, lo, hi, eps)
    return np.any((new_lo & ~old_lo) | (new_hi & ~old_hi), axis=1)


def hand_over_junction(setup, dcad, faces: np.ndarray, uv: np.ndarray, moving: np.ndarray) -> np.ndarray:
    """Hand the junction vertices that left their fixed face across a glued
    seam to the neighbour face (in place on ``faces`` and ``uv``).

    A moving junction vertex is a candidate where its (u, v) on a face of a
    component that did not move reached a bound of that face's range (or
    its faces do not meet after the solve) and that face has glued
    neighbours. The point where its moved face(s) carry it (their deformed
    surfaces at its old (u, v): exact for a rigid motion) is projected onto
    each neighbour, and the vertex re-solved on the moved faces and the
    neighbour by the minimum-norm Newton of
    :func:`~cadadapt.cad.pairs.solve_points` (eq. 3; six unknowns at a
    corner). It is handed over where that converges to the intersection
    tolerance and the neighbour's trimmed face holds the point (to the
    intersection tolerance, measured on the surface); otherwise it is left,
    and the report refuses it as before.

    Parameters
    ----------
    setup : Setup
    dcad : CadModel
        The deformed CAD.
    faces : (N, 3) int
        Working face slots (a copy of the association's).
    uv : (N, 3, 2) float
        Working (u, v) slots, the junction already solved face by face.
    moving : (n,) int
        The moving junction vertices.

    Returns
    -------
    (m,) int
        The vertices handed over.
    """
    if not len(moving):
        return np.zeros(0, dtype=int)
    faces0, uv0 = setup.grid.association.faces, setup.grid.association.uv
    deformed = set(int(f) for f in dcad.deformed_faces)
    moved_comps = {setup.face_component[f] for f in deformed}
    tol = setup.tolerances.absolute("intersection", dcad.size)
    from .slots import face_spread

    spread = face_spread(dcad, faces, uv, moving)
    cand = []                                            # (vertex, slot)
    for s in range(faces.shape[1]):
        f_col = faces[moving, s]
        for f in np.unique(f_col[f_col >= 0]):
            f = int(f)
            if setup.face_component[f] in moved_comps or not glued_neighbours(setup.cad, f):
                continue
            sel = np.flatnonzero(f_col == f)
            off = _at_bound(dcad.faces[f], uv0[moving[sel], s], uv[moving[sel], s]) | (spread[sel] > tol)
            cand.extend((int(moving[i]), s) for i in sel[off])
    if not cand:
        return np.zeros(0, dtype=int)
    # The whole chains they are on: the face-by-face solve re-spaced them
    # along a curve that stopped at the bound, so each of their vertices is
    # solved again from where its moved faces carry it.
    bad = {v for v, _ in cand}
    slot_of = dict(cand)
    is_moving = np.zeros(len(faces), dtype=bool)
    is_moving[moving] = True
    for ch, pair in zip(setup.junction.chains, setup.junction.pairs):
        if bad.intersection(ch.tolist()):
            for v in ch[is_moving[ch]].tolist():
                for t in range(faces.shape[1]):
                    f = faces0[v, t]
                    if f >= 0 and setup.face_component[f] not in moved_comps and glued_neighbours(setup.cad, int(f)):
                        slot_of.setdefault(int(v), t)
    handed = []
    cache: dict = {}
    by_face: dict = {}
    for v, s in slot_of.items():
        by_face.setdefault((int(faces0[v, s]), s), []).append(v)
    slide = 1e-4 * dcad.size
    for (f, s), verts in sorted(by_face.items()):
        verts = np.asarray(sorted(verts))
        k = (faces0[verts] >= 0).sum(axis=1)
        # Where the moved faces carry the vertex: their deformed surfaces
        # at its old parameters, averaged over them.
        carried = np.zeros((len(verts), 3))
        n_moved = np.zeros(len(verts))
        for t in range(faces.shape[1]):
            on = (faces0[verts, t] >= 0) & (t != s)
            for g in np.unique(faces0[verts[on], t]):
                sel = on & (faces0[verts, t] == g)
                carried[sel] += dcad.faces[int(g)].evaluate(uv0[verts[sel], t])
                n_moved[sel] += 1
        carried /= np.maximum(n_moved, 1)[:, None]
        trials = [f] + glued_neighbours(setup.cad, f)
        feet = {}
        for g in trials:
            seed = uv0[verts, s] if g == f else _seed_on(dcad, g, carried, cache)
            feet[g] = project_to_face(dcad.faces[g], carried, seed, tol_dist=1e-3 * tol)
        # How far the fixed component is from the carried point: a solution
        # much farther than that slid along the curve (to where it crosses
        # the seam, say) and is no hand-over.
        d_ref = np.min([feet[g][1] for g in trials], axis=0)
        best_g = np.full(len(verts), -1)
        best_uv = np.full((len(verts), 3, 2), np.nan)
        for g in trials:
            face_g = dcad.faces[g]
            trial_f = faces0[verts].copy()
            trial_f[:, s] = g
            trial_uv = uv0[verts].copy()
            trial_uv[:, s] = feet[g][0]
            for n in (2, 3):
                sel = np.flatnonzero((k == n) & (best_g < 0))
                if not len(sel):
                    continue
                # The slots in use are the first n (the association fills them in order).
                sol = solve_points(dcad, trial_f[sel, :n], trial_uv[sel, :n], tol=1e-2 * tol,
                                   max_iter=setup.tolerances.newton_max_iter)
                near = np.linalg.norm(sol.points - carried[sel], axis=1) <= 3.0 * d_ref[sel] + slide
                if g == f:
                    # Its own face keeps it where the solve stays off the bound.
                    ok = ~_at_bound(face_g, uv0[verts[sel], s], sol.uv[:, s])
                else:
                    ok = _holds(face_g, sol.uv[:, s], tol)
                take = ok & near & (sol.residual <= tol)
                best_uv[sel[take], :n] = sol.uv[take]
                best_g[sel[take]] = g
        got = best_g >= 0
        for i in np.flatnonzero(got):
            v = verts[i]
            n = int(k[i])
            faces[v, s] = best_g[i]
            uv[v, :n] = best_uv[i, :n]
        handed.extend(verts[got & (best_g != f)].tolist())
    handed = np.asarray(sorted(set(handed)), dtype=int)
    if len(handed):
        log.info("%d junction vertices handed over to the neighbouring face of their component", len(handed))
    return handed


def smooth_glued(setup, dcad, faces: np.ndarray, uv: np.ndarray, points: np.ndarray, union, cache: dict):
    """Spring smoothing over faces glued along their seams, in 3-D
    displacement form, then every free vertex projected back onto the CAD
    (in place on ``faces`` and ``uv``).

    The system is that of eq. (8)-(9) with stiffness |x_i^0 - a^0|^-2 on the
    grid's undeformed 3-D points (:class:`~cadadapt.adaptation.smooth.FaceSmoother`,
    the same blended affine part for a rigid motion). Free: the vertices
    all of whose faces are in ``union`` and that are not on the junction
    (a glued seam's vertices too); Dirichlet: the junction (its solved
    motion) and the union's outer boundary (held). Each free vertex then
    goes to the foot of its smoothed point on its own face, or, where that
    face's trimming does not hold it, on the face of the union whose
    trimmed face does (the nearest such); where neither, it stays on its own
    face if the foot is inside that surface's range (trimming stale where
    the junction moved: the wing's old footprint), and is reported outside
    otherwise. A vertex whose feet on its two glued faces meet stays on both
    (the seam keeps its vertices where the smoothing leaves them on it).
    Positions are then S(u, v) of the new slots (:func:`~cadadapt.adaptation.slots.positions`).

    Parameters
    ----------
    setup : Setup
    dcad : CadModel
    faces, uv : working slots (N, 3), (N, 3, 2)
    points : (N, 3) float
        Current positions (the junction's solved ones: its Dirichlet values).
    union : list of int
        The glued faces.
    cache : dict
        Factorisations, keyed by the union (reused for the next deformation).

    Returns
    -------
    free : (m,) int
        The vertices smoothed.
    outside : (k,) int
        Those no face of the union holds.
    """
    faces0 = setup.grid.association.faces
    uv0 = setup.grid.association.uv
    x0 = setup.grid.points
    key = tuple(union)
    in_u = np.isin(faces0, union) & (faces0 >= 0)
    on_u = in_u.any(axis=1)
    if key not in cache:
        idx = np.flatnonzero(on_u)
        junction = np.zeros(len(faces0), dtype=bool)
        junction[setup.junction.vertices] = True
        all_in = (in_u | (faces0 < 0)).all(axis=1)
        free = all_in[idx] & ~junction[idx]
        mask = np.zeros(len(faces0), dtype=bool)
        mask[idx] = True
        e = setup.grid.edges
        e = e[mask[e[:, 0]] & mask[e[:, 1]]]
        cache[key] = FaceSmoother.build(-1, idx, x0[idx], free, e)
    sm = cache[key]
    idx = sm.vertices
    fixed, free = idx[~sm.free], idx[sm.free]
    moving = np.isin(fixed, setup.junction.vertices)
    delta = points[fixed] - x0[fixed]
    delta[~moving] = 0.0
    target = x0[free] + sm.displace(x0[fixed], delta, moving, x0[free])
    L = dcad.size
    tol = setup.tolerances.absolute("intersection", L)
    n0 = (faces0[free] >= 0).sum(axis=1)
    own = faces0[free, 0]
    feet, held, ranged = {}, {}, {}
    cache_seed: dict = {}
    for g in union:
        face = dcad.faces[g]
        seed = uv_on(faces0, uv0, g, free)
        nos = np.isnan(seed).any(axis=1)
        if nos.any():
            seed[nos] = _seed_on(dcad, g, target[nos], cache_seed)
        ug, d = project_to_face(face, target, seed, tol_dist=1e-15 * L)
        feet[g] = (ug, d)
        lo, hi = surface_range(face)
        below, above = beyond(ug, lo, hi, 1e-9 * np.where(np.isfinite(hi - lo), hi - lo, 1.0))
        ranged[g] = ~np.any(below | above, axis=1)
        held[g] = _holds(face, ug, tol)
    rows = np.arange(len(free))
    d_own = np.empty(len(free))
    own_ok = np.zeros(len(free), dtype=bool)
    own_range = np.zeros(len(free), dtype=bool)
    for g in np.unique(own):
        sel = own == g
        d_own[sel] = feet[int(g)][1][sel]
        own_range[sel] = ranged[int(g)][sel]
        # Held by its own trimmed face, and not just at a bound of its
        # surface it was pushed against (the foot of a point past the seam).
        own_ok[sel] = held[int(g)][sel] & (ranged[int(g)][sel] | (feet[int(g)][1][sel] <= tol))
    best_f = np.where(own_ok, own, -1)
    best_uv = np.where(own_ok[:, None], feet_of(feet, own, rows), np.nan)
    best_d = np.where(own_ok, d_own, np.inf)
    for g in union:
        ug, d = feet[g]
        # A neighbour takes the vertex where its trimmed face holds the foot
        # and that foot is no farther than the one on the vertex's own
        # surface (a foot on the neighbour's edge, far from a point inside
        # the own face's stale trimming, is no foot).
        take = ~own_ok & (own != g) & held[g] & (d <= d_own + tol) & (d < best_d)
        best_d[take], best_f[take], best_uv[take] = d[take], g, ug[take]
    # Stale trimming on the vertex's own face (the moved component's old
    # footprint): its own surface, inside its range, holds it.
    stale = (best_f < 0) & own_range
    if stale.any():
        best_f[stale] = own[stale]
        best_uv[stale] = feet_of(feet, own[stale], np.flatnonzero(stale))
    out = best_f < 0
    if out.any():
        # No face holds them: left on their own face at the clamped foot
        # (the report refuses them, ``n_outside_face``).
        best_f[out] = own[out]
        best_uv[out] = feet_of(feet, own[out], np.flatnonzero(out))
    faces[free] = -1
    uv[free] = np.nan
    faces[free, 0] = best_f
    uv[free, 0] = best_uv
    # Seam vertices that stay on their seam: their feet on both faces meet
    # and both trimmed faces hold them.
    two = np.flatnonzero((n0 == 2) & ~out)
    if len(two):
        fa, fb = faces0[free[two], 0], faces0[free[two], 1]
        ua, ub = feet_of(feet, fa, two), feet_of(feet, fb, two)
        keep = np.linalg.norm(_eval_rows(dcad, fa, ua) - _eval_rows(dcad, fb, ub), axis=1) <= tol
        for g in np.unique(np.r_[fa, fb]):
            for f_ids, u_ids in ((fa, ua), (fb, ub)):
                sel = np.flatnonzero(keep & (f_ids == g))
                if len(sel):
                    keep[sel] &= _holds(dcad.faces[int(g)], u_ids[sel], tol)
        if keep.any():
            sel = two[keep]
            sol = solve_points(dcad, np.c_[fa[keep], fb[keep]], np.stack([ua[keep], ub[keep]], axis=1),
                               tol=1e-2 * tol, max_iter=setup.tolerances.newton_max_iter)
            good = sol.residual <= tol
            faces[free[sel[good]], 0], faces[free[sel[good]], 1] = fa[keep][good], fb[keep][good]
            uv[free[sel[good]], :2] = sol.uv[good]
    return free, free[out]


def uv_on(faces, uv, face, idx):
    from ..grid.carrier import uv_on_face

    return uv_on_face(faces, uv, face, idx)


def feet_of(feet: dict, face_ids, rows) -> np.ndarray:
    """(u, v) of rows ``rows`` of the free vertices on faces ``face_ids``
    (per row), from the projections ``feet`` made."""
    out = np.empty((len(rows), 2))
    for g in np.unique(face_ids):
        sel = face_ids == g
        out[sel] = feet[int(g)][0][rows[sel]]
    return out


def _eval_rows(dcad, face_ids, uv):
    out = np.empty((len(face_ids), 3))
    for g in np.unique(face_ids):
        sel = face_ids == g
        out[sel] = dcad.faces[int(g)].evaluate(uv[sel])
    return out
