"""Bad and hostile inputs as a careless or unlucky user gives them (issue 16):
each ends with exit 2 (3 when an adaptation ran but could not give a valid
grid) or 130 on Ctrl-C, one line on stderr, no traceback, no output left
behind and the inputs untouched; or, where the input can be completed by
geometry, a valid result."""

from __future__ import annotations

import hashlib
import os
import signal
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.cli import main

from conftest import REPO, STEP_MODELS, message_lines
from test_cli_pipeline import BUMP

CAD = STEP_MODELS / "f6_wingbody_coarse.step"
#: The coarse F6's grid of test_foreign_grids (one mesh per session).
N_VERTICES = 4000


@pytest.fixture
def case(cad_model, surface_mesh, tmp_path):
    """(cad, folder with grid.vtu and bump.toml) of the coarse F6."""
    cad = cad_model(CAD)
    ca.save_grid(surface_mesh(cad, N_VERTICES).to_pyvista(), tmp_path / "grid.vtu")
    (tmp_path / "bump.toml").write_text(BUMP)
    return cad, tmp_path


def one_line_error(capsys, code, expected=2):
    err = capsys.readouterr().err
    lines = message_lines(err)
    assert code == expected, err
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def adapt_args(d, *extra, grid="grid.vtu", spec="bump.toml"):
    return ["adapt", str(CAD), str(d / grid), "--deform", str(d / spec), "-o", str(d / "out" / "a.vtu"), *extra]


# --- the spec ---------------------------------------------------------------

@pytest.mark.parametrize("extra,key", [("version = 2\n", "version"), ("[options]\nfast = true\n", "options"),
                                       ("deformations = []\n", "deformations")])
def test_unknown_top_level_key_of_a_spec_is_refused(case, capsys, extra, key):
    _, d = case
    (d / "typo.toml").write_text(extra + BUMP if not extra.startswith("[") else BUMP + extra)
    line = one_line_error(capsys, main(adapt_args(d, spec="typo.toml")))
    assert f"'{key}'" in line and "typo.toml" in line
    assert not (d / "out").exists()
    with pytest.raises(ValueError, match=key):
        ca.read_deformations(d / "typo.toml")


# --- the grid ---------------------------------------------------------------

def test_a_face_the_cad_does_not_have_is_refused(case, capsys):
    cad, d = case
    g = ca.load_grid(d / "grid.vtu")
    f = np.array(g.point_data["cad_face"])
    f[10] = 42
    g.point_data["cad_face"] = f
    ca.save_grid(g, d / "bad.vtu")
    line = one_line_error(capsys, main(adapt_args(d, grid="bad.vtu")))
    assert "face 42" in line and f"0..{cad.n_faces - 1}" in line
    assert not (d / "out").exists()


def test_a_grid_without_cad_face2_gets_its_pairs_by_geometry(case, capsys):
    # Another tool's grid naming one face per vertex: the vertices on the
    # wing-fuselage intersection get their second face by point inversion
    # and the result is the full association's.
    cad, d = case
    g = ca.load_grid(d / "grid.vtu")
    for name in ("cad_face2", "cad_uv2", "cad_face3", "cad_uv3"):
        del g.point_data[name]
    ca.save_grid(g, d / "one_face.vtu")
    spec = ca.read_deformations(d / "bump.toml")
    ref = ca.adapt(ca.load_grid(d / "grid.vtu"), cad, spec)
    res = ca.adapt(ca.load_grid(d / "one_face.vtu"), cad, spec)
    assert ref.valid and res.valid
    full = ca.load_grid(d / "grid.vtu").point_data
    on_two = np.asarray(full["cad_face2"]) >= 0
    assert on_two.sum() > 100
    got = np.asarray(res.grid.point_data["cad_face2"]) >= 0
    assert np.array_equal(got, on_two)
    assert np.abs(np.asarray(res.grid.points) - np.asarray(ref.grid.points)).max() <= 1e-9 * cad.size
    # Every junction vertex on both deformed faces.
    dcad = res.cad
    pd = res.grid.point_data
    for slot in ("", "2"):
        f, uv = np.asarray(pd["cad_face" + slot]), np.asarray(pd["cad_uv" + slot])
        for face in np.unique(f[on_two]):
            sel = on_two & (f == face)
            gap = np.linalg.norm(dcad.faces[face].evaluate(uv[sel]) - np.asarray(res.grid.points)[sel], axis=1)
            assert gap.max() <= max(1e-9 * cad.size, cad.edge_tolerance)
    assert main(adapt_args(d, grid="one_face.vtu")) == 0, capsys.readouterr().err


# --- the outputs ------------------------------------------------------------

def _unwritable_folders(tmp_path):
    out = []
    if os.geteuid() != 0:
        ro = tmp_path / "read_only"
        ro.mkdir()
        ro.chmod(0o555)
        out.append(ro)
    # sysfs: no one, root included, may make a file there.
    try:
        fd, name = tempfile.mkstemp(dir="/sys")
    except OSError:
        if Path("/sys").is_dir():
            out.append(Path("/sys"))
    else:
        os.close(fd)
        os.unlink(name)
    return out


def test_a_report_into_a_folder_that_cannot_be_written(case, capsys):
    _, d = case
    folders = _unwritable_folders(d)
    if not folders:
        pytest.skip("no folder this user cannot write into")
    for folder in folders:
        args = ["adapt", str(CAD), str(d / "grid.vtu"), "--deform", str(d / "bump.toml"),
                "-o", str(d / "a.vtu"), "--report", str(folder / "r.json")]
        line = one_line_error(capsys, main(args))
        assert str(folder / "r.json") in line and "cannot write" in line
        assert not (d / "a.vtu").exists() and not (folder / "r.json").exists()
        assert not [p for p in d.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("second", ["--report", "--cad-out", "--volume-out"])
def test_one_path_for_two_outputs_is_refused_before_any_work(tmp_path, capsys, second):
    # The CAD is not even a CAD file: the refusal comes before it is read.
    (tmp_path / "x.step").write_text("not a CAD file")
    (tmp_path / "g.vtu").write_text("not a grid")
    (tmp_path / "s.toml").write_text(BUMP)
    same = tmp_path / ("same.vtu" if second != "--cad-out" else "same.step")
    args = ["adapt", str(tmp_path / "x.step"), str(tmp_path / "g.vtu"), "--deform", str(tmp_path / "s.toml"),
            "-o", str(same), second, str(same)]
    if second == "--volume-out":
        args += ["--volume", str(tmp_path / "g.vtu")]
    line = one_line_error(capsys, main(args))
    assert "given for two outputs" in line or "STEP" in line or "unsupported grid suffix" in line
    assert str(same) in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.vtu", "s.toml", "x.step"]


def test_a_billion_vertices_is_refused_at_once(cad_model, tmp_path, capsys):
    from cadadapt.resources import BYTES_PER_VERTEX

    t0 = time.perf_counter()
    line = one_line_error(capsys, main(["mesh", str(CAD), "-o", str(tmp_path / "g.vtu"), "--vertices", "1000000000"]))
    assert "1,000,000,000 vertices" in line and "GB" in line and str(BYTES_PER_VERTEX) in line
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ca.UserInputError, match="GB of memory"):
        ca.mesh(cad_model(CAD), vertices=10 ** 9)
    with pytest.raises(ca.UserInputError, match="GB of memory"):
        ca.mesh(cad_model(CAD), size=1e-4)
    print(f"refused in {time.perf_counter() - t0:.2f} s")


def test_every_output_gets_the_users_umask(case, tmp_path):
    # mkstemp makes 0o600 files: every kind of output must end up 0o666
    # less the umask.
    from cadadapt.files import atomic_write_text

    cad, d = case
    out = tmp_path / "out"
    old = os.umask(0o027)
    try:
        res = ca.adapt(ca.load_grid(d / "grid.vtu"), cad, ca.read_deformations(d / "bump.toml"))
        ca.save_grid(res.grid, out / "a.vtu")
        # The bump moves the junction (its CAD is refused): the outboard
        # wing's FFD is written.
        from cadadapt.adaptation.deform import deform_cad, parse_deformations

        outboard = {"kind": "ffd", "component": "wing", "box": [[0, 300, -80], [1200, 600, 80]], "shape": [2, 2, 2],
                    "displacements": np.full((2, 2, 2, 3), 2.0).tolist()}
        deform_cad(cad, parse_deformations({"deform": [outboard]})).save_step(out / "d.step")
        res.plot(out / "before_after.png")
        atomic_write_text(out / "report.json", "{}")
        atomic_write_text(out / "index.html", "<html></html>")
        ca.viz.quality_histograms({"before": ca.load_grid(d / "grid.vtu"), "after": res.grid}, out / "fig.png")
    finally:
        os.umask(old)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in out.iterdir()}
    assert modes == dict.fromkeys(["a.vtu", "d.step", "before_after.png", "report.json", "index.html", "fig.png"],
                                  0o640)


# --- signals ------------------------------------------------------------------

def _watching(pid) -> bool:
    """The program's signal watcher is in place (it catches SIGTERM, which
    Python alone does not): read from /proc."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    caught = int(next(ln.split()[1] for ln in text.splitlines() if ln.startswith("SigCgt:")), 16)
    return bool(caught >> (signal.SIGTERM - 1) & 1)


def run_interrupted(args, delay, tmp, sig=signal.SIGINT):
    """Run the command line, send ``sig`` ``delay`` seconds after it is
    ready for it; (returncode, stderr). Its temporary folder is ``tmp``."""
    tmp.mkdir(exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(REPO), TMPDIR=str(tmp))
    p = subprocess.Popen([sys.executable, "-m", "cadadapt", *map(str, args)], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not _watching(p.pid) and p.poll() is None and time.monotonic() - t0 < 60:
        time.sleep(0.005)
    time.sleep(delay)
    if p.poll() is None:
        p.send_signal(sig)
    out, err = p.communicate(timeout=300)
    return p.returncode, err


def _sha(paths):
    return {p: hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths}


def _python(code, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO), TMPDIR=str(tmp_path))
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)


def test_a_signal_after_the_command_leaves_its_exit_status(tmp_path):
    # The interpreter's teardown puts the default handlers back: a Ctrl-C
    # then killed a finished run (exit -2, its outputs written). The command
    # line ignores the signals once the command is over.
    r = _python("import os, signal, sys\n"
                "sys.argv = ['cadadapt']\n"
                "from cadadapt.cli import main\n"
                "code = main()\n"
                "assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN\n"
                "assert signal.getsignal(signal.SIGTERM) is signal.SIG_IGN\n"
                "os.kill(os.getpid(), signal.SIGINT)\n"
                "os.kill(os.getpid(), signal.SIGTERM)\n"
                "sys.exit(code)\n", tmp_path)
    assert r.returncode == 2, r.stderr


@pytest.mark.parametrize("committed", [False, True])
def test_an_interrupt_discards_outputs_only_until_they_are_written(tmp_path, committed):
    # Before the commit, everything staged goes; after it, nothing is
    # touched and the command is let finish (no exit 130 beside written files).
    target = tmp_path / "out" / "a.txt"
    r = _python("import sys\n"
                "from pathlib import Path\n"
                "from cadadapt.files import Outputs, discard_everything\n"
                "with Outputs([]) as out:\n"
                f"    Path(out.stage({str(target)!r})).write_text('x')\n"
                f"    if {committed}:\n"
                "        out.commit()\n"
                "    print(discard_everything())\n"
                "    sys.stdout.flush()\n"
                "    import os; os._exit(0)\n", tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(not committed)
    left = sorted(p.name for p in target.parent.iterdir()) if target.parent.exists() else []
    assert left == (["a.txt"] if committed else [])     # no temporary either way


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="reads the caught signals from /proc")
@pytest.mark.parametrize("delay", [0.0, 0.05, 0.2, 0.5, 1.0, 1.5, 2.5, 4.0])
def test_ctrl_c_during_adapt_is_clean(case, tmp_path, delay):
    # From OCP's import (the first second) through the CAD and grid reads,
    # the adaptation and the writes: exit 130, "interrupted", no output,
    # no temporary, inputs untouched; or, when the run was over, its outputs.
    _, d = case
    inputs = [CAD, d / "grid.vtu", d / "bump.toml"]
    before = _sha(inputs)
    out = tmp_path / "run"
    code, err = run_interrupted(["adapt", CAD, d / "grid.vtu", "--deform", d / "bump.toml", "-o", out / "a.vtu",
                                 "--report", out / "r.json", "--cad-out", out / "d.step"], delay, tmp_path / "tmp")
    assert _sha(inputs) == before
    assert list((tmp_path / "tmp").iterdir()) == []
    if delay <= 0.2:
        assert code == 130                # OCP takes longer than that to load
    if code == 130:
        assert err == "cadadapt: interrupted\n"
        assert not out.exists()
    else:
        assert code == 0, err
        assert sorted(p.name for p in out.iterdir()) == ["a.vtu", "d.step", "r.json"]


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="reads the caught signals from /proc")
@pytest.mark.parametrize("delay", [0.3, 1.5, 3.0])
def test_ctrl_c_while_reading_a_large_grid(case, tmp_path, delay):
    # A grid of 120,000 vertices as ASCII VTK (slow to read): associate,
    # signalled while it reads.
    import pyvista as pv

    _, d = case
    big = pv.Sphere(radius=1e4, theta_resolution=400, phi_resolution=300).cast_to_unstructured_grid()
    big.save(d / "big.vtk", binary=False)
    before = _sha([d / "big.vtk"])
    code, err = run_interrupted(["associate", CAD, d / "big.vtk", "-o", tmp_path / "run" / "g.vtu"], delay,
                                tmp_path / "tmp")
    assert code in (130, 2), err
    if code == 130:
        assert err == "cadadapt: interrupted\n"
    assert _sha([d / "big.vtk"]) == before
    assert not (tmp_path / "run").exists() and list((tmp_path / "tmp").iterdir()) == []


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="reads the caught signals from /proc")
@pytest.mark.parametrize("delay,sig", [(1.0, signal.SIGINT), (3.0, signal.SIGINT), (2.0, signal.SIGTERM)])
def test_interrupted_mesh_leaves_no_temporary_folder(tmp_path, delay, sig):
    code, err = run_interrupted(["mesh", CAD, "-o", tmp_path / "run" / "g.vtu", "--vertices", "30000"], delay,
                                tmp_path / "tmp", sig)
    assert list((tmp_path / "tmp").iterdir()) == []          # no cadadapt-mesh-* folder
    if code != 0:
        assert code == 128 + sig and err == "cadadapt: interrupted\n"
        assert not (tmp_path / "run").exists()
