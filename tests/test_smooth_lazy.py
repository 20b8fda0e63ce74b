"""The springs' factorisation made on first use (issue 19): a face no
deformation moves needs none, and a solve equals the sparse system's; its
nested dissection order solves what SuperLU's own order solved."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu, spsolve

from cadadapt.adaptation._smooth_kernels import dissection_order
from cadadapt.adaptation.smooth import _DISSECTION_FROM, FaceSmoother, _dissected, _OrderedLU


def _grid(n=12, seed=3):
    """A jittered n x n grid in (u, v): its vertices, edges, boundary."""
    rng = np.random.default_rng(seed)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    uv = np.c_[i.ravel(), j.ravel()] + rng.uniform(-0.2, 0.2, (n * n, 2))
    ids = np.arange(n * n).reshape(n, n)
    edges = np.r_[np.c_[ids[:-1].ravel(), ids[1:].ravel()], np.c_[ids[:, :-1].ravel(), ids[:, 1:].ravel()],
                  np.c_[ids[:-1, :-1].ravel(), ids[1:, 1:].ravel()]]
    free = np.ones(n * n, dtype=bool)
    free[ids[[0, -1]].ravel()] = free[ids[:, [0, -1]].ravel()] = False
    return np.arange(n * n) + 5, uv, free, edges + 5


def test_no_factorisation_until_a_dirichlet_vertex_moves():
    vertices, uv, free, edges = _grid()
    sm = FaceSmoother.build(0, vertices, uv, free, edges)
    assert sm._factor is None
    out = sm.solve(np.zeros(((~free).sum(), 2)))
    assert out.shape == (free.sum(), 2) and not out.any() and sm._factor is None
    rng = np.random.default_rng(4)
    delta = rng.standard_normal(((~free).sum(), 2))
    got = sm.solve(delta)
    assert sm._factor is not None and sm._lu is sm._factor
    # The same system assembled directly: eq. (8) at every free vertex.
    a, b = edges[:, 0] - 5, edges[:, 1] - 5
    phi = 1.0 / np.sum((uv[a] - uv[b]) ** 2, axis=1)
    W = sp.coo_matrix((np.r_[phi, phi], (np.r_[a, b], np.r_[b, a])), shape=(len(uv),) * 2).tocsr()
    Lap = (sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W).tocsr()
    f, d = np.flatnonzero(free), np.flatnonzero(~free)
    ref = spsolve(Lap[f][:, f].tocsc(), -(Lap[f][:, d] @ delta))
    assert np.abs(got - ref).max() <= 1e-9 * np.abs(ref).max()
    assert np.abs(got).max() > 0.1


def test_no_free_vertex_has_no_system():
    vertices, uv, free, edges = _grid(4)
    sm = FaceSmoother.build(0, vertices, uv, np.zeros_like(free), edges)
    assert sm._lu is None and sm.solve(np.ones((len(uv), 2))).shape == (0, 2)


def _mmd(matrix):
    """The factorisation the springs had before the nested dissection order."""
    return splu(matrix.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})


def test_dissection_factorisation_solves_a_real_face_as_minimum_degree(cad_model, nurbs_adapter):
    """On the coarse F6's wing-root fuselage face (the springs of eq. 8 in
    its (u, v)): the nested dissection factorisation's forward and
    transposed solves equal SuperLU's minimum degree ones to 1e-12 relative."""
    cad = cad_model("f6_wingbody_coarse.step")
    sm = nurbs_adapter(cad, 6000).smoothing.smoothers[8]
    n = sm._matrix.shape[0]
    assert n > 500
    rhs = np.random.default_rng(7).standard_normal((n, 3))
    got, ref = _dissected(sm._matrix, sm._coords), _mmd(sm._matrix)
    assert not np.array_equal(got.order, np.arange(n))
    for trans in ("N", "T"):
        want = ref.solve(rhs, trans=trans)
        assert np.abs(got.solve(rhs, trans=trans) - want).max() <= 1e-12 * np.abs(want).max()
        assert np.abs(got.solve(rhs[:, 0], trans=trans) - want[:, 0]).max() <= 1e-12 * np.abs(want).max()


def test_a_large_face_is_factorised_in_dissection_order():
    """From _DISSECTION_FROM free vertices on, the face's factorisation is
    the ordered one, and its solve is the sparse system's (eq. 8)."""
    n_side = int(np.ceil(np.sqrt(_DISSECTION_FROM))) + 3
    vertices, uv, free, edges = _grid(n_side)
    assert free.sum() >= _DISSECTION_FROM
    sm = FaceSmoother.build(0, vertices, uv, free, edges)
    delta = np.random.default_rng(6).standard_normal(((~free).sum(), 2))
    got = sm.solve(delta)
    assert isinstance(sm._lu, _OrderedLU)
    want = np.column_stack([_mmd(sm._matrix).solve(-(sm._coupling @ delta[:, j])) for j in range(2)])
    assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()


def test_dissection_order_is_a_deterministic_permutation_blind_to_parameter_scale():
    """The order is a permutation, the same on every call, the same when one
    parameter is stretched 1000x (the cuts count grid spacings, not
    parameter units), and its factorisation has no more fill than minimum
    degree's plus 25 %."""
    vertices, uv, free, edges = _grid(60)
    sm = FaceSmoother.build(0, vertices, uv, free, edges)
    m = sm._matrix
    order = dissection_order(m.indptr, m.indices, sm._coords, 16)
    assert np.array_equal(np.sort(order), np.arange(m.shape[0]))
    assert np.array_equal(order, dissection_order(m.indptr, m.indices, sm._coords.copy(), 16))
    stretched = sm._coords * np.array([1e3, 1.0])
    assert np.array_equal(order, dissection_order(m.indptr, m.indices, stretched, 16))
    ordered, ref = _dissected(m, sm._coords), _mmd(m)
    assert ordered.lu.L.nnz + ordered.lu.U.nnz <= 1.25 * (ref.L.nnz + ref.U.nnz)
    assert np.array_equal(ordered.order, order)


def test_an_island_of_free_vertices_is_pinned():
    """Free vertices with no path to a Dirichlet one (an island of the grid
    on the face) do not move; the rest solves as without them."""
    vertices, uv, free, edges = _grid(14)
    n = len(uv)
    ids = np.arange(n).reshape(14, 14)
    island = np.zeros(n, dtype=bool)
    island[ids[5:8, 5:8].ravel()] = True
    e = edges - 5
    e = e[island[e[:, 0]] == island[e[:, 1]]]            # cut the island's edges to the rest
    sm = FaceSmoother.build(0, vertices, uv, free, e + 5)
    delta = np.random.default_rng(5).standard_normal(((~free).sum(), 2))
    got = sm.solve(delta)
    f = np.flatnonzero(free)
    assert np.abs(got[island[f]]).max() <= 1e-9 * np.abs(got).max()
    rest = free & ~island
    a, b = e[:, 0], e[:, 1]
    phi = 1.0 / np.sum((uv[a] - uv[b]) ** 2, axis=1)
    W = sp.coo_matrix((np.r_[phi, phi], (np.r_[a, b], np.r_[b, a])), shape=(n, n)).tocsr()
    Lap = (sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W).tocsr()
    r, d = np.flatnonzero(rest), np.flatnonzero(~free)
    ref = spsolve(Lap[r][:, r].tocsc(), -(Lap[r][:, d] @ delta))
    assert np.abs(got[rest[f]] - ref).max() <= 1e-9 * np.abs(ref).max()
