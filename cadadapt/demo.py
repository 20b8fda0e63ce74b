"""``cadadapt demo``: the main job on the bundled F6-like wing-body.

Meshes the model at the paper's scale (56,000 vertices), applies the paper's
bump to the upper inboard wing patch (an amplitude that about doubles the
patch's distance to the chord at the junction), adapts the grid with the
NURBS method, and writes the grids, the report, the pictures and one HTML
page showing them with the figures. (The RBF method is not in this version
yet; the page says so.)
"""

from __future__ import annotations

import html
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from ._io import atomic_write_text, json_default

log = logging.getLogger(__name__)

__all__ = ["bundled_model", "paper_bump", "run_demo"]

_MODELS = Path(__file__).resolve().parents[1] / "step_models"


def bundled_model(coarse: bool = False) -> Path:
    """Path of the bundled F6-like wing-body STEP file."""
    path = _MODELS / ("f6_wingbody_coarse.step" if coarse else "f6_wingbody.step")
    if not path.is_file():
        from .errors import InputFileNotFound

        raise InputFileNotFound(f"{path}: the bundled model is missing (install cadadapt from "
                                "its source tree, where step_models/ sits beside the package)")
    return path


def paper_bump(cad, face: int = 0, scale: float = 1.0):
    """The paper's bump (eq. 18, sine profile, spanwise taper) on ``face``,
    with the amplitude that about doubles the patch's distance to the chord
    where it meets the fuselage. Returns (deformations, amplitude)."""
    from .deform import parse_deformations

    f = cad.faces[face]
    u = np.linspace(0, 1, 401)
    p = f.evaluate(np.c_[u, np.full_like(u, f.uv_bounds[2])])
    chord = (p[-1] - p[0]) / np.linalg.norm(p[-1] - p[0])
    dist = float(np.linalg.norm(np.cross(p - p[0], chord), axis=1).max())
    y = f.poles[..., 1]
    weight = 1.0 - (p[0, 1] - y.min()) / np.ptp(y)
    amplitude = scale * dist / weight
    spec = {"deform": [{"kind": "bump", "faces": [face], "amplitude": amplitude, "direction": [0, 0, 1],
                        "chord_axis": [1, 0, 0], "profile": "sine", "taper_axis": [0, 1, 0]}]}
    return parse_deformations(spec, source="demo bump"), amplitude


def run_demo(out_dir="cadadapt_demo", *, coarse: bool = False, vertices: int | None = None,
             progress: bool | None = None) -> dict:
    """Run the demo; return its summary (also written to ``out_dir``).

    Parameters
    ----------
    out_dir : path
        Output folder (created).
    coarse : bool
        The small coarse model and 6,000 vertices (fast tests).
    vertices : int, optional
        Grid size (default 56,000, the paper's scale; 6,000 when coarse).
    progress : bool, optional
        Show a progress bar (default: when stderr is a terminal).
    """
    from tqdm import tqdm

    from .api import adapt, mesh
    from .cad import load_cad
    from .grid import save_grid
    from .viz import parametric_before_after, render_before_after, render_grid

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n = vertices or (6000 if coarse else 56000)
    steps = ["load the CAD", f"mesh ({n:,} vertices)", "adapt (NURBS)", "pictures", "write"]
    bar = tqdm(total=len(steps), desc="cadadapt demo", unit="step", file=sys.stderr,
               disable=not (sys.stderr.isatty() if progress is None else progress))
    t0 = time.perf_counter()

    def step(k):
        bar.set_postfix_str(steps[k])
        log.info("demo: %s", steps[k])

    step(0)
    path = bundled_model(coarse)
    cad = load_cad(path)
    bar.update()
    step(1)
    grid = mesh(cad, vertices=n)
    mesh_stats = grid._cadadapt_stats
    bar.update()
    step(2)
    deformations, amplitude = paper_bump(cad)
    res = adapt(grid, cad, deformations, method="nurbs")
    bar.update()
    step(3)
    fus = cad.components.get("fuselage", [])
    junction = np.asarray(res.grid.points)[np.isin(res.grid.point_data["cad_face2"], fus)
                                           & (res.grid.point_data["cad_face"] == 0)]
    focus = junction.mean(axis=0) if len(junction) else None
    pics = {
        "model_grid.png": render_grid(grid, out / "model_grid.png", view=((-0.45, 1.0, 0.8), (0, 0, 1)), zoom=1.3,
                                      title=f"F6-like wing-body, {grid.n_points:,} vertices"),
        "junction_before_after.png": render_before_after(grid, res.grid, out / "junction_before_after.png",
                                                         focus=focus, zoom=5.0),
    }
    a, b = grid.point_data, res.grid.point_data
    tri = res.grid.cells.reshape(-1, 4)[:, 1:]
    wing = cad.components.get("wing", [])
    pairs = np.c_[a["cad_face"], a["cad_face2"]]
    junction_faces = sorted({int(f) for f in fus
                             if np.any(np.isin(pairs[:, 0], wing) & (pairs[:, 1] == f))
                             or np.any((pairs[:, 0] == f) & np.isin(pairs[:, 1], wing))})
    for f in junction_faces:
        name = f"fuselage_face{f}_uv.png"
        pics[name] = parametric_before_after(
            f, tri, a["cad_uv"], b["cad_uv"], a["cad_face"], out / name, face2_of_vertex=a["cad_face2"],
            uv2_before=a["cad_uv2"], uv2_after=b["cad_uv2"],
            title="fuselage grid in its own (u, v) (the paper's figure 5); red: intersection vertices")
    bar.update()
    step(4)
    save_grid(grid, out / "grid_baseline.vtu")
    save_grid(res.grid, out / "grid_nurbs.vtu")
    report = res.report
    atomic_write_text(out / "report_nurbs.json", json.dumps(report, indent=2, default=json_default) + "\n")
    summary = {
        "model": str(path), "n_faces": cad.n_faces, "components": cad.components, "model_size": cad.size,
        "n_vertices": int(grid.n_points), "mesh_seconds": mesh_stats["seconds"],
        "mesh_max_cad_deviation_over_L": mesh_stats["max_cad_deviation_over_L"],
        "bump_amplitude": amplitude, "nurbs": {k: report[k] for k in ("valid", "reasons", "n_covered", "max_gap")},
        "nurbs_cad_deviation_over_L": report["cad_deviation"]["max_over_L"],
        "nurbs_intersection_residual_over_L": report["intersection"]["max_residual"] / cad.size,
        "pictures": sorted(pics),
        "total_seconds": time.perf_counter() - t0,
    }
    atomic_write_text(out / "demo.json", json.dumps(summary, indent=2, default=json_default) + "\n")
    atomic_write_text(out / "index.html", _html(summary, report))
    bar.update()
    bar.close()
    return summary


def _html(s: dict, r: dict) -> str:
    q = r["quality"]
    rows = [
        ("grid", f"{s['n_vertices']:,} vertices, meshed in {s['mesh_seconds']:.1f} s, on the CAD to "
                 f"{s['mesh_max_cad_deviation_over_L']:.1e} L"),
        ("deformation", f"sine bump of {s['bump_amplitude']:.2f} mm on the upper inboard patch (eq. 18), "
                        "tapered spanwise"),
        ("valid", f"{r['valid']} {'; '.join(r['reasons'])}"),
        ("CAD deviation", f"{r['cad_deviation']['max_over_L']:.1e} L"),
        ("intersection", f"{r['intersection']['n_vertices']} vertices, |P - Q| max "
                         f"{r['intersection']['max_residual'] / s['model_size']:.1e} L, "
                         f"{r['intersection']['max_iterations']} iterations"),
        ("inverted / covered", f"{q['n_inverted']} / {r['n_covered']}"),
        ("minimum angle", f"{q['before']['min_angle_deg']:.2f} -> {q['after']['min_angle_deg']:.2f} deg "
                          f"(1st percentile {q['before']['p01_min_angle_deg']:.1f} -> "
                          f"{q['after']['p01_min_angle_deg']:.1f})"),
        ("time", f"adaptation {r['timings_s']['total']:.2f} s; demo {s['total_seconds']:.0f} s"),
        ("RBF method", "not in this version yet"),
    ]
    table = "\n".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    imgs = "\n".join(f'<figure><img src="{p}" style="max-width:100%"><figcaption>{html.escape(p)}</figcaption>'
                     f"</figure>" for p in s["pictures"])
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>cadadapt demo</title>"
            f"<style>body{{font-family:sans-serif;max-width:1400px;margin:auto}}th{{text-align:left;padding-right:1em}}"
            f"</style></head><body><h1>cadadapt demo: F6-like wing-body, NURBS adaptation</h1>"
            f"<table>{table}</table>{imgs}</body></html>\n")
