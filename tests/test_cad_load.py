"""Loading real IGES/STEP files: face numbering, NURBS data, components,
shared edges, trimming, exact conversion of analytic faces."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.cad import kernel, topology

from conftest import SHARED_FACE_COUNTS, STEP_MODELS, all_cad_files, shared_file


@pytest.mark.parametrize("name,count", SHARED_FACE_COUNTS.items(), ids=list(SHARED_FACE_COUNTS))
def test_shared_files_load_with_their_face_count(cad_model, name, count):
    cad = cad_model(name)
    assert cad.n_faces == count
    # The contract's numbering: the i-th entry of TopExp.MapShapes_s over the shape as read.
    assert [f.index for f in cad.faces] == list(range(count))
    assert len(kernel.map_faces(cad._shape)) == count
    assert cad.size > 0


@pytest.mark.parametrize("cad_file", all_cad_files())
def test_nurbs_data_is_consistent(cad_model, cad_file):
    cad = cad_model(cad_file)
    for f in cad.faces:
        p, q = f.degree
        nu, nv = f.n_poles
        assert f.poles.shape == (nu, nv, 3) and f.poles.dtype == np.float64
        assert len(f.full_knots_u) == nu + p + 1 and len(f.full_knots_v) == nv + q + 1
        assert np.all(np.diff(f.knots_u) > 0) and np.all(np.diff(f.knots_v) > 0)
        if f.weights is not None:
            assert f.weights.shape == (nu, nv) and np.all(f.weights > 0)
        u0, u1, v0, v1 = f.uv_bounds
        assert u0 < u1 and v0 < v1
        if not any(f.periodic):
            su0, su1, sv0, sv1 = f.surface_bounds
            # Writers leave pcurves a hair past the surface (AileM6: 5e-7 of
            # the range, within the edge tolerance).
            slack = 1e-5 * max(su1 - su0, sv1 - sv0)
            assert su0 - slack <= u0 and u1 <= su1 + slack and sv0 - slack <= v0 and v1 <= sv1 + slack
        assert np.all(f.bbox[0] <= f.bbox[1])
        assert f.component in cad.components
    assert sorted(i for ids in cad.components.values() for i in ids) == list(range(cad.n_faces))


@pytest.mark.parametrize("cad_file", all_cad_files())
def test_analytic_faces_convert_without_changing_geometry(cad_model, cad_file, rng):
    cad = cad_model(cad_file)
    originals = kernel.map_faces(cad._shape)
    converted = [f for f in cad.faces if f.surface_type != "bspline"]
    for f in converted:
        u0, u1, v0, v1 = f.uv_bounds
        uv = np.c_[rng.uniform(u0, u1, 60), rng.uniform(v0, v1, 60)]
        pts = f.evaluate(uv)
        dist, _ = kernel.occt_project(originals[f.index], pts)
        assert dist.max() <= 1e-10 * cad.size, f"face {f.index} ({f.surface_type}): {dist.max():.2e}"
        if f.surface_type == "plane":
            # A plane keeps its parameterisation; curved analytic surfaces do
            # not (an angle becomes a rational parameter): cadadapt's (u, v)
            # are always those of the NURBS form.
            ref = kernel.occt_evaluate(originals[f.index], uv)
            assert np.abs(pts - ref).max() <= 1e-10 * cad.size


def test_analytic_types_are_reported_as_read(cad_model):
    kinds = {f.surface_type for f in cad_model("hemisph-cyl.stp").faces}
    assert kinds == {"sphere", "plane", "cylinder"}
    assert "revolution" in {f.surface_type for f in cad_model("test_pipe.iges").faces}


def test_iges_and_step_of_the_same_wing_agree(cad_model):
    igs, stp = cad_model("onera-m6-sharp-te.igs"), cad_model("onera-m6-sharp-te.stp")
    assert igs.n_faces == stp.n_faces
    np.testing.assert_allclose(igs.bbox, stp.bbox, atol=1e-6 * stp.size)
    # IGES faces arrive unsewn: their shared edges exist only after sewing.
    assert len(igs.shared_edges) == len(stp.shared_edges) > 0


def test_shared_edges_of_a_solid(cad_model):
    cad = cad_model("hemisph-cyl.stp")
    pairs = set(cad.shared_pairs)
    assert all(a < b for a, b in pairs)
    # Every face of a closed solid shares an edge with at least two others.
    for i in range(cad.n_faces):
        assert sum(i in p for p in pairs) >= 2


@pytest.mark.parametrize("fork", [False, True], ids=["in-process", "forked"])
def test_iges_file_is_parsed_once_per_load(tmp_path, monkeypatch, fork):
    """One pure-Python parse per IGES load, in the parent: it checks the file,
    the OCCT read (in the forked child) reads with it, the labels come from it."""
    from cadadapt.cad import iges

    log = tmp_path / "parses"
    real = iges.parse_iges

    def counting(path):
        with open(log, "a") as fh:  # a file, so that a parse in the child counts too
            fh.write(f"{os.getpid()}\n")
        return real(path)

    monkeypatch.setattr(iges, "parse_iges", counting)
    if fork:
        monkeypatch.delenv("CADADAPT_NO_FORK", raising=False)
    else:
        monkeypatch.setenv("CADADAPT_NO_FORK", "1")
    cad = ca.load_cad(STEP_MODELS / "f6_wingbody_coarse.igs")
    assert cad.component_source == "file"          # the labels were read
    assert log.read_text().split() == [str(os.getpid())]


@pytest.mark.parametrize("suffix", [".STP", ".Step", ".IGS", ".IGES"])
def test_suffix_is_case_insensitive(tmp_path, suffix):
    src = shared_file("hemisph-cyl.stp" if "s" in suffix.lower()[1:2] else "test_pipe.iges")
    dst = tmp_path / f"model{suffix}"
    shutil.copyfile(src, dst)
    assert ca.load_cad(dst).n_faces == SHARED_FACE_COUNTS[src.name]


def test_user_components_override_connectivity():
    path = shared_file("onera-m6-sharp-te.stp")
    cad = ca.load_cad(path, components={"wing": [3, 4, 6], "cap": "0-1"})
    assert cad.components["wing"] == [3, 4, 6]
    assert cad.components["cap"] == [0, 1]
    assert cad.faces[4].component == "wing" and cad.faces[1].component == "cap"
    assert 3 not in cad.components["body"]
    assert cad.component_source.startswith("user")
    assert cad.face_ids(component="wing") == [3, 4, 6]


def test_unknown_component_and_face_are_refused(cad_model):
    cad = cad_model("onera-m6-sharp-te.stp")
    with pytest.raises(ca.ComponentError, match="no component named 'fuselage'"):
        cad.face_ids(component="fuselage")
    with pytest.raises(ca.ComponentError, match="face 99"):
        cad.face_ids(faces=[99])
    with pytest.raises(ca.ComponentError, match="names face 12"):
        ca.load_cad(shared_file("onera-m6-sharp-te.stp"), components={"wing": [12]})


def test_step_product_names_become_components(tmp_path):
    import cadquery as cq

    asm = cq.Assembly()
    asm.add(cq.Workplane().box(10, 20, 30), name="fuselage")
    asm.add(cq.Workplane().sphere(5).translate((40, 0, 0)), name="wing")
    path = tmp_path / "named.step"
    asm.export(str(path))
    cad = ca.load_cad(path)
    assert cad.component_source == "file"
    assert sorted(cad.components) == ["fuselage", "wing"]
    assert len(cad.components["fuselage"]) == 6
    for i in cad.components["wing"]:
        assert cad.faces[i].surface_type == "sphere"


@pytest.mark.parametrize("name", ["onera-m6-sharp-te.stp", "onera-m6-sharp-te.igs", "AileM6_with_sharp_TE.stp",
                                  "fuse_solidworks.igs", "hemisph-cyl.stp", "test_pipe.iges"])
def test_point_in_face_respects_trimming(cad_model, rng, name):
    # onera-m6 faces 7.. are trimmed B-splines; plane faces are trimmed
    # planes; the SolidWorks nose has a degenerated edge at its pole whose
    # orientation flag runs against its pcurve (the polygon must follow the
    # wire's continuity, or it crosses itself and leaves out a sliver).
    cad = cad_model(name)
    for f in cad.faces:
        u0, u1, v0, v1 = f.surface_bounds if not any(f.periodic) else f.uv_bounds
        uv = np.c_[rng.uniform(u0, u1, 400), rng.uniform(v0, v1, 400)]
        ours = f.contains(uv)
        exact = kernel.classify_exact(f._occ_face, uv, 1e-12)
        assert np.mean(ours == exact) == 1.0, f"face {f.index}"


def test_point_in_face_on_a_face_with_a_hole(tmp_path, rng):
    import cadquery as cq

    from synthetic import write_step

    plate = cq.Workplane("XY").rect(40, 20).extrude(1).faces(">Z").workplane().hole(8)
    path = write_step(plate.val().wrapped, tmp_path / "plate.step")
    cad = ca.load_cad(path)
    top = next(f for f in cad.faces if f.surface_type == "plane" and f.bbox[0, 2] > 0.5)
    u0, u1, v0, v1 = top.uv_bounds
    uv = np.c_[rng.uniform(u0, u1, 3000), rng.uniform(v0, v1, 3000)]
    pts = top.evaluate(uv)
    inside_hole = np.hypot(pts[:, 0], pts[:, 1]) < 4.0
    got = top.contains(uv)
    assert inside_hole.any() and not got[inside_hole].any()
    assert got[np.hypot(pts[:, 0], pts[:, 1]) > 4.0 + 1e-9].all()


def test_summary_is_json_ready(cad_model):
    s = cad_model("hemisph-cyl.stp").summary()
    back = json.loads(json.dumps(s))
    assert back["n_faces"] == 5 and len(back["faces"]) == 5
    f0 = back["faces"][0]
    for key in ("index", "surface_type", "degree", "n_poles", "rational", "periodic",
                "uv_bounds", "bbox", "component"):
        assert key in f0


# --------------------------------------------------------------------------
# What the other stages ask of OCCT, through cadadapt.cad's public names
# --------------------------------------------------------------------------

def test_project_occt_projects_onto_the_current_surface(cad_model, rng):
    cad = cad_model("hemisph-cyl.stp")
    for f in cad.faces:
        u0, u1, v0, v1 = f.uv_bounds
        uv = np.c_[rng.uniform(u0, u1, 20), rng.uniform(v0, v1, 20)]
        pts = f.evaluate(uv) + 1e-3 * cad.size * f.normal(uv)
        dist, got = f.project_occt(pts)
        ref_dist, ref_uv = kernel.occt_project(f._occ_face, pts)
        np.testing.assert_array_equal(dist, ref_dist)
        np.testing.assert_array_equal(got, ref_uv)
        # A moved face is projected onto its moved surface, not the one read.
        shift = np.array([0.1, -0.2, 0.3]) * cad.size
        moved = f.with_poles(f.poles + shift)
        dist, got = moved.project_occt(f.evaluate(uv) + shift)
        assert dist.max() <= 1e-9 * cad.size, f"face {f.index}"
        np.testing.assert_allclose(moved.evaluate(got), f.evaluate(uv) + shift, atol=1e-9 * cad.size)


def test_surface_intersection_lies_on_both_faces(cad_model):
    cad = cad_model("f6_wingbody_coarse.step")
    wing, body = set(cad.components["wing"]), set(cad.components["fuselage"])
    pairs = [(a, b) for a, b in cad.shared_pairs if {a, b} & wing and {a, b} & body]
    assert pairs
    for a, b in pairs:
        lines = ca.cad.surface_intersection(cad.faces[a], cad.faces[b], 1e-7 * cad.size)
        assert lines and all(line.ndim == 2 and line.shape[1] == 3 for line in lines)
        for line in lines:
            # Orthogonal projection can miss at the surfaces' borders, where
            # the curves end: the points inside are checked.
            for f in (a, b):
                dist, _ = cad.faces[f].project_occt(line[5:-5])
                assert dist.max() <= 1e-9 * cad.size, f"faces {a}, {b}: {dist.max() / cad.size:.1e} L"


@pytest.mark.parametrize("name", ["hemisph-cyl.stp", str(STEP_MODELS / "f6_wingbody_coarse.igs")],
                         ids=["hemisph-cyl.stp", "f6_wingbody_coarse.igs"])
def test_write_brep_gives_the_faces_gmsh_meshes(cad_model, tmp_path, name):
    from OCP.BRep import BRep_Builder
    from OCP.BRepTools import BRepTools
    from OCP.TopoDS import TopoDS_Shape

    cad = cad_model(name)
    path = tmp_path / "model.brep"
    cad.write_brep(path)
    shape = TopoDS_Shape()
    assert BRepTools.Read_s(shape, str(path), BRep_Builder())
    faces = kernel.map_faces(shape)
    assert len(faces) == cad.n_faces
    # NURBS faces only (what cadadapt evaluates), sewn: IGES arrives unsewn.
    # (Sewing renumbers the faces, which gmsh's surfaces are matched to by
    # geometry: the pairs are compared by number.)
    assert {kernel.face_nurbs(f).surface_type for f in faces} <= {"bspline", "plane"}
    assert len(topology.shared_edge_pairs(shape, faces)) == len(cad.shared_pairs)
