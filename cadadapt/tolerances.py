"""Every tolerance of cadadapt, in one frozen dataclass passed explicitly.

Distances are *relative to the model size* ``L`` (the diagonal of the CAD's
bounding box); :meth:`Tolerances.absolute` turns one into model units.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

__all__ = ["Tolerances", "DEFAULT_TOLERANCES"]


@dataclass(frozen=True)
class Tolerances:
    """Tolerances of every stage, relative to the model size L.

    Attributes
    ----------
    on_cad : float
        A vertex computed from (u, v) must lie this close to its face.
    association : float
        A vertex within this distance of a face is associated with it (point
        inversion); within this distance of two faces it gets both.
    off_cad_fraction : float
        Largest fraction of vertices allowed on no face before association
        refuses the grid.
    intersection : float
        Target of the intersection Newton, ``|P - Q| <= intersection * L``.
    sewing : float
        Sewing tolerance used to find shared edges of unsewn (IGES) faces.
    trim_boundary : float
        Width, relative to the face's (u, v) extent, of the band around a
        trimming loop inside which the point-in-face test counts as inside.
    trim_samples : int
        Points per trimming edge used to build the (u, v) boundary polygon.
    newton_max_iter : int
        Iteration cap of every Newton solve.
    linearisation : float
        A jvp or vjp with ``volume=`` reuses the volume's last linearisation
        (:class:`~cadadapt.adaptation.volume.VolumeMap`, its greedy
        reduction) when it was made at surface points this close to the
        jvp's: the RBF method's tangent replay re-projects to its own noise
        (~1e-10 L) and must use adapt's map, not a second one, for its vjp
        to stay the jvp's transpose; a map made this close differs by about
        this much relative, far below the derivatives' 1e-6.
    """

    on_cad: float = 1e-10
    association: float = 1e-5
    off_cad_fraction: float = 1e-3
    intersection: float = 1e-10
    sewing: float = 1e-6
    trim_boundary: float = 1e-9
    trim_samples: int = 64
    newton_max_iter: int = 50
    linearisation: float = 1e-8

    def absolute(self, name: str, model_size: float) -> float:
        """Tolerance ``name`` in model units for a model of size ``model_size``."""
        return float(getattr(self, name)) * float(model_size)

    def with_(self, **changes) -> "Tolerances":
        """A copy with some fields changed."""
        return replace(self, **changes)


DEFAULT_TOLERANCES = Tolerances()
