"""Benchmark: propagation of a wall displacement into a ~1,000,000-node volume grid.

    python benchmarks/bench_volume.py [--body-size 3] [--far-size 9.2] [--cache DIR]

The volume grid is a real gmsh tetrahedral grid of the box y >= 0 (1.5 times
the body's extent, symmetry plane y = 0) minus the F6-like wing-body, sized
``--body-size`` on the body growing to ``--far-size`` (defaults: about a
million nodes; generated in a child process, not timed, about a minute;
``--cache`` keeps it for the next run). Its wall triangles are the surface
grid (surface and volume share their vertices), associated with the CAD
(``ca.associate``) and adapted with the NURBS method to a bump on the upper
inboard wing patch (face 0). What is timed is one call of
:func:`cadadapt.adaptation.volume.propagate` on the whole volume: topology, wall
matching, the greedy RBF, its evaluation at every node, the near-wall
correction and the inverted-cell check (issue 19: <= 10 s and <= 3 GB on
2 cores). Besides its wall time it prints the CPU seconds of all its
threads (less sensitive to a shared machine's load than the wall time)
and the process's peak RSS against the 3 GB.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import time
import tracemalloc
from pathlib import Path

import numpy as np

import cadadapt as ca
from cadadapt.adaptation.deform import parse_deformations
from cadadapt.adaptation.volume import propagate

REPO = Path(__file__).resolve().parents[1]
GOAL_S = 10.0      # issue 19, point 3
GOAL_GB = 3.0


def _gmsh_volume(cad_path: str, body_size: float, far_size: float, out: str) -> None:
    """The volume grid of :func:`cadadapt.grid.mesh.mesh_volume`, saved to ``out`` (.npz)."""
    from cadadapt.grid.mesh import mesh_volume

    v = mesh_volume(cad_path, body_size=body_size, far_size=far_size, grading=150.0, threads=2)
    np.savez(out, points=v.points, tets=v.tets, wall_tris=v.wall_triangles)


def volume_grid(cad_path: Path, body_size: float, far_size: float, cache: Path | None):
    import tempfile

    import pyvista as pv

    name = f"{cad_path.stem}_b{body_size:g}_f{far_size:g}.npz"
    folder = cache or Path(tempfile.mkdtemp(prefix="bench_volume_"))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    t0 = time.perf_counter()
    if not path.exists():
        # A child process: gmsh's memory does not count in this one's peak.
        p = mp.get_context("spawn").Process(target=_gmsh_volume, args=(str(cad_path), body_size, far_size, str(path)))
        p.start()
        p.join()
        if p.exitcode != 0 or not path.exists():
            raise SystemExit(f"gmsh failed to mesh the volume (exit {p.exitcode})")
    data = np.load(path)
    points, tets, tris = data["points"], data["tets"], data["wall_tris"]
    t_mesh = time.perf_counter() - t0
    volume = pv.UnstructuredGrid(np.c_[np.full(len(tets), 4), tets].ravel(),
                                 np.full(len(tets), pv.CellType.TETRA, dtype=np.uint8), points)
    nodes, local = np.unique(tris, return_inverse=True)
    surf = pv.UnstructuredGrid(np.c_[np.full(len(tris), 3), local.reshape(-1, 3)].ravel(),
                               np.full(len(tris), pv.CellType.TRIANGLE, dtype=np.uint8), points[nodes])
    return volume, surf, nodes, t_mesh


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # The coarse model by default (its 1M-node grid meshes in ~45 s); the
    # fine one works too (--cad step_models/f6_wingbody.step).
    ap.add_argument("--cad", type=Path, default=REPO / "step_models" / "f6_wingbody_coarse.step")
    ap.add_argument("--body-size", type=float, default=3.0, help="cell size on the body (mm)")
    ap.add_argument("--far-size", type=float, default=9.2, help="cell size away from the body (mm)")
    ap.add_argument("--amplitude", type=float, default=8.0, help="bump amplitude on face 0 (mm)")
    ap.add_argument("--cache", type=Path, default=None, help="folder keeping the generated volume grid")
    args = ap.parse_args(argv)

    volume, surf, nodes, t_mesh = volume_grid(args.cad, args.body_size, args.far_size, args.cache)
    cad = ca.load_cad(args.cad)
    t0 = time.perf_counter()
    surf = ca.associate(surf, cad)
    t_assoc = time.perf_counter() - t0
    defs = parse_deformations({"deform": [{"kind": "bump", "faces": [0], "amplitude": args.amplitude,
                                           "direction": [0, 0, 1], "chord_axis": [1, 0, 0], "profile": "sine",
                                           "taper_axis": [0, 1, 0]}]})
    t0 = time.perf_counter()
    res = ca.adapt(surf, cad, defs, method="nurbs")
    t_adapt = time.perf_counter() - t0
    p0, p1 = np.asarray(surf.points), np.asarray(res.grid.points)

    load = os.getloadavg()[0]
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    tracemalloc.start()
    t0, c0 = time.perf_counter(), time.process_time()
    out, rep = propagate(volume, p0, p1, model_size=cad.size)
    t_prop, c_prop = time.perf_counter() - t0, time.process_time() - c0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    wall = np.zeros(volume.n_points, dtype=bool)
    wall[nodes] = True
    moved = np.linalg.norm(np.asarray(out.points) - np.asarray(volume.points), axis=1)
    dw = np.linalg.norm(p1 - p0, axis=1)
    print(f"volume grid       {rep['n_nodes']:,} nodes, {rep['n_cells']:,} tetrahedra (gmsh, {args.cad.name}, "
          f"{args.body_size:g} mm on the body to {args.far_size:g} mm; generated/loaded in {t_mesh:.1f} s, not timed)")
    print(f"wall              {surf.n_points:,} surface vertices = {rep['n_wall_nodes']:,} wall nodes; "
          f"{rep['n_fixed_boundary_nodes']:,} fixed boundary nodes; {rep['n_interior_nodes']:,} interior")
    print(f"surface adapted   NURBS bump a = {args.amplitude:g} mm on face 0: valid {res.valid}, "
          f"max wall displacement {dw.max():.3f} mm (associate {t_assoc:.1f} s, adapt {t_adapt:.1f} s, not timed)")
    print(f"propagate         {t_prop:.2f} s, {c_prop:.2f} CPU s  (goal {GOAL_S:.0f} s: {t_prop / GOAL_S:.2f} of it; "
          f"load average {load:.1f} on {os.cpu_count()} cores when it started, {os.getloadavg()[0]:.1f} at its end)")
    print("  stages          " + ", ".join(f"{k} {v:.2f} s" for k, v in rep["timings_s"].items()))
    print(f"RBF               {rep['n_centres']:,} centres from {rep['n_candidates']['wall']:,} wall + "
          f"{rep['n_candidates']['fixed']:,} fixed candidates; max error at the candidates "
          f"{rep['rbf_max_error']:.3e} mm ({rep['rbf_max_error'] / max(dw.max(), 1e-300):.1e} of the max "
          f"displacement); largest boundary residual corrected {rep['boundary_residual_max']:.3e} mm "
          f"(radius {rep['correction_radius']:.3g} mm)")
    bad = np.asarray(rep["inverted_cells"], dtype=np.int64)
    all_wall = int(wall[volume.cell_connectivity.reshape(-1, 4)[bad]].all(axis=1).sum()) if len(bad) else 0
    print(f"quality           {rep['n_inverted']} inverted cells (of the {len(bad)} listed, {all_wall} have "
          f"wall nodes only), "
          f"min corner volume ratio "
          f"{rep['min_corner_volume_ratio']:.3f}; interior max displacement "
          f"{moved[~wall].max() if (~wall).any() else 0:.3f} mm")
    print(f"memory            peak traced (numpy) during propagate {peak / 2**20:,.0f} MiB; process peak RSS "
          f"{rss1:,.0f} MiB (before propagate {rss0:,.0f} MiB; goal {GOAL_GB:g} GB: "
          f"{rss1 * 2**20 / (GOAL_GB * 1e9):.2f} of it)")


if __name__ == "__main__":
    main()
