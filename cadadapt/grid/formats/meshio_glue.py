"""What the formats meshio reads or writes share: meshio's console output sent
to the log, its failures as one-line errors, its meshes as grids."""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from pathlib import Path

import numpy as np

from ...errors import GridReadError, GridWriteError
from ..carrier import ASSOCIATION_ARRAYS

log = logging.getLogger(__name__)


@contextlib.contextmanager
def console():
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


def describe(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    name = type(exc).__name__
    text = f"{name}: {text}" if text else name
    return text if len(text) <= 200 else text[:197] + "..."


def read(path: Path, file_format: str, title: str):
    import meshio

    try:
        with console():
            return meshio.read(path, file_format=file_format)
    except Exception as exc:  # meshio is pure Python: any failure means a bad file
        raise GridReadError(f"{path}: not a valid {title} file: {describe(exc)}") from None


def to_grid(mesh, path: Path):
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


def write(path: Path, tmp: Path, mesh, file_format: str, title: str, **kwargs):
    import meshio

    try:
        with console():
            meshio.write(tmp, mesh, file_format=file_format, **kwargs)
    except OSError:
        raise
    except Exception as exc:
        raise GridWriteError(f"{path}: meshio could not write the {title} file: "
                             f"{describe(exc)}") from None
