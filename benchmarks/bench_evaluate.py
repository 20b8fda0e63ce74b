"""Benchmark: compiled NURBS evaluation against a Python loop over OCCT.

Evaluates order 1 (S, Su, Sv) at N random parameters (default 200,000) on
a bicubic face of the bundled F6 (the one with the most poles), and on a
rational degree 13 x 6 face of a lofted fuselage (built with OCCT, written
as STEP and read back), with ``Face.evaluate`` and, in the same run, with a
per-point loop over OCCT's ``BRepAdaptor_Surface.D1`` (the baseline) and
with scipy's ``NdBSpline`` in three passes (the evaluator before issue 19).
Prints each time and its ratio to the OCCT loop (issue 19: >= 25x on the
bicubic face, >= 10x on the 13 x 6 face), orders 0 and 2 too, and the
largest difference from OCCT.

    python benchmarks/bench_evaluate.py [--cad FILE] [--points N] [--repeat R]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.interpolate import NdBSpline

import cadadapt as ca
from cadadapt.cad import kernel

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from synthetic import bspline_face_step, lofted_fuselage_surface  # noqa: E402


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


def scipy_three_passes(face):
    """The evaluator before issue 19: NdBSpline once per derivative."""
    coef = face.poles if not face.rational else np.concatenate(
        [face.poles * face.weights[..., None], face.weights[..., None]], axis=-1)
    spl = NdBSpline((face.full_knots_u, face.full_knots_v), coef, face.degree)

    def run(uv):
        raw = [spl(uv, nu=d) for d in ((0, 0), (1, 0), (0, 1))]
        if face.rational:
            w = raw[0][:, 3:4]
            s = raw[0][:, :3] / w
            return s, (raw[1][:, :3] - raw[1][:, 3:4] * s) / w, (raw[2][:, :3] - raw[2][:, 3:4] * s) / w
        return raw
    return run


def bench_face(label, face, size, n, repeat, occt_points):
    rng = np.random.default_rng(0)
    u0, u1, v0, v1 = face.uv_bounds
    uv = np.c_[rng.uniform(u0, u1, n), rng.uniform(v0, v1, n)]
    face.evaluate(uv[:16], 2)  # the compiled kernels are loaded outside the timing
    t = {order: best_of(lambda: face.evaluate(uv, order), repeat) for order in (0, 1, 2)}
    sub = uv[:occt_points]
    t_occt = best_of(lambda: kernel.occt_evaluate(face._occ_face, sub, 1), 1) * n / len(sub)
    old = scipy_three_passes(face)
    t_scipy = best_of(lambda: old(uv), 1)
    ours, ref = face.evaluate(uv[:2000], 1), kernel.occt_evaluate(face._occ_face, uv[:2000], 1)
    err = max(float(np.abs(a - b).max()) for a, b in zip(ours, ref)) / size
    print(f"{label}: face {face.index} ({face.surface_type}, degree {face.degree[0]}x{face.degree[1]}, "
          f"{face.n_poles[0]}x{face.n_poles[1]} poles, {'rational' if face.rational else 'polynomial'})")
    print(f"  cadadapt order 1   {t[1]:.4f} s  ({n / t[1] / 1e6:5.2f} M points/s, {1e9 * t[1] / n:5.0f} ns/point)"
          f"   {t_occt / t[1]:6.1f}x the OCCT D1 loop")
    print(f"  cadadapt order 0   {t[0]:.4f} s  ({1e9 * t[0] / n:5.0f} ns/point)")
    print(f"  cadadapt order 2   {t[2]:.4f} s  ({1e9 * t[2] / n:5.0f} ns/point)")
    print(f"  OCCT D1 loop       {t_occt:.4f} s  (baseline, same run"
          + (f", {len(sub):,} points scaled)" if len(sub) < n else ")"))
    print(f"  scipy NdBSpline x3 {t_scipy:.4f} s  (the evaluator before issue 19: "
          f"{t_occt / t_scipy:.1f}x the OCCT loop; the kernel is {t_scipy / t[1]:.1f}x it)")
    print(f"  max |diff| to OCCT {err:.1e} L" + ("  (OCCT's own rounding at this degree: tests/test_evaluate.py "
                                                "checks both against exact rational arithmetic)" if max(face.degree) > 5 else ""))
    return t_occt / t[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cad", type=Path, default=default_cad())
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--occt-points", type=int, default=50_000, help="the OCCT loop on this many (scaled)")
    args = ap.parse_args(argv)

    cad = ca.load_cad(args.cad)
    cubic = [f for f in cad.faces if f.degree == (3, 3)] or list(cad.faces)
    face = max(cubic, key=lambda f: np.prod(f.n_poles))
    print(f"points  {args.points:,} (order 1: S, Su, Sv), best of {args.repeat}; {args.cad.name}")
    r1 = bench_face("bicubic", face, cad.size, args.points, args.repeat, args.occt_points)
    with tempfile.TemporaryDirectory() as tmp:
        spec = lofted_fuselage_surface(np.random.default_rng(13))
        fus = ca.load_cad(bspline_face_step(Path(tmp) / "fuselage.step", **spec))
        r2 = bench_face("lofted fuselage", fus.faces[0], fus.size, args.points, args.repeat, args.occt_points)
    print(f"ratio   bicubic {r1:.1f}x (issue 19: >= 25x), degree 13x6 {r2:.1f}x (>= 10x) the OCCT D1 loop")


if __name__ == "__main__":
    main()
