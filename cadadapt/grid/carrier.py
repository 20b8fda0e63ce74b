"""The carrier of the pipeline: a surface grid with its frozen CAD association.

The association of vertices to the CAD travels in grid files as point data
(``CONTRACT.md``, "Grid files")::

    cad_face   int32   (N,)    face index of the vertex, -1 if not on the CAD
    cad_uv     float64 (N, 2)  (u, v) on cad_face (NaN allowed where cad_face = -1)
    cad_face2  int32   (N,)    second face on an edge shared by two faces, else -1
    cad_uv2    float64 (N, 2)  (u, v) on cad_face2
    cad_face3  int32   (N,)    third face where three faces meet (a corner), else -1
    cad_uv3    float64 (N, 2)  (u, v) on cad_face3

Inside cadadapt the same data is held as *slots*: ``faces`` (N, 3) int32
and ``uv`` (N, 3, 2) float64, slot k of vertex i being its (k+1)-th face and
the (u, v) on it (``-1`` / NaN when empty; a vertex's faces fill the slots
from the first). :class:`Association` checks the arrays once, where they
enter (a file, a mesher, the point inversion, a user's arrays) and is
immutable after; :class:`SurfaceGrid` pairs it with the grid's vertices and
cells. The stages take a :class:`SurfaceGrid` and trust it.

The question "the (u, v) of vertex i on face f", asked all over the
pipeline, is :func:`uv_on_face` (and :meth:`Association.uv_on`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from ..coerce import as_vertex_face_ids, as_vertex_uv
from ..errors import GridReadError
from . import cells as C

__all__ = ["ASSOCIATION_ARRAYS", "SLOTS", "Association", "SurfaceGrid", "association", "set_association",
           "strip_association", "uv_on_face", "set_uv_on_face"]

#: Names of the association's point-data arrays, slot by slot.
ASSOCIATION_ARRAYS = ("cad_face", "cad_uv", "cad_face2", "cad_uv2", "cad_face3", "cad_uv3")
_FACE_NAMES = ASSOCIATION_ARRAYS[0::2]
_UV_NAMES = ASSOCIATION_ARRAYS[1::2]

#: Faces a vertex can carry: one inside a face, two on an edge, three at a corner.
SLOTS = 3


# ---------------------------------------------------------------------------
# Slot arrays: plain functions
# ---------------------------------------------------------------------------

def uv_on_face(faces: np.ndarray, uv: np.ndarray, face: int, idx=None) -> np.ndarray:
    """(u, v) of vertices ``idx`` on ``face`` (NaN where they do not carry it).

    Parameters
    ----------
    faces : (N, K) int
        Slots of face indices.
    uv : (N, K, 2) float, or (N, K, 2, ...)
        Per-slot values: (u, v), or anything slot-shaped (the derivatives'
        tangents carry a trailing axis of design variables).
    face : int
    idx : (n,) int, optional
        Vertices (default: all).

    Returns
    -------
    (n, 2) float, or (n, 2, ...) with ``uv``'s trailing axes
    """
    idx = np.arange(len(faces)) if idx is None else np.asarray(idx)
    if idx.dtype == bool:
        idx = np.flatnonzero(idx)
    # Slot by slot, the last first so that the first slot holding the face
    # wins (argmax and any over the short axis of (n, K) cost several times
    # more than K passes).
    out = np.full((len(idx),) + uv.shape[2:], np.nan, dtype=np.result_type(uv.dtype, float))   # (n, 2, ...)
    for slot in range(faces.shape[1] - 1, -1, -1):
        hit = faces[idx, slot] == face
        out[hit] = uv[idx[hit], slot]
    return out


def set_uv_on_face(faces: np.ndarray, uv: np.ndarray, face: int, idx, values) -> None:
    """Write (u, v) ``values`` (n, 2) of vertices ``idx`` on ``face`` into the
    slot that holds ``face`` (in place; vertices not on ``face`` are left)."""
    idx = np.asarray(idx)
    hit = faces[idx] == face
    ok = hit.any(axis=1)
    k = np.argmax(hit, axis=1)
    uv[idx[ok], k[ok]] = np.asarray(values)[ok]


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False, init=False)
class Association:
    """Which CAD face(s) each vertex lies on, and its (u, v) there.

    Parameters
    ----------
    cad_face : array_like, shape (N,)
        Face index of each vertex, ``-1`` if the vertex is not on the CAD.
    cad_uv : array_like, shape (N, 2)
        (u, v) of each vertex on ``cad_face``; finite where ``cad_face >= 0``.
    cad_face2, cad_face3 : array_like, shape (N,), optional
        Second face (a vertex on an edge) and third face (a corner), else
        ``-1`` (the default). A vertex's faces fill the slots from the
        first (one face may come twice: a vertex on a closed face's own
        seam has two (u, v) on it).
    cad_uv2, cad_uv3 : array_like, shape (N, 2), optional
        (u, v) on them, finite where the face is given.

    Attributes
    ----------
    faces : numpy.ndarray, int32 (N, 3)
        The slots; read-only.
    uv : numpy.ndarray, float64 (N, 3, 2)
        Read-only.

    Raises
    ------
    GridReadError
        An array has the wrong shape, length or dtype, or inconsistent values;
        the message names the array and the first bad vertex.
    """

    faces: np.ndarray
    uv: np.ndarray

    def __init__(self, cad_face, cad_uv, cad_face2=None, cad_uv2=None, cad_face3=None, cad_uv3=None):
        # The one place where association arrays are coerced and checked.
        given = (cad_face, cad_uv, cad_face2, cad_uv2, cad_face3, cad_uv3)
        try:
            f0 = as_vertex_face_ids(cad_face, "cad_face")
            n = f0.shape[0]
            faces = np.full((n, SLOTS), -1, dtype=np.int32)
            uv = np.full((n, SLOTS, 2), np.nan)
            for k in range(SLOTS):
                fa, ua = given[2 * k], given[2 * k + 1]
                fname, uname = _FACE_NAMES[k], _UV_NAMES[k]
                if fa is not None:
                    faces[:, k] = as_vertex_face_ids(fa, fname, n)
                if ua is None:
                    if (faces[:, k] >= 0).any():
                        raise ValueError(f"{uname} is missing but {fname} gives faces")
                else:
                    uv[:, k] = as_vertex_uv(ua, uname, n, defined=faces[:, k] >= 0)
        except ValueError as exc:
            raise GridReadError(str(exc)) from None
        for k in range(1, SLOTS):
            orphan = (faces[:, k] >= 0) & (faces[:, k - 1] < 0)
            if orphan.any():
                i = int(np.flatnonzero(orphan)[0])
                nth = ("second", "third")[k - 1]
                raise GridReadError(f"{_FACE_NAMES[k]}: vertex {i} has a {nth} face ({faces[i, k]}) but no "
                                    f"{('first', 'second')[k - 1]} face ({_FACE_NAMES[k - 1]} = -1)")
        uv[faces < 0] = np.nan
        object.__setattr__(self, "faces", _read_only(faces))
        object.__setattr__(self, "uv", _read_only(uv))

    @classmethod
    def from_slots(cls, faces: np.ndarray, uv: np.ndarray) -> "Association":
        """An association from slot arrays the pipeline made itself (a
        mesher's, the inversion's, an adaptation's): taken as they are,
        without the checks a user's arrays get."""
        new = object.__new__(cls)
        object.__setattr__(new, "faces", _read_only(np.asarray(faces, dtype=np.int32)))
        object.__setattr__(new, "uv", _read_only(np.asarray(uv, dtype=np.float64)))
        return new

    @classmethod
    def unassociated(cls, n: int) -> "Association":
        """An association of ``n`` vertices none of which is on the CAD."""
        return cls.from_slots(np.full((n, SLOTS), -1, np.int32), np.full((n, SLOTS, 2), np.nan))

    def with_uv(self, uv: np.ndarray) -> "Association":
        """The same faces with other parameters (an adapted grid's)."""
        return Association.from_slots(self.faces, uv)

    # -- the contract's arrays ----------------------------------------------
    @property
    def cad_face(self) -> np.ndarray:
        return self.faces[:, 0]

    @property
    def cad_uv(self) -> np.ndarray:
        return self.uv[:, 0]

    @property
    def cad_face2(self) -> np.ndarray:
        return self.faces[:, 1]

    @property
    def cad_uv2(self) -> np.ndarray:
        return self.uv[:, 1]

    @property
    def cad_face3(self) -> np.ndarray:
        return self.faces[:, 2]

    @property
    def cad_uv3(self) -> np.ndarray:
        return self.uv[:, 2]

    def arrays(self) -> dict:
        """The contract's six point-data arrays {name: array}."""
        out = {}
        for k in range(SLOTS):
            out[_FACE_NAMES[k]] = self.faces[:, k]
            out[_UV_NAMES[k]] = self.uv[:, k]
        return out

    # -- questions ------------------------------------------------------------
    @property
    def n_vertices(self) -> int:
        """Number of vertices N."""
        return int(self.faces.shape[0])

    @property
    def on_cad(self) -> np.ndarray:
        """(N,) bool: vertices on a CAD face."""
        return self.faces[:, 0] >= 0

    @property
    def n_faces(self) -> np.ndarray:
        """(N,) int: how many faces each vertex carries (0 to 3)."""
        return (self.faces >= 0).sum(axis=1)

    def uv_on(self, face: int, idx=None) -> np.ndarray:
        """(n, 2) (u, v) of vertices ``idx`` on ``face`` (NaN where not on it)."""
        return uv_on_face(self.faces, self.uv, face, idx)

    def vertices_on(self, face: int) -> np.ndarray:
        """Indices of the vertices that carry ``face`` in any slot."""
        hit = self.faces[:, 0] == face
        for slot in range(1, self.faces.shape[1]):
            hit |= self.faces[:, slot] == face
        return np.flatnonzero(hit)

    def __repr__(self) -> str:
        nf = self.n_faces
        return (f"Association(n_vertices={self.n_vertices}, on_cad={int((nf > 0).sum())}, "
                f"on_two_faces={int((nf == 2).sum())}, on_three_faces={int((nf == 3).sum())})")


# ---------------------------------------------------------------------------
# Association <-> pyvista point data
# ---------------------------------------------------------------------------

def _vtk_array(data, name):
    """The array ``name`` of a vtkFieldData as numpy, or None when absent."""
    from vtkmodules.util.numpy_support import vtk_to_numpy

    arr = data.GetAbstractArray(name)
    if arr is None:
        return None
    if not arr.IsNumeric():
        raise GridReadError(f"{name} must be a numeric point-data array, got a {arr.GetClassName()}")
    return vtk_to_numpy(arr)


def association(grid) -> Association | None:
    """The association arrays of ``grid``, coerced and checked.

    Parameters
    ----------
    grid : pyvista.DataSet
        A grid with N vertices.

    Returns
    -------
    Association or None
        None when the grid has no ``cad_face`` point data (not associated:
        the caller associates it by point inversion). The second and third
        slots default to "no face" when absent.

    Raises
    ------
    GridReadError
        An array has the wrong length, shape or dtype, holds a NaN (u, v)
        where the vertex is on a face, is cell data instead of point data, or
        ``cad_uv`` is missing; the message names the array and the first bad
        vertex.
    """
    n = grid.GetNumberOfPoints()
    pd, cd = grid.GetPointData(), grid.GetCellData()
    for name in ASSOCIATION_ARRAYS:
        if cd.GetAbstractArray(name) is not None and pd.GetAbstractArray(name) is None:
            raise GridReadError(f"{name} is cell data; the association must be point data "
                                f"(one value per vertex)")
    raw = {name: _vtk_array(pd, name) for name in ASSOCIATION_ARRAYS}
    if raw["cad_face"] is None:
        present = [k for k, v in raw.items() if v is not None]
        if present:
            raise GridReadError(f"{present[0]} is present but cad_face is missing")
        return None
    if raw["cad_uv"] is None:
        raise GridReadError("cad_face is present but cad_uv is missing")
    for name, arr in raw.items():
        if arr is not None and arr.shape[0] != n:
            raise GridReadError(f"{name} has {arr.shape[0]} values, but the grid has {n} vertices")
    return Association(**raw)


def set_association(grid, assoc: Association) -> None:
    """Write ``assoc`` into ``grid`` as its point-data arrays (in place).

    Parameters
    ----------
    grid : pyvista.DataSet
        A grid with N vertices; existing association arrays are replaced.
    assoc : Association
        N vertices.

    Raises
    ------
    GridReadError
        ``assoc`` does not have one entry per vertex of ``grid``.
    """
    if not isinstance(assoc, Association):
        raise TypeError(f"assoc must be an Association, got {type(assoc).__name__}")
    if assoc.n_vertices != grid.n_points:
        raise GridReadError(f"cad_face has {assoc.n_vertices} values, but the grid has "
                            f"{grid.n_points} vertices")
    for name, values in assoc.arrays().items():
        # A writable copy: VTK keeps a pointer to the buffer, the
        # Association must stay immutable.
        grid.point_data[name] = np.array(values)


def strip_association(grid):
    """A deep copy of ``grid`` without the association arrays.

    Parameters
    ----------
    grid : pyvista.DataSet

    Returns
    -------
    pyvista.DataSet
        Same type, topology, points and other data; ``grid`` is untouched.
    """
    out = grid.copy(deep=True)
    for name in ASSOCIATION_ARRAYS:
        if name in out.point_data:
            del out.point_data[name]
    return out


# ---------------------------------------------------------------------------
# The surface grid
# ---------------------------------------------------------------------------

def as_unstructured(grid):
    """``grid`` as a ``pyvista.UnstructuredGrid`` (itself when it is one;
    polygons of a PolyData kept in order; a :class:`SurfaceGrid` with its
    association as point data)."""
    import pyvista as pv

    if isinstance(grid, SurfaceGrid):
        return grid.to_pyvista()
    if isinstance(grid, pv.UnstructuredGrid):
        return grid
    if isinstance(grid, pv.PolyData):
        return _polydata_to_unstructured(grid)
    if isinstance(grid, pv.DataSet):
        return grid.cast_to_unstructured_grid()
    wrapped = pv.wrap(grid)
    if wrapped is None or not isinstance(wrapped, pv.DataSet):
        raise TypeError(f"expected a pyvista grid, got {type(grid).__name__}")
    return as_unstructured(wrapped)


def _polydata_to_unstructured(poly):
    """PolyData polygons as an UnstructuredGrid, cell order and data kept.

    Built at the VTK level (the same vtkPoints and cell array, the data
    shallow-copied) rather than through numpy views of VTK memory, which VTK
    9.6's Python wrapping does not survive (see cadadapt.grid.io._prepared).
    """
    import pyvista as pv
    from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
    from vtkmodules.vtkCommonCore import VTK_UNSIGNED_CHAR

    if poly.GetNumberOfLines() or poly.GetNumberOfVerts() or poly.GetNumberOfStrips():
        raise GridReadError("the polydata holds lines, vertices or strips besides polygons; only "
                            "polygonal polydata is supported (an unstructured grid, .vtu, may hold any cells)")
    polys = poly.GetPolys()
    sizes = np.diff(vtk_to_numpy(polys.GetOffsetsArray()).astype(np.int64))
    types = np.where(sizes == 3, C.TRIANGLE, np.where(sizes == 4, C.QUAD, C.POLYGON)).astype(np.uint8)
    grid = pv.UnstructuredGrid()
    if poly.GetPoints() is not None:
        grid.SetPoints(poly.GetPoints())
    grid.SetCells(numpy_to_vtk(types, deep=True, array_type=VTK_UNSIGNED_CHAR), polys)
    grid.GetPointData().ShallowCopy(poly.GetPointData())
    grid.GetCellData().ShallowCopy(poly.GetCellData())
    grid.GetFieldData().ShallowCopy(poly.GetFieldData())
    return grid


def surface_cells(grid):
    """The triangles and quads of a surface grid, in cell order.

    Returns
    -------
    types : (M,) uint8
    cells : (M, 4) int64
        ``-1`` fourth entry for a triangle.

    Raises
    ------
    GridReadError
        A cell is neither a triangle nor a quad (the message names the first).
    """
    ug = as_unstructured(grid)
    types = np.asarray(ug.celltypes, dtype=np.uint8)
    bad = (types != C.TRIANGLE) & (types != C.QUAD)
    if bad.any():
        c = int(np.flatnonzero(bad)[0])
        raise GridReadError(f"a surface grid of triangles and quads is needed, but cell {c} "
                            f"is a {C.type_name(types[c])}")
    conn = np.asarray(ug.cell_connectivity, dtype=np.int64)
    offs = np.asarray(ug.cell_offsets, dtype=np.int64)[:-1]
    k = np.where(types == C.QUAD, 4, 3)
    cells = np.full((len(types), 4), -1, dtype=np.int64)
    for j in range(4):
        has = k > j
        cells[has, j] = conn[offs[has] + j]
    return types, cells


def surface_triangles(grid, *, return_cells: bool = False):
    """The vertices and triangles of a triangle and/or quad surface grid.

    Each quad ``(a, b, c, d)`` is split along its diagonal a-c into the two
    triangles ``(a, b, c)`` and ``(a, c, d)`` (same orientation). Triangles
    come in cell order, a quad's two triangles one after the other.

    Returns
    -------
    points : numpy.ndarray, float64 (N, 3)
        The grid's vertices (a copy).
    triangles : numpy.ndarray, int64 (M, 3)
    cells : numpy.ndarray, int64 (M,)
        Only with ``return_cells``: the cell of each triangle.

    Raises
    ------
    GridReadError
        A cell is neither a triangle nor a quad (the message names the first).
    """
    types, cells = surface_cells(grid)
    tris, cell_of = C.triangulate(types, cells)
    points = np.array(as_unstructured(grid).points, dtype=np.float64)
    return (points, tris, cell_of) if return_cells else (points, tris)


#: The cached views of :class:`SurfaceGrid` that depend on its cells only.
_TOPOLOGY = ("_triangulation", "edges")


@dataclass(frozen=True, eq=False)
class SurfaceGrid:
    """A surface grid with its CAD association: what every stage takes.

    Build it with :meth:`from_pyvista` (a grid from :func:`cadadapt.load_grid`,
    :func:`cadadapt.mesh` or :func:`cadadapt.associate`) or
    :meth:`from_arrays`; both check the data once. The arrays are read-only.

    Attributes
    ----------
    points : (N, 3) float64
    types : (M,) uint8
        VTK cell type of each cell (TRIANGLE or QUAD).
    cells : (M, 4) int64
        Vertex ids of each cell (``-1`` fourth entry for a triangle).
    association : Association
    dataset : pyvista.DataSet or None
        The grid it was made from (a private copy, never modified): its
        other point, cell and field data go on to :meth:`to_pyvista`.
    """

    points: np.ndarray
    types: np.ndarray
    cells: np.ndarray
    association: Association
    dataset: object = field(default=None, repr=False)

    def __post_init__(self):
        if self.association.n_vertices != len(self.points):
            raise GridReadError(f"the association has {self.association.n_vertices} vertices, the grid "
                                f"{len(self.points)}")

    @classmethod
    def from_pyvista(cls, grid, assoc: Association | None = None) -> "SurfaceGrid":
        """The carrier of a pyvista surface grid (its association read and
        checked, or ``assoc`` when given; unassociated vertices otherwise)."""
        from ..coerce import as_points

        types, cells = surface_cells(grid)
        ug = as_unstructured(grid)
        try:
            points = as_points(ug.points, "the grid's points")
        except ValueError as exc:
            raise GridReadError(str(exc)) from None
        if assoc is None:
            assoc = association(ug)
        if assoc is None:
            assoc = Association.unassociated(len(points))
        return cls(_read_only(points), _read_only(types), _read_only(cells), assoc, ug.copy(deep=True))

    @classmethod
    def from_arrays(cls, points, cells, cad_face=None, cad_uv=None, cad_face2=None, cad_uv2=None,
                    cad_face3=None, cad_uv3=None) -> "SurfaceGrid":
        """The carrier of plain arrays: ``cells`` (M, 3) triangles or (M, 4)
        quads (or (M, 4) with ``-1`` fourth entries for triangles)."""
        from ..coerce import as_points

        points = as_points(points)
        cells = np.asarray(cells, dtype=np.int64)
        if cells.ndim != 2 or cells.shape[1] not in (3, 4):
            raise GridReadError(f"cells must have shape (M, 3) or (M, 4), got {cells.shape}")
        if cells.shape[1] == 3:
            cells = np.c_[cells, np.full(len(cells), -1, dtype=np.int64)]
        types = np.where(cells[:, 3] >= 0, C.QUAD, C.TRIANGLE).astype(np.uint8)
        used = cells[cells >= 0]
        if used.size and (used.min() < 0 or used.max() >= len(points)):
            raise GridReadError(f"a cell refers to vertex {int(used.max())}, but there are {len(points)} vertices")
        assoc = (Association.unassociated(len(points)) if cad_face is None else
                 Association(cad_face, cad_uv, cad_face2, cad_uv2, cad_face3, cad_uv3))
        return cls(_read_only(points), _read_only(types), _read_only(cells), assoc)

    def with_points(self, points, association: Association | None = None) -> "SurfaceGrid":
        """The same cells with new points (and association): an adapted grid.
        The cells' triangles and edges, where this grid has computed them,
        are the new grid's too (the same cells)."""
        out = SurfaceGrid(_read_only(points), self.types, self.cells,
                          self.association if association is None else association, self.dataset)
        for name in _TOPOLOGY:
            if name in self.__dict__:
                out.__dict__[name] = self.__dict__[name]
        return out

    def to_pyvista(self, **point_data):
        """A ``pyvista.UnstructuredGrid`` of this grid: the source dataset's
        other data kept, the association arrays set, and ``point_data``
        added."""
        if self.dataset is not None:
            out = self.dataset.copy(deep=True)
            out.points = np.array(self.points)
        else:
            out = C.to_unstructured(self.points, self.types, self.cells)
        set_association(out, self.association)
        for name, values in point_data.items():
            out.point_data[name] = values
        return out

    # -- derived views (computed once) ---------------------------------------
    @property
    def n_vertices(self) -> int:
        return int(len(self.points))

    @property
    def n_cells(self) -> int:
        return int(len(self.types))

    @functools.cached_property
    def _triangulation(self):
        return C.triangulate(self.types, self.cells)

    @property
    def triangles(self) -> np.ndarray:
        """(T, 3) int64: the cells as triangles (a quad gives two)."""
        return self._triangulation[0]

    @property
    def triangle_cell(self) -> np.ndarray:
        """(T,) int64: the cell of each triangle."""
        return self._triangulation[1]

    @functools.cached_property
    def edges(self) -> np.ndarray:
        """(E, 2) int64: the cells' unique edges."""
        return C.edges(self.types, self.cells)

    def quality(self, points=None) -> dict:
        """Cell quality (:func:`cadadapt.grid.cells.quality`) of these cells,
        at ``points`` (default: the grid's)."""
        return C.quality(self.points if points is None else points, self.types, self.cells)
