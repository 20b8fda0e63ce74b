"""cadadapt: adapt CFD grids to CAD deformations at moving intersections.

The public API (see ``CONTRACT.md``)::

    import cadadapt as ca
    cad = ca.load_cad("wing_body.step")
    S, Su, Sv = cad.faces[4].evaluate(uv, order=1)
    grid = ca.mesh(cad, vertices=56000)          # or ca.load_grid("surface.vtu")
    grid = ca.associate(grid, cad)               # when the grid has no association
    res = ca.adapt(grid, cad, ca.read_deformations("bump.toml"), method="nurbs")   # or "rbf"
    res.grid, res.cad, res.report
    runs = ca.sweep("surface.vtu", "wing_body.step", ["a.toml", "b.toml"], out="study")   # on Dask
    both = ca.compare_methods(grid, cad, deformations)   # {"nurbs": Result, "rbf": Result}

Importing cadadapt is light: OCCT loads with the first CAD read, pyvista only
for pictures.
"""

from __future__ import annotations

from .errors import (AdaptationInvalid, CadadaptError, CadReadError, ComponentError, FieldNotFound,
                     GridReadError, InputFileNotFound, UserInputError)
from .tolerances import DEFAULT_TOLERANCES, Tolerances

__version__ = "0.1.0"

__all__ = [
    "load_cad", "CadModel", "Face", "Tolerances", "DEFAULT_TOLERANCES",
    "load_grid", "save_grid", "mesh", "associate", "adapt", "Result", "read_deformations", "Adapter",
    "RBFAdapter", "RBFOptions", "compare_methods", "comparison_table", "sweep", "Sweep",
    "design_vector", "design_names", "with_design",
    "CadadaptError", "UserInputError", "InputFileNotFound", "CadReadError", "FieldNotFound",
    "ComponentError", "GridReadError", "AdaptationInvalid",
]

_LAZY = {"load_cad": "cad", "CadModel": "cad", "Face": "cad",
         "load_grid": "grid", "save_grid": "grid",
         "mesh": "api", "associate": "api", "adapt": "api", "Result": "api",
         "compare_methods": "api", "comparison_table": "api",
         "read_deformations": "adaptation.deform", "Adapter": "adaptation.nurbs",
         "RBFAdapter": "adaptation.rbf_method", "RBFOptions": "adaptation.rbf",
         "design_vector": "adaptation.design", "design_names": "adaptation.design",
         "with_design": "adaptation.design", "sweep": "sweep", "Sweep": "sweep"}


#: Modules reachable as attributes (``ca.viz.render_grid``, ``ca.deform.format_deformations``),
#: imported on first use; the stages' modules by their short names.
_SUBMODULES = {"api": "api", "cad": "cad", "grid": "grid", "adaptation": "adaptation", "viz": "viz", "demo": "demo",
               "deform": "adaptation.deform", "rbf": "adaptation.rbf", "volume": "adaptation.volume",
               "progress": "progress"}


def __getattr__(name):
    # OCCT is heavy to load: the CAD layer is imported on first use.
    if name in _SUBMODULES:
        import importlib

        return importlib.import_module(f".{_SUBMODULES[name]}", __name__)
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'cadadapt' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY) | set(_SUBMODULES))
