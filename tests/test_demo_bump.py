"""The bump the notebook and the demo place on a model's junction
(:func:`cadadapt.demo.junction_bump`): its direction comes from the geometry,
not from the file's face orientations."""

import numpy as np
import pytest

from cadadapt.demo import junction_bump, place_bump


def test_the_bump_points_out_of_the_wing_whatever_the_files_orientation(cad_model):
    # The ONERA M6's lower root face: the STEP file orients its normal into
    # the wing, the IGES file (unsewn faces) out of it; both bumps point
    # out of the wing (down: the face is the lower one).
    dirs = {}
    for name in ("onera-m6-sharp-te.stp", "onera-m6-sharp-te.igs"):
        cad = cad_model(name)
        b = junction_bump(cad)
        f = cad.faces[b.face]
        below = f.evaluate(cad.face_samples(b.face))[:, 2].mean() < 0.0
        assert (b.direction[2] < 0) == below, name
        dirs[name] = b.direction
    assert np.allclose(dirs["onera-m6-sharp-te.stp"], dirs["onera-m6-sharp-te.igs"], atol=1e-3)


@pytest.mark.parametrize("name", ["onera-m6-sharp-te.stp", "hemisph-cyl.stp"])
def test_a_bump_at_a_symmetry_plane_moves_along_it(cad_model, name):
    # A root lying on a fixed plane stays on it: the direction has no
    # component across the plane (one would lift the root off the plane).
    cad = cad_model(name)
    b = junction_bump(cad)
    for g in b.fixed_faces:
        f = cad.faces[g]
        if f.surface_type == "plane":
            n = f.normal(cad.face_samples(g)[:1])[0]
            assert abs(float(n @ b.direction)) <= 1e-12


def test_the_bundled_models_bump_is_the_wings_upward_bump(cad_model):
    cad = cad_model("f6_wingbody_coarse.step")
    bump, defs, record = place_bump(cad, 0.05)
    assert bump.component == "wing" and bump.direction[2] > 0.99
    assert record["realised_max"] >= 0.25 * record["requested_max"] > 0
