"""Projection of points onto one face's surface (the point solver of eq. 7).

The foot point minimises ``|S(u, v) - P|^2`` over the surface's parameter
range; the association (:mod:`cadadapt.adaptation.associate`), the RBF method's
re-projection and the validity checks all use it.
"""

from __future__ import annotations

import numpy as np

from .pairs import parameter_bounds

__all__ = ["project_to_face"]


def project_to_face(face, points, uv0, *, max_iter: int = 30, tol_uv: float = 1e-14, tol_dist: float = 0.0,
                    retry_within: float = np.inf):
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
    retry_within : float
        Start again from inside only the points that stopped on a bound or a
        degenerate edge within this distance (farther ones are on no face of
        interest to the caller).

    Returns
    -------
    uv : (m, 2) float
    distance : (m,) float
    """
    lo, hi = parameter_bounds(face)
    scale = np.array([face.surface_bounds[1] - face.surface_bounds[0],
                      face.surface_bounds[3] - face.surface_bounds[2]])
    points = np.asarray(points, dtype=float)
    uv, err, su, sv = _levenberg_marquardt(face, points, np.asarray(uv0, float), lo, hi, scale, max_iter, tol_uv,
                                           tol_dist)
    # Where the iteration stops on a parameter bound off the point (the
    # distance's gradient points out of the surface's range there) or where
    # a parametrisation degenerates (|Su| or |Sv| vanishing along an edge:
    # a pole), Gauss-Newton may have stopped in the wrong basin (a seed on
    # the bound of a trailing edge's dense parametrisation, a point whose
    # foot is a little inside): start again a little and a bit more inside.
    nu, nv = np.linalg.norm(su, axis=1), np.linalg.norm(sv, axis=1)
    span = np.where(np.isfinite(hi - lo), hi - lo, np.where(np.isfinite(scale), scale, 1.0))
    at_bound = (uv <= lo + 1e-12 * span) | (uv >= hi - 1e-12 * span)
    degenerate = np.c_[nu < 1e-6 * nv, nv < 1e-6 * nu]
    stuck = np.flatnonzero((err > tol_dist ** 2) & (err <= retry_within ** 2) & (at_bound | degenerate).any(axis=1))
    if len(stuck):
        mid = np.where(np.isfinite(lo + hi), 0.5 * (lo + hi), uv[stuck])
        which = (at_bound | degenerate)[stuck]
        for frac in (1e-3, 1e-2):
            seed = uv[stuck] + np.where(which, np.sign(mid - uv[stuck]) * frac * span, 0.0)
            uv2, err2, _, _ = _levenberg_marquardt(face, points[stuck], seed, lo, hi, scale, max_iter, tol_uv,
                                                   tol_dist)
            better = err2 < err[stuck]
            uv[stuck[better]], err[stuck[better]] = uv2[better], err2[better]
    return uv, np.sqrt(err)


def _levenberg_marquardt(face, points, uv0, lo, hi, scale, max_iter, tol_uv, tol_dist):
    """The iteration of :func:`project_to_face`: (uv, squared distance, Su, Sv)."""
    uv = np.clip(uv0.copy(), lo, hi)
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
        # A parameter on its bound whose step points out stays there; the
        # other takes its own Newton step (the foot point of a point beyond
        # the surface's edge slides along the edge).
        ua, va = uv[a, 0], uv[a, 1]
        out_u = ((ua <= lo[0]) & (du < 0)) | ((ua >= hi[0]) & (du > 0))
        out_v = ((va <= lo[1]) & (dv < 0)) | ((va >= hi[1]) & (dv > 0))
        du, dv = (np.where(out_u, 0.0, np.where(out_v, -g1 / B11, du)),
                  np.where(out_v, 0.0, np.where(out_u, -g2 / B22, dv)))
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
    return uv, err, su, sv
