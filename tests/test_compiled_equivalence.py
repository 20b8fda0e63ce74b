"""The compiled and shortcut paths of issue 19 give what the plain forms they
replace give (random data, fixed seeds)."""

from __future__ import annotations

from itertools import product

import numpy as np
import pytest
from matplotlib.path import Path as MplPath
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from cadadapt.adaptation import volume as V
from cadadapt.adaptation._rbf_kernels import evaluate_sum, kernel_matrix
from cadadapt.adaptation.check import _inside
from cadadapt.adaptation.rbf import KERNELS
from cadadapt.grid import cells as C


@pytest.mark.parametrize("kernel", list(KERNELS))
@pytest.mark.parametrize("k", [1, 3, 4])
def test_kernel_sum_equals_the_dense_product(kernel, k):
    rng = np.random.default_rng(k)
    x, c = rng.random((700, 3)) * 50, rng.random((300, 3)) * 50
    w = rng.standard_normal((300, k))
    dense = KERNELS[kernel](cdist(x, c), 20.0) @ w
    assert np.abs(evaluate_sum(x, c, w, kernel, 20.0) - dense).max() <= 1e-12 * np.abs(dense).max()
    phi = KERNELS[kernel](cdist(x, c), 20.0)
    assert np.abs(kernel_matrix(x, c, kernel, 20.0) - phi).max() <= 1e-13 * np.abs(phi).max()


def test_inside_equals_the_unfiltered_crossing_test():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    loop = np.c_[5.9 + 0.8 * np.cos(t) * (1 + 0.3 * np.sin(3 * t)), 0.5 + 0.3 * np.sin(t)]
    uv = np.c_[rng.random(5000) * 2 * np.pi, rng.random(5000)]
    for period in ((None, None), (2 * np.pi, None)):
        shifts = [[0.0] if not per else [-per, 0.0, per] for per in period]
        plain = np.zeros(len(uv), dtype=bool)
        for du, dv in product(*shifts):
            plain |= MplPath(loop).contains_points(uv + [du, dv])
        assert np.array_equal(_inside(loop, uv, period), plain)
        assert plain.any()


def test_first_of_rows_equals_unique_rows():
    rng = np.random.default_rng(4)
    key = rng.integers(-7, 7, (3000, 4))
    assert np.array_equal(V._first_of_rows(key), np.unique(key, axis=0, return_index=True)[1])


def test_face_keys_and_their_sort_equal_the_sorting_network():
    rng = np.random.default_rng(5)
    tets = np.array([rng.choice(5000, 4, replace=False) for _ in range(4000)], dtype=np.int64)
    s = V._sort4(*tets.T)
    ref = np.concatenate([(a << 42) | (b << 21) | c for a, b, c in
                          ((s[0], s[1], s[2]), (s[0], s[1], s[3]), (s[0], s[2], s[3]), (s[1], s[2], s[3]))])
    keys = V._tet_face_keys(tets)
    assert np.array_equal(np.sort(keys), np.sort(ref))
    assert np.array_equal(V._sort_keys(keys, 5000), np.sort(ref))


def test_level_distance_gives_the_exact_levels():
    rng = np.random.default_rng(6)
    wall = rng.standard_normal((4000, 3))
    wall /= np.linalg.norm(wall, axis=1)[:, None]                    # a sphere's surface
    x = rng.standard_normal((3000, 3)) * rng.random((3000, 1)) * 30
    tree = cKDTree(wall)
    h0 = float(np.median(tree.query(wall, k=2)[0][:, 1]))
    exact = tree.query(x)[0]

    def level(d):
        return np.floor(np.log2(np.maximum(d, h0) / h0))

    assert np.array_equal(level(V._level_distance(wall, tree, x, h0)), level(exact))


def test_edges_equal_unique_rows():
    rng = np.random.default_rng(7)
    tri = np.array([rng.choice(300, 3, replace=False) for _ in range(800)])
    cells = np.c_[tri, np.full(len(tri), -1)]
    e = np.sort(np.r_[tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], axis=1)
    assert np.array_equal(C.edges(np.full(len(tri), C.TRIANGLE), cells), np.unique(e, axis=0))
