"""The Numba kernels against their NumPy twins in tests/naive.py."""

import numpy as np
import pytest

import naive
from efem_np.nn import _kernels


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_farthest_point_sampling_matches_twin(dtype):
    rng = np.random.default_rng(0)
    xyz = (rng.normal(size=(3, 200, 3)) * [1.0, 0.5, 0.2]).astype(dtype)
    got = _kernels.farthest_point_sampling(xyz, 50)
    np.testing.assert_array_equal(got, naive.farthest_point_sampling(xyz, 50))
    assert got[:, 0].tolist() == [0, 0, 0]
    assert all(len(set(row)) == 50 for row in got)


def test_farthest_point_sampling_with_duplicate_points():
    # Clouds resampled with replacement contain exact duplicates: ties must resolve to the lowest index.
    rng = np.random.default_rng(1)
    base = rng.normal(size=(40, 3))
    xyz = base[rng.integers(0, 40, size=(2, 120))]
    np.testing.assert_array_equal(_kernels.farthest_point_sampling(xyz, 60), naive.farthest_point_sampling(xyz, 60))


def test_knn_from_gram_matches_stable_argsort():
    rng = np.random.default_rng(2)
    dst, src = rng.normal(size=(30, 4)), rng.normal(size=(70, 4))
    src[[5, 9, 11]] = src[2]                        # exact ties keep index order
    dst[0] = src[2]
    args = (dst @ src.T, (dst ** 2).sum(1), (src ** 2).sum(1))
    for k in (1, 7, 70):
        got = _kernels.knn_from_gram(*args, k)
        np.testing.assert_array_equal(got, naive.knn_from_gram(*args, k))
    assert got[0, :4].tolist() == [2, 5, 9, 11]


def _edge_inputs(rng, dtype, b=2, ns=40, nd=25, k=6, c=5):
    arr = lambda *s: rng.normal(size=s).astype(dtype)  # noqa: E731
    nbr = rng.integers(0, ns, size=(b, nd, k)).astype(np.int64)
    return [arr(b, ns, 3, c), arr(b, nd, 3, c), arr(b, ns, 3, c), arr(b, nd, 3, c), nbr, 0.2]


@pytest.mark.parametrize("dtype,rtol", [(np.float32, 2e-5), (np.float64, 1e-12)])
def test_edge_lna_kernels_match_twin(dtype, rtol):
    args = _edge_inputs(np.random.default_rng(3), dtype)
    every = _kernels.edge_lna(*args)
    assert every.dtype == dtype
    np.testing.assert_allclose(every, naive.edge_lna(*args), rtol=rtol, atol=rtol)
    np.testing.assert_allclose(_kernels.edge_lna_mean(*args), naive.edge_lna_mean(*args), rtol=rtol, atol=rtol)
    # With random directions about half the edges have a < 0: the activation must really bend.
    linear = args[0][np.arange(2)[:, None, None], args[4]] + args[1][:, :, None]
    assert not np.allclose(every, linear)


@pytest.mark.parametrize("dtype,rtol", [(np.float32, 2e-5), (np.float64, 1e-12)])
def test_first_edge_lna_mean_matches_twin(dtype, rtol):
    rng = np.random.default_rng(4)
    xyz = rng.normal(size=(2, 30, 3)).astype(dtype)
    xyz[0, 3] = 0.0                               # a point at the centroid: x̂ is 0, no NaN
    nbr = rng.integers(0, 30, size=(2, 30, 5)).astype(np.int64)
    w, uw = rng.normal(size=(7, 3)).astype(dtype), rng.normal(size=(7, 3)).astype(dtype)
    got = _kernels.first_edge_lna_mean(xyz, nbr, w, uw, 0.2)
    assert got.dtype == dtype and np.isfinite(got).all()
    np.testing.assert_allclose(got, naive.first_edge_lna_mean(xyz, nbr, w, uw, 0.2), rtol=rtol, atol=rtol)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fused_decoder_passes_match_twins(dtype):
    rng = np.random.default_rng(5)
    a, b, pre = (rng.normal(size=(37, 11)).astype(dtype) for _ in range(3))
    bias = rng.normal(size=11).astype(dtype)
    pre[0, :3] = 0.0                                   # relu'(0) = 0, as torch

    u, relu = a.copy(), np.empty_like(a)
    _kernels.bias_relu(u, bias, relu)
    want_u, want_relu = naive.bias_relu(a, bias)
    np.testing.assert_array_equal(u, want_u)
    np.testing.assert_array_equal(relu, want_relu)

    h_out, relu = np.empty_like(a), np.empty_like(a)
    _kernels.residual_bias_relu(a, b, bias, h_out, relu)
    want_h, want_relu = naive.residual_bias_relu(a, b, bias)
    np.testing.assert_allclose(h_out, want_h, rtol=1e-6)
    np.testing.assert_allclose(relu, want_relu, rtol=1e-6)
    in_place = a.copy()                                # h_out may alias h
    _kernels.residual_bias_relu(in_place, b, bias, in_place, relu)
    np.testing.assert_allclose(in_place, want_h, rtol=1e-6)

    g = a.copy()
    _kernels.mask_positive(g, pre)
    np.testing.assert_array_equal(g, naive.mask_positive(a, pre))
    acc = a.copy()
    _kernels.add_masked(acc, b, pre)
    np.testing.assert_array_equal(acc, naive.add_masked(a, b, pre))
