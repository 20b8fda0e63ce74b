"""Sizing of ``cadadapt mesh`` (issue 17): per-face default sizes, ``size_on``
/ ``--size-on``, the floor of vertices per face and its warning, the estimate
and the refusal before gmsh runs, the same grid twice."""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.cli import main
from cadadapt.grid.curvature import CURVATURE_ELEMENTS
from cadadapt.grid.mesh import MIN_FACE_VERTICES, mesh_surface, resolve_size_on

from conftest import STEP_MODELS

M6 = "onera-m6-sharp-te.stp"          # the ONERA M6 wing in a far-field sphere (radius 100 chords)
F6 = str(STEP_MODELS / "f6_wingbody_coarse.step")


def per_face(cad, grid) -> np.ndarray:
    """Vertices of each face (a vertex on an edge counts for each of its faces)."""
    a = grid.association.faces
    return np.bincount(a[a >= 0], minlength=cad.n_faces)


@pytest.fixture(scope="module")
def m6_default(cad_model, surface_mesh):
    cad = cad_model(M6)
    return cad, surface_mesh(cad)


def test_m6_defaults_resolve_the_wing_in_its_sphere(m6_default):
    cad, m = m6_default
    wing = cad.components["body"]
    on_wing = np.isin(m.grid.association.cad_face, wing)
    counts = per_face(cad, m.grid)
    print(f"M6 defaults: {m.grid.n_vertices} vertices, {on_wing.mean():.0%} on the wing, "
          f"fewest on a face {counts.min()} (face {counts.argmin()}), estimate {m.stats['estimated_vertices']}")
    assert on_wing.mean() >= 0.40
    assert counts.min() >= MIN_FACE_VERTICES
    assert m.stats["faces_below_min_vertices"] == []
    assert m.stats["vertices_per_face"] == counts.tolist()
    # The estimate made before gmsh ran is the right order of magnitude.
    assert 0.5 <= m.stats["estimated_vertices"] / m.grid.n_vertices <= 2.0
    # Each face at its own scale: the wing's elements far finer than the sphere's.
    h = np.asarray(m.stats["face_sizes"])
    assert h[wing].max() < 0.02 * h[cad.components["farfield"]].min()


def facets(cad, m, faces):
    """Largest angle (degrees) between the normals of two triangles sharing
    an edge inside one of ``faces``, and the largest distance / L of a
    triangle's centroid from its face (a chord's sagitta)."""
    from cadadapt.cad.project import project_to_face
    from cadadapt.grid.carrier import uv_on_face

    p, t, tf = m.grid.points, m.grid.triangles, m.triangle_face
    n = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    e = np.sort(np.vstack([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    owner = np.tile(np.arange(len(t)), 3)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e, owner = e[order], owner[order]
    same = np.flatnonzero((e[1:] == e[:-1]).all(axis=1))
    a, b = owner[same], owner[same + 1]
    inside = (tf[a] == tf[b]) & np.isin(tf[a], faces)
    turn = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", n[a[inside]], n[b[inside]])), 0.0, 1.0)))
    sagitta = 0.0
    for f in faces:
        sel = np.flatnonzero(tf == f)
        uv = np.stack([uv_on_face(m.grid.association.faces, m.grid.association.uv, f, t[sel, k])
                       for k in range(3)], axis=1).mean(axis=1)
        _, d = project_to_face(cad.faces[f], p[t[sel]].mean(axis=1), uv)
        sagitta = max(sagitta, float(d.max()) / cad.size)
    return float(turn.max()), sagitta


def test_m6_curvature_follows_the_leading_edge(cad_model, surface_mesh):
    # The wing's upper and lower faces meet at its leading edge (a CAD
    # edge, radius about 0.01 at the tip): with the default sizes, whose
    # curvature bounds are on (16 elements per 2 pi, 22.5 degrees a
    # triangle), the triangles there turn by at most 30.0 degrees and their
    # chords lie within 2.6e-6 L of the wing; with the bounds off 40.1
    # degrees and 1.3e-5 L.
    cad = cad_model(M6)
    wing = sorted(cad.components["body"], key=lambda f: -np.ptp(np.asarray(cad.faces[f].bbox), axis=0).sum())[:2]
    m = surface_mesh(cad)
    assert m.stats["curvature_elements"] == CURVATURE_ELEMENTS
    turn, sagitta = facets(cad, m, wing)
    print(f"M6 defaults, wing faces {wing}: largest turn {turn:.1f} deg, sagitta {sagitta:.2e} L")
    assert turn <= 35.0
    assert sagitta <= 5e-6
    turn0, sagitta0 = facets(cad, surface_mesh(cad, curvature=0), wing)
    print(f"M6 curvature off: largest turn {turn0:.1f} deg, sagitta {sagitta0:.2e} L")
    assert turn0 > 35.0 and sagitta0 > 5e-6


@pytest.mark.parametrize("name", [
    pytest.param("onera-m6-sharp-te.igs", id="onera-m6-iges", marks=pytest.mark.slow),
    pytest.param("AileM6_with_sharp_TE.stp", id="ailem6"),
])
def test_every_face_gets_the_floor_with_defaults(cad_model, surface_mesh, name):
    # The IGES M6's tip faces 10 and 11 are 5.4 edge tolerances across:
    # at the 5-tolerance spacing bound they got 39 and 36 vertices.
    cad = cad_model(name)
    m = surface_mesh(cad)
    counts = per_face(cad, m.grid)
    print(f"{name} defaults: per face {counts.tolist()}")
    assert counts.min() >= MIN_FACE_VERTICES
    assert m.stats["faces_below_min_vertices"] == []


def test_m6_vertex_count_is_spread_by_area_with_the_floor(cad_model, surface_mesh):
    cad = cad_model(M6)
    m = surface_mesh(cad, 5000, min_face_vertices=MIN_FACE_VERTICES)   # test_invert's count, with the floor
    counts = per_face(cad, m.grid)
    print(f"M6 --vertices 5000: {m.grid.n_vertices} vertices, per face {counts.tolist()}")
    # By area the wing would get nothing (a 1e-4 share); the floor gives every face its vertices.
    assert counts.min() >= MIN_FACE_VERTICES
    assert abs(m.grid.n_vertices - 5000) <= 0.15 * 5000


def test_size_on_takes_names_and_face_lists_alike(cad_model):
    cad = cad_model(F6)
    wing = cad.components["wing"]
    ref = {f: 7.0 for f in wing}
    for key in ("wing", f"{wing[0]}-{wing[-1]}", ",".join(map(str, wing)), tuple(wing)):
        assert resolve_size_on(cad, {key: 7.0}) == ref
    assert resolve_size_on(cad, {"wing": 7.0, "0": 3.0, 1: 9.0}) == {**ref, 0: 3.0}     # the finer wins
    big = [0, 1, 2, 3]                              # the wing's upper and lower surfaces
    a = mesh_surface(cad, size=60.0, size_on={"0-3": 12.0})
    b = mesh_surface(cad, size=60.0, size_on={tuple(big): 12.0})
    assert np.array_equal(a.grid.points, b.grid.points) and np.array_equal(a.grid.triangles, b.grid.triangles)
    plain = mesh_surface(cad, size=60.0)
    # With the bounds at thin faces (the trailing-edge strips next to faces 2, 3) the sizes given are kept ...
    h0, h1 = np.asarray(plain.stats["face_sizes"]), np.asarray(a.stats["face_sizes"])
    assert np.all(h1[big] == 12.0) and np.array_equal(h0[4:], h1[4:])
    # ... but the strips' fine edges, graded into faces 2, 3, hold most of their vertices at H = 60 either
    # way: the density given is compared by H and the floor alone.
    a = mesh_surface(cad, size=60.0, size_on={"0-3": 12.0}, cell_bounds=False)
    plain = mesh_surface(cad, size=60.0, cell_bounds=False)
    # At H = 60 those faces are at their floors (31 to 49): 12 is finer on each, the others are as they were.
    h0, h1 = np.asarray(plain.stats["face_sizes"]), np.asarray(a.stats["face_sizes"])
    assert np.all(h0[big] > 12.0) and np.all(h1[big] == 12.0)
    rest = np.setdiff1d(np.arange(cad.n_faces), big)
    assert np.array_equal(h0[rest], h1[rest])
    n0, n1 = per_face(cad, plain.grid), per_face(cad, a.grid)
    # (31 / 12)^2 = 6.7 times the density inside; the edges, refined either way, hold many of them.
    assert np.all(n1[big] >= 1.5 * n0[big])


def test_size_on_errors_name_the_entry(cad_model):
    cad = cad_model(F6)
    for spec, needle in [({"tail": 1.0}, "'tail' is neither a component"), ({"3,99": 1.0}, "faces [99]"),
                         ({"wing": -1.0}, "positive"), ({"wing": "x"}, "not a number")]:
        with pytest.raises(ca.UserInputError, match=needle.replace("[", r"\[").replace("]", r"\]")):
            ca.mesh(cad, size_on=spec)


def test_cli_size_on_equals_the_api(cad_model, tmp_path, capsys):
    cad = cad_model(F6)
    out = tmp_path / "g.vtu"
    assert main(["mesh", F6, "-o", str(out), "--size", "60", "--size-on", "wing=30", "--size-on", "10=40",
                 "--size-on", "0,1=20"]) == 0
    grid = ca.load_grid(out)
    ref = ca.mesh(cad, size=60.0, size_on={"wing": 30.0, "10": 40.0, "0,1": 20.0})
    assert np.array_equal(np.asarray(grid.points), np.asarray(ref.points))
    assert main(["mesh", F6, "-o", str(tmp_path / "h.vtu"), "--size-on", "wing"]) == 2
    assert "expected NAME=H" in capsys.readouterr().err


def test_cli_curvature_equals_the_api(cad_model, tmp_path, capsys):
    cad = cad_model("hemisph-cyl.stp")
    out = tmp_path / "g.vtu"
    assert main(["mesh", str(cad.path), "-o", str(out), "--curvature", str(CURVATURE_ELEMENTS)]) == 0
    grid = ca.load_grid(out)
    ref = ca.mesh(cad, curvature=CURVATURE_ELEMENTS)
    assert np.array_equal(np.asarray(grid.points), np.asarray(ref.points))
    # The default sizes have it on; off (0) the grid is coarser (9,916
    # vertices for 11,654 measured); a given size has it off unless asked.
    assert np.array_equal(np.asarray(ca.mesh(cad).points), np.asarray(ref.points))
    assert ca.mesh(cad, curvature=0).n_points < ref.n_points
    assert main(["mesh", str(cad.path), "-o", str(tmp_path / "h.vtu"), "--curvature", "-1"]) == 2
    assert "--curvature" in capsys.readouterr().err


def test_faces_left_with_few_vertices_are_named(cad_model, caplog, tmp_path, capsys):
    cad = cad_model(M6)
    # The user's size is taken as given: a wing at half its span is not resolved.
    with caplog.at_level(logging.WARNING, logger="cadadapt"):
        m = mesh_surface(cad, size_on={"body": 0.5})
    counts = per_face(cad, m.grid)
    few = np.flatnonzero(counts < MIN_FACE_VERTICES)
    assert len(few) and m.stats["faces_below_min_vertices"] == few.tolist()
    lines = [r.getMessage() for r in caplog.records if "fewer than" in r.getMessage()]
    assert len(lines) == 1 and f"faces {', '.join(map(str, few))} get fewer than {MIN_FACE_VERTICES}" in lines[0]
    # The command line says it on stderr and still writes the grid.
    capsys.readouterr()
    assert main(["mesh", str(cad.path), "-o", str(tmp_path / "g.vtu"), "--size-on", "body=0.5"]) == 0
    assert f"faces {', '.join(map(str, few))} get fewer than" in capsys.readouterr().err


def test_a_size_too_small_for_the_memory_is_refused_at_once(cad_model, tmp_path, capsys):
    cad = cad_model(M6)
    t0 = time.perf_counter()
    with pytest.raises(ca.UserInputError, match="GB of memory") as err:
        ca.mesh(cad, size_on={"body": 1e-5})
    assert "--size-on" in str(err.value)
    assert main(["mesh", str(cad.path), "-o", str(tmp_path / "g.vtu"), "--size-on", "body=1e-5"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "GB of memory" in lines[0]
    assert list(tmp_path.iterdir()) == []
    print(f"refused in {time.perf_counter() - t0:.2f} s (CAD cached)")


@pytest.mark.parametrize("name,options", [
    pytest.param(F6, {"vertices": 4000, "min_face_vertices": MIN_FACE_VERTICES, "cell_bounds": True}, id="f6-vertices"),
    pytest.param(M6, {}, id="m6-defaults"),
])
def test_the_same_input_gives_the_same_grid(cad_model, surface_mesh, name, options):
    cad = cad_model(name)
    first = surface_mesh(cad, **options)             # the session's grid
    again = mesh_surface(cad, **options)
    for a, b in [(first.grid.points, again.grid.points), (first.grid.triangles, again.grid.triangles),
                 (first.grid.association.faces, again.grid.association.faces),
                 (first.grid.association.uv, again.grid.association.uv), (first.triangle_face, again.triangle_face)]:
        assert a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
