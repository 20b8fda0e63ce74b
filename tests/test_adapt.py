"""NURBS adaptation of surface grids to deformed CAD."""

from __future__ import annotations

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.adaptation.nurbs import Adapter
from cadadapt.adaptation.deform import deform_cad, parse_deformations
from cadadapt.demo import paper_bump
from cadadapt.cad.pairs import solve_pairs

from conftest import STEP_MODELS, deviation_bound

#: The coarse F6 at 6000 vertices: the grid of every adaptation test here and
#: in test_rbf_adapt (one mesh and one NURBS set-up per session).
F6 = "f6_wingbody_coarse.step"
F6_VERTICES = 6000
#: The ONERA M6 with its wing named; the wing is 0.5 % of the far-field
#: sphere: it gets its own element size.
ONERA_WING = list(range(2, 12))
ONERA_MESH = {"size": 25.0, "face_sizes": {i: 0.03 for i in ONERA_WING}}


@pytest.fixture
def f6(cad_model, surface_mesh, nurbs_adapter):
    """(cad, surface mesh, NURBS adapter) of the coarse F6, from the session caches."""
    cad = cad_model(F6)
    return cad, surface_mesh(cad, F6_VERTICES), nurbs_adapter(cad, F6_VERTICES)


@pytest.fixture
def onera_wing(cad_model):
    """The ONERA M6 (../shared/cad) with the component ``wing``."""
    return cad_model("onera-m6-sharp-te.stp", components={"wing": ONERA_WING})


def paper_bump_amplitude(cad, face=0):
    return paper_bump(cad, face)[1]


def bump(cad, face=0, amplitude=None):
    a = paper_bump_amplitude(cad, face) if amplitude is None else amplitude
    return parse_deformations({"deform": [{"kind": "bump", "faces": [face], "amplitude": a, "direction": [0, 0, 1],
                                           "chord_axis": [1, 0, 0], "profile": "sine", "taper_axis": [0, 1, 0]}]})


def assert_valid(report, cad):
    assert report["valid"], report["reasons"]
    assert report["cad_deviation"]["max"] <= deviation_bound(cad, report)
    assert report["intersection"]["max_residual"] <= 1e-10 * cad.size
    assert report["quality"]["n_inverted"] == 0
    assert report["n_covered"] == 0
    q = report["quality"]
    assert q["after"]["min_angle_deg"] >= 0.8 * q["before"]["min_angle_deg"]


def test_zero_deformation_returns_the_grid_unchanged(f6):
    cad, m, ad = f6
    res = ad.adapt(parse_deformations({"deform": [{"kind": "translate", "component": "wing", "vector": [0, 0, 0]}]}))
    assert np.abs(res.points - m.grid.points).max() <= 1e-12 * cad.size
    assert res.report["valid"]


def test_paper_bump_on_the_upper_inboard_patch(f6):
    cad, m, ad = f6
    res = ad.adapt(bump(cad))
    assert_valid(res.report, cad)
    assert res.report["intersection"]["n_vertices"] >= 10
    # The junction moved: fuselage vertices near it were re-arranged.
    fus = np.isin(res.surface.association.cad_face, cad.components["fuselage"]) & (res.surface.association.cad_face2 < 0)
    assert np.abs(res.points[fus] - m.grid.points[fus]).max() > 1e-4 * cad.size


def test_rigid_translation_aft_by_five_percent_root_chord(f6):
    cad, m, ad = f6
    root = cad.faces[0].evaluate([[0.0, cad.faces[0].uv_bounds[2]], [1.0, cad.faces[0].uv_bounds[2]]])
    dx = 0.05 * np.linalg.norm(root[1] - root[0])
    res = ad.adapt(parse_deformations({"deform": [{"kind": "translate", "component": "wing", "vector": [dx, 0, 0]}]}))
    assert_valid(res.report, cad)
    wing = np.isin(res.surface.association.cad_face, cad.components["wing"]) & (res.surface.association.cad_face2 < 0)
    np.testing.assert_allclose(res.points[wing] - m.grid.points[wing], np.tile([dx, 0, 0], (wing.sum(), 1)),
                               atol=1e-9 * cad.size)


def test_incidence_change_about_the_root_quarter_chord(f6):
    cad, m, ad = f6
    le, te = cad.faces[0].evaluate([[0.0, cad.faces[0].uv_bounds[2]], [1.0, cad.faces[0].uv_bounds[2]]])
    centre = le + 0.25 * (te - le)
    res = ad.adapt(parse_deformations({"deform": [{"kind": "rotate", "component": "wing", "axis": [0, 1, 0],
                                                   "angle_deg": 2.0, "center": centre.tolist()}]}))
    assert_valid(res.report, cad)


def test_onera_m6_bump_at_the_root_on_the_symmetry_plane(onera_wing, nurbs_adapter):
    cad, ad = onera_wing, nurbs_adapter(onera_wing, **ONERA_MESH)
    res = ad.adapt(parse_deformations({"deform": [{"kind": "bump", "faces": [3], "amplitude": 0.03,
                                                   "direction": [0, 0, 1], "chord_axis": [1, 0, 0],
                                                   "profile": "sine", "taper_axis": [0, 1, 0]}]}))
    assert_valid(res.report, cad)
    assert res.report["intersection"]["n_vertices"] >= 20      # face 3's root on the plane
    on_plane = (res.surface.association.cad_face2 == 1) | (res.surface.association.cad_face == 1)
    assert np.abs(res.points[on_plane, 1]).max() <= 1e-9 * cad.size      # still in the plane


def test_newton_converges_quadratically(f6):
    cad, m, ad = f6
    dcad = deform_cad(cad, bump(cad))
    idx = ad.setup.junction.vertices[np.isin(m.grid.association.cad_face[ad.setup.junction.vertices], [0]) & (m.grid.association.cad_face2[ad.setup.junction.vertices] == 8)]
    sol = solve_pairs(dcad, m.grid.association.cad_face[idx], m.grid.association.cad_uv[idx], m.grid.association.cad_face2[idx], m.grid.association.cad_uv2[idx],
                      tol=1e-15 * cad.size, max_iter=10)
    h = np.array(sol.history) / cad.size
    h = h[h > 1e-14]
    assert len(h) >= 3
    # e_{k+1} <= C e_k^2 with a modest C: quadratic, not linear, convergence.
    ratios = h[1:] / h[:-1] ** 2
    assert np.all(ratios[1:] < 1e3), h
    assert h[-1] < 1e-3 * h[-2]


def test_smoothing_keeps_a_grid_whose_boundary_did_not_move(f6):
    cad, m, ad = f6
    for f, sm in ad.smoothing.smoothers.items():
        idx = sm.vertices
        uv = np.where((m.grid.association.cad_face[idx] == f)[:, None], m.grid.association.cad_uv[idx], m.grid.association.cad_uv2[idx])
        fixed = ~sm.free
        d = sm.displace(uv[fixed], np.zeros((fixed.sum(), 2)), np.ones(fixed.sum(), bool), uv[sm.free])
        assert np.abs(d).max(initial=0.0) == 0.0


def test_smoothing_reproduces_an_affine_motion(f6):
    cad, m, ad = f6
    sm = ad.smoothing.smoothers[8]
    idx = sm.vertices
    uv = np.where((m.grid.association.cad_face[idx] == 8)[:, None], m.grid.association.cad_uv[idx], m.grid.association.cad_uv2[idx])
    A = np.array([[1e-3, 2e-3], [-1e-3, 5e-4]])
    fixed = ~sm.free
    d = sm.displace(uv[fixed], uv[fixed] @ A, np.ones(fixed.sum(), bool), uv[sm.free])
    np.testing.assert_allclose(d, uv[sm.free] @ A, atol=1e-12)


def test_a_lifted_off_wing_is_invalid(f6):
    cad, m, ad = f6
    res = ad.adapt(parse_deformations({"deform": [{"kind": "translate", "component": "wing", "vector": [0, 0, 300.0]}]}))
    assert not res.report["valid"]
    assert any("no longer meet" in r for r in res.report["reasons"])


def test_repeated_deformations_reuse_the_adapter(f6):
    cad, m, ad = f6
    a = paper_bump_amplitude(cad)
    reports = [ad.adapt(bump(cad, amplitude=s * a)).report for s in np.linspace(0.1, 1.0, 4)]
    assert all(r["valid"] for r in reports)
    assert reports[0]["cad_deviation"]["max"] <= 1e-9 * cad.size


def test_occt_intersection_fallback_recovers_lost_vertices(f6):
    """Vertices whose (u, v) ended far along the curve (as after a large
    motion) are put back on the intersection by OCCT's GeomAPI_IntSS."""
    cad, m, ad = f6
    dcad = deform_cad(cad, bump(cad))
    from cadadapt.adaptation.intersection import occt_fallback
    from cadadapt.adaptation.slots import evaluate_slot

    faces = m.grid.association.faces
    j = ad.setup.junction.vertices
    idx = j[(faces[j, 0] == 0) & (faces[j, 1] == 8)]
    uv = np.array(m.grid.association.uv)
    uv[idx, 1] += [0.05, 0.05]                  # the fuselage pair far off the new curve
    tol = 1e-10 * cad.size
    placed = occt_fallback(ad.setup, dcad, idx, uv, tol)
    assert placed == len(idx)
    r = np.linalg.norm(evaluate_slot(dcad, faces, uv, 0, idx) - evaluate_slot(dcad, faces, uv, 1, idx), axis=1)
    assert r.max() <= tol


def test_deformed_cad_with_a_moved_intersection_is_written_retrimmed(f6, tmp_path):
    # The paper's bump moves the wing's root along the fuselage: the
    # intersection is re-computed in the written file (test_cad_out: areas,
    # the junction on both deformed surfaces).
    from OCP.BRepCheck import BRepCheck_Analyzer

    cad, m, ad = f6
    res = ad.adapt(bump(cad))
    assert res.valid and res.cad.open_edges()
    out = tmp_path / "deformed.step"
    res.cad.save_step(out)
    back = ca.load_cad(out)
    assert back.n_faces == cad.n_faces and BRepCheck_Analyzer(back._shape).IsValid()
    uv = res.cad.face_samples(0)[:40]
    assert np.abs(back.faces[0].evaluate(uv) - res.cad.faces[0].evaluate(uv)).max() <= 1e-9 * cad.size


def test_the_fuselage_grid_moves_no_more_than_the_junction(f6):
    # A maximum principle: the springs (a discrete harmonic map) and the
    # affine part carried with them move no free vertex farther, in (u, v),
    # than the intersection that drives it. (Without the cap on the affine
    # part, the far fuselage grid was pushed against the patch edge.)
    cad, m, ad = f6
    res = ad.adapt(bump(cad))
    fus = cad.components["fuselage"]
    free = np.isin(m.grid.association.cad_face, fus) & (m.grid.association.cad_face2 < 0)
    junction = ad.setup.junction.vertices[np.isin(m.grid.association.cad_face2[ad.setup.junction.vertices], fus) | np.isin(m.grid.association.cad_face[ad.setup.junction.vertices], fus)]
    on_fus = lambda uv, uv2, idx: np.where(np.isin(m.grid.association.cad_face[idx], fus)[:, None], uv[idx], uv2[idx])  # noqa: E731
    d_free = np.linalg.norm(res.surface.association.cad_uv[free] - m.grid.association.cad_uv[free], axis=1)
    d_junction = np.linalg.norm(on_fus(res.surface.association.cad_uv, res.surface.association.cad_uv2, junction) - on_fus(m.grid.association.cad_uv, m.grid.association.cad_uv2, junction),
                                axis=1)
    assert d_free.max() <= 1.05 * d_junction.max()
    q = res.report["quality"]
    assert q["after"]["p01_min_angle_deg"] >= 0.95 * q["before"]["p01_min_angle_deg"]


def test_pair_order_of_intersection_vertices_does_not_matter(f6):
    # Other tools' grids (and point inversion) may list an intersection
    # vertex's two faces in either order along one chain; interpolating the
    # (u, v) of different faces when re-spacing the chain folded cells.
    cad, m, ad = f6
    ref = ad.adapt(bump(cad))
    f, uv, f2, uv2 = m.grid.association.cad_face.copy(), m.grid.association.cad_uv.copy(), m.grid.association.cad_face2.copy(), m.grid.association.cad_uv2.copy()
    swap = ad.setup.junction.vertices[::2]
    f[swap], f2[swap] = m.grid.association.cad_face2[swap], m.grid.association.cad_face[swap]
    uv[swap], uv2[swap] = m.grid.association.cad_uv2[swap], m.grid.association.cad_uv[swap]
    res = Adapter.from_arrays(cad, m.grid.points, m.grid.triangles, f, uv, f2, uv2).adapt(bump(cad))
    assert_valid(res.report, cad)
    assert np.abs(res.points - ref.points).max() <= 1e-9 * cad.size


def test_in_order_drops_a_vertex_sent_back_along_the_chain():
    from cadadapt.adaptation.intersection import _in_order

    p0 = np.c_[np.arange(10.0), np.zeros(10), np.zeros(10)]
    p = p0 + [0.0, 0.0, 1.0]                         # the chain moved up by 1 ...
    p[4, 0] = 1.5                                    # ... and vertex 4 went back past 2 and 3
    keep = _in_order(p, p0)
    assert 4 not in keep and keep[0] == 0 and keep[-1] == 9
    assert np.all(np.diff(p[keep, 0]) > 0)
    assert list(_in_order(p0 + 1.0, p0)) == list(range(10))


@pytest.mark.slow
def test_rotation_on_a_wall_grid_from_another_mesher(cad_model):
    # The wall of a gmsh volume grid (its own triangles, associated by point
    # inversion). Under a 2-degree rotation, the alternating scheme slid the
    # trailing-edge corners along the curve, to the other end of the face
    # (and both ends of the 0.5 mm trailing-edge chain to one point): cells
    # folded by both methods. Those vertices now take the direct Newton.
    import sys

    from cadadapt.grid.mesh import mesh_volume

    sys.path.insert(0, str(STEP_MODELS.parent / "benchmarks"))
    from _cases import f6_cases

    model = STEP_MODELS / "f6_wingbody_coarse.step"
    _, wall, _ = mesh_volume(model, body_size=12.0, far_size=120.0, grading=200.0, threads=1).to_pyvista(False)
    cad = cad_model(model)
    wall = ca.associate(wall, cad)
    rotate = list(f6_cases(cad).values())[2]
    for method in ("nurbs", "rbf"):
        res = ca.adapt(wall, cad, rotate, method=method)
        assert_valid(res.report, cad)
        moved = np.linalg.norm(res.grid.points - wall.points, axis=1)
        assert moved.max() <= 0.05 * cad.size                 # 2 degrees: nothing travels along the chord
