"""Pictures of the bundled model and its gmsh grid for step_models/README.md.

    python step_models/make_pictures.py

Meshes the fine F6-like model at the paper's scale (56,000 vertices) and
renders the whole half model and the wing-fuselage junction, coloured by CAD
face.
"""

from pathlib import Path

import cadadapt as ca
from cadadapt.grid.mesh import mesh_surface
from cadadapt.viz import render_grid

HERE = Path(__file__).resolve().parent


def main():
    cad = ca.load_cad(HERE / "f6_wingbody.step")
    mesh = mesh_surface(cad, vertices=56000)
    render_grid(mesh, HERE / "f6_wingbody_grid.png", view=((-0.45, 1.0, 0.8), (0, 0, 1)), zoom=1.3,
                title=f"F6-like wing-body, {mesh.n_vertices:,} vertices, coloured by CAD face")
    render_grid(mesh, HERE / "f6_wingbody_junction.png", focus=(510.0, 72.0, -28.0),
                view=((-0.3, 0.8, 1.0), (0, 0, 1)), zoom=4.0,
                title="wing-fuselage junction (upper side)")
    print(mesh.stats["n_vertices"], "vertices")


if __name__ == "__main__":
    main()
