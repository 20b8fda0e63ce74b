"""Growth of every stage with the grid size (issue 19, point 5).

    python benchmarks/bench_growth.py [--vertices 14000 56000 220000] [--cache DIR] [--repeat 3]

Meshes the F6-like model at each size (not timed), then times each stage
on that grid: association of the bare grid with the CAD, the NURBS set-up,
the first NURBS adaptation (which factorises the springs of the faces it
moves), a further one (checks excluded), its validity check, the first RBF
adaptation (set-up and greedy reduction included) and a further one through
the same RBFAdapter (fixed radius: the factorised coupling route). For each
pair of successive sizes it prints the growth of each stage and its
exponent log(t2 / t1) / log(n2 / n1) (issue: every stage <= 4.5x for 4x the
vertices, i.e. an exponent <= 1.08). Before the timed runs the stages run
once, untimed, on the smallest grid (``--no-warmup`` skips it): the first
call of each stage loads compiled kernels and modules, which would
otherwise land in the smallest grid's times and flatten the first
exponents. The machine is shared: each stage's time is the least of
``--repeat`` runs of all stages on the grid (each run with fresh adapters,
so "first" is a first adaptation every time; a single run's exponents
moved by up to 0.5 between runs at load 5), and the smallest grid's times
are still the noisiest. ``--cache DIR`` keeps the meshed grids (with
their association) in DIR and reads them from there on later runs.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import cadadapt as ca
from cadadapt.adaptation.nurbs import Adapter
from cadadapt.adaptation.rbf import RBFOptions
from cadadapt.adaptation.rbf_method import RBFAdapter
from cadadapt.demo import paper_bump

from _cases import meshed_grid

REPO = Path(__file__).resolve().parents[1]
STAGES = ("associate", "nurbs set-up", "nurbs first", "nurbs adapt", "check", "rbf first", "rbf further")


def _time(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def stages(cad, grid) -> dict:
    """Seconds of each of :data:`STAGES` on one grid."""
    bump, _ = paper_bump(cad)
    t = {}
    as_file = grid.to_pyvista()                 # its association is replaced, found afresh
    t["associate"], _ = _time(lambda: ca.associate(as_file, cad))
    t["nurbs set-up"], ad = _time(lambda: Adapter(cad, grid))
    t["nurbs first"], _ = _time(lambda: ad.adapt(bump, check=False))   # the springs factorised
    t["nurbs adapt"], _ = _time(lambda: ad.adapt(bump, check=False))
    t_with, _ = _time(lambda: ad.adapt(bump, check=True))
    t["check"] = max(t_with - t["nurbs adapt"], 0.0)
    t["rbf first"], res = _time(lambda: RBFAdapter(cad, grid).adapt(bump, check=False))
    loop = RBFAdapter(cad, grid, options=RBFOptions(fixed_radius=res.report["rbf"]["radius"]))
    loop.adapt(paper_bump(cad, scale=0.5)[0], check=False)        # reduction
    loop.adapt(paper_bump(cad, scale=0.7)[0], check=False)        # the coupling route factorised
    t["rbf further"], _ = _time(lambda: loop.adapt(bump, check=False))
    return t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cad", type=Path, default=REPO / "step_models" / "f6_wingbody.step")
    ap.add_argument("--vertices", type=int, nargs="+", default=[14000, 56000, 220000])
    ap.add_argument("--cache", type=Path, default=None,
                    help="folder of meshed grids (read when there, written otherwise)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per grid, the least time of each stage kept")
    ap.add_argument("--warmup", action=argparse.BooleanOptionalAction, default=True,
                    help="run the stages once, untimed, on the smallest grid first (default: yes)")
    args = ap.parse_args(argv)
    cad = ca.load_cad(args.cad)
    grids = [meshed_grid(cad, args.cad, nv, args.cache) for nv in args.vertices]
    if args.warmup:
        stages(cad, min(grids, key=lambda g: g.n_vertices))
    rows = []
    for grid in grids:
        runs = [stages(cad, grid) for _ in range(max(args.repeat, 1))]
        t = {k: min(r[k] for r in runs) for k in STAGES}
        rows.append((grid.n_vertices, t))
        print(f"{grid.n_vertices:>9,} vertices  " + "  ".join(f"{k} {v:.3f} s" for k, v in t.items())
              + f"  (load average {os.getloadavg()[0]:.1f})", flush=True)
    for (n1, t1), (n2, t2) in zip(rows, rows[1:]):
        r = n2 / n1
        print(f"{n1:,} -> {n2:,} ({r:.2f}x vertices; issue: each stage <= 4.5x per 4x, exponent "
              f"<= {math.log(4.5) / math.log(4):.2f})")
        for k in t1:
            if k in t2 and t1[k] > 0 and t2[k] > 0:
                e = math.log(t2[k] / t1[k]) / math.log(r)
                print(f"  {k:<14} {t1[k]:>8.3f} -> {t2[k]:>8.3f} s  {t2[k] / t1[k]:>5.2f}x  exponent {e:.2f}  "
                      f"(at 4x: {4 ** e:.2f}x)")


if __name__ == "__main__":
    main()
