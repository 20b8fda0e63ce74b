"""Sweep throughput: one `cadadapt adapt` process per case vs `cadadapt sweep`.

    python benchmarks/bench_sweep.py [--n 100] [--vertices 4000] [--baseline-n N] [--method nurbs]

Meshes the bundled coarse F6, writes ``--n`` seeded deformations of issue
12's envelope (translations, rotations, root bumps, FFD of the wing, at
half their envelope magnitudes), then runs them

* one ``python -m cadadapt adapt`` process per case, one after the other
  (the baseline: every case pays Python, the imports, the CAD and grid
  loads and the set-up); on the first ``--baseline-n`` cases (all by
  default);
* through :func:`cadadapt.sweep` on a local Dask cluster of 1 and of 2
  worker processes (end to end: the cluster's start, the set-up once per
  worker, the cases, the files);

and prints cases per second and the speed-up against the baseline,
measured in the same run, with the largest difference between the sweep's
grids and the single runs' (relative to L).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import cadadapt as ca
from cadadapt.adaptation.deform import format_deformations
from cadadapt.grid.mesh import mesh_surface

from _cases import envelope_cases

REPO = Path(__file__).resolve().parents[1]
CAD = REPO / "step_models" / "f6_wingbody_coarse.step"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100, help="number of deformations (default: %(default)s)")
    ap.add_argument("--vertices", type=int, default=4000)
    ap.add_argument("--baseline-n", type=int, default=None, help="cases run one process each (default: all)")
    ap.add_argument("--method", choices=("nurbs", "rbf"), default="nurbs")
    args = ap.parse_args(argv)
    cad = ca.load_cad(CAD)
    work = Path(tempfile.mkdtemp(prefix="bench_sweep-"))
    grid = work / "grid.vtu"
    ca.save_grid(mesh_surface(cad, vertices=args.vertices).to_pyvista(), grid)
    cases = envelope_cases(cad, np.random.default_rng(21), -(-args.n // 4), scale=0.5)[:args.n]
    specs = []
    (work / "specs").mkdir()
    for k, (kind, _, defs) in enumerate(cases):
        p = work / "specs" / f"{k:03d}_{kind}.toml"
        p.write_text(format_deformations(defs))
        specs.append(p)
    nb = len(specs) if args.baseline_n is None else min(args.baseline_n, len(specs))

    env = dict(os.environ, PYTHONPATH=str(REPO))
    t0 = time.perf_counter()
    for p in specs[:nb]:
        subprocess.run([sys.executable, "-m", "cadadapt", "-q", "adapt", str(CAD), str(grid), "--deform", str(p),
                        "--method", args.method, "-o", str(work / "single" / f"{p.stem}.vtu")], env=env,
                       check=False, stdout=subprocess.DEVNULL)
    t_base = time.perf_counter() - t0
    rate_base = nb / t_base

    print(f"grid              {args.vertices:,} target vertices of {CAD.name}; {len(specs)} deformations "
          f"({args.method.upper()})")
    print(f"one process/case  {nb} cases in {t_base:.1f} s: {rate_base:.2f} cases/s (baseline)")
    for workers in (1, 2):
        out = work / f"sweep{workers}"
        t0 = time.perf_counter()
        s = ca.sweep(grid, CAD, specs, method=args.method, out=out, workers=workers, thumbnails=False,
                     progress=False)
        t = time.perf_counter() - t0
        worst = 0.0
        for p in specs[:nb]:
            single = work / "single" / f"{p.stem}.vtu"
            if single.is_file() and (out / p.stem / "grid.vtu").is_file():
                a = np.asarray(ca.load_grid(single).points)
                b = np.asarray(ca.load_grid(out / p.stem / "grid.vtu").points)
                worst = max(worst, float(np.abs(a - b).max()) / cad.size)
        setup = ", ".join(f"{v:.1f}" for v in s.setups.values())
        print(f"sweep, {workers} worker{'s' if workers > 1 else ' '}  {len(specs)} cases in {t:.1f} s end to end: "
              f"{len(specs) / t:.2f} cases/s, speed-up {len(specs) / t / rate_base:.1f}x; "
              f"{s.wall_s:.1f} s after the cluster's start ({len(specs) / s.wall_s:.2f} cases/s); "
              f"set-up per worker {setup} s; {s.n_valid} valid; max |sweep - single| {worst:.1e} L")


if __name__ == "__main__":
    main()
