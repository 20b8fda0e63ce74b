"""The notebooks run, headless, and say what they should.

``notebooks/01_wing_fuselage_adaptation.ipynb`` is executed by papermill
(its ``parameters`` cell overridden, as a user would: ``-p CAD_FILE ...``)
in a temporary directory, on the bundled coarse model (4,000 vertices), on
the ONERA M6 of ``../shared/cad`` (a wing on a symmetry plane inside a
far-field sphere: the bump's face, the camera and the sizes come from the
model) and on a file with one body only (nothing moves an intersection: the
notebook says so and runs to the end). The summary its last cell prints is
checked, and the pictures it wrote must not be blank.

``notebooks/02_gradient_optimisation.ipynb`` (SLSQP through the adapted
grid, OpenMDAO) is executed the same way on the coarse model and its
objective must fall (skipped without openmdao).

The kernel is this interpreter: a ``python3`` kernelspec pointing at
``sys.executable`` is put first on ``JUPYTER_PATH`` for the run, so a
user-level kernelspec for another Python cannot be picked up instead.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import cadadapt as ca

from conftest import SHARED_CAD

REPO = Path(__file__).resolve().parents[1]
NOTEBOOK = REPO / "notebooks" / "01_wing_fuselage_adaptation.ipynb"
NOTEBOOK_02 = REPO / "notebooks" / "02_gradient_optimisation.ipynb"

_MISSING = [m for m in ("papermill", "nbformat", "ipykernel") if importlib.util.find_spec(m) is None]
pytestmark = pytest.mark.skipif(bool(_MISSING), reason=f"{', '.join(_MISSING)} not installed: cannot run the "
                                "notebook in a python3 kernel (pip install -e '.[test]')")

#: A first cell: the kernel must be this interpreter, running this checkout.
CHECK_KERNEL = """
import sys, cadadapt
assert sys.executable == {exe!r}, (sys.executable, {exe!r})
assert cadadapt.__file__.startswith({pkg!r}), cadadapt.__file__
"""


def _kernelspec(root: Path) -> None:
    spec = root / "kernels" / "python3"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3 (cadadapt test)", "language": "python"}))


def _parameters_cell(nb):
    cells = [c for c in nb.cells if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(cells) == 1, "the notebook needs exactly one cell tagged 'parameters'"
    assert cells[0] is next(c for c in nb.cells if c.cell_type == "code"), "parameters must be the first code cell"
    return cells[0]


def _stdout(cell) -> str:
    return "".join(o.get("text", "") for o in cell.get("outputs", [])
                   if o.get("output_type") == "stream" and o.get("name") == "stdout")


def test_notebook_is_stored_clean():
    import nbformat

    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    assert nb.metadata["kernelspec"]["name"] == "python3"
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(not c.outputs and c.execution_count is None for c in code), "store the notebook without outputs"
    params = _parameters_cell(nb).source
    for name in ("CAD_FILE", "GRID_FILE", "N_VERTICES", "COMPONENTS", "DEFORM_FILE", "BUMP_FACE", "AMPLITUDE",
                 "OUT", "INTERACTIVE"):
        assert f"{name} =" in params, name
    assert "summary" in code[-1].source
    assert any("size_on={" in c.source and "vertices_per_face" in c.source for c in code), "the sizing section"


def _assert_sized(z, component, min_ratio):
    """The notebook's sizing section: ``size_on`` made ``component`` the
    densest, and the faces it names below 50 vertices are those."""
    assert z["component"] == component
    assert z["density_ratio"] > min_ratio
    assert sum(z["vertices_per_face"]) >= z["n_vertices"]          # edge vertices count on each face
    assert z["faces_below_min_vertices"] == [f for f, n in enumerate(z["vertices_per_face"]) if n < 50]


def _run(tmp: Path, notebook: Path = NOTEBOOK, **parameters):
    """Execute ``notebook`` with papermill; (executed notebook, summary, OUT)."""
    import nbformat
    import papermill

    jupyter = tmp / "jupyter"
    _kernelspec(jupyter)
    out = tmp / "out"
    nb = nbformat.read(notebook, as_version=4)
    nb.cells.insert(0, nbformat.v4.new_code_cell(CHECK_KERNEL.format(
        exe=sys.executable, pkg=str(Path(__import__("cadadapt").__file__).parent))))
    src, dst = tmp / "input.ipynb", tmp / "executed.ipynb"
    nbformat.write(nb, src)
    mp = pytest.MonkeyPatch()
    mp.setenv("JUPYTER_PATH", str(jupyter))
    mp.setenv("JUPYTER_RUNTIME_DIR", str(tmp / "runtime"))
    mp.delenv("DISPLAY", raising=False)
    mp.delenv("WAYLAND_DISPLAY", raising=False)
    try:
        papermill.execute_notebook(str(src), str(dst), parameters={**parameters, "OUT": str(out)},
                                   kernel_name="python3", cwd=str(tmp), progress_bar=False,
                                   execution_timeout=600)
    finally:
        mp.undo()
    done = nbformat.read(dst, as_version=4)
    summary = json.loads(_stdout([c for c in done.cells if c.cell_type == "code"][-1]))
    return done, summary, out


def _shared(name):
    path = SHARED_CAD / name
    if not path.is_file():
        pytest.skip(f"{path} absent (the shared CAD files sit beside the repository)")
    return path


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    from cadadapt.demo import bundled_model

    return _run(tmp_path_factory.mktemp("notebook"), CAD_FILE=str(bundled_model(coarse=True)), N_VERTICES=4000)


@pytest.fixture(scope="module")
def executed_onera(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("notebook_onera"), CAD_FILE=str(_shared("onera-m6-sharp-te.stp")),
                N_VERTICES=5000)


def _assert_adapted(s, cad_file, plain_rbf_off_cad: bool = True):
    cad = ca.load_cad(cad_file)
    for method in ("nurbs", "rbf"):
        assert s["valid"][method], method
        # The input as the check measured it, to the trimmed faces, is on
        # the CAD to 1e-9 L or the file's own edge tolerance (the ONERA M6:
        # 1.6e-9 L at a far-field/symmetry-plane edge vertex, whose faces
        # the file leaves that far apart; tolerance 2.6e-9 L there, 6.1e-8 L
        # its largest), and the adapted grid to 1e-9 L or the input's own.
        assert s["input_cad_deviation_over_L"][method] <= max(1e-9, cad.edge_tolerance / cad.size), method
        assert s["cad_deviation_over_L"][method] <= max(1e-9, (1 + 1e-9) * s["input_cad_deviation_over_L"][method]), \
            method
        assert s["n_inverted"][method] == 0, method
        assert s["n_covered"][method] == 0, method
    # The bump really moved the surface, and at the junction.
    assert s["realised_max_over_L"] > 1e-5
    assert s["n_junction_vertices"] >= 5
    if plain_rbf_off_cad:
        # The paper's plain RBF leaves a curved fixed component off its CAD: visible.
        assert s["plain_rbf_fixed_deviation_over_L"] > 1e-7
    else:
        # A fixed plane (a symmetry plane) under a bump along it: the plain
        # RBF moves its vertices within the plane, so they stay on it.
        assert s["plain_rbf_fixed_deviation_over_L"] <= 1e-9


@pytest.mark.slow
def test_notebook_runs_and_adapts(executed):
    _, s, out = executed
    assert s["n_vertices"] > 3000
    assert s["skipped"] is None
    # The wing's upper root patch, chosen from the model (the paper's face).
    assert s["bump"]["face"] == 0 and s["bump"]["component"] == "wing"
    assert set(s["bump"]["fixed_faces"]) <= set(s["components"]["fuselage"])
    from cadadapt.demo import bundled_model

    _assert_adapted(s, bundled_model(coarse=True))
    _assert_sized(s["sizing"], "wing", 3.0)
    assert json.loads((out / "summary.json").read_text()) == s


@pytest.mark.slow
def test_notebook_runs_on_the_onera_m6(executed_onera):
    """A wing on a symmetry plane in a far-field sphere: the bump goes on a
    wing root face, the symmetry plane is the fixed component, the grid's
    vertices are mostly on the wing (not the sphere)."""
    _, s, out = executed_onera
    assert s["skipped"] is None
    assert s["bump"]["component"] == "body"
    assert s["bump"]["fixed_faces"] == s["components"]["symmetry"]
    assert 0.5 < s["bump"]["chord"] < 1.5          # the M6's root chord, not the sphere
    _assert_adapted(s, _shared("onera-m6-sharp-te.stp"), plain_rbf_off_cad=False)
    _assert_sized(s["sizing"], "body", 100.0)      # the wing, not the sphere, gets the vertices
    for name in s["pictures"]:
        from cadadapt.viz import is_blank

        assert not is_blank(out / name), name


@pytest.mark.slow
def test_notebook_explains_a_model_without_a_junction(tmp_path):
    """One body alone: no deformation moves an intersection. The notebook
    says why and runs to its end (no NameError, no empty max())."""
    nb, s, out = _run(tmp_path, CAD_FILE=str(_shared("AileM6_with_sharp_TE.stp")), N_VERTICES=1500)
    assert s["skipped"] and "no face meets another component" in s["skipped"]
    assert s["valid"] == {} and s["plain_rbf_fixed_deviation_over_L"] is None
    assert "grid.png" in s["pictures"]
    text = "".join(o.get("data", {}).get("text/markdown", "") for c in nb.cells if c.cell_type == "code"
                   for o in c.get("outputs", []))
    assert "Nothing to adapt on this model" in text


@pytest.mark.slow
def test_notebook_writes_its_files(executed):
    from cadadapt.viz import is_blank

    _, s, out = executed
    expected = {"grid.png", "grid_junction.png", "junction_nurbs.png", "junction_rbf.png", "cad_distance.png",
                "displacement.png", "quality.png", "cad_distance_plain_rbf.png"}
    assert expected <= set(s["pictures"])
    assert any(p.startswith("face") and p.endswith("_uv_nurbs.png") for p in s["pictures"])
    for name in s["pictures"]:
        assert (out / name).is_file(), name
        assert not is_blank(out / name), name
    for name in ("bump.toml", "adapted_nurbs.vtu", "adapted_rbf.vtu", "report_nurbs.json", "report_rbf.json"):
        assert (out / name).stat().st_size > 0, name
    # The bump moves the wing's root on the fuselage: the deformed CAD is
    # written with the intersection re-computed, checked on reading it back.
    import cadadapt as ca

    assert ca.load_cad(out / "deformed.step").n_faces == ca.load_cad(s["cad_file"]).n_faces
    report = json.loads((out / "report_nurbs.json").read_text())
    assert report["valid"] and report["method"] == "nurbs"


@pytest.mark.slow
def test_notebook_shows_pictures_inline(executed):
    nb, _, _ = executed
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.get("output_type") in ("display_data", "execute_result") and "image/png" in o.get("data", {})]
    assert len(images) >= 8


# ----------------------------------------------------------------------------
# 02: gradient-based optimisation
# ----------------------------------------------------------------------------

def test_optimisation_notebook_is_stored_clean():
    import nbformat

    nb = nbformat.read(NOTEBOOK_02, as_version=4)
    nbformat.validate(nb)
    assert nb.metadata["kernelspec"]["name"] == "python3"
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(not c.outputs and c.execution_count is None for c in code), "store the notebook without outputs"
    params = _parameters_cell(nb).source
    for name in ("CAD_FILE", "N_VERTICES", "METHOD", "TARGET", "START", "OUT"):
        assert f"{name} =" in params, name
    assert "summary" in code[-1].source


@pytest.mark.slow
def test_optimisation_notebook_brings_the_grid_to_its_target(tmp_path):
    pytest.importorskip("openmdao", reason="openmdao not installed (pip install -e '.[openmdao]')")
    from cadadapt.demo import bundled_model
    from cadadapt.viz import is_blank

    _, s, out = _run(tmp_path, NOTEBOOK_02, CAD_FILE=str(bundled_model(coarse=True)), N_VERTICES=4000)
    assert s["n_vertices"] > 3000
    assert s["J_end"] < 1e-3 * s["J_start"]                 # the objective falls
    # ... because the design came back to the target's (what the objective cannot see: its own scale)
    np.testing.assert_allclose(s["x_end"], s["x_target"], rtol=1e-3)
    assert s["valid_end"] and s["differentiable_end"]
    assert json.loads((out / "summary.json").read_text()) == s
    assert not is_blank(out / "convergence.png")
