"""Element sizes from the faces' curvature, computed from the exact surfaces.

A curved region of radius R is meshed with at most ``2 pi R / N`` spacing
(N elements per 2 pi of arc). Two bounds, both on sizes the meshing already
has (no extra gmsh points, no extra gmsh option):

- per face: a face's size is at most 2 pi / (N k_f), k_f the curvature
  exceeded on :data:`FACE_PEAK_AREA` of its area (a sphere, a fuselage, a
  pipe), and
- per curve: a CAD edge across which its faces bend sharply (a wing's
  leading edge when the upper and lower surfaces meet there) is spaced at
  most 2 pi / (N k_c), k_c exceeded on :data:`CURVE_PEAK_LENGTH` of its
  length by the largest curvature of its faces within :data:`CURVE_BAND`
  face sizes of it, held out to 1.5 / k_c from the edge and then graded
  as the edges are.

gmsh's own ``Mesh.MeshSizeFromCurvature`` is not used: it takes each curve's
spacing from the largest curvature of its faces along it and does not
grade it, so the bundled F6's wing surfaces, whose curvature spikes in the
last 0.01 mm before the trailing edge (on 0.0002-0.4 mm^2 of 38,000), put
the trailing-edge curves at gmsh's smallest size (360 -> 2,512 nodes),
Frontal-Delaunay failed on the wing and gmsh crawled in MeshAdapt. The
area fractions here leave such spikes, and the poles (a nose's tip, NaN),
out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Elements per 2 pi of curvature by default: spacing at most 2 pi R / 16
#: (a 22.5-degree turn of the normal per element, a chord's sagitta about
#: R (1 - cos(11.25 deg)) = 0.019 R).
CURVATURE_ELEMENTS = 16
#: Samples per parameter direction of a face's first pass (its curvature
#: is then sampled finer where the coarse cells are longer than the size).
_COARSE = 33
#: Most subdivisions of one coarse interval, and most samples on a face.
_MAX_SPLIT = 32
_MAX_SAMPLES = 200_000
#: A face's curvature bound is the curvature exceeded on this fraction of
#: its area: a face bent all over (a sphere, a cylinder) is sized by it, a
#: face curved only along one edge (a wing surface at its leading edge,
#: about pi R / 2 c of it) is left to the curve bound.
FACE_PEAK_AREA = 0.1
#: A curve's bound is the curvature exceeded along this fraction of its
#: length by the largest of its faces' within CURVE_BAND of their sizes
#: from it: a leading edge's smaller radii (towards the tip) set it, the
#: F6's trailing-edge spikes (along at most 36 mm of 300-400) and a wing's
#: leading edge at one end of a wing-body intersection do not.
CURVE_PEAK_LENGTH = 0.25
CURVE_BAND = 0.5
#: A sample whose parametrisation has sqrt(EG - F^2) below this fraction
#: of |Su| |Sv| (a pole, a degenerate edge) has no curvature of its own.
_DEGENERATE = 1e-6
#: ... or |Su| (|Sv|) below this fraction of its largest on the samples.
_POLE = 1e-3


@dataclass(frozen=True)
class CurvatureSamples:
    """Samples of the faces' largest principal curvature, inside the
    trimmed faces, poles left out.

    Attributes
    ----------
    points : (K, 3) float
    kappa : (K,) float
        Largest principal curvature |k|max (1 / length).
    face : (K,) int
    area : (K,) float
        The face area each sample stands for.
    """

    points: np.ndarray
    kappa: np.ndarray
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


def curvature_samples(cad, sizes, elements: int) -> CurvatureSamples:
    """Curvature samples of every face, fine enough where 2 pi R /
    ``elements`` is below the face's size.

    Each face is sampled on a 33 x 33 grid of its (u, v) box, then on the
    tensor grid that splits every interval whose cells are longer than the
    curvature's size there (up to 32 parts, 200,000 samples a face), so a
    leading edge a few tenths of a millimetre round is sampled at about its
    own size; samples outside the trimmed face or at a degenerate
    parametrisation are dropped. A face whose curvature nowhere asks for
    less than its size has only its coarse samples.

    Parameters
    ----------
    cad : CadModel
    sizes : (F,) float
        Each face's element size without the curvature.
    elements : int
        N, elements per 2 pi.

    Returns
    -------
    CurvatureSamples
    """
    pts, kap, face_of, area = [], [], [], []
    step = 2.0 * math.pi / elements
    for f, face in enumerate(cad.faces):
        cap = float(sizes[f])
        u0, u1, v0, v1 = face.uv_bounds
        u, v = np.linspace(u0, u1, _COARSE), np.linspace(v0, v1, _COARSE)
        uu, vv = np.meshgrid(u, v, indexing="ij")
        uv = np.c_[uu.ravel(), vv.ravel()]
        k = max_curvature(face, uv).reshape(_COARSE, _COARSE)
        hk = np.where(np.isfinite(k) & (k > 0), step / np.maximum(k, 1e-300), np.inf)
        if (hk < cap).any():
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
        k = k.ravel()
        x, su, sv = face.evaluate(uv, 1)
        da = np.linalg.norm(np.cross(su, sv), axis=1) * np.outer(_node_widths(u), _node_widths(v)).ravel()
        keep = np.flatnonzero(np.isfinite(k))
        keep = keep[face.contains(uv[keep], exact=False)]
        pts.append(x[keep])
        kap.append(k[keep])
        face_of.append(np.full(len(keep), f))
        area.append(da[keep])
    return CurvatureSamples(np.vstack(pts), np.concatenate(kap), np.concatenate(face_of), np.concatenate(area))


def _exceeded_on(kappa: np.ndarray, area: np.ndarray, fraction: float) -> float:
    """The curvature exceeded on ``fraction`` of the samples' total area."""
    if not len(kappa):
        return 0.0
    order = np.argsort(-kappa, kind="stable")
    cum = np.cumsum(area[order])
    return float(kappa[order[min(np.searchsorted(cum, fraction * cum[-1]), len(order) - 1)]])


def face_bounds(samples: CurvatureSamples, n_faces: int, elements: int) -> np.ndarray:
    """Each face's curvature bound 2 pi / (N k_f), k_f exceeded on
    :data:`FACE_PEAK_AREA` of its sampled area (inf where flat).

    Returns
    -------
    (F,) float
    """
    out = np.full(n_faces, np.inf)
    for f in range(n_faces):
        sel = samples.face == f
        k = _exceeded_on(samples.kappa[sel], samples.area[sel], FACE_PEAK_AREA)
        if k > 0:
            out[f] = 2.0 * math.pi / (elements * k)
    return out


def curve_bounds(samples: CurvatureSamples, polylines: dict, curve_faces: dict, sizes, elements: int) -> dict:
    """Each curve's curvature bound 2 pi / (N k_c), k_c exceeded along
    :data:`CURVE_PEAK_LENGTH` of the curve by the largest curvature of the
    samples of its faces within ``CURVE_BAND`` sizes of it that are
    nearest each of its points (a point with none counts as flat);
    curves with no such samples are left out.

    Parameters
    ----------
    samples : CurvatureSamples
    polylines : dict of int to (P, 3) float
        Points along each curve, closer than a tenth of the band.
    curve_faces : dict of int to list of int
        Faces each curve bounds.
    sizes : (F,) float
        Each face's element size without the curvature.
    elements : int

    Returns
    -------
    dict of int to float
        Curve -> largest spacing along it.
    """
    from scipy.spatial import cKDTree

    by_face = {f: np.flatnonzero(samples.face == f) for f in np.unique(samples.face).tolist()}
    out = {}
    for c, line in sorted(polylines.items()):
        faces = [f for f in curve_faces.get(c, ()) if f in by_face]
        if not faces or len(line) < 2:
            continue
        band = CURVE_BAND * float(min(sizes[f] for f in faces))
        sel = np.concatenate([by_face[f] for f in faces])
        lo, hi = line.min(axis=0) - band, line.max(axis=0) + band
        sel = sel[((samples.points[sel] >= lo) & (samples.points[sel] <= hi)).all(axis=1)]
        if not len(sel):
            continue
        d, at = cKDTree(line).query(samples.points[sel], distance_upper_bound=band)
        near = np.isfinite(d)
        along = np.zeros(len(line))
        np.maximum.at(along, at[near], samples.kappa[sel[near]])
        k = _exceeded_on(along, np.ones(len(line)), CURVE_PEAK_LENGTH)
        if k > 0:
            out[c] = 2.0 * math.pi / (elements * k)
    return out
