"""Atomic writes: a temporary file in the target's folder, then a rename.

No partial output is ever left behind: on any error the temporary file is
removed and the target is untouched.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_text", "check_input_file", "refuse_inputs", "json_default"]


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


@contextlib.contextmanager
def atomic_path(target, suffix: str | None = None):
    """Yield a temporary path beside ``target``; rename it onto ``target`` on
    success, delete it on failure. ``suffix`` (default: the target's) keeps
    writers that choose a format by suffix happy."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix if suffix is not None else target.suffix,
                               dir=target.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_text(target, text: str) -> None:
    """Write ``text`` to ``target`` atomically."""
    with atomic_path(target) as tmp:
        Path(tmp).write_text(text)
