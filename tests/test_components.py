"""Components, seams and intersections from the CAD's own topology, and
deformations that keep seams closed edge by edge and say what they realised.

Real files (the bundled wing-body without its names, the ONERA M6 of
../shared/cad) and small models made here with cadquery: a wing fused into a
fuselage as one solid, a wing whose upper and lower faces share both the
leading and the trailing edge, a two-face body whose seam is iso-parametric on
neither side.
"""

from __future__ import annotations

import json
import logging
import re

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.adaptation.deform import deform_cad, parse_deformations
from cadadapt.cli import main
from conftest import STEP_MODELS

F6 = "f6_wingbody_coarse"
ONERA = ("onera-m6-sharp-te.stp", "onera-m6-sharp-te.igs")
ONERA_MESH = {"size": 25.0, "face_sizes": {i: 0.03 for i in range(2, 12)}}


def partition(cad) -> set:
    return {frozenset(v) for v in cad.components.values()}


def bump(faces, amplitude, profile="sine", **extra):
    return parse_deformations({"deform": [{"kind": "bump", "faces": list(faces), "amplitude": amplitude,
                                           "direction": [0, 0, 1], "chord_axis": [1, 0, 0], "profile": profile,
                                           **extra}]})


def seam_opening(dcad) -> float:
    """Largest distance between the two faces along any seam of a deformed
    model, at the edges' samples, beyond what the file had (model units)."""
    worst = 0.0
    for e in dcad.shared_edges:
        if e.kind == "seam":
            d = np.linalg.norm(dcad.faces[e.faces[0]].evaluate(e.uv[0]) - dcad.faces[e.faces[1]].evaluate(e.uv[1]),
                               axis=1).max()
            worst = max(worst, d - e.gap)
    return worst


# ---------------------------------------------------------------------------
# Files made here
# ---------------------------------------------------------------------------

def _strip_names(tmp_path, relabel):
    """The bundled coarse wing-body with its component names replaced by
    ``relabel(name, k)`` (k counts the faces), as STEP and IGES."""
    step = (STEP_MODELS / f"{F6}.step").read_text()
    count = iter(range(10 ** 6))
    step = re.sub(r"ADVANCED_FACE\('(\w*)'", lambda m: f"ADVANCED_FACE('{relabel(m.group(1), next(count))}'", step)
    out = []
    count = iter(range(10 ** 6))
    for ln in (STEP_MODELS / f"{F6}.igs").read_text().splitlines(keepends=True):
        if len(ln) >= 73 and ln[72] == "D" and ln[56:64].strip() in ("wing", "fuselage", "symmetry"):
            ln = ln[:56] + f"{relabel(ln[56:64].strip(), next(count)):<8}"[:8] + ln[64:]
        out.append(ln)
    paths = tmp_path / "model.step", tmp_path / "model.igs"
    paths[0].write_text(step)
    paths[1].write_text("".join(out))
    return paths


def _naca_wire(wp, chord, thickness, x0, z0):
    """A closed section in ``wp``: an upper and a lower spline sharing the
    leading and the (sharp) trailing edge."""
    x = (1 - np.cos(np.linspace(0, np.pi, 13))) / 2
    t = 5 * thickness * (0.2969 * np.sqrt(x) - 0.126 * x - 0.3516 * x ** 2 + 0.2843 * x ** 3 - 0.1036 * x ** 4)
    t[-1] = 0.0
    up = [(x0 + chord * a, z0 + chord * b) for a, b in zip(x, t)]
    lo = [(x0 + chord * a, z0 - chord * b) for a, b in zip(x, t)]
    return wp.spline(up[::-1], includeCurrent=False).spline(lo[1:], includeCurrent=True).close()


@pytest.fixture(scope="module")
def fused(tmp_path_factory):
    """A lofted fuselage with planar nose and tail caps, and a lofted wing
    with a planar tip cap whose root section lies inside the fuselage, fused
    into one solid (cadquery), as STEP."""
    import cadquery as cq

    fus = (cq.Workplane("YZ").circle(0.3).workplane(offset=2.0).circle(1.0).workplane(offset=6.0).circle(1.0)
           .workplane(offset=2.0).circle(0.4).loft(ruled=False))
    root = _naca_wire(cq.Workplane("XZ"), 3.0, 0.12, 3.0, -0.2)
    wing = _naca_wire(root.workplane(offset=-5.0), 1.2, 0.10, 4.5, 0.1).loft(ruled=False)
    path = tmp_path_factory.mktemp("fused") / "fused.step"
    cq.exporters.export(fus.union(wing), str(path))
    return ca.load_cad(path)


@pytest.fixture(scope="module")
def wing(tmp_path_factory):
    """A wing solid lofted through four sections (upper and lower faces
    sharing the leading and the trailing edge), closed by planar root and
    tip caps."""
    import cadquery as cq

    wp = cq.Workplane("XZ")
    ys = [0.0, 1.5, 3.5, 5.0]
    for k, y in enumerate(ys):
        if k:
            wp = wp.workplane(offset=-(y - ys[k - 1]))
        wp = _naca_wire(wp, 3.0 - 1.8 * y / 5, 0.12, 0.3 * y, 0.06 * y)
    path = tmp_path_factory.mktemp("wing") / "wing.step"
    cq.exporters.export(wp.loft(ruled=False), str(path))
    return ca.load_cad(path)


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    """One B-spline patch split in two by a slanted plane: two faces of one
    body whose shared edge is a trimming curve on both (iso-parametric on
    neither side)."""
    import cadquery as cq

    x, y = np.linspace(0, 3, 7), np.linspace(0, 2, 6)
    face = cq.Face.makeSplineApprox([[cq.Vector(a, b, 0.2 * np.sin(a) * np.cos(b)) for b in y] for a in x], tol=1e-6)
    parts = face.split(cq.Face.makePlane(10, 10, basePnt=(1.5, 1.0, 0), dir=(1, 0.6, 0))).Faces()
    path = tmp_path_factory.mktemp("split") / "split.step"
    cq.exporters.export(cq.Compound.makeCompound([cq.Shell.makeShell(parts)]), str(path))
    return ca.load_cad(path)


# ---------------------------------------------------------------------------
# The partition
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("suffix", [".step", ".igs"])
def test_the_unnamed_wing_body_gives_the_named_partition(cad_model, tmp_path, suffix):
    named = cad_model(f"{F6}{suffix}")
    assert named.component_source == "file"
    path = {p.suffix: p for p in _strip_names(tmp_path, lambda name, k: "")}[suffix]
    cad = ca.load_cad(path)
    assert cad.component_source == "topology"
    assert partition(cad) == partition(named) == {frozenset(range(7)), frozenset({7, 8, 9}), frozenset({10})}
    assert cad.components["symmetry"] == [10]
    kinds = {e.faces: e.kind for e in cad.shared_edges}
    assert all(kinds[p] == "intersection" for p in [(0, 8), (1, 8), (4, 8), (7, 10), (8, 10), (9, 10)])
    # The wing's patches: leading edges (tangent), trailing-edge bases and the
    # tip (creases on iso-parametric boundaries), the kink.
    for p in [(0, 1), (2, 3), (0, 4), (1, 4), (2, 5), (3, 5), (4, 5), (2, 6), (3, 6), (5, 6), (0, 2), (1, 3)]:
        assert kinds[p] == "seam", p
    le = next(e for e in cad.shared_edges if e.faces == (0, 1))
    assert le.why == "tangent" and le.iso_parametric == (True, True)


def test_names_never_merge_across_an_intersection_nor_make_the_rest_one(tmp_path):
    # One name over the wing and the symmetry plane, none on the fuselage
    # (a CADfix file naming some faces '0').
    paths = _strip_names(tmp_path, lambda name, k: "0" if name in ("wing", "symmetry") else "")
    for path in paths:
        cad = ca.load_cad(path)
        assert partition(cad) == {frozenset(range(7)), frozenset({7, 8, 9}), frozenset({10})}, path.suffix
        assert cad.component_source == "topology+file"
        assert cad.components["0"] == list(range(7))               # the larger of the two named '0'
        assert cad.components["0_2"] == [10]
        assert {e.kind for e in cad.shared_edges if e.faces == (0, 8)} == {"intersection"}


def test_one_label_per_face_does_not_split_seams(tmp_path):
    # An IGES file labelling every face on its own (V0, V1, ...).
    cad = ca.load_cad(_strip_names(tmp_path, lambda name, k: f"V{k}")[1])
    assert partition(cad) == {frozenset(range(7)), frozenset({7, 8, 9}), frozenset({10})}
    assert cad.component_source == "topology+file"


def test_a_wing_fused_into_its_fuselage(fused):
    cad = fused
    planes = {i for i, f in enumerate(cad.faces) if f.surface_type == "plane"}
    tip = {i for i in planes if cad.faces[i].bbox[0, 1] > 4.9}
    caps = planes - tip
    wing = {i for i, f in enumerate(cad.faces) if f.bbox[1, 1] > 4.9}
    body = set(range(cad.n_faces)) - wing
    assert len(tip) == 1 and len(caps) == 2 and tip <= wing and caps <= body
    assert partition(cad) == {frozenset(wing), frozenset(body)}
    for e in cad.shared_edges:
        crossing = (set(e.faces) & wing) and (set(e.faces) & body)
        assert e.kind == ("intersection" if crossing else "seam"), e
    # The wing's upper and lower faces share two edges, its leading and its
    # trailing edge, both seams on iso-parametric boundaries.
    surfaces = sorted(wing - tip)
    shared = [e for e in cad.shared_edges if e.faces == tuple(surfaces)]
    assert len(shared) == 2 and all(e.iso_parametric == (True, True) for e in shared)


@pytest.mark.parametrize("name", ONERA)
def test_onera_m6_wing_far_field_and_symmetry_plane(cad_model, name):
    cad = cad_model(name)
    assert cad.component_source == "topology"
    assert cad.components == {"farfield": [0], "symmetry": [1], "body": list(range(2, 12))}
    kinds = {e.faces: e.kind for e in cad.shared_edges}
    assert kinds[(0, 1)] == "boundary"
    assert all(kinds[(1, f)] == "intersection" for f in (2, 3, 4, 5))          # the root on the plane
    assert all(k == "seam" for (a, b), k in kinds.items() if a >= 2)


def test_user_components_still_override(cad_model):
    cad = cad_model("onera-m6-sharp-te.stp", components={"wing": list(range(2, 12))})
    assert cad.component_source == "user+topology"
    assert cad.components["wing"] == list(range(2, 12)) and cad.components["symmetry"] == [1]


def test_inspect_json_lists_components_and_every_shared_edge(capsys):
    assert main(["inspect", str(STEP_MODELS / f"{F6}.step"), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["components"] == {"wing": list(range(7)), "fuselage": [7, 8, 9], "symmetry": [10]}
    assert data["component_source"] == "file"
    edges = data["shared_edges"]
    assert len(edges) == 23 and {e["kind"] for e in edges} == {"seam", "intersection"}
    for e in edges:
        assert len(e["faces"]) == 2 and e["length"] > 0 and len(e["iso_parametric"]) == 2
    # The upper and lower outboard patches share one edge; faces 7 and 10 two.
    assert sum(e["faces"] == [7, 10] for e in edges) == 2


# ---------------------------------------------------------------------------
# Deformations, edge by edge
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("profile", ["sine", "linear"])
def test_a_wing_sharing_its_leading_and_trailing_edge_takes_a_bump(wing, surface_mesh, profile):
    cad = wing
    upper, lower = sorted(i for i, f in enumerate(cad.faces) if f.surface_type == "bspline")
    assert len([e for e in cad.shared_edges if e.faces == (upper, lower)]) == 2
    assert len(cad.components) == 1                      # the caps close the wing
    res = ca.Adapter(cad, surface_mesh(cad, 2000).grid).adapt(bump([upper], 0.05, profile))
    r = res.report
    assert r["valid"], r["reasons"]
    assert r["max_gap"] <= 1e-10 * cad.size and seam_opening(res.cad) <= 1e-10 * cad.size
    # The trailing edge moves under a linear bump (xi = 1 there) and is held;
    # under a sine bump neither edge moves, and neither is held.
    te = next(e.index for e in cad.shared_edges if e.faces == (upper, lower) and e.angle_deg > 120)
    held = r["deformations"][0]["held_edges"]
    assert (te in held) == (profile == "linear")
    assert r["deformations"][0]["realised_max"] >= 0.5 * r["deformations"][0]["requested_max"]


def test_component_bump_moves_coincident_rows_equally(cad_model):
    """A bump over the whole wing moves every patch; the rows each pair of
    patches shares move by their mean, so no seam opens (without holding
    they open by millimetres)."""
    cad = cad_model(f"{F6}.step")
    d = parse_deformations({"deform": [{"kind": "bump", "component": "wing", "amplitude": 5.0, "direction": [0, 0, 1],
                                        "chord_axis": [1, 0, 0], "profile": "sine"}]})
    held, free = deform_cad(cad, d), deform_cad(cad, d, hold_edges=False)
    assert seam_opening(held) <= 1e-10 * cad.size < 1e-4 * cad.size < seam_opening(free)
    assert {tuple(h["how"]) for h in held.seam_holds} == {("equal", "equal")}
    # A rigid motion of the component opens nothing and holds nothing.
    moved = deform_cad(cad, parse_deformations({"deform": [{"kind": "translate", "component": "wing",
                                                            "vector": [1.0, 2.0, 3.0]}]}))
    assert moved.seam_holds == () and seam_opening(moved) <= 1e-10 * cad.size


def test_a_seam_iso_parametric_on_neither_side_is_held_exactly(split, surface_mesh, caplog):
    cad = split
    (e,) = cad.shared_edges
    assert e.kind == "seam" and e.iso_parametric == (False, False) and e.why == "tangent"
    ad = ca.Adapter(cad, surface_mesh(cad, 1500).grid)
    with caplog.at_level(logging.WARNING, logger="cadadapt"):
        res = ad.adapt(bump([0], 0.1))
    r = res.report
    assert r["valid"], r["reasons"]
    assert r["max_gap"] <= 1e-10 * cad.size and seam_opening(res.cad) <= 1e-12 * cad.size
    assert [h["how"] for h in res.cad.seam_holds] == [["support", None]]
    # Holding the poles that reach the seam took most of the bump back: the
    # report and a warning say so, naming the edge.
    rec = r["deformations"][0]
    assert rec["realised_max"] < 0.5 * res.cad.deformation_records[0]["unheld_max"]
    assert any("edge 0 (faces 0-1)" in n for n in r["notes"])
    assert any("edge 0 (faces 0-1)" in m for m in caplog.messages)
    # The same bump over both faces moves them alike: nothing to hold.
    both = ad.adapt(bump([0, 1], 0.1))
    assert both.report["valid"] and both.cad.seam_holds == () and both.report["notes"] == []
    assert both.report["max_gap"] <= 1e-10 * cad.size
    # Different bumps on the two sides: each held at the seam, closed.
    two = ad.adapt(parse_deformations({"deform": [
        {"kind": "bump", "faces": [0], "amplitude": 0.1, "direction": [0, 0, 1], "chord_axis": [1, 0, 0]},
        {"kind": "bump", "faces": [1], "amplitude": 0.2, "direction": [0, 0, 1], "chord_axis": [0, 1, 0]}]}))
    assert two.report["valid"] and seam_opening(two.cad) <= 1e-12 * cad.size
    assert [h["how"] for h in two.cad.seam_holds] == [["support", "support"]]


def test_a_fully_held_deformation_is_not_silent(cad_model, nurbs_adapter, caplog):
    # The inboard trailing-edge base (2 x 2 poles): both of its rows are
    # seams with the upper and lower patches, so nothing of a bump is left.
    cad = cad_model(f"{F6}.step")
    with caplog.at_level(logging.WARNING, logger="cadadapt"):
        res = nurbs_adapter(cad, 6000).adapt(bump([4], 2.0, "linear", chord_axis=[0, 0, 1]))
    rec = res.report["deformations"][0]
    assert rec["requested_max"] == pytest.approx(2.0) and rec["realised_max"] <= 1e-10 * cad.size
    held = {cad.shared_edges[k].faces for k in rec["held_edges"]}
    assert {(0, 4), (1, 4)} <= held
    assert any("held: edge" in n for n in res.report["notes"]) and any("held: edge" in m for m in caplog.messages)


def test_a_deformation_that_moves_nothing_is_told(cad_model, nurbs_adapter):
    cad = cad_model(f"{F6}.step")
    far = parse_deformations({"deform": [{"kind": "ffd", "faces": [0], "box": [[5000, 5000, 5000], [6000, 6000, 6000]],
                                          "shape": [2, 2, 2], "displacements": np.ones((2, 2, 2, 3)).tolist()}]})
    res = nurbs_adapter(cad, 6000).adapt(far)
    assert res.report["deformations"][0]["requested_max"] == 0.0
    assert any("nothing was deformed" in n for n in res.report["notes"])


def test_an_intersection_with_no_vertices_to_move_is_told(cad_model, surface_mesh):
    from cadadapt.grid.carrier import Association

    cad = cad_model(f"{F6}.step")
    grid = surface_mesh(cad, 6000).grid
    faces, uv = np.array(grid.association.faces), np.array(grid.association.uv)
    # An association whose junction vertices name one face only (its seams
    # both: a grid with no vertex on two faces at all gets them by point
    # inversion instead, test_hostile_inputs).
    comp = np.array([f.component for f in cad.faces] + [None], dtype=object)
    junction = (faces[:, 1] >= 0) & (comp[faces[:, 0]] != comp[faces[:, 1]])
    faces[junction, 1:] = -1
    uv[junction, 1:] = np.nan
    assert (faces[:, 1] >= 0).any()
    bare = grid.with_points(grid.points, Association.from_slots(faces, uv))
    res = ca.Adapter(cad, bare).adapt(bump([0], 5.0, taper_axis=[0, 1, 0]))
    assert res.report["intersection"]["n_vertices"] <= 2                    # the two corners, restored
    assert any("intersection of faces 0-8" in n and "no vertex on both faces" in n for n in res.report["notes"])


@pytest.mark.slow
@pytest.mark.parametrize("name", ONERA)
def test_onera_m6_root_bump_moves_the_root_without_components(cad_model, nurbs_adapter, name):
    """Without --component, a bump largest at the wing's root moves the root
    on the symmetry plane and re-solves the intersection there."""
    cad = cad_model(name)
    ad = nurbs_adapter(cad, **ONERA_MESH)
    res = ad.adapt(bump([3], 0.03, taper_axis=[0, 1, 0]))
    r = res.report
    assert r["valid"], r["reasons"]
    assert r["intersection"]["n_vertices"] >= 20 and r["intersection"]["max_residual"] <= 1e-10 * cad.size
    faces = res.surface.association.faces
    root = np.flatnonzero(np.any(faces == 1, axis=1) & np.any(faces == 3, axis=1))
    assert len(root) >= 10
    assert np.linalg.norm(res.displacement[root], axis=1).max() >= 0.3 * 0.03
    assert np.abs(res.points[root, 1]).max() <= 1e-9 * cad.size                # still on the plane
    rec = r["deformations"][0]
    assert rec["realised_max"] >= 0.9 * rec["requested_max"] and r["notes"] == []


def test_the_command_line_warns_of_a_held_back_deformation(split, surface_mesh, tmp_path, capsys):
    grid = tmp_path / "grid.vtu"
    ca.save_grid(surface_mesh(split, 1500).grid.to_pyvista(), grid)
    spec = tmp_path / "bump.toml"
    spec.write_text('[[deform]]\nkind = "bump"\nfaces = [0]\namplitude = 0.1\ndirection = [0, 0, 1]\n'
                    'chord_axis = [1, 0, 0]\nprofile = "sine"\n')
    report = tmp_path / "report.json"
    code = main(["adapt", split.path, str(grid), "--deform", str(spec), "--method", "nurbs",
                 "-o", str(tmp_path / "out.vtu"), "--report", str(report)])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "edge 0 (faces 0-1)" in err
    data = json.loads(report.read_text())
    assert data["deformations"][0]["kind"] == "bump" and data["deformations"][0]["faces"] == [0]
    assert data["component_source"] == "topology"
