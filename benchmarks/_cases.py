"""The NURBS issue's three F6 acceptance cases, shared by the benchmarks."""

from __future__ import annotations

import numpy as np

from cadadapt.adaptation.deform import parse_deformations
from cadadapt.demo import paper_bump


def f6_cases(cad) -> dict:
    """{name: deformations}: the paper's bump, 5 % root chord aft, 2 degrees
    about the root quarter chord."""
    bump, amp = paper_bump(cad)
    le, te = cad.faces[0].evaluate([[0.0, cad.faces[0].uv_bounds[2]], [1.0, cad.faces[0].uv_bounds[2]]])
    chord = float(np.linalg.norm(te - le))
    return {
        f"bump a = {amp:.2f} mm": bump,
        f"translate {0.05 * chord:.2f} mm aft": parse_deformations({"deform": [
            {"kind": "translate", "component": "wing", "vector": [0.05 * chord, 0, 0]}]}),
        "rotate 2 deg (root c/4)": parse_deformations({"deform": [
            {"kind": "rotate", "component": "wing", "axis": [0, 1, 0], "angle_deg": 2.0,
             "center": (le + 0.25 * (te - le)).tolist()}]}),
    }
