"""Grid files and the CAD association they carry.

A grid is a :class:`pyvista.UnstructuredGrid` (surface or volume). The
association of its vertices to the CAD travels as four point-data arrays
(``CONTRACT.md``, "Grid files")::

    cad_face   int32   (N,)    face index of the vertex, -1 if not on the CAD
    cad_uv     float64 (N, 2)  (u, v) on cad_face (NaN allowed where cad_face = -1)
    cad_face2  int32   (N,)    second face on an edge shared by two faces, else -1
    cad_uv2    float64 (N, 2)  (u, v) on cad_face2

Every file is read keeping its topology: the vertices and cells of the
grid are those of the file, in the file's order, and a grid written and read
back has the same points (bit for bit) and the same cells in the same order.

Formats (suffix, case-insensitive; "assoc." = the four arrays survive a round
trip, bit for bit):

=============  ==============  ========  ======  =====================================
suffix         read            write     assoc.  notes
=============  ==============  ========  ======  =====================================
.vtu           VTK             VTK       yes     XML; binary + zlib (default) or ASCII
.vtp           VTK             VTK       yes     polygons only (lines, vertices or
                                                 strips are refused: they would change
                                                 the cell order)
.vtk           VTK             VTK       yes     legacy, written as version 4.2 (old
                                                 tools and meshio read it); binary is
                                                 bit-exact, ASCII is not (VTK prints
                                                 fewer digits and cannot read NaN back)
.msh           cadadapt (2.x)  cadadapt  yes     Gmsh 2.2 / 4.1, binary (default) or
               meshio (4.x)                      ASCII; 4.1 by default, 2.2 with
                                                 ``msh_version="2.2"``; arrays as
                                                 $NodeData (doubles; (u, v) padded to
                                                 3 components and unpadded on reading)
.su2           cadadapt        cadadapt  no      SU2 has no point data; markers kept as
                                                 cell data ``su2:marker`` (-1: element)
                                                 and field data ``su2:marker_names``
.stl           meshio          meshio    no      triangles only (quads split on
                                                 writing), float32; coincident corners
                                                 merged on reading, numbered in order of
                                                 first use
.cgns          meshio          meshio    no      needs h5py; meshio's CGNS handles
                                                 tetrahedra only, without point data
.xyz .p3d .x   cadadapt        cadadapt  no      Plot3D structured blocks (see below)
=============  ==============  ========  ======  =====================================

Why some formats are read or written here rather than by meshio (5.3):
meshio cannot read the legacy VTK 5.1 files that VTK 9 writes; its SU2 reader
groups cells by type (changing their order) and fails on files without
interior elements, and its SU2 writer fails for grids with boundary markers;
its Gmsh 2.2 reader fails on files whose cell types alternate, its 2.2 ASCII
writer prints "np.float64(1.0)" under numpy 2, and its 4.1 writer reorders
vertices by entity and cannot write a mixed triangle/quad grid. VTK's own
readers are used for VTK's formats; the file is checked first (empty, wrong
header) and every VTK error or warning becomes a
:class:`~cadadapt.errors.GridReadError`, never a message on stderr.

Cell order: kept by every format except SU2 (elements first, then each
marker's cells) and STL (quads become two triangles); a Gmsh 2.2 file written
by Gmsh lists its elements by type, and that is the order read.

Plot3D (``.xyz``): ASCII or binary (Fortran unformatted records or raw C
stream, either byte order, float32 or float64), single-block (no block
count) or multi-block, 3-D headers ``(ni, nj, nk)`` or 2-D headers
``(ni, nj)`` (followed by x, y -- z = 0 -- or by x, y, z). A 3-D header may
be followed by an iblank array (kept as point data ``plot3d_iblank``). Each
block becomes quads (two dimensions > 1) or hexahedra (three); vertices of
all blocks are stacked in block order, i fastest, then j, then k. The block
dimensions are kept as field data ``plot3d_blocks`` ((B, 3) int), which is
what :func:`save_grid` needs to write a ``.xyz`` back (ASCII, multi-block,
17 significant digits).

Writing is atomic (a temporary file beside the target, then a rename), never
onto an input file (``inputs=``), and creates a missing output folder (which
is removed again if the write fails).
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import os
import re
import struct
import warnings
from pathlib import Path

import numpy as np

from ..files import atomic_path, check_input_file, refuse_inputs
from ..errors import GridReadError, GridWriteError
from . import cells as C
from .carrier import ASSOCIATION_ARRAYS, as_unstructured, association, set_association, surface_triangles

log = logging.getLogger(__name__)

__all__ = ["load_grid", "save_grid", "GRID_SUFFIXES"]


_FORMATS = {
    ".vtu": "vtu", ".vtp": "vtp", ".vtk": "vtk", ".msh": "msh", ".su2": "su2",
    ".stl": "stl", ".cgns": "cgns", ".xyz": "plot3d", ".p3d": "plot3d", ".x": "plot3d",
}
#: Suffixes :func:`load_grid` and :func:`save_grid` understand (case-insensitive).
GRID_SUFFIXES = tuple(_FORMATS)

_FORMAT_NAMES = {
    "vtu": "VTK XML unstructured grid (.vtu)", "vtp": "VTK XML polydata (.vtp)",
    "vtk": "legacy VTK (.vtk)", "msh": "Gmsh (.msh)", "su2": "SU2 (.su2)", "stl": "STL (.stl)",
    "cgns": "CGNS (.cgns)", "plot3d": "Plot3D grid",
}

# ---------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------

def _format_of(path: Path, error) -> str:
    fmt = _FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise error(f"{path}: unsupported grid suffix {path.suffix or '(none)'!r}: expected one of "
                    f"{', '.join(GRID_SUFFIXES)} (case-insensitive)")
    return fmt


def _h5py_missing() -> bool:
    import importlib.util

    return importlib.util.find_spec("h5py") is None


def load_grid(path):
    """Read a surface or volume grid file.

    Parameters
    ----------
    path : str or os.PathLike
        A grid file, format by suffix (see the module docstring).

    Returns
    -------
    pyvista.UnstructuredGrid
        N vertices (float64 points) and the file's cells, both in file order.
        When the file carries the association, the four arrays are point data
        coerced to int32 (N,) / float64 (N, 2); otherwise they are absent.

    Raises
    ------
    InputFileNotFound
        The file does not exist or cannot be read.
    GridReadError
        Unknown suffix, empty, garbled or truncated file, no points or no
        cells, a non-finite coordinate (the vertex is named), or inconsistent
        association arrays (the array is named). One line, naming the file.
    """
    path = Path(path)
    check_input_file(path)
    fmt = _format_of(path, GridReadError)
    if path.stat().st_size == 0:
        raise GridReadError(f"{path}: empty file")
    grid = _READERS[fmt](path)
    _check_loaded(grid, path)
    log.debug("read %s: %d vertices, %d cells", path, grid.n_points, grid.n_cells)
    return grid


def _own_float64_points(ds) -> None:
    """Give ``ds`` a float64 copy of its points, unless they are float64.

    Never ``ds.points = ...``: pyvista writes into the existing vtkPoints,
    which a shallow copy shares with the caller's grid. And never hand VTK a
    numpy view of VTK memory (``ds.points = np.asarray(ds.points)``): the two
    arrays then keep each other alive through Python, and VTK 9.6's Python
    wrapping corrupts its object map when they die (a crash much later).
    """
    import pyvista as pv

    if ds.GetPoints() is None or np.asarray(ds.points).dtype == np.float64:
        return
    ds.SetPoints(pv.vtk_points(np.array(ds.points, dtype=np.float64), deep=True))


def _check_loaded(grid, path: Path) -> None:
    """Checks every reader's output gets, and the points to float64."""
    if grid.n_points == 0:
        raise GridReadError(f"{path}: the file holds no points")
    if grid.n_cells == 0:
        raise GridReadError(f"{path}: the file holds {grid.n_points} points but no cells")
    _own_float64_points(grid)
    pts = np.asarray(grid.points)
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise GridReadError(f"{path}: vertex {i} has a non-finite coordinate {tuple(pts[i].tolist())}")
    conn = np.asarray(grid.cell_connectivity)
    if conn.size and (conn.min() < 0 or conn.max() >= grid.n_points):
        bad = int(conn.max() if conn.max() >= grid.n_points else conn.min())
        raise GridReadError(f"{path}: a cell refers to vertex {bad}, but the file has "
                            f"{grid.n_points} vertices")
    try:
        assoc = association(grid)
    except GridReadError as exc:
        raise GridReadError(f"{path}: {exc}") from None
    if assoc is not None:
        set_association(grid, assoc)


# -- VTK formats -------------------------------------------------------------

@contextlib.contextmanager
def _vtk_messages():
    """Collect VTK's errors and warnings instead of letting them reach stderr.

    VTK reports through its output window and its logger (both print on
    stderr); the catcher redirects the window, the verbosity switch the
    logger. Both are restored on exit.
    """
    import pyvista as pv

    with pv.vtk_verbosity("off"), pv.VtkErrorCatcher(raise_errors=False, send_to_logging=False) as c:
        yield c


def _vtk_first_message(catcher) -> str | None:
    for event in catcher.events:
        lines = [ln.strip() for ln in str(event.alert).splitlines() if ln.strip()]
        # "Generic Warning: In vtkDataReader.cxx, line 1509" is where, not what.
        lines = [ln for ln in lines if not ln.startswith(("Generic Warning", "Generic Error"))]
        if lines:
            msg = lines[0]
            return msg if len(msg) <= 200 else msg[:197] + "..."
    return None


def _vtk_run(path: Path, algorithm, what: str, *, write: bool = False):
    """Run a VTK reader (returns its output) or writer.

    Any VTK error or warning raises GridReadError (reading) or GridWriteError
    (writing). VTK's legacy reader reports a truncated file only as a
    warning, so warnings count as failures too: a file VTK warns about is not
    trusted.
    """
    with _vtk_messages() as catcher:
        if write:
            out, ok = None, bool(algorithm.Write())
        else:
            algorithm.Update()
            # The output outlives the reader (the wrapper holds a reference).
            # Not NewInstance() + DeepCopy(): in VTK 9.6's Python wrapping
            # that pair frees the copy twice and corrupts the heap.
            out, ok = algorithm.GetOutputDataObject(0), True
    msg = _vtk_first_message(catcher)
    if msg or not ok:
        if write:
            raise GridWriteError(f"{path}: VTK could not write the {what} file: "
                                 f"{msg or 'the writer reports a failure'}")
        raise GridReadError(f"{path}: not a valid {what} file: {msg or 'VTK reports a failure'}")
    return out


def _xml_head_check(path: Path, vtk_type: str, fmt: str) -> None:
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if b"<VTKFile" not in head:
        raise GridReadError(f"{path}: not a {_FORMAT_NAMES[fmt]} file: no <VTKFile> header")
    m = re.search(rb'<VTKFile[^>]*\btype\s*=\s*"([A-Za-z]+)"', head)
    if m is None or m.group(1).decode() != vtk_type:
        got = m.group(1).decode() if m else "no type"
        raise GridReadError(f"{path}: not a {_FORMAT_NAMES[fmt]} file: the VTKFile type is {got!r}, "
                            f"expected {vtk_type!r}")


def _read_vtu(path: Path):
    import pyvista as pv
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader

    _xml_head_check(path, "UnstructuredGrid", "vtu")
    reader = vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    # No pyvista validation warning: _check_loaded names a bad array itself.
    return pv.wrap(_vtk_run(path, reader, _FORMAT_NAMES["vtu"]), validate=False)


def _read_vtp(path: Path):
    import pyvista as pv
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    _xml_head_check(path, "PolyData", "vtp")
    reader = vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    poly = pv.wrap(_vtk_run(path, reader, _FORMAT_NAMES["vtp"]), validate=False)
    try:
        return as_unstructured(poly)
    except GridReadError as err:
        raise GridReadError(f"{path}: {err}") from None


def _read_vtk(path: Path):
    import pyvista as pv
    from vtkmodules.vtkIOLegacy import vtkDataSetReader

    with open(path, "rb") as fh:
        first = fh.readline(256)
    if not first.startswith(b"# vtk DataFile Version"):
        raise GridReadError(f"{path}: not a {_FORMAT_NAMES['vtk']} file: the first line is not "
                            f"'# vtk DataFile Version ...'")
    reader = vtkDataSetReader()
    reader.SetFileName(str(path))
    # By default the legacy reader keeps only the first array of each
    # attribute kind; the association needs all of them.
    for flag in ("Scalars", "Vectors", "Normals", "Tensors", "ColorScalars", "TCoords", "Fields"):
        getattr(reader, f"ReadAll{flag}On")()
    out = _vtk_run(path, reader, _FORMAT_NAMES["vtk"])
    if out is None:
        raise GridReadError(f"{path}: not a valid {_FORMAT_NAMES['vtk']} file: VTK read no dataset")
    try:
        return as_unstructured(pv.wrap(out, validate=False))
    except GridReadError as err:
        raise GridReadError(f"{path}: {err}") from None


# -- meshio formats ----------------------------------------------------------

@contextlib.contextmanager
def _meshio_console():
    """meshio prints its warnings on stderr (through rich), and numpy warns
    inside it (e.g. on overflow while it sniffs an STL): send both to the log.
    """
    buf = io.StringIO()
    try:
        with contextlib.redirect_stderr(buf), warnings.catch_warnings(record=True) as caught, \
                np.errstate(all="ignore"):
            warnings.simplefilter("always")
            yield
    finally:
        text = buf.getvalue().strip()
        if text:
            log.warning("meshio: %s", " ".join(text.split()))
        for w in caught:
            log.debug("meshio: %s", w.message)


def _describe(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    name = type(exc).__name__
    text = f"{name}: {text}" if text else name
    return text if len(text) <= 200 else text[:197] + "..."


def _meshio_read(path: Path, file_format: str, fmt: str):
    import meshio

    try:
        with _meshio_console():
            return meshio.read(path, file_format=file_format)
    except Exception as exc:  # meshio is pure Python: any failure means a bad file
        raise GridReadError(f"{path}: not a valid {_FORMAT_NAMES[fmt]} file: {_describe(exc)}") from None


def _grid_from_meshio(mesh, path: Path):
    """A meshio Mesh as an UnstructuredGrid, keeping block order and dtypes.

    (pyvista.from_meshio turns all point data into float64 and turns cell
    sets into cell data; neither is wanted here.)
    """
    import pyvista as pv
    from meshio._vtk_common import meshio_to_vtk_type

    points = np.asarray(mesh.points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise GridReadError(f"{path}: points of shape {points.shape}, expected (n, 3)")
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points))])
    n = len(points)
    cells, types = [], []
    for block in mesh.cells:
        if block.type not in meshio_to_vtk_type or block.type.startswith("polyhedron"):
            raise GridReadError(f"{path}: cells of type {block.type!r} are not supported")
        data = np.asarray(block.data, dtype=np.int64)
        if data.ndim != 2:
            raise GridReadError(f"{path}: cells of type {block.type!r} have an irregular connectivity")
        cells.append(np.column_stack([np.full(len(data), data.shape[1]), data]).ravel())
        types.append(np.full(len(data), meshio_to_vtk_type[block.type], dtype=np.uint8))
    if not cells or n == 0:
        grid = pv.UnstructuredGrid()
        if n:
            grid.points = points
        return grid
    conn = np.concatenate(cells)
    grid = pv.UnstructuredGrid(conn, np.concatenate(types), points)
    for key, value in mesh.point_data.items():
        value = np.asarray(value)
        if value.dtype.kind not in "iufb" or value.shape[:1] != (n,):
            if key in ASSOCIATION_ARRAYS:
                raise GridReadError(f"{path}: {key} has shape {value.shape}, but the grid has "
                                    f"{n} vertices")
            log.warning("%s: point data %r skipped (shape %s, dtype %s)", path, key, value.shape, value.dtype)
            continue
        grid.point_data[key] = value
    for key, blocks in mesh.cell_data.items():
        if len(blocks) != len(mesh.cells):
            continue
        value = np.concatenate([np.asarray(b) for b in blocks])
        if value.dtype.kind in "iufb" and value.shape[:1] == (grid.n_cells,):
            grid.cell_data[key] = value
    return grid


def _read_msh(path: Path):
    with open(path, "rb") as fh:
        head = fh.read(64).split()
    if head[:1] != [b"$MeshFormat"] or len(head) < 2:
        raise GridReadError(f"{path}: not a Gmsh file: it does not start with $MeshFormat")
    if head[1].startswith(b"2"):
        # meshio's 2.2 reader files the tags of each cell type apart and
        # fails on grids whose cell types alternate (triangles, quads,
        # triangles), as Gmsh writes them for mixed surfaces.
        return _read_msh2(path)
    mesh = _meshio_read(path, "gmsh", "msh")
    # The entity of each node is Gmsh bookkeeping, not data.
    mesh.point_data.pop("gmsh:dim_tags", None)
    # Gmsh stores only 1, 3 or 9 components: (u, v) was padded with a zero.
    for name in ASSOCIATION_ARRAYS[1::2]:
        v = mesh.point_data.get(name)
        if v is not None and v.ndim == 2 and v.shape[1] == 3 and not np.any(v[:, 2]):
            mesh.point_data[name] = v[:, :2]
    grid = _grid_from_meshio(mesh, path)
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
    for a, b in _runs(gtypes):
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


def _read_stl(path: Path):
    mesh = _meshio_read(path, "stl", "stl")
    # Facet normals are derived data; STL carries no other.
    mesh.cell_data.pop("facet_normals", None)
    return _grid_from_meshio(mesh, path)


def _read_cgns(path: Path):
    if _h5py_missing():
        raise GridReadError(f"{path}: CGNS needs h5py: pip install h5py")
    return _grid_from_meshio(_meshio_read(path, "cgns", "cgns"), path)


# -- SU2 ---------------------------------------------------------------------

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


def _read_su2(path: Path):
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


# -- Plot3D ------------------------------------------------------------------

_NUMBER_TEXT = b"0123456789+-.eEdD \t\r\n\f\v"


def _read_plot3d(path: Path):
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


_READERS = {
    "vtu": _read_vtu, "vtp": _read_vtp, "vtk": _read_vtk, "msh": _read_msh, "su2": _read_su2,
    "stl": _read_stl, "cgns": _read_cgns, "plot3d": _read_plot3d,
}


# ---------------------------------------------------------------------------
# Saving
# ---------------------------------------------------------------------------

def save_grid(grid, path, *, inputs=(), binary: bool = True, msh_version: str = "4.1") -> None:
    """Write ``grid`` to ``path`` (format by suffix), atomically.

    Parameters
    ----------
    grid : pyvista.DataSet
        N vertices; point, cell and field data are written where the format
        can hold them. The association arrays, if present, are checked and
        written as int32 (N,) / float64 (N, 2). Points are written as float64.
    path : str or os.PathLike
        Target file; a missing folder is created (and removed again if the
        write fails).
    inputs : iterable of path-like
        The input files of the command: writing onto any of them (same path,
        symlink or hard link) is refused.
    binary : bool
        Binary (default) or ASCII for .vtu, .vtp, .vtk, .msh and .stl
        (.su2 and .xyz are always ASCII, 17 significant digits).
    msh_version : {"4.1", "2.2"}
        Gmsh format version for .msh.

    Raises
    ------
    GridWriteError
        Unknown suffix, the target is an input file or a folder, the format
        cannot hold the grid's cells, bad association arrays, or an OS
        error. Nothing is left at ``path`` (an existing file there is kept).
    """
    path = Path(path)
    fmt = _format_of(path, GridWriteError)
    refuse_inputs(path, inputs, GridWriteError)
    if path.is_dir():
        raise GridWriteError(f"{path}: is a folder, not a file")
    if msh_version not in ("4.1", "2.2"):
        raise GridWriteError(f"{path}: msh_version must be '4.1' or '2.2', got {msh_version!r}")
    out = _prepared(grid, path)
    created = _missing_parents(path)
    try:
        with atomic_path(path) as tmp:
            _WRITERS[fmt](out, Path(tmp), path, binary=binary, msh_version=msh_version)
            _default_mode(Path(tmp), path)
    except OSError as exc:
        _remove_dirs(created)
        raise GridWriteError(f"{path}: cannot write: {exc.strerror or exc}") from None
    except BaseException:
        _remove_dirs(created)
        raise
    log.info("wrote %s: %d vertices, %d cells", path, out.n_points, out.n_cells)


def _prepared(grid, path: Path):
    """A shallow copy of ``grid`` ready to write: float64 points, checked arrays."""
    ug = as_unstructured(grid)
    out = ug.copy(deep=False) if ug is grid else ug
    if out.n_points == 0:
        raise GridWriteError(f"{path}: nothing to write: the grid has no points")
    pts = np.asarray(out.points)
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise GridWriteError(f"{path}: not written: vertex {i} has a non-finite coordinate "
                             f"{tuple(pts[i].tolist())}")
    _own_float64_points(out)
    try:
        assoc = association(out)
    except GridReadError as exc:
        raise GridWriteError(f"{path}: not written: {exc}") from None
    if assoc is not None:
        set_association(out, assoc)
        for name in ASSOCIATION_ARRAYS[1::2]:
            # A slot no vertex uses is written as (0, 0), not NaN: VTK's XML
            # writer records an all-NaN array's range as "-nan", which its
            # own reader then refuses. Reading gives NaN again.
            if np.isnan(out.point_data[name]).all():
                out.point_data[name] = np.zeros((out.n_points, 2))
    return out


def _missing_parents(path: Path) -> list[Path]:
    missing = []
    parent = path.absolute().parent
    while not parent.exists():
        missing.append(parent)
        parent = parent.parent
    try:
        path.absolute().parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _remove_dirs(missing)
        raise GridWriteError(f"{path}: cannot create the folder: {exc.strerror or exc}") from None
    return missing


def _remove_dirs(dirs) -> None:
    for d in dirs:  # deepest first
        with contextlib.suppress(OSError):
            d.rmdir()


def _default_mode(tmp: Path, target: Path) -> None:
    # mkstemp makes 0600 files; an output grid should get the usual mode (or
    # keep the mode of the file it replaces).
    if target.exists():
        mode = target.stat().st_mode & 0o7777
    else:
        umask = os.umask(0o022)
        os.umask(umask)
        mode = 0o666 & ~umask
    with contextlib.suppress(OSError):
        os.chmod(tmp, mode)


def _runs(values) -> list[tuple[int, int]]:
    """(start, stop) of the runs of equal consecutive values."""
    values = np.asarray(values)
    if values.size == 0:
        return []
    cut = np.flatnonzero(values[1:] != values[:-1]) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [values.size]])
    return list(zip(starts.tolist(), stops.tolist()))


def _linear_cells(out, path: Path, fmt: str, allowed=None):
    """(types, connectivity (flat), offsets) after checking the cell types."""
    types = np.asarray(out.celltypes)
    allowed = set(C.LINEAR_NODES) if allowed is None else set(allowed)
    bad = ~np.isin(types, sorted(allowed))
    if bad.any():
        c = int(np.flatnonzero(bad)[0])
        raise GridWriteError(f"{path}: {_FORMAT_NAMES[fmt]} cannot hold cell {c} "
                             f"({C.type_name(types[c])}); write .vtu instead")
    return types, np.asarray(out.cell_connectivity, dtype=np.int64), np.asarray(out.cell_offsets, dtype=np.int64)


# -- VTK formats -------------------------------------------------------------

def _write_vtu(out, tmp: Path, path: Path, *, binary: bool, **_):
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridWriter

    w = vtkXMLUnstructuredGridWriter()
    _xml_writer(w, out, tmp, binary)
    _vtk_run(path, w, _FORMAT_NAMES["vtu"], write=True)


def _xml_writer(w, data, tmp: Path, binary: bool):
    w.SetInputData(data)
    w.SetFileName(str(tmp))
    if binary:
        w.SetDataModeToBinary()
        w.SetCompressorTypeToZLib()
    else:
        w.SetDataModeToAscii()


def _write_vtp(out, tmp: Path, path: Path, *, binary: bool, **_):
    import pyvista as pv
    from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter

    # PolyData stores vertices, lines and polygons in separate lists: only an
    # all-polygon grid keeps its cell order.
    types = np.asarray(out.celltypes)
    bad = ~np.isin(types, [C.TRIANGLE, C.QUAD, C.POLYGON])
    if bad.any():
        c = int(np.flatnonzero(bad)[0])
        raise GridWriteError(f"{path}: .vtp keeps the cell order of polygonal grids only; cell {c} is a "
                             f"{C.type_name(types[c])}: write .vtu instead")
    # Shared at the VTK level (same vtkPoints, same cell array), not through
    # numpy views (see _prepared).
    poly = pv.PolyData()
    poly.SetPoints(out.GetPoints())
    poly.SetPolys(out.GetCells())
    poly.GetPointData().ShallowCopy(out.GetPointData())
    poly.GetCellData().ShallowCopy(out.GetCellData())
    poly.GetFieldData().ShallowCopy(out.GetFieldData())
    w = vtkXMLPolyDataWriter()
    _xml_writer(w, poly, tmp, binary)
    _vtk_run(path, w, _FORMAT_NAMES["vtp"], write=True)


def _write_vtk(out, tmp: Path, path: Path, *, binary: bool, **_):
    from vtkmodules.vtkIOLegacy import vtkUnstructuredGridWriter

    if not binary:
        out = _legacy_ascii_safe(out, path)
    w = vtkUnstructuredGridWriter()
    w.SetInputData(out)
    w.SetFileName(str(tmp))
    # Version 4.2 rather than VTK 9's default 5.1: older tools (and meshio)
    # read it, and it holds everything a grid here needs.
    w.SetFileVersion(42)
    w.SetFileTypeToBinary() if binary else w.SetFileTypeToASCII()
    _vtk_run(path, w, _FORMAT_NAMES["vtk"], write=True)


def _legacy_ascii_safe(out, path: Path):
    """VTK's legacy ASCII reader cannot read back NaN: (u, v) of vertices
    without a face in that slot (NaN, meaningless) are written as 0; NaN
    anywhere else is refused."""
    out = out.copy(deep=False)
    for name, face in zip(ASSOCIATION_ARRAYS[1::2], ASSOCIATION_ARRAYS[0::2]):
        if name in out.point_data and face in out.point_data:
            uv = np.array(out.point_data[name])
            uv[np.asarray(out.point_data[face]) < 0] = 0.0
            out.point_data[name] = uv
    for kind, data in (("point", out.point_data), ("cell", out.cell_data)):
        for name in data.keys():
            arr = np.asarray(data[name])
            if arr.dtype.kind == "f" and np.isnan(arr).any():
                raise GridWriteError(f"{path}: {kind} data {name!r} holds NaN, which legacy ASCII VTK "
                                     f"cannot read back: write it binary")
    return out


# -- meshio formats ----------------------------------------------------------

def _meshio_write(path: Path, tmp: Path, mesh, file_format: str, fmt: str, **kwargs):
    import meshio

    try:
        with _meshio_console():
            meshio.write(tmp, mesh, file_format=file_format, **kwargs)
    except OSError:
        raise
    except Exception as exc:
        raise GridWriteError(f"{path}: meshio could not write the {_FORMAT_NAMES[fmt]} file: "
                             f"{_describe(exc)}") from None


def _write_stl(out, tmp: Path, path: Path, *, binary: bool, **_):
    import meshio

    try:
        points, tris = surface_triangles(out)
    except GridReadError as exc:
        raise GridWriteError(f"{path}: STL holds triangles only: {exc}") from None
    if association(out) is not None:
        log.warning("%s: STL keeps no point data: the association arrays are not written", path)
    p = points[tris]
    normals = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = np.linalg.norm(normals, axis=1)
    # Degenerate triangles get a zero normal rather than NaN.
    normals = np.divide(normals, length[:, None], out=np.zeros_like(normals), where=length[:, None] > 0)
    mesh = meshio.Mesh(points, [("triangle", tris)], cell_data={"facet_normals": [normals]})
    _meshio_write(path, tmp, mesh, "stl", "stl", binary=binary)


def _write_cgns(out, tmp: Path, path: Path, **_):
    import meshio

    if _h5py_missing():
        raise GridWriteError(f"{path}: CGNS needs h5py: pip install h5py")
    types, conn, _ = _linear_cells(out, path, "cgns", allowed=(C.TETRA,))
    log.warning("%s: meshio's CGNS writer keeps no point data: the association is not written", path)
    mesh = meshio.Mesh(np.asarray(out.points), [("tetra", conn.reshape(-1, 4))])
    _meshio_write(path, tmp, mesh, "cgns", "cgns")


# -- Gmsh --------------------------------------------------------------------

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


def _write_msh(out, tmp: Path, path: Path, *, binary: bool, msh_version: str, **_):
    types, conn, offs = _linear_cells(out, path, "msh", allowed=_GMSH_TYPE)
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
        for a, b in _runs(types):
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


def _meshio_type(vtk_type) -> str:
    from meshio._vtk_common import vtk_to_meshio_type

    return vtk_to_meshio_type[int(vtk_type)]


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
    runs = _runs(types.astype(np.int64) * (1 << 40) + geo)
    entities = {}  # (dim, tag) -> sorted physical tags
    for a, b in runs:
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
        w.size_t(len(runs), m, 1, m)
        w.end_line()
        for a, b in runs:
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


# -- SU2 ---------------------------------------------------------------------

def _write_su2(out, tmp: Path, path: Path, **_):
    allowed = (C.LINE, C.TRIANGLE, C.QUAD, C.TETRA, C.HEXAHEDRON, C.WEDGE, C.PYRAMID)
    types, conn, offs = _linear_cells(out, path, "su2", allowed=allowed)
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
        for a, b in _runs(types[sel]):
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


# -- Plot3D ------------------------------------------------------------------

def _write_plot3d(out, tmp: Path, path: Path, **_):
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


_WRITERS = {
    "vtu": _write_vtu, "vtp": _write_vtp, "vtk": _write_vtk, "msh": _write_msh, "su2": _write_su2,
    "stl": _write_stl, "cgns": _write_cgns, "plot3d": _write_plot3d,
}
