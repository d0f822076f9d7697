"""The torch twin of the network (efem_np.train.model) and its exports / checkpoint converter."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from efem_np.config import NetworkConfig  # noqa: E402
from efem_np.nn.params import parameter_shapes, random_parameters  # noqa: E402
from efem_np.nn.weights import load_weights  # noqa: E402
from efem_np.train.export import (  # noqa: E402
    check_state_dict, config_from_state_dict, convert_checkpoint, export_numpy, save_prior,
    state_dict_from_authors, to_authors_state_dict, write_authors_checkpoint)
from efem_np.train.model import ShapePriorNet, farthest_point_sample, sdf_loss_terms  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """Small tensors: one thread is faster, and far faster when another process holds a core."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)

# small, but with every feature: down-sampling, attention, global convs, shortcut in fc_center
SMALL = NetworkConfig(feat_dims=(8, 8, 16, 16, 32), down_sample_layers=(2, 4), down_sample_factors=(2, 2),
                      atten_start_layer=2, atten_head_channels=4, res_global_start_layer=2, num_knn=8,
                      c_dim=16, center_hidden=8, decoder_hidden=32, decoder_blocks=2, n_points=128)
SMALL_NO_DG = SMALL.replace(use_dg=False, atten_start_layer=100, center_pred_scale=True, res_global_start_layer=None)

CONFIGS = {"mug": NetworkConfig.efem_mug(), "chair": NetworkConfig.efem_chair(),
           "kitchen": NetworkConfig.efem_kitchen(), "small": SMALL, "small_no_dg": SMALL_NO_DG}


def make_model(cfg, seed=0, dtype=torch.float64):
    """A model with random weights everywhere (the training init zeroes each block's fc_1)."""
    np_dtype = np.float64 if dtype == torch.float64 else np.float32
    return ShapePriorNet.from_numpy(random_parameters(cfg, seed, np_dtype), cfg)


def clouds(b, n, seed=0, dtype=torch.float64):
    """Generic points: anisotropic Gaussian, so FPS and kNN have no ties."""
    g = torch.Generator().manual_seed(seed)
    spread = torch.tensor([0.3, 0.2, 0.12], dtype=torch.float64)
    offset = torch.randn(b, 1, 3, generator=g, dtype=torch.float64) * 0.5
    return (torch.randn(b, n, 3, generator=g, dtype=torch.float64) * spread + offset).to(dtype)


def random_rotation(g):
    q, r = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r))
    if torch.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


# -- structure ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(CONFIGS))
def test_state_dict_matches_parameter_shapes(name):
    cfg = CONFIGS[name]
    model = ShapePriorNet(cfg)
    got = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    assert got == dict(parameter_shapes(cfg))
    enc = {k: tuple(v.shape) for k, v in model.encoder.state_dict().items()}
    assert {"encoder." + k for k in enc} == {k for k in parameter_shapes(cfg) if k.startswith("encoder.")}
    assert list(export_numpy(model)) == list(parameter_shapes(cfg))


def test_parameter_counts():
    def count(module):
        return sum(p.numel() for p in module.parameters())

    mug, chair = ShapePriorNet(NetworkConfig.efem_mug()), ShapePriorNet(NetworkConfig.efem_chair())
    assert count(mug.encoder) == 2_015_969
    assert count(ShapePriorNet(NetworkConfig.efem_kitchen()).encoder) == 2_015_969
    assert count(chair.encoder) == 3_255_009
    assert count(mug.decoder) == count(chair.decoder) == 789_761


def test_training_initialisation():
    torch.manual_seed(0)
    model = ShapePriorNet(NetworkConfig.efem_mug())
    for b in range(5):
        block = getattr(model.decoder, f"block{b}")
        assert torch.count_nonzero(block.fc_1.weight) == 0
        assert torch.count_nonzero(block.fc_1.bias) > 0
    w = model.encoder.V_list[1].lin.weight  # kaiming_uniform(a=sqrt(5)): U(-1/sqrt(fan_in), 1/sqrt(fan_in))
    bound = 1.0 / np.sqrt(w.shape[1])
    assert w.abs().max() <= bound and w.abs().max() > 0.9 * bound
    assert model.dtype == torch.float32


# -- forward ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("b", [1, 2, 3, 5])
@pytest.mark.parametrize("name", ["small", "small_no_dg"])
def test_forward_shapes_finite(name, b, dtype):
    cfg = CONFIGS[name]
    model = make_model(cfg, dtype=dtype)
    c = cfg.c_dim
    with torch.no_grad():
        out = model(clouds(b, cfg.n_points, dtype=dtype), clouds(b, 50, seed=1, dtype=dtype))
    shapes = {"z_so3": (b, c, 3), "z_inv": (b, c), "scale": (b,), "center": (b, 3), "sdf": (b, 50)}
    for key, shape in shapes.items():
        assert tuple(out[key].shape) == shape, key
        assert out[key].dtype == dtype
        assert torch.isfinite(out[key]).all(), key
    assert (out["scale"] > 0).all()
    frob = torch.linalg.norm(out["z_so3"].reshape(b, -1), dim=1)
    torch.testing.assert_close(frob, torch.ones_like(frob))


@pytest.mark.parametrize("name", ["mug", "chair"])
def test_forward_authors_configs(name):
    cfg = CONFIGS[name]
    model = make_model(cfg, dtype=torch.float32)
    with torch.no_grad():
        out = model(clouds(2, cfg.n_points, dtype=torch.float32), clouds(2, 64, seed=1, dtype=torch.float32))
    assert tuple(out["z_so3"].shape) == (2, 256, 3) and tuple(out["sdf"].shape) == (2, 64)
    assert all(torch.isfinite(v).all() for v in out.values())


def test_float32_close_to_float64():
    cfg = SMALL
    pts = clouds(2, 200)
    m64, m32 = make_model(cfg, dtype=torch.float64), make_model(cfg, dtype=torch.float32)
    with torch.no_grad():
        a, b = m64.encode(pts), m32.encode(pts.float())
    for x, y in zip(a, b):
        torch.testing.assert_close(y.double(), x, rtol=1e-4, atol=1e-5)


def test_backward_gives_finite_gradients():
    torch.manual_seed(0)
    model = ShapePriorNet(SMALL)  # the training init
    pts, q = clouds(3, 128, dtype=torch.float32), clouds(3, 40, seed=2, dtype=torch.float32)
    out = model(pts, q, centroid_noise=0.05 * torch.randn(3, 3))
    gt = torch.rand(3, 40) - 0.5
    uni, nss = sdf_loss_terms(out["sdf"], gt, 20)
    (0.5 * uni + 0.5 * nss + 0.001 * (out["scale"] - 1).abs().mean() + 0.2 * out["center"].abs().sum(-1).mean()).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    assert model.encoder.V_list[0].lin.weight.grad.abs().sum() > 0


def test_sdf_loss_terms():
    sdf_hat = torch.tensor([[0.0, 0.0, 0.0, 0.0]])
    gt = torch.tensor([[0.05, -0.3, 0.2, -0.01]])
    uni, nss = sdf_loss_terms(sdf_hat, gt, 2)  # errors < 0.1 weigh 1.0, others 0.5
    torch.testing.assert_close(uni, torch.tensor((0.05 + 0.5 * 0.3) / 2))
    torch.testing.assert_close(nss, torch.tensor((0.5 * 0.2 + 0.01) / 2))


def test_centroid_noise_shifts_the_encoder_input():
    model = make_model(SMALL)
    pts = clouds(2, 128)
    noise = torch.tensor([[0.01, -0.02, 0.03], [0.0, 0.04, -0.01]], dtype=torch.float64)
    with torch.no_grad():
        z_so3, z_inv, s, c = model.encode(pts, centroid_noise=noise)
        ref_centre = pts.mean(1) + noise
        z_so3b, z_invb, sb, offset = model.encoder((pts - ref_centre[:, None]).transpose(1, 2))
        plain = model.encode(pts)
    tol = dict(rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(z_so3, z_so3b, **tol)
    torch.testing.assert_close(z_inv, z_invb, **tol)
    torch.testing.assert_close(s, sb, **tol)
    torch.testing.assert_close(c, ref_centre + offset, **tol)
    assert not torch.allclose(plain[0], z_so3)


# -- the batch-3 cross product -----------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["small", "mug"])
def test_batch_of_three_equals_single(name):
    """The authors' torch.cross without dim crosses over the batch dim when B == 3; ours must not."""
    cfg = CONFIGS[name]
    model = make_model(cfg)
    pts = clouds(3, cfg.n_points, seed=3)
    with torch.no_grad():
        batched = model.encode(pts)
        single = [model.encode(pts[i:i + 1]) for i in range(3)]
    for j, name_out in enumerate(["z_so3", "z_inv", "scale", "center"]):
        alone = torch.cat([s[j] for s in single])
        torch.testing.assert_close(batched[j], alone, rtol=1e-10, atol=1e-13, msg=name_out)


# -- equivariance -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["small", "small_no_dg", "mug", "kitchen"])
def test_sim3_equivariance(name):
    cfg = CONFIGS[name]
    model = make_model(cfg, seed=5)
    g = torch.Generator().manual_seed(7)
    pts = clouds(2, 512, seed=11)
    queries = clouds(2, 100, seed=12)
    for trial in range(2):
        rot = random_rotation(g)
        s = float(10 ** (torch.rand(1, generator=g, dtype=torch.float64) * 2 - 1))  # in [0.1, 10]
        t = torch.randn(3, generator=g, dtype=torch.float64) * 2.0
        with torch.no_grad():
            z_so3, z_inv, scale, center = model.encode(pts)
            sdf = model.decode(z_so3, z_inv, scale, center, queries)
            pts2 = s * pts @ rot.T + t
            z_so3b, z_invb, scaleb, centerb = model.encode(pts2)
            sdfb = model.decode(z_so3b, z_invb, scaleb, centerb, s * queries @ rot.T + t)
        tol = dict(rtol=1e-8, atol=1e-10)
        torch.testing.assert_close(z_so3b, z_so3 @ rot.T, **tol)
        torch.testing.assert_close(z_invb, z_inv, **tol)
        torch.testing.assert_close(scaleb, s * scale, **tol)
        torch.testing.assert_close(centerb, s * center @ rot.T + t, rtol=1e-8, atol=1e-9 * max(s, 1.0))
        torch.testing.assert_close(sdfb, sdf, rtol=1e-8, atol=1e-9)


def test_farthest_point_sample_matches_brute_force():
    pts = clouds(2, 64, seed=4)
    idx = farthest_point_sample(pts, 10)
    for b in range(2):
        p = pts[b].numpy()
        chosen = [0]
        d = np.full(64, np.inf)
        for _ in range(9):
            d = np.minimum(d, ((p - p[chosen[-1]]) ** 2).sum(-1))
            chosen.append(int(np.argmax(d)))
        assert idx[b].tolist() == chosen


def test_input_validation():
    model = ShapePriorNet(SMALL)
    with pytest.raises(ValueError, match=r"`points` must have shape \(B, N, 3\)"):
        model.encode(torch.zeros(2, 3, 128))
    with pytest.raises(ValueError, match="at least"):
        model.encode(torch.randn(1, 10, 3))
    with pytest.raises(TypeError, match="NetworkConfig"):
        ShapePriorNet({"c_dim": 3})


# -- export and conversion ---------------------------------------------------------------------------------
def test_export_and_save_prior(tmp_path):
    model = make_model(SMALL, dtype=torch.float32)
    path = save_prior(model, tmp_path / "p.npz", categories=["mug"], training_card={"iterations": 3})
    wf = load_weights(path)
    assert wf.config == SMALL and wf.categories == ["mug"] and wf.training_card == {"iterations": 3}
    ref = export_numpy(model)
    assert list(wf.params) == list(ref)
    for k, v in ref.items():
        assert v.dtype == np.float32
        np.testing.assert_array_equal(wf.params[k], v)
    again = ShapePriorNet.from_weight_file(path)
    for k, v in again.state_dict().items():
        np.testing.assert_array_equal(v.numpy(), ref[k])


def test_authors_state_dict_layout():
    model = ShapePriorNet(NetworkConfig.efem_chair())
    sd = to_authors_state_dict(model)
    assert all(k.startswith("network_dict.encoder.") or k.startswith("network_dict.decoder.") for k in sd)
    assert {k[len("network_dict."):] for k in sd} == set(parameter_shapes(model.cfg))
    assert "network_dict.encoder.Q_list.2.lin.weight" in sd and "network_dict.encoder.Q_list.1.lin.weight" not in sd


@pytest.mark.parametrize("category", ["mug", "chair", "kitchen"])
def test_config_inferred_from_authors_shapes(category):
    cfg = CONFIGS[category]
    sd = state_dict_from_authors(to_authors_state_dict(ShapePriorNet(cfg)))
    assert config_from_state_dict(sd, category) == cfg
    check_state_dict(sd, cfg)


def test_config_inference_small_with_overrides():
    sd = state_dict_from_authors(to_authors_state_dict(ShapePriorNet(SMALL)))
    cfg = config_from_state_dict(sd, "mug", down_sample_layers=(2, 4), down_sample_factors=(2, 2), n_points=128,
                                 num_knn=8, atten_head_channels=4)
    assert cfg == SMALL


def test_state_dict_from_authors_prefixes():
    model = make_model(SMALL, dtype=torch.float32)
    sd = to_authors_state_dict(model)
    wrapped = {"module." + k: v for k, v in sd.items()}
    wrapped["module.network_dict.pe_projector.weight"] = torch.zeros(2, 2)  # not encoder/decoder: ignored
    for source in (sd, wrapped, {"model_state_dict": sd, "epoch": 3}, model.state_dict()):
        got = state_dict_from_authors(source)
        assert list(got) == list(model.state_dict())
        for k, v in model.state_dict().items():
            np.testing.assert_array_equal(got[k], v.numpy())
    with pytest.raises(ValueError, match="no encoder or decoder"):
        state_dict_from_authors({"optim.x": torch.zeros(1)})
    with pytest.raises(ValueError, match="both map to"):
        state_dict_from_authors({"encoder.fc_inv.weight": torch.zeros(1),
                                 "network_dict.encoder.fc_inv.weight": torch.zeros(1)})


def _check_round_trip(model, out):
    wf = load_weights(out)
    assert wf.config == model.cfg
    ref = export_numpy(model)
    assert list(wf.params) == list(ref)
    for k, v in ref.items():
        np.testing.assert_array_equal(wf.params[k], v)
    return wf


def test_converter_round_trip_function(tmp_path):
    cfg = NetworkConfig.efem_chair()
    model = make_model(cfg, seed=2, dtype=torch.float32)
    ckpt = write_authors_checkpoint(model, tmp_path / "chair.pt", epoch=17)
    got = convert_checkpoint(ckpt, tmp_path / "chair.npz", category="chair")
    assert got == cfg
    wf = _check_round_trip(model, tmp_path / "chair.npz")
    card = wf.training_card
    assert card["source_checkpoint"] == "chair.pt" and card["source_epoch"] == 17
    import hashlib
    assert card["source_sha256"] == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    assert wf.categories == ["chair"] and wf.up_axis == "y"


def _cli(*args):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, str(ROOT / "tools" / "convert_efem_checkpoint.py"), *map(str, args)],
                          capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)


@pytest.mark.slow
def test_converter_round_trip_cli(tmp_path):
    cfg = NetworkConfig.efem_kitchen()
    model = make_model(cfg, seed=3, dtype=torch.float32)
    ckpt = write_authors_checkpoint(model, tmp_path / "kit.pt", epoch=4)
    r = _cli(ckpt, tmp_path / "kit.npz", "--category", "kitchen")
    assert r.returncode == 0, r.stderr
    wf = _check_round_trip(model, tmp_path / "kit.npz")
    assert wf.categories == ["bottle", "bowl", "can", "mug"]
    r = _cli(ckpt, tmp_path / "kit2.npz", "--category", "kitchen", "--categories", "mug", "--n-points", "1024",
             "--up-axis", "z")
    assert r.returncode == 0, r.stderr
    wf = load_weights(tmp_path / "kit2.npz")
    assert wf.config == cfg.replace(n_points=1024) and wf.categories == ["mug"] and wf.up_axis == "z"


def _small_checkpoint(tmp_path, edit):
    cfg = NetworkConfig.efem_mug()
    sd = to_authors_state_dict(ShapePriorNet(cfg))
    edit(sd)
    path = tmp_path / "bad.pt"
    torch.save({"model_state_dict": sd, "epoch": 1}, path)
    return path


def _drop_fc_inv(sd):
    del sd["network_dict.encoder.fc_inv.weight"]


def test_converter_errors(tmp_path):
    drop = _drop_fc_inv

    def reshape(sd):
        sd["network_dict.decoder.fc_out.weight"] = torch.zeros(1, 7)

    def extra(sd):
        sd["network_dict.encoder.V_list.0.lin.bias"] = torch.zeros(32)

    def no_conv_c(sd):
        del sd["network_dict.encoder.conv_c.lin.weight"]

    cases = [(drop, r"missing keys: encoder\.fc_inv\.weight"),
             (reshape, r"mismatched shapes: decoder\.fc_out\.weight \(1, 7\) \(expected \(1, 256\)\)"),
             (extra, r"extra keys: encoder\.V_list\.0\.lin\.bias"),
             (no_conv_c, r"lacks 'encoder\.conv_c\.lin\.weight', needed to infer `c_dim`")]
    for edit, pattern in cases:
        path = _small_checkpoint(tmp_path, edit)
        with pytest.raises(ValueError, match=pattern):
            convert_checkpoint(path, tmp_path / "out.npz", category="mug")
        assert not (tmp_path / "out.npz").exists()
    with pytest.raises(ValueError, match="`category` must be one of 'mug', 'kitchen', 'chair'"):
        config_from_state_dict({}, "bottle")


@pytest.mark.slow
def test_converter_cli_errors(tmp_path):
    drop = _drop_fc_inv
    r = _cli(_small_checkpoint(tmp_path, drop), tmp_path / "out.npz", "--category", "mug")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "missing keys: encoder.fc_inv.weight" in lines[0]
    r = _cli(tmp_path / "nope.pt", tmp_path / "out.npz", "--category", "mug")
    assert r.returncode == 2 and "does not exist" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    r = _cli(tmp_path / "junk.pt", tmp_path / "out.npz", "--category", "mug")
    assert r.returncode == 2 and r.stderr.startswith("error:") and len(r.stderr.strip().splitlines()) == 1
    r = _cli(tmp_path / "junk.pt", tmp_path / "out.npz", "--category", "bottle")
    assert r.returncode == 2


def test_converter_pickle_policy(tmp_path):
    import argparse

    model = make_model(NetworkConfig.efem_mug(), seed=4, dtype=torch.float32)
    sd = to_authors_state_dict(model)
    # NumPy scalars in the metadata (e.g. the authors' `select_metric`) load with weights_only
    torch.save({"model_state_dict": sd, "epoch": np.int64(9), "select_metric": np.float64(0.7)}, tmp_path / "a.pt")
    convert_checkpoint(tmp_path / "a.pt", tmp_path / "a.npz", category="mug")
    wf = _check_round_trip(model, tmp_path / "a.npz")
    assert wf.training_card["source_epoch"] == 9
    # other Python objects need an explicit opt-in
    torch.save({"model_state_dict": sd, "epoch": 1, "args": argparse.Namespace(lr=1e-4)}, tmp_path / "b.pt")
    with pytest.raises(ValueError, match=r"Unsupported global: GLOBAL argparse\.Namespace.*--trust-pickle"):
        convert_checkpoint(tmp_path / "b.pt", tmp_path / "b.npz", category="mug")
    convert_checkpoint(tmp_path / "b.pt", tmp_path / "b.npz", category="mug", trust_pickle=True)
    _check_round_trip(model, tmp_path / "b.npz")
    # a bare state dict (no `model_state_dict`) is accepted too
    torch.save(sd, tmp_path / "c.pt")
    convert_checkpoint(tmp_path / "c.pt", tmp_path / "c.npz", category="mug")
    assert load_weights(tmp_path / "c.npz").training_card["source_epoch"] is None
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="is not a readable torch checkpoint"):
        convert_checkpoint(tmp_path / "junk.pt", tmp_path / "j.npz", category="mug")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        convert_checkpoint(tmp_path / "none.pt", tmp_path / "j.npz", category="mug")


def test_gradcheck_tiny_network():
    cfg = NetworkConfig(feat_dims=(4, 4, 8), down_sample_layers=(2,), down_sample_factors=(2,), atten_start_layer=1,
                        atten_head_channels=2, res_global_start_layer=1, num_knn=4, c_dim=4, center_hidden=4,
                        decoder_hidden=8, decoder_blocks=1, n_points=16)
    model = make_model(cfg, seed=9)
    pts = clouds(2, 16, seed=5).requires_grad_(True)
    queries = clouds(2, 5, seed=6)

    def f(p):
        out = model(p, queries)
        return out["z_so3"], out["z_inv"], out["scale"], out["center"], out["sdf"]

    assert torch.autograd.gradcheck(f, (pts,), eps=1e-6, atol=1e-6, rtol=1e-4)
