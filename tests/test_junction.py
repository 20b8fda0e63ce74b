"""The moving junction under real motions (issue 12): corners on three faces,
seams sliding with them, folded faces refused, the envelope of motions.

Every result reported valid here is checked again without the report's own
code (``benchmarks/_cases.independent_check``: OCCT's projection of the
vertices onto their deformed faces, or OCCT's own evaluation at their (u, v);
no reversed cell; no fixed vertex inside the moved component).
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from cadadapt.adaptation.check import check_surface, folded_faces
from cadadapt.adaptation.deform import deform_cad, parse_deformations
from cadadapt.adaptation.nurbs import Adapter
from cadadapt.adaptation.rbf_method import RBFAdapter

from conftest import REPO
from test_adapt import F6, F6_VERTICES

sys.path.insert(0, str(REPO / "benchmarks"))
from _cases import envelope_cases, independent_check, root_section  # noqa: E402


def translate(vector):
    return parse_deformations({"deform": [{"kind": "translate", "component": "wing", "vector": list(vector)}]})


@pytest.fixture
def f6(cad_model, surface_mesh, nurbs_adapter):
    cad = cad_model(F6)
    return cad, surface_mesh(cad, F6_VERTICES), nurbs_adapter(cad, F6_VERTICES)


# ---------------------------------------------------------------------------
# Corners: where the wing's leading- and trailing-edge seams meet the fuselage
# ---------------------------------------------------------------------------

def test_mesh_gives_the_corners_their_three_faces(f6):
    cad, m, ad = f6
    faces = m.grid.association.faces
    corners = [tuple(sorted(f)) for f in faces[(faces >= 0).sum(axis=1) == 3].tolist()]
    # The wing root's leading edge (0, 1) and trailing-edge closure (4) on the fuselage patch 8.
    assert {(0, 1, 8), (0, 4, 8), (1, 4, 8)} <= set(corners)
    assert {(0, 1, 8), (0, 4, 8), (1, 4, 8)} <= {tuple(sorted(f)) for f in faces[ad.setup.junction.corners].tolist()}


@pytest.mark.parametrize("vector", [[0.0, -12.0, 0.0], [0.0, 0.0, 10.0], [-8.0, -8.0, 4.0]],
                         ids=["into the fuselage", "up", "forward-in-up"])
def test_corners_stay_on_all_three_faces_as_the_wing_moves(f6, vector):
    cad, m, ad = f6
    res = ad.adapt(translate(vector))
    assert res.valid, res.report["reasons"]
    assert independent_check(cad, res) == []
    faces, uv = res.surface.association.faces, res.surface.association.uv
    corners = ad.setup.junction.corners
    for c in corners:
        for f, fuv in zip(faces[c], uv[c]):
            d = np.linalg.norm(res.cad.faces[f].evaluate_occt(fuv[None]) - res.points[c])
            assert d <= 1e-10 * cad.size, (c, f)
    # The wing moved, and its corners with it, onto the (fixed) fuselage.
    moved = np.linalg.norm(res.points[corners] - m.grid.points[corners], axis=1)
    assert moved.max() > 1.0


def test_a_grid_without_third_faces_gets_its_corners_back(f6):
    cad, m, _ = f6
    a = m.grid.association
    # What an older tool writes: two faces per vertex, a corner on two wing faces.
    two = m.grid.from_arrays(m.grid.points, m.grid.triangles, a.cad_face, a.cad_uv, a.cad_face2, a.cad_uv2)
    ad = Adapter(cad, two)
    assert ad.setup.n_corners_completed >= 3
    assert set(ad.setup.junction.corners.tolist()) >= set(np.flatnonzero(a.n_faces == 3).tolist()) & set(
        ad.setup.junction.vertices.tolist())
    res = ad.adapt(translate([0.0, -12.0, 0.0]))
    assert res.valid, res.report["reasons"]
    assert independent_check(cad, res) == []


# ---------------------------------------------------------------------------
# Faces folded by a deformation; fixed vertices the moved component covers
# ---------------------------------------------------------------------------

def test_a_deformation_that_folds_a_face_is_refused_naming_it(f6):
    cad, m, ad = f6
    # A linear bump lifts the trailing edge's last free row while the row on
    # the trailing-edge closure is held: the surface hooks back there.
    folds = parse_deformations({"deform": [{"kind": "bump", "faces": [1], "amplitude": 5.0, "direction": [0, 0, 1],
                                            "chord_axis": [1, 0, 0], "profile": "linear", "taper_axis": [0, 1, 0]}]})
    assert [f for f, _ in folded_faces(cad, deform_cad(cad, folds))] == [1]
    res = ad.adapt(folds)
    assert not res.valid
    assert any("folds face 1" in r for r in res.report["reasons"])
    # The sine profile leaves the trailing edge's rows together: no fold.
    sine = parse_deformations({"deform": [{"kind": "bump", "faces": [1], "amplitude": 5.0, "direction": [0, 0, 1],
                                           "chord_axis": [1, 0, 0], "profile": "sine", "taper_axis": [0, 1, 0]}]})
    assert folded_faces(cad, deform_cad(cad, sine)) == []


def test_a_fuselage_vertex_under_the_wing_is_counted_covered(f6):
    cad, m, ad = f6
    res = ad.adapt(translate([0.0, 0.0, 5.0]))
    assert res.valid and res.report["n_covered"] == 0
    # Put a free vertex of fuselage patch 8 under the wing root: inside the
    # loop the junction draws on the patch (upper, lower, trailing-edge chains).
    from cadadapt.adaptation.intersection import junction_loops
    from cadadapt.grid.carrier import uv_on_face

    s = ad.setup
    faces = s.grid.association.faces
    uv = np.array(res.surface.association.uv)
    (loop,) = junction_loops(s.junction, 8, set(cad.components["wing"]), s.grid.edges)
    centre = uv_on_face(faces, uv, 8, loop).mean(axis=0)          # inside the root's airfoil-shaped footprint
    free = np.flatnonzero((faces[:, 0] == 8) & ((faces >= 0).sum(axis=1) == 1))
    k = free[np.argmin(np.linalg.norm(uv[free, 0] - centre, axis=1))]
    uv[k, 0] = centre
    points = np.array(res.points)
    points[k] = res.cad.faces[8].evaluate(centre[None])[0]
    check = check_surface(s, res.cad, points, uv, res.report["intersection"], np.zeros(0, int),
                          s.moving(res.cad.deformed_faces))
    assert check.n_covered == 1
    assert any("covered" in r for r in check.reasons)


# ---------------------------------------------------------------------------
# The envelope: seeded random motions, both methods
# ---------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("method", ["nurbs", "rbf"])
def test_envelope_of_motions_on_the_coarse_model(f6, method):
    """Seeded cases of the envelope (3 a kind here; benchmarks/bench_envelope.py
    runs 15): translations up to 10 % of the root chord in any direction,
    rotations up to 5 degrees about any axis through the root, root bumps up
    to 10 % of the chord, FFD lattices up to 5 %: every case valid, and valid
    in fact."""
    cad, m, nurbs = f6
    ad = nurbs if method == "nurbs" else RBFAdapter(cad, m.grid)
    cases = envelope_cases(cad, np.random.default_rng(2026), 3)
    failed = []
    for kind, magnitude, defs in cases:
        res = ad.adapt(defs)
        problems = list(res.report["reasons"]) if not res.valid else independent_check(cad, res, sample=300)
        if problems:
            failed.append((kind, round(magnitude, 2), problems[0]))
    assert failed == []


@pytest.mark.slow
def test_envelope_on_the_fine_model(cad_model, surface_mesh):
    cad = cad_model("f6_wingbody.step")
    m = surface_mesh(cad, 8000)
    ad = Adapter(cad, m.grid)
    le, te, chord = root_section(cad)
    failed = []
    for kind, magnitude, defs in envelope_cases(cad, np.random.default_rng(7), 2):
        res = ad.adapt(defs)
        problems = list(res.report["reasons"]) if not res.valid else independent_check(cad, res, sample=300)
        if problems:
            failed.append((kind, round(magnitude, 2), problems[0]))
    assert failed == []


def test_rbf_moves_the_neighbours_of_a_sliding_seam(f6):
    """The wing's trailing- and leading-edge seams slide along themselves
    with the junction's corners, to their far ends (a rotation through the
    root: mm at the root, less towards the tip). The RBF method moves the
    seams' single-face neighbours with them: one whose seam vertex slid by
    more than a quarter of the edge between them is moved off the place
    its (u, v) give it on the deformed wing by at least a tenth of that
    slide (held there, the cells between them fold once the slide is about
    a cell long: seen on the fine model, a 3.7-degree rotation)."""
    from cadadapt.adaptation.slots import positions

    cad, m, _ = f6
    kind, _, defs = envelope_cases(cad, np.random.default_rng(2026), 3)[3]
    assert kind == "rotate"
    ad = RBFAdapter(cad, m.grid)
    res = ad.adapt(defs)
    assert res.valid, res.report["reasons"]
    assert independent_check(cad, res, sample=300) == []
    g, s = m.grid, ad.setup
    carried = positions(res.cad, g.association.faces, g.association.uv) + s.offsets(res.cad)
    rel = np.linalg.norm(res.points - carried, axis=1)
    n_faces = g.association.n_faces
    seam = (n_faces == 2) & ~np.isin(np.arange(g.n_vertices), s.junction.vertices)
    e = np.r_[g.edges, g.edges[:, ::-1]]
    e = e[seam[e[:, 0]] & (n_faces[e[:, 1]] == 1)]
    e = e[rel[e[:, 0]] > 0.25 * np.linalg.norm(g.points[e[:, 0]] - g.points[e[:, 1]], axis=1)]
    assert len(e) >= 10                                   # the seams did slide, by more than cells' quarters
    assert (rel[e[:, 1]] >= 0.1 * rel[e[:, 0]]).all()


@pytest.mark.slow
def test_rbf_rotations_on_the_fine_model(cad_model, surface_mesh):
    """The envelope's rotations by RBF at 20,000 vertices (cells of 3-5 mm
    at the trailing edge, which its seam's slide outgrew)."""
    cad = cad_model("f6_wingbody.step")
    m = surface_mesh(cad, 20000)
    ad = RBFAdapter(cad, m.grid)
    failed = []
    for kind, magnitude, defs in envelope_cases(cad, np.random.default_rng(12), 5):
        if kind != "rotate":
            continue
        res = ad.adapt(defs)
        problems = list(res.report["reasons"]) if not res.valid else independent_check(cad, res, sample=300)
        if problems:
            failed.append((kind, round(magnitude, 2), problems[0]))
    assert failed == []


# ---------------------------------------------------------------------------
# Degenerate points and self-crossing junctions
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("perturbation", [1e-6, 1e-4, 1e-2])
def test_newton_converges_at_a_pole_of_a_surface(cad_model, perturbation):
    """A corner at a sphere's pole (where Su vanishes, the Jacobian loses
    rank): the hemisphere-cylinder's quarter sphere on its two planes. The
    Newton on its three faces, and on the sphere and one plane, reaches the
    point from perturbed parameters."""
    from cadadapt.cad.pairs import solve_points

    cad = cad_model("hemisph-cyl.stp")
    k = cad.corner_faces.index((0, 1, 2))
    pole = cad.corner_points[k]
    uv0 = np.array([[cad.faces[f].project_occt(pole[None])[1][0] for f in (0, 1, 2)]])
    rng = np.random.default_rng(5)
    start = uv0 + rng.normal(size=uv0.shape) * perturbation * np.array([[[1.0], [100.0], [100.0]]])
    sol = solve_points(cad, np.array([[0, 1, 2]]), start, tol=1e-14 * cad.size, max_iter=50)
    assert sol.residual[0] <= 1e-12 * cad.size
    assert np.linalg.norm(sol.points[0] - pole) <= 1e-12 * cad.size
    pair = solve_points(cad, np.array([[0, 1]]), start[:, :2], tol=1e-14 * cad.size, max_iter=50)
    assert pair.residual[0] <= 1e-12 * cad.size


def test_a_junction_that_crosses_itself_is_refused():
    from cadadapt.adaptation.check import _self_crossing

    th = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    loop = np.c_[np.cos(th), np.sin(th)]
    assert not _self_crossing(loop)
    twisted = loop.copy()
    twisted[[5, 15]] = twisted[[15, 5]]                      # two vertices swapped along the loop
    assert _self_crossing(twisted)


# ---------------------------------------------------------------------------
# A wing fused into its fuselage (one solid; the wing root a hole in the
# fuselage's closed loft, across its seam)
# ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fused(tmp_path_factory):
    import cadquery as cq

    from test_components import _naca_wire

    fus = (cq.Workplane("YZ").circle(0.3).workplane(offset=2.0).circle(1.0).workplane(offset=6.0).circle(1.0)
           .workplane(offset=2.0).circle(0.4).loft(ruled=False))
    root = _naca_wire(cq.Workplane("XZ"), 3.0, 0.12, 3.0, -0.2)
    wing = _naca_wire(root.workplane(offset=-5.0), 1.2, 0.10, 4.5, 0.1).loft(ruled=False)
    path = tmp_path_factory.mktemp("fused") / "fused.step"
    cq.exporters.export(fus.union(wing), str(path))
    from cadadapt import load_cad

    return load_cad(path)


@pytest.mark.parametrize("method", ["nurbs", "rbf"])
def test_root_bumps_on_a_wing_fused_into_its_fuselage(fused, surface_mesh, method):
    cad = fused
    m = surface_mesh(cad, 4000)
    ad = Adapter(cad, m.grid) if method == "nurbs" else RBFAdapter(cad, m.grid)
    assert len(ad.setup.junction.corners) == 2                  # the root's leading and trailing edge
    # Zero deformation is the identity, across the loft's seam too.
    wing = [f for f in range(cad.n_faces) if cad.faces[f].surface_type != "plane" and cad.faces[f].bbox[1, 1] > 4.9]
    for face in wing:
        for a in (0.0, 0.01, 0.03):
            res = ad.adapt(parse_deformations({"deform": [{"kind": "bump", "faces": [face], "amplitude": a,
                                                           "direction": [0, 0, 1], "chord_axis": [1, 0, 0],
                                                           "profile": "sine", "taper_axis": [0, 1, 0]}]}))
            assert res.valid, (face, a, res.report["reasons"])
            assert independent_check(cad, res) == [], (face, a)
            if a == 0.0:
                assert np.abs(res.points - m.grid.points).max() <= 1e-12 * cad.size
