"""Benchmark and acceptance figures of the NURBS adaptation on the 56k grid.

    python benchmarks/bench_adapt.py [--vertices 56000] [--repeat 5]

Meshes the F6-like model (association known), then times the set-up
(issue 19: <= 0.4 s at 56k; the process's second, the first, which loads
the compiled kernels, printed beside it), the first adaptation (which
factorises the springs of the faces it moves, :class:`FaceSmoother`), one adaptation (deform + intersection +
smoothing, checks excluded: issue <= 2 s, goal 1 s), its validity check
(issue 19: <= 0.1 s; the report's own ``timings_s.check``), each the least
of ``--repeat`` runs (a fresh Adapter each), and
10 successive bump amplitudes through one Adapter (issue <= 5 s, goal 3 s),
against the baseline of a fresh set-up per deformation, measured in the
same run; the set-up and the check are also given as multiples of one
adaptation of the same run (which the machine's load scales alike).
Prints the acceptance figures of the issue's three F6 cases.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import cadadapt as ca
from cadadapt.adaptation.nurbs import Adapter
from cadadapt.demo import paper_bump
from cadadapt.grid.mesh import mesh_surface

from _cases import f6_cases

REPO = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cad", type=Path, default=REPO / "step_models" / "f6_wingbody.step")
    ap.add_argument("--vertices", type=int, default=56000)
    ap.add_argument("--repeat", type=int, default=5, help="runs of the set-up and adaptations, the least kept")
    args = ap.parse_args(argv)
    cad = ca.load_cad(args.cad)
    m = mesh_surface(cad, vertices=args.vertices)
    L = cad.size

    t0 = time.perf_counter()
    ad = Adapter(cad, m.grid)
    t_first = time.perf_counter() - t0                # the process's first: compiled kernels loaded
    bump, amp = paper_bump(cad)
    # The least of --repeat runs of each (a fresh Adapter each run, so the
    # first adaptation is a first every time): single runs on the shared
    # cores of this machine moved by up to 1.6x.
    t_setup = t_first_adapt = t_one = t_check = np.inf
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        ad = Adapter(cad, m.grid)
        t_setup = min(t_setup, time.perf_counter() - t0)
        t0 = time.perf_counter()
        ad.adapt(bump, check=False)
        t_first_adapt = min(t_first_adapt, time.perf_counter() - t0)    # the springs factorised on the way
        t0 = time.perf_counter()
        ad.adapt(bump, check=False)
        t_one = min(t_one, time.perf_counter() - t0)
        t_check = min(t_check, ad.adapt(bump).report["timings_s"]["check"])

    scales = np.linspace(0.1, 1.0, 10)
    t0 = time.perf_counter()
    for s in scales:
        ad.adapt(paper_bump(cad, scale=s)[0], check=False)
    t_loop = time.perf_counter() - t0
    t0 = time.perf_counter()
    for s in scales[:3]:
        Adapter(cad, m.grid).adapt(paper_bump(cad, scale=s)[0], check=False)
    t_fresh = (time.perf_counter() - t0) / 3 * 10

    print(f"grid              {m.grid.n_vertices:,} vertices, {len(m.grid.triangles):,} triangles ({args.cad.name})")
    print(f"set-up            {t_setup:.2f} s (association check, intersection chains, orientation, components, "
          f"springs assembled; issue 19: <= 0.4 s) = {t_setup / t_one:.1f} adaptations; the process's "
          f"first {t_first:.2f} s (compiled kernels loaded)")
    print(f"first adaptation  {t_first_adapt:.3f} s (the springs of the faces it moves factorised) = "
          f"{t_first_adapt / t_one:.1f} adaptations; set-up + first {t_setup + t_first_adapt:.2f} s")
    print(f"one adaptation    {t_one:.3f} s deform + intersection + smoothing + evaluation (issue: <= 2 s, goal 1 s)")
    print(f"validity check    {t_check:.3f} s CAD distances, orientation, covered, gaps, quality (issue 19: <= 0.1 s) "
          f"= {t_check / t_one:.2f} adaptations")
    print(f"10 amplitudes     {t_loop:.2f} s through one Adapter (issue: <= 5 s, goal 3 s); "
          f"fresh set-up each time: {t_fresh:.2f} s -> {t_fresh / t_loop:.1f}x")

    cases = f6_cases(cad)
    print(f"{'case':<26} {'valid':<6} {'CAD dev/L':>10} {'|P-Q|/L':>10} {'inv':>4} {'cov':>4} "
          f"{'min angle before->after':>24} {'time s':>7}")
    for name, d in cases.items():
        r = ad.adapt(d).report
        q = r["quality"]
        print(f"{name:<26} {str(r['valid']):<6} {r['cad_deviation']['max_over_L']:>10.1e} "
              f"{r['intersection']['max_residual'] / L:>10.1e} {q['n_inverted']:>4} {r['n_covered']:>4} "
              f"{q['before']['min_angle_deg']:>11.2f} -> {q['after']['min_angle_deg']:<9.2f} "
              f"{r['timings_s']['total']:>7.2f}")


if __name__ == "__main__":
    main()
