"""Plot3D grids (.xyz, .p3d, .x), read and written here.

The layouts read (ASCII or binary, Fortran records or C stream, either byte
order, float32 or float64, single- or multi-block, 2-D or 3-D headers,
iblank) and what the grid keeps of them (``plot3d_blocks``,
``plot3d_iblank``) are listed in :mod:`cadadapt.grid.formats`. Written:
ASCII, multi-block, 17 significant digits, from a grid whose cells are the
lattices of its ``plot3d_blocks``.
"""

from __future__ import annotations

import math
import re
import struct
from pathlib import Path

import numpy as np

from ...errors import GridReadError, GridWriteError
from .. import cells as C

TITLE = "Plot3D grid"


_NUMBER_TEXT = b"0123456789+-.eEdD \t\r\n\f\v"


def read(path: Path):
    data = path.read_bytes()
    if not data.translate(None, _NUMBER_TEXT):
        blocks = _p3d_ascii(data.decode("ascii"), path)
    else:
        blocks = _p3d_binary(data, path)
    return _p3d_grid(blocks, path)


def _p3d_split(values: np.ndarray, dims_list, k: int, two_d: bool):
    """Cut the coordinate stream into blocks: x, y[, z][, iblank] per block."""
    blocks, pos = [], 0
    for dims in dims_list:
        n = _count(dims)
        arr = values[pos:pos + k * n].reshape(k, n)
        pos += k * n
        xyz = np.zeros((n, 3))
        ncoord = 2 if (two_d and k == 2) else 3
        xyz[:, :ncoord] = arr[:ncoord].T
        iblank = arr[3].astype(np.int32) if (not two_d and k == 4) else None
        blocks.append((tuple(int(d) for d in dims) + ((1,) if two_d else ()), xyz, iblank))
    return blocks


def _p3d_layouts(first_line_tokens: int):
    # (multi-block?, header dimensions). A first line with one number is a
    # block count; with two or three, the dimensions of a single block.
    multi = [(True, 3), (True, 2)]
    single = [(False, 3), (False, 2)]
    return multi + single if first_line_tokens == 1 else single + multi


def _p3d_ascii(text: str, path: Path):
    tokens = text.translate(str.maketrans("dD", "eE")).split()
    first = next((ln.split() for ln in text.splitlines() if ln.strip()), [])

    def is_count(t):
        return re.fullmatch(r"\+?\d+", t) is not None

    described = None
    for multi, d in _p3d_layouts(len(first)):
        if multi:
            if not tokens or not is_count(tokens[0]):
                continue
            nb, start = int(tokens[0]), 1
        else:
            nb, start = 1, 0
        head = start + nb * d
        if nb < 1 or head > len(tokens) or not all(is_count(t) for t in tokens[start:head]):
            continue
        dims_list = [tuple(int(t) for t in tokens[start + b * d:start + (b + 1) * d]) for b in range(nb)]
        if any(x < 1 for dims in dims_list for x in dims):
            continue
        total = sum(_count(dims) for dims in dims_list)
        remaining = len(tokens) - head
        if described is None:
            described = (nb, dims_list, d, total, remaining)
        for k in ((3, 4) if d == 3 else (2, 3)):
            if remaining == k * total:
                try:
                    values = np.array(tokens[head:], dtype=np.float64)
                except ValueError:
                    raise GridReadError(f"{path}: not a Plot3D grid: a coordinate is not a number") from None
                return _p3d_split(values, dims_list, k, d == 2)
    if described is None:
        raise GridReadError(f"{path}: not a Plot3D grid: the file does not start with block dimensions")
    nb, dims_list, d, total, remaining = described
    need = f"{3 * total}" if d == 3 else f"{2 * total} or {3 * total}"
    raise GridReadError(f"{path}: truncated or garbled Plot3D grid: the header gives {nb} block(s) "
                        f"{_dims_text(dims_list)} needing {need} coordinates, but the file holds "
                        f"{remaining} numbers after it")


def _count(dims) -> int:
    """Vertices of a block, in Python integers (numpy products overflow on garbage)."""
    return math.prod(int(x) for x in dims)


def _dims_text(dims_list) -> str:
    text = ", ".join("x".join(str(x) for x in dims) for dims in dims_list[:4])
    return text + (", ..." if len(dims_list) > 4 else "")


def _p3d_point_layouts(d: int):
    """(bytes per point, float size, coordinate arrays, iblank?) of a block."""
    if d == 3:
        return {12: (4, 3, False), 16: (4, 3, True), 24: (8, 3, False), 28: (8, 3, True)}
    return {8: (4, 2, False), 12: (4, 3, False), 16: (8, 2, False), 24: (8, 3, False)}


def _p3d_block_values(raw: bytes, n: int, endian: str, layout) -> tuple:
    size, k, iblank = layout
    vals = np.frombuffer(raw, dtype=f"{endian}f{size}", count=k * n).astype(np.float64)
    if iblank:
        ib = np.frombuffer(raw, dtype=f"{endian}i4", count=n, offset=k * n * size)
        vals = np.concatenate([vals, ib.astype(np.float64)])
        k += 1
    return vals, k


def _fortran_records(data: bytes, path: Path):
    """The records of a Fortran unformatted file, or None if it does not
    start like one; GridReadError if it starts like one but breaks off."""
    for endian in "<>":
        if len(data) < 8:
            return None
        (first,) = struct.unpack(f"{endian}i", data[:4])
        if not (0 < first <= len(data) - 8) or data[4 + first:8 + first] != data[:4]:
            continue
        records, pos = [], 0
        while pos < len(data):
            if pos + 4 > len(data):
                raise GridReadError(f"{path}: truncated Plot3D grid: the file ends inside the "
                                    f"marker of Fortran record {len(records) + 1}")
            (length,) = struct.unpack(f"{endian}i", data[pos:pos + 4])
            if length < 0:
                raise GridReadError(f"{path}: garbled Plot3D grid: Fortran record {len(records) + 1} "
                                    f"has a negative length")
            if pos + 8 + length > len(data):
                raise GridReadError(f"{path}: truncated Plot3D grid: Fortran record {len(records) + 1} "
                                    f"claims {length} bytes, only {len(data) - pos - 8} remain")
            if data[pos + 4 + length:pos + 8 + length] != data[pos:pos + 4]:
                raise GridReadError(f"{path}: garbled Plot3D grid: the end marker of Fortran record "
                                    f"{len(records) + 1} does not match its start")
            records.append(data[pos + 4:pos + 4 + length])
            pos += 8 + length
        return endian, records
    return None


def _p3d_binary(data: bytes, path: Path):
    try:
        fortran = _fortran_records(data, path)
    except GridReadError as exc:
        # A raw C stream can start like a Fortran record by chance: try it
        # before reporting the broken record.
        try:
            return _p3d_stream(data, path)
        except GridReadError:
            raise exc from None
    if fortran is not None:
        return _p3d_fortran(*fortran, path)
    return _p3d_stream(data, path)


def _p3d_fortran(endian: str, records, path: Path):
    r0 = records[0]
    if len(r0) == 4 and len(records) > 1:
        (nb,) = struct.unpack(f"{endian}i", r0)
        dims_rec, coords = records[1], records[2:]
        d = len(dims_rec) // (4 * nb) if nb > 0 else 0
        if nb < 1 or d not in (2, 3) or len(dims_rec) != 4 * nb * d:
            raise GridReadError(f"{path}: not a Plot3D grid: the second record does not hold the "
                                f"dimensions of {nb} blocks")
    elif len(r0) in (8, 12):
        nb, d, dims_rec, coords = 1, len(r0) // 4, r0, records[1:]
    else:
        raise GridReadError(f"{path}: not a Plot3D grid: the first Fortran record ({len(r0)} bytes) "
                            f"is neither a block count nor block dimensions")
    dims_list = np.frombuffer(dims_rec, dtype=f"{endian}i4").reshape(nb, d)
    if (dims_list < 1).any():
        raise GridReadError(f"{path}: not a Plot3D grid: block dimensions {_dims_text(dims_list.tolist())}")
    if len(coords) < nb:
        raise GridReadError(f"{path}: truncated Plot3D grid: the header gives {nb} blocks, the file "
                            f"holds {len(coords)}")
    if len(coords) > nb:
        raise GridReadError(f"{path}: not a Plot3D grid file: {len(coords) - nb} records after the "
                            f"{nb} blocks (a Plot3D solution or function file?)")
    layouts = _p3d_point_layouts(d)
    blocks = []
    for b, (dims, raw) in enumerate(zip(dims_list, coords)):
        n = _count(dims)
        layout = layouts.get(len(raw) // n) if len(raw) % n == 0 else None
        if layout is None:
            raise GridReadError(f"{path}: garbled Plot3D grid: block {b} ({_dims_text([dims.tolist()])}) "
                                f"has a record of {len(raw)} bytes, not a whole number of points")
        vals, k = _p3d_block_values(raw, n, endian, layout)
        blocks += _p3d_split(vals, [dims], k, d == 2)
    return blocks


def _p3d_stream(data: bytes, path: Path):
    """A raw (C) binary Plot3D file: the layout whose header matches the size."""
    size = len(data)
    plausible = None
    for endian in "<>":
        ints = np.frombuffer(data[:size - size % 4], dtype=f"{endian}i4")
        for multi, d in _p3d_layouts(1):
            if multi:
                if ints.size < 1 or not 1 <= ints[0] <= 100_000:
                    continue
                nb, start = int(ints[0]), 1
            else:
                nb, start = 1, 0
            if ints.size < start + nb * d:
                continue
            dims_list = ints[start:start + nb * d].reshape(nb, d).astype(np.int64)
            if (dims_list < 1).any() or (dims_list > 10**8).any():
                continue
            counts = [_count(dims) for dims in dims_list]
            total = sum(counts)
            head = 4 * (start + nb * d)
            for per_point, layout in _p3d_point_layouts(d).items():
                if head + per_point * total == size:
                    blocks, pos = [], head
                    for dims, n in zip(dims_list, counts):
                        nbytes = per_point * int(n)
                        vals, k = _p3d_block_values(data[pos:pos + nbytes], int(n), endian, layout)
                        blocks += _p3d_split(vals, [dims], k, d == 2)
                        pos += nbytes
                    return blocks
            # The smallest layout longer than the file: what a cut file lost.
            longer = [head + pp * total for pp in _p3d_point_layouts(d) if head + pp * total > size]
            if plausible is None and longer and min(longer) <= 1000 * size:
                plausible = (nb, dims_list.tolist(), min(longer))
    if plausible is not None:
        nb, dims_list, need = plausible
        raise GridReadError(f"{path}: truncated Plot3D grid: the header gives {nb} block(s) "
                            f"{_dims_text(dims_list)} needing at least {need} bytes, the file has {size}")
    raise GridReadError(f"{path}: not a Plot3D grid: neither ASCII numbers nor a binary layout whose "
                        f"header matches the file size ({size} bytes)")


def _lattice_cells(dims, offset: int):
    """Cells (flat VTK connectivity, types) of one structured block.

    Vertex (i, j, k) is ``offset + i + ni*(j + nj*k)``. Two dimensions > 1
    give quads (i, j), (i+1, j), (i+1, j+1), (i, j+1) in the two varying
    directions (the faster one first); three give hexahedra.
    """
    ni, nj, nk = (int(x) for x in dims)
    idx = offset + np.arange(ni * nj * nk, dtype=np.int64).reshape(nk, nj, ni)
    varying = [ax for ax, n in zip((2, 1, 0), (ni, nj, nk)) if n > 1]  # axes of idx, fastest first
    if len(varying) == 2:
        fast, slow = varying
        lat = np.moveaxis(idx, (slow, fast), (0, 1)).reshape(idx.shape[slow], idx.shape[fast])
        v = [lat[:-1, :-1], lat[:-1, 1:], lat[1:, 1:], lat[1:, :-1]]
        npts, ctype = 4, C.QUAD
    elif len(varying) == 3:
        a, b = idx[:-1], idx[1:]
        v = [a[:, :-1, :-1], a[:, :-1, 1:], a[:, 1:, 1:], a[:, 1:, :-1],
             b[:, :-1, :-1], b[:, :-1, 1:], b[:, 1:, 1:], b[:, 1:, :-1]]
        npts, ctype = 8, C.HEXAHEDRON
    else:
        return None
    conn = np.stack([x.ravel() for x in v], axis=1)
    cells = np.column_stack([np.full(len(conn), npts), conn]).ravel()
    return cells, np.full(len(conn), ctype, dtype=np.uint8)


def _p3d_grid(blocks, path: Path):
    import pyvista as pv

    cells, types, offset = [], [], 0
    for b, (dims, _xyz, _ib) in enumerate(blocks):
        lattice = _lattice_cells(dims, offset)
        if lattice is None:
            raise GridReadError(f"{path}: Plot3D block {b} has dimensions {_dims_text([dims])}: "
                                f"no cells (a surface block needs two dimensions >= 2)")
        cells.append(lattice[0])
        types.append(lattice[1])
        offset += _count(dims)
    points = np.concatenate([xyz for _, xyz, _ in blocks])
    grid = pv.UnstructuredGrid(np.concatenate(cells), np.concatenate(types), points)
    grid.field_data["plot3d_blocks"] = np.array([dims for dims, _, _ in blocks], dtype=np.int32)
    if any(ib is not None for _, _, ib in blocks):
        grid.point_data["plot3d_iblank"] = np.concatenate(
            [ib if ib is not None else np.ones(len(xyz), np.int32) for _, xyz, ib in blocks])
    return grid


def write(out, tmp: Path, path: Path, **_):
    blocks = out.field_data.get("plot3d_blocks")
    if blocks is None:
        raise GridWriteError(f"{path}: a Plot3D file needs the block structure (field data "
                             f"'plot3d_blocks', as load_grid gives for a Plot3D grid)")
    blocks = np.asarray(blocks).reshape(-1, 3)
    if blocks.dtype.kind not in "iu" or (blocks < 1).any():
        raise GridWriteError(f"{path}: field data 'plot3d_blocks' must hold positive (ni, nj, nk)")
    counts = blocks.prod(axis=1)
    if int(counts.sum()) != out.n_points:
        raise GridWriteError(f"{path}: the Plot3D blocks {_dims_text(blocks.tolist())} hold "
                             f"{int(counts.sum())} vertices, the grid has {out.n_points}")
    # The cells must be the blocks' lattices, or the file would describe
    # another grid.
    cells, types, offset = [], [], 0
    for dims in blocks:
        lattice = _lattice_cells(dims, offset)
        if lattice is None:
            raise GridWriteError(f"{path}: Plot3D block {_dims_text([dims.tolist()])} has no cells")
        cells.append(lattice[0])
        types.append(lattice[1])
        offset += _count(dims)
    if (not np.array_equal(np.concatenate(types), np.asarray(out.celltypes))
            or not np.array_equal(np.concatenate(cells), np.asarray(out.cells))):
        raise GridWriteError(f"{path}: the grid's cells are not the lattices of its Plot3D blocks")
    points = np.asarray(out.points, dtype=np.float64)
    iblank = out.point_data.get("plot3d_iblank")
    with open(tmp, "w") as fh:
        fh.write(f"{len(blocks)}\n")
        for dims in blocks:
            fh.write(" ".join(str(int(x)) for x in dims) + "\n")
        pos = 0
        for n in counts.tolist():
            arrays = [points[pos:pos + n, c] for c in range(3)]
            if iblank is not None:
                arrays.append(np.asarray(iblank)[pos:pos + n])
            for a in arrays:
                vals = a.tolist()
                for s in range(0, n, 5):
                    # repr: the shortest text that reads back to the same double.
                    fh.write(" ".join(map(repr, vals[s:s + 5])) + "\n")
            pos += n
