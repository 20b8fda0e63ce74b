"""NURBS adaptation of a surface grid to a deformed CAD (the paper's method 1).

The grid carries (u, v) on its faces (two pairs on edges). After the poles
move:

1. the vertices of the moving intersection (two faces of different
   components) are re-solved on both surfaces, eq. (4)-(6) then a
   quadratic finish, and kept spread along the new intersection curve as
   they were along the old one (:mod:`cadadapt.adaptation.intersection`);
2. the grid of every face the intersection touches is smoothed in that
   face's (u, v) by the spring analogy, eq. (8)-(10), with the intersection
   and the face's other edges as Dirichlet values
   (:mod:`cadadapt.adaptation.smooth`);
3. every vertex is evaluated from its (u, v) on the deformed surfaces (plus,
   where its faces did not move, its own offset from them:
   :meth:`Setup.offsets`);
4. the result is checked (:mod:`cadadapt.adaptation.check`).

:class:`Adapter` keeps what a repeated deformation can reuse: the set-up
(:class:`~cadadapt.adaptation.setup.Setup`: association, junction chains,
orientation) and the smoothing factorisations, so an optimisation loop pays
only for the update.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from ..grid.carrier import SurfaceGrid
from ..tolerances import DEFAULT_TOLERANCES, Tolerances
from . import intersection
from .deform import deform_cad
from .result import Result, finish
from .setup import Setup
from .slots import positions
from .smooth import Smoothing

log = logging.getLogger(__name__)

__all__ = ["Adapter"]


class Adapter:
    """Reusable NURBS adaptation of one surface grid.

    Parameters
    ----------
    cad : CadModel
        The undeformed CAD the grid belongs to.
    grid : pyvista.DataSet or SurfaceGrid
        What :func:`cadadapt.load_grid`, :func:`cadadapt.mesh` or
        :func:`cadadapt.associate` return (associated here if it is not), or
        the carrier itself. Triangles and quads.
    tolerances : Tolerances

    Attributes
    ----------
    setup : Setup
        The set-up shared with the RBF method.
    smoothing : Smoothing
        The factorised spring systems of the faces the junction touches.
    """

    method = "nurbs"

    def __init__(self, cad, grid, *, tolerances: Tolerances = DEFAULT_TOLERANCES):
        self.setup = Setup.build(cad, grid, tolerances)
        t0 = time.perf_counter()
        self.smoothing = Smoothing.build(self.setup)
        self.setup.timings_s["setup"] += time.perf_counter() - t0

    @classmethod
    def from_arrays(cls, cad, points, cells, cad_face, cad_uv, cad_face2=None, cad_uv2=None, cad_face3=None,
                    cad_uv3=None, **kwargs):
        """The adapter of plain arrays: ``points`` (N, 3), ``cells`` (M, 3)
        triangles or (M, 4) quads, and the contract's association arrays."""
        return cls(cad, SurfaceGrid.from_arrays(points, cells, cad_face, cad_uv, cad_face2, cad_uv2, cad_face3,
                                                cad_uv3), **kwargs)

    @property
    def grid(self) -> SurfaceGrid:
        """The (undeformed) grid this adapter works on."""
        return self.setup.grid

    def adapt(self, deformations=None, *, deformed_cad=None, check: bool = True, volume=None,
              volume_options=None, volume_name: str = "volume grid", raise_invalid: bool = False,
              timings: dict | None = None) -> Result:
        """Adapt the grid to ``deformations`` (or to an already deformed CAD).

        Parameters
        ----------
        deformations : list of Deformation
        deformed_cad : CadModel, optional
            The CAD already deformed (instead of ``deformations``).
        check : bool
            Run the checks (validity unknown without them).
        volume : pyvista.DataSet, optional
            A volume grid whose wall nodes are this grid's vertices, moved
            with the adapted surface (:func:`cadadapt.adaptation.volume.propagate`).
        volume_options : RBFOptions, optional
        volume_name : str
            How messages name the volume grid (e.g. its file).
        raise_invalid : bool
            Raise :class:`AdaptationInvalid` instead of returning an invalid result.
        timings : dict, optional
            Seconds the caller spent before (loading, associating), reported with these.

        Returns
        -------
        Result
        """
        s = self.setup
        t = {}
        t0 = time.perf_counter()
        dcad = deformed_cad if deformed_cad is not None else deform_cad(s.cad, deformations or [])
        t["deform"] = time.perf_counter() - t0
        faces = s.grid.association.faces
        uv = np.array(s.grid.association.uv)
        moving = s.moving(dcad.deformed_faces)

        t1 = time.perf_counter()
        seams = intersection.close_seams(s, dcad, uv)
        inter_info = intersection.solve(s, dcad, uv, moving)
        inter_info["seams"] = seams
        t["intersection"] = time.perf_counter() - t1

        t2 = time.perf_counter()
        outside = self.smoothing.apply(s, dcad, uv, moving)
        points = positions(dcad, faces, uv) + s.offsets(dcad)     # the input's own offset where nothing moved
        t["smooth"] = time.perf_counter() - t2
        return finish(self, dcad, points, uv, inter_info, outside, moving, check=check, volume=volume,
                      volume_options=volume_options, volume_name=volume_name, raise_invalid=raise_invalid,
                      timings=t, before=timings, t_start=t0)
