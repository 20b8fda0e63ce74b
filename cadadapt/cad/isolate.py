"""OCCT reads in a forked child process, so that a crash is an error, not the end.

OCCT's readers can crash the interpreter on files that pass their own load
check (a truncated IGES file, some garbled STEP files): a segmentation fault
cannot be caught in-process. :func:`read_isolated` runs a read in a forked
child, which writes the shape in OCCT's exact binary BRep format and reports
the names and errors through a pipe; a crash of the child becomes
:class:`OcctCrashed`.

The child is a fork, so the read it runs may close over anything the parent
holds (the parsed IGES file, for one) without pickling it.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import tempfile
import uuid
import warnings
from typing import Callable

from OCP.BinTools import BinTools
from OCP.TopoDS import TopoDS_Shape

from ..errors import CadReadError
from ..files import forked_child, removed_on_interrupt
from .kernel import OcctReadFailed

__all__ = ["read_isolated", "OcctCrashed", "ChildInputError", "OcctReadFailed"]

#: What a read returns: the shape (None when nothing was transferred) and
#: what else it learnt of the file (a JSON-able dict: named face groups,
#: units, warnings...).
Read = Callable[[], "tuple[TopoDS_Shape | None, dict]"]


class OcctCrashed(Exception):
    """OCCT killed the process that read the file (caught in a child)."""


class ChildInputError(Exception):
    """A user-input error raised in the reading child; its message is final."""


def read_isolated(read: Read) -> tuple[TopoDS_Shape | None, dict]:
    """Run ``read()`` in a forked child process and bring its shape back.

    Where ``fork`` is unavailable (or ``CADADAPT_NO_FORK=1``) ``read`` runs
    in-process and its exceptions propagate unchanged.

    Parameters
    ----------
    read : callable
        Takes no argument and returns ``(shape, info)``: a
        ``TopoDS_Shape`` or None, and a JSON-able dict.

    Returns
    -------
    shape : TopoDS_Shape or None
    info : dict

    Raises
    ------
    OcctCrashed
        The child died (a signal, or an exit without a report).
    ChildInputError
        ``read`` raised a :class:`~cadadapt.errors.CadReadError` (its message
        names file, entity and line already).
    OcctReadFailed
        ``read`` raised it, or any other exception (reported as
        ``"TypeName: message"``).
    """
    if not hasattr(os, "fork") or os.environ.get("CADADAPT_NO_FORK") == "1":
        return read()
    # The name is registered for removal before the file exists: an
    # interrupt between the two would leave it behind.
    tmp = os.path.join(tempfile.gettempdir(), f"cadadapt-{os.getpid()}-{uuid.uuid4().hex}.brep")
    with removed_on_interrupt(tmp):
        return _read_forked(read, tmp)


def _read_forked(read: Read, tmp: str):
    try:
        rfd, wfd = os.pipe()
        with warnings.catch_warnings():
            # Python >= 3.12 warns about fork in a threaded process; the
            # child only runs OCCT's reader and leaves through os._exit.
            warnings.simplefilter("ignore", DeprecationWarning)
            with forked_child() as pid:
                if pid == 0:  # pragma: no cover - runs in the child
                    os.close(rfd)
                    _child(read, tmp, wfd)
                os.close(wfd)
                with os.fdopen(rfd, "rb") as pipe:
                    raw = pipe.read()
                _, status = os.waitpid(pid, 0)
        if os.WIFSIGNALED(status) or not raw:
            sig = os.WTERMSIG(status) if os.WIFSIGNALED(status) else None
            raise OcctCrashed(signal.Signals(sig).name if sig else f"exit status {os.WEXITSTATUS(status)}")
        msg = json.loads(raw)
        if msg.get("user"):
            raise ChildInputError(msg["error"])
        if not msg["ok"]:
            raise OcctReadFailed(msg["error"])
        shape = None
        if msg["shape"]:
            shape = TopoDS_Shape()
            BinTools.Read_s(shape, tmp)
        return shape, msg["info"]
    finally:
        with contextlib.suppress(OSError):
            os.unlink(tmp)


def _child(read: Read, tmp: str, wfd: int):  # pragma: no cover - runs in the child
    """Run the read, write the shape to ``tmp`` and the report to ``wfd``; never return."""
    # The parent's command line may have blocked SIGINT/SIGTERM for its
    # watcher thread, which a fork does not copy. A Ctrl-C on the terminal
    # reaches the child too: it leaves the parent to decide (the parent
    # kills it, or is interrupted itself and kills it); SIGTERM ends it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_SETMASK, [])
    try:
        shape, info = read()
        if shape is not None:
            BinTools.Write_s(shape, tmp)
        msg = {"ok": True, "shape": shape is not None, "info": info}
    except OcctReadFailed as err:
        msg = {"ok": False, "error": str(err)}
    except CadReadError as err:  # names file, entity and line already
        msg = {"ok": False, "error": str(err), "user": True}
    except BaseException as err:  # reported to the parent, never raised here
        msg = {"ok": False, "error": f"{type(err).__name__}: {err}"}
    data = json.dumps(msg).encode()
    try:
        while data:
            data = data[os.write(wfd, data):]
    except OSError:         # the parent is gone
        os._exit(1)
    # Leave without running the parent's atexit handlers or flushing its
    # buffers a second time.
    os._exit(0)
