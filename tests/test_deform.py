"""Deformations of the CAD through its poles (the contract's spec)."""

from __future__ import annotations

import numpy as np
import pytest

from cadadapt.adaptation.deform import deform_cad, parse_deformations, pole_displacements, read_deformations
from cadadapt.errors import ComponentError, DeformationSpecError, InputFileNotFound, UserInputError


@pytest.fixture
def f6(cad_model):
    """The coarse F6, from the session cache."""
    return cad_model("f6_wingbody_coarse.step")


def spec(**table):
    return parse_deformations({"deform": [table]})


def test_zero_deformation_is_the_identity(f6, rng):
    cad = f6
    new = deform_cad(cad, spec(kind="translate", component="wing", vector=[0, 0, 0]))
    for a, b in zip(cad.faces, new.faces):
        uv = np.c_[rng.uniform(*a.uv_bounds[:2], 50), rng.uniform(*a.uv_bounds[2:], 50)]
        np.testing.assert_array_equal(a.evaluate(uv), b.evaluate(uv))


def test_rigid_moves_are_exact(f6, rng):
    cad = f6
    v = np.array([7.0, -1.0, 2.5])
    moved = deform_cad(cad, spec(kind="translate", component="wing", vector=v.tolist()))
    # Two faces of the wing alone: exact rotation when their shared edges
    # with the rest of the wing are not held.
    rot = deform_cad(cad, spec(kind="rotate", faces=[0, 1], axis=[0, 1, 0], angle_deg=2.0, center=[500.0, 0, -30]),
                     hold_edges=False)
    a = np.radians(2.0)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    for i in cad.components["wing"]:
        f = cad.faces[i]
        uv = np.c_[rng.uniform(*f.uv_bounds[:2], 40), rng.uniform(*f.uv_bounds[2:], 40)]
        np.testing.assert_allclose(moved.faces[i].evaluate(uv), f.evaluate(uv) + v, atol=1e-10 * cad.size)
        if i in (0, 1):
            c = np.array([500.0, 0, -30])
            np.testing.assert_allclose(rot.faces[i].evaluate(uv), (f.evaluate(uv) - c) @ R.T + c,
                                       atol=1e-10 * cad.size)
    for i in cad.components["fuselage"]:
        assert moved.faces[i] is cad.faces[i]


def test_bump_follows_eq_18(f6):
    cad = f6
    face = cad.faces[0]
    d = pole_displacements(cad, spec(kind="bump", faces=[0], amplitude=3.0, direction=[0, 0, 1],
                                     chord_axis=[1, 0, 0], profile="linear"))[0]
    x = face.poles[..., 0]
    # Rows along u (chordwise on the wing patches): xi from 0 at the row's
    # minimum x to 1 at its maximum.
    xi = (x - x.min(axis=0)) / np.ptp(x, axis=0)
    np.testing.assert_allclose(d[..., 2], 3.0 * xi)
    assert np.all(d[..., :2] == 0)
    s = pole_displacements(cad, spec(kind="bump", faces=[0], amplitude=3.0, direction=[0, 0, 1],
                                     chord_axis=[1, 0, 0], profile="sine", taper_axis=[0, 1, 0]))[0]
    y = face.poles[..., 1]
    w = 1 - (y - y.min()) / np.ptp(y)
    np.testing.assert_allclose(s[..., 2], 3.0 * np.sin(np.pi * xi) * w, atol=1e-12)


def test_ffd_moves_poles_inside_its_box(f6):
    cad = f6
    disp = np.zeros((2, 2, 2, 3))
    disp[..., 2] = 1.5                                   # a uniform lattice move is a translation
    d = pole_displacements(cad, spec(kind="ffd", component="wing", box=[[0, 0, -200], [2000, 300, 200]],
                                     shape=[2, 2, 2], displacements=disp.tolist()))
    inside = cad.faces[0].poles[..., 1] <= 300
    np.testing.assert_allclose(d[0][inside][:, 2], 1.5)
    assert 2 in d and np.all(d[6][..., 2][cad.faces[6].poles[..., 1] > 300] == 0)


def test_poles_from_a_file(f6, tmp_path):
    cad = f6
    arr = np.zeros(cad.faces[0].poles.shape)
    arr[3, 1] = [0, 0, 2.0]
    np.save(tmp_path / "d.npy", arr)
    toml = tmp_path / "spec.toml"
    toml.write_text('[[deform]]\nkind = "poles"\nfaces = [0]\nfile = "d.npy"\n')
    d = pole_displacements(cad, read_deformations(toml))[0]
    np.testing.assert_array_equal(d, arr)


@pytest.mark.parametrize("table,match", [
    ({"kind": "twist", "faces": [0]}, "kind must be one of"),
    ({"kind": "translate", "vector": [1, 0, 0]}, "faces = "),
    ({"kind": "translate", "faces": [0], "component": "wing", "vector": [1, 0, 0]}, "one of them"),
    ({"kind": "translate", "faces": [0], "vector": [1, 0]}, "vector must be 3"),
    ({"kind": "translate", "faces": [0], "vector": [1, float("nan"), 0]}, "finite"),
    ({"kind": "bump", "faces": [0], "amplitude": 1.0, "direction": [0, 0, 0], "chord_axis": [1, 0, 0]}, "zero vector"),
    ({"kind": "bump", "faces": [0], "amplitude": 1.0, "direction": [0, 0, 1], "chord_axis": [1, 0, 0],
      "profile": "gauss"}, "profile"),
    ({"kind": "bump", "faces": [0], "direction": [0, 0, 1], "chord_axis": [1, 0, 0]}, "needs amplitude"),
    ({"kind": "rotate", "faces": [0], "axis": [0, 1, 0], "angle_deg": "2", "center": [0, 0, 0]}, "angle_deg"),
    ({"kind": "translate", "faces": [0], "vector": [1, 0, 0], "speed": 3}, "unknown field"),
    ({"kind": "poles", "faces": [0, 1], "displacements": [[[0, 0, 0]]]}, "exactly one face"),
    ({"kind": "ffd", "faces": [0], "box": [[0, 0, 0], [1, 1, 1]], "shape": [2, 2, 2],
      "displacements": [[[[0, 0, 0]]]]}, "shape"),
])
def test_bad_specs_name_the_field(table, match):
    with pytest.raises(DeformationSpecError, match=match) as err:
        parse_deformations({"deform": [table]}, source="bump.toml")
    assert isinstance(err.value, UserInputError) and "bump.toml: [[deform]] #1" in str(err.value)


def test_bad_files(tmp_path):
    with pytest.raises(InputFileNotFound):
        read_deformations(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[[deform]\nkind = ")
    with pytest.raises(DeformationSpecError, match="not valid TOML"):
        read_deformations(bad)
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    with pytest.raises(DeformationSpecError, match=r"no \[\[deform\]\]"):
        read_deformations(empty)


def test_unknown_component_or_face(f6):
    cad = f6
    with pytest.raises(ComponentError, match="pylon"):
        deform_cad(cad, spec(kind="translate", component="pylon", vector=[1, 0, 0]))
    with pytest.raises(ComponentError, match="face 42"):
        deform_cad(cad, spec(kind="translate", faces=[42], vector=[1, 0, 0]))


def test_edges_with_undeformed_faces_of_the_component_are_held(f6, rng):
    """A bump without taper on the upper inboard patch would open its kink
    and trailing-edge seams; their pole rows are held, so they stay closed."""
    cad = f6
    d = spec(kind="bump", faces=[0], amplitude=5.0, direction=[0, 0, 1], chord_axis=[1, 0, 0], profile="linear")
    held = deform_cad(cad, d)
    free = deform_cad(cad, d, hold_edges=False)
    assert set(held.held_sides[0]) >= {(0, 1), (1, 1)}        # trailing edge (u = 1) and kink (v = 1)
    u = np.linspace(0, 1, 50)
    kink0 = np.c_[u, np.ones_like(u)]
    kink2 = np.c_[u, np.zeros_like(u)]
    gap_held = np.abs(held.faces[0].evaluate(kink0) - held.faces[2].evaluate(kink2)).max()
    gap_free = np.abs(free.faces[0].evaluate(kink0) - free.faces[2].evaluate(kink2)).max()
    assert gap_held <= 1e-10 * cad.size < 1e-3 * cad.size < gap_free


def test_format_deformations_reads_back_exactly(tmp_path, rng):
    from cadadapt.adaptation.deform import format_deformations, read_deformations

    spec = {"deform": [
        {"kind": "bump", "faces": [0, 2], "amplitude": 17.503, "direction": [0, 0, 1], "chord_axis": [1, 0, 0],
         "profile": "sine", "taper_axis": [0, 1, 0]},
        {"kind": "bump", "component": "wing", "amplitude": 0.1, "direction": [0, 0.6, 0.8], "chord_axis": [1, 0, 0]},
        {"kind": "translate", "component": "wing", "vector": [9.59, 0, -1e-3]},
        {"kind": "rotate", "component": "wing", "axis": [0, 1, 0], "angle_deg": 2.0, "center": [420.1, 0, -30]},
        {"kind": "poles", "faces": [3], "displacements": rng.normal(size=(2, 3, 3)).tolist()},
        {"kind": "ffd", "component": "wing", "box": [[0, 0, -80], [700, 600, 80]], "shape": [2, 3, 2],
         "displacements": rng.normal(size=(2, 3, 2, 3)).tolist()},
    ]}
    defs = parse_deformations(spec)
    path = tmp_path / "spec.toml"
    path.write_text(format_deformations(defs))
    back = read_deformations(path)
    assert len(back) == len(defs)
    for a, b in zip(defs, back):
        assert (a.kind, a.faces, a.component) == (b.kind, b.faces, b.component)
        assert a.params.keys() == b.params.keys()
        for k in a.params:
            if isinstance(a.params[k], str) or a.params[k] is None:
                assert a.params[k] == b.params[k]
            else:
                np.testing.assert_array_equal(np.asarray(a.params[k]), np.asarray(b.params[k]))
