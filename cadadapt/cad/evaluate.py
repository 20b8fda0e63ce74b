"""Exact, vectorised evaluation of rational tensor-product B-spline surfaces.

A NURBS surface (eq. 1 of the paper)

    S(u, v) = sum_ij N_i(u) M_j(v) w_ij C_ij / sum_ij N_i(u) M_j(v) w_ij

is evaluated as a polynomial B-spline in homogeneous coordinates
``(w C, w)``, then divided out with the quotient rule for the derivatives,
in one compiled pass per point (:mod:`cadadapt.cad._kernels`). A polynomial
surface skips the homogeneous coordinate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._kernels import evaluate_surface, inverse_knot_differences

__all__ = ["full_knots", "wrap_periodic", "SplineSurface"]

_ORDERS = (0, 1, 2)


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
            coef = np.concatenate([self.poles, np.ones(self.poles.shape[:2] + (1,))], axis=-1)
        self._coef = np.ascontiguousarray(coef)
        self._tu = np.ascontiguousarray(self.knots_u, dtype=float)
        self._tv = np.ascontiguousarray(self.knots_v, dtype=float)
        p, q = (int(d) for d in self.degree)
        self._inv = (inverse_knot_differences(self._tu, p), inverse_knot_differences(self._tv, q))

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
        uv = np.ascontiguousarray(self.wrap(uv), dtype=float)
        p, q = self.degree
        out = evaluate_surface(self._tu, self._tv, *self._inv, int(p), int(q), self._coef, self.rational, uv, order)
        return out[0] if order == 0 else tuple(out)

    def kernel_args(self) -> tuple:
        """The arrays the compiled kernels take for this surface: (tu, tv,
        inv_u, inv_v, p, q, coef, rational)."""
        p, q = self.degree
        return (self._tu, self._tv, *self._inv, int(p), int(q), self._coef, self.rational)

    def with_poles(self, poles: np.ndarray) -> "SplineSurface":
        """The same surface with other control points (weights, knots kept)."""
        return SplineSurface(self.knots_u, self.knots_v, self.degree, poles,
                             self.weights, self.period)

