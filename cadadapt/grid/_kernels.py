"""Compiled (numba) kernels of the grid layer: the per-triangle work of
:func:`cadadapt.grid.cells.normal_signs`, the cells' quality measures and
the check's test of a junction loop crossing itself.

Each kernel is one pass over the triangles doing what a chain of NumPy
expressions over (T, 3, K) temporaries (or VTK's filter) did; the
arithmetic is the same, in the same order, so the answers are those of the
NumPy expressions (the quality measures VTK's, the scaled Jacobian to
round-off).

Compiled once per machine (``cache=True``), as :mod:`cadadapt.cad._kernels`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["triangle_frames", "triangle_centres", "triangle_quality", "polygon_self_crossing"]


@njit(cache=True, nogil=True)
def triangle_frames(p, tri, faces, flat_scale):
    """Each triangle's normal (zero where it is flat) and the faces all
    three of its corners carry.

    Parameters
    ----------
    p : (N, 3) float
    tri : (T, 3) int64
    faces : (N, K) int64
        Association slots (-1 empty).
    flat_scale : float
        A triangle is flat when |n| <= flat_scale x its longest edge.

    Returns
    -------
    n_tri : (T, 3) float
        (p1 - p0) x (p2 - p0), zero for a flat triangle.
    common : (T, K) int64
        The faces carried by all three corners, ascending, each once, padded
        with -1.
    """
    t_count = tri.shape[0]
    k_slots = faces.shape[1]
    n_tri = np.zeros((t_count, 3))
    common = np.full((t_count, k_slots), -1, dtype=np.int64)
    for t in range(t_count):
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        e1x, e1y, e1z = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1], p[b, 2] - p[a, 2]
        e2x, e2y, e2z = p[c, 0] - p[a, 0], p[c, 1] - p[a, 1], p[c, 2] - p[a, 2]
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        longest = 0.0
        for i, j in ((a, b), (b, c), (c, a)):
            dx, dy, dz = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1], p[i, 2] - p[j, 2]
            length = math.sqrt(dx * dx + dy * dy + dz * dz)
            if length > longest:
                longest = length
        if not math.sqrt(nx * nx + ny * ny + nz * nz) <= flat_scale * longest:
            n_tri[t, 0], n_tri[t, 1], n_tri[t, 2] = nx, ny, nz
        count = 0
        for s in range(k_slots):
            f = faces[a, s]
            if f < 0:
                continue
            on_b = False
            on_c = False
            for r in range(k_slots):
                if faces[b, r] == f:
                    on_b = True
                if faces[c, r] == f:
                    on_c = True
            if not (on_b and on_c):
                continue
            seen = False
            for r in range(count):
                if common[t, r] == f:
                    seen = True
            if seen:
                continue
            # Insertion into the ascending list.
            r = count
            while r > 0 and common[t, r - 1] > f:
                common[t, r] = common[t, r - 1]
                r -= 1
            common[t, r] = f
            count += 1
    return n_tri, common


@njit(cache=True, nogil=True)
def triangle_centres(tri, faces, uv, sel, face_of, lo, period):
    """The mean of each selected triangle's corners' (u, v) on its face,
    periodic directions wrapped and unwrapped as
    :func:`cadadapt.grid.cells.unwrap_corners` does.

    Parameters
    ----------
    tri : (T, 3) int64
    faces : (N, K) int64
    uv : (N, K, 2) float
    sel : (m,) int64
        Triangles.
    face_of : (m,) int64
        The face of each.
    lo : (F, 2) float
        Start of each face's (u, v) range (its ``uv_bounds[0::2]``).
    period : (F, 2) float
        Each face's period per direction, 0 where not periodic.

    Returns
    -------
    (m, 2) float
        NaN where no corner carries the face (a corner that does not is left
        out of the mean).
    """
    m = sel.shape[0]
    k_slots = faces.shape[1]
    out = np.empty((m, 2))
    cuv = np.empty((3, 2))
    for i in range(m):
        t = sel[i]
        f = face_of[i]
        for j in range(3):
            v = tri[t, j]
            slot = -1
            for s in range(k_slots):
                if faces[v, s] == f:
                    slot = s
                    break
            for d in range(2):
                if slot < 0:
                    cuv[j, d] = np.nan
                else:
                    x = uv[v, slot, d]
                    per = period[f, d]
                    if per > 0 and np.isfinite(x):
                        x = lo[f, d] + (x - lo[f, d]) % per
                    cuv[j, d] = x
        first = 0
        for j in range(3):
            if np.isfinite(cuv[j, 0]):
                first = j
                break
        for d in range(2):
            per = period[f, d]
            ref = cuv[first, d]
            total = 0.0
            count = 0
            for j in range(3):
                x = cuv[j, d]
                if per > 0:
                    dd = x - ref
                    x = ref + dd - per * np.rint(dd / per)
                if np.isfinite(x):
                    total += x
                    count += 1
            out[i, d] = total / count if count else np.nan
    return out


@njit(cache=True, nogil=True, inline="always")
def _interior_angle(ax, ay, az, bx, by, bz):
    """Angle (deg) between two vectors, as verdict's
    ``VerdictVector::interior_angle`` computes it (cosine clamped where
    round-off puts it just beyond +-1)."""
    len1 = math.sqrt(ax * ax + ay * ay + az * az)
    len2 = math.sqrt(bx * bx + by * by + bz * bz)
    cos_angle = 0.0
    if len1 > 0 and len2 > 0:
        cos_angle = (ax * bx + ay * by + az * bz) / (len1 * len2)
    if 1.0 < cos_angle < 1.0001:
        cos_angle = 1.0
    elif -1.0001 < cos_angle < -1.0:
        cos_angle = -1.0
    angle = math.acos(cos_angle) if -1.0 <= cos_angle <= 1.0 else 0.0
    return angle * 180.0 / math.pi


@njit(cache=True, nogil=True)
def triangle_quality(p, tri):
    """VTK's minimum angle (deg) and scaled Jacobian of each triangle
    (``vtkMeshQuality``'s TriangleMinAngle and TriangleScaledJacobian, i.e.
    verdict's ``tri_minimum_angle`` and ``tri_scaled_jacobian``): the
    angle equal to VTK's, the Jacobian to 1e-15 (VTK's verdict orders the
    products otherwise).

    Parameters
    ----------
    p : (N, 3) float
    tri : (T, 3) int64

    Returns
    -------
    min_angle, scaled_jacobian : (T,) float
    """
    t_count = tri.shape[0]
    min_angle = np.empty(t_count)
    jac = np.empty(t_count)
    detw = 2.0 / math.sqrt(3.0)
    for t in range(t_count):
        a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
        # sides 0: a->b, 1: b->c, 2: a->c (verdict's order).
        s0x, s0y, s0z = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1], p[b, 2] - p[a, 2]
        s1x, s1y, s1z = p[c, 0] - p[b, 0], p[c, 1] - p[b, 1], p[c, 2] - p[b, 2]
        s2x, s2y, s2z = p[c, 0] - p[a, 0], p[c, 1] - p[a, 1], p[c, 2] - p[a, 2]
        l0 = s0x * s0x + s0y * s0y + s0z * s0z
        l1 = s1x * s1x + s1y * s1y + s1z * s1z
        l2 = s2x * s2x + s2y * s2y + s2z * s2z
        if l0 == 0.0 or l1 == 0.0 or l2 == 0.0:
            min_angle[t] = 0.0
        else:
            # The smallest angle is opposite the shortest side.
            short = 0
            if l1 < l0:
                short = 1
            if l2 < (l0 if short == 0 else l1):
                short = 2
            if short == 0:
                min_angle[t] = _interior_angle(s2x, s2y, s2z, s1x, s1y, s1z)
            elif short == 1:
                min_angle[t] = _interior_angle(s0x, s0y, s0z, s2x, s2y, s2z)
            else:
                min_angle[t] = _interior_angle(s0x, s0y, s0z, -s1x, -s1y, -s1z)
        # Scaled Jacobian: twice the area over the largest product of two
        # edge lengths, scaled to 1 for an equilateral triangle.
        # verdict's (e2 - e0) x (e1 - e0) with e0 = a->b, e1 = a->c, e2 = b->c.
        fx, fy, fz = s2x - s0x, s2y - s0y, s2z - s0z
        gx, gy, gz = s1x - s0x, s1y - s0y, s1z - s0z
        cx = fy * gz - fz * gy
        cy = fz * gx - fx * gz
        cz = fx * gy - fy * gx
        jacobian = math.sqrt(cx * cx + cy * cy + cz * cz)
        e0, e1, e2 = math.sqrt(l0), math.sqrt(l2), math.sqrt(l1)
        largest = max(e0 * e1, max(e1 * e2, e0 * e2))
        if largest < 2.2250738585072014e-308:
            jac[t] = 0.0
        else:
            jac[t] = jacobian * detw / largest
    return min_angle, jac


@njit(cache=True, nogil=True, inline="always")
def _orient(px, py, qx, qy, rx, ry):
    d = (qx - px) * (ry - py) - (qy - py) * (rx - px)
    return 1.0 if d > 0.0 else (-1.0 if d < 0.0 else 0.0)


@njit(cache=True, nogil=True)
def polygon_self_crossing(loop):
    """Whether a closed (k, 2) polygon crosses itself: two of its segments
    that share no vertex (i and j >= i + 2, not the first and the closing
    one) properly intersect (the orientation signs of each segment's ends
    against the other differ strictly). The pairs are tried in order and the
    first crossing ends the search (the NumPy form formed all k^2 / 2 pairs).
    """
    k = loop.shape[0]
    if k < 4:
        return False
    for i in range(k):
        ax, ay = loop[i, 0], loop[i, 1]
        bx, by = loop[(i + 1) % k, 0], loop[(i + 1) % k, 1]
        for j in range(i + 2, k):
            if i == 0 and j == k - 1:
                continue
            cx, cy = loop[j, 0], loop[j, 1]
            dx, dy = loop[(j + 1) % k, 0], loop[(j + 1) % k, 1]
            d1 = _orient(ax, ay, bx, by, cx, cy)
            d2 = _orient(ax, ay, bx, by, dx, dy)
            if d1 * d2 < 0.0:
                d3 = _orient(cx, cy, dx, dy, ax, ay)
                d4 = _orient(cx, cy, dx, dy, bx, by)
                if d3 * d4 < 0.0:
                    return True
    return False
