"""The CAD stage: IGES/STEP read through OCCT, faces as exact NURBS, and the
solvers that work on the surfaces (point projection, points on two faces).

OCCT (through cadquery's OCP) is imported only inside this package; what
leaves it is numpy arrays, plain Python values and the :class:`CadModel` /
:class:`Face` objects, whose OCCT handles stay private.

Modules: :mod:`.read` (:func:`load_cad`), :mod:`.model` (:class:`CadModel`,
:class:`Face`), :mod:`.evaluate` (vectorised NURBS evaluation),
:mod:`.project` and :mod:`.pairs` (the solvers), :mod:`.iges` (the pure
Python IGES parser); the OCCT side: :mod:`.kernel` (geometry),
:mod:`.topology` (sewing, shared edges), :mod:`.step` and
:mod:`.iges_read` (the translators), :mod:`.isolate` (the forked read).
"""

from .kernel import surface_intersection
from .model import CadModel, Face
from .read import CAD_SUFFIXES, IGES_SUFFIXES, STEP_SUFFIXES, load_cad, parse_component_spec

__all__ = ["CadModel", "Face", "load_cad", "parse_component_spec", "surface_intersection", "CAD_SUFFIXES",
           "STEP_SUFFIXES", "IGES_SUFFIXES"]
