"""Benchmark and acceptance figures of the RBF method on the 56k grid.

    python benchmarks/bench_rbf.py [--vertices 56000] [--dense-vertices 20000]

1. Speed and memory of one RBF adaptation of the 56k F6-like grid (set-up
   included; issue: <= 10 s and <= 4 GB), and the NURBS method on the same
   grid in the same run as the baseline.
2. Accuracy of the reduced interpolant (greedy + local level) against the
   dense solution (scipy's RBFInterpolator on every candidate) on a grid
   small enough for dense to fit (issue: <= 1e-3 of the largest
   displacement, at the interpolated vertices).
3. The NURBS issue's three F6 cases by both methods, side by side.
"""

from __future__ import annotations

import argparse
import resource
import time
import tracemalloc
from pathlib import Path

import numpy as np
from scipy.interpolate import RBFInterpolator

import cadadapt as ca
from cadadapt.adaptation.nurbs import Adapter
from cadadapt.demo import paper_bump
from cadadapt.grid.mesh import mesh_surface
from cadadapt.adaptation.rbf import RBFOptions, reduce
from cadadapt.adaptation.rbf_method import RBFAdapter

from _cases import f6_cases

REPO = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cad", type=Path, default=REPO / "step_models" / "f6_wingbody.step")
    ap.add_argument("--vertices", type=int, default=56000)
    ap.add_argument("--dense-vertices", type=int, default=20000,
                    help="grid size of the dense-reference check (dense must fit in memory)")
    args = ap.parse_args(argv)
    cad = ca.load_cad(args.cad)
    L = cad.size
    m = mesh_surface(cad, vertices=args.vertices)
    bump, amp = paper_bump(cad)

    # 1. Speed (set-up included), then memory in a second run (tracing
    # allocations slows the first down), then the NURBS baseline.
    t0 = time.perf_counter()
    ad = RBFAdapter(cad, m.grid)
    res = ad.adapt(bump, check=False)
    t_rbf = time.perf_counter() - t0
    info = res.report["rbf"]
    tracemalloc.start()
    RBFAdapter(cad, m.grid).adapt(bump, check=False)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    t0 = time.perf_counter()
    Adapter(cad, m.grid).adapt(bump, check=False)
    t_nurbs = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"grid              {m.grid.n_vertices:,} vertices, {len(m.grid.triangles):,} triangles ({args.cad.name})")
    print(f"RBF adaptation    {t_rbf:.2f} s set-up included (issue: <= 10 s -> {t_rbf / 10:.2f} of it); "
          f"NURBS same grid {t_nurbs:.2f} s -> RBF/NURBS {t_rbf / t_nurbs:.1f}x")
    print(f"memory            peak {peak / 2**20:.0f} MiB traced (issue: <= 4 GB), process max RSS {rss:.0f} MiB")
    print(f"interpolant       {info['n_candidates']:,} candidate centres -> {info['n_centres']:,} greedy centres "
          f"+ local level; {info['n_interpolated']:,} vertices interpolated; error at the centres "
          f"{info['max_error']:.1e} mm; radius {info['radius']:.1f} mm; intersection slid "
          f"{info['intersection_slide']:.2f} mm")
    del res

    # 1b. An optimisation loop: 10 amplitudes through one RBFAdapter with a
    # fixed radius (the factorised coupling route is reused), against a
    # fresh greedy reduction each time, in the same run.
    scales = np.linspace(0.1, 1.0, 10)
    fixed = RBFOptions(fixed_radius=info["radius"])
    loop = RBFAdapter(cad, m.grid, options=fixed)
    t0 = time.perf_counter()
    for s in scales:
        loop.adapt(paper_bump(cad, scale=s)[0], check=False)
    t_loop = time.perf_counter() - t0
    t0 = time.perf_counter()
    for s in scales[:2]:
        RBFAdapter(cad, m.grid, options=fixed).adapt(paper_bump(cad, scale=s)[0], check=False)
    t_fresh = (time.perf_counter() - t0) / 2 * 10
    print(f"10 amplitudes     {t_loop:.2f} s through one RBFAdapter (fixed radius: reduction once, coupling route "
          f"reused); fresh each time {t_fresh:.1f} s -> {t_fresh / t_loop:.1f}x")

    # 2. Reduced against dense, on a grid where dense fits.
    md = mesh_surface(cad, vertices=args.dense_vertices)
    add = RBFAdapter(cad, md.grid)
    centres, values, free = add.problem(bump).arrays(md.grid.points)
    dmax = float(np.linalg.norm(values, axis=1).max())
    t0 = time.perf_counter()
    dense = RBFInterpolator(centres, values, kernel="linear", degree=1)(free)
    t_dense = time.perf_counter() - t0
    t0 = time.perf_counter()
    sel, interp, err = reduce(centres, values, RBFOptions())
    reduced = interp(free)
    t_red = time.perf_counter() - t0
    gap = float(np.linalg.norm(reduced - dense, axis=1).max())
    print(f"dense reference   {md.grid.n_vertices:,}-vertex grid, {len(centres):,} candidates, {len(free):,} "
          f"interpolated: |reduced - dense| max {gap / dmax:.2e} of the largest displacement (issue: <= 1e-3); "
          f"dense {t_dense:.1f} s, reduced {t_red:.1f} s ({len(sel)} greedy centres, greedy error "
          f"{interp.greedy_error / dmax:.1e})")

    # 3. The three cases by both methods.
    nurbs = Adapter(cad, m.grid)
    print(f"{'case':<26} {'method':<6} {'valid':<6} {'wing dev/L':>10} {'fus dev/L':>10} {'|P-Q|/L':>10} "
          f"{'inv':>4} {'cov':>4} {'min angle':>16} {'p01 angle':>14} {'time s':>7}")
    for name, d in f6_cases(cad).items():
        for method, a in (("nurbs", nurbs), ("rbf", ad)):
            r = a.adapt(d).report
            q = r["quality"]
            pc = r["cad_deviation"]["per_component"]
            print(f"{name:<26} {method:<6} {str(r['valid']):<6} {pc.get('wing', 0) / L:>10.1e} "
                  f"{pc.get('fuselage', 0) / L:>10.1e} {r['intersection']['max_residual'] / L:>10.1e} "
                  f"{q['n_inverted']:>4} {r['n_covered']:>4} "
                  f"{q['before']['min_angle_deg']:>6.2f} -> {q['after']['min_angle_deg']:<6.2f} "
                  f"{q['before']['p01_min_angle_deg']:>5.2f} -> {q['after']['p01_min_angle_deg']:<5.2f} "
                  f"{r['timings_s']['total']:>7.2f}")
        r = ad.adapt(d, reproject=False).report
        print(f"{'':<26} {'paper':<6} {'':<6} {r['cad_deviation']['per_component'].get('wing', 0) / L:>10.1e} "
              f"{r['cad_deviation']['per_component'].get('fuselage', 0) / L:>10.1e}   (plain RBF, --no-reproject)")


if __name__ == "__main__":
    main()
