"""Evaluation of (u, v) slots on a (possibly deformed) CAD.

Every vertex carries up to three (face, (u, v)) slots
(:class:`cadadapt.grid.carrier.Association`); these plain functions give
their points, their disagreement and the vertices' positions, and every
stage calls them instead of looping over faces itself.
"""

from __future__ import annotations

import numpy as np

from ..cad.pairs import spread
from ..cad.project import project_to_face

__all__ = ["groups", "evaluate_slot", "slot_points", "slot_derivatives", "face_spread", "positions", "distances",
           "seam_tolerance"]


def groups(values) -> list:
    """(value, indices) of each distinct value of a 1-D integer array,
    ascending, the indices ascending: one stable sort, not a comparison pass
    per value (nor numpy 2.4's hash-based ``np.unique``).

    Returns
    -------
    list of (int, (k,) int64)
    """
    values = np.asarray(values)
    if not len(values):
        return []
    order = np.argsort(values, kind="stable")
    v = values[order]
    starts = np.flatnonzero(np.r_[True, v[1:] != v[:-1]])
    return [(int(v[a]), order[a:b]) for a, b in zip(starts, np.r_[starts[1:], len(v)])]


def evaluate_slot(cad, faces: np.ndarray, uv: np.ndarray, slot: int, idx: np.ndarray) -> np.ndarray:
    """S(u, v) of vertices ``idx`` on the face in their slot ``slot``.

    Parameters
    ----------
    cad : CadModel
    faces : (N, K) int
    uv : (N, K, 2) float
    slot : int
    idx : (n,) int
        Vertices that all have a face in that slot.

    Returns
    -------
    (n, 3) float
    """
    out = np.empty((len(idx), 3))
    for face, sel in groups(faces[idx, slot]):
        out[sel] = cad.faces[face].evaluate(uv[idx[sel], slot])
    return out


def slot_points(cad, faces: np.ndarray, uv: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(n, K, 3) S(u, v) of vertices ``idx`` on each of their faces (NaN in
    empty slots)."""
    pts = np.full((len(idx), faces.shape[1], 3), np.nan)
    for slot in range(faces.shape[1]):
        has = faces[idx, slot] >= 0
        pts[has, slot] = evaluate_slot(cad, faces, uv, slot, idx[has])
    return pts


def slot_derivatives(cad, faces: np.ndarray, uv: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
    """(3, n, K, 3) S, Su and Sv of vertices ``idx`` (default: all) on each
    of their faces (NaN in empty slots), in one evaluation per face and slot.

    S is bit for bit what :func:`slot_points` gives (the compiled evaluator
    computes the point the same way at every order): a caller that needs
    the points, their distances and the derivatives of the same slots (the
    set-up) evaluates them once.
    """
    idx = np.arange(len(faces)) if idx is None else np.asarray(idx)
    out = np.full((3, len(idx), faces.shape[1], 3), np.nan)
    for slot in range(faces.shape[1]):
        has = np.flatnonzero(faces[idx, slot] >= 0)
        for face, sel in groups(faces[idx[has], slot]):
            rows = has[sel]
            out[:, rows, slot] = cad.faces[face].evaluate(uv[idx[rows], slot], 1)
    return out


def face_spread(cad, faces: np.ndarray, uv: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(n,) largest distance between the points of vertices ``idx`` on their
    faces: how far the parameter pairs of an edge or corner vertex disagree."""
    return spread(slot_points(cad, faces, uv, idx))


def positions(cad, faces: np.ndarray, uv: np.ndarray, at: np.ndarray | None = None) -> np.ndarray:
    """Vertex positions from their (u, v): S on their face, the mean of
    S over their faces where they carry several (the parameter pairs of an
    edge or corner agree to the intersection tolerance).

    Parameters
    ----------
    at : (N, K, 3) float, optional
        S(u, v) of every slot, already evaluated (:func:`slot_derivatives`);
        the same sums are taken in the same order.

    Returns
    -------
    (N, 3) float
    """
    n_faces = (faces >= 0).sum(axis=1)
    total = np.zeros((len(faces), 3))
    for slot in range(faces.shape[1]):
        idx = np.flatnonzero(faces[:, slot] >= 0)
        if len(idx):
            total[idx] += evaluate_slot(cad, faces, uv, slot, idx) if at is None else at[idx, slot]
    return total / np.maximum(n_faces, 1)[:, None]


def distances(cad, faces, uv, points, at: np.ndarray | None = None) -> np.ndarray:
    """Distance of each vertex to each of its faces, by projection.

    Independently of the (u, v) that placed the vertex (they only seed the
    projection): its distance to each of its faces' surfaces.

    Parameters
    ----------
    at : (N, K, 3) float, optional
        S(u, v) of every slot, already evaluated (:func:`slot_derivatives`):
        a vertex within the projection's stopping distance (1e-15 L) of it,
        at (u, v) inside the surface's range, is its own foot point, as
        the projection from there would find at once (a meshed grid's
        vertices all are); the others are projected.

    Returns
    -------
    (N, K) float
        Per vertex and slot (model units; NaN in empty slots).
    """
    from ..cad.pairs import parameter_bounds

    tol = 1e-15 * cad.size
    out = np.full(faces.shape, np.nan)
    for slot in range(faces.shape[1]):
        col = faces[:, slot]
        has = np.flatnonzero(col >= 0)
        for f, g in groups(col[has]):
            sel = has[g]
            if at is not None:
                lo, hi = parameter_bounds(cad.faces[f])
                d = np.linalg.norm(at[sel, slot] - points[sel], axis=1)
                own = (d <= tol) & np.all((uv[sel, slot] >= lo) & (uv[sel, slot] <= hi), axis=1)
                out[sel[own], slot] = d[own]
                sel = sel[~own]
                if not len(sel):
                    continue
            _, out[sel, slot] = project_to_face(cad.faces[f], points[sel], uv[sel, slot], tol_dist=tol)
    return out


def seam_tolerance(cad, faces: np.ndarray) -> np.ndarray:
    """(N,) how far apart the faces of each seam vertex may be as the file
    gives them: the largest OCCT tolerance of the edges between its faces
    (:meth:`~cadadapt.cad.model.CadModel.pair_tolerance`), for a vertex on
    two or three faces of one component; 0 elsewhere (a single face, or
    the junction between components, which is solved to the intersection
    tolerance).

    The standing rule puts computed vertices on the CAD to ~1e-10 L, or to
    the input's own accuracy where that is coarser: a seam that stays
    within its edge's tolerance is as closed as the file says it is
    (:func:`cadadapt.adaptation.intersection.opened_seams` leaves it, the
    checks allow it).

    Parameters
    ----------
    cad : CadModel
        The CAD as read (its tolerances are the file's).
    faces : (N, K) int
        Face slots (-1 where empty).
    """
    faces = np.asarray(faces)
    out = np.zeros(len(faces))
    # Only the vertices on several faces (a few per cent of a grid) are
    # looked at further.
    n = np.zeros(len(faces), dtype=np.int64)
    for a in range(faces.shape[1]):
        n += faces[:, a] >= 0
    multi = np.flatnonzero(n >= 2)
    sub, n = faces[multi], n[multi]
    # Components as integer codes (-1 for an empty slot): comparing an
    # object array of names row by row cost more than the rest of this.
    names = [f.component for f in cad.faces]
    code = {name: k for k, name in enumerate(dict.fromkeys(names))}
    comp = np.array([code[name] for name in names] + [-1], dtype=np.int64)
    c = comp[np.where(sub >= 0, sub, len(cad.faces))]
    one = (n >= 2) & np.all((sub < 0) | (c == c[:, :1]), axis=1)
    for a in range(faces.shape[1]):
        for b in range(a + 1, faces.shape[1]):
            sel = np.flatnonzero(one & (sub[:, a] >= 0) & (sub[:, b] >= 0))
            if len(sel):
                rows = multi[sel]
                out[rows] = np.maximum(out[rows], cad.pair_tolerance(sub[sel, a], sub[sel, b]))
    return out
