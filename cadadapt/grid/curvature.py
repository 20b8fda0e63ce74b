"""Element sizes from the faces' curvature, computed from the exact surfaces.

A curved region of radius R is meshed with at most ``2 pi R / N`` spacing
(N elements per 2 pi of arc: a wing's leading edge, a fuselage's nose), by
points on the faces where that size is finer than the face's own. gmsh's
own option (``Mesh.MeshSizeFromCurvature``) is not used: it takes each
curve's spacing from the largest curvature of the faces along it and does
not grade it into the faces, so a thin blunt trailing edge (the bundled
F6's, 0.2-0.55 wide, radius about half that) put the curves it shares with
the wing at gmsh's smallest size (790-2,500 nodes on curves that had
52-360), Frontal-Delaunay failed on the wing's faces next to them, gmsh
fell back to MeshAdapt, and the grid had not finished after 5 minutes.
Here the size follows each face's own principal curvatures, is never finer
than the face's edges are at its thin-face bound (a face narrower than the
circle is resolved across by its edges) nor than 5 edge tolerances, and
grows away from the curved region by the grading of the other bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Elements per 2 pi of curvature by default: spacing at most 2 pi R / 20
#: (an 18-degree turn of the normal per element, a chord's sagitta about
#: R (1 - cos(9 deg)) = 0.012 R).
CURVATURE_ELEMENTS = 20
#: Samples per parameter direction of a face's first pass (its curvature
#: is then sampled finer where the coarse cells are longer than the size).
_COARSE = 33
#: Most subdivisions of one coarse interval, and most samples on a face.
_MAX_SPLIT = 64
_MAX_SAMPLES = 400_000
#: The curvature's size on a face is not below the size on its most
#: curved this fraction of its area: peaks on less (a pole, a tail cone's
#: tip, the F6 wing's last 0.01 mm before its trailing edge, where the
#: sizes went down to the edge-tolerance floor on 0.0002-0.4 mm^2 of
#: 38,000) are not chased; a leading edge of radius R on a chord c covers
#: about pi R / 2 c of its face, so any real one is kept.
PEAK_AREA = 1e-4
#: A sample whose parametrisation has sqrt(EG - F^2) below this fraction
#: of |Su| |Sv| (a pole, a degenerate edge) has no curvature of its own.
_DEGENERATE = 1e-6
#: ... or |Su| (|Sv|) below this fraction of its largest on the samples.
_POLE = 1e-3


@dataclass(frozen=True)
class CurvatureSamples:
    """Points of the faces where the curvature asks for a size finer than
    the faces'.

    Attributes
    ----------
    points : (K, 3) float
    size : (K,) float
        2 pi R / N at each point (R the smallest principal radius), not
        below the face's lowest size (see :func:`curvature_samples`).
    face : (K,) int
    area : (K,) float
        The face area each point stands for (for the vertex estimate).
    """

    points: np.ndarray
    size: np.ndarray
    face: np.ndarray
    area: np.ndarray


def max_curvature(face, uv: np.ndarray) -> np.ndarray:
    """Largest principal curvature |k1| of ``face`` at ``uv`` (M, 2), from
    the first and second fundamental forms: mean H = (EN - 2FM + GL) /
    (2 (EG - F^2)), Gaussian K = (LN - M^2) / (EG - F^2), |k|max = |H| +
    sqrt(H^2 - K). NaN where the parametrisation degenerates (a pole:
    |Su| or |Sv| below 1e-3 of its largest on ``uv``).

    Returns
    -------
    (M,) float
    """
    _, su, sv, suu, suv, svv = face.evaluate(uv, 2)
    n = np.cross(su, sv)
    jac = np.linalg.norm(n, axis=1)
    nu, nv = np.linalg.norm(su, axis=1), np.linalg.norm(sv, axis=1)
    # A pole: |Su| or |Sv| vanishing against its largest over the samples
    # (the angle between them alone stays finite there).
    ok = (jac > _DEGENERATE * np.maximum(nu * nv, 1e-300)) & (nu > _POLE * nu.max()) & (nv > _POLE * nv.max())
    n = n / np.where(ok, jac, 1.0)[:, None]
    e, f, g = (np.einsum("ij,ij->i", a, b) for a, b in ((su, su), (su, sv), (sv, sv)))
    ll, mm, nn = (np.einsum("ij,ij->i", a, n) for a in (suu, suv, svv))
    det = np.where(ok, e * g - f * f, 1.0)
    h = (e * nn - 2.0 * f * mm + g * ll) / (2.0 * det)
    k = (ll * nn - mm * mm) / det
    out = np.abs(h) + np.sqrt(np.maximum(h * h - k, 0.0))
    return np.where(ok, out, np.nan)


def _refined(knots: np.ndarray, splits: np.ndarray) -> np.ndarray:
    """``knots`` (n,) with interval i split into ``splits[i]`` equal parts."""
    parts = [np.linspace(a, b, int(k), endpoint=False) for a, b, k in zip(knots[:-1], knots[1:], splits)]
    return np.concatenate(parts + [knots[-1:]])


def _node_widths(t: np.ndarray) -> np.ndarray:
    """Parameter width each node of ``t`` (n,) stands for (half its two intervals)."""
    d = np.diff(t)
    return 0.5 * (np.r_[0.0, d] + np.r_[d, 0.0])


def curvature_samples(cad, geometry, elements: int, lowest) -> CurvatureSamples:
    """The points of every face where 2 pi R / ``elements`` is finer than
    the face's extent (any size a face gets is below it), not below the
    size on the face's most curved :data:`PEAK_AREA` of its area.

    Each face is sampled on a 33 x 33 grid of its (u, v) box, then on the
    tensor grid that splits every interval whose cells are longer than the
    curvature's size there (up to 64 parts, 400,000 samples a face), so a
    leading edge a few tenths of a millimetre round is sampled at its own
    size; samples outside the trimmed face or at a degenerate
    parametrisation are dropped.

    Parameters
    ----------
    cad : CadModel
    geometry : FaceGeometry
    elements : int
        N, elements per 2 pi.
    lowest : (F,) float
        Lowest size on each face (the edge-tolerance floor, and the face's
        thin-face bound at its edges): sizes are not taken below it.

    Returns
    -------
    CurvatureSamples
    """
    pts, size, face_of, area = [], [], [], []
    lowest = np.broadcast_to(np.asarray(lowest, dtype=float), (cad.n_faces,))
    for f, face in enumerate(cad.faces):
        cap = float(geometry.extent[f])
        u0, u1, v0, v1 = face.uv_bounds
        u, v = np.linspace(u0, u1, _COARSE), np.linspace(v0, v1, _COARSE)
        uu, vv = np.meshgrid(u, v, indexing="ij")
        uv = np.c_[uu.ravel(), vv.ravel()]
        k = max_curvature(face, uv).reshape(_COARSE, _COARSE)
        hk = np.where(np.isfinite(k) & (k > 0), (2.0 * math.pi / elements) / np.maximum(k, 1e-300), np.inf)
        hk = np.maximum(hk, lowest[f])
        if not (hk < cap).any():
            continue
        x = face.evaluate(uv).reshape(_COARSE, _COARSE, 3)
        lu = np.linalg.norm(np.diff(x, axis=0), axis=2)              # (n-1, n)
        lv = np.linalg.norm(np.diff(x, axis=1), axis=2)              # (n, n-1)
        cell = np.minimum(np.minimum(hk[:-1, :-1], hk[1:, :-1]), np.minimum(hk[:-1, 1:], hk[1:, 1:]))
        need = cell < cap
        ku = np.where(need, np.maximum(lu[:, :-1], lu[:, 1:]) / cell, 1.0).max(axis=1)
        kv = np.where(need, np.maximum(lv[:-1], lv[1:]) / cell, 1.0).max(axis=0)
        ku, kv = np.clip(np.ceil(ku), 1, _MAX_SPLIT), np.clip(np.ceil(kv), 1, _MAX_SPLIT)
        total = (ku.sum() + 1) * (kv.sum() + 1)
        if total > _MAX_SAMPLES:
            shrink = math.sqrt(_MAX_SAMPLES / total)
            ku, kv = np.maximum(np.ceil(ku * shrink), 1), np.maximum(np.ceil(kv * shrink), 1)
        u, v = _refined(u, ku), _refined(v, kv)
        uu, vv = np.meshgrid(u, v, indexing="ij")
        uv = np.c_[uu.ravel(), vv.ravel()]
        k = max_curvature(face, uv)
        hk = np.maximum(np.where(np.isfinite(k) & (k > 0), (2.0 * math.pi / elements) / np.maximum(k, 1e-300),
                                 np.inf), lowest[f])
        _, su, sv = face.evaluate(uv, 1)
        da = np.linalg.norm(np.cross(su, sv), axis=1) * np.outer(_node_widths(u), _node_widths(v)).ravel()
        keep = np.flatnonzero(hk < cap)
        keep = keep[face.contains(uv[keep], exact=False)]
        if not len(keep):
            continue
        order = keep[np.argsort(hk[keep], kind="stable")]
        at = np.searchsorted(np.cumsum(da[order]), PEAK_AREA * float(geometry.area[f]))
        hk[keep] = np.maximum(hk[keep], hk[order[min(at, len(order) - 1)]])
        pts.append(face.evaluate(uv[keep]))
        size.append(hk[keep])
        face_of.append(np.full(len(keep), f))
        area.append(da[keep])
    if not pts:
        return CurvatureSamples(np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=int), np.zeros(0))
    return CurvatureSamples(np.vstack(pts), np.concatenate(size), np.concatenate(face_of), np.concatenate(area))


def thinned(points: np.ndarray, spacing: float) -> np.ndarray:
    """Indices of ``points`` (K, 3), one in each cube of side ``spacing``
    (the first in order): a distance field through them is within
    ``spacing`` of one through all."""
    cell = np.floor(points / spacing).astype(np.int64)
    _, first = np.unique(cell, axis=0, return_index=True)
    return np.sort(first)

