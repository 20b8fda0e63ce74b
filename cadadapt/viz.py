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
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .files import atomic_path
from .errors import FieldNotFound, UserInputError

log = logging.getLogger(__name__)

__all__ = ["render_grid", "render_before_after", "parametric_before_after", "render_field",
           "compare_fields", "quality_histograms", "is_blank", "FieldNotFound", "View", "view_of",
           "export_html"]

#: Readable names of the arrays cadadapt writes (colour bar titles).
FIELD_NAMES = {"cad_distance": "distance to the CAD", "displacement": "displacement"}

#: Component colours (tab10), in the order of the ``components`` mapping.
COMPONENT_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
                     "#bcbd22", "#17becf"]


@dataclass(frozen=True)
class View:
    """A camera chosen from the geometry (:func:`view_of`).

    Attributes
    ----------
    focus : (3,) float
        The point looked at.
    direction : (3,) float
        Unit vector from ``focus`` to the camera.
    up : (3,) float
        Unit view-up vector, orthogonal to ``direction``.
    extent : float or None
        Height of the region shown at ``focus`` (model units); None: the
        whole scene, seen along ``direction``.
    """

    focus: np.ndarray
    direction: np.ndarray
    up: np.ndarray
    extent: float | None = None


def view_of(points, normal, side=None, *, along=None, margin: float = 1.3) -> View:
    """A camera on a region: ``points`` (e.g. a junction's vertices) seen
    from the side of ``normal`` (the moved surface's normal), tilted towards
    ``side`` (the direction into the moved face, away from the fixed
    component, which is then seen too) and slightly from ahead along
    ``along`` (the chord), ``margin`` times the points' extent wide.

    Parameters
    ----------
    points : (k, 3) float
    normal, side, along : (3,) float
    margin : float

    Returns
    -------
    View
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    unit = lambda v: np.asarray(v, float) / max(np.linalg.norm(v), 1e-300)
    n = unit(normal)
    d = n + (0.8 * unit(side) if side is not None else 0.0) - (0.35 * unit(along) if along is not None else 0.0)
    d = unit(d)
    up = n - n.dot(d) * d
    if np.linalg.norm(up) < 1e-6:
        up = np.cross(d, unit(along) if along is not None else np.array([1.0, 0.0, 0.0]))
    extent = float(np.linalg.norm(np.ptp(pts, axis=0))) if len(pts) > 1 else 1.0
    return View(focus=pts.mean(axis=0), direction=d, up=unit(up), extent=margin * max(extent, 1e-12))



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


def _save(plotter, path, inset=None):
    """The plotter itself without a path (interactive use); else its
    screenshot written atomically to ``path`` as a full-colour RGB PNG (no
    palette), with the ``inset`` picture ((h, w, 3) uint8, from
    :func:`_overview`, and the first panel's width in pixels) pasted in the
    lower right corner of the first panel."""
    if path is None:
        return plotter
    from PIL import Image

    path = Path(path)
    img = np.array(plotter.screenshot(return_img=True))[..., :3]
    plotter.close()
    if inset is not None:
        inset, width = inset
        h, w = inset.shape[:2]
        x0, y0 = max(0, width - w - 12), img.shape[0] - h - 12
        img[y0 - 2:y0 + h + 2, x0 - 2:x0 + w + 2] = 90          # a grey frame
        img[y0:y0 + h, x0:x0 + w] = inset
    with atomic_path(path) as tmp:
        Image.fromarray(np.ascontiguousarray(img, dtype=np.uint8), "RGB").save(tmp, format="PNG", optimize=True)
    log.info("wrote %s", path)
    return path


def _label(plotter, text, position="upper_left", font_size=12):
    """Text on a white, nearly opaque box: legible over any mesh colour."""
    actor = plotter.add_text(text, position=position, font_size=font_size, color="black")
    prop = actor.GetTextProperty()
    prop.SetBackgroundColor(1.0, 1.0, 1.0)
    prop.SetBackgroundOpacity(0.85)
    return actor


def _aim_view(plotter, view: View):
    """Point the current renderer's camera as ``view`` says."""
    cam = plotter.camera
    extent = view.extent if view.extent is not None else 1.0
    distance = 0.5 * extent / np.tan(np.radians(cam.view_angle / 2.0))
    cam.focal_point = view.focus
    cam.position = np.asarray(view.focus) + np.asarray(view.direction) * distance
    cam.up = view.up
    if view.extent is None:
        plotter.reset_camera()
    plotter.reset_camera_clipping_range()


def _overview(mesh, view: View, size: int, components=None):
    """A small picture of the whole ``mesh`` seen along ``view``'s direction,
    the region ``view`` shows marked by a red sphere: where the main
    picture is on the model. (h, w, 3) uint8."""
    pv = _pyvista()
    shown = _by_component(mesh, components) if components else mesh
    p = pv.Plotter(off_screen=True, window_size=[int(size * 1.3), size])
    p.set_background("white")
    kw = _component_kwargs(shown, components) if components else dict(color="#c8c8d8")
    p.add_mesh(shown, ambient=0.35, diffuse=0.7, **kw)
    p.add_mesh(pv.Sphere(radius=0.2 * view.extent, center=view.focus), color="red", opacity=0.7)
    p.camera.focal_point = shown.center
    p.camera.position = np.asarray(shown.center) + np.asarray(view.direction) * shown.length
    p.camera.up = view.up
    p.reset_camera()
    img = np.array(p.screenshot(return_img=True))[..., :3]
    p.close()
    return img


def _by_component(mesh, components):
    """A shallow copy of ``mesh`` with the cell array ``component`` (index
    into ``components``; -1 for a cell on no listed face), from
    ``cad_cell_face`` or the vertices' first face."""
    order = {f: k for k, faces in enumerate(components.values()) for f in faces}
    if "cad_cell_face" in mesh.cell_data:
        cell_face = np.asarray(mesh.cell_data["cad_cell_face"])
    else:
        tri = mesh.cells.reshape(-1, 4)[:, 1:] if hasattr(mesh, "cells") else None
        cell_face = np.asarray(mesh.point_data["cad_face"])[tri[:, 0]]
    shown = mesh.copy(deep=False)
    shown.cell_data["component"] = np.array([order.get(int(f), -1) for f in range(int(cell_face.max()) + 1)]
                                            + [-1])[cell_face]
    return shown


def _component_kwargs(shown, components):
    from matplotlib.colors import ListedColormap

    n = len(components)
    colours = [COMPONENT_COLOURS[k % len(COMPONENT_COLOURS)] for k in range(n)]
    return dict(scalars="component", preference="cell", cmap=ListedColormap(colours), clim=[-0.5, n - 0.5],
                show_scalar_bar=False, categories=False, below_color="#bbbbbb")


def _legend(plotter, components):
    entries = [[name, COMPONENT_COLOURS[k % len(COMPONENT_COLOURS)]] for k, name in enumerate(components)]
    plotter.add_legend(entries, bcolor="white", border=True, size=(0.16, 0.045 * len(entries) + 0.02),
                       loc="lower left", face="rectangle")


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


def _camera(plotter, view, focus, direction_up, length, zoom):
    """A :class:`View` when given, else the old (focus, (direction, up), zoom)."""
    if isinstance(view, View):
        _aim_view(plotter, view)
    else:
        _aim(plotter, focus, view or direction_up, length, zoom)


def _inset_for(mesh, view, window, components, inset):
    """The overview picture of :func:`_save`, when asked for and the camera
    is a :class:`View` (without one the whole model is in the picture)."""
    if inset is False or inset is None or not isinstance(view, View) or view.extent is None:
        return None
    return (_overview(mesh if inset is True else _as_pyvista(inset), view, max(140, int(0.3 * window[1])),
                      components), int(window[0]))


def render_grid(grid, path=None, *, scalars: str | None = "cad_face", focus=None, zoom: float = 1.0,
                view=None, window_size=(1400, 900), title: str | None = None, components: dict | None = None,
                inset=False):
    """Render a surface grid with its edges, coloured by CAD face or by component.

    Parameters
    ----------
    grid : pyvista.DataSet or SurfaceMesh
    path : path, optional
        PNG to write (atomically); without it the plotter is returned for
        interactive use (e.g. in Jupyter).
    scalars : str or None
        Point array to colour by (``cad_face`` by default, drawn from the
        cell array ``cad_cell_face`` when the grid has one, so each triangle
        shows its face without blending). Ignored with ``components``.
    focus : (3,) float, optional
        Point to look at; the camera keeps its direction.
    zoom : float
        Camera zoom.
    view : View or ((3,) float, (3,) float), optional
        A :class:`View` (:func:`view_of`), or the camera direction (from
        focus to camera) and view-up vector.
    components : dict of str to list of int, optional
        ``cad.components``: each cell in its component's colour, with a
        legend.
    inset : bool or grid
        With a :class:`View`: a small overview of the model (``True``: this
        grid) in the corner, the region shown marked in red.
    """
    pv = _pyvista()
    mesh = _as_pyvista(grid)
    plotter = pv.Plotter(off_screen=path is not None or pv.OFF_SCREEN, window_size=list(window_size))
    plotter.set_background("white")
    shown, kwargs = mesh, {}
    if components:
        shown = _by_component(mesh, components)
        kwargs = _component_kwargs(shown, components)
    elif scalars == "cad_face" and "cad_cell_face" in mesh.cell_data:
        # Each triangle in its face's colour, without blending across seams.
        kwargs = dict(scalars="cad_cell_face", preference="cell", cmap="tab20", show_scalar_bar=False,
                      categories=True)
    elif scalars is not None and scalars in mesh.point_data:
        kwargs = dict(scalars=scalars, preference="point", cmap="tab20", show_scalar_bar=False,
                      categories=np.issubdtype(mesh.point_data[scalars].dtype, np.integer))
    # A high ambient term: the side away from the light stays readable. The
    # whole of a dense grid would be its edges' colour: edges only close up.
    edges = mesh.n_cells <= 20000 or (isinstance(view, View) and view.extent is not None)
    plotter.add_mesh(shown, show_edges=edges, edge_color="#303030", line_width=0.5, ambient=0.35, diffuse=0.7,
                     **kwargs)
    if components:
        _legend(plotter, components)
    if title:
        _label(plotter, title, "upper_left", 12)
    _camera(plotter, view, focus if focus is not None else mesh.center, ((0.6, -1.0, 0.8), (0, 0, 1)),
            mesh.length, zoom)
    return _save(plotter, path, _inset_for(mesh, view, window_size, components, inset))


def render_before_after(before, after, path=None, *, focus=None, zoom: float = 3.0, view=None,
                        window_size=None, components: dict | None = None, inset=False):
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
    view : View or ((3,) float, (3,) float), optional
        As for :func:`render_grid` (a :class:`View` sets focus and zoom too).
    components : dict, optional
        Colour by component, with a legend (in the first panel).
    inset : bool or grid
        With a :class:`View`: the overview in the first panel's corner.
    """
    pv = _pyvista()
    b = _as_pyvista(before)
    afters = {k: _as_pyvista(g) for k, g in after.items()} if isinstance(after, dict) else {"after": _as_pyvista(after)}
    panels = {"before": b, **afters}
    if focus is None and not isinstance(view, View):
        moved = np.max([np.linalg.norm(np.asarray(a.points) - np.asarray(b.points), axis=1)
                        for a in afters.values()], axis=0)
        sel = moved > 0.01 * moved.max() if moved.max() > 0 else np.ones(len(moved), bool)
        focus = np.asarray(b.points)[sel].mean(axis=0)
    size = list(window_size) if window_size else [800 * len(panels), 700]
    plotter = pv.Plotter(shape=(1, len(panels)), off_screen=path is not None or pv.OFF_SCREEN, window_size=size)
    for k, (title, mesh) in enumerate(panels.items()):
        plotter.subplot(0, k)
        plotter.set_background("white")
        shown, kwargs = mesh, {}
        if components:
            shown = _by_component(mesh, components)
            kwargs = _component_kwargs(shown, components)
        elif "cad_cell_face" in mesh.cell_data:
            kwargs = dict(scalars="cad_cell_face", preference="cell", cmap="tab20", show_scalar_bar=False, categories=True)
        plotter.add_mesh(shown, show_edges=True, edge_color="#303030", line_width=0.5, ambient=0.35, diffuse=0.7,
                         **kwargs)
        _label(plotter, title, "upper_left", 12)
        if components and k == 0:
            _legend(plotter, components)
        _camera(plotter, view, focus, ((-0.3, 0.8, 1.0), (0, 0, 1)), b.length, zoom)
    return _save(plotter, path, _inset_for(b, view, (size[0] // len(panels), size[1]), components, inset))


def parametric_before_after(face: int, triangles, uv_before, uv_after, face_of_vertex, path, *,
                            face2_of_vertex=None, uv2_before=None, uv2_after=None, title=None,
                            intersection_faces=None, window=None, margin: float = 0.6):
    """The grid of one face in its own (u, v), before and after (the paper's
    figure 5), as a PNG drawn with matplotlib (no display needed).

    Intersection vertices (on ``face`` and on one of ``intersection_faces``,
    the moved component's) are red dots; other vertices on two faces (patch
    seams, the domain's boundary) small grey crosses. The panels are zoomed to
    the intersection's (u, v) neighbourhood (``margin`` times its extent on
    each side, within the face's range) unless ``window`` is given; line
    widths follow the number of edges shown, so a 55,000-vertex grid reads
    as lines, not moiré.

    Parameters
    ----------
    face : int
    triangles : (M, 3) int
    uv_before, uv_after : (N, 2) float
        First (u, v) pairs; ``uv2_*`` the second pairs for vertices whose
        second face is ``face``.
    face_of_vertex, face2_of_vertex : (N,) int
    path : path
    intersection_faces : sequence of int, optional
        Faces of the moved component (default: every other face).
    window : (u0, u1, v0, v1), optional
        The (u, v) box shown.
    margin : float
    """
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure    # not pyplot: the user's backend is left alone

    tri = np.asarray(triangles)
    f1 = np.asarray(face_of_vertex)
    f2 = np.full_like(f1, -1) if face2_of_vertex is None else np.asarray(face2_of_vertex)
    on = (f1 == face) | (f2 == face)
    cells = tri[np.all(on[tri], axis=1)]
    other = np.where(f1 == face, f2, f1)
    two = on & (f2 >= 0)
    inter = two & (np.isin(other, list(intersection_faces)) if intersection_faces is not None else other != face)
    seam = two & ~inter

    def uv_on(uv1, uv2):
        out = np.array(uv1, dtype=float, copy=True)
        if uv2 is not None:
            sel = (f1 != face) & (f2 == face)
            out[sel] = np.asarray(uv2)[sel]
        return out

    uvs = [uv_on(uv_before, uv2_before), uv_on(uv_after, uv2_after)]
    if window is None:
        allv = np.concatenate([u[on] for u in uvs])
        lo, hi = allv.min(axis=0), allv.max(axis=0)
        if inter.any():
            # The intersection's neighbourhood, per direction at least a tenth of the face's range.
            pts = np.concatenate([u[inter] for u in uvs])
            a, b = pts.min(axis=0), pts.max(axis=0)
            pad = margin * np.maximum(b - a, 0.1 * (hi - lo))
            lo, hi = np.maximum(a - pad, lo), np.minimum(b + pad, hi)
        window = (lo[0], hi[0], lo[1], hi[1])
    u0, u1, v0, v1 = window
    centre = uvs[0][cells].mean(axis=1)
    visible = int(np.count_nonzero((centre[:, 0] >= u0) & (centre[:, 0] <= u1)
                                   & (centre[:, 1] >= v0) & (centre[:, 1] <= v1)))
    # About 0.5 pt at 2,000 cells in view, thinner as they crowd (moiré otherwise).
    lw = float(np.clip(0.5 * np.sqrt(2000.0 / max(visible, 1)), 0.08, 0.6))
    fig = Figure(figsize=(13, 6.0), layout="constrained")
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    for ax, uv, name in ((axes[0], uvs[0], "baseline"), (axes[1], uvs[1], "adapted")):
        seg = np.concatenate([uv[cells[:, [0, 1]]], uv[cells[:, [1, 2]]], uv[cells[:, [2, 0]]]])
        ax.add_collection(LineCollection(seg, linewidths=lw, colors="#1f3b73"))
        if seam.any():
            ax.plot(uv[seam, 0], uv[seam, 1], "x", ms=3.0, mew=0.6, color="#777777", label="patch boundary")
        if inter.any():
            ax.plot(uv[inter, 0], uv[inter, 1], "o", ms=3.0, color="#d62728", label="intersection")
        ax.set_title(f"face {face}: {name}")
        ax.set_xlabel("u")
        ax.set_xlim(u0, u1)
        ax.set_ylim(v0, v1)
    axes[0].set_ylabel("v")
    if inter.any() or seam.any():
        axes[1].legend(loc="upper right", fontsize=9, framealpha=0.9)
    if title:
        fig.suptitle(title)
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


def _bar_title(name, units):
    """``distance to the CAD [mm]``: the readable name and the unit."""
    base = name[:-len(" magnitude")] if name.endswith(" magnitude") else name
    text = FIELD_NAMES.get(base, base) + (" magnitude" if name.endswith(" magnitude") and base not in FIELD_NAMES else "")
    # Short lines: the bar's column is narrow (a long title is clipped at
    # both sides).
    text = textwrap.fill(text, 12)
    return f"{text}\n[{units}]" if units else text


def _add_field(plotter, mesh, name, values, preference, clim, log_scale, cmap, show_edges, show_scalar_bar,
               units=None):
    """Add ``mesh`` coloured by ``values`` (a shallow copy carries them: the
    caller's grid gains no array), flat: no lighting, so a colour reads as
    its value on the bar whatever the surface's orientation."""
    shown = mesh.copy(deep=False)
    if preference == "point":
        shown.point_data[name] = values
    else:
        shown.cell_data[name] = values
    return plotter.add_mesh(shown, scalars=name, preference=preference, cmap=cmap or "viridis", clim=list(clim),
                            log_scale=log_scale, show_edges=show_edges, edge_color="#404040", line_width=0.3,
                            nan_color="#bbbbbb", show_scalar_bar=False, lighting=False)


def _bar_column(plotter, actor, name, log_scale, units, column):
    """The scalar bar in its own narrow column (``column``), beside the
    panels, never over them."""
    plotter.subplot(0, column)
    plotter.set_background("white")
    plotter.add_scalar_bar(title=_bar_title(name, units), mapper=actor.mapper, color="black", n_labels=5,
                           fmt="%.1e" if log_scale else "%.3g", title_font_size=15, label_font_size=13,
                           vertical=True, position_x=0.1, position_y=0.06, width=0.4, height=0.78)


def _range_text(name, raw, units=None):
    finite = raw[np.isfinite(raw)]
    if not len(finite):
        return f"{name}: no finite value"
    unit = f" {units}" if units else ""
    return f"{name}: min {finite.min():.3g}{unit}, max {finite.max():.3g}{unit}"


def render_field(grid, field: str, path=None, *, focus=None, zoom: float = 1.0, view=None,
                 log_scale: bool = False, clim=None, cmap: str | None = None, title: str | None = None,
                 window_size=(1400, 900), floor: float | None = None, show_edges: bool = True,
                 units: str | None = None, inset=False, components: dict | None = None):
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
    units : str, optional
        The model's length unit (``cad.units``), on the colour bar.
    inset : bool or grid
        With a :class:`View`: a small overview of the model in the corner
        (``True``: this grid; or the grid given, e.g. the whole model when
        this is one component), the region shown marked in red.
    components : dict, optional
        Colours the overview by component.

    Returns
    -------
    pathlib.Path or pyvista.Plotter
        ``path``, or the plotter when there is no path. The colour bar sits in
        a narrow second column beside the picture.

    Raises
    ------
    FieldNotFound
        ``field`` is not an array of the grid (names it and what there is).
    """
    pv = _pyvista()
    mesh = _as_pyvista(grid)
    raw, preference, name = _field_values(mesh, field)
    clim, (values,) = _color_range([raw], log_scale, clim, floor)
    size = list(window_size)
    plotter = pv.Plotter(shape=(1, 2), col_weights=[1.0, 0.2], off_screen=path is not None or pv.OFF_SCREEN,
                         window_size=size)
    plotter.subplot(0, 0)
    plotter.set_background("white")
    actor = _add_field(plotter, mesh, name, values, preference, clim, log_scale, cmap, show_edges, True, units)
    if title:
        _label(plotter, title, "upper_left", 12)
    _label(plotter, _range_text(name, raw, units), "lower_left", 9)
    _camera(plotter, view, focus if focus is not None else mesh.center, ((0.6, -1.0, 0.8), (0, 0, 1)),
            mesh.length, zoom)
    _bar_column(plotter, actor, name, log_scale, units, 1)
    plotter.subplot(0, 0)
    log.debug("render_field %s: colour range %.3g..%.3g%s", name, clim[0], clim[1], " (log)" if log_scale else "")
    return _save(plotter, path, _inset_for(mesh, view, (int(size[0] / 1.2), size[1]), components, inset))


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
                   view=None, log_scale: bool = False, clim=None, cmap: str | None = None,
                   title: str | None = None, window_size=None, floor: float | None = None,
                   show_edges: bool = True, units: str | None = None, inset=False,
                   components: dict | None = None):
    """The same field on several grids, side by side, in one colour range.

    Subplots ``shape=(1, n + 1)`` with linked cameras; the colour range is
    the union of the grids' ranges (or ``clim``), so colours compare across
    pictures; one scalar bar, in the narrow last column, beside the panels.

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
    zoom, view, log_scale, clim, cmap, floor, show_edges, units, inset, components
        As for :func:`render_field` (the inset in the first panel).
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
    size = list(window_size) if window_size is not None else [800 * n + 240, 700]
    plotter = pv.Plotter(shape=(1, n + 1), col_weights=[1.0] * n + [0.3],
                         off_screen=path is not None or pv.OFF_SCREEN, window_size=size)
    actor = None
    for k, (mesh, lab, (raw, preference, name), vals) in enumerate(zip(meshes, labels, fields, values)):
        plotter.subplot(0, k)
        plotter.set_background("white")
        actor = _add_field(plotter, mesh, name, vals, preference, clim, log_scale, cmap, show_edges, False, units)
        _label(plotter, lab if not (title and k == 0) else f"{title}: {lab}", "upper_left", 12)
        _label(plotter, _range_text(name, raw, units), "lower_left", 9)
    plotter.subplot(0, 0)
    _camera(plotter, view, focus if focus is not None else meshes[0].center, ((0.6, -1.0, 0.8), (0, 0, 1)),
            max(m.length for m in meshes), zoom)
    for k in range(1, n):
        plotter.subplot(0, k)
        plotter.renderer.camera = plotter.renderers[0].camera     # linked views
    _bar_column(plotter, actor, fields[-1][2], log_scale, units, n)
    plotter.subplot(0, 0)
    for renderer in plotter.renderers:
        renderer.reset_camera_clipping_range()
    log.debug("compare_fields %s on %d grids: shared colour range %.3g..%.3g", field, n, *clim)
    panel = (int(size[0] / (n + 0.3)), size[1])
    return _save(plotter, path, _inset_for(meshes[0], view, panel, components, inset))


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


# ----------------------------------------------------------------------------
# Interactive pages
# ----------------------------------------------------------------------------

def export_html(plotter, path):
    """Write ``plotter``'s scene as one self-contained interactive HTML page
    (pyvista's ``export_html``: vtk.js and the data inlined, no server; it
    opens in any browser, offline), atomically; the plotter is closed.

    Parameters
    ----------
    plotter : pyvista.Plotter
        E.g. ``render_before_after(before, after, view=view)`` without a path.
        Needs ``trame-pyvista`` with pyvista >= 0.47 (``pip install
        "cadadapt[interactive]"``).
    path : path
        The ``.html`` to write.

    Returns
    -------
    pathlib.Path
    """
    import warnings

    path = Path(path)
    with atomic_path(path) as tmp, warnings.catch_warnings():
        # pyvista >= 0.47 moved it to plotter.trame (trame-pyvista); the old name still works.
        warnings.filterwarnings("ignore", message=".*export_html is deprecated")
        plotter.export_html(str(tmp))
    plotter.close()
    log.info("wrote %s", path)
    return path
