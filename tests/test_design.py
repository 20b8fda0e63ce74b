"""The design vector of a deformation spec (ca.design_vector, design_names, with_design)."""

from __future__ import annotations

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.adaptation.deform import format_deformations, parse_deformations
from cadadapt.errors import DeformationSpecError


def spec(rng):
    return parse_deformations({"deform": [
        {"kind": "bump", "faces": [0], "amplitude": 0.02, "direction": [0, 0, 1], "chord_axis": [1, 0, 0]},
        {"kind": "translate", "component": "wing", "vector": [1.0, -2.0, 3.0]},
        {"kind": "rotate", "component": "wing", "axis": [0, 1, 0], "angle_deg": 1.5, "center": [0, 0, 0]},
        {"kind": "poles", "faces": [2], "displacements": rng.normal(size=(2, 3, 3)).tolist()},
        {"kind": "ffd", "component": "wing", "box": [[0, 0, 0], [1, 1, 1]], "shape": [2, 2, 3],
         "displacements": rng.normal(size=(2, 2, 3, 3)).tolist()},
    ]})


def test_design_vector_lists_the_parameters_in_spec_order(rng):
    defs = spec(rng)
    x = ca.design_vector(defs)
    assert x.shape == (1 + 3 + 1 + 18 + 36,)
    assert x[0] == 0.02 and list(x[1:4]) == [1.0, -2.0, 3.0] and x[4] == 1.5
    np.testing.assert_array_equal(x[5:23], np.ravel(defs[3].params["displacements"]))
    np.testing.assert_array_equal(x[23:], np.ravel(defs[4].params["displacements"]))


def test_design_names_label_every_entry_once(rng):
    defs = spec(rng)
    names = ca.design_names(defs)
    assert len(names) == len(ca.design_vector(defs)) == len(set(names))
    assert names[:5] == ["deform[1].bump.amplitude", "deform[2].translate.vector.x", "deform[2].translate.vector.y",
                         "deform[2].translate.vector.z", "deform[3].rotate.angle_deg"]
    assert names[5] == "deform[4].poles.displacements[0,0].x"
    assert names[22] == "deform[4].poles.displacements[1,2].z"
    assert names[-1] == "deform[5].ffd.displacements[1,1,2].z"


def test_with_design_round_trips_and_puts_x_in_place(rng):
    defs = spec(rng)
    x = ca.design_vector(defs)
    same = ca.with_design(defs, x)
    assert format_deformations(same) == format_deformations(defs)
    y = rng.normal(size=x.shape)
    moved = ca.with_design(defs, y)
    np.testing.assert_array_equal(ca.design_vector(moved), y)
    # Only the design variables change; the input spec is left as it was.
    assert moved[0].params["direction"] is defs[0].params["direction"]
    np.testing.assert_array_equal(ca.design_vector(defs), x)
    # The spec with x in place reads back from its TOML to the same vector.
    again = parse_deformations(__import__("tomllib").loads(format_deformations(moved)))
    np.testing.assert_array_equal(ca.design_vector(again), y)


def test_with_design_refuses_a_vector_of_the_wrong_length(rng):
    defs = spec(rng)
    with pytest.raises(DeformationSpecError, match="59 design variables"):
        ca.with_design(defs, np.zeros(58))


def test_with_design_refuses_a_non_finite_entry(rng):
    defs = spec(rng)
    x = ca.design_vector(defs)
    x[7] = np.nan
    with pytest.raises(DeformationSpecError, match="entry 7"):
        ca.with_design(defs, x)
