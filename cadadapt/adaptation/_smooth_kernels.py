"""Compiled (numba) kernel of the springs' factorisation: a nested
dissection order of a face's spring system (eq. 8, section 2.4).

SuperLU's minimum degree order (``MMD_AT_PLUS_A``) made the factorisation
of the springs the one stage of the first NURBS adaptation that grew much
faster than the grid: 10x its time for 4x the vertices on the F6 grids
(a 42,609-vertex face: 0.29 s). A nested dissection order of the same
matrix -- both halves of a bisection first, the vertices separating them
last, recursively -- keeps the fill about the same (3.1 M against 3.0 M
entries of L + U) but leaves it in dense separator blocks that the
supernodal factorisation works through much faster: 0.14 s there, and
5-6x the time for 4x the vertices. The bisections cut along coordinates
of the vertices (their (u, v), or their points on glued faces), which on
a surface grid gives separators of ~sqrt(n) vertices.

The order is a permutation only: the factorisation it gives solves the
same system exactly (to round-off), whatever the coordinates.

Compiled once per machine (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["dissection_order"]


@njit(cache=True, nogil=True)
def dissection_order(indptr, indices, coords, leaf):
    """A nested dissection order of a symmetric sparse matrix's graph.

    Each part of more than ``leaf`` vertices is cut at the median of one
    coordinate: the one along which the part spans the most grid spacings
    (a cut across it is then the shortest, ~ the part's extent along the
    other axes over their spacing). The order is the lower half without the
    separator, the upper half (each ordered the same way, recursively), then
    the separator: the lower half's vertices with a neighbour in the upper
    half. Ties are broken by vertex index, so the order is a function of the
    input only (deterministic).

    Parameters
    ----------
    indptr, indices : (n + 1,) int, (nnz,) int
        The matrix's sparsity pattern (CSR or CSC: symmetric).
    coords : (n, d) float
        Coordinates of the vertices (any d >= 1).
    leaf : int
        Parts of at most this many vertices (>= 1) keep their given order.

    Returns
    -------
    (n,) int64
        The order: row/column ``perm[k]`` of the matrix comes k-th.
    """
    n = len(indptr) - 1
    d = coords.shape[1]
    # The grid spacing along each axis (the mean over the graph's edges): a
    # (u, v) parameterisation may be stretched along one axis, and the part's
    # extent counts in spacings, not in parameter units.
    spacing = np.zeros(d)
    for v in range(n):
        for p in range(indptr[v], indptr[v + 1]):
            for a in range(d):
                spacing[a] += abs(coords[v, a] - coords[indices[p], a])
    for a in range(d):
        spacing[a] = 1.0 / spacing[a] if spacing[a] > 0.0 else 0.0
    # Each vertex's rank along each axis (ties by index): a part's median
    # is then an integer selection, no sort per part.
    rank = np.empty((d, n), np.int64)
    for a in range(d):
        o = np.argsort(coords[:, a], kind="mergesort")
        for t in range(n):
            rank[a, o[t]] = t
    perm = np.arange(n)
    # stamp[v] = s: v is in the upper half of cut s; -s: in its separator.
    stamp = np.zeros(n, np.int64)
    buf = np.empty(n, np.int64)
    key = np.empty(n, np.int64)
    stack = np.empty((n + 2, 2), np.int64)
    stack[0, 0], stack[0, 1] = 0, n
    top = 1
    seg = 0
    while top > 0:
        top -= 1
        lo, hi = stack[top, 0], stack[top, 1]
        m = hi - lo
        if m <= leaf:
            continue
        best, widest = 0, -1.0
        for a in range(d):
            cmin, cmax = np.inf, -np.inf
            for t in range(lo, hi):
                c = coords[perm[t], a]
                cmin, cmax = min(cmin, c), max(cmax, c)
            if (cmax - cmin) * spacing[a] > widest:
                best, widest = a, (cmax - cmin) * spacing[a]
        for t in range(m):
            key[t] = rank[best, perm[lo + t]]
        half = m // 2
        med = np.partition(key[:m], half)[half]
        seg += 1
        for t in range(lo, hi):
            if rank[best, perm[t]] >= med:
                stamp[perm[t]] = seg
        for t in range(lo, hi):
            v = perm[t]
            if stamp[v] != seg:
                for p in range(indptr[v], indptr[v + 1]):
                    if stamp[indices[p]] == seg:
                        stamp[v] = -seg
                        break
        # The lower half's interior, the upper half, the separator, each in
        # the part's present order.
        w = 0
        for t in range(lo, hi):
            if abs(stamp[perm[t]]) != seg:
                buf[w] = perm[t]
                w += 1
        n_low = w
        for t in range(lo, hi):
            if stamp[perm[t]] == seg:
                buf[w] = perm[t]
                w += 1
        n_up = w - n_low
        for t in range(lo, hi):
            if stamp[perm[t]] == -seg:
                buf[w] = perm[t]
                w += 1
        perm[lo:hi] = buf[:m]
        stack[top, 0], stack[top, 1] = lo, lo + n_low
        stack[top + 1, 0], stack[top + 1, 1] = lo + n_low, lo + n_low + n_up
        top += 2
    return perm
