"""The RBF method (section 3) on real CAD: the paper's plain version and
ours, which puts the fixed components back on their CAD."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator

import cadadapt as ca
from cadadapt.adaptation.deform import parse_deformations
from cadadapt.adaptation.rbf import RBFOptions, reduce
from cadadapt.adaptation.rbf_method import RBFAdapter

from test_adapt import F6, F6_VERTICES, ONERA_MESH, ONERA_WING, bump
from conftest import deviation_bound


@pytest.fixture
def f6(cad_model, surface_mesh):
    """(cad, surface mesh) of the coarse F6: the grid of test_adapt."""
    cad = cad_model(F6)
    return cad, surface_mesh(cad, F6_VERTICES)


@pytest.fixture
def rbf_f6(f6, rbf_adapter):
    """(cad, surface mesh, RBF adapter): a new adapter (no reduction plan
    yet) over the session's grid."""
    cad, m = f6
    return cad, m, rbf_adapter(cad, F6_VERTICES)


def per_component(report):
    return report["cad_deviation"]["per_component"]


def assert_on_cad(report, cad):
    assert report["valid"], report["reasons"]
    for comp, d in per_component(report).items():
        assert d <= 1e-9 * cad.size, comp
    assert report["intersection"]["max_residual"] <= 1e-10 * cad.size
    assert report["quality"]["n_inverted"] == 0
    assert report["n_covered"] == 0


def test_zero_deformation_is_the_identity(rbf_f6):
    cad, m, ad = rbf_f6
    res = ad.adapt(parse_deformations({"deform": [{"kind": "translate", "component": "wing", "vector": [0, 0, 0]}]}))
    assert np.abs(res.points - m.grid.points).max() <= 1e-12 * cad.size
    assert res.report["valid"] and res.report["method"] == "rbf"


@pytest.mark.parametrize("case", ["bump", "translate", "rotate"])
def test_the_nurbs_cases_by_rbf_stay_on_the_cad(rbf_f6, case):
    cad, m, ad = rbf_f6
    defs = {
        "bump": bump(cad),
        "translate": parse_deformations({"deform": [{"kind": "translate", "component": "wing",
                                                     "vector": [9.0, 0, 0]}]}),
        "rotate": parse_deformations({"deform": [{"kind": "rotate", "component": "wing", "axis": [0, 1, 0],
                                                  "angle_deg": 2.0, "center": [400.0, 0, -30.0]}]}),
    }[case]
    res = ad.adapt(defs)
    assert_on_cad(res.report, cad)
    info = res.report["rbf"]
    assert info["n_interpolated"] > 100                 # the fuselage grid did re-arrange
    assert info["max_error"] <= 1e-9 * cad.size           # exact at every centre (two levels)
    fus = np.isin(m.grid.association.cad_face, cad.components["fuselage"]) & (m.grid.association.cad_face2 < 0)
    moved = np.linalg.norm(res.points - m.grid.points, axis=1)
    assert moved[fus].max() > 1e-3 * cad.size            # fuselage vertices near the junction moved
    # ... and the fuselage far from the junction did not.
    far = fus & (np.linalg.norm(m.grid.points - m.grid.points[ad.setup.junction.vertices].mean(axis=0), axis=1) > 0.25 * cad.size)
    assert far.sum() > 200 and moved[far].max() == 0.0


def test_plain_rbf_moves_the_fuselage_off_its_cad_and_says_so(rbf_f6):
    cad, m, ad = rbf_f6
    res = ad.adapt(bump(cad), reproject=False)
    r = res.report
    assert r["valid"], r["reasons"]
    assert per_component(r)["wing"] <= 1e-9 * cad.size
    off = per_component(r)["fuselage"]
    assert off > 1e-4 * cad.size                          # the paper's drawback, measured
    assert any("fuselage" in n for n in r["notes"])
    assert r["rbf"]["reproject"] is False
    # The same deformation with re-projection puts it back.
    again = ad.adapt(bump(cad))
    assert per_component(again.report)["fuselage"] <= 1e-9 * cad.size


def test_rigid_translation_is_reproduced_exactly(rbf_f6):
    cad, m, ad = rbf_f6
    vec = np.array([0.0, 0.0, 3.0])
    res = ad.adapt(parse_deformations({"deform": [{"kind": "translate", "component": "wing",
                                                   "vector": vec.tolist()}]}), reproject=False)
    wing = np.isin(m.grid.association.cad_face, cad.components["wing"]) & (m.grid.association.cad_face2 < 0)
    np.testing.assert_allclose(res.points[wing] - m.grid.points[wing], np.broadcast_to(vec, (wing.sum(), 3)),
                               atol=1e-12 * cad.size)


def test_reduced_interpolant_matches_the_dense_reference(rbf_f6):
    cad, m, ad = rbf_f6
    centres, values, free = ad.problem(bump(cad)).arrays(m.grid.points)
    dmax = np.linalg.norm(values, axis=1).max()
    ref = RBFInterpolator(centres, values, kernel="linear", degree=1)(free)
    _, interp, err = reduce(centres, values, RBFOptions())
    assert err <= 1e-9 * dmax
    gap = np.linalg.norm(interp(free) - ref, axis=1).max()
    print(f"{len(centres)} candidates, {len(free)} interpolated: |reduced - dense| max {gap / dmax:.2e} dmax")
    assert gap <= 1e-3 * dmax


def test_repeated_deformations_through_one_adapter_are_independent(rbf_f6):
    cad, m, ad = rbf_f6
    a = ad.adapt(bump(cad, amplitude=5.0)).points
    ad.adapt(bump(cad, amplitude=9.0))
    b = ad.adapt(bump(cad, amplitude=5.0)).points
    np.testing.assert_array_equal(a, b)


def test_api_rbf_method_and_side_by_side_report(f6):
    cad, m = f6
    grid = m.to_pyvista()
    out = ca.compare_methods(grid, cad, bump(cad, amplitude=8.0))
    assert set(out) == {"nurbs", "rbf"}
    for method, res in out.items():
        assert res.report["method"] == method
        assert_on_cad(res.report, cad)
        assert res.grid.point_data["cad_distance"].max() <= 1e-9 * cad.size
        np.testing.assert_allclose(res.grid.point_data["displacement"], res.grid.points - grid.points)
    rows = ca.comparison_table({k: r.report for k, r in out.items()})
    assert rows[0] == ["", "nurbs", "rbf"] and all(len(r) == 3 for r in rows)
    assert dict((r[0], r[1:]) for r in rows)["valid"] == ["True", "True"]


def test_onera_m6_root_bump_by_rbf(cad_model, rbf_adapter):
    # The wing meets the symmetry plane: the plane is the fixed component.
    cad = cad_model("onera-m6-sharp-te.stp", components={"wing": ONERA_WING})
    ad = rbf_adapter(cad, **ONERA_MESH)
    res = ad.adapt(parse_deformations({"deform": [{"kind": "bump", "faces": [3], "amplitude": 0.03,
                                                   "direction": [0, 0, 1], "chord_axis": [1, 0, 0],
                                                   "profile": "sine", "taper_axis": [0, 1, 0]}]}))
    r = res.report
    assert r["valid"], r["reasons"]
    # The CAD's own corner gaps (about 1.3e-9 L) bound the distance to it.
    assert r["cad_deviation"]["max"] <= deviation_bound(cad, r)
    assert r["quality"]["n_inverted"] == 0 and r["n_covered"] == 0
    on_plane = (res.surface.association.cad_face2 == 1) | (res.surface.association.cad_face == 1)
    assert np.abs(res.points[on_plane, 1]).max() <= 1e-9 * cad.size      # the plane's grid stays in it
    assert r["rbf"]["n_interpolated"] > 0


def test_fixed_radius_reuses_the_factorised_coupling_route(f6):
    cad, m = f6
    # Its own adapter: the test follows the reduction plan it keeps.
    ad = RBFAdapter(cad, m.grid, options=RBFOptions(fixed_radius=0.08 * cad.size))
    first = ad.adapt(bump(cad, amplitude=6.0))
    assert first.report["rbf"]["route"] == "greedy + local"
    again = ad.adapt(bump(cad, amplitude=6.0))
    assert again.report["rbf"]["route"] == "coupling (reused)"
    # Same centres, same displacement: the two routes agree (eq. 14-16 vs G).
    assert np.abs(again.points - first.points).max() <= 1e-9 * cad.size
    other = ad.adapt(bump(cad, amplitude=10.0))
    assert other.report["rbf"]["route"] == "coupling (reused)"
    assert_on_cad(other.report, cad)
    assert other.report["rbf"]["max_error"] <= 1e-9 * cad.size


def test_linear_plan_is_the_two_level_interpolant(rng):
    from cadadapt.adaptation.rbf import LinearPlan

    x = rng.uniform(-1, 1, (1500, 3)) * [600, 300, 80]
    y = rng.uniform(-1, 1, (700, 3)) * [600, 300, 80]
    h = np.c_[np.sin(x[:, 0] / 90.0), np.where(x[:, 2] > 0, 2.0, 0.0), x[:, 1] / 300]   # with a jump
    opts = RBFOptions(max_centres=300)
    sel, interp, err = reduce(x, h, opts)
    plan = LinearPlan(x, y, sel, opts)
    out, err_plan = plan(h)
    np.testing.assert_allclose(out, interp(y), atol=1e-8 * np.abs(h).max())
    assert err_plan <= 1e-9 * np.abs(h).max() and err <= 1e-9 * np.abs(h).max()
    assert interp.greedy_error > 1e-2 * np.abs(h).max()      # the jump was the local level's work
    # Linear in the displacements, as G is.
    h2 = rng.normal(size=h.shape)
    np.testing.assert_allclose(plan(2 * h - h2)[0], 2 * out - plan(h2)[0], atol=1e-8 * np.abs(h2).max())


def test_report_gives_the_fixed_components_deviation_either_way(rbf_f6):
    cad, m, ad = rbf_f6
    for reproject in (True, False):
        cd = ad.adapt(bump(cad), reproject=reproject).report["cad_deviation"]
        assert cd["fixed_max"] == max(d for c, d in cd["per_component"].items() if c != "wing")
        assert cd["moved_max"] == cd["per_component"]["wing"]
        assert (cd["fixed_max"] <= 1e-9 * cad.size) is reproject


@pytest.mark.parametrize("fixed", [True, False])
def test_remembered_queries_give_the_problem_a_fresh_adapter_finds(f6, fixed):
    """The adapter looks its geometric queries (who is near the junction,
    the seams, the interpolated vertices) up when asked the same again: the
    interpolation problem of each deformation, after others, is the one an
    adapter without that memory finds."""
    cad, m = f6
    options = RBFOptions(fixed_radius=0.08 * cad.size) if fixed else RBFOptions()
    ad = RBFAdapter(cad, m.grid, options=options)
    for amplitude in (6.0, 10.0, 6.0, -4.0):
        p = ad.problem(bump(cad, amplitude=amplitude))
        ref = ad.fresh().problem(bump(cad, amplitude=amplitude))
        assert ref.radius == p.radius and ref.slide == p.slide
        assert np.array_equal(p.candidates, ref.candidates) and np.array_equal(p.targets, ref.targets)
        assert np.array_equal(p.known, ref.known)
