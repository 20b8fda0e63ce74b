"""The fuselage's (u, v) charts before and after a wing translation of 10 %
of the root chord that carries the junction across the split of a fuselage
in two faces (README, "Crossing patches"). Run from the repository root:
``python docs/make_handover_picture.py`` (writes docs/handover_uv.png)."""

import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

root = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(root / "tests"))

import cadquery as cq  # noqa: E402
from test_components import _naca_wire  # noqa: E402

import cadadapt as ca  # noqa: E402
from cadadapt.adaptation.deform import parse_deformations  # noqa: E402

SPLIT_X, CHORD = 6.1, 3.0
front = cq.Workplane("YZ").circle(1.0).extrude(SPLIT_X)
aft = cq.Workplane("YZ").workplane(offset=SPLIT_X).circle(1.0).extrude(10.0 - SPLIT_X)
wing = _naca_wire(_naca_wire(cq.Workplane("XZ"), CHORD, 0.12, 3.0, -0.2).workplane(offset=-5.0),
                  1.2, 0.10, 4.5, 0.1).loft(ruled=False)
path = Path(tempfile.mkdtemp()) / "split_body.step"
cq.exporters.export(front.union(aft, clean=False).union(wing, clean=False), str(path))
cad = ca.load_cad(path)
grid = ca.mesh(cad, vertices=4000)
ad = ca.Adapter(cad, grid)
res = ad.adapt(parse_deformations({"deform": [{"kind": "translate", "component": "body1",
                                              "vector": [0.1 * CHORD, 0, 0]}]}))
assert res.valid, res.report["reasons"]
fus = sorted(f for f in range(cad.n_faces) if cad.faces[f].surface_type == "cylinder")
colours = {fus[0]: "tab:blue", fus[1]: "tab:orange"}


def glued_chart(surface):
    """(N, 2) each vertex's place in the two fuselage faces' own (u, v)
    charts glued along the split: (v, u) on the front face, (v', u) on the
    aft one with v' = v - 6.1 (both faces' v run against x, and the aft
    face's starts at the split); NaN off the fuselage."""
    faces, uv = surface.association.faces, surface.association.uv
    out = np.full((surface.n_vertices, 2), np.nan)
    for f, shift in ((fus[0], 0.0), (fus[1], -SPLIT_X)):
        for slot in range(faces.shape[1]):
            sel = (faces[:, slot] == f) & np.isnan(out[:, 0])
            out[sel] = np.c_[uv[sel, slot, 1] + shift, (uv[sel, slot, 0] + np.pi) % (2 * np.pi) - np.pi]
    return out


def chart(ax, surface, title):
    """The fuselage's triangles in the glued (u, v) charts, coloured by the
    face of their vertices (grey: across the split), the junction dotted."""
    faces = surface.association.faces
    xy = glued_chart(surface)
    tri = surface.triangles
    j = ad.setup.junction.vertices
    ok = ~np.isnan(xy[tri, 0]).any(axis=1)
    for f in fus:
        on = np.any(faces == f, axis=1)
        ax.triplot(xy[:, 0], xy[:, 1], tri[ok & on[tri].all(axis=1)], color=colours[f], lw=0.4)
    both = ok & ~np.any([np.any(faces == f, axis=1)[tri].all(axis=1) for f in fus], axis=0)
    if both.any():
        ax.triplot(xy[:, 0], xy[:, 1], tri[both], color="0.5", lw=0.4)
    for f in fus:
        on = j[faces[j, 0] == f] if f == fus[1] else j[np.any(faces[j] == f, axis=1)]
        ax.plot(xy[on, 0], xy[on, 1], "o", color=colours[f], mec="k", ms=4)
    ax.axvline(-SPLIT_X, color="k", lw=1.2, ls="--")
    c = np.nanmedian(glued_chart(res.before)[j], axis=0)
    ax.set_xlim(c[0] - 2.2, c[0] + 2.2)
    ax.set_ylim(c[1] - 0.45, c[1] + 0.45)
    ax.invert_xaxis()                   # the nose on the left: v runs against x
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("v (front face: v; aft face: v - 6.1, glued at the split)")
    ax.set_ylabel("u (wrapped into (-pi, pi])")


fig, axes = plt.subplots(2, 1, figsize=(9, 8), constrained_layout=True)
chart(axes[0], res.before, "before: the junction (dots) on the front face (blue); the split dashed")
chart(axes[1], res.surface, "after a 10 % chord translation aft: the trailing edge handed to the aft face (orange)")
fig.savefig(root / "docs" / "handover_uv.png", dpi=110)
print("wrote docs/handover_uv.png", res.report["intersection"]["n_handed_over"], "handed over")
