"""The springs' factorisation in the first NURBS adaptation (issue 19, point 5).

    python benchmarks/bench_springs.py [--vertices 56000 220000] [--cache DIR] [--repeat 3]

The first adaptation factorises the spring systems (eq. 8, section 2.4) of
the faces the deformation moves (:class:`cadadapt.adaptation.smooth.FaceSmoother`).
For each F6 grid this times, alternating, the first and a further
adaptation (the paper's bump, checks excluded) with the library's
factorisation (nested dissection order from ``smooth._DISSECTION_FROM`` free
vertices) and with the baseline, SuperLU's minimum degree order
(``MMD_AT_PLUS_A``) on every face, as before (swapped in here, not in the
library); then each factorised face's factorisation and 3-column
solve by both, their fill, and the largest difference of their solutions
(relative). The growth of every figure between successive sizes closes the
output (issue 19: <= 4.5x per 4x the vertices). Each time is the least of
``--repeat`` runs (fresh adapters each time); ``--cache DIR`` as
:mod:`bench_growth` (the 220k grid takes ~25 min to mesh).
"""

from __future__ import annotations

import argparse
import os
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np
from scipy.sparse.linalg import splu

import cadadapt as ca
from cadadapt.adaptation import smooth
from cadadapt.adaptation.nurbs import Adapter
from cadadapt.demo import paper_bump

from _cases import meshed_grid

REPO = Path(__file__).resolve().parents[1]
LIBRARY_LU = smooth.FaceSmoother._lu


def _mmd(matrix):
    """The baseline: SuperLU's minimum degree order on A + A^T."""
    return splu(matrix, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})


def _fill(factor) -> int:
    """nnz of L + U (of the permuted matrix's, for the ordered factorisation)."""
    lu = factor.lu if isinstance(factor, smooth._OrderedLU) else factor
    return lu.L.nnz + lu.U.nnz


def _baseline_lu(sm):
    if sm._factor is None and sm._matrix is not None:
        sm._factor = _mmd(sm._matrix)
    return sm._factor


@contextmanager
def baseline():
    """FaceSmoother factorising as before (the order of SuperLU), for the baseline's runs."""
    smooth.FaceSmoother._lu = property(_baseline_lu)
    try:
        yield
    finally:
        smooth.FaceSmoother._lu = LIBRARY_LU


def _least(fn, repeat):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def adaptations(cad, grid, bump, repeat):
    """{"first", "further"} least seconds of each over ``repeat`` fresh adapters,
    the library's and the baseline's runs alternating."""
    out = {k: {"first": np.inf, "further": np.inf} for k in ("library", "baseline")}
    for _ in range(repeat):
        for kind in ("baseline", "library"):
            ad = Adapter(cad, grid)
            with baseline() if kind == "baseline" else nullcontext():
                t0 = time.perf_counter()
                ad.adapt(bump, check=False)
                t1 = time.perf_counter()
                ad.adapt(bump, check=False)
                t2 = time.perf_counter()
            out[kind]["first"] = min(out[kind]["first"], t1 - t0)
            out[kind]["further"] = min(out[kind]["further"], t2 - t1)
    return out, ad


def factorisations(ad, repeat):
    """Per factorised face: seconds of both factorisations and 3-column
    solves, their fill (nnz of L + U) and the solutions' largest difference."""
    rows = {}
    for f, sm in ad.smoothing.smoothers.items():
        if sm._factor is None:
            continue
        m = sm._matrix
        rhs = np.random.default_rng(0).standard_normal((m.shape[0], 3))
        fresh = lambda: smooth.FaceSmoother(sm.face, sm.vertices, sm.free, m, sm._coupling, sm._coords)  # noqa: E731
        new, old = fresh()._lu, _mmd(m)
        x_new, x_old = new.solve(rhs), old.solve(rhs)
        rows[f] = {
            "n": m.shape[0],
            "factor": (_least(lambda: fresh()._lu, repeat), _least(lambda: _mmd(m), repeat)),
            "solve": (_least(lambda: new.solve(rhs), repeat), _least(lambda: old.solve(rhs), repeat)),
            "fill": (_fill(new), _fill(old)),
            "difference": float(np.abs(x_new - x_old).max() / np.abs(x_old).max()),
        }
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cad", type=Path, default=REPO / "step_models" / "f6_wingbody.step")
    ap.add_argument("--vertices", type=int, nargs="+", default=[56000, 220000])
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    cad = ca.load_cad(args.cad)
    bump, _ = paper_bump(cad)
    grids = [meshed_grid(cad, args.cad, nv, args.cache) for nv in args.vertices]
    warm = Adapter(cad, min(grids, key=lambda g: g.n_vertices))       # compiled kernels loaded, untimed
    warm.adapt(bump, check=False)
    results = []
    for grid in grids:
        runs, ad = adaptations(cad, grid, bump, args.repeat)
        rows = factorisations(ad, args.repeat)
        results.append((grid.n_vertices, runs, rows))
        new, old = runs["library"], runs["baseline"]
        print(f"{grid.n_vertices:,} vertices (load average {os.getloadavg()[0]:.1f}):")
        for k in ("first", "further"):
            print(f"  {k:<7} adaptation {new[k]:.3f} s, baseline {old[k]:.3f} s ({new[k] / old[k]:.2f}x)")
        for f, r in rows.items():
            (fn, fo), (sn, so), (nn, no) = r["factor"], r["solve"], r["fill"]
            print(f"  face {f} ({r['n']:,} free vertices): factorisation {fn:.4f} s, baseline {fo:.4f} s "
                  f"({fn / fo:.2f}x); 3-column solve {sn:.4f} s, baseline {so:.4f} s ({sn / so:.2f}x); "
                  f"fill {nn:,} vs {no:,} ({nn / no:.2f}x); solutions differ by {r['difference']:.1e} (relative)")
    for (n1, r1, f1), (n2, r2, f2) in zip(results, results[1:]):
        print(f"{n1:,} -> {n2:,} vertices ({n2 / n1:.2f}x; issue: <= 4.5x per 4x):")
        for kind in ("library", "baseline"):
            for k in ("first", "further"):
                print(f"  {kind:<8} {k:<7} adaptation {r1[kind][k]:.3f} -> {r2[kind][k]:.3f} s "
                      f"({r2[kind][k] / r1[kind][k]:.2f}x)")
        for j, kind in enumerate(("library", "baseline")):
            a = sum(r["factor"][j] for r in f1.values())
            b = sum(r["factor"][j] for r in f2.values())
            print(f"  {kind:<8} factorisations {a:.4f} -> {b:.4f} s ({b / a:.2f}x)")


if __name__ == "__main__":
    main()
