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
    if not isinstance(spec, dict):
        raise DeformationSpecError(f"{source}: a spec is a table of [[deform]] tables, got {type(spec).__name__}")
    # A typo'd or future top-level key must not vanish silently.
    unknown = sorted(set(spec) - {"deform"})
    if unknown:
        raise DeformationSpecError(f"{source}: unknown top-level key(s) {', '.join(map(repr, unknown))}: "
                                   "a spec holds only [[deform]] tables")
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
            try:
                box = np.asarray(t["box"], dtype=float) if isinstance(t["box"], list) else None
            except (TypeError, ValueError):         # ragged, or not numbers
                box = None
            if box is None or box.shape != (2, 3) or not np.all(np.isfinite(box)) or not np.all(box[1] > box[0]):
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
        if not isinstance(t["file"], str) or not t["file"]:
            raise DeformationSpecError(f"{where}: file must be the name of a .npy file, got {t['file']!r}")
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
    # sin(pi min(xi, 1 - xi)) is sin(pi xi), and exactly 0 at both ends of a
    # row (np.sin(np.pi) is 1.2e-16): the rows at a leading and a trailing
    # edge stay where they are, bit for bit.
    f = xi if p["profile"] == "linear" else np.sin(np.pi * np.minimum(xi, 1.0 - xi))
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


def _steps(cad, deformations):
    """Per deformation, the displacement (nu, nv, 3) it adds to the poles of
    each face it touches (applied in order: a rotation turns what came
    before). Returns a list of dict face -> displacement."""
    poles = {f.index: f.poles.copy() for f in cad.faces}
    out = []
    for d in deformations:
        ids = cad.face_ids(faces=list(d.faces) if d.faces is not None else None, component=d.component)
        step = {}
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
            step[i] = step.get(i, 0.0) + (P - poles[i])
            poles[i] = P
        out.append(step)
    return out


def pole_displacements(cad, deformations) -> dict[int, np.ndarray]:
    """Displacement (nu, nv, 3) of the poles of every face the deformations
    touch, summed over the deformations (applied to the original poles, so
    their order does not matter for the small-motion kinds; rigid rotations
    compose with what came before)."""
    total: dict[int, np.ndarray] = {}
    for step in _steps(cad, deformations):
        for i, d in step.items():
            total[i] = total.get(i, 0.0) + d
    return {i: np.asarray(total[i], dtype=float) for i in sorted(total)}


# ----------------------------------------------------------------------------
# Keeping the seams closed, edge by edge
# ----------------------------------------------------------------------------

def _row(face, side):
    """Index of the pole row along the iso-parametric boundary ``side``
    (direction, end) of ``face``'s poles: ``poles[index]`` is (n, 3)."""
    d, end = side
    k = 0 if end == 0 else face.poles.shape[d] - 1
    return (k, slice(None)) if d == 0 else (slice(None), k)


def _row_knots(face, side):
    """The knots along a boundary row (the other direction's), scaled to [0, 1]."""
    k = face.full_knots_v if side[0] == 0 else face.full_knots_u
    return (k - k[0]) / (k[-1] - k[0])


def _matching_rows(fa, sa, fb, sb, tol):
    """How the poles of two boundary rows pair up when the two faces share
    one boundary curve (same poles, weights and knots, in the same or the
    reverse order): a (n,) index into b's row per pole of a's row, or None."""
    ra, rb = fa.poles[_row(fa, sa)], fb.poles[_row(fb, sb)]
    if ra.shape != rb.shape:
        return None
    ka, kb = _row_knots(fa, sa), _row_knots(fb, sb)
    wa = fa.weights[_row(fa, sa)] if fa.weights is not None else np.ones(len(ra))
    wb = fb.weights[_row(fb, sb)] if fb.weights is not None else np.ones(len(rb))
    n = len(ra)
    for order, knots in ((np.arange(n), kb), (np.arange(n)[::-1], 1.0 - kb[::-1])):
        if (len(knots) == len(ka) and np.allclose(ka, knots, atol=1e-12)
                and np.abs(ra - rb[order]).max() <= tol
                and np.allclose(wa / wa[0], wb[order] / wb[order][0], rtol=1e-12)):
            return order
    return None


def _support(face, uv) -> np.ndarray:
    """(nu, nv) bool: the poles whose basis functions reach the curve through
    ``uv`` ((k, 2), in order along it): holding them holds the curve.

    Consecutive samples bound the curve between them by their (u, v) box,
    widened by a quarter of the step (the curve bulges between them; the
    ends are extended by half a step, where the edge's own ends are); a
    pole reaches a box when its support overlaps it in both directions
    (closed intervals: a pole whose support only touches the curve is held
    too)."""
    ext = np.vstack([uv[0] - 0.5 * (uv[1] - uv[0]), uv, uv[-1] + 0.5 * (uv[-1] - uv[-2])]) if len(uv) > 1 else uv
    u0, u1, v0, v1 = face.surface_bounds
    ext = np.clip(ext, [u0, v0], [u1, v1])
    if len(ext) > 1:
        pad = 0.25 * np.linalg.norm(np.diff(ext, axis=0), axis=1, keepdims=True)
        lo, hi = np.minimum(ext[:-1], ext[1:]) - pad, np.maximum(ext[:-1], ext[1:]) + pad
    else:
        lo = hi = ext
    p, q = face.degree
    mask = np.zeros(face.poles.shape[:2], dtype=bool)
    spans = []
    for knots, deg, n, d in ((face.full_knots_u, p, face.poles.shape[0], 0), (face.full_knots_v, q, face.poles.shape[1], 1)):
        eps = 1e-12 * (knots[-1] - knots[0])
        start, end = knots[:n], knots[deg + 1:deg + 1 + n]
        spans.append((start[None, :] <= hi[:, d:d + 1] + eps) & (end[None, :] >= lo[:, d:d + 1] - eps))
    for su, sv in zip(*spans):
        mask |= su[:, None] & sv[None, :]
    return mask


def _edge_opening(cad, faces, e, disp) -> float:
    """How much wider than as read the edge ``e`` is with the pole
    displacements ``disp`` (dict face -> displacement) applied, along its
    samples (model units)."""
    pts = []
    for f, uv in zip(e.faces, e.uv):
        face = cad.faces[f]
        if f in disp:
            face = faces.setdefault(f, face.with_poles(face.poles + disp[f]))
        pts.append(face.evaluate(uv))
    before = np.linalg.norm(cad.faces[e.faces[0]].evaluate(e.uv[0]) - cad.faces[e.faces[1]].evaluate(e.uv[1]), axis=1)
    return float((np.linalg.norm(pts[0] - pts[1], axis=1) - before).max())


def _close_seams(cad, disp):
    """Keep every seam a deformation would open closed, edge by edge (in
    place on ``disp``).

    A seam that is an iso-parametric boundary of a deformed face there
    depends on that boundary's row of poles only: where both faces are
    deformed and share the boundary curve (the same poles and knots), the
    two rows move by their mean; otherwise the row is held. Poles that
    coincide across several such seams (a corner) form one group, held as a
    whole when any of them is held or belongs to an undeformed face. A seam
    that is not iso-parametric on a deformed face's side (a trimming curve)
    is held through the poles whose basis functions reach it. Either way the
    seam's points on both faces keep agreeing exactly (to round-off). A seam
    the deformation leaves closed is left alone (a rigid motion of the
    whole component, a bump that vanishes there); one that the holding of
    others opens (through a shared corner pole) is handled in turn.

    Returns
    -------
    held_sides : dict of int to list of (int, int)
    holds : list of dict
        Per seam handled: ``edge``, ``faces``, ``how`` (per face: "row",
        "equal", "support" or None), ``opening`` before and ``after``
        (model units).
    """
    tol = 1e-3 * cad.tolerances.absolute("on_cad", cad.size)
    seams = [e for e in cad.shared_edges if e.kind == "seam" and set(e.faces) & set(disp)]
    free = {f: d.copy() for f, d in disp.items()}
    opening = {e.index: _edge_opening(cad, {}, e, free) for e in seams}
    chosen = [e for e in seams if opening[e.index] > tol]
    while True:
        trial = {f: d.copy() for f, d in free.items()}
        held_sides, holds = _hold(cad, trial, chosen, opening)
        cache: dict = {}
        more = [e for e in seams if e not in chosen and _edge_opening(cad, cache, e, trial) > tol]
        if not more:
            break
        chosen += more
    for f in disp:
        disp[f][...] = trial[f]
    after: dict = {}
    for h in holds:
        e = cad.shared_edges[h["edge"]]
        h["after"] = max(_edge_opening(cad, after, e, disp), 0.0)
        if h["after"] > cad.tolerances.absolute("on_cad", cad.size):
            log.warning("faces %d-%d: their seam (edge %d) opens by %.1e L under the deformation although "
                        "it was held", *e.faces, e.index, h["after"] / cad.size)
    return held_sides, holds


def _hold(cad, disp, chosen, opening):
    """Hold or equally move the seams ``chosen`` (in place on ``disp``); see
    :func:`_close_seams`."""
    parent: dict = {}

    def find(x):
        while parent.setdefault(x, x) != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    zero = {f: np.zeros(d.shape[:2], dtype=bool) for f, d in disp.items()}
    held_sides: dict = {}
    holds = []
    for e in chosen:
        how = [None, None]
        order = None
        if all(f in disp for f in e.faces) and all(s is not None for s in e.sides):
            fa, fb = (cad.faces[f] for f in e.faces)
            order = _matching_rows(fa, e.sides[0], fb, e.sides[1], 1e-9 * cad.size)
        if order is not None:
            ia, ib = _row(fa, e.sides[0]), _row(fb, e.sides[1])
            for k, j in zip(range(len(order)), order):
                a = (e.faces[0],) + tuple(k if isinstance(x, slice) else x for x in ia)
                b = (e.faces[1],) + tuple(int(j) if isinstance(x, slice) else x for x in ib)
                parent[find(a)] = find(b)
            how = ["equal", "equal"]
        else:
            for s, f in enumerate(e.faces):
                if f not in disp:
                    continue
                if e.sides[s] is not None:
                    zero[f][_row(cad.faces[f], e.sides[s])] = True
                    how[s] = "row"
                else:
                    zero[f] |= _support(cad.faces[f], e.uv[s])
                    how[s] = "support"
        for s, f in enumerate(e.faces):
            if how[s] in ("row", "equal"):
                held_sides.setdefault(f, set()).add(tuple(e.sides[s]))
        holds.append({"edge": e.index, "faces": list(e.faces), "how": how, "opening": opening[e.index]})
    # Groups of coincident boundary poles move by their mean, or not at all.
    groups: dict = {}
    for x in list(parent):
        groups.setdefault(find(x), []).append(x)
    for members in groups.values():
        if any(zero[f][i, j] for f, i, j in members):
            for f, i, j in members:
                zero[f][i, j] = True
        else:
            mean = np.mean([disp[f][i, j] for f, i, j in members], axis=0)
            for f, i, j in members:
                disp[f][i, j] = mean
    for f, z in zero.items():
        disp[f][z] = 0.0
    return {f: sorted(v) for f, v in held_sides.items()}, holds


def _realised(cad, faces_after, ids) -> float:
    """Largest surface displacement of faces ``ids`` (model units), sampled
    inside each trimmed face."""
    worst = 0.0
    for i in ids:
        if i not in faces_after:
            continue
        uv = cad.face_samples(i)
        if len(uv):
            worst = max(worst, float(np.linalg.norm(faces_after[i].evaluate(uv) - cad.faces[i].evaluate(uv),
                                                    axis=1).max()))
    return worst


def deform_cad(cad, deformations, *, hold_edges: bool = True):
    """A deformed copy of ``cad``: the deformations applied to the poles.

    Parameters
    ----------
    cad : CadModel
    deformations : list of Deformation
    hold_edges : bool
        Keep the components watertight: every seam (an edge between two
        patches of one component, :attr:`CadModel.shared_edges`) the
        deformation would open is kept closed, edge by edge (the pole row of
        an iso-parametric boundary held, or moved as the neighbour's; the
        poles reaching a trimming curve held). Intersections between
        components are never held: they move.

    Returns
    -------
    CadModel
        Same faces, knots, weights and trimming; moved poles. Its faces
        evaluate the deformed surfaces exactly. ``held_sides`` and
        ``seam_holds`` say what was held; ``deformation_records``, per
        deformation, the largest pole displacement asked for
        (``requested_max``) and the largest surface displacement realised on
        its faces (``realised_max``), and what the seams held back
        (``unheld_max``: the same without holding).
    """
    steps = _steps(cad, deformations)
    disp: dict[int, np.ndarray] = {}
    for step in steps:
        for i, d in step.items():
            disp[i] = disp.get(i, 0.0) + d
    disp = {i: np.array(disp[i], dtype=float) for i in sorted(disp)}
    free = {i: d.copy() for i, d in disp.items()}
    held, holds = ({}, []) if not hold_edges else _close_seams(cad, disp)
    faces = list(cad.faces)
    # A face is deformed when its poles moved: one a spec names but leaves
    # where it was (a zero vector, a bump held all round) is not, and the
    # grid on it stays exactly as it was.
    moved = sorted(i for i, d in disp.items() if np.any(d != 0.0))
    for i in moved:
        faces[i] = cad.faces[i].with_poles(cad.faces[i].poles + disp[i])
    after = {i: faces[i] for i in disp}
    free_faces = {i: cad.faces[i].with_poles(cad.faces[i].poles + free[i]) for i in disp}
    records = []
    for d, step in zip(deformations, steps):
        ids = sorted(step)
        requested = max((float(np.linalg.norm(x, axis=-1).max(initial=0.0)) for x in step.values()), default=0.0)
        records.append({"kind": d.kind, "faces": ids, "where": d.where, "requested_max": requested,
                        "realised_max": _realised(cad, after, ids), "unheld_max": _realised(cad, free_faces, ids),
                        "held_edges": sorted({h["edge"] for h in holds if set(h["faces"]) & set(ids)})})
    return dataclasses.replace(cad, faces=faces, deformed_faces=tuple(moved), held_sides=held,
                               seam_holds=tuple(holds), deformation_records=tuple(records))
