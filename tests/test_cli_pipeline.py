"""The command line end to end: mesh, associate, adapt; exit statuses."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.cli import main

from conftest import REPO, STEP_MODELS, message_lines

CAD = STEP_MODELS / "f6_wingbody_coarse.step"

#: The command line end to end, on a grid it meshed: slow (see conftest.py).
pytestmark = pytest.mark.slow

#: A deformation of the outboard wing only (the intersection stands): its
#: deformed CAD can be written.
OUTBOARD = """
[[deform]]
kind = "ffd"
component = "wing"
box = [[0, 300, -80], [1200, 600, 80]]
shape = [2, 2, 2]
displacements = [[[[1, 0, 2], [0, 1, -1]], [[-1, 0, 1], [2, 0, 0]]], [[[0, 0, 1], [1, -1, 0]], [[0, 2, -1], [-2, 0, 1]]]]
"""

BUMP = """
[[deform]]
kind = "bump"
faces = [0]
amplitude = 12.0
direction = [0, 0, 1]
chord_axis = [1, 0, 0]
profile = "sine"
taper_axis = [0, 1, 0]
"""


@pytest.fixture(scope="module")
def grids(tmp_path_factory):
    d = tmp_path_factory.mktemp("pipeline")
    # 7,000: the coarse model's floor of vertices per face and its cell bounds
    # (the thin trailing-edge strip resolved across) hold about 5,000.
    assert main(["mesh", str(CAD), "-o", str(d / "grid.vtu"), "--vertices", "7000"]) == 0
    g = ca.grid.strip_association(ca.load_grid(d / "grid.vtu"))
    ca.save_grid(g, d / "bare.vtk")
    (d / "bump.toml").write_text(BUMP)
    (d / "outboard.toml").write_text(OUTBOARD)
    return d


def test_mesh_writes_an_associated_grid(grids):
    g = ca.load_grid(grids / "grid.vtu")
    assert 0.85 * 7000 <= g.n_points <= 1.15 * 7000
    assert g.point_data["cad_face"].dtype == np.int32 and g.point_data["cad_uv"].shape == (g.n_points, 2)


def test_associate_restores_the_association(grids, capsys):
    assert main(["associate", str(CAD), str(grids / "bare.vtk"), "-o", str(grids / "assoc.vtu"),
                 "--report", str(grids / "assoc.json")]) == 0
    a, ref = ca.load_grid(grids / "assoc.vtu"), ca.load_grid(grids / "grid.vtu")
    same = (a.point_data["cad_face"] == ref.point_data["cad_face"]) | (a.point_data["cad_face"] == ref.point_data["cad_face2"])
    assert same.mean() >= 0.999
    assert json.loads((grids / "assoc.json").read_text())["n_off_cad"] == 0


def test_adapt_with_and_without_association_agree(cad_model, grids, capsys):
    for src, out in (("grid.vtu", "adapted.vtu"), ("bare.vtk", "adapted2.vtu")):
        code = main(["adapt", str(CAD), str(grids / src), "--deform", str(grids / "bump.toml"),
                     "--method", "nurbs", "-o", str(grids / out), "--report", str(grids / (out + ".json"))])
        assert code == 0, capsys.readouterr().err
        rep = json.loads((grids / (out + ".json")).read_text())
        assert rep["valid"] and rep["method"] == "nurbs"
        for key in ("n_vertices", "n_cells", "intersection", "cad_deviation", "quality", "n_covered",
                    "max_gap", "valid", "reasons", "timings_s"):
            assert key in rep
    a, b = ca.load_grid(grids / "adapted.vtu"), ca.load_grid(grids / "adapted2.vtu")
    L = cad_model(CAD).size
    # The same grid everywhere. (The inversion lists some intersection
    # vertices' two faces in the other order than the mesher; re-spacing the
    # intersection once mixed the two faces' (u, v), and the junction
    # differed by up to 1.6e-3 L.)
    diff = np.linalg.norm(np.asarray(a.points) - np.asarray(b.points), axis=1)
    print("adapted with/without association: quantiles of the difference / L:",
          np.quantile(diff, [0.5, 0.75, 0.9, 0.99, 1.0]) / L)
    assert diff.max() <= 1e-9 * L


def test_adapt_json_output_is_pure_json(grids):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-m", "cadadapt", "adapt", str(CAD), str(grids / "grid.vtu"), "--deform",
                          str(grids / "outboard.toml"), "-o", str(grids / "a3.vtu"), "--json",
                          "--cad-out", str(grids / "deformed.step")],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["valid"] is True      # OCCT's STEP writer kept quiet
    assert ca.load_cad(grids / "deformed.step").n_faces == 11


def test_lifted_off_wing_exits_3_and_writes_the_report(grids, capsys):
    spec = grids / "lift.toml"
    spec.write_text('[[deform]]\nkind = "translate"\ncomponent = "wing"\nvector = [0, 0, 300.0]\n')
    code = main(["adapt", str(CAD), str(grids / "grid.vtu"), "--deform", str(spec), "-o", str(grids / "lift.vtu"),
                 "--report", str(grids / "lift.json")])
    err = capsys.readouterr().err
    assert code == 3 and "no longer meet" in err and len(message_lines(err)) == 1
    assert json.loads((grids / "lift.json").read_text())["valid"] is False


def test_grid_far_from_the_cad_exits_2(grids, capsys):
    g = ca.load_grid(grids / "bare.vtk")
    g.points = np.asarray(g.points) * 1.2
    ca.save_grid(g, grids / "far.vtk")
    code = main(["associate", str(CAD), str(grids / "far.vtk"), "-o", str(grids / "far_out.vtu")])
    err = capsys.readouterr().err
    assert code == 2 and "farther than" in err and len(message_lines(err)) == 1
    assert not (grids / "far_out.vtu").exists()


def test_adapt_outputs_get_the_usual_mode(grids, capsys, tmp_path):
    # Written through temporary files, which mkstemp makes 0o600: the grid,
    # the report and the STEP file must get 0o666 less the user's umask.
    old = os.umask(0o027)
    try:
        code = main(["adapt", str(CAD), str(grids / "grid.vtu"), "--deform", str(grids / "outboard.toml"),
                     "-o", str(tmp_path / "new" / "a.vtu"), "--report", str(tmp_path / "r.json"),
                     "--cad-out", str(tmp_path / "d.step")])
    finally:
        os.umask(old)
    assert code == 0, capsys.readouterr().err
    modes = {p.relative_to(tmp_path).as_posix(): stat.S_IMODE(p.stat().st_mode)
             for p in tmp_path.rglob("*") if p.is_file()}
    assert modes == {"new/a.vtu": 0o640, "r.json": 0o640, "d.step": 0o640}    # and no temporary file left


def test_writing_onto_an_input_is_refused(grids, capsys):
    before = (grids / "grid.vtu").read_bytes()
    code = main(["adapt", str(CAD), str(grids / "grid.vtu"), "--deform", str(grids / "bump.toml"),
                 "-o", str(grids / "grid.vtu")])
    assert code == 2 and "input" in capsys.readouterr().err
    assert (grids / "grid.vtu").read_bytes() == before


def test_adapt_by_rbf_keeps_the_fuselage_on_its_cad(grids, capsys):
    code = main(["adapt", str(CAD), str(grids / "grid.vtu"), "--deform", str(grids / "bump.toml"),
                 "--method", "rbf", "-o", str(grids / "rbf.vtu"), "--report", str(grids / "rbf.json")])
    assert code == 0, capsys.readouterr().err
    r = json.loads((grids / "rbf.json").read_text())
    assert r["method"] == "rbf" and r["valid"] and r["rbf"]["reproject"] is True
    L = r["model_size"]
    assert max(r["cad_deviation"]["per_component"].values()) <= 1e-9 * L
    g = ca.load_grid(grids / "rbf.vtu")
    assert g.point_data["cad_distance"].max() <= 1e-9 * L


def test_adapt_by_plain_rbf_reports_the_fuselage_off_its_cad(grids, capsys):
    code = main(["adapt", str(CAD), str(grids / "grid.vtu"), "--deform", str(grids / "bump.toml"),
                 "--method", "rbf", "--no-reproject", "-o", str(grids / "rbf_plain.vtu"), "--json"])
    out = capsys.readouterr().out
    assert code == 0
    r = json.loads(out)
    assert r["rbf"]["reproject"] is False
    assert r["cad_deviation"]["per_component"]["fuselage"] > 1e-5 * r["model_size"]
    assert any("fuselage" in n for n in r["notes"])


@pytest.mark.parametrize("extra,needle", [
    (["--no-reproject"], "--method rbf"),
    (["--method", "rbf", "--rbf-tolerance", "5"], "tolerance"),
    (["--volume", "v.vtu"], "--volume-out"),
    (["--method", "spline"], "method"),
])
def test_bad_adapt_options_exit_2(grids, capsys, extra, needle):
    out = grids / "never.vtu"
    code = main(["adapt", str(CAD), str(grids / "grid.vtu"), "--deform", str(grids / "bump.toml"),
                 "-o", str(out), *extra])
    err = capsys.readouterr().err
    assert code == 2 and needle in err and len(message_lines(err)) == 1
    assert not out.exists()


def test_lifted_off_wing_by_rbf_exits_3(grids, capsys):
    spec = grids / "lift.toml"
    spec.write_text('[[deform]]\nkind = "translate"\ncomponent = "wing"\nvector = [0, 0, 300.0]\n')
    code = main(["adapt", str(CAD), str(grids / "grid.vtu"), "--deform", str(spec), "--method", "rbf",
                 "-o", str(grids / "lift_rbf.vtu")])
    err = capsys.readouterr().err
    assert code == 3 and "no longer meet" in err and len(message_lines(err)) == 1


def test_bad_mesh_options_exit_2(capsys):
    assert main(["mesh", str(CAD), "-o", "x.vtu", "--size", "-3"]) == 2
    assert main(["mesh", str(CAD), "-o", "x.vtu", "--size", "3", "--vertices", "100"]) == 2
    assert "not allowed with" in capsys.readouterr().err


def test_result_plot_writes_a_picture(cad_model, grids, tmp_path):
    cad = cad_model(CAD)
    res = ca.adapt(ca.load_grid(grids / "grid.vtu"), cad, ca.read_deformations(grids / "bump.toml"))
    png = res.plot(tmp_path / "ba.png")
    from PIL import Image

    img = np.asarray(Image.open(png).convert("L"), dtype=float)
    assert img.std() > 5.0            # not blank


def test_an_output_that_cannot_be_written_leaves_no_output_at_all(grids, capsys, tmp_path):
    # CGNS holds tetrahedra only: the grid fails at write time, after the
    # adaptation ran; the report, staged before it, must not be left either.
    code = main(["adapt", str(CAD), str(grids / "grid.vtu"), "--deform", str(grids / "bump.toml"),
                 "-o", str(tmp_path / "out.cgns"), "--report", str(tmp_path / "r.json"),
                 "--cad-out", str(tmp_path / "d.step")])
    err = capsys.readouterr().err
    assert code == 2 and "out.cgns" in err and len(message_lines(err)) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == []          # no output, no temporary file


@pytest.mark.parametrize("option,value,needle", [("--volume-out", "v.xyz2", "unsupported grid suffix"),
                                                 ("--cad-out", "d.igs", "STEP"),
                                                 ("-o", "g.txt", "unsupported grid suffix")])
def test_bad_output_suffixes_are_refused_before_any_work(grids, capsys, tmp_path, option, value, needle):
    args = ["adapt", str(CAD), str(grids / "grid.vtu"), "--deform", str(grids / "bump.toml"),
            "-o", str(tmp_path / "g.vtu")]
    if option == "--volume-out":
        args += ["--volume", str(grids / "grid.vtu")]
    args = [a if a != str(tmp_path / "g.vtu") or option != "-o" else str(tmp_path / value) for a in args]
    if option != "-o":
        args += [option, str(tmp_path / value)]
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2 and needle in err and value in err
    assert list(tmp_path.iterdir()) == []
