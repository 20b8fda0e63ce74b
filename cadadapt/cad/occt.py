"""Transitional: the two names :mod:`cadadapt.adaptation` still calls here.

The former single door to OCCT is split by concern into :mod:`.kernel`,
:mod:`.topology`, :mod:`.step`, :mod:`.iges_read` and :mod:`.isolate`. The
adaptation's fallbacks move to the public :func:`cadadapt.cad.surface_intersection`
and :meth:`cadadapt.cad.Face.project_occt`; delete this module once they have.
"""

from .kernel import occt_project
from .kernel import surface_intersection as intersection_polylines

__all__ = ["intersection_polylines", "occt_project"]
