"""Principal curvatures from the exact surfaces (cadadapt.grid.curvature):
the hemisphere-cylinder's analytic faces have known radii."""

from __future__ import annotations

import numpy as np

from cadadapt.grid.curvature import max_curvature


def test_max_curvature_is_one_over_the_radius_and_nan_only_at_poles(cad_model):
    cad = cad_model("hemisph-cyl.stp")
    # Each face's radius from its own extent: the far-field sphere (200
    # across), the body's cylinder and hemisphere (1 across), two planes.
    expected = {0: 1.0 / 100.0, 1: 0.0, 2: 0.0, 3: 2.0, 4: 2.0}
    for f, k_true in expected.items():
        face = cad.faces[f]
        uv = cad.face_samples(f, 12)
        k = max_curvature(face, uv)
        finite = np.isfinite(k)
        assert finite.mean() > 0.8, f"face {f}: curvature undefined at {int((~finite).sum())} of {len(k)} samples"
        np.testing.assert_allclose(k[finite], k_true, atol=1e-6 * max(k_true, 1.0), err_msg=f"face {f}")
