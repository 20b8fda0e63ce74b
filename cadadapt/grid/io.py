"""Grid files and the CAD association they carry: :func:`load_grid` and
:func:`save_grid`.

A grid is a :class:`pyvista.UnstructuredGrid` (surface or volume). The
association of its vertices to the CAD travels as six point-data arrays
(``CONTRACT.md``, "Grid files")::

    cad_face   int32   (N,)    face index of the vertex, -1 if not on the CAD
    cad_uv     float64 (N, 2)  (u, v) on cad_face (NaN allowed where cad_face = -1)
    cad_face2  int32   (N,)    second face on an edge shared by two faces, else -1
    cad_uv2    float64 (N, 2)  (u, v) on cad_face2
    cad_face3  int32   (N,)    third face where three faces meet, else -1
    cad_uv3    float64 (N, 2)  (u, v) on cad_face3

(:mod:`cadadapt.grid.carrier` holds them as the pipeline's ``Association``.)

Every file is read keeping its topology: the vertices and cells of the
grid are those of the file, in the file's order, and a grid written and read
back has the same points (bit for bit) and the same cells in the same order.

The format is chosen by the suffix; the formats, what each keeps and why
some are read or written here rather than by meshio are listed in
:mod:`cadadapt.grid.formats` (one module per format). Here: what every grid
read gets checked for, and what every grid written is prepared with.

Writing is atomic (:func:`cadadapt.files.atomic_path`: a temporary file
beside the target, then a rename), never onto an input file (``inputs=``),
and creates a missing output folder (which is removed again if the write
fails).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..files import atomic_path, check_input_file, refuse_inputs
from ..errors import GridReadError, GridWriteError
from .carrier import ASSOCIATION_ARRAYS, as_unstructured, association, set_association
from .formats import GRID_SUFFIXES, format_of

log = logging.getLogger(__name__)

__all__ = ["load_grid", "save_grid", "GRID_SUFFIXES"]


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
        When the file carries the association, its arrays are point data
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
    fmt = format_of(path, GridReadError)
    if path.stat().st_size == 0:
        raise GridReadError(f"{path}: empty file")
    grid = fmt.read(path)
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
    fmt = format_of(path, GridWriteError)
    refuse_inputs(path, inputs, GridWriteError)
    if path.is_dir():
        raise GridWriteError(f"{path}: is a folder, not a file")
    if msh_version not in ("4.1", "2.2"):
        raise GridWriteError(f"{path}: msh_version must be '4.1' or '2.2', got {msh_version!r}")
    out = _prepared(grid, path)
    try:
        with atomic_path(path, error=GridWriteError) as tmp:
            fmt.write(out, tmp, path, binary=binary, msh_version=msh_version)
    except OSError as exc:
        raise GridWriteError(f"{path}: cannot write: {exc.strerror or exc}") from None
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
