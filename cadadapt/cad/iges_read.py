"""The tolerant OCCT read of IGES files.

:mod:`cadadapt.cad.iges` parses, checks and normalises the file in pure
Python; this module puts OCCT's ``IGESControl_Reader`` to work on the file
(or on its normalised text), and builds the faces of untrimmed B-spline
surfaces directly where OCCT translates none. :func:`read_iges_tolerant`
chains the steps; the CAD loader calls it with the parse it has already made.
"""

from __future__ import annotations

import contextlib
import logging
import os

import numpy as np

from OCP.BRep import BRep_Builder
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
from OCP.Geom import Geom_BSplineSurface
from OCP.gp import gp_Pnt
from OCP.IFSelect import IFSelect_RetDone
from OCP.IGESControl import IGESControl_Reader
from OCP.TColgp import TColgp_Array2OfPnt
from OCP.TColStd import TColStd_Array1OfInteger, TColStd_Array1OfReal, TColStd_Array2OfReal
from OCP.TopoDS import TopoDS_Compound
from OCP.UnitsMethods import UnitsMethods

from . import iges as _iges
from ..files import temporary_folder
from .kernel import length_unit, load_fails, map_faces, silence_messages
from .units import OCCT_UNIT

log = logging.getLogger(__name__)

__all__ = ["read_iges_tolerant", "build_occt_faces"]


def _occt_length_unit_mm() -> float:
    """OCCT's current length unit in mm (what the IGES reader converts to)."""
    return float(UnitsMethods.GetCasCadeLengthUnit_s())


def build_occt_faces(surfaces, *, scale: float = 1.0,
                     apply_transform: bool = True, tol: float = 1.0e-7):
    """OCCT faces of B-spline surfaces from
    :func:`cadadapt.cad.iges.bspline_surfaces`.

    Each face is the untrimmed surface on its ``range`` (U0, U1, V0, V1).

    Parameters
    ----------
    surfaces : list of dict
        From :func:`~cadadapt.cad.iges.bspline_surfaces` (or dicts with
        the same keys).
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
    silence_messages()
    reader = IGESControl_Reader()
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


def read_iges_tolerant(path, iges=None, surfaces=None, units=None):
    """Read an IGES file into an OCCT shape with every surface, or fail.

    The recipe (the functions named without a module are those of
    :mod:`cadadapt.cad.iges`):

    1. :func:`parse_iges` and :func:`bspline_surfaces` -- a malformed or
       truncated file raises here (naming the entity and line), even where
       OCCT would silently drop the entity; skipped when the caller gives
       the parse it has made;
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
    iges : IgesFile, optional
        ``parse_iges(path)``, when the caller has it already.
    surfaces : list of dict, optional
        ``bspline_surfaces(iges)``, likewise (only with ``iges``).
    units : str, optional
        Canonical length unit (:data:`cadadapt.cad.units.UNIT_MM`) the shape
        is wanted in; OCCT's current one (mm unless set) by default.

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
    if iges is None:
        iges = _iges.parse_iges(path)
    surfs = _iges.bspline_surfaces(iges) if surfaces is None else surfaces
    wanted = _iges.face_entities(iges)
    expected = len(wanted)
    report = {"route": "occt", "expected_faces": expected,
              "n_bspline": len(surfs), "issues": list(iges.issues),
              "rebuilt": []}
    if expected == 0:
        raise _iges.CadReadError(path, "the IGES file contains no surface "
                                 "(no 128/143/144/510 or other surface "
                                 "entity that would become a face)")
    with contextlib.ExitStack() as stack:
        if units is not None:
            stack.enter_context(length_unit(OCCT_UNIT[units]))
        return _read(path, iges, surfs, wanted, expected, report)


def _read(path, iges, surfs, wanted, expected, report):
    """The steps of :func:`read_iges_tolerant` (in the unit set by it)."""
    with temporary_folder("cadadapt-iges-") as tmp:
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
    silence_messages()
    reader = IGESControl_Reader()
    if reader.ReadFile(norm_path) != IFSelect_RetDone or load_fails(reader):
        reader = None
    unit = iges.unit_mm or 1.0      # normalised files say MM when unknown
    scale = unit / _occt_length_unit_mm()
    faces = []
    for ent in wanted:
        got = []
        if reader is not None:
            nshapes = reader.NbShapes()
            # Entity number k is the one with DE 2k-1 (directory order).
            if reader.TransferOne((ent.de + 1) // 2) and reader.NbShapes() > nshapes:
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
