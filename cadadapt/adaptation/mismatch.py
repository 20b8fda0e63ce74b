"""Is this grid of this CAD? The check of a grid's association before any
work, and the hint when a grid is in other units than its CAD.

A grid carrying ``cad_face``/``cad_uv`` says where each vertex lies on the
CAD: at S(u, v) of its face(s). Another file's faces, another file's (u, v)
(the same wing written by another tool, its faces numbered and
parameterised otherwise), or a grid in inches on a CAD in mm all break
that, and adapting such a grid would move it into a shape it does not
belong to. :func:`check_association` refuses it, naming the worst vertex;
:func:`units_hint` says when scaling the grid by a unit factor puts it on
the CAD.
"""

from __future__ import annotations

import logging

import numpy as np

from ..cad.units import UNIT_MM
from ..errors import GridReadError
from ..tolerances import DEFAULT_TOLERANCES, Tolerances
from .slots import evaluate_slot

__all__ = ["association_bound", "check_association", "units_hint"]

_REASSOCIATE = "re-associate it with `cadadapt associate`"
_SAMPLE = 256


def association_bound(cad, points, tolerances: Tolerances = DEFAULT_TOLERANCES) -> float:
    """How far a vertex may be from S(u, v) of its face and still be of
    this CAD (model units): the input's own accuracy, the largest of

    * the association tolerance (``tolerances.association`` L): the point
      inversion gives a vertex a face within it, so a grid associated with
      this CAD is within it of S(u, v) by construction;
    * twice the file's edge accuracy (:attr:`CadModel.edge_accuracy`): where
      the file leaves two faces apart by up to that much, a vertex on the
      edge is off one of them by as much (and a mesher may have put it
      anywhere in between);
    * the float32 resolution of the coordinates (STL and other single
      precision grids), four ulps of the largest coordinate.
    """
    extent = float(np.abs(points).max(initial=0.0))
    return max(tolerances.absolute("association", cad.size), 2.0 * cad.edge_accuracy,
               4.0 * float(np.finfo(np.float32).eps) * extent)


def _slot_distances(cad, faces, uv, points, at=None) -> np.ndarray:
    """(n, K) |x - S(u, v)| of each vertex on each of its faces (NaN in
    empty slots; inf where the (u, v) give no point); ``at`` (n, K, 3) the
    slots' S(u, v) when already evaluated."""
    out = np.full(faces.shape, np.nan)
    for slot in range(faces.shape[1]):
        idx = np.flatnonzero(faces[:, slot] >= 0)
        if len(idx):
            x = evaluate_slot(cad, faces, uv, slot, idx) if at is None else at[idx, slot]
            d = np.linalg.norm(x - points[idx], axis=1)
            out[idx, slot] = np.where(np.isfinite(d), d, np.inf)
    return out


def check_association(cad, grid, tolerances: Tolerances = DEFAULT_TOLERANCES, at=None) -> None:
    """Refuse a grid whose association does not belong to ``cad``.

    Every vertex must name faces the CAD has, and lie at S(u, v) of each
    of them within the input's accuracy (:func:`association_bound`).

    Parameters
    ----------
    cad : CadModel
    grid : SurfaceGrid
        Every vertex associated.
    at : (N, K, 3) float, optional
        S(u, v) of every slot, when the caller evaluated them
        (:func:`~cadadapt.adaptation.slots.slot_derivatives`; only for faces
        the CAD has).

    Raises
    ------
    GridReadError
        One line: ``the grid's association does not match this CAD: vertex
        k is d L from S(u, v) on face f ...; re-associate it with `cadadapt
        associate``` (or, when a unit factor puts the grid on the CAD, the
        ``--units`` that fits it).
    """
    faces, uv, points = grid.association.faces, grid.association.uv, grid.points
    L = cad.size
    beyond = faces >= cad.n_faces
    if beyond.any():
        k = int(np.flatnonzero(beyond.any(axis=1))[0])
        raise GridReadError(f"the grid's association does not match this CAD: vertex {k} names face "
                            f"{int(faces[k].max())}, but the CAD has faces 0..{cad.n_faces - 1}; {_REASSOCIATE}")
    bound = association_bound(cad, points, tolerances)
    d = _slot_distances(cad, faces, uv, points, at)
    off = np.where(np.isnan(d), -np.inf, d) > bound
    if not off.any():
        return
    worst = np.where(np.isnan(d), -np.inf, d)
    k, slot = np.unravel_index(int(np.argmax(worst)), worst.shape)
    n_off = int(off.any(axis=1).sum())
    hint = units_hint(cad, points, tolerances) if n_off > 0.5 * len(points) else ""
    advice = f"in other units than the CAD? {hint}" if hint else _REASSOCIATE
    raise GridReadError(f"the grid's association does not match this CAD: vertex {k} is {d[k, slot] / L:.2g} L "
                        f"from S(u, v) on face {faces[k, slot]} ({n_off} of {len(points)} vertices farther than "
                        f"{bound / L:.1g} L); {advice}")


# ----------------------------------------------------------------------------
# Units
# ----------------------------------------------------------------------------

def _factors(cad):
    """(factor, unit) pairs: a grid in ``unit`` scaled by ``factor`` is in
    the CAD's units."""
    here = UNIT_MM[cad.units]
    return [(mm / here, name) for name, mm in UNIT_MM.items() if name != cad.units]


def _format_factor(s: float) -> str:
    return f"{s:.6g}" if s >= 1.0 else f"1/{1.0 / s:.6g}"


def _hint(cad, s, unit) -> str:
    return (f"scaled by {_format_factor(s)} they lie on it (the grid is in {unit}, the CAD in {cad.units}): "
            f"load the CAD with --units {unit} (load_cad(..., units={unit!r}))")


def _sample(n, rng_seed=0):
    if n <= _SAMPLE:
        return np.arange(n)
    return np.sort(np.random.default_rng(rng_seed).choice(n, _SAMPLE, replace=False))


def _plausible(cad, p) -> bool:
    """Scaled points that fit in the CAD's box (grown by 1 % of L) and span
    at least 1 % of L: the cheap screen before a closer look (a grid shrunk
    to a speck near a face would lie "on" it within the tolerance)."""
    lo, hi = cad.bbox[0] - 0.01 * cad.size, cad.bbox[1] + 0.01 * cad.size
    return bool(np.all((p >= lo) & (p <= hi))) and float(np.linalg.norm(np.ptp(p, axis=0))) >= 0.01 * cad.size


def units_hint(cad, points, tolerances: Tolerances = DEFAULT_TOLERANCES, seed_tree=None) -> str:
    """``"scaled by 1/25.4 they lie on it (the grid is in mm, the CAD in
    inch): load the CAD with --units mm ..."`` when most (90 %) of a sample
    of ``points``, scaled by the factor
    between the CAD's unit and another, lie on the CAD by point inversion;
    ``""`` otherwise. The grid's own (u, v), if any, are not used: a
    surface of revolution's parameter along its axis is a length, which
    changes with the units.

    Parameters
    ----------
    cad : CadModel
    points : (N, 3) float
        A grid's vertices, in whatever units the grid is.
    seed_tree : SeedTree, optional
        The point inversion's samples of ``cad``, when built already.
    """
    from .associate import SeedTree, invert_points

    points = np.asarray(points, dtype=float)
    idx = _sample(len(points))
    tree = seed_tree
    best, found = 0.9, ""
    quiet = logging.getLogger("cadadapt.adaptation.associate")
    for s, unit in _factors(cad):
        p = points[idx] * s
        if not len(p) or not _plausible(cad, p):
            continue
        tree = tree or SeedTree.of(cad)
        level = quiet.level
        quiet.setLevel(logging.ERROR)       # the sample's misses are not the user's business
        try:
            inv = invert_points(cad, p, tolerances=tolerances, seed_tree=tree, refuse=False)
        finally:
            quiet.setLevel(level)
        on = float(np.mean(inv.cad_face >= 0))
        if on >= best:
            best, found = on, _hint(cad, s, unit)
    return found
