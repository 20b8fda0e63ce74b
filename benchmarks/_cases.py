"""The NURBS issue's three F6 acceptance cases, shared by the benchmarks."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cadadapt.adaptation.deform import parse_deformations
from cadadapt.demo import paper_bump


def meshed_grid(cad, cad_path: Path, vertices: int, cache: Path | None = None):
    """The F6 grid of about ``vertices`` vertices (a SurfaceGrid), meshed
    by :func:`cadadapt.grid.mesh.mesh_surface`; with ``cache`` a folder, read
    from ``cache/<cad stem>_<vertices>.vtu`` when there (associated), else
    meshed and written there (meshing a 220k grid takes ~25 min under load)."""
    from cadadapt.grid.carrier import SurfaceGrid
    from cadadapt.grid.io import load_grid, save_grid
    from cadadapt.grid.mesh import mesh_surface

    path = None if cache is None else Path(cache) / f"{Path(cad_path).stem}_{vertices}.vtu"
    if path is not None and path.exists():
        return SurfaceGrid.from_pyvista(load_grid(path))
    grid = mesh_surface(cad, vertices=vertices).grid
    if path is not None:
        save_grid(grid.to_pyvista(), path)
    return grid


def f6_cases(cad) -> dict:
    """{name: deformations}: the paper's bump, 5 % root chord aft, 2 degrees
    about the root quarter chord."""
    bump, amp = paper_bump(cad)
    le, te = cad.faces[0].evaluate([[0.0, cad.faces[0].uv_bounds[2]], [1.0, cad.faces[0].uv_bounds[2]]])
    chord = float(np.linalg.norm(te - le))
    return {
        f"bump a = {amp:.2f} mm": bump,
        f"translate {0.05 * chord:.2f} mm aft": parse_deformations({"deform": [
            {"kind": "translate", "component": "wing", "vector": [0.05 * chord, 0, 0]}]}),
        "rotate 2 deg (root c/4)": parse_deformations({"deform": [
            {"kind": "rotate", "component": "wing", "axis": [0, 1, 0], "angle_deg": 2.0,
             "center": (le + 0.25 * (te - le)).tolist()}]}),
    }


def root_section(cad, face: int = 0):
    """(le, te, chord) of the wing's root section on ``face`` (at its
    trimmed v-start, where it meets the fuselage)."""
    f = cad.faces[face]
    le, te = f.evaluate([[0.0, f.uv_bounds[2]], [1.0, f.uv_bounds[2]]])
    return le, te, float(np.linalg.norm(te - le))


def envelope_cases(cad, rng, n_per_kind: int, scale: float = 1.0) -> list:
    """Seeded random deformations of issue 12's envelope on the bundled
    wing-body: (kind, magnitude, deformations).

    * translate: the wing by up to ``scale`` x 10 % of the root chord, in a
      random direction;
    * rotate: the wing by up to 5 degrees x ``scale`` about a random axis
      through the root quarter chord;
    * bump: a root bump (eq. 18, sine profile, tapered to be largest at the
      root) of up to 10 % of the root chord on the upper or lower inboard
      face, up or down;
    * ffd: a 3 x 3 x 3 lattice around the inboard wing whose middle column
      (and the root layer) moves by up to 5 % of the chord.
    """
    le, te, chord = root_section(cad)
    c4 = le + 0.25 * (te - le)
    out = []

    def unit():
        v = rng.normal(size=3)
        return v / np.linalg.norm(v)

    for _ in range(n_per_kind):
        m = rng.uniform(0.2, 1.0) * scale
        out.append(("translate", m * 0.10 * chord, parse_deformations({"deform": [
            {"kind": "translate", "component": "wing", "vector": (m * 0.10 * chord * unit()).tolist()}]})))
    for _ in range(n_per_kind):
        m = rng.uniform(0.2, 1.0) * scale
        out.append(("rotate", m * 5.0, parse_deformations({"deform": [
            {"kind": "rotate", "component": "wing", "axis": unit().tolist(), "angle_deg": m * 5.0,
             "center": c4.tolist()}]})))
    for _ in range(n_per_kind):
        m = rng.uniform(0.2, 1.0) * scale
        face = int(rng.choice([0, 1]))
        out.append(("bump", m * 0.10 * chord, parse_deformations({"deform": [
            {"kind": "bump", "faces": [face], "amplitude": m * 0.10 * chord,
             "direction": [0.0, 0.0, float(rng.choice([-1.0, 1.0]))], "chord_axis": [1, 0, 0],
             "profile": "sine", "taper_axis": [0, 1, 0]}]})))
    lo = np.array([le[0] - 0.3 * chord, 0.0, le[2] - 0.5 * chord])
    hi = np.array([te[0] + 0.3 * chord, le[1] + 1.5 * chord, le[2] + 0.5 * chord])
    for _ in range(n_per_kind):
        m = rng.uniform(0.2, 1.0) * scale
        disp = np.zeros((3, 3, 3, 3))
        for j in (0, 1):
            v = unit()
            disp[1, j, 1] = v
        disp *= m * 0.05 * chord
        out.append(("ffd", m * 0.05 * chord, parse_deformations({"deform": [
            {"kind": "ffd", "component": "wing", "box": [lo.tolist(), hi.tolist()], "shape": [3, 3, 3],
             "displacements": disp.tolist()}]})))
    return out


def _point_triangle(p, a, b, c):
    """Closest points on triangles (a, b, c) to points p, all (n, 3) (Ericson's
    region test), and whether the closest point is inside the triangle."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    inside = (va >= 0) & (vb >= 0) & (vc >= 0) & (denom > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(inside, vb / denom, 0.0)
        w = np.where(inside, vc / denom, 0.0)
    q = a + v[:, None] * ab + w[:, None] * ac
    # Outside the triangle: the nearest of the three edges.
    best = np.where(inside, np.linalg.norm(p - q, axis=1), np.inf)
    for s, e in ((a, b), (b, c), (c, a)):
        t = np.clip(np.einsum("ij,ij->i", p - s, e - s) / np.maximum(np.einsum("ij,ij->i", e - s, e - s), 1e-300),
                    0.0, 1.0)
        r = s + t[:, None] * (e - s)
        d = np.linalg.norm(p - r, axis=1)
        take = ~inside & (d < best)
        q[take], best[take] = r[take], d[take]
    return q, inside


def _occt_witness(face, uv, points):
    """|OCCT's D0 at (u, v) - point|: (u, v) as a witness that the point is on
    the surface, checked by OCCT's own evaluator."""
    return np.linalg.norm(face.evaluate_occt(uv) - points, axis=1)


def _behind_moved(p, tri_m, sign, fixed_v, depth):
    """(bool (n,), distance (n,)): the vertices ``fixed_v`` of points ``p``
    behind the nearest cell of ``tri_m`` (oriented by ``sign``) by more
    than ``depth``, their foot inside that cell (a sign taken at a cell's
    edge or corner says nothing)."""
    from scipy.spatial import cKDTree

    cent = p[tri_m].mean(axis=1)
    near = cKDTree(cent).query(p[fixed_v], k=min(8, len(tri_m)))[1].reshape(len(fixed_v), -1)
    nrm = np.cross(p[tri_m[:, 1]] - p[tri_m[:, 0]], p[tri_m[:, 2]] - p[tri_m[:, 0]])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    best_d = np.full(len(fixed_v), np.inf)
    best_s = np.zeros(len(fixed_v))
    best_in = np.zeros(len(fixed_v), dtype=bool)
    for k in range(near.shape[1]):
        t = tri_m[near[:, k]]
        q, in_tri = _point_triangle(p[fixed_v], p[t[:, 0]], p[t[:, 1]], p[t[:, 2]])
        d = np.linalg.norm(p[fixed_v] - q, axis=1)
        s = np.einsum("ij,ij->i", p[fixed_v] - q, nrm[near[:, k]]) * sign[near[:, k]]
        take = d < best_d
        best_d[take], best_s[take], best_in[take] = d[take], s[take], in_tri[take]
    return best_in & (best_s < -depth), best_d


def independent_check(cad, res, *, sample: int | None = 600, depth: float = 1e-6) -> list:
    """What is wrong with an adaptation reported valid, checked without the
    report's own code: [] when nothing.

    * every vertex lies on each of its deformed faces (OCCT's
      GeomAPI_ProjectPointOnSurf onto the deformed surfaces) no farther than
      it lay on the undeformed ones, plus 1e-10 L (corners: all three faces),
      or plus the file's tolerance of the edge between its faces where
      larger, for a vertex on two or three faces of one component (the
      input's own accuracy: the largest OCCT tolerance of the edges the
      file's topology gives between those faces, read from the CAD, not
      from the result);
    * no cell's normal reverses against its undeformed normal;
    * no vertex of a fixed component lies inside the moved component (deeper
      than ``depth`` x L behind the nearest cell of the adapted moved grid)
      that was not found so in the input by the same test.
    """
    L = cad.size
    grid0, grid1 = res.before, res.surface
    faces = grid1.association.faces
    uv = grid1.association.uv
    idx = np.arange(grid1.n_vertices)
    if sample is not None and sample < len(idx):
        j = set(res.adapter.setup.junction.vertices.tolist())
        rng = np.random.default_rng(0)
        idx = np.unique(np.r_[sorted(j), rng.choice(len(idx), sample, replace=False)]).astype(int)
    problems = []
    allow = np.full(len(faces), 1e-10 * L)
    comp = np.array([f.component for f in cad.faces] + [None], dtype=object)
    c = comp[np.where(faces >= 0, faces, cad.n_faces)]
    seam = ((faces >= 0).sum(axis=1) >= 2) & np.all((faces < 0) | (c == c[:, :1]), axis=1)
    for a in range(faces.shape[1]):
        for b in range(a + 1, faces.shape[1]):
            on = np.flatnonzero(seam & (faces[:, a] >= 0) & (faces[:, b] >= 0))
            allow[on] = np.maximum(allow[on], cad.pair_tolerance(faces[on, a], faces[on, b]))
    for slot in range(faces.shape[1]):
        for f in np.unique(faces[idx, slot]):
            if f < 0:
                continue
            sel = idx[faces[idx, slot] == f]
            # OCCT's projector, or OCCT's own evaluation at the vertex's
            # (u, v) as a witness (the projector is imprecise at a surface's
            # border, where corners and edges lie): the nearer of the two.
            d1 = np.fmin(res.cad.faces[f].project_occt(grid1.points[sel])[0],
                         _occt_witness(res.cad.faces[f], uv[sel, slot], grid1.points[sel]))
            d0 = np.fmin(cad.faces[f].project_occt(grid0.points[sel])[0],
                         _occt_witness(cad.faces[f], grid0.association.uv[sel, slot], grid0.points[sel]))
            bad = d1 > d0 + allow[sel]
            if bad.any():
                k = int(np.argmax(d1 - d0 - allow[sel]))
                problems.append(f"vertex {sel[k]} is {d1[k] / L:.1e} L off deformed face {f} "
                                f"(input {d0[k] / L:.1e} L; OCCT)")
    tri = grid1.triangles
    n0 = np.cross(grid0.points[tri[:, 1]] - grid0.points[tri[:, 0]], grid0.points[tri[:, 2]] - grid0.points[tri[:, 0]])
    n1 = np.cross(grid1.points[tri[:, 1]] - grid1.points[tri[:, 0]], grid1.points[tri[:, 2]] - grid1.points[tri[:, 0]])
    flipped = np.einsum("ij,ij->i", n0, n1) <= 0
    if flipped.any():
        problems.append(f"{int(flipped.sum())} cells reversed (first: triangle {int(np.flatnonzero(flipped)[0])})")
    moved = set(res.report["moved_components"])
    comp = np.array([f.component for f in cad.faces], dtype=object)
    on_moved = np.isin(comp[np.maximum(faces, 0)], list(moved)) & (faces >= 0)
    moved_v = on_moved.any(axis=1)
    fixed_v = np.flatnonzero((faces[:, 0] >= 0) & ~moved_v)
    tri_m = tri[moved_v[tri].all(axis=1)]
    if len(tri_m) and len(fixed_v):
        # Orientation of the moved grid's cells as the CAD has it (outward).
        sign = res.adapter.setup.orientation[np.flatnonzero(moved_v[tri].all(axis=1))]
        inside, deep = _behind_moved(grid1.points, tri_m, sign, fixed_v, depth * L)
        # Only a vertex this test did not already find inside in the input:
        # where the CAD's faces are not oriented outward from the moved
        # component (ONERA M6's IGES: 72 symmetry-plane vertices "inside"
        # the wing with nothing deformed), the sign says nothing.
        was, _ = _behind_moved(grid0.points, tri_m, sign, fixed_v, depth * L)
        inside &= ~was
        if inside.any():
            problems.append(f"{int(inside.sum())} fixed vertices inside the moved component (up to "
                            f"{deep[inside].max() / L:.1e} L deep)")
    return problems
