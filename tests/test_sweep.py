"""Sweeps on Dask: the same numbers as one ``cadadapt adapt`` per spec, one
set-up per worker, failing cases as rows, resume, a cluster by address."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.adaptation.deform import format_deformations, parse_deformations
from cadadapt.cli import main
from cadadapt.errors import UserInputError
from cadadapt.files import json_default
from cadadapt.sweep import BLAS_ENV, SUMMARY_FIELDS, sweep

from conftest import REPO, STEP_MODELS, message_lines

CAD = STEP_MODELS / "f6_wingbody_coarse.step"
#: test_viz's and test_notebooks' grid of the coarse F6 (one mesh per session).
VERTICES = 4000
LIFT = '[[deform]]\nkind = "translate"\ncomponent = "wing"\nvector = [0, 0, 300.0]\n'
MALFORMED = '[[deform]]\nkind = "translate"\ncomponent = "wing"\nvector = [0, 0\n'


def _bump(face, amplitude, sign=1.0):
    return {"kind": "bump", "faces": [face], "amplitude": amplitude, "direction": [0.0, 0.0, sign],
            "chord_axis": [1, 0, 0], "profile": "sine", "taper_axis": [0, 1, 0]}


def _specs(cad) -> dict:
    """Twenty cases of the coarse F6 by name: root bumps on the upper and
    lower inboard faces, translations and rotations of the wing, one that
    lifts the wing off the fuselage (invalid) and one malformed spec."""
    f = cad.faces[0]
    le, te = f.evaluate([[0.0, f.uv_bounds[2]], [1.0, f.uv_bounds[2]]])
    chord = float(np.linalg.norm(te - le))
    c4 = (le + 0.25 * (te - le)).tolist()
    rng = np.random.default_rng(21)
    specs = {}
    for k, a in enumerate(np.linspace(0.01, 0.06, 6)):
        specs[f"bump_upper_{k}"] = [_bump(0, float(a * chord))]
    for k, a in enumerate(np.linspace(0.01, 0.04, 4)):
        specs[f"bump_lower_{k}"] = [_bump(1, float(a * chord), -1.0)]
    for k in range(6):
        v = rng.normal(size=3)
        v *= rng.uniform(0.005, 0.03) * chord / np.linalg.norm(v)
        specs[f"translate_{k}"] = [{"kind": "translate", "component": "wing", "vector": v.tolist()}]
    for k, angle in enumerate((-1.5, 1.0)):
        specs[f"rotate_{k}"] = [{"kind": "rotate", "component": "wing", "axis": [0, 1, 0], "angle_deg": angle,
                                 "center": c4}]
    text = {name: format_deformations(parse_deformations({"deform": d})) for name, d in specs.items()}
    text["lift"] = LIFT
    text["malformed"] = MALFORMED
    return text


def _write_specs(folder: Path, text: dict) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, t in text.items():
        (folder / f"{name}.toml").write_text(t)
        paths.append(folder / f"{name}.toml")
    return paths


@pytest.fixture(scope="module")
def coarse(cad_model, surface_mesh, tmp_path_factory):
    """(cad, grid file, spec texts) of the coarse F6."""
    cad = cad_model(CAD)
    d = tmp_path_factory.mktemp("sweep")
    grid = d / "grid.vtu"
    ca.save_grid(surface_mesh(cad, VERTICES).to_pyvista(), grid)
    return cad, grid, _specs(cad)


@pytest.fixture(scope="module")
def in_process():
    """A one-worker Dask cluster inside the test process (threads, no
    processes to start): the quick tests' cluster."""
    from distributed import Client

    with Client(processes=False, n_workers=1, threads_per_worker=1, dashboard_address=":0") as c:
        yield c


def _read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _same_as_adapt(cad, grid, spec: Path, case_dir: Path, tmp: Path, method="nurbs"):
    """Run ``cadadapt adapt`` on ``spec``; assert the sweep's grid and report
    of the case are the same (points to 1e-12 L, report but its timings)."""
    args = ["adapt", str(CAD), str(grid), "--deform", str(spec), "--method", method, "-o", str(tmp / "one.vtu"),
            "--report", str(tmp / "one.json")]
    code = main(args)
    rep1 = json.loads((tmp / "one.json").read_text())
    rep2 = json.loads((case_dir / "report.json").read_text())
    assert code == (0 if rep1["valid"] else 3)
    p1 = np.asarray(ca.load_grid(tmp / "one.vtu").points)
    p2 = np.asarray(ca.load_grid(case_dir / "grid.vtu").points)
    assert np.abs(p1 - p2).max() <= 1e-12 * cad.size, spec.name
    rep1.pop("timings_s"), rep2.pop("timings_s")
    assert rep1 == rep2, spec.name
    return rep1


def _same_as_single(cad, surface, spec: Path, case_dir: Path, method: str):
    """``ca.adapt`` of ``spec`` with a new set-up (what one `cadadapt adapt`
    computes, without its loads); assert the sweep's case is the same."""
    res = ca.adapt(surface, cad, ca.read_deformations(spec), method=method)
    p2 = np.asarray(ca.load_grid(case_dir / "grid.vtu").points)
    assert np.abs(res.points - p2).max() <= 1e-12 * cad.size, (spec.name, method)
    rep1 = json.loads(json.dumps(res.report, default=json_default))
    rep2 = json.loads((case_dir / "report.json").read_text())
    rep1.pop("timings_s"), rep2.pop("timings_s")
    assert rep1 == rep2, spec.name
    return rep1


def test_rows_files_thumbnails_and_resume(coarse, in_process, tmp_path):
    cad, grid, text = coarse
    names = ["bump_upper_2", "translate_0", "lift", "malformed"]
    specs = _write_specs(tmp_path / "specs", {n: text[n] for n in names})
    out = tmp_path / "out"
    s = sweep(grid, CAD, specs, out=out, client=in_process)
    rows = {r["case"]: r for r in s.rows}
    assert [r["case"] for r in s.rows] == names
    assert rows["bump_upper_2"]["valid"] and rows["translate_0"]["valid"]
    assert rows["lift"]["status"] == "invalid" and "no longer meet" in "; ".join(rows["lift"]["reasons"])
    assert rows["malformed"]["status"] == "bad spec" and "not valid TOML" in rows["malformed"]["reasons"][0]
    assert len(s.setups) == 1                      # one worker, one set-up for all its cases
    # The files: a folder per case that ran, the report last; no temporaries.
    for n in ("bump_upper_2", "translate_0", "lift"):
        assert sorted(p.name for p in (out / n).iterdir()) == ["case.json", "grid.vtu", "report.json",
                                                                "thumbnail.png"]
        assert not ca.viz.is_blank(out / n / "thumbnail.png")
    assert not (out / "malformed").exists()
    table = _read_csv(out / "summary.csv")
    assert [r["case"] for r in table] == names and list(table[0]) == list(SUMMARY_FIELDS)
    assert table[0]["valid"] == "true" and table[3]["valid"] == "false" and "TOML" in table[3]["reasons"]
    assert float(table[0]["cad_deviation_over_L"]) == pytest.approx(rows["bump_upper_2"]["cad_deviation_over_L"])
    page = (out / "summary.html").read_text()
    assert page.count("<tr class=") == 4 and page.count("thumbnail.png' width") == 3
    assert not [p for p in out.rglob(".*")]
    # The case's numbers are those of `cadadapt adapt`.
    _same_as_adapt(cad, grid, specs[0], out / "bump_upper_2", tmp_path)

    # Resume: nothing runs again; a changed spec, a new one and a case left
    # without its report are run; the others keep their files untouched.
    stamp = {n: (out / n / "report.json").stat().st_mtime_ns for n in ("bump_upper_2", "translate_0", "lift")}
    again = sweep(grid, CAD, specs, out=out, client=in_process)
    assert [r["resumed"] for r in again.rows] == [True, True, True, False] and again.setups == {}
    assert [r["valid"] for r in again.rows] == [r["valid"] for r in s.rows]
    before = json.loads((out / "translate_0" / "report.json").read_text())["deformations"]
    specs[1].write_text(text["translate_1"])
    (out / "bump_upper_2" / "report.json").unlink()
    specs += _write_specs(tmp_path / "specs", {"bump_lower_0": text["bump_lower_0"]})
    third = sweep(grid, CAD, specs, out=out, client=in_process, thumbnails=False)
    assert [r["resumed"] for r in third.rows] == [False, False, True, False, False]
    assert third.setups == {}                       # the worker kept its set-up of the same inputs
    assert (out / "lift" / "report.json").stat().st_mtime_ns == stamp["lift"]
    assert json.loads((out / "translate_0" / "report.json").read_text())["deformations"] != before
    assert not (out / "translate_0" / "thumbnail.png").exists()    # no stale picture beside the new grid
    assert [r["valid"] for r in third.rows] == [True, True, False, False, True]
    assert len(_read_csv(out / "summary.csv")) == 5


def test_specs_in_memory_and_a_component_the_cad_lacks(coarse, in_process, tmp_path):
    cad, grid, text = coarse
    specs = {"up": parse_deformations({"deform": [_bump(0, 5.0)]}),
             "tail": {"deform": [{"kind": "translate", "component": "tail", "vector": [0, 0, 1.0]}]}}
    s = sweep(ca.load_grid(grid), cad, specs, out=tmp_path / "out", client=in_process, thumbnails=False)
    assert s.rows[0]["valid"] and s.rows[1]["status"] == "error" and "tail" in s.rows[1]["reasons"][0]
    assert not (tmp_path / "out" / "tail").exists()


def test_an_input_every_case_shares_is_one_error_and_writes_nothing(coarse, in_process, tmp_path):
    cad, grid, text = coarse
    spec = _write_specs(tmp_path, {"b": text["bump_upper_0"]})
    g = ca.grid.strip_association(ca.load_grid(grid))
    g.points = g.points + 0.1 * cad.size                     # a grid far from this CAD
    with pytest.raises(UserInputError, match="no face|not on|far"):
        sweep(g, CAD, spec, out=tmp_path / "out", client=in_process)
    assert not (tmp_path / "out").exists()
    with pytest.raises(UserInputError, match="two cases named"):
        sweep(grid, CAD, [spec[0], tmp_path / "x" / "b.toml"], out=tmp_path / "out", client=in_process)
    with pytest.raises(UserInputError, match="no such file"):
        sweep(tmp_path / "missing.vtu", CAD, spec, out=tmp_path / "out", client=in_process)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("extra, needle", [
    (["--deform-dir", "EMPTY"], "no *.toml"),
    (["--deform", "SPEC", "--workers", "0"], "must be positive"),
    (["--deform", "SPEC", "--no-reproject"], "--method rbf"),
    (["--deform", "SPEC", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "not allowed with"),
])
def test_bad_sweep_options_exit_2(coarse, tmp_path, capsys, extra, needle):
    cad, grid, text = coarse
    (tmp_path / "EMPTY").mkdir()
    (tmp_path / "SPEC.toml").write_text(text["bump_upper_0"])
    extra = [str(tmp_path / "EMPTY") if a == "EMPTY" else str(tmp_path / "SPEC.toml") if a == "SPEC" else a
             for a in extra]
    code = main(["sweep", str(CAD), str(grid), "--out", str(tmp_path / "out"), *extra])
    err = capsys.readouterr().err
    assert code == 2 and needle in err and len(message_lines(err)) == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_two_worker_cluster_matches_single_adapts(coarse, tmp_path):
    """The issue's acceptance: a 2-worker LocalCluster over 20 specs, each
    case the same as its own `cadadapt adapt` run; one set-up per worker."""
    from distributed import Client, LocalCluster

    cad, grid, text = coarse
    specs = _write_specs(tmp_path / "specs", text)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        s = sweep(grid, CAD, specs, out=tmp_path / "out", client=client, thumbnails=False)
        rbf_names = ["bump_upper_3", "rotate_1"]
        r = sweep(grid, CAD, [p for p in specs if p.stem in rbf_names], method="rbf", out=tmp_path / "rbf",
                  client=client, thumbnails=False)
        killed = _sweep_killing_a_worker(client, grid, specs, tmp_path / "killed")
    # A worker killed during the sweep: its case is run again elsewhere (or
    # by its restarted process), every case as before.
    assert [row["status"] for row in killed.rows] == [row["status"] for row in s.rows]
    for spec in specs:
        if spec.stem != "malformed":
            a, b = (np.asarray(ca.load_grid(d / spec.stem / "grid.vtu").points) for d in (tmp_path / "out",
                                                                                          tmp_path / "killed"))
            assert np.array_equal(a, b), spec.stem
    assert len(s.rows) == 20 and 1 <= len(s.setups) <= 2
    assert {row["worker"] for row in s.rows if row["worker"]} <= set(s.setups)
    surface = ca.load_grid(grid)
    for spec, row in zip(specs, s.rows):
        if spec.stem == "malformed":
            assert row["status"] == "bad spec" and main(["adapt", str(CAD), str(grid), "--deform", str(spec),
                                                         "-o", str(tmp_path / "x.vtu")]) == 2
            continue
        if spec.stem in ("bump_lower_1", "lift"):       # the command line itself, file to file
            rep = _same_as_adapt(cad, grid, spec, tmp_path / "out" / spec.stem, tmp_path)
        else:                                           # a new set-up per case, as `cadadapt adapt` makes
            rep = _same_as_single(cad, surface, spec, tmp_path / "out" / spec.stem, "nurbs")
        assert row["valid"] == rep["valid"] and row["reasons"] == rep["reasons"]
        assert row["valid"] == (spec.stem != "lift"), (spec.stem, row["reasons"])
    # The RBF spline's solves round differently with another number of BLAS
    # threads (about 1e-10 L here): the single runs get the workers' one.
    env = dict(os.environ, PYTHONPATH=str(REPO), **BLAS_ENV)
    for spec, row in zip([p for p in specs if p.stem in rbf_names], r.rows):
        one = tmp_path / f"rbf_{spec.stem}"
        done = subprocess.run([sys.executable, "-m", "cadadapt", "adapt", str(CAD), str(grid), "--deform", str(spec),
                               "--method", "rbf", "-o", str(one / "grid.vtu"), "--report", str(one / "report.json")],
                              env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr
        p1 = np.asarray(ca.load_grid(one / "grid.vtu").points)
        p2 = np.asarray(ca.load_grid(tmp_path / "rbf" / spec.stem / "grid.vtu").points)
        assert np.abs(p1 - p2).max() <= 1e-12 * cad.size, spec.name
        rep1, rep2 = (json.loads((d / "report.json").read_text()) for d in (one, tmp_path / "rbf" / spec.stem))
        rep1.pop("timings_s"), rep2.pop("timings_s")
        assert rep1 == rep2 and row["valid"]


def _sweep_killing_a_worker(client, grid, specs, out):
    """The sweep of ``specs`` with one worker process killed (SIGKILL) once
    the first case is written."""
    import threading

    box = {}
    thread = threading.Thread(target=lambda: box.update(s=sweep(grid, CAD, specs, out=out, client=client,
                                                                thumbnails=False, progress=False)))
    thread.start()
    t0 = time.monotonic()
    while not list(out.glob("*/report.json")) and thread.is_alive() and time.monotonic() - t0 < 300:
        time.sleep(0.05)
    victim = sorted(client.nthreads())[0]
    pid = client.run(os.getpid, workers=[victim])[victim]
    os.kill(pid, signal.SIGKILL)                  # the cluster's own process: its nanny starts a new one
    thread.join(600)
    assert "s" in box
    return box["s"]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.slow
def test_cli_on_a_cluster_of_dask_scheduler_and_dask_worker(coarse, tmp_path, capsys):
    """`dask scheduler` and one `dask worker` on 127.0.0.1, the command line
    run on them through --scheduler."""
    from distributed import Client

    cad, grid, text = coarse
    dask = Path(sys.executable).parent / "dask"
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    procs = [subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--dashboard-address", f"127.0.0.1:{_free_port()}"], env=env, cwd=tmp_path,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        time.sleep(1.0)
        procs.append(subprocess.Popen([str(dask), "worker", address, "--nthreads", "1", "--nworkers", "1",
                                       "--host", "127.0.0.1", "--no-dashboard"], env=env, cwd=tmp_path,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with Client(address, timeout="60s") as c:
            c.wait_for_workers(1, timeout=120)
        specs = _write_specs(tmp_path / "specs", {n: text[n] for n in ("bump_upper_1", "rotate_0")})
        code = main(["sweep", str(CAD), str(grid), "--deform-dir", str(tmp_path / "specs"), "--out",
                     str(tmp_path / "out"), "--scheduler", address, "--no-thumbnails"])
        cap = capsys.readouterr()
        assert code == 0, cap.err
        assert "2 of 2 cases valid" in cap.out and "dashboard http://127.0.0.1:" in cap.err
        for spec in specs:
            _same_as_adapt(cad, grid, spec, tmp_path / "out" / spec.stem, tmp_path)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
