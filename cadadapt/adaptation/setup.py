"""What both adaptation methods reuse for one associated surface grid.

:class:`Setup` is built once per (CAD, grid): the grid carrier, each
vertex's components, the moving intersection's vertices ordered into chains,
the cells' orientation against the CAD normals and the undeformed quality.
The NURBS and RBF methods each hold one (composition); an optimisation loop
that adapts the same grid many times pays for it once.

The plain functions below evaluate slot arrays on a (possibly deformed) CAD;
every stage calls them instead of looping over faces itself.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from ..grid.carrier import SurfaceGrid
from ..grid.cells import normal_signs
from ..tolerances import DEFAULT_TOLERANCES, Tolerances
from .intersection import Junction

log = logging.getLogger(__name__)

__all__ = ["Setup", "as_surface_grid", "evaluate_slot", "positions"]


def evaluate_slot(cad, faces: np.ndarray, uv: np.ndarray, slot: int, idx: np.ndarray) -> np.ndarray:
    """S(u, v) of vertices ``idx`` on the face in their slot ``slot``.

    Parameters
    ----------
    cad : CadModel
    faces : (N, K) int
    uv : (N, K, 2) float
    slot : int
    idx : (n,) int
        Vertices that all have a face in that slot.

    Returns
    -------
    (n, 3) float
    """
    out = np.empty((len(idx), 3))
    f = faces[idx, slot]
    for face in np.unique(f):
        sel = f == face
        out[sel] = cad.faces[int(face)].evaluate(uv[idx[sel], slot])
    return out


def positions(cad, faces: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Vertex positions from their (u, v): S on their face, the mean of
    S over their faces where they carry several (the parameter pairs of an
    edge or corner agree to the intersection tolerance).

    Returns
    -------
    (N, 3) float
    """
    n_faces = (faces >= 0).sum(axis=1)
    total = np.zeros((len(faces), 3))
    for slot in range(faces.shape[1]):
        idx = np.flatnonzero(faces[:, slot] >= 0)
        if len(idx):
            total[idx] += evaluate_slot(cad, faces, uv, slot, idx)
    return total / np.maximum(n_faces, 1)[:, None]


def as_surface_grid(grid, cad, tolerances: Tolerances = DEFAULT_TOLERANCES) -> tuple[SurfaceGrid, float]:
    """The carrier of what the user holds, associated with ``cad``.

    Parameters
    ----------
    grid : SurfaceGrid or pyvista.DataSet
        A grid from :func:`cadadapt.load_grid`, :func:`cadadapt.mesh` or
        :func:`cadadapt.associate`, or the carrier itself. A grid without an
        association, or with vertices on no face, is associated by point
        inversion first.
    cad : CadModel

    Returns
    -------
    SurfaceGrid, float
        The carrier and the seconds spent associating (0 when it came associated).
    """
    carrier = grid if isinstance(grid, SurfaceGrid) else SurfaceGrid.from_pyvista(grid)
    if carrier.association.on_cad.all():
        return carrier, 0.0
    from .associate import invert_points

    t0 = time.perf_counter()
    log.info("associating %d vertices with the CAD (point inversion)", carrier.n_vertices)
    inv = invert_points(cad, carrier.points, tolerances=tolerances)
    return carrier.with_points(carrier.points, inv.association), time.perf_counter() - t0


@dataclass(frozen=True, eq=False)
class Setup:
    """The set-up of one associated grid, shared by the NURBS and RBF methods.

    Attributes
    ----------
    cad : CadModel
        The undeformed CAD the grid is associated with.
    grid : SurfaceGrid
        Every vertex on a face.
    tolerances : Tolerances
    face_component : (F,) object
        Component name of each face.
    junction : Junction
        The vertices on two faces of different components, in chains.
    orientation : (T,) float
        Sign of each triangle's normal against the CAD normal, undeformed.
    quality : dict
        Cell quality of the undeformed grid (:func:`cadadapt.grid.cells.quality`).
    timings_s : dict
        ``associate`` (0 when the grid came associated) and ``setup``.
    """

    cad: object
    grid: SurfaceGrid
    tolerances: Tolerances
    face_component: np.ndarray
    junction: Junction
    orientation: np.ndarray
    quality: dict
    timings_s: dict

    @classmethod
    def build(cls, cad, grid, tolerances: Tolerances = DEFAULT_TOLERANCES) -> "Setup":
        """Set up ``grid`` (anything :func:`as_surface_grid` takes) on ``cad``."""
        carrier, t_assoc = as_surface_grid(grid, cad, tolerances)
        t0 = time.perf_counter()
        assoc = carrier.association
        if assoc.faces.max(initial=-1) >= cad.n_faces:
            from ..errors import GridReadError

            i = int(np.flatnonzero((assoc.faces >= cad.n_faces).any(axis=1))[0])
            raise GridReadError(f"the grid's association names face {int(assoc.faces[i].max())} at vertex {i}, "
                                f"but the CAD has faces 0..{cad.n_faces - 1}; re-associate it with "
                                "`cadadapt associate`")
        face_component = np.array([f.component for f in cad.faces], dtype=object)
        junction = Junction.build(carrier, face_component)
        orientation = normal_signs(cad, carrier.points, carrier.triangles, assoc.faces, assoc.uv)
        quality = carrier.quality()
        return cls(cad, carrier, tolerances, face_component, junction, orientation, quality,
                   {"associate": t_assoc, "setup": time.perf_counter() - t0})

    @property
    def n_vertices(self) -> int:
        return self.grid.n_vertices

    def vertex_components(self, slot: int) -> np.ndarray:
        """(N,) object: component of each vertex's face in ``slot`` (None where empty)."""
        f = self.grid.association.faces[:, slot]
        out = np.full(len(f), None, dtype=object)
        out[f >= 0] = self.face_component[f[f >= 0]]
        return out

    def moving(self, deformed_faces) -> np.ndarray:
        """The junction vertices with a deformed face on one side: the part
        of the intersection that moves."""
        j = self.junction.vertices
        faces = self.grid.association.faces[j]
        return j[np.isin(faces, np.asarray(list(deformed_faces), dtype=int)).any(axis=1)]
