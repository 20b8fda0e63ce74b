"""Pictures of grids (pyvista, imported lazily so ``import cadadapt`` stays light).

Off-screen by default when there is no display, so the same calls work in
Jupyter (pyvista's notebook backends), in scripts and in CI.

Every function takes an optional ``path``: with it the picture is written
there as a PNG (atomically: a temporary file, then a rename) and the path is
returned; without it the pyvista ``Plotter`` is returned, unshown, or for
:func:`quality_histograms` the matplotlib ``Figure``.

In Jupyter, call without a path and show what comes back; pyvista's notebook
backend decides how (``"trame"``: interactive, needs ``pyvista[jupyter]``;
``"html"``: interactive, a self-contained page; ``"static"``: a PNG)::

    import pyvista as pv
    from cadadapt import viz
    pv.set_jupyter_backend("static")          # once per notebook
    viz.compare_fields([res_nurbs.grid, res_rbf.grid], "cad_distance",
                       labels=["NURBS", "RBF"], log_scale=True).show()
    viz.render_before_after(res.before, res.grid).show(jupyter_backend="html")
    fig = viz.quality_histograms([res.before, res.grid], labels=["before", "after"])
    fig                     # a matplotlib Figure: drawn inline under %matplotlib inline

:func:`is_blank` tells whether a written PNG is (nearly) a single colour.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from .files import atomic_path
from .errors import FieldNotFound, UserInputError

log = logging.getLogger(__name__)

__all__ = ["render_grid", "render_before_after", "parametric_before_after", "render_field",
           "compare_fields", "quality_histograms", "is_blank", "FieldNotFound"]


def _pyvista():
    headless = not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY")
    if headless:
        # Straight to EGL: VTK would try X first and print "bad X server
        # connection" on stderr before falling back.
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    if headless:
        pv.OFF_SCREEN = True
    return pv


def _as_pyvista(grid):
    from .grid.carrier import SurfaceGrid

    return grid.to_pyvista() if isinstance(grid, SurfaceGrid) else grid


def _save(plotter, path):
    """The plotter itself without a path (interactive use); else its
    screenshot written atomically to ``path``."""
    if path is None:
        return plotter
    path = Path(path)
    with atomic_path(path) as tmp:
        plotter.screenshot(str(tmp))
    plotter.close()
    log.info("wrote %s", path)
    return path


def _save_figure(fig, path, dpi: int):
    """A matplotlib figure written atomically to ``path`` as a PNG."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    log.info("wrote %s", path)
    return path


def _aim(plotter, focus, view, length, zoom):
    """Look at ``focus`` from ``view = (direction, up)`` at ``length``."""
    center = np.asarray(focus, dtype=float)
    direction, up = view
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    plotter.camera.focal_point = center
    plotter.camera.position = center + direction * length
    plotter.camera.up = up
    plotter.reset_camera_clipping_range()
    plotter.camera.zoom(zoom)


def render_grid(grid, path=None, *, scalars: str | None = "cad_face", focus=None, zoom: float = 1.0,
                view: tuple | None = None, window_size=(1400, 900), title: str | None = None):
    """Render a surface grid with its edges, coloured by a point array.

    Parameters
    ----------
    grid : pyvista.DataSet or SurfaceMesh
    path : path, optional
        PNG to write (atomically); without it the plotter is returned for
        interactive use (e.g. in Jupyter).
    scalars : str or None
        Point array to colour by (``cad_face`` by default, drawn from the
        cell array ``cad_cell_face`` when the grid has one, so each triangle
        shows its face without blending).
    focus : (3,) float, optional
        Point to look at; the camera keeps its direction.
    zoom : float
        Camera zoom.
    view : ((3,) float, (3,) float), optional
        Camera direction (from focus to camera) and view-up vector.
    """
    pv = _pyvista()
    mesh = _as_pyvista(grid)
    plotter = pv.Plotter(off_screen=path is not None or pv.OFF_SCREEN, window_size=list(window_size))
    plotter.set_background("white")
    kwargs = {}
    if scalars == "cad_face" and "cad_cell_face" in mesh.cell_data:
        # Each triangle in its face's colour, without blending across seams.
        kwargs = dict(scalars="cad_cell_face", preference="cell", cmap="tab20", show_scalar_bar=False,
                      categories=True)
    elif scalars is not None and scalars in mesh.point_data:
        kwargs = dict(scalars=scalars, preference="point", cmap="tab20", show_scalar_bar=False,
                      categories=np.issubdtype(mesh.point_data[scalars].dtype, np.integer))
    plotter.add_mesh(mesh, show_edges=True, edge_color="#303030", line_width=0.5, **kwargs)
    if title:
        plotter.add_text(title, font_size=12, color="black")
    _aim(plotter, focus if focus is not None else mesh.center, view or ((0.6, -1.0, 0.8), (0, 0, 1)),
         mesh.length, zoom)
    return _save(plotter, path)


def render_before_after(before, after, path=None, *, focus=None, zoom: float = 3.0, view=None,
                        window_size=None):
    """Side-by-side pictures of a grid before and after adaptation(s).

    Parameters
    ----------
    before : pyvista.DataSet
        The grid before (the paper's figure 3).
    after : pyvista.DataSet or dict
        The same grid (same topology) after; a dict ``{label: grid}`` gives
        one panel per adapted grid (e.g. NURBS and RBF: figures 4 and 6).
    path : path, optional
        PNG to write; without it the plotter is returned.
    focus : (3,) float, optional
        Point to look at (default: the centre of the moved vertices).
    """
    pv = _pyvista()
    b = _as_pyvista(before)
    afters = {k: _as_pyvista(g) for k, g in after.items()} if isinstance(after, dict) else {"after": _as_pyvista(after)}
    panels = {"before": b, **afters}
    if focus is None:
        moved = np.max([np.linalg.norm(np.asarray(a.points) - np.asarray(b.points), axis=1)
                        for a in afters.values()], axis=0)
        sel = moved > 0.01 * moved.max() if moved.max() > 0 else np.ones(len(moved), bool)
        focus = np.asarray(b.points)[sel].mean(axis=0)
    size = list(window_size) if window_size else [800 * len(panels), 700]
    plotter = pv.Plotter(shape=(1, len(panels)), off_screen=path is not None or pv.OFF_SCREEN, window_size=size)
    for k, (title, mesh) in enumerate(panels.items()):
        plotter.subplot(0, k)
        plotter.set_background("white")
        kwargs = {}
        if "cad_cell_face" in mesh.cell_data:
            kwargs = dict(scalars="cad_cell_face", preference="cell", cmap="tab20", show_scalar_bar=False, categories=True)
        plotter.add_mesh(mesh, show_edges=True, edge_color="#303030", line_width=0.5, **kwargs)
        plotter.add_text(title, font_size=12, color="black")
        _aim(plotter, focus, view or ((-0.3, 0.8, 1.0), (0, 0, 1)), b.length, zoom)
    return _save(plotter, path)


def parametric_before_after(face: int, triangles, uv_before, uv_after, face_of_vertex, path, *,
                            face2_of_vertex=None, uv2_before=None, uv2_after=None, title=None):
    """The grid of one face in its own (u, v), before and after (the paper's
    figure 5), as a PNG drawn with matplotlib (no display needed).

    Parameters
    ----------
    face : int
    triangles : (M, 3) int
    uv_before, uv_after : (N, 2) float
        First (u, v) pairs; ``uv2_*`` the second pairs for vertices whose
        second face is ``face``.
    face_of_vertex, face2_of_vertex : (N,) int
    path : path
    """
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure    # not pyplot: the user's backend is left alone

    tri = np.asarray(triangles)
    f1 = np.asarray(face_of_vertex)
    f2 = np.full_like(f1, -1) if face2_of_vertex is None else np.asarray(face2_of_vertex)
    on = (f1 == face) | (f2 == face)
    cells = tri[np.all(on[tri], axis=1)]

    def uv_on(uv1, uv2):
        out = np.array(uv1, dtype=float, copy=True)
        if uv2 is not None:
            sel = (f1 != face) & (f2 == face)
            out[sel] = np.asarray(uv2)[sel]
        return out

    fig = Figure(figsize=(13, 5.5))
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    for ax, uv, name in ((axes[0], uv_on(uv_before, uv2_before), "baseline"),
                         (axes[1], uv_on(uv_after, uv2_after), "adapted")):
        seg = np.concatenate([uv[cells[:, [0, 1]]], uv[cells[:, [1, 2]]], uv[cells[:, [2, 0]]]])
        ax.add_collection(LineCollection(seg, linewidths=0.3, colors="#1f3b73"))
        both = on & (f2 >= 0)
        ax.plot(uv[both, 0], uv[both, 1], ".", ms=2.0, color="#d62728")
        ax.set_title(f"face {face}: {name}")
        ax.set_xlabel("u")
        ax.autoscale()
    axes[0].set_ylabel("v")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save_figure(fig, path, 130)


# ----------------------------------------------------------------------------
# Fields on grids: displacement, distance to the CAD, ...
# ----------------------------------------------------------------------------

def _field_values(mesh, field, where: str = "the grid"):
    """The array ``field`` of ``mesh`` as one float per point (or per cell).

    Returns
    -------
    values : (N,) float
        The array itself, or the magnitude of each row of an (N, k) array.
    preference : {"point", "cell"}
    name : str
        ``field``, or ``field magnitude`` for a magnitude.
    """
    if not isinstance(field, str):
        raise UserInputError(f"field must be the name of a point array, not {type(field).__name__}")
    if field in mesh.point_data:
        arr, preference = mesh.point_data[field], "point"
    elif field in mesh.cell_data:
        arr, preference = mesh.cell_data[field], "cell"
    else:
        names = list(mesh.point_data) + [n for n in mesh.cell_data if n not in mesh.point_data]
        raise FieldNotFound(field, names, where)
    arr = np.asarray(arr)
    if arr.dtype.kind not in "biuf":
        raise UserInputError(f"field {field!r} of {where} is not numeric (dtype {arr.dtype})")
    arr = arr.astype(float)
    if arr.ndim == 2 and arr.shape[1] > 1:
        # (VTK's text renderer mangles "|x|": spelt out)
        return np.linalg.norm(arr, axis=1), preference, f"{field} magnitude"
    if arr.ndim == 2:
        arr = arr[:, 0]
    if arr.ndim != 1:
        raise UserInputError(f"field {field!r} of {where} has shape {arr.shape}: expected (N,) or (N, k)")
    return arr, preference, field


def _color_range(values, log_scale: bool, clim, floor):
    """One colour range over several arrays: ``(lo, hi)``, and the arrays
    clamped to ``lo`` when the scale is logarithmic (zeros have no log)."""
    if clim is not None:
        try:
            lo, hi = (float(c) for c in clim)
        except (TypeError, ValueError):
            raise UserInputError(f"clim must be two numbers (low, high), not {clim!r}") from None
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise UserInputError(f"clim must be two finite numbers with low < high, not {clim!r}")
        if log_scale and lo <= 0:
            raise UserInputError(f"clim {clim!r}: a log scale needs a positive lower bound")
    finite = np.concatenate([v[np.isfinite(v)] for v in values])
    if log_scale:
        if floor is not None and not float(floor) > 0:
            raise UserInputError(f"floor must be positive, not {floor!r}")
        positive = finite[finite > 0]
        if clim is None:
            lo = float(floor) if floor is not None else (float(positive.min()) if len(positive) else 1e-16)
            hi = float(positive.max()) if len(positive) else lo
            lo = min(lo, hi)
            if hi <= lo:
                hi = 10.0 * lo
        below = float(floor) if floor is not None else lo
        # NaN stays NaN (drawn in the NaN colour); zeros and negatives sit at the floor.
        values = [np.where(v < below, below, v) for v in values]
    elif clim is None:
        lo, hi = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 1.0)
        if hi <= lo:
            hi = lo + (abs(lo) if lo else 1.0)
    return (lo, hi), values


def _add_field(plotter, mesh, name, values, preference, clim, log_scale, cmap, show_edges, show_scalar_bar):
    """Add ``mesh`` coloured by ``values`` (a shallow copy carries them: the
    caller's grid gains no array)."""
    shown = mesh.copy(deep=False)
    if preference == "point":
        shown.point_data[name] = values
    else:
        shown.cell_data[name] = values
    # Vertical, at the right, on a white ground: readable over a dark mesh.
    bar = dict(title=name, color="black", n_labels=5, fmt="%.1e" if log_scale else "%.3g",
               title_font_size=16, label_font_size=14, vertical=True, position_x=0.84, position_y=0.12,
               width=0.08, height=0.76, background_color="white", fill=True)
    return plotter.add_mesh(shown, scalars=name, preference=preference, cmap=cmap or "viridis", clim=list(clim),
                            log_scale=log_scale, show_edges=show_edges, edge_color="#404040", line_width=0.3,
                            nan_color="#bbbbbb", show_scalar_bar=show_scalar_bar, scalar_bar_args=bar)


def _range_text(name, raw):
    finite = raw[np.isfinite(raw)]
    if not len(finite):
        return f"{name}: no finite value"
    return f"{name}: min {finite.min():.3g}, max {finite.max():.3g}"


def render_field(grid, field: str, path=None, *, focus=None, zoom: float = 1.0, view: tuple | None = None,
                 log_scale: bool = False, clim=None, cmap: str | None = None, title: str | None = None,
                 window_size=(1400, 900), floor: float | None = None, show_edges: bool = True):
    """Render a surface grid coloured by one of its arrays, with a scalar bar.

    Parameters
    ----------
    grid : pyvista.DataSet or SurfaceMesh
    field : str
        A point array (a cell array is accepted too): an (N,) array is drawn
        as it is, an (N, k) array by the magnitude of each row, e.g.
        ``displacement`` (N, 3), adapted minus original point, or
        ``cad_distance`` (N,), each vertex's distance to its CAD face.
    path : path, optional
        PNG to write (atomically); without it the plotter is returned, unshown.
    focus : (3,) float, optional
        Point to look at (default: the grid's centre).
    zoom : float
        Camera zoom.
    view : ((3,) float, (3,) float), optional
        Camera direction (from focus to camera) and view-up vector.
    log_scale : bool
        Logarithmic colours (the useful scale for ``cad_distance``, whose
        values span 1e-16 to 1e-3); values at or below zero are drawn at
        ``floor``.
    clim : (float, float), optional
        Colour range (default: the field's range; with ``log_scale``, its
        positive range).
    cmap : str, optional
        Matplotlib colour map name (default ``viridis``).
    title : str, optional
        Text in the upper left corner.
    window_size : (int, int)
        Picture size in pixels.
    floor : float, optional
        With ``log_scale``: values below it are drawn at it (default: the
        lower end of the colour range, i.e. the smallest positive value).
    show_edges : bool
        Draw the cell edges.

    Returns
    -------
    pathlib.Path or pyvista.Plotter
        ``path``, or the plotter when there is no path.

    Raises
    ------
    FieldNotFound
        ``field`` is not an array of the grid (names it and what there is).
    """
    pv = _pyvista()
    mesh = _as_pyvista(grid)
    raw, preference, name = _field_values(mesh, field)
    clim, (values,) = _color_range([raw], log_scale, clim, floor)
    plotter = pv.Plotter(off_screen=path is not None or pv.OFF_SCREEN, window_size=list(window_size))
    plotter.set_background("white")
    _add_field(plotter, mesh, name, values, preference, clim, log_scale, cmap, show_edges, True)
    if title:
        plotter.add_text(title, position="upper_left", font_size=12, color="black")
    plotter.add_text(_range_text(name, raw), position="lower_left", font_size=9, color="black")
    _aim(plotter, focus if focus is not None else mesh.center, view or ((0.6, -1.0, 0.8), (0, 0, 1)),
         mesh.length, zoom)
    log.debug("render_field %s: colour range %.3g..%.3g%s", name, clim[0], clim[1], " (log)" if log_scale else "")
    return _save(plotter, path)


def _is_one_grid(obj) -> bool:
    from .grid.carrier import SurfaceGrid

    return isinstance(obj, SurfaceGrid) or isinstance(obj, _pyvista().DataSet)


def _labelled(grids, labels, what: str = "grid"):
    """``(labels, grids)`` from a sequence (labels default ``grid 0``, ...) or
    a mapping label -> grid."""
    if isinstance(grids, dict):
        if labels is None:
            labels = list(grids)
        grids = list(grids.values())
    elif _is_one_grid(grids):
        grids = [grids]
    else:
        grids = list(grids)
    if not grids:
        raise UserInputError(f"no {what} given")
    labels = [f"{what} {k}" for k in range(len(grids))] if labels is None else [str(s) for s in labels]
    if len(labels) != len(grids):
        raise UserInputError(f"{len(labels)} labels for {len(grids)} {what}s")
    return labels, [_as_pyvista(g) for g in grids]


def compare_fields(grids, field: str, path=None, *, labels=None, focus=None, zoom: float = 1.0,
                   view: tuple | None = None, log_scale: bool = False, clim=None, cmap: str | None = None,
                   title: str | None = None, window_size=None, floor: float | None = None,
                   show_edges: bool = True):
    """The same field on several grids, side by side, in one colour range.

    Subplots ``shape=(1, n)`` with linked cameras; the colour range is the
    union of the grids' ranges (or ``clim``), so colours compare across
    pictures; one scalar bar, in the last subplot.

    Parameters
    ----------
    grids : sequence of pyvista.DataSet, or dict label -> pyvista.DataSet
        E.g. the NURBS and the RBF adapted grids; topologies may differ.
    field : str
        Point array present on every grid (see :func:`render_field`).
    path : path, optional
        PNG to write; without it the plotter is returned, unshown.
    labels : sequence of str, optional
        Subplot titles (e.g. ``["NURBS", "RBF"]``; default the dict's keys,
        else ``grid 0``, ``grid 1``, ...).
    focus : (3,) float, optional
        Point to look at (default: the first grid's centre).
    zoom, view, log_scale, clim, cmap, floor, show_edges
        As for :func:`render_field`.
    title : str, optional
        Text along the top of the first subplot.
    window_size : (int, int), optional
        Default ``(800 * n, 700)``.

    Returns
    -------
    pathlib.Path or pyvista.Plotter
        ``path``, or the plotter when there is no path.

    Raises
    ------
    FieldNotFound
        A grid lacks ``field`` (the message names the field and the grid).
    """
    pv = _pyvista()
    labels, meshes = _labelled(grids, labels)
    fields = [_field_values(m, field, where=f"grid {k} ({lab})") for k, (m, lab) in enumerate(zip(meshes, labels))]
    clim, values = _color_range([f[0] for f in fields], log_scale, clim, floor)
    n = len(meshes)
    size = list(window_size) if window_size is not None else [800 * n, 700]
    plotter = pv.Plotter(shape=(1, n), off_screen=path is not None or pv.OFF_SCREEN, window_size=size)
    for k, (mesh, lab, (raw, preference, name), vals) in enumerate(zip(meshes, labels, fields, values)):
        plotter.subplot(0, k)
        plotter.set_background("white")
        _add_field(plotter, mesh, name, vals, preference, clim, log_scale, cmap, show_edges, k == n - 1)
        plotter.add_text(lab, position="upper_left", font_size=12, color="black")
        plotter.add_text(_range_text(name, raw), position="lower_left", font_size=9, color="black")
        if title and k == 0:
            plotter.add_text(title, position="upper_edge", font_size=11, color="black")
    plotter.link_views()
    plotter.subplot(0, 0)
    _aim(plotter, focus if focus is not None else meshes[0].center, view or ((0.6, -1.0, 0.8), (0, 0, 1)),
         max(m.length for m in meshes), zoom)
    for renderer in plotter.renderers:
        renderer.reset_camera_clipping_range()
    log.debug("compare_fields %s on %d grids: shared colour range %.3g..%.3g", field, n, *clim)
    return _save(plotter, path)


# ----------------------------------------------------------------------------
# Cell quality
# ----------------------------------------------------------------------------

_MEASURE_LABELS = {"min_angle": "minimum angle (deg)", "max_angle": "maximum angle (deg)",
                   "scaled_jacobian": "scaled Jacobian"}


def _cell_quality(mesh, measure: str) -> np.ndarray:
    from .grid.cells import cell_measures

    _pyvista()
    try:
        v = cell_measures(mesh, [measure], null_value=np.nan)[measure]
    except (ValueError, KeyError, TypeError) as exc:
        raise UserInputError(f"cell quality measure {measure!r}: {exc}") from None
    return v[np.isfinite(v)]


def quality_histograms(grids, path=None, *, labels=None, measure: str = "min_angle", bins=60,
                       title: str | None = None, log_counts: bool = False, figsize=(8.0, 4.5), dpi: int = 130):
    """Overlaid step histograms of a per-cell quality of several grids.

    VTK's measure (through pyvista's ``cell_quality``) of every cell of each
    grid, e.g. before / after NURBS / after RBF, on shared bins; each grid's
    worst value is in the legend and marked by a dashed line. Drawn with a
    bare matplotlib ``Figure`` (Agg), so the user's pyplot backend is left
    alone.

    Parameters
    ----------
    grids : sequence of pyvista.DataSet, or dict label -> pyvista.DataSet
    path : path, optional
        PNG to write (atomically); without it the Figure is returned.
    labels : sequence of str, optional
        Legend entries (default the dict's keys, else ``grid 0``, ...).
    measure : str
        ``"min_angle"`` (degrees), ``"scaled_jacobian"`` or any other
        measure pyvista's ``cell_quality`` knows.
    bins : int or (B + 1,) float
        Number of bins over the pooled range, or the bin edges.
    title : str, optional
    log_counts : bool
        Logarithmic count axis (shows the few worst cells).
    figsize : (float, float)
        Inches.
    dpi : int
        Resolution of the PNG.

    Returns
    -------
    pathlib.Path or matplotlib.figure.Figure
        ``path``, or the Figure when there is no path (one step histogram,
        a ``Polygon`` patch, per grid in ``fig.axes[0].patches``).
    """
    from matplotlib.figure import Figure

    labels, meshes = _labelled(grids, labels)
    values = [_cell_quality(m, measure) for m in meshes]
    for lab, v in zip(labels, values):
        if not len(v):
            raise UserInputError(f"{lab}: no cell has a {measure!r} value")
    edges = np.histogram_bin_edges(np.concatenate(values), bins=bins) if np.ndim(bins) == 0 \
        else np.asarray(bins, dtype=float)
    unit = "°" if measure.endswith("_angle") else ""
    fig = Figure(figsize=figsize, layout="constrained")
    ax = fig.add_subplot()
    for k, (lab, v) in enumerate(zip(labels, values)):
        color = f"C{k % 10}"
        ax.hist(v, bins=edges, histtype="step", linewidth=1.4, color=color, log=log_counts,
                label=f"{lab}: min {v.min():.3g}{unit} ({len(v):,} cells)")
        ax.axvline(v.min(), color=color, linestyle="--", linewidth=0.8)
    ax.set_xlabel(_MEASURE_LABELS.get(measure, measure))
    ax.set_ylabel("cells")
    ax.legend(loc="best", fontsize=9)
    if title:
        ax.set_title(title)
    if path is None:
        return fig
    return _save_figure(fig, path, dpi)


# ----------------------------------------------------------------------------
# Checking pictures
# ----------------------------------------------------------------------------

def is_blank(png_path, *, tol: int = 8, min_fraction: float = 2e-3) -> bool:
    """Whether a picture is (nearly) a single colour.

    The dominant colour is found; a pixel differs from it when one channel
    (RGB, and alpha when present) is more than ``tol`` levels of 255 away.
    The picture is blank when fewer than ``min_fraction`` of its pixels
    differ: an empty background, or one with only a line of text (a scalar
    bar alone is, at default settings, not blank).

    Parameters
    ----------
    png_path : path
        A PNG (any image matplotlib reads).
    tol : int
        Per-channel tolerance, in levels of 0-255.
    min_fraction : float
        Fraction of differing pixels below which the picture is blank.

    Returns
    -------
    bool
    """
    from matplotlib.image import imread

    from .files import check_input_file

    path = Path(png_path)
    check_input_file(path)
    img = np.asarray(imread(str(path)))
    if img.dtype.kind == "f":
        img = np.rint(np.clip(img, 0.0, 1.0) * 255.0)
    img = img.astype(np.int64).reshape(-1, 1 if img.ndim == 2 else img.shape[-1])
    if not len(img):
        return True
    packed = np.zeros(len(img), dtype=np.int64)
    for c in range(img.shape[1]):
        packed = (packed << 8) | (img[:, c] & 0xFF)
    colours, counts = np.unique(packed, return_counts=True)
    mode = colours[np.argmax(counts)]
    dominant = np.array([(mode >> (8 * (img.shape[1] - 1 - c))) & 0xFF for c in range(img.shape[1])])
    fraction = float(np.mean(np.abs(img - dominant).max(axis=1) > tol))
    log.debug("%s: %d colours, %.3g of the pixels differ from the dominant one", path, len(colours), fraction)
    return fraction < min_fraction
