"""The compiled point-in-face kernel against independent references: the
crossing number against matplotlib's polygon test, the banded distance
against brute force over every segment."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.path import Path as MplPath

from cadadapt.cad._kernels import TrimIndex


def star_with_hole(rng, n_outer=300, n_hole=80):
    t = np.sort(rng.uniform(0, 2 * np.pi, n_outer))
    r = 1.0 + 0.35 * np.sin(5 * t) + rng.uniform(-0.05, 0.05, n_outer)
    outer = np.c_[3.0 + 2.5 * r * np.cos(t), -1.0 + 0.8 * r * np.sin(t)]     # anisotropic (u, v)
    s = np.linspace(0, 2 * np.pi, n_hole, endpoint=False)[::-1]
    hole = np.c_[3.0 + 0.4 * np.cos(s), -1.0 + 0.15 * np.sin(s)]
    return [outer, hole]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_crossings_and_distances_equal_references(seed):
    rng = np.random.default_rng(seed)
    loops = star_with_hole(rng)
    a = np.vstack(loops)
    b = np.vstack([np.roll(loop, -1, axis=0) for loop in loops])
    index = TrimIndex(a, b)
    uv = np.c_[rng.uniform(-1.0, 7.0, 4000), rng.uniform(-2.5, 0.5, 4000)]
    # Points right on the vertices and a hair off them, too.
    uv = np.vstack([uv, a + rng.normal(0, 1e-6, a.shape), a])
    scale = np.exp(rng.uniform(-3, 3, (len(uv), 2)))
    band = rng.uniform(0.0, 0.5, len(uv))
    odd, dist = index.query(uv, scale, band, inside_too=True)

    # Brute force: every segment, at each point's scale.
    pa = (uv[:, None, :] - a[None]) * scale[:, None, :]
    ab = (b - a)[None] * scale[:, None, :]
    t = np.clip((pa * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    d = np.linalg.norm(pa - t[..., None] * ab, axis=2).min(axis=1)
    np.testing.assert_allclose(dist, np.where(d <= band, d, np.inf), rtol=1e-12, atol=0)

    ref = np.zeros(len(uv), dtype=bool)
    for loop in loops:
        ref ^= MplPath(loop).contains_points(uv)
    off_edge = np.linalg.norm(pa - t[..., None] * ab, axis=2).min(axis=1) / scale.min(axis=1) > 1e-9
    assert off_edge.sum() > 4000
    np.testing.assert_array_equal(odd[off_edge], ref[off_edge])

    # Outside only: inside points get no distance, the others the same.
    odd2, dist2 = index.query(uv, scale, band, inside_too=False)
    np.testing.assert_array_equal(odd2, odd)
    assert np.isinf(dist2[odd]).all()
    np.testing.assert_array_equal(dist2[~odd], dist[~odd])


def test_infinite_band_measures_every_point():
    rng = np.random.default_rng(3)
    loops = star_with_hole(rng, 50, 20)
    a = np.vstack(loops)
    b = np.vstack([np.roll(loop, -1, axis=0) for loop in loops])
    uv = rng.uniform(-50, 50, (200, 2))
    _, dist = TrimIndex(a, b).query(uv, np.full((200, 2), 1e-300), np.full(200, np.inf))
    assert np.isfinite(dist).all()


def test_points_on_the_edges_of_a_rectangle_are_at_distance_zero():
    """An untrimmed face's loop is its (u, v) rectangle: segments lie on the
    binning box's own sides (the last strip and cell included)."""
    u = np.linspace(0.0, 1.0, 65)
    v = np.linspace(0.25, 1.0, 17)
    loop = np.vstack([np.c_[u, np.full_like(u, 0.25)][:-1], np.c_[np.ones_like(v), v][:-1],
                      np.c_[u[::-1], np.ones_like(u)][:-1], np.c_[np.zeros_like(v), v[::-1]][:-1]])
    index = TrimIndex(loop, np.roll(loop, -1, axis=0))
    rng = np.random.default_rng(4)
    s = rng.random(200)
    on = np.vstack([np.c_[s, np.full(200, 0.25)], np.c_[s, np.ones(200)],
                    np.c_[np.zeros(200), 0.25 + 0.75 * s], np.c_[np.ones(200), 0.25 + 0.75 * s]])
    for inside_too in (True, False):
        _, dist = index.query(on, np.ones((800, 2)), np.full(800, 1e-3), inside_too)
        inside = np.isinf(dist)       # only inside points may go unmeasured, and only without inside_too
        assert not inside_too or not inside.any()
        np.testing.assert_array_less(dist[~inside], 1e-15)
    odd, _ = index.query(np.c_[rng.uniform(0.01, 0.99, 300), rng.uniform(0.26, 0.99, 300)],
                         np.ones((300, 2)), np.zeros(300))
    assert odd.all()
