"""SU2 (.su2), read and written here, ASCII.

meshio's SU2 reader groups cells by type (changing their order) and fails
on files without interior elements, and its writer fails for grids with
boundary markers. SU2 has no point data; markers are kept as cell data
``su2:marker`` (-1: element) and field data ``su2:marker_names``; the cells
are listed elements first, then each marker's.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from ...errors import GridReadError, GridWriteError
from .. import cells as C
from ..carrier import association
from .common import linear_cells, runs

log = logging.getLogger(__name__)

TITLE = "SU2 (.su2)"


class _Lines:
    """The significant lines of a text file (no blank lines, no % comments)."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self._it = (
            (i + 1, ln.strip()) for i, ln in enumerate(text.splitlines())
            if ln.strip() and not ln.lstrip().startswith("%")
        )
        self.lineno = 0

    def next(self, what: str) -> str:
        for self.lineno, line in self._it:
            return line
        raise GridReadError(f"{self.path}: truncated SU2 file: the file ends while reading {what}")

    def __iter__(self):
        for self.lineno, line in self._it:
            yield line

    def fail(self, message: str):
        raise GridReadError(f"{self.path}: line {self.lineno}: {message}")


def _su2_int(lines: _Lines, value: str, key: str) -> int:
    tok = value.split()
    if not tok or not re.fullmatch(r"\d+", tok[0]):
        lines.fail(f"{key}= needs a non-negative integer, got {value.strip()[:40]!r}")
    return int(tok[0])


def _su2_cells(lines: _Lines, count: int, what: str):
    types = np.empty(count, dtype=np.uint8)
    flat = []
    for k in range(count):
        tok = lines.next(f"{what} (element {k} of {count})").split()
        try:
            vals = [int(t) for t in tok]
        except ValueError:
            lines.fail(f"{what}: element {k}: expected integers, got {' '.join(tok)[:60]!r}")
        nn = C.LINEAR_NODES.get(vals[0])
        if nn is None or vals[0] == C.VERTEX:
            lines.fail(f"{what}: element {k}: unknown SU2 element type {vals[0]}")
        if len(vals) not in (nn + 1, nn + 2):
            lines.fail(f"{what}: element {k}: a {C.type_name(vals[0])} needs {nn} vertices, "
                       f"the line has {len(vals) - 1} numbers")
        types[k] = vals[0]
        flat.append(nn)
        flat.extend(vals[1:nn + 1])
    return types, flat


def read(path: Path):
    import pyvista as pv

    data = path.read_bytes()
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        raise GridReadError(f"{path}: not an SU2 file: it is not ASCII text") from None
    lines = _Lines(path, text)
    ndime = points = None
    interior = None
    markers = []  # (name, types, flat)
    marker_name = None
    expected_markers = None
    skipping = False
    for line in lines:
        key, sep, value = line.partition("=")
        if not sep:
            if skipping:
                continue
            lines.fail(f"expected 'KEYWORD= value', got {line[:40]!r}")
        key = key.strip().upper()
        skipping = False
        if key == "NDIME":
            ndime = _su2_int(lines, value, key)
            if ndime not in (2, 3):
                lines.fail(f"NDIME= must be 2 or 3, got {ndime}")
        elif key == "NZONE":
            if _su2_int(lines, value, key) != 1:
                lines.fail("multi-zone SU2 files are not supported")
        elif key == "NELEM":
            interior = _su2_cells(lines, _su2_int(lines, value, key), "NELEM")
        elif key == "NPOIN":
            if ndime is None:
                lines.fail("NPOIN= before NDIME=")
            npoin = _su2_int(lines, value, key)
            points = np.zeros((npoin, 3))
            for k in range(npoin):
                tok = lines.next(f"NPOIN (point {k} of {npoin})").split()
                try:
                    points[k, :ndime] = [float(t) for t in tok[:ndime]]
                except ValueError:
                    lines.fail(f"point {k}: expected {ndime} coordinates, got {' '.join(tok)[:60]!r}")
        elif key == "NMARK":
            expected_markers = _su2_int(lines, value, key)
        elif key == "MARKER_TAG":
            marker_name = value.strip()
        elif key == "MARKER_ELEMS":
            if marker_name is None:
                lines.fail("MARKER_ELEMS= without MARKER_TAG=")
            markers.append((marker_name,) + _su2_cells(lines, _su2_int(lines, value, key),
                                                       f"marker {marker_name!r}"))
            marker_name = None
        else:
            # Other sections (FFD boxes, ...) are not grid data: skip them and
            # the data lines that follow.
            log.debug("%s: line %d: SU2 keyword %s ignored", path, lines.lineno, key)
            skipping = True
    if ndime is None:
        raise GridReadError(f"{path}: not an SU2 file: no NDIME= line")
    if points is None:
        raise GridReadError(f"{path}: the file holds no points (no NPOIN= section)")
    if expected_markers is not None and expected_markers != len(markers):
        raise GridReadError(f"{path}: truncated SU2 file: NMARK= {expected_markers} but "
                            f"{len(markers)} markers found")
    blocks = ([interior] if interior is not None else []) + [(t, f) for _, t, f in markers]
    marker_of = [np.full(len(interior[0]) if interior is not None else 0, -1, dtype=np.int32)]
    marker_of += [np.full(len(t), k, dtype=np.int32) for k, (_, t, _f) in enumerate(markers)]
    types = np.concatenate([b[0] for b in blocks]) if blocks else np.empty(0, np.uint8)
    flat = np.array([v for b in blocks for v in b[1]], dtype=np.int64)
    if types.size == 0:
        grid = pv.UnstructuredGrid()
        grid.points = points
        return grid
    grid = pv.UnstructuredGrid(flat, types, points)
    grid.cell_data["su2:marker"] = np.concatenate(marker_of)
    grid.field_data["su2:ndime"] = np.array([ndime], dtype=np.int32)
    if markers:
        grid.field_data["su2:marker_names"] = [name for name, _, _ in markers]
    return grid


def write(out, tmp: Path, path: Path, **_):
    allowed = (C.LINE, C.TRIANGLE, C.QUAD, C.TETRA, C.HEXAHEDRON, C.WEDGE, C.PYRAMID)
    types, conn, offs = linear_cells(out, path, TITLE, allowed=allowed)
    ndime_fd = out.field_data.get("su2:ndime")
    ndime = int(np.asarray(ndime_fd).ravel()[0]) if ndime_fd is not None else 3
    if ndime not in (2, 3):
        ndime = 3
    dims = np.array([C.LINEAR_DIMENSION[int(t)] for t in types])
    marker = out.cell_data.get("su2:marker")
    names_fd = out.field_data.get("su2:marker_names")
    if marker is not None and np.size(marker) == len(types):
        marker = np.asarray(marker, dtype=np.int64).ravel()
        n_mark = int(marker.max()) + 1 if (marker >= 0).any() else 0
        names = [str(s) for s in names_fd] if names_fd is not None else []
        names += [f"marker_{k}" for k in range(len(names), n_mark)]
    else:
        # Cells of the grid's dimension are SU2's elements, one dimension
        # lower its boundary: a surface grid becomes one marker.
        top = dims.max()
        marker = np.where(dims == top, -1, 0) if top == ndime else np.zeros(len(types), np.int64)
        n_mark = int((marker >= 0).any())
        names = ["surface"]
    bad = ((marker < 0) & (dims != ndime)) | ((marker >= 0) & (dims != ndime - 1))
    if bad.any():
        c = int(np.flatnonzero(bad)[0])
        raise GridWriteError(f"{path}: SU2 ({ndime}-D) cannot hold cell {c} ({C.type_name(types[c])}) "
                             f"{'as an element' if marker[c] < 0 else 'on a marker'}")
    order = np.concatenate([np.flatnonzero(marker == k) for k in range(-1, n_mark)])
    if (order != np.arange(len(types))).any():
        log.warning("%s: SU2 lists elements first, then each marker's cells: the cell order changes", path)
    points = np.asarray(out.points, dtype=np.float64)
    if ndime == 2 and np.any(points[:, 2]):
        raise GridWriteError(f"{path}: a 2-D SU2 grid needs z = 0 at every vertex")

    def cells_of(sel):
        for a, b in runs(types[sel]):
            idx = sel[a:b]
            t = int(types[idx[0]])
            yield t, conn[offs[idx][:, None] + np.arange(C.LINEAR_NODES[t])]

    with open(tmp, "w") as fh:
        inner = np.flatnonzero(marker == -1)
        fh.write(f"NDIME= {ndime}\nNELEM= {len(inner)}\n")
        k = 0
        for t, nodes in cells_of(inner):
            np.savetxt(fh, np.column_stack([np.full(len(nodes), t), nodes,
                                            np.arange(k, k + len(nodes))]), fmt="%d")
            k += len(nodes)
        fh.write(f"NPOIN= {len(points)}\n")
        np.savetxt(fh, np.column_stack([points[:, :ndime], np.arange(len(points))]),
                   fmt=["%.17g"] * ndime + ["%d"])
        fh.write(f"NMARK= {n_mark}\n")
        for mk in range(n_mark):
            sel = np.flatnonzero(marker == mk)
            fh.write(f"MARKER_TAG= {names[mk]}\nMARKER_ELEMS= {len(sel)}\n")
            for t, nodes in cells_of(sel):
                np.savetxt(fh, np.column_stack([np.full(len(nodes), t), nodes]), fmt="%d")
    if association(out) is not None:
        log.warning("%s: SU2 has no point data: the association arrays are not written", path)
