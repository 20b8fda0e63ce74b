"""Deformations of the CAD through its control points (the contract's spec).

Every kind moves poles of NURBS faces and returns a *deformed copy* of the
model: same faces, same knots, weights and trimming, new poles. Kinds:

* ``bump`` -- eq. (18) of the paper: every pole P of the face moves by
  ``amplitude * f(xi) * w * direction`` (``profile = "linear"``: f(xi) = xi
  as printed; ``"sine"``: f(xi) = sin(pi xi)), xi the pole's chordwise
  fraction within its row, w an optional linear taper;
* ``translate`` -- a rigid move of faces or a component by ``vector``;
* ``rotate`` -- a rigid rotation by ``angle_deg`` about ``axis`` through
  ``center``;
* ``poles`` -- explicit displacements of one face's poles from a ``.npy``
  file of shape (nu, nv, 3);
* ``ffd`` -- a trivariate Bernstein lattice over a box (``box = [[x0, y0,
  z0], [x1, y1, z1]]``, ``shape = [l, m, n]`` control points) whose
  control-point ``displacements`` (l, m, n, 3) move every pole inside it.

Rigid moves of poles are exact moves of the NURBS surfaces (affine
invariance), so the deformed faces are exactly the moved CAD.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DeformationSpecError, InputFileNotFound

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

log = logging.getLogger(__name__)

__all__ = ["Deformation", "read_deformations", "parse_deformations", "format_deformations", "deform_cad",
           "pole_displacements"]

_KINDS = ("bump", "translate", "rotate", "poles", "ffd")
_FIELDS = {
    "bump": {"amplitude", "direction", "chord_axis", "profile", "taper_axis"},
    "translate": {"vector"},
    "rotate": {"axis", "angle_deg", "center"},
    "poles": {"file", "displacements"},
    "ffd": {"box", "shape", "displacements", "file"},
}


@dataclass(frozen=True)
class Deformation:
    """One deformation of the spec (``[[deform]]`` table).

    Attributes
    ----------
    kind : str
    faces : tuple of int or None
    component : str or None
    params : dict
        The kind's parameters, validated.
    where : str
        Where it came from (file and table number), for messages.
    """

    kind: str
    faces: tuple | None
    component: str | None
    params: dict = field(hash=False)
    where: str = "deformation"


def _vector(value, name, where, n=3, unit=False):
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise DeformationSpecError(f"{where}: {name} must be a list of {n} numbers, got {value!r}") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise DeformationSpecError(f"{where}: {name} must be {n} finite numbers, got {value!r}")
    if unit:
        norm = np.linalg.norm(arr)
        if norm == 0:
            raise DeformationSpecError(f"{where}: {name} must not be the zero vector")
        arr = arr / norm
    return arr


def _number(value, name, where):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DeformationSpecError(f"{where}: {name} must be a finite number, got {value!r}")
    return float(value)


def parse_deformations(spec: dict, *, base: Path | None = None, source: str = "spec") -> list[Deformation]:
    """Validate a parsed spec (``{"deform": [ {...}, ... ]}``)."""
    tables = spec.get("deform")
    if not isinstance(tables, list) or not tables:
        raise DeformationSpecError(f"{source}: no [[deform]] table")
    out = []
    for k, t in enumerate(tables, start=1):
        where = f"{source}: [[deform]] #{k}"
        if not isinstance(t, dict):
            raise DeformationSpecError(f"{where}: not a table")
        kind = t.get("kind")
        if kind not in _KINDS:
            raise DeformationSpecError(f"{where}: kind must be one of {', '.join(_KINDS)}, got {kind!r}")
        has_faces, has_comp = "faces" in t, "component" in t
        if has_faces == has_comp:
            raise DeformationSpecError(f"{where}: give faces = [...] or component = \"...\" (one of them)")
        faces = None
        if has_faces:
            f = t["faces"]
            if not isinstance(f, list) or not f or not all(isinstance(i, int) and not isinstance(i, bool) for i in f):
                raise DeformationSpecError(f"{where}: faces must be a non-empty list of face indices, got {f!r}")
            faces = tuple(int(i) for i in f)
        comp = t.get("component")
        if has_comp and (not isinstance(comp, str) or not comp):
            raise DeformationSpecError(f"{where}: component must be a name, got {comp!r}")
        unknown = set(t) - _FIELDS[kind] - {"kind", "faces", "component"}
        if unknown:
            raise DeformationSpecError(f"{where}: unknown field(s) {', '.join(sorted(unknown))} for kind {kind!r}")
        p = {}
        if kind == "bump":
            for req in ("amplitude", "direction", "chord_axis"):
                if req not in t:
                    raise DeformationSpecError(f"{where}: bump needs {req}")
            p["amplitude"] = _number(t["amplitude"], "amplitude", where)
            p["direction"] = _vector(t["direction"], "direction", where, unit=True)
            p["chord_axis"] = _vector(t["chord_axis"], "chord_axis", where, unit=True)
            p["profile"] = t.get("profile", "linear")
            if p["profile"] not in ("linear", "sine"):
                raise DeformationSpecError(f"{where}: profile must be 'linear' or 'sine', got {p['profile']!r}")
            p["taper_axis"] = _vector(t["taper_axis"], "taper_axis", where, unit=True) if "taper_axis" in t else None
        elif kind == "translate":
            if "vector" not in t:
                raise DeformationSpecError(f"{where}: translate needs vector")
            p["vector"] = _vector(t["vector"], "vector", where)
        elif kind == "rotate":
            for req in ("axis", "angle_deg", "center"):
                if req not in t:
                    raise DeformationSpecError(f"{where}: rotate needs {req}")
            p["axis"] = _vector(t["axis"], "axis", where, unit=True)
            p["angle_deg"] = _number(t["angle_deg"], "angle_deg", where)
            p["center"] = _vector(t["center"], "center", where)
        elif kind == "poles":
            if faces is None or len(faces) != 1:
                raise DeformationSpecError(f"{where}: poles takes exactly one face (faces = [i])")
            p["displacements"] = _array_field(t, where, base, ndim=3)
        elif kind == "ffd":
            for req in ("box", "shape"):
                if req not in t:
                    raise DeformationSpecError(f"{where}: ffd needs {req}")
            box = np.asarray(t["box"], dtype=float) if isinstance(t["box"], list) else None
            if box is None or box.shape != (2, 3) or not np.all(box[1] > box[0]):
                raise DeformationSpecError(f"{where}: box must be [[x0, y0, z0], [x1, y1, z1]] with x1 > x0 ...")
            shape = t["shape"]
            if not (isinstance(shape, list) and len(shape) == 3 and all(isinstance(s, int) and s >= 2 for s in shape)):
                raise DeformationSpecError(f"{where}: shape must be three integers >= 2, got {shape!r}")
            disp = _array_field(t, where, base, ndim=4)
            if disp.shape != (*shape, 3):
                raise DeformationSpecError(f"{where}: displacements must have shape {(*shape, 3)}, got {disp.shape}")
            p.update(box=box, shape=tuple(shape), displacements=disp)
        out.append(Deformation(kind, faces, comp, p, where))
    return out


def _array_field(t, where, base, ndim):
    if "file" in t:
        path = Path(t["file"])
        if not path.is_absolute() and base is not None:
            path = base / path
        if not path.is_file():
            raise InputFileNotFound(f"{where}: displacement file {path} not found")
        try:
            arr = np.load(path, allow_pickle=False)
        except Exception as err:
            raise DeformationSpecError(f"{where}: {path} is not a .npy array ({err})") from None
    elif "displacements" in t:
        try:
            arr = np.asarray(t["displacements"], dtype=float)
        except (TypeError, ValueError):
            raise DeformationSpecError(f"{where}: displacements must be numbers") from None
    else:
        raise DeformationSpecError(f"{where}: give file = \"displacements.npy\" or displacements = [...]")
    if arr.ndim != ndim or arr.shape[-1] != 3 or not np.all(np.isfinite(arr)):
        raise DeformationSpecError(f"{where}: displacements must be a finite array of ndim {ndim} ending in 3, "
                                   f"got shape {arr.shape}")
    return arr.astype(float)


def read_deformations(path) -> list[Deformation]:
    """Read a deformation spec (TOML, the contract's ``[[deform]]`` tables)."""
    path = Path(path)
    if not path.is_file():
        raise InputFileNotFound(f"{path}: no such file")
    try:
        spec = tomllib.loads(path.read_text())
    except UnicodeDecodeError:
        raise DeformationSpecError(f"{path}: not a text (TOML) file") from None
    except tomllib.TOMLDecodeError as err:
        raise DeformationSpecError(f"{path}: not valid TOML ({err})") from None
    return parse_deformations(spec, base=path.parent, source=str(path))


def _toml_value(v) -> str:
    if isinstance(v, str):
        return json.dumps(v)                       # a TOML basic string is a JSON string
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if np.ndim(v):
        return "[" + ", ".join(_toml_value(x) for x in np.asarray(v).tolist()) + "]"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return repr(float(v))                          # shortest text that reads back to the same float


def format_deformations(deformations) -> str:
    """The spec (TOML ``[[deform]]`` tables) of ``deformations``:
    :func:`read_deformations` of it gives them back (arrays inline, exact).

    Parameters
    ----------
    deformations : list of Deformation
    """
    out = []
    for d in deformations:
        out.append("[[deform]]")
        out.append(f"kind = {_toml_value(d.kind)}")
        out.append(f"faces = {_toml_value(list(d.faces))}" if d.faces is not None
                   else f"component = {_toml_value(d.component)}")
        out += [f"{k} = {_toml_value(v)}" for k, v in d.params.items() if v is not None]
        out.append("")
    return "\n".join(out)


# ----------------------------------------------------------------------------
# Pole displacements
# ----------------------------------------------------------------------------

def _bump(poles, p):
    """Eq. (18): amplitude * f(xi) * w * direction for each pole."""
    c = poles @ p["chord_axis"]                                  # (nu, nv)
    # Rows run along the parametric direction in which the chordwise
    # coordinate varies most.
    spread_u = np.ptp(c, axis=0).mean()
    spread_v = np.ptp(c, axis=1).mean()
    axis = 0 if spread_u >= spread_v else 1
    lo, hi = c.min(axis=axis, keepdims=True), c.max(axis=axis, keepdims=True)
    xi = np.where(hi > lo, (c - lo) / np.where(hi > lo, hi - lo, 1.0), 0.0)
    f = xi if p["profile"] == "linear" else np.sin(np.pi * xi)
    w = np.ones_like(c)
    if p["taper_axis"] is not None:
        t = poles @ p["taper_axis"]
        span = np.ptp(t)
        w = 1.0 - (t - t.min()) / span if span > 0 else w
    return p["amplitude"] * (f * w)[..., None] * p["direction"]


def _rotation(axis, angle_deg):
    a = math.radians(angle_deg)
    k = np.asarray(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K


def _ffd(poles, p):
    """Trivariate Bernstein FFD of the poles inside the box."""
    from scipy.special import comb

    lo, hi = p["box"]
    s = (poles - lo) / (hi - lo)
    inside = np.all((s >= 0) & (s <= 1), axis=-1)
    disp = np.zeros_like(poles)
    if not inside.any():
        return disp
    x = s[inside]
    l, m, n = p["shape"]

    def bern(t, deg):
        i = np.arange(deg + 1)
        return comb(deg, i)[None] * t[:, None] ** i[None] * (1 - t[:, None]) ** (deg - i)[None]

    bu, bv, bw = bern(x[:, 0], l - 1), bern(x[:, 1], m - 1), bern(x[:, 2], n - 1)
    disp[inside] = np.einsum("pi,pj,pk,ijkc->pc", bu, bv, bw, p["displacements"])
    return disp


def pole_displacements(cad, deformations) -> dict[int, np.ndarray]:
    """Displacement (nu, nv, 3) of the poles of every face the deformations
    touch, summed over the deformations (applied to the original poles, so
    their order does not matter for the small-motion kinds; rigid rotations
    compose with what came before)."""
    poles = {f.index: f.poles.copy() for f in cad.faces}
    touched = set()
    for d in deformations:
        ids = cad.face_ids(faces=list(d.faces) if d.faces is not None else None, component=d.component)
        for i in ids:
            P = poles[i]
            if d.kind == "bump":
                P = P + _bump(cad.faces[i].poles, d.params)
            elif d.kind == "translate":
                P = P + d.params["vector"]
            elif d.kind == "rotate":
                R = _rotation(d.params["axis"], d.params["angle_deg"])
                P = (P - d.params["center"]) @ R.T + d.params["center"]
            elif d.kind == "poles":
                disp = d.params["displacements"]
                if disp.shape != P.shape:
                    raise DeformationSpecError(f"{d.where}: face {i} has poles of shape {P.shape}, "
                                               f"the displacements {disp.shape}")
                P = P + disp
            elif d.kind == "ffd":
                P = P + _ffd(P, d.params)
            poles[i] = P
            touched.add(i)
    return {i: poles[i] - cad.faces[i].poles for i in sorted(touched)}


def deform_cad(cad, deformations, *, hold_edges: bool = True):
    """A deformed copy of ``cad``: the deformations applied to the poles.

    Parameters
    ----------
    cad : CadModel
    deformations : list of Deformation
    hold_edges : bool
        Keep the model watertight within each component: where a deformed
        face shares an edge with an undeformed face of its own component
        along one of its iso-parametric boundaries, that boundary's row of
        poles is held (the boundary curve of a clamped B-spline depends on
        those poles only). Edges between components are the moving
        intersections and are never held. Gaps that remain (edges that are
        not iso-parametric) are measured in the adaptation report.

    Returns
    -------
    CadModel
        Same faces, knots, weights and trimming; moved poles. Its faces
        evaluate the deformed surfaces exactly.
    """
    disp = pole_displacements(cad, deformations)
    held = {}
    if hold_edges:
        moved = set(disp)
        for i, d in disp.items():
            comp = cad.faces[i].component
            still = [j for a, b in cad.shared_edges for j in ((b,) if a == i else (a,) if b == i else ())
                     if j not in moved and cad.faces[j].component == comp]
            sides = cad.iso_sides(i, still)
            for direction, end in sides:
                row = (slice(None), 0 if end == 0 else -1) if direction == 1 else (0 if end == 0 else -1,)
                d[row] = 0.0
            held[i] = sides
    faces = list(cad.faces)
    for i, d in disp.items():
        faces[i] = cad.faces[i].with_poles(cad.faces[i].poles + d)
    return dataclasses.replace(cad, faces=faces, deformed_faces=tuple(sorted(disp)), held_sides=held)
