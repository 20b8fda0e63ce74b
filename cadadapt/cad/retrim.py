"""The intersections of a deformed model re-computed in its B-rep: a wing
moved along a fixed fuselage gets its junction (and the fuselage its hole)
from the deformed surfaces, so that the written STEP file (``--cad-out``)
and the shape gmsh meshes are the deformed model, trimmed where its
components now meet.

The faces on either side of the moved intersection edges are rebuilt
untrimmed there: a face whose outer boundary runs along the intersection
(the wing's root faces) on its whole surface, which reaches into the other
component; a face that the intersection cuts a hole in (the fuselage) with
that hole filled. OCCT's general fuse (``BRepAlgoAPI_BuilderAlgo``) splits
the two sets by each other; per face, the piece that holds most of the
face's old interior is kept (the numbering of the faces stays the one of
the shape as read), and everything is sewn and checked closed as before.
"""

from __future__ import annotations

import numpy as np

from OCP.BRep import BRep_Builder, BRep_Tool
from OCP.BRepAlgoAPI import BRepAlgoAPI_BuilderAlgo
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_Sewing
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepTools import BRepTools
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_FORWARD, TopAbs_SHELL, TopAbs_SOLID, TopAbs_WIRE
from OCP.TopExp import TopExp, TopExp_Explorer
from OCP.TopoDS import TopoDS, TopoDS_Compound, TopoDS_Shell, TopoDS_Solid
from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape, TopTools_IndexedMapOfShape, TopTools_ListOfShape

from .kernel import classify_exact, map_faces

__all__ = ["JunctionNotRecomputed", "retrimmed_shape"]


class JunctionNotRecomputed(ValueError):
    """The moved intersection could not be re-computed (the components no
    longer meet, or meet where the model has no edge)."""


def _sub_shapes(shape, kind) -> list:
    out, exp = [], TopExp_Explorer(shape, kind)
    while exp.More():
        out.append(exp.Current())
        exp.Next()
    return out


def _compound(shapes):
    comp, builder = TopoDS_Compound(), BRep_Builder()
    builder.MakeCompound(comp)
    for s in shapes:
        builder.Add(comp, s)
    return comp


def _untrimmed(face, junction_edges: TopTools_IndexedMapOfShape):
    """``face`` without its trimming along ``junction_edges``: its whole
    surface where they are on its outer wire (the other edges must then be
    on the surface's boundary: the sewing checks it), else with the inner
    wires that hold them dropped. Orientation as ``face``'s."""
    orientation = face.Orientation()
    face = TopoDS.Face_s(face.Oriented(TopAbs_FORWARD))  # its wires as they run on its surface
    surf = BRep_Tool.Surface_s(face)
    outer = BRepTools.OuterWire_s(face)
    wires = [TopoDS.Wire_s(w) for w in _sub_shapes(face, TopAbs_WIRE)]
    on = [any(junction_edges.Contains(e) for e in _sub_shapes(w, TopAbs_EDGE)) for w in wires]
    if any(on_w and w.IsSame(outer) for w, on_w in zip(wires, on)):
        if len(wires) > 1:
            raise JunctionNotRecomputed("it has holes besides its trimming along the intersection")
        u0, u1, v0, v1 = surf.Bounds()
        made = BRepBuilderAPI_MakeFace(surf, u0, u1, v0, v1, BRep_Tool.Tolerance_s(face))
    else:
        made = BRepBuilderAPI_MakeFace(surf, outer, True)
        for w, on_w in zip(wires, on):
            if not on_w and not w.IsSame(outer):
                made.Add(w)
    if not made.IsDone():
        raise JunctionNotRecomputed("OCCT could not rebuild it untrimmed")
    new = made.Face()
    new.Orientation(orientation)
    return new


def retrimmed_shape(shape, junction: list, samples: dict, tol: float):
    """``shape`` (its faces' surfaces deformed, in the contract's numbering)
    with the intersections between the faces of ``junction`` re-computed.

    Parameters
    ----------
    shape : TopoDS_Shape
        One shell, or a solid of one shell, whose edges stand except those
        between the pairs of ``junction`` (the surfaces there deformed, the
        trimming stale).
    junction : list of (int, int)
        Pairs of faces (one of each component) whose intersection edges moved.
    samples : dict of int to (k, 2) float
        Per face of ``junction``: (u, v) inside it as it was (its old
        interior), to tell the piece to keep from the cut-off one.
    tol : float
        Sewing tolerance (model units): how far the rebuilt faces may be
        from their neighbours along the edges that stand.

    Returns
    -------
    TopoDS_Shape
        A solid (a shell when ``shape`` was one), faces in ``shape``'s
        numbering, valid by OCCT's BRepCheck.

    Raises
    ------
    JunctionNotRecomputed
        The components no longer meet, a face is not cut in two, the pieces
        kept do not close the shell, or OCCT's check fails.
    """
    shells = _sub_shapes(shape, TopAbs_SHELL)
    solid = shape.ShapeType() == TopAbs_SOLID or len(_sub_shapes(shape, TopAbs_SOLID)) == 1
    if len(shells) != 1:
        raise JunctionNotRecomputed(f"the model is {len(shells)} shells, not one")
    faces = map_faces(shape)
    owners = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_EDGE, TopAbs_FACE, owners)
    fmap = TopTools_IndexedMapOfShape()
    for f in faces:
        fmap.Add(f)
    edges = TopTools_IndexedMapOfShape()
    pairs = {tuple(sorted(p)) for p in junction}
    for k in range(1, owners.Extent() + 1):
        ids = tuple(sorted(fmap.FindIndex(f) - 1 for f in owners.FindFromIndex(k)))
        if ids in pairs:
            edges.Add(owners.FindKey(k))
    side_a = sorted({a for a, _ in junction})
    side_b = sorted({b for _, b in junction})
    if set(side_a) & set(side_b):
        raise JunctionNotRecomputed(f"faces {sorted(set(side_a) & set(side_b))} are on both sides of it")
    loose = {}
    for i in side_a + side_b:
        try:
            loose[i] = _untrimmed(faces[i], edges)
        except JunctionNotRecomputed as err:
            raise JunctionNotRecomputed(f"face {i}: {err}") from None
    fuse = BRepAlgoAPI_BuilderAlgo()
    args = TopTools_ListOfShape()
    # One argument per side: OCCT intersects the sides with each other, not
    # the faces of a side among themselves (they meet along edges that stand).
    args.Append(_compound([loose[i] for i in side_a]))
    args.Append(_compound([loose[i] for i in side_b]))
    fuse.SetArguments(args)
    fuse.SetRunParallel(False)
    fuse.Build()
    if not fuse.IsDone():
        raise JunctionNotRecomputed("OCCT's general fuse of the deformed faces failed")
    new = list(faces)
    for i in side_a + side_b:
        pieces = [TopoDS.Face_s(p) for p in fuse.Modified(loose[i])]
        if len(pieces) < 2:
            other = side_b if i in side_a else side_a
            raise JunctionNotRecomputed(f"face {i} is not cut by faces {other}: the components no longer meet "
                                        "there")
        uv = np.asarray(samples[i], dtype=float)
        held = np.array([classify_exact(p, uv, tol * 1e-3).sum() for p in pieces])
        best = int(np.argmax(held))
        if not held[best] > 0.5 * len(uv):
            raise JunctionNotRecomputed(f"face {i}: no piece of it holds most of its old interior "
                                        f"({held.max()} of {len(uv)} samples)")
        new[i] = pieces[best]
    sewing = BRepBuilderAPI_Sewing(tol)
    for f in new:
        sewing.Add(f)
    sewing.Perform()
    if sewing.NbFreeEdges() or sewing.NbMultipleEdges():
        raise JunctionNotRecomputed(f"the faces kept do not close the model ({sewing.NbFreeEdges()} free and "
                                    f"{sewing.NbMultipleEdges()} multiple edges after sewing)")
    sewn = [TopoDS.Face_s(sewing.Modified(f)) if sewing.IsModified(f) else f for f in new]
    # A shell of the sewn faces in the contract's order: MapShapes of it
    # numbers them as the shape read.
    builder = BRep_Builder()
    shell = TopoDS_Shell()
    builder.MakeShell(shell)
    for f in sewn:
        builder.Add(shell, f)
    shell.Closed(BRep_Tool.IsClosed_s(shells[0]))
    out = shell
    if solid:
        out = TopoDS_Solid()
        builder.MakeSolid(out)
        builder.Add(out, shell)
    if len(map_faces(out)) != len(faces):
        raise JunctionNotRecomputed(f"sewing left {len(map_faces(out))} faces of {len(faces)}")
    flipped = [i for i, (f, g) in enumerate(zip(faces, sewn)) if f.Orientation() != g.Orientation()]
    if flipped:
        raise JunctionNotRecomputed(f"sewing turned faces {flipped} over")
    if not BRepCheck_Analyzer(out).IsValid():
        raise JunctionNotRecomputed("OCCT's BRepCheck calls the re-trimmed shape invalid")
    return out
