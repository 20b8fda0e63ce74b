"""Benchmark: point inversion of the 56k-vertex F6-like grid.

    python benchmarks/bench_associate.py [--vertices 56000] [--baseline-sample N]

The grid is meshed with gmsh and stripped of its association; then the
whole association (seeding included) is timed against a per-vertex loop of
OCCT's GeomAPI_ProjectPointOnSurf onto the *correct* face, in the same run
(issue 15: >= 25x less time; peak memory <= 2 GB). Every timing is printed
with its ratio to that loop. The same grid as STL (float32 coordinates) is
associated too, and the figures of both against gmsh's own association are
printed: right face, all faces on edges and corners, and the largest
distance of a slot's point from its vertex beyond the vertex's own distance
(its float32 rounding). With ``--baseline-sample N`` the OCCT loop runs on N
vertices and is scaled.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

import cadadapt as ca
from cadadapt.adaptation.associate import SeedTree, invert_points
from cadadapt.grid.mesh import mesh_surface

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from foreign import figures, foreign_points  # noqa: E402  (the tests' own figures)


def other_baselines(cad, pts, truth, idx):
    """Two faster OCCT loops onto the right face: the projector initialised
    once per face (``Perform`` per vertex) and ``ShapeAnalysis_Surface.ValueOfUV``
    (seeded by its own grid, one analyser per face). Seconds for ``idx``."""
    from OCP.BRep import BRep_Tool
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.gp import gp_Pnt
    from OCP.ShapeAnalysis import ShapeAnalysis_Surface

    t_once = t_vuv = 0.0
    for f in np.unique(truth[idx]):
        sel = idx[truth[idx] == f]
        surf = BRep_Tool.Surface_s(cad.faces[f]._occ_face)
        u0, u1, v0, v1 = cad.faces[f].uv_bounds
        t0 = time.perf_counter()
        proj = GeomAPI_ProjectPointOnSurf(gp_Pnt(*map(float, pts[sel[0]])), surf)
        for x in pts[sel]:
            proj.Perform(gp_Pnt(*map(float, x)))
            if proj.NbPoints():
                proj.LowerDistanceParameters()
        t_once += time.perf_counter() - t0
        t0 = time.perf_counter()
        sas = ShapeAnalysis_Surface(surf)
        tol = 1e-9 * cad.size
        for x in pts[sel]:
            sas.ValueOfUV(gp_Pnt(*map(float, x)), tol)
        t_vuv += time.perf_counter() - t0
    return t_once, t_vuv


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

    # The baseline first: OCCT's projector onto the right face, per vertex.
    idx = np.arange(n)
    if args.baseline_sample and args.baseline_sample < n:
        idx = np.random.default_rng(0).choice(n, args.baseline_sample, replace=False)
    t0 = time.perf_counter()
    for f in np.unique(truth[idx]):
        sel = idx[truth[idx] == f]
        cad.faces[f].project_occt(pts[sel])
    t_occt = (time.perf_counter() - t0) * n / len(idx)
    t_once, t_vuv = other_baselines(cad, pts, truth, idx)
    t_once, t_vuv = t_once * n / len(idx), t_vuv * n / len(idx)

    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        inv = invert_points(cad, pts)
        times.append(time.perf_counter() - t0)
    t_ours = min(times)
    tree = SeedTree.build(cad)
    t0 = time.perf_counter()
    invert_points(cad, pts, seed_tree=tree)
    t_reuse = time.perf_counter() - t0
    # Memory in a separate call: tracemalloc slows numpy down.
    tracemalloc.start()
    invert_points(cad, pts)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    with tempfile.TemporaryDirectory() as tmp:
        stl_points, _, _ = foreign_points(mesh, "stl", Path(tmp))
    t0 = time.perf_counter()
    inv_stl = invert_points(cad, stl_points)
    t_stl = time.perf_counter() - t0

    def ratio(t):
        return (f"{t:6.2f} s   {t_occt / t:5.1f}x less than the OCCT loop, {t_once / t:4.1f}x the projector "
                f"initialised per face, {t_vuv / t:4.1f}x ValueOfUV")

    tm = inv.stats["timings_s"]
    print(f"grid              {n:,} vertices of {args.cad.name}")
    print(f"OCCT loop         {t_occt:6.2f} s   (GeomAPI_ProjectPointOnSurf onto the right face"
          + (f", {len(idx):,} vertices scaled)" if len(idx) < n else ")"))
    print(f"  Init per face   {t_once:6.2f} s   (GeomAPI_ProjectPointOnSurf initialised once per face, Perform per vertex)")
    print(f"  ValueOfUV       {t_vuv:6.2f} s   (ShapeAnalysis_Surface.ValueOfUV per vertex, one analyser per face)")
    print(f"association       {ratio(t_ours)} (whole, best of 2; issue 19: >= 60x the OCCT loop, >= 10x ValueOfUV)")
    print(f"  seed tree       {ratio(tm['seed_tree'])}")
    print(f"  projections     {ratio(tm['newton'])}")
    print(f"  edges, corners  {ratio(tm['total'] - tm['seed_tree'] - tm['seed'] - tm['newton'])}")
    print(f"  seed tree kept  {ratio(t_reuse)} (a second grid of the same CAD)")
    print(f"the grid as STL   {ratio(t_stl)} (float32 coordinates)")
    print(f"peak memory       {peak / 2**20:.0f} MiB in the association (numpy, tracemalloc); "
          f"process max RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10:.0f} MiB (issue: <= 2 GB)")
    print(f"candidates        {inv.stats['n_candidates']:,} (vertex, face) pairs")
    for name, p, result in (("gmsh grid", pts, inv), ("as STL", stl_points, inv_stl)):
        fig = figures(cad, mesh, p, result.faces, result.uv)
        print(f"{name:17s} right face {100 * fig.right_face:.3f} % (>= 99.9), all faces on {fig.n_edge} edge and "
              f"corner vertices {100 * fig.both_faces:.2f} % (>= 99.5), S(u, v) beyond the vertex's own distance "
              f"{fig.excess:.1e} L (<= 1e-10), off CAD {fig.n_off}")


if __name__ == "__main__":
    main()
