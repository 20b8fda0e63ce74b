"""The OpenMDAO component (cadadapt.openmdao.AdaptComp): its matrix-free
derivatives (jvp / vjp) pass OpenMDAO's own check_partials."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("openmdao", reason="openmdao not installed (pip install -e '.[openmdao]')")

import openmdao.api as om  # noqa: E402

import cadadapt as ca  # noqa: E402
from cadadapt.demo import paper_bump  # noqa: E402

F6 = "f6_wingbody_coarse.step"


def _spec(cad):
    """The paper's bump on the wing's two root patches (two design
    variables; a direction in which an FFD lattice's or a pole file's zero
    entries move would open seams adapt then holds: a kink, which
    OpenMDAO's random direction would find)."""
    return paper_bump(cad, 0)[0] + paper_bump(cad, 1)[0]


def _problem(cad, grid, method):
    from cadadapt.openmdao import AdaptComp

    p = om.Problem(reports=False)                  # no report files in the working directory
    p.model.add_subsystem("adapt", AdaptComp(cad=cad, grid=grid, spec=_spec(cad), method=method, check=False),
                          promotes=["*"])
    p.setup()
    p.run_model()
    return p


# Central differences of adapt along OpenMDAO's random direction: NURBS at
# a relative step of 1e-5; RBF at 1e-3 (its re-projection fixes a foot
# point only to sqrt(eps) times its distance, a noise floor a smaller step
# would see), to a tolerance of that floor.
@pytest.mark.parametrize("method, step, tol", [("nurbs", 1e-5, 1e-6), ("rbf", 1e-3, 1e-4)])
def test_check_partials_passes(cad_model, surface_mesh, numpy_global_seed, method, step, tol):
    cad = cad_model(F6)
    p = _problem(cad, surface_mesh(cad, 6000).grid, method)
    x = ca.design_vector(_spec(cad))
    np.testing.assert_allclose(p.get_val("x"), x)
    p.model.adapt.set_check_partial_options("x", method="fd", form="central", step=step * np.abs(x).max(),
                                            directional=True)
    data = p.check_partials(out_stream=None, compact_print=True)
    d = data["adapt"][("points", "x")]
    # OpenMDAO's own "rel error" is elementwise (a point the design hardly
    # moves weighs as much as the junction); the figure here is the one of
    # tests/test_derivatives.py: the largest error relative to the largest value.
    fwd, fd = np.asarray(d["J_fwd"]), np.asarray(d["J_fd"])
    assert np.abs(fd).max() > 0
    assert np.abs(fwd - fd).max() <= tol * np.abs(fd).max()
    fd_dot, rev_dot = d["directional_fd_rev"]
    assert abs(rev_dot - fd_dot) <= tol * abs(fd_dot)
    fwd_dot, rev_dot2 = d["directional_fwd_rev"]
    assert abs(fwd_dot - rev_dot2) <= 1e-10 * abs(fwd_dot)          # the vjp is the jvp's transpose


def test_the_component_outputs_adapts_points(cad_model, surface_mesh, nurbs_adapter):
    cad = cad_model(F6)
    p = _problem(cad, surface_mesh(cad, 6000).grid, "nurbs")
    res = nurbs_adapter(cad, 6000).adapt(_spec(cad), check=False)
    np.testing.assert_allclose(p.get_val("points"), res.points, rtol=0, atol=1e-12 * cad.size)
