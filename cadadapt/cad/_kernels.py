"""Compiled (numba) kernels of the CAD layer: fused NURBS evaluation and
the point-in-face test on the trimming polygons.

One pass per point does what three passes of a generic B-spline evaluator
did (S, Su, Sv each over all the poles): the span is found once per
direction, the basis functions and their derivatives come from one
Cox-de Boor triangle (The NURBS Book, A2.2), and every derivative of the
homogeneous surface ``(w C, w)`` is summed over the (p + 1)(q + 1) poles of
that span in the same loop; the quotient rule then gives the rational
derivatives (eq. 1 of the paper differentiated).

Compiled once per machine (``cache=True``: the machine code is kept beside
this file in ``__pycache__``), so the first call of a session costs a
file read, not a compilation.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["evaluate_surface", "find_span", "inverse_knot_differences", "project_points",
           "project_to_curve_on_surface", "TrimIndex", "point_in_loops"]

#: Number of (a, b) derivatives of the tuple (S, Su, Sv, Suu, Suv, Svv) per order.
N_OUT = (1, 3, 6)


@njit(cache=True, nogil=True, inline="always")
def find_span(t, k, n, x):
    """The knot span ``l`` in [k, n - 1] with ``t[l] <= x < t[l + 1]``
    (``n - 1`` at and beyond the last knot, ``k`` before the first): the
    interval scipy's B-splines use, so a point on a knot takes its
    derivatives from the span it starts. Branch-free bisection (the
    comparisons of random points are unpredictable)."""
    lo = k
    size = n - k
    while size > 1:
        half = size >> 1
        mid = lo + half
        lo = mid if t[mid] <= x else lo
        size -= half
    return lo


def inverse_knot_differences(t, p):
    """``inv[l, j, r] = 1 / (t[l + r + 1] - t[l + 1 - j + r])`` for every span
    ``l`` in [p, n - 1], 0 <= r < j <= p: the divisors of the Cox-de Boor
    triangle, which depend on the knots only (so the per-point evaluation
    multiplies instead of dividing). (len(t), p + 1, p + 1) float."""
    t = np.asarray(t, dtype=float)
    n = len(t) - p - 1
    inv = np.zeros((len(t), p + 1, p + 1))
    for span in range(p, n):
        for j in range(1, p + 1):
            for r in range(j):
                d = t[span + r + 1] - t[span + 1 - j + r]
                inv[span, j, r] = 1.0 / d if d > 0 else 0.0
    return inv


@njit(cache=True, nogil=True, inline="always")
def _derivative(lower, d, inv, span, out):
    """First derivatives of the d + 1 degree-d basis functions of ``span``
    from the d values ``lower`` of degree d - 1 (or of their derivatives):
    N'_i,d = d (N_i,d-1 / (t_i+d - t_i) - N_i+1,d-1 / (t_i+d+1 - t_i+1))."""
    for r in range(d + 1):
        x = 0.0
        if r >= 1:
            x += lower[r - 1] * inv[span, d, r - 1]
        if r <= d - 1:
            x -= lower[r] * inv[span, d, r]
        out[r] = d * x


@njit(cache=True, nogil=True, inline="always")
def _basis_ders(t, inv, p, span, x, nd, left, right, work, ders):
    """Basis functions N_{span-p..span, p}(x) and their first ``nd`` (<= 2)
    derivatives into ``ders[0..nd, 0..p]``: the Cox-de Boor triangle (The
    NURBS Book, A2.2) with the knot differences' inverses ``inv`` =
    ``inverse_knot_differences(t, p)`` in place of divisions, the degree
    p - 1 and p - 2 rows kept for the derivatives. ``work`` is (3, p + 1)."""
    n = ders[0]
    n[0] = 1.0
    for j in range(1, p + 1):
        if j == p - 1 and nd >= 2:
            for r in range(j):
                work[1, r] = n[r]            # degree p - 2
        if j == p and nd >= 1:
            for r in range(j):
                work[0, r] = n[r]            # degree p - 1
        left[j] = x - t[span + 1 - j]
        right[j] = t[span + j] - x
        saved = 0.0
        for r in range(j):
            temp = n[r] * inv[span, j, r]
            n[r] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        n[j] = saved
    if nd >= 1:
        if p >= 1:
            _derivative(work[0], p, inv, span, ders[1])
        else:
            ders[1, 0] = 0.0
    if nd >= 2:
        if p >= 2:
            _derivative(work[1], p - 1, inv, span, work[2])     # N'_{., p-1}
            _derivative(work[2], p, inv, span, ders[2])
        else:
            for r in range(p + 1):
                ders[2, r] = 0.0


@njit(cache=True, nogil=True)
def _workspace(p, q):
    """The work arrays of :func:`_evaluate_range` for degrees (p, q)."""
    return (np.empty(p + 1), np.empty(p + 1), np.zeros((3, p + 1)),
            np.empty(q + 1), np.empty(q + 1), np.zeros((3, q + 1)),
            np.zeros((3, p + 1)), np.zeros((3, q + 1)), np.zeros((6, 4)))


@njit(cache=True, nogil=True)
def _evaluate_range(tu, tv, inv_u, inv_v, p, q, coef, rational, uv, order, start, stop, out, ws):
    """Points ``start:stop`` of :func:`evaluate_surface` into ``out``;
    ``coef`` is (nu, nv, 4): (w C, w), w = 1 for a polynomial surface;
    ``ws`` is ``_workspace(p, q)``."""
    nu, nv = coef.shape[0], coef.shape[1]
    nd = min(order, 2)
    left_u, right_u, work_u, left_v, right_v, work_v, du, dv, h = ws
    for m in range(start, stop):
        u, v = uv[m, 0], uv[m, 1]
        su_ = find_span(tu, p, nu, u)
        sv_ = find_span(tv, q, nv, v)
        _basis_ders(tu, inv_u, p, su_, u, nd, left_u, right_u, work_u, du)
        _basis_ders(tv, inv_v, q, sv_, v, nd, left_v, right_v, work_v, dv)
        i0, j0 = su_ - p, sv_ - q
        # Sum over j of M_j^(b) (w C, w)_ij per row i (r0: b = 0, r1: b = 1,
        # r2: b = 2), then over i with N_i^(a): each derivative (a, b).
        h00 = h01 = h02 = h03 = 0.0
        h10 = h11 = h12 = h13 = 0.0
        h20 = h21 = h22 = h23 = 0.0
        h30 = h31 = h32 = h33 = 0.0
        h40 = h41 = h42 = h43 = 0.0
        h50 = h51 = h52 = h53 = 0.0
        for i in range(p + 1):
            r00 = r01 = r02 = r03 = 0.0
            r10 = r11 = r12 = r13 = 0.0
            r20 = r21 = r22 = r23 = 0.0
            for j in range(q + 1):
                c0 = coef[i0 + i, j0 + j, 0]
                c1 = coef[i0 + i, j0 + j, 1]
                c2 = coef[i0 + i, j0 + j, 2]
                c3 = coef[i0 + i, j0 + j, 3]
                b = dv[0, j]
                r00 += b * c0
                r01 += b * c1
                r02 += b * c2
                r03 += b * c3
                if nd >= 1:
                    b = dv[1, j]
                    r10 += b * c0
                    r11 += b * c1
                    r12 += b * c2
                    r13 += b * c3
                if nd >= 2:
                    b = dv[2, j]
                    r20 += b * c0
                    r21 += b * c1
                    r22 += b * c2
                    r23 += b * c3
            a0 = du[0, i]
            h00 += a0 * r00
            h01 += a0 * r01
            h02 += a0 * r02
            h03 += a0 * r03
            if nd >= 1:
                a1 = du[1, i]
                h10 += a1 * r00
                h11 += a1 * r01
                h12 += a1 * r02
                h13 += a1 * r03
                h20 += a0 * r10
                h21 += a0 * r11
                h22 += a0 * r12
                h23 += a0 * r13
            if nd >= 2:
                a2 = du[2, i]
                h30 += a2 * r00
                h31 += a2 * r01
                h32 += a2 * r02
                h33 += a2 * r03
                h40 += a1 * r10
                h41 += a1 * r11
                h42 += a1 * r12
                h43 += a1 * r13
                h50 += a0 * r20
                h51 += a0 * r21
                h52 += a0 * r22
                h53 += a0 * r23
        h[0, 0], h[0, 1], h[0, 2], h[0, 3] = h00, h01, h02, h03
        h[1, 0], h[1, 1], h[1, 2], h[1, 3] = h10, h11, h12, h13
        h[2, 0], h[2, 1], h[2, 2], h[2, 3] = h20, h21, h22, h23
        h[3, 0], h[3, 1], h[3, 2], h[3, 3] = h30, h31, h32, h33
        h[4, 0], h[4, 1], h[4, 2], h[4, 3] = h40, h41, h42, h43
        h[5, 0], h[5, 1], h[5, 2], h[5, 3] = h50, h51, h52, h53
        nout = 1 if nd == 0 else (3 if nd == 1 else 6)
        if not rational:
            for k in range(nout):
                for c in range(3):
                    out[k, m, c] = h[k, c]
            continue
        # Quotient rule on A / w (A = w C): the same expressions at every order.
        w = h[0, 3]
        for c in range(3):
            out[0, m, c] = h[0, c] / w
        if nd == 0:
            continue
        wu, wv = h[1, 3], h[2, 3]
        for c in range(3):
            s = out[0, m, c]
            out[1, m, c] = (h[1, c] - wu * s) / w
            out[2, m, c] = (h[2, c] - wv * s) / w
        if nd == 1:
            continue
        wuu, wuv, wvv = h[3, 3], h[4, 3], h[5, 3]
        for c in range(3):
            s, su, sv = out[0, m, c], out[1, m, c], out[2, m, c]
            out[3, m, c] = (h[3, c] - 2.0 * wu * su - wuu * s) / w
            out[4, m, c] = (h[4, c] - wu * sv - wv * su - wuv * s) / w
            out[5, m, c] = (h[5, c] - 2.0 * wv * sv - wvv * s) / w


@njit(cache=True, nogil=True)
def _evaluate_serial(tu, tv, inv_u, inv_v, p, q, coef, rational, uv, order, out):
    _evaluate_range(tu, tv, inv_u, inv_v, p, q, coef, rational, uv, order, 0, uv.shape[0], out, _workspace(p, q))


def evaluate_surface(tu, tv, inv_u, inv_v, p, q, coef, rational, uv, order):
    """S and its derivatives at (M, 2) parameters, in one compiled pass.

    Parameters
    ----------
    tu, tv : (nu + p + 1,), (nv + q + 1,) float
        Full (clamped) knot vectors.
    inv_u, inv_v : float arrays
        ``inverse_knot_differences(tu, p)``, ``inverse_knot_differences(tv, q)``.
    p, q : int
        Degrees.
    coef : (nu, nv, 4) float, C-contiguous
        Homogeneous poles ``(w C, w)``; ``(C, 1)`` for a polynomial surface.
    rational : bool
    uv : (M, 2) float, C-contiguous
        Parameters (in the knot range, or extrapolated from its end spans).
    order : {0, 1, 2}

    Returns
    -------
    (k, M, 3) float
        k = 1, 3, 6: S; S, Su, Sv; S, Su, Sv, Suu, Suv, Svv.
    """
    out = np.empty((N_OUT[order], len(uv), 3))
    # One thread: the kernel is memory-light and a numba thread pool would
    # not survive the forked CAD reads (cadadapt.cad.isolate).
    _evaluate_serial(tu, tv, inv_u, inv_v, p, q, coef, rational, uv, order, out)
    return out


@njit(cache=True, nogil=True, inline="always")
def _set_wrapped(buf, u, v, start, period):
    buf[0, 0] = start[0] + (u - start[0]) % period[0] if period[0] > 0 else u
    buf[0, 1] = start[1] + (v - start[1]) % period[1] if period[1] > 0 else v


@njit(cache=True, nogil=True)
def project_points(tu, tv, inv_u, inv_v, p, q, coef, rational, start, period, points, uv0, lo, hi, scale,
                   max_iter, tol_uv, tol_dist2):
    """Levenberg-Marquardt foot points on one surface, point by point
    (:func:`cadadapt.cad.project.project_to_face`'s iteration, compiled).

    Minimises ``|S(u, v) - P|^2`` from ``uv0`` clamped into [lo, hi]:
    Gauss-Newton steps damped by ``lam (A11 + A22)``; a parameter on its bound
    whose step points out stays there while the other takes its own Newton
    step; a step is kept only if the distance does not grow (then ``lam``
    shrinks tenfold, else grows tenfold). Stops when a kept step is below
    ``tol_uv`` of ``scale``, the squared distance below ``tol_dist2``, ``lam``
    above 1e8 or after ``max_iter`` steps. A direction of ``period`` > 0 is
    evaluated at its parameter wrapped into [start, start + period), as
    :meth:`SplineSurface.wrap` does.

    Returns
    -------
    uv : (m, 2) float
    err : (m,) float
        Squared distances.
    su, sv : (m, 3) float
        The derivatives at ``uv``.
    """
    m = points.shape[0]
    uv = np.empty((m, 2))
    err = np.empty(m)
    su_o = np.empty((m, 3))
    sv_o = np.empty((m, 3))
    ws = _workspace(p, q)
    buf = np.empty((1, 2))
    res = np.empty((3, 1, 3))
    lo0, lo1, hi0, hi1 = lo[0], lo[1], hi[0], hi[1]
    for k in range(m):
        u = min(max(uv0[k, 0], lo0), hi0)
        v = min(max(uv0[k, 1], lo1), hi1)
        _set_wrapped(buf, u, v, start, period)
        _evaluate_range(tu, tv, inv_u, inv_v, p, q, coef, rational, buf, 1, 0, 1, res, ws)
        r0, r1, r2 = res[0, 0, 0] - points[k, 0], res[0, 0, 1] - points[k, 1], res[0, 0, 2] - points[k, 2]
        a0, a1, a2 = res[1, 0, 0], res[1, 0, 1], res[1, 0, 2]
        b0, b1, b2 = res[2, 0, 0], res[2, 0, 1], res[2, 0, 2]
        e = r0 * r0 + r1 * r1 + r2 * r2
        lam = 1e-9
        active = e > tol_dist2
        it = 0
        while active and it < max_iter:
            it += 1
            A11 = a0 * a0 + a1 * a1 + a2 * a2
            A12 = a0 * b0 + a1 * b1 + a2 * b2
            A22 = b0 * b0 + b1 * b1 + b2 * b2
            g1 = a0 * r0 + a1 * r1 + a2 * r2
            g2 = b0 * r0 + b1 * r1 + b2 * r2
            d = lam * (A11 + A22 + 1e-300)
            B11, B22 = A11 + d, A22 + d
            det = B11 * B22 - A12 * A12
            du = -(B22 * g1 - A12 * g2) / det
            dv = -(B11 * g2 - A12 * g1) / det
            out_u = (u <= lo0 and du < 0) or (u >= hi0 and du > 0)
            out_v = (v <= lo1 and dv < 0) or (v >= hi1 and dv > 0)
            du2 = 0.0 if out_u else (-g1 / B11 if out_v else du)
            dv2 = 0.0 if out_v else (-g2 / B22 if out_u else dv)
            nu_ = min(max(u + du2, lo0), hi0)
            nv_ = min(max(v + dv2, lo1), hi1)
            _set_wrapped(buf, nu_, nv_, start, period)
            _evaluate_range(tu, tv, inv_u, inv_v, p, q, coef, rational, buf, 1, 0, 1, res, ws)
            n0, n1, n2 = res[0, 0, 0] - points[k, 0], res[0, 0, 1] - points[k, 1], res[0, 0, 2] - points[k, 2]
            en = n0 * n0 + n1 * n1 + n2 * n2
            done = False
            if en <= e:
                step = max(abs(nu_ - u) / scale[0], abs(nv_ - v) / scale[1])
                u, v, e = nu_, nv_, en
                r0, r1, r2 = n0, n1, n2
                a0, a1, a2 = res[1, 0, 0], res[1, 0, 1], res[1, 0, 2]
                b0, b1, b2 = res[2, 0, 0], res[2, 0, 1], res[2, 0, 2]
                lam = max(lam * 0.1, 1e-12)
                done = step <= tol_uv or en <= tol_dist2
            else:
                lam *= 10.0
            if done or lam > 1e8:          # converged, or no descent left (a minimum or a bound)
                active = False
        uv[k, 0], uv[k, 1], err[k] = u, v, e
        su_o[k, 0], su_o[k, 1], su_o[k, 2] = a0, a1, a2
        sv_o[k, 0], sv_o[k, 1], sv_o[k, 2] = b0, b1, b2
    return uv, err, su_o, sv_o


@njit(cache=True, nogil=True)
def project_to_curve_on_surface(tc, tcv, inv_c, inv_cv, pc, qc, coef_c, rational_c, tu, tv, inv_u, inv_v, p, q,
                                coef, rational, start, period, points, t0, lo, hi, max_iter, tol_t):
    """Nearest points of a curve on a surface, ``S(c(t))`` with ``c`` a 2-D
    curve in (u, v) (a degree-0-in-v "surface" whose points are (u, v, 0)),
    point by point: Gauss-Newton steps in t, ``dt = -(r . T) / |T|^2`` with
    ``T = Su c_u' + Sv c_v'``, clamped into [lo, hi] (each point's own); a step
    that makes the distance grow is halved (at most 30 times). Stops when a
    step is below ``tol_t`` or after ``max_iter`` steps. A direction of
    ``period`` > 0 of the surface is evaluated wrapped into
    [start, start + period).

    Returns
    -------
    t : (m,) float
    dist : (m,) float
        |S(c(t)) - P|: the distance to a point of the curve on the surface.
    uv : (m, 2) float
        c(t).
    """
    m = points.shape[0]
    t_out = np.empty(m)
    dist = np.empty(m)
    uv_out = np.empty((m, 2))
    ws = _workspace(p, q)
    wc = _workspace(pc, qc)
    buf = np.empty((1, 2))
    cbuf = np.zeros((1, 2))
    res = np.empty((3, 1, 3))
    cres = np.empty((3, 1, 3))
    for k in range(m):
        t = min(max(t0[k], lo[k]), hi[k])
        e = np.inf
        g = 0.0
        tt = 0.0
        step = 0.0
        best_t, best_u, best_v = t, np.nan, np.nan
        it = 0
        while it <= max_iter:
            cbuf[0, 0] = t
            _evaluate_range(tc, tcv, inv_c, inv_cv, pc, qc, coef_c, rational_c, cbuf, 1, 0, 1, cres, wc)
            u, v = cres[0, 0, 0], cres[0, 0, 1]
            _set_wrapped(buf, u, v, start, period)
            _evaluate_range(tu, tv, inv_u, inv_v, p, q, coef, rational, buf, 1, 0, 1, res, ws)
            r0, r1, r2 = res[0, 0, 0] - points[k, 0], res[0, 0, 1] - points[k, 1], res[0, 0, 2] - points[k, 2]
            en = r0 * r0 + r1 * r1 + r2 * r2
            if en > e:
                # Farther: back to the best point, half the step.
                step *= 0.5
                if abs(step) <= tol_t:
                    break
                t = min(max(best_t + step, lo[k]), hi[k])
                it += 1
                continue
            e, best_t, best_u, best_v = en, t, u, v
            d0 = res[1, 0, 0] * cres[1, 0, 0] + res[2, 0, 0] * cres[1, 0, 1]
            d1 = res[1, 0, 1] * cres[1, 0, 0] + res[2, 0, 1] * cres[1, 0, 1]
            d2 = res[1, 0, 2] * cres[1, 0, 0] + res[2, 0, 2] * cres[1, 0, 1]
            tt = d0 * d0 + d1 * d1 + d2 * d2
            if tt <= 0.0 or it == max_iter:
                break
            g = r0 * d0 + r1 * d1 + r2 * d2
            new = min(max(t - g / tt, lo[k]), hi[k])
            step = new - t
            if abs(step) <= tol_t:
                break
            t = new
            it += 1
        t_out[k], dist[k] = best_t, np.sqrt(e)
        uv_out[k, 0], uv_out[k, 1] = best_u, best_v
    return t_out, dist, uv_out


# ---------------------------------------------------------------- point in face
@njit(cache=True, nogil=True)
def _bin_segments(lo, hi, nbins):
    """CSR lists of the segments overlapping each bin: segment s covers the
    bins lo[s]..hi[s], both clipped into [0, nbins - 1] (a segment on the
    box's far side computes bin nbins). Returns (ptr (nbins + 1,), ids)."""
    count = np.zeros(nbins + 1, dtype=np.int64)
    for s in range(lo.shape[0]):
        for k in range(min(max(lo[s], 0), nbins - 1), min(max(hi[s], 0), nbins - 1) + 1):
            count[k + 1] += 1
    ptr = np.cumsum(count)
    ids = np.empty(ptr[-1], dtype=np.int64)
    fill = ptr[:-1].copy()
    for s in range(lo.shape[0]):
        for k in range(min(max(lo[s], 0), nbins - 1), min(max(hi[s], 0), nbins - 1) + 1):
            ids[fill[k]] = s
            fill[k] += 1
    return ptr, ids


class TrimIndex:
    """A face's trimming polygons (segments a -> b, every loop closed) binned
    for :func:`point_in_loops`: horizontal strips for the crossing number
    (a ray in +u meets only the segments of its point's strip) and a
    uniform grid of cells for the distance to the nearest segment.

    Parameters
    ----------
    a, b : (S, 2) float
        Segment ends in (u, v).
    """

    def __init__(self, a, b):
        self.a = np.ascontiguousarray(a, dtype=float)
        self.b = np.ascontiguousarray(b, dtype=float)
        n = len(self.a)
        lo = np.minimum(self.a, self.b)
        hi = np.maximum(self.a, self.b)
        self.box = np.array([lo[:, 0].min(), hi[:, 0].max(), lo[:, 1].min(), hi[:, 1].max()])
        u0, u1, v0, v1 = self.box
        width, height = max(u1 - u0, 1e-300), max(v1 - v0, 1e-300)
        self.n_strips = int(np.clip(n // 2, 1, 4096))
        self.strip_h = height / self.n_strips
        self.strip_ptr, self.strip_ids = _bin_segments(
            np.floor((lo[:, 1] - v0) / self.strip_h).astype(np.int64),
            np.floor((hi[:, 1] - v0) / self.strip_h).astype(np.int64), self.n_strips)
        # About one cell per segment, square in (u, v) unless the box is flat.
        h = np.sqrt(width * height / max(n, 1))
        self.nx = int(np.clip(np.ceil(width / h), 1, 2048))
        self.ny = int(np.clip(np.ceil(height / h), 1, 2048))
        self.cell = np.array([width / self.nx, height / self.ny])
        ix0 = np.floor((lo[:, 0] - u0) / self.cell[0]).astype(np.int64)
        ix1 = np.floor((hi[:, 0] - u0) / self.cell[0]).astype(np.int64)
        iy0 = np.floor((lo[:, 1] - v0) / self.cell[1]).astype(np.int64)
        iy1 = np.floor((hi[:, 1] - v0) / self.cell[1]).astype(np.int64)
        self.cell_ptr, self.cell_ids = _bin_cells(ix0, ix1, iy0, iy1, self.nx, self.ny)

    def query(self, uv, scale, band, inside_too=True):
        """(odd, dist) of :func:`point_in_loops` for these loops."""
        return point_in_loops(np.ascontiguousarray(uv, dtype=float), np.ascontiguousarray(scale, dtype=float),
                              np.ascontiguousarray(band, dtype=float), bool(inside_too),
                              self.a, self.b, self.box, self.strip_h, self.strip_ptr, self.strip_ids,
                              self.cell, self.nx, self.ny, self.cell_ptr, self.cell_ids)


@njit(cache=True, nogil=True)
def _bin_cells(ix0, ix1, iy0, iy1, nx, ny):
    count = np.zeros(nx * ny + 1, dtype=np.int64)
    for s in range(ix0.shape[0]):
        for iy in range(min(max(iy0[s], 0), ny - 1), min(max(iy1[s], 0), ny - 1) + 1):
            for ix in range(min(max(ix0[s], 0), nx - 1), min(max(ix1[s], 0), nx - 1) + 1):
                count[iy * nx + ix + 1] += 1
    ptr = np.cumsum(count)
    ids = np.empty(ptr[-1], dtype=np.int64)
    fill = ptr[:-1].copy()
    for s in range(ix0.shape[0]):
        for iy in range(min(max(iy0[s], 0), ny - 1), min(max(iy1[s], 0), ny - 1) + 1):
            for ix in range(min(max(ix0[s], 0), nx - 1), min(max(ix1[s], 0), nx - 1) + 1):
                k = iy * nx + ix
                ids[fill[k]] = s
                fill[k] += 1
    return ptr, ids


@njit(cache=True, nogil=True, inline="always")
def _segment_distance(x, y, su, sv, a, b, s):
    """Distance from (x, y) to segment s, the (u, v) axes scaled by (su, sv)."""
    ax, ay = a[s, 0], a[s, 1]
    ex, ey = (b[s, 0] - ax) * su, (b[s, 1] - ay) * sv
    px, py = (x - ax) * su, (y - ay) * sv
    ee = ex * ex + ey * ey
    t = (px * ex + py * ey) / ee if ee > 1e-300 else 0.0
    t = min(max(t, 0.0), 1.0)
    dx, dy = px - t * ex, py - t * ey
    return np.sqrt(dx * dx + dy * dy)


@njit(cache=True, nogil=True)
def point_in_loops(uv, scale, band, inside_too, a, b, box, strip_h, strip_ptr, strip_ids,
                   cell, nx, ny, cell_ptr, cell_ids):
    """Even-odd rule over closed polygons, and the distance to them near them.

    Parameters
    ----------
    uv : (M, 2) float
    scale : (M, 2) float
        Each point's (|Su|, |Sv|): distances are ``|(du |Su|, dv |Sv|)|``.
    band : (M,) float
        Distances beyond a point's band are reported as inf.
    inside_too : bool
        Measure the distance of points inside the polygons too (else inf
        for them).
    a, b, box, strip_h, strip_ptr, strip_ids, cell, nx, ny, cell_ptr, cell_ids
        A :class:`TrimIndex`'s arrays.

    Returns
    -------
    odd : (M,) bool
        An odd number of crossings of the ray from the point in +u.
    dist : (M,) float
        Distance to the nearest segment where it is within the band, else inf.
    """
    m = uv.shape[0]
    n_strips = strip_ptr.shape[0] - 1
    odd = np.zeros(m, dtype=np.bool_)
    dist = np.full(m, np.inf)
    u0, u1, v0, v1 = box[0], box[1], box[2], box[3]
    for k in range(m):
        x, y = uv[k, 0], uv[k, 1]
        if v0 <= y <= v1:
            st = min(int((y - v0) / strip_h), n_strips - 1)
            c = False
            for e in range(strip_ptr[st], strip_ptr[st + 1]):
                s = strip_ids[e]
                ay, by = a[s, 1], b[s, 1]
                if (ay > y) != (by > y):
                    ax = a[s, 0]
                    if x < ax + (y - ay) * (b[s, 0] - ax) / (by - ay):
                        c = not c
            odd[k] = c
        if odd[k] and not inside_too:
            continue
        if not band[k] >= 0.0:
            continue
        su, sv = scale[k, 0], scale[k, 1]
        # A hair wider than the band: the bins' rounding never drops a segment.
        ru, rv = band[k] / su * (1.0 + 1e-9), band[k] / sv * (1.0 + 1e-9)
        # The cells a segment within the band can touch: the point's
        # (u, v) rectangle of half-sides (ru, rv).
        if x + ru < u0 or x - ru > u1 or y + rv < v0 or y - rv > v1:
            continue
        fx0 = max((x - ru - u0) / cell[0], 0.0)
        fx1 = min((x + ru - u0) / cell[0], nx - 1.0)
        fy0 = max((y - rv - v0) / cell[1], 0.0)
        fy1 = min((y + rv - v0) / cell[1], ny - 1.0)
        ix0, ix1, iy0, iy1 = int(fx0), int(fx1), int(fy0), int(fy1)
        best = np.inf
        if (ix1 - ix0 + 1) * (iy1 - iy0 + 1) * 4 > a.shape[0]:
            for s in range(a.shape[0]):          # a band wider than the loops: all of them
                best = min(best, _segment_distance(x, y, su, sv, a, b, s))
        else:
            for iy in range(iy0, iy1 + 1):
                for ix in range(ix0, ix1 + 1):
                    cc = iy * nx + ix
                    for e in range(cell_ptr[cc], cell_ptr[cc + 1]):
                        best = min(best, _segment_distance(x, y, su, sv, a, b, cell_ids[e]))
        if best <= band[k]:
            dist[k] = best
    return odd, dist
