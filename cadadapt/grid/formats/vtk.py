"""VTK's formats, read and written by VTK: XML unstructured grid (.vtu), XML
polydata (.vtp) and legacy VTK (.vtk, written as version 4.2).

The file is checked first (empty, wrong header), and every VTK error or
warning becomes a :class:`~cadadapt.errors.GridReadError` (reading) or
:class:`~cadadapt.errors.GridWriteError` (writing), never a message on
stderr.
"""

from __future__ import annotations

import contextlib
import re
from pathlib import Path

import numpy as np

from ...errors import GridReadError, GridWriteError
from .. import cells as C
from ..carrier import ASSOCIATION_ARRAYS, as_unstructured

VTU = "VTK XML unstructured grid (.vtu)"
VTP = "VTK XML polydata (.vtp)"
LEGACY = "legacy VTK (.vtk)"


@contextlib.contextmanager
def _messages():
    """Collect VTK's errors and warnings instead of letting them reach stderr.

    VTK reports through its output window and its logger (both print on
    stderr); the catcher redirects the window, the verbosity switch the
    logger. Both are restored on exit.
    """
    import pyvista as pv

    with pv.vtk_verbosity("off"), pv.VtkErrorCatcher(raise_errors=False, send_to_logging=False) as c:
        yield c


def _first_message(catcher) -> str | None:
    for event in catcher.events:
        lines = [ln.strip() for ln in str(event.alert).splitlines() if ln.strip()]
        # "Generic Warning: In vtkDataReader.cxx, line 1509" is where, not what.
        lines = [ln for ln in lines if not ln.startswith(("Generic Warning", "Generic Error"))]
        if lines:
            msg = lines[0]
            return msg if len(msg) <= 200 else msg[:197] + "..."
    return None


def _run(path: Path, algorithm, what: str, *, write: bool = False):
    """Run a VTK reader (returns its output) or writer.

    Any VTK error or warning raises GridReadError (reading) or GridWriteError
    (writing). VTK's legacy reader reports a truncated file only as a
    warning, so warnings count as failures too: a file VTK warns about is not
    trusted.
    """
    with _messages() as catcher:
        if write:
            out, ok = None, bool(algorithm.Write())
        else:
            algorithm.Update()
            # The output outlives the reader (the wrapper holds a reference).
            # Not NewInstance() + DeepCopy(): in VTK 9.6's Python wrapping
            # that pair frees the copy twice and corrupts the heap.
            out, ok = algorithm.GetOutputDataObject(0), True
    msg = _first_message(catcher)
    if msg or not ok:
        if write:
            raise GridWriteError(f"{path}: VTK could not write the {what} file: "
                                 f"{msg or 'the writer reports a failure'}")
        raise GridReadError(f"{path}: not a valid {what} file: {msg or 'VTK reports a failure'}")
    return out


def _xml_head_check(path: Path, vtk_type: str, title: str) -> None:
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if b"<VTKFile" not in head:
        raise GridReadError(f"{path}: not a {title} file: no <VTKFile> header")
    m = re.search(rb'<VTKFile[^>]*\btype\s*=\s*"([A-Za-z]+)"', head)
    if m is None or m.group(1).decode() != vtk_type:
        got = m.group(1).decode() if m else "no type"
        raise GridReadError(f"{path}: not a {title} file: the VTKFile type is {got!r}, "
                            f"expected {vtk_type!r}")


def read_vtu(path: Path):
    import pyvista as pv
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader

    _xml_head_check(path, "UnstructuredGrid", VTU)
    reader = vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    # No pyvista validation warning: _check_loaded names a bad array itself.
    return pv.wrap(_run(path, reader, VTU), validate=False)


def read_vtp(path: Path):
    import pyvista as pv
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    _xml_head_check(path, "PolyData", VTP)
    reader = vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    poly = pv.wrap(_run(path, reader, VTP), validate=False)
    try:
        return as_unstructured(poly)
    except GridReadError as err:
        raise GridReadError(f"{path}: {err}") from None


def read_vtk(path: Path):
    import pyvista as pv
    from vtkmodules.vtkIOLegacy import vtkDataSetReader

    with open(path, "rb") as fh:
        first = fh.readline(256)
    if not first.startswith(b"# vtk DataFile Version"):
        raise GridReadError(f"{path}: not a {LEGACY} file: the first line is not "
                            f"'# vtk DataFile Version ...'")
    reader = vtkDataSetReader()
    reader.SetFileName(str(path))
    # By default the legacy reader keeps only the first array of each
    # attribute kind; the association needs all of them.
    for flag in ("Scalars", "Vectors", "Normals", "Tensors", "ColorScalars", "TCoords", "Fields"):
        getattr(reader, f"ReadAll{flag}On")()
    out = _run(path, reader, LEGACY)
    if out is None:
        raise GridReadError(f"{path}: not a valid {LEGACY} file: VTK read no dataset")
    try:
        return as_unstructured(pv.wrap(out, validate=False))
    except GridReadError as err:
        raise GridReadError(f"{path}: {err}") from None


def write_vtu(out, tmp: Path, path: Path, *, binary: bool, **_):
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridWriter

    w = vtkXMLUnstructuredGridWriter()
    _xml_writer(w, out, tmp, binary)
    _run(path, w, VTU, write=True)


def _xml_writer(w, data, tmp: Path, binary: bool):
    w.SetInputData(data)
    w.SetFileName(str(tmp))
    if binary:
        w.SetDataModeToBinary()
        w.SetCompressorTypeToZLib()
    else:
        w.SetDataModeToAscii()


def write_vtp(out, tmp: Path, path: Path, *, binary: bool, **_):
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
    # numpy views (see cadadapt.grid.io._prepared).
    poly = pv.PolyData()
    poly.SetPoints(out.GetPoints())
    poly.SetPolys(out.GetCells())
    poly.GetPointData().ShallowCopy(out.GetPointData())
    poly.GetCellData().ShallowCopy(out.GetCellData())
    poly.GetFieldData().ShallowCopy(out.GetFieldData())
    w = vtkXMLPolyDataWriter()
    _xml_writer(w, poly, tmp, binary)
    _run(path, w, VTP, write=True)


def write_vtk(out, tmp: Path, path: Path, *, binary: bool, **_):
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
    _run(path, w, LEGACY, write=True)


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
