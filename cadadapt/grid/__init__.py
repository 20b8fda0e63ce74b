"""The grid stage: the surface grid and its CAD association, grid files, gmsh meshing."""

from .io import (ASSOCIATION_ARRAYS, GRID_SUFFIXES, Association, association, load_grid, save_grid,
                 set_association, strip_association, surface_triangles)

__all__ = ["Association", "association", "set_association", "strip_association", "load_grid", "save_grid",
           "surface_triangles", "GRID_SUFFIXES", "ASSOCIATION_ARRAYS"]
