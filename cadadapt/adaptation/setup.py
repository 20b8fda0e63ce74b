"""What both adaptation methods reuse for one associated surface grid.

:class:`Setup` is built once per (CAD, grid): the grid carrier, each
vertex's components, the moving intersection's vertices ordered into chains,
the cells' orientation against the CAD normals and the undeformed quality.
The NURBS and RBF methods each hold one (composition); an optimisation loop
that adapts the same grid many times pays for it once.

"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from ..grid.carrier import Association, SurfaceGrid
from ..grid.cells import normal_signs
from ..progress import stage
from ..tolerances import DEFAULT_TOLERANCES, Tolerances
from .associate import SeedTree
from .intersection import Junction
from .mismatch import check_association
from ..cad.pairs import spread
from .slots import distances, face_spread, positions, slot_derivatives

log = logging.getLogger(__name__)

__all__ = ["Setup", "as_surface_grid"]


def as_surface_grid(grid, cad, tolerances: Tolerances = DEFAULT_TOLERANCES) -> tuple[SurfaceGrid, float]:
    """The carrier of what the user holds, associated with ``cad``.

    Parameters
    ----------
    grid : SurfaceGrid or pyvista.DataSet
        A grid from :func:`cadadapt.load_grid`, :func:`cadadapt.mesh` or
        :func:`cadadapt.associate`, or the carrier itself. A grid without an
        association, or with vertices on no face, is associated by point
        inversion first.
    cad : CadModel

    Returns
    -------
    SurfaceGrid, float
        The carrier and the seconds spent associating (0 when it came associated).
    """
    carrier = grid if isinstance(grid, SurfaceGrid) else SurfaceGrid.from_pyvista(grid)
    if carrier.association.on_cad.all():
        return carrier, 0.0
    from .associate import invert_points

    t0 = time.perf_counter()
    log.info("associating %d vertices with the CAD (point inversion)", carrier.n_vertices)
    with stage("associate", f"associating {carrier.n_vertices:,} vertices with {cad.n_faces} faces"):
        inv = invert_points(cad, carrier.points, tolerances=tolerances)
    return carrier.with_points(carrier.points, inv.association), time.perf_counter() - t0


def complete_edges(cad, grid: SurfaceGrid, tolerances: Tolerances = DEFAULT_TOLERANCES) -> tuple[SurfaceGrid, int]:
    """Give a grid associated with one face per vertex the other faces of
    its vertices on edges, found by geometry.

    A grid carrying ``cad_face``/``cad_uv`` but no ``cad_face2`` (another
    tool's, a hand-made one) names one face even for the vertices on the
    wing-fuselage intersection: adapted as it is, those would move with one
    component only, off the other. When no vertex of the grid has a second
    face while the CAD has shared edges, the vertices are inverted
    (:func:`~cadadapt.adaptation.associate.invert_points`) and every vertex
    the inversion puts on two or three faces, its own among them, takes
    those faces and the (u, v) of their common point.

    Returns
    -------
    SurfaceGrid, int
        The grid (itself when nothing was missing) and how many vertices got
        faces.
    """
    from .associate import invert_points

    assoc = grid.association
    if not grid.n_vertices or not len(cad.shared_edges) or assoc.n_faces.max(initial=0) > 1:
        return grid, 0
    inv = invert_points(cad, grid.points, tolerances=tolerances, refuse=False).association
    own = assoc.faces[:, 0]
    more = (inv.n_faces >= 2) & (inv.faces == own[:, None]).any(axis=1)
    if not more.any():
        return grid, 0
    faces, uv = np.array(assoc.faces), np.array(assoc.uv)
    faces[more], uv[more] = inv.faces[more], inv.uv[more]
    log.info("the grid's association names one face per vertex: %d vertices on edges got their other faces "
             "by point inversion", int(more.sum()))
    return grid.with_points(grid.points, Association.from_slots(faces, uv)), int(more.sum())


def complete_corners(cad, grid: SurfaceGrid, tolerances: Tolerances = DEFAULT_TOLERANCES) -> tuple[SurfaceGrid, int]:
    """Give the grid's vertices at the model's corners all the faces that
    meet there (up to three).

    A grid whose association has two faces per vertex (another tool's, an
    older cadadapt's) leaves a corner where a wing's leading- or trailing-edge
    seam meets the fuselage on two wing faces: it would then move with the
    wing, off the fuselage. The CAD's own vertices where three faces meet
    (``cad.corner_points``) are matched to the nearest grid vertex within the
    association tolerance (or the file's edge tolerance, if larger); the
    missing faces are added, with (u, v) by OCCT's projection, and its
    parameters are solved on all of its faces (the vertex itself stays where
    the grid has it: its distance from the solved point is the input's own,
    carried by :attr:`Setup.offset`). Faces of other components than the
    vertex's first come first: the corner belongs to the junction.

    Returns
    -------
    SurfaceGrid, int
        The grid (itself when nothing was missing) and how many vertices got
        a face.
    """
    from scipy.spatial import cKDTree

    from ..cad.pairs import solve_points

    assoc = grid.association
    if not len(cad.corner_points) or not grid.n_vertices:
        return grid, 0
    radius = max(tolerances.absolute("association", cad.size), 2.0 * cad.edge_accuracy)
    # The nearest grid vertex of each corner within the radius: a tree over
    # the few corners finds the vertices near any of them (a tree over the
    # whole grid cost more than the rest of this).
    corners = np.asarray(cad.corner_points, dtype=float)
    # Only the vertices in the corners' box (grown by the radius) can be
    # within it of one: the tree is asked about those alone.
    lo, hi = corners.min(axis=0) - radius, corners.max(axis=0) + radius
    p = grid.points
    box = np.flatnonzero((p[:, 0] >= lo[0]) & (p[:, 0] <= hi[0]) & (p[:, 1] >= lo[1]) & (p[:, 1] <= hi[1])
                         & (p[:, 2] >= lo[2]) & (p[:, 2] <= hi[2]))
    dc, _ = cKDTree(corners).query(p[box], distance_upper_bound=radius)
    cand = box[np.isfinite(dc)]
    d, near = np.full(len(corners), np.inf), np.full(len(corners), grid.n_vertices)
    if len(cand):
        dist = np.linalg.norm(grid.points[cand][None, :, :] - corners[:, None, :], axis=2)
        best = np.argmin(dist, axis=1)
        nearest = dist[np.arange(len(corners)), best]
        d = np.where(nearest < radius, nearest, np.inf)         # the tree's own bound: strictly within
        near = cand[best]
    faces, uv = np.array(assoc.faces), np.array(assoc.uv)
    done = []
    for k in np.flatnonzero(np.isfinite(d)):
        v = int(near[k])
        have = [f for f in faces[v] if f >= 0]
        if len(have) >= faces.shape[1] or not set(have) <= set(cad.corner_faces[k]):
            continue
        first = cad.faces[have[0]].component if have else None
        missing = sorted(set(cad.corner_faces[k]) - set(have), key=lambda f: cad.faces[f].component == first)
        for f in missing[:faces.shape[1] - len(have)]:
            dist, fuv = cad.faces[f].project_occt(grid.points[v:v + 1])
            if not np.isfinite(dist[0]) or dist[0] > radius:
                continue
            slot = int((faces[v] >= 0).sum())
            faces[v, slot], uv[v, slot] = f, fuv[0]
        if (faces[v] >= 0).sum() > len(have):
            done.append(v)
    if not done:
        return grid, 0
    done = np.asarray(done)
    for n in (2, 3):
        sel = done[(faces[done] >= 0).sum(axis=1) == n]
        if len(sel):
            sol = solve_points(cad, faces[sel, :n], uv[sel, :n], tol=1e-4 * tolerances.absolute("intersection", cad.size),
                               max_iter=tolerances.newton_max_iter)
            uv[sel, :n] = sol.uv
    log.info("%d grid vertices at the model's corners got the faces their association lacked", len(done))
    return grid.with_points(grid.points, Association.from_slots(faces, uv)), len(done)


def settle_edges(cad, grid: SurfaceGrid, tolerances: Tolerances = DEFAULT_TOLERANCES) -> tuple[SurfaceGrid, int]:
    """Give the vertices on two or three faces parameters that meet.

    A grid associated by point inversion from single-precision coordinates
    (STL) carries, on an edge or at the intersection, (u, v) whose points
    are as far apart as its rounding (1e-8 L): the adaptation's Newton would
    close that on its first solve, deformation or not, and slide the vertex,
    and the two points would look like a file's gap (:attr:`Setup.apart`).
    Here the parameters are solved once on the undeformed CAD (the
    minimum-norm Newton of :func:`~cadadapt.cad.pairs.solve_points` from the
    grid's own), where the faces meet within the vertex's own accuracy
    (:func:`~cadadapt.adaptation.mismatch.association_bound`; where the
    faces meet at a shallow angle the common point may be a little along
    the edge from the foot points); the vertex itself stays where the grid
    has it (its distance from the common point is :attr:`Setup.offset`).
    Where the faces do not meet (a file's gap) the parameters are left.

    Returns
    -------
    SurfaceGrid, int
        The grid (itself when nothing changed) and how many vertices got
        new parameters.
    """
    from ..cad.pairs import solve_points
    from .mismatch import association_bound

    assoc = grid.association
    faces, uv = np.array(assoc.faces), np.array(assoc.uv)
    n = (faces >= 0).sum(axis=1)
    tol = 1e-2 * tolerances.absolute("intersection", cad.size)
    idx = np.flatnonzero(n >= 2)
    idx = idx[face_spread(cad, faces, uv, idx) > tol]
    if not len(idx):
        return grid, 0
    bound = association_bound(cad, grid.points, tolerances)
    done = []
    for k in (2, 3):
        sel = idx[n[idx] == k]
        if not len(sel):
            continue
        sol = solve_points(cad, faces[sel, :k], uv[sel, :k], tol=tol, max_iter=tolerances.newton_max_iter)
        ok = (sol.residual <= tol) & (np.linalg.norm(sol.points - grid.points[sel], axis=1) <= bound)
        uv[sel[ok], :k] = sol.uv[ok]
        done.append(sel[ok])
    done = np.concatenate(done) if done else np.zeros(0, dtype=int)
    if not len(done):
        return grid, 0
    log.info("%d vertices on edges got parameters that meet on all their faces", len(done))
    return grid.with_points(grid.points, Association.from_slots(faces, uv)), int(len(done))


def _reevaluated(cad, before: Association, after: Association, at: np.ndarray) -> np.ndarray:
    """:func:`~cadadapt.adaptation.slots.slot_derivatives` of ``after``,
    from ``at``, those of ``before``: only the vertices whose faces or
    (u, v) changed (the completions of the set-up give a few their other
    faces or settled parameters) are evaluated again."""
    same_uv = (before.uv == after.uv) | (np.isnan(before.uv) & np.isnan(after.uv))
    changed = np.flatnonzero(~(np.all(before.faces == after.faces, axis=1) & np.all(same_uv, axis=(1, 2))))
    out = np.array(at)
    out[:, changed] = slot_derivatives(cad, after.faces, after.uv, changed)
    return out


def trim_band(cad, tolerances: Tolerances = DEFAULT_TOLERANCES) -> np.ndarray:
    """(F,) how far outside its trimming a foot point may be and still count
    on the face, in the fresh distance measure: twice the association
    tolerance plus twice the face's own edge tolerance (model units)."""
    own = cad.pair_tolerance(np.arange(cad.n_faces), np.arange(cad.n_faces))
    return 2.0 * tolerances.absolute("association", cad.size) + 2.0 * own


def _components_of_vertices(cad, grid, tree, components, component_faces, face_component, input_distance,
                            tolerances, derivatives=None):
    """Which components each vertex lies on, and its fresh distance to them,
    on the undeformed CAD (see :attr:`Setup.member`); ``derivatives`` the
    slots' S, Su, Sv (:func:`~cadadapt.adaptation.slots.slot_derivatives`),
    when evaluated already."""
    from .associate import component_distances, grid_accuracy

    n, c = grid.n_vertices, len(components)
    L = cad.size
    assoc = grid.association
    faces = assoc.faces
    # Each face's component column, as integers: a dictionary look-up per
    # vertex cost more than the rest of this.
    comp_index = {name: k for k, name in enumerate(components)}
    face_col = np.array([comp_index[name] for name in face_component], dtype=np.int64)
    named = np.zeros((n, c), dtype=bool)
    for slot in range(faces.shape[1]):
        has = np.flatnonzero(faces[:, slot] >= 0)
        named[has, face_col[faces[has, slot]]] = True
    witness = (assoc.faces, assoc.uv) if derivatives is None else (assoc.faces, assoc.uv, derivatives)
    band = trim_band(cad, tolerances)
    cap = tolerances.absolute("association", L)
    # A witness within a hundredth of the on-CAD tolerance stands alone (the
    # projection could lower it by no more: rounding, for most vertices).
    accept = np.full((n, c), 1e-2 * tolerances.absolute("on_cad", L))
    d0, face0, uv0 = component_distances(cad, grid.points, tree, component_faces, named, band, witness=witness,
                                         accept=accept, tolerances=tolerances)
    # The components the association names bound each vertex's nearest
    # distance from above; another one is a member only within the slack
    # below of that bound, so it is measured only where it may come that
    # near (at the junction), not for every vertex of the wing against the
    # whole fuselage. The accuracy of the bound is at least that of the
    # nearest distance (it grows with the distances it is given).
    bound = np.min(np.where(named & np.isfinite(d0), d0, np.inf), axis=1)
    upper = grid_accuracy(grid.points, bound, cap) if np.isfinite(bound).all() else np.full(n, cap)
    beyond = bound + 2.0 * cad.edge_tolerance + 2.0 * upper + 1e-9 * L
    d1, face1, uv1 = component_distances(cad, grid.points, tree, component_faces, ~named, band, beyond=beyond,
                                         tolerances=tolerances)
    d0, face0, uv0 = np.where(named, d0, d1), np.where(named, face0, face1), np.where(named[..., None], uv0, uv1)
    nearest = np.min(np.where(np.isfinite(d0), d0, np.inf), axis=1)
    accuracy = grid_accuracy(grid.points, nearest, cap)
    # On a component: as close to it as to the nearest one, to the vertex's
    # own accuracy (the file's edge tolerance, the grid's precision).
    member = np.isfinite(d0) & (d0 <= nearest[:, None] + 2.0 * cad.edge_tolerance + 2.0 * accuracy[:, None]
                                + 1e-9 * L)
    for slot in range(faces.shape[1]):
        has = np.flatnonzero(faces[:, slot] >= 0)
        cols = face_col[faces[has, slot]]
        fresh = member[has, cols]
        member[has, cols] = True
        # A component the association names but the fresh measure did not
        # find a face of: the association's own distance stands for it.
        assoc_d = input_distance[has, slot]
        d0[has[~fresh], cols[~fresh]] = np.where(np.isfinite(d0[has[~fresh], cols[~fresh]]),
                                                 np.fmax(d0[has[~fresh], cols[~fresh]], assoc_d[~fresh]),
                                                 assoc_d[~fresh])
    return member, np.where(member, d0, np.nan), (face0, uv0)


@dataclass(frozen=True, eq=False)
class Setup:
    """The set-up of one associated grid, shared by the NURBS and RBF methods.

    Attributes
    ----------
    cad : CadModel
        The undeformed CAD the grid is associated with.
    grid : SurfaceGrid
        Every vertex on a face.
    tolerances : Tolerances
    face_component : (F,) object
        Component name of each face.
    junction : Junction
        The vertices on two faces of different components, in chains.
    orientation : (T,) float
        Sign of each triangle's normal against the CAD normal, undeformed.
    triangle_normals : ((T, 3) float, (T,) int)
        The unit CAD normal each sign was taken against and its face (-1:
        none; :func:`~cadadapt.grid.cells.normal_signs`): the check reuses
        it for the triangles whose corners' faces and (u, v) a deformation
        leaves exactly as they were, on a face it did not deform.
    quality : dict
        Cell quality of the undeformed grid (:func:`cadadapt.grid.cells.quality`).
    input_distance : (N, 3) float
        How far each vertex already is from each of its faces on the
        undeformed CAD (by projection from its (u, v); NaN in empty slots).
    seed_tree : SeedTree
        Samples of the undeformed CAD's faces (the check re-evaluates the
        deformed ones at the same (u, v)).
    components : tuple of str
        The CAD's components, in the order of the columns below.
    component_faces : tuple of (k,) int
        The faces of each component.
    member : (N, C) bool
        The components each vertex lies on, measured afresh on the
        undeformed CAD (:func:`~cadadapt.adaptation.associate.component_distances`),
        not read from the association (a junction vertex the association
        gave one face only is still on both components), joined with the
        association's own.
    input_cad_distance : (N, C) float
        That fresh distance of each vertex to each of its components on the
        undeformed CAD (NaN where not a member): the input's own accuracy,
        which the validity check discounts. A projection; the association's
        (u, v) only lower it, and stand alone only where they put the vertex
        within a hundredth of the on-CAD tolerance of its face (1e-12 L: an
        edge vertex's (u, v) are its faces' common point, which may lie
        along the edge from it).
    input_foot : ((N, C) int, (N, C, 2) float)
        The nearest face of each component and the foot point on it, from
        that measure: the check's seeds on the deformed CAD (fewer
        iterations than from the samples; never the association's (u, v)).
        Only the components a vertex is on are measured to the end: for the
        others the face may be -1 or not the nearest.
    offset : (N, 3) float
        Each vertex minus the point its (u, v) give on the undeformed CAD
        (:func:`~cadadapt.adaptation.slots.positions`): the float32
        rounding of an STL grid, a file's gap at an edge, and for a grid
        cadadapt meshed zero at most vertices, but not at an edge vertex
        whose (u, v) are its faces' common point along the edge from it
        (7.7e-6 L at the ONERA M6's wing tip, where two faces meet at a
        shallow angle). A vertex all of whose faces a deformation leaves as they
        were keeps it (:meth:`offsets`), so it keeps its own accuracy and a
        zero deformation gives the input back exactly.
    apart : (N,) bool
        Vertices on several faces whose points at their (u, v) do not meet
        (a file's gap at an edge, wider than the intersection tolerance):
        where the vertex sits between them is the input's, and it keeps its
        offset however the faces move.
    n_corners_completed : int
        Vertices at the model's corners that got faces their association
        lacked (:func:`complete_corners`).
    timings_s : dict
        ``associate`` (0 when the grid came associated) and ``setup``.
    """

    cad: object
    grid: SurfaceGrid
    tolerances: Tolerances
    face_component: np.ndarray
    junction: Junction
    orientation: np.ndarray
    triangle_normals: tuple
    quality: dict
    input_distance: np.ndarray
    seed_tree: object
    components: tuple
    component_faces: tuple
    member: np.ndarray
    input_cad_distance: np.ndarray
    input_foot: tuple
    offset: np.ndarray
    apart: np.ndarray
    n_corners_completed: int
    timings_s: dict

    @classmethod
    def build(cls, cad, grid, tolerances: Tolerances = DEFAULT_TOLERANCES) -> "Setup":
        """Set up ``grid`` (anything :func:`as_surface_grid` takes) on ``cad``."""
        carrier, t_assoc = as_surface_grid(grid, cad, tolerances)
        t0 = time.perf_counter()
        # S, Su and Sv of every slot, once: the association's check, the
        # vertices' positions, their distances from their faces, the
        # components' witnesses and the seams' spread all take them.
        given = carrier.association
        at = slot_derivatives(cad, given.faces, given.uv) if given.faces.max(initial=-1) < cad.n_faces else None
        # Before any work: a grid associated with another CAD (another
        # file's faces or (u, v), other units) is refused, not adapted into
        # that other shape.
        check_association(cad, carrier, tolerances, at=None if at is None else at[0])
        completed = carrier
        carrier, _ = complete_edges(cad, carrier, tolerances)
        carrier, n_completed = complete_corners(cad, carrier, tolerances)
        carrier, _ = settle_edges(cad, carrier, tolerances)
        face_component = np.array([f.component for f in cad.faces], dtype=object)
        assoc = carrier.association
        if carrier is not completed:
            at = _reevaluated(cad, given, assoc, at)
        # Where the (u, v) put the vertices: what the adaptation moves (the
        # chains' spacing is measured there, not on the input's rounding).
        exact = positions(cad, assoc.faces, assoc.uv, at=at[0])
        # The grid's edges, once: the junction's chains and the smoothing's
        # springs both need them (with_points hands them on).
        carrier.edges
        junction = Junction.build(carrier.with_points(exact), face_component)
        orientation, *triangle_normals = normal_signs(cad, carrier.points, carrier.triangles, assoc.faces, assoc.uv,
                                                      return_normals=True)
        for a in (orientation, *triangle_normals):
            a.setflags(write=False)
        quality = carrier.quality()
        input_distance = distances(cad, assoc.faces, assoc.uv, carrier.points, at=at[0])
        tree = SeedTree.of(cad)
        components = tuple(dict.fromkeys(face_component.tolist()))
        component_faces = tuple(np.flatnonzero(face_component == c) for c in components)
        member, input_cad, input_foot = _components_of_vertices(cad, carrier, tree, components, component_faces,
                                                    face_component, input_distance, tolerances, at)
        offset = carrier.points - exact
        apart = np.zeros(carrier.n_vertices, dtype=bool)
        multi = np.flatnonzero(assoc.n_faces >= 2)
        apart[multi] = spread(at[0][multi]) > tolerances.absolute("intersection", cad.size)
        for a in (offset, apart):
            a.setflags(write=False)
        return cls(cad, carrier, tolerances, face_component, junction, orientation, tuple(triangle_normals), quality, input_distance,
                   tree, components, component_faces, member, input_cad, input_foot, offset, apart,
                   n_completed, {"associate": t_assoc, "setup": time.perf_counter() - t0})

    @property
    def n_vertices(self) -> int:
        return self.grid.n_vertices

    def offsets(self, dcad, idx=None) -> np.ndarray:
        """What to add to S(u, v) on ``dcad`` to place each vertex: its own
        :attr:`offset` where every face it lies on is as it was (the same
        poles) or its faces are :attr:`apart`, zero elsewhere.

        A vertex on unchanged faces keeps its distance from them, whatever
        its (u, v) do (sliding on a single face, it is off the surface by
        the offset's normal part, no more); a zero deformation gives the
        input back. A vertex on a deformed face is put on it, as every
        computed vertex is: the input's rounding is not carried onto a
        surface that moved (at an edge it would not stay as close to both
        faces), and on the CAD it is no farther from it than it was. Between
        faces that do not meet, the vertex keeps its place between them.

        Parameters
        ----------
        dcad : CadModel
            The deformed CAD.
        idx : (n,) int, optional
            Vertices (default: all).

        Returns
        -------
        (n, 3) float
        """
        idx = np.arange(self.n_vertices) if idx is None else np.asarray(idx)
        same = np.array([a is b or np.array_equal(a.poles, b.poles) for a, b in zip(self.cad.faces, dcad.faces)]
                        + [True])                                 # the last for empty slots (-1)
        faces = self.grid.association.faces[idx]
        keep = same[faces].all(axis=1) | self.apart[idx]
        return np.where(keep[:, None], self.offset[idx], 0.0)

    def vertex_components(self, slot: int) -> np.ndarray:
        """(N,) object: component of each vertex's face in ``slot`` (None where empty)."""
        f = self.grid.association.faces[:, slot]
        out = np.full(len(f), None, dtype=object)
        out[f >= 0] = self.face_component[f[f >= 0]]
        return out

    def moving(self, deformed_faces) -> np.ndarray:
        """The junction vertices with a deformed face on one side: the part
        of the intersection that moves."""
        j = self.junction.vertices
        faces = self.grid.association.faces[j]
        return j[np.isin(faces, np.asarray(list(deformed_faces), dtype=int)).any(axis=1)]
