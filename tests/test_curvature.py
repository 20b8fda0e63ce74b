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


def test_face_bounds_are_two_pi_r_over_n_on_faces_of_one_radius(cad_model):
    from cadadapt.grid.curvature import curvature_samples, face_bounds

    cad = cad_model("hemisph-cyl.stp")
    extent = np.array([np.linalg.norm(np.subtract(*f.bbox[::-1])) for f in cad.faces])
    samples = curvature_samples(cad, extent / 30.0, 16)
    bound = face_bounds(samples, cad.n_faces, 16)
    # The far-field sphere (radius 100), the body's cylinder and hemisphere
    # (radius 0.5); the planes are flat.
    for f, radius in {0: 100.0, 1: None, 2: None, 3: 0.5, 4: 0.5}.items():
        if radius is None:
            assert not np.isfinite(bound[f]), f"face {f} is flat: no bound, got {bound[f]}"
        else:
            np.testing.assert_allclose(bound[f], 2.0 * np.pi * radius / 16, rtol=1e-6, err_msg=f"face {f}")
