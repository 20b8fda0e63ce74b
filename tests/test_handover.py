"""Crossing patches (issue 12, point 2): a wing moved aft carries its
trailing edge across the seam of a fuselage split in two faces; the junction
and the fuselage grid are handed over to the aft face."""

import sys
from pathlib import Path

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.adaptation.deform import parse_deformations
from cadadapt.adaptation.handover import glued_neighbours

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _cases import independent_check  # noqa: E402

SPLIT_X = 6.1          # just aft of the root's trailing edge on the fuselage (x = 5.94)
CHORD = 3.0


@pytest.fixture(scope="module")
def split_body(tmp_path_factory):
    """A cylindrical fuselage (radius 1, x from 0 to 10) in two faces split
    at x = SPLIT_X, and a lofted NACA wing (root chord 3 from x = 3) fused
    into it, as STEP."""
    import cadquery as cq

    from test_components import _naca_wire

    front = cq.Workplane("YZ").circle(1.0).extrude(SPLIT_X)
    aft = cq.Workplane("YZ").workplane(offset=SPLIT_X).circle(1.0).extrude(10.0 - SPLIT_X)
    root = _naca_wire(cq.Workplane("XZ"), CHORD, 0.12, 3.0, -0.2)
    wing = _naca_wire(root.workplane(offset=-5.0), 1.2, 0.10, 4.5, 0.1).loft(ruled=False)
    body = front.union(aft, clean=False).union(wing, clean=False)     # clean=False keeps the split
    path = tmp_path_factory.mktemp("split_body") / "split_body.step"
    cq.exporters.export(body, str(path))
    return ca.load_cad(path)


@pytest.fixture(scope="module")
def adapter(split_body, surface_mesh):
    return ca.Adapter(split_body, surface_mesh(split_body, 4000).grid)


def _fuselage_faces(cad):
    return sorted(f for f in range(cad.n_faces) if cad.faces[f].surface_type == "cylinder")


def _translate(dx):
    return parse_deformations({"deform": [{"kind": "translate", "component": "body1", "vector": [dx, 0, 0]}]})


def test_the_split_is_a_seam_whose_faces_are_glued(split_body):
    front, aft = _fuselage_faces(split_body)
    (edge,) = [e for e in split_body.shared_edges if set(e.faces) == {front, aft}]
    assert edge.kind == "seam"
    assert glued_neighbours(split_body, front) == [aft] and glued_neighbours(split_body, aft) == [front]
    # The caps are seams too, but folded: they stay a boundary of the smoothing.
    assert all(split_body.faces[g].surface_type == "cylinder" for g in glued_neighbours(split_body, front))


def test_a_translation_that_stays_on_its_patch_is_untouched_by_the_hand_over(adapter):
    res = adapter.adapt(_translate(0.03 * CHORD))
    assert res.valid, res.report["reasons"]
    assert res.report["intersection"]["n_handed_over"] == 0
    assert np.array_equal(res.surface.association.faces, adapter.grid.association.faces)


def test_a_junction_moved_across_the_seam_is_handed_to_the_next_patch(split_body, adapter):
    cad = split_body
    front, aft = _fuselage_faces(cad)
    res = adapter.adapt(_translate(0.10 * CHORD))            # the trailing edge to x = 6.24, past the split
    r = res.report
    assert r["valid"], r["reasons"]
    assert r["quality"]["n_inverted"] == 0 and r["n_covered"] == 0 and r["n_outside_face"] == 0
    assert r["intersection"]["n_handed_over"] >= 1
    # The tangent replay follows the input's faces: a hand-over is a kink.
    assert r["derivatives"]["differentiable"] is False
    assert any("handed" in m for m in r["derivatives"]["reasons"])
    faces = res.surface.association.faces
    j = adapter.setup.junction.vertices
    # The trailing-edge corner now lies on the aft patch and the two wing faces.
    te = j[np.argmax(res.points[j, 0])]
    assert res.points[te, 0] > SPLIT_X and aft in faces[te] and front not in faces[te]
    # Every vertex on its (new) face, inside its trimmed face, to 1e-10 L.
    L = cad.size
    for f in (front, aft):
        sel = np.flatnonzero(np.any(faces == f, axis=1) & ((faces >= 0).sum(axis=1) == 1))
        uv = res.surface.association.uv[sel, 0]
        assert np.abs(res.cad.faces[f].evaluate(uv) - res.points[sel]).max() <= 1e-10 * L
        d, _ = res.cad.faces[f].project_occt(res.points[sel])
        assert d.max() <= 1e-10 * L
    ahead = np.flatnonzero((faces[:, 0] == front) & ((faces >= 0).sum(axis=1) == 1))
    behind = np.flatnonzero((faces[:, 0] == aft) & ((faces >= 0).sum(axis=1) == 1))
    assert res.points[ahead, 0].max() <= SPLIT_X + 1e-10 * L and res.points[behind, 0].min() >= SPLIT_X - 1e-10 * L
    assert independent_check(cad, res, sample=None) == []
    # The result's association carries the new faces, and reads back.
    again = ca.Adapter(res.cad, res.surface)
    assert np.array_equal(again.grid.association.faces[:, 0], faces[:, 0])


def test_the_wing_moved_across_the_seam_moves_rigidly_with_its_seams(split_body, adapter):
    # A translation along the fuselage's axis: the intersection translates
    # with the wing, so every vertex on a wing face (its junction, the
    # corner handed to the aft patch, the trailing-edge seam beside it)
    # moves by exactly the vector and keeps its (u, v) on the wing. The
    # trailing-edge seam was re-spaced from the corner's solve that stopped
    # at the front patch's bound, before the hand-over moved the corner:
    # its vertices slid up to 5 % of the chord along the edge, past each
    # other on some meshes (2 inverted cells).
    vec = np.array([0.10 * CHORD, 0.0, 0.0])
    res = adapter.adapt(_translate(vec[0]))
    assert res.report["intersection"]["n_handed_over"] >= 1
    s = adapter.setup
    f0, uv0 = s.grid.association.faces, s.grid.association.uv
    f1, uv1 = res.surface.association.faces, res.surface.association.uv
    wing = [f for f in range(split_body.n_faces) if s.face_component[f] == "body1"]
    on = np.isin(f0, wing) & (f1 == f0)
    assert on.any() and np.abs(uv1 - uv0)[on].max() <= 1e-12
    rows = np.isin(f0, wing).any(axis=1)
    assert np.abs(res.points[rows] - s.grid.points[rows] - vec).max() <= 1e-10 * split_body.size


@pytest.mark.slow
@pytest.mark.parametrize("vertices, edge_factor", [(3000, 0.35), (3500, 0.3), (4000, 0.4), (4500, 0.35),
                                                   (5000, 0.35)])
def test_crossing_the_seam_is_valid_on_every_mesh(split_body, vertices, edge_factor):
    # The hand-over must not depend on the mesh: translations of 7 % and
    # 10 % of the chord (the trailing edge just before, and past, the
    # split) valid on grids of several sizes and edge spacings, and valid
    # in fact (OCCT's independent check). Before: 1 of 12 grids gave a
    # valid 10 % translation (2 inverted cells on 6, a vertex on the far
    # side of the fuselage counted as covered on 5).
    from cadadapt.grid.mesh import mesh_surface

    ad = ca.Adapter(split_body, mesh_surface(split_body, vertices=vertices, edge_factor=edge_factor).grid)
    for frac in (0.07, 0.10):
        res = ad.adapt(_translate(frac * CHORD))
        r = res.report
        assert r["valid"], (frac, r["reasons"])
        assert r["quality"]["n_inverted"] == 0 and r["n_covered"] == 0 and r["n_outside_face"] == 0
        assert r["intersection"]["n_handed_over"] >= 1
        assert independent_check(split_body, res, sample=None) == [], frac


def test_a_motion_too_large_for_the_grid_is_refused_not_reported_valid(split_body, adapter):
    res = adapter.adapt(_translate(0.15 * CHORD))
    problems = independent_check(split_body, res, sample=None)
    assert res.valid == (problems == []), (res.report["reasons"], problems)


def test_the_rbf_method_at_a_patch_crossing_is_refused_or_valid_in_fact(split_body, surface_mesh):
    # The RBF method has no hand-over: it re-projects on the input's faces.
    # Across the split its report must still agree with OCCT's independent
    # check (refused, or valid in fact), never valid and wrong.
    ad = ca.RBFAdapter(split_body, surface_mesh(split_body, 4000).grid)
    res = ad.adapt(_translate(0.10 * CHORD))
    problems = independent_check(split_body, res, sample=None)
    assert res.valid == (problems == []), (res.report["reasons"], problems)
