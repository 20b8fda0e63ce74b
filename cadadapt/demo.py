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
import time
from pathlib import Path

import numpy as np
from dataclasses import dataclass

from .files import atomic_write_text, json_default
from .progress import showing, stage

log = logging.getLogger(__name__)

__all__ = ["bundled_model", "paper_bump", "run_demo", "JunctionBump", "junction_bump", "junction_faces"]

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
        Show the demo's steps once it has run 2 s (:mod:`cadadapt.progress`):
        True a bar, False nothing; default a bar on a terminal or in Jupyter,
        else lines of the ``cadadapt.progress`` logger.

    Returns
    -------
    dict
        Model, grid, bump, per-method figures (``summary["methods"]``), the
        side-by-side table, the pictures and whether any came out blank.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n = vertices or (6000 if coarse else 56000)
    steps = ["load the CAD", f"mesh ({n:,} vertices)", "adapt (NURBS)", "adapt (RBF)", "adapt (plain RBF)",
             "pictures", "write"]
    # The demo's steps in one bar (or its lines in a pipe); the long steps
    # inside (gmsh, the set-ups, the checks) show themselves under it.
    with showing(progress), stage("demo", steps[0], total=len(steps)) as st:
        return _demo(out, coarse, n, steps, st)


def _demo(out: Path, coarse: bool, n: int, steps: list, st) -> dict:
    """:func:`run_demo`'s work, its steps shown by ``st``."""
    from .api import adapt, comparison_table, mesh
    from .cad import load_cad
    from .grid import save_grid
    from . import viz
    from .viz import (compare_fields, is_blank, parametric_before_after, quality_histograms,
                      render_before_after, render_grid)

    t0 = time.perf_counter()

    def step(k):
        st.advance(steps[k], n=k - st.n)

    step(0)
    path = bundled_model(coarse)
    cad = load_cad(path)
    step(1)
    grid, mesh_stats = mesh(cad, vertices=n, return_report=True)
    deformations, amplitude = paper_bump(cad)
    results = {}
    for k, (label, method, reproject) in enumerate((("NURBS", "nurbs", True), ("RBF", "rbf", True),
                                                    ("plain RBF (paper)", "rbf", False)), start=2):
        step(k)
        results[label] = adapt(grid, cad, deformations, method=method, reproject=reproject)

    step(5)
    nurbs, rbf = results["NURBS"], results["RBF"]
    fus = cad.components.get("fuselage", [])
    junction = np.asarray(grid.points)[np.isin(grid.point_data["cad_face2"], fus)
                                       & (grid.point_data["cad_face"] == 0)]
    bump = junction_bump(cad, 0)
    view = viz.view_of(junction if len(junction) else bump.junction, bump.direction, bump.taper_axis,
                       along=bump.chord_axis)
    overall = viz.View(focus=np.asarray(grid.center), direction=view.direction, up=view.up)
    comps = cad.components
    fuselage_only = {label: faces_only(r.grid, fus) for label, r in results.items()}
    fuselage_before = faces_only(grid, fus)
    pics = {
        "model_grid.png": (render_grid(grid, out / "model_grid.png", view=overall, components=comps,
                                       title=f"F6-like wing-body, {grid.n_points:,} vertices"),
                           "The bundled F6-like wing-body and its grid, coloured by component (the paper's figure 2)."),
        "junction_before_after.png": (
            render_before_after(grid, {"NURBS": nurbs.grid, "RBF": rbf.grid}, out / "junction_before_after.png",
                                view=view, components=comps, inset=True),
            "The junction before (figure 3), adapted by NURBS (figure 4) and by RBF (figure 6); the inset shows "
            "where on the aircraft (red)."),
        "cad_distance_nurbs_rbf.png": (
            compare_fields({k: fuselage_only[k] for k in results}, "cad_distance", out / "cad_distance_nurbs_rbf.png",
                           log_scale=True, floor=1e-16 * cad.size, view=view, units=cad.units, inset=grid,
                           components=comps),
            "Distance of the fuselage vertices to the fuselage CAD: NURBS, RBF re-projected, and the paper's "
            "plain RBF (which moves the fuselage off its CAD)."),
        "displacement_nurbs_rbf.png": (
            compare_fields({"NURBS": nurbs.grid, "RBF": rbf.grid}, "displacement", out / "displacement_nurbs_rbf.png",
                           view=view, units=cad.units, inset=True, components=comps),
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
                uv2_before=a["cad_uv2"], uv2_after=b["cad_uv2"], intersection_faces=wing,
                title=f"fuselage face {f} in its own (u, v), before and after {label} (the paper's figure 5)"),
                f"The fuselage grid in its own (u, v) before and after {label} (figure 5).")
    blank = sorted(name for name in pics if is_blank(out / name))
    # The same junction, rotatable in a browser (vtk.js, self-contained), when trame-pyvista is there.
    interactive = None
    try:
        interactive = viz.export_html(render_before_after(grid, {"NURBS": nurbs.grid, "RBF": rbf.grid}, view=view,
                                                          components=comps), out / "junction_3d.html").name
    except ImportError as err:
        log.info("demo: no interactive page (%s)", err)
    if blank:
        log.warning("demo: blank pictures: %s", ", ".join(blank))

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
        "pictures": list(pics), "blank_pictures": blank, "interactive": interactive,
        "total_seconds": time.perf_counter() - t0,
    }
    atomic_write_text(out / "demo.json", json.dumps(summary, indent=2, default=json_default) + "\n")
    atomic_write_text(out / "index.html", _html(summary, {k: v[1] for k, v in pics.items()}))
    st.advance(n=1)
    return summary


def faces_only(grid, faces):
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
    if s.get("interactive"):
        imgs = (f'<p><a href="{esc(s["interactive"])}">The junction in 3D</a> (rotate, zoom: one self-contained '
                'page, opens offline)</p>\n' + imgs)
    return ("<!doctype html><html><head><meta charset='utf-8'><title>cadadapt demo</title>"
            "<style>body{font-family:sans-serif;max-width:1500px;margin:auto;padding:0 1em}"
            "th{text-align:left;padding-right:1em}td{padding-right:1.5em}table{border-collapse:collapse;margin:1em 0}"
            "tr:nth-child(even){background:#f3f3f3}figure{margin:2em 0}</style></head><body>"
            "<h1>cadadapt demo: F6-like wing-body, NURBS and RBF adaptation</h1>"
            f"<table>{fact_rows}</table><h2>The two methods side by side</h2><table>{cmp_rows}</table>"
            f"<ul>{notes}</ul><h2>Pictures</h2>{imgs}</body></html>\n")


# ----------------------------------------------------------------------------
# A bump and a camera chosen from the model (the notebook on a user's file)
# ----------------------------------------------------------------------------

#: Components of the domain's boundary: never the one a bump deforms.
DOMAIN_BOUNDARY = ("farfield", "symmetry")


@dataclass(frozen=True)
class JunctionBump:
    """The paper's bump (eq. 18) placed on one face where it meets a fixed
    component, with every axis taken from the geometry.

    Attributes
    ----------
    face : int
        The deformed face.
    component : str
        Its component (it moves; every other component is fixed).
    fixed_faces : tuple of int
        The faces of other components it shares an intersection edge with.
    junction : (k, 3) float
        Samples along those intersection edges.
    chord_axis : (3,) float
        Unit principal direction of ``junction`` (the chord at a wing root).
    direction : (3,) float
        Unit displacement direction: the face's outward normal along the
        junction, made orthogonal to ``chord_axis``.
    taper_axis : (3,) float
        Unit direction from the junction into the face, orthogonal to the two
        others: the bump is largest at the junction and fades away from it.
    chord : float
        Extent of ``junction`` along ``chord_axis`` (model units).
    profile : str
        ``"sine"`` (leading and trailing edges stay) when the face's rows of
        poles along the chord have at least 4 poles, else ``"linear"`` (a
        row of 2 or 3 poles, a cylinder's straight side: the sine would move
        none of them).
    """

    face: int
    component: str
    fixed_faces: tuple
    junction: np.ndarray
    chord_axis: np.ndarray
    direction: np.ndarray
    taper_axis: np.ndarray
    chord: float
    profile: str

    def spec(self, fraction: float) -> dict:
        """The deformation spec (a dict, as a TOML file reads) of a sine bump
        whose amplitude is ``fraction`` of the chord."""
        return {"deform": [{"kind": "bump", "faces": [self.face], "amplitude": float(fraction * self.chord),
                            "direction": self.direction.tolist(), "chord_axis": self.chord_axis.tolist(),
                            "profile": self.profile, "taper_axis": self.taper_axis.tolist()}]}


def _fixed_intersections(cad, face: int):
    """The intersection edges of ``face`` with faces of other components."""
    comp = cad.faces[face].component
    return [e for e in cad.shared_edges if e.kind == "intersection" and face in e.faces
            and cad.faces[e.other(face)].component != comp]


def junction_faces(cad) -> dict:
    """Faces that meet a fixed component along an intersection edge, outside
    the domain's boundary: ``{face: total length of those edges}``, in the
    order :func:`junction_bump` prefers them. Empty when no component meets
    another (one body alone: no deformation moves an intersection).

    Preferred first: faces of a component that does not meet the domain's
    boundary (a wing on a fuselage, not the fuselage on the symmetry plane),
    then the longest junction; among faces within 5 % of it, the one whose
    normal along the junction points most along +z (the upper surface, in
    aircraft axes).
    """
    scores = {}
    for f in range(cad.n_faces):
        comp = cad.faces[f].component
        if comp in DOMAIN_BOUNDARY:
            continue
        edges = _fixed_intersections(cad, f)
        if edges:
            uv = np.concatenate([e.uv[e.side(f)] for e in edges])
            scores[f] = (float(sum(e.length for e in edges)), float(cad.faces[f].normal(uv)[:, 2].mean()))
    touches_boundary = {cad.faces[f].component for f in scores
                        if any(cad.faces[e.other(f)].component in DOMAIN_BOUNDARY
                               for e in _fixed_intersections(cad, f))}
    inner = {f for f in scores if cad.faces[f].component not in touches_boundary}
    longest = {grp: max((scores[f][0] for f in scores if (f in inner) == grp), default=0.0) for grp in (True, False)}
    order = sorted(scores, key=lambda f: (f not in inner, scores[f][0] < 0.95 * longest[f in inner],
                                          -scores[f][1], -scores[f][0]))
    return {f: scores[f][0] for f in order}


def _unit(v):
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def _sign_fixed(v):
    """``v`` or ``-v``: its largest coordinate positive (a deterministic sign)."""
    return v if v[np.argmax(np.abs(v))] >= 0 else -v


def junction_bump(cad, face: int | None = None) -> JunctionBump:
    """Place the paper's bump on ``face`` (default: the face with the longest
    intersection with a fixed component, :func:`junction_faces`).

    Raises
    ------
    UserInputError
        ``face`` is not a face of the model, or meets no fixed component
        (the message lists the faces that do), or the model has none.
    """
    from .errors import UserInputError

    candidates = junction_faces(cad)
    if face is None:
        if not candidates:
            raise UserInputError(
                f"{cad.path}: no face meets another component along an intersection (components: "
                + ", ".join(f"{k} {v}" for k, v in cad.components.items())
                + "): a deformation here moves no intersection; name components with COMPONENTS")
        face = next(iter(candidates))
    face = int(face)
    if not 0 <= face < cad.n_faces:
        raise UserInputError(f"face {face}: the model has faces 0..{cad.n_faces - 1}")
    edges = _fixed_intersections(cad, face)
    if not edges or cad.faces[face].component in DOMAIN_BOUNDARY:
        raise UserInputError(f"face {face} ({cad.faces[face].component}) meets no fixed component along an "
                             f"intersection; faces that do: {list(candidates) or 'none'}")
    f = cad.faces[face]
    pts = np.concatenate([e.points for e in edges])
    uv = np.concatenate([e.uv[e.side(face)] for e in edges])
    centre = pts.mean(axis=0)
    # The junction's principal direction: the chord at a wing root.
    chord_axis = _sign_fixed(np.linalg.svd(pts - centre, full_matrices=False)[2][0])
    chord = float(np.ptp((pts - centre) @ chord_axis))
    direction = f.normal(uv).mean(axis=0)
    direction = _unit(direction - direction.dot(chord_axis) * chord_axis)
    # Along a fixed plane, not across it: a root lying on a symmetry plane
    # must stay on it (a bump with a component across the plane lifts the
    # root off, and the wing no longer meets the plane). A root inside a
    # curved fuselage may move across its surface.
    for e in edges:
        other = e.other(face)
        if cad.faces[other].surface_type != "plane":
            continue
        n_fix = cad.faces[other].normal(e.uv[e.side(other)])
        n_fix = _unit((n_fix * np.sign(n_fix @ n_fix[0])[:, None]).mean(axis=0))
        direction = _unit(direction - direction.dot(n_fix) * n_fix)
    direction = _outward(cad, face, centre, direction, chord)
    inward = f.poles.reshape(-1, 3).mean(axis=0) - centre
    taper = inward - inward.dot(chord_axis) * chord_axis - inward.dot(direction) * direction
    if np.linalg.norm(taper) < 1e-9 * cad.size:
        # The face's poles sit on the junction's plane: across it in the face.
        taper = np.cross(direction, chord_axis)
    taper = _unit(taper)
    # bump.taper_axis: weight 1 at the poles' minimum along it (the junction side).
    along = f.poles @ chord_axis
    # The rows run along the parametric direction in which the chord coordinate varies most (eq. 18).
    row = int(np.ptp(along, axis=1).mean() > np.ptp(along, axis=0).mean())
    profile = "sine" if f.poles.shape[row] >= 4 else "linear"
    return JunctionBump(profile=profile, face=face, component=f.component, fixed_faces=tuple(sorted({e.other(face) for e in edges})),
                        junction=pts, chord_axis=chord_axis, direction=direction, taper_axis=taper, chord=chord)


def _outward(cad, face: int, centre, direction, chord: float):
    """``direction`` (a unit vector across ``face`` at the junction's
    ``centre``) turned away from its component's inside.

    A face's orientation flag is outward only on a consistently oriented
    solid; unsewn IGES faces carry any orientation (the ONERA M6 IGES upper
    face's normal points into the wing, the STEP file's out of it). The
    inside is where the component's other faces lie across the face: their
    sampled points within a fifth of the chord of the normal line through
    the centre, on one side of it.
    """
    comp = cad.faces[face].component
    others = [g for g in cad.components.get(comp, []) if g != face]
    samples = {g: cad.face_samples(g) for g in others}
    pts = [cad.faces[g].evaluate(uv) for g, uv in samples.items() if len(uv)]
    if not pts:
        return direction
    q = np.concatenate(pts) - centre
    t = q @ direction
    near = np.linalg.norm(q - t[:, None] * direction, axis=1) <= 0.2 * max(chord, 1e-12 * cad.size)
    if near.sum() and np.median(t[near]) > 0:
        return -direction
    return direction


def body_faces(cad) -> list:
    """Faces outside the domain's boundary (the bodies)."""
    return [f for f in range(cad.n_faces) if cad.faces[f].component not in DOMAIN_BOUNDARY]


def mesh_model(cad, vertices: int):
    """A surface grid of ``cad`` with about ``vertices`` vertices, sized for
    the model: uniformly when the bodies fill the model's box; with a far
    field (a body a few per cent of the sphere), the bodies at the size that
    gives ``vertices`` and the far field at a twentieth of the model size
    (the symmetry plane grades between them from its edges).

    Returns
    -------
    (pyvista.UnstructuredGrid, dict)
        The grid, association included, and gmsh's statistics.
    """
    from .api import mesh
    from .grid.mesh import mesh_surface

    if not any(c == "farfield" for c in cad.components):
        return mesh(cad, vertices=vertices, return_report=True)
    bodies = body_faces(cad)
    lo = np.min([cad.faces[f].bbox[0] for f in bodies], axis=0)
    hi = np.max([cad.faces[f].bbox[1] for f in bodies], axis=0)
    h, far = float(np.linalg.norm(hi - lo)) / 40.0, cad.size / 20.0
    for _ in range(3):
        # Sized here face by face: no floor of vertices per face on top (it
        # would refine the far field's and the plane's small faces too).
        m = mesh_surface(cad, size=far, face_sizes={f: h for f in bodies}, min_face_vertices=0)
        n = m.to_pyvista().n_points
        if abs(n - vertices) <= 0.1 * vertices:
            break
        # The vertex count scales as 1 / h^2 on the bodies, which hold most.
        h *= float(np.sqrt(n / vertices))
    return m.to_pyvista(), m.stats


def place_bump(cad, fraction: float, face: int | None = None):
    """The bump of :func:`junction_bump` with amplitude ``fraction`` of the
    chord, on ``face`` or on the first face of :func:`junction_faces` whose
    surface it really moves (holding a component's seams closed may keep
    a face still: a cylinder's side held by its end caps).

    Returns
    -------
    (JunctionBump, list of Deformation, dict)
        The placement, the parsed deformations, and the deformation's record
        (``requested_max``, ``realised_max``: model units).

    Raises
    ------
    UserInputError
        No face meets a fixed component, or none (or not ``face``) can be
        moved by more than a quarter of what was asked for.
    """
    from .adaptation.deform import deform_cad, parse_deformations
    from .errors import UserInputError

    if not (np.isfinite(fraction) and fraction > 0):
        raise UserInputError(f"AMPLITUDE must be a positive fraction of the chord, not {fraction!r}")
    tried = []
    for f in ([face] if face is not None else list(junction_faces(cad)) or [None]):
        bump = junction_bump(cad, f)
        defs = parse_deformations(bump.spec(fraction), source=f"bump on face {bump.face}")
        record = dict(deform_cad(cad, defs).deformation_records[0])
        if record["realised_max"] >= 0.25 * record["requested_max"] > 0:
            return bump, defs, record
        tried.append(f"face {bump.face}: {record['realised_max']:.3g} of {record['requested_max']:.3g}")
    raise UserInputError("the bump moves no face at a junction (holding the seams closed keeps it): "
                         + "; ".join(tried) + ": give DEFORM_FILE, or BUMP_FACE, or COMPONENTS")
