"""The grid stage: the surface grid and its CAD association (the pipeline's
carrier), cells, grid files, gmsh meshing."""

from .carrier import (ASSOCIATION_ARRAYS, Association, SurfaceGrid, association, set_association, strip_association,
                      surface_triangles)
from .io import GRID_SUFFIXES, load_grid, save_grid

__all__ = ["Association", "SurfaceGrid", "association", "set_association", "strip_association", "load_grid",
           "save_grid", "surface_triangles", "GRID_SUFFIXES", "ASSOCIATION_ARRAYS"]
