"""Benchmark: vectorised NURBS evaluation against a Python loop over OCCT.

Evaluates order 1 (S, Su, Sv) at N random parameters (default 200,000) on
the face with the most poles of the model, with ``Face.evaluate`` and with
a per-point loop over OCCT's ``BRepAdaptor_Surface.D1`` in the same run,
and prints both times and their ratio (the issue asks >= 5x, goal 25x).

    python benchmarks/bench_evaluate.py [--cad FILE] [--points N] [--repeat R]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import cadadapt as ca
from cadadapt.cad import kernel

REPO = Path(__file__).resolve().parents[1]


def default_cad() -> Path:
    bundled = REPO / "step_models" / "f6_wingbody.step"
    return bundled if bundled.is_file() else REPO.parent / "shared" / "cad" / "onera-m6-sharp-te.stp"


def best_of(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cad", type=Path, default=default_cad())
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    cad = ca.load_cad(args.cad)
    face = max(cad.faces, key=lambda f: np.prod(f.n_poles))
    rng = np.random.default_rng(0)
    u0, u1, v0, v1 = face.uv_bounds
    uv = np.c_[rng.uniform(u0, u1, args.points), rng.uniform(v0, v1, args.points)]

    face.evaluate(uv[:16], 1)  # build the evaluator outside the timing
    t_ours = best_of(lambda: face.evaluate(uv, 1), args.repeat)
    t_occt = best_of(lambda: kernel.occt_evaluate(face._occ_face, uv, 1), 1)
    ours = face.evaluate(uv[:1000], 1)
    ref = kernel.occt_evaluate(face._occ_face, uv[:1000], 1)
    err = max(float(np.abs(a - b).max()) for a, b in zip(ours, ref)) / cad.size

    print(f"model        {args.cad.name}: face {face.index} ({face.surface_type}, degree "
          f"{face.degree[0]}x{face.degree[1]}, {face.n_poles[0]}x{face.n_poles[1]} poles, "
          f"{'rational' if face.rational else 'polynomial'})")
    print(f"points       {args.points:,} (order 1: S, Su, Sv)")
    print(f"cadadapt     {t_ours:.3f} s  ({args.points / t_ours / 1e6:.2f} M points/s, best of {args.repeat})")
    print(f"OCCT D1 loop {t_occt:.3f} s  (baseline, same run)")
    print(f"ratio        {t_occt / t_ours:.1f}x faster (issue: >= 5x, goal 25x)")
    print(f"max |diff|   {err:.1e} L")


if __name__ == "__main__":
    main()
