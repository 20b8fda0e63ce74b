"""The checks of an adapted grid and the report that says whether it is valid.

Both methods end here. :func:`check_surface` measures the adapted surface
grid independently of the (u, v) that placed its vertices where it can
(distance to the deformed faces by projection), plus the intersection
residual, inverted and covered cells, gaps along seams and cell quality;
:func:`build_report` turns that, the method's own figures and the volume's
into the one :class:`Report`. No other module builds or changes a report.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from ..grid.carrier import uv_on_face
from ..grid.cells import normal_signs
from .slots import distances, face_spread

__all__ = ["Report", "SurfaceCheck", "check_surface", "build_report"]


def _read_only(self, *args, **kwargs):
    raise TypeError("a Report is read-only (build a new one with dataclasses.replace)")


@dataclass(frozen=True, eq=False)
class Report(dict):
    """The contract's report of one adaptation (read-only).

    The contract's report is a dict, and this is one too: a read-only dict
    of :meth:`to_dict` (``report["valid"]``, ``json.dumps(report)``) whose
    fields are also its attributes (``report.valid``).

    Attributes
    ----------
    method : str
        ``"nurbs"`` or ``"rbf"``.
    n_vertices, n_cells : int
        The grid's own vertices and cells (a quad counts once).
    model_size : float
        L, the CAD's bounding-box diagonal (model units).
    deformed_faces : list of int
    moved_components : list of str
    intersection : dict
        ``n_vertices, max_residual, max_iterations, converged, ...``.
    cad_deviation : dict or None
        ``max, max_over_L, per_face, per_component, moved_max, fixed_max``;
        None when the checks were skipped.
    quality : dict or None
        ``before``, ``after`` (:func:`cadadapt.grid.cells.quality`), ``n_inverted``.
    n_covered : int or None
        Vertices of a fixed component inside a moved one.
    n_outside_face : int
        Vertices pushed out of their face's parameter range.
    max_gap : float or None
        Widest opening along an edge formerly shared by two faces of one component.
    valid : bool or None
        None when the checks were skipped.
    reasons, notes : list of str
        Why it is not valid; what else a user should know.
    rbf : dict or None
        The RBF method's figures (centres, radius, errors).
    volume : dict or None
        The volume grid's figures, when one was moved.
    timings_s : dict
        Seconds per stage.
    units : str
        The model's length unit, which every distance here is in.
    """

    method: str
    n_vertices: int
    n_cells: int
    model_size: float
    deformed_faces: list
    moved_components: list
    intersection: dict
    cad_deviation: dict | None
    quality: dict | None
    n_covered: int | None
    n_outside_face: int
    max_gap: float | None
    valid: bool | None
    reasons: list
    notes: list
    rbf: dict | None = None
    volume: dict | None = None
    timings_s: dict = field(default_factory=dict)
    units: str = "mm"

    def __post_init__(self):
        dict.update(self, self.to_dict())

    def to_dict(self) -> dict:
        """The report as a plain dict of JSON-ready values (fields that do
        not apply left out)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    def __reduce__(self):             # copy and pickle through the fields, not dict item assignment
        return (type(self), tuple(getattr(self, f.name) for f in fields(self)))

    __setitem__ = __delitem__ = update = pop = popitem = clear = setdefault = __ior__ = _read_only


@dataclass(frozen=True, eq=False)
class SurfaceCheck:
    """What :func:`check_surface` measured on an adapted surface grid.

    Attributes
    ----------
    cad_distance : (N,) float
        Distance of every vertex to its deformed face(s), by projection.
    cad_deviation : dict
    n_inverted, n_covered : int
    max_gap : float
    quality_after : dict
    reasons, notes : list of str
    """

    cad_distance: np.ndarray
    cad_deviation: dict
    n_inverted: int
    n_covered: int
    max_gap: float
    quality_after: dict
    reasons: list
    notes: list


def _gap(setup, dcad, uv, moving) -> float:
    """Widest opening the deformation added along a seam: vertices on two or
    three faces (not the moving junction) whose points no longer meet, e.g. a
    deformed patch beside an undeformed one (the CAD's own gap discounted)."""
    faces, uv0 = setup.grid.association.faces, setup.grid.association.uv
    seam = np.flatnonzero(faces[:, 1] >= 0)
    seam = seam[~np.isin(seam, moving)]
    if not len(seam):
        return 0.0
    after = face_spread(dcad, faces, uv, seam)
    before = face_spread(setup.cad, faces, uv0, seam)
    return float(np.maximum(after - before, 0.0).max())


def _covered(setup, dcad, uv) -> int:
    """Vertices of the fixed side lying inside the new intersection loop on
    their face (the region the moved component now covers)."""
    from matplotlib.path import Path as MplPath

    faces, uv0 = setup.grid.association.faces, setup.grid.association.uv
    n_faces = (faces >= 0).sum(axis=1)
    moved = set(dcad.deformed_faces)
    covered = 0
    for chain in setup.junction.chains:
        if len(chain) < 3:
            continue
        for f in (faces[chain[0], 0], faces[chain[0], 1]):
            if f in moved:
                continue
            idx = np.flatnonzero((faces[:, 0] == f) & (n_faces == 1))
            if not len(idx):
                continue
            # Vertices outside the old loop must stay outside the new one.
            before = MplPath(uv_on_face(faces, uv0, f, chain)).contains_points(uv0[idx, 0])
            after = MplPath(uv_on_face(faces, uv, f, chain)).contains_points(uv[idx, 0])
            covered += int(np.sum(after & ~before))
    return covered


def check_surface(setup, dcad, points, uv, inter_info: dict, outside, moving, *, exempt=()) -> SurfaceCheck:
    """Measure an adapted surface grid.

    Parameters
    ----------
    setup : Setup
    dcad : CadModel
        The deformed CAD.
    points : (N, 3) float
        Adapted vertices.
    uv : (N, 3, 2) float
        Their (u, v) slots (same faces as the setup's association).
    inter_info : dict
        From the intersection solve (``max_residual``; ``exempt`` when the
        method left it unsolved on purpose).
    outside : (k,) int
        Vertices pushed out of their face's parameter range.
    moving : (n,) int
        The moving junction vertices.
    exempt : iterable of str
        Components whose distance to the CAD is reported but does not make
        the grid invalid (the paper's plain RBF moves fixed components off
        their CAD on purpose).
    """
    L = dcad.size
    faces = setup.grid.association.faces
    by_slot = distances(dcad, faces, uv, points)
    dist = np.nanmax(np.where(faces >= 0, by_slot, -np.inf), axis=1).clip(0.0)
    comp_of = setup.face_component
    slot_comp = np.where(faces >= 0, comp_of[np.maximum(faces, 0)], None)
    moved_comps = {comp_of[int(f)] for f in dcad.deformed_faces}
    per_face, per_component = {}, {}
    for f in np.unique(faces[faces >= 0]):
        per_face[int(f)] = float(by_slot[faces == f].max())
        c = comp_of[int(f)]
        per_component[c] = max(per_component.get(c, 0.0), per_face[int(f)])
    # Off is what the adaptation added to the input's own distance from its
    # CAD (a file's gaps at seams, a mesher's edge tolerance, float32 grids),
    # face by face; faces of exempt components are reported, not counted.
    excess = np.where((faces >= 0) & ~np.isin(slot_comp, list(exempt)), by_slot - setup.input_distance, -np.inf)
    worst_i, worst_k = np.unravel_index(int(np.argmax(excess)), excess.shape) if excess.size else (0, 0)
    worst = float(max(excess[worst_i, worst_k], 0.0)) if excess.size else 0.0
    gap = _gap(setup, dcad, uv, moving)
    orient = normal_signs(dcad, points, setup.grid.triangles, faces, uv)
    n_inverted = int(np.sum(orient * setup.orientation < 0))
    n_covered = _covered(setup, dcad, uv)
    q_after = setup.grid.quality(points)
    tol_cad = setup.tolerances.absolute("on_cad", L)
    tol_int = setup.tolerances.absolute("intersection", L)
    reasons, notes = [], []
    for c in exempt:
        if per_component.get(c, 0.0) > tol_cad:
            notes.append(f"component {c} is {per_component[c] / L:.1e} L off its CAD "
                         "(not re-projected, as asked)")
    if worst > tol_cad:
        reasons.append(f"vertex {worst_i} is {by_slot[worst_i, worst_k] / L:.1e} L off its deformed face "
                       f"{faces[worst_i, worst_k]}, {worst / L:.1e} L farther than the input was (limit "
                       f"{tol_cad / L:.0e} L)")
    if inter_info.get("exempt"):
        notes.append(f"intersection vertices {inter_info['max_residual'] / L:.1e} L off the fixed "
                     "component (not re-solved, as asked)")
    elif inter_info["max_residual"] > 1e-3 * L:
        reasons.append(f"the components no longer meet: intersection vertices are "
                       f"{inter_info['max_residual'] / L:.1e} L from any common point of their two faces "
                       "(the surfaces do not intersect there)")
    elif inter_info["max_residual"] > tol_int:
        reasons.append(f"intersection residual {inter_info['max_residual'] / L:.1e} L (limit {tol_int / L:.0e} L)")
    if n_inverted:
        reasons.append(f"{n_inverted} inverted cells")
    if n_covered:
        reasons.append(f"{n_covered} vertices of a fixed component covered by the moved one")
    if len(outside):
        reasons.append(f"{len(outside)} vertices would cross a patch boundary (outside their face's range)")
    if gap > tol_cad:
        reasons.append(f"an edge between two faces of one component opened by {gap / L:.1e} L")
    deviation = {"max": max(per_face.values(), default=0.0),
                 "limit": tol_cad, "input_max": float(np.nanmax(setup.input_distance, initial=0.0)),
                 "max_over_L": max(per_face.values(), default=0.0) / L,
                 "per_face": per_face, "per_component": per_component,
                 # The fixed components' own line (the paper's RBF moves them off).
                 "moved_max": max((d for c, d in per_component.items() if c in moved_comps), default=0.0),
                 "fixed_max": max((d for c, d in per_component.items() if c not in moved_comps), default=0.0)}
    return SurfaceCheck(dist, deviation, n_inverted, n_covered, gap, q_after, reasons, notes)


def build_report(setup, method: str, dcad, inter_info: dict, outside, surface: SurfaceCheck | None, *,
                 rbf: dict | None = None, volume: dict | None = None, timings_s: dict | None = None) -> Report:
    """The :class:`Report` of one adaptation.

    Parameters
    ----------
    setup : Setup
    method : str
    dcad : CadModel
        The deformed CAD.
    inter_info : dict
    outside : (k,) int
    surface : SurfaceCheck or None
        None when the checks were skipped (``check=False``): validity is then
        unknown (``valid`` None).
    rbf, volume : dict, optional
        The RBF method's and the volume propagation's figures; inverted
        volume cells make the result invalid.
    timings_s : dict, optional
    """
    comp_of = setup.face_component
    reasons = list(surface.reasons) if surface is not None else []
    if volume is not None and volume["n_inverted"]:
        reasons.append(f"{volume['n_inverted']} inverted volume cells")
    return Report(
        method=method,
        n_vertices=setup.grid.n_vertices,
        n_cells=setup.grid.n_cells,
        model_size=dcad.size,
        deformed_faces=list(dcad.deformed_faces),
        moved_components=sorted({comp_of[int(f)] for f in dcad.deformed_faces}),
        intersection=inter_info,
        cad_deviation=surface.cad_deviation if surface is not None else None,
        quality=({"before": setup.quality, "after": surface.quality_after, "n_inverted": surface.n_inverted}
                 if surface is not None else None),
        n_covered=surface.n_covered if surface is not None else None,
        n_outside_face=int(len(outside)),
        max_gap=surface.max_gap if surface is not None else None,
        valid=not reasons if surface is not None else None,
        reasons=reasons,
        notes=list(surface.notes) if surface is not None else [],
        rbf=rbf,
        volume=volume,
        timings_s=dict(timings_s or {}),
        units=dcad.units,
    )
