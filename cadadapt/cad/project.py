"""Projection of points onto one face's surface (the point solver of eq. 7).

The foot point minimises ``|S(u, v) - P|^2`` over the surface's parameter
range; the association (:mod:`cadadapt.adaptation.associate`), the RBF method's
re-projection and the validity checks all use it.
"""

from __future__ import annotations

import numpy as np

from ._kernels import project_points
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
        with np.errstate(invalid="ignore"):             # -inf + inf in a periodic direction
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
    """The iteration of :func:`project_to_face`, compiled and point by point
    (:func:`cadadapt.cad._kernels.project_points`): (uv, squared distance,
    Su, Sv)."""
    spline = face.spline
    start = np.asarray(spline.domain()[0::2], dtype=float)
    period = np.array([per or 0.0 for per in spline.period], dtype=float)
    return project_points(*spline.kernel_args(), start, period, np.ascontiguousarray(points, dtype=float),
                          np.ascontiguousarray(uv0, dtype=float), np.asarray(lo, dtype=float),
                          np.asarray(hi, dtype=float), np.asarray(scale, dtype=float), int(max_iter),
                          float(tol_uv), float(tol_dist) ** 2)
