"""Derivatives of the adapted grid with respect to the design vector
(Adapter.jvp / vjp) against central finite differences of adapt itself."""

from __future__ import annotations

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.adaptation.deform import parse_deformations
from cadadapt.demo import paper_bump

F6 = "f6_wingbody_coarse.step"
F6_VERTICES = 6000
#: Central differences of adapt: a relative step of 1e-4 of the design's
#: scale (smaller steps see the Newton's stopping tolerance, larger ones
#: the curvature).
H_REL = 1e-4


@pytest.fixture
def f6(cad_model, nurbs_adapter):
    cad = cad_model(F6)
    return cad, nurbs_adapter(cad, F6_VERTICES)


def specs(cad, rng):
    """Deformations of every kind, each moving the wing's junction."""
    a = paper_bump(cad, 0)[1]
    L = cad.size
    P = cad.faces[0].poles
    # Poles: a smooth normal-ish displacement of the upper root patch's
    # inner poles (its edges with the other wing patches held by the seams).
    disp = np.zeros_like(P)
    disp[1:-1, :, 2] = 2e-3 * L * np.sin(np.linspace(0, np.pi, P.shape[0]))[1:-1, None]
    lo, hi = np.min([f.bbox[0] for f in cad.faces if f.component == "wing"], axis=0), \
        np.max([f.bbox[1] for f in cad.faces if f.component == "wing"], axis=0)
    pad = 0.05 * (hi - lo)
    lattice = np.zeros((2, 2, 2, 3))
    lattice[:, :, 1, 2] = 2e-3 * L                        # the lattice's top lifts
    lattice[1, :, :, 0] = 1e-3 * L                        # its aft side moves back
    return {
        "bump": [{"kind": "bump", "faces": [0], "amplitude": a, "direction": [0, 0, 1], "chord_axis": [1, 0, 0],
                  "profile": "sine", "taper_axis": [0, 1, 0]}],
        "translate": [{"kind": "translate", "component": "wing", "vector": [0.01 * L, 0.0, 0.005 * L]}],
        "rotate": [{"kind": "rotate", "component": "wing", "axis": [0, 1, 0], "angle_deg": 1.0,
                    "center": [0, 0, 0]}],
        "poles": [{"kind": "poles", "faces": [0], "displacements": disp.tolist()}],
        "ffd": [{"kind": "ffd", "component": "wing", "box": [(lo - pad).tolist(), (hi + pad).tolist()],
                 "shape": [2, 2, 2], "displacements": lattice.tolist()}],
    }


KINDS = ["bump", "translate", "rotate", "poles", "ffd"]


@pytest.mark.parametrize("kind", KINDS)
def test_jvp_matches_central_differences_of_adapt(f6, rng, kind):
    cad, ad = f6
    defs = parse_deformations({"deform": specs(cad, rng)[kind]})
    x = ca.design_vector(defs)
    # Along the spec's own pattern (a pole the spec leaves still would open
    # a seam adapt then holds: a kink, test_a_direction_opening_a_seam_...).
    dx = rng.normal(size=x.shape) * (x != 0)
    dx /= np.linalg.norm(dx)
    dP, report = ad.jvp(defs, dx, return_report=True)
    assert report["differentiable"], report["reasons"]
    h = H_REL * np.abs(x).max()
    fd = (ad.adapt(ca.with_design(defs, x + h * dx), check=False).points
          - ad.adapt(ca.with_design(defs, x - h * dx), check=False).points) / (2 * h)
    assert np.abs(fd).max() > 0
    assert np.abs(dP - fd).max() <= 1e-6 * np.abs(fd).max()


@pytest.mark.parametrize("kind", ["bump", "rotate", "ffd"])
def test_vjp_is_the_transpose_of_jvp(f6, rng, kind):
    cad, ad = f6
    defs = parse_deformations({"deform": specs(cad, rng)[kind]})
    n = len(ca.design_vector(defs))
    w = rng.normal(size=(ad.setup.n_vertices, 3))
    dx = rng.normal(size=n)
    g = ad.vjp(defs, w)
    assert g.shape == (n,)
    lhs, rhs = float(np.sum(w * ad.jvp(defs, dx))), float(g @ dx)
    assert abs(lhs - rhs) <= 1e-10 * max(abs(lhs), abs(rhs))


def test_jacobian_gives_adapts_points(f6, rng):
    cad, ad = f6
    defs = parse_deformations({"deform": specs(cad, rng)["bump"]})
    pts, J, report = ad.jacobian(defs)
    np.testing.assert_allclose(pts, ad.adapt(defs, check=False).points, rtol=0, atol=1e-12 * cad.size)
    assert J.shape == (ad.setup.n_vertices, 3, 1)


def test_a_zero_amplitude_is_reported_not_differentiable(f6, rng):
    cad, ad = f6
    defs = ca.with_design(parse_deformations({"deform": specs(cad, rng)["bump"]}), np.zeros(1))
    _, report = ad.jvp(defs, np.ones(1), return_report=True)
    assert not report["differentiable"]
    assert "faces [0]" in report["reasons"][0]


def test_jvp_refuses_a_direction_of_the_wrong_length(f6, rng):
    cad, ad = f6
    defs = parse_deformations({"deform": specs(cad, rng)["translate"]})
    with pytest.raises(ValueError, match=r"dx must have shape \(3,\)"):
        ad.jvp(defs, np.zeros(2))


def test_a_direction_opening_a_seam_is_reported_not_differentiable(f6, rng):
    cad, ad = f6
    defs = parse_deformations({"deform": specs(cad, rng)["poles"]})
    x = ca.design_vector(defs)
    dx = (x == 0).astype(float)                   # the boundary rows the spec leaves where they are
    _, report = ad.jvp(defs, dx, return_report=True)
    assert not report["differentiable"]
    assert any("seams" in r for r in report["reasons"])


def test_adapts_report_says_whether_it_is_differentiable(f6, rng):
    cad, ad = f6
    defs = parse_deformations({"deform": specs(cad, rng)["bump"]})
    rep = ad.adapt(defs, check=False).report["derivatives"]
    assert rep["differentiable"] is True and rep["reasons"] == []


def test_adapts_report_names_a_zero_amplitude_as_not_differentiable(f6, rng):
    cad, ad = f6
    defs = ca.with_design(parse_deformations({"deform": specs(cad, rng)["bump"]}), np.zeros(1))
    rep = ad.adapt(defs, check=False).report["derivatives"]
    assert rep["differentiable"] is False
    assert "faces [0]" in rep["reasons"][0]



# ----------------------------------------------------------------------------
# The RBF method
# ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def f6_rbf(cad_model, rbf_adapter):
    from cadadapt.adaptation.rbf import RBFOptions

    cad = cad_model(F6)
    # A fixed radius keeps the interpolated vertices and the centres the same
    # from one design to the next (the smooth branch the derivative is of):
    # one adapter for the module, whose greedy centres every test then
    # reuses as adapt itself does in a loop.
    return cad, rbf_adapter(cad, F6_VERTICES, options=RBFOptions(fixed_radius=0.1 * cad.size))


def _polished(ad, defs):
    """adapt's points with the re-projected vertices' foot points finished
    by Newton on their optimality conditions (S - X) . S_u = (S - X) . S_v
    = 0: adapt's own projection minimises |S - X|^2, which fixes the foot
    point only to sqrt(eps) times the distance (1e-10 L here), the noise
    floor of a difference quotient."""
    res = ad.adapt(defs, check=False)
    prob = ad.problem(defs)
    tg = prob.targets
    X = ad.setup.grid.points[tg] + ad.linear_plan(prob, res.cad)(prob.known[prob.candidates])[0]
    uv = res.surface.association.uv[tg, 0].copy()
    faces = ad.setup.grid.association.faces[tg, 0]
    pts = res.points.copy()
    for f in np.unique(faces):
        sel = faces == f
        face = res.cad.faces[int(f)]
        u = uv[sel]
        S0 = face.evaluate(u)
        for _ in range(3):
            S, Su, Sv, Suu, Suv, Svv = face.evaluate(u, 2)
            r = S - X[sel]
            d = lambda a, b: np.einsum("mc,mc->m", a, b)                       # noqa: E731
            H = np.stack([np.stack([d(Su, Su) + d(r, Suu), d(Su, Sv) + d(r, Suv)], -1),
                          np.stack([d(Su, Sv) + d(r, Suv), d(Sv, Sv) + d(r, Svv)], -1)], 1)
            u = u - np.linalg.solve(H, np.stack([d(r, Su), d(r, Sv)], -1)[..., None])[..., 0]
        pts[tg[sel]] += face.evaluate(u) - S0
    return pts


@pytest.mark.parametrize("kind", ["bump", "rotate", "ffd",
                                  pytest.param("translate", marks=pytest.mark.slow),
                                  pytest.param("poles", marks=pytest.mark.slow)])
def test_rbf_jvp_matches_central_differences_of_adapt(f6_rbf, rng, kind):
    cad, ad = f6_rbf
    defs = parse_deformations({"deform": specs(cad, rng)[kind]})
    x = ca.design_vector(defs)
    dx = rng.normal(size=x.shape) * (x != 0)
    dx /= np.linalg.norm(dx)
    ad.adapt(defs, check=False)
    dP, report = ad.jvp(defs, dx, return_report=True)
    assert report["differentiable"], report["reasons"]
    h = 1e-3 * np.abs(x).max()
    fd = (_polished(ad, ca.with_design(defs, x + h * dx)) - _polished(ad, ca.with_design(defs, x - h * dx))) / (2 * h)
    assert np.abs(fd).max() > 0
    assert np.abs(dP - fd).max() <= 1e-6 * np.abs(fd).max()


@pytest.mark.parametrize("kind", ["bump", "ffd"])
def test_rbf_vjp_is_the_transpose_of_jvp(f6_rbf, rng, kind):
    cad, ad = f6_rbf
    defs = parse_deformations({"deform": specs(cad, rng)[kind]})
    n = len(ca.design_vector(defs))
    w = rng.normal(size=(ad.setup.n_vertices, 3))
    dx = rng.normal(size=n)
    g = ad.vjp(defs, w)
    lhs, rhs = float(np.sum(w * ad.jvp(defs, dx))), float(g @ dx)
    assert abs(lhs - rhs) <= 1e-10 * max(abs(lhs), abs(rhs))


def test_rbf_derivatives_reuse_the_adaptation_of_their_own_design_only(f6_rbf, rng):
    # After adapt, jvp and vjp at the same spec take its primal (the
    # interpolation, the foot points) instead of solving it again: they are
    # the derivatives of the very points adapt returned, still transposes of
    # each other, and the same as without the kept state; another design, a
    # deformed CAD given directly or the plain RBF keep nothing.
    cad, ad = f6_rbf
    defs = parse_deformations({"deform": specs(cad, rng)["ffd"]})
    x = ca.design_vector(defs)
    other = ca.with_design(defs, 1.1 * x)
    n = len(x)
    w, dx = rng.normal(size=(ad.setup.n_vertices, 3)), rng.normal(size=n)
    res = ad.adapt(defs, check=False)
    assert ad.adapted_for(defs) is not None and ad.adapted_for(other) is None
    pts, _, _ = ad.jacobian(defs)
    assert np.abs(pts - res.points).max() <= 1e-12 * cad.size
    kept_jvp, kept_vjp = ad.jvp(defs, dx), ad.vjp(defs, w)
    lhs, rhs = float(np.sum(w * kept_jvp)), float(kept_vjp @ dx)
    assert abs(lhs - rhs) <= 1e-10 * max(abs(lhs), abs(rhs))
    ad.adapt(other, check=False)
    assert ad.adapted_for(defs) is None
    assert np.abs(ad.jvp(defs, dx) - kept_jvp).max() <= 1e-8 * np.abs(kept_jvp).max()
    assert np.abs(ad.vjp(defs, w) - kept_vjp).max() <= 1e-8 * np.abs(kept_vjp).max()
    ad.adapt(deformed_cad=res.cad, check=False)
    assert ad.adapted is None
    ad.adapt(defs, check=False, reproject=False)
    assert ad.adapted is None


def test_an_empty_spec_has_no_design_variables(f6, rng):
    cad, ad = f6
    w = rng.normal(size=(ad.setup.n_vertices, 3))
    assert ad.vjp([], w).shape == (0,)
    assert not np.any(ad.jvp([], np.zeros(0)))


def test_the_springs_cap_is_reported(f6, rng):
    # The bump's junction stretches the root loop: the springs cap the affine
    # part's extrapolation at some free vertices (a kink where a vertex's
    # ratio crosses 1, held at the point); the report gives how many and
    # how far the nearest free vertex is from switching. Both passes agree.
    cad, ad = f6
    defs = parse_deformations({"deform": specs(cad, rng)["bump"]})
    _, rep = ad.jvp(defs, np.ones(1), return_report=True)
    _, rep_v = ad.vjp(defs, np.zeros((ad.setup.n_vertices, 3)), return_report=True)
    cap = rep["springs_cap"]
    assert cap["n_capped"] > 0 and 0 < cap["margin"] < 1
    assert rep_v["springs_cap"]["n_capped"] == cap["n_capped"]
    assert rep["differentiable"]                    # away from the kink: test_jvp_matches_... checks it
