"""Sweeps: one grid adapted to many deformations, in parallel on Dask.

A design study or a gradient-free optimiser adapts one grid to hundreds of
deformations. :func:`sweep` runs them as Dask tasks: by default on a local
cluster of one single-threaded worker process per core, or on any Dask
cluster (``dask scheduler`` / ``dask worker``, dask-jobqueue, ...) through
a :class:`distributed.Client` or a scheduler address.

What travels and what is paid once:

* the CAD, grid (and volume) files are read once by the caller and
  scattered to every worker once (:class:`SweepInputs`, broadcast); a
  worker that sees the same file at the same path (a shared file system)
  reads it there, otherwise it writes its own copy;
* each worker loads the CAD and grid once and keeps one set-up (Adapter or
  RBFAdapter) per inputs' token (:func:`_prepared`); a case task carries
  only its deformations, parsed by the caller;
* a worker returns the files of its case (grid, volume, thumbnail) as bytes
  written by the same writers as ``cadadapt adapt``; the caller writes them
  under ``out`` through :class:`~cadadapt.files.Outputs` (all of a case's
  files or none; the report last, so a case with a report is complete).

A case that cannot run (a malformed spec, a deformation naming what the CAD
does not have) or whose grid is not valid is a row of the summary with its
reasons; it does not stop the others. Re-running with the same ``out``
skips the cases already done with the same inputs (``case.json`` records
their token). Dask retries a case whose worker died (``retries``).
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import html
import io
import json
import logging
import os
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .errors import CadadaptError, UserInputError
from .files import Outputs, check_input_file, json_default
from .progress import showing, wants_bar

log = logging.getLogger(__name__)

__all__ = ["sweep", "Sweep", "SweepInputs", "SUMMARY_FIELDS", "BLAS_ENV"]

#: Environment of the local cluster's worker processes: one BLAS/OpenMP
#: thread each (N single-threaded processes on N cores; a threaded BLAS in
#: every one of them would oversubscribe the cores).
BLAS_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
            "VECLIB_MAXIMUM_THREADS": "1", "NUMEXPR_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}

#: Columns of ``summary.csv``, in order.
SUMMARY_FIELDS = ("case", "spec", "status", "valid", "reasons", "cad_deviation_over_L", "residual_over_L",
                  "min_angle_before_deg", "min_angle_after_deg", "n_inverted", "n_covered", "adapt_s",
                  "setup_s", "worker", "resumed")

#: Thumbnail size (pixels): a picture per case, cheap to render.
THUMBNAIL_SIZE = (320, 240)

_REPORT, _CASE, _THUMB = "report.json", "case.json", "thumbnail.png"


# ---------------------------------------------------------------------------
# What the caller sends: the inputs once, each case's deformations.
# ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class SweepInputs:
    """Everything a worker needs to set up, sent once to every worker.

    Attributes
    ----------
    token : str
        SHA-256 of the files and settings below: the key of the workers'
        set-up cache and of the cases' resume records.
    method : {"nurbs", "rbf"}
    cad_path, grid_path, volume_path : str
        The files as the caller named them (absolute).
    cad_bytes, grid_bytes, volume_bytes : bytes
        Their contents (``volume_*`` empty without a volume).
    components : dict or None
        User components of the CAD (``load_cad(components=...)``).
    units : str or None
        ``load_cad(units=...)``.
    reproject : bool
        RBF method: put the fixed components back on their CAD.
    rbf_options : RBFOptions or None
        RBF method's kernel and greedy tolerance (None: the defaults).
    thumbnails : bool
        Render a thumbnail per case.
    """

    token: str
    method: str
    cad_path: str
    cad_bytes: bytes = field(repr=False)
    grid_path: str
    grid_bytes: bytes = field(repr=False)
    volume_path: str
    volume_bytes: bytes = field(repr=False)
    components: dict | None
    units: str | None
    reproject: bool
    rbf_options: object
    thumbnails: bool


@dataclass(frozen=True)
class _Case:
    """One case: its name (the spec's stem, its folder under ``out``), where
    its spec came from, its deformations (None when the spec is malformed,
    with the reason) and its token (inputs and deformations)."""

    name: str
    spec: str
    deformations: list | None
    error: str | None
    token: str


# ---------------------------------------------------------------------------
# The worker side: one set-up per worker process, cases run one at a time.
# ---------------------------------------------------------------------------

@dataclass
class _Prepared:
    """A worker's set-up of one inputs' token: the loaded CAD, grid and
    volume, the adapter, the seconds it took, and the folder holding the
    worker's own copies of the files (None on a shared file system)."""

    cad: object
    grid: object
    volume: object
    adapter: object
    setup_s: float
    folder: tempfile.TemporaryDirectory | None


# One set-up per worker process (the last inputs' token): a worker of a
# long-lived cluster running a new sweep frees the old one. The lock makes a
# worker started with several threads run its cases one at a time (the
# adapters and OCCT are not made for concurrent calls).
_CACHE: dict[str, _Prepared] = {}
_LOCK = threading.Lock()


def _local_file(path: str, data: bytes, folder_holder: list) -> Path:
    """``path`` itself when this machine has it with these contents (a shared
    file system: messages then name the user's file); else a copy in the
    worker's own temporary folder, under the same name."""
    p = Path(path)
    with contextlib.suppress(OSError):
        if p.is_file() and p.stat().st_size == len(data) and p.read_bytes() == data:
            return p
    if not folder_holder:
        folder_holder.append(tempfile.TemporaryDirectory(prefix="cadadapt-sweep-"))
    # One sub-folder per file: the CAD and the grid may share a name.
    sub = Path(tempfile.mkdtemp(dir=folder_holder[0].name))
    copy = sub / p.name
    copy.write_bytes(data)
    return copy


def _setup(inputs: SweepInputs) -> _Prepared:
    """Load the CAD, grid and volume and build the adapter (the part of
    ``cadadapt adapt`` every case shares)."""
    from .api import _adapter_class
    from .adaptation.rbf import RBFOptions
    from .cad import load_cad
    from .grid import load_grid

    t0 = time.perf_counter()
    holder: list = []
    cad = load_cad(_local_file(inputs.cad_path, inputs.cad_bytes, holder), components=inputs.components,
                   units=inputs.units)
    grid = load_grid(_local_file(inputs.grid_path, inputs.grid_bytes, holder))
    volume = load_grid(_local_file(inputs.volume_path, inputs.volume_bytes, holder)) if inputs.volume_path else None
    cls = _adapter_class(inputs.method)
    kw = {"options": inputs.rbf_options or RBFOptions()} if inputs.method == "rbf" else {}
    adapter = cls(cad, grid, **kw)
    return _Prepared(cad, grid, volume, adapter, time.perf_counter() - t0, holder[0] if holder else None)


def _prepared(inputs: SweepInputs) -> tuple[_Prepared, bool]:
    """This worker's set-up of ``inputs`` (made on first use); and whether
    this call made it. Called with :data:`_LOCK` held."""
    p = _CACHE.get(inputs.token)
    if p is not None:
        return p, False
    for old in _CACHE.values():
        if old.folder is not None:
            old.folder.cleanup()
    _CACHE.clear()
    p = _setup(inputs)
    _CACHE[inputs.token] = p
    return p, True


def warm(inputs: SweepInputs) -> tuple[str, float, str | None]:
    """Set up ``inputs`` on this worker (a task): the worker's name, the
    seconds the set-up took (0 when an earlier call made it), and the
    one-line reason it failed (None).

    Run once before the cases, so that an error every case would share (an
    unreadable CAD, a grid of another CAD) is one error for the caller to
    raise, and not a row per case. The reason travels as text: cadadapt's
    exceptions are not all rebuilt by unpickling (their arguments differ)."""
    # No stage's bar or lines from a worker: the caller's bar counts the cases.
    with _LOCK, showing(False):
        try:
            p, made = _prepared(inputs)
            return _worker_name(), p.setup_s if made else 0.0, None
        except UserInputError as err:
            return _worker_name(), 0.0, " ".join(str(err).split())


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().name)
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"


def run_case(inputs: SweepInputs, case: _Case) -> dict:
    """Adapt the grid of ``inputs`` to one case's deformations (a task).

    Returns
    -------
    dict
        ``name``, ``worker``, ``setup_s`` (the seconds of this worker's
        set-up), ``made_setup`` (whether this case paid for it), ``error`` (a reason, or None),
        ``report`` (the JSON text), and the files' bytes ``grid``, ``volume``
        and ``thumbnail`` (None when absent).
    """
    from .api import adapt

    out = {"name": case.name, "worker": _worker_name(), "setup_s": 0.0, "made_setup": False, "error": None,
           "report": None, "grid": None, "volume": None, "thumbnail": None}
    with _LOCK, showing(False):
        try:
            p, made = _prepared(inputs)
        except UserInputError as err:       # this worker could not set up what another one did
            out["error"] = f"set-up on worker {out['worker']}: {' '.join(str(err).split())}"
            return out
        out.update(setup_s=p.setup_s, made_setup=made)
        try:
            # fresh(): the worker's set-up, without what the last case left
            # (the RBF reduction): each case as its own `cadadapt adapt`.
            res = adapt(p.grid, p.cad, case.deformations, method=inputs.method, adapter=p.adapter.fresh(),
                        reproject=inputs.reproject, rbf_options=inputs.rbf_options, volume=p.volume,
                        volume_name=Path(inputs.volume_path).name)
        except UserInputError as err:       # what `cadadapt adapt` exits 2 for: this case only
            out["error"] = " ".join(str(err).split())
            return out
        out["report"] = json.dumps(res.report, indent=2, default=json_default) + "\n"
        with tempfile.TemporaryDirectory(prefix="cadadapt-case-") as d:
            from .grid import save_grid

            g = Path(d) / f"grid{Path(inputs.grid_path).suffix}"
            save_grid(res.grid, g)
            out["grid"] = g.read_bytes()
            if res.volume is not None:
                v = Path(d) / f"volume{Path(inputs.volume_path).suffix}"
                save_grid(res.volume, v)
                out["volume"] = v.read_bytes()
            if inputs.thumbnails:
                out["thumbnail"] = _thumbnail(res, Path(d) / _THUMB)
    return out


def _thumbnail(res, path: Path) -> bytes | None:
    """A small off-screen picture of the adapted grid around its junction;
    None (with a warning) when nothing can be rendered here."""
    from .viz import render_grid

    junction = res.adapter.setup.junction.vertices
    focus = res.points[junction].mean(axis=0) if len(junction) else None
    try:
        render_grid(res.grid, path, focus=focus, zoom=1.6 if len(junction) else 1.0, window_size=THUMBNAIL_SIZE)
    except Exception as err:                # no OpenGL on this worker: the case stands without its picture
        log.warning("no thumbnail (%s: %s)", type(err).__name__, err)
        return None
    return path.read_bytes()


# ---------------------------------------------------------------------------
# The caller's side.
# ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Sweep:
    """What :func:`sweep` returns.

    Attributes
    ----------
    rows : list of dict
        One per case, in the order of the specs: the columns of
        :data:`SUMMARY_FIELDS` (``reasons`` a list here).
    out : Path
    summary_csv, summary_html : Path
    wall_s : float
        Seconds from the first task to the last result.
    n_workers : int
    setups : dict
        ``{worker: seconds}``: the set-ups this run made (loading the CAD
        and grid, building the adapter), one per worker that ran a case.
    dashboard_link : str or None
    """

    rows: list
    out: Path
    summary_csv: Path
    summary_html: Path
    wall_s: float
    n_workers: int
    setups: dict
    dashboard_link: str | None

    @property
    def n_valid(self) -> int:
        return sum(1 for r in self.rows if r["valid"])

    @property
    def all_valid(self) -> bool:
        return self.n_valid == len(self.rows)

    @property
    def failed(self) -> list:
        """The rows of the cases that are not valid."""
        return [r for r in self.rows if not r["valid"]]


def _sha(*parts: bytes) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(hashlib.sha256(p).digest())
    return h.hexdigest()


def _file_bytes(path, what: str) -> tuple[str, bytes]:
    path = Path(path)
    check_input_file(path)
    try:
        return str(path.absolute()), path.read_bytes()
    except OSError as exc:
        raise UserInputError(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None


def _cad_source(cad, components, units):
    """(path, components, units) of the CAD argument: a file, or a loaded
    CadModel (its file, its user components, its units)."""
    from .cad.model import CadModel

    if isinstance(cad, CadModel):
        if components is None and cad.component_source.startswith("user+"):
            components = cad.components
        if units is None and cad.units != cad.file_units:
            units = cad.units
        return cad.path, components, units
    return cad, components, units


def _grid_source(grid, folder: Path):
    """The grid argument as a file: a path as it is; a pyvista dataset
    written to ``folder`` (the workers read it like any file)."""
    if isinstance(grid, (str, os.PathLike)):
        return grid
    from .grid import save_grid

    path = folder / "grid.vtu"
    save_grid(grid, path)
    return path


def _cases(specs, token: str) -> list[_Case]:
    """The cases of ``specs``: spec files (TOML), or a mapping name ->
    deformations (a list of Deformation or a parsed spec dict). A malformed
    spec is a case with its reason; two cases of one name are refused."""
    from .adaptation.deform import format_deformations, parse_deformations, read_deformations

    items = []
    if isinstance(specs, dict):
        for name, value in specs.items():
            items.append((str(name), f"<{name}>", value))
    else:
        for s in specs:
            items.append((Path(s).stem, str(s), Path(s)))
    if not items:
        raise UserInputError("no deformation specs given")
    cases, seen = [], {}
    for name, spec, value in items:
        if not name or name.startswith(".") or "/" in name or "\\" in name:
            raise UserInputError(f"{spec}: {name!r} cannot name a case folder")
        if name in seen:
            raise UserInputError(f"{spec} and {seen[name]}: two cases named {name!r} (one folder each under the "
                                 "output folder): rename one")
        seen[name] = spec
        error = defs = None
        try:
            if isinstance(value, Path):
                defs = read_deformations(value)
            elif isinstance(value, dict):
                defs = parse_deformations(value, source=spec)
            else:
                defs = list(value)
        except UserInputError as err:
            error = " ".join(str(err).split())
        ctoken = _sha(token.encode(), format_deformations(defs).encode()) if defs is not None else ""
        cases.append(_Case(name, spec, defs, error, ctoken))
    return cases


def _row_from_report(case: _Case, report: dict, *, setup_s: float, worker: str, resumed: bool) -> dict:
    t = report["timings_s"]
    L = report["model_size"]
    q = report["quality"] or {}
    dev = report["cad_deviation"] or {}
    return {
        "case": case.name, "spec": case.spec, "status": "valid" if report["valid"] else "invalid",
        "valid": bool(report["valid"]), "reasons": list(report["reasons"]),
        "cad_deviation_over_L": dev.get("max_over_L"),
        "residual_over_L": report["intersection"]["max_residual"] / L,
        "min_angle_before_deg": (q.get("before") or {}).get("min_angle_deg"),
        "min_angle_after_deg": (q.get("after") or {}).get("min_angle_deg"),
        "n_inverted": q.get("n_inverted"), "n_covered": report["n_covered"],
        "adapt_s": t["total"] - sum(t.get(k, 0.0) for k in ("load_cad", "associate", "setup")),
        "setup_s": setup_s, "worker": worker, "resumed": resumed,
    }


def _error_row(case: _Case, status: str, reason: str, worker: str = "") -> dict:
    row = dict.fromkeys(SUMMARY_FIELDS)
    row.update(case=case.name, spec=case.spec, status=status, valid=False, reasons=[reason], setup_s=0.0,
               worker=worker, resumed=False)
    return row


def _done(folder: Path, case: _Case) -> dict | None:
    """The report of a case already written under ``folder`` with the same
    token, or None (not done, or done with other inputs)."""
    try:
        record = json.loads((folder / _CASE).read_text())
        if record.get("token") != case.token:
            return None
        return {"report": json.loads((folder / _REPORT).read_text()), "record": record}
    except (OSError, ValueError):
        return None


def _write_case(out: Path, case: _Case, result: dict, inputs: SweepInputs, input_paths) -> None:
    """The files of one case, all or none (the report last: a folder with
    a report holds the whole case)."""
    folder = out / case.name
    with Outputs(input_paths) as outputs:
        staged, absent = [], []
        for key, name in (("grid", f"grid{Path(inputs.grid_path).suffix}"),
                          ("volume", f"volume{Path(inputs.volume_path).suffix}"), ("thumbnail", _THUMB)):
            if result[key] is not None:
                staged.append((outputs.stage(folder / name), result[key]))
            elif key != "volume" or inputs.volume_path:
                absent.append(folder / name)
        record = outputs.stage(folder / _CASE)
        report = outputs.stage(folder / _REPORT)
        for tmp, data in staged:
            tmp.write_bytes(data)
        record.write_text(json.dumps({"token": case.token, "spec": case.spec, "method": inputs.method,
                                      "worker": result["worker"], "setup_s": result["setup_s"]}, indent=2) + "\n")
        report.write_text(result["report"])
        outputs.commit()
    for stale in absent:        # an earlier run's file must not sit beside this run's
        with contextlib.suppress(OSError):
            stale.unlink()


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list):
        return "; ".join(map(str, v))
    return str(v)


def summary_csv_text(rows) -> str:
    """``summary.csv``: one row per case, the columns of :data:`SUMMARY_FIELDS`."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SUMMARY_FIELDS)
    for r in rows:
        w.writerow([_fmt(r[k]) for k in SUMMARY_FIELDS])
    return buf.getvalue()


def summary_html_text(rows, *, title: str, out: Path) -> str:
    """``summary.html``: the table of ``summary.csv`` with each case's
    thumbnail (when it has one)."""
    heads = ("thumbnail", *SUMMARY_FIELDS)
    lines = ["<!doctype html>", "<html><head><meta charset='utf-8'>", f"<title>{html.escape(title)}</title>",
             "<style>body{font-family:sans-serif} table{border-collapse:collapse} td,th{border:1px solid #ccc;"
             "padding:3px 6px;font-size:13px} tr.bad{background:#fde8e8} tr.ok{background:#eefbea}</style>",
             "</head><body>", f"<h1>{html.escape(title)}</h1>", "<table>",
             "<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in heads) + "</tr>"]
    for r in rows:
        thumb = out / r["case"] / _THUMB
        img = (f"<a href='{html.escape(r['case'])}/{_THUMB}'><img src='{html.escape(r['case'])}/{_THUMB}' "
               f"width='{THUMBNAIL_SIZE[0] // 2}'></a>") if r["valid"] is not None and thumb.is_file() else ""
        cells = [img] + [html.escape(_fmt(r[k])) for k in SUMMARY_FIELDS]
        lines.append(f"<tr class='{'ok' if r['valid'] else 'bad'}'>" + "".join(f"<td>{c}</td>" for c in cells)
                     + "</tr>")
    lines += ["</table>", "</body></html>", ""]
    return "\n".join(lines)


def _cores() -> int:
    """The cores this process may run on (its affinity, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:              # not on Linux
        return os.cpu_count() or 1


@contextlib.contextmanager
def _client_for(client, workers):
    """The Dask client to run on: the caller's (kept open), one connected to
    a scheduler address, or a new local cluster of ``workers`` single-threaded
    processes (one per core by default), closed at the end."""
    from distributed import Client, LocalCluster

    if client is not None and not isinstance(client, (str, os.PathLike)):
        yield client
        return
    if client is not None:
        try:
            c = Client(str(client), timeout="20s")
        except (OSError, TimeoutError, ValueError) as err:
            raise UserInputError(f"cannot reach the Dask scheduler at {client}: {err}") from None
        with c:
            yield c
        return
    n = workers or _cores()
    # silence_logs: the nannies' notes at shut-down are not the user's business.
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                      env=BLAS_ENV, silence_logs=logging.ERROR) as cluster, Client(cluster) as c:
        yield c


def sweep(grid, cad, specs, method: str = "nurbs", *, out="cadadapt_sweep", client=None, workers: int | None = None,
          volume=None, components: dict | None = None, units: str | None = None, reproject: bool = True,
          rbf_options=None, thumbnails: bool = True, resume: bool = True, retries: int = 2,
          progress: bool | None = None) -> Sweep:
    """Adapt ``grid`` to every deformation of ``specs``, in parallel on Dask.

    Each case gives what ``cadadapt adapt`` gives for its spec (the same
    numbers: the set-up is the same, made once per worker), written under
    ``out/<case>/``: the grid (``grid.<suffix of the input>``), the volume
    (``volume.<suffix>``, with ``volume``), ``report.json``, ``case.json``
    (the resume record) and ``thumbnail.png``; then ``out/summary.csv`` and
    ``out/summary.html``.

    Parameters
    ----------
    grid : path or pyvista.DataSet
        The surface grid (associated on each worker when it carries no
        association).
    cad : path or CadModel
        The undeformed CAD (a CadModel is read again from its file by each
        worker, with its user components and units).
    specs : iterable of path, or dict
        Deformation specs (TOML), one case each, named by the file's stem;
        or ``{name: deformations}`` (a list of Deformation or a parsed spec
        dict). A malformed spec is a case with its reason.
    method : {"nurbs", "rbf"}
    out : path
        Output folder (made if missing; default ``cadadapt_sweep`` in the
        current folder).
    client : distributed.Client or str, optional
        The Dask cluster to run on (a Client, or a scheduler address such as
        ``"tcp://10.0.0.1:8786"``). Default: a local cluster of ``workers``
        processes with one thread each.
    workers : int, optional
        Local cluster size (default: the number of cores).
    volume : path, optional
        A volume grid whose wall nodes are the grid's vertices, moved with
        every case.
    components, units
        As :func:`cadadapt.load_cad`'s.
    reproject, rbf_options
        As :func:`cadadapt.adapt`'s (RBF method).
    thumbnails : bool
        A small off-screen picture per case (about 0.1-0.5 s each).
    resume : bool
        Skip the cases ``out`` already holds for the same inputs, settings
        and deformations.
    retries : int
        How many times Dask runs a case again when its task fails. A case
        whose worker dies (killed, out of memory, a crash in OCCT) is run
        again on another worker by the scheduler itself, up to
        ``distributed.scheduler.allowed-failures`` times (3 by default);
        beyond that its row says ``failed`` (KilledWorker).
    progress : bool, optional
        A progress bar (tqdm.auto); default: on a terminal or in Jupyter.
        Each finished case is also a log line (``cadadapt.sweep``, INFO).

    Returns
    -------
    Sweep

    Raises
    ------
    UserInputError
        An input every case shares is unusable (a missing or unreadable
        file, a grid of another CAD, an unknown method, two specs of one
        name, an unreachable scheduler); nothing is written then.
    """
    from .api import METHODS

    if method not in METHODS:
        raise UserInputError(f"method {method!r} is not available: choose one of {', '.join(METHODS)}")
    if workers is not None and workers < 1:
        raise UserInputError(f"workers must be at least 1, got {workers}")
    if retries < 0:
        raise UserInputError(f"retries must be 0 or more, got {retries}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserInputError(f"{out}: the output folder is a file")
    cad_path, components, units = _cad_source(cad, components, units)
    with tempfile.TemporaryDirectory(prefix="cadadapt-sweep-") as scratch:
        grid_path = _grid_source(grid, Path(scratch))
        inputs, input_paths = _inputs(cad_path, grid_path, volume, method, components, units, reproject,
                                      rbf_options, thumbnails)
    cases = _cases(specs, inputs.token)
    rows: dict[str, dict] = {}
    todo = []
    for case in cases:
        done = _done(out / case.name, case) if resume and case.error is None else None
        if case.error is not None:
            rows[case.name] = _error_row(case, "bad spec", case.error)
        elif done is not None:
            rows[case.name] = _row_from_report(case, done["report"], setup_s=done["record"].get("setup_s", 0.0),
                                               worker=done["record"].get("worker", ""), resumed=True)
        else:
            todo.append(case)
    n_resumed = sum(1 for r in rows.values() if r["resumed"])
    if n_resumed:
        log.info("%s: %d case(s) already done, skipped", out, n_resumed)
    t0 = time.perf_counter()
    dashboard, n_workers, setups = None, 0, {}
    if todo:
        with _client_for(client, workers) as c:
            dashboard = c.dashboard_link
            n_workers = len(c.nthreads())
            if not n_workers:       # the cases wait for the first worker to join
                log.warning("no Dask worker is connected to %s yet: waiting for one", c.scheduler.address)
            log.info("Dask: %d worker(s); dashboard %s", n_workers, dashboard)
            t0 = time.perf_counter()
            _run(c, inputs, input_paths, todo, rows, out, retries, progress, setups)
    wall = time.perf_counter() - t0
    ordered = [rows[c.name] for c in cases]
    out.mkdir(parents=True, exist_ok=True)
    csv_path, html_path = out / "summary.csv", out / "summary.html"
    n_valid = sum(1 for r in ordered if r["valid"])
    title = f"cadadapt sweep: {n_valid} of {len(ordered)} cases valid ({method.upper()}, {Path(grid_path).name})"
    with Outputs(input_paths) as outputs:
        c_tmp, h_tmp = outputs.stage(csv_path), outputs.stage(html_path)
        c_tmp.write_text(summary_csv_text(ordered))
        h_tmp.write_text(summary_html_text(ordered, title=title, out=out))
        outputs.commit()
    log.info("%s: %d of %d cases valid; %s", out, n_valid, len(ordered), html_path)
    return Sweep(ordered, out, csv_path, html_path, wall, n_workers, setups, dashboard)


def _inputs(cad_path, grid_path, volume, method, components, units, reproject, rbf_options, thumbnails):
    """The scattered inputs (files read once here) and the input paths no
    output may overwrite."""
    cad_p, cad_b = _file_bytes(cad_path, "CAD")
    grid_p, grid_b = _file_bytes(grid_path, "grid")
    vol_p, vol_b = _file_bytes(volume, "volume grid") if volume is not None else ("", b"")
    settings = json.dumps({"method": method, "components": components, "units": units, "reproject": reproject,
                           "rbf": repr(rbf_options), "names": [Path(grid_p).suffix, Path(vol_p).suffix]},
                          sort_keys=True, default=str)
    token = _sha(cad_b, grid_b, vol_b, settings.encode())
    inputs = SweepInputs(token, method, cad_p, cad_b, grid_p, grid_b, vol_p, vol_b, components, units,
                         reproject, rbf_options, thumbnails)
    return inputs, [p for p in (cad_p, grid_p, vol_p) if p]


def _run(client, inputs, input_paths, todo, rows, out, retries, progress, setups):
    """Submit the cases, write each as it finishes, log and show progress;
    ``setups`` gets each set-up made (worker: seconds)."""
    from distributed import as_completed
    from tqdm.auto import tqdm

    [scattered] = client.scatter([inputs], broadcast=True, hash=False)
    # The set-up on one worker first: an error every case shares is raised
    # once (exit 2), and that worker's set-up is then reused by its cases.
    worker, seconds, error = client.submit(warm, scattered, key=f"cadadapt-warm-{inputs.token[:16]}",
                                           pure=False).result()
    if error is not None:
        raise UserInputError(error)
    if seconds:
        setups[worker] = seconds
    log.info("set-up on worker %s: %s (loading the CAD and grid, the %s adapter)", worker,
             f"{seconds:.2f} s" if seconds else "kept from an earlier sweep", inputs.method.upper())
    futures = {client.submit(run_case, scattered, case, key=f"cadadapt-case-{case.name}-{case.token[:12]}",
                             retries=retries, pure=False): case for case in todo}
    show = wants_bar(progress)
    bar = tqdm(total=len(todo), desc="cadadapt sweep", unit="case", disable=not show)
    n = 0
    try:
        for fut in as_completed(futures):
            case = futures[fut]
            n += 1
            try:
                result = fut.result()
            except CadadaptError as err:
                rows[case.name] = _error_row(case, "error", " ".join(str(err).split()))
            except Exception as err:        # a bug, or a worker that died more than `retries` times
                log.warning("case %s failed: %s: %s", case.name, type(err).__name__, err)
                rows[case.name] = _error_row(case, "failed", f"{type(err).__name__}: {err}")
            else:
                if result["error"] is not None:
                    rows[case.name] = _error_row(case, "error", result["error"], result["worker"])
                else:
                    _write_case(out, case, result, inputs, input_paths)
                    rows[case.name] = _row_from_report(case, json.loads(result["report"]),
                                                       setup_s=result["setup_s"], worker=result["worker"],
                                                       resumed=False)
                if result["made_setup"]:
                    setups[result["worker"]] = result["setup_s"]
            r = rows[case.name]
            bar.update()
            log.info("case %s (%d/%d): %s%s", case.name, n, len(todo), r["status"],
                     f" ({'; '.join(r['reasons'])})" if r["reasons"] else
                     f", {r['adapt_s']:.2f} s on {r['worker']}")
    finally:
        bar.close()
        for fut in futures:
            fut.cancel()
        client.cancel([scattered])

