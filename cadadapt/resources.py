"""How much a job needs, checked before it starts (a grid of a billion
vertices is refused at once with the estimate, not found out after minutes
and gigabytes)."""

from __future__ import annotations

import math
import os

from .errors import UserInputError

__all__ = ["BYTES_PER_VERTEX", "BASE_BYTES", "available_memory", "check_memory"]

#: Peak memory of meshing a surface grid and associating it, per vertex
#: (measured: 0.5 GB at 20,000 vertices, 0.84 GB at 200,000 on the bundled
#: F6; gmsh's own mesh dominates), and the start-up's.
BYTES_PER_VERTEX, BASE_BYTES = 2000, 500e6


def available_memory() -> float:
    """Bytes of memory this machine can give now (``MemAvailable``; the
    physical memory where that is not known)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return math.inf


def check_memory(n_vertices: int, option: str) -> None:
    """Raise :class:`UserInputError` (exit 2) when meshing ``n_vertices``
    vertices would need more memory than is available; ``option`` names the
    input in the message."""
    need = BASE_BYTES + BYTES_PER_VERTEX * float(n_vertices)
    have = available_memory()
    if need > have:
        raise UserInputError(f"{option}: a grid of about {n_vertices:,} vertices needs about {need / 1e9:,.3g} GB "
                             f"of memory ({BYTES_PER_VERTEX} bytes a vertex); {have / 1e9:.3g} GB is available")
