"""STL (.stl), read and written by meshio: triangles only (quads are split on
writing), float32, no point data; coincident corners are merged on reading,
numbered in order of first use."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ...errors import GridReadError, GridWriteError
from ..carrier import association, surface_triangles
from . import meshio_glue as M

log = logging.getLogger(__name__)

TITLE = "STL (.stl)"


def read(path: Path):
    mesh = M.read(path, "stl", TITLE)
    # Facet normals are derived data; STL carries no other.
    mesh.cell_data.pop("facet_normals", None)
    return M.to_grid(mesh, path)


def write(out, tmp: Path, path: Path, *, binary: bool, **_):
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
    M.write(path, tmp, mesh, "stl", TITLE, binary=binary)
