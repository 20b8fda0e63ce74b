"""One test per bad input: exit status 2, one line naming the file and the
fault, no traceback, no interpreter crash, no file touched."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.cli import main

from conftest import REPO, shared_file, message_lines


def run_cli(*args):
    """The real command in a child interpreter (so a crash would show)."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "cadadapt", *map(str, args)],
                          capture_output=True, text=True, env=env, timeout=300)


def assert_one_line_error(result, *needles):
    assert result.returncode == 2, (result.returncode, result.stderr)
    lines = message_lines(result.stderr)
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    assert result.stdout == ""


def assert_main_error(capsys, args, *needles):
    code = main(list(map(str, args)))
    err = capsys.readouterr().err
    assert code == 2, err
    lines = message_lines(err)
    assert len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_missing_file(tmp_path, capsys):
    path = tmp_path / "nowhere.step"
    assert_main_error(capsys, ["inspect", path], str(path), "no such file")
    with pytest.raises(FileNotFoundError):
        ca.load_cad(path)


def test_directory_instead_of_file(tmp_path, capsys):
    d = tmp_path / "dir.stp"
    d.mkdir()
    assert_main_error(capsys, ["inspect", d], str(d), "not a regular file")


def test_empty_file(tmp_path, capsys):
    path = tmp_path / "empty.igs"
    path.write_bytes(b"")
    assert_main_error(capsys, ["inspect", path], str(path), "empty file")
    with pytest.raises(ca.CadReadError, match="empty"):
        ca.load_cad(path)


def test_unsupported_suffix(tmp_path, capsys):
    path = tmp_path / "model.obj"
    path.write_text("v 0 0 0\n")
    assert_main_error(capsys, ["inspect", path], str(path), "unsupported suffix '.obj'")


@pytest.mark.slow
def test_random_bytes_do_not_crash_the_interpreter(tmp_path):
    rng = np.random.default_rng(7)
    for suffix in (".stp", ".igs"):
        path = tmp_path / f"noise{suffix}"
        path.write_bytes(rng.integers(0, 256, 20000, dtype=np.uint8).tobytes())
        assert_one_line_error(run_cli("inspect", path), str(path), "binary content")


def test_text_that_is_neither_format(tmp_path, capsys):
    for suffix, what in ((".step", "not a STEP file"), (".iges", "not an IGES file")):
        path = tmp_path / f"notes{suffix}"
        path.write_text("these are my notes\nabout the wing\n" * 20)
        assert_main_error(capsys, ["inspect", path], str(path), what)


def test_iges_content_with_step_suffix(tmp_path, capsys):
    path = tmp_path / "wing.stp"
    path.write_bytes(shared_file("onera-m6-sharp-te.igs").read_bytes())
    assert_main_error(capsys, ["inspect", path], str(path), "IGES file with a STEP suffix")


def test_step_content_with_iges_suffix(tmp_path, capsys):
    path = tmp_path / "wing.igs"
    path.write_bytes(shared_file("onera-m6-sharp-te.stp").read_bytes())
    assert_main_error(capsys, ["inspect", path], str(path), "STEP file with an IGES suffix")


def test_truncated_step(tmp_path, capsys):
    data = shared_file("onera-m6-sharp-te.stp").read_bytes()
    path = tmp_path / "cut.stp"
    path.write_bytes(data[: len(data) // 3])
    assert_main_error(capsys, ["inspect", path], str(path), "truncated")


def test_truncated_iges(tmp_path, capsys):
    # OCCT alone reads the faces before the cut and says nothing.
    data = shared_file("onera-m6-sharp-te.igs").read_bytes()
    path = tmp_path / "cut.igs"
    path.write_bytes(data[: len(data) // 3])
    assert_main_error(capsys, ["inspect", path], str(path), "truncated")


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3))
def test_garbled_step_does_not_crash_the_interpreter(tmp_path, seed):
    # Junk inside the DATA section: OCCT's reader says "done", and its
    # transfer of such a model can crash the interpreter (seen with seed 0).
    rng = np.random.default_rng(seed)
    text = shared_file("onera-m6-sharp-te.stp").read_text()
    a = int(rng.integers(len(text) // 10, len(text) * 9 // 10))
    junk = "".join(rng.choice(list("abcXYZ0123(),;#='"), 500))
    path = tmp_path / "garbled.stp"
    path.write_text(text[:a] + junk + text[a + 500:])
    assert_one_line_error(run_cli("inspect", path), str(path), "garbled")


def test_garbled_iges_names_the_line(tmp_path, capsys):
    lines = shared_file("onera-m6-sharp-te.igs").read_text().splitlines(keepends=True)
    p_lines = [k for k, ln in enumerate(lines) if len(ln) > 72 and ln[72] == "P"]
    k = p_lines[len(p_lines) // 2]
    lines[k] = "X@!" * 21 + "X" + lines[k][64:]
    path = tmp_path / "garbled.igs"
    path.write_text("".join(lines))
    assert_main_error(capsys, ["inspect", path], str(path), "line ")


def test_iges_with_curves_only(tmp_path, capsys):
    # A valid IGES file with one line entity (110) and no surface.
    def rec(text, sec, n):
        return f"{text:<72}{sec}{n:>7}\n"

    g = ("1H,,1H;,4Hcurv,8Hcurv.igs,1Hx,1Hx,32,38,6,308,15,4Hcurv,1.0,2,2HMM,1,0.01,"
         "15H20260101.000000,1E-06,10.0,1Hx,1Hx,11,0,15H20260101.000000;")
    g_lines = [g[k:k + 72] for k in range(0, len(g), 72)]
    out = rec("curves only", "S", 1) + "".join(rec(t, "G", k + 1) for k, t in enumerate(g_lines))
    out += rec(f"{110:>8}{1:>8}{0:>8}{0:>8}{0:>8}{0:>8}{0:>8}{0:>8}{'00000000':>8}", "D", 1)
    out += rec(f"{110:>8}{0:>8}{0:>8}{1:>8}{0:>8}{'':>8}{'':>8}{'LINE':>8}{0:>8}", "D", 2)
    out += rec(f"{'110,0.,0.,0.,1.,0.,0.;':<64}{1:>8}", "P", 1)
    out += rec(f"S{1:>7}G{len(g_lines):>7}D{2:>7}P{1:>7}", "T", 1)
    path = tmp_path / "curves.igs"
    path.write_text(out)
    assert_main_error(capsys, ["inspect", path], str(path), "no surface")


def test_bad_component_spec(capsys):
    path = shared_file("hemisph-cyl.stp")
    assert_main_error(capsys, ["inspect", path, "--component", "wing"], "NAME=")
    assert_main_error(capsys, ["inspect", path, "--component", "wing=1,x"], "'x'")
    assert_main_error(capsys, ["inspect", path, "--component", "wing=9"], "face 9")


def test_usage_errors_are_one_line(capsys):
    assert_main_error(capsys, ["inspect"], "required")
    assert_main_error(capsys, ["frobnicate"], "invalid choice")


@pytest.mark.slow
def test_inputs_are_never_modified(tmp_path):
    src = shared_file("onera-m6-sharp-te.igs")
    before = hashlib.sha256(src.read_bytes()).hexdigest()
    mtime = src.stat().st_mtime_ns
    assert run_cli("inspect", src, "--json").returncode == 0
    assert hashlib.sha256(src.read_bytes()).hexdigest() == before
    assert src.stat().st_mtime_ns == mtime
