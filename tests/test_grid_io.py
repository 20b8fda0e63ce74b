"""Grid I/O: load_grid / save_grid and the CAD association they carry.

Every grid is generated here, in tmp_path (small hand-built arrays or a
triangulated pyvista sphere); random data use fixed seeds. Round trips
check points, cells and the four association arrays bit for bit.
"""

from __future__ import annotations

import dataclasses
import os
import stat
import struct
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

pv = pytest.importorskip("pyvista")

from cadadapt.grid import formats as F  # noqa: E402
from cadadapt.grid.formats import cgns  # noqa: E402
from cadadapt.errors import GridReadError, GridWriteError, InputFileNotFound, UserInputError  # noqa: E402
from cadadapt.grid import (ASSOCIATION_ARRAYS, Association, association, load_grid, save_grid,  # noqa: E402
                           set_association, strip_association, surface_triangles)
from conftest import REPO  # noqa: E402

SEED = 20261214


# ---------------------------------------------------------------------------
# Grids
# ---------------------------------------------------------------------------

def random_association(n: int, seed: int = SEED) -> Association:
    """Faces -1..4, (u, v) doubles that float32 cannot hold, NaN off the CAD,
    a second face on some vertices."""
    rng = np.random.default_rng(seed)
    face = rng.integers(-1, 5, n).astype(np.int32)
    uv = rng.random((n, 2)) * np.pi
    uv[face < 0] = np.nan
    face2 = np.where((face >= 0) & (rng.random(n) < 0.3), rng.integers(0, 5, n), -1).astype(np.int32)
    uv2 = rng.random((n, 2)) / 3.0
    uv2[face2 < 0] = np.nan
    return Association(face, uv, face2, uv2)


def sphere(assoc: bool = True):
    """A triangulated sphere, float64 points that float32 cannot hold."""
    g = pv.Sphere(theta_resolution=10, phi_resolution=7).triangulate().cast_to_unstructured_grid()
    g.points = np.asarray(g.points, dtype=np.float64) * np.pi
    g.point_data.clear()
    if assoc:
        set_association(g, random_association(g.n_points))
    return g


def mixed_surface(assoc: bool = True):
    """Triangles and quads in alternating order (tri, quad, tri, quad)."""
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0.5], [2, 1, 0.5],
                    [3, 0, 0], [3, 1, 0.1]], float) / 3.0
    cells = np.array([3, 0, 1, 2, 4, 1, 4, 5, 2, 3, 0, 2, 3, 4, 4, 6, 7, 5])
    g = pv.UnstructuredGrid(cells, np.array([5, 9, 5, 9], np.uint8), pts)
    if assoc:
        set_association(g, random_association(g.n_points, seed=3))
    return g


def tet_volume():
    """Two tetrahedra and their boundary triangles."""
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], float) / 7.0
    cells = np.array([4, 0, 1, 2, 3, 4, 1, 2, 3, 4])
    return pv.UnstructuredGrid(cells, np.array([10, 10], np.uint8), pts)


def assert_same_topology(a, b):
    assert np.array_equal(np.asarray(a.points), np.asarray(b.points))
    assert np.asarray(b.points).dtype == np.float64
    assert np.array_equal(a.celltypes, b.celltypes)
    assert np.array_equal(a.cells, b.cells)


def assert_same_association(a, b):
    assoc_a, assoc_b = association(a), association(b)
    assert assoc_a is not None and assoc_b is not None
    for name in ASSOCIATION_ARRAYS:
        x, y = getattr(assoc_a, name), getattr(assoc_b, name)
        assert y.dtype == x.dtype
        assert np.array_equal(x, y, equal_nan=True), name
        # The arrays in the loaded grid itself have the contract's dtypes.
        assert np.asarray(b.point_data[name]).dtype == (np.int32 if "face" in name else np.float64)


def write_bytes(path, data: bytes):
    path.write_bytes(data)
    return path


# ---------------------------------------------------------------------------
# Round trips
# ---------------------------------------------------------------------------

ASSOC_FORMATS = [
    pytest.param("vtu", {}, id="vtu"),
    pytest.param("vtu", {"binary": False}, id="vtu-ascii"),
    pytest.param("vtp", {}, id="vtp"),
    pytest.param("vtk", {}, id="vtk-legacy"),
    pytest.param("msh", {}, id="msh41-binary"),
    pytest.param("msh", {"binary": False}, id="msh41-ascii"),
    pytest.param("msh", {"msh_version": "2.2"}, id="msh22-binary"),
    pytest.param("msh", {"msh_version": "2.2", "binary": False}, id="msh22-ascii"),
]


@pytest.mark.parametrize("suffix, kwargs", ASSOC_FORMATS)
def test_round_trip_keeps_topology_and_association(tmp_path, suffix, kwargs):
    g = sphere()
    path = tmp_path / f"grid.{suffix}"
    save_grid(g, path, **kwargs)
    back = load_grid(path)
    assert isinstance(back, pv.UnstructuredGrid)
    assert_same_topology(g, back)
    assert_same_association(g, back)


@pytest.mark.parametrize("suffix, kwargs", ASSOC_FORMATS + [pytest.param("su2", {}, id="su2")])
def test_round_trip_keeps_mixed_cell_order(tmp_path, suffix, kwargs):
    g = mixed_surface()
    path = tmp_path / f"mixed.{suffix}"
    save_grid(g, path, **kwargs)
    back = load_grid(path)
    assert_same_topology(g, back)
    if suffix != "su2":
        assert_same_association(g, back)


@pytest.mark.parametrize("suffix", ["vtu", "vtk", "msh", "su2"])
def test_volume_round_trip(tmp_path, suffix):
    g = tet_volume()
    save_grid(g, tmp_path / f"vol.{suffix}")
    assert_same_topology(g, load_grid(tmp_path / f"vol.{suffix}"))


def test_legacy_vtk_is_written_as_version_4_2_and_meshio_reads_it(tmp_path):
    import meshio

    g = sphere()
    save_grid(g, tmp_path / "g.vtk")
    assert (tmp_path / "g.vtk").read_bytes().startswith(b"# vtk DataFile Version 4.2")
    m = meshio.read(tmp_path / "g.vtk")
    assert np.array_equal(m.points, g.points)
    assert m.point_data["cad_face"].dtype.kind == "i" and m.point_data["cad_face"].dtype.itemsize == 4
    assert np.array_equal(m.point_data["cad_face"].ravel(), g.point_data["cad_face"])
    assert np.array_equal(m.point_data["cad_uv"], g.point_data["cad_uv"], equal_nan=True)


def test_legacy_polydata_file(tmp_path):
    head = "# vtk DataFile Version 4.2\nhand made\nASCII\nDATASET POLYDATA\nPOINTS 5 double\n" \
           "0 0 0 1 0 0 1 1 0 0 1 0 2 0 0\n"
    (tmp_path / "p.vtk").write_text(head + "POLYGONS 2 9\n3 1 4 2\n4 0 1 2 3\n")
    g = load_grid(tmp_path / "p.vtk")
    assert list(g.celltypes) == [5, 9] and np.asarray(g.cells).tolist() == [3, 1, 4, 2, 4, 0, 1, 2, 3]
    (tmp_path / "l.vtk").write_text(head + "LINES 1 3\n2 0 1\nPOLYGONS 1 4\n3 1 4 2\n")
    with pytest.raises(GridReadError, match="lines, vertices or strips") as e:
        load_grid(tmp_path / "l.vtk")
    one_line(e, tmp_path / "l.vtk")


def test_vtu_keeps_float64_and_int32_in_the_file(tmp_path):
    # Bit-exactness above already implies it; this checks the declared types.
    save_grid(sphere(), tmp_path / "g.vtu", binary=False)
    text = (tmp_path / "g.vtu").read_text()
    assert 'type="Int32" Name="cad_face"' in text
    assert 'type="Float64" Name="cad_uv"' in text
    assert 'type="Float64" Name="Points"' in text


def test_msh_round_trip_keeps_other_data_and_physical_names(tmp_path):
    g = mixed_surface()
    g.point_data["pressure"] = np.linspace(0, 1, g.n_points)
    g.cell_data["gmsh:physical"] = np.array([7, 7, 8, 8])
    g.cell_data["gmsh:geometrical"] = np.array([1, 2, 3, 3])
    g.cell_data["quality"] = np.array([0.5, 0.25, 1.0, 2.0])
    g.field_data["gmsh:physical_names"] = ["wing", "body"]
    g.field_data["gmsh:physical_dim_tags"] = np.array([[2, 7], [2, 8]], dtype=np.int32)
    for kwargs in ({}, {"msh_version": "2.2"}):
        save_grid(g, tmp_path / "g.msh", **kwargs)
        back = load_grid(tmp_path / "g.msh")
        assert_same_topology(g, back)
        assert np.array_equal(back.point_data["pressure"], g.point_data["pressure"])
        assert np.array_equal(back.cell_data["quality"], g.cell_data["quality"])
        assert np.array_equal(back.cell_data["gmsh:physical"], [7, 7, 8, 8])
        assert np.array_equal(back.cell_data["gmsh:geometrical"], [1, 2, 3, 3])
        assert list(back.field_data["gmsh:physical_names"]) == ["wing", "body"]
        assert "gmsh:dim_tags" not in back.point_data


GMSH_SCRIPT = textwrap.dedent("""
    import sys, json, gmsh
    gmsh.initialize(["-noenv"]); gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add("box")
    gmsh.model.occ.addBox(0, 0, 0, 1, 0.5, 0.25)
    gmsh.model.occ.synchronize()
    gmsh.option.setNumber("Mesh.MeshSizeMax", 0.3)
    gmsh.model.mesh.setRecombine(2, 3)      # one face of quads: in 4.1, tri, quad, tri blocks
    gmsh.model.mesh.generate(2)
    out = sys.argv[1]
    for version in ("2.2", "4.1"):
        for binary in (0, 1):
            gmsh.option.setNumber("Mesh.MshFileVersion", float(version))
            gmsh.option.setNumber("Mesh.Binary", binary)
            gmsh.write(f"{out}/gmsh{version}_{binary}.msh")
    tags, coords, _ = gmsh.model.mesh.getNodes()
    cells = []
    for dim, tag in gmsh.model.getEntities(2):
        types, _, nodes = gmsh.model.mesh.getElements(dim, tag)
        for t, nd in zip(types, nodes):
            cells.append([int(t), [int(x) for x in nd]])
    json.dump({"tags": [int(t) for t in tags], "coords": list(coords), "cells": cells},
              open(f"{out}/gmsh.json", "w"))
    gmsh.finalize()
""")


@pytest.fixture(scope="module")
def gmsh_files(tmp_path_factory):
    """Files written by Gmsh itself (in a subprocess: Gmsh keeps global state)."""
    pytest.importorskip("gmsh")
    import json

    out = tmp_path_factory.mktemp("gmsh")
    subprocess.run([sys.executable, "-c", GMSH_SCRIPT, str(out)], check=True, capture_output=True,
                   timeout=60)
    return out, json.loads((out / "gmsh.json").read_text())


@pytest.mark.parametrize("name", ["gmsh2.2_0.msh", "gmsh2.2_1.msh", "gmsh4.1_0.msh", "gmsh4.1_1.msh"])
def test_reads_gmsh_written_files(gmsh_files, name):
    out, ref = gmsh_files
    g = load_grid(out / name)
    assert association(g) is None
    # The vertices in Gmsh's own order; bit for bit from the binary files
    # (Gmsh's ASCII files hold 16 significant digits).
    coords = np.array(ref["coords"]).reshape(-1, 3)
    pts = np.asarray(g.points)
    assert pts.shape == coords.shape
    if name.endswith("_1.msh"):
        assert np.array_equal(pts, coords)
    else:
        assert np.allclose(pts, coords, rtol=0, atol=1e-15)
    # Every surface element, in the file's order, with the same vertices. A
    # 4.1 file lists them by entity (as Gmsh's API does: triangles, quads,
    # triangles); a 2.2 file by element type (parsed here from the ASCII one).
    index = {t: i for i, t in enumerate(ref["tags"])}
    want = []
    if name.startswith("gmsh4.1"):
        for gmsh_type, nodes in ref["cells"]:
            k = 3 if gmsh_type == 2 else 4
            want += [[index[x] for x in nodes[i:i + k]] for i in range(0, len(nodes), k)]
    else:
        text = (out / "gmsh2.2_0.msh").read_text()
        for line in text.split("$Elements\n")[1].split("$EndElements")[0].splitlines()[1:]:
            v = [int(x) for x in line.split()]
            if v[1] in (2, 3):
                want.append([index[x] for x in v[3 + v[2]:]])
    conn, offs = np.asarray(g.cell_connectivity), np.asarray(g.cell_offsets)
    got = [conn[offs[c]:offs[c + 1]].tolist() for c in np.flatnonzero(np.isin(g.celltypes, [5, 9]))]
    assert got == want
    surf = np.asarray(g.celltypes)[np.isin(g.celltypes, [5, 9])]
    runs = [int(t) for i, t in enumerate(surf) if i == 0 or t != surf[i - 1]]
    assert runs == ([5, 9, 5] if name.startswith("gmsh4.1") else [5, 9])


def test_msh_written_here_is_read_by_gmsh(tmp_path):
    pytest.importorskip("gmsh")
    g = mixed_surface()
    save_grid(g, tmp_path / "m41.msh")
    save_grid(g, tmp_path / "m22.msh", msh_version="2.2")
    code = textwrap.dedent(f"""
        import gmsh
        gmsh.initialize(["-noenv"]); gmsh.option.setNumber("General.Terminal", 0)
        for name in ("m41", "m22"):
            gmsh.clear(); gmsh.open(r"{tmp_path}/" + name + ".msh")
            tags, coords, _ = gmsh.model.mesh.getNodes()
            types, _, _ = gmsh.model.mesh.getElements()
            print(name, len(tags), sorted(int(t) for t in types), len(gmsh.view.getTags()))
        gmsh.finalize()
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    # 8 nodes, triangles (2) and quads (3), and the 6 association arrays as views.
    assert out.stdout.splitlines() == ["m41 8 [2, 3] 6", "m22 8 [2, 3] 6"], out.stderr[-500:]


# ---------------------------------------------------------------------------
# Formats without point data: STL, SU2; CGNS
# ---------------------------------------------------------------------------

def test_stl_carries_no_association_and_loads(tmp_path):
    g = sphere()
    save_grid(g, tmp_path / "s.stl")
    back = load_grid(tmp_path / "s.stl")
    assert association(back) is None
    assert back.n_cells == g.n_cells and set(np.unique(back.celltypes)) == {5}
    # STL stores float32 coordinates; coincident corners are merged.
    assert back.n_points == g.n_points
    assert np.allclose(np.sort(back.points, axis=0), np.sort(g.points, axis=0), atol=1e-6)





def test_stl_splits_quads_and_ascii_reads(tmp_path):
    g = mixed_surface(assoc=False)
    save_grid(g, tmp_path / "m.stl", binary=False)
    back = load_grid(tmp_path / "m.stl")
    _, tris = surface_triangles(g)
    assert back.n_cells == len(tris) == 6
    # Vertices come back merged, numbered in order of first use by the
    # triangles (float32 in the file).
    first_use = np.unique(tris.ravel(), return_index=True)[1]
    order = tris.ravel()[np.sort(first_use)]
    assert np.allclose(back.points, np.asarray(g.points)[order], rtol=0, atol=1e-7)
    assert np.array_equal(np.asarray(back.cells).reshape(-1, 4)[:, 1:],
                          np.argsort(order)[tris])


def test_su2_keeps_no_point_data_but_loads(tmp_path):
    g = sphere()
    save_grid(g, tmp_path / "s.su2")
    back = load_grid(tmp_path / "s.su2")
    assert association(back) is None
    assert_same_topology(g, back)
    assert list(back.field_data["su2:marker_names"]) == ["surface"]


def test_su2_volume_with_markers_round_trip_and_meshio_agrees(tmp_path):
    import meshio

    vol = tet_volume()
    tri = np.array([[0, 1, 2], [0, 1, 3], [1, 2, 4], [0, 2, 3]])
    cells = np.concatenate([np.asarray(vol.cells), np.column_stack([np.full(4, 3), tri]).ravel()])
    g = pv.UnstructuredGrid(cells, np.array([10, 10, 5, 5, 5, 5], np.uint8), np.asarray(vol.points))
    g.cell_data["su2:marker"] = np.array([-1, -1, 0, 0, 1, 1], np.int32)
    g.field_data["su2:marker_names"] = ["wall", "farfield"]
    save_grid(g, tmp_path / "v.su2")
    back = load_grid(tmp_path / "v.su2")
    assert_same_topology(g, back)
    assert np.array_equal(back.cell_data["su2:marker"], [-1, -1, 0, 0, 1, 1])
    assert list(back.field_data["su2:marker_names"]) == ["wall", "farfield"]
    m = meshio.read(tmp_path / "v.su2")  # an independent reader of the same file
    assert np.array_equal(m.points, g.points)
    assert sorted((b.type, len(b)) for b in m.cells) == [("tetra", 2), ("triangle", 4)]


def test_su2_hand_written_2d_with_extra_sections(tmp_path):
    path = tmp_path / "p.su2"
    path.write_text(textwrap.dedent("""\
        % a 2-D grid as SU2 writes it
        NDIME= 2
        NELEM= 2
        5 0 1 2 0
        9 1 3 4 2 1
        NPOIN= 5
        0.0 0.0 0
        1.0 0.0 1
        0.0 1.0 2
        2.0 0.0 3
        2.0 1.0 4
        NMARK= 1
        MARKER_TAG= airfoil
        MARKER_ELEMS= 2
        3 0 1
        3 1 3
        FFD_NBOX= 1
        FFD_CORNER_POINTS= 2
        0.0 0.0
        1.0 1.0
        """))
    g = load_grid(path)
    assert list(g.celltypes) == [5, 9, 3, 3]
    assert np.array_equal(g.points[:, 2], np.zeros(5))
    assert list(g.field_data["su2:marker_names"]) == ["airfoil"]
    save_grid(g, tmp_path / "p2.su2")
    assert (tmp_path / "p2.su2").read_text().startswith("NDIME= 2\n")
    assert_same_topology(g, load_grid(tmp_path / "p2.su2"))


def test_cgns_without_h5py_is_a_clear_error(tmp_path, monkeypatch):
    # Whether or not h5py is installed here: pretend it is not.
    monkeypatch.setattr(cgns, "_h5py_missing", lambda: True)
    path = write_bytes(tmp_path / "g.cgns", b"\x89HDF\r\n\x1a\n" + bytes(64))
    with pytest.raises(GridReadError, match="CGNS needs h5py: pip install h5py"):
        load_grid(path)
    with pytest.raises(GridWriteError, match="CGNS needs h5py: pip install h5py"):
        save_grid(tet_volume(), tmp_path / "out.cgns")
    assert not (tmp_path / "out.cgns").exists()


@pytest.mark.skipif(cgns._h5py_missing(), reason="h5py is not installed (CGNS then raises a clear error)")
def test_cgns_round_trip_of_tetrahedra(tmp_path):  # pragma: no cover - needs h5py
    g = tet_volume()
    save_grid(g, tmp_path / "g.cgns")
    assert_same_topology(g, load_grid(tmp_path / "g.cgns"))


# ---------------------------------------------------------------------------
# Plot3D
# ---------------------------------------------------------------------------

def p3d_blocks(two_d=False):
    """Two surface blocks (3x2 and 2x4) of doubles float32 cannot hold."""
    rng = np.random.default_rng(SEED)
    dims = [(3, 2), (2, 4)] if two_d else [(3, 2, 1), (2, 4, 1)]
    return [(d, rng.random((3, int(np.prod(d)))) * np.pi) for d in dims]


def p3d_ascii(blocks, multi=True, ncoord=3):
    lines = [str(len(blocks))] if multi else []
    lines += [" ".join(map(str, d)) for d, _ in blocks]
    for _, xyz in blocks:
        lines += [" ".join(repr(float(v)) for v in row) for row in xyz[:ncoord]]
    return "\n".join(lines) + "\n"


def p3d_binary(blocks, multi=True, fortran=True, endian="<", real="f8", ncoord=3):
    """Fortran unformatted (record markers) or raw C stream."""
    def rec(payload: bytes) -> bytes:
        if not fortran:
            return payload
        mark = struct.pack(f"{endian}i", len(payload))
        return mark + payload + mark
    d = len(blocks[0][0])
    out = rec(struct.pack(f"{endian}i", len(blocks))) if multi else b""
    out += rec(np.array([x for dims, _ in blocks for x in dims], dtype=f"{endian}i4").tobytes())
    for _, xyz in blocks:
        out += rec(np.asarray(xyz[:ncoord], dtype=f"{endian}{real}").tobytes())
    assert d in (2, 3)
    return out


def expected_points(blocks, ncoord=3, real="f8"):
    pts = np.concatenate([np.asarray(xyz, dtype=real).astype(float).T for _, xyz in blocks])
    if ncoord == 2:
        pts[:, 2] = 0.0
    return pts


def check_p3d(g, blocks, ncoord=3, real="f8"):
    assert np.array_equal(g.points, expected_points(blocks, ncoord, real))
    dims3 = [tuple(d) + (1,) * (3 - len(d)) for d, _ in blocks]
    assert np.array_equal(g.field_data["plot3d_blocks"], dims3)
    assert set(np.unique(g.celltypes)) == {9}
    assert g.n_cells == sum((d[0] - 1) * (d[1] - 1) for d in dims3)


@pytest.mark.parametrize("multi", [True, False], ids=["multi", "single"])
def test_plot3d_ascii(tmp_path, multi):
    blocks = p3d_blocks() if multi else p3d_blocks()[:1]
    path = tmp_path / "g.xyz"
    path.write_text(p3d_ascii(blocks, multi=multi))
    check_p3d(load_grid(path), blocks)


@pytest.mark.parametrize("ncoord", [2, 3], ids=["planar-xy", "xyz"])
def test_plot3d_ascii_2d_header(tmp_path, ncoord):
    blocks = p3d_blocks(two_d=True)
    path = tmp_path / "g.xyz"
    path.write_text(p3d_ascii(blocks, ncoord=ncoord).replace("e", "D"))  # Fortran exponents too
    check_p3d(load_grid(path), blocks, ncoord=ncoord)


@pytest.mark.parametrize("fortran", [True, False], ids=["fortran", "c-stream"])
@pytest.mark.parametrize("multi", [True, False], ids=["multi", "single"])
@pytest.mark.parametrize("endian, real", [("<", "f8"), (">", "f4")], ids=["le-f8", "be-f4"])
def test_plot3d_binary(tmp_path, fortran, multi, endian, real):
    blocks = p3d_blocks() if multi else p3d_blocks()[:1]
    path = write_bytes(tmp_path / "g.xyz", p3d_binary(blocks, multi, fortran, endian, real))
    check_p3d(load_grid(path), blocks, real=real)


@pytest.mark.parametrize("fortran", [True, False], ids=["fortran", "c-stream"])
def test_plot3d_binary_2d_header(tmp_path, fortran):
    blocks = p3d_blocks(two_d=True)
    path = write_bytes(tmp_path / "g.xyz", p3d_binary(blocks, fortran=fortran, ncoord=2))
    check_p3d(load_grid(path), blocks, ncoord=2)


def test_plot3d_quads_run_i_fastest(tmp_path):
    blocks = p3d_blocks()
    path = tmp_path / "g.xyz"
    path.write_text(p3d_ascii(blocks))
    g = load_grid(path)
    # Block 0 is 3x2: quads (0,1,4,3), (1,2,5,4); block 1 (2x4) starts at vertex 6.
    quads = np.asarray(g.cells).reshape(-1, 5)[:, 1:]
    assert quads[:2].tolist() == [[0, 1, 4, 3], [1, 2, 5, 4]]
    assert quads[2:].tolist() == [[6, 7, 9, 8], [8, 9, 11, 10], [10, 11, 13, 12]]





def test_plot3d_save_round_trip(tmp_path):
    blocks = p3d_blocks()
    write_bytes(tmp_path / "g.xyz", p3d_binary(blocks, fortran=True))
    g = load_grid(tmp_path / "g.xyz")
    g.points = g.points + 1e-3  # a deformed grid, same topology
    save_grid(g, tmp_path / "out.xyz")
    assert (tmp_path / "out.xyz").read_text().startswith("2\n3 2 1\n2 4 1\n")
    back = load_grid(tmp_path / "out.xyz")
    assert_same_topology(g, back)
    assert np.array_equal(back.field_data["plot3d_blocks"], g.field_data["plot3d_blocks"])
    # Through a VTU (field data kept) and back to Plot3D.
    save_grid(back, tmp_path / "g.vtu")
    save_grid(load_grid(tmp_path / "g.vtu"), tmp_path / "again.xyz")
    assert (tmp_path / "again.xyz").read_text() == (tmp_path / "out.xyz").read_text()


def test_plot3d_save_needs_block_structure(tmp_path):
    with pytest.raises(GridWriteError, match="plot3d_blocks"):
        save_grid(sphere(), tmp_path / "s.xyz")
    g = mixed_surface(assoc=False)
    g.field_data["plot3d_blocks"] = np.array([[4, 2, 1]])
    with pytest.raises(GridWriteError, match="not the lattices"):
        save_grid(g, tmp_path / "m.xyz")
    assert sorted(os.listdir(tmp_path)) == []


# ---------------------------------------------------------------------------
# Bad input: one clear line naming the file
# ---------------------------------------------------------------------------

def one_line(exc_info, path):
    msg = str(exc_info.value)
    assert "\n" not in msg and str(path) in msg, msg
    assert isinstance(exc_info.value, UserInputError)
    return msg


def test_missing_file(tmp_path):
    with pytest.raises(InputFileNotFound) as e:
        load_grid(tmp_path / "nope.vtu")
    assert "no such file" in one_line(e, tmp_path / "nope.vtu")


def test_folder_is_not_a_grid_file(tmp_path):
    (tmp_path / "d.vtu").mkdir()
    with pytest.raises(InputFileNotFound, match="not a regular file"):
        load_grid(tmp_path / "d.vtu")


@pytest.mark.parametrize("suffix", ["vtu", "vtk", "vtp", "msh", "su2", "stl", "xyz", "cgns"])
def test_empty_file(tmp_path, suffix):
    path = write_bytes(tmp_path / f"e.{suffix}", b"")
    with pytest.raises(GridReadError) as e:
        load_grid(path)
    assert "empty file" in one_line(e, path)


@pytest.mark.parametrize("suffix", ["vtu", "vtk", "vtp", "msh", "su2", "stl", "xyz", "cgns"])
def test_garbled_file(tmp_path, suffix, capfd):
    path = write_bytes(tmp_path / f"g.{suffix}", np.random.default_rng(SEED).bytes(3000))
    with pytest.raises(GridReadError) as e:
        load_grid(path)
    one_line(e, path)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # nothing from VTK or meshio on the terminal


@pytest.mark.parametrize("suffix, kwargs", [("vtu", {}), ("vtp", {}), ("vtk", {}), ("msh", {}),
                                            ("msh", {"msh_version": "2.2"}), ("su2", {}),
                                            ("stl", {})])
def test_truncated_file(tmp_path, suffix, kwargs, capfd):
    g = sphere()
    full = tmp_path / f"full.{suffix}"
    save_grid(g, full, **kwargs)
    data = full.read_bytes()
    path = write_bytes(tmp_path / f"half.{suffix}", data[:len(data) // 2])
    with pytest.raises(GridReadError) as e:
        load_grid(path)
    one_line(e, path)
    assert capfd.readouterr().err == ""


# A truncated C-stream Plot3D file (no record markers) is refused too, but as
# "not a Plot3D grid" rather than "truncated": noted on the issue.
@pytest.mark.parametrize("fortran", [True, False], ids=["fortran", "c-stream"])
def test_truncated_binary_plot3d(tmp_path, fortran):
    data = p3d_binary(p3d_blocks(), fortran=fortran)
    path = write_bytes(tmp_path / "t.xyz", data[:-40])
    with pytest.raises(GridReadError, match="truncated Plot3D") as e:
        load_grid(path)
    one_line(e, path)


def test_truncated_ascii_plot3d(tmp_path):
    text = p3d_ascii(p3d_blocks())
    path = tmp_path / "t.xyz"
    path.write_text(text[:len(text) // 2].rsplit(" ", 1)[0])
    with pytest.raises(GridReadError, match="needing 42 coordinates") as e:
        load_grid(path)
    one_line(e, path)


def test_unknown_suffix(tmp_path):
    path = write_bytes(tmp_path / "g.obj", b"v 0 0 0\n")
    with pytest.raises(GridReadError, match="unsupported grid suffix '.obj'") as e:
        load_grid(path)
    one_line(e, path)
    with pytest.raises(GridWriteError, match="unsupported grid suffix"):
        save_grid(sphere(), tmp_path / "g.obj2")


def test_file_with_no_points(tmp_path):
    # A valid VTU without points, written by VTK itself.
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridWriter

    w = vtkXMLUnstructuredGridWriter()
    w.SetInputData(pv.UnstructuredGrid())
    w.SetFileName(str(tmp_path / "empty.vtu"))
    w.Write()
    with pytest.raises(GridReadError, match="holds no points") as e:
        load_grid(tmp_path / "empty.vtu")
    one_line(e, tmp_path / "empty.vtu")


def test_file_with_points_but_no_cells(tmp_path):
    path = tmp_path / "p.su2"
    path.write_text("NDIME= 3\nNELEM= 0\nNPOIN= 1\n0 0 0 0\nNMARK= 0\n")
    with pytest.raises(GridReadError, match="no cells"):
        load_grid(path)


def test_nan_coordinate_names_the_vertex(tmp_path):
    g = sphere(assoc=False)
    pts = np.array(g.points)
    pts[5, 1] = np.nan
    g.points = pts
    with pytest.raises(GridWriteError, match="vertex 5 has a non-finite coordinate"):
        save_grid(g, tmp_path / "n.vtu")
    # Such a file written by another tool is refused on reading.
    g.save(tmp_path / "n.vtu")
    with pytest.raises(GridReadError, match="vertex 5 has a non-finite coordinate") as e:
        load_grid(tmp_path / "n.vtu")
    one_line(e, tmp_path / "n.vtu")


def raw_vtu(tmp_path, name="a.vtu", **arrays):
    """A VTU written by VTK with arbitrary point data (what another tool may write)."""
    g = sphere(assoc=False)
    for key, value in arrays.items():
        g.point_data[key] = value
    g.save(tmp_path / name)
    return tmp_path / name, g.n_points


def test_association_wrong_shape_names_the_field(tmp_path):
    n = sphere(assoc=False).n_points
    path, _ = raw_vtu(tmp_path, cad_face=np.zeros(n, np.int32), cad_uv=np.ones((n, 3)))
    with pytest.raises(GridReadError, match=r"cad_uv must have shape \(n, 2\)") as e:
        load_grid(path)
    one_line(e, path)


def test_association_wrong_dtype_names_the_field(tmp_path):
    n = sphere(assoc=False).n_points
    path, _ = raw_vtu(tmp_path, cad_face=np.full(n, 1.5), cad_uv=np.ones((n, 2)))
    with pytest.raises(GridReadError, match="cad_face: vertex 0 has 1.5, not an integer face index"):
        load_grid(path)





def test_association_wrong_length_names_the_field(tmp_path, capfd):
    # A legacy ASCII file whose cad_face field array is too short.
    path = tmp_path / "short.vtk"
    path.write_text(textwrap.dedent("""\
        # vtk DataFile Version 4.2
        hand made
        ASCII
        DATASET UNSTRUCTURED_GRID
        POINTS 3 double
        0 0 0 1 0 0 0 1 0
        CELLS 1 4
        3 0 1 2
        CELL_TYPES 1
        5
        POINT_DATA 3
        FIELD FieldData 2
        cad_face 1 2 int
        0 1
        cad_uv 2 3 double
        0 0 1 0 0 1
        """))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no pyvista "invalid mesh" warning either
        with pytest.raises(GridReadError, match="cad_face has 2 values, but the grid has 3 vertices") as e:
            load_grid(path)
    one_line(e, path)
    assert capfd.readouterr().err == ""
    tri = pv.UnstructuredGrid(np.array([3, 0, 1, 2]), np.array([5]), np.eye(3))
    with pytest.raises(GridReadError, match="cad_face has 2 values, but the grid has 3 vertices"):
        set_association(tri, Association([0, 0], [[0, 0], [1, 1]]))
    with pytest.raises(GridReadError, match="cad_uv has 3 values, but the grid has 2 vertices"):
        Association([0, 0], np.zeros((3, 2)))


def test_association_nan_uv_on_a_face_names_the_vertex(tmp_path):
    n = sphere(assoc=False).n_points
    uv = np.zeros((n, 2))
    uv[7] = np.nan
    path, _ = raw_vtu(tmp_path, cad_face=np.zeros(n, np.int32), cad_uv=uv)
    with pytest.raises(GridReadError, match=r"cad_uv: vertex 7 is on a CAD face but its \(u, v\) is "
                                            r"\(nan, nan\)") as e:
        load_grid(path)
    one_line(e, path)


def test_association_second_face_needs_a_first(tmp_path):
    n = sphere(assoc=False).n_points
    face, face2 = np.zeros(n, np.int32), np.full(n, -1, np.int32)
    face[4], face2[4] = -1, 2
    path, _ = raw_vtu(tmp_path, cad_face=face, cad_uv=np.zeros((n, 2)), cad_face2=face2,
                      cad_uv2=np.zeros((n, 2)))
    with pytest.raises(GridReadError, match="cad_face2: vertex 4 has a second face"):
        load_grid(path)


def test_association_as_cell_data_or_incomplete_is_refused(tmp_path):
    g = sphere(assoc=False)
    g.cell_data["cad_face"] = np.zeros(g.n_cells, np.int32)
    with pytest.raises(GridReadError, match="cad_face is cell data"):
        association(g)
    g = sphere(assoc=False)
    g.point_data["cad_face"] = np.zeros(g.n_points, np.int32)
    with pytest.raises(GridReadError, match="cad_uv is missing"):
        association(g)
    g = sphere(assoc=False)
    g.point_data["cad_uv"] = np.zeros((g.n_points, 2))
    with pytest.raises(GridReadError, match="cad_uv is present but cad_face is missing"):
        association(g)
    with pytest.raises(GridReadError, match="cad_face must hold integer face indices"):
        Association(np.array(["a", "b"]), np.zeros((2, 2)))
    with pytest.raises(GridReadError, match=r"cad_face: vertex 1 has -3"):
        Association([0, -3], np.zeros((2, 2)))


@pytest.mark.slow
def test_no_reader_crashes_the_interpreter_on_garbage(tmp_path):
    """Random bytes, and valid headers followed by random bytes, in a child
    process: every file must end in GridReadError, none in a crash."""
    rng = np.random.default_rng(SEED)
    heads = {"vtu": b'<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid" version="0.1" '
                    b'byte_order="LittleEndian" header_type="UInt32">\n<UnstructuredGrid>\n'
                    b'<Piece NumberOfPoints="1000000" NumberOfCells="7">\n',
             "vtk": b"# vtk DataFile Version 4.2\nx\nBINARY\nDATASET UNSTRUCTURED_GRID\n"
                    b"POINTS 100000000 double\n",
             "msh": b"$MeshFormat\n4.1 1 8\n\x01\x00\x00\x00\n$EndMeshFormat\n$Nodes\n"}
    files = []
    for suffix, head in heads.items():
        for k in range(4):
            body = rng.bytes(int(rng.integers(100, 4000)))
            path = tmp_path / f"r{k}.{suffix}"
            path.write_bytes(head + body if k % 2 else body)
            files.append(str(path))
    good = tmp_path / "ok.vtu"
    save_grid(sphere(), good)
    data = good.read_bytes()
    for k in range(6):  # a real file with a few bytes overwritten
        b = bytearray(data)
        for i in rng.integers(0, len(b), 6):
            b[i] = int(rng.integers(256))
        (tmp_path / f"flip{k}.vtu").write_bytes(bytes(b))
        files.append(str(tmp_path / f"flip{k}.vtu"))
    code = textwrap.dedent("""
        import sys
        from cadadapt.grid import load_grid
        from cadadapt.errors import GridReadError
        for path in sys.argv[1:]:
            try:
                load_grid(path)
                print("loaded", path)
            except GridReadError as exc:
                assert "\\n" not in str(exc)
                print("error", path)
    """)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-c", code, *files], capture_output=True, text=True,
                         env=env, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    assert len(lines) == len(files)
    assert all(ln.startswith("error") for ln in lines[:12])
    assert out.stderr == ""


def test_cell_type_ids_are_vtks():
    from cadadapt.grid import cells

    for name in ("VERTEX", "LINE", "TRIANGLE", "POLYGON", "QUAD", "TETRA", "VOXEL", "HEXAHEDRON", "WEDGE",
                 "PYRAMID"):
        assert getattr(cells, name) == int(getattr(pv.CellType, name)), name


def test_import_grid_module_does_not_load_pyvista():
    code = ("import sys, cadadapt, cadadapt.grid; "
            "print(any(m == 'pyvista' or m.startswith(('pyvista.', 'vtkmodules', 'meshio')) "
            "for m in sys.modules))")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.split() == ["False"]


# ---------------------------------------------------------------------------
# Saving: inputs, atomicity, folders
# ---------------------------------------------------------------------------

def test_refuses_to_write_onto_an_input(tmp_path):
    src = tmp_path / "in.vtu"
    save_grid(sphere(), src)
    before = src.read_bytes()
    link = tmp_path / "link.vtu"
    link.symlink_to(src)
    for target in (src, tmp_path / "." / "in.vtu", link):
        with pytest.raises(GridWriteError, match="refusing to write onto an input file") as e:
            save_grid(mixed_surface(), target, inputs=[str(src)])
        one_line(e, target)
    assert src.read_bytes() == before
    save_grid(mixed_surface(), tmp_path / "out.vtu", inputs=[src])  # another path is fine


def test_no_partial_file_when_the_writer_raises(tmp_path, monkeypatch):
    target = tmp_path / "sub" / "deeper" / "g.vtu"

    def broken(out, tmp, path, **_):
        tmp.write_bytes(b"<?xml half a file")
        raise RuntimeError("disk on fire")

    monkeypatch.setitem(F.FORMATS, "vtu", dataclasses.replace(F.FORMATS["vtu"], write=broken))
    with pytest.raises(RuntimeError, match="disk on fire"):
        save_grid(sphere(), target)
    assert os.listdir(tmp_path) == []  # neither the file, its temporary, nor the folders

    existing = tmp_path / "keep.vtu"
    existing.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        save_grid(sphere(), existing)
    assert existing.read_bytes() == b"old" and os.listdir(tmp_path) == ["keep.vtu"]


def test_no_partial_file_when_the_format_cannot_hold_the_grid(tmp_path):
    vol = tet_volume()
    for name in ("v.vtp", "v.stl"):
        with pytest.raises(GridWriteError) as e:
            save_grid(vol, tmp_path / name)
        one_line(e, tmp_path / name)
    g = sphere()
    uv, face = np.array(g.point_data["cad_uv"]), np.array(g.point_data["cad_face"])
    face[2], uv[2] = 1, np.nan
    g.point_data["cad_face"], g.point_data["cad_uv"] = face, uv
    with pytest.raises(GridWriteError, match="cad_uv: vertex 2 is on a CAD face"):
        save_grid(g, tmp_path / "bad.vtu")
    assert os.listdir(tmp_path) == []


def test_missing_folder_is_created_and_mode_is_usual(tmp_path):
    target = tmp_path / "a" / "b" / "g.vtu"
    save_grid(sphere(), target)
    assert target.is_file()
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask
    (tmp_path / "d.vtu").mkdir()
    with pytest.raises(GridWriteError, match="is a folder"):
        save_grid(sphere(), tmp_path / "d.vtu")


def test_save_does_not_touch_a_float32_grid(tmp_path):
    g = pv.Sphere(theta_resolution=6, phi_resolution=5).cast_to_unstructured_grid()
    set_association(g, random_association(g.n_points))
    before = np.array(g.points)
    save_grid(g, tmp_path / "s.vtu")
    assert g.points.dtype == np.float32 and np.array_equal(g.points, before)
    assert np.array_equal(load_grid(tmp_path / "s.vtu").points, before.astype(np.float64))


@pytest.mark.slow
def test_many_round_trips_in_one_process(tmp_path):
    """Regression: handing VTK numpy views of VTK memory corrupted VTK's
    object map after a few round trips (a segfault much later). In a child
    process, with the garbage collector off (it made the crash near-certain)."""
    code = textwrap.dedent(f"""
        import gc, sys
        sys.path.insert(0, {str(REPO / "tests")!r})
        gc.disable()
        import numpy as np
        from test_grid_io import sphere, mixed_surface, assert_same_topology, assert_same_association
        from cadadapt.grid import load_grid, save_grid
        for i in range(300):  # with the bug back, this crashed in 2 runs of 3
            g = sphere() if i % 2 else mixed_surface()
            path = {str(tmp_path)!r} + f"/g{{i % 7}}.vtp"
            save_grid(g, path)
            back = load_grid(path)
            assert_same_topology(g, back)
            assert_same_association(g, back)
        print("ok")
    """)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-1500:]


def test_save_accepts_polydata_and_does_not_touch_the_input(tmp_path):
    g = pv.Sphere(theta_resolution=6, phi_resolution=5)
    pts = np.array(g.points)
    save_grid(g, tmp_path / "s.vtu")
    back = load_grid(tmp_path / "s.vtu")
    assert np.array_equal(back.points, pts.astype(np.float64))
    assert g.points.dtype == np.float32 and "cad_face" not in g.point_data


# ---------------------------------------------------------------------------
# The helpers over arrays
# ---------------------------------------------------------------------------

def test_association_is_coerced_and_immutable():
    face = np.array([0, -1, 2], dtype=np.int64)
    uv = np.array([[0.5, 0.25], [np.nan, np.nan], [1.0, 2.0]])
    a = Association(face.astype(float), uv)
    assert a.cad_face.dtype == np.int32 and a.cad_uv.dtype == np.float64
    assert a.cad_face2.tolist() == [-1, -1, -1] and np.isnan(a.cad_uv2).all()
    assert a.on_cad.tolist() == [True, False, True] and a.n_vertices == 3
    with pytest.raises(ValueError):
        a.cad_face[0] = 5
    uv[0, 0] = 9.0  # the caller's array stays writable and separate
    assert a.cad_uv[0, 0] == 0.5
    with pytest.raises(Exception):
        a.cad_face = face
    assert Association.unassociated(4).on_cad.sum() == 0


def test_set_association_and_strip(tmp_path):
    g = sphere(assoc=False)
    assert association(g) is None
    assoc = random_association(g.n_points)
    set_association(g, assoc)
    assert g.point_data["cad_face"].dtype == np.int32
    stripped = strip_association(g)
    assert association(stripped) is None
    assert all(name in g.point_data for name in ASSOCIATION_ARRAYS)  # original untouched
    assert np.array_equal(stripped.points, g.points) and np.array_equal(stripped.cells, g.cells)
    with pytest.raises(TypeError):
        set_association(g, {"cad_face": assoc.cad_face})


def test_surface_triangles_splits_quads():
    g = mixed_surface(assoc=False)
    points, tris, cells = surface_triangles(g, return_cells=True)
    assert points.dtype == np.float64 and points.shape == (8, 3)
    assert tris.tolist() == [[0, 1, 2], [1, 4, 5], [1, 5, 2], [0, 2, 3], [4, 6, 7], [4, 7, 5]]
    assert cells.tolist() == [0, 1, 1, 2, 3, 3]
    p2, t2 = surface_triangles(sphere())
    assert t2.shape == (sphere().n_cells, 3)
    with pytest.raises(GridReadError, match="cell 0 is a TETRA"):
        surface_triangles(tet_volume())
