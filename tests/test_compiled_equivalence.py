"""The compiled and shortcut paths of issue 19 give what the plain forms they
replace give (random data, fixed seeds)."""

from __future__ import annotations

from itertools import product

import numpy as np
import pytest
from matplotlib.path import Path as MplPath
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from cadadapt.adaptation import volume as V
from cadadapt.adaptation._rbf_kernels import evaluate_sum, kernel_matrix
from cadadapt.adaptation.check import _inside
from cadadapt.adaptation.rbf import KERNELS
from cadadapt.grid import cells as C


@pytest.mark.parametrize("kernel", list(KERNELS))
@pytest.mark.parametrize("k", [1, 3, 4])
def test_kernel_sum_equals_the_dense_product(kernel, k):
    rng = np.random.default_rng(k)
    x, c = rng.random((700, 3)) * 50, rng.random((300, 3)) * 50
    w = rng.standard_normal((300, k))
    dense = KERNELS[kernel](cdist(x, c), 20.0) @ w
    assert np.abs(evaluate_sum(x, c, w, kernel, 20.0) - dense).max() <= 1e-12 * np.abs(dense).max()
    phi = KERNELS[kernel](cdist(x, c), 20.0)
    assert np.abs(kernel_matrix(x, c, kernel, 20.0) - phi).max() <= 1e-13 * np.abs(phi).max()


def test_inside_equals_the_unfiltered_crossing_test():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    loop = np.c_[5.9 + 0.8 * np.cos(t) * (1 + 0.3 * np.sin(3 * t)), 0.5 + 0.3 * np.sin(t)]
    uv = np.c_[rng.random(5000) * 2 * np.pi, rng.random(5000)]
    for period in ((None, None), (2 * np.pi, None)):
        shifts = [[0.0] if not per else [-per, 0.0, per] for per in period]
        plain = np.zeros(len(uv), dtype=bool)
        for du, dv in product(*shifts):
            plain |= MplPath(loop).contains_points(uv + [du, dv])
        assert np.array_equal(_inside(loop, uv, period), plain)
        assert plain.any()


def test_first_of_rows_equals_unique_rows():
    rng = np.random.default_rng(4)
    key = rng.integers(-7, 7, (3000, 4))
    assert np.array_equal(V._first_of_rows(key), np.unique(key, axis=0, return_index=True)[1])


def test_single_faces_equal_the_counts_of_unique_keys():
    rng = np.random.default_rng(5)
    tets = np.array([rng.choice(5000, 4, replace=False) for _ in range(4000)], dtype=np.int64)
    tets = np.r_[tets, tets[:300, ::-1], tets[:50]]          # faces used twice and three times
    s = V._sort4(*tets.T)
    tet_keys = [(a << 42) | (b << 21) | c for a, b, c in
                ((s[0], s[1], s[2]), (s[0], s[1], s[3]), (s[0], s[2], s[3]), (s[1], s[2], s[3]))]
    tri = np.sort(np.array([rng.choice(5000, 3, replace=False) for _ in range(2000)]), axis=1)
    extra = np.r_[(tri[:, 0] << 42) | (tri[:, 1] << 21) | tri[:, 2], tet_keys[3][1000:1200]]
    keys, counts = np.unique(np.concatenate(tet_keys + [extra]), return_counts=True)
    single, n_multi = V._single_faces(tets, extra, 5000)
    assert np.array_equal(single, keys[counts == 1])
    assert n_multi == np.count_nonzero(counts > 2) > 0
    assert np.array_equal(V._single_faces(tets[:0], extra, 5000)[0], np.unique(extra))


def test_level_distance_gives_the_exact_levels():
    rng = np.random.default_rng(6)
    wall = rng.standard_normal((4000, 3))
    wall /= np.linalg.norm(wall, axis=1)[:, None]                    # a sphere's surface
    x = rng.standard_normal((3000, 3)) * rng.random((3000, 1)) * 30
    tree = cKDTree(wall)
    h0 = float(np.median(tree.query(wall, k=2)[0][:, 1]))
    exact = tree.query(x)[0]

    def level(d):
        return np.floor(np.log2(np.maximum(d, h0) / h0))

    assert np.array_equal(level(V._level_distance(wall, tree, x, h0)), level(exact))


def test_edges_equal_unique_rows():
    rng = np.random.default_rng(7)
    tri = np.array([rng.choice(300, 3, replace=False) for _ in range(800)])
    cells = np.c_[tri, np.full(len(tri), -1)]
    e = np.sort(np.r_[tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], axis=1)
    assert np.array_equal(C.edges(np.full(len(tri), C.TRIANGLE), cells), np.unique(e, axis=0))


def test_triangle_quality_equals_vtk():
    rng = np.random.default_rng(8)
    pts = rng.random((400, 3))
    pts[:10] = pts[10:20]                                 # coincident points: zero-length edges
    pts[20:30] = 0.5 * (pts[30:40] + pts[40:50])          # midpoints: collinear (flat) triangles
    tri = np.array([rng.choice(400, 3, replace=False) for _ in range(3000)])
    tri[:10] = np.c_[np.arange(10), np.arange(10, 20), np.arange(50, 60)]
    tri[10:20] = np.c_[np.arange(20, 30), np.arange(30, 40), np.arange(40, 50)]
    cells = np.c_[tri, np.full(len(tri), -1)]
    types = np.full(len(tri), C.TRIANGLE)
    vtk = C.cell_measures(C.to_unstructured(pts, types, cells), ("min_angle", "scaled_jacobian"))
    from cadadapt.grid._kernels import triangle_quality

    ma, sj = triangle_quality(pts, tri.astype(np.int64))
    assert np.array_equal(ma, vtk["min_angle"])
    assert np.abs(sj - vtk["scaled_jacobian"]).max() <= 1e-14
    assert ma[:10].max() == 0.0 and sj[10:20].max() <= 1e-12
    # Mixed with quads: the quads through VTK, the triangles compiled.
    quads = np.c_[tri[:500], rng.choice(400, 500)]
    mixed_cells = np.r_[cells, quads]
    mixed_types = np.r_[types, np.full(500, C.QUAD)]
    q = C.quality(pts, mixed_types, mixed_cells)
    ref = C.cell_measures(C.to_unstructured(pts, mixed_types, mixed_cells), ("min_angle", "scaled_jacobian"))
    assert q["min_angle_deg"] == ref["min_angle"].min()
    assert q["p01_min_angle_deg"] == np.percentile(ref["min_angle"], 1)
    assert abs(q["mean_min_angle_deg"] - ref["min_angle"].mean()) <= 1e-12
    assert abs(q["min_scaled_jacobian"] - ref["scaled_jacobian"].min()) <= 1e-14


def _normal_signs_plain(cad, points, triangles, faces, uv, triangle_face=None):
    """Triangle by triangle, what :func:`cells.normal_signs` documents."""
    from cadadapt.grid.carrier import uv_on_face

    out = np.ones(len(triangles))
    for t, tri in enumerate(triangles):
        p = points[tri]
        n = np.cross(p[1] - p[0], p[2] - p[0])
        longest = max(np.linalg.norm(p[a] - p[b]) for a, b in ((0, 1), (1, 2), (2, 0)))
        if np.linalg.norm(n) <= 1e-12 * cad.size * longest:
            continue
        if triangle_face is None:
            cand = sorted(set(faces[tri[0]][faces[tri[0]] >= 0]) & set(faces[tri[1]]) & set(faces[tri[2]]))
        else:
            cand = [triangle_face[t]]
        for f in cand:
            face = cad.faces[int(f)]
            cuv = uv_on_face(faces, uv, int(f), tri)
            known = np.isfinite(cuv[:, 0])
            if not known.any():
                continue
            cuv[known] = face.wrap(cuv[known])
            centre = np.nanmean(C.unwrap_corners(cuv[None], face.period)[0], axis=0)
            s = np.sign(n @ face.normal(centre[None])[0])
            out[t] = 1.0 if s == 0 else s
            break
    return out


def test_normal_signs_equal_the_plain_loop(cad_model, surface_mesh):
    cad = cad_model("f6_wingbody_coarse.step")
    m = surface_mesh(cad)
    g = m.grid
    a = g.association
    rng = np.random.default_rng(9)
    # Points moved so that some triangles turn over, and the mesher's own
    # triangle faces (a corner may not carry its triangle's face).
    pts = g.points + rng.normal(scale=0.3 * np.median(np.linalg.norm(
        g.points[g.triangles[:, 0]] - g.points[g.triangles[:, 1]], axis=1)), size=g.points.shape)
    sel = rng.choice(len(g.triangles), 3000, replace=False)
    tris = g.triangles[sel]
    for p, tf in ((g.points, None), (pts, None), (pts, m.triangle_face[sel] if len(m.triangle_face) == len(g.triangles)
                                                  else None)):
        got = C.normal_signs(cad, p, tris, a.faces, a.uv, triangle_face=tf)
        assert np.array_equal(got, _normal_signs_plain(cad, p, tris, a.faces, a.uv, triangle_face=tf))
    assert (C.normal_signs(cad, pts, tris, a.faces, a.uv) < 0).any()


def test_groups_equal_a_pass_per_unique_value():
    from cadadapt.adaptation.slots import groups

    rng = np.random.default_rng(10)
    values = rng.integers(0, 40, 5000)
    got = groups(values)
    assert [f for f, _ in got] == np.unique(values).tolist()
    for f, idx in got:
        assert np.array_equal(idx, np.flatnonzero(values == f))
    assert groups(np.zeros(0, dtype=int)) == []


def test_normal_signs_with_known_normals_equal_the_fresh_ones(cad_model, surface_mesh):
    # The check's reuse of the set-up's CAD normals: the same inputs give
    # the same signs; and the known normals are the ones used (negated, the
    # known triangles' signs turn over, no other's).
    cad = cad_model("f6_wingbody_coarse.step")
    g = surface_mesh(cad).grid
    a = g.association
    rng = np.random.default_rng(11)
    pts = g.points + rng.normal(scale=0.3 * np.median(np.linalg.norm(
        g.points[g.triangles[:, 0]] - g.points[g.triangles[:, 1]], axis=1)), size=g.points.shape)
    fresh, normals, face_of = C.normal_signs(cad, pts, g.triangles, a.faces, a.uv, return_normals=True)
    assert np.array_equal(fresh, C.normal_signs(cad, pts, g.triangles, a.faces, a.uv))
    mask = rng.random(len(g.triangles)) < 0.6
    assert np.array_equal(C.normal_signs(cad, pts, g.triangles, a.faces, a.uv, known=(mask, normals, face_of)), fresh)
    flipped = C.normal_signs(cad, pts, g.triangles, a.faces, a.uv, known=(mask, -normals, face_of))
    tilted = mask & (np.einsum("ij,ij->i", np.cross(pts[g.triangles[:, 1]] - pts[g.triangles[:, 0]],
                                                      pts[g.triangles[:, 2]] - pts[g.triangles[:, 0]]), normals) != 0)
    assert tilted.sum() > 100
    assert np.array_equal(flipped[tilted], -fresh[tilted]) and np.array_equal(flipped[~mask], fresh[~mask])


def _self_crossing_pairs(loop):
    """The NumPy form the compiled test replaced: every pair of segments."""
    a, b, k = loop, np.roll(loop, -1, axis=0), len(loop)
    if k < 4:
        return False
    i, j = np.triu_indices(k, 2)
    keep = ~((i == 0) & (j == k - 1))
    i, j = i[keep], j[keep]

    def orient(p, q, r):
        return np.sign((q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0]))

    d1, d2 = orient(a[i], b[i], a[j]), orient(a[i], b[i], b[j])
    d3, d4 = orient(a[j], b[j], a[i]), orient(a[j], b[j], b[i])
    return bool(np.any((d1 * d2 < 0) & (d3 * d4 < 0)))


def test_self_crossing_equals_every_pair_of_segments():
    from cadadapt.adaptation.check import _self_crossing

    rng = np.random.default_rng(12)
    answers = []
    for trial in range(600):
        k = int(rng.integers(3, 40))
        t = np.sort(rng.uniform(0.0, 2.0 * np.pi, k))
        r = 1.0 + rng.uniform(-0.9, 0.9, k) * rng.uniform(0.0, 1.0)
        loop = np.c_[r * np.cos(t), r * np.sin(t)] if trial % 3 else rng.standard_normal((k, 2))
        if trial % 5 == 0:
            loop = np.round(loop, 1)                     # collinear and touching segments
        answers.append(_self_crossing(loop))
        assert answers[-1] == _self_crossing_pairs(loop)
    assert 50 < sum(answers) < 550
