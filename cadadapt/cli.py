"""The ``cadadapt`` command line: a thin layer over the Python API.

Exit status (contract): 0 done; 2 bad input or usage, with one line on
stderr naming the file, face or field at fault; 3 an adaptation ran but could
not give a valid grid; 1 only for a bug.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import signal
import sys
import threading
import warnings
from pathlib import Path

from . import __version__
from .files import Outputs, atomic_write_text, json_default
from .errors import AdaptationInvalid, UserInputError
from .progress import showing

log = logging.getLogger("cadadapt")

EXIT_OK, EXIT_BUG, EXIT_INPUT, EXIT_INVALID = 0, 1, 2, 3


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit status 2."""

    def error(self, message):
        raise _UsageError(f"{self.prog}: {message} (see '{self.prog} --help')")


def _add_component_option(p):
    p.add_argument("--component", action="append", default=[], metavar="NAME=FACES",
                   help="define a component from face indices, e.g. wing=4,5,6 or wing=4-6 "
                        "(repeatable; overrides the file's names for those faces)")


def _units(text):
    from .cad.units import canonical_unit

    try:
        return canonical_unit(text)
    except UserInputError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _add_units_option(p):
    p.add_argument("--units", type=_units, metavar="UNIT",
                   help="length unit of the model: mm, m, inch, cm, ft, ... (default: the CAD file's own; "
                        "a grid must be in the same units)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cadadapt", description="Adapt CFD grids to CAD deformations at "
                     "moving component intersections (NURBS and RBF methods).")
    parser.add_argument("--version", action="version", version=f"cadadapt {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more messages on stderr (-v info, -vv debug)")
    parser.add_argument("-q", "--quiet", action="store_true", help="errors only")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("inspect", help="faces, types, degrees, poles, ranges, bbox, components, shared edges")
    p.add_argument("cad", metavar="CAD", help="IGES or STEP file")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    _add_component_option(p)
    _add_units_option(p)
    p.set_defaults(run=_cmd_inspect)

    p = sub.add_parser("mesh", help="surface grid with gmsh, association included")
    p.add_argument("cad", metavar="CAD", help="IGES or STEP file")
    p.add_argument("-o", "--output", required=True, metavar="GRID", help="grid file to write (.vtu, .vtk, .msh, ...)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--size", type=_positive_float, metavar="H",
                   help="element size away from edges on every face (model units; default: each face's own "
                        "extent / 30, or the size that gives --vertices)")
    g.add_argument("--vertices", type=_positive_int, metavar="N",
                   help="target number of vertices, spread by area (default: none, each face sized by its own "
                        "extent / 30 when neither --size nor --vertices is given)")
    p.add_argument("--size-on", action="append", default=[], type=_size_on, metavar="NAME_OR_FACES=H",
                   help="element size H on a component or faces, e.g. wing=0.02 or 4,5,6=0.01 or 4-6=0.01 "
                        "(repeatable; taken as given: a face left with fewer than 50 vertices is named in a warning)")
    p.add_argument("--curvature", type=_curvature_elements, default=None, metavar="N",
                   help="elements per 2 pi of the faces' curvature: spacing at most 2 pi R / N at a leading "
                        "edge, a nose, a sphere (default 16 with the default sizes, off with --size or --vertices; "
                        "0 turns it off)")
    p.add_argument("--json", action="store_true", help="print the meshing statistics as JSON")
    _add_component_option(p)
    _add_units_option(p)
    p.set_defaults(run=_cmd_mesh)

    p = sub.add_parser("associate", help="point inversion: writes the association arrays")
    p.add_argument("cad", metavar="CAD", help="IGES or STEP file")
    p.add_argument("grid", metavar="GRID", help="surface grid file")
    p.add_argument("-o", "--output", required=True, metavar="GRID_OUT", help="grid file to write")
    p.add_argument("--seeds", choices=("kdtree", "polyhedron"), default="kdtree",
                   help="initial values of the inversion (default: %(default)s)")
    p.add_argument("--report", metavar="REPORT.json", help="write the association report")
    p.add_argument("--json", action="store_true", help="print the association report as JSON")
    _add_component_option(p)
    _add_units_option(p)
    p.set_defaults(run=_cmd_associate)

    p = sub.add_parser("adapt", help="adapt a grid to a deformation of the CAD")
    p.add_argument("cad", metavar="CAD", help="IGES or STEP file")
    p.add_argument("grid", metavar="GRID", help="surface grid file (associated first if it carries no association)")
    p.add_argument("--deform", required=True, metavar="SPEC.toml",
                   help="deformation spec (TOML [[deform]] tables: bump, translate, rotate, poles, ffd; the format "
                        "is in README.md, 'Deformation spec')")
    p.add_argument("--method", choices=("nurbs", "rbf"), default="nurbs",
                   help="adaptation method (default: %(default)s)")
    p.add_argument("-o", "--output", required=True, metavar="GRID_OUT", help="adapted grid file to write")
    p.add_argument("--report", metavar="REPORT.json", help="write the report")
    p.add_argument("--cad-out", metavar="DEFORMED.step", help="write the deformed CAD as STEP")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--no-reproject", action="store_true",
                   help="RBF method: leave the fixed components where the spline put them (the paper's "
                        "plain RBF; the report gives how far off their CAD they are)")
    p.add_argument("--rbf-kernel", choices=("linear", "thin_plate", "gaussian", "wendland_c2"), default="linear",
                   help="RBF kernel (default: %(default)s, the paper's volume spline phi(r) = r)")
    p.add_argument("--rbf-tolerance", type=float, default=1e-3, metavar="TOL",
                   help="greedy reduction tolerance, relative to the largest displacement (default: %(default)g)")
    p.add_argument("--volume", metavar="VOLGRID",
                   help="volume grid to move with the surface (both methods): its wall nodes are GRID's vertices; "
                        "tets, pyramids, prisms, hexes, Plot3D blocks")
    p.add_argument("--volume-out", metavar="VOL_OUT", help="moved volume grid to write (with --volume)")
    _add_component_option(p)
    _add_units_option(p)
    p.set_defaults(run=_cmd_adapt)

    p = sub.add_parser("sweep", help="adapt a grid to many deformations in parallel (Dask: this machine or a cluster)")
    p.add_argument("cad", metavar="CAD", help="IGES or STEP file")
    p.add_argument("grid", metavar="GRID", help="surface grid file (associated first if it carries no association)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--deform", nargs="+", metavar="SPEC.toml", help="deformation specs, one case each")
    g.add_argument("--deform-dir", metavar="DIR", help="every *.toml of DIR, one case each")
    p.add_argument("--method", choices=("nurbs", "rbf"), default="nurbs", help="adaptation method")
    p.add_argument("--out", required=True, metavar="OUT",
                   help="output folder: OUT/<spec stem>/ per case, OUT/summary.csv, OUT/summary.html")
    p.add_argument("--volume", metavar="VOLGRID", help="volume grid to move with the surface in every case")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=_positive_int, metavar="N",
                   help="local Dask cluster of N single-threaded worker processes (default: one per core)")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on this Dask cluster, e.g. tcp://10.0.0.1:8786 (started with 'dask scheduler' "
                        "and 'dask worker')")
    p.add_argument("--retries", type=int, default=2, metavar="K",
                   help="run a case again up to K times when it fails; a case whose worker dies is run again "
                        "by Dask itself (default: %(default)s)")
    p.add_argument("--redo", action="store_true", help="run every case again (default: skip the cases OUT holds)")
    p.add_argument("--no-thumbnails", action="store_true", help="no picture per case in summary.html")
    p.add_argument("--no-reproject", action="store_true", help="RBF method: the paper's plain RBF (see adapt)")
    p.add_argument("--rbf-kernel", choices=("linear", "thin_plate", "gaussian", "wendland_c2"), default="linear",
                   help="RBF kernel (default: the paper's volume spline phi(r) = r)")
    p.add_argument("--rbf-tolerance", type=float, default=1e-3, metavar="TOL",
                   help="greedy reduction tolerance, relative to the largest displacement (default: %(default)g)")
    p.add_argument("--json", action="store_true", help="print the summary rows as JSON")
    _add_component_option(p)
    _add_units_option(p)
    p.set_defaults(run=_cmd_sweep)

    p = sub.add_parser("demo", help="the main job on the bundled wing-body (no arguments needed)")
    p.add_argument("--out", default="cadadapt_demo", metavar="DIR", help="output folder (default: %(default)s)")
    p.add_argument("--coarse", action="store_true", help="use the small coarse model (default: the 56,000-vertex run)")
    p.set_defaults(run=_cmd_demo)
    return parser


def _components(specs):
    from .cad import parse_component_spec

    comps = {}
    for spec in specs:
        name, ids = parse_component_spec(spec)
        comps[name] = ids
    return comps or None


def _cmd_inspect(args) -> int:
    from .cad import load_cad

    cad = load_cad(args.cad, components=_components(args.component), units=args.units)
    summary = cad.summary()
    if args.json:
        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
    else:
        sys.stdout.write(format_summary(summary))
    return EXIT_OK


def _size_on(text):
    """``NAME_OR_FACES=H`` -> (key, H); the key is resolved against the CAD
    (a component name or a face list) once it is loaded."""
    key, sep, value = text.rpartition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=H or FACES=H (e.g. wing=0.02, 4,5,6=0.01)")
    return key.strip(), _positive_float(value)


def _positive_float(text):
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (x > 0 and x < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive length")
    return x


def _curvature_elements(text):
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be 0 (off) or a number of elements per 2 pi")
    return n


def _positive_int(text):
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be positive")
    return n


# A command writes all of its output files or none of them (files.Outputs):
# a failure in the last one (an unsupported cell type for the format, a full
# disk) leaves no output at all, and never an output of this run beside stale
# ones. Each output is refused before any work is done when it is an input or
# a folder, and grids and STEP files by their suffix (the checks below).

def _grid_suffix(final: Path) -> None:
    from .grid import GRID_SUFFIXES

    if final.suffix.lower() not in GRID_SUFFIXES:
        raise UserInputError(f"{final}: unsupported grid suffix {final.suffix or '(none)'!r}: expected "
                             f"one of {', '.join(GRID_SUFFIXES)}")


def _step_suffix(final: Path) -> None:
    if final.suffix.lower() not in (".step", ".stp"):
        raise UserInputError(f"{final}: the deformed CAD is written as STEP (.step or .stp)")


def _cmd_mesh(args) -> int:
    from .resources import check_memory

    if args.vertices is not None:
        check_memory(args.vertices, "--vertices")      # at once, before OCCT and the CAD are loaded
    from .api import mesh
    from .cad import load_cad
    from .grid import save_grid
    with Outputs([args.cad]) as out:
        target = out.stage(args.output, check=_grid_suffix)
        cad = load_cad(args.cad, components=_components(args.component), units=args.units)
        size_on: dict = {}
        for key, h in args.size_on:
            size_on[key] = min(h, size_on.get(key, h))
        grid, stats = mesh(cad, size=args.size, vertices=args.vertices, size_on=size_on, curvature=args.curvature,
                           return_report=True)
        save_grid(grid, target)
        out.commit()
    if args.json:
        sys.stdout.write(json.dumps(stats, indent=2, default=json_default) + "\n")
    else:
        sys.stdout.write(f"{args.output}: {stats['n_vertices']:,} vertices, {stats['n_triangles']:,} triangles, "
                         f"max CAD deviation {stats['max_cad_deviation_over_L']:.1e} L, smallest angle "
                         f"{stats['quality']['min_angle_deg']:.1f} deg ({stats['quality']['n_below_20_deg']:,} "
                         f"triangles below 20), {stats['seconds']:.1f} s\n")
    return EXIT_OK


def _cmd_associate(args) -> int:
    from .api import associate
    from .cad import load_cad
    from .grid import load_grid, save_grid

    with Outputs([args.cad, args.grid]) as outputs:
        target = outputs.stage(args.output, check=_grid_suffix)
        report = outputs.stage(args.report) if args.report else None
        cad = load_cad(args.cad, components=_components(args.component), units=args.units)
        grid = load_grid(args.grid)
        out, rep = associate(grid, cad, seeds=args.seeds, return_report=True)
        save_grid(out, target)
        if report:
            atomic_write_text(report, json.dumps(rep, indent=2, default=json_default) + "\n")
        outputs.commit()
    if args.json:
        sys.stdout.write(json.dumps(rep, indent=2, default=json_default) + "\n")
    else:
        sys.stdout.write(f"{args.output}: {rep['n_vertices']:,} vertices associated, {rep['n_on_two_faces']:,} on two "
                         f"faces, {rep['n_on_three_faces']:,} on three, {rep['n_off_cad']} on no face, max distance {rep['max_distance_over_L']:.1e} L, "
                         f"{rep['timings_s']['total']:.2f} s\n")
    return EXIT_OK


def _cmd_adapt(args) -> int:
    from .api import adapt
    from .cad import load_cad
    from .adaptation.deform import read_deformations
    from .grid import load_grid, save_grid

    if bool(args.volume) != bool(args.volume_out):
        raise UserInputError("--volume and --volume-out go together")
    if args.no_reproject and args.method != "rbf":
        raise UserInputError("--no-reproject is an option of --method rbf")
    options = _rbf_options(args)
    inputs = [args.cad, args.grid, args.deform] + ([args.volume] if args.volume else [])
    with Outputs(inputs) as outputs:
        paths = {k: outputs.stage(v, check=check) for k, v, check in (
            ("grid", args.output, _grid_suffix), ("report", args.report, None),
            ("volume", args.volume_out, _grid_suffix), ("cad", args.cad_out, _step_suffix)) if v}
        # The cheap inputs first: a bad spec or grid is refused before OCCT
        # reads the CAD.
        deformations = read_deformations(args.deform)
        grid = load_grid(args.grid)
        volume = load_grid(args.volume) if args.volume else None
        cad = load_cad(args.cad, components=_components(args.component), units=args.units)
        res = adapt(grid, cad, deformations, method=args.method, reproject=not args.no_reproject,
                    rbf_options=options, volume=volume, volume_name=str(args.volume))
        # Written even when the result is invalid: the report says why, and
        # the grids are there to be looked at.
        save_grid(res.grid, paths["grid"])
        if "volume" in paths:
            save_grid(res.volume, paths["volume"])
        if "cad" in paths:
            res.cad.save_step(paths["cad"])
        if "report" in paths:
            atomic_write_text(paths["report"], json.dumps(res.report, indent=2, default=json_default) + "\n")
        outputs.commit()
    if args.json:
        sys.stdout.write(json.dumps(res.report, indent=2, default=json_default) + "\n")
    else:
        r = res.report
        sys.stdout.write(f"{args.output}: {'valid' if r['valid'] else 'NOT valid'}; CAD deviation "
                         f"{r['cad_deviation']['max_over_L']:.1e} L, intersection residual "
                         f"{r['intersection']['max_residual'] / r['model_size']:.1e} L, "
                         f"{r['quality']['n_inverted']} inverted, {r['n_covered']} covered; "
                         + (f"volume {r['volume']['n_nodes']:,} nodes, {r['volume']['n_inverted']} inverted; "
                            if "volume" in r else "")
                         + f"{r['timings_s']['total']:.2f} s\n")
    if not res.valid:
        raise AdaptationInvalid("; ".join(res.report["reasons"]), res.report)
    return EXIT_OK


def _rbf_options(args):
    from .adaptation.rbf import RBFOptions

    try:
        return RBFOptions(kernel=args.rbf_kernel, tolerance=args.rbf_tolerance, support=None)
    except ValueError as err:
        raise UserInputError(f"--rbf-tolerance/--rbf-kernel: {err}") from None


def _cmd_sweep(args) -> int:
    from .sweep import sweep

    if args.no_reproject and args.method != "rbf":
        raise UserInputError("--no-reproject is an option of --method rbf")
    if args.retries < 0:
        raise UserInputError(f"--retries must be 0 or more, got {args.retries}")
    if args.deform_dir is not None:
        folder = Path(args.deform_dir)
        if not folder.is_dir():
            raise UserInputError(f"{folder}: not a folder")
        specs = sorted(folder.glob("*.toml"))
        if not specs:
            raise UserInputError(f"{folder}: no *.toml deformation specs")
    else:
        specs = [Path(s) for s in args.deform]
    # One line per case as it finishes, unless -q.
    sweep_log = logging.getLogger("cadadapt.sweep")
    level = sweep_log.level
    if not args.quiet and not args.verbose:
        sweep_log.setLevel(logging.INFO)
    try:
        s = sweep(args.grid, args.cad, specs, method=args.method, out=args.out, client=args.scheduler,
                  workers=args.workers, volume=args.volume, components=_components(args.component),
                  units=args.units, reproject=not args.no_reproject, rbf_options=_rbf_options(args),
                  thumbnails=not args.no_thumbnails, resume=not args.redo, retries=args.retries)
    finally:
        sweep_log.setLevel(level)
    if args.json:
        sys.stdout.write(json.dumps(s.rows, indent=2, default=json_default) + "\n")
    else:
        n_run = sum(1 for r in s.rows if not r["resumed"])
        sys.stdout.write(f"{args.out}: {s.n_valid} of {len(s.rows)} cases valid ({len(s.rows) - n_run} already "
                         f"done); {s.wall_s:.1f} s on {s.n_workers} worker(s); open {s.summary_html}\n")
    if not s.all_valid:
        bad = s.failed
        raise AdaptationInvalid(f"{len(bad)} of {len(s.rows)} cases not valid ({s.summary_csv}): "
                                + "; ".join(f"{r['case']}: {r['reasons'][0] if r['reasons'] else r['status']}"
                                            for r in bad[:3]) + ("; ..." if len(bad) > 3 else ""), None)
    return EXIT_OK


def _cmd_demo(args) -> int:
    from .demo import run_demo

    s = run_demo(args.out, coarse=args.coarse)
    m = s["methods"]
    sys.stdout.write(f"{Path(s['model']).name}: {s['n_vertices']:,} vertices; paper's bump "
                     f"({s['bump_amplitude']:.1f} mm): "
                     + "; ".join(f"{k} {'valid' if v['valid'] else 'NOT valid'}, fuselage "
                                 f"{v['fuselage_deviation_over_L']:.1e} L off its CAD" for k, v in m.items())
                     + f"; {s['total_seconds']:.0f} s; open {args.out}/index.html\n")
    if s["blank_pictures"]:
        raise AdaptationInvalid(f"blank pictures: {', '.join(s['blank_pictures'])}", s)
    if not (m["nurbs"]["valid"] and m["rbf"]["valid"]):
        raise AdaptationInvalid("; ".join(m["nurbs"]["reasons"] + m["rbf"]["reasons"]), s)
    return EXIT_OK


def format_summary(s: dict) -> str:
    """A readable table of :meth:`CadModel.summary`."""
    lo, hi = s["bbox"]
    own = "the file's" if s["units"] == s["file_units"] else f"converted from the file's {s['file_units']}"
    res = f"{s['resolution']:.3g}" if s["resolution"] is not None else "none stated"
    lines = [
        f"{s['path']}  ({s['format'].upper()}, {s['n_faces']} faces, model size L = {s['model_size']:.6g} "
        f"{s['units']})",
        f"units {s['units']} ({own}); edge tolerance {s['edge_tolerance']:.3g}, file resolution {res}",
        f"bounding box  min ({lo[0]:.6g}, {lo[1]:.6g}, {lo[2]:.6g})  max ({hi[0]:.6g}, {hi[1]:.6g}, {hi[2]:.6g})",
        "",
        f"{'face':>4}  {'type':<10} {'deg':<5} {'poles':<7} {'rat':<3} {'per':<3} "
        f"{'u range':<23} {'v range':<23} {'component':<12} {'bounding box min':<30} bounding box max",
    ]
    box = lambda p: "(" + ", ".join(f"{x:.4g}" for x in p) + ")"
    for f in s["faces"]:
        u0, u1, v0, v1 = f["uv_bounds"]
        per = "".join(c if p else "-" for c, p in zip("uv", f["periodic"]))
        lines.append(
            f"{f['index']:>4}  {f['surface_type']:<10} {f['degree'][0]}x{f['degree'][1]:<3} "
            f"{f['n_poles'][0]}x{f['n_poles'][1]:<4} {'yes' if f['rational'] else 'no':<3} {per:<3} "
            f"[{u0:>9.4g}, {u1:>9.4g}]  [{v0:>9.4g}, {v1:>9.4g}]  {f['component'] or '-':<12} "
            f"{box(f['bbox'][0]):<30} {box(f['bbox'][1])}")
    lines.append("")
    lines.append(f"components ({s['component_source']}):")
    for name, ids in s["components"].items():
        lines.append(f"  {name}: {', '.join(map(str, ids))}")
    lines.append("")
    kinds = {}
    for e in s["shared_edges"]:
        kinds[e["kind"]] = kinds.get(e["kind"], 0) + 1
    comp_of = {f: name for name, ids in s["components"].items() for f in ids}
    meets = sorted({tuple(sorted((comp_of.get(e["faces"][0], "-"), comp_of.get(e["faces"][1], "-"))))
                    for e in s["shared_edges"] if e["kind"] == "intersection"})
    lines.append("edges: " + (", ".join(f"{n} {k}" for k, n in kinds.items()) or "none shared")
                 + "; intersections between " + (", ".join(f"{a}-{b}" for a, b in meets) or "no components")
                 + (" (nothing a deformation moves is an intersection)" if not meets else ""))
    lines.append("")
    lines.append(f"shared edges ({len(s['shared_edges'])}):" if s["shared_edges"] else "shared edges: none")
    if s["shared_edges"]:
        lines.append(f"{'edge':>4}  {'faces':<9} {'kind':<13} {'length':>10}  {'iso-parametric':<15} "
                     f"{'fold':>6}  why")

    def iso(side):
        return "-" if side is None else f"{'uv'[side[0]]}={'01'[side[1]]}"

    for k, e in enumerate(s["shared_edges"]):
        a, b = e["faces"]
        angle = "?" if e["angle_deg"] is None else f"{e['angle_deg']:.1f}"
        lines.append(f"{f'e{k}':>4}  {f'{a}-{b}':<9} {e['kind']:<13} {e['length']:>10.4g}  "
                     f"{iso(e['sides'][0]) + ' / ' + iso(e['sides'][1]):<15} {angle:>6}  {e['why']}")
    return "\n".join(lines) + "\n"


class _OneLineFormatter(logging.Formatter):
    """Every message on one line: a Python warning as ``Category: message
    (file:line)``, without the source line ``warnings`` prints under it."""

    def format(self, record):
        if record.name == "py.warnings":
            first = str(record.getMessage()).splitlines()[0] if record.getMessage() else ""
            where, _, what = first.rpartition(": ")
            head, _, kind = where.rpartition(": ")
            record = logging.makeLogRecord({**record.__dict__, "msg": f"{kind}: {what} ({Path(head).name})"
                                            if head else first, "args": None})
        return " ".join(super().format(record).split())


def _setup_logging(verbose: int, quiet: bool):
    """Send cadadapt's log (and Python warnings) to stderr for this run;
    return a function that puts the previous set-up back (main() may be
    called many times in one process, e.g. from tests or a notebook)."""
    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_OneLineFormatter("cadadapt: %(message)s"))
    saved = []
    for name in ("cadadapt", "py.warnings"):
        lg = logging.getLogger(name)
        saved.append((lg, lg.handlers[:], lg.level, lg.propagate))
        lg.handlers[:] = [handler]
        lg.propagate = False
        lg.setLevel(level)
    # The long steps' progress lines (cadadapt.progress: a pipe or a file;
    # a terminal gets a bar), unless -q.
    progress = logging.getLogger("cadadapt.progress")
    saved.append((progress, progress.handlers[:], progress.level, progress.propagate))
    progress.setLevel(level if quiet or verbose else logging.INFO)
    logging.captureWarnings(True)

    def restore():
        logging.captureWarnings(False)
        for lg, handlers, lvl, prop in saved:
            lg.handlers[:] = handlers
            lg.setLevel(lvl)
            lg.propagate = prop

    return restore


#: The signals that end a command at once (Ctrl-C, ``kill``); exit 128 + signal.
_STOP = (signal.SIGINT, signal.SIGTERM)


def watch_signals() -> None:
    """End the process cleanly on SIGINT or SIGTERM, whatever it is doing.

    Python's handler raises ``KeyboardInterrupt`` in the main thread between
    bytecodes: during a long gmsh or OCCT call it waits, and raised inside
    an extension's start-up (OCP's import) or a reader's callback it turns
    into an ``ImportError`` or a crash at exit. Here the signals get a
    handler that never raises, and Python's C-level handler also writes the
    signal's number to a pipe a watcher thread waits on, so the watcher
    acts at once, even while the main thread is in C code: it removes every
    staged output and temporary and kills forked readers
    (:func:`cadadapt.files.discard_everything`, after a commit in
    progress), writes ``cadadapt: interrupted`` and exits with 128 + the
    signal (130 for Ctrl-C) without the interpreter's teardown. Once the
    command's outputs are written, a signal no longer undoes them: it is
    let go, and the command ends with its own status. Handlers,
    unlike a blocked signal mask, are not inherited across ``exec``: child
    processes (Dask workers) keep the default signals.
    """
    from .files import discard_everything

    # A signal the caller ignores (nohup, a background job) stays ignored.
    stop = [s for s in _STOP if signal.getsignal(s) is not signal.SIG_IGN]
    if not stop:
        return

    def leave(sig):
        if discard_everything():
            os.write(2, b"cadadapt: interrupted\n")
            os._exit(128 + int(sig))

    # A pipe, not sockets: plain file descriptors, not closed with an object.
    reader, writer = os.pipe()
    os.set_blocking(writer, False)
    for sig in stop:
        signal.signal(sig, lambda signum, frame: leave(signum))
    signal.set_wakeup_fd(writer, warn_on_full_buffer=False)

    def wait():
        while True:
            data = os.read(reader, 64)
            for sig in data:
                if sig in stop:
                    leave(sig)

    threading.Thread(target=wait, name="cadadapt-signals", daemon=True).start()


def main(argv=None) -> int:
    """Run the command line; return the exit status.

    ``argv`` None (the program itself: ``cadadapt``, ``python -m cadadapt``)
    reads ``sys.argv`` and watches SIGINT/SIGTERM (:func:`watch_signals`);
    a list (a call from Python) leaves the signals as they are (Ctrl-C is a
    ``KeyboardInterrupt``, exit 130).
    """
    # A sweep keeps Python's KeyboardInterrupt: it unwinds through the Dask
    # cluster, which closes its worker processes (an immediate exit would
    # orphan them). Only the command's word is looked at here, at once.
    command = next((a for a in sys.argv[1:] if not a.startswith("-")), None)
    watch = argv is None and threading.current_thread() is threading.main_thread() and command != "sweep"
    if watch:
        watch_signals()
    try:
        return _run(argv)
    finally:
        if watch:
            # The command is over. The interpreter's teardown (OCP's modules:
            # a second or more) puts the default handlers back, and a signal
            # then would kill the process after its outputs were written
            # (seen: exit -2 after a complete run): from here it is ignored.
            for sig in _STOP:
                with contextlib.suppress(ValueError, OSError):
                    signal.signal(sig, signal.SIG_IGN)


def _run(argv) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except _UsageError as err:
        sys.stderr.write(f"{err}\n")
        return EXIT_INPUT
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_INPUT
    restore = _setup_logging(args.verbose, args.quiet)
    try:
        with warnings.catch_warnings(), showing(False if args.quiet else None):
            return int(args.run(args) or EXIT_OK)
    except _UsageError as err:
        sys.stderr.write(f"{err}\n")
        return EXIT_INPUT
    except UserInputError as err:
        sys.stderr.write(f"cadadapt {args.command}: error: {_one_line(err)}\n")
        return EXIT_INPUT
    except AdaptationInvalid as err:
        sys.stderr.write(f"cadadapt {args.command}: invalid result: {_one_line(err)}\n")
        return EXIT_INVALID
    except KeyboardInterrupt:
        sys.stderr.write("cadadapt: interrupted\n")
        return 130
    except BrokenPipeError:
        return EXIT_OK
    finally:
        restore()


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split())
