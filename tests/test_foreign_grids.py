"""Grids from other meshers: every face right, every edge and junction vertex
on all its faces, and a validity check the association cannot fool.

The grids are made here from the CAD (see ``foreign.py``): gmsh's grid
without its association as VTU, the same grid as STL (float32), and with
float32 noise in a double file; of the bundled wing-body and of the files of
../shared/cad (among them one whose faces meet only to 2e-5 L).
"""

from __future__ import annotations

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.adaptation.nurbs import Adapter
from cadadapt.demo import paper_bump
from cadadapt.errors import NotOnCadError
from cadadapt.grid.carrier import Association

from conftest import STEP_MODELS, deviation_bound
from foreign import KINDS, associate_foreign, figures

F6 = str(STEP_MODELS / "f6_wingbody_coarse.step")

MODELS = [
    pytest.param(F6, 4000, None, id="f6-coarse-step"),
    pytest.param(str(STEP_MODELS / "f6_wingbody_coarse.igs"), 3000, None, id="f6-coarse-iges", marks=pytest.mark.slow),
    pytest.param("AileM6_with_sharp_TE.stp", 4000, None, id="aile-m6", marks=pytest.mark.slow),   # faces 2e-5 L apart
    pytest.param("onera-m6-sharp-te.stp", 5000, None, id="onera-m6-step", marks=pytest.mark.slow),
    pytest.param("onera-m6-sharp-te.igs", 4000, None, id="onera-m6-iges", marks=pytest.mark.slow),
    pytest.param("hemisph-cyl.stp", 2000, None, id="hemisphere-cylinder", marks=pytest.mark.slow),
    # The SolidWorks fuselage is in inches; read in mm as issue 15 measured
    # it, and in its own inches (vertices on the nose's edge by its pole).
    pytest.param("fuse_solidworks.igs", 2000, "mm", id="fuselage-iges", marks=pytest.mark.slow),
    pytest.param("fuse_solidworks.igs", 2000, None, id="fuselage-iges-inch", marks=pytest.mark.slow),
]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name,n,units", MODELS)
def test_foreign_grid_figures(cad_model, surface_mesh, tmp_path, name, n, units, kind):
    cad = cad_model(name) if units is None else cad_model(name, units=units)
    mesh = surface_mesh(cad, n)
    points, faces, uv, report = associate_foreign(cad, mesh, kind, tmp_path)
    fig = figures(cad, mesh, points, faces, uv)
    assert fig.n_off == 0 and report["n_off_cad"] == 0           # never refused as off the CAD
    assert fig.right_face >= 0.999
    assert fig.both_faces >= 0.995, f"{fig.both_faces:.4f} of {fig.n_edge} edge and corner vertices"
    assert fig.excess <= 1e-10


def test_vertices_on_a_trimming_curve_are_inside_both_faces(cad_model, surface_mesh):
    # The wing-fuselage intersection is the trimming curve of both sides:
    # each junction vertex's (u, v) is inside both faces to the edge
    # tolerance, measured as a length at the foot point (|Su|, |Sv|).
    from cadadapt.adaptation.associate import _metric

    cad = cad_model(F6)
    a = surface_mesh(cad, 4000).grid.association
    comp = np.array([f.component for f in cad.faces], dtype=object)
    on_two = np.flatnonzero((a.faces[:, 1] >= 0) & (a.faces[:, 2] < 0))
    junction = on_two[comp[a.faces[on_two, 0]] != comp[a.faces[on_two, 1]]]
    assert len(junction) > 50
    for slot in (0, 1):
        for f in np.unique(a.faces[junction, slot]):
            sel = junction[a.faces[junction, slot] == f]
            face = cad.faces[f]
            tol = 2.0 * cad.pair_tolerance(a.faces[sel, 0], a.faces[sel, 1]) + 1e-9 * cad.size
            assert face.contains(a.uv[sel, slot], tol=tol, metric=_metric(face, a.uv[sel, slot])).all()


def test_a_grid_of_another_size_is_still_refused(cad_model, surface_mesh):
    cad = cad_model(F6)
    grid = ca.grid.strip_association(surface_mesh(cad, 4000).to_pyvista())
    grid.points = grid.points * 25.4                      # inches taken for millimetres
    with pytest.raises(NotOnCadError, match="same units"):
        ca.associate(grid, cad)


def _junction(cad, assoc):
    """Vertices on a wing face and a fuselage face (edges and corners)."""
    comp = np.array([f.component for f in cad.faces] + [None], dtype=object)
    on = comp[np.where(assoc.faces >= 0, assoc.faces, -1)]
    return np.flatnonzero((on == "wing").any(axis=1) & (on == "fuselage").any(axis=1))


def _occt_distance_to(dcad, faces, points):
    """OCCT's distance of each point to the nearest of ``faces``' (deformed,
    untrimmed) surfaces."""
    return np.min([dcad.faces[f].project_occt(points)[0] for f in faces], axis=0)


@pytest.mark.parametrize("kind", ["vtu", "stl"])
def test_adapting_a_foreign_grid_keeps_the_junction_on_both_components(cad_model, surface_mesh, tmp_path, kind):
    from foreign import foreign_points

    cad = cad_model(F6)
    mesh = surface_mesh(cad, 4000)
    _, grid, order = foreign_points(mesh, kind, tmp_path)
    bump, _ = paper_bump(cad)
    res = ca.adapt(grid, cad, bump)                        # associated inside
    assert res.report["valid"], res.report["reasons"]
    junction = order[_junction(cad, mesh.grid.association)]
    assert len(junction) > 20
    p = res.surface.points[junction]
    # Checked by OCCT against both deformed components, whatever faces the
    # association gave each vertex.
    input_max = res.report["cad_deviation"]["input_max"]
    for comp in ("wing", "fuselage"):
        d = _occt_distance_to(res.cad, cad.components[comp], p)
        assert d.max() <= max(1e-9 * cad.size, input_max + 1e-9 * cad.size), comp


def test_a_junction_vertex_given_one_face_is_reported_invalid(cad_model, surface_mesh):
    cad = cad_model(F6)
    grid = surface_mesh(cad, 4000).grid
    a = grid.association
    faces, uv = np.array(a.faces), np.array(a.uv)
    wing = cad.components["wing"]
    # Junction vertices on the wing's upper or lower inboard face and the
    # fuselage: some keep the wing face only (the association "missed"
    # the fuselage), as an association of fixed tolerance did.
    junction = _junction(cad, a)
    cut = junction[(faces[junction, 2] < 0)][::4]
    for v in cut:
        w = int(np.flatnonzero(np.isin(faces[v], wing))[0])
        faces[v] = [faces[v, w], -1, -1]
        uv[v] = [uv[v, w], [np.nan, np.nan], [np.nan, np.nan]]
    missed = grid.with_points(grid.points, Association.from_slots(faces, uv))
    bump, _ = paper_bump(cad)
    good = Adapter(cad, grid).adapt(bump)
    assert good.report["valid"], good.report["reasons"]
    bad = Adapter(cad, missed).adapt(bump)
    assert bad.report["valid"] is False
    assert any("fuselage" in r for r in bad.report["reasons"]), bad.report["reasons"]
    assert bad.report["cad_deviation"]["per_component"]["fuselage"] > 1e-6 * cad.size
    # What the check says is what OCCT says: the cut vertices are off the
    # deformed fuselage, the others on it.
    d = _occt_distance_to(bad.cad, cad.components["fuselage"], bad.surface.points[cut])
    assert d.max() > 1e-6 * cad.size
    assert good.report["cad_deviation"]["max"] <= deviation_bound(cad, good.report)
