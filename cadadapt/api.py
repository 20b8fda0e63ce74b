"""The Python API of the contract: mesh, associate, adapt (grids in, grids out).

Grids are pyvista datasets carrying the association arrays as point data
(see :mod:`cadadapt.grid`); inside, the stages take the carrier they are
turned into once (:class:`cadadapt.grid.SurfaceGrid`). The command line
calls these functions and nothing else.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from .adaptation.result import Result
from .errors import UserInputError
from .progress import showing, stage
from .tolerances import DEFAULT_TOLERANCES, Tolerances

log = logging.getLogger(__name__)

__all__ = ["mesh", "associate", "adapt", "compare_methods", "comparison_table", "Result", "METHODS"]

#: The adaptation methods: the paper's NURBS method (section 2) and its RBF
#: method (section 3) with the fixed components put back on their CAD.
METHODS = ("nurbs", "rbf")


def mesh(cad, *, size: float | None = None, vertices: int | None = None, size_on=None,
         curvature: int | None = None, tolerances: Tolerances = DEFAULT_TOLERANCES, return_report: bool = False, progress: bool | None = None):
    """Surface grid of ``cad`` by gmsh, association included.

    By default every face is sized by its own extent (bounding-box diagonal
    / 30), so a wing in a far-field sphere is meshed at the wing's scale;
    every face keeps at least about 50 vertices, and faces below 50 are
    named in a warning. The vertex count is estimated first and a grid that
    would not fit in memory is refused (:class:`UserInputError`).

    Parameters
    ----------
    cad : CadModel
    size : float, optional
        Element size away from edges on every face (model units).
    vertices : int, optional
        Target vertex count instead of a size, spread by area.
    size_on : dict, optional
        Element size on named faces: ``{"wing": 0.02, "4,5,6": 0.01, 7: 0.005}``
        (a component name, a face list as text, a face index or a tuple of
        indices; sizes in model units).
    curvature : int, optional
        Elements per 2 pi of the faces' curvature: each face's size is at
        most 2 pi R / N over its most curved tenth, and a CAD edge its faces
        bend sharply across (a leading edge) is spaced at 2 pi R / N
        (:mod:`cadadapt.grid.curvature`). Default
        :data:`~cadadapt.grid.curvature.CURVATURE_ELEMENTS` (16) with the
        default sizes, off with ``size`` or ``vertices``; 0 turns it off.
    return_report : bool
        Also return the meshing statistics (sizes, counts, timings, worst
        distance to the CAD).
    progress : bool, optional
        Show gmsh's passes when they take more than 2 s (:mod:`cadadapt.progress`):
        True a bar, False nothing; default a bar on a terminal or in
        Jupyter, else lines of the ``cadadapt.progress`` logger.

    Returns
    -------
    pyvista.UnstructuredGrid, or (pyvista.UnstructuredGrid, dict)
        Triangles; the association's point data; cell data ``cad_cell_face``.
    """
    from .grid.mesh import mesh_surface

    with showing(progress):
        m = mesh_surface(cad, size=size, vertices=vertices, size_on=size_on, tolerances=tolerances,
                         **({} if curvature is None else {"curvature": int(curvature)}))
    grid = m.to_pyvista()
    return (grid, m.stats) if return_report else grid


def associate(grid, cad, *, tolerances: Tolerances = DEFAULT_TOLERANCES, seeds: str = "kdtree",
              refuse: bool = True, return_report: bool = False, progress: bool | None = None):
    """Find the face(s) and (u, v) of every vertex (point inversion).

    Parameters
    ----------
    grid : pyvista.DataSet
        Any surface grid of this CAD (its own association, if any, is
        replaced).
    cad : CadModel
    return_report : bool
        Also return the association report (counts, vertices on no face,
        worst distance, timings).
    progress : bool, optional
        As for :func:`mesh` (shown when the inversion takes more than 2 s).

    Returns
    -------
    pyvista.DataSet, or (pyvista.DataSet, dict)
        A copy of ``grid`` with the association arrays (and the report).

    Raises
    ------
    NotOnCadError
        Too many vertices are on no face (exit 2 on the command line).
    """
    from .adaptation.associate import invert_points
    from .grid import set_association

    with showing(progress), stage("associate", f"associating {grid.n_points:,} vertices with {cad.n_faces} faces"):
        inv = invert_points(cad, np.asarray(grid.points, dtype=float), tolerances=tolerances, seeds=seeds,
                            refuse=refuse)
    out = grid.copy()
    set_association(out, inv.association)
    return (out, inv.stats) if return_report else out


def _adapter_class(method: str):
    if method not in METHODS:
        raise UserInputError(f"method {method!r} is not available: choose one of {', '.join(METHODS)}")
    if method == "rbf":
        from .adaptation.rbf_method import RBFAdapter

        return RBFAdapter
    from .adaptation.nurbs import Adapter

    return Adapter


def adapt(grid, cad, deformations, method: str = "nurbs", *, tolerances: Tolerances = DEFAULT_TOLERANCES,
          adapter=None, raise_invalid: bool = False, reproject: bool = True, rbf_options=None,
          volume=None, volume_options=None, volume_name: str = "volume grid",
          progress: bool | None = None) -> Result:
    """Adapt ``grid`` to ``cad`` deformed by ``deformations``.

    Parameters
    ----------
    grid : pyvista.DataSet or SurfaceGrid
        Surface grid; associated first when it carries no association.
    cad : CadModel
        The undeformed CAD.
    deformations : list of Deformation
        From :func:`cadadapt.read_deformations` or
        :func:`cadadapt.deform.parse_deformations`.
    method : {"nurbs", "rbf"}
        ``"nurbs"``: re-find the intersection, smooth in parameter space,
        re-evaluate from (u, v) (eq. 4-10). ``"rbf"``: move the grid by the
        volume spline (eq. 11-17), then put it back on the CAD.
    adapter : Adapter or RBFAdapter, optional
        Reuse the set-up of an earlier call (``result.adapter``) for
        repeated deformations (optimisation loops); its grid is used.
    raise_invalid : bool
        Raise :class:`AdaptationInvalid` (exit 3) instead of returning an
        invalid result.
    reproject : bool
        RBF method: put the fixed components back on their CAD and re-solve
        the intersection (default); False reproduces the paper's plain RBF
        (the report then gives how far the fixed components moved off).
    rbf_options : RBFOptions, optional
        Kernel, greedy tolerance, centres of the RBF method.
    volume : pyvista.DataSet, optional
        A volume grid whose wall nodes are this surface grid's vertices
        (tets, pyramids, prisms, hexes; Plot3D blocks): moved with the
        adapted surface by a reduced RBF (both methods), returned as
        ``result.volume`` with ``report["volume"]``; inverted volume cells
        make the result invalid.
    volume_options : RBFOptions, optional
        RBF settings of the volume (default :data:`cadadapt.volume.VOLUME_RBF`).
    volume_name : str
        How messages name the volume grid (e.g. its file).
    progress : bool, optional
        As for :func:`mesh`: the association, the set-up, the RBF reduction
        and solve, the checks and the volume each show themselves when they
        take more than 2 s.

    Returns
    -------
    Result
    """
    with showing(progress):
        return _adapt(grid, cad, deformations, method, tolerances=tolerances, adapter=adapter,
                      raise_invalid=raise_invalid, reproject=reproject, rbf_options=rbf_options, volume=volume,
                      volume_options=volume_options, volume_name=volume_name)


def _adapt(grid, cad, deformations, method, *, tolerances, adapter, raise_invalid, reproject, rbf_options, volume,
           volume_options, volume_name) -> Result:
    cls = _adapter_class(method)
    t0 = time.perf_counter()
    timings = {"load_cad": cad.timings_s.get("total", 0.0)}
    if adapter is None or type(adapter) is not cls:
        kw = {"options": rbf_options if rbf_options is not None else _rbf_options()} if method == "rbf" else {}
        adapter = cls(cad, grid, tolerances=tolerances, **kw)
        timings["associate"] = adapter.setup.timings_s["associate"]
        timings["setup"] = time.perf_counter() - t0 - timings["associate"]
    else:
        timings.update(associate=0.0, setup=0.0)
    log.info("adapting %d vertices by the %s method", adapter.grid.n_vertices, method.upper())
    kw = {"reproject": reproject} if method == "rbf" else {}
    return adapter.adapt(deformations, volume=volume, volume_options=volume_options, volume_name=volume_name,
                         raise_invalid=raise_invalid, timings=timings, **kw)


def _rbf_options():
    from .adaptation.rbf import RBFOptions

    return RBFOptions()


def compare_methods(grid, cad, deformations, methods=METHODS, **kwargs) -> dict:
    """Adapt the same grid by several methods; ``{method: Result}``.

    Keyword arguments go to :func:`adapt`. The grid is associated once.
    """
    from .adaptation.setup import as_surface_grid

    surface, _ = as_surface_grid(grid, cad, kwargs.get("tolerances", DEFAULT_TOLERANCES))
    return {m: adapt(surface, cad, deformations, method=m, **kwargs) for m in methods}


#: (label, getter) rows of :func:`comparison_table`.
_ROWS = (
    ("valid", lambda r: str(r["valid"])),
    ("CAD deviation, moved component (L)", lambda r: f"{r['cad_deviation']['moved_max'] / r['model_size']:.1e}"),
    ("CAD deviation, fixed components (L)", lambda r: f"{r['cad_deviation']['fixed_max'] / r['model_size']:.1e}"),
    ("intersection residual P - Q (L)", lambda r: f"{r['intersection']['max_residual'] / r['model_size']:.1e}"),
    ("inverted cells", lambda r: str(r["quality"]["n_inverted"])),
    ("covered vertices", lambda r: str(r["n_covered"])),
    ("min angle before -> after (deg)",
     lambda r: f"{r['quality']['before']['min_angle_deg']:.2f} -> {r['quality']['after']['min_angle_deg']:.2f}"),
    ("1st percentile min angle (deg)",
     lambda r: f"{r['quality']['before']['p01_min_angle_deg']:.2f} -> {r['quality']['after']['p01_min_angle_deg']:.2f}"),
    ("adaptation time (s)", lambda r: f"{r['timings_s']['total'] - r['timings_s'].get('load_cad', 0.0):.2f}"),
)


def comparison_table(reports: dict) -> list[list[str]]:
    """The reports of several methods side by side.

    Parameters
    ----------
    reports : dict
        ``{label: report}`` (e.g. ``{"NURBS": r1, "RBF": r2}``).

    Returns
    -------
    list of rows, the first the header: ``[field, label1, label2, ...]``.
    """
    rows = [["", *reports]]
    for name, get in _ROWS:
        rows.append([name, *(get(r) for r in reports.values())])
    return rows
