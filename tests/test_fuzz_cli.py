"""The command line under random bad input (issue 16): random specs (valid
and malformed TOML, random kinds, magnitudes from 0 to 1e12, NaN and inf,
wrong types) and random grid damage (NaN coordinates, wrong array shapes,
out-of-range faces, missing arrays, truncated or garbled files).

Every run ends 0, 2 or 3 (never 1, never a signal); a refusal (2) is one line
on stderr without a traceback; the outputs are all there or none of them
(exit 0 and 3 write them, 2 writes none); no temporary file is left; the
inputs are untouched. Seeded; most cases run in-process through
:func:`cadadapt.cli.main`, every ``SUBPROCESS_EVERY``-th in a child
interpreter (where a crash would show as a signal).
"""

from __future__ import annotations

import hashlib
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.cli import main

from conftest import REPO, STEP_MODELS

pytestmark = pytest.mark.slow

CAD = STEP_MODELS / "f6_wingbody_coarse.step"
N_VERTICES = 4000
N_CASES = 260
SUBPROCESS_EVERY = 26
#: Cases that read the CAD (about a second each) or run an adaptation
#: (several): once these many have run, the rest are damaged so that a
#: refusal before the CAD is read is expected (the wall time stays ~2 min).
MAX_CAD_READS, MAX_ADAPTATIONS = 45, 12
#: Grid damage found before the CAD is read (load_grid's checks).
CHEAP_DAMAGE = (0, 3, 4, 6, 8, 9)
SEED = 16

KINDS = ["bump", "translate", "rotate", "poles", "ffd", "twist", "", 3]
MAGNITUDES = [0.0, 1e-12, 1e-3, 1.0, 5.0, 12.0, 60.0, 1e3, 1e6, 1e12, -1e12, math.nan, math.inf, -math.inf]
WRONG = ["x", True, [], [1, 2], [[1, 2, 3]], {"a": 1}, "nan"]


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, (int,)):
        return str(v)
    if isinstance(v, str):
        return '"' + v + '"'
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    return "[" + ", ".join(toml_value(x) for x in v) + "]"


def random_spec(rng) -> str:
    """The text of a random spec: mostly well-formed TOML, some of it not."""
    def mag():
        return MAGNITUDES[rng.integers(len(MAGNITUDES))]

    def vec():
        if rng.random() < 0.1:
            return WRONG[rng.integers(len(WRONG))]
        return [mag() if rng.random() < 0.3 else float(rng.normal()) for _ in range(3)]

    tables = []
    for _ in range(rng.integers(0, 3) + 1):
        kind = KINDS[rng.integers(len(KINDS))] if rng.random() < 0.3 else ["bump", "translate", "rotate", "ffd"][
            rng.integers(4)]
        t = {"kind": kind}
        r = rng.random()
        if r < 0.45:
            t["component"] = ["wing", "fuselage", "nose", ""][rng.integers(4)] if rng.random() < 0.3 else "wing"
        elif r < 0.9:
            t["faces"] = [[0], [1], [0, 1], [42], [-1], [], [1.5], "0"][rng.integers(8)] if rng.random() < 0.3 else [0]
        if kind == "bump" or rng.random() < 0.05:
            t.update(amplitude=mag() if rng.random() < 0.5 else float(rng.uniform(0, 20)), direction=vec(),
                     chord_axis=[1.0, 0.0, 0.0] if rng.random() < 0.8 else vec(),
                     profile=["sine", "linear", "cubic"][rng.integers(3)])
        if kind == "translate" or rng.random() < 0.05:
            t["vector"] = [float(rng.uniform(-30, 30)), 0.0, float(rng.uniform(-10, 10))] if rng.random() < 0.5 \
                else vec()
        if kind == "rotate" or rng.random() < 0.05:
            t.update(axis=[0.0, 1.0, 0.0] if rng.random() < 0.6 else vec(),
                     angle_deg=float(rng.uniform(-3, 3)) if rng.random() < 0.5 else mag(),
                     center=[300.0, 0.0, 0.0] if rng.random() < 0.7 else vec())
        if kind == "ffd" or rng.random() < 0.03:
            shape = [2, 2, 2] if rng.random() < 0.8 else [[1, 2, 2], [2, 2], "x"][rng.integers(3)]
            disp = (rng.normal(size=(2, 2, 2, 3)) * (mag() if rng.random() < 0.3 else 3.0)).tolist() \
                if rng.random() < 0.85 else [[1.0, 2.0]]
            t.update(box=[[0.0, 0.0, -80.0], [1200.0, 600.0, 80.0]] if rng.random() < 0.8 else [vec(), vec()],
                     shape=shape, displacements=disp)
        if rng.random() < 0.05:
            t[["scale", "amplitud", "angle"][rng.integers(3)]] = mag()
        tables.append(t)
    text = "".join("[[deform]]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in t.items()) for t in tables)
    r = rng.random()
    if r < 0.08:
        text = ["version = 2\n", "title = 'x'\n"][rng.integers(2)] + text
    elif r < 0.14:
        text = text + "[options]\nfast = true\n"
    elif r < 0.22:
        text = text[:rng.integers(len(text))]                      # truncated
    elif r < 0.26:
        text = ["", "deform = 3\n", "[[deform]]\n", "[deform]\nkind = 'bump'\n", "= = =\n"][rng.integers(5)]
    return text


def damaged_grid(rng, grid, folder: Path, cheap: bool = False):
    """A copy of ``grid`` damaged at random, written in ``folder``; its path.
    ``cheap``: only damage that the grid reader itself finds."""
    g = grid.copy()
    n = g.n_points
    pd = g.point_data
    kind = CHEAP_DAMAGE[rng.integers(len(CHEAP_DAMAGE))] if cheap else rng.integers(10)
    idx = rng.integers(n, size=rng.integers(1, 5))
    suffix = ".vtu"
    if kind == 0:
        pts = np.array(g.points)
        pts[idx, rng.integers(3)] = [np.nan, np.inf, -np.inf][rng.integers(3)]
        g.points = pts
    elif kind == 1:
        f = np.array(pd["cad_face"])
        f[idx] = [42, -7, 11, 2 ** 31 - 1][rng.integers(4)]
        pd["cad_face"] = f
    elif kind == 2:
        name = ["cad_face", "cad_uv", "cad_face2", "cad_uv2", "cad_face3", "cad_uv3"][rng.integers(6)]
        del pd[name]
    elif kind == 3:
        uv = np.array(pd["cad_uv"])
        pd["cad_uv"] = np.c_[uv, uv[:, :1]] if rng.random() < 0.5 else uv[:, 0].copy()
    elif kind == 4:
        uv = np.array(pd["cad_uv"])
        uv[idx] = np.nan
        pd["cad_uv"] = uv
    elif kind == 5:
        pd["cad_face2"] = np.array(pd["cad_face2"], dtype=float) + 0.5
    elif kind == 6:
        g.cell_data["cad_face"] = np.zeros(g.n_cells, dtype=np.int32)
        del pd["cad_face"]
    elif kind == 7:
        uv = np.array(pd["cad_uv"])
        uv[idx] += rng.normal(size=(len(idx), 2)) * [1e-3, 10.0, 1e6][rng.integers(3)]
        pd["cad_uv"] = uv
    path = folder / f"grid{suffix}"
    g.save(path)              # pyvista's writer: save_grid would refuse the damage
    if kind == 8:                                   # truncated
        data = path.read_bytes()
        path.write_bytes(data[:rng.integers(len(data))])
    elif kind == 9:                                 # garbled bytes
        data = bytearray(path.read_bytes())
        at = rng.integers(len(data), size=rng.integers(1, 40))
        data_arr = np.frombuffer(bytes(data), dtype=np.uint8).copy()
        data_arr[at] = rng.integers(256, size=len(at))
        path.write_bytes(data_arr.tobytes())
    return path


def _sha(paths):
    return {str(p): hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths}


def test_fuzz_the_command_line(cad_model, surface_mesh, tmp_path, capsys):
    rng = np.random.default_rng(SEED)
    grid = surface_mesh(cad_model(CAD), N_VERTICES).to_pyvista()
    clean = tmp_path / "clean.vtu"
    ca.save_grid(grid, clean)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, PYTHONPATH=str(REPO), TMPDIR=str(tmp))
    seen = {0: 0, 2: 0, 3: 0}
    full_runs = cad_reads = 0
    for k in range(N_CASES):
        case = tmp_path / f"case{k:03d}"
        case.mkdir()
        spec = case / "spec.toml"
        text = random_spec(rng)
        damage_grid = rng.random() < 0.35
        if not damage_grid and (full_runs >= MAX_ADAPTATIONS or cad_reads >= MAX_CAD_READS) and rng.random() < 0.9:
            text = text + "[typo]\n"                  # refused before the CAD is read
        spec.write_text(text)
        g = damaged_grid(rng, grid, case, cheap=cad_reads >= MAX_CAD_READS) if damage_grid else clean
        method = "nurbs" if rng.random() < 0.7 else "rbf"
        out = case / "out"
        args = ["adapt", str(CAD), str(g), "--deform", str(spec), "--method", method, "-o", str(out / "a.vtu"),
                "--report", str(out / "r.json")]
        if rng.random() < 0.3:
            args += ["--cad-out", str(out / "d.step")]
        inputs = [CAD, g, spec]
        before = _sha(inputs)
        by_subprocess = k % SUBPROCESS_EVERY == 0
        t0 = time.perf_counter()
        if by_subprocess:
            r = subprocess.run([sys.executable, "-m", "cadadapt", "-q", *args], capture_output=True, text=True,
                               env=env, timeout=600)
            code, err = r.returncode, r.stderr
        else:
            code = main(["-q", *args])
            err = capsys.readouterr().err
        what = f"case {k} ({'subprocess' if by_subprocess else 'in-process'}): spec {text!r}, grid {g.name}, " \
               f"exit {code}, stderr {err!r}"
        assert code in (0, 2, 3), what
        assert "Traceback" not in err, what
        if code != 0:
            assert len([ln for ln in err.splitlines() if ln.strip()]) == 1, what
        written = sorted(p.name for p in out.iterdir()) if out.exists() else []
        expected = sorted(["a.vtu", "r.json"] + (["d.step"] if "--cad-out" in args else []))
        # 0 writes every output; 3 too, unless it is the deformed CAD that
        # cannot be written (then none); 2 none.
        assert written == expected if code == 0 else written in ([], expected) if code == 3 else written == [], what
        assert _sha(inputs) == before, what
        assert list(tmp.iterdir()) == [] and not [p for p in case.iterdir() if p.name.startswith(".")], what
        seen[code] += 1
        full_runs += code in (0, 3)
        cad_reads += (time.perf_counter() - t0) > 0.3
    print("fuzz: exit statuses", seen, "adaptations run", full_runs, "cases reading the CAD", cad_reads)
    assert seen[2] > N_CASES // 3 and seen[0] + seen[3] >= 5
