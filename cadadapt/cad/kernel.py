"""The OCCT door for geometry (through cadquery's OCP bindings).

The faces' exact NURBS data, their trimming loops and OCCT's exact
classifier, bounding boxes, the whole shape converted to NURBS and written
as BRep (for gmsh), OCCT surfaces of cadadapt's NURBS data, surface-surface
intersection, the validity check, the load check shared by the STEP and
IGES translators, and OCCT's own evaluation and projection (the references
that tests and benchmarks compare the vectorised code with).

Like pyvista's ``_vtk_core`` for VTK, the modules of :mod:`cadadapt.cad`
are the only ones importing ``OCP``: this one for geometry,
:mod:`~cadadapt.cad.topology` for shared edges and sewing,
:mod:`~cadadapt.cad.step` and :mod:`~cadadapt.cad.iges_read` for the
translators, :mod:`~cadadapt.cad.isolate` for the forked read. OCCT handles
pass only between these internal modules; what leaves for the public API is
numpy arrays and plain Python values.

OCCT writes progress to stdout through its default messenger (the IGES reader
does so unasked): :func:`silence_messages` removes its printers once, at the
first read, so that ``--json`` output stays JSON.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np

from OCP.Bnd import Bnd_Box
from OCP.BRep import BRep_Tool
from OCP.BRepAdaptor import BRepAdaptor_Curve2d, BRepAdaptor_Surface
from OCP.BRepBndLib import BRepBndLib
from OCP.BRepBuilderAPI import BRepBuilderAPI_NurbsConvert
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepGProp import BRepGProp
from OCP.GProp import GProp_GProps
from OCP.BRepTools import BRepTools, BRepTools_WireExplorer
from OCP.BRepTopAdaptor import BRepTopAdaptor_FClass2d
from OCP.Geom import Geom_BSplineSurface, Geom_RectangularTrimmedSurface
from OCP.Geom2d import Geom2d_TrimmedCurve
from OCP.Geom2dConvert import Geom2dConvert
from OCP.GeomAbs import GeomAbs_SurfaceType
from OCP.GeomAPI import GeomAPI_IntSS, GeomAPI_ProjectPointOnSurf
from OCP.IGESControl import IGESControl_Controller
from OCP.Interface import Interface_Static
from OCP.STEPControl import STEPControl_Controller
from OCP.gp import gp_Pnt, gp_Pnt2d, gp_Vec
from OCP.Message import Message
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_IN, TopAbs_ON, TopAbs_REVERSED, TopAbs_VERTEX, TopAbs_WIRE
from OCP.TopExp import TopExp, TopExp_Explorer
from OCP.TColgp import TColgp_Array2OfPnt
from OCP.TColStd import TColStd_Array1OfInteger, TColStd_Array1OfReal, TColStd_Array2OfReal
from OCP.GeomAdaptor import GeomAdaptor_Surface
from OCP.TopoDS import TopoDS, TopoDS_Face
from OCP.TopTools import TopTools_IndexedMapOfShape

__all__ = ["SURFACE_TYPE_NAMES", "silence_messages", "map_faces", "is_reversed", "NurbsData", "face_nurbs",
           "face_loops", "face_pcurves", "face_area", "face_classifier", "classify_exact", "bounding_box",
           "nurbs_shape", "write_brep", "is_valid", "bspline_surface", "surface_intersection", "OcctReadFailed",
           "load_fails", "describe_fails", "length_unit", "occt_evaluate", "occt_project", "project_on_surface"]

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


def map_faces(shape) -> list:
    """Faces in the contract's numbering: ``TopExp.MapShapes_s`` order, 0-based."""
    fmap = TopTools_IndexedMapOfShape()
    if shape is not None and not shape.IsNull():
        TopExp.MapShapes_s(shape, TopAbs_FACE, fmap)
    return [TopoDS.Face_s(fmap.FindKey(i)) for i in range(1, fmap.Extent() + 1)]


def is_reversed(face) -> bool:
    """True when ``face`` is used reversed (its normal is -Su x Sv)."""
    return face is not None and face.Orientation() == TopAbs_REVERSED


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
                # Twice as many samples until the chords' sag is 1e-6 of the
                # edge's (u, v) size (at most 4 times the base count): the
                # polygon then decides nearly every point without OCCT's
                # classifier.
                n_s = samples_per_edge
                while True:
                    t = np.linspace(first, last, n_s + 1)
                    xy = np.array([[adaptor.Value(s).X(), adaptor.Value(s).Y()] for s in t])
                    tm = 0.5 * (t[1:] + t[:-1])
                    mid = np.array([[adaptor.Value(s).X(), adaptor.Value(s).Y()] for s in tm])
                    edge_sag = float(np.max(_segment_distance(mid, xy[:-1], xy[1:])))
                    size = float(np.ptp(xy, axis=0).max())
                    if edge_sag <= 1e-6 * size or n_s >= 4 * samples_per_edge:
                        break
                    n_s *= 2
                sag = max(sag, edge_sag)
                if edges.Orientation() == TopAbs_REVERSED:
                    xy = xy[::-1]
                pts.append(xy)
            edges.Next()
        if pts:
            loops.append(np.vstack([xy[:-1] for xy in _chained(pts)]))
        wexp.Next()
    return loops, sag


def face_pcurves(face) -> list[tuple[np.ndarray, int, np.ndarray, np.ndarray | None]]:
    """The face's trimming edges as exact 2-D B-spline curves in (u, v):
    each edge's pcurve over the edge's range, converted by
    ``Geom2dConvert`` (a seam edge once per side).

    Returns
    -------
    list of (knots (k,) float, degree int, poles (n, 2) float, weights (n,) float or None)
        Full (clamped) knot vectors.
    """
    out = []
    exp = TopExp_Explorer(face, TopAbs_EDGE)
    while exp.More():
        edge = TopoDS.Edge_s(exp.Current())
        exp.Next()
        if BRep_Tool.CurveOnSurface_s(edge, face, 0.0, 0.0) is None:
            continue
        adaptor = BRepAdaptor_Curve2d(edge, face)
        first, last = adaptor.FirstParameter(), adaptor.LastParameter()
        bs = Geom2dConvert.CurveToBSplineCurve_s(Geom2d_TrimmedCurve(adaptor.Curve(), first, last))
        if bs.IsPeriodic():
            bs.SetNotPeriodic()
        knots, mults = bs.Knots(), bs.Multiplicities()
        full = np.repeat([knots.Value(i) for i in range(1, knots.Length() + 1)],
                         [mults.Value(i) for i in range(1, mults.Length() + 1)])
        poles = np.array([[bs.Pole(i).X(), bs.Pole(i).Y()] for i in range(1, bs.NbPoles() + 1)])
        weights = np.array([bs.Weight(i) for i in range(1, bs.NbPoles() + 1)]) if bs.IsRational() else None
        out.append((full, int(bs.Degree()), poles, weights))
    return out


def _chained(polylines: list) -> list:
    """The edges' (u, v) polylines of one wire, each turned to start where
    the one before it ends.

    An edge's orientation flag does not always give its pcurve's direction
    in the wire: a degenerated edge at a pole (its 3D curve a point) often
    runs the wrong way in files from some writers, and the polygon then
    crosses itself and leaves out a sliver by the pole (seen in a SolidWorks
    IGES nose: points on the face's boundary next to its pole read as
    outside). Continuity in (u, v) decides instead; a closed edge (start =
    end) is left as it is.
    """
    out = [np.asarray(p) for p in polylines]
    if len(out) < 2:
        return out

    def gap(a, b):
        return float(np.linalg.norm(a - b))

    first, second = out[0], out[1]
    if min(gap(first[0], second[0]), gap(first[0], second[-1])) < \
            min(gap(first[-1], second[0]), gap(first[-1], second[-1])):
        out[0] = first[::-1]
    for i in range(1, len(out)):
        end = out[i - 1][-1]
        if gap(end, out[i][-1]) < gap(end, out[i][0]):
            out[i] = out[i][::-1]
    return out


def _segment_distance(p, a, b):
    """Distance of each point p[i] to the segment a[i]-b[i]."""
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    s = np.clip(np.einsum("ij,ij->i", p - a, ab) / denom, 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def face_classifier(face, tol: float):
    """OCCT's 2D classifier of ``face`` with (u, v) tolerance ``tol``, for
    :func:`classify_exact` (its construction costs ~0.3 ms: build it once)."""
    return BRepTopAdaptor_FClass2d(face, tol)


def classify_exact(face, uv: np.ndarray, tol: float, classifier=None) -> np.ndarray:
    """OCCT's 2D classifier for a few (u, v) points: True when IN or ON
    (``classifier`` from :func:`face_classifier` with the same ``tol``)."""
    cls = BRepTopAdaptor_FClass2d(face, tol) if classifier is None else classifier
    out = np.empty(len(uv), dtype=bool)
    for k, (u, v) in enumerate(uv):
        state = cls.Perform(gp_Pnt2d(float(u), float(v)))
        out[k] = state in (TopAbs_IN, TopAbs_ON)
    return out


# --------------------------------------------------------------------------
# The whole shape: bounding box, NURBS form, BRep file, validity
# --------------------------------------------------------------------------

def bounding_box(shape) -> np.ndarray:
    """Tight (2, 3) bounding box [min, max] of a shape, from its geometry."""
    box = Bnd_Box()
    BRepBndLib.AddOptimal_s(shape, box, False, False)
    if box.IsVoid():
        return np.zeros((2, 3))
    xmin, ymin, zmin, xmax, ymax, zmax = box.Get()
    return np.array([[xmin, ymin, zmin], [xmax, ymax, zmax]])


def face_area(face, eps: float | None = None) -> float:
    """Area of a trimmed face (model units squared), OCCT's integration
    (adaptive to the relative error ``eps`` when given)."""
    props = GProp_GProps()
    if eps is None:
        BRepGProp.SurfaceProperties_s(face, props)
    else:
        BRepGProp.SurfaceProperties_s(face, props, eps)
    return abs(float(props.Mass()))


def face_centre(face) -> np.ndarray:
    """(3,) centre of area of a trimmed face, OCCT's integration."""
    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(face, props, 1e-9)
    return np.array(props.CentreOfMass().Coord())


def largest_tolerance(shape) -> float:
    """The largest OCCT tolerance of ``shape``'s edges and vertices (model
    units): how far apart its faces may be where they meet, as the file (or
    the sewing) left them."""
    worst = 0.0
    for kind, cast in ((TopAbs_EDGE, TopoDS.Edge_s), (TopAbs_VERTEX, TopoDS.Vertex_s)):
        exp = TopExp_Explorer(shape, kind)
        while exp.More():
            worst = max(worst, float(BRep_Tool.Tolerance_s(cast(exp.Current()))))
            exp.Next()
    return worst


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


def is_valid(shape) -> bool:
    """BRepCheck's verdict on ``shape``."""
    return bool(BRepCheck_Analyzer(shape).IsValid())


# --------------------------------------------------------------------------
# OCCT surfaces of cadadapt's NURBS data, and their intersection
# --------------------------------------------------------------------------

def bspline_surface(face):
    """An OCCT ``Geom_BSplineSurface`` of a :class:`cadadapt.cad.Face`'s
    NURBS data (clamped form, its current poles).

    Parameters
    ----------
    face : cadadapt.cad.Face
        Read or deformed: the surface is built from ``face.poles``, not taken
        from the face's OCCT handle.

    Returns
    -------
    OCP.Geom.Geom_BSplineSurface
    """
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


def surface_intersection(face_a, face_b, tol: float, samples: int = 400) -> list[np.ndarray]:
    """Intersection curves of two faces' surfaces, sampled as polylines.

    OCCT's surface-surface intersection (``GeomAPI_IntSS``) of the untrimmed
    NURBS surfaces of two :class:`cadadapt.cad.Face` objects, built from
    their current poles (so a deformed face is intersected as deformed).

    Parameters
    ----------
    face_a, face_b : cadadapt.cad.Face
    tol : float
        Tolerance of the intersection (model units).
    samples : int
        Points per curve, evenly spaced in the curve's parameter.

    Returns
    -------
    list of (samples, 3) float
        One polyline per intersection curve; ``[]`` when the surfaces do
        not intersect (or OCCT's intersection fails). Curves with an
        infinite parameter range are left out.
    """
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


# --------------------------------------------------------------------------
# The translators' load check (shared by the STEP and IGES reads)
# --------------------------------------------------------------------------

@contextlib.contextmanager
def length_unit(occt_name: str):
    """Read (and write) in the length unit ``occt_name`` (OCCT's name of it,
    ``"MM"``, ``"INCH"``, ``"M"``...; :data:`cadadapt.cad.units.OCCT_UNIT`).

    OCCT's translators convert what they read into the "cascade" unit
    (``xstep.cascade.unit``, mm by default) and write STEP in
    ``write.step.unit``; both are process-wide settings, so they are set for
    the block and put back after it (a read in a forked child changes only
    the child's).
    """
    IGESControl_Controller.Init_s()     # the statics exist once a controller did
    STEPControl_Controller.Init_s()
    saved = {k: Interface_Static.CVal_s(k) for k in ("xstep.cascade.unit", "write.step.unit")}
    try:
        for key in saved:
            if not Interface_Static.SetCVal_s(key, occt_name):
                raise ValueError(f"OCCT has no length unit {occt_name!r}")
        yield
    finally:
        for key, value in saved.items():
            Interface_Static.SetCVal_s(key, value)


class OcctReadFailed(Exception):
    """OCCT's reader returned a failure status (translated by the caller)."""


def load_fails(reader) -> list[tuple[int, str]]:
    """Faults of OCCT's load check as (entity number, message); number 0 is
    the file itself (syntax errors, which name their line).

    Parameters
    ----------
    reader : XSControl_Reader
        A STEP or IGES reader after ``ReadFile`` (for the STEP-CAF reader,
        its ``ChangeReader()``).
    """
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


# --------------------------------------------------------------------------
# OCCT's own evaluation and projection (references for tests and benchmarks,
# and the fallback of the point association)
# --------------------------------------------------------------------------

def occt_evaluate(face, uv: np.ndarray, order: int = 0):
    """OCCT's D0/D1/D2 of ``face`` at each (u, v), one call per point.

    This is the slow reference the vectorised evaluation is checked and
    benchmarked against; it returns the same tuple layout as
    :meth:`cadadapt.cad.Face.evaluate`.

    Parameters
    ----------
    face : TopoDS_Face or Geom_Surface
    uv : (M, 2) float
    order : {0, 1, 2}

    Returns
    -------
    (M, 3) float, or a tuple of (M, 3) float arrays
        S, or (S, Su, Sv), or (S, Su, Sv, Suu, Suv, Svv).
    """
    surf = BRepAdaptor_Surface(face) if isinstance(face, TopoDS_Face) else GeomAdaptor_Surface(face)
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


def project_on_surface(surface, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance and (u, v) of each point's nearest projection onto an OCCT
    ``Geom_Surface`` (``GeomAPI_ProjectPointOnSurf``), one call per point.

    Returns
    -------
    distance : (N,) float
        ``inf`` where OCCT finds no projection.
    uv : (N, 2) float
        NaN where OCCT finds no projection.
    """
    dist = np.full(len(points), np.inf)
    uv = np.full((len(points), 2), np.nan)
    proj = GeomAPI_ProjectPointOnSurf()
    for k, x in enumerate(points):
        proj.Init(gp_Pnt(*map(float, x)), surface)
        if proj.NbPoints() > 0:
            dist[k] = proj.LowerDistance()
            uv[k] = proj.LowerDistanceParameters()
    return dist, uv


def occt_project(face, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`project_on_surface` onto the underlying surface of a
    ``TopoDS_Face`` (its trimming ignored)."""
    return project_on_surface(BRep_Tool.Surface_s(face), points)
