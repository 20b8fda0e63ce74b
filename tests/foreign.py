"""Grids this project did not make, made in the tests from the CAD, and the
figures of an association against the truth.

A gmsh grid of :func:`cadadapt.grid.mesh.mesh_surface` carries gmsh's own
faces per vertex (up to three) and lies on them to round-off: that is the
truth. What an engineer brings from another mesher is the same grid without
the association, as a file: written to VTU without the arrays (a mesher's
double-precision output), to STL (float32 coordinates, the vertices renumbered
on reading), or with noise of float32 arithmetic in a double file. The
figures compare what :func:`cadadapt.associate` finds on those with the truth,
the reference distances measured by OCCT (``GeomAPI_ProjectPointOnSurf``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

import cadadapt as ca
from cadadapt.grid import association, load_grid, save_grid, strip_association

#: The grid kinds of the issue, made by :func:`foreign_points`.
KINDS = ("vtu", "stl", "float32-noise")


def foreign_points(mesh, kind: str, tmp_path, seed: int = 7):
    """The points of ``mesh`` (a SurfaceMesh) as another mesher hands them
    over, in the mesh's vertex order, and the grid a user would load.

    ``"vtu"``: the grid without its association, written and read back;
    ``"stl"``: written as STL (float32) and read back (renumbered by the
    reader: matched back to the mesh's order by position); ``"float32-noise"``:
    every vertex moved by the noise of float32 arithmetic on its coordinates
    (up to 2^-23 of each, uniform), kept in double precision.

    Returns
    -------
    points : (N, 3) float
        In the mesh's vertex order.
    grid : pyvista.DataSet
        What the user holds (its own vertex order).
    order : (N,) int
        ``grid``'s vertex of each mesh vertex.
    """
    bare = strip_association(mesh.to_pyvista())
    n = mesh.grid.n_vertices
    if kind == "float32-noise":
        x = mesh.grid.points
        rng = np.random.default_rng(seed)
        p = x + rng.uniform(-1.0, 1.0, x.shape) * 2.0 ** -23 * np.abs(x)
        bare.points = p
        return p, bare, np.arange(n)
    suffix = {"vtu": ".vtu", "stl": ".stl"}[kind]
    path = tmp_path / f"foreign{suffix}"
    save_grid(bare, path)
    grid = load_grid(path)
    pts = np.asarray(grid.points, dtype=float)
    _, order = cKDTree(pts).query(mesh.grid.points)
    assert len(np.unique(order)) == n, "the file merged or lost vertices"
    return pts[order], grid, order


@dataclass
class Figures:
    """The figures of point 1 of the issue, over one grid.

    Attributes
    ----------
    right_face : float
        Fraction of vertices whose first face is one they lie on.
    both_faces : float
        Fraction of the vertices on an edge or at a corner (by the truth)
        that carry all their faces.
    excess : float
        Largest ``|S(face, u, v) - P| - own`` over every vertex and each of
        its faces, relative to L; ``own`` is the vertex's own distance to
        that face: how far the file moved it from its exact point, plus how
        far the exact point is from the face (a file whose faces meet only
        to their edge tolerance); on a face the truth does not name (a corner
        of more faces than three), OCCT's distance of the exact point to it.
    n_off : int
        Vertices on no face.
    n_edge : int
    """

    right_face: float
    both_faces: float
    excess: float
    n_off: int
    n_edge: int


def _occt_distance(cad, face, points):
    d, _ = cad.faces[int(face)].project_occt(points)
    return d


def figures(cad, mesh, points, faces, uv) -> Figures:
    """The figures of an association ``faces`` (N, 3), ``uv`` (N, 3, 2) of
    ``points`` (the mesh's order) against the mesh's truth."""
    L = cad.size
    x = mesh.grid.points
    t_faces, t_uv = mesh.grid.association.faces, mesh.grid.association.uv
    n = len(points)
    lies_on = max(1e-9 * L, 2.0 * cad.edge_tolerance)
    n_true = (t_faces >= 0).sum(axis=1)
    # Right face: one of the truth's, else one the exact vertex lies on.
    right = np.array([faces[i, 0] >= 0 and faces[i, 0] in t_faces[i] for i in range(n)])
    for i in np.flatnonzero(~right & (faces[:, 0] >= 0)):
        right[i] = _occt_distance(cad, faces[i, 0], x[i:i + 1])[0] <= lies_on
    # Both faces: all the truth's; at a corner of more than three faces
    # (the truth keeps three of them), any three the exact vertex lies on.
    found = [set(f[f >= 0].tolist()) for f in faces]
    both = np.array([set(t_faces[i][t_faces[i] >= 0].tolist()) <= found[i] for i in range(n)])
    for i in np.flatnonzero(~both & (n_true == 3) & ((faces >= 0).sum(axis=1) == 3)):
        both[i] = all(_occt_distance(cad, f, x[i:i + 1])[0] <= lies_on for f in faces[i])
    edge = n_true >= 2
    moved = np.linalg.norm(points - x, axis=1)
    excess = 0.0
    for slot in range(faces.shape[1]):
        for f in np.unique(faces[:, slot][faces[:, slot] >= 0]):
            sel = np.flatnonzero(faces[:, slot] == f)
            d = np.linalg.norm(cad.faces[int(f)].evaluate(uv[sel, slot]) - points[sel], axis=1)
            own = np.full(len(sel), np.nan)
            for s in range(t_faces.shape[1]):
                on = t_faces[sel, s] == f
                own[on] = moved[sel[on]] + np.linalg.norm(
                    x[sel[on]] - cad.faces[int(f)].evaluate(t_uv[sel[on], s]), axis=1)
            other = np.isnan(own)
            if other.any():
                own[other] = moved[sel[other]] + _occt_distance(cad, f, x[sel[other]])
            excess = max(excess, float(np.max(d - own)) / L)
    return Figures(float(right.mean()), float(both[edge].mean()) if edge.any() else 1.0, excess,
                   int((faces[:, 0] < 0).sum()), int(edge.sum()))


def associate_foreign(cad, mesh, kind, tmp_path):
    """Associate the ``kind`` grid of ``mesh`` with ``cad`` the way a user
    does (:func:`cadadapt.associate`), and give the result in the mesh's
    order: (points, faces, uv, report)."""
    points, grid, order = foreign_points(mesh, kind, tmp_path)
    out, report = ca.associate(grid, cad, return_report=True)
    assoc = association(out)
    return points, np.asarray(assoc.faces)[order], np.asarray(assoc.uv)[order], report
