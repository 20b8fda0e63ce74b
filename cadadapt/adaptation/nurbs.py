"""NURBS adaptation of a surface grid to a deformed CAD (the paper's method 1).

The grid carries (u, v) on its faces (two pairs on edges). After the poles
move:

1. the vertices of the moving intersection (two faces of different
   components) are re-solved on both surfaces, eq. (4)-(6) then a
   quadratic finish, and kept spread along the new intersection curve as
   they were along the old one (:mod:`cadadapt.adaptation.intersection`);
2. the grid of every face the intersection touches is smoothed in that
   face's (u, v) by the spring analogy, eq. (8)-(10), with the intersection
   and the face's other edges as Dirichlet values
   (:mod:`cadadapt.adaptation.smooth`);
3. every vertex is evaluated from its (u, v) on the deformed surfaces (plus,
   where its faces did not move, its own offset from them:
   :meth:`Setup.offsets`);
4. the result is checked (:mod:`cadadapt.adaptation.check`).

:class:`Adapter` keeps what a repeated deformation can reuse: the set-up
(:class:`~cadadapt.adaptation.setup.Setup`: association, junction chains,
orientation) and the smoothing factorisations, so an optimisation loop pays
only for the update.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from ..grid.carrier import SurfaceGrid
from ..progress import stage
from ..tolerances import DEFAULT_TOLERANCES, Tolerances
from . import handover, intersection
from .deform import deform_cad
from .result import Result, finish
from .setup import Setup
from .slots import face_spread, positions
from .smooth import Smoothing

log = logging.getLogger(__name__)

__all__ = ["Adapter"]


class Adapter:
    """Reusable NURBS adaptation of one surface grid.

    Parameters
    ----------
    cad : CadModel
        The undeformed CAD the grid belongs to.
    grid : pyvista.DataSet or SurfaceGrid
        What :func:`cadadapt.load_grid`, :func:`cadadapt.mesh` or
        :func:`cadadapt.associate` return (associated here if it is not), or
        the carrier itself. Triangles and quads.
    tolerances : Tolerances

    Attributes
    ----------
    setup : Setup
        The set-up shared with the RBF method.
    smoothing : Smoothing
        The spring systems of the faces the junction touches, each factorised
        the first time a deformation moves its face (then kept).
    volume_state : tuple or None
        The last volume grid moved with this adapter's surface (by
        :meth:`adapt` with ``volume=``, or a jvp or vjp with one): (volume,
        options, name, surface points, :class:`~cadadapt.adaptation.volume.VolumeMap`),
        so that a jvp or vjp at the same point reuses its greedy reduction.
        A cache only: used when the volume, options and points are the same.
    """

    method = "nurbs"
    volume_state: tuple | None = None

    def __init__(self, cad, grid, *, tolerances: Tolerances = DEFAULT_TOLERANCES):
        with stage("adapt", "setting up the NURBS method (edges, junction, springs)"):
            self.setup = Setup.build(cad, grid, tolerances)
            t0 = time.perf_counter()
            self.smoothing = Smoothing.build(self.setup)
            self.setup.timings_s["setup"] += time.perf_counter() - t0

    @classmethod
    def from_arrays(cls, cad, points, cells, cad_face, cad_uv, cad_face2=None, cad_uv2=None, cad_face3=None,
                    cad_uv3=None, **kwargs):
        """The adapter of plain arrays: ``points`` (N, 3), ``cells`` (M, 3)
        triangles or (M, 4) quads, and the contract's association arrays."""
        return cls(cad, SurfaceGrid.from_arrays(points, cells, cad_face, cad_uv, cad_face2, cad_uv2, cad_face3,
                                                cad_uv3), **kwargs)

    @property
    def grid(self) -> SurfaceGrid:
        """The (undeformed) grid this adapter works on."""
        return self.setup.grid

    def fresh(self) -> "Adapter":
        """This adapter itself: it keeps nothing of one deformation for the
        next (its results are those of a new adapter; see
        :meth:`cadadapt.RBFAdapter.fresh` for the adapter that does)."""
        return self

    def adapt(self, deformations=None, *, deformed_cad=None, check: bool = True, volume=None,
              volume_options=None, volume_name: str = "volume grid", raise_invalid: bool = False,
              timings: dict | None = None) -> Result:
        """Adapt the grid to ``deformations`` (or to an already deformed CAD).

        Parameters
        ----------
        deformations : list of Deformation
        deformed_cad : CadModel, optional
            The CAD already deformed (instead of ``deformations``).
        check : bool
            Run the checks (validity unknown without them).
        volume : pyvista.DataSet, optional
            A volume grid whose wall nodes are this grid's vertices, moved
            with the adapted surface (:func:`cadadapt.adaptation.volume.propagate`).
        volume_options : RBFOptions, optional
        volume_name : str
            How messages name the volume grid (e.g. its file).
        raise_invalid : bool
            Raise :class:`AdaptationInvalid` instead of returning an invalid result.
        timings : dict, optional
            Seconds the caller spent before (loading, associating), reported with these.

        Returns
        -------
        Result
        """
        s = self.setup
        t = {}
        t0 = time.perf_counter()
        dcad = deformed_cad if deformed_cad is not None else deform_cad(s.cad, deformations or [])
        t["deform"] = time.perf_counter() - t0
        faces0 = s.grid.association.faces
        faces = np.array(faces0)                                  # working copy: vertices may change face
        uv = np.array(s.grid.association.uv)
        moving = s.moving(dcad.deformed_faces)

        t1 = time.perf_counter()
        seams = intersection.close_seams(s, dcad, uv)
        uv_seams = uv.copy()
        inter_info = intersection.solve(s, dcad, uv, moving)
        inter_info["seams"] = seams
        # Junction vertices that left their fixed face across a seam go to
        # the neighbour (only where the face-by-face solve reached a bound).
        handed = handover.hand_over_junction(s, dcad, faces, uv, moving)
        inter_info["n_handed_over"] = int(len(handed))
        if len(handed):
            intersection.respace_handed_seams(s, dcad, faces, uv, uv_seams, handed)
            r = face_spread(dcad, faces, uv, moving)
            inter_info.update(max_residual=float(r.max()),
                              converged=bool(r.max() <= s.tolerances.absolute("intersection", dcad.size)))
        t["intersection"] = time.perf_counter() - t1

        t2 = time.perf_counter()
        unions = self._unions(faces0[handed], dcad) if len(handed) else []
        glued = sorted({f for u in unions for f in u})
        outside = self.smoothing.apply(s, dcad, uv, moving, faces=faces, skip=glued)
        if len(outside):
            # The face-by-face smoothing would refuse them: where their face
            # has glued neighbours, smooth across the seams instead.
            more = [u for u in self._unions(faces0[outside], dcad) if u not in unions]
            unions += more
        if unions:
            points = positions(dcad, faces, uv)
            rest = outside
            for u in unions:
                free, out = handover.smooth_glued(s, dcad, faces, uv, points, u, self.smoothing.glued)
                rest = np.union1d(np.setdiff1d(rest, free), out)
            outside = rest.astype(int)
            inter_info["n_glued_faces"] = int(sum(len(u) for u in unions))
        changed = np.any(faces != faces0, axis=1)
        # The input's own offset where nothing moved (not across a hand-over).
        points = positions(dcad, faces, uv) + np.where(changed[:, None], 0.0, s.offsets(dcad))
        t["smooth"] = time.perf_counter() - t2
        from .derivatives import adapt_flags

        derivatives = adapt_flags(s, deformations if deformed_cad is None else None, dcad, inter_info, outside)
        if changed.any():
            # The tangent replay follows the faces of the input's association.
            derivatives["reasons"].append(f"{int(changed.sum())} vertices handed to a neighbouring face across a "
                                          "seam (a discrete change)")
            derivatives["differentiable"] = False
        return finish(self, dcad, points, uv, inter_info, outside, moving, check=check, volume=volume,
                      volume_options=volume_options, volume_name=volume_name, raise_invalid=raise_invalid,
                      timings=t, before=timings, t_start=t0, faces=faces if changed.any() else None,
                      derivatives=derivatives)

    def _unions(self, slots, dcad) -> list:
        """The glued unions (:func:`cadadapt.adaptation.handover.glued_union`)
        of the faces in ``slots`` ((n, 3) int) that belong to a component
        ``dcad`` does not move and have glued neighbours."""
        s = self.setup
        moved = {s.face_component[int(f)] for f in dcad.deformed_faces}
        start = sorted({int(f) for f in np.unique(slots[slots >= 0])
                        if s.face_component[int(f)] not in moved and handover.glued_neighbours(s.cad, int(f))})
        out = []
        for f in start:
            u = handover.glued_union(s.cad, [f])
            if u not in out:
                out.append(u)
        return out

    def jacobian(self, deformations):
        """The adapted points and their full derivative with respect to the
        design vector (:func:`cadadapt.design_vector`).

        Returns
        -------
        points : (N, 3) float
            What :meth:`adapt` gives (``res.points``).
        jacobian : (N, 3, n) float
            d points / d x on adapt's smooth branch.
        report : dict
            ``differentiable`` and ``reasons`` (see :meth:`jvp`).
        """
        from .derivatives import pole_jacobian, replay

        dpoles, dcad = pole_jacobian(self.setup.cad, deformations)
        n = next(iter(dpoles.values())).shape[-1] if dpoles else 0
        return replay(self, dcad, dpoles, n)

    def jvp(self, deformations, dx, *, volume=None, volume_options=None, volume_name: str = "volume grid",
            return_report: bool = False):
        """Derivative of the adapted points along a design direction.

        Exact derivative of what :meth:`adapt` computes (no finite
        differences): the poles' motion, every iteration of the intersection
        solve (eq. 4-6 and the minimum-norm Newton, the chains' re-spacing),
        the spring smoothing (eq. 8-10, the same LU) and the evaluation of
        the deformed surfaces (S_u du + S_v dv + dS/dpoles), replayed in
        tangent mode (:mod:`cadadapt.adaptation.derivatives`).

        Where adapt is not differentiable the derivative is that of the
        branch adapt took and the report says why: a face the design moves
        whose poles do not move at this point (a zero amplitude or vector:
        adapt switches between keeping the input's offset and moving the
        vertices), OCCT's fallback for lost intersection vertices, a Newton
        step at a parameter bound; and, as for any iterative scheme, the
        discrete choices adapt makes (a vertex handed to the direct Newton,
        the chains' re-spacing switched on or off, an iteration count, a
        seam held or not, the springs' affine branch, and the cap
        min(1, ratio) on its extrapolation, a kink at the vertex where it
        engages) are held at the point. ``adapt``'s own report
        (``res.report["derivatives"]``) gives the flags it knows without
        tangents.

        Parameters
        ----------
        deformations : list of Deformation
            The spec at the design point.
        dx : (n,) float
            Direction in the design vector (:func:`cadadapt.design_vector`).
        volume, volume_options, volume_name
            As for :meth:`adapt`: also the derivative of the volume grid's
            nodes, moved with the surface
            (:func:`cadadapt.adaptation.volume.linearise`: the
            propagation's linear map on its branch, the greedy selection of
            its centres held, applied to the surface's derivative).
        return_report : bool
            Also return the report (``differentiable``, ``reasons``; with a
            volume, ``volume``: a change of its greedy selection is a
            non-differentiable switch).

        Returns
        -------
        (N, 3) float
            d points / d x . dx.
        (V, 3) float
            With ``volume``: d nodes / d x . dx (the nodes in the volume's
            order, a MultiBlock's leaves stacked).
        """
        from .derivatives import pole_jacobian, replay

        dx = _design_array(deformations, dx)
        tang, dcad = pole_jacobian(self.setup.cad, deformations, seed=dx[:, None])
        pts, dpts, report = replay(self, dcad, tang, 1)
        return _with_volume_tangent(self, pts, dpts, report, volume, volume_options, volume_name, return_report)

    def vjp(self, deformations, w, *, volume=None, w_volume=None, volume_options=None,
            volume_name: str = "volume grid", return_report: bool = False):
        """Gradient of ``sum(w * points)`` with respect to the design vector.

        The transpose of :meth:`jvp`, by a reverse pass for the large parts
        (the positions by the transposed spline basis and w . (S_u, S_v);
        the springs by the same LU factorisation solved transposed) and a
        forward pass with every design direction at once for the small ones
        (the poles, the seams and the moving intersection); see :meth:`jvp`
        for where adapt is not differentiable.

        Parameters
        ----------
        deformations : list of Deformation
        w : (N, 3) float
            Weights of the adapted points (dJ/dpoints of an objective J).
        volume, volume_options, volume_name
            As for :meth:`jvp`.
        w_volume : (V, 3) float
            With ``volume``: weights of its moved nodes; the gradient is then
            that of ``sum(w * points) + sum(w_volume * nodes)`` (the nodes'
            weights carried to the surface by the transposed propagation).

        Returns
        -------
        (n,) float
        """
        from .derivatives import reverse

        w, extra, finish_report = _volume_weights(self, w, volume, w_volume, volume_options, volume_name)
        g, report = reverse(self, deformations, w, extra)
        report = finish_report(report)
        return (g, report) if return_report else g


def _with_volume_tangent(adapter, pts, dpts, report, volume, options, name, return_report):
    """What jvp returns: the surface's tangent (and the volume's with ``volume``)."""
    out = dpts[..., 0]
    if volume is not None:
        from .derivatives import volume_tangent

        dvol, report = volume_tangent(adapter, pts, dpts, report, volume, options, name)
        out = (out, dvol[..., 0])
    return (out, report) if return_report else out


def _volume_weights(adapter, w, volume, w_volume, options, name):
    """The surface weights checked, and vjp's ``extra`` and report for a volume."""
    w = np.asarray(w, dtype=float)
    if w.shape != (adapter.setup.n_vertices, 3):
        raise ValueError(f"w must have shape {(adapter.setup.n_vertices, 3)}, got {w.shape}")
    if volume is None:
        if w_volume is not None:
            raise ValueError("w_volume needs the volume grid (volume=)")
        return w, None, lambda report: report
    if w_volume is None:
        raise ValueError("a vjp with volume= needs the weights of its nodes (w_volume=)")
    from .derivatives import volume_weights

    return (w,) + volume_weights(adapter, volume, options, name, w_volume)


def _design_array(deformations, dx) -> np.ndarray:
    from .design import design_sizes

    n = int(sum(design_sizes(deformations)))
    dx = np.asarray(dx, dtype=float)
    if dx.shape != (n,):
        raise ValueError(f"dx must have shape ({n},) (the spec's design variables), got {dx.shape}")
    return dx
