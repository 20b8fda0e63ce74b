"""The CAD stage: IGES/STEP read through OCCT, faces as exact NURBS, and the
solvers that work on the surfaces (point projection, points on two faces).

OCCT (through cadquery's OCP) is imported only inside this package; what
leaves it is numpy arrays, plain Python values and the :class:`CadModel` /
:class:`Face` objects, whose OCCT handles stay private.
"""

from .model import CadModel, Face
from .occt import intersection_polylines as surface_intersection
from .read import CAD_SUFFIXES, IGES_SUFFIXES, STEP_SUFFIXES, load_cad, parse_component_spec

__all__ = ["CadModel", "Face", "load_cad", "parse_component_spec", "CAD_SUFFIXES", "STEP_SUFFIXES",
           "IGES_SUFFIXES", "surface_intersection"]
