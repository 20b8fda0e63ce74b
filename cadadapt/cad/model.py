"""The CAD model as read: faces carried as exact NURBS, components, shared edges.

:func:`cadadapt.cad.load_cad` returns a :class:`CadModel` whose ``faces[i]`` is face ``i``
of the contract's numbering (``TopExp.MapShapes_s`` order over the shape as
read). Each :class:`Face` holds its exact NURBS definition as numpy arrays,
the trimmed face's (u, v) bounds, a vectorised point-in-face test in (u, v)
and :meth:`Face.evaluate`. OCCT handles stay private (``_occ_face``,
``_shape``) and never cross the public API; what needs them is done here,
through :mod:`~cadadapt.cad.kernel` (:meth:`Face.project_occt`,
:meth:`CadModel.write_brep`, :meth:`CadModel.save_step`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from . import kernel, topology
from ..coerce import as_points, as_uv
from ..errors import ComponentError
from ..tolerances import DEFAULT_TOLERANCES, Tolerances
from ._kernels import TrimIndex, project_to_curve_on_surface
from .evaluate import SplineSurface, full_knots, wrap_periodic

log = logging.getLogger(__name__)

__all__ = ["Face", "CadModel", "SharedEdge"]


@dataclass(eq=False)
class Face:
    """One face of the CAD model as an exact NURBS surface with its trimming.

    (u, v) everywhere in cadadapt are the parameters of this NURBS form. For
    B-spline faces and planes they are the file's own; a converted curved
    analytic face (sphere, cylinder, revolution...) has the same geometry but
    rational parameters in place of angles.

    Attributes
    ----------
    index : int
        Face number in the contract's numbering.
    surface_type : str
        Type of the surface as read (``"bspline"``, ``"plane"``, ``"sphere"``,
        ``"revolution"``...). Non-B-spline faces were converted exactly by OCCT.
    degree : (int, int)
        Degrees (p, q) in u and v.
    knots_u, knots_v : (ku,), (kv,) float
        Distinct knots; ``mults_u``, ``mults_v`` their multiplicities.
    poles : (nu, nv, 3) float
        Control points.
    weights : (nu, nv) float or None
        Weights, None for a polynomial (non-rational) surface.
    periodic : (bool, bool)
        Periodicity of the surface as read. Poles and knots are stored in
        clamped form over one period; parameters are wrapped on evaluation.
    surface_bounds : (4,) float
        (u0, u1, v0, v1) of the whole underlying surface.
    uv_bounds : (4,) float
        (umin, umax, vmin, vmax) of the trimmed face.
    bbox : (2, 3) float
        Bounding box of the trimmed face.
    component : str or None
        Name of the component the face belongs to.
    """

    index: int
    surface_type: str
    degree: tuple[int, int]
    knots_u: np.ndarray
    mults_u: np.ndarray
    knots_v: np.ndarray
    mults_v: np.ndarray
    poles: np.ndarray
    weights: np.ndarray | None
    periodic: tuple[bool, bool]
    surface_bounds: tuple[float, float, float, float]
    uv_bounds: tuple[float, float, float, float]
    bbox: np.ndarray
    component: str | None = None
    tolerances: Tolerances = field(default=DEFAULT_TOLERANCES, repr=False)
    _occ_face: object = field(default=None, repr=False)
    _spline: SplineSurface | None = field(default=None, repr=False)
    _loops: tuple | None = field(default=None, repr=False)
    # The trimming edges' pcurves, in (u, v): they stand when with_poles moves
    # the surface, as the loops do.
    _boundary: "_Boundary | None" = field(default=None, repr=False)
    # Their samples on this surface: per edge, a KD-tree and the largest
    # step between samples (with_poles drops them: the surface moved).
    _boundary_trees: list | None = field(default=None, repr=False)
    # OCCT's classifiers of the trimming, per (u, v) tolerance level.
    _classifiers: dict = field(default_factory=dict, repr=False)
    # True once with_poles has moved the poles: _occ_face still carries the
    # surface as read (its trimming and orientation stand, its geometry not).
    _moved: bool = field(default=False, repr=False)
    # grid_samples' (key, uv, Su x Sv) (with_poles drops it: the surface moved).
    _grid_samples: tuple | None = field(default=None, repr=False)

    # ------------------------------------------------------------ geometry
    @property
    def rational(self) -> bool:
        return self.weights is not None

    @property
    def n_poles(self) -> tuple[int, int]:
        return tuple(int(n) for n in self.poles.shape[:2])

    @property
    def full_knots_u(self) -> np.ndarray:
        return full_knots(self.knots_u, self.mults_u)

    @property
    def full_knots_v(self) -> np.ndarray:
        return full_knots(self.knots_v, self.mults_v)

    @property
    def period(self) -> tuple[float | None, float | None]:
        u0, u1, v0, v1 = self.surface_bounds
        return (u1 - u0 if self.periodic[0] else None, v1 - v0 if self.periodic[1] else None)

    @property
    def spline(self) -> SplineSurface:
        """The evaluator (built once, on first use)."""
        if self._spline is None:
            self._spline = SplineSurface(self.full_knots_u, self.full_knots_v, self.degree,
                                         self.poles, self.weights, self.period)
        return self._spline

    def evaluate(self, uv, order: int = 0):
        """Surface point and derivatives at parameters ``uv``.

        Parameters
        ----------
        uv : (M, 2) float
            Parameters on this face's surface (a single pair is accepted).
        order : {0, 1, 2}
            0: points; 1: (S, Su, Sv); 2: (S, Su, Sv, Suu, Suv, Svv).

        Returns
        -------
        (M, 3) float, or a tuple of (M, 3) float arrays
            Exact values of the NURBS surface, eq. (1), equal to OCCT's
            ``BRepAdaptor_Surface`` D0/D1/D2 to round-off.
        """
        return self.spline.evaluate(as_uv(uv), order)

    def grid_samples(self, per_span: int, min_per_dir: int) -> tuple[np.ndarray, np.ndarray]:
        """A fine (u, v) grid over the trimmed face and the surface's
        Su x Sv there (not normalised, not oriented), kept for later calls:
        ``per_span`` points per knot span, at least ``min_per_dir`` per
        direction, those outside the trimming left out (polygon test).

        Returns
        -------
        uv : (M, 2) float
        normal : (M, 3) float
        """
        key = (per_span, min_per_dir)
        if self._grid_samples is None or self._grid_samples[0] != key:
            u0, u1, v0, v1 = self.uv_bounds
            nu = max(min_per_dir, per_span * (len(self.knots_u) - 1))
            nv = max(min_per_dir, per_span * (len(self.knots_v) - 1))
            uu, vv = np.meshgrid(np.linspace(u0, u1, nu), np.linspace(v0, v1, nv), indexing="ij")
            uv = np.c_[uu.ravel(), vv.ravel()]
            uv = uv[self.contains(uv, exact=False)]
            _, su, sv = self.evaluate(uv, 1)
            self._grid_samples = (key, uv, np.cross(su, sv))
        return self._grid_samples[1], self._grid_samples[2]

    def normal(self, uv) -> np.ndarray:
        """(M, 3) unit normals, oriented as the face (outward on a solid)."""
        _, su, sv = self.evaluate(uv, 1)
        n = np.cross(su, sv)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        return -n if self._reversed() else n

    def with_poles(self, poles) -> "Face":
        """This face with other control points (same knots, weights,
        trimming in (u, v)): a deformed copy. The box grows by the largest
        pole move (the convex-hull property bounds the surface's motion)."""
        poles = np.asarray(poles, dtype=float)
        if poles.shape != self.poles.shape:
            raise ValueError(f"face {self.index}: poles must have shape {self.poles.shape}, got {poles.shape}")
        move = float(np.linalg.norm(poles - self.poles, axis=-1).max(initial=0.0))
        new = replace(self, poles=poles, bbox=self.bbox + np.array([[-move], [move]]),
                      _spline=self.spline.with_poles(poles), _moved=True, _boundary_trees=None,
                      _grid_samples=None)
        return new

    def project_occt(self, points) -> tuple[np.ndarray, np.ndarray]:
        """OCCT's projection of points onto this face's untrimmed surface.

        ``GeomAPI_ProjectPointOnSurf``, one call per point: the slow
        reference for :func:`cadadapt.cad.project.project_to_face`, and its
        fallback where Newton's method gives up. A face moved by
        :meth:`with_poles` is projected onto its current surface.

        Parameters
        ----------
        points : (N, 3) float

        Returns
        -------
        distance : (N,) float
            Distance to the nearest projection; ``inf`` where OCCT finds none.
        uv : (N, 2) float
            Its (u, v); NaN where OCCT finds none.
        """
        points = as_points(points)
        if self._moved or self._occ_face is None:
            return kernel.project_on_surface(kernel.bspline_surface(self), points)
        return kernel.occt_project(self._occ_face, points)

    def evaluate_occt(self, uv, order: int = 0):
        """OCCT's own D0/D1/D2 of this face's current surface at ``uv``, one
        call per point: the slow, independent reference of :meth:`evaluate`
        (same return layout)."""
        uv = as_uv(uv)
        if self._moved or self._occ_face is None:
            return kernel.occt_evaluate(kernel.bspline_surface(self), uv, order)
        return kernel.occt_evaluate(self._occ_face, uv, order)

    def _reversed(self) -> bool:
        return kernel.is_reversed(self._occ_face)

    # ------------------------------------------------------------ trimming
    def _trim_loops(self):
        if self._loops is None:
            loops, sag = kernel.face_loops(self._occ_face, self.tolerances.trim_samples)
            self._loops = (_LoopPolygons.of(loops) if loops else None, sag)
        return self._loops

    def wrap(self, uv) -> np.ndarray:
        """Periodic parameters brought into the face's own (u, v) range.

        A periodic direction wraps into [umin, umin + period) of
        :attr:`uv_bounds`, so a face across the surface's seam keeps
        contiguous parameters (the evaluator wraps into the knot range
        instead). Returns a new (M, 2) array.
        """
        return wrap_periodic(as_uv(uv), self.uv_bounds[0::2], self.period)

    def contains(self, uv, tol=None, exact: bool = True, metric=None) -> np.ndarray:
        """Vectorised point-in-face test in (u, v), trimming included.

        Points clearly inside or outside are decided by the even-odd rule on
        the trimming loops sampled as polygons; those within the polygons'
        chord error of the band's edge go to OCCT's exact classifier
        (``BRepTopAdaptor_FClass2d``), so the answer is exact everywhere.

        Parameters
        ----------
        uv : (M, 2) float
        tol : float or (M,) float, optional
            Points this close to a loop count as inside: in (u, v) units
            without ``metric`` (default ``tolerances.trim_boundary`` times the
            face's (u, v) extent), a length with it.
        exact : bool
            Refine the undecided points with OCCT's classifier (one call per
            such point); without it they count as inside, which is right up
            to the polygon's chord error (enough for seeding).
        metric : (M, 2) float, optional
            |Su| and |Sv| at each point: distances to the loops are then
            measured as lengths on the surface, ``|(du |Su|, dv |Sv|)|``, at
            each point's own scale (a face's parametrisation may be ten
            times denser in one corner than in another, or in u than in v).

        Returns
        -------
        (M,) bool
        """
        uv = self.wrap(uv)
        m = len(uv)
        umin, umax, vmin, vmax = self.uv_bounds
        extent = max(umax - umin, vmax - vmin)
        if tol is None:
            tol = self.tolerances.trim_boundary * extent
        tol = np.broadcast_to(np.asarray(tol, dtype=float), (m,))
        scale = np.ones((m, 2)) if metric is None else np.maximum(np.asarray(metric, dtype=float), 1e-300)
        with np.errstate(over="ignore"):
            tu, tv = tol / scale[:, 0], tol / scale[:, 1]
        inside = ((uv[:, 0] >= umin - tu) & (uv[:, 0] <= umax + tu)
                  & (uv[:, 1] >= vmin - tv) & (uv[:, 1] <= vmax + tv))
        loops, sag = self._trim_loops()
        if loops is None or not inside.any():
            return inside
        cand = np.flatnonzero(inside)
        # The polygon is off the true loop by up to its sag (in (u, v)): at
        # the point's scale, a length of sag times the larger metric.
        sag_len = 2.0 * sag * np.maximum(scale[cand, 0], scale[cand, 1])       # (not max(axis=1): 5x slower)
        # Without the exact refinement, a point inside the polygon is inside
        # (its distance to the loop decides nothing): measure only the others.
        odd, dist = _even_odd(uv[cand], loops, scale[cand], band=tol[cand] + sag_len, inside_too=exact)
        signed = np.where(odd, dist, -dist)                 # > 0 inside (inf far inside)
        accept = signed - sag_len >= -tol[cand]
        undecided = ~accept & (signed + sag_len >= -tol[cand])
        result = np.zeros(m, dtype=bool)
        result[cand] = accept | (undecided & ~exact)
        if exact and undecided.any():
            idx = cand[undecided]
            # OCCT's classifier takes one (u, v) tolerance per classifier:
            # the points' own, rounded down to a power of two (few classifiers).
            tol_uv = np.clip(tol[idx] / scale[idx].min(axis=1), 1e-12 * extent, extent)
            level = np.floor(np.log2(tol_uv))
            for lv in np.unique(level):
                sel = idx[level == lv]
                if lv not in self._classifiers:
                    self._classifiers[lv] = kernel.face_classifier(self._occ_face, float(2.0 ** lv))
                result[sel] = kernel.classify_exact(self._occ_face, uv[sel], float(2.0 ** lv), self._classifiers[lv])
        return result

    def _boundary_curves(self) -> "_Boundary":
        if self._boundary is None:
            self._boundary = _Boundary.of(kernel.face_pcurves(self._occ_face), self.tolerances.trim_samples)
        return self._boundary

    def boundary_distance(self, points, iterations: int = 30) -> tuple[np.ndarray, np.ndarray]:
        """Distance of each point to the nearest point of the face's boundary
        (its trimming edges, on the face's current surface).

        Each edge is the surface at its pcurve, ``S(c(t))``: from the sample
        of each edge nearest the point, a Gauss-Newton in t (clamped between
        the sample's neighbours; :func:`~cadadapt.cad._kernels.project_to_curve_on_surface`)
        minimises ``|S(c(t)) - P|``.
        Every value is the distance to a point of the trimmed face (on its
        boundary), so the result never under-states the point's distance to
        the face's boundary, nor to the trimmed face.

        Parameters
        ----------
        points : (M, 3) float
        iterations : int

        Returns
        -------
        distance : (M,) float
            inf where the face has no trimming edge.
        uv : (M, 2) float
            The boundary point's (u, v) (NaN where none).
        """
        points = as_points(points)
        m = len(points)
        b = self._boundary_curves()
        best = np.full(m, np.inf)
        best_uv = np.full((m, 2), np.nan)
        if not len(b.t) or not m:
            return best, best_uv
        if self._boundary_trees is None:
            from scipy.spatial import cKDTree

            x = self.evaluate(b.uv)
            self._boundary_trees = []
            for c in range(len(b.curves)):
                own = np.flatnonzero(b.curve == c)
                step = float(np.linalg.norm(np.diff(x[own], axis=0), axis=1).max(initial=0.0))
                self._boundary_trees.append((own, cKDTree(x[own]), step))
        near = [tree.query(points) for _, tree, _ in self._boundary_trees]
        # An edge whose nearest sample is farther than another edge's by more
        # than its own sample step holds no nearer point (skipping one could
        # only over-state the distance, never under-state it).
        first = np.stack([d for d, _ in near], axis=1)
        reach = first.min(axis=1)
        spline = self.spline
        u0, _, v0, _ = spline.domain()
        period = np.array([x if x else 0.0 for x in spline.period])
        for c, (curve, (own, _, step), (_, j)) in enumerate(zip(b.curves, self._boundary_trees, near)):
            pts = np.flatnonzero(first[:, c] - step <= reach)
            if not len(pts):
                continue
            s = own[j[pts]]
            # From the nearest sample, between its neighbours (the nearest
            # point of the edge lies there where the samples resolve it).
            t_range = float(curve.knots_u[-1] - curve.knots_u[0])
            _, d, uv = project_to_curve_on_surface(*curve.kernel_args(), *spline.kernel_args(), np.array([u0, v0]),
                                                   period, points[pts], b.t[s], b.lo[s], b.hi[s], iterations,
                                                   1e-15 * max(t_range, 1e-300))
            better = d < best[pts]
            best[pts[better]] = d[better]
            best_uv[pts[better]] = uv[better]
        return best, best_uv

    def trimmed_distance(self, points, uv, distance, slack: float = 0.0, metric=None) -> np.ndarray:
        """Distance of each point to the trimmed face, given a point ``S(u, v)``
        of the untrimmed surface ``distance`` from it (its foot point, or
        any (u, v) that stands for it).

        Where the trimming holds (u, v) (the even-odd rule on the loops'
        polygons, exact where within their chord error: OCCT's classifier)
        ``distance`` stands; where not, ``S(u, v)`` is no point of the face
        and the distance to the face's boundary (:meth:`boundary_distance`)
        is taken. Near the loop that distance is taken without the exact
        classifier where it exceeds ``distance`` by at most ``slack``
        (either is then right to ``slack``).

        Parameters
        ----------
        points : (M, 3) float
        uv : (M, 2) float
        distance : (M,) float
            ``|P - S(u, v)|``.
        slack : float
            Model units.
        metric : (M, 2) float, optional
            |Su|, |Sv| at ``uv`` (evaluated here without them).

        Returns
        -------
        (M,) float
            Never below the distance to a point of the trimmed face.
        """
        uv = self.wrap(uv)
        distance = np.asarray(distance, dtype=float)
        out = distance.copy()
        loops, sag = self._trim_loops()
        if loops is None or not len(uv):
            return out
        umin, umax, vmin, vmax = self.uv_bounds
        clear = (uv[:, 0] >= umin) & (uv[:, 0] <= umax) & (uv[:, 1] >= vmin) & (uv[:, 1] <= vmax)
        cand = np.flatnonzero(clear)
        near = np.zeros(len(uv), dtype=bool)
        if metric is None:
            _, su, sv = self.evaluate(uv, 1)
            metric = np.c_[np.linalg.norm(su, axis=1), np.linalg.norm(sv, axis=1)]
        metric = np.asarray(metric, dtype=float)
        if len(cand):
            scale = np.maximum(metric[cand], 1e-300)
            sag_len = 2.0 * sag * np.maximum(scale[:, 0], scale[:, 1])
            odd, dist = _even_odd(uv[cand], loops, scale, band=2.0 * sag_len)
            near[cand] = dist <= sag_len
            clear[cand] = odd & ~near[cand]
        rest = np.flatnonzero(~clear)
        if not len(rest):
            return out
        out[rest], _ = self.boundary_distance(points[rest])
        # Within the polygon's chord error of a loop and farther from the
        # boundary than from S(u, v): inside or not decides, exactly.
        ask = rest[near[rest] & (out[rest] > distance[rest] + slack)]
        if len(ask):
            inside = self.contains(uv[ask], tol=0.0, metric=metric[ask], exact=True)
            out[ask[inside]] = distance[ask[inside]]
        return out


@dataclass(eq=False)
class _Boundary:
    """A face's trimming edges as 2-D curves (each a :class:`SplineSurface`
    of degree 0 in its second parameter, its points (u, v, 0)), and samples
    along them: each sample's parameter, curve and the parameters of its
    neighbours (the bracket a Newton step from it stays in)."""

    curves: list
    t: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    curve: np.ndarray
    uv: np.ndarray

    @classmethod
    def of(cls, pcurves, samples: int) -> "_Boundary":
        curves, t, lo, hi, which, uv = [], [], [], [], [], []
        for c, (knots, degree, poles, weights) in enumerate(pcurves):
            sp = SplineSurface(knots, np.array([0.0, 1.0]), (degree, 0), np.c_[poles, np.zeros(len(poles))][:, None, :],
                               None if weights is None else weights[:, None])
            t0, t1 = float(knots[degree]), float(knots[-degree - 1])
            n = max(samples, 4 * len(poles))
            ts = np.linspace(t0, t1, n + 1)
            curves.append(sp)
            t.append(ts)
            lo.append(np.r_[ts[0], ts[:-1]])
            hi.append(np.r_[ts[1:], ts[-1]])
            which.append(np.full(n + 1, c))
            uv.append(sp.evaluate(np.c_[ts, np.zeros_like(ts)])[:, :2])
        if not curves:
            return cls([], np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, dtype=int), np.zeros((0, 2)))
        return cls(curves, np.concatenate(t), np.concatenate(lo), np.concatenate(hi), np.concatenate(which),
                   np.vstack(uv))


@dataclass(eq=False)
class _LoopPolygons:
    """A face's trimming loops as polygons in (u, v): the loops as sampled
    and their segments binned for the compiled point-in-face test."""

    loops: list
    index: TrimIndex

    def __len__(self) -> int:
        return len(self.loops)

    @classmethod
    def of(cls, loops: list[np.ndarray]) -> "_LoopPolygons":
        a = np.vstack(loops)
        b = np.vstack([np.roll(loop, -1, axis=0) for loop in loops])
        return cls(list(loops), TrimIndex(a, b))


def _even_odd(uv: np.ndarray, loops: _LoopPolygons, scale: np.ndarray, band: np.ndarray, inside_too: bool = True):
    """Even-odd rule over all loops, and each point's distance to the loops
    where it is within its ``band`` of one (inf elsewhere; and for points
    inside the polygon unless ``inside_too``).

    Distances are measured with the (u, v) axes scaled by the point's
    ``scale`` (M, 2), to the nearest segment (exactly, not to a vertex).
    Both are one compiled pass (:func:`cadadapt.cad._kernels.point_in_loops`):
    the crossing number counts only the segments of the point's horizontal
    strip, the distance only those of the grid cells within the band.
    """
    return loops.index.query(uv, scale, band, inside_too)


@dataclass(frozen=True, eq=False)
class SharedEdge:
    """One edge two faces share, classified from the geometry
    (:mod:`cadadapt.cad.components`).

    Attributes
    ----------
    index : int
        Its position in :attr:`CadModel.shared_edges`.
    faces : (int, int)
        The two faces, the smaller index first.
    kind : str
        ``"seam"`` (two patches of one component: kept watertight),
        ``"intersection"`` (two components meet: it moves) or
        ``"boundary"`` (two faces of the domain's boundary, a symmetry plane
        on a far field).
    why : str
        What decided the kind (``"tangent"``, ``"iso-parametric on both
        sides"``, ``"closes the end of its component"``, ...).
    length : float
        Model units.
    iso_parametric : (bool, bool)
        Per face: the edge lies along a parameter boundary of the face's
        surface, where one row of poles alone defines it (holding that row
        keeps the edge in place).
    sides : (tuple or None, tuple or None)
        Per face: that boundary as (direction, end), direction 0 for u, 1
        for v, end 0 (minimum) or 1 (maximum); None where not iso-parametric.
    angle_deg : float
        The largest fold angle between the faces along it: 0 where they
        continue each other smoothly (NaN where it could not be told).
    gap : float
        How far apart the two faces are along it, as read (model units).
    points : (k, 3) float
        Samples along the edge (its ends left out).
    uv : ((k, 2) float, (k, 2) float)
        Their (u, v) on each of the two faces.
    """

    index: int
    faces: tuple
    kind: str
    why: str
    length: float
    iso_parametric: tuple
    sides: tuple
    angle_deg: float
    gap: float
    points: np.ndarray = field(repr=False)
    uv: tuple = field(repr=False)

    def side(self, face: int) -> int:
        """0 or 1: which of :attr:`faces` ``face`` is."""
        return self.faces.index(face)

    def other(self, face: int) -> int:
        return self.faces[1 - self.side(face)]

    def to_dict(self) -> dict:
        """The contract's ``shared_edges`` entry (JSON-ready)."""
        return {"faces": list(self.faces), "kind": self.kind, "why": self.why, "length": self.length,
                "iso_parametric": list(self.iso_parametric),
                "sides": [list(s) if s is not None else None for s in self.sides],
                "angle_deg": None if not np.isfinite(self.angle_deg) else self.angle_deg, "gap": self.gap}


@dataclass(eq=False)
class CadModel:
    """A CAD model as read: faces in contract order, components, shared edges.

    Attributes
    ----------
    path : str
        File the model was read from.
    format : str
        ``"step"`` or ``"iges"``.
    faces : list of Face
        ``faces[i]`` is face ``i`` of the contract's numbering.
    components : dict of str to list of int
        Named groups of face indices.
    component_source : str
        Where the components came from: ``"topology"`` (the shared edges'
        classification, no names), ``"file"`` (the file's names, which agree
        with the topology), ``"topology+file"`` (the topology's components,
        labelled by the file's names where it has them), each prefixed
        ``"user+"`` where ``--component`` overrides.
    shared_edges : list of SharedEdge
        Every edge two faces share (after sewing for unsewn files), one
        record per edge, classified (:mod:`cadadapt.cad.components`).
    bbox : (2, 3) float
        Bounding box of the whole model.
    edge_tolerance : float
        The largest OCCT tolerance of the model's edges and vertices (model
        units): how far apart its faces may be where they meet. A vertex on
        an edge is on both faces only to this accuracy.
    units : str
        The model's length unit (``"mm"``, ``"inch"``, ``"m"``...): the
        file's own unless ``load_cad(..., units=)`` asked for another.
    file_units : str
        The file's own length unit.
    resolution : float or None
        The accuracy the file states (model units): STEP's
        UNCERTAINTY_MEASURE_WITH_UNIT, IGES's minimum resolution (global
        parameter 19); None when it states none.
    warnings : list of str
        What the read tolerated (a metadata entity OCCT's check flagged,
        units the file does not give), one line each.
    corner_points : (V, 3) float
        The model's vertices where three or more faces meet.
    corner_faces : list of tuple of int
        The faces around each of them.
    tolerances : Tolerances
    timings_s : dict
        Wall times of the loading steps.
    deformed_faces : tuple of int
        Faces whose poles a deformation moved (empty for a model as read;
        see :func:`cadadapt.adaptation.deform.deform_cad`).
    held_sides : dict of int to list of (int, int)
        Per deformed face, the iso-parametric boundaries whose pole rows were
        held (or moved equally with the neighbour's) to keep its seams closed.
    seam_holds : tuple of dict
        How a deformation kept each seam it touched closed
        (:func:`cadadapt.adaptation.deform.deform_cad`).
    deformation_records : tuple of dict
        Per deformation: its kind, faces, the largest pole displacement asked
        for and the largest surface displacement realised.
    """

    path: str
    format: str
    faces: list[Face]
    components: dict[str, list[int]]
    component_source: str
    shared_edges: list[SharedEdge]
    bbox: np.ndarray
    edge_tolerance: float = 0.0
    units: str = "mm"
    file_units: str = "mm"
    resolution: float | None = None
    warnings: list = field(default_factory=list)
    corner_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    corner_faces: list = field(default_factory=list, repr=False)
    tolerances: Tolerances = DEFAULT_TOLERANCES
    timings_s: dict = field(default_factory=dict)
    deformed_faces: tuple = ()
    held_sides: dict = field(default_factory=dict)
    seam_holds: tuple = ()
    deformation_records: tuple = ()
    _shape: object = field(default=None, repr=False)
    _topo: tuple = field(default=None, repr=False)
    _samples: dict = field(default_factory=dict, repr=False)
    _edge_tol: np.ndarray | None = field(default=None, repr=False)

    @property
    def size(self) -> float:
        """Model size L: the diagonal of the bounding box (model units)."""
        return float(np.linalg.norm(self.bbox[1] - self.bbox[0]))

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @property
    def shared_pairs(self) -> list[tuple[int, int]]:
        """The pairs (a, b), a < b, of faces sharing at least one edge."""
        return sorted({e.faces for e in self.shared_edges})

    def edges_of(self, face: int, kind: str | None = None) -> list[SharedEdge]:
        """The shared edges of ``face`` (of one ``kind`` only, if given)."""
        return [e for e in self.shared_edges if face in e.faces and (kind is None or e.kind == kind)]

    def face_samples(self, face: int, n: int = 24) -> np.ndarray:
        """(m, 2) (u, v) inside the trimmed face: the nodes of an n x n grid
        over its (u, v) box that the face contains, for measuring how far a
        deformation moved it (computed once per face; a deformed copy
        shares them: its faces keep their (u, v))."""
        key = (face, n)
        if key not in self._samples:
            f = self.faces[face]
            u0, u1, v0, v1 = f.uv_bounds
            uu, vv = np.meshgrid(np.linspace(u0, u1, n), np.linspace(v0, v1, n), indexing="ij")
            uv = np.c_[uu.ravel(), vv.ravel()]
            self._samples[key] = uv[f.contains(uv, exact=False)]
        return self._samples[key]

    def pair_tolerance(self, face_a, face_b) -> np.ndarray:
        """How far apart faces ``face_a`` and ``face_b`` may be where they
        meet (model units, element-wise): the largest OCCT tolerance of the
        edges they share; of each face's own edges where ``face_a ==
        face_b``; the larger of the two faces' own where they share no edge.
        :attr:`edge_tolerance` where the model has no topology."""
        if self._edge_tol is None:
            if self._topo is None:
                self._edge_tol = np.full((self.n_faces, self.n_faces), float(self.edge_tolerance))
            else:
                self._edge_tol = topology.edge_tolerances(*self._topo)
        return self._edge_tol[np.asarray(face_a, dtype=np.int64), np.asarray(face_b, dtype=np.int64)]

    @property
    def edge_accuracy(self) -> float:
        """How far apart two faces may be where they meet, as the file
        leaves them (model units): the largest of OCCT's edge and vertex
        tolerances and the resolution the file states. What "on an edge"
        means for a vertex of this model."""
        return max(self.edge_tolerance, self.resolution or 0.0)

    def component_of(self, face: int) -> str | None:
        return self.faces[face].component

    def face_ids(self, faces=None, component: str | None = None) -> list[int]:
        """Face indices named by a face list or a component name (one of them)."""
        if (faces is None) == (component is None):
            raise ComponentError("give either faces or component, not both or neither")
        if component is not None:
            if component not in self.components:
                raise ComponentError(f"no component named {component!r}; the CAD has "
                                     f"{sorted(self.components) or 'none'}")
            return list(self.components[component])
        ids = [int(f) for f in np.atleast_1d(faces)]
        for f in ids:
            if not 0 <= f < self.n_faces:
                raise ComponentError(f"face {f} does not exist; the CAD has faces 0..{self.n_faces - 1}")
        return ids

    def open_edges(self) -> list[str]:
        """The shared edges along which the deformed faces no longer meet.

        A deformation moves poles: the faces keep their trimming in (u, v).
        Where both faces of an edge move alike (a bump away from the
        junction, a component moved with everything it meets) the edge
        stands; where one moves and the other does not (a wing translated
        or rotated along a fixed fuselage, an FFD box cutting the junction)
        the trimming curves no longer meet, and the intersection has to be
        re-computed (:meth:`save_step` does). Measured at the edge's
        samples, on the deformed faces: farther apart than as read by more
        than the on-CAD tolerance or the edge's OCCT tolerance, whichever is
        larger.

        Returns
        -------
        list of str
            One line per open edge, the worst first (empty: every edge stands).
        """
        return [f"faces {e.faces[0]} and {e.faces[1]} ({self.faces[e.faces[0]].component}, "
                f"{self.faces[e.faces[1]].component}) no longer meet along their {e.kind} edge e{e.index}: "
                f"{worst / self.size:.1e} L apart" for worst, e in self._open_shared_edges()]

    def _open_shared_edges(self) -> list[tuple[float, SharedEdge]]:
        """(how far apart, edge) per open edge (:meth:`open_edges`), the worst first."""
        moved = set(self.deformed_faces)
        tol = self.tolerances.absolute("on_cad", self.size)
        out = []
        for e in self.shared_edges:
            a, b = e.faces
            if not ({a, b} & moved) or not len(e.uv[0]):
                continue
            apart = np.linalg.norm(self.faces[a].evaluate(e.uv[0]) - self.faces[b].evaluate(e.uv[1]), axis=1)
            allowed = e.gap + max(tol, float(self.pair_tolerance(a, b)))
            worst = float(np.nanmax(apart)) if np.isfinite(apart).any() else np.inf
            if not worst <= allowed:
                out.append((worst, e))
        return sorted(out, key=lambda t: -t[0])

    def _junction(self, what: str) -> list[tuple[int, int]]:
        """The face pairs whose intersection is re-computed: those of every
        intersection edge between the two components an open edge joins,
        on a face that an open intersection edge (or one of these) bounds
        (the whole loop of a wing's root, where a bump moved part of it).
        Each pair (a, b) has a in the first component, b in the second.

        Raises
        ------
        DeformedCadInvalid
            A seam (an edge within one component) is open, or open
            intersections join more than two components.
        """
        from ..errors import DeformedCadInvalid

        opened = self._open_shared_edges()
        if not opened:
            return []
        seams = [e for _, e in opened if e.kind != "intersection"]
        comps = {tuple(sorted((self.faces[e.faces[0]].component or "", self.faces[e.faces[1]].component or "")))
                 for _, e in opened}
        if seams or len(comps) > 1:
            why = (f"its {seams[0].kind} edge e{seams[0].index} (faces {seams[0].faces[0]} and {seams[0].faces[1]}) "
                   "is open, and only the intersection between two components is re-computed" if seams else
                   f"the moved intersections join more than two components ({sorted(comps)}), and only the "
                   "intersection between two components is re-computed")
            raise DeformedCadInvalid(f"{what}: {self.open_edges()[0]}; {why}")
        first, second = next(iter(comps))
        joins = [e for e in self.shared_edges if e.kind == "intersection"
                 and tuple(sorted((self.faces[e.faces[0]].component or "",
                                   self.faces[e.faces[1]].component or ""))) == (first, second)]
        faces = {f for _, e in opened for f in e.faces}
        while True:
            more = {f for e in joins if set(e.faces) & faces for f in e.faces} - faces
            if not more:
                break
            faces |= more
        pairs = []
        for e in joins:
            if set(e.faces) & faces:
                a, b = e.faces
                pairs.append((a, b) if (self.faces[a].component or "") == first else (b, a))
        return sorted(set(pairs))

    def _deformed_shape(self, what: str):
        """The OCCT shape of the deformed model: the deformed surfaces on the
        original topology, the moved intersections re-computed
        (:func:`~cadadapt.cad.retrim.retrimmed_shape`)."""
        from ..errors import DeformedCadInvalid
        from .retrim import JunctionNotRecomputed, retrimmed_shape
        from .step import shape_with_surfaces

        if not self.deformed_faces:
            return self._shape
        junction = self._junction(what)
        tol = self.tolerances.absolute("on_cad", self.size)
        shape = shape_with_surfaces(self._shape, {i: kernel.bspline_surface(self.faces[i])
                                                  for i in self.deformed_faces}, tol)
        if not junction:
            return shape
        samples = {i: self.face_samples(i) for pair in junction for i in pair}
        try:
            return retrimmed_shape(shape, junction, samples, max(tol, self.edge_accuracy))
        except JunctionNotRecomputed as err:
            a, b = junction[0]
            raise DeformedCadInvalid(f"{what}: the intersection of {self.faces[a].component} and "
                                     f"{self.faces[b].component} (faces {sorted({p[0] for p in junction})} and "
                                     f"{sorted({p[1] for p in junction})}) cannot be re-computed on the deformed "
                                     f"surfaces: {err}") from None

    def save_step(self, path, *, inputs=()) -> None:
        """Write the model (deformed faces included) as STEP, atomically.

        The deformed faces get their new NURBS surfaces; where their edges
        stand (:meth:`open_edges`) the trimming is the original one in
        (u, v), the edges' 3D curves rebuilt from it. Where a deformation
        moved an intersection between two components (a bump at the wing's
        root, a rigid move or FFD of the wing along the fuselage) the
        intersection is re-computed on the deformed surfaces
        (:func:`~cadadapt.cad.retrim.retrimmed_shape`): the wing's root
        faces trimmed by the fuselage, the fuselage's hole cut by the wing,
        the face numbering kept. The file written is read back and checked
        before it is kept: OCCT's BRepCheck, the same faces in the same
        numbering with the same areas, the deformed surfaces. Component
        names are written as XCAF face names, and the numbers in the
        model's units (labelled with them).

        Raises
        ------
        DeformedCadInvalid
            A seam no longer stands, the moved intersection cannot be
            re-computed (the components no longer meet), or the file does
            not read back as the model (no file is left; exit 3 on the
            command line).
        GridWriteError
            Not a STEP suffix, an input file, or it cannot be written.
        """
        from ..errors import DeformedCadInvalid, GridWriteError
        from ..files import atomic_path, refuse_inputs
        from .read import STEP_SUFFIXES
        from .step import write_step, written_step_faults

        target = Path(path)
        if target.suffix.lower() not in STEP_SUFFIXES:
            raise GridWriteError(f"{path}: the deformed CAD is written as STEP (.step or .stp)")
        refuse_inputs(target, inputs, GridWriteError)
        shape = self._deformed_shape(f"{path}: the deformed CAD is not written")
        expected = {}
        for i in self.deformed_faces:
            uv = self.face_samples(i)[:64]
            expected[i] = (uv, self.faces[i].evaluate(uv))
        with atomic_path(target, error=GridWriteError) as tmp:
            write_step(shape, self.components, str(tmp), units=self.units)
            faults = written_step_faults(str(tmp), shape, self.units, expected,
                                         max(1e-9 * self.size, self.edge_accuracy))
            if faults:
                raise DeformedCadInvalid(f"{path}: the deformed CAD is not written: {faults[0]}"
                                         + (f" (and {len(faults) - 1} more faults)" if len(faults) > 1 else ""))

    def write_brep(self, path, *, tolerances: Tolerances | None = None) -> None:
        """Write the model as read, in the form gmsh should mesh, as OCCT BRep.

        The shape is the NURBS form cadadapt evaluates: when any face is not
        a B-spline or a plane, the whole shape is converted at once (so
        edges stay shared and each face gets the surface of its
        :class:`Face`); an IGES model of several faces, which arrives
        unsewn, is sewn. gmsh's parametric coordinates on the written faces
        are then cadadapt's (u, v). Deformed faces are written with their
        deformed surfaces and the moved intersections re-computed, as
        :meth:`save_step` does.

        Parameters
        ----------
        path : str or os.PathLike
            The ``.brep`` file to write.
        tolerances : Tolerances, optional
            For the sewing tolerance; the model's own by default.

        Raises
        ------
        OSError
            OCCT could not write the file.
        """
        tolerances = self.tolerances if tolerances is None else tolerances
        shape = self._deformed_shape("the deformed CAD cannot be meshed")
        if any(f.surface_type not in ("bspline", "plane") for f in self.faces):
            shape = kernel.nurbs_shape(shape)
        if self.format == "iges" and self.n_faces > 1:
            shape, _ = topology.sew(kernel.map_faces(shape), tolerances.absolute("sewing", self.size))
        kernel.write_brep(shape, str(path))

    def summary(self) -> dict:
        """What ``cadadapt inspect`` reports, as JSON-ready Python values."""
        return {
            "path": self.path,
            "format": self.format,
            "n_faces": self.n_faces,
            "units": self.units,
            "file_units": self.file_units,
            "model_size": self.size,
            "edge_tolerance": self.edge_tolerance,
            "resolution": self.resolution,
            "warnings": list(self.warnings),
            "bbox": self.bbox.tolist(),
            "components": {k: list(v) for k, v in self.components.items()},
            "component_source": self.component_source,
            "faces": [{
                "index": f.index,
                "surface_type": f.surface_type,
                "degree": list(f.degree),
                "n_poles": list(f.n_poles),
                "rational": f.rational,
                "periodic": list(f.periodic),
                "uv_bounds": list(f.uv_bounds),
                "surface_bounds": list(f.surface_bounds),
                "bbox": f.bbox.tolist(),
                "component": f.component,
            } for f in self.faces],
            "shared_edges": [e.to_dict() for e in self.shared_edges],
        }
