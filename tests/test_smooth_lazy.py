"""The springs' factorisation made on first use (issue 19): a face no
deformation moves needs none, and a solve equals the sparse system's."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from cadadapt.adaptation.smooth import FaceSmoother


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
