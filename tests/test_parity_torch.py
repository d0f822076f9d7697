"""The NumPy network equals its torch twin (same weights, same inputs).

float32 to a relative 2e-5 (norm-wise, per item), float64 to 1e-10, for the no-attention (mug,
kitchen) and the attention (chair) configurations, at batch sizes that include 3 (where the
authors' cross product goes over the batch axis).
"""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from efem_np.config import NetworkConfig  # noqa: E402
from efem_np.nn import Decoder, Encoder, Latent, random_parameters  # noqa: E402
from efem_np.train.model import ShapePriorNet  # noqa: E402

CASES = [
    ("mug", NetworkConfig.efem_mug(), (1, 2, 3, 5)),
    ("kitchen", NetworkConfig.efem_kitchen(), (3,)),
    ("chair", NetworkConfig.efem_chair(), (1, 3, 4)),
]
# float32: seven layers of kNN graphs and a 5-block MLP in float32 end a few 1e-6 from the exact
# result, by an amount that depends on the CPU's BLAS kernels (1.05e-5 seen on an AMD EPYC).
TOL = {np.float32: 2e-5, np.float64: 1e-10}


def relative_errors(got, want):
    """Norm-wise relative error of each batch item: ‖got − want‖ / ‖want‖ over all but axis 0."""
    got = np.asarray(got, dtype=np.float64)
    want = np.asarray(want, dtype=np.float64)
    assert got.shape == want.shape, f"shape {got.shape} != {want.shape}"
    axes = tuple(range(1, want.ndim))
    if not axes:
        return np.abs(got - want) / np.abs(want)
    return np.sqrt(((got - want) ** 2).sum(axis=axes)) / np.sqrt((want ** 2).sum(axis=axes))


@pytest.fixture(scope="module")
def torch_threads():
    old = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(old)


def _torch_outputs(model, pts, x):
    """(z_so3, z_inv, scale, center, sdf, grad) of the torch twin; decoding at world queries x."""
    with torch.no_grad():
        lat = model.encode(torch.from_numpy(pts))
    xt = torch.from_numpy(x).requires_grad_(True)
    sdf = model.decode(*lat, xt)
    (grad,) = torch.autograd.grad(sdf.sum(), xt)
    return [t.numpy() for t in lat] + [sdf.detach().numpy(), grad.numpy()]


def _numpy_outputs(enc, dec, pts, x, latent=None):
    lat = enc(pts)
    sdf, grad = dec.sdf_and_grad(lat if latent is None else latent, x)
    return [lat.z_so3, lat.z_inv, lat.scale, lat.center, sdf, grad]


FIELDS = ("z_so3", "z_inv", "scale", "center", "sdf", "sdf gradient")


def _near_a_kink(p64, cfg, latent64, x64, sdf64, margin=1e-5):
    """(B, M) bool: queries where some ReLU of the decoder has a pre-activation within `margin`
    (relative to that layer's typical size) of zero, so float32 rounding may put it on either side.

    The SDF is continuous there but its gradient jumps to another linear piece's, and which side
    float32 lands on depends on the BLAS kernels of the CPU (seen: one query in 257 moved 1e-3 on
    an AMD EPYC, none on a Xeon). The forward pass is written out here from the parameters; its
    SDF must equal the decoder's, which checks it is the same network.
    """
    q = (x64 - latent64.center[:, None]) / latent64.scale[:, None, None]
    feats = np.concatenate([np.einsum("bcx,bmx->bmc", latent64.z_so3, q), np.linalg.norm(q, axis=-1)[..., None],
                            np.broadcast_to(latent64.z_inv[:, None], q.shape[:2] + latent64.z_inv.shape[-1:])], -1)
    h = feats @ p64["decoder.fc_in.weight"].T + p64["decoder.fc_in.bias"]
    pre = [h]
    for b in range(cfg.decoder_blocks):
        u = np.maximum(h, 0) @ p64[f"decoder.block{b}.fc_0.weight"].T + p64[f"decoder.block{b}.fc_0.bias"]
        h = h + np.maximum(u, 0) @ p64[f"decoder.block{b}.fc_1.weight"].T + p64[f"decoder.block{b}.fc_1.bias"]
        pre += [u, h]
    sdf = (np.maximum(h, 0) @ p64["decoder.fc_out.weight"].T + p64["decoder.fc_out.bias"])[..., 0]
    np.testing.assert_allclose(sdf, sdf64, rtol=1e-9, atol=1e-12)
    near = np.zeros(x64.shape[:2], dtype=bool)
    for a in pre:
        near |= (np.abs(a) < margin * np.sqrt(np.mean(a ** 2))).any(axis=-1)
    return near


def _inputs(rng, cfg, b, dtype):
    pts = rng.normal(size=(b, cfg.n_points, 3)) * [0.3, 0.2, 0.12] + rng.normal(size=(b, 1, 3))
    x = pts.mean(axis=1)[:, None] + rng.normal(size=(b, 257, 3)) * 0.2
    return pts.astype(dtype), x.astype(dtype)


@pytest.mark.parametrize("name,cfg,batches", CASES, ids=[c[0] for c in CASES])
def test_float64_numpy_equals_torch(name, cfg, batches, torch_threads):
    params = random_parameters(cfg, seed=11, dtype=np.float64)
    enc, dec = Encoder(params, cfg, np.float64), Decoder(params, cfg, np.float64)
    model = ShapePriorNet.from_numpy(params, cfg).eval()
    rng = np.random.default_rng(12)
    for b in batches:
        pts, x = _inputs(rng, cfg, b, np.float64)
        ref = _torch_outputs(model, pts, x)
        got = _numpy_outputs(enc, dec, pts, x, Latent(*ref[:4]))
        for field, g, r in zip(FIELDS, got, ref):
            worst = relative_errors(g, r).max()
            assert worst <= TOL[np.float64], f"{name} B={b} {field}: relative error {worst:.3g}"


@pytest.mark.parametrize("name,cfg,batches", CASES, ids=[c[0] for c in CASES])
def test_float32_numpy_equals_torch(name, cfg, batches, torch_threads):
    """float32 against float32, with the float64 result as the referee.

    Through seven layers of kNN graphs, float32 rounding can reorder two nearly equidistant
    neighbours; then that implementation moves ~1e-5 away from the exact result while the other
    does not. So: NumPy float32 must be within `TOL` of the exact (float64) result for every item,
    and within `TOL` of torch float32 for every item where torch float32 itself is near the
    exact result; torch float32 must stay within 10 `TOL` of it. Gradients are compared away from
    ReLU kinks (`_near_a_kink`).
    """
    p32 = random_parameters(cfg, seed=11, dtype=np.float32)
    p64 = {k: v.astype(np.float64) for k, v in p32.items()}
    enc32, dec32 = Encoder(p32, cfg, np.float32), Decoder(p32, cfg, np.float32)
    enc64, dec64 = Encoder(p64, cfg, np.float64), Decoder(p64, cfg, np.float64)
    model = ShapePriorNet.from_numpy(p32, cfg).eval()
    rng = np.random.default_rng(12)
    rtol = TOL[np.float32]
    for b in batches:
        pts, x = _inputs(rng, cfg, b, np.float32)
        theirs = _torch_outputs(model, pts, x)
        # The decoders all start from torch's latent: a ReLU network's gradient jumps at kinks, so
        # decoding from slightly different latents would compare different linear pieces.
        shared = Latent(*theirs[:4])
        exact = _numpy_outputs(enc64, dec64, pts.astype(np.float64), x.astype(np.float64), shared.astype(np.float64))
        ours = _numpy_outputs(enc32, dec32, pts, x, shared)
        kink = _near_a_kink(p64, cfg, shared.astype(np.float64), x.astype(np.float64), exact[-2])
        # about 2,800 ReLUs per query: a few per cent of the queries sit that close to some kink
        assert kink.sum() <= max(1, kink.size // 20), f"{name} B={b}: {kink.sum()} of {kink.size} queries at kinks"
        for field, o, t, e in zip(FIELDS, ours, theirs, exact):
            if field == "sdf gradient":
                # where float32 rounding can put a query on the other side of a ReLU kink, the
                # gradient is another linear piece's: compare those queries with themselves
                o, t = np.where(kink[..., None], e, o), np.where(kink[..., None], e, t)
            ours_err = relative_errors(o, e)
            assert ours_err.max() <= rtol, f"{name} B={b} {field}: NumPy float32 is {ours_err.max():.3g} from exact"
            apart = relative_errors(o, t)
            torch_moved = relative_errors(t, e) > rtol / 2
            bad = (apart > rtol) & ~torch_moved
            assert not bad.any(), f"{name} B={b} {field}: NumPy vs torch float32 differ by {apart.max():.3g}"
            # the twin itself stays within float32 noise of the exact result
            assert relative_errors(t, e).max() <= 10 * rtol, f"{name} B={b} {field}: torch float32 moved"
