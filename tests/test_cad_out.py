"""The deformed CAD written (``--cad-out``, ``res.cad.save_step``) and meshed
(``ca.mesh(res.cad)``), issue 16: a written file passes OCCT's BRepCheck,
reads back with the same face numbering, and its faces are the deformed
surfaces, trimmed by edges on them, with areas as computed independently
(Green's theorem over the trimmed (u, v) domain with cadadapt's own NURBS
evaluation). A deformation that moves the wing-fuselage intersection has
it re-computed; one that lifts the wing off the fuselage is refused with
the reason, exit 3, and no file."""

from __future__ import annotations

import numpy as np
import pytest

import cadadapt as ca
from cadadapt.adaptation.deform import deform_cad, parse_deformations
from cadadapt.cli import main

from conftest import STEP_MODELS, message_lines

CAD = STEP_MODELS / "f6_wingbody_coarse.step"

_FFD = np.random.default_rng(1).normal(size=(2, 2, 2, 3)) * 3.0

#: Deformations that move the intersection: re-computed.
JUNCTION_MOVES = {
    "bump": {"kind": "bump", "faces": [0], "amplitude": 12.0, "direction": [0, 0, 1], "chord_axis": [1, 0, 0],
             "profile": "sine", "taper_axis": [0, 1, 0]},
    "translation": {"kind": "translate", "component": "wing", "vector": [0.05 * 300.0, 0, 0]},
    "rotation": {"kind": "rotate", "component": "wing", "axis": [0, 1, 0], "angle_deg": 2.0, "center": [300.0, 0, 0]},
    "ffd": {"kind": "ffd", "component": "wing", "box": [[0, 0, -80], [1200, 600, 80]], "shape": [2, 2, 2],
            "displacements": _FFD.tolist()},
}
#: Deformations away from the intersection (the edges stand): written.
OUTBOARD = {
    "ffd": {"kind": "ffd", "component": "wing", "box": [[0, 300, -80], [1200, 600, 80]], "shape": [2, 2, 2],
            "displacements": _FFD.tolist()},
    "ffd_tip": {"kind": "ffd", "component": "wing", "box": [[200, 450, -60], [1100, 620, 60]], "shape": [2, 3, 2],
                "displacements": (np.random.default_rng(2).normal(size=(2, 3, 2, 3)) * 4.0).tolist()},
}


#: The wing lifted off the fuselage: no intersection to re-compute.
LIFTED = {"kind": "translate", "component": "wing", "vector": [0, 0, 300.0]}


def deformed(cad, spec):
    return deform_cad(cad, parse_deformations({"deform": [spec]}))


def gauss_area(face, n_per_span: int = 12) -> float:
    """Area of ``face``'s surface over its whole (u, v) box, by Gauss-Legendre
    quadrature of |Su x Sv| per knot span with cadadapt's own NURBS
    evaluation (not OCCT's): independent of the kernel's integration."""
    x, w = np.polynomial.legendre.leggauss(n_per_span)
    u0, u1, v0, v1 = face.uv_bounds

    def nodes(knots, lo, hi):
        k = np.unique(np.clip(np.asarray(knots, dtype=float), lo, hi))
        a, b = k[:-1], k[1:]
        t = (0.5 * (b - a)[:, None] * x[None, :] + 0.5 * (a + b)[:, None]).ravel()
        wt = (0.5 * (b - a)[:, None] * w[None, :]).ravel()
        return t, wt

    tu, wu = nodes(face.knots_u, u0, u1)
    tv, wv = nodes(face.knots_v, v0, v1)
    U, V = np.meshgrid(tu, tv, indexing="ij")
    _, Su, Sv = face.evaluate(np.c_[U.ravel(), V.ravel()], order=1)
    J = np.linalg.norm(np.cross(Su, Sv), axis=1).reshape(U.shape)
    return float(wu @ J @ wv)


@pytest.mark.parametrize("name", sorted(OUTBOARD))
def test_a_deformation_whose_edges_stand_is_written_valid(cad_model, tmp_path, name):
    from OCP.BRepCheck import BRepCheck_Analyzer

    from cadadapt.cad.kernel import face_area, map_faces

    cad = cad_model(CAD)
    d = deformed(cad, OUTBOARD[name])
    assert d.open_edges() == [] and d.deformed_faces
    d.save_step(tmp_path / "d.step")
    back = ca.load_cad(tmp_path / "d.step")
    assert BRepCheck_Analyzer(back._shape).IsValid()
    assert back.n_faces == cad.n_faces
    # Same numbering, the deformed surfaces: each face of the file is the
    # deformed face of that index (points on it, and its poles).
    for i in range(cad.n_faces):
        uv = d.face_samples(i)[:40]
        assert np.abs(back.faces[i].evaluate(uv) - d.faces[i].evaluate(uv)).max() <= 1e-9 * cad.size, i
    # Areas: faces trimmed by their whole (u, v) box (the outboard wing)
    # against an independent quadrature of the deformed surface.
    occ = map_faces(back._shape)
    checked = 0
    for i in range(cad.n_faces):
        if abs(face_area(map_faces(cad._shape)[i], 1e-9) - gauss_area(cad.faces[i])) <= 1e-9 * gauss_area(cad.faces[i]):
            assert abs(face_area(occ[i], 1e-9) - gauss_area(d.faces[i])) <= 1e-6 * gauss_area(d.faces[i]), i
            checked += i in d.deformed_faces
    assert checked >= 1
    # The deformed model meshes.
    g = ca.mesh(d, vertices=2000)
    assert g.n_points > 1500
    face = np.asarray(g.point_data["cad_face"])
    uv = np.asarray(g.point_data["cad_uv"])
    for i in d.deformed_faces:
        sel = face == i
        assert np.linalg.norm(d.faces[i].evaluate(uv[sel]) - np.asarray(g.points)[sel], axis=1).max() \
            <= 1e-9 * cad.size


def green_area(occ_face, surface, n_per_span: int = 16, n_per_edge: int = 96) -> float:
    """Area of the trimmed face ``occ_face`` (OCCT face: its edges' pcurves
    bound the (u, v) domain D) on the NURBS ``surface`` (a cadadapt Face:
    the deformed surface, evaluated by cadadapt, not by OCCT).

    Green's theorem: with P(u, v) = int_{u0}^{u} |Su x Sv|(s, v) ds, the
    area int_D |Su x Sv| du dv is the boundary integral of P dv, each edge
    taken in its direction on the forward face (outer loop anticlockwise,
    holes clockwise). P by Gauss-Legendre per knot span of u, the boundary
    integral by Gauss-Legendre on pieces of each edge's parameter range:
    no point-in-face test, no OCCT integration of the area. (The wing's
    |Su x Sv| falls by a factor 500 within 3e-4 of its trailing edge in u:
    composite rules, graded geometrically towards both ends of u.)
    """
    from OCP.BRepAdaptor import BRepAdaptor_Curve2d
    from OCP.TopAbs import TopAbs_EDGE, TopAbs_FORWARD, TopAbs_REVERSED
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS
    from OCP.GeomAbs import GeomAbs_C2
    from OCP.gp import gp_Pnt2d, gp_Vec2d
    from OCP.TColStd import TColStd_Array1OfReal

    xs, ws = np.polynomial.legendre.leggauss(16)
    xe, we = np.polynomial.legendre.leggauss(10)
    u_start = surface.surface_bounds[0]
    spans = np.unique(np.asarray(surface.knots_u, dtype=float))
    ends = spans[0] + (spans[1] - spans[0]) * 2.0 ** -np.arange(1, 30), spans[-1] - (spans[-1] - spans[-2]) * 2.0 ** -np.arange(1, 30)
    knots = np.unique(np.concatenate([np.linspace(a, b, n_per_span // 16 + 1) for a, b in zip(spans[:-1], spans[1:])]
                                     + list(ends)))

    def P(uv):
        u, v = uv[:, 0], uv[:, 1]
        total = np.zeros(len(uv))
        lo_u, hi_u = np.minimum(u_start, u), np.maximum(u_start, u)
        sign = np.where(u >= u_start, 1.0, -1.0)
        for k0, k1 in zip(knots[:-1], knots[1:]):
            a, b = np.clip(k0, lo_u, hi_u), np.clip(k1, lo_u, hi_u)
            s = 0.5 * (b - a)[:, None] * xs[None, :] + 0.5 * (a + b)[:, None]
            q = np.c_[s.ravel(), np.repeat(v, len(xs))]
            _, su, sv = surface.evaluate(q, order=1)
            J = np.linalg.norm(np.cross(su, sv), axis=1).reshape(s.shape)
            total += 0.5 * (b - a) * (J @ ws)
        # Beyond the knot range (an extended surface): none here.
        return sign * total

    face = TopoDS.Face_s(occ_face.Oriented(TopAbs_FORWARD))
    area = 0.0
    exp = TopExp_Explorer(face, TopAbs_EDGE)
    while exp.More():
        edge = TopoDS.Edge_s(exp.Current())
        exp.Next()
        c = BRepAdaptor_Curve2d(edge, face)
        # Pieces within the pcurve's C2 intervals (an intersection curve
        # is a B-spline of many knots).
        nb = c.NbIntervals(GeomAbs_C2)
        bounds = TColStd_Array1OfReal(1, nb + 1)
        c.Intervals(bounds, GeomAbs_C2)
        b = np.array([bounds.Value(k) for k in range(1, nb + 2)])
        per = max(2, n_per_edge // nb)
        cuts = np.unique(np.concatenate([np.linspace(x0, x1, per + 1) for x0, x1 in zip(b[:-1], b[1:])]))
        t = (0.5 * np.diff(cuts)[:, None] * xe[None, :] + 0.5 * (cuts[:-1] + cuts[1:])[:, None]).ravel()
        wt = (0.5 * np.diff(cuts)[:, None] * we[None, :]).ravel()
        uv, dv = np.zeros((len(t), 2)), np.zeros(len(t))
        p, d = gp_Pnt2d(), gp_Vec2d()
        for k, x in enumerate(t):
            c.D1(float(x), p, d)
            uv[k] = p.X(), p.Y()
            dv[k] = d.Y()
        sign = -1.0 if edge.Orientation() == TopAbs_REVERSED else 1.0
        area += sign * float(np.sum(wt * P(uv) * dv))
    return abs(area)


#: One case in the quick subset, the others marked slow.
CASES = [pytest.param(n, marks=() if n == "rotation" else pytest.mark.slow) for n in sorted(JUNCTION_MOVES)]


@pytest.fixture(scope="module")
def written(cad_model, tmp_path_factory):
    """name -> (deformed model, model read back from its STEP file), each written once."""
    cad = cad_model(CAD)
    out = {}

    def get(name):
        if name not in out:
            d = deformed(cad, JUNCTION_MOVES[name])
            path = tmp_path_factory.mktemp("cad_out") / f"{name}.step"
            d.save_step(path)
            out[name] = (d, ca.load_cad(path))
        return out[name]
    return get


def test_green_area_is_occt_area_on_the_model_as_read(cad_model):
    """The independent area agrees with OCCT's on the faces as read (every
    kind of trimming of the model: boxes, the wing's root, the fuselage's
    hole, the symmetry plane): it can tell a wrong trimming."""
    from cadadapt.cad.kernel import face_area, map_faces

    cad = cad_model(CAD)
    for i, occ in enumerate(map_faces(cad._shape)):
        a = face_area(occ, 1e-10)
        # OCCT's integration is the less accurate one (to ~8e-7 on the wing
        # faces, whose |Su x Sv| falls steeply at the trailing edge).
        assert abs(green_area(occ, cad.faces[i]) - a) <= 1e-6 * a, i


@pytest.mark.parametrize("name", CASES)
def test_a_moved_intersection_is_recomputed_and_written_valid(written, cad_model, name):
    from OCP.BRepCheck import BRepCheck_Analyzer

    from cadadapt.cad.kernel import face_area, map_faces

    cad = cad_model(CAD)
    d, back = written(name)
    assert d.open_edges() and "intersection" in d.open_edges()[0]
    assert BRepCheck_Analyzer(back._shape).IsValid()
    assert back.n_faces == cad.n_faces
    # Same numbering, the deformed surfaces.
    for i in range(cad.n_faces):
        uv = d.face_samples(i)[:40]
        assert np.abs(back.faces[i].evaluate(uv) - d.faces[i].evaluate(uv)).max() <= 1e-9 * cad.size, i
    # Each face of the junction is its deformed surface trimmed by the
    # file's edges: its area as OCCT integrates it, as Green's theorem gives
    # it on the deformed surface (the other faces' trimming stands; the
    # read-back check compared their areas).
    for i in (0, 1, 4, 8):
        occ = map_faces(back._shape)[i]
        a = green_area(occ, d.faces[i])
        assert abs(face_area(occ, 1e-10) - a) <= 1e-6 * a, (i, face_area(occ, 1e-10), a)
    # The junction was re-computed: its edges lie on both deformed surfaces,
    # and the fuselage's hole moved with the wing (a translation along the
    # cylinder keeps every area).
    junction = [e for e in back.shared_edges if {back.faces[f].component for f in e.faces} == {"wing", "fuselage"}]
    assert {tuple(e.faces) for e in junction} == {(0, 8), (1, 8), (4, 8)}
    for e in junction:
        for f in e.faces:
            dist, _ = d.faces[f].project_occt(e.points)
            assert dist.max() <= 1e-7 * cad.size, (e.faces, f, dist.max() / cad.size)
    from cadadapt.cad.kernel import face_centre

    shift = np.linalg.norm(face_centre(map_faces(back._shape)[8]) - face_centre(map_faces(cad._shape)[8]))
    assert shift > 1e-5 * cad.size


@pytest.mark.parametrize("name", CASES)
def test_a_moved_intersection_meshes(written, name):
    d, _ = written(name)
    g = ca.mesh(d, vertices=2000)
    assert g.n_points > 1500
    face = np.asarray(g.point_data["cad_face"])
    uv = np.asarray(g.point_data["cad_uv"])
    pts = np.asarray(g.points)
    assert set(np.unique(face)) == set(range(d.n_faces))
    for i in range(d.n_faces):
        sel = face == i
        assert np.linalg.norm(d.faces[i].evaluate(uv[sel]) - pts[sel], axis=1).max() <= 1e-9 * d.size, i
    # The vertices of the new junction are on the fuselage as well.
    on_wing = np.isin(face, [0, 1, 4])
    dist, _ = d.faces[8].project_occt(pts[on_wing])
    assert (dist <= 1e-7 * d.size).sum() >= 20


def test_a_wing_lifted_off_the_fuselage_is_refused_with_no_file(cad_model, tmp_path):
    d = deformed(cad_model(CAD), LIFTED)
    with pytest.raises(ca.AdaptationInvalid, match="cannot be re-computed.*no longer meet"):
        d.save_step(tmp_path / "d.step")
    with pytest.raises(ca.AdaptationInvalid, match="cannot be meshed.*no longer meet"):
        ca.mesh(d, vertices=2000)
    assert list(tmp_path.iterdir()) == []


def test_cad_out_of_a_rotated_wing_writes_the_retrimmed_model(cad_model, surface_mesh, tmp_path, capsys):
    from OCP.BRepCheck import BRepCheck_Analyzer

    cad = cad_model(CAD)
    ca.save_grid(surface_mesh(cad, 4000).to_pyvista(), tmp_path / "grid.vtu")
    (tmp_path / "r.toml").write_text('[[deform]]\nkind = "rotate"\ncomponent = "wing"\naxis = [0, 1, 0]\n'
                                     'angle_deg = 2.0\ncenter = [300.0, 0, 0]\n')
    code = main(["adapt", str(CAD), str(tmp_path / "grid.vtu"), "--deform", str(tmp_path / "r.toml"),
                 "-o", str(tmp_path / "a.vtu"), "--cad-out", str(tmp_path / "d.step")])
    assert code == 0, capsys.readouterr().err
    back = ca.load_cad(tmp_path / "d.step")
    assert BRepCheck_Analyzer(back._shape).IsValid() and back.n_faces == cad.n_faces
    d = deformed(cad, JUNCTION_MOVES["rotation"])
    for i in d.deformed_faces:
        uv = d.face_samples(i)[:40]
        assert np.abs(back.faces[i].evaluate(uv) - d.faces[i].evaluate(uv)).max() <= 1e-9 * cad.size, i


def test_cad_out_of_a_lifted_wing_exits_3_with_no_file(cad_model, surface_mesh, tmp_path, capsys):
    cad = cad_model(CAD)
    ca.save_grid(surface_mesh(cad, 4000).to_pyvista(), tmp_path / "grid.vtu")
    (tmp_path / "t.toml").write_text('[[deform]]\nkind = "translate"\ncomponent = "wing"\nvector = [0, 0, 300.0]\n')
    out = tmp_path / "out"
    code = main(["adapt", str(CAD), str(tmp_path / "grid.vtu"), "--deform", str(tmp_path / "t.toml"),
                 "-o", str(out / "a.vtu"), "--cad-out", str(out / "d.step")])
    err = capsys.readouterr().err
    assert code == 3 and len(message_lines(err)) == 1, err
    assert "d.step" in err or "lift" in err or "meet" in err, err
    assert not out.exists()
