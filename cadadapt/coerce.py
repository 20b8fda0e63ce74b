"""Coercion of array arguments at the library's boundaries, in one place.

Like meshio's ``Mesh.points``: points are ``(N, 3)`` float64, parametric
coordinates ``(N, 2)`` float64, face ids ``(N,)`` int32. Every public function
coerces its array arguments through these helpers and nowhere else.
"""

from __future__ import annotations

import numpy as np

__all__ = ["as_points", "as_uv", "as_face_ids", "as_vertex_face_ids", "as_vertex_uv"]


def _as_float(a, cols: int, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == cols:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != cols:
        raise ValueError(f"{name} must have shape (n, {cols}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise ValueError(f"{name} has a non-finite value (NaN or inf) at row {bad}")
    return np.ascontiguousarray(arr)


def as_points(a, name: str = "points") -> np.ndarray:
    """``a`` as a C-contiguous (N, 3) float64 array of finite values."""
    return _as_float(a, 3, name)


def as_uv(a, name: str = "uv") -> np.ndarray:
    """``a`` as a C-contiguous (N, 2) float64 array of finite values."""
    return _as_float(a, 2, name)


def as_face_ids(a, name: str = "cad_face") -> np.ndarray:
    """``a`` as an (N,) int32 array (``-1`` meaning no face)."""
    arr = np.asarray(a)
    if arr.ndim != 1:
        raise ValueError(f"{name} must have shape (n,), got {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise ValueError(f"{name} must hold integer face indices")
    return arr.astype(np.int32)


# Per-vertex association arrays (``cad_face``, ``cad_uv``, ...) as they come out
# of grid files: the dtype may be anything a file format stores (Gmsh keeps
# only doubles), so these check values, not just types, and name the first
# bad vertex so that the user can find it.

_INT32_MAX = int(np.iinfo(np.int32).max)


def _first(mask) -> int:
    return int(np.flatnonzero(mask)[0])


def as_vertex_face_ids(a, name: str = "cad_face", n: int | None = None) -> np.ndarray:
    """``a`` as an (N,) int32 array of face indices, ``-1`` meaning no face.

    Any numeric dtype is accepted as long as every value is an integer in
    ``[-1, 2**31 - 1]`` (files that store only doubles, e.g. Gmsh, give
    ``3.0``); an ``(N, 1)`` array is flattened. ``n`` is the expected length.
    Raises ``ValueError`` naming ``name`` and the first bad vertex.
    """
    arr = np.asarray(a)
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{name} must hold integer face indices, got dtype {arr.dtype}")
    if arr.ndim == 2 and arr.shape[1] == 1:
        arr = arr[:, 0]
    if arr.ndim != 1:
        raise ValueError(f"{name} must have shape (n,) (one face index per vertex), got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{name} has {arr.shape[0]} values, but the grid has {n} vertices")
    if arr.dtype.kind == "f":
        bad = ~np.isfinite(arr) | (arr != np.round(arr))
        if bad.any():
            i = _first(bad)
            raise ValueError(f"{name}: vertex {i} has {arr[i].item()!r}, not an integer face index")
    bad = (arr < -1) | (arr > _INT32_MAX)
    if bad.any():
        i = _first(bad)
        raise ValueError(f"{name}: vertex {i} has {arr[i].item()!r}; face indices are >= 0, or -1 for no face")
    return np.ascontiguousarray(arr, dtype=np.int32)


def as_vertex_uv(a, name: str = "cad_uv", n: int | None = None, defined=None) -> np.ndarray:
    """``a`` as a C-contiguous (N, 2) float64 array of parameters.

    ``defined`` is an optional (N,) boolean mask of the vertices whose (u, v)
    must be finite (those on a face); elsewhere NaN is allowed (no face, no
    parameters). Raises ``ValueError`` naming ``name`` and the first bad vertex.
    """
    arr = np.asarray(a)
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{name} must hold (u, v) numbers, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n, 2) (one (u, v) per vertex), got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{name} has {arr.shape[0]} values, but the grid has {n} vertices")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if defined is not None:
        bad = np.asarray(defined, dtype=bool) & ~np.isfinite(arr).all(axis=1)
        if bad.any():
            i = _first(bad)
            raise ValueError(f"{name}: vertex {i} is on a CAD face but its (u, v) is "
                             f"({arr[i, 0].item()!r}, {arr[i, 1].item()!r}); it must be finite")
    return arr
