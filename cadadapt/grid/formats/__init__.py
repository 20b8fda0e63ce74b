"""The grid file formats: one module per format, behind one registry.

Formats (suffix, case-insensitive; "assoc." = the association arrays
survive a round trip, bit for bit):

=============  ==============  ========  ======  =====================================
suffix         read            write     assoc.  notes
=============  ==============  ========  ======  =====================================
.vtu           VTK             VTK       yes     XML; binary + zlib (default) or ASCII
.vtp           VTK             VTK       yes     polygons only (lines, vertices or
                                                 strips are refused: they would change
                                                 the cell order)
.vtk           VTK             VTK       yes     legacy, written as version 4.2 (old
                                                 tools and meshio read it); binary is
                                                 bit-exact, ASCII is not (VTK prints
                                                 fewer digits and cannot read NaN back)
.msh           cadadapt (2.x)  cadadapt  yes     Gmsh 2.2 / 4.1, binary (default) or
               meshio (4.x)                      ASCII; 4.1 by default, 2.2 with
                                                 ``msh_version="2.2"``; arrays as
                                                 $NodeData (doubles; (u, v) padded to
                                                 3 components and unpadded on reading)
.su2           cadadapt        cadadapt  no      SU2 has no point data; markers kept as
                                                 cell data ``su2:marker`` (-1: element)
                                                 and field data ``su2:marker_names``
.stl           meshio          meshio    no      triangles only (quads split on
                                                 writing), float32; coincident corners
                                                 merged on reading, numbered in order of
                                                 first use
.cgns          meshio          meshio    no      needs h5py; meshio's CGNS handles
                                                 tetrahedra only, without point data
.xyz .p3d .x   cadadapt        cadadapt  no      Plot3D structured blocks (see below)
=============  ==============  ========  ======  =====================================

Why some formats are read or written here rather than by meshio (5.3):
meshio cannot read the legacy VTK 5.1 files that VTK 9 writes; its SU2 reader
groups cells by type (changing their order) and fails on files without
interior elements, and its SU2 writer fails for grids with boundary markers;
its Gmsh 2.2 reader fails on files whose cell types alternate, its 2.2 ASCII
writer prints "np.float64(1.0)" under numpy 2, and its 4.1 writer reorders
vertices by entity and cannot write a mixed triangle/quad grid. VTK's own
readers are used for VTK's formats; the file is checked first (empty, wrong
header) and every VTK error or warning becomes a
:class:`~cadadapt.errors.GridReadError`, never a message on stderr.

Cell order: kept by every format except SU2 (elements first, then each
marker's cells) and STL (quads become two triangles); a Gmsh 2.2 file written
by Gmsh lists its elements by type, and that is the order read.

Plot3D (``.xyz``): ASCII or binary (Fortran unformatted records or raw C
stream, either byte order, float32 or float64), single-block (no block
count) or multi-block, 3-D headers ``(ni, nj, nk)`` or 2-D headers
``(ni, nj)`` (followed by x, y -- z = 0 -- or by x, y, z). A 3-D header may
be followed by an iblank array (kept as point data ``plot3d_iblank``). Each
block becomes quads (two dimensions > 1) or hexahedra (three); vertices of
all blocks are stacked in block order, i fastest, then j, then k. The block
dimensions are kept as field data ``plot3d_blocks`` ((B, 3) int), which is
what :func:`~cadadapt.grid.save_grid` needs to write a ``.xyz`` back (ASCII,
multi-block, 17 significant digits).

Each format is a :class:`Format` in :data:`FORMATS`: ``read(path)`` gives the
file's grid as it is (the checks every grid gets are
:func:`~cadadapt.grid.load_grid`'s), ``write(out, tmp, path, binary=...,
msh_version=...)`` writes a grid :func:`~cadadapt.grid.save_grid` has
prepared to the temporary file ``tmp``, naming ``path`` in its messages.
The format modules import pyvista, VTK and meshio only when they read or
write.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from . import cgns, msh, plot3d, stl, su2, vtk

__all__ = ["Format", "FORMATS", "GRID_SUFFIXES", "format_of"]


@dataclass(frozen=True)
class Format:
    """One grid file format.

    Attributes
    ----------
    name : str
        Key in :data:`FORMATS` (``"vtu"``, ``"msh"``, ``"plot3d"``, ...).
    title : str
        What messages call it, e.g. ``"Gmsh (.msh)"``.
    suffixes : tuple of str
        Its suffixes, lower case, with the dot.
    read : callable
        ``read(path) -> pyvista.UnstructuredGrid``: the file's vertices and
        cells in file order, and its data; raises
        :class:`~cadadapt.errors.GridReadError`.
    write : callable
        ``write(out, tmp, path, *, binary, msh_version)``: writes ``out`` to
        ``tmp``; raises :class:`~cadadapt.errors.GridWriteError` naming
        ``path`` when the format cannot hold the grid.
    """

    name: str
    title: str
    suffixes: tuple[str, ...]
    read: Callable
    write: Callable


#: The formats, by name, in the order of the table above.
FORMATS: dict[str, Format] = {f.name: f for f in (
    Format("vtu", vtk.VTU, (".vtu",), vtk.read_vtu, vtk.write_vtu),
    Format("vtp", vtk.VTP, (".vtp",), vtk.read_vtp, vtk.write_vtp),
    Format("vtk", vtk.LEGACY, (".vtk",), vtk.read_vtk, vtk.write_vtk),
    Format("msh", msh.TITLE, (".msh",), msh.read, msh.write),
    Format("su2", su2.TITLE, (".su2",), su2.read, su2.write),
    Format("stl", stl.TITLE, (".stl",), stl.read, stl.write),
    Format("cgns", cgns.TITLE, (".cgns",), cgns.read, cgns.write),
    Format("plot3d", plot3d.TITLE, (".xyz", ".p3d", ".x"), plot3d.read, plot3d.write),
)}

# Suffix -> format name.
_BY_SUFFIX = {s: f.name for f in FORMATS.values() for s in f.suffixes}

#: Suffixes :func:`~cadadapt.grid.load_grid` and :func:`~cadadapt.grid.save_grid`
#: understand (case-insensitive).
GRID_SUFFIXES = tuple(_BY_SUFFIX)


def format_of(path: Path, error) -> Format:
    """The format of ``path`` by its suffix (case-insensitive); ``error``
    (naming the file and the suffixes known) if there is none."""
    name = _BY_SUFFIX.get(path.suffix.lower())
    if name is None:
        raise error(f"{path}: unsupported grid suffix {path.suffix or '(none)'!r}: expected one of "
                    f"{', '.join(GRID_SUFFIXES)} (case-insensitive)")
    # Looked up on each call, so that a format can be replaced (tests do).
    return FORMATS[name]
