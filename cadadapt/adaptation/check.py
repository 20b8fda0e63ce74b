"""The checks of an adapted grid and the report that says whether it is valid.

Both methods end here. :func:`check_surface` measures the adapted surface
grid independently of the association that placed its vertices (the fresh
distance of every vertex to each component it lies on, :func:`cad_distances`),
plus the intersection
residual, inverted and covered cells, gaps along seams and cell quality;
:func:`build_report` turns that, the method's own figures and the volume's
into the one :class:`Report`. No other module builds or changes a report.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, fields

import numpy as np

from ..grid.carrier import uv_on_face
from ..grid.cells import normal_signs
from .associate import component_distances
from .intersection import junction_loops
from .setup import trim_band
from .slots import face_spread, groups, seam_tolerance

__all__ = ["Report", "SurfaceCheck", "check_surface", "build_report", "folded_faces", "cad_distances"]

log = logging.getLogger(__name__)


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
    deformations : list of dict
        Per deformation of the spec: ``kind``, ``faces``, ``requested_max``
        (the largest pole displacement it asks for), ``realised_max`` (the
        largest displacement of its faces' surfaces, as deformed: holding
        seams takes some back), ``unheld_max`` (the same without holding),
        ``held_edges`` (the seams held on its faces).
    derivatives : dict or None
        Whether :meth:`~cadadapt.Adapter.jvp` / ``vjp`` differentiate
        this adaptation on a smooth branch: ``differentiable`` (bool or None
        where not known) and ``reasons`` (list of str), from what the
        adaptation already knows (faces the spec targets but left in place,
        OCCT's intersection fallback, vertices at a parameter bound);
        jvp/vjp's own report adds what needs the tangents (a seam opened at
        first order, a Newton step at a bound).
    component_source : str or None
        Where the CAD's components came from (:attr:`CadModel.component_source`).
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
    deformations: list = field(default_factory=list)
    component_source: str | None = None
    units: str = "mm"
    derivatives: dict | None = None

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
        Distance of every vertex to its deformed components (the farthest of
        them), by a fresh projection (:func:`cad_distances`).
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


def _gap(setup, dcad, uv, moving, faces, tol) -> tuple:
    """Widest opening the deformation added along a seam: vertices on two or
    three faces (not the moving junction) whose points no longer meet, e.g. a
    deformed patch beside an undeformed one (the CAD's own gap discounted).
    Vertices that changed face (handed over across a seam) are not on the
    edge they were on and do not count.

    Returns
    -------
    gap : float
        The widest opening added (model units).
    excess : float
        How far the worst opening goes beyond what it may be: the input's
        own plus ``tol``, or the file's tolerance of that edge where larger
        (:func:`~cadadapt.adaptation.slots.seam_tolerance`); > 0: open.
    """
    faces0, uv0 = setup.grid.association.faces, setup.grid.association.uv
    seam = np.flatnonzero((faces0[:, 1] >= 0) & np.all(faces == faces0, axis=1))
    seam = seam[~np.isin(seam, moving)]
    if not len(seam):
        return 0.0, -np.inf
    after = face_spread(dcad, faces0, uv, seam)
    before = face_spread(setup.cad, faces0, uv0, seam)
    allowed = np.maximum(before + tol, seam_tolerance(setup.cad, faces0[seam]))
    return float(np.maximum(after - before, 0.0).max()), float((after - allowed).max())


def _covered(setup, dcad, uv, faces=None, points=None) -> int:
    """Vertices of a fixed face inside the loop the moved component's
    junction draws on it, in that face's (u, v), that were outside the old
    loop: the region the moved component now covers (its wing root's
    footprint on the fuselage). The loop is the whole junction on the face,
    its upper, lower and trailing-edge chains joined at the corners.

    Where vertices changed face (the junction handed across a seam,
    :mod:`cadadapt.adaptation.handover`) the loop is no longer in one face's
    (u, v): it is measured in the plane of its old footprint instead
    (:func:`_covered_glued`)."""
    faces0 = setup.grid.association.faces
    if faces is not None and np.any(faces != faces0):
        return _covered_glued(setup, dcad, faces, uv, points)
    faces, uv0 = faces0, setup.grid.association.uv
    n_faces = (faces >= 0).sum(axis=1)
    comp_of = setup.face_component
    moved_comps = {comp_of[f] for f in dcad.deformed_faces}
    moved_faces = {int(f) for f in np.flatnonzero(np.isin(comp_of, list(moved_comps)))}
    fixed = {int(f) for pair in setup.junction.pairs for f in pair} - moved_faces
    covered, crossing = 0, []
    # junction_loops asks only whether two chain ends are joined by an edge:
    # the edges between chain vertices answer that as all the grid's do, and
    # its edge set is then a few thousand pairs, not every edge of the grid.
    chained = np.zeros(len(faces), dtype=bool)
    for ch in setup.junction.chains:
        chained[ch] = True
    edges = setup.grid.edges
    edges = edges[chained[edges[:, 0]] & chained[edges[:, 1]]]
    for f in sorted(fixed):
        idx = np.flatnonzero((faces[:, 0] == f) & (n_faces == 1))
        face = dcad.faces[f]
        for loop in junction_loops(setup.junction, f, moved_faces, edges):
            old_loop = _unwrap_path(face.wrap(uv_on_face(faces, uv0, f, loop)), face.period)
            new_loop = _unwrap_path(face.wrap(uv_on_face(faces, uv, f, loop)), face.period)
            if _self_crossing(new_loop) and not _self_crossing(old_loop):
                crossing.append(f)
            if not len(idx):
                continue
            # Vertices outside the old loop must stay outside the new one.
            before = _inside(old_loop, face.wrap(uv0[idx, 0]), face.period)
            after = _inside(new_loop, face.wrap(uv[idx, 0]), face.period)
            covered += int(np.sum(after & ~before))
    return covered, crossing


def _covered_glued(setup, dcad, faces, uv, points):
    """:func:`_covered` where vertices changed face: each junction loop on a
    fixed face, old and new, is drawn in the plane through its old
    footprint (normal: the face's mean normal along it), and the
    single-face vertices of the fixed component on that side (their normal
    within 60 degrees of it, within 1.5 times the footprint's radius) must
    not enter the new loop from outside the old one. Returns the count and
    the faces whose loop crosses itself."""
    from matplotlib.path import Path as MplPath

    from .handover import glued_union

    faces0, uv0 = setup.grid.association.faces, setup.grid.association.uv
    x0 = setup.grid.points
    comp_of = setup.face_component
    moved_comps = {comp_of[f] for f in dcad.deformed_faces}
    moved_faces = {int(f) for f in np.flatnonzero(np.isin(comp_of, list(moved_comps)))}
    fixed = {int(f) for pair in setup.junction.pairs for f in pair} - moved_faces
    single = ((faces0 >= 0).sum(axis=1) == 1) & ((faces >= 0).sum(axis=1) == 1)
    covered, crossing = 0, []
    for f in sorted(fixed):
        union = glued_union(setup.cad, [f])
        sign = _glued_signs(setup, union, f)
        cand = np.flatnonzero(single & np.isin(faces0[:, 0], union))
        for loop in junction_loops(setup.junction, f, moved_faces, setup.grid.edges):
            _, su, sv = setup.cad.faces[f].evaluate(uv_on_face(faces0, uv0, f, loop), 1)
            n = np.cross(su, sv).sum(axis=0)
            n /= np.linalg.norm(n)
            e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
            e1 /= np.linalg.norm(e1)
            basis = np.c_[e1, np.cross(n, e1)]
            c = x0[loop].mean(axis=0)
            radius = float(np.linalg.norm(x0[loop] - c, axis=1).max())
            near = cand[np.linalg.norm(x0[cand] - c, axis=1) <= 1.5 * radius]
            if len(near):
                nv = np.empty((len(near), 3))
                for g in np.unique(faces0[near, 0]):
                    sel = faces0[near, 0] == g
                    _, a, b = setup.cad.faces[int(g)].evaluate(uv0[near[sel], 0], 1)
                    nv[sel] = sign[int(g)] * np.cross(a, b)
                nv /= np.maximum(np.linalg.norm(nv, axis=1, keepdims=True), 1e-300)
                # Signed: the far side of a fuselage thinner than 1.5 times
                # the footprint projects into the loop too (its normal is
                # the footprint's reversed), but the wing covers no part of it.
                near = near[nv @ n >= 0.5]
            old_loop, new_loop = (x0[loop] - c) @ basis, (points[loop] - c) @ basis
            if _self_crossing(new_loop) and not _self_crossing(old_loop):
                crossing.append(f)
            if len(near):
                before = MplPath(old_loop).contains_points((x0[near] - c) @ basis)
                after = MplPath(new_loop).contains_points((points[near] - c) @ basis)
                covered += int(np.sum(after & ~before))
    return covered, crossing


def _glued_signs(setup, union, face: int) -> dict:
    """{g: +1 or -1} for the faces of a glued ``union``: the sign that turns
    g's parametric normal S_u x S_v into ``face``'s side across the tangent
    seams between them (their parameterisations may run either way),
    measured at the input grid's vertices on both faces of each seam. A face
    reached by no such vertex keeps +1."""
    faces0, uv0 = setup.grid.association.faces, setup.grid.association.uv
    sign = {int(face): 1.0}
    todo = [int(face)]
    while todo:
        f = todo.pop()
        for g in union:
            g = int(g)
            if g in sign:
                continue
            both = np.flatnonzero(np.any(faces0 == f, axis=1) & np.any(faces0 == g, axis=1))
            if not len(both):
                continue
            _, a, b = setup.cad.faces[f].evaluate(uv_on_face(faces0, uv0, f, both), 1)
            _, c, d = setup.cad.faces[g].evaluate(uv_on_face(faces0, uv0, g, both), 1)
            dot = float(np.einsum("ij,ij->", np.cross(a, b), np.cross(c, d)))
            sign[g] = sign[f] * (1.0 if dot >= 0 else -1.0)
            todo.append(g)
    for g in union:
        sign.setdefault(int(g), 1.0)
    return sign


def _unwrap_path(uv: np.ndarray, period) -> np.ndarray:
    """A closed path's (u, v) made continuous across a closed face's seam
    (each vertex within half a period of the one before)."""
    out = np.array(uv, dtype=float)
    for k, per in enumerate(period):
        if per:
            d = np.diff(out[:, k])
            out[1:, k] = out[0, k] + np.cumsum(d - per * np.round(d / per))
    return out


def _inside(loop: np.ndarray, uv: np.ndarray, period) -> np.ndarray:
    """Points inside a (continuous) loop, also one period over in a
    periodic direction."""
    from itertools import product

    from matplotlib.path import Path as MplPath

    path = MplPath(loop)
    shifts = [[0.0] if not per else [-per, 0.0, per] for per in period]
    out = np.zeros(len(uv), dtype=bool)
    lo, hi = loop.min(axis=0), loop.max(axis=0)
    for du, dv in product(*shifts):
        q = uv + [du, dv]
        # Outside the loop's bounding box is outside the loop: the crossing
        # test only for the few points in it (the loop is a wing root's
        # footprint, the points a whole fuselage face).
        box = np.flatnonzero(np.all((q >= lo) & (q <= hi), axis=1))
        if len(box):
            out[box] |= path.contains_points(q[box])
    return out


def _self_crossing(loop: np.ndarray) -> bool:
    """Whether a closed (k, 2) polygon crosses itself (two of its segments
    that share no vertex intersect properly; compiled,
    :func:`cadadapt.grid._kernels.polygon_self_crossing`)."""
    from ..grid._kernels import polygon_self_crossing

    return bool(polygon_self_crossing(np.ascontiguousarray(loop, dtype=float)))


def folded_faces(cad, dcad, per_span: int = 8, min_per_dir: int = 64) -> list:
    """Deformed faces whose surface folds back on itself: the normal
    Su x Sv reverses (or vanishes) against the undeformed one somewhere in
    the trimmed face, sampled on a fine (u, v) grid (``per_span`` points per
    knot span, at least ``min_per_dir`` per direction). Such a deformation
    (a linear bump whose trailing-edge row is held curls the surface back
    within the last per cent of the chord) has no valid grid.

    Returns
    -------
    list of (int, (float, float))
        Each folded face and a (u, v) where it folds.
    """
    out = []
    for f in dcad.deformed_faces:
        # The undeformed face's samples and normals, made once per face.
        uv, n0 = cad.faces[f].grid_samples(per_span, min_per_dir)
        if not len(uv):
            continue
        _, su1, sv1 = dcad.faces[f].evaluate(uv, 1)
        n1 = np.cross(su1, sv1)
        scale = np.linalg.norm(n0, axis=1)
        # Where the undeformed surface is regular (not at a collapsed pole).
        regular = scale > 1e-9 * scale.max(initial=0.0)
        fold = regular & (np.einsum("ij,ij->i", n0, n1) <= 1e-12 * scale ** 2)
        if fold.any():
            k = int(np.flatnonzero(fold)[0])
            out.append((int(f), (float(uv[k, 0]), float(uv[k, 1]))))
    return out


def _unchanged(setup, dcad, faces, uv):
    """Which vertices the adaptation left as they were in the input, and
    which faces the deformation left as read.

    Returns
    -------
    same : (N,) bool
        Every face slot and (u, v) bit for bit the association's.
    kept : (F + 1,) bool
        ``dcad``'s face is the undeformed one itself; the last entry (face
        -1, none) True.
    """
    assoc = setup.grid.association
    # Slot by slot: reductions over the short axes of an (N, K, 2) array
    # cost several times more.
    same = np.ones(len(faces), dtype=bool)
    for slot in range(faces.shape[1]):
        same &= faces[:, slot] == assoc.faces[:, slot]
        for c in range(2):
            a, b = uv[:, slot, c], assoc.uv[:, slot, c]
            same &= (a == b) | (np.isnan(a) & np.isnan(b))
    kept = np.array([len(dcad.faces) == setup.cad.n_faces and dcad.faces[f] is setup.cad.faces[f]
                     for f in range(setup.cad.n_faces)] + [True])
    return same, kept


def _known_normals(setup, dcad, faces, uv):
    """The set-up's CAD normals of the triangles whose CAD normal the
    deformation cannot have changed (``known`` of
    :func:`~cadadapt.grid.cells.normal_signs`): every corner's face slots
    and (u, v) bit for bit the input's, and the face the normal was taken on
    the undeformed one itself (or none). The same inputs give the same
    normal; the triangles' own normals are still computed from the adapted
    points."""
    same, kept = _unchanged(setup, dcad, faces, uv)
    normals, face_of = setup.triangle_normals
    tri = setup.grid.triangles
    mask = same[tri[:, 0]] & same[tri[:, 1]] & same[tri[:, 2]] & kept[face_of]   # face -1 (none): the final True
    return mask, normals, face_of


def cad_distances(setup, dcad, points, uv=None, faces=None):
    """Fresh distance of every vertex to each of its components' deformed
    faces, independent of the association the adaptation moved it with.

    Each vertex is measured against the components it lies on in the input
    (:attr:`Setup.member`, found afresh, so an intersection vertex against
    both sides even where its association names one): the nearest trimmed
    face of each, by projection from the deformed faces' samples
    (:func:`~cadadapt.adaptation.associate.component_distances`). Trimming
    loops are those of the CAD as read, stale where the deformation moved
    the intersection: on deformed faces and on the faces that share an edge
    with a deformed face of another component, the band grows by the
    largest pole move; for the junction's own vertices (on the new
    intersection) those faces' trimming does not count. On every other face
    a foot beyond the trimming is measured to the face's boundary. A vertex
    the adaptation left bit for bit where it was, on faces and with nearest
    faces the deformation did not touch, keeps the input's distance, which
    bounds the fresh one from above (about three quarters of the 56k F6's
    vertices under the paper's bump).

    Parameters
    ----------
    setup : Setup
    dcad : CadModel
        The deformed CAD.
    points : (N, 3) float
        Adapted vertices.
    uv : (N, 3, 2) float, optional
        Their parameters in the association's slots: witnesses only, taken
        where a slot's point is on its trimmed deformed face within the
        input's distance (plus half the limit) of the vertex; every other
        (vertex, component) is projected afresh
        (:func:`~cadadapt.adaptation.associate.component_distances`).

    Returns
    -------
    distance : (N, C) float
        NaN where not a member.
    face : (N, C) int
        The nearest face of each component (-1 where none holds a foot point).
    """
    cad = setup.cad
    band = trim_band(dcad, setup.tolerances)
    deformed = list(dcad.deformed_faces)
    stale = set()
    if deformed:
        move = max(float(np.linalg.norm(dcad.faces[f].poles - cad.faces[f].poles, axis=-1).max()) for f in deformed)
        stale = set(deformed)
        for a, b in cad.shared_pairs:
            for x, y in ((a, b), (b, a)):
                if x in deformed and setup.face_component[x] != setup.face_component[y]:
                    stale.add(y)
        band[list(stale)] += move
    # Elsewhere the trimming stands: a foot beyond it is measured to the
    # face's boundary, not on the surface's extension.
    trimmed = ~np.isin(np.arange(dcad.n_faces), list(stale))
    tree = setup.seed_tree.deformed(dcad)
    # The adapted (u, v) are witnesses only: a point of a trimmed deformed
    # face within the input's distance (plus half the limit) of the vertex
    # shows it on that component; any other vertex is projected afresh.
    accept = setup.input_cad_distance + 0.5 * setup.tolerances.absolute("on_cad", dcad.size)
    witness = None if uv is None else (setup.grid.association.faces if faces is None else faces, uv)
    member = setup.member.copy()
    junction = np.zeros(len(points), dtype=bool)
    junction[setup.junction.vertices] = True
    member[junction] = False
    # A vertex the adaptation left where it was (its point, face slots and
    # (u, v) bit for bit the input's), whose faces and whose nearest face of
    # each of its components the deformation left as read, is no farther
    # from its components than in the input: that face and foot point are
    # still there, and the trimming counts them as before (or, where it is
    # stale, more loosely). It keeps the input's distance (an upper bound:
    # excess 0) instead of a measure that could only come out lower.
    unchanged = np.zeros(len(points), dtype=bool)
    if uv is not None:
        slots = setup.grid.association.faces if faces is None else faces
        same, kept = _unchanged(setup, dcad, slots, uv)
        p0 = setup.grid.points
        same &= (points[:, 0] == p0[:, 0]) & (points[:, 1] == p0[:, 1]) & (points[:, 2] == p0[:, 2])
        for slot in range(slots.shape[1]):
            same &= kept[slots[:, slot]]
        foot = setup.input_foot[0]
        for k in range(foot.shape[1]):
            # A member no face of which held the foot point: measured.
            same &= ~setup.member[:, k] | ((foot[:, k] >= 0) & kept[foot[:, k]])
        unchanged = same & ~junction
        member[unchanged] = False
    dist, face, _ = component_distances(dcad, points, tree, setup.component_faces, member, band,
                                        seeds=setup.input_foot, witness=witness, accept=accept,
                                        trimmed=trimmed, tolerances=setup.tolerances)
    dist[unchanged] = setup.input_cad_distance[unchanged]
    face[unchanged] = np.where(setup.member[unchanged], setup.input_foot[0][unchanged], -1)
    if junction.any():
        # The junction's vertices lie on the new intersection, which the
        # deformation moved off the trimming curves of the faces beside it
        # (a wing lifted on its fuselage leaves half its root inside the old
        # hole): on those faces their foot counts wherever it falls.
        jband = band.copy()
        jband[list(stale)] = np.inf
        only = np.zeros_like(member)
        only[junction] = setup.member[junction]
        dj, fj, _ = component_distances(dcad, points, tree, setup.component_faces, only, jband,
                                        seeds=setup.input_foot, witness=witness, accept=accept,
                                        trimmed=trimmed, tolerances=setup.tolerances)
        dist[junction], face[junction] = dj[junction], fj[junction]
    return dist, face


def check_surface(setup, dcad, points, uv, inter_info: dict, outside, moving, *, exempt=(),
                  faces=None) -> SurfaceCheck:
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
    faces : (N, 3) int, optional
        The working face slots where vertices changed face (handed over
        across a seam); default the association's.
    """
    L = dcad.size
    faces_in = faces
    faces = setup.grid.association.faces if faces is None else faces
    comps = setup.components
    moved_comps = {setup.face_component[int(f)] for f in dcad.deformed_faces}
    fresh, nearest = cad_distances(setup, dcad, points, uv, faces=faces_in)
    # Column by column (a reduction over the short axis of (N, C) costs
    # several times more); fmax leaves out a NaN, as nanmax does.
    member_d = np.where(setup.member, fresh, -np.inf)
    dist = member_d[:, 0].copy()
    for k in range(1, member_d.shape[1]):
        dist = np.fmax(dist, member_d[:, k])
    dist = dist.clip(0.0)
    per_face, per_component = {}, {}
    for k, c in enumerate(comps):
        idx = np.flatnonzero(setup.member[:, k])
        if not len(idx):
            continue
        per_component[c] = float(fresh[idx, k].max())
        f = nearest[idx, k].copy()
        # A vertex no face of its component holds counts on the face its
        # association gives it there (or the component's first face).
        lost = np.flatnonzero(f < 0)
        if len(lost):
            slots = faces[idx[lost]]
            own = np.where(np.isin(slots, setup.component_faces[k]), slots, -1).max(axis=1)
            f[lost] = np.where(own >= 0, own, setup.component_faces[k][0])
        for face, g in groups(f):
            per_face[face] = max(per_face.get(face, 0.0), float(fresh[idx[g], k].max()))
    # Off is what the adaptation added to the input's own distance from its
    # CAD (a file's gaps at seams, a mesher's edge tolerance, float32 grids),
    # component by component; exempt components are reported, not counted.
    # A seam vertex may be as far off as its edge's tolerance in the file
    # allows (the standing rule: on the CAD to 1e-10 L, or to the input's
    # own accuracy where coarser; a seam within it is not re-solved).
    tol_cad = setup.tolerances.absolute("on_cad", L)
    tol_int = setup.tolerances.absolute("intersection", L)
    limit = np.maximum(tol_cad, seam_tolerance(setup.cad, faces))
    counted = setup.member & ~np.isin(np.asarray(comps, dtype=object), list(exempt))[None, :]
    with np.errstate(invalid="ignore"):
        excess = np.where(counted, fresh - setup.input_cad_distance, -np.inf)
    excess = np.where(np.isnan(excess), -np.inf, excess)
    over = excess - limit[:, None]
    worst_i, worst_k = np.unravel_index(int(np.argmax(over)), over.shape) if over.size else (0, 0)
    worst = float(max(excess[worst_i, worst_k], 0.0)) if excess.size else 0.0
    worst_limit = float(limit[worst_i]) if len(limit) else tol_cad
    gap, gap_over = _gap(setup, dcad, uv, moving, faces, tol_cad)
    # A triangle whose corners are the input's bit for bit (points, slots,
    # (u, v)) on a face the deformation left has the input's sign: only the
    # others are measured.
    known, normals, face_of = _known_normals(setup, dcad, faces, uv)
    p0, tri = setup.grid.points, setup.grid.triangles
    still = (points[:, 0] == p0[:, 0]) & (points[:, 1] == p0[:, 1]) & (points[:, 2] == p0[:, 2])
    todo = np.flatnonzero(~(known & still[tri[:, 0]] & still[tri[:, 1]] & still[tri[:, 2]]))
    orient = normal_signs(dcad, points, tri[todo], faces, uv, known=(known[todo], normals[todo], face_of[todo]))
    n_inverted = int(np.sum(orient * setup.orientation[todo] < 0))
    n_covered, crossing = _covered(setup, dcad, uv, faces, points)
    q_after = setup.grid.quality(points)
    reasons, notes = [], []
    for c in exempt:
        if per_component.get(c, 0.0) > tol_cad:
            notes.append(f"component {c} is {per_component[c] / L:.1e} L off its CAD "
                         "(not re-projected, as asked)")
    if worst > worst_limit:
        where = (f"face {nearest[worst_i, worst_k]}" if nearest[worst_i, worst_k] >= 0
                 else "no face of it holds its foot point")
        what = "" if worst_limit <= tol_cad else ", its edge's tolerance in the file"
        reasons.append(f"vertex {worst_i} is {fresh[worst_i, worst_k] / L:.1e} L off the deformed component "
                       f"{comps[worst_k]} (nearest {where}), {worst / L:.1e} L farther than the input was (limit "
                       f"{worst_limit / L:.0e} L{what})")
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
    for f in crossing:
        reasons.append(f"the junction crosses itself on face {f}: this motion cannot be followed without "
                       "remeshing")
    if len(outside):
        reasons.append(f"{len(outside)} vertices would cross a patch boundary (outside their face's range)")
    if gap_over > 0:
        reasons.append(f"an edge between two faces of one component opened by {gap / L:.1e} L (more than "
                       f"{tol_cad / L:.0e} L and than its edge's tolerance in the file)")
    for f, (u, v) in folded_faces(setup.cad, dcad):
        reasons.append(f"the deformation folds face {f} back on itself (its normal reverses at "
                       f"(u, v) = ({u:.4g}, {v:.4g})): no grid can follow it")
    deviation = {"max": max(per_face.values(), default=0.0),
                 "limit": tol_cad, "input_max": float(np.nanmax(setup.input_cad_distance, initial=0.0)),
                 "max_over_L": max(per_face.values(), default=0.0) / L,
                 "per_face": per_face, "per_component": per_component,
                 # The fixed components' own line (the paper's RBF moves them off).
                 "moved_max": max((d for c, d in per_component.items() if c in moved_comps), default=0.0),
                 "fixed_max": max((d for c, d in per_component.items() if c not in moved_comps), default=0.0)}
    return SurfaceCheck(dist, deviation, n_inverted, n_covered, gap, q_after, reasons, notes)


def build_report(setup, method: str, dcad, inter_info: dict, outside, surface: SurfaceCheck | None, *,
                 rbf: dict | None = None, volume: dict | None = None, timings_s: dict | None = None,
                 derivatives: dict | None = None) -> Report:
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
    derivatives : dict, optional
        :attr:`Report.derivatives`.
    """
    comp_of = setup.face_component
    reasons = list(surface.reasons) if surface is not None else []
    deformations, told = _deformations(setup, dcad)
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
        notes=(list(surface.notes) if surface is not None else []) + told,
        rbf=rbf,
        volume=volume,
        timings_s=dict(timings_s or {}),
        deformations=deformations,
        component_source=setup.cad.component_source,
        units=dcad.units,
        derivatives=derivatives,
    )


def _deformations(setup, dcad) -> tuple[list, list]:
    """The report's ``deformations`` and what a user must be told about them:
    a deformation that asks for nothing, one whose seams held back more than
    half of what it would have moved (naming the held edges), one that moves
    an intersection the grid has no vertices on. Each such line is also a
    warning (on stderr from the command line).

    Returns
    -------
    list of dict, list of str
    """
    cad = setup.cad
    L = cad.size
    tol = setup.tolerances.absolute("on_cad", L)
    faces = setup.grid.association.faces
    n_faces = (faces >= 0).sum(axis=1)
    spacing = {}
    out, notes = [], []
    for r in dcad.deformation_records:
        ids = r["faces"]
        what = f"{r['where']} ({r['kind']} on face{'s' if len(ids) > 1 else ''} {', '.join(map(str, ids))})"
        out.append({"kind": r["kind"], "faces": list(ids), "requested_max": r["requested_max"],
                    "realised_max": r["realised_max"], "unheld_max": r["unheld_max"],
                    "held_edges": list(r["held_edges"])})
        if r["requested_max"] <= tol:
            notes.append(f"{what} moves no pole (largest pole displacement {r['requested_max']:.1e}): "
                         "nothing was deformed")
        elif r["held_edges"] and r["realised_max"] < 0.5 * r["unheld_max"]:
            held = "; ".join(f"edge {k} (faces {'-'.join(map(str, cad.shared_edges[k].faces))})"
                             for k in r["held_edges"])
            notes.append(f"{what}: holding its seams closed kept {r['realised_max']:.3g} of the "
                         f"{r['unheld_max']:.3g} model units it would move the surface (poles asked to move "
                         f"{r['requested_max']:.3g}); held: {held}")
        for e in cad.shared_edges:
            f = next((f for f in e.faces if f in ids), None)
            if e.kind != "intersection" or f is None:
                continue
            s = e.side(f)
            moved = float(np.linalg.norm(dcad.faces[f].evaluate(e.uv[s]) - cad.faces[f].evaluate(e.uv[s]),
                                         axis=1).max())
            # Vertices along it (on its two faces only): an edge some grid
            # spacings long with none has no vertices to move; its ends (the
            # model's corners, restored at set-up) do not count.
            on_both = np.any(faces == e.faces[0], axis=1) & np.any(faces == e.faces[1], axis=1) & (n_faces == 2)
            if f not in spacing:
                spacing[f] = _spacing(setup.grid, faces, f)
            if moved > tol and not on_both.any() and e.length > 3.0 * spacing[f]:
                notes.append(f"{what} moves the intersection of faces {e.faces[0]}-{e.faces[1]} (edge "
                             f"{e.index}) by {moved:.3g} model units, but the grid has no vertex on both "
                             "faces to move with it (re-associate the grid with this CAD)")
    for line in notes:
        log.warning("%s", line)
    return out, notes


def _spacing(grid, faces, f) -> float:
    """Median length of the grid's edges between vertices of face ``f``."""
    on = np.any(faces == f, axis=1)
    e = grid.edges
    e = e[on[e[:, 0]] & on[e[:, 1]]]
    if not len(e):
        return 0.0
    return float(np.median(np.linalg.norm(grid.points[e[:, 0]] - grid.points[e[:, 1]], axis=1)))
