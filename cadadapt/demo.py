"""``cadadapt demo``: the main job on the bundled F6-like wing-body.

Meshes the model at the paper's scale (56,000 vertices), applies the paper's
bump to the upper inboard wing patch (an amplitude that about doubles the
patch's distance to the chord at the junction), adapts the grid with both
methods (NURBS, section 2; RBF, section 3, with the fuselage put back on its
CAD) and the paper's plain RBF for comparison, and writes the grids, the
reports, the pictures (the paper's figures 3-6, distance to the CAD,
displacement, quality) and one HTML page showing them with the figures.
"""

from __future__ import annotations

import html
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from .files import atomic_write_text, json_default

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
    from .adaptation.deform import parse_deformations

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

    Returns
    -------
    dict
        Model, grid, bump, per-method figures (``summary["methods"]``), the
        side-by-side table, the pictures and whether any came out blank.
    """
    from tqdm import tqdm

    from .api import adapt, comparison_table, mesh
    from .cad import load_cad
    from .grid import save_grid
    from .viz import (compare_fields, is_blank, parametric_before_after, quality_histograms,
                      render_before_after, render_grid)

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n = vertices or (6000 if coarse else 56000)
    steps = ["load the CAD", f"mesh ({n:,} vertices)", "adapt (NURBS)", "adapt (RBF)", "adapt (plain RBF)",
             "pictures", "write"]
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
    grid, mesh_stats = mesh(cad, vertices=n, return_report=True)
    bar.update()
    deformations, amplitude = paper_bump(cad)
    results = {}
    for k, (label, method, reproject) in enumerate((("NURBS", "nurbs", True), ("RBF", "rbf", True),
                                                    ("plain RBF (paper)", "rbf", False)), start=2):
        step(k)
        results[label] = adapt(grid, cad, deformations, method=method, reproject=reproject)
        bar.update()

    step(5)
    nurbs, rbf = results["NURBS"], results["RBF"]
    fus = cad.components.get("fuselage", [])
    junction = np.asarray(grid.points)[np.isin(grid.point_data["cad_face2"], fus)
                                       & (grid.point_data["cad_face"] == 0)]
    focus = junction.mean(axis=0) if len(junction) else None
    # Close enough to see the cells at any grid size (5x suits 6,000 vertices).
    zoom = 5.0 * min(3.0, max(1.0, (grid.n_points / 6000) ** 0.5))
    fuselage_only = {label: _faces_only(r.grid, fus) for label, r in results.items()}
    fuselage_before = _faces_only(grid, fus)
    pics = {
        "model_grid.png": (render_grid(grid, out / "model_grid.png", view=((-0.45, 1.0, 0.8), (0, 0, 1)),
                                       zoom=1.3, title=f"F6-like wing-body, {grid.n_points:,} vertices"),
                           "The bundled F6-like wing-body and its grid, coloured by CAD face (the paper's figure 2)."),
        "junction_before_after.png": (
            render_before_after(grid, {"NURBS": nurbs.grid, "RBF": rbf.grid}, out / "junction_before_after.png",
                                focus=focus, zoom=zoom),
            "The junction before (figure 3), adapted by NURBS (figure 4) and by RBF (figure 6)."),
        "cad_distance_nurbs_rbf.png": (
            compare_fields({k: fuselage_only[k] for k in results}, "cad_distance", out / "cad_distance_nurbs_rbf.png",
                           log_scale=True, floor=1e-16 * cad.size, focus=focus, zoom=0.6 * zoom,
                           view=((-0.3, 0.8, 1.0), (0, 0, 1))),
            "Distance of the fuselage vertices to the fuselage CAD: NURBS, RBF re-projected, and the paper's "
            "plain RBF (which moves the fuselage off its CAD)."),
        "displacement_nurbs_rbf.png": (
            compare_fields({"NURBS": nurbs.grid, "RBF": rbf.grid}, "displacement", out / "displacement_nurbs_rbf.png",
                           focus=focus, zoom=0.6 * zoom, view=((-0.3, 0.8, 1.0), (0, 0, 1))),
            "Vertex displacement, NURBS and RBF, in one colour range."),
        "quality_histograms.png": (
            quality_histograms({"before": fuselage_before, "NURBS": fuselage_only["NURBS"],
                                "RBF": fuselage_only["RBF"]}, out / "quality_histograms.png",
                               title="fuselage cells: minimum angle"),
            "Minimum angle of the fuselage cells before and after, both methods."),
    }
    a = grid.point_data
    tri = grid.cells.reshape(-1, 4)[:, 1:]
    wing = cad.components.get("wing", [])
    pairs = np.c_[a["cad_face"], a["cad_face2"]]
    junction_faces = sorted({int(f) for f in fus
                             if np.any(np.isin(pairs[:, 0], wing) & (pairs[:, 1] == f))
                             or np.any((pairs[:, 0] == f) & np.isin(pairs[:, 1], wing))})
    for f in junction_faces:
        for label, r in (("NURBS", nurbs), ("RBF", rbf)):
            b = r.grid.point_data
            name = f"fuselage_face{f}_uv_{label.lower()}.png"
            pics[name] = (parametric_before_after(
                f, tri, a["cad_uv"], b["cad_uv"], a["cad_face"], out / name, face2_of_vertex=a["cad_face2"],
                uv2_before=a["cad_uv2"], uv2_after=b["cad_uv2"],
                title=f"fuselage face {f} in its own (u, v), before and after {label} (the paper's figure 5); "
                      "red: intersection vertices"),
                f"The fuselage grid in its own (u, v) before and after {label} (figure 5).")
    blank = sorted(name for name in pics if is_blank(out / name))
    if blank:
        log.warning("demo: blank pictures: %s", ", ".join(blank))
    bar.update()

    step(6)
    save_grid(grid, out / "grid_baseline.vtu")
    files = {"NURBS": "nurbs", "RBF": "rbf", "plain RBF (paper)": "rbf_plain"}
    for label, r in results.items():
        save_grid(r.grid, out / f"grid_{files[label]}.vtu")
        atomic_write_text(out / f"report_{files[label]}.json",
                          json.dumps(r.report, indent=2, default=json_default) + "\n")
    table = comparison_table({k: r.report for k, r in results.items()})
    L = cad.size
    methods = {}
    for label, r in results.items():
        rep = r.report
        pc = rep["cad_deviation"]["per_component"]
        methods[files[label]] = {
            "valid": rep["valid"], "reasons": rep["reasons"], "notes": rep.get("notes", []),
            "cad_deviation_over_L": rep["cad_deviation"]["max_over_L"],
            "fuselage_deviation_over_L": pc.get("fuselage", 0.0) / L,
            "intersection_residual_over_L": rep["intersection"]["max_residual"] / L,
            "n_inverted": rep["quality"]["n_inverted"], "n_covered": rep["n_covered"],
            "seconds": rep["timings_s"]["total"] - rep["timings_s"].get("load_cad", 0.0),
        }
    summary = {
        "model": str(path), "n_faces": cad.n_faces, "components": cad.components, "model_size": L,
        "n_vertices": int(grid.n_points), "mesh_seconds": mesh_stats["seconds"],
        "mesh_max_cad_deviation_over_L": mesh_stats["max_cad_deviation_over_L"],
        "bump_amplitude": amplitude, "methods": methods, "table": table,
        # Kept from the first version of the demo (scripts read them).
        "nurbs": {k: nurbs.report[k] for k in ("valid", "reasons", "n_covered", "max_gap")},
        "nurbs_cad_deviation_over_L": nurbs.report["cad_deviation"]["max_over_L"],
        "nurbs_intersection_residual_over_L": nurbs.report["intersection"]["max_residual"] / L,
        "pictures": list(pics), "blank_pictures": blank,
        "total_seconds": time.perf_counter() - t0,
    }
    atomic_write_text(out / "demo.json", json.dumps(summary, indent=2, default=json_default) + "\n")
    atomic_write_text(out / "index.html", _html(summary, {k: v[1] for k, v in pics.items()}))
    bar.update()
    bar.close()
    return summary


def _faces_only(grid, faces):
    """The cells of ``grid`` on ``faces`` (by the cell array ``cad_cell_face``,
    else by their vertices' first face), as a new grid."""
    cd = grid.cell_data
    if "cad_cell_face" in cd:
        keep = np.isin(np.asarray(cd["cad_cell_face"]), faces)
    else:
        tri = grid.cells.reshape(-1, 4)[:, 1:]
        keep = np.all(np.isin(np.asarray(grid.point_data["cad_face"])[tri], faces)
                      | np.isin(np.asarray(grid.point_data["cad_face2"])[tri], faces), axis=1)
    return grid.extract_cells(np.flatnonzero(keep))


def _html(s: dict, captions: dict) -> str:
    esc = html.escape
    L = s["model_size"]
    facts = [
        ("model", f"{Path(s['model']).name}: {s['n_faces']} faces, components "
                  + ", ".join(f"{k} {v}" for k, v in s["components"].items()) + f"; L = {L:.1f} mm"),
        ("grid", f"{s['n_vertices']:,} vertices, meshed in {s['mesh_seconds']:.1f} s, on the CAD to "
                 f"{s['mesh_max_cad_deviation_over_L']:.1e} L"),
        ("deformation", f"sine bump of {s['bump_amplitude']:.2f} mm on the upper inboard patch (eq. 18), "
                        "tapered spanwise; the fuselage is fixed"),
        ("demo", f"{s['total_seconds']:.0f} s in all"),
    ]
    if s["blank_pictures"]:
        facts.append(("blank pictures", ", ".join(s["blank_pictures"])))
    fact_rows = "\n".join(f"<tr><th>{esc(k)}</th><td>{esc(v)}</td></tr>" for k, v in facts)
    head, *rows = s["table"]
    cmp_rows = "<tr>" + "".join(f"<th>{esc(h)}</th>" for h in head) + "</tr>\n" + "\n".join(
        "<tr>" + f"<th>{esc(r[0])}</th>" + "".join(f"<td>{esc(c)}</td>" for c in r[1:]) + "</tr>" for r in rows)
    notes = "".join(f"<li>{esc(label)}: {esc(n)}</li>" for label, m in s["methods"].items() for n in m["notes"])
    imgs = "\n".join(f'<figure><img src="{p}" style="max-width:100%"><figcaption>{esc(c)}</figcaption></figure>'
                     for p, c in captions.items())
    return ("<!doctype html><html><head><meta charset='utf-8'><title>cadadapt demo</title>"
            "<style>body{font-family:sans-serif;max-width:1500px;margin:auto;padding:0 1em}"
            "th{text-align:left;padding-right:1em}td{padding-right:1.5em}table{border-collapse:collapse;margin:1em 0}"
            "tr:nth-child(even){background:#f3f3f3}figure{margin:2em 0}</style></head><body>"
            "<h1>cadadapt demo: F6-like wing-body, NURBS and RBF adaptation</h1>"
            f"<table>{fact_rows}</table><h2>The two methods side by side</h2><table>{cmp_rows}</table>"
            f"<ul>{notes}</ul><h2>Pictures</h2>{imgs}</body></html>\n")
