"""RBF interpolation of displacements (eq. 11-17), like scipy's test_rbfinterp."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator

from cadadapt.adaptation.rbf import KERNELS, coupling_matrix, fit, greedy_centres


@pytest.fixture
def cloud():
    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, (300, 3)) * [600, 300, 80]
    return rng, x


@pytest.mark.parametrize("kernel,support", [("linear", None), ("thin_plate", None),
                                            ("gaussian", 150.0), ("wendland_c2", 900.0)])
def test_reproduces_linear_motion_exactly(cloud, kernel, support):
    rng, x = cloud
    A = rng.normal(size=(3, 3)) * 1e-2
    b = rng.normal(size=3)
    h = x @ A.T + b                                  # rigid and linear motions are linear
    interp = fit(x, h, kernel=kernel, support=support)
    y = rng.uniform(-1, 1, (500, 3)) * [700, 350, 100]
    np.testing.assert_allclose(interp(y), y @ A.T + b, atol=1e-8 * np.abs(h).max())
    if kernel == "linear":
        # The polynomial takes all of it; nothing is left for the kernel.
        np.testing.assert_allclose(interp.weights, 0.0, atol=1e-10 * np.abs(h).max())


def test_interpolates_the_centres(cloud):
    rng, x = cloud
    h = np.sin(x / 200.0)
    interp = fit(x, h)
    np.testing.assert_allclose(interp(x), h, atol=1e-9)


def test_matches_scipy_dense_reference(cloud):
    rng, x = cloud
    h = np.c_[np.sin(x[:, 0] / 300), np.cos(x[:, 1] / 150), x[:, 2] / 80]
    ours = fit(x, h)
    ref = RBFInterpolator(x, h, kernel="linear", degree=1)
    y = rng.uniform(-1, 1, (400, 3)) * [600, 300, 80]
    np.testing.assert_allclose(ours(y), ref(y), atol=1e-9 * np.abs(h).max())


def test_coupling_matrix_route_equals_solve_route(cloud):
    rng, x = cloud
    y = rng.uniform(-1, 1, (200, 3)) * [600, 300, 80]
    G = coupling_matrix(x, y)
    for _ in range(3):                             # G is reused for other displacements
        h = rng.normal(size=(len(x), 3))
        np.testing.assert_allclose(G @ h, fit(x, h)(y), atol=1e-9 * np.abs(h).max())


def test_greedy_reduction_meets_its_tolerance(cloud):
    rng = np.random.default_rng(5)
    x = rng.uniform(-1, 1, (2000, 3)) * [600, 300, 80]
    # A smooth bump-like motion, as a deformed wing patch gives its vertices.
    h = np.c_[np.zeros(len(x)), 0.01 * x[:, 0], 5 * np.exp(-((x[:, 0] - 100) / 400) ** 2 - (x[:, 1] / 500) ** 2)]
    sel, interp, err = greedy_centres(x, h, tol=1e-3)
    assert err <= 1e-3 * np.abs(h).max()
    assert np.linalg.norm(interp(x) - h, axis=1).max() == pytest.approx(err)
    assert len(sel) < len(x) / 2                   # it did reduce the data


def test_bad_kernels_are_refused(cloud):
    _, x = cloud
    with pytest.raises(ValueError, match="kernel must be one of"):
        fit(x, x, kernel="cubic")
    with pytest.raises(ValueError, match="support"):
        fit(x, x, kernel="gaussian")
    assert set(KERNELS) == {"linear", "thin_plate", "gaussian", "wendland_c2"}


@pytest.mark.parametrize("kernel,support", [("linear", None), ("thin_plate", None),
                                            ("gaussian", 150.0), ("wendland_c2", 900.0)])
def test_null_space_factor_grown_and_reordered_solves_the_saddle_system(cloud, kernel, support):
    # The greedy's factor, built from a first batch and grown by two more,
    # then put in another order, solves C_ss (any right-hand side, also a
    # nonzero polynomial part, as the transposed solves have) as an LU does.
    from cadadapt.adaptation.rbf import SaddleLU, SaddleNullSpace, _system, poly_basis

    rng, x = cloud
    basis = poly_basis(x)
    f = SaddleNullSpace(x[:100], kernel, support, basis)
    f.add(x[100:180])
    f.add(x[180:])
    idx = rng.permutation(len(x))
    f.reorder(idx)
    C = _system(x[idx], kernel, support)
    rhs = rng.normal(size=(len(x) + 4, 2))
    y = f.solve(rhs)
    assert np.abs(C @ y - rhs).max() <= 1e-9 * np.abs(C).max() * np.abs(y).max()
    np.testing.assert_allclose(y, SaddleLU(x[idx], kernel, support, basis).solve(rhs),
                               atol=1e-9 * np.abs(y).max())


def test_nearly_coplanar_centres_fall_back_to_lu(cloud):
    # The null-space route needs four well affinely independent anchors; in
    # a thin slab it refuses and the factor is an LU.
    from cadadapt.adaptation.rbf import SaddleLU, SaddleNullSpace, _factor_saddle

    rng, x = cloud
    flat = x * [1, 1, 1e-7]
    with pytest.raises(np.linalg.LinAlgError):
        SaddleNullSpace(flat, "linear", None)
    assert isinstance(_factor_saddle(flat, "linear", None), SaddleLU)
    assert isinstance(_factor_saddle(x, "linear", None), SaddleNullSpace)


def _wendland_reference(x, centres, support):
    """phi(|x_i - c_j|) by the KD-tree's pairs within the support (what the
    local level's matrix was assembled from before the compiled pass)."""
    import scipy.sparse
    from scipy.spatial import cKDTree

    from cadadapt.adaptation.rbf import wendland_c2

    d = cKDTree(x).sparse_distance_matrix(cKDTree(centres), support, output_type="coo_matrix")
    keep = d.data < support
    return scipy.sparse.csr_matrix((wendland_c2(d.data[keep] / support), (d.row[keep], d.col[keep])),
                                   shape=(len(x), len(centres)))


def test_compiled_wendland_matrix_equals_the_kd_tree_pairs():
    from cadadapt.adaptation._rbf_kernels import wendland_csr

    rng = np.random.default_rng(11)
    # A surface-like cloud (dense strip and sparse rest), coincident points,
    # points far outside the centres' box and exactly on a cube's boundary.
    c = np.r_[rng.uniform(0, 1, (3000, 3)) * [600, 300, 1], rng.uniform(0, 1, (2000, 3)) * [600, 20, 1]]
    c[:5] = c[5:10]
    x = np.r_[c, rng.uniform(-1, 2, (2000, 3)) * [600, 300, 1], [[1e6, 0, 0], [-1e6, -1e6, 5.0]]]
    for support in (4.0, 37.0, 150.0):
        indptr, indices, data = wendland_csr(x, c, support)
        assert np.all(np.diff(indptr) >= 0) and indptr[-1] == len(indices)
        rows = np.repeat(np.arange(len(x)), np.diff(indptr))
        # Sorted within each row, every pair once.
        assert np.all((np.diff(indices) > 0) | (np.diff(rows) > 0))
        got = scipy_csr(indptr, indices, data, (len(x), len(c)))
        ref = _wendland_reference(x, c, support)
        assert got.nnz == ref.nnz
        assert abs(got - ref).max() <= 1e-15
        # Of the centres themselves: exactly symmetric, unit diagonal.
        K = scipy_csr(*wendland_csr(c, c, support), (len(c), len(c)))
        assert abs(K - K.T).max() == 0.0 and np.all(K.diagonal() == 1.0)


def scipy_csr(indptr, indices, data, shape):
    import scipy.sparse

    return scipy.sparse.csr_matrix((data, indices, indptr), shape=shape)


def test_local_level_refuses_coincident_centres(cloud):
    from cadadapt.adaptation.rbf import fit_local

    rng, x = cloud
    x = x.copy()
    x[7] = x[100]
    with pytest.raises(ValueError, match="coincide"):
        fit_local(x, rng.normal(size=(len(x), 3)), 200.0)


def test_two_level_error_is_the_error_at_the_candidates(cloud):
    """reduce's max_error is what the returned interpolant misses at the
    candidates, evaluated afresh."""
    from cadadapt.adaptation.rbf import RBFOptions, reduce

    rng, x = cloud
    h = np.c_[np.sin(x[:, 0] / 90.0), np.where(x[:, 2] > 0, 2.0, 0.0), x[:, 1] / 300]
    sel, interp, err = reduce(x, h, RBFOptions(max_centres=40))
    assert interp.local is not None and interp.greedy_error > 1e-2 * np.abs(h).max()
    miss = float(np.linalg.norm(interp(x) - h, axis=1).max())
    assert err <= 1e-9 * np.abs(h).max()
    assert abs(miss - err) <= 1e-9 * np.abs(h).max()
