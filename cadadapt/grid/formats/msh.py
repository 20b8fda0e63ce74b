"""Gmsh (.msh): MSH 2.2 and 4.1, ASCII or binary, both ways.

Read here for 2.x (meshio's 2.2 reader fails on files whose cell types
alternate) and by meshio for 4.x; written here in both versions (meshio's
2.2 ASCII writer prints "np.float64(1.0)" under numpy 2, and its 4.1 writer
reorders vertices by entity and cannot write a mixed triangle/quad grid).
Point and cell data travel as $NodeData / $ElementData (doubles; (u, v)
padded to Gmsh's 3 components and unpadded on reading).
"""

from __future__ import annotations

import logging
import re
import struct
from pathlib import Path

import numpy as np

from ...errors import GridReadError
from .. import cells as C
from ..carrier import ASSOCIATION_ARRAYS
from . import meshio_glue as M
from .common import linear_cells, runs

log = logging.getLogger(__name__)

TITLE = "Gmsh (.msh)"


def read(path: Path):
    with open(path, "rb") as fh:
        head = fh.read(64).split()
    if head[:1] != [b"$MeshFormat"] or len(head) < 2:
        raise GridReadError(f"{path}: not a Gmsh file: it does not start with $MeshFormat")
    if head[1].startswith(b"2"):
        # meshio's 2.2 reader files the tags of each cell type apart and
        # fails on grids whose cell types alternate (triangles, quads,
        # triangles), as Gmsh writes them for mixed surfaces.
        return _read_msh2(path)
    mesh = M.read(path, "gmsh", TITLE)
    # The entity of each node is Gmsh bookkeeping, not data.
    mesh.point_data.pop("gmsh:dim_tags", None)
    # Gmsh stores only 1, 3 or 9 components: (u, v) was padded with a zero.
    for name in ASSOCIATION_ARRAYS[1::2]:
        v = mesh.point_data.get(name)
        if v is not None and v.ndim == 2 and v.shape[1] == 3 and not np.any(v[:, 2]):
            mesh.point_data[name] = v[:, :2]
    grid = M.to_grid(mesh, path)
    names = [(int(v[1]), int(v[0]), k) for k, v in mesh.field_data.items() if np.size(v) == 2]
    if names:
        grid.field_data["gmsh:physical_names"] = [k for _, _, k in names]
        grid.field_data["gmsh:physical_dim_tags"] = np.array([(d, t) for d, t, _ in names], dtype=np.int32)
    return grid


class _Cursor:
    """Reads a file of text lines mixed with binary blocks (Gmsh 2.2)."""

    def __init__(self, data: bytes, path: Path):
        self.data, self.pos, self.path = data, 0, path

    def truncated(self, what: str):
        raise GridReadError(f"{self.path}: truncated Gmsh file: it ends in {what}")

    def line(self, what: str) -> bytes:
        if self.pos >= len(self.data):
            self.truncated(what)
        end = self.data.find(b"\n", self.pos)
        end = len(self.data) if end < 0 else end
        text = self.data[self.pos:end].strip()
        self.pos = end + 1
        return text

    def int_line(self, what: str) -> int:
        text = self.line(what)
        if not re.fullmatch(rb"\d+", text):
            raise GridReadError(f"{self.path}: garbled Gmsh file: expected a count in {what}, "
                                f"got {text[:40]!r}")
        return int(text)

    def raw(self, n: int, what: str) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise GridReadError(f"{self.path}: truncated Gmsh file: {what} needs {n} bytes, "
                                f"{len(self.data) - self.pos} remain")
        chunk = self.data[self.pos:self.pos + n]
        self.pos += n
        return chunk

    def until(self, name: str) -> bytes:
        """The bytes up to the line ``$End<name>``, which is consumed."""
        marker = b"$End" + name.encode()
        i = self.data.find(marker, self.pos)
        if i < 0:
            self.truncated(f"${name} (no {marker.decode()})")
        chunk = self.data[self.pos:i]
        self.pos = i
        self.line(marker.decode())
        return chunk


def _numbers(chunk: bytes, count: int, dtype, path: Path, what: str) -> np.ndarray:
    tokens = chunk.split()
    if len(tokens) != count:
        raise GridReadError(f"{path}: truncated or garbled Gmsh file: {what} needs {count} numbers, "
                            f"the section holds {len(tokens)}")
    try:
        return np.array(tokens, dtype=np.float64).astype(dtype) if dtype is not np.float64 \
            else np.array(tokens, dtype=np.float64)
    except ValueError:
        raise GridReadError(f"{path}: garbled Gmsh file: {what} holds a token that is not a number") from None


def _read_msh2(path: Path):
    """Gmsh 2.x (ASCII or binary), keeping the file's node and element order."""
    import pyvista as pv
    from meshio._common import num_nodes_per_cell
    from meshio._vtk_common import meshio_to_vtk_type
    from meshio.gmsh.common import _gmsh_to_meshio_order, _gmsh_to_meshio_type

    cur = _Cursor(path.read_bytes(), path)
    binary, endian = False, "<"
    node_ids = points = None
    elements = None  # (ids, gmsh types, physical, geometrical, node-id lists)
    data_sections, names = [], []
    while True:
        while cur.pos < len(cur.data) and not cur.data[cur.pos:cur.pos + 1].strip():
            cur.pos += 1
        if cur.pos >= len(cur.data):
            break
        head = cur.line("a section header")
        if not head.startswith(b"$"):
            raise GridReadError(f"{path}: garbled Gmsh file: expected a $Section, got {head[:40]!r}")
        name = head[1:].decode("ascii", "replace")
        if name == "MeshFormat":
            fmt = cur.line("$MeshFormat").split()
            if len(fmt) != 3 or fmt[2] != b"8":
                raise GridReadError(f"{path}: unsupported Gmsh format line {b' '.join(fmt)[:40]!r}")
            binary = fmt[1] == b"1"
            if binary:
                one = cur.raw(4, "$MeshFormat")
                endian = "<" if struct.unpack("<i", one)[0] == 1 else ">"
            cur.until(name)
        elif name == "PhysicalNames":
            for _ in range(cur.int_line(name)):
                m = re.fullmatch(rb'(\d+)\s+(-?\d+)\s+"(.*)"', cur.line(name))
                if m:
                    names.append((int(m.group(1)), int(m.group(2)), m.group(3).decode("utf-8", "replace")))
            cur.until(name)
        elif name == "Nodes":
            n = cur.int_line(name)
            if binary:
                rec = np.frombuffer(cur.raw(28 * n, "$Nodes"),
                                    dtype=[("id", f"{endian}i4"), ("x", f"{endian}f8", (3,))])
                node_ids, points = rec["id"].astype(np.int64), rec["x"].astype(np.float64)
                cur.until(name)
            else:
                vals = _numbers(cur.until(name), 4 * n, np.float64, path, "$Nodes").reshape(n, 4)
                node_ids, points = vals[:, 0].astype(np.int64), vals[:, 1:]
        elif name == "Elements":
            m = cur.int_line(name)
            ids, gtypes, phys, geo, nodes = [], [], [], [], []

            def add(eid, t, tags, conn):
                if t not in _gmsh_to_meshio_type:
                    raise GridReadError(f"{path}: element {eid} has unknown Gmsh type {t}")
                ids.append(eid)
                gtypes.append(t)
                phys.append(tags[0] if len(tags) > 0 else 0)
                geo.append(tags[1] if len(tags) > 1 else 0)
                nodes.append(conn)

            if binary:
                done = 0
                while done < m:
                    t, count, ntags = struct.unpack(f"{endian}3i", cur.raw(12, "$Elements"))
                    if t not in _gmsh_to_meshio_type or count < 1 or ntags < 0:
                        raise GridReadError(f"{path}: garbled Gmsh file: element block of type {t}, "
                                            f"{count} elements, {ntags} tags")
                    nn = num_nodes_per_cell[_gmsh_to_meshio_type[t]]
                    width = 1 + ntags + nn
                    block = np.frombuffer(cur.raw(4 * count * width, "$Elements"),
                                          dtype=f"{endian}i4").reshape(count, width).tolist()
                    for row in block:
                        add(row[0], t, row[1:1 + ntags], row[1 + ntags:])
                    done += count
                cur.until(name)
            else:
                vals = cur.until(name).split()
                try:
                    vals = [int(v) for v in vals]
                except ValueError:
                    raise GridReadError(f"{path}: garbled Gmsh file: $Elements holds a token that is "
                                        f"not an integer") from None
                i = 0
                for _ in range(m):
                    if i + 3 > len(vals):
                        raise GridReadError(f"{path}: truncated Gmsh file: $Elements announces {m} "
                                            f"elements, holds {len(ids)}")
                    eid, t, ntags = vals[i:i + 3]
                    if t not in _gmsh_to_meshio_type:
                        raise GridReadError(f"{path}: element {eid} has unknown Gmsh type {t}")
                    nn = num_nodes_per_cell[_gmsh_to_meshio_type[t]]
                    end = i + 3 + ntags + nn
                    if end > len(vals):
                        raise GridReadError(f"{path}: truncated Gmsh file: element {eid} is incomplete")
                    add(eid, t, vals[i + 3:i + 3 + ntags], vals[i + 3 + ntags:end])
                    i = end
                if i != len(vals):
                    raise GridReadError(f"{path}: garbled Gmsh file: $Elements holds more than {m} elements")
            elements = (ids, gtypes, phys, geo, nodes)
        elif name in ("NodeData", "ElementData"):
            strings = [cur.line(name).strip(b'"').decode("utf-8", "replace")
                       for _ in range(cur.int_line(name))]
            for _ in range(cur.int_line(name)):
                cur.line(name)
            ints = [cur.int_line(name) for _ in range(cur.int_line(name))]
            if len(ints) < 3 or not strings:
                raise GridReadError(f"{path}: garbled Gmsh file: ${name} lacks its name or sizes")
            k, count = ints[1], ints[2]
            if binary:
                rec = np.frombuffer(cur.raw((4 + 8 * k) * count, f"${name}"),
                                    dtype=[("id", f"{endian}i4"), ("v", f"{endian}f8", (k,))])
                ids_, vals = rec["id"].astype(np.int64), rec["v"].astype(np.float64)
                cur.until(name)
            else:
                table = _numbers(cur.until(name), (1 + k) * count, np.float64, path, f"${name}")
                table = table.reshape(count, 1 + k)
                ids_, vals = table[:, 0].astype(np.int64), table[:, 1:]
            data_sections.append((name, strings[0], ids_, vals))
        else:
            cur.until(name)  # any other section is skipped, as Gmsh does
    if points is None:
        raise GridReadError(f"{path}: the file holds no points (no $Nodes section)")
    if elements is None:
        raise GridReadError(f"{path}: the file holds {len(points)} points but no $Elements section")
    index_of = _id_lookup(node_ids, path, "node")
    ids, gtypes, phys, geo, nodes = elements
    gtypes = np.array(gtypes, dtype=np.int64)
    flat, vtk_types = [], np.empty(len(gtypes), dtype=np.uint8)
    for a, b in runs(gtypes):
        mtype = _gmsh_to_meshio_type[int(gtypes[a])]
        conn = index_of(np.array(nodes[a:b], dtype=np.int64))
        conn = _gmsh_to_meshio_order(mtype, conn)
        flat.append(np.column_stack([np.full(b - a, conn.shape[1]), conn]).ravel())
        vtk_types[a:b] = meshio_to_vtk_type[mtype]
    if not len(gtypes):
        grid = pv.UnstructuredGrid()
        grid.points = points
        return grid
    grid = pv.UnstructuredGrid(np.concatenate(flat), vtk_types, points)
    grid.cell_data["gmsh:physical"] = np.array(phys, dtype=np.int32)
    grid.cell_data["gmsh:geometrical"] = np.array(geo, dtype=np.int32)
    elem_index = None
    for section, name, ids_, vals in data_sections:
        if section == "NodeData":
            where, size = index_of(ids_), len(points)
        else:
            elem_index = elem_index or _id_lookup(np.array(ids, dtype=np.int64), path, "element")
            where, size = elem_index(ids_), len(gtypes)
        full = np.full((size, vals.shape[1]), np.nan)
        full[where] = vals
        full = full[:, 0] if full.shape[1] == 1 else full
        if name in ASSOCIATION_ARRAYS[1::2] and full.ndim == 2 and full.shape[1] == 3 and not np.any(full[:, 2]):
            full = full[:, :2]  # (u, v) padded to Gmsh's 3 components
        (grid.point_data if section == "NodeData" else grid.cell_data)[name] = full
    if names:
        grid.field_data["gmsh:physical_names"] = [nm for _, _, nm in names]
        grid.field_data["gmsh:physical_dim_tags"] = np.array([(d, t) for d, t, _ in names], dtype=np.int32)
    return grid


def _id_lookup(ids: np.ndarray, path: Path, what: str):
    """A function mapping Gmsh ids (any numbering) to 0-based positions."""
    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]
    if len(ids) > 1 and (sorted_ids[1:] == sorted_ids[:-1]).any():
        dup = int(sorted_ids[1:][sorted_ids[1:] == sorted_ids[:-1]][0])
        raise GridReadError(f"{path}: {what} id {dup} appears twice")

    def lookup(query):
        query = np.asarray(query, dtype=np.int64)
        pos = np.searchsorted(sorted_ids, query)
        pos = np.clip(pos, 0, max(len(sorted_ids) - 1, 0))
        bad = (sorted_ids[pos] != query) if len(sorted_ids) else np.ones(query.shape, bool)
        if bad.any():
            raise GridReadError(f"{path}: a reference to {what} {int(query[bad][0])}, which the file "
                                f"does not define")
        return order[pos]

    return lookup


_GMSH_TYPE = {C.VERTEX: 15, C.LINE: 1, C.TRIANGLE: 2, C.QUAD: 3, C.TETRA: 4, C.HEXAHEDRON: 5,
              C.WEDGE: 6, C.PYRAMID: 7}


def _gmsh_values(name: str, arr, path: Path):
    """``arr`` as Gmsh view data (1, 3 or 9 doubles per entry), or None."""
    arr = np.asarray(arr)
    if arr.dtype.kind not in "iufb":
        log.warning("%s: %r (dtype %s) not written: Gmsh data are numbers", path, name, arr.dtype)
        return None
    arr = arr.astype(np.float64).reshape(len(arr), -1)
    k = arr.shape[1]
    width = 1 if k == 1 else 3 if k <= 3 else 9 if k <= 9 else None
    if width is None:
        log.warning("%s: %r (%d components) not written: Gmsh data have at most 9", path, name, k)
        return None
    if k < width:
        # e.g. (u, v): padded with zeros, removed again when read back.
        arr = np.column_stack([arr, np.zeros((len(arr), width - k))])
    return arr


def _gmsh_tags(out):
    n = out.n_cells
    geo = out.cell_data.get("gmsh:geometrical")
    phys = out.cell_data.get("gmsh:physical")
    geo = np.asarray(geo, dtype=np.int64).reshape(n) if geo is not None and np.size(geo) == n else np.ones(n, np.int64)
    phys = np.asarray(phys, dtype=np.int64).reshape(n) if phys is not None and np.size(phys) == n else None
    return geo, phys


def write(out, tmp: Path, path: Path, *, binary: bool, msh_version: str, **_):
    types, conn, offs = linear_cells(out, path, TITLE, allowed=_GMSH_TYPE)
    if msh_version == "2.2":
        return _write_msh22(out, tmp, path, types, conn, offs, binary)
    return _write_msh41(out, tmp, path, types, conn, offs, binary)


def _gmsh_data_arrays(data, skip, path: Path):
    arrays = []
    for name in data.keys():
        if name in skip:
            continue
        vals = _gmsh_values(name, data[name], path)
        if vals is not None:
            arrays.append((name, vals))
    return arrays


def _write_msh22(out, tmp, path, types, conn, offs, binary):
    points = np.asarray(out.points, dtype=np.float64)
    n, m = len(points), len(types)
    geo, phys = _gmsh_tags(out)
    phys = np.zeros_like(geo) if phys is None else phys
    names = _gmsh_names(out)
    with open(tmp, "wb") as fh:
        w = _MshOut(fh, binary)
        _msh_head(w, fh, "2.2", binary, names)
        w.text(f"$Nodes\n{n}\n")
        w.table([np.arange(1, n + 1), points], ["%d", "%.17g"], [np.int32, np.float64])
        w.text(f"\n$EndNodes\n$Elements\n{m}\n" if binary else f"$EndNodes\n$Elements\n{m}\n")
        for a, b in runs(types):
            t = int(types[a])
            nodes = conn[offs[a]:offs[b]].reshape(b - a, -1) + 1
            if binary:
                np.array([_GMSH_TYPE[t], b - a, 2], dtype=np.int32).tofile(fh)
                np.column_stack([np.arange(a + 1, b + 1), phys[a:b], geo[a:b], nodes]).astype(np.int32).tofile(fh)
            else:
                np.savetxt(fh, np.column_stack([np.arange(a + 1, b + 1), np.full(b - a, _GMSH_TYPE[t]),
                                                np.full(b - a, 2), phys[a:b], geo[a:b], nodes]), fmt="%d")
        w.text("\n$EndElements\n" if binary else "$EndElements\n")
        _write_gmsh_data(w, out, n, m, path)


def _gmsh_names(out) -> dict:
    names = out.field_data.get("gmsh:physical_names")
    dim_tags = out.field_data.get("gmsh:physical_dim_tags")
    if names is None or dim_tags is None or len(names) != len(dim_tags):
        return {}
    return {str(nm): np.array([int(dt[1]), int(dt[0])]) for nm, dt in zip(names, np.asarray(dim_tags).reshape(-1, 2))}


def _msh_head(w, fh, version: str, binary: bool, names: dict) -> None:
    """$MeshFormat (with the binary endianness marker) and $PhysicalNames,
    the same in MSH 2.2 and 4.1."""
    w.text(f"$MeshFormat\n{version} {int(binary)} 8\n")
    if binary:
        np.array([1], dtype=np.int32).tofile(fh)
        w.text("\n")
    w.text("$EndMeshFormat\n")
    if names:
        w.text(f"$PhysicalNames\n{len(names)}\n")
        for nm, (tag, dim) in names.items():
            w.text(f'{int(dim)} {int(tag)} "{nm}"\n')
        w.text("$EndPhysicalNames\n")


class _MshOut:
    """Writes the pieces of a Gmsh 4.1 file in ASCII or binary."""

    def __init__(self, fh, binary: bool):
        self.fh, self.binary = fh, binary

    def text(self, s: str):
        self.fh.write(s.encode())

    def size_t(self, *vals):
        self._vals(vals, np.uint64, "%d")

    def int(self, *vals):
        self._vals(vals, np.int32, "%d")

    def double(self, *vals):
        self._vals(vals, np.float64, "%.17g")

    def _vals(self, vals, dtype, fmt):
        if self.binary:
            np.asarray(vals, dtype=dtype).tofile(self.fh)
        else:
            self.text(" ".join(fmt % v for v in vals) + " ")

    def end_line(self):
        if not self.binary:
            self.text("\n")

    def table(self, columns, fmts, dtypes):
        """Rows of several columns (e.g. tag and values)."""
        if self.binary:
            rec = np.empty(len(columns[0]), dtype=[(f"c{i}", dt, np.shape(c)[1:]) for i, (c, dt)
                                                   in enumerate(zip(columns, dtypes))])
            for i, c in enumerate(columns):
                rec[f"c{i}"] = c
            rec.tofile(self.fh)
        else:
            flat = np.column_stack([np.asarray(c, dtype=np.float64 if f != "%d" else np.int64).reshape(len(c), -1)
                                    for c, f in zip(columns, fmts)])
            widths = [np.asarray(c).reshape(len(c), -1).shape[1] for c in columns]
            fmt = " ".join(" ".join([f] * w) for f, w in zip(fmts, widths))
            np.savetxt(self.fh, flat, fmt=fmt)


def _write_msh41(out, tmp, path, types, conn, offs, binary):
    points = np.asarray(out.points, dtype=np.float64)
    n, m = len(points), len(types)
    geo, phys = _gmsh_tags(out)
    dims = np.array([C.LINEAR_DIMENSION[int(t)] for t in types])
    # Element blocks: runs of one element type on one entity (dim, tag). Runs,
    # not groups, so that the cells keep their order.
    blocks = runs(types.astype(np.int64) * (1 << 40) + geo)
    entities = {}  # (dim, tag) -> sorted physical tags
    for a, b in blocks:
        key = (int(dims[a]), int(geo[a]))
        ph = set(entities.get(key, ())) | (set(np.unique(phys[a:b]).tolist()) if phys is not None else set())
        entities[key] = sorted(ph)
    # All nodes in one block, on the first entity of the highest dimension:
    # one block keeps the vertex order (Gmsh node tags are global anyway).
    node_entity = min(k for k in entities if k[0] == max(d for d, _ in entities))
    lo, hi = points.min(axis=0), points.max(axis=0)
    names = _gmsh_names(out)
    with open(tmp, "wb") as fh:
        w = _MshOut(fh, binary)
        _msh_head(w, fh, "4.1", binary, names)
        w.text("$Entities\n")
        w.size_t(*[sum(1 for d, _ in entities if d == dim) for dim in range(4)])
        w.end_line()
        for (dim, tag), ph in sorted(entities.items()):
            w.int(tag)
            w.double(*(lo if dim == 0 else np.concatenate([lo, hi])))
            w.size_t(len(ph))
            if ph:
                w.int(*ph)
            if dim > 0:
                w.size_t(0)  # no bounding entities
            w.end_line()
        w.text("\n$EndEntities\n" if binary else "$EndEntities\n")
        w.text("$Nodes\n")
        w.size_t(1, n, 1, n)
        w.end_line()
        w.int(node_entity[0], node_entity[1], 0)
        w.size_t(n)
        w.end_line()
        if binary:
            np.arange(1, n + 1, dtype=np.uint64).tofile(fh)
            points.tofile(fh)
            w.text("\n")
        else:
            np.savetxt(fh, np.arange(1, n + 1), fmt="%d")
            np.savetxt(fh, points, fmt="%.17g")
        w.text("$EndNodes\n$Elements\n")
        w.size_t(len(blocks), m, 1, m)
        w.end_line()
        for a, b in blocks:
            t = int(types[a])
            w.int(int(dims[a]), int(geo[a]), _GMSH_TYPE[t])
            w.size_t(b - a)
            w.end_line()
            nodes = conn[offs[a]:offs[b]].reshape(b - a, -1) + 1
            w.table([np.arange(a + 1, b + 1), nodes], ["%d", "%d"], [np.uint64, np.uint64])
        w.text("\n$EndElements\n" if binary else "$EndElements\n")
        _write_gmsh_data(w, out, n, m, path)


def _write_gmsh_data(w, out, n: int, m: int, path: Path) -> None:
    """$NodeData and $ElementData (same layout in 2.2 and 4.1)."""
    for section, data, skip, count in (
            ("NodeData", out.point_data, ("gmsh:dim_tags",), n),
            ("ElementData", out.cell_data, ("gmsh:geometrical", "gmsh:physical"), m)):
        for name, vals in _gmsh_data_arrays(data, skip, path):
            w.text(f'${section}\n1\n"{name}"\n1\n0.0\n3\n0\n{vals.shape[1]}\n{count}\n')
            w.table([np.arange(1, count + 1), vals], ["%d", "%.17g"], [np.int32, np.float64])
            w.text(f"\n$End{section}\n" if w.binary else f"$End{section}\n")
