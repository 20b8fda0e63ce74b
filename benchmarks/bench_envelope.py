"""Issue 12's envelope: seeded random motions of the wing on the bundled wing-body.

    python benchmarks/bench_envelope.py [--n 10] [--vertices 6000] [--cad FILE] [--scale 1.0] [--method nurbs rbf]

For each kind (translations up to 10 % of the root chord, rotations up to 5
degrees through the root, root bumps up to 10 % of the chord, FFD lattices up to
5 %), prints how many cases each method gets valid, the reasons of the others,
and an independent check of the valid ones (OCCT's projection of every vertex
onto its deformed faces, corners on their three faces).
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

import cadadapt as ca  # noqa: E402
from cadadapt.adaptation.nurbs import Adapter  # noqa: E402
from cadadapt.adaptation.rbf_method import RBFAdapter  # noqa: E402
from cadadapt.grid.mesh import mesh_surface  # noqa: E402

from _cases import envelope_cases, independent_check  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cad", type=Path, default=REPO / "step_models" / "f6_wingbody_coarse.step")
    ap.add_argument("--vertices", type=int, default=6000)
    ap.add_argument("--n", type=int, default=10, help="cases per kind")
    ap.add_argument("--scale", type=float, default=1.0, help="fraction of the envelope's magnitudes")
    ap.add_argument("--method", nargs="+", default=["nurbs", "rbf"])
    ap.add_argument("--seed", type=int, default=12)
    ap.add_argument("--no-check", action="store_true", help="skip the independent OCCT check")
    args = ap.parse_args(argv)
    cad = ca.load_cad(args.cad)
    m = mesh_surface(cad, vertices=args.vertices)
    cases = envelope_cases(cad, np.random.default_rng(args.seed), args.n, args.scale)
    print(f"{args.cad.name}: {m.grid.n_vertices:,} vertices, {len(cases)} cases ({args.n} per kind, seed {args.seed})")
    for method in args.method:
        t0 = time.perf_counter()
        ad = Adapter(cad, m.grid) if method == "nurbs" else RBFAdapter(cad, m.grid)
        counts = collections.defaultdict(lambda: [0, 0, 0])       # valid, total, independent failures
        reasons = collections.Counter()
        for kind, mag, defs in cases:
            res = ad.adapt(defs)
            c = counts[kind]
            c[1] += 1
            if res.valid:
                c[0] += 1
                if not args.no_check:
                    bad = independent_check(cad, res)
                    if bad:
                        c[2] += 1
                        reasons[f"{kind}: reported valid but {bad[0]}"] += 1
            else:
                for r in res.report["reasons"]:
                    reasons[f"{kind}: {r.split(':')[0][:90]}"] += 1
        dt = time.perf_counter() - t0
        print(f"\n{method.upper()} ({dt:.1f} s)")
        for kind, (v, n, bad) in counts.items():
            print(f"  {kind:<10} {v}/{n} valid ({100.0 * v / n:.0f} %)" + (f", {bad} of them failing the independent check" if bad else ""))
        for r, k in reasons.most_common(12):
            print(f"    {k:3d} x {r}")


if __name__ == "__main__":
    main()
