"""Projection of points onto one face's surface (the point solver of eq. 7).

The foot point minimises ``|S(u, v) - P|^2`` over the surface's parameter
range; the association (:mod:`cadadapt.adaptation.associate`), the RBF method's
re-projection and the validity checks all use it.
"""

from __future__ import annotations

import numpy as np

from .pairs import parameter_bounds

__all__ = ["project_to_face"]


def project_to_face(face, points, uv0, *, max_iter: int = 30, tol_uv: float = 1e-14, tol_dist: float = 0.0):
    """Foot points of ``points`` on ``face``'s surface, from seeds ``uv0``.

    Levenberg-Marquardt on ``|S(u, v) - P|^2`` (Gauss-Newton where the
    surface is regular, damped near collapsed poles where Su or Sv vanish),
    clamped to the surface's parameter range.

    Parameters
    ----------
    face : Face
    points : (m, 3) float
    uv0 : (m, 2) float
    tol_uv : float
        Stop when a step is below this fraction of the parameter range.
    tol_dist : float
        Stop when the point is this close to the surface (model units).

    Returns
    -------
    uv : (m, 2) float
    distance : (m,) float
    """
    lo, hi = parameter_bounds(face)
    uv = np.clip(np.asarray(uv0, float).copy(), lo, hi)
    scale = np.array([face.surface_bounds[1] - face.surface_bounds[0],
                      face.surface_bounds[3] - face.surface_bounds[2]])
    lam = np.full(len(uv), 1e-9)
    s, su, sv = face.evaluate(uv, 1)
    r = s - points
    err = np.einsum("ij,ij->i", r, r)
    active = err > tol_dist ** 2
    for _ in range(max_iter):
        a = np.flatnonzero(active)
        if not len(a):
            break
        A11 = np.einsum("ij,ij->i", su[a], su[a])
        A12 = np.einsum("ij,ij->i", su[a], sv[a])
        A22 = np.einsum("ij,ij->i", sv[a], sv[a])
        g1 = np.einsum("ij,ij->i", su[a], r[a])
        g2 = np.einsum("ij,ij->i", sv[a], r[a])
        d = lam[a] * (A11 + A22 + 1e-300)
        B11, B22 = A11 + d, A22 + d
        det = B11 * B22 - A12 * A12
        du = -(B22 * g1 - A12 * g2) / det
        dv = -(B11 * g2 - A12 * g1) / det
        new = np.clip(uv[a] + np.c_[du, dv], lo, hi)
        sn, sun, svn = face.evaluate(new, 1)
        rn = sn - points[a]
        en = np.einsum("ij,ij->i", rn, rn)
        better = en <= err[a]
        ok = a[better]
        step = np.abs(new[better] - uv[ok]) / scale
        uv[ok], s[ok], su[ok], sv[ok], r[ok], err[ok] = new[better], sn[better], sun[better], svn[better], rn[better], en[better]
        lam[ok] = np.maximum(lam[ok] * 0.1, 1e-12)
        lam[a[~better]] *= 10.0
        done = np.zeros(len(a), dtype=bool)
        done[better] = (step.max(axis=1) <= tol_uv) | (en[better] <= tol_dist ** 2)
        done |= lam[a] > 1e8            # no descent left: at a minimum (or a bound)
        active[a[done]] = False
    return uv, np.sqrt(err)


