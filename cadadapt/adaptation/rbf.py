"""Radial basis function interpolation of displacements (eq. 11-17).

The displacement field

    h(x) = sum_i w_i phi(|x - x_i^s|) + Pi(x)                       (11)

is fixed by exact recovery at the centres (12) and the zero conditions
sum_i w_i q(x_i^s) = 0 for every linear q (13): the symmetric saddle-point
system C_ss [w; c] = [h_s; 0] (14). The displacement of any evaluation
point is then h_a = A_as [w; c] (15-16), either through the weights
(solve, then evaluate) or through the coupling matrix
G = A_as C_ss^-1, reusable for other displacements of the same centres.

The default kernel is the paper's volume spline phi(r) = r (17) with a
linear polynomial; thin-plate, Gaussian and the compactly supported
Wendland C2 (whose interpolation matrix is sparse) are selectable. A dense
system is O(N^3): :func:`greedy_centres` (Rendall and Allen's data
reduction) picks the centres that matter until the interpolation error on
all candidates is below a tolerance, its factorisation grown with the
centres (:class:`SaddleNullSpace`); what it leaves (where the motion
changes over a few grid spacings, e.g. across a thin trailing edge) is
taken by a second, local level: a Wendland C2 interpolant of the residual
with a support of a few spacings, a sparse system solved exactly
(:func:`reduce`). The two levels together are exact at every candidate;
beyond the greedy level they cost a compiled assembly, O(N), and a sparse
LU (:func:`_factor_local`; its cost grows faster than N where the spacing is uneven).

The RBF adaptation method built on it is :mod:`cadadapt.rbf_adapt`; the
volume propagation (both methods) is :mod:`cadadapt.volume`. Both take
their settings as one :class:`RBFOptions`.
"""

from __future__ import annotations

from dataclasses import dataclass

import logging

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg
from scipy.spatial import cKDTree
from threadpoolctl import threadpool_limits

from ..coerce import as_points
from ._rbf_kernels import evaluate_sum, kernel_matrix, wendland_csr

log = logging.getLogger(__name__)

__all__ = ["KERNELS", "wendland_c2", "RBFOptions", "RBFInterpolant", "LocalInterpolant", "TwoLevel", "LinearPlan",
           "Factors", "SaddleLU", "SaddleNullSpace", "fit", "fit_local", "coupling_matrix", "greedy_centres", "reduce"]


def _linear(r, support):
    return r


def _thin_plate(r, support):
    with np.errstate(divide="ignore", invalid="ignore"):
        out = r * r * np.log(r)
    return np.where(r > 0, out, 0.0)


def _gaussian(r, support):
    return np.exp(-(r / support) ** 2)


def wendland_c2(t):
    """Wendland's C2 function (1 - t)^4 (4 t + 1) of t = r / support, zero for t >= 1."""
    t = np.clip(t, 0.0, 1.0)
    return (1.0 - t) ** 4 * (4.0 * t + 1.0)


def _wendland_c2(r, support):
    return wendland_c2(r / support)


#: Kernels phi(r, support); ``support`` is the shape radius where one applies.
KERNELS = {"linear": _linear, "thin_plate": _thin_plate, "gaussian": _gaussian, "wendland_c2": _wendland_c2}


@dataclass(frozen=True)
class RBFOptions:
    """Settings of an RBF interpolation of displacements.

    Attributes
    ----------
    kernel : str
        One of :data:`KERNELS`; the paper's volume spline ``"linear"``
        (phi(r) = r, eq. 17) by default.
    support : float or None
        Support (shape) radius in model units, for ``"gaussian"`` and
        ``"wendland_c2"``; None lets the caller choose one from the model.
    tolerance : float
        Greedy reduction stops when the interpolation error at every
        candidate centre is at most ``tolerance`` times the largest
        displacement.
    max_centres : int
        Upper bound on the centres the greedy reduction may keep (the dense
        system is (n + 4)^2 floats, its LU O(n^3)).
    correct : bool
        Add the local Wendland C2 level that interpolates what the greedy
        level left, so the result is exact at every candidate.
    correction_spacings : float
        Support of the local level, in median nearest-neighbour spacings of
        the candidates.
    fixed_radius : float or None
        RBF method: vertices of fixed components farther than this from the
        moving intersection are zero-displacement centres, so the grid
        re-arranges only around the junction. None: chosen from the motion
        (ten times the largest displacement, at least a quarter of the
        moving intersection's extent). Fix it in optimisation loops: the
        centres and targets then stay the same from one deformation to the
        next, and the factorised coupling route (:class:`LinearPlan`) is
        reused.
    """

    kernel: str = "linear"
    support: float | None = None
    tolerance: float = 1e-3
    max_centres: int = 3000
    fixed_radius: float | None = None
    correct: bool = True
    correction_spacings: float = 2.5

    def __post_init__(self):
        _check(self.kernel, self.support if self.support is not None else 1.0)
        if not (0 < self.tolerance < 1):
            raise ValueError(f"RBF tolerance must be in (0, 1), got {self.tolerance}")
        if self.max_centres < 8:
            raise ValueError(f"max_centres must be at least 8, got {self.max_centres}")
        if self.fixed_radius is not None and not self.fixed_radius > 0:
            raise ValueError(f"fixed_radius must be positive, got {self.fixed_radius}")
        if not self.correction_spacings > 0:
            raise ValueError(f"correction_spacings must be positive, got {self.correction_spacings}")

    def for_model(self, model_size: float, fraction: float = 0.2) -> RBFOptions:
        """These options with a support radius where the kernel needs one
        and none was given: ``fraction`` of the model size (a fifth for a
        surface's junction region; the volume takes the whole size)."""
        if self.kernel in ("gaussian", "wendland_c2") and self.support is None:
            from dataclasses import replace

            return replace(self, support=fraction * float(model_size))
        return self


@dataclass
class RBFInterpolant:
    """A fitted interpolant (eq. 11) of k displacement components.

    Attributes
    ----------
    centres : (n, 3) float
    weights : (n, k) float
        w_i of eq. (11).
    poly : (4, k) float
        Coefficients of the linear polynomial Pi.
    kernel : str
    support : float or None
    """

    centres: np.ndarray
    weights: np.ndarray
    poly: np.ndarray
    kernel: str
    support: float | None = None

    def __call__(self, x) -> np.ndarray:
        """h(x) at (m, 3) points, eq. (15): one compiled pass over the
        centres per point, no (m, n) matrix."""
        x = as_points(x, "x")
        return _evaluate(x, self.centres, self.weights, self.poly, self.kernel, self.support)


def _evaluate(x, centres, weights, poly, kernel, support):
    """sum_j phi(|x - c_j|) w_j + Pi(x) at (m, 3) points (eq. 15)."""
    out = evaluate_sum(x, centres, weights, kernel, support)
    out += poly[0] + x @ poly[1:]
    return out


#: Dense systems up to this size are solved on one BLAS thread: on the
#: shared 2-core machine OpenBLAS's two threads made the solves 1.5-6x
#: slower than one (500: 0.24-0.39 -> 0.06 s, 1000: 0.48 -> 0.21-0.28 s,
#: 2000: 1.5-1.9 -> 1.0 s, 3000: 4.0-4.6 -> 2.4-3.2 s); beyond the greedy's
#: default 3000 centres the threads are left to BLAS.
_ONE_THREAD = 4096


def _blas_threads(n: int):
    """The BLAS thread limit of a dense solve of size n (a context manager)."""
    return threadpool_limits(1 if n <= _ONE_THREAD else None, user_api="blas")


def poly_basis(centres) -> tuple[np.ndarray, float]:
    """Centre c (3,) and scale s of the polynomial basis [s, x - c] the
    saddle systems are solved in.

    The interpolant is the same in any basis of the linear polynomials (the
    zero conditions (13) hold for one exactly when they hold for another).
    Centred, and with the constant at the kernel's magnitude (the linear
    kernel's entries reach ~s), the system is better conditioned: for 1,500
    centres of the F6 in mm, 1/cond 5.7e-8 with [1, x], 7.2e-7 with
    [s, x - c] (3.3e-10 with [1, (x - c) / s]: scaling x down alone is
    worse). Coefficients are handed out in [1, x] (:func:`to_monomial`).
    """
    lo, hi = centres.min(axis=0), centres.max(axis=0)
    return 0.5 * (lo + hi), float((hi - lo).max()) or 1.0


def to_monomial(a, basis) -> np.ndarray:
    """Coefficients (4, k) in the basis [s, x - c] -> in [1, x]."""
    c, s = basis
    return np.vstack([s * a[:1] - c @ a[1:], a[1:]])


def scaled_poly_rows(t, basis) -> np.ndarray:
    """The transpose of :func:`to_monomial`: rows (4, k) [sum g; x^T g] of
    [1, x]^T g -> [s, x - c]^T g (for transposed solves)."""
    c, s = basis
    return np.vstack([s * t[:1], t[1:] - c[:, None] * t[:1]])


def _basis_rows(x, basis) -> np.ndarray:
    """[s, x - c] at (m, 3) points: (m, 4)."""
    c, s = basis
    return np.c_[np.full(len(x), s), x - c]


def _system(centres, kernel, support):
    """The saddle-point matrix C_ss of eq. (14), its polynomial block in
    the basis of :func:`poly_basis`."""
    n = len(centres)
    P = _basis_rows(centres, poly_basis(centres))
    C = np.zeros((n + 4, n + 4))
    C[:n, :n] = kernel_matrix(centres, centres, kernel, support)
    C[:n, n:] = P
    C[n:, :n] = P.T
    return C


def _evaluation_matrix(x, centres, kernel, support):
    """A_as of eq. (16): [phi(|x - x_i|), Pi(x)] at (m, 3) points, Pi in the
    basis of :func:`poly_basis` (that of :func:`_system`)."""
    n = len(centres)
    A = np.empty((len(x), n + 4))
    A[:, :n] = kernel_matrix(x, centres, kernel, support)
    A[:, n:] = _basis_rows(x, poly_basis(centres))
    return A


def _wendland_matrix(x, centres, support):
    """The sparse Wendland C2 matrix phi(|x_j - c_i|) (m, n) CSR of points
    ``x`` (m, 3) against ``centres`` (n, 3), zero beyond ``support``
    (one compiled pass, :func:`~cadadapt.adaptation._rbf_kernels.wendland_csr`)."""
    indptr, indices, data = wendland_csr(x, centres, support)
    return scipy.sparse.csr_matrix((data, indices, indptr), shape=(len(x), len(centres)))


def _local_matrix(centres, support):
    """The local level's matrix phi(|c_j - c_i|) (n, n) of ``centres`` as
    CSC, for its factorisation: exactly symmetric (the distances are the
    same bits both ways), so the CSR arrays are also its CSC ones."""
    indptr, indices, data = wendland_csr(centres, centres, support)
    n = len(centres)
    return scipy.sparse.csc_matrix((data, indices, indptr), shape=(n, n))


def _factor_local(K):
    """Sparse LU of a local level's matrix (positive definite for distinct
    centres: symmetric ordering, diagonal pivots, a Cholesky in effect; on
    the 56k F6 bump's 17.8k candidates 0.12-0.31 s and 1.9M factor entries,
    against 0.19-0.43 s and 2.8M with SuperLU's default COLAMD and partial
    pivoting).

    Its cost grows faster than the candidates: on the 219k F6 grid's 69.5k
    candidates 1.4-3.2 s (10-12x for 3.9x), the factor 20M entries. That
    grid's spacing is bimodal (wing 0.45-0.8 mm, fuselage 1.75-1.9 mm), the
    median between the modes, so the support (2.5 medians) holds 90-210
    wing neighbours against 40-65 at 56k. Measured and not taken: the
    conjugate gradients with a Jacobi preconditioner need 430 (56k) to 770
    (219k, 1e-13) iterations per column -- about the LU's work in compiled
    code and slower in scipy's; SuperLU's incomplete LU as preconditioner
    (4-11 iterations) costs as much as the full LU; COLAMD, MMD on A^T A,
    reverse Cuthill-McKee and a geometric nested dissection all fill more
    (1.5x, 1.5x, 2.6x, 1.4x the entries at 219k)."""
    try:
        return scipy.sparse.linalg.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                        options={"SymmetricMode": True})
    except RuntimeError as err:                   # exactly singular: coincident centres
        raise ValueError("the local RBF level is singular: two candidate centres coincide") from err


def _check(kernel, support):
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {', '.join(KERNELS)}, got {kernel!r}")
    if kernel in ("gaussian", "wendland_c2") and not (support and support > 0):
        raise ValueError(f"the {kernel} kernel needs a positive support radius")


def fit(centres, values, *, kernel: str = "linear", support: float | None = None) -> RBFInterpolant:
    """Solve eq. (14) for the weights: exact at the centres (12), with the
    zero conditions of the linear polynomial (13).

    Parameters
    ----------
    centres : (n, 3) float
    values : (n, k) float
        Displacements h_s at the centres.
    """
    _check(kernel, support)
    centres = as_points(centres, "centres")
    values = np.asarray(values, dtype=float).reshape(len(centres), -1)
    return _fit_factored(centres, values, kernel, support)[0]


def _fit_factored(centres, values, kernel, support):
    """:func:`fit` and the LU factors of its C_ss.

    LU with partial pivoting: the saddle-point matrix is symmetric but
    indefinite, and LAPACK's LU is 2-3x faster here than its LDL^T. getrf
    then getrs is what ``scipy.linalg.solve`` does (bit for bit the same
    weights), with the factors kept.
    """
    n = len(centres)
    C = _system(centres, kernel, support)
    rhs = np.vstack([values, np.zeros((4, values.shape[1]))])
    with _blas_threads(n):
        lu = scipy.linalg.lu_factor(C, check_finite=False)
        if np.any(np.diag(lu[0]) == 0):
            raise np.linalg.LinAlgError("Matrix is singular.")
        sol = scipy.linalg.lu_solve(lu, rhs, check_finite=False)
    return RBFInterpolant(centres, sol[:n], to_monomial(sol[n:], poly_basis(centres)), kernel, support), lu


class SaddleLU:
    """C_ss of eq. (14) LU-factorised (``scipy.linalg.lu_factor``), any
    centres: the fallback of :class:`SaddleNullSpace`.

    Attributes
    ----------
    lu : tuple
        The LU factors of C_ss in the basis ``basis``.
    basis : tuple
        (c (3,), s) of :func:`poly_basis`.
    """

    def __init__(self, centres, kernel, support, basis=None):
        self.basis = poly_basis(centres) if basis is None else basis
        with _blas_threads(len(centres)):
            self.lu = scipy.linalg.lu_factor(_system(centres, kernel, support), check_finite=False)
        if np.any(np.diag(self.lu[0]) == 0):
            raise np.linalg.LinAlgError("Matrix is singular.")

    def solve(self, rhs) -> np.ndarray:
        """C_ss^-1 rhs, rhs (n + 4, k) (C_ss is symmetric: also C_ss^-T rhs)."""
        with _blas_threads(len(rhs)):
            return scipy.linalg.lu_solve(self.lu, rhs, check_finite=False)


#: Sign of phi on the null space of the linear polynomial's conditions (13):
#: -r is conditionally positive definite of order 1, r^2 log r of order 2,
#: the Gaussian and Wendland's C2 positive definite. sign * Q^T K Q is then
#: positive definite (Q a basis of that null space).
_DEFINITE_SIGN = {"linear": -1.0, "thin_plate": 1.0, "gaussian": 1.0, "wendland_c2": 1.0}

#: Smallest |det| of the four anchor centres' polynomial rows [1, (x - c) / s]
#: (6 x the volume of their tetrahedron over s^3) for the null-space route;
#: below it the centres are nearly coplanar and :class:`SaddleLU` is used.
_MIN_ANCHOR_VOLUME = 1e-6


def _anchors(centres) -> np.ndarray:
    """Four well-spread centres (indices): the farthest from the centroid,
    the farthest from it, the farthest from their line, the farthest from
    their plane (the null-space basis is conditioned by their tetrahedron)."""
    x = centres
    i0 = int(np.argmax(np.einsum("ij,ij->i", x - x.mean(axis=0), x - x.mean(axis=0))))
    d = x - x[i0]
    i1 = int(np.argmax(np.einsum("ij,ij->i", d, d)))
    e = d[i1] / (np.linalg.norm(d[i1]) or 1.0)
    perp = d - np.outer(d @ e, e)
    i2 = int(np.argmax(np.einsum("ij,ij->i", perp, perp)))
    nrm = np.cross(d[i1], d[i2])
    i3 = int(np.argmax(np.abs(d @ nrm)))
    return np.array([i0, i1, i2, i3])


class SaddleNullSpace:
    """C_ss of eq. (14) factorised on the null space of the zero conditions
    (13), growable: a Cholesky factor that a greedy reduction extends by
    the rows of the centres it adds instead of refactorising.

    With four anchor centres a (affinely independent), every other centre j
    has barycentric coordinates b_j (P_a^T b_j = p_j), and the columns
    e_j - sum_a b_ja e_a span the null space of P^T: a basis Q that a new
    centre extends by one column without changing the others. On it
    M = sign Q^T K Q is positive definite (:data:`_DEFINITE_SIGN`), so
    C_ss [w; c] = [h; r] is solved by w = w_p + Q z with P_a^T w_p,a = r,
    M z = sign Q^T (h - K w_p), and P_a c = (h - K w)_a. Adding m centres to
    n costs a triangular solve (n^2 m) and a Cholesky of their m x m Schur
    complement: the greedy's rounds together cost one n^3 / 3 Cholesky,
    against the sum of its (n + 4)^3 2/3 LUs from scratch (3.5x the flops
    for its growth by a third per round). The result is C_ss^-1 rhs to
    round-off, as :class:`SaddleLU`'s.

    Parameters
    ----------
    centres : (n, 3) float
        Centres, at least 5, with four affinely independent ones among them.
    kernel, support
        As :func:`fit`.
    basis : tuple, optional
        (c, s) of :func:`poly_basis` (that of ``centres`` when not given);
        the polynomial's coefficients are in it.

    Attributes
    ----------
    centres : (n, 3) float
        In the factor's order: the anchors first, then in the order added.
    perm : (n,) int
        Where the caller's centre i is in the factor's order: the caller's
        order is that of ``centres``, then of those added (:meth:`add`),
        unless :meth:`reorder` changed it. :meth:`solve` takes and returns
        rows in the caller's order.

    Raises
    ------
    numpy.linalg.LinAlgError
        Nearly coplanar centres, or M not numerically positive definite
        (coincident centres); :class:`SaddleLU` then.
    """

    def __init__(self, centres, kernel, support, basis=None):
        centres = np.ascontiguousarray(centres, dtype=float)
        self.kernel, self.support, self.sign = kernel, support, _DEFINITE_SIGN[kernel]
        self.basis = poly_basis(centres) if basis is None else basis
        a = _anchors(centres)
        rest = np.setdiff1d(np.arange(len(centres)), a)
        self.perm = np.arange(4)
        self.centres = centres[a]
        P4 = _basis_rows(self.centres, self.basis)
        unit = np.c_[np.ones(4), (self.centres - self.basis[0]) / self.basis[1]]
        if len(centres) < 5 or abs(np.linalg.det(unit)) < _MIN_ANCHOR_VOLUME:
            raise np.linalg.LinAlgError("the RBF centres are nearly coplanar")
        self._P4 = scipy.linalg.lu_factor(P4)
        self._K44 = kernel_matrix(self.centres, self.centres, kernel, support)
        self._Ka = np.zeros((0, 4))            # K between the other centres and the anchors
        self._B = np.zeros((4, 0))             # their barycentric coordinates
        self._L = np.zeros((0, 0))             # lower Cholesky factor of M
        self.add(centres[rest])
        self.perm = np.argsort(np.r_[a, rest])

    @property
    def n(self) -> int:
        return len(self.centres)

    def _block(self, x, Kx, Bx, col, Kcol, Bcol) -> np.ndarray:
        """M between centres x (rows) and col (columns): sign (K - B_x^T Kcol^T
        - Kx B_col + B_x^T K44 B_col)."""
        M = kernel_matrix(x, col, self.kernel, self.support)
        left = np.c_[Bx.T, Kx]
        right = np.vstack([Kcol.T - self._K44 @ Bcol, Bcol])
        M -= left @ right
        if self.sign < 0:
            M = np.negative(M, out=M)
        return M

    def add(self, new) -> None:
        """Extend the factor by centres ``new`` (m, 3) (appended in this order)."""
        new = np.ascontiguousarray(new, dtype=float).reshape(-1, 3)
        if not len(new):
            return
        old = self.centres[4:]
        n1, m = len(old), len(new)
        # L is kept C-ordered: L.T is then a Fortran-ordered upper factor
        # U (U^T U = M) that LAPACK takes without a copy.
        L = np.zeros((n1 + m, n1 + m))
        L[:n1, :n1] = self._L
        with _blas_threads(n1 + m):
            Kn = kernel_matrix(new, self.centres[:4], self.kernel, self.support)
            Bn = scipy.linalg.lu_solve(self._P4, _basis_rows(new, self.basis).T, trans=1, check_finite=False)
            S = self._block(new, Kn, Bn, new, Kn, Bn)
            if n1:
                Mon = self._block(old, self._Ka, self._B, new, Kn, Bn)        # (n1, m)
                X = scipy.linalg.solve_triangular(self._L.T, Mon, trans="T", lower=False, check_finite=False)
                L[n1:, :n1] = X.T
                S -= X.T @ X
            L[n1:, n1:] = scipy.linalg.cholesky(S, lower=True, check_finite=False)
        self._L = L
        self.perm = np.r_[self.perm, np.arange(self.n, self.n + m)]
        self.centres = np.vstack([self.centres, new])
        self._Ka = np.vstack([self._Ka, Kn])
        self._B = np.hstack([self._B, Bn])

    def reorder(self, idx) -> None:
        """The caller's centre i becomes its present centre ``idx[i]``."""
        self.perm = self.perm[idx]

    def solve(self, rhs) -> np.ndarray:
        """C_ss^-1 rhs, rhs (n + 4, k) rows in the caller's order (C_ss is
        symmetric: also C_ss^-T rhs)."""
        rhs = np.asarray(rhs, dtype=float)
        n = self.n
        h = np.empty((n, rhs.shape[1]))
        h[self.perm] = rhs[:n]
        with _blas_threads(n):
            wp = scipy.linalg.lu_solve(self._P4, rhs[n:], trans=1, check_finite=False)   # P_a^T w_p = r
            Ka = np.vstack([self._K44, self._Ka])                                        # K[:, anchors]
            g = h - Ka @ wp
            q = g[4:] - self._B.T @ g[:4]
            z = scipy.linalg.cho_solve((self._L.T, False), self.sign * q, check_finite=False)
            w = np.vstack([wp - self._B @ z, z])
            c = scipy.linalg.lu_solve(self._P4, h[:4] - Ka.T @ w, check_finite=False)
        return np.vstack([w[self.perm], c])


def _factor_saddle(centres, kernel, support, basis=None):
    """C_ss of ``centres`` factorised: :class:`SaddleNullSpace`, or
    :class:`SaddleLU` where that one refuses."""
    try:
        return SaddleNullSpace(centres, kernel, support, basis)
    except np.linalg.LinAlgError:
        return SaddleLU(centres, kernel, support, basis)


def coupling_matrix(centres, x, *, kernel: str = "linear", support: float | None = None) -> np.ndarray:
    """G = A_as C_ss^-1 restricted to the centres' values (eq. 16, route a):
    h_a = G @ h_s for any displacement h_s of these centres.

    Returns
    -------
    (m, n) float
    """
    _check(kernel, support)
    centres, x = as_points(centres, "centres"), as_points(x, "x")
    n = len(centres)
    C = _system(centres, kernel, support)
    A = _evaluation_matrix(x, centres, kernel, support)
    # G = A C^-1 [:, :n]; C is symmetric, so solve C Z = A^T and transpose.
    with _blas_threads(n):
        Z = scipy.linalg.solve(C, A.T, assume_a="gen")
    return Z.T[:, :n]


def greedy_centres(points, values, *, tol: float, kernel: str = "linear", support: float | None = None,
                   start: int = 128, batch: int = 64, max_centres: int = 8000, rng=None):
    """Rendall and Allen's greedy data reduction.

    Starting from a few spread points, fit, measure the error at every
    candidate, add the worst (``batch`` of them, or a third of the centres
    chosen so far if more), and repeat until the largest error is at most
    ``tol`` times the largest displacement.

    Parameters
    ----------
    points : (N, 3) float
        Candidate centres (e.g. every surface vertex of the moved faces).
    values : (N, k) float
        Their known displacements.
    tol : float
        Relative tolerance on the interpolation error.

    Returns
    -------
    selected : (n,) int
        Indices of the centres kept.
    interpolant : RBFInterpolant
    max_error : float
        Largest error over all candidates (model units).
    """
    return _greedy(points, values, tol=tol, kernel=kernel, support=support, start=start, batch=batch,
                   max_centres=max_centres, rng=rng)[:3]


def _greedy(points, values, *, tol, kernel, support, start=128, batch=64, max_centres=8000, rng=None):
    """:func:`greedy_centres`, the factorisation of its last fit
    (:class:`SaddleNullSpace`, grown round by round, or :class:`SaddleLU`)
    and the residual (N, k) values - interpolant(points) it left."""
    points = as_points(points, "points")
    values = np.asarray(values, dtype=float).reshape(len(points), -1)
    scale = float(np.abs(values).max()) or 1.0
    rng = np.random.default_rng(0) if rng is None else rng
    # Spread start: the extremes along each axis plus random points.
    seeds = set(np.r_[np.argmin(points, axis=0), np.argmax(points, axis=0)].tolist())
    seeds |= set(rng.choice(len(points), min(start, len(points)), replace=False).tolist())
    _check(kernel, support)
    # The extremes are centres from the start: the basis is that of every round's centres.
    basis = poly_basis(points)
    order = np.array(sorted(seeds))               # the centres in the order chosen
    try:
        factor = SaddleNullSpace(points[order], kernel, support, basis)
    except np.linalg.LinAlgError:
        factor = None
    while True:
        if factor is None:
            order = np.sort(order)
            factor = SaddleLU(points[order], kernel, support, basis)
        sol = factor.solve(np.vstack([values[order], np.zeros((4, values.shape[1]))]))
        n = len(order)
        interp = RBFInterpolant(points[order], sol[:n], to_monomial(sol[n:], basis), kernel, support)
        residual = values - interp(points)
        err = np.linalg.norm(residual, axis=1)
        worst = float(err.max())
        stop = worst <= tol * scale or n >= min(max_centres, len(points))
        if not stop:
            err[order] = -1.0
            # Grow geometrically: refits are dense, so few large steps beat many small ones.
            room = min(max_centres, len(points)) - n
            add = np.argsort(err)[::-1][:min(room, max(batch, n // 3))]
            add = np.sort(add[err[add] > tol * scale])
            # Empty: the worst error sits at a centre already chosen (round-off
            # of an ill-conditioned system): more centres cannot help; stop
            # here and let the caller compare max_error with the tolerance.
            stop = not len(add)
        if stop:
            perm = np.argsort(order)
            selected = order[perm]
            if isinstance(factor, SaddleNullSpace):
                factor.reorder(perm)
            interp = RBFInterpolant(points[selected], interp.weights[perm], interp.poly, kernel, support)
            return selected, interp, worst, factor, residual
        order = np.r_[order, add]
        if isinstance(factor, SaddleNullSpace):
            try:
                factor.add(points[add])
            except np.linalg.LinAlgError:
                factor = None


@dataclass
class LocalInterpolant:
    """A compactly supported Wendland C2 interpolant (sparse system).

    Attributes
    ----------
    centres : (n, 3) float
    weights : (n, k) float
    support : float
    """

    centres: np.ndarray
    weights: np.ndarray
    support: float

    def __call__(self, x, chunk: int = 200_000) -> np.ndarray:
        """Values at (m, 3) points; zero farther than ``support`` from every centre."""
        x = as_points(x, "x")
        out = np.zeros((len(x), self.weights.shape[1]))
        for s in range(0, len(x), chunk):
            out[s:s + chunk] = _wendland_matrix(x[s:s + chunk], self.centres, self.support) @ self.weights
        return out


@dataclass(frozen=True)
class TwoLevel:
    """The greedy global level plus the local Wendland level (:func:`reduce`).

    Attributes
    ----------
    coarse : RBFInterpolant
    local : LocalInterpolant or None
    greedy_error : float
        Largest error of the greedy level alone at the candidates.
    """

    coarse: RBFInterpolant
    local: LocalInterpolant | None
    greedy_error: float = 0.0

    def __call__(self, x) -> np.ndarray:
        out = self.coarse(x)
        if self.local is not None:
            out += self.local(x)
        return out


def fit_local(centres, values, support: float) -> LocalInterpolant:
    """Wendland C2 interpolant of ``values`` at ``centres``, exact there.

    The matrix phi(|x_i - x_j|) is sparse (zero beyond ``support``) and
    positive definite for distinct centres in 3-D, so a sparse LU solves it.

    Parameters
    ----------
    centres : (n, 3) float
    values : (n, k) float
    support : float
    """
    centres = as_points(centres, "centres")
    values = np.asarray(values, dtype=float).reshape(len(centres), -1)
    factor = _factor_local(_local_matrix(centres, support))
    return LocalInterpolant(centres, factor.solve(values), float(support))


def reduce(points, values, options: RBFOptions = RBFOptions()):
    """Interpolant of ``values`` given at ``points``, with the settings of
    ``options``: the greedy level (:func:`greedy_centres`), then, if
    ``options.correct``, the local Wendland C2 level of what it left.

    Returns
    -------
    selected : (n,) int
        The greedy level's centres.
    interpolant : TwoLevel
        ``interpolant.greedy_error`` is the greedy level's own error.
    max_error : float
        Largest error over all candidates of the whole interpolant.
    """
    return _reduce(points, values, options)[:3]


@dataclass(frozen=True, eq=False)
class Factors:
    """The factorisations a :func:`reduce` made, for a :class:`LinearPlan`
    of the same candidates and greedy centres (no second factorisation).

    Attributes
    ----------
    saddle : SaddleNullSpace or SaddleLU
        C_ss of the greedy centres factorised (rows in the order of the
        selected centres).
    K : scipy.sparse.csc_matrix or None
        The local level's matrix over the candidates (None: no local level).
    local : scipy.sparse.linalg.SuperLU or None
        Its sparse LU.
    """

    saddle: object
    K: object = None
    local: object = None


def _reduce(points, values, options: RBFOptions):
    """:func:`reduce` and its :class:`Factors`."""
    points = as_points(points, "points")
    values = np.asarray(values, dtype=float).reshape(len(points), -1)
    sel, coarse, err, saddle, residual = _greedy(points, values, tol=options.tolerance, kernel=options.kernel,
                                                 support=options.support, max_centres=options.max_centres)
    interp = TwoLevel(coarse, None, err)
    factors = Factors(saddle)
    scale = float(np.abs(values).max()) or 1.0
    if options.correct and err > 1e-12 * scale:
        support = _local_support(points, options)
        # fit_local, with its matrix and factor kept.
        K = _local_matrix(points, support)
        factor = _factor_local(K)
        wl = factor.solve(residual)
        interp = TwoLevel(coarse, LocalInterpolant(points, wl, float(support)), err)
        factors = Factors(saddle, K, factor)
        # interp(points) - values, the greedy level's part not evaluated
        # again, the local level's by its matrix at the candidates (what
        # interp.local(points) assembles, the same compiled pass, bit for bit).
        err = float(np.linalg.norm(K @ wl - residual, axis=1).max())
        log.debug("RBF: %d greedy centres (error %.2e), local level on %d candidates (support %.3g)",
                  len(sel), interp.greedy_error, len(points), support)
    return sel, interp, err, factors


def _local_support(points, options: RBFOptions) -> float:
    d, _ = cKDTree(points).query(points, k=2, workers=-1)
    return options.correction_spacings * float(np.median(d[:, 1]))


class LinearPlan:
    """The two-level interpolant of :func:`reduce` with its centres fixed,
    as the linear map it is: displacements at the candidates -> values at
    the targets.

    This is the factored form of the paper's coupling-matrix route
    G = A_as C_ss^-1 (eq. 16, route a): C_ss is factorised once
    (:func:`_factor_saddle`) and A_as kept, so a later displacement of the
    same candidates costs two triangular solves, one sparse solve (the local level) and a few matrix
    products, instead of a new greedy reduction. The centres are those the
    greedy reduction chose for an earlier displacement; the local level
    keeps the result exact at every candidate for any displacement.

    Parameters
    ----------
    points : (N, 3) float
        Candidate centres.
    targets : (m, 3) float
        Where the values are wanted.
    selected : (n,) int
        The greedy level's centres (indices into ``points``).
    options : RBFOptions
    factors : Factors, optional
        The factorisations of the reduction that chose ``selected`` on these
        ``points`` with these ``options`` (kept instead of made again).
    """

    def __init__(self, points, targets, selected, options: RBFOptions, factors: Factors | None = None):
        points, targets = as_points(points, "points"), as_points(targets, "targets")
        self.selected = np.asarray(selected, dtype=np.int64)
        self.options = options
        self._points, self._targets = points, targets
        self._centres = points[self.selected]
        if factors is not None:
            self._saddle = factors.saddle
        else:
            self._saddle = _factor_saddle(self._centres, options.kernel, options.support)
        self._basis = self._saddle.basis
        self._local = None
        if options.correct:
            support = _local_support(points, options)
            if factors is not None and factors.local is not None:
                self._K, self._local = factors.K, factors.local
            else:
                self._K = _local_matrix(points, support)
                self._local = _factor_local(self._K)
            self._B = _wendland_matrix(targets, points, support)

    def __call__(self, values):
        """Values at the targets for displacements ``values`` (N, k) at the
        candidates, and the largest error left at the candidates.

        Returns
        -------
        (m, k) float, float
        """
        values = np.asarray(values, dtype=float).reshape(len(self._points), -1)
        rhs = np.vstack([values[self.selected], np.zeros((4, values.shape[1]))])
        w = self._saddle.solve(rhs)
        n, o = len(self.selected), self.options
        w = np.vstack([w[:n], to_monomial(w[n:], self._basis)])
        # A_as [w; c] evaluated (eq. 16), never formed: the two (N, n) and
        # (m, n) matrices were ~400 MB each on the 56k grid.
        at_points = _evaluate(self._points, self._centres, w[:n], w[n:], o.kernel, o.support)
        out = _evaluate(self._targets, self._centres, w[:n], w[n:], o.kernel, o.support)
        if self._local is not None:
            wl = self._local.solve(np.ascontiguousarray(values - at_points))
            at_points = at_points + self._K @ wl
            out = out + self._B @ wl
        err = float(np.linalg.norm(at_points - values, axis=1).max()) if len(values) else 0.0
        return out, err
