"""Output files, written all together or not at all; input-file checks.

Every file cadadapt writes (grids, reports, pictures, web pages, STEP) goes
through :class:`Outputs`: each target is first written to a hidden temporary
file beside it (same folder, same suffix, so a writer that picks its format
by suffix picks the same one), and only :meth:`Outputs.commit` renames the
temporary files onto their targets. On any error the temporary files and the
folders made for them are removed and every target is left as it was.
:func:`atomic_path` is the one-target case.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import stat
import tempfile
import threading
from pathlib import Path

from .errors import UserInputError

__all__ = ["Outputs", "atomic_path", "atomic_write_text", "check_input_file", "refuse_inputs", "json_default",
           "temporary_folder", "removed_on_interrupt", "forked_child", "discard_everything"]


def refuse_inputs(path, inputs, error) -> None:
    """Raise ``error`` when ``path`` is one of ``inputs`` (the same path, a
    symbolic link to it or a hard link to it): no input is ever overwritten."""
    path = Path(path)
    for inp in inputs:
        inp = Path(inp)
        same = path.resolve() == inp.resolve()
        if not same and path.exists() and inp.exists():
            with contextlib.suppress(OSError):
                same = os.path.samefile(path, inp)
        if same:
            raise error(f"{path}: refusing to write onto an input file ({inp})")


def json_default(obj):
    """``json.dumps(default=...)`` for numpy scalars and arrays."""
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def check_input_file(path: Path) -> None:
    """Raise :class:`InputFileNotFound` unless ``path`` is a readable file."""
    from .errors import InputFileNotFound

    if not path.exists():
        raise InputFileNotFound(f"{path}: no such file")
    if not path.is_file():
        raise InputFileNotFound(f"{path}: not a regular file")
    if not os.access(path, os.R_OK):
        raise InputFileNotFound(f"{path}: not readable (permission denied)")


# The temporary files of the transactions now open (absolute path -> its
# transaction): a writer handed one of them writes it in place, and the
# transaction that staged it renames it at its commit.
_STAGED: dict[str, "Outputs"] = {}

# What an interrupted process must not leave behind (the command line's
# signal watcher, :func:`discard_everything`): temporary files and folders
# outside any transaction, and forked children. One lock orders the
# watcher's clean-up after a staging or a commit in progress, so that a
# signal leaves all the outputs of a command or none of them.
_LOCK = threading.RLock()
_TEMPORARIES: set[str] = set()
_CHILDREN: set[int] = set()
# Set once a transaction has renamed all its files onto their targets: a
# command writes its outputs once, at its end, and a signal after that no
# longer undoes them (what is left to do is a line on stdout).
_WRITTEN = threading.Event()


@contextlib.contextmanager
def removed_on_interrupt(path):
    """Within the block, ``path`` (a temporary file or folder) is removed if
    the process is interrupted (:func:`discard_everything`)."""
    key = os.path.abspath(path)
    with _LOCK:
        _TEMPORARIES.add(key)
    try:
        yield path
    finally:
        with _LOCK:
            _TEMPORARIES.discard(key)


@contextlib.contextmanager
def temporary_folder(prefix: str):
    """``tempfile.TemporaryDirectory``, also removed when the process is
    interrupted. Yields its path (str)."""
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp, removed_on_interrupt(tmp):
        yield tmp


@contextlib.contextmanager
def forked_child():
    """``os.fork()``; in the parent, the child is killed if the process is
    interrupted within the block. Yields the child's pid (0 in the child,
    which must leave through ``os._exit`` inside the block)."""
    with _LOCK:
        pid = os.fork()
        if pid:
            _CHILDREN.add(pid)
    try:
        yield pid
    except BaseException:
        # The parent gave up on it (a KeyboardInterrupt in Python): the
        # child must not live on.
        if pid:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
        raise
    finally:
        if pid:
            with _LOCK:
                _CHILDREN.discard(pid)


def discard_everything() -> bool:
    """Remove every staged output and temporary of this process and kill its
    forked children: what an interrupted command line does before it exits.

    Returns
    -------
    bool
        True: everything was discarded, and the lock is held on return (the
        caller exits the process at once: no output can be staged or
        committed after it). False: the command's outputs were already
        written (a commit completed); nothing is touched, and the caller lets
        the command end as it would have.
    """
    _LOCK.acquire()
    if _WRITTEN.is_set():
        _LOCK.release()
        return False
    for pid in list(_CHILDREN):
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    # Dead before their files go: a child killed but not yet stopped could
    # still create the temporary it was about to write (seen: a forked CAD
    # reader's .brep left behind after a Ctrl-C).
    for pid in list(_CHILDREN):
        with contextlib.suppress(OSError):
            os.waitpid(pid, 0)
    for out in set(_STAGED.values()):
        out.discard()
    for path in list(_TEMPORARIES):
        if os.path.isdir(path):
            shutil.rmtree(path, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                os.unlink(path)
    return True


class Outputs:
    """Several output files, written all together or not at all.

    :meth:`stage` checks a target and gives the temporary path to write it
    to; :meth:`commit` renames every staged file onto its target. Leaving
    the ``with`` block without a commit (an exception, a failure in the last
    of the outputs) removes the temporary files and the folders made for
    them: no output is left, and never an output of this run beside stale
    ones. A committed file gets the mode of the file it replaces, or else
    the usual mode of a new file (``0o666`` less the umask; ``mkstemp``
    alone would leave ``0o600``).

    Parameters
    ----------
    inputs : iterable of path-like
        The input files: staging any of them (same path, symbolic or hard
        link) is refused.
    error : type
        The exception raised when a target is refused or cannot be written.

    Examples
    --------
    >>> with Outputs([cad_path]) as out:                  # doctest: +SKIP
    ...     grid_tmp = out.stage("adapted.vtu")
    ...     report_tmp = out.stage("report.json")
    ...     save_grid(grid, grid_tmp)
    ...     atomic_write_text(report_tmp, text)
    ...     out.commit()
    """

    def __init__(self, inputs=(), *, error=UserInputError):
        self.inputs = [Path(p) for p in inputs]
        self.error = error
        self._staged: list[tuple[Path, Path]] = []  # (temporary, target)
        self._created: list[Path] = []  # folders made for the targets

    def __enter__(self):
        return self

    def stage(self, target, *, check=None) -> Path:
        """The temporary path to write ``target`` to.

        ``target`` is refused (``error``) when it is an input, a folder or
        already staged here; ``check(target)``, if given, may refuse it too
        (e.g. by its suffix). All of this happens before any work is done.
        A missing folder is created (and removed again without a commit),
        and an empty hidden file ``.<name>.<random><suffix>`` is made beside
        the target.

        Raises
        ------
        error
            The target is refused, or its folder or temporary file cannot be
            created. One line, naming the target.
        """
        target = Path(target)
        refuse_inputs(target, self.inputs, self.error)
        if target.is_dir():
            raise self.error(f"{target}: is a folder, not a file")
        if any(os.path.abspath(t) == os.path.abspath(target) for _, t in self._staged):
            raise self.error(f"{target}: given for two outputs")
        if check is not None:
            check(target)
        with _LOCK:
            self._make_folder(target)
            try:
                fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=target.suffix, dir=target.parent)
            except OSError as exc:
                raise self.error(f"{target}: cannot write: {exc.strerror or exc}") from None
            os.close(fd)
            # Spelt like the target (relative stays relative): messages
            # naming it are turned back into the target's name on error.
            tmp = target.parent / os.path.basename(name)
            self._staged.append((tmp, target))
            _STAGED[os.path.abspath(tmp)] = self
        return tmp

    def commit(self) -> None:
        """Rename every staged file onto its target.

        Raises
        ------
        error
            A rename failed (the targets renamed before it stay written).
        """
        with _LOCK:
            self._commit()

    def _commit(self) -> None:
        new_mode = _new_file_mode()
        while self._staged:
            tmp, target = self._staged[0]
            try:
                mode = stat.S_IMODE(target.stat().st_mode) if target.exists() else new_mode
                with contextlib.suppress(OSError):
                    os.chmod(tmp, mode)
                os.replace(tmp, target)
            except OSError as exc:
                raise self.error(f"{target}: cannot write: {exc.strerror or exc}") from None
            self._staged.pop(0)
            _STAGED.pop(os.path.abspath(tmp), None)
        self._created = []
        _WRITTEN.set()

    def __exit__(self, exc_type, exc, tb):
        # A writer's message names the file it was given: name the target.
        if exc is not None and exc.args and isinstance(exc.args[0], str):
            msg = exc.args[0]
            for tmp, target in self._staged:
                msg = msg.replace(str(tmp), str(target))
            exc.args = (msg,) + exc.args[1:]
        self.discard()
        return False

    def discard(self) -> None:
        """Remove the staged temporary files and the folders made for them."""
        with _LOCK:
            for tmp, _ in self._staged:
                _STAGED.pop(os.path.abspath(tmp), None)
                with contextlib.suppress(OSError):
                    tmp.unlink()
            self._staged = []
            for folder in sorted(set(self._created), key=lambda p: len(p.parts), reverse=True):
                with contextlib.suppress(OSError):  # not empty: someone else's file is there
                    folder.rmdir()
            self._created = []

    def _make_folder(self, target: Path) -> None:
        missing = []
        parent = target.absolute().parent
        while not parent.exists():
            missing.append(parent)
            parent = parent.parent
        try:
            target.absolute().parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            for folder in missing:  # deepest first
                with contextlib.suppress(OSError):
                    folder.rmdir()
            raise self.error(f"{target}: cannot create the folder: {exc.strerror or exc}") from None
        self._created += missing


def _new_file_mode() -> int:
    # The umask can only be read by setting it: set it back at once.
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(target, *, inputs=(), error=UserInputError):
    """Yield the path to write ``target`` to, atomically: the one-target
    case of :class:`Outputs` (renamed onto ``target`` on success, removed on
    failure, with the folders made for it).

    A ``target`` that is itself a staged temporary file of an open
    :class:`Outputs` (as the command line hands to :func:`save_grid`) is
    yielded as it is: its transaction renames it at its commit.
    """
    if os.path.abspath(target) in _STAGED:
        yield Path(target)
        return
    with Outputs(inputs, error=error) as out:
        tmp = out.stage(target)
        yield tmp
        out.commit()


def atomic_write_text(target, text: str) -> None:
    """Write ``text`` to ``target`` atomically."""
    with atomic_path(target) as tmp:
        Path(tmp).write_text(text)
