"""The NumPy network: gradients, equivariance, batching and layouts (no torch needed)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from efem_np.config import NetworkConfig
from efem_np.nn import Decoder, Encoder, Latent, random_parameters

SMALL = NetworkConfig(feat_dims=(8, 8, 16, 16, 32, 32, 64), c_dim=32, center_hidden=16,
                      decoder_hidden=32, decoder_blocks=2, n_points=512)
CONFIGS = {
    "mug": NetworkConfig.efem_mug(),
    "chair": NetworkConfig.efem_chair(),
    "kitchen": NetworkConfig.efem_kitchen(),
    "small-attention": SMALL.replace(atten_start_layer=2, atten_head_channels=4),
}


def generic_clouds(rng, batch, n):
    """Anisotropic Gaussian clouds: no symmetric configurations, so FPS and kNN have no ties."""
    return rng.normal(size=(batch, n, 3)) * [0.30, 0.18, 0.11] + rng.normal(size=(batch, 1, 3))


@pytest.fixture(scope="module", params=sorted(CONFIGS))
def net64(request):
    cfg = CONFIGS[request.param]
    p = random_parameters(cfg, seed=1, dtype=np.float64)
    return cfg, Encoder(p, cfg, dtype=np.float64), Decoder(p, cfg, dtype=np.float64)


def test_equivariance(net64):
    cfg, enc, dec = net64
    rng = np.random.default_rng(5)
    pts = generic_clouds(rng, 2, cfg.n_points)
    lat = enc(pts)
    queries = lat.center[:, None] + rng.normal(size=(2, 300, 3)) * lat.scale[:, None, None] * 0.5
    sdf = dec.sdf(lat, queries)
    for trial in range(3):
        rot = Rotation.random(random_state=trial).as_matrix()
        s = float(np.exp(rng.uniform(np.log(0.1), np.log(10.0))))
        if trial == 0:
            s = 10.0 if cfg is CONFIGS["mug"] else 0.1   # the ends of the range too
        t = rng.normal(size=3) * 2.0
        moved = enc(s * pts @ rot.T + t)
        expect = lat.transformed(rot, s, t)
        np.testing.assert_allclose(moved.z_so3, expect.z_so3, atol=1e-9, rtol=1e-6)
        np.testing.assert_allclose(moved.z_inv, expect.z_inv, atol=1e-9, rtol=1e-6)
        np.testing.assert_allclose(moved.scale, expect.scale, rtol=1e-6)
        np.testing.assert_allclose(moved.center, expect.center, atol=1e-6 * s, rtol=1e-6)
        np.testing.assert_allclose(dec.sdf(moved, s * queries @ rot.T + t), sdf, atol=1e-6, rtol=1e-5)
    # The test means something only if the codes are not trivially invariant.
    assert np.abs(moved.z_so3 - lat.z_so3).max() > 1e-2
    assert np.ptp(sdf) > 1e-3 and lat.z_inv.std() > 1e-3


def test_batching_is_independent_of_batch_size(net64):
    """Batch 3 included: the authors' cross product mixes the batch when B == 3."""
    cfg, enc, _ = net64
    pts = generic_clouds(np.random.default_rng(6), 3, cfg.n_points)
    together = enc(pts)
    for i in range(3):
        alone = enc(pts[i])
        for field in ("z_so3", "z_inv", "scale", "center"):
            np.testing.assert_allclose(getattr(together, field)[i], getattr(alone, field)[0], rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("name", ["mug", "small-attention"])
def test_float32_tracks_float64(name):
    cfg = CONFIGS[name]
    p = random_parameters(cfg, seed=2, dtype=np.float64)
    pts = generic_clouds(np.random.default_rng(7), 2, cfg.n_points)
    l64 = Encoder(p, cfg, np.float64)(pts)
    l32 = Encoder(p, cfg, np.float32)(pts.astype(np.float32))
    assert l32.z_so3.dtype == np.float32
    np.testing.assert_allclose(l32.z_so3, l64.z_so3, atol=1e-5)
    np.testing.assert_allclose(l32.scale, l64.scale, rtol=1e-5)
    x = l64.center[:, None] + np.random.default_rng(8).normal(size=(2, 100, 3)) * 0.05
    s64 = Decoder(p, cfg, np.float64).sdf(l64, x)
    s32 = Decoder(p, cfg, np.float32).sdf(l64.astype(np.float32), x.astype(np.float32))
    np.testing.assert_allclose(s32, s64, atol=1e-5, rtol=1e-5)


def _latent(cfg, rng, batch, dtype=np.float64):
    z = rng.normal(size=(batch, cfg.c_dim, 3))
    z /= np.linalg.norm(z, axis=(1, 2), keepdims=True)
    return Latent(z.astype(dtype), rng.normal(size=(batch, cfg.c_dim)).astype(dtype),
                  rng.uniform(0.05, 0.2, batch).astype(dtype), rng.normal(size=(batch, 3)).astype(dtype))


@pytest.mark.parametrize("name", ["mug", "small-attention"])
def test_sdf_gradient_matches_central_differences(name):
    cfg = CONFIGS[name]
    dec = Decoder(random_parameters(cfg, seed=3, dtype=np.float64), cfg, np.float64)
    rng = np.random.default_rng(9)
    lat = _latent(cfg, rng, 3)
    x = lat.center[:, None] + rng.normal(size=(3, 200, 3)) * 0.1
    sdf, grad = dec.sdf_and_grad(lat, x)
    np.testing.assert_allclose(sdf, dec.sdf(lat, x), rtol=1e-13, atol=1e-15)
    h = 1e-6
    fd = np.empty_like(grad)
    for axis in range(3):
        e = np.zeros(3)
        e[axis] = h
        fd[..., axis] = (dec.sdf(lat, x + e) - dec.sdf(lat, x - e)) / (2 * h)
    # Exact up to rounding except where the step crosses a ReLU kink; those are a tiny fraction.
    err = np.abs(fd - grad).max(axis=-1)
    scale = np.abs(grad).max()
    assert np.mean(err < 1e-6 * scale) > 0.99
    assert np.median(err) < 1e-8 * scale


def test_packed_layout_and_chunks_agree_with_dense():
    cfg = SMALL
    p = random_parameters(cfg, seed=4, dtype=np.float64)
    rng = np.random.default_rng(10)
    lat = _latent(cfg, rng, 4)
    sizes = [5, 0, 17, 3]
    x = rng.normal(size=(sum(sizes), 3))
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    sdf, grad = Decoder(p, cfg, np.float64, chunk=4).sdf_and_grad(lat, x, offsets)
    for b in range(4):
        part = x[offsets[b]:offsets[b + 1]]
        s_b, g_b = Decoder(p, cfg, np.float64).sdf_and_grad(lat[b], part[None])
        np.testing.assert_allclose(sdf[offsets[b]:offsets[b + 1]], s_b[0], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(grad[offsets[b]:offsets[b + 1]], g_b[0], rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_gradient_band_computes_only_inside_and_changes_nothing_there(dtype):
    cfg = SMALL
    p = random_parameters(cfg, seed=5, dtype=np.float64)
    rng = np.random.default_rng(11)
    lat = _latent(cfg, rng, 3, dtype)
    sizes = [300, 0, 700]
    x = (np.repeat(lat.center, sizes, axis=0) + rng.normal(size=(sum(sizes), 3)) * 0.2).astype(dtype)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    dec = Decoder(p, cfg, dtype, chunk=128)
    sdf, grad = dec.sdf_and_grad(lat, x, offsets)
    band = float(np.quantile(np.abs(sdf), 0.4))
    sdf_b, grad_b = dec.sdf_and_grad(lat, x, offsets, band=band)
    inside = np.abs(sdf) <= band
    assert 0.2 < inside.mean() < 0.6
    np.testing.assert_array_equal(sdf_b, sdf)
    tol = 1e-5 if dtype == np.float32 else 1e-12
    np.testing.assert_allclose(grad_b[inside], grad[inside], rtol=tol, atol=tol * np.abs(grad).max())
    assert np.isnan(grad_b[~inside]).all()
    # a band that holds every query is the plain call
    np.testing.assert_array_equal(dec.sdf_and_grad(lat, x, offsets, band=np.inf)[1], grad)
    with pytest.raises(ValueError, match="band"):
        dec.sdf_and_grad(lat, x, offsets, band=-1.0)


def test_bad_inputs_name_the_argument():
    cfg = SMALL
    p = random_parameters(cfg)
    with pytest.raises(ValueError, match="`points`.*at least 512"):
        Encoder(p, cfg)(np.zeros((100, 3)))
    with pytest.raises(ValueError, match=r"`points`.*\(B, N, 3\)"):
        Encoder(p, cfg)(np.zeros((2, 600, 2)))
    with pytest.raises(ValueError, match="`dtype`"):
        Decoder(p, cfg, dtype=np.int32)
    dec = Decoder(p, cfg)
    lat = _latent(cfg, np.random.default_rng(0), 2, np.float32)
    with pytest.raises(ValueError, match="`x`"):
        dec.sdf(lat, np.zeros((3, 10, 3)))
    with pytest.raises(ValueError, match="`offsets`"):
        dec.sdf(lat, np.zeros((10, 3)), offsets=[0, 4, 9])


@pytest.mark.parametrize("name", ["mug", "small-attention"])
def test_results_do_not_depend_on_thread_count(name):
    cfg = CONFIGS[name]
    p = random_parameters(cfg, seed=5)
    rng = np.random.default_rng(11)
    pts = generic_clouds(rng, 7, cfg.n_points).astype(np.float32)
    x = rng.normal(size=(7, 700, 3)).astype(np.float32) * 0.2
    outs = []
    for threads in (1, 2, 3):
        lat = Encoder(p, cfg, threads=threads)(pts)
        sdf, grad = Decoder(p, cfg, chunk=256, threads=threads).sdf_and_grad(lat, x)
        outs.append([lat.z_so3, lat.z_inv, lat.scale, lat.center, sdf, grad])
    for other in outs[1:]:
        for a, b in zip(outs[0], other):
            np.testing.assert_array_equal(a, b)
