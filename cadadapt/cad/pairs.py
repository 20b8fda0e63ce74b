"""Points on two (or three) surfaces at once: vertices of intersections,
seams and corners.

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

__all__ = ["PairSolution", "PointSolution", "solve_pairs", "solve_points", "nearest_common_points", "alternating_newton", "parameter_bounds", "surface_range", "beyond", "spread"]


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
    (:func:`solve_points` with two faces.)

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
    ua, ub = as_uv(uv_a, "uv_a"), as_uv(uv_b, "uv_b")
    sol = solve_points(cad, np.c_[face_a, face_b], np.stack([ua, ub], axis=1), tol=tol, max_iter=max_iter)
    return PairSolution(sol.uv[:, 0], sol.uv[:, 1], sol.points, sol.residual, sol.iterations, sol.history,
                        sol.tol)


@dataclass
class PointSolution:
    """Result of :func:`solve_points` (arrays over the n points).

    Attributes
    ----------
    uv : (n, k, 2) float
        Solved parameters on each of the k faces.
    points : (n, 3) float
        Mean of the k surface points.
    residual : (n,) float
        Largest distance between two of the k surface points (model units).
    iterations : (n,) int
    history : list of float
        Largest residual norm after each iteration.
    tol : float
    """

    uv: np.ndarray
    points: np.ndarray
    residual: np.ndarray
    iterations: np.ndarray
    history: list
    tol: float

    @property
    def converged(self) -> np.ndarray:
        """(n,) bool: points whose k surface points are within tol."""
        return self.residual <= self.tol


def spread(points: np.ndarray) -> np.ndarray:
    """Largest pairwise distance among (n, k, 3) points, per row (rows of
    NaN, empty slots, are left out)."""
    k = points.shape[1]
    out = np.zeros(len(points))
    for i in range(k):
        for j in range(i + 1, k):
            out = np.fmax(out, np.linalg.norm(points[:, i] - points[:, j], axis=1))
    return out


def _line_search(residual, x, step, lo, hi, norm0, halvings: int = 8):
    """Halve the step (kept inside the bounds) until the residual norm falls
    below ``norm0``, per row; rows where none does keep ``better`` False."""
    xt, rt, Jt, pt, nt, better, _ = line_search_scaled(residual, x, step, lo, hi, norm0, halvings)
    return xt, rt, Jt, pt, nt, better


def line_search_scaled(residual, x, step, lo, hi, norm0, halvings: int = 8):
    """:func:`_line_search`, also giving the scale of the step each row took
    ((n,) float; what the derivatives' replay of the Newton needs)."""
    scale = np.ones(len(x))
    for _ in range(halvings):
        used = scale.copy()
        xt = np.clip(x + scale[:, None] * step, lo, hi)
        rt, Jt, pt = residual(xt)
        nt = np.linalg.norm(rt, axis=1)
        better = nt < norm0
        if better.all():
            break
        scale = np.where(better, scale, 0.5 * scale)
    return xt, rt, Jt, pt, nt, better, used


def _active_set_step(J, r, x, lo, hi, eps):
    """A Gauss-Newton step with the parameters at their bounds (to
    ``eps``) that point out held, and those it would carry past a bound put
    on it; the others are solved for what is left of the residual."""
    step = -np.einsum("mij,mj->mi", np.linalg.pinv(J, rcond=1e-12), r)
    blocked = np.zeros_like(step, dtype=bool)
    fixed = np.zeros_like(step)
    for _ in range(3):
        out = ((x <= lo + eps) & (step < 0)) | ((x >= hi - eps) & (step > 0))
        past = ~out & ((x + step < lo) | (x + step > hi))
        new = (out | past) & ~blocked
        if not new.any():
            break
        fixed = np.where(new & past, np.clip(x + step, lo, hi) - x, np.where(new, 0.0, fixed))
        blocked |= new
        rest = r + np.einsum("mij,mj->mi", np.where(blocked[:, None, :], J, 0.0), fixed)
        Jb = np.where(blocked[:, None, :], 0.0, J)
        step = np.where(blocked, fixed, -np.einsum("mij,mj->mi", np.linalg.pinv(Jb, rcond=1e-12), rest))
    return step


def common_point_residual(surfaces):
    """The residual of :func:`solve_points` on k surfaces, as a function of
    the stacked parameters x (m, 2k): ``S_1 - S_j`` for j = 2..k (m, 3(k-1)),
    its Jacobian (m, 3(k-1), 2k) and the k surface points (m, k, 3)."""
    k = len(surfaces)

    def residual(x):
        evals = [s.evaluate(x[:, 2 * j:2 * j + 2], 1) for j, s in enumerate(surfaces)]
        p = np.stack([e[0] for e in evals], axis=1)                    # (m, k, 3)
        r = np.concatenate([p[:, 0] - p[:, j] for j in range(1, k)], axis=1)
        J = np.zeros((len(x), 3 * (k - 1), 2 * k))
        for j in range(1, k):
            rows = slice(3 * (j - 1), 3 * j)
            J[:, rows, 0], J[:, rows, 1] = evals[0][1], evals[0][2]
            J[:, rows, 2 * j], J[:, rows, 2 * j + 1] = -evals[j][1], -evals[j][2]
        return r, J, p

    return residual


#: Steps a point of :func:`solve_points` takes after it reached the target
#: (one quadratic step from ``tol`` reaches rounding level).
POLISH_STEPS = 1


def solve_points(cad, faces, uv, *, tol: float, max_iter: int = 30) -> PointSolution:
    """Points that must lie on k faces at once: an edge (k = 2) or a corner (k = 3).

    The unknowns are the k parameter pairs, the equations
    ``S_1 - S_j = 0`` for j = 2..k (eq. 3 of the paper, extended to a corner:
    six unknowns, six equations). Gauss-Newton with minimum-norm steps,
    kept inside the surfaces' parameter ranges: a parameter on its bound whose
    step points out is frozen for that step (its Jacobian column dropped),
    and a step that does not reduce the residual is halved, so the residual
    never grows. At a degenerate point of a surface (a pole, an apex: Su or
    Sv vanishes) the Jacobian loses rank and the minimum-norm step still
    moves the other parameters, so the iteration converges to the point.
    A point that reached ``tol`` takes :data:`POLISH_STEPS` more steps (while
    they reduce the residual), which leaves it at rounding level: stopping
    at ``tol`` itself made the solution jump by ~``tol`` where the number of
    iterations changes, and central differences of the adaptation saw those
    jumps (1e-12 L over a step of 2e-7 L: 2e-6 relative).

    Parameters
    ----------
    cad : CadModel
    faces : (n, k) int
        Face indices of each point.
    uv : (n, k, 2) float
        Initial parameters on each face.
    tol : float
        Target residual (largest distance between two of the k surface
        points), model units.
    max_iter : int

    Returns
    -------
    PointSolution
    """
    faces = np.asarray(faces, dtype=np.int64)
    n, k = faces.shape
    x_all = np.array(uv, dtype=float).reshape(n, 2 * k)
    if not np.all(np.isfinite(x_all)):
        raise ValueError("uv has a non-finite value (NaN or inf)")
    iters = np.zeros(n, dtype=int)
    res = np.zeros(n)
    pts = np.empty((n, 3))
    worst_by_iter = np.zeros(max_iter + 1)
    keys, inverse = np.unique(faces, axis=0, return_inverse=True) if n else (np.zeros((0, k), int), np.zeros(0, int))
    for g, key in enumerate(keys):
        idx = np.flatnonzero(inverse.ravel() == g)
        surfaces = [cad.faces[int(f)] for f in key]
        bounds = [parameter_bounds(s) for s in surfaces]
        lo = np.concatenate([b[0] for b in bounds])
        hi = np.concatenate([b[1] for b in bounds])
        eps = 1e-12 * np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        x = np.clip(x_all[idx], lo, hi)

        residual = common_point_residual(surfaces)

        r, J, p = residual(x)
        norm = np.linalg.norm(r, axis=1)
        # Points already within tol are left as they are (a zero deformation
        # is the identity); the others are polished past it.
        active = spread(p) > tol
        polished = np.where(active, 0, POLISH_STEPS)
        worst_by_iter[0] = max(worst_by_iter[0], float(norm.max()))
        for it in range(1, max_iter + 1):
            if not active.any():
                break
            a = np.flatnonzero(active)
            polishing = spread(p[a]) <= tol
            Ja, ra, xa = J[a], r[a], x[a]
            step = -np.einsum("mij,mj->mi", np.linalg.pinv(Ja, rcond=1e-12), ra)
            blocked = ((xa <= lo) & (step < 0)) | ((xa >= hi) & (step > 0))
            if blocked.any():
                Jb = np.where(blocked[:, None, :], 0.0, Ja)
                step = -np.einsum("mij,mj->mi", np.linalg.pinv(Jb, rcond=1e-12), ra)
            xt, rt, Jt, pt, nt, better = _line_search(residual, xa, step, lo, hi, norm[a])
            if not (better | polishing).all():
                # The clipped step bent off the Gauss-Newton direction at a
                # bound (seen: a trailing-edge corner stalled 4e-5 off, one
                # parameter 1e-15 inside its bound): an active-set step then.
                w = np.flatnonzero(~better & ~polishing)
                s2 = _active_set_step(Ja[w], ra[w], xa[w], lo, hi, eps)
                x2, r2, J2, p2, n2, b2 = _line_search(residual, xa[w], s2, lo, hi, norm[a[w]])
                xt[w], rt[w], Jt[w], pt[w], nt[w], better[w] = x2, r2, J2, p2, n2, b2
            ok = a[better]
            x[ok], r[ok], J[ok], p[ok], norm[ok] = xt[better], rt[better], Jt[better], pt[better], nt[better]
            iters[ok] += 1
            polished[a] += polishing
            # Converged and polished, or no step reduces the residual any
            # more (rounding, or a true gap).
            active[a] = better & ((spread(pt) > tol) | (polished[a] < POLISH_STEPS))
            worst_by_iter[it] = max(worst_by_iter[it], float(norm.max()))
        x_all[idx] = x
        res[idx] = spread(p)
        pts[idx] = p.mean(axis=1)
    last = int(iters.max()) if n else 0
    sol = PointSolution(x_all.reshape(n, k, 2), pts, res, iters, worst_by_iter[:last + 1].tolist(), float(tol))
    if n and not sol.converged.all():
        log.debug("%d of %d points on %d faces above %.1e after %d iterations (worst %.2e)",
                  int((~sol.converged).sum()), n, k, tol, last, float(res.max()))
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


def nearest_common_points(cad, faces, uv, targets, *, tol: float, radius=None, max_iter: int = 12,
                          weights=(1e2, 1e4, 1e6, 1e8)) -> PointSolution:
    """The point common to k faces (an edge, a corner) nearest to each target.

    Minimises ``W^2 sum_j |S_1 - S_j|^2 + sum_j |S_j - T|^2`` over the k
    parameter pairs for growing weights W (a penalty continuation): the
    terms pulling every surface point towards the target T keep the
    Gauss-Newton system regular where :func:`solve_points` alone is not (a
    tangent seam, whose two surfaces' difference has no normal component to
    first order, lets minimum-norm steps drift along the seam; an edge
    whose faces the file leaves a constant gap apart lets them slide along
    it), and with W large the points meet at the common point nearest T (at
    a gap, the faces' nearest pair of points nearest T). Steps are kept
    inside the surfaces' parameter ranges and halved until the objective
    falls, as in :func:`solve_points`. A row stops at the first weight at
    which its points meet (``tol``), or at the last one that keeps them
    within ``radius`` of the target (faces the file leaves apart: a larger W
    would slide them along the edge to where the gap is smaller).

    Parameters
    ----------
    cad : CadModel
    faces : (n, k) int
    uv : (n, k, 2) float
        Initial parameters (the targets' foot points on each face).
    targets : (n, 3) float
    tol : float
        Target spread of the k points (model units): ``converged``.
    radius : (n,) float, optional
        How far from its target a row's mean point may go (default: no limit).
    max_iter : int
        Iterations per weight.
    weights : sequence of float

    Returns
    -------
    PointSolution
        ``points``: the mean of the k surface points; ``residual``: their spread.
    """
    faces = np.asarray(faces, dtype=np.int64)
    targets = np.asarray(targets, dtype=float)
    n, k = faces.shape
    radius = np.full(n, np.inf) if radius is None else np.broadcast_to(np.asarray(radius, dtype=float), (n,))
    x_all = np.array(uv, dtype=float).reshape(n, 2 * k)
    res = np.zeros(n)
    pts = np.empty((n, 3))
    iters = np.zeros(n, dtype=int)
    keys, inverse = np.unique(faces, axis=0, return_inverse=True) if n else (np.zeros((0, k), int), np.zeros(0, int))
    for g, key in enumerate(keys):
        idx = np.flatnonzero(inverse.ravel() == g)
        surfaces = [cad.faces[int(f)] for f in key]
        bounds = [parameter_bounds(s) for s in surfaces]
        lo = np.concatenate([b[0] for b in bounds])
        hi = np.concatenate([b[1] for b in bounds])
        span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        x = np.clip(x_all[idx], lo, hi)
        t = targets[idx]
        kept = x.copy()
        going = np.ones(len(idx), dtype=bool)
        # A start farther than the radius (a foot point stuck where the
        # parametrisation degenerates) may still come nearer.
        start = np.stack([s.evaluate(x[:, 2 * j:2 * j + 2]) for j, s in enumerate(surfaces)], axis=1).mean(axis=1)
        limit = np.maximum(radius[idx], np.linalg.norm(start - t, axis=1))
        for w in weights:
            def residual(x, t, w=w):
                evals = [s.evaluate(x[:, 2 * j:2 * j + 2], 1) for j, s in enumerate(surfaces)]
                p = np.stack([e[0] for e in evals], axis=1)
                m = len(x)
                r = np.concatenate([w * (p[:, 0] - p[:, j]) for j in range(1, k)]
                                   + [p[:, j] - t for j in range(k)], axis=1)
                J = np.zeros((m, 3 * (2 * k - 1), 2 * k))
                for j in range(1, k):
                    rows = slice(3 * (j - 1), 3 * j)
                    J[:, rows, 0], J[:, rows, 1] = w * evals[0][1], w * evals[0][2]
                    J[:, rows, 2 * j], J[:, rows, 2 * j + 1] = -w * evals[j][1], -w * evals[j][2]
                for j in range(k):
                    rows = slice(3 * (k - 1) + 3 * j, 3 * (k - 1) + 3 * j + 3)
                    J[:, rows, 2 * j], J[:, rows, 2 * j + 1] = evals[j][1], evals[j][2]
                return r, J, p

            r, J, p = residual(x, t)
            norm = np.linalg.norm(r, axis=1)
            active = going.copy()
            for _ in range(max_iter):
                a = np.flatnonzero(active)
                if not len(a):
                    break
                Ja, ra, xa = J[a], r[a], x[a]
                step = -np.einsum("mij,mj->mi", np.linalg.pinv(Ja, rcond=1e-13), ra)
                blocked = ((xa <= lo) & (step < 0)) | ((xa >= hi) & (step > 0))
                if blocked.any():
                    Jb = np.where(blocked[:, None, :], 0.0, Ja)
                    step = -np.einsum("mij,mj->mi", np.linalg.pinv(Jb, rcond=1e-13), ra)
                xt, rt, Jt, pt, nt, better = _line_search(lambda y, ta=t[a]: residual(y, ta), xa, step, lo, hi,
                                                          norm[a])
                ok = a[better]
                moved = np.abs(xt[better] - x[ok]) / span
                x[ok], r[ok], J[ok], p[ok], norm[ok] = xt[better], rt[better], Jt[better], pt[better], nt[better]
                iters[idx[ok]] += 1
                still = np.zeros(len(a), dtype=bool)
                still[better] = moved.max(axis=1) > 1e-15
                active[a] = still
            g = np.flatnonzero(going)
            near = np.linalg.norm(p[g].mean(axis=1) - t[g], axis=1) <= limit[g]
            kept[g[near]] = x[g[near]]
            x[g[~near]] = kept[g[~near]]
            going[g] = near & (spread(p[g]) > tol)
            if not going.any():
                break
        x = kept
        evals = [s.evaluate(x[:, 2 * j:2 * j + 2]) for j, s in enumerate(surfaces)]
        p = np.stack(evals, axis=1)
        x_all[idx] = x
        res[idx] = spread(p)
        pts[idx] = p.mean(axis=1)
    return PointSolution(x_all.reshape(n, k, 2), pts, res, iters, [], float(tol))
