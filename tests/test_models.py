"""The bundled F6-like wing-body models (step_models/)."""

from __future__ import annotations

import numpy as np
import pytest

from cadadapt.cad import kernel, topology

MODELS = ["f6_wingbody.step", "f6_wingbody.igs", "f6_wingbody_coarse.step", "f6_wingbody_coarse.igs"]
ROLES = {0: "wing", 1: "wing", 2: "wing", 3: "wing", 4: "wing", 5: "wing", 6: "wing",
         7: "fuselage", 8: "fuselage", 9: "fuselage", 10: "symmetry"}


@pytest.mark.parametrize("name", MODELS)
def test_faces_and_types(cad_model, name):
    cad = cad_model(name)
    assert cad.n_faces == 11
    wing = [f for f in cad.faces if ROLES[f.index] == "wing"]
    assert len(wing) == 7 and all(f.surface_type == "bspline" for f in wing)
    assert cad.faces[8].surface_type == "bspline"           # the central fuselage: one NURBS patch
    sym = cad.faces[10]
    assert sym.surface_type == "plane"
    assert np.abs(sym.bbox[:, 1]).max() <= 1e-9 * cad.size    # the symmetry plane y = 0
    assert cad.bbox[0, 1] >= -1e-9 * cad.size                 # a half model, y >= 0


@pytest.mark.parametrize("name", MODELS)
def test_components_are_named(cad_model, name):
    # STEP: XCAF face names; IGES: the entity labels of the trimmed surfaces.
    cad = cad_model(name)
    assert cad.component_source == "file"
    assert cad.components == {"wing": list(range(7)), "fuselage": [7, 8, 9], "symmetry": [10]}
    assert cad.face_ids(component="wing") == list(range(7))


@pytest.mark.parametrize("name", [m for m in MODELS if m.endswith(".step")])
def test_valid_and_watertight(cad_model, name):
    cad = cad_model(name)
    assert kernel.is_valid(cad._shape)
    # Watertight: every face shares edges, and the faces form one closed solid.
    groups = topology.connected_groups(cad._shape, kernel.map_faces(cad._shape))
    assert groups == [list(range(11))]
    pairs = set(cad.shared_pairs)
    assert {(0, 8), (1, 8), (4, 8)} <= pairs                # wing root on the fuselage
    assert (0, 1) in pairs and (2, 3) in pairs               # leading edges


@pytest.mark.parametrize("name", MODELS)
def test_wing_surfaces_continue_inside_the_fuselage(cad_model, name, rng):
    """The inboard wing faces are trimmed along the intersection but their
    surfaces go on: this is what lets the intersection move."""
    cad = cad_model(name)
    fus = cad.faces[8]
    for k in (0, 1, 4):
        f = cad.faces[k]
        v_trim, v_surf = f.uv_bounds[2], f.surface_bounds[2]
        assert v_surf < v_trim - 0.1 * (f.surface_bounds[3] - v_surf)
        # Points of the untrimmed root lie inside the fuselage (radius 75 about x axis).
        uv = np.c_[rng.uniform(0.05, 0.95, 50), np.full(50, v_surf)]
        p = f.evaluate(uv)
        assert not f.contains(uv).any()
        assert np.all(np.hypot(p[:, 1], p[:, 2]) < 75.0)
    # And the fuselage's surface goes on under the wing (a hole in its trimming).
    assert len(fus._trim_loops()[0]) == 2


def test_fine_model_follows_the_f6_planform(cad_model):
    cad = cad_model("f6_wingbody.step")
    lo, hi = cad.bbox
    assert hi[0] - lo[0] == pytest.approx(1192, rel=1e-3)      # fuselage length, mm
    assert hi[1] == pytest.approx(585.6, rel=2e-3)             # half span, mm
