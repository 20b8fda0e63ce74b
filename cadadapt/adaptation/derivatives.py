"""Derivatives of the NURBS adaptation with respect to the design vector.

:meth:`cadadapt.Adapter.jvp` and :meth:`cadadapt.Adapter.vjp` are exact
derivatives of what :meth:`~cadadapt.Adapter.adapt` computes on its smooth
branch (the discrete choices it made at the design point held): no finite
differences. The adaptation is replayed in tangent (forward) mode, with as
many tangent directions as asked for at once:

1. the poles, linear in bump amplitudes, translations, pole and FFD
   displacements, smooth in rotation angles (:func:`pole_jacobian`), through
   the same seam holding (a linear map once the held seams are chosen);
2. the intersection (eq. 4-6 then the minimum-norm Newton of
   :func:`~cadadapt.cad.pairs.solve_points`): every iteration adapt takes is
   differentiated, with the surface's second derivatives (S_uu, S_uv, S_vv)
   for the motion of the Jacobian and the tangent surfaces dS/dpoles for
   the motion of the CAD, so the derivative is that of the iterate adapt
   stops at (on the solution curve to the solver's tolerance), including
   where along the curve the iteration's path put it; the chains' re-spacing
   by arc-length fractions likewise;
3. the spring smoothing, eq. (8)-(10), with the same LU factorisation (one
   solve with all tangent directions as right-hand sides), its affine part
   and cap included;
4. the positions S(u, v) on the deformed surfaces: S_u du + S_v dv + S(u, v;
   dpoles).

The vjp (:func:`reverse`) runs the large parts backwards: the positions by
the transposed B-spline basis (w_ij N_ij / W applied to the weights, eq. 1)
and w . (S_u, S_v), the springs by the same LU solved transposed with the
transposes of the affine part and the cap; steps 1-2 (the poles, a few
hundred junction and seam vertices) run forwards with every design
direction at once, and the two meet at the vertices on two faces or more.

The RBF method (:func:`rbf_replay`, :func:`rbf_reverse`) shares steps 1-2,
then the known displacements pass through the interpolation's linear map
G = A_as C_ss^-1 (eq. 16; its transpose C_ss^-T A_as^T and the local
level's K^-T backwards), and the re-projected foot points move by the
implicit derivative of (S - X) . S_u = (S - X) . S_v = 0.

Not differentiable (reported in ``report["derivatives"]``, never silently):
a face the design moves whose poles do not move at the design point (a zero
amplitude: the vertex's input offset is switched on and off there, and the
moving junction changes); an OCCT surface-surface fallback; a Newton step
that needed the active-set finish (a bound reached); and, as for every
iterative scheme, a change in the discrete choices adapt makes (a vertex
handed to the direct Newton, re-spacing switched on or off, an iteration
count, a bound hit): the derivative is that of the branch taken at the point.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import NdBSpline
from scipy.sparse import csr_array
from scipy.special import comb

from ..cad.pairs import (POLISH_STEPS, _active_set_step, _line_search, common_point_residual, line_search_scaled,
                         parameter_bounds, spread)
from ..grid.carrier import set_uv_on_face, uv_on_face
from .deform import _bump, _hold, _rotation, deform_cad
from .design import design_sizes
from .intersection import _in_order, _reached_bound, opened_seams, seam_seeds_kept
from .slots import face_spread, positions
from .smooth import _affine_fit, _periodic_delta

__all__ = ["pole_jacobian", "Tangents", "replay", "reverse", "positions_adjoint", "adapt_flags", "rbf_replay",
           "rbf_reverse", "volume_map", "volume_tangent", "volume_weights"]


# ----------------------------------------------------------------------------
# 1. Poles
# ----------------------------------------------------------------------------

def _bernstein(t, deg):
    """(p, deg+1) Bernstein values and their derivatives at t (p,)."""
    i = np.arange(deg + 1)
    c = comb(deg, i)[None]
    b = c * t[:, None] ** i[None] * (1 - t[:, None]) ** (deg - i)[None]
    # d/dt of t^i (1-t)^(n-i) = i t^(i-1) (1-t)^(n-i) - (n-i) t^i (1-t)^(n-i-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(i[None] > 0, i[None] * t[:, None] ** np.maximum(i - 1, 0)[None], 0.0) \
            * (1 - t[:, None]) ** (deg - i)[None]
        bb = np.where((deg - i)[None] > 0, (deg - i)[None] * (1 - t[:, None]) ** np.maximum(deg - i - 1, 0)[None],
                      0.0) * t[:, None] ** i[None]
    return b, c * (a - bb)


def _ffd_tangent(P, dP, p, seed):
    """Displacement of the poles P (nu, nv, 3) by the FFD ``p`` and its
    tangent given dP (nu, nv, 3, D) and ``seed`` (l m k 3, D): the tangent
    directions of the lattice's own displacements (C order)."""
    lo, hi = p["box"]
    s = (P - lo) / (hi - lo)
    inside = np.all((s >= 0) & (s <= 1), axis=-1)
    D = dP.shape[-1]
    disp = np.zeros_like(P)
    ddisp = np.zeros(P.shape + (D,))
    if not inside.any():
        return disp, ddisp
    x = s[inside]
    dx = dP[inside] / (hi - lo)[None, :, None]                     # (q, 3, D)
    l, m, k = p["shape"]
    (bu, du), (bv, dv), (bw, dw) = _bernstein(x[:, 0], l - 1), _bernstein(x[:, 1], m - 1), _bernstein(x[:, 2], k - 1)
    Dl = np.asarray(p["displacements"], dtype=float)
    weights = np.einsum("pi,pj,pk->pijk", bu, bv, bw).reshape(len(x), -1)      # (q, l m k)
    flat = Dl.reshape(-1, 3)
    disp[inside] = weights @ flat
    # d disp / d s (q, 3, 3): the lattice's displacement field's gradient.
    grad = np.stack([np.einsum("pijk,ijkc->pc", g, Dl, optimize=True)
                     for g in (np.einsum("pi,pj,pk->pijk", du, bv, bw), np.einsum("pi,pj,pk->pijk", bu, dv, bw),
                               np.einsum("pi,pj,pk->pijk", bu, bv, dw))], axis=-1)
    t = np.einsum("pcs,psD->pcD", grad, dx)
    # The lattice's own displacements: d disp / d D_ijkc = B_ijk (c).
    own = np.stack([weights @ seed[c::3] for c in range(3)], axis=1)          # (q, 3, D)
    ddisp[inside] = t + own
    return disp, ddisp


def pole_jacobian(cad, deformations, seed=None, dcad=None) -> tuple[dict, object]:
    """The derivative of every deformed face's poles with respect to the
    design vector, through the seam holding of :func:`deform_cad`.

    Parameters
    ----------
    cad : CadModel
    deformations : list of Deformation
    seed : (n, D) float, optional
        Directions in the design vector (default: the identity, D = n): the
        tangents given are d poles / d x . seed.
    dcad : CadModel, optional
        ``deform_cad(cad, deformations)`` when the caller has it already
        (an adaptation of the same spec kept it).

    Returns
    -------
    dict of int to (nu, nv, 3, D) float
        Per face whose poles the spec touches.
    CadModel
        The deformed CAD (as :func:`deform_cad` gives it).
    """
    n = int(sum(design_sizes(deformations)))
    seed = np.eye(n) if seed is None else np.asarray(seed, dtype=float)
    seed = seed.reshape(n, seed.shape[-1] if seed.ndim == 2 else 1)
    D = seed.shape[1]
    poles = {f.index: f.poles.copy() for f in cad.faces}
    tang: dict = {}
    col = 0
    for d, size in zip(deformations, design_sizes(deformations)):
        ids = cad.face_ids(faces=list(d.faces) if d.faces is not None else None, component=d.component)
        rows = seed[col:col + size]                                             # (size, D)
        for i in ids:
            P = poles[i]
            dP = tang.get(i, np.zeros(P.shape + (D,)))
            if d.kind == "bump":
                unit = dict(d.params, amplitude=1.0)
                dP = dP + _bump(cad.faces[i].poles, unit)[..., None] * rows[0]
                P = P + _bump(cad.faces[i].poles, d.params)
            elif d.kind == "translate":
                dP = dP + rows[None, None]
                P = P + d.params["vector"]
            elif d.kind == "rotate":
                R = _rotation(d.params["axis"], d.params["angle_deg"])
                k = np.asarray(d.params["axis"])
                K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
                a = math.radians(d.params["angle_deg"])
                dR = (math.cos(a) * K + math.sin(a) * K @ K) * (math.pi / 180.0)
                c0 = d.params["center"]
                dP = np.einsum("ijcn,dc->ijdn", dP, R)
                dP += ((P - c0) @ dR.T)[..., None] * rows[0]
                P = (P - c0) @ R.T + c0
            elif d.kind == "poles":
                dP = dP + rows.reshape(P.shape + (D,))
                P = P + d.params["displacements"]
            elif d.kind == "ffd":
                disp, ddisp = _ffd_tangent(P, dP, d.params, rows)
                dP = dP + ddisp
                P = P + disp
            poles[i], tang[i] = P, dP
        col += size
    dcad = deform_cad(cad, deformations) if dcad is None else dcad
    # The seam holding is linear in the displacements once the seams it
    # holds are chosen: the same choice applied to the tangents.
    chosen = [cad.shared_edges[h["edge"]] for h in dcad.seam_holds]
    if chosen:
        work = {f: t.copy() for f, t in tang.items()}
        _hold(cad, work, chosen, {e.index: 0.0 for e in chosen})
        tang = work
    return {f: tang[f] for f in sorted(tang)}, dcad


# ----------------------------------------------------------------------------
# Tangent surfaces
# ----------------------------------------------------------------------------

#: Up to this many tangent directions, :class:`Tangents` evaluates each as a
#: surface of its own (the compiled evaluator); beyond, one spline with
#: every direction as channels.
_FEW = 2


class Tangents:
    """The tangent surfaces S(u, v; dpoles) of the faces, for D directions
    at once: one spline with 3 D coefficients per pole (homogeneous with the
    face's weights when rational: the surface is linear in its poles).

    Parameters
    ----------
    dcad : CadModel
        The deformed CAD.
    dpoles : dict of int to (nu, nv, 3, D) float
    D : int
    """

    def __init__(self, dcad, dpoles: dict, D: int):
        self.D = D
        self.dcad = dcad
        self._splines = {}
        #: Few directions: each one a surface of its own, the face's with the
        #: tangents as poles (the surface is linear in its poles, weights
        #: kept), through the face's own compiled evaluator.
        self._surfaces = {}
        #: The largest tangent of a pole (what a tangent's size is relative to).
        self.scale = 0.0
        for f, dp in dpoles.items():
            if not np.any(dp):
                continue
            self.scale = max(self.scale, float(np.abs(dp).max()))
            sp_ = dcad.faces[f].spline
            if D <= _FEW:
                self._surfaces[f] = [sp_.with_poles(np.ascontiguousarray(dp[..., k])) for k in range(D)]
                continue
            nu, nv = dp.shape[:2]
            c = dp.reshape(nu, nv, 3 * D)
            if sp_.rational:
                # Homogeneous: the weights' channel W first (the quotient
                # rule needs W and its derivatives), then w_ij dP_ij.
                c = np.concatenate([sp_.weights[..., None], c * sp_.weights[..., None]], axis=-1)
            self._splines[f] = NdBSpline((np.asarray(sp_.knots_u, float), np.asarray(sp_.knots_v, float)),
                                         np.ascontiguousarray(c), tuple(int(x) for x in sp_.degree))

    def moves(self, f) -> bool:
        return f in self._splines or f in self._surfaces

    def evaluate(self, f, uv, order=0):
        """[dS] (order 0) or [dS, dS_u, dS_v] (order 1), each (M, 3, D), at parameters uv (M, 2)."""
        return self.evaluate_with(f, uv, order, primal=False)[1]

    def evaluate_with(self, f, uv, order=0, primal=True):
        """The surface's values to ``order + 1`` and the tangents' to ``order``.

        Returns
        -------
        list of (M, 3) float
            [S, S_u, S_v] (order 0) or [S, S_u, S_v, S_uu, S_uv, S_vv] (1);
            empty when ``primal`` is False.
        list of (M, 3, D) float
            [dS] or [dS, dS_u, dS_v].
        """
        M, D = len(uv), self.D
        face = self.dcad.faces[f]
        ders = [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)]
        nt = 1 if order == 0 else 3
        if f in self._surfaces and M:
            e = list(face.evaluate(uv, order + 1)) if primal else []
            x = np.asarray(uv, float)
            parts = [(sf.evaluate(x, 0),) if order == 0 else sf.evaluate(x, 1) for sf in self._surfaces[f]]
            return e, [np.stack([p_[k] for p_ in parts], axis=-1) for k in range(nt)]
        if f not in self._splines or not M:
            e = list(face.evaluate(uv, order + 1)) if primal and M else []
            if primal and not M:
                e = [np.zeros((0, 3))] * (3 if order == 0 else 6)
            return e, [np.zeros((M, 3, D))] * nt
        sp_ = face.spline
        uvw = sp_.wrap(np.asarray(uv, float))
        e = list(face.evaluate(uv, order + 1)) if primal else []
        h = 1 if sp_.rational else 0
        raw = [self._splines[f](uvw, nu=d) for d in ders[:nt]]
        tan = [r[:, h:].reshape(M, 3, D) for r in raw]
        if not sp_.rational:
            return e, tan
        # (w dP) / W and its derivatives (W does not depend on the poles).
        W = raw[0][:, :1, None]
        dS = tan[0] / W
        out_t = [dS] + [(r - rw[:, :1, None] * dS) / W for r, rw in zip(tan[1:], raw[1:])]
        return e, out_t


def _point_tangents(face, T, f, uv, duv, order):
    """Surface values and their tangents at uv (M, 2) moving by duv (M, 2, D).

    Returns (S, Su, Sv), (dS, dSu, dSv) for order 1, (S,), (dS,) for 0."""
    e, t = T.evaluate_with(f, uv, order)
    S, Su, Sv = e[:3]
    du, dv = duv[:, 0, None, :], duv[:, 1, None, :]
    dS = Su[..., None] * du + Sv[..., None] * dv + t[0]
    if order == 0:
        return (S,), (dS,)
    Suu, Suv, Svv = e[3:]
    dSu = Suu[..., None] * du + Suv[..., None] * dv + t[1]
    dSv = Suv[..., None] * du + Svv[..., None] * dv + t[2]
    return (S, Su, Sv), (dS, dSu, dSv)


# ----------------------------------------------------------------------------
# 2. Iterations, in tangent mode
# ----------------------------------------------------------------------------

def _dpinv_apply(A, Ap, dA, r, dr):
    """d(A+ r) for (m, r, c) A, r (m, rows), dr (m, rows, D) -> (m, c, D)."""
    # d(A+) r = -A+ dA A+ r + A+ A+^T dA^T (I - A A+) r + (I - A+ A) dA^T A+^T A+ r,
    # gathered as A+ (dr - dA A+ r + A+^T dA^T res - A v) + v, v = dA^T A+^T A+ r:
    # products of small matrices, batched.
    Apr = np.einsum("mcr,mr->mc", Ap, r)                                     # A+ r
    res = r - np.einsum("mrc,mc->mr", A, Apr)                                # (I - A A+) r
    AAr = np.einsum("mcr,mc->mr", Ap, Apr)                                   # A+^T A+ r
    dAt = dA.transpose(0, 3, 2, 1)                                           # (m, D, c, rows)
    u = np.matmul(dA.transpose(0, 3, 1, 2), Apr[:, None, :, None])[..., 0]   # dA A+ r (m, D, rows)
    q = np.matmul(dAt, res[:, None, :, None])[..., 0]                       # dA^T res (m, D, c)
    v = np.matmul(dAt, AAr[:, None, :, None])[..., 0]                       # (m, D, c)
    inner = (dr.transpose(0, 2, 1) - u + np.matmul(q, Ap) - np.matmul(v, A.transpose(0, 2, 1)))
    return (np.matmul(inner, Ap.transpose(0, 2, 1)) + v).transpose(0, 2, 1)


def solve_points_tangent(dcad, T, faces, uv, duv, *, tol, max_iter, flags):
    """:func:`cadadapt.cad.pairs.solve_points` with tangents.

    Parameters
    ----------
    faces : (n, k) int
    uv : (n, k, 2) float
        Seeds; ``duv`` (n, k, 2, D) their tangents.

    Returns
    -------
    uv (n, k, 2), points (n, 3), duv (n, k, 2, D), dpoints (n, 3, D)
    """
    faces = np.asarray(faces, dtype=np.int64)
    n, k = faces.shape
    D = T.D
    x_all = np.array(uv, dtype=float).reshape(n, 2 * k)
    dx_all = np.array(duv, dtype=float).reshape(n, 2 * k, D)
    pts, dpts = np.empty((n, 3)), np.zeros((n, 3, D))
    keys, inverse = np.unique(faces, axis=0, return_inverse=True) if n else (np.zeros((0, k), int), np.zeros(0, int))
    for g, key in enumerate(keys):
        idx = np.flatnonzero(inverse.ravel() == g)
        surfaces = [dcad.faces[int(f)] for f in key]
        bounds = [parameter_bounds(s) for s in surfaces]
        lo = np.concatenate([b[0] for b in bounds])
        hi = np.concatenate([b[1] for b in bounds])
        x = np.clip(x_all[idx], lo, hi)
        dx = np.where(((x_all[idx] < lo) | (x_all[idx] > hi))[..., None], 0.0, dx_all[idx])

        residual = common_point_residual(surfaces)

        def tangent(x, dx):
            """r, J, p and their tangents dr (m, R, D), dJ (m, R, 2k, D), dp (m, k, 3, D)."""
            vals, tans = zip(*[_point_tangents(s, T, int(key[j]), x[:, 2 * j:2 * j + 2], dx[:, 2 * j:2 * j + 2], 1)
                               for j, s in enumerate(surfaces)])
            m = len(x)
            dr = np.concatenate([tans[0][0] - tans[j][0] for j in range(1, k)], axis=1)
            dJ = np.zeros((m, 3 * (k - 1), 2 * k, D))
            for j in range(1, k):
                rows = slice(3 * (j - 1), 3 * j)
                dJ[:, rows, 0], dJ[:, rows, 1] = tans[0][1], tans[0][2]
                dJ[:, rows, 2 * j], dJ[:, rows, 2 * j + 1] = -tans[j][1], -tans[j][2]
            return dr, dJ, np.stack([t[0] for t in tans], axis=1)

        r, J, p = residual(x)
        norm = np.linalg.norm(r, axis=1)
        active = spread(p) > tol
        polished = np.where(active, 0, POLISH_STEPS)
        for _ in range(1, max_iter + 1):
            if not active.any():
                break
            a = np.flatnonzero(active)
            polishing = spread(p[a]) <= tol
            Ja, ra, xa = J[a], r[a], x[a]
            Jp = np.linalg.pinv(Ja, rcond=1e-12)
            step = -np.einsum("mij,mj->mi", Jp, ra)
            blocked = ((xa <= lo) & (step < 0)) | ((xa >= hi) & (step > 0))
            Jt = Ja
            if blocked.any():
                Jt = np.where(blocked[:, None, :], 0.0, Ja)
                Jp = np.linalg.pinv(Jt, rcond=1e-12)
                step = -np.einsum("mij,mj->mi", Jp, ra)
            dr, dJ, _ = tangent(xa, dx[a])
            dJ = np.where(blocked[:, None, :, None], 0.0, dJ)
            dstep = -_dpinv_apply(Jt, Jp, dJ, ra, dr)
            xt, _, _, pt, nt, better, scale = line_search_scaled(residual, xa, step, lo, hi, norm[a])
            if not (better | polishing).all():
                # The active-set finish (a bound reached): not differentiated.
                w = np.flatnonzero(~better & ~polishing)
                s2 = _active_set_step(Ja[w], ra[w], xa[w], lo, hi, 1e-12 * np.where(np.isfinite(hi - lo), hi - lo, 1.0))
                x2, r2, J2, p2, n2, b2 = _line_search(residual, xa[w], s2, lo, hi, norm[a[w]])
                xt[w], nt[w], better[w], pt[w] = x2, n2, b2, p2
                if b2.any():
                    flags["active_set"] = flags.get("active_set", 0) + int(b2.sum())
                dstep[w] = 0.0
                scale[w] = 1.0
            ok = a[better]
            free = ~((xa + scale[:, None] * step < lo) | (xa + scale[:, None] * step > hi))
            dnew = np.where(free[..., None], dx[a] + scale[:, None, None] * dstep, 0.0)
            x[ok] = xt[better]
            dx[ok] = dnew[better]
            r[ok], J[ok], p[ok] = residual(xt[better])
            norm[ok] = nt[better]
            polished[a] += polishing
            active[a] = better & ((spread(pt) > tol) | (polished[a] < POLISH_STEPS))
        x_all[idx], dx_all[idx] = x, dx
        _, _, dp = tangent(x, dx) if len(x) else (None, None, np.zeros((0, k, 3, D)))
        pts[idx], dpts[idx] = p.mean(axis=1), dp.mean(axis=1)
    return x_all.reshape(n, k, 2), pts, dx_all.reshape(n, k, 2, D), dpts


def _projection_step_tangent(r, su, sv, dr, dsu, dsv):
    """Eq. (6) and its tangent: s = -M^-1 g, M the tangent plane's metric."""
    a11, a12, a22 = (su * su).sum(1), (su * sv).sum(1), (sv * sv).sum(1)
    g1, g2 = (r * su).sum(1), (r * sv).sum(1)
    d = a11 * a22 - a12 * a12
    d = np.where(np.abs(d) > 1e-300, d, 1e-300)
    s = -np.c_[(g1 * a22 - g2 * a12) / d, (g2 * a11 - g1 * a12) / d]
    dot = lambda x, y: np.einsum("mc,mcD->mD", x, y)                           # noqa: E731
    da11, da22 = 2 * dot(su, dsu), 2 * dot(sv, dsv)
    da12 = dot(su, dsv) + dot(sv, dsu)
    dg1, dg2 = dot(su, dr) + dot(r, dsu), dot(sv, dr) + dot(r, dsv)
    # M s = -g  =>  M ds = -(dg + dM s)
    q1 = -(dg1 + da11 * s[:, 0, None] + da12 * s[:, 1, None])
    q2 = -(dg2 + da12 * s[:, 0, None] + da22 * s[:, 1, None])
    ds = np.stack([(q1 * a22[:, None] - q2 * a12[:, None]) / d[:, None],
                   (q2 * a11[:, None] - q1 * a12[:, None]) / d[:, None]], axis=1)
    return s, ds


def alternating_tangent(dcad, T, face_a, ua, dua, face_b, ub, dub, *, tol, max_iter):
    """:func:`cadadapt.cad.pairs.alternating_newton` (relaxation 1) with tangents."""
    ua, ub, dua, dub = ua.copy(), ub.copy(), dua.copy(), dub.copy()
    for fa, fb in sorted(set(zip(face_a.tolist(), face_b.tolist()))):
        idx = np.flatnonzero((face_a == fa) & (face_b == fb))
        A, B = dcad.faces[fa], dcad.faces[fb]
        (loa, hia), (lob, hib) = parameter_bounds(A), parameter_bounds(B)
        xa, xb, dxa, dxb = ua[idx], ub[idx], dua[idx], dub[idx]
        for _ in range(max_iter):
            (q,), (dq,) = _point_tangents(B, T, fb, xb, dxb, 0)
            (p, pu, pv), (dp, dpu, dpv) = _point_tangents(A, T, fa, xa, dxa, 1)
            s, ds = _projection_step_tangent(p - q, pu, pv, dp - dq, dpu, dpv)
            free = (xa + s >= loa) & (xa + s <= hia)
            xa, dxa = np.clip(xa + s, loa, hia), np.where(free[..., None], dxa + ds, 0.0)
            (p,), (dp,) = _point_tangents(A, T, fa, xa, dxa, 0)
            (q, qu, qv), (dq, dqu, dqv) = _point_tangents(B, T, fb, xb, dxb, 1)
            s, ds = _projection_step_tangent(q - p, qu, qv, dq - dp, dqu, dqv)
            free = (xb + s >= lob) & (xb + s <= hib)
            xb, dxb = np.clip(xb + s, lob, hib), np.where(free[..., None], dxb + ds, 0.0)
            r = np.linalg.norm(A.evaluate(xa) - B.evaluate(xb), axis=1)
            if r.max() <= tol:
                break
        ua[idx], ub[idx], dua[idx], dub[idx] = xa, xb, dxa, dxb
    return ua, ub, dua, dub


# ----------------------------------------------------------------------------
# The adaptation, replayed
# ----------------------------------------------------------------------------

def _solve_two_tangent(setup, dcad, T, uv, duv, idx, tol, flags):
    """:func:`cadadapt.adaptation.intersection._solve_two` with tangents (in place)."""
    faces = setup.grid.association.faces
    max_iter = setup.tolerances.newton_max_iter
    fa, fb = faces[idx, 0], faces[idx, 1]
    ua0, ub0 = uv[idx, 0].copy(), uv[idx, 1].copy()
    dua0, dub0 = duv[idx, 0].copy(), duv[idx, 1].copy()
    deformed = np.asarray(dcad.deformed_faces, dtype=int)
    swap = np.isin(fa, deformed) & ~np.isin(fb, deformed)
    ff, fm = np.where(swap, fb, fa), np.where(swap, fa, fb)
    sw = swap[:, None]
    uf, um = np.where(sw, ub0, ua0), np.where(sw, ua0, ub0)
    duf, dum = np.where(sw[..., None], dub0, dua0), np.where(sw[..., None], dua0, dub0)
    predicted = np.empty((len(idx), 3))
    for f in np.unique(fm):
        sel = fm == f
        predicted[sel] = dcad.faces[int(f)].evaluate(um[sel])
    tol_slide = 1e-4 * dcad.size
    uf, um, duf, dum = alternating_tangent(dcad, T, ff, uf, duf, fm, um, dum, tol=1e-3 * dcad.size, max_iter=8)
    ua, ub = np.where(sw, um, uf), np.where(sw, uf, um)
    dua, dub = np.where(sw[..., None], dum, duf), np.where(sw[..., None], duf, dum)
    fab = np.c_[fa, fb]
    s_uv, s_pts, s_duv, s_dpts = solve_points_tangent(dcad, T, fab, np.stack([ua, ub], 1), np.stack([dua, dub], 1),
                                                      tol=1e-2 * tol, max_iter=max_iter, flags=flags)
    d_uv, d_pts, d_duv, d_dpts = solve_points_tangent(dcad, T, fab, np.stack([ua0, ub0], 1),
                                                      np.stack([dua0, dub0], 1), tol=1e-2 * tol,
                                                      max_iter=max_iter, flags=flags)
    s_res = face_spread(dcad, fab, s_uv, np.arange(len(idx)))
    d_res = face_spread(dcad, fab, d_uv, np.arange(len(idx)))
    far = (np.linalg.norm(s_pts - predicted, axis=1) > 3.0 * np.linalg.norm(d_pts - predicted, axis=1) + tol_slide)
    slid = (far | _reached_bound(dcad, fa, ua0, s_uv[:, 0]) | _reached_bound(dcad, fb, ub0, s_uv[:, 1])
            | (s_res > tol))
    take = slid & (d_res <= tol) & ~(_reached_bound(dcad, fa, ua0, d_uv[:, 0]) | _reached_bound(dcad, fb, ub0, d_uv[:, 1]))
    t = take[:, None]
    out_uv = np.where(t[..., None], d_uv, s_uv)
    out_duv = np.where(t[..., None, None], d_duv, s_duv)
    uv[idx, :2], duv[idx, :2] = out_uv, out_duv
    return np.where(t, d_pts, s_pts), np.where(t[..., None], d_dpts, s_dpts)


def _pair_point_tangent(dcad, T, faces, uv, duv, idx, face):
    u = uv_on_face(faces, uv, face, idx)
    du = uv_on_face(faces, duv, face, idx)
    (S,), (dS,) = _point_tangents(dcad.faces[face], T, face, u, du, 0)
    return S, dS


def _fractions_tangent(points, dpoints, chain):
    """Arc-length fractions of a chain and their tangents (k,), (k, D)."""
    seg = np.diff(points[chain], axis=0)
    dseg = np.diff(dpoints[chain], axis=0)
    L = np.linalg.norm(seg, axis=1)
    dL = np.einsum("ic,icD->iD", seg, dseg) / np.maximum(L, 1e-300)[:, None]
    s = np.r_[0.0, np.cumsum(L)]
    ds = np.vstack([np.zeros((1, dseg.shape[-1])), np.cumsum(dL, axis=0)])
    if s[-1] <= 0:
        return s, np.zeros_like(ds)
    return s / s[-1], ds / s[-1] - s[:, None] * ds[-1][None] / s[-1] ** 2


def _respace_chains_tangent(setup, dcad, T, uv, duv, chains, solved, dsolved, tol, flags):
    faces = setup.grid.association.faces
    points0 = setup.grid.points
    seeds_a, seeds_b, dseeds_a, dseeds_b, targets, fa_all, fb_all = [], [], [], [], [], [], []
    for chain, (fa, fb), s0 in chains:
        sub = chain[_in_order(solved[chain], points0[chain])]
        s, ds = _fractions_tangent(solved, dsolved, sub)
        k = np.searchsorted(s, s0[1:-1], side="right").clip(1, len(sub) - 1)
        den = np.maximum(s[k] - s[k - 1], 1e-300)
        w = ((s0[1:-1] - s[k - 1]) / den)[:, None]
        dw = (-ds[k - 1] / den[:, None] - (s0[1:-1] - s[k - 1])[:, None] * (ds[k] - ds[k - 1]) / den[:, None] ** 2)
        inner = chain[1:-1]
        two = (faces[inner] >= 0).sum(axis=1) == 2
        ua, ub = uv_on_face(faces, uv, fa, sub), uv_on_face(faces, uv, fb, sub)
        dua, dub = uv_on_face(faces, duv, fa, sub), uv_on_face(faces, duv, fb, sub)
        for u, du, seeds, dseeds in ((ua, dua, seeds_a, dseeds_a), (ub, dub, seeds_b, dseeds_b)):
            seeds.append(((1 - w) * u[k - 1] + w * u[k])[two])
            dseeds.append(((1 - w)[..., None] * du[k - 1] + w[..., None] * du[k]
                           + (u[k] - u[k - 1])[..., None] * dw[:, None, :])[two])
        targets.append(inner[two])
        fa_all.append(np.full(int(two.sum()), fa))
        fb_all.append(np.full(int(two.sum()), fb))
    if not targets or not sum(len(t) for t in targets):
        return
    tgt = np.concatenate(targets)
    fa, fb = np.concatenate(fa_all), np.concatenate(fb_all)
    seeds = np.stack([np.vstack(seeds_a), np.vstack(seeds_b)], 1)
    dseeds = np.stack([np.vstack(dseeds_a), np.vstack(dseeds_b)], 1)
    sol_uv, sol_pts, sol_duv, _ = solve_points_tangent(dcad, T, np.c_[fa, fb], seeds, dseeds, tol=1e-2 * tol,
                                                       max_iter=setup.tolerances.newton_max_iter, flags=flags)
    # The seeds adapt kept (a seam within its file tolerance the solve slid along).
    keep = seam_seeds_kept(setup, dcad, fa, seeds[:, 0], fb, seeds[:, 1], sol_pts, tol)
    if keep.any():
        sol_uv[keep], sol_duv[keep] = seeds[keep], dseeds[keep]
    for j, f in enumerate((fa, fb)):
        for face in np.unique(f):
            sel = f == face
            set_uv_on_face(faces, uv, int(face), tgt[sel], sol_uv[sel, j])
            set_uv_on_face(faces, duv, int(face), tgt[sel], sol_duv[sel, j])


def _intersection_tangent(setup, dcad, T, uv, duv, moving, flags):
    """:func:`cadadapt.adaptation.intersection.solve` with tangents (in place)."""
    faces = setup.grid.association.faces
    corner = (faces[moving] >= 0).sum(axis=1) == 3
    corners, two = moving[corner], moving[~corner]
    if not len(moving):
        return
    tol = setup.tolerances.absolute("intersection", dcad.size)
    carried = np.zeros((len(faces), 3))
    carried[moving] = positions(dcad, faces[moving], uv[moving])
    D = T.D
    solved, dsolved = np.zeros((len(faces), 3)), np.zeros((len(faces), 3, D))
    if len(corners):
        u3, p3, du3, dp3 = solve_points_tangent(dcad, T, faces[corners], uv[corners], duv[corners], tol=1e-2 * tol,
                                                max_iter=setup.tolerances.newton_max_iter, flags=flags)
        uv[corners], duv[corners] = u3, du3
        solved[corners], dsolved[corners] = p3, dp3
    if len(two):
        solved[two], dsolved[two] = _solve_two_tangent(setup, dcad, T, uv, duv, two, tol, flags)
    slid = np.zeros(len(faces), dtype=bool)
    slid[moving] = np.linalg.norm(solved[moving] - carried[moving], axis=1) > tol
    j = setup.junction
    todo = [(ch, pair, s0) for ch, pair, s0 in zip(j.chains, j.pairs, j.fractions)
            if len(ch) >= 3 and np.isin(ch, moving).all() and slid[ch].any()]
    _respace_chains_tangent(setup, dcad, T, uv, duv, todo, solved, dsolved, tol, flags)
    moved_corners = corners[slid[corners]]
    # Only the moving rows are non-zero: copy those (the rest of the (N, 3, D)
    # tangents stays unallocated).
    todo, pts, dpts = [], solved.copy(), np.zeros(dsolved.shape)
    dpts[moving] = dsolved[moving]
    for ch, pair, s0 in zip(j.seam_chains, j.seam_pairs, j.seam_fractions):
        if ch[0] not in moved_corners:
            continue
        inner = ch[1:]
        pa, dpa = _pair_point_tangent(dcad, T, faces, uv, duv, inner, pair[0])
        pb, dpb = _pair_point_tangent(dcad, T, faces, uv, duv, inner, pair[1])
        pts[inner], dpts[inner] = 0.5 * (pa + pb), 0.5 * (dpa + dpb)
        todo.append((ch, pair, s0))
    _respace_chains_tangent(setup, dcad, T, uv, duv, todo, pts, dpts, tol, flags)
    r = face_spread(dcad, faces, uv, moving)
    if ((r > tol) & ~corner).any():
        flags["occt_fallback"] = int(((r > tol) & ~corner).sum())


def _close_seams_tangent(setup, dcad, T, uv, duv, flags):
    """:func:`cadadapt.adaptation.intersection.close_seams` with tangents (in place)."""
    faces = setup.grid.association.faces
    seam, n_faces, tol = opened_seams(setup, dcad, uv)
    for k in (2, 3):
        sel = seam[n_faces[seam] == k]
        if len(sel):
            u, _, du, _ = solve_points_tangent(dcad, T, faces[sel, :k], uv[sel, :k], duv[sel, :k], tol=1e-2 * tol,
                                               max_iter=setup.tolerances.newton_max_iter, flags=flags)
            uv[sel, :k], duv[sel, :k] = u, du


#: A free vertex whose cap ratio is this close to 1 (relative) sits on the
#: cap's kink to round-off: the point is reported not differentiable.
_AT_CAP = 1e-9


def _cap_flags(flags, capped, ratio):
    """The springs' cap min(1, ratio) on the affine part: the free vertices
    it limits and how close any free vertex is to its switch (ratio = 1)."""
    if flags is not None and len(ratio):
        flags["capped"] = flags.get("capped", 0) + int(capped.sum())
        flags["cap_margin"] = min(flags.get("cap_margin", np.inf), float(np.abs(ratio - 1.0).min()))


def _displace_tangent(sm, uv_fixed0, delta_fixed, ddelta, moving, uv_free0, affine_share=0.1, flags=None):
    """:meth:`FaceSmoother.displace` and its tangent (n_free, 2), (n_free, 2, D)."""
    D = ddelta.shape[-1]
    nf = int(sm.free.sum())
    if sm._lu is None:
        return np.zeros((0, 2)), np.zeros((0, 2, D))

    def solve(rhs):                       # the same LU, every column at once
        b = -(sm._coupling @ rhs)
        return sm._lu.solve(np.ascontiguousarray(b)) if b.shape[1] else b

    flat = lambda a: a.reshape(len(a), -1)                                    # noqa: E731
    if moving.sum() < 3:
        both = solve(np.c_[delta_fixed, flat(ddelta)])
        return both[:, :2], both[:, 2:].reshape(nf, 2, D)
    xm = uv_fixed0[moving]
    affine = _affine_fit(xm, delta_fixed[moving])
    # The fit is linear in the displacements: the same projection on the tangents.
    c = xm.mean(axis=0)
    xc = xm - c
    _, sv, vt = np.linalg.svd(xc, full_matrices=False)
    keep = sv > 0.05 * sv.max() if sv.size and sv.max() > 0 else np.zeros(len(sv), dtype=bool)
    dd = ddelta[moving]
    ddm = dd.mean(axis=0)
    if keep.any():
        basis = vt[keep]
        coords = xc @ basis.T
        dgrad = np.einsum("rp,pcD->rcD", np.linalg.pinv(coords), dd - ddm)
        dM = np.einsum("rk,rcD->kcD", basis, dgrad)
    else:
        dM = np.zeros((2, 2, D))
    daffine = lambda y: ddm[None] + np.einsum("pk,kcD->pcD", np.asarray(y) - c, dM)   # noqa: E731
    residual = np.where(moving[:, None], delta_fixed - affine(uv_fixed0), delta_fixed)
    dres = np.where(moving[:, None, None], ddelta - daffine(uv_fixed0), ddelta)
    total = float(np.sum(delta_fixed[moving] ** 2))
    if total == 0.0 or float(np.sum(residual[moving] ** 2)) > affine_share * total:
        both = solve(np.c_[delta_fixed, flat(ddelta)])
        return both[:, :2], both[:, 2:].reshape(nf, 2, D)
    both = solve(np.c_[residual, moving.astype(float), flat(dres)])
    out, dout = both[:, :3], both[:, 3:].reshape(nf, 2, D)
    a = affine(uv_free0)
    da = daffine(uv_free0)
    sq = np.sum(delta_fixed[moving] ** 2, axis=1)
    m = int(np.argmax(sq))
    cap = float(np.sqrt(sq[m]))
    dcap = np.einsum("c,cD->D", delta_fixed[moving][m], dd[m]) / max(cap, 1e-300)
    norm = np.linalg.norm(a, axis=1)
    ratio = cap / np.maximum(norm, 1e-300)
    capped = ratio < 1.0
    dnorm = np.einsum("pc,pcD->pD", a, da) / np.maximum(norm, 1e-300)[:, None]
    dratio = dcap[None] / np.maximum(norm, 1e-300)[:, None] - cap * dnorm / np.maximum(norm, 1e-300)[:, None] ** 2
    _cap_flags(flags, capped, ratio)
    fac = np.minimum(1.0, ratio)
    da_c = da * fac[:, None, None] + np.where(capped[:, None, None], a[:, :, None] * dratio[:, None, :], 0.0)
    a_c = a * fac[:, None]
    return out[:, :2] + out[:, 2:3] * a_c, dout + out[:, 2:3, None] * da_c


def _smooth_tangent(smoothing, setup, dcad, uv, duv, moving, flags=None):
    """:meth:`Smoothing.apply` with tangents (in place)."""
    faces = setup.grid.association.faces
    uv0 = setup.grid.association.uv
    for f, sm in smoothing.smoothers.items():
        idx = sm.vertices
        face = dcad.faces[f]
        cur, old = uv_on_face(faces, uv, f, idx), uv_on_face(faces, uv0, f, idx)
        dcur = uv_on_face(faces, duv, f, idx)
        delta = _periodic_delta(face, face.wrap(cur) - face.wrap(old))
        fixed = ~sm.free
        d_free, dd_free = _displace_tangent(sm, face.wrap(old[fixed]), delta[fixed], dcur[fixed],
                                            np.isin(idx[fixed], moving), face.wrap(old[sm.free]), flags=flags)
        set_uv_on_face(faces, uv, f, idx[sm.free], old[sm.free] + d_free)
        set_uv_on_face(faces, duv, f, idx[sm.free], dd_free)


def positions_tangent(dcad, T, faces, uv, duv):
    """(N, 3), (N, 3, D): the vertices' positions (mean over their faces) and tangents."""
    n_faces = np.maximum((faces >= 0).sum(axis=1), 1)
    total = np.zeros((len(faces), 3))
    dtotal = np.zeros((len(faces), 3, T.D))
    for slot in range(faces.shape[1]):
        col = faces[:, slot]
        for f in np.unique(col[col >= 0]):
            sel = np.flatnonzero(col == f)
            (S,), (dS,) = _point_tangents(dcad.faces[int(f)], T, int(f), uv[sel, slot], duv[sel, slot], 0)
            total[sel] += S
            dtotal[sel] += dS
    return total / n_faces[:, None], dtotal / n_faces[:, None, None]


def _opening_seams(cad, dcad, T) -> dict:
    """Seams (edge index -> tangent directions) that the deformation leaves
    closed and unheld but the tangent poles open at first order: there adapt
    switches to holding them (a kink of the map)."""
    held = {h["edge"] for h in dcad.seam_holds}
    out = {}
    scale = T.scale
    for e in cad.shared_edges:
        if e.kind != "seam" or e.index in held or not any(T.moves(f) for f in e.faces):
            continue
        d = [T.evaluate(f, uv, 0)[0] for f, uv in zip(e.faces, e.uv)]
        gap = np.linalg.norm(d[0] - d[1], axis=1).max(axis=0)                 # (D,)
        cols = np.flatnonzero(gap > 1e-9 * scale)
        if len(cols):
            out[int(e.index)] = set(cols.tolist())
    return out


def frozen_faces(cad, deformations, dcad) -> list[int]:
    """Faces a deformation with all its design variables zero (a zero
    amplitude, vector, angle or displacements) targets and leaves where they
    were: there adapt switches between keeping the input's offset and moving
    the vertices, a kink of the map. (A face a non-zero deformation leaves
    in place, outside an FFD box say, is not: the design does not move it.)"""
    from .design import design_vector

    targeted = set()
    for d in deformations or []:
        if np.any(design_vector([d])):
            continue
        targeted.update(cad.face_ids(faces=list(d.faces) if d.faces is not None else None, component=d.component))
    return sorted(targeted - set(dcad.deformed_faces))


_FROZEN = ("faces {}: the design moves them but their poles are where they were at this design point (a zero "
           "amplitude or vector): adapt switches there between keeping the input's offset and moving the vertices, "
           "and the junction on them is not moving")


def adapt_flags(setup, deformations, dcad, inter_info: dict, outside) -> dict:
    """``report["derivatives"]`` of an adaptation, from what it already
    knows (no tangents: it costs adapt nothing measurable).

    Parameters
    ----------
    setup : Setup
    deformations : list of Deformation or None
        The spec (None when adapt was given the deformed CAD: the faces it
        targets are then unknown).
    dcad : CadModel
    inter_info : dict
        The intersection's report (``n_occt_fallback``).
    outside : (k,) int
        Vertices the smoothing pushed out of their face's range.

    Returns
    -------
    dict
        ``differentiable`` (bool), ``reasons`` (list of str), ``note``.
    """
    reasons = []
    frozen = frozen_faces(setup.cad, deformations, dcad) if deformations is not None else []
    if frozen:
        reasons.append(_FROZEN.format(frozen))
    if inter_info.get("n_occt_fallback"):
        reasons.append(f"{inter_info['n_occt_fallback']} intersection vertices needed OCCT's surface-surface "
                       "fallback")
    if len(outside):
        reasons.append(f"{len(outside)} vertices pushed past their face's parameter range (a bound)")
    return {"differentiable": not reasons, "reasons": reasons,
            "note": "jvp/vjp's own report also names seams opened at first order and Newton steps at a bound"}


def _junction_tangent(adapter, dcad, T):
    """Steps 1-2 of :meth:`Adapter.adapt` (the seams it closes, the moving
    intersection) with T.D tangent directions.

    Returns
    -------
    uv : (N, 3, 2) float
    duv : (N, 3, 2, D) float
        Non-zero only on vertices with two faces or more (allocated lazily:
        the rest of its pages are never touched).
    moving : (m,) int
    flags : dict
    """
    s = adapter.setup
    flags: dict = {}
    uv = np.array(s.grid.association.uv)
    duv = np.zeros(uv.shape + (T.D,))
    moving = s.moving(dcad.deformed_faces)
    _close_seams_tangent(s, dcad, T, uv, duv, flags)
    _intersection_tangent(s, dcad, T, uv, duv, moving, flags)
    return uv, duv, moving, flags


def _report(adapter, dcad, T, dpoles, flags) -> dict:
    """``report["derivatives"]``: whether the point is on a smooth branch and why not."""
    s = adapter.setup
    deformed = set(dcad.deformed_faces)
    frozen = sorted(f for f, t in dpoles.items() if np.any(t) and f not in deformed)
    reasons = []
    if frozen:
        reasons.append(_FROZEN.format(frozen))
    if flags.get("occt_fallback"):
        reasons.append(f"{flags['occt_fallback']} intersection vertices needed OCCT's surface-surface fallback")
    if flags.get("outside"):
        reasons.append(f"{flags['outside']} re-projected vertices stopped at their face's parameter bound")
    if flags.get("active_set"):
        reasons.append(f"{flags['active_set']} Newton steps reached a parameter bound (active-set finish)")
    if flags.get("cap_margin", np.inf) <= _AT_CAP:
        reasons.append(f"a free vertex sits at the springs' cap min(1, ratio) on the affine part's extrapolation "
                       f"(|ratio - 1| = {flags['cap_margin']:.2g}): a kink of the map")
    opening = _opening_seams(s.cad, dcad, T)
    if opening:
        reasons.append(f"seams (edges) {sorted(opening)}: closed and not held at this design point, opened at "
                       "first order along the direction(s) "
                       f"{sorted(set().union(*opening.values()))}: adapt holds a seam once its opening passes its "
                       "tolerance (the derivative given is that of the seam left free)")
    out = {"differentiable": not reasons, "reasons": reasons, "n_directions": int(T.D),
           "method": "tangent replay of adapt's iterations (no finite differences)"}
    if "cap_margin" in flags:
        # The cap is a kink wherever a vertex's ratio crosses 1: the branch
        # (which vertices are capped) is held; the margin says how far the
        # nearest free vertex is from switching.
        out["springs_cap"] = {"n_capped": flags["capped"], "margin": flags["cap_margin"],
                              "note": "the springs' cap min(1, ratio) (a kink where a vertex's ratio crosses 1) is "
                                      "held at the branch of the point; margin: the smallest |ratio - 1|"}
    return out


def replay(adapter, dcad, dpoles: dict, D: int):
    """The NURBS adaptation to ``dcad`` replayed with D tangent directions.

    Parameters
    ----------
    adapter : Adapter
    dcad : CadModel
        The deformed CAD (:func:`pole_jacobian`).
    dpoles : dict of int to (nu, nv, 3, D) float
        Tangents of the deformed faces' poles.

    Returns
    -------
    points : (N, 3) float
        The adapted points (equal to ``adapt``'s).
    dpoints : (N, 3, D) float
    report : dict
        ``report["derivatives"]``: what was not differentiable.
    """
    s = adapter.setup
    T = Tangents(dcad, dpoles, D)
    faces = s.grid.association.faces
    uv, duv, moving, flags = _junction_tangent(adapter, dcad, T)
    _smooth_tangent(adapter.smoothing, s, dcad, uv, duv, moving, flags)
    pts, dpts = positions_tangent(dcad, T, faces, uv, duv)
    pts = pts + s.offsets(dcad)
    return pts, dpts, _report(adapter, dcad, T, dpoles, flags)


# ----------------------------------------------------------------------------
# The reverse pass (vjp)
# ----------------------------------------------------------------------------

def _basis(face, uv):
    """(M, nu nv) CSR: the B-spline basis products N_i(u) M_j(v) at uv (M, 2)
    on ``face``'s surface (C order of the poles)."""
    sp_ = face.spline
    nu, nv = face.poles.shape[:2]
    B = NdBSpline.design_matrix(sp_.wrap(np.asarray(uv, float)),
                                (np.asarray(sp_.knots_u, float), np.asarray(sp_.knots_v, float)),
                                tuple(int(x) for x in sp_.degree))
    # The array's shape is inferred from the columns hit: give it the poles'.
    return csr_array((B.data, B.indices, B.indptr), shape=(len(uv), nu * nv))


def positions_adjoint(dcad, dpoles: dict, faces, uv, w):
    """The transpose of :func:`positions_tangent`.

    Parameters
    ----------
    dcad : CadModel
    dpoles : dict of int to (nu, nv, 3, n) float
        The poles' Jacobian (:func:`pole_jacobian`).
    faces : (N, K) int
    uv : (N, K, 2) float
        The adapted (u, v).
    w : (N, 3) float
        Weights of the positions.

    Returns
    -------
    g_uv : (N, K, 2) float
        d sum(w * positions) / d uv: w . (S_u, S_v) / (faces per vertex).
    g_poles : dict of int to (nu, nv, 3) float
        d sum(w * positions) / d poles of each face the design moves: the
        transposed basis, w_ij N_ij(u, v) / W(u, v) applied to w (eq. 1).
    """
    n_faces = np.maximum((faces >= 0).sum(axis=1), 1)
    wb = np.asarray(w, float) / n_faces[:, None]
    g_uv = np.zeros(faces.shape + (2,))
    g_poles: dict = {}
    for slot in range(faces.shape[1]):
        col = faces[:, slot]
        for f in np.unique(col[col >= 0]):
            f = int(f)
            sel = np.flatnonzero(col == f)
            face = dcad.faces[f]
            _, Su, Sv = face.evaluate(uv[sel, slot], 1)
            g_uv[sel, slot, 0] = np.einsum("ic,ic->i", wb[sel], Su)
            g_uv[sel, slot, 1] = np.einsum("ic,ic->i", wb[sel], Sv)
            if f not in dpoles or not np.any(dpoles[f]):
                continue
            B = _basis(face, uv[sel, slot])
            sp_ = face.spline
            if sp_.rational:
                wts = sp_.weights.ravel()
                W = B @ wts
                gp = (B.T @ (wb[sel] / W[:, None])) * wts[:, None]
            else:
                gp = B.T @ wb[sel]
            g_poles[f] = g_poles.get(f, 0.0) + gp.reshape(face.poles.shape)
    return g_uv, g_poles


def _displace_adjoint(sm, uv_fixed0, delta_fixed, moving, uv_free0, g, affine_share=0.1, flags=None):
    """The transpose of :func:`_displace_tangent`'s linear map: given
    g (n_free, 2) on the free vertices' (u, v), the gradient (n_fixed, 2) on
    the Dirichlet vertices' (u, v) (the LU solved transposed, the affine
    part and its cap transposed)."""
    nx = len(delta_fixed)
    if sm._lu is None:
        return np.zeros((nx, 2))

    def solve_t(gg):                      # S(x) = -Lff^-1 C x  ->  S^T(g) = -C^T Lff^-T g
        y = sm._lu.solve(np.ascontiguousarray(gg), trans="T")
        return -(sm._coupling.T @ y)

    if moving.sum() < 3:
        return solve_t(g)
    xm = uv_fixed0[moving]
    affine = _affine_fit(xm, delta_fixed[moving])
    residual = np.where(moving[:, None], delta_fixed - affine(uv_fixed0), delta_fixed)
    total = float(np.sum(delta_fixed[moving] ** 2))
    if total == 0.0 or float(np.sum(residual[moving] ** 2)) > affine_share * total:
        return solve_t(g)
    c = xm.mean(axis=0)
    xc = xm - c
    _, sv, vt = np.linalg.svd(xc, full_matrices=False)
    keep = sv > 0.05 * sv.max() if sv.size and sv.max() > 0 else np.zeros(len(sv), dtype=bool)
    blend = sm.solve(moving.astype(float)[:, None])[:, 0]                  # w of the docstring of displace
    a = affine(uv_free0)
    sq = np.sum(delta_fixed[moving] ** 2, axis=1)
    m = int(np.argmax(sq))
    cap = float(np.sqrt(sq[m]))
    norm = np.linalg.norm(a, axis=1)
    nn = np.maximum(norm, 1e-300)
    ratio = cap / nn
    capped = ratio < 1.0
    _cap_flags(flags, capped, ratio)
    fac = np.minimum(1.0, ratio)
    # result = S(dres) + blend * da_c
    g_dac = blend[:, None] * g
    g_da = g_dac * fac[:, None]
    g_dratio = np.where(capped, np.einsum("pc,pc->p", a, g_dac), 0.0)
    g_dcap = float(np.sum(g_dratio / nn))
    g_dnorm = -cap * g_dratio / nn ** 2
    g_da += a * (g_dnorm / nn)[:, None]
    g_dres = solve_t(g)
    out = g_dres.copy()                                                      # d dres / d ddelta = 1
    g_aff_fixed = -np.where(moving[:, None], g_dres, 0.0)
    # daffine(y) = ddm + (y - c) dM, applied at the Dirichlet and the free vertices
    g_ddm = g_aff_fixed.sum(axis=0) + g_da.sum(axis=0)
    g_dM = (uv_fixed0 - c).T @ g_aff_fixed + (uv_free0 - c).T @ g_da
    g_dd = np.zeros((int(moving.sum()), 2))
    if keep.any():
        basis = vt[keep]
        coords = xc @ basis.T
        g_dgrad = basis @ g_dM                                               # dM = basis^T dgrad
        g_c = np.linalg.pinv(coords).T @ g_dgrad                              # dgrad = pinv(coords) (dd - ddm)
        g_dd += g_c
        g_ddm -= g_c.sum(axis=0)
    g_dd += g_ddm[None] / len(g_dd)
    g_dd[m] += g_dcap * delta_fixed[moving][m] / max(cap, 1e-300)
    out[moving] += g_dd
    return out


def _smooth_adjoint(smoothing, setup, dcad, uv, g_uv, moving, flags=None):
    """The transpose of :func:`_smooth_tangent` (in place on g_uv): the free
    vertices' gradients carried to the Dirichlet vertices of each face.

    ``uv`` are the adapted (u, v) (the Dirichlet ones are those smoothing
    started from: it moves the free vertices only)."""
    faces = setup.grid.association.faces
    uv0 = setup.grid.association.uv
    for f, sm in smoothing.smoothers.items():
        idx = sm.vertices
        face = dcad.faces[f]
        cur, old = uv_on_face(faces, uv, f, idx), uv_on_face(faces, uv0, f, idx)
        delta = _periodic_delta(face, face.wrap(cur) - face.wrap(old))
        fixed = ~sm.free
        g_free = uv_on_face(faces, g_uv, f, idx[sm.free])
        g_fixed = _displace_adjoint(sm, face.wrap(old[fixed]), delta[fixed], np.isin(idx[fixed], moving),
                                    face.wrap(old[sm.free]), g_free, flags=flags)
        # The free vertices carry this face only: their gradient is consumed.
        set_uv_on_face(faces, g_uv, f, idx[sm.free], np.zeros_like(g_free))
        fx = idx[fixed]
        hit = faces[fx] == f
        k = np.argmax(hit, axis=1)
        g_uv[fx, k] += g_fixed


def reverse(adapter, deformations, w, extra=None):
    """The gradient of ``sum(w * points)`` with respect to the design vector.

    The large parts run backwards: the positions by the transposed spline
    basis and w . (S_u, S_v), the springs by the same LU solved transposed
    (their affine part and cap transposed). The small ones run forwards with
    every design direction at once: the poles (:func:`pole_jacobian`) and
    the seams and moving intersection (a few hundred vertices,
    :func:`_junction_tangent`); the two meet at the vertices with two faces
    or more.

    Parameters
    ----------
    adapter : Adapter
    deformations : list of Deformation
    w : (N, 3) float
    extra : callable, optional
        ``extra(points)`` -> (N, 3) weights added to ``w`` once the adapted
        points are known (a volume's nodes' weights carried to the surface,
        :func:`volume_weights`).

    Returns
    -------
    grad : (n,) float
    report : dict
        As :func:`replay`'s.
    """
    s = adapter.setup
    dpoles, dcad = pole_jacobian(s.cad, deformations)
    n = int(sum(design_sizes(deformations)))
    T = Tangents(dcad, dpoles, n)
    faces = s.grid.association.faces
    uv, duv, moving, flags = _junction_tangent(adapter, dcad, T)
    adapter.smoothing.apply(s, dcad, uv, moving)                       # the primal (u, v) adapt ends with
    if extra is not None:
        w = w + extra(positions(dcad, faces, uv) + s.offsets(dcad))
    g_uv, g_poles = positions_adjoint(dcad, dpoles, faces, uv, w)
    _smooth_adjoint(adapter.smoothing, s, dcad, uv, g_uv, moving, flags)
    grad = np.zeros(n)
    for f, gp in g_poles.items():
        grad += np.einsum("ijc,ijcn->n", gp, dpoles[f])
    multi = np.flatnonzero((faces >= 0).sum(axis=1) >= 2)
    if len(multi):
        grad += np.einsum("isc,iscn->n", g_uv[multi], duv[multi])
    return grad, _report(adapter, dcad, T, dpoles, flags)


# ----------------------------------------------------------------------------
# The RBF method
# ----------------------------------------------------------------------------

def _rbf_junction(adapter, dcad, T):
    """:meth:`RBFAdapter._junction` (re-projecting) with tangents: the seams,
    the moving intersection, and where the moved faces carried the junction
    before its solve (which decides the interpolated band, held)."""
    s = adapter.setup
    faces = s.grid.association.faces
    flags: dict = {}
    uv = np.array(s.grid.association.uv)
    duv = np.zeros(uv.shape + (T.D,))
    moving = s.moving(dcad.deformed_faces)
    _close_seams_tangent(s, dcad, T, uv, duv, flags)
    carried = positions(dcad, faces[moving], uv[moving]) + s.offsets(dcad, moving)
    _intersection_tangent(s, dcad, T, uv, duv, moving, flags)
    return uv, duv, moving, carried, flags


def _known_rows(setup, dcad, moving) -> np.ndarray:
    """(N,) bool: the vertices whose displacement :meth:`RBFAdapter._problem`
    takes from the deformed CAD (the moved components' and the junction's)."""
    comps = list({setup.face_component[f] for f in dcad.deformed_faces})
    rows = np.isin(setup.vertex_components(0), comps) | np.isin(setup.vertex_components(1), comps)
    rows[moving] = True
    return rows


def _foot_system(face, T, f, uv, X, D):
    """The foot point's optimality conditions (S - X) . S_u = (S - X) . S_v = 0
    at ``uv`` (m, 2) for points X (m, 3), and what their derivatives need.

    Returns
    -------
    S, Su, Sv : (m, 3) float
    H : (m, 2, 2) float
        Their Jacobian in (u, v): S_a . S_b + (S - X) . S_ab.
    t : list of (m, 3, D) float
        [dS, dS_u, dS_v] of the poles' tangents at fixed (u, v).
    """
    e, t = T.evaluate_with(f, uv, 1)
    S, Su, Sv, Suu, Suv, Svv = e
    r = S - X
    dot = lambda a, b: np.einsum("mc,mc->m", a, b)                            # noqa: E731
    h12 = dot(Su, Sv) + dot(r, Suv)
    H = np.stack([np.stack([dot(Su, Su) + dot(r, Suu), h12], -1), np.stack([h12, dot(Sv, Sv) + dot(r, Svv)], -1)], 1)
    return S, Su, Sv, H, t


def _reproject(adapter, dcad, uv, points, targets, flags):
    """adapt's re-projection of the interpolated vertices (in place on uv and
    points); yields per face (rows of ``targets``, foot system)."""
    from ..cad.project import project_to_face
    from .rbf_method import _clamped

    s = adapter.setup
    faces = s.grid.association.faces
    for f in np.unique(faces[targets, 0]):
        rows = np.flatnonzero(faces[targets, 0] == f)
        sel = targets[rows]
        face = dcad.faces[int(f)]
        new_uv, _ = project_to_face(face, points[sel], uv[sel, 0], tol_dist=1e-15 * dcad.size)
        n_out = int(_clamped(face, new_uv, uv[sel, 0]).sum())
        if n_out:
            flags["outside"] = flags.get("outside", 0) + n_out
        uv[sel, 0] = new_uv
        yield int(f), rows, sel, new_uv


def _rbf_primal(adapter, dcad, uv, moving, carried, state, flags):
    """The interpolation and re-projection of :meth:`RBFAdapter.adapt` that
    both passes differentiate: taken from ``state`` (the
    :class:`~cadadapt.adaptation.rbf_method.Adapted` of adapt at this
    design) when given, solved here otherwise (the same calls as adapt).

    Returns
    -------
    problem : RBFProblem
    plan : LinearPlan or None
        The interpolation's linear map (None: no targets).
    points : (N, 3) float
        Every vertex at its known position, the targets at their
        interpolated one (before the re-projection).
    feet : list of (int, (k,) int, (k,) int, (k, 2) float)
        Per face: the face, the rows of the targets on it, the vertices and
        their foot points' (u, v) (also written into ``uv``).
    """
    s = adapter.setup
    if state is not None:
        problem = state.problem
    else:
        exact = positions(dcad, s.grid.association.faces, uv) + s.offsets(dcad)
        problem = adapter._problem(dcad, exact, carried, moving, True)
    tg, cand = problem.targets, problem.candidates
    points = s.grid.points + problem.known
    if not len(tg):
        return problem, None, points, []
    plan = adapter.linear_plan(problem, dcad)
    if state is None:
        points[tg] = s.grid.points[tg] + plan(problem.known[cand])[0]
        return problem, plan, points, list(_reproject(adapter, dcad, uv, points, tg, flags))
    points[tg] = state.interpolated
    for _, _, sel, new_uv in state.feet:
        uv[sel, 0] = new_uv
    if state.n_outside:
        flags["outside"] = flags.get("outside", 0) + state.n_outside
    return problem, plan, points, list(state.feet)


def rbf_replay(adapter, dcad, dpoles: dict, D: int, state=None):
    """:meth:`RBFAdapter.adapt` (re-projecting) with D tangent directions.

    The discrete choices are held: the seams closed, the interpolated and
    candidate vertices, the greedy centres (the interpolation is then the
    linear map G = A_as C_ss^-1 of :class:`~cadadapt.adaptation.rbf.LinearPlan`,
    eq. 16, applied to the tangents of the known displacements). The foot
    points of the re-projection move by the implicit derivative of their
    optimality conditions. ``state``: adapt's own primal at this design
    (:func:`_rbf_primal`).

    Returns
    -------
    points (N, 3), dpoints (N, 3, D), report (dict)
    """
    s = adapter.setup
    T = Tangents(dcad, dpoles, D)
    faces = s.grid.association.faces
    uv, duv, moving, carried, flags = _rbf_junction(adapter, dcad, T)
    _, dexact = positions_tangent(dcad, T, faces, uv, duv)
    # The primal as rbf_reverse computes it (the same calls, bit for bit):
    # the re-projection turns a difference of round-off in its targets into
    # one of its own tolerance, which the dot-product test would see.
    problem, plan, points, feet = _rbf_primal(adapter, dcad, uv, moving, carried, state, flags)
    rows = _known_rows(s, dcad, moving)
    dpts = np.where(rows[:, None, None], dexact, 0.0)
    tg, cand = problem.targets, problem.candidates
    if len(tg):
        dX = plan(dpts[cand].reshape(len(cand), 3 * D))[0].reshape(len(tg), 3, D)
        for f, r, sel, new_uv in feet:
            S, Su, Sv, H, t = _foot_system(dcad.faces[f], T, f, new_uv, points[sel], D)
            res = S - points[sel]
            dXs = dX[r]
            rhs = np.stack([np.einsum("mc,mcD->mD", Su, dXs) - np.einsum("mcD,mc->mD", t[0], Su)
                            - np.einsum("mc,mcD->mD", res, t[1]),
                            np.einsum("mc,mcD->mD", Sv, dXs) - np.einsum("mcD,mc->mD", t[0], Sv)
                            - np.einsum("mc,mcD->mD", res, t[2])], axis=1)              # (m, 2, D)
            du = np.linalg.solve(H, rhs)
            dpts[sel] = Su[..., None] * du[:, 0, None] + Sv[..., None] * du[:, 1, None] + t[0]
            points[sel] = S + s.offsets(dcad, sel)
    return points, dpts, _report(adapter, dcad, T, dpoles, flags)


def _evaluation_transpose(plan, x, g):
    """A^T g for the evaluation matrix A = [phi(|x_i - c_j|), 1, x_i] of
    the plan's centres at points ``x`` (m, 3), never formed: the kernel is
    symmetric, so the first n rows are the kernel sum at the centres with the
    points as centres and ``g`` (m, k) as weights; the last four the
    polynomial's, sum g and x^T g."""
    from ._rbf_kernels import evaluate_sum

    o = plan.options
    top = evaluate_sum(plan._centres, x, np.ascontiguousarray(g), o.kernel, o.support)
    return np.vstack([top, g.sum(axis=0)[None, :], x.T @ g])


def _plan_transpose(plan, g):
    """The transpose of the linear map of a
    :class:`~cadadapt.adaptation.rbf.LinearPlan` (candidates' values ->
    targets' values): g (m, k) at the targets -> (n_candidates, k).

    out = A_t w + B w_l, w = C^-1 [v_sel; 0], w_l = K^-1 (v - A_p w), so
    out^T g = v . (z + E_sel^T C^-T (A_t^T g - A_p^T z)), z = K^-T B^T g."""
    from .rbf import scaled_poly_rows

    g = np.asarray(g, dtype=float)
    out = np.zeros((len(plan._points), g.shape[1]))
    t = _evaluation_transpose(plan, plan._targets, g)
    if plan._local is not None:
        z = plan._local.solve(np.ascontiguousarray(plan._B.T @ g), trans="T")
        out += z
        t = t - _evaluation_transpose(plan, plan._points, z)
    n = len(plan.selected)
    # C_ss is symmetric: its factor's solve is also the transposed one.
    y = plan._saddle.solve(np.vstack([t[:n], scaled_poly_rows(t[n:], plan._basis)]))
    out[plan.selected] += y[:len(plan.selected)]
    return out


def rbf_reverse(adapter, deformations, w, extra=None):
    """The gradient of ``sum(w * points)`` of :meth:`RBFAdapter.adapt` with
    respect to the design vector: the re-projection's implicit derivative
    transposed, the interpolation by G^T = C_ss^-T A_as^T (and the local
    level's K^-T), the positions by the transposed spline basis; the poles
    and the junction forward with every direction at once. ``extra`` as
    :func:`reverse`'s.

    Returns
    -------
    grad (n,), report (dict)
    """
    s = adapter.setup
    state = adapter.adapted_for(deformations)
    dpoles, dcad = pole_jacobian(s.cad, deformations, dcad=state.dcad if state is not None else None)
    n = int(sum(design_sizes(deformations)))
    T = Tangents(dcad, dpoles, n)
    faces = s.grid.association.faces
    uv, duv, moving, carried, flags = _rbf_junction(adapter, dcad, T)
    problem, plan, points, reprojected = _rbf_primal(adapter, dcad, uv, moving, carried, state, flags)
    rows = _known_rows(s, dcad, moving)
    w = np.asarray(w, dtype=float)
    grad = np.zeros(n)
    tg, cand = problem.targets, problem.candidates
    final = points.copy()
    feet = []
    if len(tg):
        for f, r, sel, new_uv in reprojected:
            moves = T.moves(f)
            face = dcad.faces[f]
            if moves:
                S, Su, Sv, H, t = _foot_system(face, T, f, new_uv, points[sel], n)
            else:                                # no tangents to evaluate: the surface alone
                S, Su, Sv, Suu, Suv, Svv = face.evaluate(new_uv, 2)
                res = S - points[sel]
                dot = lambda a, b: np.einsum("mc,mc->m", a, b)                 # noqa: E731
                h12 = dot(Su, Sv) + dot(res, Suv)
                H = np.stack([np.stack([dot(Su, Su) + dot(res, Suu), h12], -1),
                              np.stack([h12, dot(Sv, Sv) + dot(res, Svv)], -1)], 1)
                t = None
            final[sel] = S + s.offsets(dcad, sel)
            feet.append((r, sel, S, Su, Sv, H, t))
    if extra is not None:
        w = w + extra(final)
    g_known = w.copy()
    if len(tg):
        g_X = np.zeros((len(tg), 3))
        for r, sel, S, Su, Sv, H, t in feet:
            g = w[sel]
            q = np.linalg.solve(H, np.stack([np.einsum("mc,mc->m", Su, g), np.einsum("mc,mc->m", Sv, g)],
                                            -1)[..., None])[..., 0]            # H symmetric
            g_X[r] = q[:, :1] * Su + q[:, 1:] * Sv
            if t is not None:
                res = S - points[sel]
                grad += (np.einsum("mc,mcn->n", g - q[:, :1] * Su - q[:, 1:] * Sv, t[0])
                         - np.einsum("m,mc,mcn->n", q[:, 0], res, t[1]) - np.einsum("m,mc,mcn->n", q[:, 1], res, t[2]))
        g_known[tg] = 0.0                                          # their points are replaced
        g_known[cand] += _plan_transpose(plan, g_X)
    g_exact = np.where(rows[:, None], g_known, 0.0)
    g_uv, g_poles = positions_adjoint(dcad, dpoles, faces, uv, g_exact)
    for f, gp in g_poles.items():
        grad += np.einsum("ijc,ijcn->n", gp, dpoles[f])
    multi = np.flatnonzero((faces >= 0).sum(axis=1) >= 2)
    if len(multi):
        grad += np.einsum("isc,iscn->n", g_uv[multi], duv[multi])
    return grad, _report(adapter, dcad, T, dpoles, flags)


# ----------------------------------------------------------------------------
# A volume grid moved with the surface (volume=)
# ----------------------------------------------------------------------------

def volume_map(adapter, points, volume, options=None, name: str = "volume grid"):
    """The :class:`~cadadapt.adaptation.volume.VolumeMap` of ``volume``
    moved with the adapted surface ``points`` (N, 3): the adapter's last one
    (kept by :meth:`adapt` with ``volume=``, or by an earlier jvp or vjp)
    when it is of the same volume and options and its surface points agree
    to ``Tolerances.linearisation``, a new propagation otherwise (one greedy
    reduction)."""
    from .volume import linearise

    s = adapter.setup
    last = adapter.volume_state
    if last is not None and last[0] is volume and last[1] == options and last[2] == name \
            and float(np.abs(last[3] - points).max(initial=0.0)) <= s.tolerances.absolute("linearisation", s.cad.size):
        return last[4]
    _, _, vm = linearise(volume, s.grid.points, points, model_size=s.cad.size, options=options,
                         tolerances=s.tolerances, name=name)
    adapter.volume_state = (volume, options, name, np.array(points), vm)
    return vm


def _with_volume_report(report: dict, vm) -> dict:
    vol = vm.report()
    return {**report, "volume": vol, "differentiable": report["differentiable"] and vol["differentiable"],
            "reasons": list(report["reasons"]) + [f"volume: {r}" for r in vol["reasons"]]}


def volume_tangent(adapter, points, dpoints, report, volume, options, name):
    """The volume's node tangents (V, 3, D) for the surface's ``dpoints``
    (N, 3, D) at the adapted ``points``, and the report with the volume's."""
    vm = volume_map(adapter, points, volume, options, name)
    return vm.tangent(dpoints), _with_volume_report(report, vm)


def volume_weights(adapter, volume, options, name, w_volume):
    """``extra`` for :func:`reverse` and :func:`rbf_reverse`: the volume
    nodes' weights ``w_volume`` (V, 3) carried to the surface's vertices by
    the transposed :class:`~cadadapt.adaptation.volume.VolumeMap`; and a
    function giving the report with the volume's once it ran."""
    used = []

    def extra(points):
        vm = volume_map(adapter, points, volume, options, name)
        used.append(vm)
        return vm.adjoint(np.asarray(w_volume, dtype=float))

    return extra, lambda report: _with_volume_report(report, used[0])
