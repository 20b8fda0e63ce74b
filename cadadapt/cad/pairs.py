"""Points on two surfaces at once: vertices of intersections and seams.

A vertex on the edge between faces a and b carries two parameter pairs with
``S_a(u_a, v_a) = S_b(u_b, v_b)`` (eq. 3 of the paper). After a deformation,
or when a mesher leaves the vertex a little off one surface, both pairs are
re-solved together so the two points P = S_a and Q = S_b coincide again.

:func:`solve_pairs` is a vectorised Gauss-Newton on the four unknowns
(u_a, v_a, u_b, v_b) minimising ``|P - Q|^2`` with minimum-norm steps: of all
parameter changes that close the gap it takes the smallest, so the vertex
moves as little as possible along the intersection curve. It converges
quadratically where the surfaces cross; where they are tangent (a smooth
patch seam) the minimum-norm step still closes the gap without wandering.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..coerce import as_face_ids, as_uv

log = logging.getLogger(__name__)

__all__ = ["PairSolution", "solve_pairs", "alternating_newton", "parameter_bounds", "surface_range", "beyond"]


@dataclass
class PairSolution:
    """Result of :func:`solve_pairs` (arrays over the n pairs).

    Attributes
    ----------
    uv_a, uv_b : (n, 2) float
        Solved parameters on faces a and b.
    points : (n, 3) float
        Mid-points (P + Q) / 2, on both surfaces to ``residual / 2``.
    residual : (n,) float
        Final |P - Q| in model units.
    iterations : (n,) int
        Iterations each pair needed.
    history : list of float
        Largest residual after each iteration (for convergence studies).
    tol : float
        The target the pairs were solved to.
    """

    uv_a: np.ndarray
    uv_b: np.ndarray
    points: np.ndarray
    residual: np.ndarray
    iterations: np.ndarray
    history: list
    tol: float

    @property
    def converged(self) -> np.ndarray:
        """(n,) bool: pairs with |P - Q| <= tol."""
        return self.residual <= self.tol


def surface_range(face):
    """(lo, hi) (2,) of each parameter over the face's whole surface
    (``-inf``/``inf`` in a periodic direction, which has no bound)."""
    u0, u1, v0, v1 = face.surface_bounds
    lo = np.array([-np.inf if face.periodic[0] else u0, -np.inf if face.periodic[1] else v0])
    hi = np.array([np.inf if face.periodic[0] else u1, np.inf if face.periodic[1] else v1])
    return lo, hi


def parameter_bounds(face):
    """(lo, hi) the solvers keep each parameter in: the surface's range (a
    plane may be left by its own extent, the plane goes on; a periodic
    direction is free)."""
    lo, hi = surface_range(face)
    if face.surface_type == "plane":
        d = hi - lo
        lo, hi = lo - d, hi + d
    return lo, hi


def beyond(uv, lo, hi, margin=0.0):
    """Which parameters are past (or within ``margin`` of) a bound.

    Parameters
    ----------
    uv : (n, 2) float
    lo, hi : (2,) float
        Bounds (infinite where there is none).
    margin : float or (2,) float
        Distance inside a bound that counts as reaching it (0: strictly beyond).

    Returns
    -------
    below, above : (n, 2) bool
        ``uv < lo + margin`` and ``uv > hi - margin``.
    """
    uv = np.asarray(uv, dtype=float)
    return uv < lo + margin, uv > hi - margin


def solve_pairs(cad, face_a, uv_a, face_b, uv_b, *, tol: float, max_iter: int = 30) -> PairSolution:
    """Re-solve vertices that must lie on two faces at once.

    Gauss-Newton with minimum-norm steps on (u_a, v_a, u_b, v_b), kept inside
    the surfaces' parameter ranges: a parameter on its bound whose step
    points out is frozen for that step (its Jacobian column dropped), and a
    step that does not reduce |P - Q| is halved, so the residual never grows.

    Parameters
    ----------
    cad : CadModel
        The model the faces belong to (possibly deformed).
    face_a, face_b : (n,) int
        Face indices of each pair.
    uv_a, uv_b : (n, 2) float
        Initial parameters on each face.
    tol : float
        Target |P - Q| in model units.
    max_iter : int
        Iteration cap.

    Returns
    -------
    PairSolution
    """
    face_a, face_b = as_face_ids(face_a, "face_a"), as_face_ids(face_b, "face_b")
    ua, ub = as_uv(uv_a, "uv_a").copy(), as_uv(uv_b, "uv_b").copy()
    n = len(face_a)
    iters = np.zeros(n, dtype=int)
    res = np.zeros(n)
    pts = np.empty((n, 3))
    worst_by_iter = np.zeros(max_iter + 1)
    groups: dict = {}
    for k, key in enumerate(zip(face_a.tolist(), face_b.tolist())):
        groups.setdefault(key, []).append(k)
    for (fa, fb), idx in groups.items():
        idx = np.asarray(idx)
        A, B = cad.faces[fa], cad.faces[fb]
        lo = np.concatenate(parameter_bounds(A)[0:1] + parameter_bounds(B)[0:1])
        hi = np.concatenate(parameter_bounds(A)[1:2] + parameter_bounds(B)[1:2])
        x = np.hstack([ua[idx], ub[idx]])                     # (m, 4)
        x = np.clip(x, lo, hi)

        def residual(x):
            pa, pau, pav = A.evaluate(x[:, :2], 1)
            qb, qbu, qbv = B.evaluate(x[:, 2:], 1)
            return pa - qb, np.stack([pau, pav, -qbu, -qbv], axis=2), pa, qb

        r, J, pa, qb = residual(x)
        dist = np.linalg.norm(r, axis=1)
        active = dist > tol
        worst_by_iter[0] = max(worst_by_iter[0], float(dist.max()))
        for it in range(1, max_iter + 1):
            if not active.any():
                break
            a = np.flatnonzero(active)
            Ja, ra, xa = J[a], r[a], x[a]
            step = -np.einsum("mij,mj->mi", np.linalg.pinv(Ja, rcond=1e-12), ra)
            blocked = ((xa <= lo) & (step < 0)) | ((xa >= hi) & (step > 0))
            if blocked.any():
                Jb = np.where(blocked[:, None, :], 0.0, Ja)
                step = -np.einsum("mij,mj->mi", np.linalg.pinv(Jb, rcond=1e-12), ra)
            scale = np.ones(len(a))
            for _ in range(8):
                xt = np.clip(xa + scale[:, None] * step, lo, hi)
                rt, Jt, pt, qt = residual(xt)
                dt = np.linalg.norm(rt, axis=1)
                better = dt < dist[a]
                if better.all():
                    break
                scale = np.where(better, scale, 0.5 * scale)
            ok = a[better]
            x[ok], r[ok], J[ok], pa[ok], qb[ok], dist[ok] = xt[better], rt[better], Jt[better], pt[better], qt[better], dt[better]
            iters[ok] += 1
            # Converged, or no step reduces the gap any more (a true gap).
            active[a] = better & (dt > tol)
            worst_by_iter[it] = max(worst_by_iter[it], float(dist.max()))
        ua[idx], ub[idx] = x[:, :2], x[:, 2:]
        res[idx] = dist
        pts[idx] = 0.5 * (pa + qb)
    last = int(iters.max()) if n else 0
    sol = PairSolution(ua, ub, pts, res, iters, worst_by_iter[:last + 1].tolist(), float(tol))
    if n and not sol.converged.all():
        log.debug("%d of %d pairs above %.1e after %d iterations (worst %.2e)",
                  int((~sol.converged).sum()), n, tol, last, float(res.max()))
    return sol


def alternating_newton(cad, face_a, uv_a, face_b, uv_b, *, tol: float, max_iter: int = 20,
                       relaxation: float = 1.0):
    """The paper's two-step scheme (eq. 4-6), vectorised over the pairs.

    Each iteration first holds Q = S_b(u_b, v_b) and moves (u_a, v_a) so that
    P moves onto Q's projection in S_a's tangent plane (eq. 6), then holds
    the new P and moves (u_b, v_b) the same way. Eq. (6) as printed halves
    the step (Newton on the squared distance); ``relaxation = 1`` takes the
    full projection step, ``0.5`` the printed one. Each step is a projection,
    so the scheme is robust for large motions but only linearly convergent;
    :func:`solve_pairs` finishes quadratically.

    Returns
    -------
    uv_a, uv_b : (n, 2) float
    residual : (n,) float
    iterations : int
    """
    face_a, face_b = as_face_ids(face_a, "face_a"), as_face_ids(face_b, "face_b")
    ua, ub = as_uv(uv_a, "uv_a").copy(), as_uv(uv_b, "uv_b").copy()
    res = np.zeros(len(face_a))
    done_iters = 0
    for (fa, fb) in sorted(set(zip(face_a.tolist(), face_b.tolist()))):
        idx = np.flatnonzero((face_a == fa) & (face_b == fb))
        A, B = cad.faces[fa], cad.faces[fb]
        (loa, hia), (lob, hib) = parameter_bounds(A), parameter_bounds(B)
        xa, xb = ua[idx], ub[idx]
        for it in range(max_iter):
            q = B.evaluate(xb)
            p, pu, pv = A.evaluate(xa, 1)
            xa = np.clip(xa + relaxation * _projection_step(p - q, pu, pv), loa, hia)
            p = A.evaluate(xa)
            q, qu, qv = B.evaluate(xb, 1)
            xb = np.clip(xb + relaxation * _projection_step(q - p, qu, qv), lob, hib)
            r = np.linalg.norm(A.evaluate(xa) - B.evaluate(xb), axis=1)
            done_iters = max(done_iters, it + 1)
            if r.max() <= tol:
                break
        ua[idx], ub[idx], res[idx] = xa, xb, r
    return ua, ub, res, done_iters


def _projection_step(r, su, sv):
    """Eq. (6): the (u, v) step that moves S along its tangent plane by the
    projection of -r (r = S - target), for each row."""
    a11 = np.einsum("ij,ij->i", su, su)
    a12 = np.einsum("ij,ij->i", su, sv)
    a22 = np.einsum("ij,ij->i", sv, sv)
    g1 = np.einsum("ij,ij->i", r, su)
    g2 = np.einsum("ij,ij->i", r, sv)
    d = a11 * a22 - a12 * a12
    d = np.where(np.abs(d) > 1e-300, d, 1e-300)
    return -np.c_[(g1 * a22 - g2 * a12) / d, (g2 * a11 - g1 * a12) / d]
