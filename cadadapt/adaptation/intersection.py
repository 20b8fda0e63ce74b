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

from ..cad.pairs import alternating_newton, beyond, parameter_bounds, solve_pairs, solve_points
from ..cad.project import project_to_face
from ..grid.carrier import set_uv_on_face, uv_on_face
from .slots import face_spread, groups, positions, seam_tolerance

log = logging.getLogger(__name__)

__all__ = ["Junction", "solve", "close_seams", "junction_loops", "respace_handed_seams"]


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


def _edges_among(edges, mask):
    """The rows of ``edges`` (E, 2) with both ends in ``mask`` (N,) bool, in order."""
    return edges[mask[edges[:, 0]] & mask[edges[:, 1]]]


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


def _components_of(face_component, faces):
    """(N, K) object: the component of each slot's face (None where empty)."""
    out = np.full(faces.shape, None, dtype=object)
    on = faces >= 0
    out[on] = face_component[faces[on]]
    return out


@dataclass(frozen=True, eq=False)
class Junction:
    """The junction vertices of a grid and their chains (fixed by the grid).

    A junction vertex lies on faces of two or more components: on two faces
    along an intersection, on three at a corner (where a wing's leading- or
    trailing-edge seam meets the fuselage). Each pair of faces of different
    components that vertices share gives chains of vertices along grid
    edges; a corner ends the chains of each of its pairs.

    Attributes
    ----------
    vertices : (n,) int
        The junction vertices.
    corners : (m,) int
        Those on three faces.
    chains : list of (k,) int arrays
        Vertices of one face pair, ordered along grid edges.
    pairs : list of (int, int)
        The two faces of each chain.
    fractions : list of (k,) float arrays
        Each chain's undeformed arc-length fractions.
    seam_chains : list of (k,) int arrays
        The seams of one component that start at a corner (a wing's leading
        or trailing edge from where it meets the fuselage): the corner first,
        then the seam's vertices along grid edges to its other end.
    seam_pairs : list of (int, int)
        The two faces of each seam chain.
    seam_fractions : list of (k,) float arrays
    """

    vertices: np.ndarray
    corners: np.ndarray
    chains: list
    pairs: list
    fractions: list
    seam_chains: list
    seam_pairs: list
    seam_fractions: list

    @classmethod
    def build(cls, grid, face_component) -> "Junction":
        """The junction of ``grid`` (SurfaceGrid) for the components
        ``face_component`` ((F,) object: the component of each face)."""
        faces = grid.association.faces
        comp = _components_of(face_component, faces)
        k = faces.shape[1]
        pair_keys = set()
        mixed = np.zeros(len(faces), dtype=bool)
        for i in range(k):
            for j in range(i + 1, k):
                sel = (faces[:, j] >= 0) & (comp[:, i] != comp[:, j])
                mixed |= sel
                pair_keys |= {tuple(sorted(p)) for p in set(zip(faces[sel, i].tolist(), faces[sel, j].tolist()))}
        idx = np.flatnonzero(mixed)
        corners = idx[(faces[idx] >= 0).sum(axis=1) == 3]
        chains, pairs = [], []
        # The edges between junction vertices, once (in the grid's order):
        # each pair's chains need no other, and a pass over every edge of
        # the grid per pair cost more than the chains.
        edges = _edges_among(grid.edges, mixed)
        for fa, fb in sorted(pair_keys):
            on_both = idx[np.any(faces[idx] == fa, axis=1) & np.any(faces[idx] == fb, axis=1)]
            for ch in _chains(on_both, edges):
                chains.append(ch)
                pairs.append((fa, fb))
        seam_chains, seam_pairs = _seam_chains(grid, comp, idx, corners)
        return cls(idx, corners, chains, pairs, [_fractions(grid.points, ch) for ch in chains],
                   seam_chains, seam_pairs, [_fractions(grid.points, ch) for ch in seam_chains])


def junction_loops(junction, face: int, others, edges) -> list:
    """The closed loops the junction draws on ``face``: its chains with a
    face of ``others`` (a wing's upper, lower and trailing-edge faces on the
    fuselage), joined end to end at the corners they share.

    Returns
    -------
    list of (k,) int arrays
        Each loop's vertices in order (open ends that do not close a loop are
        left out: they bound no region).
    """
    pieces = [ch for ch, (a, b) in zip(junction.chains, junction.pairs)
              if (a == face and b in others) or (b == face and a in others)]
    # The edges as sorted 1-D keys (lo * n + hi), searched only for the
    # few chain ends: no Python set of every edge.
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    n = int(edges.max(initial=0)) + 1
    keys = np.sort(np.minimum(edges[:, 0], edges[:, 1]) * n + np.maximum(edges[:, 0], edges[:, 1]))

    def joined(x, y):
        if x == y:
            return True
        lo, hi = min(x, y), max(x, y)
        if hi >= n:
            return False
        k = lo * n + hi
        i = int(np.searchsorted(keys, k))
        return i < len(keys) and int(keys[i]) == k

    loops, used = [], [False] * len(pieces)
    for i, ch in enumerate(pieces):
        if used[i]:
            continue
        used[i] = True
        loop = list(ch)
        while not (len(loop) > 2 and joined(int(loop[-1]), int(loop[0]))):
            nxt = next((k for k, c in enumerate(pieces) if not used[k] and (c[0] == loop[-1] or c[-1] == loop[-1])),
                       None)
            if nxt is None:
                loop = None
                break
            used[nxt] = True
            c = pieces[nxt] if pieces[nxt][0] == loop[-1] else pieces[nxt][::-1]
            loop.extend(int(v) for v in c[1:])
        if loop is not None and len(loop) > 2:
            if loop[-1] == loop[0]:
                loop = loop[:-1]
            loops.append(np.asarray(loop))
    return loops


def _seam_chains(grid, comp, junction, corners):
    """The seams of one component that start at a junction corner: for each
    corner and each pair of its faces of one component, the chain of the
    vertices on both faces (not on the junction) that leaves the corner."""
    faces = grid.association.faces
    is_junction = np.zeros(len(faces), dtype=bool)
    is_junction[junction] = True
    # Seam vertices are on two or three faces: the few the chains are made
    # of, and the only edges they use.
    on_several = (faces >= 0).sum(axis=1) >= 2
    multi = np.flatnonzero(on_several)
    edges = _edges_among(grid.edges, on_several) if len(corners) else None
    out, pairs = [], []
    for c in corners.tolist():
        for i in range(3):
            for j in range(i + 1, 3):
                if comp[c, i] != comp[c, j]:
                    continue
                fa, fb = sorted((int(faces[c, i]), int(faces[c, j])))
                on_both = multi[np.any(faces[multi] == fa, axis=1) & np.any(faces[multi] == fb, axis=1)
                                & (~is_junction[multi] | (multi == c))]
                for ch in _chains(on_both, edges):
                    if len(ch) < 3 or c not in (ch[0], ch[-1]):
                        continue
                    out.append(ch if ch[0] == c else ch[::-1])
                    pairs.append((fa, fb))
    return out, pairs


def solve(setup, dcad, uv: np.ndarray, moving: np.ndarray) -> dict:
    """Re-solve the moving junction vertices on the deformed CAD, in place.

    Vertices on two faces are re-solved as the module docstring says;
    corners (three faces) by the Newton of
    :func:`cadadapt.cad.pairs.solve_points` on all three surfaces (six
    unknowns, six equations) from their old parameters; the chains between
    them are then re-spaced.

    Parameters
    ----------
    setup : Setup
    dcad : CadModel
        The deformed CAD.
    uv : (N, 3, 2) float
        Working (u, v) slots; the moving vertices' slots are rewritten.
    moving : (n,) int
        Junction vertices with a deformed face on one side.

    Returns
    -------
    dict
        ``n_vertices, n_corners, max_residual, max_iterations, converged,
        alternating_iterations, n_occt_fallback`` (model units).
    """
    faces = setup.grid.association.faces
    corner = (faces[moving] >= 0).sum(axis=1) == 3
    corners, two = moving[corner], moving[~corner]
    info = {"n_vertices": int(len(moving)), "n_corners": int(len(corners)), "max_residual": 0.0,
            "max_iterations": 0, "converged": True}
    if not len(moving):
        return info
    tol = setup.tolerances.absolute("intersection", dcad.size)
    # Where the deformed faces carry the vertices at their old (u, v): a
    # chain whose solve moved nothing from there is left as it is (a zero or
    # a seam-only deformation gives the grid back exactly).
    carried = positions(dcad, faces, uv)
    solved = np.zeros((len(faces), 3))
    iters = it_alt = 0
    if len(corners):
        sol3 = solve_points(dcad, faces[corners], uv[corners], tol=1e-2 * tol,
                            max_iter=setup.tolerances.newton_max_iter)
        uv[corners] = sol3.uv
        solved[corners] = sol3.points
        iters = int(sol3.iterations.max(initial=0))
    if len(two):
        solved[two], it_alt, it_two = _solve_two(setup, dcad, uv, two, tol)
        iters = max(iters, it_two)
    slid = np.zeros(len(faces), dtype=bool)
    slid[moving] = np.linalg.norm(solved[moving] - carried[moving], axis=1) > tol
    iters = max(iters, _respace(setup, dcad, uv, moving, solved, slid, tol))
    iters = max(iters, _respace_seams(setup, dcad, uv, corners[slid[corners]], solved, tol))
    r = face_spread(dcad, faces, uv, moving)
    n_fallback = 0
    lost = (r > tol) & ~corner
    if lost.any():
        n_fallback = occt_fallback(setup, dcad, moving[lost], uv, tol)
        r = face_spread(dcad, faces, uv, moving)
    info["n_occt_fallback"] = n_fallback
    info.update(max_residual=float(r.max()), max_iterations=int(it_alt + iters),
                converged=bool(r.max() <= tol), alternating_iterations=int(it_alt))
    return info


def opened_seams(setup, dcad, uv: np.ndarray):
    """The vertices on two or three faces of one component (not on the
    junction) whose faces the deformation pulled apart, at ``uv``: farther
    apart than in the input by more than the intersection tolerance, and
    farther than the file's tolerance of their edge
    (:func:`~cadadapt.adaptation.slots.seam_tolerance`).

    Returns
    -------
    seam : (k,) int
    n_faces : (N,) int
        Faces per vertex.
    tol : float
        The intersection tolerance (model units).
    """
    faces = setup.grid.association.faces
    n_faces = (faces >= 0).sum(axis=1)
    touched = np.isin(faces, np.asarray(dcad.deformed_faces, dtype=int)).any(axis=1)
    seam = np.flatnonzero((n_faces >= 2) & touched & ~np.isin(np.arange(len(faces)), setup.junction.vertices))
    tol = setup.tolerances.absolute("intersection", dcad.size)
    # Only where the deformation opened the seam: a vertex whose faces meet
    # as closely as in the input (a held seam, a file's own gap) keeps its
    # parameters; re-solving it would slide it along the edge (seen: slivers
    # on a thin trailing-edge face flipped by a 1e-6 slide). Nor where the
    # opening stays within the edge's own tolerance in the file: the faces
    # meet there as well as the file says they do, and a re-solve may slide
    # the vertex far along an edge the file's geometry meets only roughly
    # (ONERA M6's IGES: the bump's tail opened the trailing-edge seam by
    # 3e-10 L, its tolerance 2.4e-8 L; the re-solve collapsed three
    # vertices onto one point up to 2.6 mm away, 7 inverted cells).
    before = face_spread(setup.cad, faces, setup.grid.association.uv, seam)
    allowed = np.maximum(before + tol, seam_tolerance(setup.cad, faces[seam]))
    widened = face_spread(dcad, faces, uv, seam) > allowed
    return seam[widened], n_faces, tol


def close_seams(setup, dcad, uv: np.ndarray) -> dict:
    """Re-solve the vertices on two or three faces of one component (seams,
    and corners where a seam meets another face) that the deformation pulled
    apart, from their old parameters, in place.

    A seam held by pole rows stays as closed as it was and is left alone;
    where a deformed face no longer passes through the old point (a corner
    where it touches another face at a vertex only, a seam the holding does
    not cover exactly), the vertex goes to the nearest point common to its
    faces. Where they no longer meet at all, the opening is left and the
    checks report it (``max_gap``).

    Returns
    -------
    dict
        ``n_vertices`` re-solved, ``max_residual`` after (model units).
    """
    faces = setup.grid.association.faces
    seam, n_faces, tol = opened_seams(setup, dcad, uv)
    info = {"n_vertices": int(len(seam)), "max_residual": 0.0}
    for k in (2, 3):
        sel = seam[n_faces[seam] == k]
        if len(sel):
            sol = solve_points(dcad, faces[sel, :k], uv[sel, :k], tol=1e-2 * tol,
                               max_iter=setup.tolerances.newton_max_iter)
            uv[sel, :k] = sol.uv
            info["max_residual"] = max(info["max_residual"], float(sol.residual.max()))
    return info


def _solve_two(setup, dcad, uv, idx, tol):
    """Junction vertices on two faces (in place): the alternating scheme
    with the deformed face held first, the quadratic finish, and the direct
    Newton where the former slid a vertex along the curve. Returns the
    solved points and the iterations (alternating, Newton)."""
    faces = setup.grid.association.faces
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
    return sol.points, it_alt, int(sol.iterations.max(initial=0))


def _respace(setup, dcad, uv, moving, solved, slid, tol) -> int:
    """Keep the junction vertices spread along the new curve as along the
    old one (in place); returns the Newton iterations it took.

    Each chain between two solved ends is re-drawn through its solved
    vertices, and its inner vertices are put at their old arc-length
    fractions along it (their (u, v) on the chain's two faces interpolated,
    then solved on both)."""
    j = setup.junction
    # Only a chain that moved: one of its two faces deformed (a corner
    # ending it may move with another chain), and the solve slid a vertex of
    # it away from where the deformed faces carried it.
    todo = [(ch, pair, s0) for ch, pair, s0 in zip(j.chains, j.pairs, j.fractions)
            if len(ch) >= 3 and np.isin(ch, moving).all() and slid[ch].any()]
    return _respace_chains(setup, dcad, uv, todo, solved, tol)


def _respace_seams(setup, dcad, uv, corners, solved, tol) -> int:
    """Slide the seams that start at a moving corner along their own curve
    (in place): the corner moved along the wing's leading or trailing edge
    (the wing pushed into the fuselage slides the junction out along it), and
    the seam's vertices follow it, spread as before between the corner's new
    place and the seam's far end (which stays). Without it the corner would
    pass its held neighbours and fold the cells between them."""
    j = setup.junction
    faces = setup.grid.association.faces
    todo = []
    pts = solved.copy()
    for ch, pair, s0 in zip(j.seam_chains, j.seam_pairs, j.seam_fractions):
        if ch[0] not in corners:
            continue
        # The seam's own vertices where the deformed faces put them (a held
        # seam: on its new curve already), its corner where it was solved.
        inner = ch[1:]
        pts[inner] = 0.5 * (_pair_point(dcad, faces, uv, inner, pair[0]) + _pair_point(dcad, faces, uv, inner, pair[1]))
        todo.append((ch, pair, s0))
    return _respace_chains(setup, dcad, uv, todo, pts, tol)


def respace_handed_seams(setup, dcad, faces: np.ndarray, uv: np.ndarray, uv_before: np.ndarray,
                         handed: np.ndarray) -> int:
    """Slide again the seams that start at a corner the hand-over moved
    (in place): :func:`solve` slid them after a corner solve that stopped at
    its fixed face's bound (the trailing-edge corner carried past a
    fuselage split), so they followed a corner that was then handed to the
    neighbouring patch elsewhere. Their inner vertices go back to
    ``uv_before`` (before :func:`solve`) and follow the corner's new place
    (:func:`_respace_seams`): left as they were, the seam's first vertex
    stays near the corner's failed point, past its neighbours, and folds the
    cells between them.

    Parameters
    ----------
    setup : Setup
    dcad : CadModel
    faces : (N, 3) int
        Working face slots (the hand-over's).
    uv : (N, 3, 2) float
        Working (u, v) slots, the junction solved and handed over.
    uv_before : (N, 3, 2) float
        The slots before :func:`solve`.
    handed : (m,) int
        The vertices handed over.

    Returns
    -------
    int
        Newton iterations taken.
    """
    j = setup.junction
    corners = np.intersect1d(j.corners, handed)
    if not len(corners):
        return 0
    for ch in j.seam_chains:
        if ch[0] in corners:
            uv[ch[1:]] = uv_before[ch[1:]]
    solved = np.zeros((len(faces), 3))
    solved[corners] = positions(dcad, faces[corners], uv[corners])
    tol = setup.tolerances.absolute("intersection", dcad.size)
    return _respace_seams(setup, dcad, uv, corners, solved, tol)


def _pair_point(dcad, faces, uv, idx, face):
    return dcad.faces[face].evaluate(uv_on_face(faces, uv, face, idx))


def _respace_chains(setup, dcad, uv, chains, solved, tol) -> int:
    """Put the inner vertices of each (chain, (fa, fb), old fractions) at
    their old arc-length fractions along the polyline through ``solved``
    (its vertices that went back along it left out), on both faces."""
    faces = setup.grid.association.faces
    points0 = setup.grid.points
    seeds_a, seeds_b, targets, fa_all, fb_all = [], [], [], [], []
    for chain, (fa, fb), s0 in chains:
        # The new curve as the solved vertices draw it, without those the
        # Newton sent back along the chain (out of order: a polyline
        # through them doubles back, and its fractions would fold cells).
        sub = chain[_in_order(solved[chain], points0[chain])]
        s = _fractions(solved, sub)
        k = np.searchsorted(s, s0[1:-1], side="right").clip(1, len(sub) - 1)
        w = ((s0[1:-1] - s[k - 1]) / np.maximum(s[k] - s[k - 1], 1e-300))[:, None]
        inner = chain[1:-1]
        two = (faces[inner] >= 0).sum(axis=1) == 2
        # (u, v) on the chain's own two faces, in whatever slots a vertex
        # holds them (grids from other tools list them in either order).
        ua, ub = uv_on_face(faces, uv, fa, sub), uv_on_face(faces, uv, fb, sub)
        seeds_a.append(((1 - w) * ua[k - 1] + w * ua[k])[two])
        seeds_b.append(((1 - w) * ub[k - 1] + w * ub[k])[two])
        targets.append(inner[two])
        fa_all.append(np.full(int(two.sum()), fa))
        fb_all.append(np.full(int(two.sum()), fb))
    if not targets or not sum(len(t) for t in targets):
        return 0
    tgt = np.concatenate(targets)
    fa, fb = np.concatenate(fa_all), np.concatenate(fb_all)
    sa, sb = np.vstack(seeds_a), np.vstack(seeds_b)
    sol = solve_pairs(dcad, fa, sa, fb, sb, tol=1e-2 * tol, max_iter=setup.tolerances.newton_max_iter)
    keep = seam_seeds_kept(setup, dcad, fa, sa, fb, sb, sol.points, tol)
    if keep.any():
        sol.uv_a[keep], sol.uv_b[keep] = sa[keep], sb[keep]
    for f, new in ((fa, sol.uv_a), (fb, sol.uv_b)):
        for face in np.unique(f):
            sel = f == face
            set_uv_on_face(faces, uv, int(face), tgt[sel], new[sel])
    return int(sol.iterations.max(initial=0))


def seam_seeds_kept(setup, dcad, fa, ua, fb, ub, solved, tol) -> np.ndarray:
    """(n,) bool: the re-spaced seam vertices that keep their seeds instead
    of the solve's (:func:`_respace_chains`).

    A seam of one component whose seeds (``ua`` on faces ``fa``, ``ub`` on
    ``fb``) already meet within its edge's tolerance in the file
    (:func:`~cadadapt.adaptation.slots.seam_tolerance`) keeps them where
    the solve took the vertex much farther than that (to ``solved``):
    faces that meet only to the file's tolerance may meet exactly at a
    single point of the edge, where the Newton, a parameter held at its
    bound, takes every vertex (ONERA M6's IGES: its trailing-edge seam
    re-spaced from a corner the bump moved, a vertex sent 2.3 mm onto its
    neighbour, 5 inverted cells). Where the file's faces meet exactly the
    solve does not slide, and nothing is kept.
    """
    own = seam_tolerance(setup.cad, np.c_[fa, fb])
    keep = np.zeros(len(fa), dtype=bool)
    if not (own > 0).any():
        return keep
    pa, pb = np.empty((len(fa), 3)), np.empty((len(fa), 3))
    for f, seeds, out in ((fa, ua, pa), (fb, ub, pb)):
        for face, sel in groups(f):
            out[sel] = dcad.faces[face].evaluate(seeds[sel])
    apart = np.linalg.norm(pa - pb, axis=1)
    slid = np.linalg.norm(solved - 0.5 * (pa + pb), axis=1) > 10.0 * apart + tol
    return (own > 0) & (apart <= own) & slid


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
