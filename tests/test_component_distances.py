"""The validity check's own measure of a vertex's distance to its component
(:func:`cadadapt.adaptation.associate.component_distances`, through
:class:`cadadapt.adaptation.setup.Setup` and
:func:`cadadapt.adaptation.check.cad_distances`) on real files with
collapsed or nearly collapsed edges: the ONERA M6's wing tip (boundary
curves of 2e-6 L), the hemisphere-cylinder's poles.

What the set-up measures is the input's own deviation, which the check
discounts and bounds the adapted grid by: measured too high, it would let
an adapted grid that far off pass as valid. The ONERA M6 meshed as the
notebook meshes it has edge vertices at the wing tip whose (u, v), once
solved to their faces' common point, lie 2.3e-3 (7.7e-6 L) along the edge
from the vertex, which is 3e-11 L from both faces: that distance stood as
the vertex's own (issue 17).
"""

from __future__ import annotations

import numpy as np
import pytest

from cadadapt.adaptation.associate import component_distances
from cadadapt.adaptation.check import cad_distances
from cadadapt.adaptation.setup import Setup, trim_band
from cadadapt.adaptation.slots import evaluate_slot

#: The ONERA M6 as the notebook's ``mesh_model(cad, 5000)`` meshes it: the far
#: field at L / 20, the wing at its own size (gmsh's cell bounds on).
M6 = "onera-m6-sharp-te.stp"
M6_MESH = {"size": 15.0, "face_sizes": {i: 0.05 for i in range(2, 12)}, "cell_bounds": True}
HEMISPHERE = "hemisph-cyl.stp"
HEMISPHERE_MESH = {"vertices": 3000, "cell_bounds": True}
CASES = [pytest.param(M6, M6_MESH, id="onera-m6"), pytest.param(HEMISPHERE, HEMISPHERE_MESH, id="hemisph-cyl")]


@pytest.fixture(scope="module")
def case(cad_model, surface_mesh):
    """``case(name, mesh)``: (cad, the mesher's grid, its Setup), once per module."""
    built = {}

    def get(name, mesh):
        if name not in built:
            cad = cad_model(name)
            grid = surface_mesh(cad, **mesh).grid
            built[name] = cad, grid, Setup.build(cad, grid)
        return built[name]

    return get


def _own_distance(cad, grid) -> np.ndarray:
    """(N, 3) what the grid itself shows of each vertex's distance to each
    face of the mesher's own association (inf in empty slots): |P - S(u, v)|
    where the trimmed face holds (u, v) (OCCT's classifier); where it does
    not (an edge vertex's (u, v) a hair beyond the face's edge), S(u, v) is
    no point of the face: OCCT's distance to the trimmed face stands, plus
    the face's edge tolerance (OCCT measures to the edges' 3-D curves,
    which the file puts within it of the face's surface at its pcurves:
    1.4e-10 L to OCCT, 4.3e-10 L to the surface, at the M6's trailing-edge
    tip, its edge tolerance 6e-8 L)."""
    a = grid.association
    own = np.full(a.faces.shape, np.inf)
    for slot in range(a.faces.shape[1]):
        idx = np.flatnonzero(a.faces[:, slot] >= 0)
        own[idx, slot] = np.linalg.norm(evaluate_slot(cad, a.faces, a.uv, slot, idx) - grid.points[idx], axis=1)
        for f in np.unique(a.faces[idx, slot]):
            sel = idx[a.faces[idx, slot] == f]
            out = sel[~cad.faces[f].contains(a.uv[sel, slot], tol=0.0, exact=True)]
            own[out, slot] = _occt_distance(cad, grid.points[out], [f]) + cad.pair_tolerance(f, f)
    return own


def _near_collapsed_edges(cad, points, length=1e-5, count=200) -> np.ndarray:
    """Indices of the ``count`` points nearest a face's boundary curve (an
    iso-line at a bound of its (u, v) range) shorter than ``length`` L,
    nearest first."""
    t = np.linspace(0.0, 1.0, 201)
    ends = []
    for f in cad.faces:
        u0, u1, v0, v1 = f.uv_bounds
        for uv in (np.c_[np.full_like(t, u0), v0 + t * (v1 - v0)], np.c_[np.full_like(t, u1), v0 + t * (v1 - v0)],
                   np.c_[u0 + t * (u1 - u0), np.full_like(t, v0)], np.c_[u0 + t * (u1 - u0), np.full_like(t, v1)]):
            x = f.evaluate(uv)
            if np.linalg.norm(np.diff(x, axis=0), axis=1).sum() < length * cad.size:
                ends.append(x[100])
    assert ends, "the file has no collapsed edge: the test would test nothing"
    d = np.linalg.norm(points[:, None, :] - np.asarray(ends)[None, :, :], axis=2).min(axis=1)
    return np.argsort(d, kind="stable")[:count]


def _occt_distance(cad, points, faces) -> np.ndarray:
    """(n,) OCCT's distance (``BRepExtrema_DistShapeShape``) of each point
    to the nearest of the trimmed ``faces``: the reference, independent of
    cadadapt's projection and trimming test."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeVertex
    from OCP.BRepExtrema import BRepExtrema_DistShapeShape
    from OCP.gp import gp_Pnt

    out = np.full(len(points), np.inf)
    for k, p in enumerate(points):
        vertex = BRepBuilderAPI_MakeVertex(gp_Pnt(*map(float, p))).Vertex()
        for f in faces:
            ext = BRepExtrema_DistShapeShape(vertex, cad.faces[f]._occ_face)
            assert ext.IsDone()
            out[k] = min(out[k], ext.Value())
    return out


@pytest.mark.parametrize("name, mesh", CASES)
def test_every_vertex_is_measured_within_its_own_distance(case, name, mesh):
    # The input's deviation the check discounts is no more than what the
    # mesher's own (u, v) show (a point of a trimmed face of the component
    # that far from the vertex), and the fresh measure alone (no (u, v) at
    # all) finds as much: at the collapsed edges too.
    cad, grid, setup = case(name, mesh)
    L = cad.size
    own = _own_distance(cad, grid)
    a = grid.association
    col = {c: k for k, c in enumerate(setup.components)}
    fresh, _, _ = component_distances(cad, grid.points, setup.seed_tree, setup.component_faces, setup.member,
                                      trim_band(cad, setup.tolerances))
    for slot in range(a.faces.shape[1]):
        idx = np.flatnonzero(a.faces[:, slot] >= 0)
        k = np.array([col[setup.face_component[f]] for f in a.faces[idx, slot]])
        bound = own[idx, slot] + 1e-10 * L
        assert setup.member[idx, k].all()
        measured = setup.input_cad_distance[idx, k]
        worst = int(np.argmax(measured - bound))
        assert measured[worst] <= bound[worst], (
            f"vertex {idx[worst]} on faces {a.faces[idx[worst]]}: measured {measured[worst] / L:.2e} L, "
            f"its own (u, v) {own[idx[worst], slot] / L:.2e} L")
        assert np.all(fresh[idx, k] <= bound), name
    # The input's deviation is the mesher's, at most 1e-9 L on these files
    # inside the faces; on their edges as much more as the file leaves its
    # faces apart there (its edge's tolerance: an edge vertex on both
    # untrimmed surfaces is 2.3e-8 L off the trimmed symmetry plane of
    # hemisph-cyl, whose edge tolerance is 3.7e-8 L; OCCT has it so too).
    inside = a.n_faces == 1
    assert np.nanmax(setup.input_cad_distance[inside]) <= 1e-9 * L
    allowed = 1e-9 * L + cad.pair_tolerance(a.faces[:, 0], a.faces[:, 0])
    for slot in range(1, a.faces.shape[1]):
        has = a.faces[:, slot] >= 0
        allowed[has] = np.maximum(allowed[has], 1e-9 * L + cad.pair_tolerance(a.faces[has, 0], a.faces[has, slot]))
    assert np.all(np.nan_to_num(setup.input_cad_distance[~inside], nan=0.0) <= allowed[~inside, None])


def _moved_off(case, name, mesh, d_over_L):
    """Vertices beside the collapsed edges (on edges and corners first, whose
    (u, v) are their faces' common point), moved off by d along their first
    face's normal: (setup, vertices, their component, measured distance and
    face, OCCT's distance to the component's trimmed faces)."""
    cad, grid, setup = case(name, mesh)
    a = setup.grid.association
    near = _near_collapsed_edges(cad, grid.points, count=400)
    rng = np.random.default_rng(17)
    near = np.r_[near[a.n_faces[near] >= 2][:30], rng.permutation(near[a.n_faces[near] < 2])[:30]]
    normals = np.zeros((len(near), 3))
    for f in np.unique(a.faces[near, 0]):
        sel = np.flatnonzero(a.faces[near, 0] == f)
        _, su, sv = cad.faces[f].evaluate(a.uv[near[sel], 0], 1)
        # Where the parametrisation collapses (a pole: Su or Sv vanishing)
        # Su x Sv is round-off: no normal to move along.
        nu, nv = np.linalg.norm(su, axis=1), np.linalg.norm(sv, axis=1)
        ok = np.minimum(nu, nv) > 1e-6 * np.maximum(nu, nv)
        normals[sel[ok]] = cad.faces[f].normal(a.uv[near[sel[ok]], 0])
    keep = normals.any(axis=1)
    near, normals = near[keep], normals[keep]
    assert len(near) >= 20 and (a.n_faces[near] >= 2).sum() >= 5 and (a.n_faces[near] == 1).sum() >= 5
    moved = grid.points.copy()
    moved[near] += d_over_L * cad.size * normals
    dist, face = cad_distances(setup, cad, moved, a.uv)
    k = np.nanargmax(np.where(setup.member[near], dist[near], -np.inf), axis=1)
    reference = np.array([_occt_distance(cad, moved[[i]], setup.component_faces[c])[0] for i, c in zip(near, k)])
    return setup, near, k, dist[near, k], face[near, k], reference


@pytest.mark.parametrize("d_over_L", [1e-8, 1e-6])
@pytest.mark.parametrize("name, mesh", CASES)
def test_a_vertex_moved_off_beside_a_collapsed_edge_is_measured_off(case, name, mesh, d_over_L):
    # The check is not blind at the collapsed edges: vertices inside a face
    # there, moved off by d, are measured as far off as OCCT has them, and
    # that far beyond the input; no vertex (on an edge or a corner either)
    # is measured farther than OCCT has it, nor its excess over the input
    # below zero (it was -7.7e-6 L at the M6's tip edge: the input's measure
    # was the distance to its faces' common point).
    setup, near, k, measured, nearest, reference = _moved_off(case, name, mesh, d_over_L)
    L = setup.cad.size
    d = d_over_L * L
    inside = setup.grid.association.n_faces[near] == 1
    excess = measured - setup.input_cad_distance[near, k]
    assert np.all(reference >= 0.1 * d)
    worst = int(np.argmin(np.where(inside, excess / reference, np.inf)))
    assert excess[worst] >= 0.9 * reference[worst], (
        f"vertex {near[worst]} moved {d_over_L:.0e} L off: measured {measured[worst] / L:.2e} L, "
        f"{excess[worst] / L:.2e} L beyond the input's {setup.input_cad_distance[near[worst], k[worst]] / L:.2e} L "
        f"(OCCT: {reference[worst] / L:.2e} L)")
    # To the file's gaps: where its faces meet only to their tolerance (at
    # the M6's tip corner 6e-10 L apart), the face beside may be that much
    # nearer than OCCT's exact distance.
    assert np.abs(measured - reference)[inside].max() <= 1e-9 * L + 1e-6 * d
    # On an edge OCCT measures to the edge's own curve too, which the file
    # puts within its tolerance of the faces.
    faces = setup.grid.association.faces[near]
    seam = np.zeros(len(near))
    for a in range(3):
        for b in range(a + 1, 3):
            both = (faces[:, a] >= 0) & (faces[:, b] >= 0)
            seam[both] = np.maximum(seam[both], setup.cad.pair_tolerance(faces[both, a], faces[both, b]))
    assert np.all(measured <= reference + 1e-9 * L + 2.0 * seam)
    assert np.all(excess >= -1e-10 * L)


@pytest.mark.parametrize("name, mesh", CASES)
def test_a_vertex_moved_off_a_sharp_edge_is_measured_off(case, name, mesh):
    # Edge and corner vertices too, moved along their first face's normal:
    # their foot on the other face falls on its surface's extension, inside
    # the trim band (2e-5 L); the measure is to that face's boundary, not
    # to the extension (2e-17 L for 1e-8 L at hemisph-cyl's 90-degree edge).
    # Where the file leaves a gap at the edge, OCCT measures to the edge's
    # 3-D curve, up to its tolerance farther than the moved vertex is from
    # the surfaces (1.8e-8 L for a move of 1e-8 L at hemisph-cyl's symmetry
    # edge, tolerance 3.7e-8 L): the measure is at least 0.9 of the nearer.
    setup, near, k, measured, nearest, reference = _moved_off(case, name, mesh, 1e-8)
    excess = measured - setup.input_cad_distance[near, k]
    floor = 0.9 * np.minimum(reference, 1e-8 * setup.cad.size)
    worst = int(np.argmin(excess - floor))
    assert excess[worst] >= floor[worst], (
        f"vertex {near[worst]} on faces {setup.grid.association.faces[near[worst]]}: measured "
        f"{measured[worst] / setup.cad.size:.2e} L, OCCT {reference[worst] / setup.cad.size:.2e} L")


@pytest.mark.parametrize("name, mesh", CASES + [pytest.param("f6_wingbody_coarse.step", None, id="f6",
                                                             marks=pytest.mark.slow)])
def test_the_set_up_measures_other_components_only_where_they_may_be_members(case, nurbs_adapter, cad_model,
                                                                             name, mesh):
    # The set-up measures a component the association does not name only
    # where its samples may come within the membership slack of the vertex
    # (beyond=): membership and every member's distance as when every
    # component is measured for every vertex (the plain form), the
    # distances at most the witness's acceptance (1e-12 L) above it.
    if mesh is None:
        cad = cad_model(name)
        setup = nurbs_adapter(cad).setup
        grid = setup.grid
    else:
        cad, grid, setup = case(name, mesh)
    L = cad.size
    a = grid.association
    every = np.ones(setup.member.shape, dtype=bool)
    plain, _, _ = component_distances(cad, grid.points, setup.seed_tree, setup.component_faces, every,
                                      trim_band(cad, setup.tolerances), witness=(a.faces, a.uv),
                                      tolerances=setup.tolerances)
    nearest = np.min(np.where(np.isfinite(plain), plain, np.inf), axis=1)
    m = setup.member
    assert m.sum(axis=1).max() >= 2, "no vertex on two components: the test would test nothing"
    if mesh is None:
        # At the wing-body's junction the fuselage is measured from wing
        # vertices that are not on it: pairs the set-up skips.
        assert (~m & np.isfinite(plain)).sum() > 100, "no component measured off its vertices: nothing to skip"
    diff = setup.input_cad_distance[m] - plain[m]
    assert np.all(diff >= 0.0) and np.all(diff <= 1e-12 * L)
    assert np.all(np.isnan(setup.input_cad_distance[~m]))
    # The members are the plain form's, to the slack of membership.
    slack = 2.0 * cad.edge_tolerance + 2.0 * setup.tolerances.absolute("association", L) + 1e-9 * L
    assert np.all(plain[m] <= nearest[np.nonzero(m)[0]] + slack)
    named = np.zeros_like(m)
    comp = {c: k for k, c in enumerate(setup.components)}
    for slot in range(a.faces.shape[1]):
        has = np.flatnonzero(a.faces[:, slot] >= 0)
        named[has, [comp[setup.face_component[f]] for f in a.faces[has, slot]]] = True
    tight = np.isfinite(plain) & (plain <= nearest[:, None] + 1e-9 * L)
    assert np.all(m[tight]) and np.all(m[named])


def test_unchanged_vertices_keep_the_input_distance_a_fresh_measure_cannot_exceed(cad_model, nurbs_adapter):
    # The check keeps the input's distance for a vertex the adaptation left
    # bit for bit as it was, on faces the deformation left as read: the
    # premise is that a fresh measure there is never above the input's.
    # Measured afresh without any witness (no (u, v) at all), on the bundled
    # wing-body under the paper's bump (the wing's upper root face moves).
    from cadadapt.demo import paper_bump

    cad = cad_model("f6_wingbody_coarse.step")
    ad = nurbs_adapter(cad, 4000)
    setup = ad.setup
    L = cad.size
    res = ad.adapt(paper_bump(cad)[0])
    assert res.report.valid
    pts, a = res.surface.points, res.surface.association
    g0 = setup.grid
    kept = np.array([res.cad.faces[f] is cad.faces[f] for f in range(cad.n_faces)] + [True])
    same = ((pts == g0.points).all(axis=1) & (a.faces == g0.association.faces).all(axis=1)
            & ((a.uv == g0.association.uv) | np.isnan(a.uv) & np.isnan(g0.association.uv)).all(axis=(1, 2))
            & kept[a.faces].all(axis=1))
    same[setup.junction.vertices] = False
    assert 0.3 * len(pts) < same.sum() < len(pts)
    dist, _ = cad_distances(setup, res.cad, pts, a.uv, faces=a.faces)
    fresh, _ = cad_distances(setup, res.cad, pts)
    m = setup.member & same[:, None]
    kept_foot = same & np.all(~setup.member | kept[setup.input_foot[0]], axis=1)
    m &= kept_foot[:, None]
    assert m.sum() > 0.3 * len(pts)
    assert np.array_equal(dist[m], setup.input_cad_distance[m])
    assert np.all(fresh[m] <= dist[m] + 1e-12 * L)
    # The rest is measured: the moved vertices are not all at the input's distance.
    moved = setup.member & ~same[:, None]
    assert not np.array_equal(dist[moved], setup.input_cad_distance[moved])


def test_the_check_counts_inverted_cells_among_the_moved_as_a_full_count(cad_model, nurbs_adapter):
    # The check measures the orientation of the triangles the adaptation
    # touched only (the others keep the input's sign): shaking the moved
    # vertices hard, its count of inverted cells is the full count's.
    from cadadapt.adaptation.check import check_surface
    from cadadapt.demo import paper_bump
    from cadadapt.grid.cells import normal_signs

    cad = cad_model("f6_wingbody_coarse.step")
    ad = nurbs_adapter(cad, 4000)
    setup = ad.setup
    res = ad.adapt(paper_bump(cad)[0])
    a = res.surface.association
    moved = np.flatnonzero(~(res.surface.points == setup.grid.points).all(axis=1))
    assert 0 < len(moved) < 0.7 * setup.n_vertices
    tri = setup.grid.triangles
    edge = np.median(np.linalg.norm(setup.grid.points[tri[:, 0]] - setup.grid.points[tri[:, 1]], axis=1))
    rng = np.random.default_rng(5)
    pts = res.surface.points.copy()
    pts[moved] += rng.normal(scale=edge, size=(len(moved), 3))
    got = check_surface(setup, res.cad, pts, a.uv, {"max_residual": 0.0}, np.zeros(0, dtype=int),
                        setup.junction.vertices, faces=a.faces)
    full = int(np.sum(normal_signs(res.cad, pts, tri, a.faces, a.uv) * setup.orientation < 0))
    assert full > 20
    assert got.n_inverted == full
