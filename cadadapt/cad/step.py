"""STEP through OCCT's XCAF document: the read with its component names, and
the write of a deformed model with its components as face names.

Face indices of the groups follow :func:`~cadadapt.cad.kernel.map_faces` of
the shape read.
"""

from __future__ import annotations

import logging
import re

import numpy as np

from OCP.BRep import BRep_Builder, BRep_Tool
from OCP.BRepBuilderAPI import BRepBuilderAPI_Copy
from OCP.BRepLib import BRepLib
from OCP.IFSelect import IFSelect_RetDone
from OCP.Interface import Interface_Static
from OCP.STEPCAFControl import STEPCAFControl_Reader, STEPCAFControl_Writer
from OCP.STEPConstruct import STEPConstruct_UnitContext
from OCP.StepBasic import StepBasic_DimensionalExponents, StepBasic_MeasureWithUnit, StepBasic_NamedUnit
from OCP.StepGeom import (StepGeom_GeometricRepresentationContextAndGlobalUnitAssignedContext,
                          StepGeom_GeomRepContextAndGlobUnitAssCtxAndGlobUncertaintyAssCtx)
from OCP.StepRepr import (StepRepr_GlobalUncertaintyAssignedContext, StepRepr_GlobalUnitAssignedContext,
                          StepRepr_ItemDefinedTransformation, StepRepr_ProductDefinitionUsage,
                          StepRepr_PropertyDefinition, StepRepr_PropertyDefinitionRepresentation,
                          StepRepr_Representation, StepRepr_RepresentationContext, StepRepr_RepresentationItem,
                          StepRepr_RepresentationMap, StepRepr_RepresentationRelationship)
from OCP.StepShape import StepShape_ContextDependentShapeRepresentation, StepShape_Face, StepShape_OrientedFace
from OCP.STEPControl import STEPControl_AsIs
from OCP.TCollection import TCollection_ExtendedString
from OCP.TDataStd import TDataStd_Name
from OCP.TDF import TDF_Label, TDF_LabelSequence
from OCP.TDocStd import TDocStd_Document
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_REVERSED
from OCP.TopExp import TopExp
from OCP.TopLoc import TopLoc_Location
from OCP.TopoDS import TopoDS, TopoDS_Shape
from OCP.TopTools import TopTools_IndexedMapOfShape
from OCP.XCAFApp import XCAFApp_Application
from OCP.XCAFDoc import XCAFDoc_DocumentTool

from .kernel import OcctReadFailed, describe_fails, length_unit, load_fails, map_faces, silence_messages
from .units import OCCT_UNIT, UNIT_MM, unit_of_mm

log = logging.getLogger(__name__)

__all__ = ["read_step", "write_step", "shape_with_surfaces"]


def _xcaf_document():
    doc = TDocStd_Document(TCollection_ExtendedString("MDTV-XCAF"))
    XCAFApp_Application.GetApplication_s().InitDocument(doc)
    return doc


def read_step(path: str, units: str | None = None) -> tuple[TopoDS_Shape, dict]:
    """Read a STEP file; return the shape and what the file says besides.

    The groups come from the XCAF document: the named components of the top
    assembly (product/instance names), or named sub-shapes of a part. Face
    indices follow :func:`~cadadapt.cad.kernel.map_faces` of the returned
    shape.

    OCCT's load check may flag entities of the file. Faults of the file
    itself (its syntax) and of any entity that carries geometry (shapes,
    topology, representations and their contexts, units, placements) refuse
    the file: OCCT would read past them and may lose geometry silently. A
    fault of product metadata only (a ``$`` in the description of a
    PRODUCT_DEFINITION_WITH_ASSOCIATED_DOCUMENTS, as CADfix writes) is a
    warning, provided every face of the file is transferred.

    Parameters
    ----------
    path : str
    units : str, optional
        Canonical unit (:data:`cadadapt.cad.units.UNIT_MM`) to read in; the
        file's own length unit by default.

    Returns
    -------
    shape : TopoDS_Shape
    info : dict
        ``groups`` (dict of str to list of int; empty when the file names no
        components, or a single one covering every face), ``warnings``
        (list of str, one line per entity the load check flagged),
        ``file_units`` and ``units`` (canonical names: the file's unit and
        the one the shape is in), ``resolution`` (the file's
        UNCERTAINTY_MEASURE_WITH_UNIT in the shape's units; None when it
        gives none).

    Raises
    ------
    OcctReadFailed
        OCCT's reader returned a failure status, its load check found
        faults of the file or of its geometry (message from
        :func:`~cadadapt.cad.kernel.describe_fails`), or the transfer failed
        or lost faces.
    """
    silence_messages()
    doc = _xcaf_document()
    reader = STEPCAFControl_Reader()
    # Names of faces (sub-shapes) are read only when asked for, and the
    # setting exists only once a reader has initialised the STEP statics.
    Interface_Static.SetIVal_s("read.stepcaf.subshapes.name", 1)
    reader.SetNameMode(True)
    status = reader.ReadFile(str(path))
    if status != IFSelect_RetDone:
        raise OcctReadFailed(f"status {str(status).split('.')[-1]}")
    model = reader.ChangeReader().StepModel()
    warnings = _screen_fails(model, load_fails(reader.ChangeReader()))
    file_mm, uncertainty = _file_units(model)
    file_units = unit_of_mm(file_mm)
    if file_units is None:
        warnings.append(f"the file's length unit is {file_mm:g} mm, which has no name here: the model is in mm")
    target = units or file_units or "mm"
    with length_unit(OCCT_UNIT[target]):
        if not reader.Transfer(doc):
            raise OcctReadFailed("transfer failed")
    shape = reader.ChangeReader().OneShape()
    info = {"groups": {}, "warnings": warnings, "file_units": file_units or f"{file_mm:g} mm", "units": target,
            "resolution": None if uncertainty is None else uncertainty * file_mm / UNIT_MM[target]}
    if shape is None or shape.IsNull():
        return shape, info
    faces = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(shape, TopAbs_FACE, faces)
    if warnings:
        # The faults were read past: every face of the file must be there.
        n_file = sum(1 for i in range(1, model.NbEntities() + 1)
                     if isinstance(e := model.Value(i), StepShape_Face) and not isinstance(e, StepShape_OrientedFace))
        if faces.Extent() < n_file:
            raise OcctReadFailed(f"garbled: {warnings[0]}, and only {faces.Extent()} of the file's {n_file} "
                                 "faces were transferred")
    try:
        info["groups"] = _xcaf_groups(doc, faces)
    except Exception as err:  # names are a convenience; never fail a read on them
        log.warning("could not read component names from %s: %s", path, err)
    return shape, info


#: Kinds of STEP entity that carry geometry (or where it goes: units,
#: contexts, placements, assembly structure): a load-check fault of one of
#: them refuses the file.
_GEOMETRIC_KINDS = (
    StepRepr_RepresentationItem, StepRepr_Representation, StepRepr_RepresentationContext,
    StepRepr_RepresentationRelationship, StepRepr_RepresentationMap, StepRepr_ItemDefinedTransformation,
    StepRepr_PropertyDefinition, StepRepr_PropertyDefinitionRepresentation, StepRepr_ProductDefinitionUsage,
    StepRepr_GlobalUnitAssignedContext, StepRepr_GlobalUncertaintyAssignedContext,
    StepShape_ContextDependentShapeRepresentation, StepBasic_NamedUnit, StepBasic_MeasureWithUnit,
    StepBasic_DimensionalExponents,
)


def _step_type(entity) -> str:
    """The STEP type name of an OCCT entity (``StepBasic_ProductDefinition``
    -> ``PRODUCT_DEFINITION``)."""
    name = type(entity).__name__.split("_", 1)[-1]
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", name).upper()


def _screen_fails(model, fails) -> list[str]:
    """Warnings for the load-check faults of metadata entities; raise
    OcctReadFailed for those of the file itself or of geometry."""
    if not fails:
        return []
    fatal = [(n, m) for n, m in fails if n <= 0 or isinstance(model.Value(n), _GEOMETRIC_KINDS)]
    if fatal:
        raise OcctReadFailed(describe_fails(fatal))
    by_entity: dict[int, list[str]] = {}
    for n, m in fails:
        by_entity.setdefault(n, []).append(m)
    warnings = []
    for n, msgs in by_entity.items():
        more = f" (and {len(msgs) - 1} more)" if len(msgs) > 1 else ""
        warnings.append(f"entity no. {n} ({_step_type(model.Value(n))}): {msgs[0]}{more}; not geometry, "
                        "read past")
    return warnings


def _file_units(model) -> tuple[float, float | None]:
    """The file's length unit (its length in mm) and its uncertainty (in
    that unit; None when the file gives none), from the geometric contexts
    of its representations."""
    lengths, uncertainties = [], []
    for i in range(1, model.NbEntities() + 1):
        e = model.Value(i)
        if not isinstance(e, StepRepr_RepresentationContext):
            continue
        units = unc = None
        if isinstance(e, StepGeom_GeomRepContextAndGlobUnitAssCtxAndGlobUncertaintyAssCtx):
            units, unc = e.GlobalUnitAssignedContext(), e.GlobalUncertaintyAssignedContext()
        elif isinstance(e, StepGeom_GeometricRepresentationContextAndGlobalUnitAssignedContext):
            units = e.GlobalUnitAssignedContext()
        elif isinstance(e, StepRepr_GlobalUnitAssignedContext):
            units = e
        if units is None:
            continue
        ctx = STEPConstruct_UnitContext()
        if ctx.ComputeFactors(units) == 0 and ctx.LengthDone():
            lengths.append(float(ctx.LengthFactor()))
            if unc is not None and ctx.ComputeTolerance(unc) == 0 and ctx.HasUncertainty():
                uncertainties.append(float(ctx.Uncertainty()))
    if not lengths:
        return 1.0, None
    if len(set(lengths)) > 1:
        log.warning("the file's representations are in several length units (%s mm); the first is taken as "
                    "the file's", ", ".join(f"{x:g}" for x in sorted(set(lengths))))
    return lengths[0], (max(uncertainties) if uncertainties else None)


def _label_name(label) -> str | None:
    attr = TDataStd_Name()
    if label.FindAttribute(TDataStd_Name.GetID_s(), attr):
        name = attr.Get().ToExtString().strip()
        return name or None
    return None


def _face_indices(shape, faces: TopTools_IndexedMapOfShape) -> list[int]:
    sub = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(shape, TopAbs_FACE, sub)
    out = []
    for i in range(1, sub.Extent() + 1):
        k = faces.FindIndex(sub.FindKey(i))
        if k > 0:
            out.append(k - 1)
    return sorted(set(out))


def _xcaf_groups(doc, faces) -> dict[str, list[int]]:
    """Named face groups from an XCAF document (see :func:`read_step`)."""
    tool = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    roots = TDF_LabelSequence()
    tool.GetFreeShapes(roots)
    groups: dict[str, list[int]] = {}

    def add(name, idx):
        if name and idx:
            groups.setdefault(name, [])
            groups[name] = sorted(set(groups[name]) | set(idx))

    def visit(label, location_shape):
        # Named sub-shapes of a part (e.g. face groups of one fused solid).
        subs = TDF_LabelSequence()
        tool.GetSubShapes_s(label, subs)
        for i in range(1, subs.Length() + 1):
            sl = subs.Value(i)
            add(_label_name(sl), _face_indices(tool.GetShape_s(sl), faces))

    for r in range(1, roots.Length() + 1):
        root = roots.Value(r)
        if tool.IsAssembly_s(root):
            comps = TDF_LabelSequence()
            tool.GetComponents_s(root, comps)
            for c in range(1, comps.Length() + 1):
                comp = comps.Value(c)
                name = _label_name(comp)
                ref = comp
                if tool.IsReference_s(comp):
                    ref = TDF_Label()
                    tool.GetReferredShape_s(comp, ref)
                    name = name or _label_name(ref)
                add(name, _face_indices(tool.GetShape_s(comp), faces))
                visit(ref, None)
        else:
            visit(root, None)
            if not groups and roots.Length() > 1:
                add(_label_name(root), _face_indices(tool.GetShape_s(root), faces))
    # A single name covering every face says nothing about components.
    if len(groups) == 1 and len(next(iter(groups.values()))) == faces.Extent():
        return {}
    return groups



def _edges(face) -> list:
    from OCP.TopExp import TopExp_Explorer

    out, exp = [], TopExp_Explorer(face, TopAbs_EDGE)
    while exp.More():
        out.append(TopoDS.Edge_s(exp.Current()))
        exp.Next()
    return out


def _off_curve(edge, faces, n: int = 9) -> float:
    """How far the edge's 3D curve is from its pcurves on ``faces`` (their
    surfaces as they are now), at ``n`` parameters."""
    from OCP.BRepAdaptor import BRepAdaptor_Curve, BRepAdaptor_Curve2d

    c3 = BRepAdaptor_Curve(edge)
    t = np.linspace(c3.FirstParameter(), c3.LastParameter(), n)
    worst = 0.0
    for f in faces:
        c2 = BRepAdaptor_Curve2d(edge, f)
        surf = BRep_Tool.Surface_s(f)
        for x in t:
            p2 = c2.Value(float(x))
            worst = max(worst, c3.Value(float(x)).Distance(surf.Value(p2.X(), p2.Y())))
    return worst


def _move_vertices(builder, edges, faces_of_edge, tol: float) -> None:
    """Put the vertices of ``edges`` where their faces (deformed surfaces)
    put them: the mean of their points on every face, with the tolerance
    that holds them all."""
    from OCP.BRepAdaptor import BRepAdaptor_Curve2d
    from OCP.gp import gp_Pnt
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopAbs import TopAbs_VERTEX

    seen = TopTools_IndexedMapOfShape()
    for e in edges:
        exp = TopExp_Explorer(e, TopAbs_VERTEX)
        while exp.More():
            v = TopoDS.Vertex_s(exp.Current())
            exp.Next()
            if seen.Contains(v):
                continue
            seen.Add(v)
            pts = []
            t = BRep_Tool.Parameter_s(v, e)
            for f in faces_of_edge(e):
                p2 = BRepAdaptor_Curve2d(e, f).Value(t)
                pts.append(np.array(BRep_Tool.Surface_s(f).Value(p2.X(), p2.Y()).Coord()))
            if not pts:
                continue
            pts = np.array(pts)
            centre = pts.mean(axis=0)
            vtol = max(tol, BRep_Tool.Tolerance_s(v), float(np.linalg.norm(pts - centre, axis=1).max()) * 1.01)
            builder.UpdateVertex(v, gp_Pnt(*centre.tolist()), vtol)


def shape_with_surfaces(shape, surfaces: dict, tol: float):
    """A copy of ``shape`` whose faces ``i`` have the surfaces ``surfaces[i]``
    (same parameterisation: their pcurves stand), the edges' 3D curves
    rebuilt from the pcurves. Face numbering as ``shape``'s."""
    copy = BRepBuilderAPI_Copy(shape, True, False).Shape()
    faces = map_faces(copy)
    builder = BRep_Builder()
    moved = []
    from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape

    owners = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(copy, TopAbs_EDGE, TopAbs_FACE, owners)

    def faces_of_edge(e):
        return [TopoDS.Face_s(f) for f in owners.FindFromKey(e)] if owners.Contains(e) else []

    for i, surf in surfaces.items():
        f = faces[i]
        # An edge keeps its pcurves per surface: read them on the old one,
        # attach them to the new one (else the face has no boundary there).
        pcurves = []
        for e in _edges(f):
            c1 = BRep_Tool.CurveOnSurface_s(e, f, 0.0, 0.0)
            closed = BRep_Tool.IsClosed_s(e, f)
            c2 = BRep_Tool.CurveOnSurface_s(TopoDS.Edge_s(e.Reversed()), f, 0.0, 0.0) if closed else None
            pcurves.append((e, c1, c2, BRep_Tool.Range_s(e, f)))
        ftol = max(tol, BRep_Tool.Tolerance_s(f))
        loc = TopLoc_Location()
        old = BRep_Tool.Surface_s(f, loc)
        builder.UpdateFace(f, surf, f.Location(), ftol)
        for e, *_ in pcurves:
            # Dropped from the edge: the 3D curve is rebuilt from a pcurve,
            # and it must be one on the new surface.
            builder.UpdateEdge(e, None, old, loc, max(ftol, BRep_Tool.Tolerance_s(e)))
        for e, c1, c2, (first, last) in pcurves:
            etol = max(ftol, BRep_Tool.Tolerance_s(e))
            if c2 is not None:
                if e.Orientation() == TopAbs_REVERSED:
                    c1, c2 = c2, c1
                builder.UpdateEdge(e, c1, c2, f, etol)
            else:
                builder.UpdateEdge(e, c1, f, etol)
            builder.Range(e, f, first, last)
            moved.append(e)
    # The 3D curves of the deformed faces' edges are rebuilt from their
    # pcurves on the deformed surfaces (the old ones lie on the old faces).
    # Only where the edge moved: an approximation where nothing moved would
    # only lose accuracy.
    rebuilt = False
    for e in moved:
        etol = max(tol, BRep_Tool.Tolerance_s(e))
        if not BRep_Tool.Degenerated_s(e) and _off_curve(e, faces_of_edge(e)) > etol:
            builder.UpdateEdge(e, None, etol)
            rebuilt = True
    if rebuilt:
        _move_vertices(builder, moved, faces_of_edge, tol)
        BRepLib.BuildCurves3d_s(copy, tol)
        BRepLib.SameParameter_s(copy, tol)
    return copy


def write_step(shape, names: dict, path: str, units: str = "mm") -> None:
    """Write ``shape`` as STEP, its faces in the same numbering.

    Parameters
    ----------
    shape : TopoDS_Shape
        The (deformed) shape, faces in the contract's numbering.
    names : dict of str to list of int
        Components, written as XCAF names of the faces.
    path : str
    units : str
        The shape's length unit (canonical name), which the file is written in.

    Raises
    ------
    OSError
        OCCT's writer failed.
    """
    silence_messages()
    copy = shape
    faces = map_faces(copy)
    doc = _xcaf_document()
    tool = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    label = tool.AddShape(copy, False)
    for name, ids in names.items():
        for i in ids:
            sub = tool.AddSubShape(label, faces[i])
            if not sub.IsNull():
                TDataStd_Name.Set_s(sub, TCollection_ExtendedString(name))
    with length_unit(OCCT_UNIT[units]):     # the numbers as they are, labelled with their unit
        writer = STEPCAFControl_Writer()
        Interface_Static.SetIVal_s("write.stepcaf.subshapes.name", 1)
        writer.SetNameMode(True)
        writer.Transfer(doc, STEPControl_AsIs)
        if writer.Write(str(path)) != IFSelect_RetDone:
            raise OSError(f"OCCT could not write {path}")


def written_step_faults(path: str, written, units: str, expected: dict, tol: float) -> list[str]:
    """What is wrong with a STEP file just written from ``written``.

    Read back with OCCT: the shape must pass ``BRepCheck_Analyzer``, have
    as many faces in the same numbering (each face's area and centre as the
    written shape's, to 1e-6 relative and ``tol``), and the faces of
    ``expected`` (face index -> (uv (k, 2), points (k, 3)): samples of the
    surfaces it must carry) must evaluate to those points within ``tol``.

    Returns
    -------
    list of str
        One line per fault (empty: the file is good).
    """
    from OCP.BRepCheck import BRepCheck_Analyzer

    from .kernel import face_area, face_centre

    try:
        shape, _ = read_step(str(path), units)
    except (OcctReadFailed, OSError, ValueError) as err:
        return [f"OCCT cannot read it back ({err})"]
    faults = []
    if not BRepCheck_Analyzer(shape).IsValid():
        faults.append("OCCT's BRepCheck calls the written shape invalid")
    got, want = map_faces(shape), map_faces(written)
    if len(got) != len(want):
        return faults + [f"it reads back with {len(got)} faces instead of {len(want)}"]
    for i, (g, w) in enumerate(zip(got, want)):
        ag, aw = face_area(g, 1e-9), face_area(w, 1e-9)
        if not abs(ag - aw) <= 1e-6 * max(aw, 1e-300) or aw <= 0:
            faults.append(f"face {i} reads back with area {ag:.9g} instead of {aw:.9g}")
        elif float(np.linalg.norm(face_centre(g) - face_centre(w))) > max(tol, 1e-6 * np.sqrt(aw)):
            faults.append(f"face {i} reads back elsewhere (another face's place: the numbering changed)")
    for i, (uv, pts) in expected.items():
        surf = BRep_Tool.Surface_s(got[i])
        off = max(float(np.linalg.norm(np.array(surf.Value(float(u), float(v)).Coord()) - p))
                  for (u, v), p in zip(uv, pts))
        if off > tol:
            faults.append(f"face {i} reads back {off:.3g} off its deformed surface")
    return faults
