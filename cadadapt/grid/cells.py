"""Cells of grids: VTK's cell type ids, surface cells, edges, quality, orientation.

Every module of cadadapt that needs a cell type id, a cell's node count, the
triangles of a triangle/quad surface, its edges or its quality takes them
from here. The ids are VTK's (``vtkCellType.h``, which SU2 shares and
``pyvista.CellType`` names; a test checks they agree), written out so that
importing the grid stage loads no VTK.

A surface grid's cells are held as ``types`` (M,) uint8 and ``cells`` (M, 4)
int64: the vertex ids of each triangle or quad, a triangle's fourth entry
``-1``. Cells keep their type through adaptation; the triangles are only an
internal view (a quad ``(a, b, c, d)`` splits along its diagonal a-c into
``(a, b, c)`` and ``(a, c, d)``, same orientation).
"""

from __future__ import annotations

import numpy as np

__all__ = ["VERTEX", "LINE", "TRIANGLE", "POLYGON", "QUAD", "TETRA", "VOXEL", "HEXAHEDRON", "WEDGE",
           "PYRAMID", "LINEAR_NODES", "LINEAR_DIMENSION", "VOLUME_NODES", "type_name", "triangulate", "edges",
           "quality", "cell_measures", "to_unstructured", "normal_signs", "unwrap_corners"]

VERTEX, LINE, TRIANGLE, POLYGON, QUAD = 1, 3, 5, 7, 9
TETRA, VOXEL, HEXAHEDRON, WEDGE, PYRAMID = 10, 11, 12, 13, 14

#: Nodes of each linear cell type the grid files hold (a voxel is read as a
#: hexahedron by every format but VTK's own).
LINEAR_NODES = {VERTEX: 1, LINE: 2, TRIANGLE: 3, QUAD: 4, TETRA: 4, HEXAHEDRON: 8, WEDGE: 6, PYRAMID: 5}
#: Topological dimension of each of them.
LINEAR_DIMENSION = {VERTEX: 0, LINE: 1, TRIANGLE: 2, QUAD: 2, TETRA: 3, HEXAHEDRON: 3, WEDGE: 3, PYRAMID: 3}
#: Nodes of each 3-D cell type a volume grid may hold.
VOLUME_NODES = {TETRA: 4, VOXEL: 8, HEXAHEDRON: 8, WEDGE: 6, PYRAMID: 5}


def type_name(t: int) -> str:
    """VTK's name of cell type ``t`` (``"TRIANGLE"``), for messages."""
    import pyvista as pv

    try:
        return pv.CellType(int(t)).name
    except ValueError:
        return f"VTK cell type {int(t)}"


def triangulate(types: np.ndarray, cells: np.ndarray):
    """Triangles of a triangle/quad surface, in cell order.

    Parameters
    ----------
    types : (M,) uint8
        TRIANGLE or QUAD.
    cells : (M, 4) int64
        Vertex ids; ``-1`` fourth entry for a triangle.

    Returns
    -------
    triangles : (T, 3) int64
        A quad's two triangles follow each other.
    cell_of : (T,) int64
        The cell each triangle comes from.
    """
    quad = np.asarray(types) == QUAD
    per = np.where(quad, 2, 1)
    cell_of = np.repeat(np.arange(len(types), dtype=np.int64), per)
    second = np.arange(cell_of.size) - np.repeat(np.cumsum(per) - per, per)
    c = cells[cell_of]
    tris = np.column_stack([c[:, 0], c[np.arange(len(c)), 1 + second], c[np.arange(len(c)), 2 + second]])
    return tris.astype(np.int64), cell_of


def edges(types: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Unique undirected edges (E, 2) of a triangle/quad surface (the cells'
    own edges: a quad's diagonal is not one), sorted by (low, high) vertex."""
    quad = np.asarray(types) == QUAD
    k = np.where(quad, 4, 3)
    a = np.concatenate([cells[:, j] for j in range(4)])
    b = np.concatenate([np.where(k > j + 1, cells[:, (j + 1) % 4], cells[:, 0]) for j in range(4)])
    keep = np.concatenate([k > j for j in range(4)])
    a, b = a[keep], b[keep]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    # A 1-D key: np.unique(axis=0) sorts rows lexicographically, several
    # times slower than on one integer column; and a sort, not np.unique,
    # whose hash-based path in numpy 2.4 is ~20x slower than a sort here.
    n = int(hi.max(initial=0)) + 1
    key = np.sort(lo * n + hi)
    key = key[np.r_[True, key[1:] != key[:-1]]] if len(key) else key
    return np.column_stack([key // n, key % n]).astype(np.int64)


def quality(points: np.ndarray, types: np.ndarray, cells: np.ndarray) -> dict:
    """Minimum angle (deg) and scaled Jacobian of the cells (VTK's measures:
    triangles by a compiled pass of verdict's formulas, equal to VTK's to
    round-off, quads through pyvista's ``cell_quality``), and their worst
    values.

    Returns
    -------
    dict
        ``min_angle_deg``, ``mean_min_angle_deg``, ``min_scaled_jacobian``,
        ``p01_min_angle_deg`` (the 1st percentile of the cells' minimum angle).
    """
    from ._kernels import triangle_quality

    types = np.asarray(types)
    quad = types == QUAD
    any_quad = bool(quad.any())
    # Triangles by the compiled pass (verdict's formulas, VTK's to
    # round-off); quads, if any, through VTK itself.
    tri = np.asarray(cells)[~quad, :3] if any_quad else np.asarray(cells)[:, :3]
    ma, sj = triangle_quality(np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(tri, dtype=np.int64))
    if any_quad:
        ma_tri, sj_tri = ma, sj
        ma, sj = np.empty(len(types)), np.empty(len(types))
        ma[~quad], sj[~quad] = ma_tri, sj_tri
        q = cell_measures(to_unstructured(points, types[quad], np.asarray(cells)[quad]),
                          ("min_angle", "scaled_jacobian"))
        ma[quad], sj[quad] = q["min_angle"], q["scaled_jacobian"]
    return {"min_angle_deg": float(ma.min()), "mean_min_angle_deg": float(ma.mean()),
            "min_scaled_jacobian": float(sj.min()), "p01_min_angle_deg": float(np.percentile(ma, 1))}


def cell_measures(grid, measures, null_value: float = -1.0) -> dict:
    """VTK's per-cell quality ``measures`` (names of pyvista's
    ``cell_quality``) of a pyvista grid: {name: (M,) float}, ``null_value``
    where a measure does not apply to a cell's type."""
    q = grid.cell_quality(list(measures), null_value=null_value)
    return {m: np.asarray(q.cell_data[m], dtype=float) for m in measures}


def to_unstructured(points, types, cells):
    """A ``pyvista.UnstructuredGrid`` of a triangle/quad surface."""
    import pyvista as pv

    types = np.asarray(types, dtype=np.uint8)
    k = np.where(types == QUAD, 4, 3)
    flat = np.concatenate([k[:, None], cells], axis=1).ravel()
    flat = flat[np.concatenate([np.ones((len(k), 1), bool), cells >= 0], axis=1).ravel()]
    return pv.UnstructuredGrid(flat, types, np.asarray(points, dtype=float))


def unwrap_corners(uv: np.ndarray, period) -> np.ndarray:
    """(M, k, 2) (u, v) of each cell's corners brought into one period around
    the cell's first known corner, in each periodic direction: a cell across
    a closed face's seam has corners at u near 0 and near the period, and
    their mean would land on the far side of the surface.

    Parameters
    ----------
    uv : (M, k, 2) float
        NaN where a corner does not carry the face.
    period : (float or None, float or None)
    """
    out = np.array(uv, dtype=float)
    first = np.argmax(np.isfinite(out[..., 0]), axis=1)
    ref = out[np.arange(len(out)), first][:, None, :]                    # (M, 1, 2)
    for k, per in enumerate(period):
        if per:
            d = out[..., k] - ref[..., k]
            out[..., k] = ref[..., k] + d - per * np.round(d / per)
    return out


def normal_signs(cad, points, triangles, faces, uv, triangle_face=None, *, known=None,
                 return_normals: bool = False):
    """Sign of each triangle's normal against its face's outward CAD normal.

    The face of a triangle is ``triangle_face`` when given (a mesher knows
    it), else the lowest-numbered face all three corners carry; its normal is
    taken at the mean of the corners' (u, v) on it.

    Parameters
    ----------
    cad : CadModel
    points : (N, 3) float
    triangles : (T, 3) int
    faces : (N, K) int32
        Association slots (``-1`` empty).
    uv : (N, K, 2) float
    triangle_face : (T,) int, optional
    known : ((T,) bool, (T, 3) float, (T,) int), optional
        Triangles whose CAD normal is already known, those normals and the
        faces they were taken on (-1: none): what ``return_normals`` gave
        for the same faces, slots and (u, v) of their corners (the
        adaptation's check reuses the set-up's where nothing of it changed;
        the triangles' own normals are always computed from ``points``).
    return_normals : bool
        Also return each triangle's CAD normal and its face.

    Returns
    -------
    (T,) float
        +1 or -1 (+1 for a triangle on no common face, or flat: its height
        below 1e-12 L, where round-off of its corners decides its normal; a
        mesher's sliver along a sharp trailing edge is 1e-17 L high).
    (T, 3) float, (T,) int
        With ``return_normals``: the unit CAD normal (zero where none) and the face it was taken on (-1 where none).
    """
    from ._kernels import triangle_centres, triangle_frames

    tri = np.ascontiguousarray(triangles, dtype=np.int64)
    slots = np.ascontiguousarray(faces, dtype=np.int64)
    # One compiled pass: each triangle's normal (zero where flat) and the
    # faces carried by all three corners, ascending (-1 padded), tried in
    # that order, the lowest first.
    n_tri, common = triangle_frames(np.ascontiguousarray(points, dtype=float), tri, slots, 1e-12 * cad.size)
    if triangle_face is not None:
        common = np.asarray(triangle_face, dtype=np.int64)[:, None]
    if known is not None:
        done = np.array(known[0], dtype=bool)                # a copy: filled in below
        cad_n = np.where(done[:, None], known[1], 0.0)
        cad_f = np.where(done, known[2], -1).astype(np.int64)
    else:
        cad_n = np.zeros((len(tri), 3))
        cad_f = np.full(len(tri), -1, dtype=np.int64)
        done = np.zeros(len(tri), dtype=bool)
    lo = np.array([f.uv_bounds[0::2] for f in cad.faces], dtype=float).reshape(-1, 2)
    period = np.array([[per or 0.0 for per in f.period] for f in cad.faces], dtype=float).reshape(-1, 2)
    uv = np.ascontiguousarray(uv, dtype=float)
    for rank in range(common.shape[1]):
        todo = np.flatnonzero(~done & (common[:, rank] >= 0))
        if not len(todo):
            continue
        fr = common[todo, rank]
        order = np.argsort(fr, kind="stable")
        todo, fr = todo[order], fr[order]
        # A corner of a mesher's triangle may not carry its face (a vertex
        # on three faces of which two are stored): the others place it.
        centre = triangle_centres(tri, slots, uv, todo, fr, lo, period)
        starts = np.flatnonzero(np.r_[True, fr[1:] != fr[:-1]])
        for a, b in zip(starts, np.r_[starts[1:], len(fr)]):
            ok = np.flatnonzero(np.isfinite(centre[a:b, 0])) + a
            if not len(ok):
                continue
            sel = todo[ok]
            cad_n[sel], cad_f[sel], done[sel] = cad.faces[int(fr[a])].normal(centre[ok]), fr[a], True
    sign = np.sign(np.einsum("ij,ij->i", n_tri, cad_n))
    sign[sign == 0] = 1.0
    return (sign, cad_n, cad_f) if return_normals else sign
