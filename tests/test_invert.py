"""Point inversion: strip the mesher's association, find it again."""

from __future__ import annotations

import numpy as np
import pytest

from cadadapt.errors import NotOnCadError, UserInputError
from cadadapt.adaptation.associate import SeedTree, invert_points, project_to_face

from conftest import STEP_MODELS

CASES = [
    pytest.param(str(STEP_MODELS / "f6_wingbody_coarse.step"), 4000, id="f6-coarse-step"),
    pytest.param(str(STEP_MODELS / "f6_wingbody_coarse.igs"), 3000, id="f6-coarse-iges"),
    pytest.param("onera-m6-sharp-te.stp", 5000, id="onera-m6-step"),
    pytest.param("hemisph-cyl.stp", 2000, id="hemisphere-cylinder"),   # sphere poles, analytic faces
    # Surfaces of revolution; the file is in inches, read in mm here as it
    # was before models kept their file's units (the inch model's grid is
    # the case below).
    pytest.param("fuse_solidworks.igs:mm", 2000, id="fuselage-iges"),
]

#: The same fuselage in its own units (inches): gmsh puts vertices on the
#: nose's edge next to its pole, where u degenerates; they must get both faces.
INCH_FUSELAGE = pytest.param("fuse_solidworks.igs", 2000, id="fuselage-iges-inch")


@pytest.fixture
def case(cad_model, surface_mesh):
    """``case(name, n)``: (cad, its surface mesh at ``n`` vertices), from the
    session caches (test_mesh asks for the same grids); ``name:units``
    reads the file in those units."""
    def get(name, n):
        name, _, units = name.partition(":")
        cad = cad_model(name, units=units or None)
        return cad, surface_mesh(cad, n)

    return get


def right_face(inv, m, cad=None):
    """The found face is one the vertex lies on: one of the mesher's two, or
    (at a corner of three faces, where the mesher keeps two) a face the
    clean vertex lies on to 1e-9 L."""
    ok = ((inv.cad_face == m.grid.association.cad_face) | (inv.cad_face == m.grid.association.cad_face2)
          | ((inv.cad_face2 >= 0) & ((inv.cad_face2 == m.grid.association.cad_face) | (inv.cad_face2 == m.grid.association.cad_face2))))
    if cad is not None:
        for f in np.unique(inv.cad_face[~ok & (inv.cad_face >= 0)]):
            sel = np.flatnonzero(~ok & (inv.cad_face == f))
            _, d = project_to_face(cad.faces[f], m.grid.points[sel], inv.cad_uv[sel])
            ok[sel] = d <= 1e-9 * cad.size
    return ok


def max_deviation(cad, inv, points):
    worst = 0.0
    for faces, uvs in ((inv.cad_face, inv.cad_uv), (inv.cad_face2, inv.cad_uv2)):
        for f in np.unique(faces[faces >= 0]):
            sel = faces == f
            worst = max(worst, float(np.linalg.norm(cad.faces[f].evaluate(uvs[sel]) - points[sel], axis=1).max()))
    return worst


@pytest.mark.slow
@pytest.mark.parametrize("name,n", CASES + [INCH_FUSELAGE])
def test_strip_and_reassociate(case, name, n):
    cad, m = case(name, n)
    inv = invert_points(cad, m.grid.points)
    assert inv.stats["n_off_cad"] == 0
    assert right_face(inv, m, cad).mean() >= 0.999
    assert max_deviation(cad, inv, m.grid.points) <= 1e-9 * cad.size
    two = m.grid.association.cad_face2 >= 0
    got_both = (inv.cad_face2 >= 0) & (right_face(inv, m))
    assert got_both[two].mean() >= 0.99


@pytest.mark.parametrize("name,n", CASES[:3])
def test_points_with_noise_still_find_their_face(case, name, n):
    cad, m = case(name, n)
    rng = np.random.default_rng(11)
    noise = rng.normal(size=m.grid.points.shape)
    noise *= 1e-6 * cad.size / np.linalg.norm(noise, axis=1, keepdims=True)
    inv = invert_points(cad, m.grid.points + noise)
    assert inv.stats["n_off_cad"] == 0
    assert right_face(inv, m, cad).mean() >= 0.999
    # The distance to the face is at most the noise (1e-6 L); vertices put on
    # a seam point of both faces may be a little farther from it.
    assert np.mean(inv.distance <= 1.0001e-6 * cad.size) >= 0.99
    assert inv.distance.max() <= 1e-5 * cad.size


def test_control_polyhedron_seeds(case):
    cad, m = case(str(STEP_MODELS / "f6_wingbody_coarse.step"), 4000)
    inv = invert_points(cad, m.grid.points, seeds="polyhedron")
    assert right_face(inv, m).mean() >= 0.999
    with pytest.raises(ValueError, match="seeds"):
        invert_points(cad, m.grid.points[:10], seeds="guess")


def test_a_grid_far_from_the_cad_is_refused(case):
    cad, m = case(str(STEP_MODELS / "f6_wingbody_coarse.step"), 4000)
    with pytest.raises(NotOnCadError, match=r"of \d+ vertices .* farther than") as err:
        invert_points(cad, m.grid.points * 1.1)         # a grid of another size (units)
    assert isinstance(err.value, UserInputError)


def test_a_grid_partly_off_the_cad_is_reported(case):
    cad, m = case(str(STEP_MODELS / "f6_wingbody_coarse.step"), 4000)
    pts = m.grid.points.copy()
    off = np.arange(0, len(pts), 2000)[:2]                 # two vertices, well under the refusal threshold
    pts[off] += np.array([0.0, 0.0, 0.01 * cad.size])
    inv = invert_points(cad, pts)
    assert sorted(inv.off_cad.tolist()) == sorted(off.tolist())
    assert inv.stats["n_off_cad"] == 2 and inv.stats["off_cad_vertices"] == sorted(off.tolist())
    assert np.all(inv.cad_face[off] == -1) and np.all(np.isnan(inv.cad_uv[off]))


def test_projection_inverts_evaluation_on_non_unit_domains(cad_model, rng):
    # evaluate(invert(x)) = x, on faces whose (u, v) domains are not [0, 1]
    cad = cad_model("hemisph-cyl.stp")
    for face in cad.faces:
        u0, u1, v0, v1 = face.uv_bounds
        uv = np.c_[rng.uniform(u0, u1, 200), rng.uniform(v0, v1, 200)]
        x = face.evaluate(uv)
        seed = uv + rng.normal(0, 0.02, uv.shape) * [u1 - u0, v1 - v0]
        got, dist = project_to_face(face, x, seed)
        assert dist.max() <= 1e-12 * cad.size
        np.testing.assert_allclose(face.evaluate(got), x, atol=1e-12 * cad.size)


def test_seed_tree_is_reusable(case):
    cad, m = case(str(STEP_MODELS / "f6_wingbody_coarse.step"), 4000)
    tree = SeedTree.build(cad)
    a = invert_points(cad, m.grid.points, seed_tree=tree)
    b = invert_points(cad, m.grid.points, seed_tree=tree)
    np.testing.assert_array_equal(a.cad_face, b.cad_face)
    np.testing.assert_array_equal(a.cad_uv, b.cad_uv)


def test_seed_tree_of_a_model_is_built_once_and_equals_a_fresh_build(case):
    # SeedTree.of keeps the tree with the model: the same object for every
    # later call, the samples of a fresh build, and another model (a
    # deformed one) its own.
    import gc

    cad, _ = case(str(STEP_MODELS / "f6_wingbody_coarse.step"), 4000)
    tree = SeedTree.of(cad)
    assert SeedTree.of(cad) is tree
    fresh = SeedTree.build(cad)
    assert np.array_equal(tree.radius, fresh.radius) and np.array_equal(tree.boxes, fresh.boxes)
    assert all(np.array_equal(a, b) for a, b in zip(tree.uv, fresh.uv))
    from cadadapt.adaptation.deform import deform_cad
    from cadadapt.demo import paper_bump

    dcad = deform_cad(cad, paper_bump(cad)[0])
    other = SeedTree.of(dcad)
    assert other is not tree and not np.array_equal(other.boxes, tree.boxes)
    n = len(_seed_trees())
    del dcad, other
    gc.collect()
    assert len(_seed_trees()) == n - 1


def _seed_trees():
    from cadadapt.adaptation import associate

    return associate._SEED_TREES
