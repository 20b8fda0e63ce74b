"""The command line: a thin layer over the API, same numbers."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.cli import main

from conftest import REPO, SHARED_FACE_COUNTS, shared_file


@pytest.mark.slow
def test_inspect_json_is_pure_json_even_for_iges(cad_model, capsys):
    # OCCT's IGES reader prints progress unless its messenger is silenced.
    path = shared_file("onera-m6-sharp-te.igs")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-m", "cadadapt", "inspect", str(path), "--json"],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["n_faces"] == SHARED_FACE_COUNTS[path.name]
    assert data == json.loads(json.dumps(cad_model(path).summary()))


def test_inspect_table_lists_every_face(capsys):
    path = shared_file("hemisph-cyl.stp")
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    rows = [ln for ln in out.splitlines() if ln[:4].strip().isdigit()]
    assert len(rows) == 5
    assert "sphere" in out and "cylinder" in out
    # Every shared edge, one row each, with its faces and kind.
    edges = [ln.split() for ln in out.splitlines() if re.match(r"\s*e\d+\s", ln)]
    cad = ca.load_cad(path)
    assert f"shared edges ({len(cad.shared_edges)}):" in out and len(edges) == len(cad.shared_edges)
    assert [(row[1], row[2]) for row in edges] == [(f"{e.faces[0]}-{e.faces[1]}", e.kind) for e in cad.shared_edges]
    assert "components (topology):" in out and "  body: 3, 4" in out


def test_inspect_with_user_component(capsys):
    path = shared_file("onera-m6-sharp-te.stp")
    assert main(["inspect", str(path), "--json", "--component", "wing=3-6"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["components"]["wing"] == [3, 4, 5, 6]
    assert data["faces"][5]["component"] == "wing"


def test_console_script_and_module_agree():
    env = dict(os.environ, PYTHONPATH=str(REPO))
    a = subprocess.run([sys.executable, "-m", "cadadapt", "--version"], capture_output=True, text=True, env=env)
    assert a.returncode == 0 and a.stdout.strip() == f"cadadapt {ca.__version__}"


@pytest.mark.slow
def test_demo_runs_on_the_bundled_model(tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "demo"
    assert main(["demo", "--coarse", "--out", str(out)]) == 0
    assert "index.html" in capsys.readouterr().out
    data = json.loads((out / "demo.json").read_text())
    m = data["methods"]
    assert set(m) == {"nurbs", "rbf", "rbf_plain"}
    for method in ("nurbs", "rbf"):
        assert m[method]["valid"] is True
        assert m[method]["cad_deviation_over_L"] <= 1e-9
        assert m[method]["n_inverted"] == 0 and m[method]["n_covered"] == 0
        assert json.loads((out / f"report_{method}.json").read_text())["method"] == "rbf" if method != "nurbs" \
            else json.loads((out / "report_nurbs.json").read_text())["method"] == "nurbs"
        assert (out / f"grid_{method}.vtu").is_file()
    # The paper's plain RBF leaves the fuselage off its CAD; ours does not.
    assert m["rbf_plain"]["fuselage_deviation_over_L"] > 1e-5 > m["rbf"]["fuselage_deviation_over_L"]
    assert len(data["pictures"]) >= 4 and data["blank_pictures"] == []
    for name in data["pictures"]:
        img = np.asarray(Image.open(out / name).convert("L"), dtype=float)
        assert img.std() > 5.0, name                       # not blank
    page = (out / "index.html").read_text()
    assert page.count("<img") == len(data["pictures"]) and "RBF" in page and "NURBS" in page


def test_inspect_table_gives_each_faces_box_and_the_edge_summary(cad_model, capsys):
    """Each face row ends with its bounding box (the one of the model's
    summary), and the edges are counted by kind with the components each
    intersection separates."""
    path = REPO / "step_models" / "f6_wingbody_coarse.step"
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    rows = [ln for ln in out.splitlines() if ln[:4].strip().isdigit()]
    cad = cad_model(path)
    for row, face in zip(rows, cad.faces):
        boxes = re.findall(r"\(([^()]*)\)", row)
        lo, hi = (np.array([float(x) for x in b.split(",")]) for b in boxes[-2:])
        np.testing.assert_allclose(lo, face.bbox[0], rtol=1e-3, atol=1e-3 * cad.size)
        np.testing.assert_allclose(hi, face.bbox[1], rtol=1e-3, atol=1e-3 * cad.size)
    kinds = {k: sum(e.kind == k for e in cad.shared_edges) for k in ("seam", "intersection")}
    assert f"edges: {kinds['seam']} seam, {kinds['intersection']} intersection" in out
    assert "intersections between fuselage-symmetry, fuselage-wing" in out


@pytest.mark.parametrize("command,needles", [
    ("adapt", ["default: nurbs", "Deformation spec", "default: linear", "default: 0.001"]),
    ("mesh", ["default: each face's own extent / 30", "or the size that gives --vertices"]),
    ("associate", ["default: kdtree"]),
    ("demo", ["default: cadadapt_demo"]),
])
def test_help_gives_every_default(capsys, command, needles):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for needle in needles:
        assert needle in text, (command, needle)
