"""The one door to OCCT (through cadquery's OCP bindings).

Every ``OCP`` import of cadadapt lives here, as pyvista keeps VTK behind
``_vtk_core``. The functions take and return OCCT handles *only* between
internal modules; what leaves for the public API is numpy arrays and plain
Python values.

OCCT writes progress to stdout through its default messenger (the IGES reader
does so unasked): :func:`silence_messages` removes its printers once, at the
first read, so that ``--json`` output stays JSON.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import tempfile
import warnings
from dataclasses import dataclass

import numpy as np

from OCP.BinTools import BinTools
from OCP.Bnd import Bnd_Box
from OCP.BRep import BRep_Builder, BRep_Tool
from OCP.BRepAdaptor import BRepAdaptor_Curve2d, BRepAdaptor_Surface
from OCP.BRepBndLib import BRepBndLib
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_NurbsConvert, BRepBuilderAPI_Sewing
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepTools import BRepTools, BRepTools_WireExplorer
from OCP.BRepTopAdaptor import BRepTopAdaptor_FClass2d
from OCP.Geom import Geom_BSplineSurface, Geom_RectangularTrimmedSurface
from OCP.GeomAbs import GeomAbs_SurfaceType
from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
from OCP.gp import gp_Pnt, gp_Pnt2d
from OCP.IFSelect import IFSelect_RetDone
from OCP.IGESControl import IGESControl_Reader
from OCP.Interface import Interface_Static
from OCP.Message import Message
from OCP.STEPCAFControl import STEPCAFControl_Reader
from OCP.TCollection import TCollection_ExtendedString
from OCP.TDataStd import TDataStd_Name
from OCP.TDF import TDF_LabelSequence
from OCP.TDocStd import TDocStd_Document
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_IN, TopAbs_ON, TopAbs_REVERSED, TopAbs_SHELL, TopAbs_SOLID, TopAbs_WIRE
from OCP.TopExp import TopExp, TopExp_Explorer
from OCP.TColgp import TColgp_Array2OfPnt
from OCP.TColStd import TColStd_Array1OfInteger, TColStd_Array1OfReal, TColStd_Array2OfReal
from OCP.TopoDS import TopoDS, TopoDS_Compound, TopoDS_Shape
from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape, TopTools_IndexedMapOfShape
from OCP.UnitsMethods import UnitsMethods
from OCP.XCAFApp import XCAFApp_Application
from OCP.XCAFDoc import XCAFDoc_DocumentTool

from . import iges as _iges

log = logging.getLogger(__name__)

_SILENCED = False

#: OCCT surface types by the names cadadapt reports.
SURFACE_TYPE_NAMES = {
    GeomAbs_SurfaceType.GeomAbs_Plane: "plane",
    GeomAbs_SurfaceType.GeomAbs_Cylinder: "cylinder",
    GeomAbs_SurfaceType.GeomAbs_Cone: "cone",
    GeomAbs_SurfaceType.GeomAbs_Sphere: "sphere",
    GeomAbs_SurfaceType.GeomAbs_Torus: "torus",
    GeomAbs_SurfaceType.GeomAbs_BezierSurface: "bezier",
    GeomAbs_SurfaceType.GeomAbs_BSplineSurface: "bspline",
    GeomAbs_SurfaceType.GeomAbs_SurfaceOfRevolution: "revolution",
    GeomAbs_SurfaceType.GeomAbs_SurfaceOfExtrusion: "extrusion",
    GeomAbs_SurfaceType.GeomAbs_OffsetSurface: "offset",
    GeomAbs_SurfaceType.GeomAbs_OtherSurface: "other",
}


def silence_messages() -> None:
    """Remove the printers of OCCT's default messenger (once per process)."""
    global _SILENCED
    if _SILENCED:
        return
    messenger = Message.DefaultMessenger_s()
    for printer in list(messenger.Printers()):
        messenger.RemovePrinter(printer)
    _SILENCED = True


# --------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------

class OcctReadFailed(Exception):
    """OCCT's reader returned a failure status (translated by the caller)."""


def read_step(path: str) -> tuple[TopoDS_Shape, dict[str, list[int]]]:
    """Read a STEP file; return the shape and its named face groups.

    The groups come from the XCAF document: the named components of the top
    assembly (product/instance names), or named sub-shapes of a part. Face
    indices follow :func:`map_faces` of the returned shape.
    """
    silence_messages()
    doc = TDocStd_Document(TCollection_ExtendedString("MDTV-XCAF"))
    XCAFApp_Application.GetApplication_s().InitDocument(doc)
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
                    from OCP.TDF import TDF_Label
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


def load_fails(reader) -> list[tuple[int, str]]:
    """Faults of OCCT's load check as (entity number, message); number 0 is
    the file itself (syntax errors, which name their line)."""
    checks = reader.WS().ModelCheckList()
    out = []
    checks.Start()
    while checks.More():
        check = checks.Value()
        for k in range(1, check.NbFails() + 1):
            out.append((int(checks.Number()), str(check.CFail(k)).replace("%d", "").strip()))
        checks.Next()
    return out


def describe_fails(fails) -> str:
    """One line describing OCCT's load faults, the one naming a line first."""
    num, msg = next(((n, m) for n, m in fails if "line" in m.lower()), fails[0])
    where = f"entity no. {num}: " if num > 0 else ""
    more = f" (and {len(fails) - 1} more)" if len(fails) > 1 else ""
    return f"garbled: {where}{msg}{more}"


class OcctCrashed(Exception):
    """OCCT killed the process that read the file (caught in a child)."""


class ChildInputError(Exception):
    """A user-input error raised in the reading child; its message is final."""


def read_isolated(path: str, kind: str) -> tuple[TopoDS_Shape | None, dict, list]:
    """Read a CAD file in a forked child process and bring the shape back.

    OCCT's readers can crash the interpreter on files that pass their own
    load check (a truncated IGES file, some garbled STEP files): a
    segmentation fault cannot be caught in-process. The child reads the
    file, writes the shape in OCCT's exact binary BRep format and reports
    names and load faults through a pipe; a crash of the child becomes
    :class:`OcctCrashed`. Where ``fork`` is unavailable (or
    ``CADADAPT_NO_FORK=1``) the file is read in-process.

    Returns
    -------
    shape : TopoDS_Shape or None
        None when OCCT's load check found faults (nothing transferred).
    groups : dict of str to list of int
        Named face groups (STEP XCAF names).
    fails : list of (int, str)
        OCCT's load faults (kept for callers; STEP and IGES reads raise on them).
    """
    if not hasattr(os, "fork") or os.environ.get("CADADAPT_NO_FORK") == "1":
        return _read_here(path, kind)
    fd, tmp = tempfile.mkstemp(prefix="cadadapt-", suffix=".brep")
    os.close(fd)
    try:
        rfd, wfd = os.pipe()
        with warnings.catch_warnings():
            # Python >= 3.12 warns about fork in a threaded process; the
            # child only runs OCCT's reader and leaves through os._exit.
            warnings.simplefilter("ignore", DeprecationWarning)
            pid = os.fork()
        if pid == 0:  # pragma: no cover - runs in the child
            os.close(rfd)
            try:
                shape, groups, fails = _read_here(path, kind)
                if shape is not None:
                    BinTools.Write_s(shape, tmp)
                msg = {"ok": True, "shape": shape is not None, "groups": groups, "fails": fails}
            except OcctReadFailed as err:
                msg = {"ok": False, "error": str(err)}
            except _iges.CadReadError as err:  # names file, entity and line already
                msg = {"ok": False, "error": str(err), "user": True}
            except BaseException as err:  # reported to the parent, never raised here
                msg = {"ok": False, "error": f"{type(err).__name__}: {err}"}
            data = json.dumps(msg).encode()
            while data:
                data = data[os.write(wfd, data):]
            os._exit(0)
        os.close(wfd)
        with os.fdopen(rfd, "rb") as pipe:
            raw = pipe.read()
        _, status = os.waitpid(pid, 0)
        if os.WIFSIGNALED(status) or not raw:
            sig = os.WTERMSIG(status) if os.WIFSIGNALED(status) else None
            raise OcctCrashed(signal.Signals(sig).name if sig else f"exit status {os.WEXITSTATUS(status)}")
        msg = json.loads(raw)
        if msg.get("user"):
            raise ChildInputError(msg["error"])
        if not msg["ok"]:
            raise OcctReadFailed(msg["error"])
        shape = None
        if msg["shape"]:
            shape = TopoDS_Shape()
            BinTools.Read_s(shape, tmp)
        fails = [(int(n), str(m)) for n, m in msg["fails"]]
        return shape, {k: list(v) for k, v in msg["groups"].items()}, fails
    finally:
        with contextlib.suppress(OSError):
            os.unlink(tmp)


def _read_here(path: str, kind: str):
    if kind == "step":
        shape, groups = read_step(path)
        return shape, groups, []
    shape, report = read_iges_tolerant(path)
    if report["route"] != "occt":
        log.info("%s: read through the tolerant IGES route %r (%s)", path, report["route"],
                 "; ".join(report["issues"]) or "OCCT dropped faces")
    return shape, {}, []


def map_faces(shape) -> list:
    """Faces in the contract's numbering: ``TopExp.MapShapes_s`` order, 0-based."""
    fmap = TopTools_IndexedMapOfShape()
    if shape is not None and not shape.IsNull():
        TopExp.MapShapes_s(shape, TopAbs_FACE, fmap)
    return [TopoDS.Face_s(fmap.FindKey(i)) for i in range(1, fmap.Extent() + 1)]


# --------------------------------------------------------------------------
# NURBS data of a face
# --------------------------------------------------------------------------

@dataclass
class NurbsData:
    """Exact NURBS definition of one face's underlying surface (arrays only)."""

    surface_type: str
    degree: tuple[int, int]
    knots_u: np.ndarray
    mults_u: np.ndarray
    knots_v: np.ndarray
    mults_v: np.ndarray
    poles: np.ndarray          # (nu, nv, 3)
    weights: np.ndarray | None  # (nu, nv) or None when polynomial
    periodic: tuple[bool, bool]
    surface_bounds: tuple[float, float, float, float]
    uv_bounds: tuple[float, float, float, float]
    converted: bool
    face: object               # the (converted) TopoDS_Face, kept internal


def _bspline_of(surface):
    if isinstance(surface, Geom_RectangularTrimmedSurface):
        surface = surface.BasisSurface()
    return surface if isinstance(surface, Geom_BSplineSurface) else None


def face_nurbs(face) -> NurbsData:
    """The exact NURBS form of ``face``: B-spline faces as they are, every other
    surface type through ``BRepBuilderAPI_NurbsConvert`` (which, unlike
    GeomConvert, accepts sphere faces and keeps the face's pcurves)."""
    kind = SURFACE_TYPE_NAMES.get(BRepAdaptor_Surface(face).GetType(), "other")
    converted = False
    bs = _bspline_of(BRep_Tool.Surface_s(face)) if kind == "bspline" else None
    if bs is None:
        conv = BRepBuilderAPI_NurbsConvert(face, True)
        face = TopoDS.Face_s(conv.Shape())
        bs = _bspline_of(BRep_Tool.Surface_s(face))
        converted = True
        if bs is None:
            raise ValueError(f"OCCT could not convert a {kind} face to NURBS")
    periodic = (bool(bs.IsUPeriodic()), bool(bs.IsVPeriodic()))
    bounds = tuple(float(b) for b in bs.Bounds())
    if any(periodic):
        # Keep the geometry, not OCCT's periodic pole storage: a clamped copy
        # over one period is what tensor-product evaluation and pole moves need.
        bs = bs.Copy()
        if periodic[0]:
            bs.SetUNotPeriodic()
        if periodic[1]:
            bs.SetVNotPeriodic()
    nu, nv = bs.NbUPoles(), bs.NbVPoles()
    poles = np.empty((nu, nv, 3))
    tpoles = bs.Poles()
    for i in range(1, nu + 1):
        for j in range(1, nv + 1):
            p = tpoles.Value(i, j)
            poles[i - 1, j - 1] = (p.X(), p.Y(), p.Z())
    weights = None
    if bs.IsURational() or bs.IsVRational():
        tw = bs.Weights()
        weights = np.array([[tw.Value(i, j) for j in range(1, nv + 1)] for i in range(1, nu + 1)])
    ku, mu = bs.UKnots(), bs.UMultiplicities()
    kv, mv = bs.VKnots(), bs.VMultiplicities()
    umin, umax, vmin, vmax = BRepTools.UVBounds_s(face)
    return NurbsData(
        surface_type=kind,
        degree=(int(bs.UDegree()), int(bs.VDegree())),
        knots_u=np.array([ku.Value(i) for i in range(1, ku.Length() + 1)]),
        mults_u=np.array([mu.Value(i) for i in range(1, mu.Length() + 1)], dtype=int),
        knots_v=np.array([kv.Value(i) for i in range(1, kv.Length() + 1)]),
        mults_v=np.array([mv.Value(i) for i in range(1, mv.Length() + 1)], dtype=int),
        poles=poles,
        weights=weights,
        periodic=periodic,
        surface_bounds=bounds,
        uv_bounds=(float(umin), float(umax), float(vmin), float(vmax)),
        converted=converted,
        face=face,
    )


# --------------------------------------------------------------------------
# Trimming
# --------------------------------------------------------------------------

def face_loops(face, samples_per_edge: int) -> tuple[list[np.ndarray], float]:
    """The face's trimming loops as closed (k, 2) polygons in (u, v).

    Returns the loops and the largest sag, in (u, v) units, between a loop's
    chords and its pcurves (points closer than that to a loop need the exact
    classifier).
    """
    loops = []
    sag = 0.0
    wexp = TopExp_Explorer(face, TopAbs_WIRE)
    while wexp.More():
        wire = TopoDS.Wire_s(wexp.Current())
        pts = []
        edges = BRepTools_WireExplorer(wire, face)
        while edges.More():
            edge = edges.Current()
            if BRep_Tool.CurveOnSurface_s(edge, face, 0.0, 0.0) is not None:
                adaptor = BRepAdaptor_Curve2d(edge, face)
                first, last = adaptor.FirstParameter(), adaptor.LastParameter()
                t = np.linspace(first, last, samples_per_edge + 1)
                xy = np.array([[adaptor.Value(s).X(), adaptor.Value(s).Y()] for s in t])
                tm = 0.5 * (t[1:] + t[:-1])
                mid = np.array([[adaptor.Value(s).X(), adaptor.Value(s).Y()] for s in tm])
                sag = max(sag, float(np.max(_segment_distance(mid, xy[:-1], xy[1:]))))
                if edges.Orientation() == TopAbs_REVERSED:
                    xy = xy[::-1]
                pts.append(xy[:-1])
            edges.Next()
        if pts:
            loops.append(np.vstack(pts))
        wexp.Next()
    return loops, sag


def _segment_distance(p, a, b):
    """Distance of each point p[i] to the segment a[i]-b[i]."""
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    s = np.clip(np.einsum("ij,ij->i", p - a, ab) / denom, 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def classify_exact(face, uv: np.ndarray, tol: float) -> np.ndarray:
    """OCCT's 2D classifier for a few (u, v) points: True when IN or ON."""
    cls = BRepTopAdaptor_FClass2d(face, tol)
    out = np.empty(len(uv), dtype=bool)
    for k, (u, v) in enumerate(uv):
        state = cls.Perform(gp_Pnt2d(float(u), float(v)))
        out[k] = state in (TopAbs_IN, TopAbs_ON)
    return out


# --------------------------------------------------------------------------
# Topology, bounding boxes, checks
# --------------------------------------------------------------------------

def bounding_box(shape) -> np.ndarray:
    """Tight (2, 3) bounding box [min, max] of a shape, from its geometry."""
    box = Bnd_Box()
    BRepBndLib.AddOptimal_s(shape, box, False, False)
    if box.IsVoid():
        return np.zeros((2, 3))
    xmin, ymin, zmin, xmax, ymax, zmax = box.Get()
    return np.array([[xmin, ymin, zmin], [xmax, ymax, zmax]])


def sew(shape, faces: list, tolerance: float):
    """Sew ``faces`` and return, per input face, the face of the sewn shape,
    and the sewn shape (for shared edges of files that arrive unsewn)."""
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


def shared_edge_pairs(shape, faces: list) -> list[tuple[int, int]]:
    """Pairs (i, j), i < j, of faces (by index in ``faces``) sharing an edge of
    ``shape``; an edge shared by a face with itself (a seam) is left out."""
    fmap = TopTools_IndexedMapOfShape()
    for f in faces:
        fmap.Add(f)
    anc = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_EDGE, TopAbs_FACE, anc)
    pairs = set()
    for e in range(1, anc.Extent() + 1):
        idx = sorted({fmap.FindIndex(f) - 1 for f in anc.FindFromIndex(e)} - {-1})
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                pairs.add((idx[a], idx[b]))
    return sorted(pairs)


def shared_edge_uv(shape, faces: list, samples: int = 9) -> dict:
    """For each ordered pair (i, j) of faces sharing edges, the (u, v) on
    face i of points along those edges: {(i, j): (k, 2) array}."""
    fmap = TopTools_IndexedMapOfShape()
    for f in faces:
        fmap.Add(f)
    anc = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_EDGE, TopAbs_FACE, anc)
    out: dict = {}
    for e in range(1, anc.Extent() + 1):
        edge = TopoDS.Edge_s(anc.FindKey(e))
        owners = [(fmap.FindIndex(f) - 1, f) for f in anc.FindFromIndex(e)]
        owners = [(i, f) for i, f in owners if i >= 0]
        for i, fi in owners:
            for j, _ in owners:
                if i == j:
                    continue
                try:
                    c2d = BRepAdaptor_Curve2d(edge, TopoDS.Face_s(fi))
                except Exception:  # no pcurve on that face
                    continue
                t = np.linspace(c2d.FirstParameter(), c2d.LastParameter(), samples)
                uv = np.array([[c2d.Value(x).X(), c2d.Value(x).Y()] for x in t])
                out[(i, j)] = np.vstack([out[(i, j)], uv]) if (i, j) in out else uv
    return out


def connected_groups(shape, faces: list) -> list[list[int]]:
    """Faces grouped by the solids (else shells) of ``shape`` they belong to."""
    fmap = TopTools_IndexedMapOfShape()
    for f in faces:
        fmap.Add(f)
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


def nurbs_shape(shape):
    """The whole shape with every face converted to NURBS, topology kept.

    Converting the shape at once (not face by face) keeps shared edges, and
    gives each converted face the same surface as :func:`face_nurbs`.
    """
    return BRepBuilderAPI_NurbsConvert(shape, True).Shape()


def write_brep(shape, path: str) -> None:
    """Write ``shape`` in OCCT's native BRep text format (what gmsh reads)."""
    if not BRepTools.Write_s(shape, str(path)):
        raise OSError(f"OCCT could not write {path}")


def bspline_surface(face):
    """An OCCT ``Geom_BSplineSurface`` of a :class:`cadadapt.cad.Face`'s
    NURBS data (clamped form, its current poles)."""
    nu, nv = face.poles.shape[:2]
    tp = TColgp_Array2OfPnt(1, nu, 1, nv)
    tw = TColStd_Array2OfReal(1, nu, 1, nv)
    w = face.weights if face.weights is not None else np.ones((nu, nv))
    for i in range(nu):
        for j in range(nv):
            tp.SetValue(i + 1, j + 1, gp_Pnt(*map(float, face.poles[i, j])))
            tw.SetValue(i + 1, j + 1, float(w[i, j]))

    def arr(values, cls, conv):
        a = cls(1, len(values))
        for k, x in enumerate(values):
            a.SetValue(k + 1, conv(x))
        return a

    ku = arr(face.knots_u, TColStd_Array1OfReal, float)
    kv = arr(face.knots_v, TColStd_Array1OfReal, float)
    mu = arr(face.mults_u, TColStd_Array1OfInteger, int)
    mv = arr(face.mults_v, TColStd_Array1OfInteger, int)
    return Geom_BSplineSurface(tp, tw, ku, kv, mu, mv, int(face.degree[0]), int(face.degree[1]), False, False)


def intersection_polylines(face_a, face_b, tol: float, samples: int = 400) -> list[np.ndarray]:
    """OCCT's surface-surface intersection (GeomAPI_IntSS) of two faces'
    surfaces, each curve sampled as a (samples, 3) polyline; [] when the
    surfaces do not intersect."""
    from OCP.GeomAPI import GeomAPI_IntSS

    inter = GeomAPI_IntSS(bspline_surface(face_a), bspline_surface(face_b), tol)
    if not inter.IsDone():
        return []
    out = []
    for k in range(1, inter.NbLines() + 1):
        c = inter.Line(k)
        t0, t1 = c.FirstParameter(), c.LastParameter()
        if not (np.isfinite(t0) and np.isfinite(t1)):
            continue
        pts = [c.Value(t) for t in np.linspace(t0, t1, samples)]
        out.append(np.array([[p.X(), p.Y(), p.Z()] for p in pts]))
    return out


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
    """
    from OCP.BRepBuilderAPI import BRepBuilderAPI_Copy
    from OCP.BRepLib import BRepLib
    from OCP.STEPCAFControl import STEPCAFControl_Writer
    from OCP.STEPControl import STEPControl_AsIs
    from OCP.TDataStd import TDataStd_Name

    silence_messages()
    copy = BRepBuilderAPI_Copy(shape, True, False).Shape()
    faces = map_faces(copy)
    builder = BRep_Builder()
    for i, surf in surfaces.items():
        f = faces[i]
        builder.UpdateFace(f, surf, f.Location(), max(tol, BRep_Tool.Tolerance_s(f)))
    # The edges' 3D curves follow the deformed faces' pcurves where they can.
    BRepLib.BuildCurves3d_s(copy)
    doc = TDocStd_Document(TCollection_ExtendedString("MDTV-XCAF"))
    XCAFApp_Application.GetApplication_s().InitDocument(doc)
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


def is_valid(shape) -> bool:
    """BRepCheck's verdict on ``shape``."""
    return bool(BRepCheck_Analyzer(shape).IsValid())


# --------------------------------------------------------------------------
# OCCT's own evaluation and projection (references for tests and benchmarks)
# --------------------------------------------------------------------------

def adaptor(face):
    """A ``BRepAdaptor_Surface`` on ``face`` (for reference evaluations)."""
    return BRepAdaptor_Surface(face)


def occt_evaluate(face, uv: np.ndarray, order: int = 0):
    """OCCT's D0/D1/D2 of ``face`` at each (u, v), one call per point.

    This is the slow reference the vectorised evaluation is checked and
    benchmarked against; it returns the same tuple layout as
    :meth:`cadadapt.cad.Face.evaluate`.
    """
    from OCP.gp import gp_Vec

    surf = BRepAdaptor_Surface(face)
    m = len(uv)
    outs = [np.empty((m, 3)) for _ in range((1, 3, 6)[order])]
    p = gp_Pnt()
    vecs = [gp_Vec() for _ in range(5)]
    for k in range(m):
        u, v = float(uv[k, 0]), float(uv[k, 1])
        if order == 0:
            surf.D0(u, v, p)
        elif order == 1:
            surf.D1(u, v, p, vecs[0], vecs[1])
        else:
            # OCCT's order is (P, Su, Sv, Suu, Svv, Suv); ours ends Suu, Suv, Svv.
            surf.D2(u, v, p, vecs[0], vecs[1], vecs[2], vecs[4], vecs[3])
        outs[0][k] = (p.X(), p.Y(), p.Z())
        for n in range(len(outs) - 1):
            outs[n + 1][k] = (vecs[n].X(), vecs[n].Y(), vecs[n].Z())
    return outs[0] if order == 0 else tuple(outs)


def occt_project(face, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance and (u, v) of each point's nearest projection onto the face's
    surface (GeomAPI_ProjectPointOnSurf), one call per point."""
    surf = BRep_Tool.Surface_s(face)
    dist = np.full(len(points), np.inf)
    uv = np.full((len(points), 2), np.nan)
    proj = GeomAPI_ProjectPointOnSurf()
    for k, x in enumerate(points):
        proj.Init(gp_Pnt(*map(float, x)), surf)
        if proj.NbPoints() > 0:
            dist[k] = proj.LowerDistance()
            uv[k] = proj.LowerDistanceParameters()
    return dist, uv


# --------------------------------------------------------------------------
# IGES: the tolerant read (parsing and normalising live in _iges)
# --------------------------------------------------------------------------

@contextlib.contextmanager
def _quiet():
    silence_messages()
    yield

def _occt_length_unit_mm() -> float:
    """OCCT's current length unit in mm (what the IGES reader converts to)."""
    return float(UnitsMethods.GetCasCadeLengthUnit_s())


def build_occt_faces(surfaces, *, scale: float = 1.0,
                     apply_transform: bool = True, tol: float = 1.0e-7):
    """OCCT faces of B-spline surfaces from :func:`bspline_surfaces`.

    Each face is the untrimmed surface on its ``range`` (U0, U1, V0, V1).

    Parameters
    ----------
    surfaces : list of dict
        From :func:`bspline_surfaces` (or dicts with the same keys).
    scale : float
        Factor applied to the poles (file unit -> model unit; OCCT's IGES
        reader applies ``unit_mm / OCCT length unit``).  Scaling the poles
        scales a rational surface exactly.
    apply_transform : bool
        Apply each surface's 124 ``transform`` to its poles (exact: NURBS are
        affinely invariant), as OCCT's reader does.
    tol : float
        Tolerance of the face's edges.

    Returns
    -------
    list of OCP.TopoDS.TopoDS_Face

    Raises
    ------
    IgesEntityError
        OCCT refuses a surface (e.g. an interior knot of multiplicity above
        the degree); the message names the entity and its line.
    """

    def knots_mults(kn):
        vals, mults = [], []
        for x in kn:
            if vals and x == vals[-1]:   # exact: no geometry change
                mults[-1] += 1
            else:
                vals.append(float(x))
                mults.append(1)
        ak = TColStd_Array1OfReal(1, len(vals))
        am = TColStd_Array1OfInteger(1, len(vals))
        for i, (v, m) in enumerate(zip(vals, mults), start=1):
            ak.SetValue(i, v)
            am.SetValue(i, m)
        return ak, am

    faces = []
    for s in surfaces:
        poles = np.asarray(s["poles"], float)
        if apply_transform and s.get("transform") is not None:
            t = np.asarray(s["transform"], float)
            poles = poles @ t[:, :3].T + t[:, 3]
        poles = poles * scale
        w = np.asarray(s["weights"], float)
        nu, nv = w.shape
        p, q = s["degrees"]
        ap = TColgp_Array2OfPnt(1, nu, 1, nv)
        aw = TColStd_Array2OfReal(1, nu, 1, nv)
        for i in range(nu):
            for j in range(nv):
                x, y, z = poles[i, j]
                ap.SetValue(i + 1, j + 1, gp_Pnt(float(x), float(y), float(z)))
                aw.SetValue(i + 1, j + 1, float(w[i, j]))
        ku, mu = knots_mults(s["knots_u"])
        kv, mv = knots_mults(s["knots_v"])
        u0, u1, v0, v1 = s["range"]
        where = (f"entity 128 (DE {s.get('de')}, file line {s.get('line')})")
        try:
            if s.get("rational", True) and not np.all(w == w.flat[0]):
                surf = Geom_BSplineSurface(ap, aw, ku, kv, mu, mv, p, q,
                                           False, False)
            else:
                surf = Geom_BSplineSurface(ap, ku, kv, mu, mv, p, q,
                                           False, False)
            mk = BRepBuilderAPI_MakeFace(surf, u0, u1, v0, v1, tol)
        except Exception as exc:  # OCP raises Standard_Failure subclasses
            raise _iges.IgesEntityError(
                s.get("path", ""), f"{where}: OCCT cannot build the surface: "
                                   f"{exc}", entity_type=128,
                directory_line=s.get("de"), line=s.get("line")) from None
        if not mk.IsDone():
            raise _iges.IgesEntityError(
                s.get("path", ""), f"{where}: OCCT cannot make a face of the "
                                   f"surface (error {mk.Error()})",
                entity_type=128, directory_line=s.get("de"),
                line=s.get("line"))
        faces.append(mk.Face())
    return faces


def _occt_read(path: str):
    """(reader, shape, n_faces, load_fails) from OCCT alone.

    Nothing is transferred when the load check finds faults (a transfer of a
    faulty model can crash); the shape is then ``None``.
    """
    reader = IGESControl_Reader()
    with _quiet():
        status = reader.ReadFile(path)
        if status != IFSelect_RetDone:
            return reader, None, 0, [(0, f"ReadFile status {status}")]
        fails = load_fails(reader)
        if fails:
            return reader, None, 0, fails
        reader.TransferRoots()
        shape = reader.OneShape()
    return reader, shape, len(map_faces(shape)), []


def _compound(faces):
    comp = TopoDS_Compound()
    builder = BRep_Builder()
    builder.MakeCompound(comp)
    for f in faces:
        builder.Add(comp, f)
    return comp


def read_iges_tolerant(path):
    """Read an IGES file into an OCCT shape with every surface, or fail.

    The recipe:

    1. :func:`parse_iges` and :func:`bspline_surfaces` -- a malformed or
       truncated file raises here (naming the entity and line), even where
       OCCT would silently drop the entity;
    2. OCCT reads the file itself, or the :func:`normalise_iges` text when
       :attr:`IgesFile.issues` lists a deviation (an odd global section
       makes OCCT scale by 25.4 or give no face at all); nothing is
       transferred from a model that fails OCCT's load check;
    3. if OCCT's load check finds faults in the file, or the transfer gives
       fewer faces than :func:`expected_face_count`, OCCT reads the
       normalised text (if not done yet); faults of the load check on that
       text raise, naming the entity;
    4. if still short, each entity of :func:`face_entities` is transferred
       on its own; one that yields no face is rebuilt with
       :func:`build_occt_faces` when it is an untrimmed 128 surface (or a 144
       whose boundary is that surface's own), else an
       :class:`~cadadapt.errors.IgesEntityError` names it.  The faces are
       then returned in :func:`face_entities` order.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    shape : OCP.TopoDS.TopoDS_Shape
        Never without faces.
    report : dict
        ``route`` (``'occt'``, ``'normalised'`` or ``'rebuilt'``),
        ``expected_faces``, ``faces``, ``n_bspline``, ``issues`` and
        ``rebuilt`` (DE numbers of surfaces built directly).

    Raises
    ------
    CadReadError, IgesEntityError
        The file cannot be read with all its surfaces.
    """
    path = os.fspath(path)
    iges = _iges.parse_iges(path)
    surfs = _iges.bspline_surfaces(iges)
    wanted = _iges.face_entities(iges)
    expected = len(wanted)
    report = {"route": "occt", "expected_faces": expected,
              "n_bspline": len(surfs), "issues": list(iges.issues),
              "rebuilt": []}
    if expected == 0:
        raise _iges.CadReadError(path, "the IGES file contains no surface "
                                 "(no 128/143/144/510 or other surface "
                                 "entity that would become a face)")
    with tempfile.TemporaryDirectory(prefix="cadadapt-iges-") as tmp:
        norm_path = os.path.join(tmp, "normalised.igs")

        def normalised():
            if not os.path.exists(norm_path):
                with open(norm_path, "w", encoding="ascii",
                          errors="replace", newline="\n") as fh:
                    fh.write(_iges.normalise_iges(iges))
            return norm_path

        fails = []
        if not iges.needs_normalisation:
            reader, shape, n, fails = _occt_read(path)
        if iges.needs_normalisation or fails or n < expected:
            if not iges.needs_normalisation:
                log.warning("%s: OCCT read %d faces (load check: %d faults),"
                            " the file has %d; retrying on a normalised "
                            "copy", path, n, len(fails), expected)
            report["route"] = "normalised"
            reader, shape, n, fails = _occt_read(normalised())
            if fails:
                _iges.raise_load_fail(iges, fails)
        if n < expected:
            log.warning("%s: OCCT read %d faces of %d even normalised; "
                        "transferring entity by entity", path, n, expected)
            report["route"] = "rebuilt"
            shape = _rebuild(iges, surfs, wanted, normalised(), report)
            n = len(map_faces(shape))
    report["faces"] = n
    if n < expected:  # pragma: no cover - _rebuild raises first
        raise _iges.CadReadError(path, f"only {n} of {expected} faces could be "
                                 f"read")
    return shape, report


def _rebuild(iges, surfs, wanted, norm_path, report):
    """Faces of `wanted`, one entity at a time (see read_iges_tolerant)."""
    by_de = {s["de"]: s for s in surfs}
    reader = IGESControl_Reader()
    with _quiet():
        done = IFSelect_RetDone
        if reader.ReadFile(norm_path) != done or load_fails(reader):
            reader = None
    unit = iges.unit_mm or 1.0      # normalised files say MM when unknown
    scale = unit / _occt_length_unit_mm()
    faces = []
    for ent in wanted:
        got = []
        if reader is not None:
            with _quiet():
                nshapes = reader.NbShapes()
                # Entity number k is the one with DE 2k-1 (directory order).
                if reader.TransferOne((ent.de + 1) // 2) \
                        and reader.NbShapes() > nshapes:
                    got = map_faces(reader.Shape(reader.NbShapes()))
        if got:
            faces += got
            continue
        de128 = _iges.natural_128(iges, ent)
        if de128 is None:
            raise _iges.IgesEntityError(
                iges.path, f"{ent.describe()}: OCCT translates no face from "
                           f"it, and it is not an untrimmed B-spline surface "
                           f"that could be built directly",
                entity_type=ent.entity_type, directory_line=ent.de,
                line=ent.file_line)
        s = dict(by_de[de128])
        if ent.entity_type == 144:
            outer = _iges._entity_transform(iges, ent)
            inner = s["transform"]
            if outer is not None:
                s["transform"] = outer if inner is None else np.hstack([
                    outer[:, :3] @ inner[:, :3],
                    (outer[:, :3] @ inner[:, 3] + outer[:, 3])[:, None]])
        faces += build_occt_faces([s], scale=scale)
        report["rebuilt"].append(de128)
    return _compound(faces)
