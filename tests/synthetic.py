"""Small real CAD files built with OCCT for property tests.

Surfaces on domains that are not [0, 1], rational, periodic; written as STEP
files with OCCT's own writer and read back through ``cadadapt.load_cad``,
so the whole real path is exercised. And IGES text laid out as research
codes write it (:func:`research_iges`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def bspline_face_step(path: Path, *, degree=(3, 2), knots_u, mults_u, knots_v, mults_v,
                      poles, weights=None, periodic=(False, False)) -> Path:
    """Write one untrimmed B-spline face as a STEP file."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.Geom import Geom_BSplineSurface
    from OCP.gp import gp_Pnt
    from OCP.TColgp import TColgp_Array2OfPnt
    from OCP.TColStd import TColStd_Array1OfInteger, TColStd_Array1OfReal, TColStd_Array2OfReal

    nu, nv = poles.shape[:2]
    tp = TColgp_Array2OfPnt(1, nu, 1, nv)
    tw = TColStd_Array2OfReal(1, nu, 1, nv)
    for i in range(nu):
        for j in range(nv):
            tp.SetValue(i + 1, j + 1, gp_Pnt(*map(float, poles[i, j])))
            tw.SetValue(i + 1, j + 1, 1.0 if weights is None else float(weights[i, j]))

    def arr(values, cls):
        a = cls(1, len(values))
        for k, x in enumerate(values):
            a.SetValue(k + 1, x)
        return a

    ku, kv = arr([float(x) for x in knots_u], TColStd_Array1OfReal), arr([float(x) for x in knots_v], TColStd_Array1OfReal)
    mu, mv = arr([int(x) for x in mults_u], TColStd_Array1OfInteger), arr([int(x) for x in mults_v], TColStd_Array1OfInteger)
    if weights is None:
        surf = Geom_BSplineSurface(tp, ku, kv, mu, mv, degree[0], degree[1], periodic[0], periodic[1])
    else:
        surf = Geom_BSplineSurface(tp, tw, ku, kv, mu, mv, degree[0], degree[1], periodic[0], periodic[1])
    face = BRepBuilderAPI_MakeFace(surf, 1e-9).Face()
    write_step(face, path)
    return path


def write_step(shape, path: Path) -> Path:
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer

    from cadadapt.cad.kernel import silence_messages

    silence_messages()
    writer = STEPControl_Writer()
    writer.Transfer(shape, STEPControl_AsIs)
    assert writer.Write(str(path)) == IFSelect_RetDone
    return path


def rational_periodic_surface(rng) -> dict:
    """A rational surface periodic in u (period 5 on [2, 7]), v on [-1.5, 4]."""
    knots_u = [2.0, 3.0, 4.0, 5.5, 7.0]        # periodic: poles = sum(mults[:-1])
    mults_u = [1, 1, 1, 1, 1]
    knots_v = [-1.5, 0.25, 4.0]
    mults_v = [3, 1, 3]                        # degree 2, 4 poles
    nu, nv = 4, 4
    ang = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    v = np.linspace(0, 30, nv)
    poles = np.empty((nu, nv, 3))
    for i in range(nu):
        for j in range(nv):
            r = 10 + 2 * np.sin(j) + rng.uniform(-1, 1)
            poles[i, j] = (r * np.cos(ang[i]), r * np.sin(ang[i]), v[j] + rng.uniform(-1, 1))
    weights = rng.uniform(0.6, 1.6, (nu, nv))
    return dict(degree=(3, 2), knots_u=knots_u, mults_u=mults_u, knots_v=knots_v, mults_v=mults_v,
                poles=poles, weights=weights, periodic=(True, False))


def rational_open_surface(rng) -> dict:
    """A bicubic x biquadratic rational surface on u in [-3, 8], v in [10, 12]
    with interior knots (one double)."""
    knots_u = [-3.0, -1.0, 2.5, 8.0]
    mults_u = [4, 1, 2, 4]                     # degree 3: 11 - 4 = 7 poles
    knots_v = [10.0, 10.7, 12.0]
    mults_v = [3, 1, 3]                        # degree 2: 4 poles
    nu, nv = 7, 4
    x, y = np.meshgrid(np.linspace(0, 60, nu), np.linspace(0, 25, nv), indexing="ij")
    z = 5 * np.sin(x / 15) * np.cos(y / 10) + rng.normal(0, 0.5, x.shape)
    poles = np.stack([x, y, z], axis=-1)
    weights = rng.uniform(0.5, 2.0, (nu, nv))
    return dict(degree=(3, 2), knots_u=knots_u, mults_u=mults_u, knots_v=knots_v, mults_v=mults_v,
                poles=poles, weights=weights)


def lofted_fuselage_surface(rng) -> dict:
    """A rational degree 13 x 6 fuselage-like surface, as a loft through 15
    sections gives: u along the body (one interior knot), v around it
    (three interior knots); radii and weights perturbed by ``rng``."""
    knots_u, mults_u = [0.0, 0.45, 1.0], [14, 1, 14]       # 15 poles
    knots_v, mults_v = [0.0, 0.2, 0.5, 0.8, 1.0], [7, 1, 1, 1, 7]   # 10 poles
    nu, nv = 15, 10
    x = np.linspace(0.0, 40.0, nu)
    ang = np.linspace(-0.5 * np.pi, 0.5 * np.pi, nv)
    r = 2.0 + 1.5 * np.sin(np.linspace(0.1, 3.0, nu)) + rng.uniform(-0.1, 0.1, nu)
    poles = np.empty((nu, nv, 3))
    for i in range(nu):
        for j in range(nv):
            rr = r[i] * (1.0 + rng.uniform(-0.03, 0.03))
            poles[i, j] = (x[i] + rng.uniform(-0.2, 0.2), rr * np.cos(ang[j]), 1.2 * rr * np.sin(ang[j]))
    weights = rng.uniform(0.7, 1.4, (nu, nv))
    return dict(degree=(13, 6), knots_u=knots_u, mults_u=mults_u, knots_v=knots_v, mults_v=mults_v,
                poles=poles, weights=weights)


def patch(shift=0.0):
    """A bicubic x quadratic B-spline patch with integer poles and knots
    (exact in any real format): (degrees, knots u, knots v, poles). Patches
    shifted by 4 share an edge."""
    nu, nv = 5, 4
    poles = np.array([[(i + shift, j, ((i + int(shift)) * j) % 3 - 1) for j in range(nv)] for i in range(nu)],
                     float)
    return (3, 2), [0, 0, 0, 0, 1, 2, 2, 2, 2], [0, 0, 0, 1, 2, 2, 2], poles


def research_iges(surfaces, real_format="%12.6g", per_line=5, unit=(2, "MM")):
    """Raw 128 surfaces as research codes (pySpline among them) write them:
    the ten leading integers as five ``%12d,`` fields per line (65
    characters: column 65 holds a comma), the reals ``per_line`` to a line,
    the DE back-pointer ``%7d`` right before the P, the directory's
    parameter-line counts right."""
    units = f"{unit[0]},{len(unit[1])}H{unit[1]}" if unit else ","      # None: the file does not say
    g = ("1H,,1H;,4Htest,8Htest.igs,8Hresearch,8Hresearch,32,38,6,308,15,4Htest,1.0,"
         f"{units},1,0.01,15H20090911.090814,1E-8,1000.0,4Htest,,11,0,15H20090911.090814;")
    g_lines = [g[i:i + 72] for i in range(0, len(g), 72)]
    d, p = [], []
    for k, (deg, ku, kv, poles) in enumerate(surfaces):
        de = 2 * k + 1
        nu, nv = poles.shape[:2]
        head = [128, nu - 1, nv - 1, deg[0], deg[1], 0, 0, 1, 0, 0]
        reals = list(ku) + list(kv) + [1.0] * (nu * nv)
        reals += [c for j in range(nv) for i in range(nu) for c in poles[i, j]]
        reals += [ku[deg[0]], ku[-deg[0] - 1], kv[deg[1]], kv[-deg[1] - 1]]
        lines = ["".join(f"{x:12d}," for x in head[:5]), "".join(f"{x:12d}," for x in head[5:])]
        toks = [real_format % x for x in reals]
        for i in range(0, len(toks), per_line):
            lines.append(",".join(toks[i:i + per_line]) + (";" if i + per_line >= len(toks) else ","))
        first = len(p) + 1
        for t in lines:
            p.append(f"{t}{de:7d}P{len(p) + 1:7d}")
        d.append(f"{128:8d}{first:8d}{0:8d}{0:8d}{1:8d}{0:8d}{0:8d}{0:8d}00000001D{de:7d}")
        d.append(f"{128:8d}{0:8d}{2:8d}{len(lines):8d}{0:8d}{'':24}{0:8d}D{de + 1:7d}")
    out = [f"{'written like a research code':<72}S{1:7d}"]
    out += [f"{t:<72}G{i + 1:7d}" for i, t in enumerate(g_lines)] + d + p
    out.append(f"S{1:7d}G{len(g_lines):7d}D{len(d):7d}P{len(p):7d}{'':40}T{1:7d}")
    return "\n".join(out) + "\n"
