"""Components from the CAD's own topology: every shared edge classified.

An edge two faces share is either a *patch seam* (the two faces are patches
of one surface of one body: the wing's upper and lower surfaces at the
leading edge, its inboard and outboard patches at a spanwise break) or an
*intersection* (two bodies meet there: the wing on the fuselage, the wing on
the symmetry plane), or a *boundary* edge between two fixed faces of the
domain (the symmetry plane on the far field). Components are the faces
connected through seams; intersections separate them. The file's names
label these components, never re-draw them.

What decides, per edge (:func:`classify`):

* an edge with a face of the domain's boundary (:func:`fixed_faces`: a
  symmetry plane, a flat face on a side of the model's box covering most of
  it and large beside the bodies it cuts; a far field, faces enclosing all
  the rest and touching none of it) is an intersection (a boundary edge
  when both faces are such);
* the two faces continue each other smoothly across it (the largest fold
  angle along it below ``SEAM_ANGLE_DEG``): a seam;
* it is an iso-parametric boundary of both faces' surfaces (each surface ends
  there, along a row of poles): a seam, crease or not (a sharp trailing
  edge, a blunt trailing edge's base);
* otherwise (a crease where at least one surface goes on past the edge: a
  trimming curve through its interior, the fuselage's hole where the wing
  goes in): an intersection.

Then a small face group that closes an end of another (a wing's tip cap, a
planar trailing-edge closure, a fuselage's nose or tail cap), i.e. most of
whose edges with other groups lie where that group's surfaces end, joins
it (:func:`_absorb_caps`): a plane is trimmed along its whole boundary, so
the edge rules alone would make every cap a component of its own.
"""

from __future__ import annotations

import logging

import numpy as np

from .model import SharedEdge

log = logging.getLogger(__name__)

__all__ = ["measure_edges", "fixed_faces", "classify", "components", "SEAM_ANGLE_DEG", "CAP_AREA_FRACTION"]

#: Largest fold angle (degrees) between two faces along an edge that still
#: counts as tangent continuity (a patch seam). CAD G1 seams of fitted
#: surfaces fold by well under a degree; the bodies meeting at an
#: intersection by tens of degrees.
SEAM_ANGLE_DEG = 4.0

#: A face group closing an end of another joins it when its area is at most
#: this fraction of the other's (a nose cap, a tip cap; not a symmetry plane
#: closing a half fuselage, which is about half the fuselage's area).
CAP_AREA_FRACTION = 0.25

#: Fraction of a surface's parameter range within which an edge's (u, v)
#: count as on an iso-parametric boundary.
_ISO_TOL = 1e-6


# ---------------------------------------------------------------------------
# Measuring the edges on the model's NURBS faces
# ---------------------------------------------------------------------------

def _on_face(face, points, uv_seed, tol):
    """(u, v) of edge points on a model face: the pcurve's where the face
    kept its parameters (B-splines, planes), refined by Newton on the NURBS
    form. Returns (uv, distance)."""
    from .project import project_to_face

    if uv_seed is None or face.surface_type not in ("bspline", "plane"):
        # A converted face has other parameters than its pcurves: seeds from
        # the nearest node of a grid over the face's (u, v) box.
        from scipy.spatial import cKDTree

        u0, u1, v0, v1 = face.uv_bounds
        uu, vv = np.meshgrid(np.linspace(u0, u1, 41), np.linspace(v0, v1, 41), indexing="ij")
        grid = np.c_[uu.ravel(), vv.ravel()]
        _, k = cKDTree(face.evaluate(grid)).query(points)
        uv_seed = grid[k]
    uv, dist = project_to_face(face, points, uv_seed, tol_dist=tol)
    return face.wrap(uv), dist


def _iso_side(face, uv) -> tuple[int, int] | None:
    """The pole row boundary (direction, end) of ``face``'s surface the edge
    lies on, or None (a trimming curve, an interior iso-line, a periodic
    direction: no row of poles holds it)."""
    u0, u1, v0, v1 = face.surface_bounds
    for d, (lo, hi) in enumerate(((u0, u1), (v0, v1))):
        if face.periodic[d]:
            continue
        tol = _ISO_TOL * (hi - lo)
        if np.all(np.abs(uv[:, d] - lo) <= tol):
            return (d, 0)
        if np.all(np.abs(uv[:, d] - hi) <= tol):
            return (d, 1)
    return None


def _off_edge(face, uv, step, every=1):
    """The edge's in-face normal directions in (u, v) and in space, and the
    two points ``step`` (model units) off the edge on either side of it in
    (u, v), for the classifier to tell which side the face is on.

    Returns n2d (m, 2), d (m, 3), probes (2m, 2) at every ``every``-th sample."""
    du = np.gradient(uv, axis=0)
    n2d = np.c_[-du[:, 1], du[:, 0]]
    n2d /= np.maximum(np.linalg.norm(n2d, axis=1, keepdims=True), 1e-300)
    _, su, sv = face.evaluate(uv, 1)
    d = su * n2d[:, :1] + sv * n2d[:, 1:]
    # Far enough for the exact classifier, short of the face's other edges
    # (a blunt trailing edge's base is a few tenths of a millimetre wide).
    eps = (step / np.maximum(np.linalg.norm(d, axis=1), 1e-300))[:, None]
    n2d, d, uv, eps = n2d[::every], d[::every], uv[::every], eps[::every]
    return n2d, d, np.vstack([uv + eps * n2d, uv - eps * n2d])


def _inward(d, inside, tangent):
    """(k, 3) unit directions in the face's tangent plane, normal to the
    edge, pointing into the face (NaN where the face's side cannot be told:
    a sample at a corner of the face). ``inside`` (2k,) is the classifier's
    answer for the probes of :func:`_off_edge`."""
    k = len(d)
    plus, minus = inside[:k], inside[k:]
    sign = np.where(plus & ~minus, 1.0, np.where(minus & ~plus, -1.0, np.nan))
    d = d * sign[:, None]
    d -= np.einsum("ij,ij->i", d, tangent)[:, None] * tangent
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)


def _fold_angle(da, db) -> float:
    """Largest angle (degrees) between ``da`` and ``-db`` over the samples
    where both are known: 0 where the faces continue each other smoothly,
    up to 180 where they fold back onto each other."""
    c = -np.einsum("ij,ij->i", da, db)
    c = c[np.isfinite(c)]
    if not len(c):
        return float("nan")
    return float(np.degrees(np.arccos(np.clip(c.min(), -1.0, 1.0))))


def measure_edges(faces, samples: list[dict], size: float) -> list[dict]:
    """The geometry of each shared edge on the model's NURBS faces.

    Parameters
    ----------
    faces : list of Face
    samples : list of dict
        :func:`cadadapt.cad.topology.edge_samples`.
    size : float
        L, for the tolerances.

    Returns
    -------
    list of dict
        Per edge: ``faces``, ``points``, ``length``, ``uv`` (per side, on the
        NURBS faces), ``sides`` (per side, the pole row boundary or None),
        ``angle_deg`` (the largest fold angle), ``gap`` (how far apart the
        faces are along it, as read).
    """
    per_edge = []
    probes: dict[int, list] = {}
    for s in samples:
        pts = s["points"]
        tangent = np.gradient(pts, axis=0)
        tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-300)
        sides = []
        for face_id, seed in zip(s["faces"], s["uv"]):
            f = faces[face_id]
            fuv, _ = _on_face(f, pts, seed, 1e-15 * size)
            # Every other sample tells the fold angle well enough (the
            # classifier near a long trimming loop is the slow part).
            _, d, probe = _off_edge(f, fuv, min(1e-3 * s["length"], 1e-5 * size), every=2)
            # The probes of all edges of a face go to its classifier at once.
            probes.setdefault(face_id, []).append(probe)
            sides.append((face_id, fuv, d, len(probes[face_id]) - 1))
        per_edge.append((s, tangent, sides))
    inside = {}
    for face_id, chunks in probes.items():
        flat = faces[face_id].contains(np.vstack(chunks), tol=0.0, exact=True)
        inside[face_id] = np.split(flat, np.cumsum([len(c) for c in chunks])[:-1])
    out = []
    for s, tangent, sides in per_edge:
        uv = tuple(fuv for _, fuv, _, _ in sides)
        inward = [_inward(d, inside[f][k], tangent[::2]) for f, _, d, k in sides]
        fa, fb = (faces[f] for f in s["faces"])
        gap = float(np.linalg.norm(fa.evaluate(uv[0]) - fb.evaluate(uv[1]), axis=1).max())
        out.append({"faces": tuple(s["faces"]), "points": s["points"], "length": s["length"], "uv": uv,
                    "sides": tuple(_iso_side(faces[f], fuv) for f, fuv, _, _ in sides),
                    "angle_deg": _fold_angle(*inward), "gap": gap})
    return out


# ---------------------------------------------------------------------------
# The domain's boundary: symmetry planes and far fields
# ---------------------------------------------------------------------------

def _box_union(boxes):
    boxes = np.asarray(boxes)
    return np.array([boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)])


def fixed_faces(faces, bbox, measured, areas) -> dict[int, str]:
    """Faces of the domain's boundary: ``{face: "symmetry" | "farfield"}``.

    A far field encloses everything else: faces whose box is at least half
    the model's, when the rest fits in a box less than half the model's
    size, whose boxes hold the rest's, and that share no edge with it. A symmetry plane (or a wind-tunnel wall) is a flat face lying on a
    side of the model's box, whose faces there cover at least half of that
    side in both directions, which meets a curved face (a box's side meets
    planes only), and which is large beside the bodies it meets
    (at least ``CAP_AREA_FRACTION`` of their area: half a fuselage's cut is
    about half its area, while a flat nose or tail cap, a pipe's end or a
    wing's root closure, also on a side of the box, is a few per cent).
    """
    L = float(np.linalg.norm(bbox[1] - bbox[0])) or 1.0
    diag = np.array([np.linalg.norm(f.bbox[1] - f.bbox[0]) for f in faces])
    out: dict[int, str] = {}
    big = np.flatnonzero(diag >= 0.5 * L)
    rest = np.setdiff1d(np.arange(len(faces)), big)
    if len(big) and len(rest):
        inner = _box_union([faces[i].bbox for i in rest])
        if np.linalg.norm(inner[1] - inner[0]) <= 0.5 * L:
            # Of those, the far field touches no body (a symmetry plane,
            # also big, does; a long wing's own faces do).
            touching = {f for e in measured if set(e["faces"]) & set(rest.tolist()) for f in e["faces"]}
            pad = 1e-6 * L
            out.update({int(i): "farfield" for i in big if i not in touching
                        and np.all(faces[i].bbox[0] <= inner[0] + pad) and np.all(faces[i].bbox[1] >= inner[1] - pad)})
    extent = bbox[1] - bbox[0]
    candidates = []
    for axis in range(3):
        others = [k for k in range(3) if k != axis]
        for end in (0, 1):
            at = bbox[end, axis]
            on = [f.index for f in faces if np.all(np.abs(f.bbox[:, axis] - at) <= 1e-7 * L)]
            if not on:
                continue
            cover = _box_union([faces[i].bbox for i in on])
            if all(cover[1, k] - cover[0, k] >= 0.5 * extent[k] for k in others):
                candidates.append(on)
    flat = {i for on in candidates for i in on}
    for on in candidates:
        met = {f for e in measured for f in e["faces"] if set(e["faces"]) & set(on)} - flat
        met -= {i for i, kind in out.items() if kind == "farfield"}
        touched = sum(areas[i] for i in met)
        # A plane among planes only is a side of a polyhedron (a box), not a
        # cut through a curved body.
        cuts = any(faces[i].surface_type != "plane" for i in met)
        if cuts and sum(areas[i] for i in on) >= CAP_AREA_FRACTION * touched:
            out.update({i: "symmetry" for i in on})
    return out


# ---------------------------------------------------------------------------
# Classification and components
# ---------------------------------------------------------------------------

def classify(faces, measured: list[dict], fixed: dict[int, str]) -> list[tuple[str, str]]:
    """(kind, why) of each measured edge before caps are absorbed (module
    docstring)."""
    out = []
    for e in measured:
        a, b = e["faces"]
        if a in fixed and b in fixed:
            out.append(("boundary", "both faces bound the domain"))
        elif a in fixed or b in fixed:
            out.append(("intersection", f"with the {fixed.get(a) or fixed.get(b)}"))
        elif np.isfinite(e["angle_deg"]) and e["angle_deg"] <= SEAM_ANGLE_DEG:
            out.append(("seam", "tangent"))
        elif all(side is not None for side in e["sides"]):
            out.append(("seam", "iso-parametric on both sides"))
        else:
            out.append(("intersection", "crease, trimmed"))
    return out


class _Groups:
    """Union-find over faces."""

    def __init__(self, n):
        self.parent = list(range(n))

    def find(self, i):
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def join(self, i, j):
        self.parent[self.find(i)] = self.find(j)

    def groups(self, members) -> dict[int, list[int]]:
        out: dict[int, list[int]] = {}
        for i in members:
            out.setdefault(self.find(i), []).append(i)
        return out


def _absorb_caps(faces, measured, kinds, groups: _Groups, movable, areas):
    """Join each small group that closes an end of another to it, in place
    (kinds of the edges between them become seams): the smallest such group
    first, one pass over the edges per join, until none joins."""
    lengths = np.array([e["length"] for e in measured])
    while True:
        parts = groups.groups(movable)
        area = {r: sum(areas[i] for i in m) for r, m in parts.items()}
        total: dict = {}
        ends: dict = {}
        for k, e in enumerate(measured):
            a, b = e["faces"]
            if kinds[k][0] != "intersection" or a not in movable or b not in movable:
                continue
            ra, rb = groups.find(a), groups.find(b)
            if ra == rb:
                continue
            for r, other, side in ((ra, rb, e["sides"][1]), (rb, ra, e["sides"][0])):
                total[r] = total.get(r, 0.0) + lengths[k]
                if side is not None:           # the other group's surface ends here
                    ends.setdefault(r, {})
                    ends[r][other] = ends[r].get(other, 0.0) + lengths[k]
        joins = []
        for r, by in ends.items():
            target = max(by, key=by.get)
            if by[target] >= 0.5 * total[r] and area[r] <= CAP_AREA_FRACTION * area[target]:
                joins.append((area[r], r, target))
        if not joins:
            return
        _, r, target = min(joins)
        for k, e in enumerate(measured):
            if {groups.find(e["faces"][0]), groups.find(e["faces"][1])} == {r, target} and kinds[k][0] == "intersection":
                kinds[k] = ("seam", "closes the end of its component")
        groups.join(r, target)


def components(faces, measured, bbox, areas, names: dict[int, str] | None = None):
    """The components and the classified shared edges.

    Parameters
    ----------
    faces : list of Face
    measured : list of dict
        :func:`measure_edges`.
    bbox : (2, 3) float
        The model's box.
    areas : (F,) float
        Each face's area.
    names : dict of int to str, optional
        The file's name of each face (faces without one left out).

    Returns
    -------
    comps : dict of str to list of int
        In the order of their first face.
    source : str
        ``"topology"`` (no names used), ``"file"`` (the file's names label
        every component and agree with the topology) or ``"topology+file"``.
    edges : list of SharedEdge
    """
    n = len(faces)
    fixed = fixed_faces(faces, bbox, measured, areas) if n > 1 else {}
    kinds = classify(faces, measured, fixed)
    groups = _Groups(n)
    for (kind, _), e in zip(kinds, measured):
        a, b = e["faces"]
        if kind == "seam" or (kind == "boundary" and fixed[a] == fixed[b]):
            groups.join(a, b)
    movable = [i for i in range(n) if i not in fixed]
    _absorb_caps(faces, measured, kinds, groups, set(movable), areas)
    for k, e in enumerate(measured):
        a, b = e["faces"]
        if kinds[k][0] == "intersection" and groups.find(a) == groups.find(b):
            # Joined through other seams (two planes closing a sharp
            # trailing edge): patches of one component, kept watertight.
            kinds[k] = ("seam", "inside one component")
    parts = sorted(groups.groups(range(n)).values(), key=min)
    comps, source = _name(parts, fixed, names or {}, areas)
    edges = [SharedEdge(index=k, faces=e["faces"], kind=kind, why=why, length=float(e["length"]),
                        iso_parametric=(e["sides"][0] is not None, e["sides"][1] is not None),
                        sides=e["sides"], angle_deg=float(e["angle_deg"]), gap=e["gap"],
                        points=e["points"], uv=e["uv"])
             for k, ((kind, why), e) in enumerate(zip(kinds, measured))]
    return comps, source, edges


def _name(parts, fixed, names, areas):
    """Names of the face groups: the file's name covering most of a group's
    area; else ``symmetry``/``farfield`` for the domain's boundary and
    ``body``/``body0``, ``body1``... for the rest. A name two groups would
    share gets a suffix (``_2``...): names never merge groups."""
    comps: dict[str, list[int]] = {}
    used_file = agree = False
    n_bodies = sum(1 for p in parts if p[0] not in fixed and not any(i in names for i in p))
    k_body = 0
    labels = []
    for p in parts:
        weight: dict[str, float] = {}
        for i in p:
            if i in names:
                weight[names[i]] = weight.get(names[i], 0.0) + areas[i]
        if weight:
            label = max(weight, key=weight.get)
            used_file = True
            if len(weight) > 1 or len(weight) and any(i not in names for i in p):
                log.info("faces %s are one component by their seams, though the file names them %s; "
                         "they are named %r (use --component to split them)", p, sorted(weight), label)
        elif p[0] in fixed:
            label = fixed[p[0]]
        else:
            label = "body" if n_bodies == 1 else f"body{k_body}"
            k_body += 1
        labels.append(label)
    for label, p in zip(labels, parts):
        name, k = label, 1
        while name in comps:
            k += 1
            name = f"{label}_{k}"
        comps[name] = sorted(p)
    if used_file:
        by_name: dict[str, set] = {}
        for i, nm in names.items():
            by_name.setdefault(nm, set()).add(i)
        agree = len(names) == sum(len(p) for p in parts) and sorted(map(sorted, by_name.values())) == \
            sorted(map(sorted, parts))
    source = "file" if used_file and agree else "topology+file" if used_file else "topology"
    return comps, source
