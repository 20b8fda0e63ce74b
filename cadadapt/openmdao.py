"""An OpenMDAO component of the adaptation, for gradient-based shape optimisation.

    pip install -e ".[openmdao]"

:class:`AdaptComp` takes the design vector of a deformation spec
(:func:`cadadapt.design_vector`) as its input ``x`` and gives the adapted
surface points as its output ``points`` (N, 3), and, given a volume grid,
its moved nodes as ``volume_points`` (V, 3). Its derivatives are
matrix-free: ``compute_jacvec_product`` calls the adapter's exact
:meth:`~cadadapt.Adapter.jvp` (forward mode) and
:meth:`~cadadapt.Adapter.vjp` (reverse mode, one reverse pass whatever the
number of design variables), so a CFD adjoint's dJ/d(points) becomes
dJ/dx without one adaptation per design variable.

The adapter (association, junction chains, spring factorisations) is built
once, in :meth:`AdaptComp.setup`; every evaluation only adapts.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import openmdao.api as om

from .adaptation.design import design_names, design_vector, with_design

__all__ = ["AdaptComp"]


class AdaptComp(om.ExplicitComponent):
    """The adapted surface points as a function of the design vector.

    Options
    -------
    cad : CadModel
        The undeformed CAD (:func:`cadadapt.load_cad`).
    grid : pyvista.DataSet or SurfaceGrid
        The surface grid (associated here if it is not).
    spec : list of Deformation, str or Path
        The deformation spec at the initial design (what
        :func:`cadadapt.read_deformations` returns, or its file): fixes what
        the design variables mean (faces, axes, boxes) and their start values.
    method : {"nurbs", "rbf"}
    rbf_options : RBFOptions or None
        RBF method: its settings; a ``fixed_radius`` keeps the interpolated
        vertices the same from one design to the next (the default here is
        a tenth of the model size, so the map stays on one smooth branch).
    check : bool
        Check every adapted grid; an invalid one raises
        :class:`openmdao.api.AnalysisError` (the optimiser can step back)
        instead of being passed on.
    volume : pyvista.DataSet, str, Path or None
        A volume grid whose wall nodes are the surface grid's vertices (or
        its file): moved with the surface, output as ``volume_points``, its
        derivatives through the propagation's linear map
        (:func:`cadadapt.adaptation.volume.linearise`).
    volume_options : RBFOptions or None
        The volume propagation's RBF settings (default: its own).

    Inputs
    ------
    x : (n,) float
        The design vector (:func:`cadadapt.design_names` labels it).

    Outputs
    -------
    points : (N, 3) float
        The adapted surface points (model units).
    volume_points : (V, 3) float
        With ``volume``: its moved nodes (a MultiBlock's leaves stacked).

    Attributes
    ----------
    adapter : Adapter or RBFAdapter
        Built in :meth:`setup`.
    deformations : list of Deformation
        The spec at the initial design.
    last_report : Report or None
        The report of the last adaptation (``["derivatives"]`` says whether
        the derivatives there are those of a smooth branch).
    volume_grid : pyvista.DataSet or None
        The volume grid (read in :meth:`setup` when given as a file).
    """

    adapter: object = None
    deformations: list | None = None
    last_report: object = None
    volume_grid: object = None

    def initialize(self):
        self.options.declare("cad", desc="the undeformed CadModel")
        self.options.declare("grid", desc="the surface grid (pyvista.DataSet or SurfaceGrid)")
        self.options.declare("spec", desc="deformation spec: list of Deformation, or its TOML file")
        self.options.declare("method", default="nurbs", values=("nurbs", "rbf"))
        self.options.declare("rbf_options", default=None, allow_none=True)
        self.options.declare("check", default=True, types=bool)
        self.options.declare("volume", default=None, allow_none=True)
        self.options.declare("volume_options", default=None, allow_none=True)

    def setup(self):
        from .api import _adapter_class
        from .adaptation.deform import read_deformations

        spec = self.options["spec"]
        self.deformations = read_deformations(spec) if isinstance(spec, (str, Path)) else list(spec)
        cad = self.options["cad"]
        if self.adapter is None:               # setup may run again (re-configuration): build once
            cls = _adapter_class(self.options["method"])
            if self.options["method"] == "rbf":
                from .adaptation.rbf import RBFOptions

                opts = self.options["rbf_options"] or RBFOptions(fixed_radius=0.1 * cad.size)
                self.adapter = cls(cad, self.options["grid"], options=opts)
            else:
                self.adapter = cls(cad, self.options["grid"])
        x0 = design_vector(self.deformations)
        self.add_input("x", val=x0, desc="design vector: " + ", ".join(design_names(self.deformations)))
        self.add_output("points", val=self.adapter.grid.points.copy(), units=None,
                        desc="adapted surface points (model units)")
        vol = self.options["volume"]
        if vol is not None and self.volume_grid is None:
            from .grid import load_grid

            self.volume_grid = load_grid(vol) if isinstance(vol, (str, Path)) else vol
        if self.volume_grid is not None:
            from .adaptation.volume import _flatten

            self.add_output("volume_points", val=_flatten(self.volume_grid, "volume grid")[0], units=None,
                            desc="the volume grid's moved nodes (model units)")

    def _defs(self, inputs):
        return with_design(self.deformations, np.asarray(inputs["x"], dtype=float))

    def _volume(self) -> dict:
        """adapt's, jvp's and vjp's volume keywords."""
        if self.volume_grid is None:
            return {}
        return {"volume": self.volume_grid, "volume_options": self.options["volume_options"]}

    def compute(self, inputs, outputs):
        res = self.adapter.adapt(self._defs(inputs), check=self.options["check"], **self._volume())
        self.last_report = res.report
        if self.options["check"] and res.report["valid"] is False:
            raise om.AnalysisError("the adapted grid is not valid: " + "; ".join(res.report["reasons"]))
        outputs["points"] = res.points
        if self.volume_grid is not None:
            from .adaptation.volume import _flatten

            outputs["volume_points"] = _flatten(res.volume, "volume grid")[0]

    def compute_jacvec_product(self, inputs, d_inputs, d_outputs, mode):
        names = [k for k in ("points", "volume_points") if k in d_outputs]
        if "x" not in d_inputs or not names:
            return
        defs = self._defs(inputs)
        vol = self._volume()
        if mode == "fwd":
            out = self.adapter.jvp(defs, np.asarray(d_inputs["x"], dtype=float), **vol)
            out = dict(zip(("points", "volume_points"), out if vol else (out,)))
            for k in names:
                d_outputs[k] += out[k]
        else:
            w = np.asarray(d_outputs["points"], dtype=float) if "points" in d_outputs else \
                np.zeros((self.adapter.setup.n_vertices, 3))
            if vol:
                wv = np.asarray(d_outputs["volume_points"], dtype=float) if "volume_points" in d_outputs else \
                    np.zeros((self.volume_grid.n_points, 3))
                vol["w_volume"] = wv
            d_inputs["x"] += self.adapter.vjp(defs, w, **vol)
