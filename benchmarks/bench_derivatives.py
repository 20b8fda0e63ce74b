"""Cost of the derivatives of the NURBS and RBF adaptations (issue 20).

    python benchmarks/bench_derivatives.py [--vertices 56000] [--repeat 3] [--method nurbs rbf]
                                           [--volume BODY_SIZE]

On the F6-like model: one adaptation, a jvp (one design direction; issue:
<= the cost of one adaptation) and a vjp with 100 design variables (a
translation, a rotation and a 2 x 4 x 4 FFD lattice over the wing; issue:
<= 1 s after one adapt), against the baseline of central finite differences
(two adaptations per design variable), measured in the same run. Both
methods by default (``--method`` one of them alone); the RBF adapter has a
fixed radius (the same interpolated vertices and centres from one design to
the next), and its jvp and vjp reuse the adaptation's primal at the same
design (:attr:`cadadapt.RBFAdapter.adapted`).

``--volume BODY_SIZE``: a gmsh volume grid around the model instead (cells
of BODY_SIZE model units on the body, its wall the surface grid; --vertices
is then ignored), moved with the surface (``volume=``): the same figures
with the volume's nodes (the jvp gives both tangents, the vjp takes weights
of both).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

import cadadapt as ca
from cadadapt.adaptation.deform import parse_deformations
from cadadapt.adaptation.nurbs import Adapter
from cadadapt.adaptation.rbf import RBFOptions
from cadadapt.adaptation.rbf_method import RBFAdapter
from cadadapt.grid.mesh import mesh_surface

REPO = Path(__file__).resolve().parents[1]


def spec(cad):
    L = cad.size
    wing = [f for f in cad.faces if f.component == "wing"]
    lo, hi = np.min([f.bbox[0] for f in wing], axis=0), np.max([f.bbox[1] for f in wing], axis=0)
    pad = 0.05 * (hi - lo)
    lattice = np.zeros((2, 4, 4, 3))
    lattice[:, :, 3, 2] = 2e-3 * L
    return parse_deformations({"deform": [
        {"kind": "translate", "component": "wing", "vector": [2e-3 * L, 0.0, 1e-3 * L]},
        {"kind": "rotate", "component": "wing", "axis": [0, 1, 0], "angle_deg": 0.5, "center": lo.tolist()},
        {"kind": "ffd", "component": "wing", "box": [(lo - pad).tolist(), (hi + pad).tolist()], "shape": [2, 4, 4],
         "displacements": lattice.tolist()}]})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cad", type=Path, default=REPO / "step_models" / "f6_wingbody.step")
    ap.add_argument("--vertices", type=int, default=56000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--method", choices=("nurbs", "rbf"), nargs="+", default=["nurbs", "rbf"])
    ap.add_argument("--volume", type=float, default=None, metavar="BODY_SIZE",
                    help="differentiate through a gmsh volume grid with cells of this size on the body")
    args = ap.parse_args(argv)
    cad = ca.load_cad(args.cad)
    vol = None
    if args.volume:
        from cadadapt.grid.mesh import mesh_volume

        t0 = time.perf_counter()
        vm = mesh_volume(args.cad, body_size=args.volume, far_size=10 * args.volume)
        vol, surf, _ = vm.to_pyvista()
        grid = ca.associate(surf, cad)
        print(f"volume grid {vol.n_points:,} nodes, wall {surf.n_points:,} vertices "
              f"({time.perf_counter() - t0:.0f} s to mesh and associate)")
    else:
        grid = mesh_surface(cad, vertices=args.vertices).grid
    for method in args.method:
        run(method, cad, grid, vol, args.repeat)
        # The machine may be shared: absolute seconds are upper bounds there.
        print("load average (1, 5, 15 min): " + " ".join(f"{x:.2f}" for x in os.getloadavg()))


def run(method, cad, grid, vol, repeat):
    """Print the figures of one method."""
    kw = {}
    if method == "rbf":
        # A fixed radius: the same interpolated vertices and centres from one design to the next.
        ad = RBFAdapter(cad, grid, options=RBFOptions(fixed_radius=0.1 * cad.size))
    else:
        ad = Adapter(cad, grid)
    defs = spec(cad)
    n = len(ca.design_vector(defs))
    rng = np.random.default_rng(20)
    dx = rng.normal(size=n)
    w = rng.normal(size=(ad.setup.n_vertices, 3))
    if vol is not None:
        kw = {"volume": vol}

    def best(f):
        """The best of ``--repeat`` runs (the machine may be shared)."""
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            out = f()
            times.append(time.perf_counter() - t0)
        return min(times), out

    ad.adapt(defs, check=False, **kw)                             # first-call costs (imports, caches) out
    t_adapt, res = best(lambda: ad.adapt(defs, check=False, **kw))
    t_jvp, (_, rep) = best(lambda: ad.jvp(defs, dx, return_report=True, **kw))
    if vol is not None:
        wv = rng.normal(size=(vol.n_points, 3))
        t_vjp, _ = best(lambda: ad.vjp(defs, w, w_volume=wv, **kw))
    else:
        t_vjp, _ = best(lambda: ad.vjp(defs, w))
    fd_one, fd_all = 2 * t_adapt, 2 * n * t_adapt
    print(f"{method} method; grid {ad.setup.n_vertices:,} vertices; {n} design variables; differentiable: "
          f"{rep['differentiable']} {rep['reasons']}; best of {repeat}")
    if vol is not None:
        print(f"with the volume's {vol.n_points:,} nodes (volume=): adapt, jvp and vjp include them")
    print(f"one adaptation    {t_adapt:.3f} s (checks off)")
    print(f"jvp               {t_jvp:.3f} s = {t_jvp / t_adapt:.2f} x one adaptation (issue: <= 1 x); "
          f"central difference along dx {fd_one:.3f} s (2 adaptations): {fd_one / t_jvp:.1f} x faster")
    print(f"vjp ({n} vars)    {t_vjp:.3f} s (issue: <= 1 s); central differences {fd_all:.1f} s "
          f"(2 x {n} adaptations): {fd_all / t_vjp:.0f} x faster")


if __name__ == "__main__":
    main()
