"""Pictures for visual QA (cadadapt.viz), off-screen, on a real adaptation of
the bundled coarse wing-body: each picture is written, is not blank, and
says what it should (shared colour ranges, one histogram per grid)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / "step_models" / "f6_wingbody_coarse.step"
SMALL = (640, 420)          # window size: enough to see, quick to render

BUMP = {"deform": [{"kind": "bump", "faces": [0], "amplitude": 8.0, "direction": [0, 0, 1],
                    "chord_axis": [1, 0, 0], "profile": "sine", "taper_axis": [0, 1, 0]}]}


def cad_distance(grid, cad):
    """Each vertex's distance to its CAD face(s), by projection (the worst of
    its two faces on an edge): an independent check of the grid."""
    from cadadapt.adaptation.associate import project_to_face

    pts = np.asarray(grid.points, dtype=float)
    dist = np.zeros(len(pts))
    for face_name, uv_name in (("cad_face", "cad_uv"), ("cad_face2", "cad_uv2")):
        faces = np.asarray(grid.point_data[face_name])
        uvs = np.asarray(grid.point_data[uv_name])
        for f in np.unique(faces[faces >= 0]):
            sel = np.flatnonzero(faces == f)
            _, d = project_to_face(cad.faces[int(f)], pts[sel], uvs[sel], tol_dist=1e-15 * cad.size)
            dist[sel] = np.maximum(dist[sel], d)
    return dist


@pytest.fixture(scope="module")
def case(cad_model, surface_mesh):
    """Baseline grid (with its distance to the CAD) and the NURBS adaptation
    of the bump (with ``displacement`` and ``cad_distance``). The grid is
    the session's coarse F6 at 4000 vertices (test_mesh's, test_invert's),
    as ``ca.mesh`` would give it: a pyvista copy of its own."""
    import cadadapt as ca
    from cadadapt.adaptation.deform import parse_deformations

    cad = cad_model(MODEL)
    grid = surface_mesh(cad, 4000).to_pyvista()
    res = ca.adapt(grid, cad, parse_deformations(BUMP), method="nurbs")
    assert res.valid, res.report["reasons"]
    after = res.grid
    if "displacement" not in after.point_data:
        after.point_data["displacement"] = np.asarray(after.points) - np.asarray(grid.points)
    if "cad_distance" not in after.point_data:
        after.point_data["cad_distance"] = cad_distance(after, res.cad)
    before = grid.copy()
    before.point_data["cad_distance"] = cad_distance(before, cad)
    return {"cad": cad, "grid": grid, "before": before, "res": res, "after": after}


def _mappers(plotter):
    """The scalar mappers of every subplot showing a grid, in subplot order
    (the colour bar's own column, which shows none, left out)."""
    out = []
    for renderer in plotter.renderers:
        out.append([a.mapper for a in renderer.actors.values()
                    if getattr(a, "mapper", None) is not None and a.mapper.scalar_visibility])
    return [m for m in out if m]


def _snapshot_not_blank(plotter, path):
    from cadadapt.viz import is_blank

    plotter.screenshot(str(path))
    plotter.close()
    return not is_blank(path)


# ---------------------------------------------------------------------------
# is_blank can say yes and no
# ---------------------------------------------------------------------------

def test_is_blank_says_yes_for_uniform_and_no_for_a_picture(tmp_path):
    from matplotlib.image import imsave

    from cadadapt.errors import InputFileNotFound
    from cadadapt.viz import is_blank

    img = np.ones((120, 200, 3))
    imsave(tmp_path / "white.png", img)
    assert is_blank(tmp_path / "white.png")
    noisy = np.clip(0.5 + np.random.default_rng(1).normal(scale=0.004, size=img.shape), 0, 1)
    imsave(tmp_path / "grey_noise.png", noisy)          # within 8/255 of one grey
    assert is_blank(tmp_path / "grey_noise.png")
    dot = img.copy()
    dot[60, 100] = 0.0                                  # one pixel of 24,000
    imsave(tmp_path / "dot.png", dot)
    assert is_blank(tmp_path / "dot.png")
    half = img.copy()
    half[:, :100] = [0.2, 0.3, 0.8]
    imsave(tmp_path / "half.png", half)
    assert not is_blank(tmp_path / "half.png")
    with pytest.raises(InputFileNotFound):
        is_blank(tmp_path / "absent.png")


# ---------------------------------------------------------------------------
# render_field
# ---------------------------------------------------------------------------

def test_render_field_displacement_writes_a_picture_and_leaves_the_grid_alone(case, tmp_path):
    from cadadapt.viz import is_blank, render_field

    after = case["after"]
    names = (list(after.point_data), list(after.cell_data))
    out = render_field(after, "displacement", tmp_path / "disp.png", window_size=SMALL, title="bump")
    assert out == tmp_path / "disp.png" and out.is_file() and not is_blank(out)
    assert (list(after.point_data), list(after.cell_data)) == names
    assert not list(tmp_path.glob(".*"))                # no temporary file left


def test_render_field_colours_vectors_by_magnitude(case, tmp_path):
    import pyvista as pv

    from cadadapt.viz import render_field

    after = case["after"]
    plotter = render_field(after, "displacement", window_size=SMALL)
    assert isinstance(plotter, pv.Plotter)
    (mapper,), = _mappers(plotter)
    norm = np.linalg.norm(np.asarray(after.point_data["displacement"]), axis=1)
    assert norm.max() > 1.0                             # the bump moved something
    np.testing.assert_allclose(mapper.scalar_range, (norm.min(), norm.max()))
    assert not mapper.lookup_table.log_scale
    assert _snapshot_not_blank(plotter, tmp_path / "disp_plotter.png")


def test_render_field_cad_distance_on_a_log_scale(case, tmp_path):
    from cadadapt.viz import is_blank, render_field

    d = np.asarray(case["after"].point_data["cad_distance"])
    assert d.max() < 1e-6 * case["cad"].size            # on the CAD
    plotter = render_field(case["after"], "cad_distance", log_scale=True, window_size=SMALL)
    (mapper,), = _mappers(plotter)
    assert mapper.lookup_table.log_scale
    lo, hi = mapper.scalar_range
    positive = d[d > 0]
    assert lo > 0 and np.isclose(lo, positive.min()) and np.isclose(hi, d.max())
    plotter.close()
    floor = render_field(case["after"], "cad_distance", tmp_path / "dist.png", log_scale=True, floor=1e-16,
                         cmap="magma", window_size=SMALL)
    assert not is_blank(floor)


def test_render_field_refuses_a_missing_field_by_name(case):
    from cadadapt.errors import UserInputError
    from cadadapt.viz import FieldNotFound, render_field

    with pytest.raises(FieldNotFound, match="no_such_field") as err:
        render_field(case["after"], "no_such_field")
    assert isinstance(err.value, UserInputError) and isinstance(err.value, ValueError)
    assert isinstance(err.value, KeyError)
    assert err.value.field == "no_such_field" and "cad_distance" in err.value.available
    assert "cad_distance" in str(err.value) and not str(err.value).startswith('"')
    with pytest.raises(UserInputError, match="clim"):
        render_field(case["after"], "displacement", clim=(3.0, 1.0))
    with pytest.raises(UserInputError, match="positive"):
        render_field(case["after"], "cad_distance", log_scale=True, clim=(0.0, 1.0))


# ---------------------------------------------------------------------------
# compare_fields
# ---------------------------------------------------------------------------

def test_compare_fields_shares_one_colour_range(case, tmp_path):
    import pyvista as pv

    from cadadapt.viz import compare_fields

    before, after = case["before"], case["after"].copy()
    d0 = np.asarray(before.point_data["cad_distance"])
    # Ranges that differ by construction (sharing them matters): both grids
    # sit on their CAD to round-off, often with the same extremes.
    after.point_data["cad_distance"] = 100.0 * np.asarray(after.point_data["cad_distance"])
    d1 = np.asarray(after.point_data["cad_distance"])
    both = np.concatenate([d0, d1])
    assert (d0[d0 > 0].min(), d0.max()) != (d1[d1 > 0].min(), d1.max())
    plotter = compare_fields([before, after], "cad_distance", labels=["baseline", "NURBS"], log_scale=True,
                             window_size=(2 * SMALL[0], SMALL[1]))
    assert isinstance(plotter, pv.Plotter)
    per_subplot = _mappers(plotter)
    assert [len(m) for m in per_subplot] == [1, 1]
    expected = (both[both > 0].min(), both.max())
    for (mapper,) in per_subplot:
        np.testing.assert_allclose(mapper.scalar_range, expected)
        np.testing.assert_allclose(mapper.lookup_table.scalar_range, expected)
        assert mapper.lookup_table.log_scale
    assert plotter.renderers[0].camera is plotter.renderers[1].camera     # linked views
    assert _snapshot_not_blank(plotter, tmp_path / "compare_plotter.png")


def test_compare_fields_writes_a_picture_with_a_given_range(case, tmp_path):
    from cadadapt.viz import compare_fields, is_blank

    grids = {"baseline": case["before"], "NURBS": case["after"]}
    plotter = compare_fields(grids, "cad_distance", clim=(0.0, 1e-10), window_size=(2 * SMALL[0], SMALL[1]))
    for (mapper,) in _mappers(plotter):
        np.testing.assert_allclose(mapper.scalar_range, (0.0, 1e-10))
    plotter.close()
    out = compare_fields(grids, "cad_distance", tmp_path / "compare.png", log_scale=True, title="distance to CAD",
                         window_size=(2 * SMALL[0], SMALL[1]))
    assert out.is_file() and not is_blank(out)


def test_compare_fields_names_the_field_and_the_grid_missing_it(case):
    from cadadapt.viz import FieldNotFound, compare_fields

    with pytest.raises(FieldNotFound, match=r"'displacement'.*grid 0 \(baseline\)"):
        compare_fields([case["before"], case["after"]], "displacement", labels=["baseline", "NURBS"])


# ---------------------------------------------------------------------------
# quality_histograms
# ---------------------------------------------------------------------------

def test_quality_histograms_one_step_histogram_per_grid(case, tmp_path):
    from matplotlib.figure import Figure

    from cadadapt.grid import cells
    from cadadapt.viz import is_blank, quality_histograms

    grid, after = case["grid"], case["after"]
    fig = quality_histograms([grid, after], labels=["before", "after NURBS"])
    assert isinstance(fig, Figure)
    (ax,) = fig.axes
    assert len(ax.patches) == 2
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    worst = case["res"].report["quality"]["after"]["min_angle_deg"]
    assert legend[0].startswith("before: min ") and legend[1].startswith("after NURBS: min ")
    assert f"{worst:.3g}" in legend[1]
    tri = after.cells.reshape(-1, 4)[:, 1:]
    q = cells.quality(np.asarray(after.points), np.full(len(tri), cells.TRIANGLE), np.c_[tri, np.full(len(tri), -1)])
    assert np.isclose(q["min_angle_deg"], worst)
    # a dict of three grids, the scaled Jacobian, written to a PNG
    out = quality_histograms({"before": grid, "after A": after, "after B": after}, tmp_path / "q.png",
                             measure="scaled_jacobian", log_counts=True)
    assert out == tmp_path / "q.png" and not is_blank(out)
    three = quality_histograms({"before": grid, "after A": after, "after B": after}, measure="scaled_jacobian")
    assert len(three.axes[0].patches) == 3


def test_quality_histograms_refuses_an_unknown_measure(case):
    from cadadapt.errors import UserInputError
    from cadadapt.viz import quality_histograms

    with pytest.raises(UserInputError, match="no_such_measure"):
        quality_histograms([case["grid"]], measure="no_such_measure")
    with pytest.raises(UserInputError, match="labels"):
        quality_histograms([case["grid"]], labels=["a", "b"])


# ---------------------------------------------------------------------------
# The older pictures: plotters without a path (Jupyter), files with one
# ---------------------------------------------------------------------------

def test_render_grid_and_before_after_return_unshown_plotters(case, tmp_path):
    import pyvista as pv

    from cadadapt.viz import is_blank, render_before_after, render_grid

    res = case["res"]
    for plotter in (render_grid(case["grid"], window_size=SMALL),
                    render_before_after(res.before, res.grid, window_size=(2 * SMALL[0], SMALL[1])),
                    res.plot(window_size=(2 * SMALL[0], SMALL[1]))):
        assert isinstance(plotter, pv.Plotter)
        assert plotter.render_window is not None        # not shown and closed: still usable
        assert _snapshot_not_blank(plotter, tmp_path / "plotter.png")
    out = render_before_after(res.before, res.grid, tmp_path / "ba.png", window_size=(2 * SMALL[0], SMALL[1]))
    assert not is_blank(out)


def test_matplotlib_pictures_leave_the_users_backend_alone(tmp_path):
    """A notebook's backend survives: no pyplot, no matplotlib.use."""
    code = f"""
import sys, matplotlib
matplotlib.use("svg")
import numpy as np, pyvista as pv
from cadadapt import viz
sphere = pv.Sphere(theta_resolution=12, phi_resolution=12)
viz.quality_histograms([sphere], {str(tmp_path / 'q.png')!r})
tri = np.array([[0, 1, 2], [1, 3, 2]])
uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
viz.parametric_before_after(0, tri, uv, uv + 0.05, np.zeros(4, int), {str(tmp_path / 'uv.png')!r})
print(matplotlib.get_backend(), "matplotlib.pyplot" in sys.modules)
"""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.split() == ["svg", "False"]
    from cadadapt.viz import is_blank

    assert not is_blank(tmp_path / "q.png") and not is_blank(tmp_path / "uv.png")


# ---------------------------------------------------------------------------
# The interactive page (pyvista export_html), loaded in a headless browser
# ---------------------------------------------------------------------------

def _chromium():
    import shutil

    return next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)


def test_exported_html_renders_in_headless_chromium(case, tmp_path):
    """The self-contained page of the before/after scene, opened from disk by
    Chromium (no server, software WebGL): its screenshot shows the scene,
    not a blank page, in many colours (the components and the edges)."""
    import importlib.util

    from cadadapt.viz import export_html, is_blank, render_before_after

    browser = _chromium()
    if browser is None:
        pytest.skip("no Chromium on this machine (Debian: apt-get install chromium)")
    if importlib.util.find_spec("trame_pyvista") is None and importlib.util.find_spec("trame_vtk") is None:
        pytest.skip("trame-pyvista not installed: pyvista cannot export HTML (pip install -e '.[test]')")
    res = case["res"]
    page = export_html(render_before_after(res.before, res.grid, components=case["cad"].components,
                                           window_size=(2 * SMALL[0], SMALL[1])), tmp_path / "scene.html")
    text = page.read_text()
    assert "<script" in text and "http://" not in text.split("<script", 1)[0]
    shot = tmp_path / "shot.png"
    run = subprocess.run([browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
                          "--enable-unsafe-swiftshader", "--window-size=1000,600", "--virtual-time-budget=20000",
                          f"--screenshot={shot}", page.as_uri()], capture_output=True, text=True, timeout=180,
                         env={**os.environ, "HOME": str(tmp_path)})
    assert run.returncode == 0 and shot.is_file(), run.stderr[-2000:]
    assert not is_blank(shot)
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("RGB")).reshape(-1, 3)
    assert len(np.unique(img // 16, axis=0)) > 20, "the page shows no rendered grid"
