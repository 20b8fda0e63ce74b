"""Units: a model is in its file's units unless asked otherwise; inspect,
the report and the deformed STEP say which; --units on every command."""

from __future__ import annotations

import json

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.adaptation.deform import parse_deformations
from cadadapt.cli import main

from conftest import message_lines
from synthetic import patch, research_iges


@pytest.fixture
def inch_iges(tmp_path):
    """Two patches side by side (one component), in an IGES file in INCH."""
    path = tmp_path / "inch.igs"
    path.write_text(research_iges([patch(), patch(4.0)], unit=(1, "IN")))
    return path


@pytest.fixture
def inch_step(tmp_path):
    """A 1 x 2 x 3 inch box written by OCCT in inches."""
    import cadquery as cq
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer

    from cadadapt.cad.kernel import length_unit, silence_messages

    silence_messages()
    path = tmp_path / "box_inch.step"
    with length_unit("INCH"):                 # coordinates in inches, labelled INCH
        writer = STEPControl_Writer()
        writer.Transfer(cq.Workplane().box(1.0, 2.0, 3.0).val().wrapped, STEPControl_AsIs)
        assert writer.Write(str(path)) == 1
    assert "CONVERSION_BASED_UNIT('INCH'" in path.read_text()
    return path


def test_iges_in_inch_stays_in_inches(inch_iges):
    cad = ca.load_cad(inch_iges)
    assert (cad.units, cad.file_units) == ("inch", "inch")
    np.testing.assert_array_equal(cad.faces[1].poles, patch(4.0)[3])      # the file's numbers, not x25.4
    assert cad.resolution == pytest.approx(1e-8)
    for units, factor in (("mm", 25.4), ("m", 0.0254), ("inch", 1.0)):
        other = ca.load_cad(inch_iges, units=units)
        assert other.units == units and other.file_units == "inch"
        np.testing.assert_allclose(other.faces[1].poles, factor * patch(4.0)[3], rtol=1e-15, atol=1e-15)
        assert other.resolution == pytest.approx(factor * 1e-8)


def test_iges_without_units_is_read_as_written(tmp_path):
    path = tmp_path / "nounits.igs"
    path.write_text(research_iges([patch(), patch(4.0)], unit=None))
    cad = ca.load_cad(path)
    assert (cad.units, cad.file_units) == ("mm", "mm")
    np.testing.assert_array_equal(cad.faces[1].poles, patch(4.0)[3])       # not x25.4 (IGES's default inch)
    assert len(cad.warnings) == 1 and "no units" in cad.warnings[0]


def test_step_in_inch_stays_in_inches(inch_step):
    cad = ca.load_cad(inch_step)
    assert (cad.units, cad.file_units) == ("inch", "inch")
    np.testing.assert_allclose(np.ptp(cad.bbox, axis=0), [1.0, 2.0, 3.0], atol=1e-6)
    mm = ca.load_cad(inch_step, units="mm")
    np.testing.assert_allclose(np.ptp(mm.bbox, axis=0), [25.4, 50.8, 76.2], atol=1e-5)
    assert mm.n_faces == cad.n_faces == 6


def test_unit_names(inch_iges):
    assert ca.load_cad(inch_iges, units="MM").units == "mm"
    assert ca.load_cad(inch_iges, units="in").units == "inch"
    assert ca.load_cad(inch_iges, units="metre").units == "m"
    with pytest.raises(ca.UserInputError, match="units 'furlong'"):
        ca.load_cad(inch_iges, units="furlong")


def test_inspect_says_the_units(inch_iges, capsys):
    assert main(["inspect", str(inch_iges)]) == 0
    assert "units inch (the file's)" in capsys.readouterr().out
    assert main(["inspect", str(inch_iges), "--units", "mm"]) == 0
    assert "units mm (converted from the file's inch)" in capsys.readouterr().out
    assert main(["inspect", str(inch_iges), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert (s["units"], s["file_units"], s["resolution"], s["warnings"]) == ("inch", "inch", 1e-8, [])


@pytest.mark.parametrize("command", ["inspect", "mesh", "associate", "adapt"])
def test_every_command_refuses_an_unknown_unit(inch_iges, tmp_path, capsys, command):
    args = {"inspect": [], "mesh": ["-o", tmp_path / "g.vtu"], "associate": [tmp_path / "g.vtu", "-o", tmp_path / "o.vtu"],
            "adapt": [tmp_path / "g.vtu", "--deform", tmp_path / "d.toml", "-o", tmp_path / "o.vtu"]}[command]
    code = main([command, str(inch_iges), *map(str, args), "--units", "furlong"])
    err = capsys.readouterr().err
    assert code == 2 and len(message_lines(err)) == 1 and "furlong" in err


def test_the_commands_work_in_the_units_asked(inch_iges, tmp_path, capsys):
    spec = tmp_path / "zero.toml"
    spec.write_text('[[deform]]\nkind = "translate"\ncomponent = "body"\nvector = [0, 0, 0]\n')
    grid, report = tmp_path / "g.vtu", tmp_path / "r.json"
    assert main(["mesh", str(inch_iges), "-o", str(grid), "--vertices", "400", "--units", "mm"]) == 0
    points = ca.load_grid(grid).points
    assert np.ptp(points[:, 0]) == pytest.approx(8.0 * 25.4)               # mm, as asked
    assert main(["associate", str(inch_iges), str(grid), "-o", str(tmp_path / "a.vtu"), "--units", "mm"]) == 0
    assert main(["adapt", str(inch_iges), str(grid), "--deform", str(spec), "--units", "mm", "-o",
                 str(tmp_path / "o.vtu"), "--report", str(report)]) == 0
    assert json.loads(report.read_text())["units"] == "mm"
    capsys.readouterr()


def test_the_report_and_the_deformed_step_keep_the_model_units(inch_iges, tmp_path):
    cad = ca.load_cad(inch_iges)
    grid = ca.mesh(cad, vertices=400)
    lift = parse_deformations({"deform": [{"kind": "translate", "component": "body", "vector": [0, 0, 0.01]}]})
    res = ca.adapt(grid, cad, lift)
    assert res.report["valid"], res.report["reasons"]
    assert res.report["units"] == "inch" and res.report.units == "inch"
    out = tmp_path / "deformed.step"
    res.cad.save_step(out)
    back = ca.load_cad(out)
    assert back.units == "inch"            # the numbers as they were, labelled INCH
    for a, b in zip(back.faces, res.cad.faces):
        np.testing.assert_allclose(a.poles, b.poles, rtol=0, atol=1e-12 * cad.size)
