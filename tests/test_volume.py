"""Propagation of a surface displacement into a volume grid (cadadapt.volume).

The main fixture is a real gmsh tetrahedral volume grid around the bundled
coarse wing-body (half model, symmetry plane y = 0): a box y >= 0 minus the
body's solid, meshed finer on the body; its wall triangles (the boundary
faces on the body, not on the box) are the surface grid, so surface and
volume share their vertices, as a mesher writes them.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import pyvista as pv

import cadadapt as ca
from cadadapt.adaptation.deform import parse_deformations
from cadadapt.errors import GridReadError, UserInputError
from cadadapt.grid import load_grid, save_grid
from cadadapt.grid.mesh import mesh_volume
from cadadapt.adaptation.rbf import RBFOptions
from cadadapt.adaptation.volume import boundary_nodes, count_inverted, propagate, signed_corner_volumes

from conftest import STEP_MODELS, message_lines

F6 = STEP_MODELS / "f6_wingbody_coarse.step"
BODY_LO, BODY_HI = np.array([0.0, 0.0, -75.0]), np.array([1192.0, 585.647, 75.0])


# ---------------------------------------------------------------------------
# The gmsh volume grid around the wing-body
# ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def f6(tmp_path_factory, cad_model):
    """(cad, volume, wall surface (associated), volume node of each surface vertex)."""
    path = tmp_path_factory.mktemp("volume") / "f6_volume.msh"
    vm = mesh_volume(F6, body_size=25.0, far_size=250.0, grading=400.0)
    grid, surf, nodes = vm.to_pyvista()
    save_grid(grid, path)
    volume = load_grid(path)            # what the command line would read: tets + the wall triangles
    assert np.array_equal(np.asarray(volume.points)[nodes], np.asarray(surf.points))
    cad = cad_model(F6)
    surf = ca.associate(surf, cad)
    return cad, volume, surf, nodes


@pytest.fixture(scope="module")
def f6_bump(f6):
    """The NURBS adaptation of the wall to the bump on wing face 0, and its propagation."""
    cad, volume, surf, nodes = f6
    defs = parse_deformations({"deform": [{"kind": "bump", "faces": [0], "amplitude": 8.0, "direction": [0, 0, 1],
                                           "chord_axis": [1, 0, 0], "profile": "sine", "taper_axis": [0, 1, 0]}]})
    res = ca.adapt(surf, cad, defs, method="nurbs")
    assert res.valid, res.report["reasons"]
    before = np.array(volume.points)
    out, rep = propagate(volume, surf.points, res.grid.points, model_size=cad.size)
    assert np.array_equal(volume.points, before)               # the input is never modified
    return res, out, rep


def _classes(volume, nodes):
    wall = np.zeros(volume.n_points, dtype=bool)
    wall[nodes] = True
    bnd = np.zeros(volume.n_points, dtype=bool)
    bnd[boundary_nodes(volume)] = True
    return wall, bnd & ~wall, ~bnd & ~wall


@pytest.mark.slow
def test_fixture_is_a_real_volume_grid_sharing_the_wall_vertices(f6):
    cad, volume, surf, nodes = f6
    types = set(np.unique(volume.celltypes).tolist())
    assert pv.CellType.TETRA in types and pv.CellType.TRIANGLE in types   # gmsh writes boundary triangles too
    assert 1000 < volume.n_points < 5000
    assert np.array_equal(surf.points, volume.points[nodes])
    assert set(np.unique(surf.point_data["cad_face"]).tolist()) <= set(range(11))
    wall, fixed, interior = _classes(volume, nodes)
    assert wall.sum() == len(nodes) and fixed.sum() > 100 and interior.sum() > 100
    # Every boundary node is on the box (far field, symmetry plane) or on the wall.
    p = volume.points[fixed]
    lo, hi = volume.points.min(axis=0), volume.points.max(axis=0)
    on_box = (np.isclose(p, lo, atol=1e-9) | np.isclose(p, hi, atol=1e-9)).any(axis=1)
    assert on_box.all()


@pytest.mark.slow
def test_rigid_motion_of_the_wall(f6):
    cad, volume, surf, nodes = f6
    # 0.5 deg about the y axis through the body's middle, then (2, 0, -1) mm:
    # the wall's vertices on the symmetry plane stay on it (which is fixed:
    # the cells between the two are the most strained).
    a = math.radians(0.5)
    R = np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])
    c = np.array([596.0, 0.0, 0.0])
    p0 = np.asarray(surf.points)
    p1 = (p0 - c) @ R.T + c + np.array([2.0, 0.0, -1.0])
    out, rep = propagate(volume, p0, p1, model_size=cad.size)
    wall, fixed, interior = _classes(volume, nodes)
    assert isinstance(out, pv.UnstructuredGrid) and out is not volume
    assert np.array_equal(out.celltypes, volume.celltypes)
    assert np.array_equal(out.cell_connectivity, volume.cell_connectivity)
    assert np.array_equal(out.points[nodes], p1)                      # wall nodes exactly at the target
    assert np.array_equal(out.points[fixed], volume.points[fixed])    # far boundary unchanged
    assert rep["n_inverted"] == 0 and rep["min_corner_volume_ratio"] > 0.5
    assert rep["n_wall_nodes"] == len(nodes) and rep["n_fixed_boundary_nodes"] == fixed.sum()
    assert rep["n_surface_vertices_unmatched"] == 0
    assert rep["rbf_max_error"] <= 1e-2 * rep["max_displacement"]
    d = np.linalg.norm(out.points - volume.points, axis=1)
    assert d[interior].max() <= d[wall].max() * (1 + 1e-9)
    assert abs(rep["max_displacement"] - d.max()) <= 1e-12 * cad.size
    assert rep["cell_types"]["tetra"] == int((volume.celltypes == pv.CellType.TETRA).sum())


@pytest.mark.slow
def test_nurbs_bump_propagated(f6, f6_bump):
    cad, volume, surf, nodes = f6
    res, out, rep = f6_bump
    wall, fixed, interior = _classes(volume, nodes)
    p1 = np.asarray(res.grid.points)
    dw = np.linalg.norm(p1 - surf.points, axis=1)
    assert dw.max() > 5.0                                             # the bump moved the wall
    assert rep["n_inverted"] == 0, rep["inverted_per_type"]
    assert rep["min_corner_volume_ratio"] > 0.8
    assert np.array_equal(out.points[nodes], p1)                      # every wall node on the adapted surface
    assert np.array_equal(out.points[fixed], volume.points[fixed])
    d = np.linalg.norm(out.points - volume.points, axis=1)
    assert d[interior].max() <= dw.max() * (1 + 1e-9)
    assert d[interior].max() > 0.1 * dw.max()                         # ... and the interior did follow
    assert rep["max_displacement"] == pytest.approx(dw.max(), rel=0, abs=1e-12 * cad.size)
    assert rep["rbf_max_error"] <= 1e-2 * dw.max()
    assert rep["n_centres"] > 16 and rep["seconds"] < 10


@pytest.mark.slow
def test_bump_adapted_surface_stays_on_the_deformed_cad(f6_bump):
    # The wall of the new volume is the adapted surface grid itself, which
    # lies on the deformed CAD.
    res, out, rep = f6_bump
    assert res.report["cad_deviation"]["max_over_L"] <= 1e-9


@pytest.mark.slow
def test_zero_motion_returns_the_same_points(f6):
    cad, volume, surf, nodes = f6
    out, rep = propagate(volume, surf.points, surf.points, model_size=cad.size)
    assert np.array_equal(out.points, volume.points)
    assert rep["n_inverted"] == 0 and rep["max_displacement"] == 0.0 and rep["n_centres"] == 0


@pytest.mark.slow
def test_surface_grid_covering_part_of_the_wall(f6):
    # A surface grid covering only part of the wall: the rest of the wall is
    # fixed boundary; the unmatched count is reported.
    cad, volume, surf, nodes = f6
    p0 = np.asarray(surf.points)
    keep = p0[:, 1] > 100.0                    # drop the vertices near the symmetry plane
    extra = np.array([[5000.0, 5000.0, 5000.0]])
    s0 = np.r_[p0[keep], extra]
    s1 = s0 + np.r_[np.tile([0.0, 0.0, 1.0], (keep.sum(), 1)), [[0.0, 0.0, 0.0]]]
    out, rep = propagate(volume, s0, s1, model_size=cad.size)
    assert rep["n_surface_vertices_unmatched"] == 1
    assert rep["n_wall_nodes"] == keep.sum()
    assert np.array_equal(out.points[nodes[~keep]], volume.points[nodes[~keep]])
    assert rep["n_inverted"] == 0


# ---------------------------------------------------------------------------
# Corner volumes on a hand-built mixed grid
# ---------------------------------------------------------------------------

def _mixed_grid():
    """A hexahedron, a pyramid on its top, a wedge on its x = 1 side and a
    tetrahedron on the pyramid's x = 1 face (conforming)."""
    pts = np.array([
        [0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],          # 0-3 hex bottom
        [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1],          # 4-7 hex top
        [0.5, 0.5, 1.6],                                     # 8 pyramid apex
        [1.6, 0, 0.5], [1.6, 1, 0.5],                        # 9, 10 wedge ridge
        [1.4, 0.5, 1.5],                                     # 11 tet apex
    ], dtype=float)
    cells = [(pv.CellType.HEXAHEDRON, [0, 1, 2, 3, 4, 5, 6, 7]),
             (pv.CellType.PYRAMID, [4, 5, 6, 7, 8]),
             (pv.CellType.WEDGE, [1, 9, 5, 2, 10, 6]),
             (pv.CellType.TETRA, [5, 6, 8, 11])]
    conn = np.concatenate([[len(c)] + c for _, c in cells])
    return pv.UnstructuredGrid(conn, np.array([t for t, _ in cells], dtype=np.uint8), pts)


def test_corner_volumes_positive_on_valid_cells():
    g = _mixed_grid()
    v = signed_corner_volumes(g.points, g)
    n_corners = np.array([8, 4, 6, 1])
    assert v.shape == (4, 8)
    assert np.array_equal((~np.isnan(v)).sum(axis=1), n_corners)
    assert (v[~np.isnan(v)] > 0).all()
    assert np.allclose(v[0], 1.0 / 6.0, rtol=0, atol=1e-15)          # unit cube: each corner tet is 1/6
    # VTK's own cells (pyvista's examples) are positive too, voxel included.
    from pyvista import examples

    for make in (examples.cells.Tetrahedron, examples.cells.Pyramid, examples.cells.Wedge,
                 examples.cells.Hexahedron, examples.cells.Voxel):
        c = make()
        vc = signed_corner_volumes(c.points, c)
        assert (vc[~np.isnan(vc)] > 0).all(), make.__name__
    r = count_inverted(g.points, g.points, g)
    assert r["n_inverted"] == 0 and r["min_corner_volume_ratio"] == 1.0 and r["n_degenerate_before"] == 0


@pytest.mark.parametrize("node, where, kind", [
    (11, [0.7, 0.5, 1.2], "tetra"),           # tet apex through the pyramid's face
    (9, [0.9, 0.0, 0.5], "wedge"),           # wedge ridge through the hex's side
    (0, [0.6, 0.6, 0.6], "hexahedron"),      # hex corner through its diagonal
])
def test_one_inverted_cell(node, where, kind):
    g = _mixed_grid()
    p1 = np.array(g.points)
    p1[node] = where
    r = count_inverted(g.points, p1, g)
    assert r["n_inverted"] == 1
    assert r["inverted_per_type"][kind] == 1
    assert sum(r["inverted_per_type"].values()) == 1
    assert r["min_corner_volume_ratio"] < 0


def test_pyramid_apex_through_its_base_inverts_the_pyramid():
    g = _mixed_grid()
    p1 = np.array(g.points)
    p1[8] = [0.5, 0.5, 0.7]                  # also drags the tet's corner through the pyramid
    r = count_inverted(g.points, p1, g)
    assert r["inverted_per_type"]["pyramid"] == 1


def test_boundary_nodes_of_a_lattice():
    g = pv.ImageData(dimensions=(4, 5, 6)).cast_to_unstructured_grid()
    b = boundary_nodes(g)
    assert len(b) == 4 * 5 * 6 - 2 * 3 * 4
    # The mixed grid's faces are all on its boundary but the shared ones.
    m = _mixed_grid()
    assert len(boundary_nodes(m)) == m.n_points


# ---------------------------------------------------------------------------
# Structured grids: Plot3D, ImageData, thin near-wall cells
# ---------------------------------------------------------------------------

def _write_plot3d(path, blocks):
    lines = [str(len(blocks))] + [" ".join(str(n) for n in xyz.shape[:3]) for xyz in blocks]
    for xyz in blocks:
        for c in range(3):
            vals = xyz[..., c].transpose(2, 1, 0).ravel()            # i fastest, then j, then k
            lines += [" ".join(repr(float(v)) for v in vals[s:s + 5]) for s in range(0, len(vals), 5)]
    path.write_text("\n".join(lines) + "\n")


def _block(x, y, z):
    X, Y, Z = np.meshgrid(x, y, z, indexing="ij")
    return np.stack([X, Y, Z], axis=-1)                             # (ni, nj, nk, 3)


def test_plot3d_two_blocks_rigid_motion(tmp_path):
    # Two blocks sharing the plane x = 4 (its nodes are written twice, as
    # Plot3D does); the second block is left-handed (i runs along -x).
    # The wall is the z = 0 face of both blocks.
    z = np.array([0.0, 0.2, 0.5, 1.0, 2.0, 3.5])
    a = _block(np.linspace(0.0, 4.0, 9), np.linspace(0.0, 3.0, 7), z)
    b = _block(np.linspace(8.0, 4.0, 9), np.linspace(0.0, 3.0, 7), z)
    _write_plot3d(tmp_path / "g.xyz", [a, b])
    g = load_grid(tmp_path / "g.xyz")
    assert set(np.unique(g.celltypes).tolist()) == {pv.CellType.HEXAHEDRON}
    v0 = signed_corner_volumes(g.points, g)
    assert (v0[:48 * 5] > 0).all() and (v0[48 * 5:] < 0).all()      # a right- and a left-handed block
    p = np.asarray(g.points)
    wall = np.flatnonzero(p[:, 2] == 0.0)
    s0 = np.unique(p[wall], axis=0)                                  # the surface grid: each vertex once
    ang = math.radians(2.0)
    R = np.array([[math.cos(ang), -math.sin(ang), 0], [math.sin(ang), math.cos(ang), 0], [0, 0, 1]])
    s1 = (s0 - [4.0, 1.5, 0.0]) @ R.T + [4.0, 1.5, 0.0] + [0.0, 0.0, 0.05]
    out, rep = propagate(g, s0, s1, model_size=10.0)
    assert rep["n_inverted"] == 0
    assert rep["n_merged_nodes"] == 7 * 6                             # the shared plane, once per block
    assert rep["n_wall_nodes"] == len(wall)                           # both copies of the shared line
    q = np.asarray(out.points)
    # Duplicated interface nodes move together, and the interface is not fixed boundary.
    ia = np.flatnonzero(np.isclose(p[:, 0], 4.0))
    ia = ia[np.lexsort(p[ia].T)]
    pairs = ia.reshape(-1, 2)
    assert np.array_equal(q[pairs[:, 0]], q[pairs[:, 1]])
    inner = (p[pairs[:, 0], 1] > 0) & (p[pairs[:, 0], 1] < 3) & (p[pairs[:, 0], 2] > 0) & (p[pairs[:, 0], 2] < 3.5)
    assert np.linalg.norm(q[pairs[inner, 0]] - p[pairs[inner, 0]], axis=1).min() > 1e-4
    # Wall exact (the mesher's coordinates are the surface grid's), other boundary fixed.
    idx = np.array([np.flatnonzero((s0 == row).all(axis=1))[0] for row in p[wall]])
    assert np.array_equal(q[wall], s1[idx])
    outer = (np.isclose(p[:, 0], 0) | np.isclose(p[:, 0], 8) | np.isclose(p[:, 1], 0) | np.isclose(p[:, 1], 3)
             | np.isclose(p[:, 2], 3.5)) & (p[:, 2] > 0)
    assert np.array_equal(q[outer], p[outer])
    # The result is still the Plot3D grid: it writes back and reads the same.
    save_grid(out, tmp_path / "moved.xyz")
    back = load_grid(tmp_path / "moved.xyz")
    assert np.array_equal(back.points, q)
    assert np.array_equal(back.field_data["plot3d_blocks"], g.field_data["plot3d_blocks"])


def test_image_data_and_multiblock_keep_their_structure():
    img = pv.ImageData(dimensions=(6, 5, 4), spacing=(1.0, 1.0, 0.5))
    p = np.asarray(img.points)
    s0 = p[p[:, 2] == 0.0]
    s1 = s0 + [0.1, 0.0, 0.05]
    out, rep = propagate(img, s0, s1, model_size=8.0)
    assert isinstance(out, pv.StructuredGrid) and out.dimensions == img.dimensions
    assert rep["cell_types"] == {"voxel": 60} and rep["n_inverted"] == 0
    assert np.array_equal(np.asarray(out.points)[p[:, 2] == 0.0], s1)
    # Two blocks side by side (sharing the plane x = 5): a StructuredGrid and
    # an UnstructuredGrid; the interface is merged, not fixed.
    img2 = pv.ImageData(dimensions=(6, 5, 4), spacing=(1.0, 1.0, 0.5), origin=(5.0, 0.0, 0.0))
    mb = pv.MultiBlock({"a": img.cast_to_structured_grid(), "b": img2.cast_to_unstructured_grid()})
    p2 = np.asarray(img2.points)
    s0 = np.unique(np.r_[p[p[:, 2] == 0.0], p2[p2[:, 2] == 0.0]], axis=0)
    s1 = s0 + [0.0, 0.0, 0.05]
    out2, rep2 = propagate(mb, s0, s1, model_size=12.0)
    assert isinstance(out2, pv.MultiBlock) and list(out2.keys()) == ["a", "b"]
    assert isinstance(out2["a"], pv.StructuredGrid) and isinstance(out2["b"], pv.UnstructuredGrid)
    assert rep2["n_merged_nodes"] == 5 * 4 and rep2["n_inverted"] == 0
    qa, qb = np.asarray(out2["a"].points), np.asarray(out2["b"].points)
    shared_a, shared_b = np.flatnonzero(p[:, 0] == 5.0), np.flatnonzero(p2[:, 0] == 5.0)
    assert np.array_equal(qa[shared_a], qb[shared_b])
    inner = (p[shared_a, 1] > 0) & (p[shared_a, 1] < 4) & (p[shared_a, 2] > 0) & (p[shared_a, 2] < 1.5)
    assert (qa[shared_a[inner], 2] > p[shared_a[inner], 2]).all()   # the interface moved with the wall
    assert np.array_equal(mb["a"].points, p)                          # inputs untouched


def _thin_layer_block():
    # A boundary-layer block: first cell 1e-5 of the block's size, growing 1.5x.
    h = 1e-5 * 1.5 ** np.arange(28)
    z = np.r_[0.0, np.cumsum(h)]
    z = z[z < 1.0]
    return pv.StructuredGrid(*np.meshgrid(np.linspace(0, 2, 21), np.linspace(0, 1, 11), z, indexing="ij")), z[1]


def test_thin_near_wall_cells_follow_an_inexact_rbf(monkeypatch):
    # A greedy tolerance of 20 % and few centres: the RBF misses the wall by
    # 1000 times the first cell's height; the near-wall correction must carry
    # that miss into the volume without inverting (or much squeezing) the
    # thin cells.
    g, first = _thin_layer_block()
    p = np.asarray(g.points)
    wall = p[:, 2] == 0.0
    s0 = p[wall]
    x, y = s0[:, 0], s0[:, 1]
    bump = np.where((x > 0.5) & (x < 1.5), np.sin(np.pi * (x - 0.5)) ** 2, 0.0) * np.sin(np.pi * y)
    s1 = s0 + np.c_[np.zeros_like(x), np.zeros_like(x), 0.05 * bump]
    opts = RBFOptions(tolerance=0.2, max_centres=40)
    if "correct" in {f.name for f in dataclasses.fields(RBFOptions)}:
        opts = dataclasses.replace(opts, correct=False)      # the greedy level alone, so the correction is needed
    ug = g.cast_to_unstructured_grid()
    cz = p[ug.cell_connectivity.reshape(-1, 8)].mean(axis=1)[:, 2]

    def thin_ratio(out):
        r = np.nanmin(signed_corner_volumes(out.points, ug) / signed_corner_volumes(p, ug), axis=1)
        return r[cz < 0.01].min()

    out, rep = propagate(g, s0, s1, model_size=3.0, options=opts)
    assert rep["boundary_residual_max"] > 1000 * first
    assert rep["correction_radius"] == pytest.approx(20 * rep["boundary_residual_max"])
    assert rep["n_inverted"] == 0 and rep["min_corner_volume_ratio"] > 0.8
    assert thin_ratio(out) > 0.9
    assert np.array_equal(np.asarray(out.points)[wall], s1)
    # Without the correction (a vanishing radius) the thin cells invert.
    import cadadapt.adaptation.volume

    monkeypatch.setattr(cadadapt.adaptation.volume, "CORRECTION_STRAIN", 1e9)
    out, rep = propagate(g, s0, s1, model_size=3.0, options=opts)
    assert rep["n_inverted"] > 10 and thin_ratio(out) < 0


def test_only_the_nearest_node_of_a_surface_vertex_is_a_wall_node():
    # A first layer (1e-7 of the block) thinner than the association
    # tolerance (1e-5 L): the node above a wall node is within the tolerance
    # of the surface vertex but is not a wall node.
    z = np.r_[0.0, 1e-7 * 1.6 ** np.arange(40)]
    z = np.r_[0.0, np.cumsum(np.diff(z))]
    z = z[z < 1.0]
    g = pv.StructuredGrid(*np.meshgrid(np.linspace(0, 2, 11), np.linspace(0, 1, 6), z, indexing="ij"))
    p = np.asarray(g.points)
    wall = p[:, 2] == 0.0
    s0 = p[wall]
    bump = np.sin(np.pi * s0[:, 0] / 2) ** 2 * np.sin(np.pi * s0[:, 1])    # zero on the fixed sides
    s1 = s0 + np.c_[np.zeros(len(s0)), np.zeros(len(s0)), 1e-3 * bump]
    tol = 1e-5 * 3.0
    assert np.sort(p[:, 2])[wall.sum()] < tol
    out, rep = propagate(g, s0, s1, model_size=3.0)
    assert rep["n_wall_nodes"] == wall.sum()
    q = np.asarray(out.points)
    assert np.array_equal(q[wall], s1)
    assert rep["n_inverted"] == 0 and rep["min_corner_volume_ratio"] > 0.5


# ---------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------

def test_volume_sharing_no_node_with_the_surface():
    img = pv.ImageData(dimensions=(4, 4, 4))
    s0 = np.array([[10.0, 10.0, 10.0], [11.0, 10.0, 10.0]])
    with pytest.raises(UserInputError, match=r"^volume grid: none of its 64 nodes lies on the surface grid's "
                                             r"vertices \(was it generated from this surface grid\?\)$"):
        propagate(img, s0, s0 + 1.0, model_size=10.0)
    with pytest.raises(UserInputError, match=r"^f\.vtu: none of its 64 nodes"):
        propagate(img, s0, s0 + 1.0, model_size=10.0, name="f.vtu")
    # 1e-12 L off the nodes is still the nodes; 1e-4 L is not.
    p = np.asarray(img.points)[:3]
    out, rep = propagate(img, p + 1e-12 * 10.0, p + 1e-12 * 10.0, model_size=10.0)
    assert rep["n_wall_nodes"] == 3
    with pytest.raises(UserInputError, match="none of its"):
        propagate(img, p + 1e-4 * 10.0, p, model_size=10.0)


def test_bad_surface_points():
    img = pv.ImageData(dimensions=(4, 4, 4))
    p = np.array(img.points[:5])
    q = p.copy()
    q[3, 1] = np.nan
    with pytest.raises(GridReadError, match=r"^surface_points1 has a non-finite value \(NaN or inf\) at row 3$"):
        propagate(img, p, q, model_size=10.0)
    with pytest.raises(GridReadError, match="surface_points0 must have shape"):
        propagate(img, p[:, :2], p, model_size=10.0)
    with pytest.raises(GridReadError, match="surface_points0 has 5 rows but surface_points1 has 4"):
        propagate(img, p, p[:4], model_size=10.0)
    with pytest.raises(UserInputError, match="model_size"):
        propagate(img, p, p, model_size=0.0)
    assert issubclass(GridReadError, ValueError)


def test_bad_volumes():
    surf = pv.Sphere().cast_to_unstructured_grid()
    p = np.asarray(surf.points)
    with pytest.raises(UserInputError, match=r"^volume grid: none of its \d+ cells is 3-D"):
        propagate(surf, p, p, model_size=2.0)
    quad_tet = pv.UnstructuredGrid(np.r_[10, np.arange(10)], np.array([pv.CellType.QUADRATIC_TETRA], np.uint8),
                                   np.random.default_rng(3).random((10, 3)))
    with pytest.raises(UserInputError, match="cell 0 is a quadratic_tetra"):
        propagate(quad_tet, quad_tet.points, quad_tet.points, model_size=2.0)
    img = pv.ImageData(dimensions=(3, 3, 3)).cast_to_unstructured_grid()
    pts = np.array(img.points)
    pts[5, 2] = np.nan
    img.points = pts
    with pytest.raises(GridReadError, match=r"^volume grid: node 5 has a non-finite coordinate$"):
        propagate(img, pts[:2], pts[:2], model_size=2.0)
    with pytest.raises(UserInputError, match="must be a pyvista grid"):
        propagate(np.zeros((3, 3)), pts[:2], pts[:2], model_size=2.0)


# ---------------------------------------------------------------------------
# End to end: ca.adapt(volume=...) by both methods, and the command line
# ---------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("method", ["nurbs", "rbf"])
def test_adapt_moves_the_volume_by_both_methods(f6, method):
    cad, volume, surf, nodes = f6
    defs = parse_deformations({"deform": [{"kind": "bump", "faces": [0], "amplitude": 8.0, "direction": [0, 0, 1],
                                           "chord_axis": [1, 0, 0], "profile": "sine", "taper_axis": [0, 1, 0]}]})
    res = ca.adapt(surf, cad, defs, method=method, volume=volume)
    assert res.valid, res.report["reasons"]
    rep = res.report["volume"]
    assert rep["n_inverted"] == 0 and rep["n_wall_nodes"] == surf.n_points
    np.testing.assert_array_equal(np.asarray(res.volume.points)[nodes], np.asarray(res.grid.points))
    assert res.report["timings_s"]["volume"] > 0
    assert per_component_ok(res.report, cad)


def per_component_ok(report, cad):
    return all(d <= 1e-9 * cad.size for d in report["cad_deviation"]["per_component"].values())


@pytest.mark.slow
def test_cli_adapt_with_volume(f6, tmp_path, capsys):
    from cadadapt.cli import main

    cad, volume, surf, nodes = f6
    save_grid(surf, tmp_path / "wall.vtu")
    save_grid(volume, tmp_path / "vol.vtu")
    (tmp_path / "bump.toml").write_text('[[deform]]\nkind = "bump"\nfaces = [0]\namplitude = 8.0\n'
                                        'direction = [0, 0, 1]\nchord_axis = [1, 0, 0]\nprofile = "sine"\n'
                                        'taper_axis = [0, 1, 0]\n')
    code = main(["adapt", str(F6), str(tmp_path / "wall.vtu"), "--deform", str(tmp_path / "bump.toml"),
                 "--method", "rbf", "-o", str(tmp_path / "wall_out.vtu"), "--volume", str(tmp_path / "vol.vtu"),
                 "--volume-out", str(tmp_path / "vol_out.vtu"), "--report", str(tmp_path / "r.json")])
    assert code == 0, capsys.readouterr().err
    import json

    r = json.loads((tmp_path / "r.json").read_text())
    assert r["volume"]["n_inverted"] == 0
    moved = load_grid(tmp_path / "vol_out.vtu")
    assert moved.n_points == volume.n_points and moved.n_cells == volume.n_cells
    np.testing.assert_array_equal(np.asarray(moved.points)[nodes], np.asarray(load_grid(tmp_path / "wall_out.vtu").points))


@pytest.mark.slow
def test_cli_volume_of_another_grid_exits_2(f6, tmp_path, capsys):
    from cadadapt.cli import main

    cad, volume, surf, nodes = f6
    save_grid(surf, tmp_path / "wall.vtu")
    corners = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
                       dtype=float) * 10 + [3000.0, 0, 0]
    other = pv.UnstructuredGrid({pv.CellType.HEXAHEDRON: np.arange(8)[None]}, corners)
    save_grid(other, tmp_path / "other.vtu")
    (tmp_path / "t.toml").write_text('[[deform]]\nkind = "translate"\ncomponent = "wing"\nvector = [0, 0, 1.0]\n')
    code = main(["adapt", str(F6), str(tmp_path / "wall.vtu"), "--deform", str(tmp_path / "t.toml"),
                 "-o", str(tmp_path / "w.vtu"), "--volume", str(tmp_path / "other.vtu"),
                 "--volume-out", str(tmp_path / "o.vtu")])
    err = capsys.readouterr().err
    assert code == 2 and "other.vtu" in err and len(message_lines(err)) == 1
    assert not (tmp_path / "o.vtu").exists() and not (tmp_path / "w.vtu").exists()


@pytest.mark.parametrize("ext", ["vtu", "vtk", "su2", "msh"])
def test_mixed_cell_volume_through_each_format(tmp_path, ext):
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1],
                    [0.5, 0.5, 1.8], [2, 0, 0], [2, 1, 0], [2, 0, 1]], float) * 10
    g = pv.UnstructuredGrid({pv.CellType.HEXAHEDRON: np.array([[0, 1, 2, 3, 4, 5, 6, 7]]),
                             pv.CellType.PYRAMID: np.array([[4, 5, 6, 7, 8]]),
                             pv.CellType.WEDGE: np.array([[1, 9, 2, 5, 11, 6]]),
                             pv.CellType.TETRA: np.array([[9, 10, 2, 11]])}, pts)
    save_grid(g, tmp_path / f"v.{ext}")
    vol = load_grid(tmp_path / f"v.{ext}")
    wall = [0, 1, 2, 3, 9, 10]                        # the floor moves up by 1
    out, rep = propagate(vol, pts[wall], pts[wall] + [0, 0, 1.0], model_size=float(np.linalg.norm(np.ptp(pts, 0))))
    assert rep["n_inverted"] == 0 and rep["n_wall_nodes"] == len(wall)
    assert rep["cell_types"] == {"hexahedron": 1, "pyramid": 1, "wedge": 1, "tetra": 1}
    save_grid(out, tmp_path / f"out.{ext}")
    back = load_grid(tmp_path / f"out.{ext}")
    np.testing.assert_allclose(np.asarray(back.points)[wall], pts[wall] + [0, 0, 1.0], atol=1e-12)
    np.testing.assert_allclose(np.delete(np.asarray(back.points), wall, 0), np.delete(pts, wall, 0), atol=1e-12)


@pytest.mark.slow
def test_cgns_tet_volume(f6, f6_bump, tmp_path):
    cad, volume, surf, nodes = f6
    res, _, _ = f6_bump
    tets = pv.UnstructuredGrid({pv.CellType.TETRA: volume.cells_dict[pv.CellType.TETRA]}, np.asarray(volume.points))
    save_grid(tets, tmp_path / "v.cgns")
    vol = load_grid(tmp_path / "v.cgns")
    out, rep = propagate(vol, surf.points, res.grid.points, model_size=cad.size, name="v.cgns")
    assert rep["n_inverted"] == 0 and rep["n_wall_nodes"] == surf.n_points


# ---------------------------------------------------------------------------
# Derivatives: the propagation's linear map (VolumeMap) and jvp / vjp with volume=
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("correct", [False, True])
def test_volume_map_is_the_derivative_of_propagate(rng, correct):
    # The thin-layer block with an inexact RBF: the near-wall correction (and
    # its radius, set by the largest miss) is active, so every part of the
    # map is exercised; with ``correct`` the local Wendland level too.
    from cadadapt.adaptation.volume import linearise

    g, _ = _thin_layer_block()
    p = np.asarray(g.points)
    s0 = p[p[:, 2] == 0.0]
    x, y = s0[:, 0], s0[:, 1]
    bump = np.where((x > 0.5) & (x < 1.5), np.sin(np.pi * (x - 0.5)) ** 2, 0.0) * np.sin(np.pi * y)
    s1 = s0 + np.c_[0.01 * bump, np.zeros_like(x), 0.05 * bump]
    opts = RBFOptions(tolerance=0.2, max_centres=40, correct=correct)
    out, rep, vm = linearise(g, s0, s1, model_size=3.0, options=opts)
    np.testing.assert_array_equal(out.points, propagate(g, s0, s1, model_size=3.0, options=opts)[0].points)
    assert vm.correction is not None and vm.report()["differentiable"]
    ds = rng.normal(size=s0.shape) * bump[:, None]
    dv = vm.tangent(ds)
    eps = 1e-6
    fd = (np.asarray(propagate(g, s0, s1 + eps * ds, model_size=3.0, options=opts)[0].points)
          - np.asarray(propagate(g, s0, s1 - eps * ds, model_size=3.0, options=opts)[0].points)) / (2 * eps)
    assert np.abs(fd[p[:, 2] > 0]).max() > 0.1 * np.abs(ds).max()          # the interior follows the wall
    assert np.abs(dv - fd).max() <= 1e-6 * np.abs(fd).max()
    w = rng.normal(size=(g.n_points, 3))
    lhs, rhs = float(np.sum(w * dv)), float(np.sum(vm.adjoint(w) * ds))
    assert abs(lhs - rhs) <= 1e-10 * abs(lhs)
    # D directions at once are D single ones.
    both = vm.tangent(np.stack([ds, 2 * ds], axis=-1))
    np.testing.assert_allclose(both[..., 1], 2 * dv, rtol=0, atol=1e-9 * np.abs(dv).max())   # C_ss^-1 round-off


def test_volume_map_without_wall_motion_is_reported(rng):
    from cadadapt.adaptation.volume import linearise

    g, _ = _thin_layer_block()
    p = np.asarray(g.points)
    s0 = p[p[:, 2] == 0.0]
    _, _, vm = linearise(g, s0, s0, model_size=3.0)
    assert not vm.report()["differentiable"] and "does not move" in vm.report()["reasons"][0]
    dv = vm.tangent(rng.normal(size=s0.shape))
    assert not np.any(dv[p[:, 2] > 0])


_VOLUME_SPEC = [{"kind": "bump", "faces": [0], "amplitude": 8.0, "direction": [0, 0, 1], "chord_axis": [1, 0, 0],
                 "profile": "sine", "taper_axis": [0, 1, 0]},
                {"kind": "rotate", "component": "wing", "axis": [0, 1, 0], "angle_deg": 0.5, "center": [0, 0, 0]}]


@pytest.fixture(scope="module")
def f6_adapters(f6):
    from cadadapt.adaptation.nurbs import Adapter
    from cadadapt.adaptation.rbf_method import RBFAdapter

    cad, volume, surf, nodes = f6
    return {"nurbs": Adapter(cad, surf), "rbf": RBFAdapter(cad, surf, options=RBFOptions(fixed_radius=0.1 * cad.size))}


@pytest.mark.slow
@pytest.mark.parametrize("method", ["nurbs", "rbf"])
def test_volume_jvp_matches_central_differences_of_adapt(f6, f6_adapters, rng, method):
    from test_derivatives import _polished

    cad, volume, surf, nodes = f6
    ad = f6_adapters[method]
    defs = parse_deformations({"deform": _VOLUME_SPEC})
    x = ca.design_vector(defs)
    dx = rng.normal(size=x.shape)
    dx /= np.linalg.norm(dx)
    res = ad.adapt(defs, volume=volume, check=False)
    assert "greedy selection" in res.report["derivatives"]["volume"]["switches"]
    (dP, dV), report = ad.jvp(defs, dx, volume=volume, return_report=True)
    assert report["differentiable"], report["reasons"]
    assert dV.shape == (volume.n_points, 3)
    np.testing.assert_array_equal(dV[nodes], dP)                   # wall nodes are the surface's vertices
    # A relative step of 1e-5: at 1e-4 the volume's greedy reduction already
    # picks other centres on one side (a switch of the branch, not noise).
    h = 1e-5 * np.abs(x).max()
    sides = []
    for sign in (1, -1):
        d = ca.with_design(defs, x + sign * h * dx)
        if method == "nurbs":
            r = ad.adapt(d, volume=volume, check=False)
            sides.append((np.asarray(r.volume.points), ad.volume_state[4]))
        else:
            # adapt's re-projection fixes a foot point to sqrt(eps) times its
            # distance only (see test_derivatives._polished): the volume of
            # the polished surface, as adapt(volume=) propagates it.
            from cadadapt.adaptation.volume import linearise

            out, _, vm = linearise(volume, surf.points, _polished(ad, d), model_size=cad.size)
            sides.append((np.asarray(out.points), vm))
    # The same branch on both sides: the same greedy centres.
    np.testing.assert_array_equal(sides[0][1].interpolation[2], sides[1][1].interpolation[2])
    fd = (sides[0][0] - sides[1][0]) / (2 * h)
    interior = np.ones(volume.n_points, dtype=bool)
    interior[nodes] = False
    assert np.abs(fd[interior]).max() > 0.1 * np.abs(fd).max()      # the volume follows, not only the wall
    assert np.abs(dV - fd).max() <= 1e-6 * np.abs(fd).max()


@pytest.mark.slow
@pytest.mark.parametrize("method", ["nurbs", "rbf"])
def test_volume_vjp_is_the_transpose_of_jvp(f6, f6_adapters, rng, method):
    cad, volume, surf, nodes = f6
    ad = f6_adapters[method]
    defs = parse_deformations({"deform": _VOLUME_SPEC})
    n = len(ca.design_vector(defs))
    w, wv = rng.normal(size=(surf.n_points, 3)), rng.normal(size=(volume.n_points, 3))
    dx = rng.normal(size=n)
    g, report = ad.vjp(defs, w, volume=volume, w_volume=wv, return_report=True)
    assert g.shape == (n,) and report["volume"]["differentiable"]
    dP, dV = ad.jvp(defs, dx, volume=volume)
    lhs, rhs = float(np.sum(w * dP) + np.sum(wv * dV)), float(g @ dx)
    assert abs(lhs - rhs) <= 1e-10 * max(abs(lhs), abs(rhs))
    with pytest.raises(ValueError, match="w_volume"):
        ad.vjp(defs, w, volume=volume)


@pytest.mark.slow
def test_openmdao_component_outputs_and_differentiates_the_volume(f6, numpy_global_seed):
    om = pytest.importorskip("openmdao.api", reason="openmdao not installed (pip install -e '.[openmdao]')")
    from cadadapt.openmdao import AdaptComp

    cad, volume, surf, nodes = f6
    defs = parse_deformations({"deform": _VOLUME_SPEC})
    p = om.Problem(reports=False)
    p.model.add_subsystem("adapt", AdaptComp(cad=cad, grid=surf, spec=defs, method="nurbs", check=False,
                                             volume=volume), promotes=["*"])
    p.setup()
    p.run_model()
    np.testing.assert_array_equal(p.get_val("volume_points")[nodes], p.get_val("points"))
    res = p.model.adapt.adapter.adapt(defs, volume=volume, check=False)
    np.testing.assert_array_equal(p.get_val("volume_points"), np.asarray(res.volume.points))
    x = ca.design_vector(defs)
    p.model.adapt.set_check_partial_options("x", method="fd", form="central", step=1e-5 * np.abs(x).max(),
                                            directional=True)
    # OpenMDAO's direction is fixed (numpy_global_seed): the volume's greedy
    # branch is narrow (a step of 1e-5 along some directions already changes
    # its centres on one side: a switch, see
    # test_volume_jvp_matches_central_differences_of_adapt).
    d = p.check_partials(out_stream=None, compact_print=True)["adapt"][("volume_points", "x")]
    fwd, fd = np.asarray(d["J_fwd"]), np.asarray(d["J_fd"])
    assert np.abs(fd).max() > 0
    assert np.abs(fwd - fd).max() <= 1e-6 * np.abs(fd).max()
    fwd_dot, rev_dot = d["directional_fwd_rev"]
    assert abs(fwd_dot - rev_dot) <= 1e-10 * abs(fwd_dot)
