"""Helpers the format modules share."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import GridWriteError
from .. import cells as C


def runs(values) -> list[tuple[int, int]]:
    """(start, stop) of the runs of equal consecutive values."""
    values = np.asarray(values)
    if values.size == 0:
        return []
    cut = np.flatnonzero(values[1:] != values[:-1]) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [values.size]])
    return list(zip(starts.tolist(), stops.tolist()))


def linear_cells(out, path: Path, title: str, allowed=None):
    """(types, connectivity (flat), offsets) after checking the cell types."""
    types = np.asarray(out.celltypes)
    allowed = set(C.LINEAR_NODES) if allowed is None else set(allowed)
    bad = ~np.isin(types, sorted(allowed))
    if bad.any():
        c = int(np.flatnonzero(bad)[0])
        raise GridWriteError(f"{path}: {title} cannot hold cell {c} "
                             f"({C.type_name(types[c])}); write .vtu instead")
    return types, np.asarray(out.cell_connectivity, dtype=np.int64), np.asarray(out.cell_offsets, dtype=np.int64)
