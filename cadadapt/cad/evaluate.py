"""Exact, vectorised evaluation of rational tensor-product B-spline surfaces.

A NURBS surface (eq. 1 of the paper)

    S(u, v) = sum_ij N_i(u) M_j(v) w_ij C_ij / sum_ij N_i(u) M_j(v) w_ij

is evaluated as a polynomial B-spline in homogeneous coordinates
``(w C, w)`` with :class:`scipy.interpolate.NdBSpline`, then divided out with
the quotient rule for the derivatives. A polynomial surface skips the
homogeneous coordinate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import NdBSpline

__all__ = ["full_knots", "wrap_periodic", "SplineSurface"]

_ORDERS = {0: ((0, 0),), 1: ((0, 0), (1, 0), (0, 1)),
           2: ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))}


def full_knots(knots: np.ndarray, mults: np.ndarray) -> np.ndarray:
    """The full knot vector: each distinct knot repeated by its multiplicity."""
    return np.repeat(np.asarray(knots, dtype=float), np.asarray(mults, dtype=int))


def wrap_periodic(uv: np.ndarray, lo, period) -> np.ndarray:
    """Parameters of a periodic direction brought into [lo, lo + period).

    One rule for both callers, which differ only in ``lo``: the evaluator
    wraps into its knot range (where the clamped spline is defined), a
    :class:`~cadadapt.cad.Face` into its trimmed (u, v) range, which may
    straddle the end of the knot range (a face on [4, 8.5] of a surface
    periodic on [2, 7]).

    Parameters
    ----------
    uv : (M, 2) float
    lo : (float, float)
        Start of the range in u and in v.
    period : (float or None, float or None)
        Period of each direction; None leaves that direction unchanged.

    Returns
    -------
    (M, 2) float
        A new array.
    """
    out = np.array(uv, dtype=float)
    for k, per in enumerate(period):
        if per:
            out[:, k] = lo[k] + np.mod(out[:, k] - lo[k], per)
    return out


@dataclass
class SplineSurface:
    """A clamped (non-periodic) NURBS surface ready for vectorised evaluation.

    Parameters
    ----------
    knots_u, knots_v : (nu + p + 1,), (nv + q + 1,) float
        Full knot vectors.
    degree : (int, int)
        Degrees (p, q).
    poles : (nu, nv, 3) float
        Control points C_ij.
    weights : (nu, nv) float or None
        Weights w_ij; None for a polynomial surface.
    period : (float or None, float or None)
        Period of a periodic direction: parameters are wrapped into the knot
        range before evaluation, as OCCT does on a periodic surface.
    """

    knots_u: np.ndarray
    knots_v: np.ndarray
    degree: tuple[int, int]
    poles: np.ndarray
    weights: np.ndarray | None = None
    period: tuple[float | None, float | None] = (None, None)

    def __post_init__(self):
        self.poles = np.ascontiguousarray(self.poles, dtype=float)
        if self.weights is not None:
            self.weights = np.ascontiguousarray(self.weights, dtype=float)
            coef = np.concatenate([self.poles * self.weights[..., None],
                                   self.weights[..., None]], axis=-1)
        else:
            coef = self.poles
        self._spline = NdBSpline((np.asarray(self.knots_u, float), np.asarray(self.knots_v, float)),
                                 coef, tuple(int(d) for d in self.degree))

    @property
    def rational(self) -> bool:
        return self.weights is not None

    def domain(self) -> tuple[float, float, float, float]:
        """(u0, u1, v0, v1): the knot range the surface is defined on."""
        p, q = self.degree
        tu, tv = self.knots_u, self.knots_v
        return (float(tu[p]), float(tu[-p - 1]), float(tv[q]), float(tv[-q - 1]))

    def wrap(self, uv: np.ndarray) -> np.ndarray:
        """Periodic parameters brought into the knot range (others unchanged;
        ``uv`` itself is returned when no direction is periodic)."""
        if self.period == (None, None):
            return uv
        return wrap_periodic(uv, self.domain()[0::2], self.period)

    def evaluate(self, uv: np.ndarray, order: int = 0):
        """Point and derivatives at (M, 2) parameters.

        Parameters
        ----------
        uv : (M, 2) float
            Parameters, already coerced.
        order : {0, 1, 2}

        Returns
        -------
        S : (M, 3) float
            When ``order == 0``.
        (S, Su, Sv) or (S, Su, Sv, Suu, Suv, Svv) : tuple of (M, 3) float
            When ``order`` is 1 or 2.
        """
        if order not in _ORDERS:
            raise ValueError(f"order must be 0, 1 or 2, got {order!r}")
        uv = self.wrap(uv)
        raw = [self._spline(uv, nu=d) for d in _ORDERS[order]]
        if not self.rational:
            return raw[0] if order == 0 else tuple(raw)
        return _quotient(raw, order)

    def with_poles(self, poles: np.ndarray) -> "SplineSurface":
        """The same surface with other control points (weights, knots kept)."""
        return SplineSurface(self.knots_u, self.knots_v, self.degree, poles,
                             self.weights, self.period)


def _quotient(raw, order):
    """Derivatives of A / w from those of the homogeneous A and w."""
    w = raw[0][:, 3:4]
    s = raw[0][:, :3] / w
    if order == 0:
        return s
    wu, wv = raw[1][:, 3:4], raw[2][:, 3:4]
    su = (raw[1][:, :3] - wu * s) / w
    sv = (raw[2][:, :3] - wv * s) / w
    if order == 1:
        return s, su, sv
    wuu, wuv, wvv = raw[3][:, 3:4], raw[4][:, 3:4], raw[5][:, 3:4]
    suu = (raw[3][:, :3] - 2 * wu * su - wuu * s) / w
    suv = (raw[4][:, :3] - wu * sv - wv * su - wuv * s) / w
    svv = (raw[5][:, :3] - 2 * wv * sv - wvv * s) / w
    return s, su, sv, suu, suv, svv
