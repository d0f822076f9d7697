"""Nearest neighbours and radius searches (`efem_np.geometry.neighbors`) against brute force."""

import numpy as np

from efem_np.geometry import BallIndex, KnnIndex, RadiusIndex, nearest


def _cloud(n, seed):
    return np.random.default_rng(seed).uniform(-1, 1, (n, 3)).astype(np.float32)


def test_knn_and_nearest_match_brute_force():
    data, queries = _cloud(2000, 0), _cloud(300, 1)
    d2 = ((queries[:, None, :].astype(np.float64) - data[None]) ** 2).sum(axis=2)
    idx, sq = KnnIndex(data).search(queries, 4)
    assert idx.dtype == np.int64 and sq.dtype == np.float32 and idx.shape == (300, 4)
    np.testing.assert_array_equal(idx, np.argsort(d2, axis=1)[:, :4])
    np.testing.assert_allclose(sq, np.sort(d2, axis=1)[:, :4], rtol=1e-5, atol=1e-7)
    i1, dist = nearest(data, queries)
    np.testing.assert_array_equal(i1, idx[:, 0])
    np.testing.assert_allclose(dist, np.sqrt(d2.min(axis=1)), rtol=1e-5)


def test_radius_searches_match_brute_force():
    data, queries = _cloud(2000, 2), _cloud(50, 3)
    d = np.sqrt(((queries[:, None, :].astype(np.float64) - data[None]) ** 2).sum(axis=2))
    idx, splits = RadiusIndex(data, 0.2).search(queries)
    assert splits.shape == (51,) and splits[-1] == len(idx)
    ball = BallIndex(data)
    for k in range(len(queries)):
        want = np.flatnonzero(d[k] < 0.2)
        np.testing.assert_array_equal(np.sort(idx[splits[k]:splits[k + 1]]), want)
        np.testing.assert_array_equal(np.sort(ball.query(queries[k], 0.2)), want)


def test_surface_density_counts_points_per_area_where_the_nearest_neighbour_cannot():
    import pytest

    from efem_np.geometry import point_spacing, surface_density

    rng = np.random.default_rng(4)
    for h in (0.01, 0.04):
        axis = np.arange(0.0, 2.0, h)
        gx, gy = np.meshgrid(axis, axis, indexing="ij")
        plane = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
        plane[:, :2] += rng.uniform(-0.2, 0.2, (len(plane), 2)) * h
        assert 0.85 < surface_density(plane) * h ** 2 < 1.15
        # two overlapping views: every point twice, a hair apart
        fused = np.concatenate([plane, plane + rng.normal(scale=0.01 * h, size=plane.shape)])
        assert 1.7 < surface_density(fused) * h ** 2 < 2.3
        assert point_spacing(fused) < 0.1 * h              # the nearest neighbour sees only the duplicate
    assert surface_density(plane[:16]) == 0.0
    with pytest.raises(ValueError, match="`k`"):
        surface_density(plane, k=0)
