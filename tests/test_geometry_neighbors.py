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
