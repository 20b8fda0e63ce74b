"""Spring-analogy smoothing of a surface grid in each face's (u, v) (section 2.4).

Each free vertex a is pulled by springs to the vertices x_i it shares a grid
edge with, stiffness phi_i = |x_i^0 - a^0|^-2 (eq. 9); at equilibrium its
displacement is the weighted mean of its neighbours' (eq. 8):

    delta_a = sum_i phi_i delta_i / sum_i phi_i.

The paper iterates this Jacobi-style (eq. 10); here the same sparse linear
system is solved directly, with the moved intersection vertices and the
face's other boundary vertices as Dirichlet values. The matrix depends only
on the undeformed grid, so its factorisation is kept for repeated
deformations (:class:`FaceSmoother`), made the first time a deformation
moves one of the face's Dirichlet vertices: the factorisation is the one
part of the set-up that grows faster than the grid (as n^1.5 on a 2-D
grid), and a face the deformation leaves still needs none. A large face's
(:data:`_DISSECTION_FROM` free vertices and more) is factorised in a nested
dissection order (:func:`cadadapt.adaptation._smooth_kernels.dissection_order`):
on the 220k-vertex F6 grid's largest face (42.6k free vertices) 0.62x the
time of SuperLU's minimum degree order, and the first adaptation's
factorisations grew 4.1-6.3x instead of 7.5-12.8x from the 56k grid
(``benchmarks/bench_springs.py``, shared cores). An iterative
solve was measured too (conjugate gradients, a two-level smoothed
aggregation preconditioner with Gauss-Seidel smoothing, to 1e-12 relative
residual): 15-21 iterations at 2k-43k unknowns, but 3x the factorisation's
time at 10k and each further deformation 20x the factorisation's solves.
Working in (u, v) keeps every vertex exactly on the CAD: positions are
S(u, v) of the smoothed parameters.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from ..cad.pairs import beyond, surface_range
from ..grid.carrier import set_uv_on_face, uv_on_face
from ._smooth_kernels import dissection_order

__all__ = ["FaceSmoother", "Smoothing"]

#: Parts of the nested dissection of at most this many vertices keep the
#: grid's order (16: the least factorisation time and fill on the F6 faces
#: of 3k-43k free vertices, against 8 and 32).
_DISSECTION_LEAF = 16

#: Systems of at least this many free vertices are factorised in the nested
#: dissection order, smaller ones in SuperLU's minimum degree order. On the
#: F6 faces the dissection's factorisation was 1.5x minimum degree's at 2.9k
#: free vertices, even at 10k and 0.62x at 43k; its solves (every further
#: deformation) 1.2-2x, so it is used only where its factorisation gains.
_DISSECTION_FROM = 20_000


def _factorise(matrix, coords: np.ndarray):
    """The factorisation of a face's L_ff (symmetric positive definite,
    CSC): minimum degree order below :data:`_DISSECTION_FROM` free
    vertices, nested dissection from there (:class:`_OrderedLU`). Either
    has ``solve(rhs, trans="N")``; both solve the same system (to round-off)."""
    if matrix.shape[0] < _DISSECTION_FROM:
        # A symmetric fill-reducing order (minimum degree on A + A^T) and no
        # row pivoting; some 30 % less fill than the default column order.
        return splu(matrix, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    return _dissected(matrix, coords)


def _dissected(matrix, coords: np.ndarray) -> "_OrderedLU":
    """The factorisation in the nested dissection order of the vertices'
    coordinates (:func:`cadadapt.adaptation._smooth_kernels.dissection_order`)."""
    order = dissection_order(matrix.indptr, matrix.indices, coords, _DISSECTION_LEAF)
    # The given symmetric order as it is (NATURAL on the permuted matrix),
    # no row pivoting (positive definite).
    lu = splu(matrix[order][:, order].tocsc(), permc_spec="NATURAL", diag_pivot_thresh=0.0,
              options={"SymmetricMode": True})
    return _OrderedLU(lu, order)


@dataclass(frozen=True, eq=False)
class _OrderedLU:
    """The SuperLU factorisation of P^T A P, solving A x = b (or A^T x = b):
    SuperLU takes no given column order, so the matrix is permuted before.

    Attributes
    ----------
    lu : scipy.sparse.linalg.SuperLU
        Of ``A[order][:, order]``.
    order : (n,) int
    """

    lu: object
    order: np.ndarray

    def solve(self, rhs: np.ndarray, trans: str = "N") -> np.ndarray:
        """x (n,) or (n, k) with A x = rhs (``trans="T"``: A^T x = rhs), as
        :meth:`scipy.sparse.linalg.SuperLU.solve`."""
        y = self.lu.solve(np.ascontiguousarray(np.asarray(rhs, dtype=float)[self.order]), trans=trans)
        x = np.empty_like(y)
        x[self.order] = y
        return x


@dataclass
class FaceSmoother:
    """The spring system of one face's vertices, factorised once, when a
    solve first needs it.

    Attributes
    ----------
    face : int
    vertices : (n,) int
        Grid indices of the vertices that carry (u, v) on this face.
    free : (n,) bool
        True for the vertices the smoothing moves (on this face only).
    """

    face: int
    vertices: np.ndarray
    free: np.ndarray
    _matrix: object = None
    _coupling: object = None
    _coords: np.ndarray | None = None
    _factor: object = None

    @property
    def _lu(self):
        """The factorisation of the free vertices' system L_ff (eq. 8; None
        without free vertices; :func:`_factorise`), made on first use: what
        :meth:`solve` and the derivatives' (transposed) solves use."""
        if self._factor is None and self._matrix is not None:
            self._factor = _factorise(self._matrix, self._coords)
        return self._factor

    @classmethod
    def build(cls, face: int, vertices: np.ndarray, uv0: np.ndarray, free: np.ndarray,
              edges: np.ndarray) -> "FaceSmoother":
        """Assemble the system (factorised on first use, :attr:`_lu`).

        Parameters
        ----------
        face : int
        vertices : (n,) int
            Grid indices of the face's vertices.
        uv0 : (n, 2) float
            Their undeformed (u, v) on this face (or (n, 3) points, over
            glued faces); the factorisation's order cuts along them too.
        free : (n,) bool
        edges : (E, 2) int
            Grid edges between vertices of this face (grid indices).
        """
        local = -np.ones(int(vertices.max()) + 1 if len(vertices) else 0, dtype=np.int64)
        local[vertices] = np.arange(len(vertices))
        a, b = local[edges[:, 0]], local[edges[:, 1]]
        diff = uv0[a] - uv0[b]
        d2 = np.einsum("ij,ij->i", diff, diff)
        # Coincident parameters (a collapsed pole) would give an infinite
        # spring: such edges take the face's stiffest finite value.
        finite = d2 > 0
        phi = np.empty_like(d2)
        phi[finite] = 1.0 / d2[finite]
        phi[~finite] = phi[finite].max() if finite.any() else 1.0
        n = len(vertices)
        rows, cols, w = np.r_[a, b], np.r_[b, a], np.r_[phi, phi]
        degree = np.asarray(sp.coo_matrix((w, (rows, cols)), shape=(n, n)).tocsr().sum(axis=1)).ravel()
        free = np.asarray(free, dtype=bool)
        f = np.flatnonzero(free)
        d = np.flatnonzero(~free)
        obj = cls(face, np.asarray(vertices), free)
        if len(f):
            # The Laplacian's free rows (eq. 8: the degree on the diagonal,
            # -phi off it), split into the free columns L_ff and the
            # Dirichlet ones, assembled directly (slicing the whole
            # Laplacian cost more than the rest of the set-up of a face).
            at = np.full(n, -1, dtype=np.int64)
            at[f] = np.arange(len(f))
            at[d] = np.arange(len(d))
            ff = free[rows] & free[cols]
            fd = free[rows] & ~free[cols]
            diag = degree[f]
            # A free vertex with no path to a Dirichlet one (an island of
            # the grid on this face) has a singular row: pin it with a tiny
            # diagonal, so it simply does not move.
            pin = 1e-12 * (diag.max() if (diag != 0).any() else 1.0)
            k = np.arange(len(f))
            obj._matrix = sp.csc_matrix((np.r_[-w[ff], diag + pin], (np.r_[at[rows[ff]], k], np.r_[at[cols[ff]], k])),
                                        shape=(len(f), len(f)))
            obj._coupling = sp.csr_matrix((-w[fd], (at[rows[fd]], at[cols[fd]])), shape=(len(f), len(d)))
            # The coordinates the factorisation's order cuts along.
            obj._coords = np.ascontiguousarray(uv0[f], dtype=float)
        return obj

    def solve(self, delta_fixed: np.ndarray) -> np.ndarray:
        """Equilibrium values (n_free, k) at the free vertices given the
        Dirichlet vertices' values (n_fixed, k), in vertex order (eq. 8)."""
        delta_fixed = np.asarray(delta_fixed, dtype=float)
        k = delta_fixed.shape[1]
        if self._matrix is None:
            return np.zeros((0, k))
        if not delta_fixed.any():
            # Nothing moves the face: the solution is zero, as the solve
            # would give it (without factorising for it).
            return np.zeros((int(self.free.sum()), k))
        rhs = -(self._coupling @ delta_fixed)
        return np.column_stack([self._lu.solve(np.ascontiguousarray(rhs[:, j])) for j in range(k)])

    def displace(self, uv_fixed0: np.ndarray, delta_fixed: np.ndarray, moving: np.ndarray,
                 uv_free0: np.ndarray, affine_share: float = 0.1) -> np.ndarray:
        """Displacements (n_free, k) of the free vertices: (u, v) ones (k = 2)
        on one face, 3-D ones (k = 3) over faces glued along their seams
        (:mod:`cadadapt.adaptation.handover`).

        The springs of eq. (8) propagate the Dirichlet displacements. A
        moving intersection is the end of a slit in the face (the wing's
        trailing edge on the fuselage), where a spring (harmonic) solution
        of a *varying* boundary motion has an r^(1/2) singularity and folds
        cells. So the moving vertices' best affine motion A is taken out
        first and carried by a blending weight w (springs with w = 1 on the
        moving vertices, 0 on the held ones: constant along the slit, hence
        smooth); the springs then carry only what A does not explain:

            delta = w A(x) + springs(delta_moving - A(x_moving)).

        A rigid move of a component is affine in a face's (u, v) to first
        order, so its cells follow it without distortion. Where the affine
        part leaves more than ``affine_share`` of the motion (squared norm)
        unexplained, the plain springs are used. Everything is solved with
        the one factorisation.

        Parameters
        ----------
        uv_fixed0 : (n_fixed, k) float
            Undeformed (u, v) (or points) of the Dirichlet vertices.
        delta_fixed : (n_fixed, k) float
            Their displacements (zero for held ones).
        moving : (n_fixed,) bool
            Which Dirichlet vertices belong to the moving intersection.
        uv_free0 : (n_free, k) float
            Undeformed (u, v) (or points) of the free vertices.
        """
        k = np.shape(delta_fixed)[1]
        if self._matrix is None:
            return np.zeros((0, k))
        if moving.sum() < 3:
            return self.solve(delta_fixed)
        affine = _affine_fit(uv_fixed0[moving], delta_fixed[moving])
        residual = np.where(moving[:, None], delta_fixed - affine(uv_fixed0), delta_fixed)
        # Only a motion that is mostly affine (a rigid move of the component)
        # is carried this way; a local change of shape (a bump) stays local
        # with the plain springs, which the affine part would spread.
        total = float(np.sum(delta_fixed[moving] ** 2))
        if total == 0.0 or float(np.sum(residual[moving] ** 2)) > affine_share * total:
            return self.solve(delta_fixed)
        out = self.solve(np.c_[residual, moving.astype(float)])
        # Extrapolated, the affine part grows with the distance from the
        # intersection faster than the blending weight decays (a stretch of
        # the loop would push the far grid against the patch edge); a
        # harmonic motion moves no vertex more than its boundary does, so
        # neither may the affine part.
        a = affine(uv_free0)
        cap = float(np.sqrt(np.max(np.sum(delta_fixed[moving] ** 2, axis=1))))
        norm = np.linalg.norm(a, axis=1)
        a *= np.minimum(1.0, cap / np.maximum(norm, 1e-300))[:, None]
        return out[:, :k] + out[:, k:k + 1] * a


def _affine_fit(x, d):
    """Best affine map x -> d, restricted to the directions in which the
    points x actually spread: an intersection that is a line in a face's
    (u, v) (a wing root along a chordwise iso-line) says nothing about the
    gradient across it, and an unconstrained fit would extrapolate wildly."""
    c = x.mean(axis=0)
    xc = x - c
    dm = d.mean(axis=0)
    _, sv, vt = np.linalg.svd(xc, full_matrices=False)
    keep = sv > 0.05 * sv.max() if sv.size and sv.max() > 0 else np.zeros(len(sv), dtype=bool)
    if keep.any():
        basis = vt[keep]                                     # (r, k)
        coords = xc @ basis.T                                # (n, r)
        grad, *_ = np.linalg.lstsq(coords, d - dm, rcond=None)  # (r, k)
        M = basis.T @ grad                                   # (k, k)
    else:
        M = np.zeros((x.shape[1], d.shape[1]))
    return lambda y: dm + (np.asarray(y) - c) @ M


def _periodic_delta(face, delta):
    """(u, v) differences brought into (-period/2, period/2] where periodic."""
    for k, per in enumerate(face.period):
        if per:
            delta[:, k] = (delta[:, k] + 0.5 * per) % per - 0.5 * per
    return delta


@dataclass(frozen=True, eq=False)
class Smoothing:
    """The spring systems of every face the junction touches (eq. 8-10),
    each factorised once for a grid, the first time a deformation moves it.

    Attributes
    ----------
    smoothers : dict of int to FaceSmoother
    glued : dict of tuple to FaceSmoother
        The 3-D systems over faces glued along seams, built the first time a
        deformation needs one (:func:`cadadapt.adaptation.handover.smooth_glued`).
    """

    smoothers: dict
    glued: dict = field(default_factory=dict)

    @classmethod
    def build(cls, setup) -> "Smoothing":
        """One :class:`FaceSmoother` per face the junction's vertices lie on:
        free vertices are those on that face only; the face's edges (seams,
        the intersection, corners) are Dirichlet values."""
        grid = setup.grid
        faces, uv = grid.association.faces, grid.association.uv
        j = setup.junction.vertices
        touched = sorted(set(faces[j, 0].tolist()) | set(faces[j, 1].tolist()))
        n_faces = (faces >= 0).sum(axis=1)
        smoothers = {}
        for f in touched:
            idx = grid.association.vertices_on(f)
            mask = np.zeros(grid.n_vertices, dtype=bool)
            mask[idx] = True
            e = grid.edges[mask[grid.edges[:, 0]] & mask[grid.edges[:, 1]]]
            face = setup.cad.faces[f]
            smoothers[f] = FaceSmoother.build(f, idx, face.wrap(uv_on_face(faces, uv, f, idx)), n_faces[idx] == 1, e)
        return cls(smoothers)

    def apply(self, setup, dcad, uv: np.ndarray, moving: np.ndarray, faces: np.ndarray | None = None,
              skip=()) -> np.ndarray:
        """Smooth every touched face's free vertices in (u, v), in place.

        Parameters
        ----------
        setup : Setup
        dcad : CadModel
            The deformed CAD.
        uv : (N, 3, 2) float
            Working (u, v) slots, the moving junction already re-solved.
        moving : (n,) int
            The moving junction vertices.
        faces : (N, 3) int, optional
            Working face slots (default: the association's).
        skip : iterable of int
            Faces left alone (smoothed over glued seams instead,
            :func:`cadadapt.adaptation.handover.smooth_glued`).

        Returns
        -------
        (k,) int
            Vertices pushed out of their face's parameter range (they would
            have to cross a patch edge).
        """
        faces = setup.grid.association.faces if faces is None else faces
        uv0 = setup.grid.association.uv
        outside = []
        for f, sm in self.smoothers.items():
            if f in skip:
                continue
            idx = sm.vertices
            face = dcad.faces[f]
            cur, old = uv_on_face(faces, uv, f, idx), uv_on_face(faces, uv0, f, idx)
            delta = _periodic_delta(face, face.wrap(cur) - face.wrap(old))
            fixed = ~sm.free
            d_free = sm.displace(face.wrap(old[fixed]), delta[fixed], np.isin(idx[fixed], moving),
                                 face.wrap(old[sm.free]))
            new = old[sm.free] + d_free
            set_uv_on_face(faces, uv, f, idx[sm.free], new)
            if len(new):
                below, above = beyond(new, *surface_range(face))
                outside.extend(idx[sm.free][np.any(below | above, axis=1)].tolist())
        return np.asarray(sorted(outside), dtype=int)
