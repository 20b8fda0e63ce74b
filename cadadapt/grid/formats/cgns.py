"""CGNS (.cgns), read and written by meshio: needs h5py; meshio's CGNS handles
tetrahedra only, without point data."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ...errors import GridReadError, GridWriteError
from .. import cells as C
from . import meshio_glue as M
from .common import linear_cells

log = logging.getLogger(__name__)

TITLE = "CGNS (.cgns)"


def _h5py_missing() -> bool:
    import importlib.util

    return importlib.util.find_spec("h5py") is None


def read(path: Path):
    if _h5py_missing():
        raise GridReadError(f"{path}: CGNS needs h5py: pip install h5py")
    return M.to_grid(M.read(path, "cgns", TITLE), path)


def write(out, tmp: Path, path: Path, **_):
    import meshio

    if _h5py_missing():
        raise GridWriteError(f"{path}: CGNS needs h5py: pip install h5py")
    types, conn, _ = linear_cells(out, path, TITLE, allowed=(C.TETRA,))
    log.warning("%s: meshio's CGNS writer keeps no point data: the association is not written", path)
    mesh = meshio.Mesh(np.asarray(out.points), [("tetra", conn.reshape(-1, 4))])
    M.write(path, tmp, mesh, "cgns", TITLE)
