"""RBF adaptation of a surface grid (the paper's method 2, section 3), with
the fixed components kept on their CAD.

The paper moves the grid by a volume spline (eq. 11-17) whose centres are
the vertices of the deformed component, with displacements known exactly
from the deformed CAD. The fixed component's vertices near the junction are
interpolated and so leave their CAD ("the fuselage was slightly deformed
from its original geometry"). Here, by default:

1. the moving intersection is re-found on both deformed surfaces by the
   NURBS method's Newton (eq. 4-6 and the quadratic finish), and its
   vertices keep their spacing along the new curve;
2. the centres are the moved component's vertices (exact CAD displacement),
   the intersection vertices (their new position), and zero-displacement
   centres on the fixed components far from the junction and on their
   edges, so the grid re-arranges only around the junction;
   the greedy reduction of :mod:`cadadapt.rbf` keeps the centres that matter;
3. the fixed components' vertices near the junction, the moved
   component's vertices in the band the intersection slid across, and
   those near a seam or corner vertex of the moved component that slid
   along its edge (the seams leaving a moving corner slide with it), move
   by the interpolated displacement and are then projected back onto their
   face (deformed or not), seeded by their old (u, v).

``reproject=False`` is the paper's plain RBF: the intersection vertices
follow the moved component's (u, v) and nothing is projected; the report
still gives every component's distance to its CAD.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..cad.pairs import beyond, surface_range
from ..cad.project import project_to_face
from ..grid.carrier import SurfaceGrid
from ..progress import stage
from ..tolerances import DEFAULT_TOLERANCES, Tolerances
from . import intersection
from .deform import deform_cad
from .rbf import Factors, LinearPlan, RBFOptions, _reduce
from .result import Result, finish
from .setup import Setup
from .slots import evaluate_slot, positions, slot_points

log = logging.getLogger(__name__)

__all__ = ["RBFAdapter", "RBFProblem"]


@dataclass(frozen=True, eq=False)
class RBFProblem:
    """One RBF interpolation of the method: where the displacement is known
    and where it is wanted.

    Attributes
    ----------
    candidates : (n,) int
        Vertices whose displacement is known and that may become centres
        (those within the radius of an interpolated vertex).
    targets : (m,) int
        Vertices moved by the interpolated displacement.
    known : (N, 3) float
        The known displacement of every vertex (zero on the fixed
        components, exact on the moved one, the new junction).
    radius : float
        Fixed vertices farther than this from the moving junction keep
        their place (zero-displacement centres).
    slide : float
        How far the junction slid across the moved component.
    """

    candidates: np.ndarray
    targets: np.ndarray
    known: np.ndarray
    radius: float
    slide: float

    def arrays(self, points0):
        """(centres, values, targets): the candidates' positions and known
        displacements and the targets' positions (a dense reference takes these)."""
        return points0[self.candidates], self.known[self.candidates], points0[self.targets]


@dataclass
class _Plan:
    """The last reduction's candidates, targets and greedy centres (and
    its factorisations), and its factorised coupling route once the same
    sets come again."""

    candidates: np.ndarray
    targets: np.ndarray
    selected: np.ndarray
    options: RBFOptions
    factors: Factors | None = None
    plan: LinearPlan | None = None


@dataclass
class _Near:
    """The geometric queries of the last :meth:`RBFAdapter._problem` on the
    undeformed grid, each with what it was asked for: with a fixed radius
    an optimisation loop asks the same again every step (0.05 s of a 0.3 s
    adaptation of the 56k F6 grid, 0.3-0.45 s at 219k), so they are looked up.

    Attributes
    ----------
    moving : (n,) int
        The moving junction's vertices.
    radius : float
    d_moving : (N,) float
        Every vertex's distance to the nearest of ``moving`` (inf beyond ``radius``).
    slid : (k,) int or None
        The slid seam vertices of :meth:`RBFAdapter._seam_band`.
    reach : (k,) float or None
        Their reach.
    near_slid : (N,) bool or None
        The eligible vertices within ``reach`` of them (eligible: ``eligible``).
    eligible : (N,) bool or None
    free : (N,) bool or None
        The interpolated vertices.
    candidates : (m,) int or None
        The known vertices within ``radius`` of one of ``free``.
    """

    moving: np.ndarray
    radius: float
    d_moving: np.ndarray
    slid: np.ndarray | None = None
    reach: np.ndarray | None = None
    eligible: np.ndarray | None = None
    near_slid: np.ndarray | None = None
    free: np.ndarray | None = None
    candidates: np.ndarray | None = None


def spec_key(deformations) -> tuple:
    """A hashable, exact copy of a deformation spec (kind, faces, component
    and every parameter, arrays by their bytes): two specs have the same key
    exactly when adapt would do the same with them (the design vector is
    among the parameters)."""
    def frozen(v):
        if isinstance(v, dict):
            return tuple(sorted((k, frozen(x)) for k, x in v.items()))
        if isinstance(v, (np.ndarray, list, tuple)):
            try:
                a = np.asarray(v)
            except ValueError:                         # ragged: element by element
                a = None
            if a is not None and a.dtype.kind in "biuf":
                return ("array", a.shape, a.dtype.str, a.tobytes())
            return tuple(frozen(x) for x in v)
        return v

    return tuple((d.kind, d.faces, d.component, frozen(d.params)) for d in deformations)


@dataclass(frozen=True, eq=False)
class Adapted:
    """What the last re-projecting :meth:`RBFAdapter.adapt` computed, kept
    for :meth:`RBFAdapter.jvp` and :meth:`RBFAdapter.vjp` at the same design
    (their primal: the deformed CAD, the interpolation problem and its
    solution, the re-projection's foot points), so that they differentiate
    exactly the points adapt returned and do not solve them again.

    Attributes
    ----------
    key : tuple
        :func:`spec_key` of the spec adapted.
    dcad : CadModel
        The deformed CAD.
    problem : RBFProblem
    plan : _Plan or None
        The reduction the interpolation used (valid while it is the
        adapter's own).
    interpolated : (m, 3) float
        The targets' interpolated positions, before the re-projection.
    feet : tuple of (int, (k,) int, (k,) int, (k, 2) float)
        Per face of the targets: the face, the rows of ``problem.targets``
        on it, the vertices and their foot points' (u, v).
    n_outside : int
        Foot points stopped at their face's parameter bound.
    """

    key: tuple
    dcad: object
    problem: RBFProblem
    plan: _Plan | None
    interpolated: np.ndarray
    feet: tuple
    n_outside: int


class RBFAdapter:
    """Reusable RBF adaptation of one surface grid.

    Parameters
    ----------
    cad : CadModel
    grid : pyvista.DataSet or SurfaceGrid
        As for :class:`cadadapt.adaptation.nurbs.Adapter`.
    tolerances : Tolerances
    options : RBFOptions
        Kernel, greedy tolerance, centres (:class:`cadadapt.adaptation.rbf.RBFOptions`).

    Attributes
    ----------
    setup : Setup
        The set-up shared with the NURBS method (no spring systems here).
    options : RBFOptions
    volume_state : tuple or None
        As :attr:`cadadapt.Adapter.volume_state`.
    adapted : Adapted or None
        The last re-projecting adaptation of a spec (:meth:`adapted_for`).
    """

    method = "rbf"
    volume_state: tuple | None = None
    adapted: Adapted | None = None
    _near: _Near | None = None

    def __init__(self, cad, grid, *, tolerances: Tolerances = DEFAULT_TOLERANCES,
                 options: RBFOptions = RBFOptions()):
        with stage("adapt", "setting up the RBF method (edges, junction)"):
            self.setup = Setup.build(cad, grid, tolerances)
        self.options = options
        self._plan: _Plan | None = None
        self.adapted = None
        self._near = None

    @classmethod
    def from_arrays(cls, cad, points, cells, cad_face, cad_uv, cad_face2=None, cad_uv2=None, cad_face3=None,
                    cad_uv3=None, **kwargs):
        """The adapter of plain arrays (see :meth:`cadadapt.Adapter.from_arrays`)."""
        return cls(cad, SurfaceGrid.from_arrays(points, cells, cad_face, cad_uv, cad_face2, cad_uv2, cad_face3,
                                                cad_uv3), **kwargs)

    @property
    def grid(self) -> SurfaceGrid:
        """The (undeformed) grid this adapter works on."""
        return self.setup.grid

    def fresh(self) -> "RBFAdapter":
        """An adapter sharing this one's set-up but not its last reduction.

        This adapter reuses the greedy centres of its last deformation when
        the next one has the same candidates and targets (an optimisation
        loop's small steps), which changes the result within the greedy
        tolerance; the fresh one reduces afresh, as a new adapter does, so
        its result is that of one ``cadadapt adapt`` run (what a sweep of
        independent cases needs)."""
        new = RBFAdapter.__new__(RBFAdapter)
        new.setup, new.options, new._plan, new.volume_state, new.adapted = self.setup, self.options, None, None, None
        new._near = None
        return new

    def adapt(self, deformations=None, *, deformed_cad=None, check: bool = True, reproject: bool = True,
              volume=None, volume_options=None, volume_name: str = "volume grid", raise_invalid: bool = False,
              timings: dict | None = None) -> Result:
        """Adapt the grid to ``deformations`` (or to an already deformed CAD).

        Parameters
        ----------
        deformations : list of Deformation
        deformed_cad : CadModel, optional
        check : bool
            Run the checks.
        reproject : bool
            Put the interpolated vertices back on their faces and re-solve
            the intersection (default); False is the paper's plain RBF.
        volume, volume_options, volume_name, raise_invalid, timings
            As for :meth:`cadadapt.adaptation.nurbs.Adapter.adapt`.

        Returns
        -------
        Result
            ``report.rbf`` gives the interpolation's figures.
        """
        s = self.setup
        t = {}
        t0 = time.perf_counter()
        dcad = deformed_cad if deformed_cad is not None else deform_cad(s.cad, deformations or [])
        t["deform"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        uv = np.array(s.grid.association.uv)
        moving = s.moving(dcad.deformed_faces)
        exact, carried, inter_info = self._junction(dcad, uv, moving, reproject)
        t["intersection"] = time.perf_counter() - t1

        t2 = time.perf_counter()
        problem = self._problem(dcad, exact, carried, moving, reproject)
        points = s.grid.points + problem.known
        info = {"kernel": self.options.kernel, "reproject": bool(reproject), "radius": problem.radius,
                "intersection_slide": problem.slide, "n_interpolated": int(len(problem.targets)),
                "n_candidates": int(len(problem.candidates)), "n_centres": 0, "max_error": 0.0,
                "tolerance": self.options.tolerance}
        if len(problem.targets):
            with stage("adapt", f"RBF: reducing and solving for {len(problem.targets):,} vertices"):
                h = self._interpolate(problem, dcad.size, info)
            points[problem.targets] = s.grid.points[problem.targets] + h
        t["rbf"] = time.perf_counter() - t2

        # Back onto the CAD: every interpolated vertex onto its own face.
        t3 = time.perf_counter()
        faces = s.grid.association.faces
        idx = problem.targets
        interpolated = points[idx].copy()
        outside, feet = [], []
        for f in np.unique(faces[idx, 0]):
            rows = np.flatnonzero(faces[idx, 0] == f)
            sel = idx[rows]
            face = dcad.faces[f]
            new_uv, _ = project_to_face(face, points[sel], uv[sel, 0], tol_dist=1e-15 * dcad.size)
            outside.extend(sel[_clamped(face, new_uv, uv[sel, 0])].tolist())
            uv[sel, 0] = new_uv
            feet.append((int(f), rows, sel, new_uv))
            if reproject:
                points[sel] = face.evaluate(new_uv) + s.offsets(dcad, sel)
        t["smooth"] = time.perf_counter() - t3
        # Kept for jvp/vjp at this design (the derivatives replay only what
        # they must); an adaptation they do not differentiate keeps nothing.
        self.adapted = (Adapted(spec_key(deformations or []), dcad, problem, self._plan, interpolated, tuple(feet),
                                len(outside)) if reproject and deformed_cad is None else None)
        exempt = () if reproject else sorted(set(s.face_component) - {s.face_component[f] for f in
                                                                       dcad.deformed_faces})
        from .derivatives import adapt_flags

        outside = np.asarray(sorted(outside), dtype=int)
        derivatives = adapt_flags(s, deformations if deformed_cad is None else None, dcad, inter_info, outside)
        if not reproject:
            derivatives = {**derivatives, "differentiable": None,
                           "reasons": ["jvp/vjp differentiate the re-projecting adaptation (reproject=True) only"]}
        return finish(self, dcad, points, uv, inter_info, outside, moving,
                      check=check, volume=volume, volume_options=volume_options, volume_name=volume_name,
                      raise_invalid=raise_invalid, timings=t, before=timings, t_start=t0, exempt=exempt, rbf=info,
                      derivatives=derivatives)

    def problem(self, deformations=None, *, deformed_cad=None, reproject: bool = True) -> RBFProblem:
        """The interpolation :meth:`adapt` solves for ``deformations``: its
        candidate centres, known displacements and targets (e.g. to compare
        the reduced interpolant with a dense one)."""
        dcad = deformed_cad if deformed_cad is not None else deform_cad(self.setup.cad, deformations or [])
        uv = np.array(self.setup.grid.association.uv)
        moving = self.setup.moving(dcad.deformed_faces)
        exact, carried, _ = self._junction(dcad, uv, moving, reproject)
        return self._problem(dcad, exact, carried, moving, reproject)

    # ------------------------------------------------------------ derivatives
    def adapted_for(self, deformations) -> Adapted | None:
        """:attr:`adapted` when it is of ``deformations`` (the same spec and
        design vector, exactly) and its reduction is still this adapter's;
        None otherwise (jvp and vjp then solve the primal themselves)."""
        last = self.adapted
        if last is None or last.plan is not self._plan or last.key != spec_key(deformations):
            return None
        return last

    def linear_plan(self, problem: RBFProblem, dcad) -> LinearPlan:
        """The interpolation :meth:`adapt` applies to ``problem``, as the
        linear map it is once its greedy centres are chosen (eq. 16, route
        a): the last reduction's centres when the candidates and targets are
        the same (as adapt reuses them), a new reduction otherwise."""
        last = self._plan
        if last is None or not (np.array_equal(last.candidates, problem.candidates)
                                and np.array_equal(last.targets, problem.targets)):
            self._interpolate(problem, dcad.size, {})
            last = self._plan
        return self._linear(last, self.options.for_model(dcad.size))

    def _linear(self, last: _Plan, options: RBFOptions) -> LinearPlan:
        """The factorised coupling route of the reduction ``last``, made once:
        with the reduction's own factorisations where its settings were these
        (a support taken from the model size may have moved)."""
        if last.plan is None:
            points0 = self.setup.grid.points
            reuse = last.factors if last.options == options else None
            last.plan = LinearPlan(points0[last.candidates], points0[last.targets], last.selected, options, reuse)
            last.factors = None                      # held by the plan now
        return last.plan

    def jacobian(self, deformations):
        """The adapted points (N, 3), their derivative (N, 3, n) with respect
        to the design vector and the report, as for
        :meth:`cadadapt.Adapter.jacobian` (the re-projecting adaptation)."""
        from .derivatives import pole_jacobian, rbf_replay

        state = self.adapted_for(deformations)
        dpoles, dcad = pole_jacobian(self.setup.cad, deformations, dcad=state.dcad if state is not None else None)
        n = next(iter(dpoles.values())).shape[-1] if dpoles else 0
        return rbf_replay(self, dcad, dpoles, n, state)

    def jvp(self, deformations, dx, *, volume=None, volume_options=None, volume_name: str = "volume grid",
            return_report: bool = False):
        """Derivative (N, 3) of the adapted points along the design direction
        ``dx`` (n,) (:func:`cadadapt.design_vector`), no finite differences.

        Of the re-projecting adaptation (``reproject=True``), on its smooth
        branch: the seams and the moving intersection as for the NURBS
        method (:meth:`cadadapt.Adapter.jvp`), the known displacements
        through the interpolation's linear map G = A_as C_ss^-1 (eq. 16; its
        greedy centres, candidates and interpolated vertices held: fix
        ``RBFOptions.fixed_radius`` so that they stay the same in a loop),
        and the re-projection by the implicit derivative of the foot point's
        conditions (S - X) . S_u = (S - X) . S_v = 0. Not differentiable
        (said in the report): the cases of the NURBS method, and a foot
        point stopped at its face's parameter bound. With ``volume`` (and
        ``volume_options``, ``volume_name``), also the volume's nodes, as
        for :meth:`cadadapt.Adapter.jvp`: returns (surface, volume) tangents.

        After :meth:`adapt` of the same spec (and design vector), its primal
        is reused (:attr:`adapted`): the deformed CAD, the interpolation and
        the foot points are not solved again, and the derivative is that of
        the very points adapt returned.
        """
        from .derivatives import pole_jacobian, rbf_replay
        from .nurbs import _design_array, _with_volume_tangent

        dx = _design_array(deformations, dx)
        state = self.adapted_for(deformations)
        tang, dcad = pole_jacobian(self.setup.cad, deformations, seed=dx[:, None],
                                   dcad=state.dcad if state is not None else None)
        pts, dpts, report = rbf_replay(self, dcad, tang, 1, state)
        return _with_volume_tangent(self, pts, dpts, report, volume, volume_options, volume_name, return_report)

    def vjp(self, deformations, w, *, volume=None, w_volume=None, volume_options=None,
            volume_name: str = "volume grid", return_report: bool = False):
        """Gradient (n,) of ``sum(w * points)`` for w (N, 3): the transpose
        of :meth:`jvp` by a reverse pass (the re-projection transposed, the
        interpolation by G^T = C_ss^-T A_as^T, the positions by the
        transposed spline basis). With ``volume`` and ``w_volume`` (V, 3),
        of ``sum(w * points) + sum(w_volume * nodes)``, as for
        :meth:`cadadapt.Adapter.vjp`. Reuses adapt's primal as :meth:`jvp`."""
        from .derivatives import rbf_reverse
        from .nurbs import _volume_weights

        w, extra, finish_report = _volume_weights(self, w, volume, w_volume, volume_options, volume_name)
        g, report = rbf_reverse(self, deformations, w, extra)
        report = finish_report(report)
        return (g, report) if return_report else g

    # ------------------------------------------------------------------ steps
    def _junction(self, dcad, uv, moving, reproject):
        """Positions from (u, v) on the deformed CAD and the moving junction's
        new positions: re-solved on both faces, or (the paper's plain RBF)
        where the moved face's (u, v) put them.

        Returns
        -------
        exact : (N, 3) float
            Every vertex at its (u, v) after the solve (the seams it slid
            along with the corners at their new place).
        carried : (n, 3) float
            The moving junction vertices where the moved face's (u, v)
            carried them, before the solve (how far the junction slid across
            the moved component is measured from there).
        inter_info : dict
        """
        s = self.setup
        faces = s.grid.association.faces
        seams = intersection.close_seams(s, dcad, uv)
        carried = positions(dcad, faces[moving], uv[moving]) + s.offsets(dcad, moving)
        deformed = np.asarray(dcad.deformed_faces, dtype=int)
        if reproject:
            inter_info = intersection.solve(s, dcad, uv, moving)
        else:
            # The first face of the pair on the moved component, or the second.
            moved_comps = {s.face_component[f] for f in deformed}
            first_moves = np.isin(s.vertex_components(0)[moving], list(moved_comps))
            inter_info = _paper_intersection(dcad, faces, uv, moving, first_moves)
            inter_info["exempt"] = True
        # Where the (u, v) put them, every vertex as every other (the mean
        # over a corner's three faces, which a file leaves apart by its gap),
        # plus the input's own offset where nothing moved.
        exact = positions(dcad, faces, uv) + s.offsets(dcad)
        if not reproject:
            # The junction where the moved component's (u, v) put it; the
            # fixed face's pair was only projected to measure the distance.
            exact[moving] = np.where(first_moves[:, None], evaluate_slot(dcad, faces, uv, 0, moving),
                                     evaluate_slot(dcad, faces, uv, 1, moving)) + s.offsets(dcad, moving)
        inter_info["seams"] = seams
        return exact, carried, inter_info

    def _problem(self, dcad, exact, carried, moving, reproject) -> RBFProblem:
        """Who is interpolated: fixed single-face vertices near the junction,
        and (re-projecting) the moved component's single-face vertices in
        the band the intersection slid across and near the seam vertices
        that slid (:meth:`_seam_band`)."""
        s = self.setup
        points0 = s.grid.points
        n = len(points0)
        moved_comps = {s.face_component[f] for f in dcad.deformed_faces}
        on_moved = np.isin(s.vertex_components(0), list(moved_comps))
        on_moved |= np.isin(s.vertex_components(1), list(moved_comps))
        disp_exact = exact - points0
        single = s.grid.association.n_faces == 1
        free = np.zeros(n, dtype=bool)
        radius = slide = 0.0
        I = moving
        if len(I):
            dmax = float(np.linalg.norm(disp_exact[on_moved | np.isin(np.arange(n), I)], axis=1).max())
            extent = float(np.linalg.norm(np.ptp(points0[I], axis=0)))
            radius = self.options.fixed_radius or max(10.0 * dmax, 0.25 * extent)
            # Every vertex queried (all of them, a radius of many cells: the
            # query grows faster than the grid), on both cores.
            near = self._near
            if near is None or near.radius != radius or not np.array_equal(near.moving, I):
                d_I, _ = cKDTree(points0[I]).query(points0, distance_upper_bound=radius, workers=-1)
                near = self._near = _Near(np.array(I), radius, d_I)
            d_I = near.d_moving
            free |= single & ~on_moved & (d_I < radius)
            if reproject:
                slide = float(np.linalg.norm(exact[I] - carried, axis=1).max())
                # Four slides wide; a quarter of a fixed radius when the user
                # fixed one, so an optimisation loop keeps the same sets (and
                # the factorised coupling route) from one deformation to the next.
                band = 0.25 * self.options.fixed_radius if self.options.fixed_radius else 4.0 * slide
                if band > 0:
                    free |= single & on_moved & (d_I < band)
                free |= self._seam_band(dcad, exact, single & on_moved)
        known = np.zeros((n, 3))
        known[on_moved] = disp_exact[on_moved]
        known[I] = disp_exact[I]
        cand = np.zeros(0, dtype=np.int64)
        if free.any():
            # Only the interpolated vertices are evaluated, so only centres
            # around them matter: the known vertices within the radius of one.
            # (The free vertices themselves are no candidates: not queried.)
            near = self._near
            if near.free is not None and np.array_equal(near.free, free):
                cand = near.candidates
            else:
                rest = np.flatnonzero(~free)
                d_free, _ = cKDTree(points0[free]).query(points0[rest], distance_upper_bound=radius, workers=-1)
                cand = rest[d_free < radius]
                near.free, near.candidates = free, cand
        return RBFProblem(cand, np.flatnonzero(free), known, radius, slide)

    def _seam_band(self, dcad, exact, eligible) -> np.ndarray:
        """(N,) bool: the ``eligible`` vertices (the moved component's
        single-face ones) near a seam or corner vertex of the moved component
        that the solve slid away from where the deformed faces carry its old
        (u, v).

        The seams that start at a moving corner slide along their own curve
        with it (:func:`cadadapt.adaptation.intersection.solve`), along their
        whole length to the far end, and an opened seam is closed
        (:func:`~cadadapt.adaptation.intersection.close_seams`): a seam
        vertex moves along the seam by its slide, farther from the junction
        than the band around the junction reaches. Its single-face
        neighbours must follow or the cells between them fold once the slide
        is about a cell long (seen: a 3.7-degree rotation slid the F6 wing's
        trailing-edge seam 4 mm, 21 mm from the junction, past a neighbour
        of a 3-5 mm cell). Each slid vertex takes the vertices within four of
        its own slides (the junction's band, made local), or a quarter of a
        fixed radius when the user fixed one (as the junction's band).

        Parameters
        ----------
        dcad : CadModel
        exact : (N, 3) float
            Every vertex at its (u, v) after the solve.
        eligible : (N,) bool

        Returns
        -------
        (N,) bool
        """
        s = self.setup
        faces = s.grid.association.faces
        out = np.zeros(len(faces), dtype=bool)
        multi = np.flatnonzero((s.grid.association.n_faces >= 2) & np.isin(faces, dcad.deformed_faces).any(axis=1))
        cand = np.flatnonzero(eligible)
        if not len(multi) or not len(cand):
            return out
        # Where the deformed faces carry their old (u, v) (the mean over
        # their faces, as the positions are taken).
        pts = slot_points(dcad, faces, s.grid.association.uv, multi)
        carried = np.nanmean(pts, axis=1) + s.offsets(dcad, multi)
        slide = np.linalg.norm(exact[multi] - carried, axis=1)
        slid = slide > s.tolerances.absolute("intersection", dcad.size)
        if not slid.any():
            return out
        reach = (np.full(int(slid.sum()), 0.25 * self.options.fixed_radius) if self.options.fixed_radius
                 else 4.0 * slide[slid])
        known = self._near
        if (known is not None and known.slid is not None and np.array_equal(known.slid, multi[slid])
                and np.array_equal(known.reach, reach) and np.array_equal(known.eligible, eligible)):
            return known.near_slid.copy()
        points0 = s.grid.points
        near = cKDTree(points0[cand]).query_ball_point(points0[multi[slid]], reach, return_sorted=False)
        # One list per slid vertex (a few hundred, ~1000 long each): joined
        # list by list, not element by element (0.2-0.4 s at 56k).
        hit = np.concatenate([np.asarray(ks, dtype=np.int64) for ks in near]) if len(near) else []
        out[cand[hit]] = True
        if known is not None:
            known.slid, known.reach, known.eligible, known.near_slid = multi[slid], reach, eligible, out.copy()
        return out

    def _interpolate(self, problem: RBFProblem, model_size: float, info: dict) -> np.ndarray:
        """The interpolated displacement (m, 3) of the targets; the route
        and its figures go into ``info``."""
        points0 = self.setup.grid.points
        cand, fidx, known = problem.candidates, problem.targets, problem.known
        options = self.options.for_model(model_size)
        last = self._plan
        if last is not None and np.array_equal(last.candidates, cand) and np.array_equal(last.targets, fidx):
            # The same centres and targets as last time (an optimisation
            # loop): the coupling route, factorised once (eq. 16, route a).
            h, err = self._linear(last, options)(known[cand])
            info.update(n_centres=int(len(last.selected)), max_error=err, route="coupling (reused)")
            return h
        log.info("RBF: reducing %d candidate centres for %d vertices (%s kernel)", len(cand), len(fidx),
                 options.kernel)
        sel, interp, err, factors = _reduce(points0[cand], known[cand], options)
        log.info("RBF: %d greedy centres (error %.2g of the largest displacement) and the local level",
                 len(sel), interp.greedy_error / max(float(np.abs(known[cand]).max()), 1e-300))
        self._plan = _Plan(cand, fidx, sel, options, factors)
        info.update(n_centres=int(len(sel)), max_error=float(err), route="greedy + local")
        return interp(points0[fidx])


def _paper_intersection(dcad, faces, uv, idx, a_moves) -> dict:
    """The paper's plain RBF leaves the intersection vertices where the
    moved component's (u, v) put them: report how far they are from the
    other face (|P - Q| after projecting P onto it)."""
    info = {"n_vertices": int(len(idx)), "max_residual": 0.0, "max_iterations": 0, "converged": True}
    if not len(idx):
        return info
    res = np.zeros(len(idx))
    for side_moves, moved_slot, fixed_slot in ((a_moves, 0, 1), (~a_moves, 1, 0)):
        s = np.flatnonzero(side_moves)
        if not len(s):
            continue
        k = idx[s]
        p = evaluate_slot(dcad, faces, uv, moved_slot, k)
        for f in np.unique(faces[k, fixed_slot]):
            m = faces[k, fixed_slot] == f
            new_uv, d = project_to_face(dcad.faces[f], p[m], uv[k[m], fixed_slot], tol_dist=1e-15 * dcad.size)
            uv[k[m], fixed_slot] = new_uv
            res[s[m]] = d
    info.update(max_residual=float(res.max()), converged=False)
    return info


def _clamped(face, uv_new, uv_old) -> np.ndarray:
    """Vertices whose foot point stopped at the edge of the surface's
    parameter range without starting there: they would have to cross onto
    another patch (the NURBS method's "outside their face's range")."""
    lo, hi = surface_range(face)
    eps = 1e-12 * np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    new_lo, new_hi = beyond(uv_new, lo, hi, eps)
    old_lo, old_hi = beyond(uv_old, lo, hi, eps)
    return np.any((new_lo | new_hi) & ~(old_lo | old_hi), axis=1)
