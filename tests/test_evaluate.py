"""Evaluation of every face against OCCT's own D0/D1/D2, and against finite
differences, on real files and on synthetic rational/periodic surfaces."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import cadadapt as ca
from cadadapt.cad import kernel

from conftest import all_cad_files
from synthetic import bspline_face_step, lofted_fuselage_surface, rational_open_surface, rational_periodic_surface

#: Derivative orders (a, b) of the tuple (S, Su, Sv, Suu, Suv, Svv).
ORDERS = [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)]
TOL = 1e-10


def scaled_errors(face, ours, ref, size):
    """Each derivative's largest error as a fraction of the model size L.

    A derivative of order (a, b) moves a point by about
    ``d * du**a * dv**b`` across the face, so its error is scaled by the
    face's parametric extents: a uniform, dimensionless "relative to L".
    """
    du = face.uv_bounds[1] - face.uv_bounds[0]
    dv = face.uv_bounds[3] - face.uv_bounds[2]
    return [float(np.abs(o - r).max()) * du ** a * dv ** b / size
            for (a, b), o, r in zip(ORDERS, ours, ref)]


def one_sided_errors(face, ours, uv, size):
    """``scaled_errors`` against OCCT, where a second derivative may be
    either side's: on a knot where the surface is only C1 (a rational
    circle's joints) the second derivatives jump, and OCCT and scipy take
    them from opposite sides. Each point's second derivatives are compared
    with OCCT's at the point and a hair (1e-12 of the range) to each side
    in u and v, and the closest counts; first derivatives and points are
    compared at the point only. Off a knot the nudge moves the reference by
    ~1e-12 L, so a wrong derivative is caught all the same."""
    du = face.uv_bounds[1] - face.uv_bounds[0]
    dv = face.uv_bounds[3] - face.uv_bounds[2]
    ref = _occt.occt_evaluate(face._occ_face, uv, order=2)
    errs = scaled_errors(face, ours, ref, size)
    nudged = [_occt.occt_evaluate(face._occ_face, uv + step, order=2)
              for step in ([1e-12 * du, 0.0], [-1e-12 * du, 0.0], [0.0, 1e-12 * dv], [0.0, -1e-12 * dv])]
    for k in (3, 4, 5):
        a, b = ORDERS[k]
        scale = du ** a * dv ** b / size
        per_point = np.min([np.abs(ours[k] - r[k]).max(axis=1) for r in [ref, *nudged]], axis=0)
        errs[k] = float(per_point.max()) * scale
    return errs


def params_in(face, frac):
    u0, u1, v0, v1 = face.uv_bounds
    return np.c_[u0 + frac[:, 0] * (u1 - u0), v0 + frac[:, 1] * (v1 - v0)]


fractions = arrays(np.float64, (24, 2), elements=st.floats(0.0, 1.0))

# Hypothesis's derandomized examples also depend on the modules already
# imported (it draws constants from the code it finds loaded), so they
# differ between a run of this file alone and of the suite on a worker:
# the test must hold on any example, knots included (one_sided_errors).
_occt = kernel


# The property test below keeps its source and signature as they were:
# Hypothesis derives its derandomized examples from both, and a fixture
# argument would draw other examples. It reads the session's models
# (conftest's cad_model; no cache of its own) through the module name
# ``load_cached``, bound to cad_model by the fixture below.
_session_models = None


@pytest.fixture(autouse=True, scope="module")
def _bind_session_models(cad_model):
    global _session_models
    _session_models = cad_model
    yield
    _session_models = None


def load_cached(cad_file):
    """The session's model of ``cad_file`` (``cad_model(cad_file)``)."""
    return _session_models(cad_file)


@pytest.mark.parametrize("cad_file", all_cad_files())
@settings(max_examples=8, deadline=None, derandomize=True)
@given(frac=fractions)
def test_evaluate_equals_occt_on_every_face(cad_file, frac):
    cad = load_cached(cad_file)
    for face in cad.faces:
        uv = params_in(face, frac)
        errs = one_sided_errors(face, face.evaluate(uv, order=2), uv, cad.size)
        assert max(errs) <= TOL, f"face {face.index} ({face.surface_type}): {errs}"


@pytest.mark.parametrize("cad_file", all_cad_files())
def test_orders_agree_and_shapes(cad_model, cad_file, rng):
    cad = cad_model(cad_file)
    for face in cad.faces:
        uv = params_in(face, rng.random((7, 2)))
        p0 = face.evaluate(uv, 0)
        p1 = face.evaluate(uv, 1)
        p2 = face.evaluate(uv, 2)
        assert p0.shape == (7, 3) and len(p1) == 3 and len(p2) == 6
        assert all(a.shape == (7, 3) and a.dtype == np.float64 for a in p2)
        np.testing.assert_array_equal(p0, p1[0])
        np.testing.assert_array_equal(p1[1], p2[1])


@pytest.mark.parametrize("cad_file", all_cad_files())
def test_derivatives_match_central_differences(cad_model, cad_file, rng):
    cad = cad_model(cad_file)
    for face in cad.faces:
        u0, u1, v0, v1 = face.uv_bounds
        hu, hv = 1e-5 * (u1 - u0), 1e-5 * (v1 - v0)
        # Stay off the edges so the stencil is inside the face's knot spans
        # as OCCT's evaluation of the same face would be.
        uv = params_in(face, 0.05 + 0.9 * rng.random((16, 2)))
        s, su, sv, suu, suv, svv = face.evaluate(uv, 2)
        du, dv = np.array([hu, 0.0]), np.array([0.0, hv])
        fd = {
            "Su": (face.evaluate(uv + du) - face.evaluate(uv - du)) / (2 * hu),
            "Sv": (face.evaluate(uv + dv) - face.evaluate(uv - dv)) / (2 * hv),
            "Suu": (face.evaluate(uv + du, 1)[1] - face.evaluate(uv - du, 1)[1]) / (2 * hu),
            "Suv": (face.evaluate(uv + dv, 1)[1] - face.evaluate(uv - dv, 1)[1]) / (2 * hv),
            "Svv": (face.evaluate(uv + dv, 1)[2] - face.evaluate(uv - dv, 1)[2]) / (2 * hv),
        }
        exact = {"Su": su, "Sv": sv, "Suu": suu, "Suv": suv, "Svv": svv}
        for name, approx in fd.items():
            scale = max(np.abs(exact[name]).max(), cad.size / max(u1 - u0, v1 - v0) ** 2, 1e-300)
            err = np.abs(approx - exact[name]).max() / scale
            # Knots inside the stencil make higher derivatives jump; central
            # differences of a C^(p-1) spline are still O(h^2) there for Su, Sv.
            limit = 1e-5 if name in ("Su", "Sv") else 1e-3
            assert err <= limit, f"face {face.index} {name}: {err:.2e}"


@pytest.mark.parametrize("maker", [rational_open_surface, rational_periodic_surface],
                         ids=["rational-open", "rational-periodic"])
def test_synthetic_surfaces_on_non_unit_domains(tmp_path, rng, maker):
    spec = maker(rng)
    path = bspline_face_step(tmp_path / "surf.step", **spec)
    cad = ca.load_cad(path)
    (face,) = cad.faces
    assert face.rational
    assert face.periodic == tuple(spec.get("periodic", (False, False)))
    np.testing.assert_allclose(face.surface_bounds[0], spec["knots_u"][0])
    np.testing.assert_allclose(face.surface_bounds[1], spec["knots_u"][-1])
    np.testing.assert_allclose(face.surface_bounds[2:], [spec["knots_v"][0], spec["knots_v"][-1]])
    uv = params_in(face, rng.random((200, 2)))
    ours = face.evaluate(uv, 2)
    ref = kernel.occt_evaluate(face._occ_face, uv, 2)
    assert max(scaled_errors(face, ours, ref, cad.size)) <= TOL
    if face.periodic[0]:
        period = face.period[0]
        assert period == pytest.approx(5.0)
        shifted = uv + np.array([period, 0.0])
        ref_shift = kernel.occt_evaluate(face._occ_face, shifted, 1)
        for o, r in zip(face.evaluate(shifted, 1), ref_shift):
            assert np.abs(o - r).max() <= TOL * cad.size
        np.testing.assert_allclose(face.evaluate(shifted), face.evaluate(uv), atol=TOL * cad.size)


def test_single_pair_and_bad_orders(cad_model, rng):
    cad = cad_model("hemisph-cyl.stp")
    face = cad.faces[0]
    u0, _, v0, _ = face.uv_bounds
    assert face.evaluate([u0, v0]).shape == (1, 3)
    with pytest.raises(ValueError, match="order"):
        face.evaluate([[u0, v0]], order=3)
    with pytest.raises(ValueError, match=r"shape \(n, 2\)"):
        face.evaluate(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        face.evaluate([[np.nan, v0]])


@pytest.fixture(scope="module")
def fuselage_13x6(tmp_path_factory):
    """One rational degree 13 x 6 face (a lofted fuselage's), written by
    OCCT's STEP writer and read back."""
    spec = lofted_fuselage_surface(np.random.default_rng(13))
    path = bspline_face_step(tmp_path_factory.mktemp("fuselage") / "fuselage.step", **spec)
    return ca.load_cad(path)


def exact_basis_ders(t, p, x, nd):
    """Every B-spline basis function of degree ``p`` and its derivatives up
    to ``nd`` at ``x``, in exact rational arithmetic (Cox-de Boor and the
    derivative recurrence N' = d (N_i,d-1 / (t_i+d - t_i) - ...)), on the span
    ``t[l] <= x < t[l + 1]``: ``D[k][i]``."""
    n = len(t) - p - 1
    span = max(i for i in range(p, n) if t[i] <= x)
    table = {(0, 0): [Fraction(int(i == span)) for i in range(len(t) - 1)]}
    for d in range(1, p + 1):
        prev = table[(0, d - 1)]
        table[(0, d)] = [(x - t[i]) / (t[i + d] - t[i]) * prev[i] if t[i + d] != t[i] else Fraction(0)
                         for i in range(len(t) - d - 1)]
        for i in range(len(t) - d - 1):
            if t[i + d + 1] != t[i + 1]:
                table[(0, d)][i] += (t[i + d + 1] - x) / (t[i + d + 1] - t[i + 1]) * prev[i + 1]
    for k in range(1, nd + 1):
        for d in range(k, p + 1):
            prev = table[(k - 1, d - 1)]
            table[(k, d)] = [d * ((prev[i] / (t[i + d] - t[i]) if t[i + d] != t[i] else 0)
                                  - (prev[i + 1] / (t[i + d + 1] - t[i + 1]) if t[i + d + 1] != t[i + 1] else 0))
                             for i in range(len(t) - d - 1)]
    return [table[(k, p)] for k in range(nd + 1)]


def exact_rational_evaluate(face, uv):
    """(S, Su, Sv, Suu, Suv, Svv) of a rational face at each (u, v), exact
    (fractions) then rounded: an independent reference for the kernels."""
    tu = [Fraction(x) for x in face.full_knots_u]
    tv = [Fraction(x) for x in face.full_knots_v]
    wts = [[Fraction(w) for w in row] for row in face.weights]
    hom = [[[Fraction(c) * wts[i][j] for c in face.poles[i, j]] + [wts[i][j]]
            for j in range(face.poles.shape[1])] for i in range(face.poles.shape[0])]
    out = np.empty((6, len(uv), 3))
    for m, (u, v) in enumerate(uv):
        nu_ = exact_basis_ders(tu, face.degree[0], Fraction(u), 2)
        nv_ = exact_basis_ders(tv, face.degree[1], Fraction(v), 2)
        iu = [i for i in range(len(nu_[0])) if any(nu_[k][i] for k in range(3))]
        jv = [j for j in range(len(nv_[0])) if any(nv_[k][j] for k in range(3))]
        h = {}
        for a, b in ORDERS:
            h[a, b] = [sum(nu_[a][i] * nv_[b][j] * hom[i][j][c] for i in iu for j in jv) for c in range(4)]
        w = h[0, 0][3]
        s = [h[0, 0][c] / w for c in range(3)]
        su = [(h[1, 0][c] - h[1, 0][3] * s[c]) / w for c in range(3)]
        sv = [(h[0, 1][c] - h[0, 1][3] * s[c]) / w for c in range(3)]
        suu = [(h[2, 0][c] - 2 * h[1, 0][3] * su[c] - h[2, 0][3] * s[c]) / w for c in range(3)]
        suv = [(h[1, 1][c] - h[1, 0][3] * sv[c] - h[0, 1][3] * su[c] - h[1, 1][3] * s[c]) / w for c in range(3)]
        svv = [(h[0, 2][c] - 2 * h[0, 1][3] * sv[c] - h[0, 2][3] * s[c]) / w for c in range(3)]
        for k, vec in enumerate((s, su, sv, suu, suv, svv)):
            out[k, m] = [float(x) for x in vec]
    return tuple(out)


def test_high_degree_face_equals_exact_arithmetic_and_occt(fuselage_13x6, rng):
    """A rational 13 x 6 face, order 2: equal to exact rational arithmetic
    to 1e-13 (each derivative relative to its own size), nearer to it than
    OCCT is, and equal to OCCT to within OCCT's own error."""
    cad = fuselage_13x6
    (face,) = cad.faces
    assert face.degree == (13, 6) and face.rational
    knots = np.array(np.meshgrid(face.knots_u, face.knots_v, indexing="ij")).reshape(2, -1).T
    uv = np.vstack([params_in(face, rng.random((8, 2))), knots[::2]])
    exact = exact_rational_evaluate(face, uv)
    ours = face.evaluate(uv, 2)
    for k, (o, e) in enumerate(zip(ours, exact)):
        assert np.abs(o - e).max() <= 1e-13 * np.abs(e).max(), f"output {k}"
    # OCCT on degree 13 rounds at ~1e-12 L in S and up to ~1e-10 in Svv
    # (measured against the exact values): agreement to within its own error.
    ref = kernel.occt_evaluate(face._occ_face, uv, 2)
    occt_err = scaled_errors(face, ref, exact, cad.size)
    ours_err = scaled_errors(face, ours, exact, cad.size)
    assert all(o <= max(r, 1e-13) for o, r in zip(ours_err, occt_err)), (ours_err, occt_err)
    np.testing.assert_array_less(scaled_errors(face, ours, ref, cad.size), 2.0 * np.maximum(occt_err, 1e-13))


@pytest.mark.parametrize("cad_file", ["f6_wingbody.step", "onera-m6-sharp-te.stp", "fuse_solidworks.igs"])
def test_low_degree_faces_equal_occt_to_1e12(cad_model, cad_file, rng):
    """Bicubic, quintic and rational quadratic faces: equal to OCCT's D2 to
    1e-12 L (each derivative scaled by the face's parametric extents)."""
    cad = cad_model(cad_file)
    for face in cad.faces:
        uv = params_in(face, rng.random((300, 2)))
        errs = scaled_errors(face, face.evaluate(uv, 2), kernel.occt_evaluate(face._occ_face, uv, 2), cad.size)
        assert max(errs) <= 1e-12, f"face {face.index} {face.degree}: {errs}"
