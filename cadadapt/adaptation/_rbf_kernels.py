"""Compiled (numba) kernels of the RBF interpolation: the sum of eq. (15)
without the dense evaluation matrix.

``h(x_i) = sum_j phi(|x_i - c_j|) w_j`` was ``phi(cdist(x, c)) @ w``: a
(m, n) distance matrix written, read back by the kernel function into a
second one, and read again by the product -- three passes over m n floats
for 2 m n k flops. Here each row is one pass over the centres with the
kernel function applied on the fly: no matrix, and 5-10x less time.

Rows are split over Python threads (the kernels release the GIL) rather
than a numba thread pool, which would not survive the forked CAD reads
(:mod:`cadadapt.cad.isolate`).

Compiled once per machine (``cache=True``).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numba import njit

__all__ = ["KERNEL_CODES", "evaluate_sum", "kernel_matrix", "wendland_csr"]

#: The kernels of :data:`cadadapt.adaptation.rbf.KERNELS` the compiled sum knows.
KERNEL_CODES = {"linear": 0, "thin_plate": 1, "gaussian": 2, "wendland_c2": 3}

#: Rows below which one thread does the sum (the threads' start-up is not worth it).
_PARALLEL_WORK = 2_000_000

#: Reassociation lets the sums over the centres run in SIMD lanes (a few
#: ulps of difference in the order of a sum; no other fast-math liberty).
_FAST = {"reassoc", "contract"}


@njit(cache=True, nogil=True, inline="always")
def _phi(r, code, inv_support):
    """phi(r) of the kernel ``code`` (as :data:`cadadapt.adaptation.rbf.KERNELS`)."""
    if code == 0:
        return r
    if code == 1:
        return r * r * np.log(r) if r > 0.0 else 0.0
    t = r * inv_support
    if code == 2:
        return np.exp(-t * t)
    if t >= 1.0:
        return 0.0
    s = 1.0 - t
    return s * s * s * s * (4.0 * t + 1.0)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _sum3_linear(x, c, w, inv_support, start, stop, out):
    """out[i] = sum_j |x_i - c_j| w[:, j] for rows [start, stop): the
    default kernel on its own, so that the loop over the centres (structure
    of arrays: ``c`` (3, n), ``w`` (3, n)) runs in SIMD lanes."""
    n = c.shape[1]
    cx, cy, cz = c[0], c[1], c[2]
    w0, w1, w2 = w[0], w[1], w[2]
    for i in range(start, stop):
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        a0 = a1 = a2 = 0.0
        for j in range(n):
            dx = xi - cx[j]
            dy = yi - cy[j]
            dz = zi - cz[j]
            p = np.sqrt(dx * dx + dy * dy + dz * dz)
            a0 += p * w0[j]
            a1 += p * w1[j]
            a2 += p * w2[j]
        out[i, 0] = a0
        out[i, 1] = a1
        out[i, 2] = a2


@njit(cache=True, nogil=True, fastmath=_FAST)
def _sum3_code(x, c, w, code, inv_support, start, stop, out):
    """:func:`_sum3_linear` for any kernel ``code`` (:data:`KERNEL_CODES`)."""
    n = c.shape[1]
    cx, cy, cz = c[0], c[1], c[2]
    w0, w1, w2 = w[0], w[1], w[2]
    for i in range(start, stop):
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        a0 = a1 = a2 = 0.0
        for j in range(n):
            dx = xi - cx[j]
            dy = yi - cy[j]
            dz = zi - cz[j]
            p = _phi(np.sqrt(dx * dx + dy * dy + dz * dz), code, inv_support)
            a0 += p * w0[j]
            a1 += p * w1[j]
            a2 += p * w2[j]
        out[i, 0] = a0
        out[i, 1] = a1
        out[i, 2] = a2


@njit(cache=True, nogil=True)
def _matrix_rows(x, centres, code, inv_support, start, stop, out):
    """out[i, j] = phi(|x_i - c_j|) for rows [start, stop)."""
    n = centres.shape[0]
    for i in range(start, stop):
        for j in range(n):
            dx = x[i, 0] - centres[j, 0]
            dy = x[i, 1] - centres[j, 1]
            dz = x[i, 2] - centres[j, 2]
            out[i, j] = _phi(np.sqrt(dx * dx + dy * dy + dz * dz), code, inv_support)


def _threads() -> int:
    return max(1, min(len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1,
                      8))


def _run(fn, m: int, work: int, *args, outs: int = 1) -> None:
    """``fn(*args[:-outs], start, stop, *args[-outs:])`` over rows [0, m),
    in as many chunks as there are threads when the work (m n) is worth it."""
    nt = _threads() if work >= _PARALLEL_WORK else 1
    head, tail = args[:-outs], args[-outs:]
    if nt == 1 or m < 2 * nt:
        fn(*head, 0, m, *tail)
        return
    bounds = np.linspace(0, m, nt + 1).astype(np.int64)
    with ThreadPoolExecutor(nt) as pool:
        jobs = [pool.submit(fn, *head, int(a), int(b), *tail) for a, b in zip(bounds[:-1], bounds[1:])]
        for j in jobs:
            j.result()


def evaluate_sum(x, centres, weights, kernel: str, support: float | None) -> np.ndarray:
    """sum_j phi(|x_i - c_j|) w_j (eq. 15 without the polynomial).

    Parameters
    ----------
    x : (m, 3) float
    centres : (n, 3) float
    weights : (n, k) float
    kernel : str
        A key of :data:`KERNEL_CODES`.
    support : float or None
        Shape radius (gaussian, wendland_c2).

    Returns
    -------
    (m, k) float
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    c = np.ascontiguousarray(np.asarray(centres, dtype=np.float64).T)
    weights = np.asarray(weights, dtype=np.float64).reshape(len(centres), -1)
    m, k = len(x), weights.shape[1]
    # Three components per pass (a displacement is one): pad to a multiple of 3.
    kp = -(-k // 3) * 3
    w = np.zeros((kp, len(centres)))
    w[:k] = weights.T
    out = np.empty((m, kp))
    inv = 1.0 / support if support else 0.0
    code = KERNEL_CODES[kernel]
    for g in range(0, kp, 3):
        o = np.empty((m, 3))
        wg = np.ascontiguousarray(w[g:g + 3])
        if code == 0:
            _run(_sum3_linear, m, m * len(centres), x, c, wg, inv, o)
        else:
            _run(_sum3_code, m, m * len(centres), x, c, wg, code, inv, o)
        out[:, g:g + 3] = o
    return out[:, :k] if kp != k else out


def kernel_matrix(x, centres, kernel: str, support: float | None) -> np.ndarray:
    """phi(|x_i - c_j|), (m, n) float, in one pass (no distance matrix first)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    centres = np.ascontiguousarray(centres, dtype=np.float64)
    out = np.empty((len(x), len(centres)))
    inv = 1.0 / support if support else 0.0
    _run(_matrix_rows, len(x), len(x) * len(centres), x, centres, KERNEL_CODES[kernel], inv, out)
    return out


# ------------------------------------------------------------ local level
# The sparse Wendland matrix phi(|x_i - c_j|) of the local level (zero beyond
# the support) was cKDTree.sparse_distance_matrix, then the kernel function on
# its distances, then COO -> CSC with a sort of every row: four passes over
# the entries and 1.5 s for the three matrices of a first adaptation of the
# 219k F6 grid. Here the centres are binned in cubes of (just over) the
# support's side; each row scans the 27 cubes around its point twice (count,
# then fill) and writes its entries sorted by column, the kernel on the fly.


@njit(cache=True, nogil=True)
def _cells(p, lo, inv_h, dims):
    """Linear cube index of each point ((m,) int64)."""
    out = np.empty(len(p), dtype=np.int64)
    for i in range(len(p)):
        key = 0
        for a in range(3):
            key = key * dims[a] + int(np.floor((p[i, a] - lo[a]) * inv_h))
        out[i] = key
    return out


@njit(cache=True, nogil=True)
def _wendland_rows(x, c, orig, keys, starts, lo, inv_h, dims, support, fill, start, stop, indptr, indices, data):
    """Rows [start, stop): their entry counts into ``indptr[i + 1]`` (``fill``
    False), or their entries, columns sorted, from ``indptr[i]`` (``fill`` True).

    ``c`` are the centres sorted by cube and ``orig`` their indices, ``keys``
    the occupied cubes (sorted), ``starts`` (one more than ``keys``) where
    each cube's centres begin in ``c``.
    """
    s2 = support * support
    inv = 1.0 / support
    nk = len(keys)
    ci = np.empty(3, dtype=np.int64)
    for i in range(start, stop):
        k = indptr[i] if fill else 0
        k0 = k
        inside = True
        for a in range(3):
            ci[a] = int(np.floor((x[i, a] - lo[a]) * inv_h))
            # The centres' cubes are 1 .. dims - 2 (an empty layer around
            # them): a point beyond the layer has no centre within the support.
            if ci[a] < 0 or ci[a] >= dims[a]:
                inside = False
        if inside:
            for da in range(-1, 2):
                for db in range(-1, 2):
                    # The neighbour cubes of one row (dc = -1, 0, 1) are
                    # consecutive keys: one search for the three.
                    base = ((ci[0] + da) * dims[1] + ci[1] + db) * dims[2] + ci[2]
                    q = np.searchsorted(keys, base - 1)
                    while q < nk and keys[q] <= base + 1:
                        for j in range(starts[q], starts[q + 1]):
                            dx = x[i, 0] - c[j, 0]
                            dy = x[i, 1] - c[j, 1]
                            dz = x[i, 2] - c[j, 2]
                            d2 = dx * dx + dy * dy + dz * dz
                            if d2 < s2:
                                if fill:
                                    indices[k] = orig[j]
                                    t = np.sqrt(d2) * inv
                                    s = 1.0 - t
                                    data[k] = s * s * s * s * (4.0 * t + 1.0)
                                k += 1
                        q += 1
            if fill and k > k0 + 1:
                o = np.argsort(indices[k0:k])
                indices[k0:k] = indices[k0:k][o]
                data[k0:k] = data[k0:k][o]
        if not fill:
            indptr[i + 1] = k


def wendland_csr(x, centres, support: float):
    """The Wendland C2 matrix phi(|x_i - c_j|) (zero at and beyond
    ``support``; exactly symmetric when ``x`` is ``centres``) as CSR arrays.

    Parameters
    ----------
    x : (m, 3) float
    centres : (n, 3) float
    support : float

    Returns
    -------
    indptr (m + 1,) int64, indices (nnz,) int32, data (nnz,) float
        Columns sorted within each row.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    centres = np.ascontiguousarray(centres, dtype=np.float64)
    m, n = len(x), len(centres)
    indptr = np.zeros(m + 1, dtype=np.int64)
    if not n or not m:
        return indptr, np.zeros(0, dtype=np.int32), np.zeros(0)
    # Cubes a hair wider than the support: a pair closer than the support
    # is in neighbouring cubes whatever the rounding of its cube indices.
    h = float(support) * (1.0 + 1e-9)
    inv_h = 1.0 / h
    lo = centres.min(axis=0) - h
    dims = np.floor((centres.max(axis=0) - lo) * inv_h).astype(np.int64) + 2
    if float(np.prod(dims.astype(float))) >= 2.0 ** 62:
        raise ValueError("the local RBF level's support is too small for the extent of its centres")
    cell = _cells(centres, lo, inv_h, dims)
    order = np.argsort(cell, kind="stable").astype(np.int32)
    keys, starts = np.unique(cell[order], return_index=True)
    starts = np.r_[starts, n].astype(np.int64)
    args = (x, centres[order], order, keys, starts, lo, inv_h, dims, float(support))
    # A row visits about a hundred centres: on the threads from 20,000 rows.
    work = 100 * m
    _run(_wendland_rows, m, work, *args, False, indptr, np.zeros(0, np.int32), np.zeros(0), outs=3)
    np.cumsum(indptr, out=indptr)
    indices = np.empty(indptr[-1], dtype=np.int32 if indptr[-1] < 2 ** 31 else np.int64)
    data = np.empty(indptr[-1])
    _run(_wendland_rows, m, work, *args, True, indptr, indices, data, outs=3)
    return indptr, indices, data
