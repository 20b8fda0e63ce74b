"""Topology of the read shape through OCCT: sewing, shared edges, connectivity.

Files that arrive unsewn (IGES, loose STEP faces) share no edges until
sewn; :func:`sew` gives, per face as read, its face in the sewn shape, and
the other functions take such a (shape, faces) pair, so face ``i`` of the
lists is face ``i`` of the contract's numbering whichever shape is queried.
"""

from __future__ import annotations

import numpy as np

from OCP.BRep import BRep_Tool
from OCP.BRepAdaptor import BRepAdaptor_Curve, BRepAdaptor_Curve2d
from OCP.BRepBuilderAPI import BRepBuilderAPI_Sewing
from OCP.GCPnts import GCPnts_AbscissaPoint
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_SHELL, TopAbs_SOLID, TopAbs_VERTEX
from OCP.TopExp import TopExp, TopExp_Explorer
from OCP.TopoDS import TopoDS
from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape, TopTools_IndexedMapOfShape

__all__ = ["sew", "shared_edge_pairs", "edge_samples", "connected_groups", "corner_points", "edge_tolerances"]


def sew(faces: list, tolerance: float):
    """Sew ``faces`` into one shape.

    Parameters
    ----------
    faces : list of TopoDS_Face
    tolerance : float
        Sewing tolerance (model units).

    Returns
    -------
    sewn : TopoDS_Shape
    mapped : list of TopoDS_Face
        Per input face, its face in ``sewn`` (the face itself when sewing
        left it unmodified).
    """
    sewing = BRepBuilderAPI_Sewing(tolerance)
    for f in faces:
        sewing.Add(f)
    sewing.Perform()
    sewn = sewing.SewedShape()
    mapped = []
    for f in faces:
        if sewing.IsModified(f):
            mapped.append(sewing.Modified(f))
        else:
            mapped.append(f)
    return sewn, mapped


def _index_map(faces: list) -> TopTools_IndexedMapOfShape:
    # FindIndex gives 1-based positions in `faces`, 0 for a face not in it.
    fmap = TopTools_IndexedMapOfShape()
    for f in faces:
        fmap.Add(f)
    return fmap


def _edge_owners(shape) -> TopTools_IndexedDataMapOfShapeListOfShape:
    anc = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_EDGE, TopAbs_FACE, anc)
    return anc


def shared_edge_pairs(shape, faces: list) -> list[tuple[int, int]]:
    """Pairs (i, j), i < j, of faces (by index in ``faces``) sharing an edge of
    ``shape``; an edge shared by a face with itself (a seam) is left out."""
    fmap = _index_map(faces)
    anc = _edge_owners(shape)
    pairs = set()
    for e in range(1, anc.Extent() + 1):
        idx = sorted({fmap.FindIndex(f) - 1 for f in anc.FindFromIndex(e)} - {-1})
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                pairs.add((idx[a], idx[b]))
    return sorted(pairs)


def edge_samples(shape, faces: list, samples: int = 33) -> list[dict]:
    """Every edge of ``shape`` that two faces of ``faces`` share, sampled.

    One record per edge (not per face pair: the upper and lower surfaces
    of a wing share two, the leading and the trailing edge). An edge
    shared by a face with itself (a periodic seam) and a degenerate edge
    (a pole of a sphere, a collapsed nose) are left out; an edge of three
    or more faces (non-manifold) gives a record per pair.

    Parameters
    ----------
    shape : TopoDS_Shape
    faces : list of TopoDS_Face
        In the contract's numbering (the faces of ``shape``).
    samples : int
        Points per edge, at the midpoints of ``samples`` equal steps of the
        edge's parameter (its ends, shared with other edges, left out).

    Returns
    -------
    list of dict
        ``faces`` (a, b) with a < b; ``points`` (samples, 3) on the edge's
        3D curve; ``uv`` ((samples, 2), (samples, 2)): the pcurve's (u, v)
        on each face's surface as read (None where a face has no pcurve);
        ``length`` of the edge (model units), in the order OCCT maps edges.
    """
    fmap = _index_map(faces)
    anc = _edge_owners(shape)
    out = []
    for e in range(1, anc.Extent() + 1):
        edge = TopoDS.Edge_s(anc.FindKey(e))
        if BRep_Tool.Degenerated_s(edge):
            continue
        owners = {}
        for f in anc.FindFromIndex(e):
            i = fmap.FindIndex(f) - 1
            if i >= 0 and i not in owners:
                owners[i] = TopoDS.Face_s(f)
        idx = sorted(owners)
        if len(idx) < 2:
            continue
        curve = BRepAdaptor_Curve(edge)
        t0, t1 = curve.FirstParameter(), curve.LastParameter()
        t = t0 + (np.arange(samples) + 0.5) / samples * (t1 - t0)
        points = np.array([[p.X(), p.Y(), p.Z()] for p in (curve.Value(x) for x in t)])
        length = float(GCPnts_AbscissaPoint.Length_s(curve))
        uv = {}
        for i in idx:
            try:
                c2d = BRepAdaptor_Curve2d(edge, owners[i])
                uv[i] = np.array([[q.X(), q.Y()] for q in (c2d.Value(x) for x in t)])
            except Exception:  # no pcurve on that face
                uv[i] = None
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                fa, fb = idx[a], idx[b]
                out.append({"faces": (fa, fb), "points": points, "uv": (uv[fa], uv[fb]), "length": length})
    return out


def connected_groups(shape, faces: list) -> list[list[int]]:
    """Faces grouped by the solids (else shells) of ``shape`` they belong to.

    Returns
    -------
    list of list of int
        Indices into ``faces``; ``[]`` when ``shape`` has neither solids
        nor shells (loose faces).
    """
    fmap = _index_map(faces)
    for kind in (TopAbs_SOLID, TopAbs_SHELL):
        groups = []
        exp = TopExp_Explorer(shape, kind)
        while exp.More():
            sub = TopTools_IndexedMapOfShape()
            TopExp.MapShapes_s(exp.Current(), TopAbs_FACE, sub)
            idx = sorted({fmap.FindIndex(sub.FindKey(i)) - 1 for i in range(1, sub.Extent() + 1)} - {-1})
            if idx:
                groups.append(idx)
            exp.Next()
        if groups:
            return groups
    return []


def corner_points(shape, faces: list, min_faces: int = 3) -> tuple[np.ndarray, list]:
    """The model's vertices where ``min_faces`` or more faces meet (a wing's
    leading- or trailing-edge seam on the fuselage, a tip corner).

    Returns
    -------
    points : (V, 3) float
    faces : list of tuple of int
        The faces (by index in ``faces``) around each vertex, sorted.
    """
    fmap = _index_map(faces)
    anc = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_VERTEX, TopAbs_FACE, anc)
    points, owners = [], []
    for v in range(1, anc.Extent() + 1):
        idx = tuple(sorted({fmap.FindIndex(f) - 1 for f in anc.FindFromIndex(v)} - {-1}))
        if len(idx) >= min_faces:
            p = BRep_Tool.Pnt_s(TopoDS.Vertex_s(anc.FindKey(v)))
            points.append((p.X(), p.Y(), p.Z()))
            owners.append(idx)
    return np.asarray(points, dtype=float).reshape(-1, 3), owners


def edge_tolerances(shape, faces: list) -> np.ndarray:
    """How far apart faces may be where they meet, by OCCT's tolerances.

    Returns
    -------
    (F, F) float
        Entry (i, j), i != j: the largest tolerance of the edges (and their
        vertices) that faces i and j share; entry (i, i): the largest of
        face i's own edges and vertices; faces sharing no edge get the
        larger of their own (they may meet at a vertex). Model units.
    """
    n = len(faces)
    fmap = _index_map(faces)
    pair = np.zeros((n, n))
    own = np.zeros(n)
    anc = _edge_owners(shape)
    for e in range(1, anc.Extent() + 1):
        edge = TopoDS.Edge_s(anc.FindKey(e))
        tol = float(BRep_Tool.Tolerance_s(edge))
        vexp = TopExp_Explorer(edge, TopAbs_VERTEX)
        while vexp.More():
            tol = max(tol, float(BRep_Tool.Tolerance_s(TopoDS.Vertex_s(vexp.Current()))))
            vexp.Next()
        idx = sorted({fmap.FindIndex(f) - 1 for f in anc.FindFromIndex(e)} - {-1})
        for a in idx:
            own[a] = max(own[a], tol)
            for b in idx:
                if a != b:
                    pair[a, b] = max(pair[a, b], tol)
    shares = pair > 0
    out = np.where(shares, pair, np.maximum(own[:, None], own[None, :]))
    out[np.arange(n), np.arange(n)] = own
    return out
