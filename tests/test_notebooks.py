"""The notebooks run, headless, and say what they should.

``notebooks/01_wing_fuselage_adaptation.ipynb`` is executed by nbclient on
the bundled coarse model (4,000 vertices) with its parameters cell
overridden, in a temporary directory; the summary its last cell prints is
checked, and the pictures it wrote must not be blank.

The kernel is this interpreter: a ``python3`` kernelspec pointing at
``sys.executable`` is put first on ``JUPYTER_PATH`` for the run, so a
user-level kernelspec for another Python cannot be picked up instead.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
NOTEBOOK = REPO / "notebooks" / "01_wing_fuselage_adaptation.ipynb"

_MISSING = [m for m in ("nbclient", "nbformat", "ipykernel") if importlib.util.find_spec(m) is None]
pytestmark = pytest.mark.skipif(bool(_MISSING), reason=f"{', '.join(_MISSING)} not installed: cannot run the "
                                "notebook in a python3 kernel (pip install -e '.[test]')")

FAST_PARAMETERS = """
# --- test overrides: the coarse bundled model, a small grid, a temporary folder ---
CAD_FILE = cadadapt.demo.bundled_model(coarse=True)
N_VERTICES = 4000
OUT = Path({out!r})
"""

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
    for name in ("CAD_FILE", "GRID_FILE", "N_VERTICES", "OUT"):
        assert f"{name} =" in params, name
    assert "summary" in code[-1].source


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    import nbformat
    from nbclient import NotebookClient

    tmp = tmp_path_factory.mktemp("notebook")
    jupyter = tmp / "jupyter"
    _kernelspec(jupyter)
    out = tmp / "out"
    nb = nbformat.read(NOTEBOOK, as_version=4)
    cell = _parameters_cell(nb)
    cell.source = cell.source + "\n" + FAST_PARAMETERS.format(out=str(out))
    nb.cells.insert(0, nbformat.v4.new_code_cell(CHECK_KERNEL.format(
        exe=sys.executable, pkg=str(Path(__import__("cadadapt").__file__).parent))))
    mp = pytest.MonkeyPatch()
    mp.setenv("JUPYTER_PATH", str(jupyter))
    mp.setenv("JUPYTER_RUNTIME_DIR", str(tmp / "runtime"))
    mp.delenv("DISPLAY", raising=False)
    mp.delenv("WAYLAND_DISPLAY", raising=False)
    try:
        client = NotebookClient(nb, kernel_name="python3", timeout=300, allow_errors=False,
                                resources={"metadata": {"path": str(tmp)}})
        client.execute()
    finally:
        mp.undo()
    summary = json.loads(_stdout([c for c in nb.cells if c.cell_type == "code"][-1]))
    return nb, summary, out


@pytest.mark.slow
def test_notebook_runs_and_adapts(executed):
    _, s, out = executed
    assert s["n_vertices"] > 3000
    for method in ("nurbs", "rbf"):
        assert s["valid"][method], method
        assert s["cad_deviation_over_L"][method] <= 1e-9, method
        assert s["n_inverted"][method] == 0, method
        assert s["n_covered"][method] == 0, method
    # The paper's plain RBF leaves the fixed fuselage off its CAD: visible.
    assert s["plain_rbf_fixed_deviation_over_L"] > 1e-6
    assert json.loads((out / "summary.json").read_text()) == s


@pytest.mark.slow
def test_notebook_writes_its_files(executed):
    from cadadapt.viz import is_blank

    _, s, out = executed
    expected = {"grid.png", "junction_nurbs.png", "junction_rbf.png", "cad_distance.png", "displacement.png",
                "quality.png", "cad_distance_plain_rbf.png"}
    assert expected <= set(s["pictures"])
    assert any(p.startswith("face") and p.endswith("_uv_nurbs.png") for p in s["pictures"])
    for name in s["pictures"]:
        assert (out / name).is_file(), name
        assert not is_blank(out / name), name
    for name in ("bump.toml", "adapted_nurbs.vtu", "adapted_rbf.vtu", "report_nurbs.json", "report_rbf.json",
                 "deformed.step"):
        assert (out / name).stat().st_size > 0, name
    report = json.loads((out / "report_nurbs.json").read_text())
    assert report["valid"] and report["method"] == "nurbs"


@pytest.mark.slow
def test_notebook_shows_pictures_inline(executed):
    nb, _, _ = executed
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.get("output_type") in ("display_data", "execute_result") and "image/png" in o.get("data", {})]
    # render_grid(...).show() through pyvista's static backend, and every saved PNG
    assert len(images) >= 8
