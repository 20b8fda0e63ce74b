"""Benchmark: gmsh surface grid of the F6-like model at the paper's scale.

    python benchmarks/bench_mesh.py [--vertices 56000] [--cad FILE]

Prints the vertex count, the meshing time (issue: 56,000 +- 15 % vertices
in <= 60 s on 2 cores) and the worst CAD deviation of the vertices.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cadadapt as ca
from cadadapt.grid.mesh import mesh_surface

REPO = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cad", type=Path, default=REPO / "step_models" / "f6_wingbody.step")
    ap.add_argument("--vertices", type=int, default=56000)
    args = ap.parse_args(argv)
    cad = ca.load_cad(args.cad)
    t0 = time.perf_counter()
    mesh = mesh_surface(cad, vertices=args.vertices)
    dt = time.perf_counter() - t0
    s = mesh.stats
    print(f"model          {args.cad.name} (L = {cad.size:.6g})")
    print(f"vertices       {s['n_vertices']:,} (asked {args.vertices:,}: {100 * (s['n_vertices'] / args.vertices - 1):+.1f} %)")
    print(f"triangles      {s['n_triangles']:,}")
    print(f"time           {dt:.1f} s (issue: <= 60 s); gmsh passes: "
          + ", ".join(f"H={p['size']:.3g} -> {p['vertices']:,} in {p['seconds']:.1f} s" for p in s["passes"]))
    print(f"CAD deviation  {s['max_cad_deviation_over_L']:.1e} L (issue: <= 1e-9 L)")


if __name__ == "__main__":
    main()
