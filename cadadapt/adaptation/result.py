"""What an adaptation returns (both methods, the API and the command line),
and the end both methods share: checks, volume, report."""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import AdaptationInvalid
from ..grid.carrier import Association, SurfaceGrid
from ..progress import stage
from .check import Report, build_report, check_surface

log = logging.getLogger(__name__)

__all__ = ["Result", "finish"]


@dataclass(frozen=True, eq=False)
class Result:
    """An adapted grid, the deformed CAD and the report.

    Attributes
    ----------
    surface : SurfaceGrid
        The adapted grid as the pipeline carries it: same vertices and cells
        (each of its own type) as the input, new points and (u, v).
    before : SurfaceGrid
        The grid it started from.
    cad : CadModel
        The deformed CAD.
    report : Report
        The contract's report (``report["valid"]`` works as on a dict;
        ``report.to_dict()`` gives the JSON).
    cad_distance : (N,) float or None
        Distance of every vertex to its deformed face(s), by projection
        (None when the checks were skipped).
    volume : pyvista.DataSet or None
        The volume grid moved with the surface, when one was given.
    adapter : Adapter or RBFAdapter or None
        The set-up that produced it, to reuse for further deformations.
    """

    surface: SurfaceGrid
    before: SurfaceGrid
    cad: object
    report: Report
    cad_distance: np.ndarray | None = field(default=None, repr=False)
    volume: object = field(default=None, repr=False)
    adapter: object = field(default=None, repr=False)

    @property
    def valid(self) -> bool:
        return bool(self.report.valid)

    @property
    def points(self) -> np.ndarray:
        """(N, 3) adapted vertices."""
        return self.surface.points

    @property
    def displacement(self) -> np.ndarray:
        """(N, 3) motion of every vertex."""
        return self.surface.points - self.before.points

    @functools.cached_property
    def grid(self):
        """The adapted grid as a ``pyvista.UnstructuredGrid``: the input's
        data kept, the association updated, and the point arrays
        ``displacement`` (N, 3) and ``cad_distance`` (N,) (model units)."""
        extra = {"displacement": self.displacement}
        if self.cad_distance is not None:
            extra["cad_distance"] = self.cad_distance
        return self.surface.to_pyvista(**extra)

    def plot(self, path=None, **kwargs):
        """Before/after pictures of the grid (pyvista); see :mod:`cadadapt.viz`."""
        from ..viz import render_before_after

        return render_before_after(self.before.to_pyvista(), self.grid, path=path, **kwargs)


def run_volume(adapter, result_points, volume, volume_options, volume_name, timings):
    """Move ``volume`` with the adapted surface (both methods); returns the
    moved grid, its report and its :class:`~cadadapt.adaptation.volume.VolumeMap`
    (kept as the adapter's ``volume_state`` for a jvp or vjp at the same
    point), or (None, None, None) without a volume."""
    if volume is None:
        return None, None, None
    from .volume import linearise

    setup = adapter.setup
    t0 = time.perf_counter()
    log.info("moving the volume grid (%d nodes) with the surface", volume.n_points)
    moved, info, vmap = linearise(volume, setup.grid.points, result_points, model_size=setup.cad.size,
                                  options=volume_options, tolerances=setup.tolerances, name=volume_name)
    adapter.volume_state = (volume, volume_options, volume_name, np.array(result_points), vmap)
    timings["volume"] = time.perf_counter() - t0
    return moved, info, vmap


def finish(adapter, dcad, points, uv, inter_info, outside, moving, *, check, volume, volume_options, volume_name,
           raise_invalid, timings, before, t_start, exempt=(), rbf=None, faces=None, derivatives=None) -> Result:
    """The end both methods share: the checks, the volume, the report, the result.

    ``timings`` are the method's own stages (seconds since ``t_start``);
    ``before`` what the caller spent first (loading, associating, set-up),
    counted in the total. ``faces`` (N, 3) are the working face slots
    where vertices changed face (:mod:`cadadapt.adaptation.handover`;
    default: the association's)."""
    s = adapter.setup
    surface_check = None
    if check:
        t3 = time.perf_counter()
        with stage("adapt", f"checking the adapted grid ({s.n_vertices:,} vertices)"):
            surface_check = check_surface(s, dcad, points, uv, inter_info, outside, moving, exempt=exempt,
                                          faces=faces)
        timings["check"] = time.perf_counter() - t3
    moved_volume, vol_info, vmap = run_volume(adapter, points, volume, volume_options, volume_name, timings)
    if vmap is not None and derivatives is not None:
        from .derivatives import _with_volume_report

        derivatives = _with_volume_report(derivatives, vmap)
    timings.setdefault("rbf", 0.0)
    timings.setdefault("volume", 0.0)
    timings["total"] = time.perf_counter() - t_start + sum((before or {}).values())
    report = build_report(s, adapter.method, dcad, inter_info, outside, surface_check, rbf=rbf, volume=vol_info,
                          timings_s={**(before or {}), **timings}, derivatives=derivatives)
    assoc = s.grid.association.with_uv(uv) if faces is None else Association.from_slots(faces, uv)
    after = s.grid.with_points(points, assoc)
    result = Result(after, s.grid, dcad, report,
                    cad_distance=surface_check.cad_distance if surface_check is not None else None,
                    volume=moved_volume, adapter=adapter)
    if raise_invalid and report.valid is False:
        raise AdaptationInvalid("; ".join(report.reasons), report)
    return result
