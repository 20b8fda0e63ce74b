"""Progress of the long steps (cadadapt.progress): lines in a pipe, a bar on
a terminal or in Jupyter, nothing for a quick step, nothing with -q.

A step shows itself once it has run ``DELAY_S`` (2 s). Where a test needs a
step to show whatever the machine's speed, it sets ``DELAY_S`` to 0 (the
module's own constant, as a user could); the run without it is the real
``cadadapt mesh`` in a pipe, whose gmsh pass takes seconds on any machine.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

import cadadapt as ca
from cadadapt import progress
from cadadapt.cli import main

from conftest import STEP_MODELS

REPO = Path(__file__).resolve().parents[1]
CAD = STEP_MODELS / "f6_wingbody_coarse.step"
LOGGER = "cadadapt.progress"

#: The command line in a child interpreter, stderr a pipe; ``delay`` the
#: progress delay it runs with (None: the default).
CHILD = ("import sys\nimport cadadapt.progress as p\n{patch}from cadadapt.cli import main\n"
         "sys.exit(main(sys.argv[1:]))\n")


def run_piped(*args, delay=None, timeout=600):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    patch = "" if delay is None else f"p.DELAY_S = {delay!r}\n"
    return subprocess.run([sys.executable, "-c", CHILD.format(patch=patch), *map(str, args)],
                          capture_output=True, text=True, env=env, timeout=timeout)


def lines(text):
    return [ln for ln in text.splitlines() if ln.strip()]


@pytest.fixture
def small(cad_model, surface_mesh, tmp_path):
    """(cad, a grid of 40 triangles without association: its association is quick)."""
    cad = cad_model(CAD)
    g = surface_mesh(cad, 4000).to_pyvista().extract_cells(range(40))
    for name in [n for n in g.point_data if n.startswith("cad_")]:
        del g.point_data[name]
    for name in [n for n in g.cell_data if n.startswith("cad_")]:
        del g.cell_data[name]
    ca.save_grid(g, tmp_path / "small.vtu")
    return cad, tmp_path / "small.vtu"


@pytest.fixture
def no_delay(monkeypatch):
    monkeypatch.setattr(progress, "DELAY_S", 0.0)


# --- the command line ---------------------------------------------------------

def test_quick_command_writes_nothing_on_stderr(small, tmp_path, capsys):
    _, grid = small
    assert main(["associate", str(CAD), str(grid), "-o", str(tmp_path / "a.vtu")]) == 0
    assert capsys.readouterr().err == ""


def test_a_step_that_runs_long_enough_writes_its_lines(small, tmp_path, capsys, no_delay):
    """The same command as above: its association is a stage, shown once it
    ran DELAY_S (here 0): its end line names it and its time."""
    _, grid = small
    assert main(["associate", str(CAD), str(grid), "-o", str(tmp_path / "a.vtu")]) == 0
    err = lines(capsys.readouterr().err)
    done = [ln for ln in err if ln.startswith("cadadapt: associate: associating ") and ": done in " in ln]
    assert len(done) == 1, err
    assert all(ln.startswith("cadadapt: associate: ") for ln in err), err


def test_quiet_writes_no_progress(small, tmp_path, capsys, no_delay):
    _, grid = small
    assert main(["-q", "associate", str(CAD), str(grid), "-o", str(tmp_path / "a.vtu")]) == 0
    assert capsys.readouterr().err == ""


def test_a_user_error_after_a_shown_step_adds_no_end_line(cad_model, surface_mesh, tmp_path, capsys, no_delay):
    """A grid far from the CAD: the association ran (and was shown), then
    the refusal is the last line; no "done" line for a step that failed."""
    cad = cad_model(CAD)
    g = surface_mesh(cad, 4000).to_pyvista().extract_cells(range(200))
    g.points = g.points * 1.2
    ca.save_grid(g, tmp_path / "far.vtu")
    assert main(["associate", str(CAD), str(tmp_path / "far.vtu"), "-o", str(tmp_path / "o.vtu")]) == 2
    err = lines(capsys.readouterr().err)
    assert err[-1].startswith("cadadapt associate: error:") and "farther than" in err[-1], err
    assert not any("done in" in ln for ln in err), err


def test_a_quick_user_error_in_a_pipe_is_one_line(tmp_path):
    r = run_piped("adapt", CAD, tmp_path / "none.vtu", "--deform", tmp_path / "none.toml", "-o", tmp_path / "o.vtu",
                  delay=0.0)
    assert r.returncode == 2, r.stderr
    assert len(lines(r.stderr)) == 1 and "Traceback" not in r.stderr, r.stderr


def test_piped_mesh_writes_progress_lines(tmp_path):
    """``cadadapt mesh`` in a pipe (stderr no terminal): the gmsh passes'
    lines on stderr, the status 0, stdout the usual line only."""
    r = run_piped("mesh", CAD, "-o", tmp_path / "g.vtu", "--vertices", "2000", "--json", delay=0.0)
    assert r.returncode == 0, r.stderr
    stats = json.loads(r.stdout)
    err = lines(r.stderr)
    done = [ln for ln in err if ln.startswith("cadadapt: mesh: gmsh meshing 11 faces") and ": done in " in ln]
    # One per gmsh pass (and the calibration pass, at one size).
    assert len(done) == len(stats["passes"]) + 1, err
    assert "\r" not in r.stderr                      # lines, not a bar's redraws


def test_piped_quiet_writes_nothing(small, tmp_path):
    _, grid = small
    r = run_piped("-q", "associate", CAD, grid, "-o", tmp_path / "a.vtu", delay=0.0)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    r = run_piped("associate", CAD, grid, "-o", tmp_path / "b.vtu", delay=0.0)     # what -q silenced
    assert r.returncode == 0 and "cadadapt: associate: associating" in r.stderr, r.stderr


@pytest.mark.slow
def test_piped_mesh_shows_a_long_pass_without_any_patch(tmp_path):
    """The real delay: every gmsh pass that ran well over 2 s has its start
    and end lines; the ones well under it have none."""
    r = run_piped("mesh", CAD, "-o", tmp_path / "g.vtu", "--json")
    assert r.returncode == 0, r.stderr
    passes = json.loads(r.stdout)["passes"]
    err = lines(r.stderr)
    starts = [ln for ln in err if ln.startswith("cadadapt: mesh: gmsh meshing") and ln.endswith(" ...")]
    done = [ln for ln in err if ln.startswith("cadadapt: mesh: gmsh meshing") and ": done in " in ln]
    long = [p for p in passes if p["seconds"] > progress.DELAY_S + 1.0]
    short = [p for p in passes if p["seconds"] < progress.DELAY_S - 1.0]
    if not long:
        pytest.skip(f"no gmsh pass ran longer than 3 s here ({[round(p['seconds'], 1) for p in passes]})")
    assert len(starts) >= len(long) and len(done) >= len(long), err
    assert len(done) <= len(passes) - len(short), err


# --- the API ------------------------------------------------------------------

def test_a_process_that_imported_ipykernel_is_no_jupyter():
    """papermill's client (the notebook tests) imports ipykernel in this
    process: that is no kernel, no bar (the log lines stay)."""
    pytest.importorskip("ipykernel")
    assert "ipykernel" in sys.modules and not progress.interactive()


def test_api_logs_its_steps_when_stderr_is_no_terminal(cad_model, surface_mesh, caplog, no_delay):
    """Under pytest stderr is captured (no terminal, no IPython kernel): the
    stages are records of cadadapt.progress at INFO, nothing is printed."""
    cad = cad_model(CAD)
    grid = surface_mesh(cad, 4000).to_pyvista()
    defs, _ = ca.demo.paper_bump(cad)
    assert not progress.interactive()
    caplog.set_level(logging.INFO, logger=LOGGER)
    ca.adapt(grid, cad, defs, method="nurbs")
    ca.adapt(grid, cad, defs, method="rbf")
    said = [r.getMessage() for r in caplog.records if r.name == LOGGER]
    for needle in ("adapt: setting up the NURBS method", "adapt: setting up the RBF method",
                   "adapt: RBF: reducing and solving for", "adapt: checking the adapted grid"):
        assert any(m.startswith(needle) and ": done in " in m for m in said), (needle, said)
    assert all(r.levelno == logging.INFO for r in caplog.records if r.name == LOGGER)


def test_api_progress_false_says_nothing(small, caplog, capsys, no_delay):
    cad, grid = small
    caplog.set_level(logging.INFO, logger=LOGGER)
    ca.associate(ca.load_grid(grid), cad, progress=False)
    with progress.showing(False):
        ca.associate(ca.load_grid(grid), cad)            # None inside keeps the caller's False
    assert [r for r in caplog.records if r.name == LOGGER] == []
    assert capsys.readouterr().err == ""


def test_api_progress_true_draws_a_bar(small, caplog, capsys, no_delay):
    """progress=True: a tqdm bar (on stderr here), not log lines."""
    cad, grid = small
    caplog.set_level(logging.INFO, logger=LOGGER)
    ca.associate(ca.load_grid(grid), cad, progress=True)
    assert [r for r in caplog.records if r.name == LOGGER] == []
    err = capsys.readouterr().err
    assert "associate: associating" in err, err


def test_api_without_logging_set_up_prints_nothing(small, capsys, no_delay):
    """A program that did not set logging up sees nothing (INFO is below
    Python's last-resort handler): the library never prints."""
    cad, grid = small
    logger = logging.getLogger(LOGGER)
    assert not logger.isEnabledFor(logging.INFO)
    ca.associate(ca.load_grid(grid), cad)
    assert capsys.readouterr().err == ""


# --- the stage itself -----------------------------------------------------------

def test_a_stage_shorter_than_the_delay_says_nothing(caplog):
    caplog.set_level(logging.INFO, logger=LOGGER)
    with progress.showing(None), progress.stage("demo", "a quick step"):
        pass
    assert [r for r in caplog.records if r.name == LOGGER] == []


def test_a_long_stage_says_its_start_its_parts_and_its_end(caplog, monkeypatch):
    monkeypatch.setattr(progress, "DELAY_S", 0.05)
    caplog.set_level(logging.INFO, logger=LOGGER)
    with progress.stage("demo", "first part", total=2) as st:
        t0 = time.perf_counter()
        while not st.shown and time.perf_counter() - t0 < 30:     # the watcher shows it
            time.sleep(0.01)
        st.advance("first part", n=0)                # the same part: no second line
        st.advance("second part")
    said = [r.getMessage() for r in caplog.records if r.name == LOGGER]
    assert said[0] == "demo: first part (0/2) ..."
    assert said[1] == "demo: second part (1/2) ..."
    assert said[2].startswith("demo: done in ") and len(said) == 3, said


def test_a_failed_stage_has_no_end_line(caplog, no_delay):
    caplog.set_level(logging.INFO, logger=LOGGER)
    with pytest.raises(ca.UserInputError):
        with progress.stage("mesh", "a step that fails"):
            time.sleep(0.05)
            raise ca.UserInputError("refused")
    assert not any("done" in r.getMessage() for r in caplog.records if r.name == LOGGER)


def test_the_volume_move_is_staged(caplog, no_delay):
    """A 5 x 5 x 5 block of hexes, its z = 0 face the wall: the volume's
    boundary, RBF, move and check are stages of ``volume``."""
    import numpy as np
    import pyvista as pv

    from cadadapt.adaptation.volume import linearise

    vol = pv.ImageData(dimensions=(6, 6, 6)).cast_to_unstructured_grid()
    pts = np.asarray(vol.points)
    wall = pts[pts[:, 2] == 0.0]
    caplog.set_level(logging.INFO, logger=LOGGER)
    _, report, _ = linearise(vol, wall, wall + [0.0, 0.0, 0.01], model_size=float(np.sqrt(75.0)),
                             name="/x/block.vtu")
    assert report["n_inverted"] == 0
    said = [r.getMessage() for r in caplog.records if r.name == LOGGER]
    for needle in ("the boundary of 125 cells", "RBF reduction of", "moving ", "checking 125 cells"):
        assert any(m.startswith("volume: block.vtu: ") and needle in m and ": done in " in m for m in said), \
            (needle, said)
