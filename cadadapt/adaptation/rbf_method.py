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
3. the fixed components' vertices near the junction, and the moved
   component's vertices in the band the intersection slid across, move by
   the interpolated displacement and are then projected back onto their
   face (deformed or not), seeded by their old (u, v).

``reproject=False`` is the paper's plain RBF: the intersection vertices
follow the moved component's (u, v) and nothing is projected; the report
still gives every component's distance to its CAD.
"""

from __future__ import annotations

import logging
import time

import numpy as np
from scipy.spatial import cKDTree

from .nurbs import AdaptResult, Adapter
from .deform import deform_cad
from ..cad.project import project_to_face
from .rbf import LinearPlan, RBFOptions, reduce
from ..tolerances import DEFAULT_TOLERANCES, Tolerances

log = logging.getLogger(__name__)

__all__ = ["RBFAdapter"]


class RBFAdapter(Adapter):
    """Reusable RBF adaptation of one associated surface grid.

    Same parameters as :class:`cadadapt.adaptation.Adapter`, plus
    ``options`` (:class:`cadadapt.rbf.RBFOptions`). The set-up (association,
    intersection chains, orientations) is shared with the NURBS method; no
    spring systems are factorised.
    """

    method = "rbf"

    def __init__(self, cad, points, cells, cad_face, cad_uv, cad_face2, cad_uv2, *,
                 tolerances: Tolerances = DEFAULT_TOLERANCES, options: RBFOptions = RBFOptions()):
        super().__init__(cad, points, cells, cad_face, cad_uv, cad_face2, cad_uv2, tolerances=tolerances,
                         smoothing=False)
        self.options = options
        # The last reduction's candidates, targets and centres; its
        # factorised coupling route once the same sets come again.
        self._last = None

    def adapt(self, deformations=None, *, deformed_cad=None, check: bool = True,
              reproject: bool = True) -> AdaptResult:
        """Adapt the grid to ``deformations`` (or to an already deformed CAD).

        Parameters
        ----------
        deformations : list of Deformation
        deformed_cad : CadModel, optional
        check : bool
            Compute the report.
        reproject : bool
            Put the interpolated vertices back on their faces and re-solve
            the intersection (default); False is the paper's plain RBF.
        """
        t = {}
        t0 = time.perf_counter()
        dcad = deformed_cad if deformed_cad is not None else deform_cad(self.cad, deformations or [])
        t["deform"] = time.perf_counter() - t0
        moved = np.asarray(getattr(dcad, "deformed_faces", []), dtype=int)
        self._moving = self.inter[np.isin(self.face[self.inter], moved) | np.isin(self.face2[self.inter], moved)]
        comp = {f.index: f.component for f in dcad.faces}
        moved_comps = {comp[int(f)] for f in moved}
        n = len(self.points0)
        uv, uv2 = self.uv.copy(), self.uv2.copy()

        # Exact positions of the moved components' vertices from their (u, v).
        t1 = time.perf_counter()
        exact = self._evaluate(dcad, uv, uv2)
        on_moved = np.isin(self.component, list(moved_comps))
        c2 = np.array([comp.get(int(f)) for f in self.face2], dtype=object)
        on_moved |= np.isin(c2, list(moved_comps)) & (self.face2 >= 0)
        I = self._moving
        if reproject:
            inter_info = self._intersection(dcad, uv, uv2)
            target_I = 0.5 * (self._eval_pairs(dcad, I, uv, self.face) + self._eval_pairs(dcad, I, uv2, self.face2))
        else:
            # The first face of the pair on the moved component, or the second.
            first_moves = np.isin(self.component[I], list(moved_comps))
            inter_info = self._paper_intersection(dcad, I, uv, uv2, first_moves)
            target_I = np.where(first_moves[:, None], self._eval_pairs(dcad, I, uv, self.face),
                                self._eval_pairs(dcad, I, uv2, self.face2))
            inter_info["exempt"] = True
        t["intersection"] = time.perf_counter() - t1

        # Who is interpolated: fixed single-face vertices near the junction,
        # and (re-projecting) the moved component's single-face vertices in
        # the band the intersection slid across.
        t2 = time.perf_counter()
        disp_exact = exact - self.points0
        single = self.face2 < 0
        free = np.zeros(n, dtype=bool)
        radius = slide = 0.0
        if len(I):
            dmax = float(np.linalg.norm(np.r_[disp_exact[on_moved], target_I - self.points0[I]], axis=1).max())
            extent = float(np.linalg.norm(np.ptp(self.points0[I], axis=0)))
            radius = self.options.fixed_radius or max(10.0 * dmax, 0.25 * extent)
            d_I, _ = cKDTree(self.points0[I]).query(self.points0, distance_upper_bound=radius)
            free |= single & ~on_moved & (d_I < radius)
            if reproject:
                slide = float(np.linalg.norm(target_I - exact[I], axis=1).max())
                # Four slides wide; a quarter of a fixed radius when the user
                # fixed one, so an optimisation loop keeps the same sets (and
                # the factorised coupling route) from one deformation to the next.
                band = 0.25 * self.options.fixed_radius if self.options.fixed_radius else 4.0 * slide
                if band > 0:
                    free |= single & on_moved & (d_I < band)
        known = ~free
        known_disp = np.zeros((n, 3))
        known_disp[on_moved] = disp_exact[on_moved]
        known_disp[I] = target_I - self.points0[I]
        points = self.points0 + known_disp
        info = {"kernel": self.options.kernel, "reproject": bool(reproject), "radius": radius,
                "intersection_slide": slide, "n_interpolated": int(free.sum()), "n_candidates": int(known.sum()),
                "n_centres": 0, "max_error": 0.0, "tolerance": self.options.tolerance}
        if free.any():
            # Only the interpolated vertices are evaluated, so only centres
            # around them matter: the known vertices within the radius of one.
            d_free, _ = cKDTree(self.points0[free]).query(self.points0, distance_upper_bound=radius)
            cand = np.flatnonzero(known & (d_free < radius))
            fidx = np.flatnonzero(free)
            info["n_candidates"] = int(len(cand))
            options = self.options.for_model(dcad.size)
            last = self._last
            if last is not None and np.array_equal(last["cand"], cand) and np.array_equal(last["free"], fidx):
                # The same centres and targets as last time (an optimisation
                # loop): the coupling route, factorised once (eq. 16, route a).
                if last.get("plan") is None:
                    last["plan"] = LinearPlan(self.points0[cand], self.points0[fidx], last["sel"], options)
                h, err = last["plan"](known_disp[cand])
                points[fidx] = self.points0[fidx] + h
                info.update(n_centres=int(len(last["sel"])), max_error=err, route="coupling (reused)")
            else:
                log.info("RBF: reducing %d candidate centres for %d vertices (%s kernel)", len(cand), len(fidx),
                         options.kernel)
                sel, interp, err = reduce(self.points0[cand], known_disp[cand], options)
                log.info("RBF: %d greedy centres (error %.2g of the largest displacement) and the local level",
                         len(sel), interp.greedy_error / max(float(np.abs(known_disp[cand]).max()), 1e-300))
                points[fidx] = self.points0[fidx] + interp(self.points0[fidx])
                self._last = {"cand": cand, "free": fidx, "sel": sel}
                info.update(n_centres=int(len(sel)), max_error=float(err), route="greedy + local")
            # Kept for checks against a dense reference (tests, benchmarks).
            self.last_problem = (self.points0[cand], known_disp[cand], self.points0[fidx])
        t["rbf"] = time.perf_counter() - t2

        # Back onto the CAD: every interpolated vertex onto its own face.
        t3 = time.perf_counter()
        idx = np.flatnonzero(free)
        outside = []
        for f in np.unique(self.face[idx]):
            sel = idx[self.face[idx] == f]
            face = dcad.faces[f]
            new_uv, _ = project_to_face(face, points[sel], uv[sel], tol_dist=1e-15 * dcad.size)
            outside.extend(sel[_clamped(face, new_uv, uv[sel])].tolist())
            uv[sel] = new_uv
            if reproject:
                points[sel] = face.evaluate(new_uv)
        t["reproject"] = time.perf_counter() - t3
        result = AdaptResult(points, self.face.copy(), uv, self.face2.copy(), uv2, dcad, {}, self.cells)
        if check:
            t4 = time.perf_counter()
            fixed = () if reproject else sorted({comp[f.index] for f in dcad.faces} - moved_comps)
            result.report = self.report(result, inter_info, np.asarray(sorted(outside), dtype=int), exempt=fixed)
            t["check"] = time.perf_counter() - t4
        result.report["rbf"] = info
        t["total"] = time.perf_counter() - t0
        result.report.setdefault("timings_s", {}).update(t)
        return result

    def _paper_intersection(self, dcad, idx, uv, uv2, a_moves) -> dict:
        """The paper's plain RBF leaves the intersection vertices where the
        moved component's (u, v) put them: report how far they are from the
        other face (|P - Q| after projecting P onto it)."""
        info = {"n_vertices": int(len(idx)), "max_residual": 0.0, "max_iterations": 0, "converged": True}
        if not len(idx):
            return info
        res = np.zeros(len(idx))
        for side_moves, fm, um, ff, uf in ((a_moves, self.face, uv, self.face2, uv2),
                                          (~a_moves, self.face2, uv2, self.face, uv)):
            s = np.flatnonzero(side_moves)
            if not len(s):
                continue
            k = idx[s]
            p = self._eval_pairs(dcad, k, um, fm)
            for f in np.unique(ff[k]):
                m = ff[k] == f
                new_uv, d = project_to_face(dcad.faces[f], p[m], uf[k[m]], tol_dist=1e-15 * dcad.size)
                uf[k[m]] = new_uv
                res[s[m]] = d
        info.update(max_residual=float(res.max()), converged=False)
        return info


def _clamped(face, uv_new, uv_old) -> np.ndarray:
    """Vertices whose foot point stopped at the edge of the surface's
    parameter range without starting there: they would have to cross onto
    another patch (the NURBS method's "outside their face's range")."""
    u0, u1, v0, v1 = face.surface_bounds
    lo, hi = np.array([u0, v0]), np.array([u1, v1])
    eps = 1e-12 * (hi - lo)
    per = np.array([bool(p) for p in face.period])
    at_new = ((uv_new <= lo + eps) | (uv_new >= hi - eps)) & ~per
    at_old = ((uv_old <= lo + eps) | (uv_old >= hi - eps)) & ~per
    return np.any(at_new & ~at_old, axis=1)
