"""Benchmark: point inversion of the 56k-vertex F6-like grid.

    python benchmarks/bench_associate.py [--vertices 56000] [--baseline-sample N]

The grid is meshed with gmsh and stripped of its association; then the
whole association (seeding included) is timed against a per-vertex loop of
OCCT's GeomAPI_ProjectPointOnSurf onto the *correct* face, in the same run
(issue: >= 10x faster, goal 25x; peak memory <= 2 GB). With
``--baseline-sample N`` the OCCT loop runs on N vertices and is scaled.
"""

from __future__ import annotations

import argparse
import resource
import time
import tracemalloc
from pathlib import Path

import numpy as np

import cadadapt as ca
from cadadapt.adaptation.associate import invert_points
from cadadapt.grid.mesh import mesh_surface

REPO = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cad", type=Path, default=REPO / "step_models" / "f6_wingbody.step")
    ap.add_argument("--vertices", type=int, default=56000)
    ap.add_argument("--baseline-sample", type=int, default=0, help="OCCT loop on this many vertices (0: all)")
    args = ap.parse_args(argv)

    cad = ca.load_cad(args.cad)
    mesh = mesh_surface(cad, vertices=args.vertices)
    pts, truth = mesh.grid.points, mesh.grid.association.cad_face
    n = len(pts)

    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        inv = invert_points(cad, pts)
        times.append(time.perf_counter() - t0)
    t_ours = min(times)
    # Memory in a separate call: tracemalloc slows numpy down.
    tracemalloc.start()
    invert_points(cad, pts)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    idx = np.arange(n)
    if args.baseline_sample and args.baseline_sample < n:
        idx = np.random.default_rng(0).choice(n, args.baseline_sample, replace=False)
    t0 = time.perf_counter()
    for f in np.unique(truth[idx]):
        sel = idx[truth[idx] == f]
        cad.faces[f].project_occt(pts[sel])
    t_occt = (time.perf_counter() - t0) * n / len(idx)

    right = (inv.cad_face == mesh.grid.association.cad_face) | (inv.cad_face == mesh.grid.association.cad_face2) | (
        (inv.cad_face2 >= 0) & ((inv.cad_face2 == mesh.grid.association.cad_face) | (inv.cad_face2 == mesh.grid.association.cad_face2)))
    print(f"grid            {n:,} vertices of {args.cad.name}")
    print(f"cadadapt        {t_ours:.2f} s for the whole association, best of 2 "
          f"(seed tree {inv.stats['timings_s']['seed_tree']:.2f} s, Newton {inv.stats['timings_s']['newton']:.2f} s)")
    print(f"OCCT loop       {t_occt:.2f} s (GeomAPI_ProjectPointOnSurf onto the correct face"
          + (f", {len(idx):,} vertices scaled" if len(idx) < n else "") + ")")
    print(f"ratio           {t_occt / t_ours:.1f}x faster (issue: >= 10x, goal 25x)")
    print(f"peak memory     {peak / 2**20:.0f} MiB in the association (numpy, tracemalloc); "
          f"process max RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10:.0f} MiB (issue: <= 2 GB)")
    print(f"candidates      {inv.stats['n_candidates']:,} (vertex, face) pairs")
    print(f"right face      {100 * right.mean():.3f} %, off CAD {inv.stats['n_off_cad']}, "
          f"max distance {inv.stats['max_distance_over_L']:.1e} L")


if __name__ == "__main__":
    main()
