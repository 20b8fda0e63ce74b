"""The Python API of the contract: mesh, associate, adapt (grids in, grids out).

Grids are pyvista datasets carrying the four association arrays as point
data (see :mod:`cadadapt.grid`); the stages below them work on plain arrays.
The command line calls these functions and nothing else.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from .errors import AdaptationInvalid, UserInputError
from .tolerances import DEFAULT_TOLERANCES, Tolerances

log = logging.getLogger(__name__)

__all__ = ["mesh", "associate", "adapt", "compare_methods", "comparison_table", "Result", "METHODS"]

#: The adaptation methods: the paper's NURBS method (section 2) and its RBF
#: method (section 3) with the fixed components put back on their CAD.
METHODS = ("nurbs", "rbf")


def mesh(cad, *, size: float | None = None, vertices: int | None = None,
         tolerances: Tolerances = DEFAULT_TOLERANCES):
    """Surface grid of ``cad`` by gmsh, association included.

    Returns
    -------
    pyvista.UnstructuredGrid
        Triangles; point data ``cad_face``, ``cad_uv``, ``cad_face2``,
        ``cad_uv2``; cell data ``cad_cell_face``; the meshing statistics in
        ``grid._cadadapt_stats``.
    """
    from .grid.mesh import mesh_surface

    m = mesh_surface(cad, size=size, vertices=vertices, tolerances=tolerances)
    grid = m.to_pyvista()
    # A private attribute (pyvista allows those): the meshing statistics,
    # not carried by copies or files.
    grid._cadadapt_stats = m.stats
    return grid


def _points_and_cells(grid):
    from .grid import surface_triangles

    points, cells = surface_triangles(grid)
    return np.asarray(points, dtype=float), np.asarray(cells, dtype=np.int64)


def associate(grid, cad, *, tolerances: Tolerances = DEFAULT_TOLERANCES, seeds: str = "kdtree",
              refuse: bool = True, return_report: bool = False):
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

    Returns
    -------
    pyvista.DataSet, or (pyvista.DataSet, dict)
        A copy of ``grid`` with the four association arrays (and the report).

    Raises
    ------
    NotOnCadError
        Too many vertices are on no face (exit 2 on the command line).
    """
    from .grid import Association, set_association
    from .adaptation.associate import invert_points

    inv = invert_points(cad, np.asarray(grid.points, dtype=float), tolerances=tolerances, seeds=seeds,
                        refuse=refuse)
    out = grid.copy()
    set_association(out, Association(inv.cad_face, inv.cad_uv, inv.cad_face2, inv.cad_uv2))
    return (out, inv.stats) if return_report else out


@dataclass
class Result:
    """What :func:`adapt` returns.

    Attributes
    ----------
    grid : pyvista.DataSet
        The adapted grid: same topology, new points, updated association,
        and two more point arrays: ``displacement`` (N, 3), the motion of
        every vertex, and ``cad_distance`` (N,), its distance to its
        deformed face(s) by projection (model units).
    cad : CadModel
        The deformed CAD.
    report : dict
        The contract's report.
    before : pyvista.DataSet
        The grid it started from.
    volume : pyvista.UnstructuredGrid or None
        The volume grid moved with the surface, when one was given.
    """

    grid: object
    cad: object
    report: dict
    before: object = field(repr=False, default=None)
    volume: object = field(repr=False, default=None)

    @property
    def valid(self) -> bool:
        return bool(self.report["valid"])

    def plot(self, path=None, **kwargs):
        """Before/after pictures of the grid (pyvista); see :mod:`cadadapt.viz`."""
        from .viz import render_before_after

        return render_before_after(self.before, self.grid, path=path, **kwargs)


def adapt(grid, cad, deformations, method: str = "nurbs", *, tolerances: Tolerances = DEFAULT_TOLERANCES,
          adapter=None, raise_invalid: bool = False, reproject: bool = True, rbf_options=None,
          volume=None, volume_options=None, volume_name: str = "volume grid") -> Result:
    """Adapt ``grid`` to ``cad`` deformed by ``deformations``.

    Parameters
    ----------
    grid : pyvista.DataSet
        Surface grid; associated first when it carries no association.
    cad : CadModel
        The undeformed CAD.
    deformations : list of Deformation
        From :func:`cadadapt.read_deformations` or
        :func:`cadadapt.deform.parse_deformations`.
    method : {"nurbs", "rbf"}
        ``"nurbs"``: re-evaluate from (u, v), re-find the intersection,
        smooth in parameter space (eq. 4-10). ``"rbf"``: move the grid by
        the volume spline (eq. 11-17), then put it back on the CAD.
    adapter : Adapter or RBFAdapter, optional
        Reuse the set-up of an earlier call (``result.adapter``) for
        repeated deformations (optimisation loops).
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

    Returns
    -------
    Result
    """
    from .adaptation.nurbs import Adapter
    from .grid import Association, association, set_association

    from .adaptation.rbf import RBFOptions
    from .adaptation.rbf_method import RBFAdapter

    if method not in METHODS:
        raise UserInputError(f"method {method!r} is not available: choose one of {', '.join(METHODS)}")
    options = rbf_options if rbf_options is not None else RBFOptions()
    t0 = time.perf_counter()
    timings = {"load_cad": cad.timings_s.get("total", 0.0)}
    assoc = association(grid)
    if assoc is None or np.any(assoc.cad_face < 0):
        t1 = time.perf_counter()
        grid = associate(grid, cad, tolerances=tolerances)
        assoc = association(grid)
        timings["associate"] = time.perf_counter() - t1
    else:
        timings["associate"] = 0.0
    cls = RBFAdapter if method == "rbf" else Adapter
    if adapter is None or type(adapter) is not cls:
        points, cells = _points_and_cells(grid)
        kw = {"options": options} if method == "rbf" else {}
        adapter = cls(cad, points, cells, assoc.cad_face, assoc.cad_uv, assoc.cad_face2, assoc.cad_uv2,
                      tolerances=tolerances, **kw)
    log.info("adapting %d vertices by the %s method", len(adapter.points0), method.upper())
    res = adapter.adapt(deformations, reproject=reproject) if method == "rbf" else adapter.adapt(deformations)
    out = grid.copy()
    points0 = np.array(grid.points, dtype=float)
    out.points = res.points
    set_association(out, Association(res.cad_face, res.cad_uv, res.cad_face2, res.cad_uv2))
    out.point_data["displacement"] = res.points - points0
    if res.cad_distance is not None:
        out.point_data["cad_distance"] = res.cad_distance
    report = res.report
    t = report.pop("timings_s", {})
    timings.update(deform=t.get("deform", 0.0), intersection=t.get("intersection", 0.0),
                   smooth=t.get("smooth", 0.0) + t.get("evaluate", 0.0) + t.get("reproject", 0.0),
                   check=t.get("check", 0.0), rbf=t.get("rbf", 0.0), volume=0.0)
    moved_volume = None
    if volume is not None:
        from .adaptation.volume import propagate

        t5 = time.perf_counter()
        log.info("moving the volume grid (%d nodes) with the surface", volume.n_points)
        moved_volume, report["volume"] = propagate(volume, points0, res.points, model_size=cad.size,
                                                   options=volume_options, tolerances=tolerances,
                                                   name=volume_name)
        timings["volume"] = time.perf_counter() - t5
        if report["volume"]["n_inverted"]:
            report["reasons"].append(f"{report['volume']['n_inverted']} inverted volume cells")
            report["valid"] = False
    timings["total"] = time.perf_counter() - t0 + timings["load_cad"]
    report["timings_s"] = timings
    result = Result(out, res.cad, report, before=grid, volume=moved_volume)
    result.adapter = adapter
    if raise_invalid and not result.valid:
        raise AdaptationInvalid("; ".join(report["reasons"]), report)
    return result


def compare_methods(grid, cad, deformations, methods=METHODS, **kwargs) -> dict:
    """Adapt the same grid by several methods; ``{method: Result}``.

    Keyword arguments go to :func:`adapt`. The grid is associated once.
    """
    from .grid import association

    assoc = association(grid)
    if assoc is None or np.any(assoc.cad_face < 0):
        grid = associate(grid, cad, tolerances=kwargs.get("tolerances", DEFAULT_TOLERANCES))
    return {m: adapt(grid, cad, deformations, method=m, **kwargs) for m in methods}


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
