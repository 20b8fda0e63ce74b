"""Loading IGES/STEP files through OCCT into a :class:`~cadadapt.cad.model.CadModel`.

:func:`load_cad` checks the file, reads it in an isolated child process
(OCCT can crash on garbled files), converts every face to its exact NURBS
form and finds the components and shared edges.
"""

from __future__ import annotations

import functools
import logging
import re
import time
from pathlib import Path

import numpy as np

from . import iges as _iges
from . import components as _topo_components
from . import isolate, kernel, step, topology
from .iges_read import read_iges_tolerant
from .units import IGES_FLAG_UNIT, UNIT_MM, canonical_unit
from ..files import check_input_file
from ..errors import CadReadError, ComponentError
from ..tolerances import DEFAULT_TOLERANCES, Tolerances
from .model import CadModel, Face

log = logging.getLogger(__name__)

__all__ = ["load_cad", "parse_component_spec", "CAD_SUFFIXES", "STEP_SUFFIXES", "IGES_SUFFIXES"]

STEP_SUFFIXES = (".stp", ".step")
IGES_SUFFIXES = (".igs", ".iges")
CAD_SUFFIXES = STEP_SUFFIXES + IGES_SUFFIXES


def parse_component_spec(spec: str) -> tuple[str, list[int]]:
    """Parse ``"wing=4,5,6"`` (ranges ``4-6`` allowed) into ``("wing", [4, 5, 6])``."""
    name, sep, rest = spec.partition("=")
    name = name.strip()
    if not sep or not name or not rest.strip():
        raise ComponentError(f"--component {spec!r}: expected NAME=i,j,k (e.g. wing=4,5,6)")
    ids: list[int] = []
    for part in rest.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if m is None:
            raise ComponentError(f"--component {spec!r}: {part.strip()!r} is not a face index or range")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        ids.extend(range(lo, hi + 1))
    return name, ids


def _check_file(path: Path) -> str:
    """Guard a CAD file before OCCT sees it; return ``"step"`` or ``"iges"``.

    OCCT answers some broken files with a partial model (a truncated IGES
    file gives the faces before the cut) or worse, so the obvious faults are
    caught here, each with its own message.
    """
    check_input_file(path)
    suffix = path.suffix.lower()
    if suffix not in CAD_SUFFIXES:
        raise CadReadError(path, f"unsupported suffix {path.suffix!r}: expected one of "
                           f"{', '.join(CAD_SUFFIXES)} (case-insensitive)")
    size = path.stat().st_size
    if size == 0:
        raise CadReadError(path, "empty file")
    with open(path, "rb") as fh:
        head = fh.read(8192)
        fh.seek(max(0, size - 8192))
        tail = fh.read()
    if b"\x00" in head or b"\x00" in tail:
        raise CadReadError(path, "binary content (NUL bytes): garbled, or not an IGES/STEP text file")
    text = head.decode("latin-1")
    looks_step = text.lstrip().upper().startswith("ISO-10303-21")
    looks_iges = _looks_like_iges(text)
    kind = "step" if suffix in STEP_SUFFIXES else "iges"
    if kind == "step" and not looks_step:
        if looks_iges:
            raise CadReadError(path, "wrong format: this is an IGES file with a STEP suffix; rename it to .igs")
        raise CadReadError(path, "not a STEP file: it does not start with 'ISO-10303-21;' (garbled or wrong format)")
    if kind == "iges" and looks_step:
        raise CadReadError(path, "wrong format: this is a STEP file with an IGES suffix; rename it to .stp")
    # Anything else about an IGES file (unpadded lines, truncation, bad
    # entities) is for the tolerant parser to judge.
    if kind == "step" and b"END-ISO-10303-21" not in tail.upper():
        raise CadReadError(path, "truncated STEP file: no 'END-ISO-10303-21;' at its end")
    return kind


def _looks_like_iges(text: str) -> bool:
    lines = [ln.rstrip("\r\n") for ln in text.splitlines()[:5] if ln.strip()]
    return bool(lines) and all(len(ln) >= 73 and ln[72].upper() in "SGDPTC" for ln in lines)


def _read_shape(path: Path, kind: str, units: str | None):
    """OCCT read of the file, isolated in a child process.

    Returns
    -------
    shape : TopoDS_Shape
    info : dict
        ``groups`` (named face groups: STEP XCAF names; empty for IGES),
        ``warnings``, ``file_units``, ``units`` (the shape's),
        ``resolution`` (the file's stated accuracy in the shape's units, or
        None): see :func:`~cadadapt.cad.step.read_step`.
    faces : list of TopoDS_Face
        In the contract's numbering.
    parsed : (IgesFile, list of dict) or None
        The IGES parse and its B-spline surfaces, for the labels; None for
        STEP.
    """
    parsed = None
    if kind == "iges":
        # The parser finds truncation and malformed entities (naming the
        # line) that OCCT reads past in silence; it is pure Python, so it
        # runs here, before the isolated OCCT read, and only here: the
        # child is a fork and reads with this very parse, and the labels
        # come from it too.
        iges = _iges.parse_iges(path)
        parsed = (iges, _iges.bspline_surfaces(iges))
        read = functools.partial(_read_iges, str(path), *parsed, units)
    else:
        read = functools.partial(step.read_step, str(path), units)
    try:
        shape, info = isolate.read_isolated(read)
    except isolate.ChildInputError as err:
        raise CadReadError(path, str(err).removeprefix(f"{path}: ")) from None
    except isolate.OcctCrashed as err:
        raise CadReadError(path, f"OCCT's {kind.upper()} reader crashed on this file ({err}): it is "
                           "garbled or truncated; re-export it from the CAD system") from err
    except isolate.OcctReadFailed as err:
        raise CadReadError(path, f"OCCT's {kind.upper()} reader refused it, {err}; re-export "
                           "the file from the CAD system") from err
    faces = kernel.map_faces(shape)
    if not faces:
        raise CadReadError(path, f"OCCT found no faces in this {kind.upper()} file (only curves or "
                           "points?); export surfaces or solids")
    return shape, info, faces, parsed


def _read_iges(path: str, iges, surfaces, units):
    """The tolerant OCCT read of a parsed IGES file (runs in the child), in
    ``units`` or the file's own."""
    warnings = []
    file_units = IGES_FLAG_UNIT.get(iges.units_flag)
    if file_units is None:
        # The normalised copy OCCT reads then says MM (see normalise_iges).
        warnings.append("the global section gives no units: the coordinates are taken as written, in mm")
        file_units = "mm"
    target = units or file_units
    shape, report = read_iges_tolerant(path, iges, surfaces, units=target)
    if report["route"] != "occt":
        log.info("%s: read through the tolerant IGES route %r (%s)", path, report["route"],
                 "; ".join(report["issues"]) or "OCCT dropped faces")
    scale = UNIT_MM[file_units] / UNIT_MM[target]
    resolution = iges.resolution * scale if iges.resolution and iges.resolution > 0 else None
    return shape, {"groups": {}, "warnings": warnings, "file_units": file_units, "units": target,
                   "resolution": resolution}


def load_cad(path, components: dict | None = None, *, units: str | None = None,
             tolerances: Tolerances = DEFAULT_TOLERANCES) -> CadModel:
    """Load an IGES or STEP file through OCCT.

    Parameters
    ----------
    path : str or os.PathLike
        ``.igs``/``.iges``/``.stp``/``.step`` (suffix case-insensitive).
    components : dict of str to (list of int or str), optional
        User-defined components, e.g. ``{"wing": [4, 5, 6]}`` or
        ``{"wing": "4-6"}``; they override the file's names for those faces.
    units : {None, "mm", "m", "inch", "cm", "ft", ...}
        Length unit of the model. None (default): the file's own (an IGES
        in INCH stays in inches; grids made for the file by other tools are
        in its units); otherwise OCCT converts the file into this unit.
    tolerances : Tolerances

    Returns
    -------
    CadModel

    Raises
    ------
    InputFileNotFound, CadReadError, ComponentError
    UserInputError
        ``units`` is not a length unit.
    """
    t0 = time.perf_counter()
    units = None if units is None else canonical_unit(units)
    path = Path(path)
    kind = _check_file(path)
    shape, info, occ_faces, parsed = _read_shape(path, kind, units)
    file_groups = {k: list(v) for k, v in info["groups"].items()}
    for msg in info["warnings"]:
        log.warning("%s: %s", path, msg)
    t_read = time.perf_counter() - t0

    bbox = kernel.bounding_box(shape)
    size = float(np.linalg.norm(bbox[1] - bbox[0])) or 1.0

    # Shared edges and connectivity: unsewn files (IGES, loose STEP faces)
    # have no shared edges until sewn; sewing also gives their shells.
    needs_sewing = kind == "iges" or not topology.connected_groups(shape, occ_faces)
    topo_shape, topo_faces = shape, occ_faces
    if needs_sewing and len(occ_faces) > 1:
        topo_shape, topo_faces = topology.sew(occ_faces, tolerances.absolute("sewing", size))

    nurbs = []
    for i, occ_face in enumerate(occ_faces):
        try:
            nurbs.append(kernel.face_nurbs(occ_face))
        except Exception as err:
            raise CadReadError(path, f"face {i}: OCCT could not give its NURBS form ({err}); "
                               "re-export the surface as a B-spline") from err
    if parsed is not None:
        file_groups = _iges_groups(*parsed, nurbs, info["units"])

    faces = []
    for i, nd in enumerate(nurbs):
        faces.append(Face(
            index=i, surface_type=nd.surface_type, degree=nd.degree,
            knots_u=nd.knots_u, mults_u=nd.mults_u, knots_v=nd.knots_v, mults_v=nd.mults_v,
            poles=nd.poles, weights=nd.weights, periodic=nd.periodic,
            surface_bounds=nd.surface_bounds, uv_bounds=nd.uv_bounds,
            bbox=kernel.bounding_box(occ_faces[i]), component=None,
            tolerances=tolerances, _occ_face=nd.face))
    # Components from the topology: every shared edge classified from the
    # geometry; the file's names label what that gives, the user's override.
    measured = _topo_components.measure_edges(faces, topology.edge_samples(topo_shape, topo_faces), size)
    areas = np.array([kernel.face_area(f) for f in occ_faces])
    names = {i: name for name, ids in file_groups.items() for i in ids}
    comps, source, shared = _topo_components.components(faces, measured, bbox, areas, names)
    comps, source = _user_components(path, comps, source, components, len(occ_faces))
    owner = {f: name for name, ids in comps.items() for f in ids}
    for f in faces:
        f.component = owner.get(f.index)
    corners = topology.corner_points(topo_shape, topo_faces)
    model = CadModel(path=str(path), format=kind, faces=faces, components=comps,
                     component_source=source, shared_edges=shared, bbox=bbox,
                     edge_tolerance=kernel.largest_tolerance(topo_shape), units=info["units"],
                     file_units=info["file_units"], resolution=info["resolution"],
                     warnings=list(info["warnings"]),
                     corner_points=corners[0], corner_faces=corners[1],
                     tolerances=tolerances, _shape=shape, _topo=(topo_shape, topo_faces))
    model.timings_s = {"read": t_read, "total": time.perf_counter() - t0}
    log.info("loaded %s: %d faces, %d components, in %s, L = %.6g", path, len(faces), len(comps), model.units,
             size)
    return model


def _iges_groups(iges, surfaces, nurbs, units: str) -> dict[str, list[int]]:
    """Components from the entity labels of an IGES file's trimmed surfaces.

    Each face is matched to the 128 surface it was made from by its poles
    (the same numbers OCCT read), and gets the label of the 144 (or 143)
    entity that uses it; a face no 128 explains (a plane written as 108)
    takes the one labelled surface entity left, if exactly one is. Faces
    left without a label are left out: the topology makes the components,
    the labels only name them.

    Parameters
    ----------
    iges : IgesFile
        The parse the file was read with.
    surfaces : list of dict
        ``bspline_surfaces(iges)``.
    nurbs : list of NurbsData
        The faces as read, in the contract's numbering.
    units : str
        The model's unit (the faces' poles are in it).
    """
    label_of = {e.de: e.label for e in iges.entities if e.entity_type in (143, 144) and e.label}
    if not label_of:
        return {}
    scale = (iges.unit_mm or 1.0) / UNIT_MM[units]     # file unit -> model unit
    names: dict[int, str] = {}
    used = set()
    explained = set()
    for i, nd in enumerate(nurbs):
        for s in surfaces:
            poles = np.asarray(s["poles"], float) * scale
            if poles.shape == nd.poles.shape and np.allclose(poles, nd.poles, rtol=0,
                                                             atol=1e-9 * (1 + np.abs(poles).max())):
                explained.add(i)
                owners = [d for d in s["used_by"] if d in label_of]
                if owners:
                    names[i] = label_of[owners[0]]
                    used.add(owners[0])
                break
    missing = [i for i in range(len(nurbs)) if i not in explained]
    left = [d for d in label_of if d not in used and not any(d in s["used_by"] for s in surfaces)]
    if len(missing) == 1 and len(left) == 1:
        names[missing[0]] = label_of[left[0]]
    groups: dict[str, list[int]] = {}
    for i, name in sorted(names.items()):
        groups.setdefault(name, []).append(i)
    return groups


def _user_components(path, comps, source, user, n_faces):
    """The user's components (``--component``) over the topology's: the
    faces they name leave the components they were in."""
    if not user:
        return comps, source
    taken = set()
    parsed = {}
    for name, ids in user.items():
        if isinstance(ids, str):
            ids = parse_component_spec(f"{name}={ids}")[1]
        ids = [int(i) for i in ids]
        for i in ids:
            if not 0 <= i < n_faces:
                raise ComponentError(f"{path}: component {name!r} names face {i}, but the file "
                                     f"has faces 0..{n_faces - 1}")
        parsed[str(name)] = sorted(set(ids))
        taken |= set(ids)
    comps = {k: [i for i in v if i not in taken] for k, v in comps.items() if k not in parsed}
    comps = {k: v for k, v in comps.items() if v}
    comps.update(parsed)
    return comps, f"user+{source}"
