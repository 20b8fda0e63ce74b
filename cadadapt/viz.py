"""Pictures of grids (pyvista, imported lazily so ``import cadadapt`` stays light).

Off-screen by default when there is no display, so the same calls work in
Jupyter (pyvista's notebook backends), in scripts and in CI.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from ._io import atomic_path

log = logging.getLogger(__name__)

__all__ = ["render_grid"]


def _pyvista():
    import pyvista as pv

    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        pv.OFF_SCREEN = True
    return pv


def _as_pyvista(grid):
    return grid.to_pyvista() if hasattr(grid, "to_pyvista") else grid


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
                        window_size=(1600, 700)):
    """Side-by-side pictures of a grid before and after an adaptation.

    Parameters
    ----------
    before, after : pyvista.DataSet
        The same grid (same topology) before and after.
    path : path, optional
        PNG to write; without it the plotter is returned.
    focus : (3,) float, optional
        Point to look at (default: the centre of the moved vertices).
    """
    pv = _pyvista()
    b, a = _as_pyvista(before), _as_pyvista(after)
    moved = np.linalg.norm(np.asarray(a.points) - np.asarray(b.points), axis=1)
    if focus is None:
        sel = moved > 0.01 * moved.max() if moved.max() > 0 else np.ones(len(moved), bool)
        focus = np.asarray(a.points)[sel].mean(axis=0)
    plotter = pv.Plotter(shape=(1, 2), off_screen=path is not None or pv.OFF_SCREEN, window_size=list(window_size))
    for k, (mesh, title) in enumerate(((b, "before"), (a, "after"))):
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
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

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

    fig, axes = plt.subplots(1, 2, figsize=(13, 5.5), sharex=True, sharey=True)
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
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=130)
    plt.close(fig)
    return path
