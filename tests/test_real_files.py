"""Files from other writers: research codes' IGES, CADfix's STEP metadata, the
files of ../shared/cad; and grids that belong to another CAD.

Each defect has a small file made here that has it (written into
``tmp_path``); the real files are read in place.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.adaptation.deform import parse_deformations
from cadadapt.cad import iges as iges_mod
from cadadapt.cad import kernel
from cadadapt.cli import main
from cadadapt.errors import NotOnCadError

from conftest import SHARED_FACE_COUNTS, STEP_MODELS, all_cad_files, shared_file, message_lines
from synthetic import patch, research_iges


# ---------------------------------------------------------------------------
# IGES in the layout research codes write
# ---------------------------------------------------------------------------

# The two layouts: five 13-character reals (every line 80 columns, a comma
# in column 65), and three 21-character reals (short lines) after the two
# 65-character integer lines.
LAYOUTS = [pytest.param("%12.6g", 5, id="five-per-line"), pytest.param("%20.12g", 3, id="three-per-line")]


@pytest.mark.parametrize("real_format,per_line", LAYOUTS)
def test_iges_with_data_in_column_65_loads_every_surface(tmp_path, real_format, per_line):
    path = tmp_path / "research.igs"
    text = research_iges([patch(), patch(10.0)], real_format, per_line)
    assert any(len(t) == 80 and t[64] == "," and t[72] == "P" for t in text.splitlines())
    path.write_text(text)
    iges = iges_mod.parse_iges(path)
    # The comma in column 65 is data: the ten integers are ten parameters.
    assert iges.entities[0].params[:11] == ["128", "4", "3", "3", "2", "0", "0", "1", "0", "0", "0"]
    cad = ca.load_cad(path)
    assert cad.n_faces == 2 == iges_mod.expected_face_count(iges)
    for face, shift in zip(cad.faces, (0.0, 10.0)):
        assert np.array_equal(face.poles, patch(shift)[3])          # exactly the file's surface
        assert face.degree == (3, 2)


def test_iges_truncated_only_where_lines_are_missing(tmp_path):
    lines = research_iges([patch(), patch(10.0)]).splitlines()
    # The last parameter line gone (and the T section made to agree): the
    # second surface's data really stops short.
    cut = lines[:-2] + [lines[-1].replace(f"P{int(lines[-1][25:32]):7d}", f"P{int(lines[-1][25:32]) - 1:7d}")]
    path = tmp_path / "cut.igs"
    path.write_text("\n".join(cut) + "\n")
    with pytest.raises(ca.CadReadError, match="truncated") as err:
        ca.load_cad(path)
    assert "DE 3" in str(err.value)


# ---------------------------------------------------------------------------
# STEP whose metadata OCCT's check flags
# ---------------------------------------------------------------------------

def box_step(tmp_path, name="box.step", size=(10.0, 20.0, 30.0)):
    import cadquery as cq

    from synthetic import write_step

    return write_step(cq.Workplane().box(*size).val().wrapped, tmp_path / name)


def with_documents(text: str) -> str:
    """The product definition as CADfix writes it: with associated
    documents, and ``$`` for its description."""
    import re

    m = re.search(r"#(\d+) = PRODUCT_DEFINITION\('design','',(#\d+),(#\d+)\);", text)
    assert m, "OCCT's writer changed its product definition"
    n = int(m.group(1))
    return text.replace(m.group(0), f"#{n} = PRODUCT_DEFINITION_WITH_ASSOCIATED_DOCUMENTS('design',$,{m.group(2)},"
                                     f"{m.group(3)},(#9001));\n#9001 = DOCUMENT('1','CADfix log','',#9002);\n"
                                     "#9002 = DOCUMENT_TYPE('log');")


def test_step_with_a_dollar_in_its_metadata_loads_and_warns(tmp_path, capsys):
    src = box_step(tmp_path)
    path = tmp_path / "cadfix.step"
    path.write_text(with_documents(src.read_text()))
    cad = ca.load_cad(path)
    assert cad.n_faces == 6 == ca.load_cad(src).n_faces
    assert len(cad.warnings) == 1 and "PRODUCT_DEFINITION_WITH_ASSOCIATED_DOCUMENTS" in cad.warnings[0]
    np.testing.assert_array_equal(cad.bbox, ca.load_cad(src).bbox)
    # The command line: exit 0, the warning one line on stderr, listed in --json.
    assert main(["inspect", str(path), "--json"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["warnings"] == cad.warnings
    lines = message_lines(out.err)
    assert len(lines) == 1 and "PRODUCT_DEFINITION_WITH_ASSOCIATED_DOCUMENTS" in lines[0]


def test_step_with_a_fault_in_its_geometry_is_still_refused(tmp_path):
    text = box_step(tmp_path).read_text()
    first = text.index("CARTESIAN_POINT('',")
    path = tmp_path / "broken.step"
    path.write_text(text[:first] + "CARTESIAN_POINT($," + text[first + len("CARTESIAN_POINT('',"):])
    with pytest.raises(ca.CadReadError, match="garbled"):
        ca.load_cad(path)


# ---------------------------------------------------------------------------
# The real files: faces, units, the accuracy they state
# ---------------------------------------------------------------------------

#: The files' own units and the accuracy they state (STEP
#: UNCERTAINTY_MEASURE_WITH_UNIT, IGES global parameter 19), in those units.
FILE_UNITS = {
    "AileM6_with_sharp_TE.stp": ("mm", 0.0508),
    "fuse_solidworks.igs": ("inch", 1e-8),
    "hemisph-cyl.stp": ("mm", 2e-5),
    "onera-m6-sharp-te.igs": ("mm", 5.91263e-06),
    "onera-m6-sharp-te.stp": ("mm", 5e-6),
    "test_pipe.iges": ("m", 1e-5),
}


@pytest.mark.parametrize("name", sorted(FILE_UNITS))
def test_shared_files_load_in_their_own_units(cad_model, name):
    cad = cad_model(name)
    units, resolution = FILE_UNITS[name]
    assert cad.n_faces == SHARED_FACE_COUNTS[name] == len(kernel.map_faces(cad._shape))
    assert (cad.units, cad.file_units) == (units, units)
    assert cad.resolution == pytest.approx(resolution, rel=1e-12)
    assert cad.edge_accuracy >= max(cad.edge_tolerance, cad.resolution)
    if name.endswith((".igs", ".iges")):
        assert cad.n_faces >= iges_mod.expected_face_count(iges_mod.parse_iges(shared_file(name)))


def test_an_inch_file_converted_on_request_is_the_same_shape(cad_model):
    inch = cad_model("fuse_solidworks.igs")
    mm = ca.load_cad(shared_file("fuse_solidworks.igs"), units="mm")
    assert mm.units == "mm" and mm.file_units == "inch"
    for a, b in zip(mm.faces, inch.faces):
        np.testing.assert_allclose(a.poles, 25.4 * b.poles, rtol=0, atol=1e-12 * mm.size)
    assert mm.resolution == pytest.approx(25.4e-8)


# ---------------------------------------------------------------------------
# A zero deformation gives the grid back, on every file, both methods, from
# a grid cadadapt meshed and from the same grid through STL (float32)
# ---------------------------------------------------------------------------

ONERA_WING = list(range(2, 12))
ONERA_MESH = {"size": 25.0, "face_sizes": {i: 0.03 for i in ONERA_WING}}


def _identity_case(cad_model, surface_mesh, cad_file):
    """(cad, grid, zero deformation) of one file: the ONERA M6 with its wing
    named (the wing meets the symmetry plane: a junction), meshed with its
    own sizes (the wing is 0.5 % of the far-field sphere)."""
    name = str(cad_file)
    if "onera-m6" in name:
        cad = cad_model(name, components={"wing": ONERA_WING})
        m = surface_mesh(cad, **ONERA_MESH)
    else:
        cad = cad_model(name)
        m = surface_mesh(cad, 3000)
    comp = "wing" if "wing" in cad.components else sorted(cad.components)[0]
    zero = parse_deformations({"deform": [{"kind": "translate", "component": comp, "vector": [0, 0, 0]}]})
    return cad, m, zero


@pytest.mark.slow
@pytest.mark.parametrize("source", ["mesh", "stl"])
@pytest.mark.parametrize("cad_file", all_cad_files())
def test_zero_deformation_gives_the_grid_back(cad_model, surface_mesh, tmp_path, cad_file, source):
    cad, m, zero = _identity_case(cad_model, surface_mesh, cad_file)
    grid = m.to_pyvista()
    if source == "stl":
        ca.save_grid(grid, tmp_path / "grid.stl")
        grid = ca.associate(ca.load_grid(tmp_path / "grid.stl"), cad)
    points = np.asarray(grid.points, dtype=float)
    for method in ("nurbs", "rbf"):
        res = ca.adapt(grid, cad, zero, method=method)
        r = res.report
        assert r["valid"], (method, r["reasons"])
        assert r["units"] == cad.units
        assert np.abs(res.points - points).max() <= 1e-12 * cad.size, method
        # The limit the check used, and how far the input already was.
        assert r["cad_deviation"]["limit"] == pytest.approx(1e-10 * cad.size)
        assert r["cad_deviation"]["max"] <= r["cad_deviation"]["input_max"] + 1e-10 * cad.size


def _bump(face, amplitude):
    return parse_deformations({"deform": [{"kind": "bump", "faces": [face], "amplitude": amplitude,
                                           "direction": [0, 0, 1], "chord_axis": [1, 0, 0], "profile": "sine",
                                           "taper_axis": [0, 1, 0]}]})


@pytest.mark.slow
@pytest.mark.parametrize("name,face,amplitude,faces_meet", [
    pytest.param(str(STEP_MODELS / "f6_wingbody_coarse.step"), 0, 17.5, True, id="f6-paper-bump"),
    # A file whose faces meet only to 0.033 mm: its edge vertices keep their
    # place between them.
    pytest.param("AileM6_with_sharp_TE.stp", 10, 2.0, False, id="AileM6-bump"),
])
def test_a_float32_grid_follows_a_real_deformation(cad_model, surface_mesh, tmp_path, name, face, amplitude,
                                                   faces_meet):
    """A bump, the grid through STL: valid by both methods; the vertices of
    the deformed faces are put on them (where the faces meet), the others
    stay as close to their faces as they were."""
    cad = cad_model(name)
    ca.save_grid(surface_mesh(cad, 3000).to_pyvista(), tmp_path / "grid.stl")
    grid = ca.associate(ca.load_grid(tmp_path / "grid.stl"), cad)
    for method in ("nurbs", "rbf"):
        r = ca.adapt(grid, cad, _bump(face, amplitude), method=method).report
        assert r["valid"], (method, r["reasons"])
        dev = r["cad_deviation"]
        assert dev["max"] <= dev["input_max"] + 1e-10 * cad.size
        if faces_meet:
            assert max(dev["per_face"][f] for f in r["deformed_faces"]) <= 1e-9 * cad.size


# ---------------------------------------------------------------------------
# A grid that belongs to another CAD: refused before any work, one line
# ---------------------------------------------------------------------------

def assert_refused(capsys, args, *needles):
    code = main([str(a) for a in args])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip() and "lie on more than 3 faces" not in ln]
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def boxes(tmp_path):
    """Two boxes of six faces each, 30 and 31 long, a grid of the first
    (saved with its association) and a zero deformation spec."""
    a = box_step(tmp_path, "a.step", (10.0, 20.0, 30.0))
    b = box_step(tmp_path, "b.step", (10.0, 20.0, 31.0))
    grid = ca.mesh(ca.load_cad(a), vertices=400)
    ca.save_grid(grid, tmp_path / "a.vtu")
    spec = tmp_path / "zero.toml"
    spec.write_text('[[deform]]\nkind = "translate"\ncomponent = "body"\nvector = [0, 0, 0]\n')
    return a, b, grid, spec


def test_a_face_the_cad_does_not_have_is_refused(tmp_path, capsys, boxes):
    a, _, grid, spec = boxes
    bad = grid.copy()
    faces = np.array(bad.point_data["cad_face"])
    faces[7] = 6
    bad.point_data["cad_face"] = faces
    ca.save_grid(bad, tmp_path / "bad.vtu")
    for method in ("nurbs", "rbf"):
        assert_refused(capsys, ["adapt", a, tmp_path / "bad.vtu", "--deform", spec, "--method", method,
                                "-o", tmp_path / "out.vtu"],
                       "the grid's association does not match this CAD: vertex 7 names face 6",
                       "re-associate it with `cadadapt associate`")
    assert not (tmp_path / "out.vtu").exists()


def test_another_files_association_is_refused(tmp_path, capsys, boxes):
    _, b, _, spec = boxes
    for method in ("nurbs", "rbf"):
        line = assert_refused(capsys, ["adapt", b, tmp_path / "a.vtu", "--deform", spec, "--method", method,
                                       "-o", tmp_path / "out.vtu"],
                              "the grid's association does not match this CAD: vertex ", " L from S(u, v) on face ",
                              "re-associate it with `cadadapt associate`")
        assert "units" not in line
    with pytest.raises(ca.GridReadError, match="does not match this CAD"):
        ca.adapt(ca.load_grid(tmp_path / "a.vtu"), ca.load_cad(b), ca.read_deformations(spec))


@pytest.fixture
def inch_model(tmp_path):
    """A small IGES file in inches: two patches side by side."""
    path = tmp_path / "inch.igs"
    path.write_text(research_iges([patch(), patch(4.0)], unit=(1, "IN")))
    assert len(ca.load_cad(path).components) == 1
    return path


def test_a_grid_in_other_units_is_refused_with_the_factor(tmp_path, capsys, inch_model):
    mm = ca.load_cad(inch_model, units="mm")
    ca.save_grid(ca.mesh(mm, vertices=600), tmp_path / "mm.vtu")
    spec = tmp_path / "zero.toml"
    spec.write_text(f'[[deform]]\nkind = "translate"\ncomponent = "{sorted(mm.components)[0]}"\n'
                    'vector = [0, 0, 0]\n')
    # The grid is in mm; the CAD, read as it is, in inches.
    assert_refused(capsys, ["adapt", inch_model, tmp_path / "mm.vtu", "--deform", spec, "-o", tmp_path / "out.vtu"],
                   "the grid's association does not match this CAD: vertex ",
                   "scaled by 1/25.4 they lie on it", "--units mm")
    # Without an association (STL), the point inversion says the same.
    ca.save_grid(ca.load_grid(tmp_path / "mm.vtu"), tmp_path / "mm.stl")
    assert_refused(capsys, ["associate", inch_model, tmp_path / "mm.stl", "-o", tmp_path / "out.vtu"],
                   "scaled by 1/25.4 they lie on it", "--units mm")
    # Loaded as asked, it is the grid's CAD.
    assert main(["adapt", str(inch_model), str(tmp_path / "mm.vtu"), "--deform", str(spec), "--units", "mm",
                 "-o", str(tmp_path / "out.vtu")]) == 0


def test_a_grid_in_a_quarter_of_the_size_gets_no_units_hint(cad_model, surface_mesh):
    """A factor that is no unit's: refused, with no hint."""
    cad = cad_model(str(STEP_MODELS / "f6_wingbody_coarse.step"))
    m = surface_mesh(cad, 3000)
    with pytest.raises(NotOnCadError) as err:
        ca.associate(m.to_pyvista().scale(0.25), cad)
    assert "same units and position" in str(err.value) and "scaled by" not in str(err.value)


def test_bundled_models_read_in_mm():
    for path in sorted(STEP_MODELS.glob("*.st*")) + sorted(STEP_MODELS.glob("*.igs")):
        cad = ca.load_cad(path)
        assert cad.units == cad.file_units == "mm", path


@pytest.mark.slow
def test_a_bump_beside_a_seam_the_file_closes_only_to_its_tolerance(cad_model):
    """ONERA M6's IGES: the bump's tail opens the wing's trailing-edge seam
    (faces 2 and 5) by ~3e-10 L, within that edge's OCCT tolerance (2.4e-8 L),
    and its faces meet exactly at one point of the edge only. Re-solving the
    seam (or its re-spacing from the moved corner) slid vertices up to 2.6 mm
    onto that point: 5-6 inverted cells. Within the file's tolerance the seam
    is left, and the checks allow its vertices that tolerance, not more."""
    import sys
    from pathlib import Path

    from cadadapt.demo import mesh_model, place_bump
    from cadadapt.grid.carrier import SurfaceGrid

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from _cases import independent_check

    cad = cad_model("onera-m6-sharp-te.igs")
    L = cad.size
    tol_25 = float(cad.pair_tolerance(2, 5))
    assert 1e-10 * L < tol_25 < 1e-6 * L
    _, defs, _ = place_bump(cad, 0.05)
    for n in (5000, 6000):
        grid, _ = mesh_model(cad, n)
        g = grid if isinstance(grid, SurfaceGrid) else SurfaceGrid.from_pyvista(grid)
        for method in (ca.Adapter, ca.RBFAdapter):
            res = method(cad, g).adapt(defs)
            r = res.report
            assert r["valid"], (n, method.__name__, r["reasons"])
            assert r["quality"]["n_inverted"] == 0
            assert r["max_gap"] <= tol_25
            # On the faces (seam vertices to their edge's tolerance) and no
            # cell reversed, by OCCT. Its inside test says nothing on this
            # model: the symmetry plane's vertices are "inside" the wing with
            # nothing deformed (the faces are not oriented out of the wing).
            problems = [p for p in independent_check(cad, res, sample=None) if "inside the moved" not in p]
            assert problems == [], (n, method.__name__, problems)
