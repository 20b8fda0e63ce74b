"""Shared fixtures: the real CAD files of ../shared/cad and the bundled models.

Tests never mock the CAD kernel: they read real IGES/STEP files. The files of
``../shared/cad`` are read in place (never copied into the repository); on a
machine without ``../shared`` those tests are skipped with a reason.

The loaded models, their surface grids and the NURBS set-ups are made once
per session by the fixtures ``cad_model``, ``surface_mesh``, ``nurbs_adapter``
and ``rbf_adapter`` below; tests take them as arguments.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import re
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_CAD = Path(os.environ.get("CADADAPT_SHARED_CAD", REPO.parent / "shared" / "cad"))
STEP_MODELS = REPO / "step_models"

#: Face counts of the shared files, in the contract's numbering.
SHARED_FACE_COUNTS = {
    "AileM6_with_sharp_TE.stp": 11,
    "fuse_solidworks.igs": 5,
    "hemisph-cyl.stp": 5,
    "onera-m6-sharp-te.igs": 12,
    "onera-m6-sharp-te.stp": 12,
    "test_pipe.iges": 4,
}

_NO_SHARED = f"../shared/cad is absent ({SHARED_CAD}): the shared CAD files are not on this machine"


def shared_file(name: str) -> Path:
    """Path of a file of ../shared/cad, skipping the test when it is absent."""
    path = SHARED_CAD / name
    if not path.is_file():
        pytest.skip(_NO_SHARED if not SHARED_CAD.is_dir() else f"{path} is missing")
    return path


def bundled_models() -> list[Path]:
    return sorted(p for p in STEP_MODELS.glob("*") if p.suffix.lower() in (".stp", ".step", ".igs", ".iges"))


def all_cad_files() -> list:
    """Every real CAD file the suite checks: shared ones (skipped when absent)
    and the bundled models."""
    params = [pytest.param(name, id=name) for name in SHARED_FACE_COUNTS]
    params += [pytest.param(str(p), id=p.name) for p in bundled_models()]
    return params


def resolve(name_or_path) -> Path:
    """Path of a CAD file: an absolute path as it is, a bundled model by its
    name (``step_models/``), else a file of ../shared/cad (skipping the test
    when it is absent)."""
    p = Path(name_or_path)
    if p.is_absolute():
        return p
    if (STEP_MODELS / p).is_file():
        return STEP_MODELS / p
    return shared_file(str(name_or_path))


def _frozen(value):
    """A hashable stand-in for a keyword value (dicts and lists frozen), for
    the keys of the session caches."""
    if isinstance(value, dict):
        return tuple(sorted((k, _frozen(v)) for k, v in value.items()))
    if isinstance(value, (list, tuple)):
        return tuple(_frozen(v) for v in value)
    return value


# ---------------------------------------------------------------------------
# The ``slow`` marker (registered in pyproject.toml). ``pytest -m "not slow"``
# is the quick subset; the README's command and .ci/run run everything.
# A test is marked slow when it runs something end to end that takes about a
# second or more by itself once the session caches below are warm:
#   * a child process or a kernel: the notebook runs, the demo, the command
#     line in a subprocess (test_cli; all of test_cli_pipeline, which drives
#     the command line on a grid it meshed), the crash tests that feed random
#     or garbled bytes to the readers, many round trips in one process;
#   * a gmsh volume grid: meshing it and moving it (test_volume's wing-body
#     volume, test_adapt's wall of a volume grid);
#   * every vertex of five models' grids associated again from scratch
#     (test_invert's strip-and-reassociate, two of whose grids nothing else
#     meshes; the noise, seed and refusal tests keep point inversion quick).
# Other tests of one stage on the shared grids stay in the quick subset, even
# at a second each (the adaptations of the coarse F6 by both methods).
# ---------------------------------------------------------------------------


# ---------------------------------------------------------------------------
# Session caches: loading a model, meshing it and setting up an adapter are
# the slow parts, done once per session per key and shared by every module.
# What they hand out is never modified by a test: CadModel, SurfaceMesh's
# SurfaceGrid (read-only arrays) and the NURBS Adapter (stateless after its
# set-up) are shared; a test that changes something works on a copy.
# ---------------------------------------------------------------------------

#: Compiled and BLAS threads per pytest-xdist worker: the suite runs on as
#: many workers as the machine has cores (pyproject's addopts), and a
#: worker's second thread would only contend with the other workers.
_WORKER_THREADS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                   "NUMBA_NUM_THREADS": "1"}


def pytest_configure(config):
    # The controller runs this before it starts the workers, which inherit
    # the environment (numpy and numba read it once, when imported).
    if config.getoption("numprocesses", default=None) and not os.environ.get("PYTEST_XDIST_WORKER"):
        for name, value in _WORKER_THREADS.items():
            os.environ.setdefault(name, value)


def pytest_collection_modifyitems(config, items):
    # The workers take a file each as they free up (--dist loadfile), in
    # this order: the files with the most slow tests first, so the long
    # ones do not start last while the other worker idles. A file's tests
    # keep their order.
    slow: dict = {}
    for item in items:
        slow[item.path] = slow.get(item.path, 0) + (item.get_closest_marker("slow") is not None)
    items.sort(key=lambda item: -slow[item.path])


@pytest.fixture(scope="session")
def cad_model():
    """``cad_model(name_or_path, components=None, units=None)``: the loaded
    CadModel, once per session per (path, components, units).
    ``name_or_path``: a bundled model's name (``"f6_wingbody_coarse.step"``),
    a file of ../shared/cad by name (skipped with the reason when absent) or
    an absolute path; ``units``: as ``load_cad``'s (the file's own by
    default)."""
    import cadadapt as ca

    models: dict = {}

    def load(name_or_path, components=None, units=None):
        path = resolve(name_or_path)
        key = (path, _frozen(components), units)
        if key not in models:
            models[key] = ca.load_cad(path, components=components, units=units)
        return models[key]

    return load


@pytest.fixture(scope="session")
def surface_mesh():
    """``surface_mesh(cad, vertices=None, **options)``: the
    :class:`cadadapt.grid.mesh.SurfaceMesh` of ``mesh_surface(cad,
    vertices=..., **options)`` (``size=``, ``face_sizes=``, ...), once per
    session per (cad, vertices, options). ``cad`` is a model of
    :func:`cad_model`; modules asking for the same model and count share the
    grid (its arrays are read-only); ``triangle_face`` and ``stats`` are
    copies of the cached ones at every call."""
    from cadadapt.grid.mesh import mesh_surface

    meshes: dict = {}

    def mesh(cad, vertices=None, **options):
        # A vertex count or a size sizes by area alone unless a floor is
        # asked for: the grids the tests on these files were written for
        # (before the floor of vertices per face of issue 17); the default
        # sizes keep theirs.
        if vertices is not None or "size" in options:
            options.setdefault("min_face_vertices", 0)
            # ... and without the bounds at thin faces, short curves and
            # corners (issue 17, item 4) the same grids.
            options.setdefault("cell_bounds", False)
        key = (id(cad), vertices, _frozen(options))
        if key not in meshes:
            meshes[key] = (cad, mesh_surface(cad, vertices=vertices, **options))   # cad kept: its id stays its own
        m = meshes[key][1]
        # The grid (read-only arrays) is shared; the mutable rest is each
        # caller's own (to_pyvista's cell data is a view of triangle_face).
        return dataclasses.replace(m, triangle_face=m.triangle_face.copy(), stats=copy.deepcopy(m.stats))

    return mesh


@pytest.fixture(scope="session")
def nurbs_adapter(surface_mesh):
    """``nurbs_adapter(cad, vertices=None, **mesh_options)``: the NURBS
    ``Adapter(cad, surface_mesh(cad, vertices, **mesh_options).grid)``, once
    per session per key (its set-up is the slow part; ``adapt`` leaves it as
    it was)."""
    from cadadapt.adaptation.nurbs import Adapter

    adapters: dict = {}

    def adapter(cad, vertices=None, **mesh_options):
        key = (id(cad), vertices, _frozen(mesh_options))
        if key not in adapters:
            adapters[key] = (cad, Adapter(cad, surface_mesh(cad, vertices, **mesh_options).grid))
        return adapters[key][1]

    return adapter


@pytest.fixture(scope="session")
def rbf_adapter(surface_mesh):
    """``rbf_adapter(cad, vertices=None, options=None, **mesh_options)``: an
    ``RBFAdapter`` over the cached ``surface_mesh(cad, vertices,
    **mesh_options)``, a new one at every call: it keeps its last reduction
    plan (reused when the same centres come again), so no test sees another
    test's plan. Its set-up is quick; the grid is what is shared."""
    from cadadapt.adaptation.rbf_method import RBFAdapter

    def adapter(cad, vertices=None, options=None, **mesh_options):
        grid = surface_mesh(cad, vertices, **mesh_options).grid
        return RBFAdapter(cad, grid) if options is None else RBFAdapter(cad, grid, options=options)

    return adapter


@pytest.fixture
def numpy_global_seed():
    """OpenMDAO draws the direction of a directional check from numpy's
    global generator: seeded here (and put back after), so the test checks
    the same direction whatever ran before it."""
    state = np.random.get_state()
    np.random.seed(20)
    yield
    np.random.set_state(state)


@pytest.fixture
def rng():
    return np.random.default_rng(20261214)


#: A progress line of the command line in a pipe (cadadapt.progress):
#: ``cadadapt: STAGE: PART (k/n) ...`` or ``cadadapt: STAGE[: PART]: done in
#: 1.2 s``. A step that runs past the 2 s delay (a busy machine) says one.
PROGRESS_LINE = re.compile(r"^cadadapt: [a-z][a-z-]*: .*( \.\.\.|: done in [\d.]+ s)$")


def message_lines(err: str) -> list[str]:
    """The non-empty lines of a run's stderr that are not progress lines:
    what "one clear line" is about (the error, the warnings)."""
    return [ln for ln in err.splitlines() if ln.strip() and not PROGRESS_LINE.match(ln)]


def deviation_bound(cad, report) -> float:
    """How far an adapted grid may be from its deformed CAD: 1e-9 L, or the
    input's own accuracy where that is coarser (``cad_deviation.input_max``:
    a file whose faces meet only to their edge tolerance, at corners)."""
    return max(1e-9 * cad.size, report["cad_deviation"]["input_max"] + 1e-10 * cad.size)


def on_cad_bound(cad, n_faces):
    """(N,) how close a mesh vertex on ``n_faces`` faces must be to each of
    them: 1e-9 L inside a face; on an edge or at a corner, the faces meet
    only to the file's edge tolerance, so that (when coarser) bounds it."""
    return np.where(np.asarray(n_faces) > 1, max(1e-9 * cad.size, cad.edge_tolerance), 1e-9 * cad.size)
