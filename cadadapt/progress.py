"""Progress of the long steps: a bar on a terminal or in Jupyter, log lines elsewhere.

Meshing, associating, setting a method up, the RBF reduction and solve,
the checks, moving a volume and the demo each run inside :func:`stage`.
A step that ends within :data:`DELAY_S` seconds shows nothing (a quick
command, or a quick refusal, writes only its own line on stderr); a
longer one shows itself once it has run that long:

* on a terminal (stderr is a TTY) or in Jupyter (an IPython kernel): a
  ``tqdm.auto`` bar (a widget in Jupyter), redrawn every second with the
  time it has run (and its count, for a step of known size);
* elsewhere (a pipe, a file, ``!cadadapt`` in a notebook, a batch job):
  lines of the ``cadadapt.progress`` logger at INFO, e.g.
  ``mesh: meshing 11 faces (the default sizes) ...``, a line every
  :data:`HEARTBEAT_S` seconds while it runs, and
  ``mesh: meshing 11 faces (the default sizes): done in 14.2 s``. The
  command line shows them on stderr (``-q`` silences them); a program
  sees them when its logging shows INFO for that logger (the library
  itself never prints).

Progress is per step, never per vertex: a stage costs a thread that waits
on an event, nothing in the work's own loops. :func:`showing` switches it
for the calls made inside it (``ca.mesh(..., progress=False)`` is
``with showing(False): ca.mesh(...)``); None keeps the caller's setting,
and at the top the default is automatic (the above).
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
import sys
import threading
import time
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

__all__ = ["stage", "showing", "interactive", "wants_bar", "Stage", "DELAY_S", "HEARTBEAT_S"]

#: A step shows itself once it has run this long (seconds); a quicker one
#: shows nothing.
DELAY_S = 2.0
#: How often a bar is redrawn while its step runs (seconds).
REFRESH_S = 1.0
#: How often a log line says a step still runs (seconds): a two-minute
#: meshing in a pipe is not two minutes of silence.
HEARTBEAT_S = 30.0

#: True: a bar; False: nothing; None: automatic (:func:`stage`).
_SETTING: contextvars.ContextVar = contextvars.ContextVar("cadadapt_progress", default=None)
#: How many stages are open around this one (an inner bar is removed when
#: its step ends, the outermost one stays).
_DEPTH: contextvars.ContextVar = contextvars.ContextVar("cadadapt_progress_depth", default=0)


def interactive() -> bool:
    """Whether a bar can be seen: stderr is a terminal, or this is an
    IPython kernel (Jupyter, where stderr is no terminal and tqdm.auto
    draws a widget)."""
    stream = sys.stderr
    try:
        tty = stream is not None and stream.isatty()
    except (AttributeError, ValueError):        # a replaced or closed stream
        tty = False
    return bool(tty) or _in_kernel()


def _in_kernel() -> bool:
    """Whether this code runs in an IPython kernel (Jupyter), not merely in
    a process that imported ipykernel (papermill's client, a test runner)."""
    ipython = sys.modules.get("IPython")
    if ipython is None or "ipykernel" not in sys.modules:
        return False
    shell = ipython.get_ipython()
    return shell is not None and type(shell).__name__ == "ZMQInteractiveShell"


@contextlib.contextmanager
def showing(progress: bool | None):
    """Progress of the steps run inside the block.

    Parameters
    ----------
    progress : bool or None
        True: a bar (even when stderr is no terminal); False: nothing
        (neither bar nor log lines); None: as around the block (automatic
        at the top: a bar on a terminal or in Jupyter, else log lines).
    """
    if progress is None:
        yield
        return
    token = _SETTING.set(bool(progress))
    try:
        yield
    finally:
        _SETTING.reset(token)


def wants_bar(progress: bool | None = None) -> bool:
    """Whether a caller's own bar (a sweep's, over its cases) is drawn:
    ``progress`` when given, else as :func:`showing` set it around the
    call, else :func:`interactive`."""
    if progress is not None:
        return bool(progress)
    setting = _SETTING.get()
    return interactive() if setting is None else setting


def _mode() -> str | None:
    """How a stage opened now is shown: "bar", "log" or None."""
    setting = _SETTING.get()
    if setting is False:
        return None
    if setting is True or interactive():
        return "bar"
    # Log lines nobody would see cost nothing: no thread at all.
    return "log" if log.isEnabledFor(logging.INFO) else None


@dataclass(eq=False)
class Stage:
    """One long step as it runs (what :func:`stage` yields).

    Attributes
    ----------
    name : str
        The step's area, the first word of its lines (``mesh``,
        ``associate``, ``adapt``, ``volume``, ``demo``).
    what : str
        What it does now (changed by :meth:`advance`).
    total : int or None
        Its count of parts, when known.
    mode : {"bar", "log"} or None
        How it is shown (None: not at all).
    outermost : bool
        No other stage is open around it (its bar stays when it ends).
    n : int
        Parts done.
    t0 : float
        ``time.perf_counter()`` at its start.
    shown : bool
        It has shown itself (it ran longer than :data:`DELAY_S`).
    bar : tqdm or None
        Its bar, once shown in "bar" mode.
    said : float
        ``time.perf_counter()`` of its last log line.
    lock : threading.Lock
        Between the step and its watcher thread.
    ended : threading.Event
        Set when the step ends.
    watcher : threading.Thread or None
        The thread that shows the step after :data:`DELAY_S`.
    """

    name: str
    what: str
    total: int | None
    mode: str | None
    outermost: bool
    n: int = 0
    t0: float = field(default_factory=time.perf_counter)
    shown: bool = False
    bar: object = None
    said: float = 0.0
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    ended: threading.Event = field(default_factory=threading.Event, repr=False)
    watcher: threading.Thread | None = field(default=None, repr=False)

    def advance(self, what: str | None = None, n: int = 1) -> None:
        """``n`` more parts done; ``what`` (optional) is what it does next."""
        if self.mode is None:
            return
        with self.lock:
            self.n += n
            changed = what is not None and what != self.what
            if changed:
                self.what = what
            if not self.shown:
                return
            if self.bar is not None:
                self.bar.set_description_str(f"cadadapt {self._label()}", refresh=False)
                self.bar.update(n)
            elif changed:
                self._say(f"{self._label()}{self._count()} ...")

    def _label(self) -> str:
        return f"{self.name}: {self.what}"

    def _ended(self) -> str:
        """What the end line names: the whole stage when it had parts."""
        return self.name if self.total else self._label()

    def _count(self) -> str:
        return f" ({self.n}/{self.total})" if self.total else ""

    def _say(self, text: str) -> None:
        self.said = time.perf_counter()
        log.info("%s", text)

    def _show(self) -> None:
        """Show the step (the lock held)."""
        self.shown = True
        if self.mode == "bar":
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.total, initial=self.n, desc=f"cadadapt {self._label()}",
                            leave=self.outermost, unit="step" if self.total else "it",
                            bar_format=None if self.total else "{desc} ({elapsed})")
        else:
            self._say(f"{self._label()}{self._count()} ...")

    def _watch(self) -> None:
        if self.ended.wait(DELAY_S):
            return
        with self.lock:
            if self.ended.is_set():
                return
            self._show()
        while not self.ended.wait(REFRESH_S if self.mode == "bar" else HEARTBEAT_S):
            with self.lock:
                if self.ended.is_set():
                    return
                if self.bar is not None:
                    self.bar.refresh()
                elif time.perf_counter() - self.said >= HEARTBEAT_S - 0.1:
                    self._say(f"{self._label()}{self._count()}: {time.perf_counter() - self.t0:.0f} s so far")

    def _start(self) -> None:
        if self.mode is not None:
            self.watcher = threading.Thread(target=self._watch, name=f"cadadapt-progress-{self.name}",
                                            daemon=True)
            self.watcher.start()

    def _end(self, ok: bool) -> None:
        if self.mode is None:
            return
        self.ended.set()
        if self.watcher is not None:
            # The watcher waits on the event: it returns at once (or once a
            # C call holding the interpreter lets it run).
            self.watcher.join(timeout=REFRESH_S)
        with self.lock:
            seconds = time.perf_counter() - self.t0
            if self.bar is not None:
                if ok:
                    self.bar.set_description_str(f"cadadapt {self._ended()}: done", refresh=False)
                self.bar.close()
            elif ok and self.mode == "log" and (self.shown or seconds >= DELAY_S):
                # Shown, or long but its watcher never ran (a C call held
                # the interpreter): the end line either way.
                self._say(f"{self._ended()}: done in {seconds:.1f} s")
            # A step that failed says nothing more: the error is its line.


@contextlib.contextmanager
def stage(name: str, what: str, total: int | None = None):
    """Run a step that may be long; show it once it has run :data:`DELAY_S`.

    Parameters
    ----------
    name : str
        The step's area (``mesh``, ``associate``, ``adapt``, ``volume``,
        ``demo``): the first word of its lines.
    what : str
        What it does, e.g. ``meshing 11 faces``.
    total : int, optional
        Its count of parts, advanced by :meth:`Stage.advance`.

    Yields
    ------
    Stage
    """
    depth = _DEPTH.get()
    st = Stage(name, what, total, _mode(), outermost=depth == 0)
    token = _DEPTH.set(depth + 1)
    st._start()
    ok = False
    try:
        yield st
        ok = True
    finally:
        _DEPTH.reset(token)
        st._end(ok)
