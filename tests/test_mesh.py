"""Surface grids by gmsh with the CAD association."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from cadadapt.cad import kernel
from cadadapt.grid.mesh import cad_deviation, mesh_surface

from conftest import STEP_MODELS, on_cad_bound

CASES = [
    pytest.param(str(STEP_MODELS / "f6_wingbody_coarse.step"), 4000, id="f6-coarse-step"),
    pytest.param(str(STEP_MODELS / "f6_wingbody_coarse.igs"), 3000, id="f6-coarse-iges"),
    pytest.param("onera-m6-sharp-te.stp", 5000, id="onera-m6-step"),    # test_invert's grid
]


@pytest.fixture
def meshed(cad_model, surface_mesh):
    """``meshed(name, n)``: (cad, its surface mesh at ``n`` vertices), from
    the session caches (the grids test_invert inverts)."""
    def get(name, n):
        cad = cad_model(name)
        return cad, surface_mesh(cad, n)

    return get


@pytest.mark.parametrize("name,n", CASES)
def test_every_vertex_lies_on_its_faces(meshed, name, n, rng):
    cad, m = meshed(name, n)
    assert abs(m.grid.n_vertices - n) <= 0.15 * n
    assert np.all(m.grid.association.cad_face >= 0) and np.all(np.isfinite(m.grid.association.cad_uv))
    a = m.grid.association
    bound = on_cad_bound(cad, a.n_faces)
    assert cad_deviation(cad, m.grid) <= bound.max()
    # Independently of cadadapt's evaluator: OCCT's own D0 at the same (u, v),
    # every slot (a corner's three faces too).
    for slot in range(a.faces.shape[1]):
        faces, uvs = a.faces[:, slot], a.uv[:, slot]
        for f in np.unique(faces[faces >= 0]):
            sel = np.flatnonzero(faces == f)
            ref = kernel.occt_evaluate(cad.faces[f]._occ_face, uvs[sel])
            assert np.all(np.linalg.norm(ref - m.grid.points[sel], axis=1) <= bound[sel])
    # And OCCT's projector finds the interior vertices on their surface.
    inner = np.flatnonzero(m.grid.association.cad_face2 < 0)
    for k in rng.choice(inner, 100, replace=False):
        d, _ = cad.faces[m.grid.association.cad_face[k]].project_occt(m.grid.points[k:k + 1])
        assert d[0] <= 1e-9 * cad.size


@pytest.mark.parametrize("name,n", CASES)
def test_conforming_at_shared_edges(meshed, name, n):
    cad, m = meshed(name, n)
    # One vertex per location: no two vertices closer than 1e-9 L.
    assert len(cKDTree(m.grid.points).query_pairs(1e-9 * cad.size)) == 0
    # Every vertex of a triangle is used, every edge has at most two triangles.
    assert np.array_equal(np.unique(m.grid.triangles), np.arange(m.grid.n_vertices))
    edges = np.sort(np.vstack([m.grid.triangles[:, [0, 1]], m.grid.triangles[:, [1, 2]], m.grid.triangles[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert counts.max() <= 2
    # Vertices on both faces of every shared edge.
    pairs = {tuple(sorted(p)) for p in zip(m.grid.association.cad_face[m.grid.association.cad_face2 >= 0].tolist(), m.grid.association.cad_face2[m.grid.association.cad_face2 >= 0].tolist())}
    assert set(cad.shared_pairs) <= pairs


def test_closed_solid_grid_is_watertight_and_outward(meshed, rng):
    cad, m = meshed(str(STEP_MODELS / "f6_wingbody_coarse.step"), 4000)
    edges = np.sort(np.vstack([m.grid.triangles[:, [0, 1]], m.grid.triangles[:, [1, 2]], m.grid.triangles[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)                       # closed: every edge twice
    p = m.grid.points[m.grid.triangles]
    volume = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0
    assert volume > 0                                # outward normals


def test_intersection_vertices_carry_both_components(meshed):
    cad, m = meshed(str(STEP_MODELS / "f6_wingbody_coarse.step"), 4000)
    on_both = (m.grid.association.cad_face2 >= 0) & np.isin(m.grid.association.cad_face, [0, 1, 4]) & (m.grid.association.cad_face2 == 8)
    assert on_both.sum() >= 20                      # the wing-fuselage junction


def test_size_and_vertices_are_exclusive(cad_model):
    cad = cad_model(str(STEP_MODELS / "f6_wingbody_coarse.step"))
    from cadadapt.errors import UserInputError

    with pytest.raises(UserInputError, match="not both"):
        mesh_surface(cad, size=10.0, vertices=1000)
    with pytest.raises(UserInputError, match="positive"):
        mesh_surface(cad, size=-1.0)
