"""Propagation of a surface displacement into a volume grid (issue 6, part 4).

After a surface grid has been adapted (by either method), the volume grid
around it follows:

1. **Wall nodes.** Each surface vertex is matched (KD-tree) to the nearest
   volume node within ``tolerances.association * model_size``; a matched
   node is a wall node and is put *exactly* on the adapted surface vertex.
2. **Fixed boundary.** The other nodes of the volume's boundary (the nodes
   of cell faces used by one cell only: far field, symmetry plane) keep
   their positions.
3. **Interior.** A greedy-reduced RBF (:func:`cadadapt.rbf.reduce`) whose
   candidate centres are the wall nodes (their displacement) and a spaced
   subset of the fixed boundary nodes (zero) moves every other node. What
   the RBF misses at the boundary nodes (``options.tolerance`` times the
   largest displacement if the greedy converges, more if it stops at
   ``max_centres``) is carried into the volume: the miss of the nearest
   boundary node times a Wendland C2 decay of the distance to it, over 20
   times the largest miss, so the cells next to the wall follow the wall and
   thin ones are not inverted.
4. **Check.** Corner tetrahedra of every cell before and after give the
   inverted cells (:func:`count_inverted`).

Coincident nodes (the interfaces of a multi-block Plot3D grid, whose blocks
are stacked without merging) are merged for the topology and moved
together, so a block interface is neither boundary nor torn apart.

Cells: tetrahedra, pyramids, wedges, hexahedra and voxels; 0-, 1- and 2-D
cells in a volume file (boundary markers) are carried along and ignored by
the topology; other 3-D cells (quadratic, polyhedra) are refused.
"""

from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from ..coerce import as_points
from ..errors import GridReadError, UserInputError
from ..grid import cells as C
from ..progress import stage
from .rbf import RBFOptions, _reduce, wendland_c2
from ..tolerances import DEFAULT_TOLERANCES, Tolerances

log = logging.getLogger(__name__)

__all__ = ["propagate", "linearise", "VolumeMap", "signed_corner_volumes", "count_inverted", "boundary_nodes", "VOLUME_RBF", "CORNER_TETS",
           "CELL_FACES"]


#: Corner tetrahedra (corner, a, b, c) of each cell type, in VTK's local
#: numbering: a, b, c are the corner's three edge-neighbours, ordered so that
#: det(a - corner, b - corner, c - corner) > 0 for a valid cell in VTK's
#: orientation. A tetrahedron has one (itself); a pyramid's apex has four
#: edge-neighbours and no corner tetrahedron of its own: the four of its base
#: corners are the four tetrahedra of the base's two diagonal splits.
CORNER_TETS = {
    C.TETRA: ((0, 1, 2, 3),),
    C.PYRAMID: ((0, 1, 3, 4), (1, 2, 0, 4), (2, 3, 1, 4), (3, 0, 2, 4)),
    C.WEDGE: ((0, 2, 1, 3), (1, 0, 2, 4), (2, 1, 0, 5), (3, 0, 4, 5), (4, 3, 1, 5), (5, 2, 3, 4)),
    C.HEXAHEDRON: ((0, 1, 3, 4), (1, 2, 0, 5), (2, 3, 1, 6), (3, 0, 2, 7),
                  (4, 5, 0, 7), (5, 1, 4, 6), (6, 2, 5, 7), (7, 4, 3, 6)),
    C.VOXEL: ((0, 1, 2, 4), (1, 3, 0, 5), (2, 0, 3, 6), (3, 2, 1, 7),
             (4, 5, 0, 6), (5, 1, 4, 7), (6, 4, 2, 7), (7, 3, 5, 6)),
}

#: Faces of each cell type (local numbering; orientation irrelevant here).
CELL_FACES = {
    C.TETRA: ((0, 1, 2), (0, 1, 3), (1, 2, 3), (0, 2, 3)),
    C.PYRAMID: ((0, 1, 2, 3), (0, 1, 4), (1, 2, 4), (2, 3, 4), (3, 0, 4)),
    C.WEDGE: ((0, 1, 2), (3, 4, 5), (0, 1, 4, 3), (1, 2, 5, 4), (2, 0, 3, 5)),
    C.HEXAHEDRON: ((0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)),
    C.VOXEL: ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)),
}

_MAX_CORNERS = 8

#: Candidate centres of the fixed boundary kept for the greedy reduction
#: (a spaced subset: the far field needs few, the greedy evaluates every
#: candidate at each step).
FIXED_CANDIDATES = 3000
#: Wall candidates kept (a uniformly spaced subset beyond this; the wall
#: nodes left out are still set exactly and their RBF residual corrected).
WALL_CANDIDATES = 60000
#: The RBF settings of :func:`propagate` by default. 1000 centres: every
#: node of the volume is evaluated against every centre, and the greedy
#: evaluates every candidate at each step, so the centres set the cost
#: (benchmark, 865k nodes, 43k wall candidates: 1000 centres 13 s in all,
#: 2000 18 s, 3000 22 s; RBFOptions() itself -- 3000 and the local level --
#: 74 s with the machine shared). On a real wall the greedy does not reach
#: its tolerance with so few (the displacement is zero on the neighbouring
#: patches, the fuselage vertices slide around the new junction); what it
#: misses at the boundary is carried by the near-wall correction below, and
#: more centres did not give better cells (smallest corner-volume ratio
#: 0.84, 0.80, 0.78). No local Wendland level (``correct``): it is exact
#: only at the candidates, between the sparse far-field candidates it leaves
#: bumps a few spacings wide, and the correction below covers every
#: boundary node anyway (0.76 with it at 1000 centres, 0.79 at 3000).
VOLUME_RBF = RBFOptions(max_centres=1000, correct=False)
#: Strain allowed to the near-wall residual correction (see _correction_radius).
CORRECTION_STRAIN = 0.05


# ---------------------------------------------------------------------------
# Cells
# ---------------------------------------------------------------------------

def _cell_dimension(t: int) -> int:
    from vtkmodules.vtkCommonDataModel import vtkCellTypeUtilities

    return int(vtkCellTypeUtilities.GetDimension(int(t)))


def _type_name(t: int) -> str:
    name = C.type_name(t)
    return name if name.startswith("VTK") else name.lower()


def _cells_by_type(celltypes, connectivity, offset, name: str = "volume grid"):
    """{type: (cell ids (m,), nodes (m, k))} for the supported 3-D cells.

    Lower-dimensional cells are skipped; unsupported 3-D cells raise
    :class:`UserInputError` naming the first one.
    """
    celltypes = np.asarray(celltypes, dtype=np.uint8)
    connectivity = np.asarray(connectivity, dtype=np.int64)
    offset = np.asarray(offset, dtype=np.int64)
    out = {}
    for t in np.unique(celltypes).tolist():
        ids = np.flatnonzero(celltypes == t)
        if t in C.VOLUME_NODES:
            k = C.VOLUME_NODES[t]
            sizes = offset[ids + 1] - offset[ids]
            if np.any(sizes != k):
                c = int(ids[np.flatnonzero(sizes != k)[0]])
                raise GridReadError(f"{name}: cell {c} ({_type_name(t)}) has {int(offset[c + 1] - offset[c])} "
                                    f"nodes, not {k}")
            start = int(offset[ids[0]])
            if ids[-1] - ids[0] + 1 == len(ids) and offset[ids[-1]] - start == k * (len(ids) - 1):
                # One run of cells of this type (the common case): a view.
                out[t] = (ids, connectivity[start:start + k * len(ids)].reshape(-1, k))
            else:
                out[t] = (ids, connectivity[offset[ids][:, None] + np.arange(k)])
        elif t == 0 or _cell_dimension(t) < 3:
            continue
        else:
            raise UserInputError(f"{name}: cell {int(ids[0])} is a {_type_name(t)}; only linear tetrahedra, "
                                 f"pyramids, wedges, hexahedra and voxels are supported")
    return out


def _flat_cells(grid):
    """(celltypes, connectivity, offset) of a grid (cast to unstructured if need be)."""
    import pyvista as pv

    if not isinstance(grid, pv.UnstructuredGrid):
        grid = grid.cast_to_unstructured_grid()
    return np.asarray(grid.celltypes), np.asarray(grid.cell_connectivity), np.asarray(grid.cell_offsets)


_CHUNK = 1 << 17   # cells per chunk of the corner-volume computation


def _iter_corner_volumes(point_sets, cells: dict):
    """Yield (cell ids (m,), [corner volumes (m, c) per point set]) in chunks
    of cells of one type; a corner volume is det(a - o, b - o, c - o) / 6."""
    for t, (ids, nodes) in cells.items():
        corners = CORNER_TETS[t]
        for s in range(0, len(ids), _CHUNK):
            nd = nodes[s:s + _CHUNK]
            vols = []
            for pts in point_sets:
                v = np.empty((len(nd), len(corners)))
                for j, (o, a, b, c) in enumerate(corners):
                    po = pts[nd[:, o]]
                    ax, ay, az = (pts[nd[:, a]] - po).T
                    bx, by, bz = (pts[nd[:, b]] - po).T
                    cx, cy, cz = (pts[nd[:, c]] - po).T
                    v[:, j] = (ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)) / 6.0
                vols.append(v)
            yield ids[s:s + _CHUNK], vols


def _corner_volumes(points, celltypes, connectivity, offset, name="volume grid"):
    points = np.asarray(points, dtype=np.float64)
    out = np.full((len(celltypes), _MAX_CORNERS), np.nan)
    for ids, (v,) in _iter_corner_volumes([points], _cells_by_type(celltypes, connectivity, offset, name)):
        out[ids, :v.shape[1]] = v
    return out


def signed_corner_volumes(points, grid) -> np.ndarray:
    """Signed volumes of the corner tetrahedra of every cell.

    For each corner of a cell, the tetrahedron of the corner and its three
    edge-neighbours (:data:`CORNER_TETS`; one per tetrahedron, four per
    pyramid, six per wedge, eight per hexahedron or voxel), vectorised per
    cell type. A cell in VTK's orientation has all of them positive.

    Parameters
    ----------
    points : (N, 3) float
        Node positions (e.g. the grid's own, or moved ones).
    grid : pyvista.UnstructuredGrid
        N nodes, M cells; gives the cell types and connectivity.

    Returns
    -------
    (M, 8) float64
        Corner volumes (model units cubed); NaN for the corners a cell does
        not have and for every corner of a 0-, 1- or 2-D cell.

    Raises
    ------
    UserInputError
        A 3-D cell type other than those above.
    """
    points = _points_arg(points, "points", grid.n_points)
    return _corner_volumes(points, *_flat_cells(grid))


@njit(cache=True, nogil=True, inline="always")
def _det6(p, o, a, b, c):
    """det(a - o, b - o, c - o) / 6 of rows of ``p``, as :func:`_iter_corner_volumes` computes it."""
    ax, ay, az = p[a, 0] - p[o, 0], p[a, 1] - p[o, 1], p[a, 2] - p[o, 2]
    bx, by, bz = p[b, 0] - p[o, 0], p[b, 1] - p[o, 1], p[b, 2] - p[o, 2]
    cx, cy, cz = p[c, 0] - p[o, 0], p[c, 1] - p[o, 1], p[c, 2] - p[o, 2]
    return (ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)) / 6.0


@njit(cache=True, nogil=True)
def _inverted_kernel(p0, p1, nodes, corners, bad, degenerate):
    """Per cell: inverted (a corner volume changed sign or vanished),
    degenerate before; returns the smallest after / before ratio of the
    corners nonzero before (inf if none). One pass, no (m, c) arrays."""
    m, nc = nodes.shape[0], corners.shape[0]
    v0 = np.empty(nc)
    v1 = np.empty(nc)
    min_ratio = np.inf
    for i in range(m):
        total = 0.0
        for j in range(nc):
            o, a, b, c = nodes[i, corners[j, 0]], nodes[i, corners[j, 1]], nodes[i, corners[j, 2]], \
                nodes[i, corners[j, 3]]
            v0[j] = _det6(p0, o, a, b, c)
            v1[j] = _det6(p1, o, a, b, c)
            total += v0[j]
        cell_sign = np.sign(total)
        is_bad = False
        is_deg = False
        for j in range(nc):
            if v0[j] != 0.0:
                sign = np.sign(v0[j])
                r = v1[j] / v0[j]
                if r < min_ratio:
                    min_ratio = r
            else:
                sign = cell_sign
            if sign * v1[j] <= 0.0:
                is_bad = True
            if v0[j] == 0.0 or np.sign(v0[j]) != cell_sign:
                is_deg = True
        bad[i] = is_bad
        degenerate[i] = is_deg
    return min_ratio


def _count_inverted(points0, points1, celltypes, connectivity, offset, name="volume grid", cells=None) -> dict:
    if cells is None:
        cells = _cells_by_type(celltypes, connectivity, offset, name)
    n = len(celltypes)
    bad = np.zeros(n, dtype=bool)
    degenerate = np.zeros(n, dtype=bool)
    min_ratio = np.inf
    p0 = np.ascontiguousarray(points0, dtype=np.float64)
    p1 = np.ascontiguousarray(points1, dtype=np.float64)
    for t, (ids, nodes) in cells.items():
        # Reference sign per corner: its own before; a corner degenerate
        # before (volume 0) takes the sign of its cell's total volume.
        # Compiled: the vectorised form gathered 2 x 3 x 4 coordinate columns
        # per corner of 6M cells (15-20 s of a 1M-node propagation).
        b = np.empty(len(ids), dtype=bool)
        d = np.empty(len(ids), dtype=bool)
        r = _inverted_kernel(p0, p1, np.ascontiguousarray(nodes, dtype=np.int64),
                             np.asarray(CORNER_TETS[t], dtype=np.int64), b, d)
        bad[ids], degenerate[ids] = b, d
        min_ratio = min(min_ratio, r)
    per_type = {_type_name(t): int(bad[ids].sum()) for t, (ids, _) in cells.items()}
    return {
        "n_inverted": int(bad.sum()),
        "min_corner_volume_ratio": min_ratio if np.isfinite(min_ratio) else float("nan"),
        "inverted_per_type": per_type,
        "n_degenerate_before": int(degenerate.sum()),
        "inverted_cells": np.flatnonzero(bad),
    }


def count_inverted(points0, points1, grid) -> dict:
    """Cells that a motion of the nodes inverts.

    A cell is inverted when any of its corner volumes
    (:func:`signed_corner_volumes`) changes sign from ``points0`` to
    ``points1`` or becomes zero (a corner degenerate before is measured
    against the sign of its cell's total volume, so a left-handed block
    counts as valid as long as it stays left-handed).

    Parameters
    ----------
    points0, points1 : (N, 3) float
        Node positions before and after.
    grid : pyvista.UnstructuredGrid
        N nodes, M cells.

    Returns
    -------
    dict
        ``n_inverted`` (int), ``min_corner_volume_ratio`` (float, the
        smallest corner volume after / before over all corners; NaN without
        3-D cells), ``inverted_per_type`` ({cell type name: count}),
        ``n_degenerate_before`` (cells with a zero or mixed-sign corner
        before), ``inverted_cells`` ((n_inverted,) int64 cell ids).
    """
    p0 = _points_arg(points0, "points0", grid.n_points)
    p1 = _points_arg(points1, "points1", grid.n_points)
    return _count_inverted(p0, p1, *_flat_cells(grid))


# ---------------------------------------------------------------------------
# Topology
# ---------------------------------------------------------------------------

def _sort3(x, y, z):
    """Element-wise sorted (a <= b <= c) of three int arrays (a sorting network)."""
    lo, hi = np.minimum(x, y), np.maximum(x, y)
    a, m = np.minimum(lo, z), np.maximum(lo, z)
    return a, np.minimum(m, hi), np.maximum(m, hi)


def _sort4(w, x, y, z):
    """Element-wise sorted four int arrays (a five-comparator network)."""
    a, b = np.minimum(w, x), np.maximum(w, x)
    c, d = np.minimum(y, z), np.maximum(y, z)
    s0, t = np.minimum(a, c), np.maximum(a, c)
    u, s3 = np.minimum(b, d), np.maximum(b, d)
    return s0, np.minimum(t, u), np.maximum(t, u), s3


def _sorted_faces(cells: dict):
    """Every face of every cell, its node ids sorted: (triangles (F3, 3),
    quads (F4, 4)) as lists of column tuples."""
    tris, quads = [], []
    for t, (_, nodes) in cells.items():
        if t == C.TETRA:
            # The four faces of a tetrahedron are the four triples of its
            # sorted nodes: one sort per cell instead of one per face.
            s = _sort4(*nodes.T)
            tris += [(s[0], s[1], s[2]), (s[0], s[1], s[3]), (s[0], s[2], s[3]), (s[1], s[2], s[3])]
            continue
        for face in CELL_FACES[t]:
            cols = [nodes[:, i] for i in face]
            (tris if len(face) == 3 else quads).append(_sort3(*cols) if len(face) == 3 else _sort4(*cols))
    return tris, quads


_BITS = 21   # three node ids of up to 21 bits pack exactly into one int64


def _boundary_mask(n_nodes: int, cells: dict) -> tuple[np.ndarray, int]:
    """(n_nodes,) bool of the nodes of faces used by one cell only, and the
    number of faces used by more than two cells (non-manifold).

    ``cells`` is :func:`_cells_by_type` with node ids already merged. Below
    2**21 nodes a face is keyed exactly by its three smallest node ids (two
    faces of a conforming grid never share three nodes) packed into one
    int64, and :func:`_single_faces` groups the keys by their smallest node
    (the tetrahedra's faces made in the same pass); larger grids use
    :func:`_boundary_mask_large`.
    """
    if n_nodes >= 1 << _BITS:
        return _boundary_mask_large(n_nodes, cells)
    others = {t: v for t, v in cells.items() if t != C.TETRA}
    tris, quads = _sorted_faces(others)
    keys = [(a << (2 * _BITS)) | (b << _BITS) | c for a, b, c, *_ in tris]
    quad_keys = [(a << (2 * _BITS)) | (b << _BITS) | c for a, b, c, *_ in quads]
    tets = (np.ascontiguousarray(cells[C.TETRA][1], dtype=np.int64) if C.TETRA in cells
            else np.zeros((0, 4), dtype=np.int64))
    extra = np.concatenate(keys + quad_keys) if keys or quad_keys else np.zeros(0, dtype=np.int64)
    single_keys, n_nonmanifold = _single_faces(tets, extra.astype(np.int64, copy=False), n_nodes)
    mask = np.zeros(n_nodes, dtype=bool)
    low = (1 << _BITS) - 1
    mask[single_keys >> (2 * _BITS)] = True
    mask[(single_keys >> _BITS) & low] = True
    mask[single_keys & low] = True
    # A quad's fourth (largest) node is not in its key: look the quads up.
    if len(single_keys):
        for q, k in zip(quads, quad_keys):
            pos = np.minimum(np.searchsorted(single_keys, k), len(single_keys) - 1)
            mask[q[3][single_keys[pos] == k]] = True
    return mask, int(n_nonmanifold)


@njit(cache=True, nogil=True, inline="always")
def _sorted4(a, b, c, d):
    """(a, b, c, d) in ascending order (a five-exchange sorting network)."""
    if a > b:
        a, b = b, a
    if c > d:
        c, d = d, c
    if a > c:
        a, c = c, a
    if b > d:
        b, d = d, b
    if b > c:
        b, c = c, b
    return a, b, c, d


@njit(cache=True, nogil=True)
def _single_faces(tets, extra, n_nodes):
    """The keys (a << 42 | b << 21 | c, a < b < c) of the faces that occur
    once, sorted, and the number of keys that occur three times or more.

    The faces are the four of each tetrahedron of ``tets`` ((m, 4) int64)
    and the keys ``extra`` ((k,) int64, other cells' faces). They are
    grouped by a counting sort on their smallest node ``a`` (below
    ``n_nodes``), each group (a few dozen keys) sorted in place and its runs
    counted: one pass to count, one to place (b << 21 | c only, ``a`` is the
    group), one to sort and count, instead of materialising the 4 m keys,
    sorting them and comparing neighbours in numpy (24M keys, ~400 MB, at a
    million nodes).
    """
    m = tets.shape[0]
    count = np.zeros(n_nodes + 1, dtype=np.int64)
    for i in range(m):
        a, b, c, d = _sorted4(tets[i, 0], tets[i, 1], tets[i, 2], tets[i, 3])
        count[a + 1] += 3                     # abc, abd, acd
        count[b + 1] += 1                     # bcd
    for k in extra:
        count[(k >> 42) + 1] += 1
    for i in range(n_nodes):
        count[i + 1] += count[i]
    pos = count[:-1].copy()
    rest = np.empty(count[n_nodes], dtype=np.int64)
    for i in range(m):
        a, b, c, d = _sorted4(tets[i, 0], tets[i, 1], tets[i, 2], tets[i, 3])
        j = pos[a]
        rest[j] = (b << 21) | c
        rest[j + 1] = (b << 21) | d
        rest[j + 2] = (c << 21) | d
        pos[a] = j + 3
        rest[pos[b]] = (c << 21) | d
        pos[b] += 1
    low = (np.int64(1) << 42) - 1
    for k in extra:
        a = k >> 42
        rest[pos[a]] = k & low
        pos[a] += 1
    # Group by group, the singles are written over the keys already read
    # (their count never exceeds the keys read so far).
    n_single = 0
    n_multi = 0
    for a in range(n_nodes):
        lo, hi = count[a], count[a + 1]
        if hi - lo > 32:
            rest[lo:hi] = np.sort(rest[lo:hi])
        else:
            for i in range(lo + 1, hi):        # insertion sort of a short group
                v = rest[i]
                j = i - 1
                while j >= lo and rest[j] > v:
                    rest[j + 1] = rest[j]
                    j -= 1
                rest[j + 1] = v
        i = lo
        while i < hi:
            j = i + 1
            while j < hi and rest[j] == rest[i]:
                j += 1
            if j - i == 1:
                rest[n_single] = (a << 42) | rest[i]
                n_single += 1
            elif j - i > 2:
                n_multi += 1
            i = j
    return rest[:n_single].copy(), n_multi


def _boundary_mask_large(n_nodes: int, cells: dict) -> tuple[np.ndarray, int]:
    """:func:`_boundary_mask` for 2**21 nodes or more: faces keyed by two
    exact int64 (all four ids), grouped by an argsort of a 64-bit mix of the
    two (a collision of the mix falls back to a two-key lexsort)."""
    base = np.int64(n_nodes + 1)
    if n_nodes >= 3_000_000_000:
        raise UserInputError(f"volume grid: {n_nodes} nodes is more than this face counting handles")
    tris, quads = _sorted_faces(cells)
    pad = np.int64(n_nodes)              # triangles padded with the id n_nodes (sorts last)
    k1 = np.concatenate([f[0] * base + f[1] for f in tris + quads])
    k2 = np.concatenate([f[2] * base + pad for f in tris] + [f[2] * base + f[3] for f in quads])
    del tris, quads
    with np.errstate(over="ignore"):
        h = (k1.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) ^ k2.astype(np.uint64)
    order = np.argsort(h)
    hs, a, b = h[order], k1[order], k2[order]
    same_h = hs[1:] == hs[:-1]
    same = same_h & (a[1:] == a[:-1]) & (b[1:] == b[:-1])
    if np.any(same_h & ~same):
        order = np.lexsort((k2, k1))
        a, b = k1[order], k2[order]
        same = (a[1:] == a[:-1]) & (b[1:] == b[:-1])
    single = ~(np.r_[False, same] | np.r_[same, False])
    triple = same[1:] & same[:-1]
    n_nonmanifold = int(np.count_nonzero(triple & ~np.r_[False, triple[:-1]]))
    bf = order[single]
    ids = np.concatenate([k1[bf] // base, k1[bf] % base, k2[bf] // base, k2[bf] % base])
    mask = np.zeros(n_nodes + 1, dtype=bool)
    mask[ids] = True
    return mask[:n_nodes], n_nonmanifold


def boundary_nodes(grid) -> np.ndarray:
    """Nodes of the volume's boundary: those of cell faces used by one cell.

    Parameters
    ----------
    grid : pyvista.UnstructuredGrid
        Any mix of tetrahedra, pyramids, wedges, hexahedra and voxels
        (lower-dimensional cells are ignored). Coincident nodes are not
        merged here (see :func:`propagate`).

    Returns
    -------
    (n_boundary,) int64
        Node ids, sorted.
    """
    cells = _cells_by_type(*_flat_cells(grid))
    if not cells:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(_boundary_mask(grid.n_points, cells)[0])


def _merge_coincident(tree, n: int, radius: float):
    """Labels (n,) of coincident nodes (0..n_unique-1) and the first node of each."""
    pairs = tree.query_pairs(radius, output_type="ndarray") if radius > 0 else np.zeros((0, 2), int)
    if not len(pairs):
        ids = np.arange(n)
        return ids, ids
    import scipy.sparse
    from scipy.sparse.csgraph import connected_components

    g = scipy.sparse.coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(g, directed=False)
    # Renumber the components in order of their first node.
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[inverse], first[order]


# ---------------------------------------------------------------------------
# Inputs and outputs
# ---------------------------------------------------------------------------

def _points_arg(a, name: str, n: int | None = None) -> np.ndarray:
    try:
        p = as_points(a, name)
    except ValueError as exc:
        raise GridReadError(str(exc)) from None
    if n is not None and len(p) != n:
        raise GridReadError(f"{name} has {len(p)} rows, but the grid has {n} nodes")
    return p


def _leaves(volume):
    """The datasets of ``volume`` (a DataSet, or the leaves of a MultiBlock, in order)."""
    import pyvista as pv

    if isinstance(volume, pv.MultiBlock):
        out = []
        for block in volume:
            if block is not None:
                out.extend(_leaves(block))
        return out
    if isinstance(volume, pv.DataSet):
        return [volume]
    raise UserInputError(f"volume grid must be a pyvista grid, got {type(volume).__name__}")


def _flatten(volume, name: str):
    """Points and cells of every leaf of ``volume``, stacked in leaf order."""
    import pyvista as pv

    pts, types, conns, offs = [], [], [], [np.zeros(1, np.int64)]
    n0 = c0 = 0
    for leaf in _leaves(volume):
        ug = leaf if isinstance(leaf, pv.UnstructuredGrid) else leaf.cast_to_unstructured_grid()
        t, c, o = _flat_cells(ug)
        pts.append(np.asarray(ug.points, dtype=np.float64).reshape(-1, 3))
        types.append(np.asarray(t, dtype=np.uint8))
        # No shifted copy of the first leaf's (often only) connectivity.
        conns.append(np.asarray(c, dtype=np.int64) + n0 if n0 else np.asarray(c, dtype=np.int64))
        offs.append(np.asarray(o[1:], dtype=np.int64) + c0)
        n0 += ug.n_points
        c0 += len(c)
    if not pts or n0 == 0:
        raise UserInputError(f"{name} is empty")
    points = np.concatenate(pts)
    offset = np.concatenate(offs)
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise GridReadError(f"{name}: node {int(np.flatnonzero(bad)[0])} has a non-finite coordinate")
    return points, np.concatenate(types), conns[0] if len(conns) == 1 else np.concatenate(conns), offset


def _with_points(volume, points: np.ndarray):
    """A deep copy of ``volume`` (same type and structure; ImageData and
    RectilinearGrid become StructuredGrid) with ``points`` stacked in leaf order."""
    import pyvista as pv

    pos = [0]

    def rebuild(ds):
        if isinstance(ds, pv.MultiBlock):
            out = ds.copy(deep=False)
            for i in range(len(ds)):
                if ds[i] is not None:
                    out.replace(i, rebuild(ds[i]))
            return out
        if isinstance(ds, (pv.ImageData, pv.RectilinearGrid)):
            out = ds.cast_to_structured_grid()
        else:
            out = ds.copy(deep=True)
        n = ds.n_points
        # SetPoints with a deep copy: never write into vtkPoints a shallow
        # copy may share with the caller's grid (see grid._own_float64_points).
        out.SetPoints(pv.vtk_points(np.ascontiguousarray(points[pos[0]:pos[0] + n]), deep=True))
        pos[0] += n
        return out

    return rebuild(volume)


# ---------------------------------------------------------------------------
# Candidates and correction
# ---------------------------------------------------------------------------

def _spaced_subset(points, cap: int, h0: float, distance=None) -> np.ndarray:
    """Indices of at most ``cap`` of ``points``, one per cell of a lattice.

    The lattice spacing is ``c * h0``, or graded, ``c * h0 * 2**l`` for the
    points whose ``distance`` lies in [h0 2**l, h0 2**(l+1)) (dense near the
    wall, sparse far from it); ``c`` grows by sqrt(2) until at most ``cap``
    points remain.
    """
    n = len(points)
    if n <= cap:
        return np.arange(n)
    level = np.zeros(n, dtype=np.int64)
    if distance is not None:
        level = np.floor(np.log2(np.maximum(distance, h0) / h0)).astype(np.int64)
    spacing = h0 * np.exp2(level)
    lo = points.min(axis=0)
    c = 1.0
    while True:
        key = np.c_[level, np.floor((points - lo) / (c * spacing)[:, None]).astype(np.int64)]
        idx = _first_of_rows(key)
        if len(idx) <= cap:
            return np.sort(idx)
        c *= math.sqrt(2.0)


def _level_distance(wall, wtree, x, h0: float) -> np.ndarray:
    """Distances of ``x`` to the nearest of ``wall`` that give the same
    grading levels floor(log2(max(d, h0) / h0)) of :func:`_spaced_subset`
    as the exact ones, exact where it matters.

    A nearest-neighbour query far from a surface's points visits much of the
    tree (100 us per far-field node: 9 s for the benchmark's 89k). Against
    every 32nd wall point instead, the distance u bounds the exact d by
    u - r_c <= d <= u (r_c: the farthest any wall point is from that subset,
    triangle inequality); where both bounds give one level, u serves, and
    only the nodes whose bounds straddle a level are queried exactly.
    """
    sub = cKDTree(wall[::32])
    r_c = float(sub.query(wall, workers=-1)[0].max())
    u = sub.query(x, workers=-1)[0]
    lower = u - r_c * (1.0 + 1e-9) - 1e-12 * u

    def level(d):
        return np.floor(np.log2(np.maximum(d, h0) / h0))

    unsure = np.flatnonzero(level(lower) != level(u))
    if len(unsure):
        u[unsure] = wtree.query(x[unsure], workers=-1)[0]
    return u


def _first_of_rows(key: np.ndarray) -> np.ndarray:
    """The first index of each distinct row of a (n, k) int64 array, in the
    rows' lexicographic order (``np.unique(key, axis=0, return_index=True)[1]``):
    the rows packed into one int64 in mixed radix where they fit, a stable
    argsort of that (np.unique's row sort was 10x slower)."""
    key = key - key.min(axis=0)
    span = key.max(axis=0).astype(np.float64) + 1.0
    if np.prod(span) >= 2.0 ** 62:
        return np.unique(key, axis=0, return_index=True)[1]
    flat = np.zeros(len(key), dtype=np.int64)
    for j in range(key.shape[1]):
        flat = flat * np.int64(span[j]) + key[:, j]
    order = np.argsort(flat, kind="stable")
    s = flat[order]
    return order[np.r_[True, s[1:] != s[:-1]]]


def _correction_radius(r_max: float) -> float:
    """Radius R_c of the residual correction r(x) W(d / R_c).

    The RBF misses the exact boundary displacement by r_b (``options.tolerance``
    times the largest displacement when the greedy converges; several per
    cent when it stops at ``max_centres``, as it does on a real wall whose
    fuselage vertices slide). Setting a boundary node exactly while its
    neighbour keeps the RBF value would move the two relatively by up to r_b:
    a near-wall cell thinner than r_b (boundary layers are 1e-6 L thin, r_b
    can be 1e-5 L or more) would be pushed through itself. The decay spreads
    r_b over a distance R_c instead: its gradient normal to the wall is at
    most max|W'| r_max / R_c = 2.1 r_max / R_c (W'(t) = -20 t (1 - t)^3
    peaks at t = 1/4), so with R_c = r_max / CORRECTION_STRAIN (20 r_max)
    a cell, however thin, is squeezed or stretched normal to the wall by the
    correction by at most ~10 % of its height, never inverted. In the test
    with a 1e-5 first layer and a miss 1200 times that, the thin cells keep
    92 % of their corner volumes (89 % with 10 r_max; with no correction
    they invert).

    Why not larger (e.g. 100 r_max, 2 %): far from the wall the correction
    carries the misses of different parts of the wall (wing and fuselage
    across the junction corner, upper and lower surface behind the trailing
    edge), which do not agree, into the same cells; the wider the band, the
    more cells straddle those seams. On the benchmark's 865k-node grid (miss
    0.86 mm of a 5.4 mm motion, no thin cells) the smallest corner-volume
    ratio was 0.79 with 10 r_max, 0.84 with 20, 0.77 with 50, 0.71 with 100,
    and 0.75 without any correction.
    """
    return r_max / CORRECTION_STRAIN


# ---------------------------------------------------------------------------
# The derivative of a propagation
# ---------------------------------------------------------------------------

def _gather_transpose(index, values, size: int) -> np.ndarray:
    """out[index[i]] += values[i] (repeated indices summed) for values (m, ...) -> (size, ...)."""
    from scipy.sparse import csr_array

    m = len(index)
    if not m:
        return np.zeros((size,) + values.shape[1:])
    S = csr_array((np.ones(m), (np.asarray(index, dtype=np.int64), np.arange(m))), shape=(size, m))
    return (S @ values.reshape(m, -1)).reshape((size,) + values.shape[1:])


@dataclass(eq=False)
class VolumeMap:
    """The derivative of :func:`propagate`'s moved nodes with respect to the
    surface's vertices (``surface_points1``), on the branch it took.

    With the discrete choices of the propagation held (the wall nodes and
    candidates, the greedy centres and the factorisation of their system
    C_ss, the nearest boundary node of every interior node, the boundary
    node of the largest miss), the moved nodes are a smooth function of the
    surface's vertices s1, and its derivative is the linear map

        wall node:       d x = d s1 (of its surface vertex)
        fixed boundary:  d x = 0
        interior:        d x = G [d s1 (wall candidates); 0] + d c

    with G the interpolation's map A_as C_ss^-1 (eq. 16, and the local
    level's K^-1 where one was made) and c = r_k W(d_k / R_c) the near-wall
    correction: d c = d r_k W + r_k W'(t) (-t / R_c) d R_c, R_c =
    |r_top| / CORRECTION_STRAIN, d R_c = r_top . d r_top / (|r_top|
    CORRECTION_STRAIN), r = (the boundary's displacement) - G (...) the
    miss. (The correction makes the propagation positively homogeneous in
    the displacement, not linear: this is its derivative at the point.)

    Not differentiable there (a switch of the branch): a change of the
    greedy selection (the centres are the candidates with the largest error
    at each step, so a tie between two of them switches the interpolant), a
    change of the boundary node of the largest miss (the one that sets R_c:
    ``residual_runner_up`` is the second largest miss over the largest, a
    switch at 1), and a wall that does not move (no RBF at all).

    Attributes
    ----------
    n_points, n_surface, n_unique : int
        Volume nodes, surface vertices, distinct (merged) nodes.
    uid : (n_points,) int
        The distinct node of every node.
    wall_u, sv_of_wall : (w,) int
        Wall nodes (distinct) and their surface vertices.
    interior_u, bnd_u : int arrays
        Interior nodes; boundary nodes (the wall's, then the fixed ones).
    w_idx : (c,) int or None
        The wall nodes among the RBF's candidates (the fixed candidates follow, zero).
    interpolation : tuple or None
        (candidates (n_c, 3), evaluation points (interior then boundary),
        greedy centres, :class:`~cadadapt.adaptation.rbf.Factors`, options).
    correction : tuple or None
        (interior rows corrected, their boundary node, W, r_k, dW/dR_c,
        boundary row of the largest miss, r_top / (|r_top| CORRECTION_STRAIN)).
    residual_runner_up : float
    reasons : list of str
        Why the propagation is not differentiable at its point (empty if it is).
    """

    n_points: int
    n_surface: int
    n_unique: int
    uid: np.ndarray
    wall_u: np.ndarray
    sv_of_wall: np.ndarray
    interior_u: np.ndarray
    bnd_u: np.ndarray
    w_idx: np.ndarray | None = None
    interpolation: tuple | None = None
    correction: tuple | None = None
    residual_runner_up: float = 0.0
    reasons: list = field(default_factory=list)
    plan_: object = field(default=None, repr=False)

    def plan(self):
        """The interpolation as a :class:`~cadadapt.adaptation.rbf.LinearPlan`
        (candidates' values -> evaluation points'), made the first time."""
        from .rbf import LinearPlan

        if self.plan_ is None:
            cand, targets, selected, factors, options = self.interpolation
            self.plan_ = LinearPlan(cand, targets, selected, options, factors)
        return self.plan_

    def report(self) -> dict:
        """What ``report["derivatives"]["volume"]`` says of this propagation."""
        return {"differentiable": not self.reasons, "reasons": list(self.reasons),
                "residual_runner_up": self.residual_runner_up,
                "switches": "the volume's greedy centres, the boundary node of the largest miss (sets the "
                            "correction radius) and the wall nodes are held: a change of the greedy selection "
                            "is a non-differentiable switch"}

    def tangent(self, ds: np.ndarray) -> np.ndarray:
        """d nodes for surface vertex tangents ``ds`` (S, 3) or (S, 3, D):
        (n_points, 3) or (n_points, 3, D)."""
        ds = np.asarray(ds, dtype=float)
        single = ds.ndim == 2
        ds = ds[..., None] if single else ds
        if ds.shape[:2] != (self.n_surface, 3):
            raise ValueError(f"surface tangents must have shape ({self.n_surface}, 3[, D]), got {ds.shape}")
        D = ds.shape[-1]
        dd = np.zeros((self.n_unique, 3, D))
        dwall = ds[self.sv_of_wall]
        dd[self.wall_u] = dwall
        if self.interpolation is not None:
            ni = len(self.interior_u)
            cand = self.interpolation[0]
            dv = np.zeros((len(cand), 3, D))
            dv[:len(self.w_idx)] = dwall[self.w_idx]
            dh = self.plan()(dv.reshape(len(cand), 3 * D))[0].reshape(-1, 3, D)
            dres = dd[self.bnd_u] - dh[ni:]                      # before the correction: wall d s1, fixed 0
            dd[self.interior_u] = dh[:ni]
            if self.correction is not None:
                close, k, W, r_k, dW_dR, top, g_top = self.correction
                dR = g_top @ dres[top]                                               # (D,)
                dd[self.interior_u[close]] += dres[k] * W[:, None, None] + \
                    r_k[:, :, None] * dW_dR[:, None, None] * dR[None, None, :]
        out = dd[self.uid]
        return out[..., 0] if single else out

    def adjoint(self, g: np.ndarray) -> np.ndarray:
        """The transpose of :meth:`tangent`: weights ``g`` (n_points, 3[, D])
        of the nodes -> (S, 3[, D]) of the surface vertices."""
        g = np.asarray(g, dtype=float)
        single = g.ndim == 2
        g = g[..., None] if single else g
        if g.shape[:2] != (self.n_points, 3):
            raise ValueError(f"volume node weights must have shape ({self.n_points}, 3[, D]), got {g.shape}")
        D = g.shape[-1]
        gu = _gather_transpose(self.uid, g, self.n_unique)
        nw = len(self.wall_u)
        g_wall = gu[self.wall_u].copy()
        if self.interpolation is not None:
            from .derivatives import _plan_transpose

            ni = len(self.interior_u)
            g_int = gu[self.interior_u]
            g_res = np.zeros((len(self.bnd_u), 3, D))
            if self.correction is not None:
                close, k, W, r_k, dW_dR, top, g_top = self.correction
                gc = g_int[close]
                g_res += _gather_transpose(k, gc * W[:, None, None], len(self.bnd_u))
                g_R = np.einsum("mcD,mc,m->D", gc, r_k, dW_dR)
                g_res[top] += g_top[:, None] * g_R[None]
            g_h = np.concatenate([g_int, -g_res]).reshape(ni + len(self.bnd_u), 3 * D)
            g_v = _plan_transpose(self.plan(), g_h).reshape(-1, 3, D)
            g_wall += g_res[:nw]
            g_wall[self.w_idx] += g_v[:len(self.w_idx)]
        out = np.zeros((self.n_surface, 3, D))
        out[self.sv_of_wall] = g_wall                          # one wall node per surface vertex
        return out[..., 0] if single else out


# ---------------------------------------------------------------------------
# Propagation
# ---------------------------------------------------------------------------

def propagate(volume, surface_points0, surface_points1, *, model_size: float, options: RBFOptions | None = None,
              tolerances: Tolerances = DEFAULT_TOLERANCES, name: str = "volume grid"):
    """Move a volume grid with the displacement of its wall.

    Parameters
    ----------
    volume : pyvista.UnstructuredGrid
        N nodes, M cells: any mix of tetrahedra, pyramids, wedges, hexahedra
        (what :func:`cadadapt.grid.load_grid` returns, Plot3D blocks as
        hexahedra) and voxels; 0-2-D cells are carried along. A
        StructuredGrid, ImageData, RectilinearGrid or MultiBlock of them is
        accepted too. Never modified.
    surface_points0, surface_points1 : (S, 3) float
        The surface grid's vertices before and after adaptation; the volume
        must have been generated from this surface grid (its wall nodes have
        the same coordinates as ``surface_points0``).
    model_size : float
        L, the CAD's bounding-box diagonal (model units).
    options : RBFOptions, optional
        RBF settings (kernel, greedy tolerance, maximum centres, local
        level). Default :data:`VOLUME_RBF`: 1000 centres, no local level
        (see there). A ``gaussian`` or ``wendland_c2`` kernel without a
        support gets ``support = model_size``.
    tolerances : Tolerances
        ``association`` matches volume nodes to surface vertices; ``on_cad``
        is the distance below which volume nodes are coincident (merged).
    name : str
        How messages name the volume (e.g. its file).

    Returns
    -------
    grid : pyvista.UnstructuredGrid
        A new grid of the same type, topology and node and cell order (an
        ImageData or RectilinearGrid comes back as a StructuredGrid), with
        the new points (float64) and the input's data arrays.
    report : dict
        ``n_nodes, n_cells, cell_types {name: count}, n_wall_nodes,
        n_fixed_boundary_nodes, n_interior_nodes, n_merged_nodes,
        n_surface_vertices_unmatched, n_candidates {wall, fixed}, n_centres,
        rbf_max_error`` (model units, at the candidates), ``boundary_residual_max``
        (largest RBF miss at any boundary node, corrected), ``correction_radius``,
        ``max_displacement, n_inverted, min_corner_volume_ratio,
        inverted_per_type, n_nonmanifold_faces, seconds, timings_s``.

    Raises
    ------
    UserInputError
        No volume node lies on the surface grid's vertices, no 3-D cell, an
        unsupported cell type, a non-finite coordinate, or
        ``surface_points0`` and ``surface_points1`` of different lengths
        (:class:`GridReadError` for the arrays; one line naming the volume or
        the field).
    """
    out, report, _ = linearise(volume, surface_points0, surface_points1, model_size=model_size, options=options,
                               tolerances=tolerances, name=name)
    return out, report


def linearise(volume, surface_points0, surface_points1, *, model_size: float, options: RBFOptions | None = None,
              tolerances: Tolerances = DEFAULT_TOLERANCES, name: str = "volume grid"):
    """:func:`propagate`, and its derivative as a :class:`VolumeMap`.

    The set-up (topology, wall nodes, candidates, the greedy choice of
    centres and the factorisation of their system, the nearest boundary
    node of every interior node) is made once, by the propagation itself;
    the map then carries surface displacement tangents to volume node
    tangents (and back, transposed) at the cost of one evaluation of the
    interpolant, with no greedy reduction.

    Parameters
    ----------
    As :func:`propagate`.

    Returns
    -------
    grid, report
        As :func:`propagate`'s.
    map : VolumeMap
        The derivative of the moved nodes with respect to
        ``surface_points1``, on the branch of this propagation's discrete
        choices.
    """
    t_start = time.perf_counter()
    timings = {}
    if not (isinstance(model_size, (int, float, np.floating, np.integer)) and math.isfinite(model_size)
            and model_size > 0):
        raise UserInputError(f"model_size must be a positive number, got {model_size!r}")
    L = float(model_size)
    s0 = _points_arg(surface_points0, "surface_points0")
    s1 = _points_arg(surface_points1, "surface_points1")
    if len(s0) != len(s1):
        raise GridReadError(f"surface_points0 has {len(s0)} rows but surface_points1 has {len(s1)}: "
                            "they must be the same surface grid before and after")
    options = (VOLUME_RBF if options is None else options).for_model(L, fraction=1.0)

    # -- topology: merged nodes, cells, boundary ---------------------------
    t0 = time.perf_counter()
    points, celltypes, connectivity, offset = _flatten(volume, name)
    n = len(points)
    cells = _cells_by_type(celltypes, connectivity, offset, name)
    if not cells:
        raise UserInputError(f"{name}: none of its {len(celltypes)} cells is 3-D (is it a surface grid?)")
    # The sliding-midpoint tree (no median split per node) builds in about half
    # the time at a million nodes; its queries are exact all the same.
    tree = cKDTree(points, balanced_tree=False)
    # Coincident to round-off (on_cad, 1e-10 L): block interfaces, which a
    # mesher writes with identical coordinates.
    uid, first = _merge_coincident(tree, n, tolerances.absolute("on_cad", L))
    nu = len(first)
    pu = points[first]
    merged = cells if nu == n else {t: (ids, uid[nodes]) for t, (ids, nodes) in cells.items()}
    with stage("volume", f"{os.path.basename(name)}: the boundary of {len(celltypes):,} cells"):
        on_boundary, n_nonmanifold = _boundary_mask(nu, merged)
    del merged
    if n_nonmanifold:
        log.warning("%s: %d faces are shared by more than two cells (non-manifold)", name, n_nonmanifold)
    timings["topology"] = time.perf_counter() - t0

    # -- wall nodes: nearest volume node of each surface vertex -------------
    t0 = time.perf_counter()
    tol = tolerances.absolute("association", L)
    dist, near = tree.query(s0, distance_upper_bound=tol, workers=-1)
    hit = np.isfinite(dist) & (dist <= tol)
    n_unmatched = int(len(s0) - hit.sum())
    if not hit.any():
        raise UserInputError(f"{name}: none of its {n} nodes lies on the surface grid's vertices "
                             f"(was it generated from this surface grid?)")
    # Only the nearest volume node of a surface vertex is a wall node, not
    # every node within the tolerance: a boundary-layer node can be closer
    # to the wall than the tolerance. Several surface vertices on one node
    # (a duplicated vertex): the nearest one wins.
    sv = np.flatnonzero(hit)
    sv = sv[np.argsort(dist[sv], kind="stable")]
    wall_u, pick = np.unique(uid[near[sv]], return_index=True)
    sv_of_wall = sv[pick]
    if len(sv) > len(wall_u):
        d_all = s1[sv] - s0[sv]
        spread = np.abs(d_all - (s1 - s0)[sv_of_wall][np.searchsorted(wall_u, uid[near[sv]])]).max()
        if spread > tol:
            log.warning("%s: %d surface vertices share a volume node but move differently (by up to %.3g); "
                        "the nearest one is used", name, len(sv) - len(wall_u), spread)
    if n_unmatched:
        log.info("%s: %d of the surface grid's %d vertices are not volume nodes (faces the volume does not "
                 "cover)", name, n_unmatched, len(s0))
    is_wall = np.zeros(nu, dtype=bool)
    is_wall[wall_u] = True
    n_wall_off_boundary = int((is_wall & ~on_boundary).sum())
    if n_wall_off_boundary:
        log.info("%s: %d wall nodes are not on the volume's boundary (internal surface)", name,
                 n_wall_off_boundary)
    target = np.zeros((nu, 3))
    target[wall_u] = s1[sv_of_wall]
    disp_wall = s1[sv_of_wall] - pu[wall_u]
    is_fixed = on_boundary & ~is_wall
    fixed_u = np.flatnonzero(is_fixed)
    interior_u = np.flatnonzero(~on_boundary & ~is_wall)
    timings["match"] = time.perf_counter() - t0

    # -- RBF ----------------------------------------------------------------
    t0 = time.perf_counter()
    disp = np.zeros((nu, 3))
    disp[wall_u] = disp_wall
    dmax = float(np.linalg.norm(disp_wall, axis=1).max())
    n_centres, rbf_err, r_max, radius = 0, 0.0, 0.0, 0.0
    n_cand = {"wall": 0, "fixed": 0}
    vmap = VolumeMap(n_points=n, n_surface=len(s0), n_unique=nu, uid=uid, wall_u=wall_u, sv_of_wall=sv_of_wall,
                     interior_u=interior_u, bnd_u=np.r_[wall_u, fixed_u])
    if dmax > 0 and len(interior_u):
        wall_pts = pu[wall_u]
        wtree = cKDTree(wall_pts)
        if len(wall_pts) > 1:
            h0 = float(np.median(wtree.query(wall_pts, k=2)[0][:, 1]))
        else:
            h0 = 1e-3 * L
        h0 = h0 if h0 > 0 else 1e-3 * L
        w_idx = _spaced_subset(wall_pts, WALL_CANDIDATES, h0)
        # The volume spline phi(r) = r with its linear polynomial does not
        # decay away from its centres: without zero centres on the far
        # boundary the far field (and the symmetry plane) would move with
        # the wall. Hence the fixed boundary nodes are zero candidates: half
        # of them graded by the distance to the wall (dense where zero and
        # the wall's motion meet, e.g. the symmetry plane at a wing root),
        # half evenly spread (the far field between sparse zero centres
        # bulged by 1.6 mm with the graded half alone on the benchmark).
        if len(fixed_u):
            f_dist = _level_distance(wall_pts, wtree, pu[fixed_u], h0)
            f_idx = np.union1d(_spaced_subset(pu[fixed_u], FIXED_CANDIDATES // 2, h0, f_dist),
                               _spaced_subset(pu[fixed_u], FIXED_CANDIDATES // 2, h0))
        else:
            f_idx = np.zeros(0, dtype=np.int64)
        n_cand = {"wall": int(len(w_idx)), "fixed": int(len(f_idx))}
        cand = np.r_[wall_u[w_idx], fixed_u[f_idx]]
        values = np.r_[disp_wall[w_idx], np.zeros((len(f_idx), 3))]
        with stage("volume", f"{os.path.basename(name)}: RBF reduction of {len(cand):,} candidates and solve"):
            selected, interp, rbf_err, factors = _reduce(pu[cand], values, options)
        n_centres = int(len(selected))
        if rbf_err > options.tolerance * dmax * (1 + 1e-9):
            log.info("%s: the RBF stopped at %d centres with an error of %.3g (%.2g of the largest "
                     "displacement; tolerance %.2g); the near-wall correction carries the rest", name,
                     n_centres, rbf_err, rbf_err / dmax, options.tolerance)
        timings["rbf"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        bnd_u = np.r_[wall_u, fixed_u]
        need = np.r_[interior_u, bnd_u]
        with stage("volume", f"{os.path.basename(name)}: moving {len(need):,} nodes"):
            h = interp(pu[need])
        disp[interior_u] = h[:len(interior_u)]
        residual = disp[bnd_u] - h[len(interior_u):]
        timings["evaluate"] = time.perf_counter() - t0
        # The branch this propagation took, for its derivative: the greedy
        # centres and their factors (the local level only where reduce made it).
        vmap.interpolation = (pu[cand], pu[need], selected, factors,
                              options if interp.local is not None else replace(options, correct=False))
        vmap.w_idx = w_idx

        t0 = time.perf_counter()
        r_norm = np.linalg.norm(residual, axis=1)
        r_max = float(r_norm.max())
        if r_max > 0:
            radius = _correction_radius(r_max)
            # Each interior node within R_c of the boundary takes the miss of
            # its nearest boundary node (wall or fixed), decayed. (A Shepard
            # average over the 4 or 8 nearest, continuous where the plain
            # nearest node jumps, did worse: 0.81 and 0.80 instead of 0.84 on
            # the benchmark, the same in the thin-layer test. Near a thin
            # trailing edge or the junction corner it mixes the misses of
            # the two sides into a node that sits on one of them.)
            btree = cKDTree(pu[bnd_u])
            d, k = btree.query(pu[interior_u], distance_upper_bound=radius, workers=-1)
            close = np.flatnonzero(d < radius)
            t_close = d[close] / radius
            w_close = wendland_c2(t_close)
            disp[interior_u[close]] += residual[k[close]] * w_close[:, None]
            top = int(np.argmax(r_norm))
            vmap.correction = (close, k[close], w_close, residual[k[close]],
                               # dW(d / R_c) / dR_c = W'(t) (-t / R_c), W'(t) = -20 t (1 - t)^3
                               20.0 * t_close ** 2 * (1.0 - t_close) ** 3 / radius,
                               top, residual[top] / (r_max * CORRECTION_STRAIN))
            vmap.residual_runner_up = float(np.partition(r_norm, -2)[-2] / r_max) if len(r_norm) > 1 else 0.0
        timings["correct"] = time.perf_counter() - t0
    else:
        timings.update(rbf=0.0, evaluate=0.0, correct=0.0)
        if len(interior_u):
            vmap.reasons.append("the wall does not move at this point: the volume's RBF (its greedy centres) is "
                                "not defined there, the interior's derivative is left zero")

    # -- new points ---------------------------------------------------------
    new = points + disp[uid]
    wall_nodes = is_wall[uid]
    new[wall_nodes] = target[uid[wall_nodes]]
    fixed_nodes = is_fixed[uid]
    new[fixed_nodes] = points[fixed_nodes]

    t0 = time.perf_counter()
    with stage("volume", f"{os.path.basename(name)}: checking {len(celltypes):,} cells"):
        inv = _count_inverted(points, new, celltypes, connectivity, offset, name, cells=cells)
    timings["check"] = time.perf_counter() - t0
    out = _with_points(volume, new)

    types, counts = np.unique(celltypes, return_counts=True)
    moved = np.linalg.norm(new - points, axis=1)
    report = {
        "n_nodes": int(n),
        "n_cells": int(len(celltypes)),
        "cell_types": {_type_name(t): int(c) for t, c in zip(types.tolist(), counts.tolist())},
        "n_wall_nodes": int(wall_nodes.sum()),
        "n_fixed_boundary_nodes": int(fixed_nodes.sum()),
        "n_interior_nodes": int(n - wall_nodes.sum() - fixed_nodes.sum()),
        "n_merged_nodes": int(n - nu),
        "n_surface_vertices_unmatched": n_unmatched,
        "n_candidates": n_cand,
        "n_centres": n_centres,
        "rbf_max_error": float(rbf_err),
        "boundary_residual_max": r_max,
        "correction_radius": float(radius),
        "max_displacement": float(moved.max()) if n else 0.0,
        "n_inverted": inv["n_inverted"],
        "min_corner_volume_ratio": inv["min_corner_volume_ratio"],
        "inverted_per_type": inv["inverted_per_type"],
        "inverted_cells": inv["inverted_cells"][:20].tolist(),
        "n_nonmanifold_faces": n_nonmanifold,
        "seconds": time.perf_counter() - t_start,
        "timings_s": timings,
    }
    log.info("%s: %d nodes (%d wall, %d fixed), %d RBF centres (error %.3g), max displacement %.4g, "
             "%d inverted cells, %.2f s", name, n, report["n_wall_nodes"], report["n_fixed_boundary_nodes"],
             n_centres, rbf_err, report["max_displacement"], inv["n_inverted"], report["seconds"])
    if inv["n_inverted"]:
        log.warning("%s: %d cells inverted by the propagation (%s)", name, inv["n_inverted"],
                    ", ".join(f"{k} {v}" for k, v in inv["inverted_per_type"].items() if v))
    return out, report, vmap
