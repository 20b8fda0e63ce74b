"""STEP through OCCT's XCAF document: the read with its component names, and
the write of a deformed model with its components as face names.

Face indices of the groups follow :func:`~cadadapt.cad.kernel.map_faces` of
the shape read.
"""

from __future__ import annotations

import logging

from OCP.BRep import BRep_Builder, BRep_Tool
from OCP.BRepBuilderAPI import BRepBuilderAPI_Copy
from OCP.BRepLib import BRepLib
from OCP.IFSelect import IFSelect_RetDone
from OCP.Interface import Interface_Static
from OCP.STEPCAFControl import STEPCAFControl_Reader, STEPCAFControl_Writer
from OCP.STEPControl import STEPControl_AsIs
from OCP.TCollection import TCollection_ExtendedString
from OCP.TDataStd import TDataStd_Name
from OCP.TDF import TDF_Label, TDF_LabelSequence
from OCP.TDocStd import TDocStd_Document
from OCP.TopAbs import TopAbs_FACE
from OCP.TopExp import TopExp
from OCP.TopoDS import TopoDS_Shape
from OCP.TopTools import TopTools_IndexedMapOfShape
from OCP.XCAFApp import XCAFApp_Application
from OCP.XCAFDoc import XCAFDoc_DocumentTool

from .kernel import OcctReadFailed, describe_fails, load_fails, map_faces, silence_messages

log = logging.getLogger(__name__)

__all__ = ["read_step", "write_step_with_surfaces"]


def _xcaf_document():
    doc = TDocStd_Document(TCollection_ExtendedString("MDTV-XCAF"))
    XCAFApp_Application.GetApplication_s().InitDocument(doc)
    return doc


def read_step(path: str) -> tuple[TopoDS_Shape, dict[str, list[int]]]:
    """Read a STEP file; return the shape and its named face groups.

    The groups come from the XCAF document: the named components of the top
    assembly (product/instance names), or named sub-shapes of a part. Face
    indices follow :func:`~cadadapt.cad.kernel.map_faces` of the returned
    shape.

    Parameters
    ----------
    path : str

    Returns
    -------
    shape : TopoDS_Shape
    groups : dict of str to list of int
        Empty when the file names no components (or a single one covering
        every face).

    Raises
    ------
    OcctReadFailed
        OCCT's reader returned a failure status, its load check found
        faults (message from :func:`~cadadapt.cad.kernel.describe_fails`),
        or the transfer failed.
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
    # OCCT reads a garbled file "successfully", skipping what it cannot parse,
    # and may then crash the interpreter in the transfer: refuse it here.
    fails = load_fails(reader.ChangeReader())
    if fails:
        raise OcctReadFailed(describe_fails(fails))
    if not reader.Transfer(doc):
        raise OcctReadFailed("transfer failed")
    shape = reader.ChangeReader().OneShape()
    groups: dict[str, list[int]] = {}
    if shape is None or shape.IsNull():
        return shape, groups
    faces = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(shape, TopAbs_FACE, faces)
    try:
        groups = _xcaf_groups(doc, faces)
    except Exception as err:  # names are a convenience; never fail a read on them
        log.warning("could not read component names from %s: %s", path, err)
    return shape, groups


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



def write_step_with_surfaces(shape, surfaces: dict, names: dict, path: str, tol: float) -> None:
    """Write ``shape`` as STEP with the surfaces of some faces replaced.

    Parameters
    ----------
    shape : TopoDS_Shape
        The shape as read (faces in the contract's numbering).
    surfaces : dict of int to Geom_Surface
        New surface of face i (same parameterisation, so its pcurves stand).
    names : dict of str to list of int
        Components, written as XCAF names of the faces.
    path : str
    tol : float
        Tolerance given to the updated faces (at least their own).

    Raises
    ------
    OSError
        OCCT's writer failed.
    """
    silence_messages()
    copy = BRepBuilderAPI_Copy(shape, True, False).Shape()
    faces = map_faces(copy)
    builder = BRep_Builder()
    for i, surf in surfaces.items():
        f = faces[i]
        builder.UpdateFace(f, surf, f.Location(), max(tol, BRep_Tool.Tolerance_s(f)))
    # The edges' 3D curves follow the deformed faces' pcurves where they can.
    BRepLib.BuildCurves3d_s(copy)
    doc = _xcaf_document()
    tool = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    label = tool.AddShape(copy, False)
    for name, ids in names.items():
        for i in ids:
            sub = tool.AddSubShape(label, faces[i])
            if not sub.IsNull():
                TDataStd_Name.Set_s(sub, TCollection_ExtendedString(name))
    writer = STEPCAFControl_Writer()
    Interface_Static.SetIVal_s("write.stepcaf.subshapes.name", 1)
    writer.SetNameMode(True)
    writer.Transfer(doc, STEPControl_AsIs)
    if writer.Write(str(path)) != IFSelect_RetDone:
        raise OSError(f"OCCT could not write {path}")

