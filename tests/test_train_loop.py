"""Training: per-sample construction and augmentation, the loop (loss, resume, time limit),
export to the NumPy network, the codebook, the fused edge kernels and the `train` subcommand.

Everything runs on tiny fake caches of analytic shapes (sphere, box, cylinder), built here, so
these tests do not depend on the procedural generators or the on-disk cache format.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from efem_np import cli  # noqa: E402
from efem_np.solver.codebook import codebook_arrays, load_codebook, pca_basis  # noqa: E402
from efem_np.config import NetworkConfig  # noqa: E402
from efem_np.nn import Decoder, Encoder, Latent  # noqa: E402
from efem_np.nn.params import random_parameters  # noqa: E402
from efem_np.nn.weights import load_weights, save_weights  # noqa: E402
from efem_np.train.augment import AugmentConfig, _ball_removal, make_sample, random_rotation  # noqa: E402
from efem_np.train.export import export_numpy  # noqa: E402
from efem_np.train.checkpoint import export_checkpoint, load_checkpoint  # noqa: E402
from efem_np.train.codebook import build_codebook  # noqa: E402
from efem_np.train.config import TrainConfig, network_for  # noqa: E402
from efem_np.train.loop import train  # noqa: E402
from efem_np.train.model import InnerDecoder, ShapePriorNet, sdf_loss_terms  # noqa: E402
from efem_np.train.stream import ShapeStream, training_batch, validation_inputs  # noqa: E402

TINY = NetworkConfig(feat_dims=(8, 8, 16, 16, 32, 32, 64), down_sample_factors=(2, 2, 2), num_knn=8, c_dim=32,
                     center_hidden=16, decoder_hidden=32, decoder_blocks=2, n_points=256)


# -- fake caches --------------------------------------------------------------------------------------
def _sdf(kind, p, h):
    if kind == "sphere":
        return np.linalg.norm(p, axis=-1) - 0.5
    if kind == "box":
        q = np.abs(p) - h
        return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
    d = np.stack([np.linalg.norm(p[:, :2], axis=-1) - h[0], np.abs(p[:, 2]) - 0.5], -1)  # cylinder, axis z
    return np.minimum(d.max(-1), 0) + np.linalg.norm(np.maximum(d, 0), axis=-1)


def _surface(kind, h, n, rng):
    """Points on the surface: project random points along the SDF gradient (exact for these)."""
    if kind == "sphere":
        v = rng.standard_normal((n, 3))
        return 0.5 * v / np.linalg.norm(v, axis=-1, keepdims=True)
    p = (rng.random((n, 3)) - 0.5) * 1.2
    for _ in range(8):
        e = 1e-5
        g = np.stack([(_sdf(kind, p + e * np.eye(3)[k], h) - _sdf(kind, p - e * np.eye(3)[k], h)) / (2 * e)
                      for k in range(3)], -1)
        p = p - _sdf(kind, p, h)[:, None] * g / np.maximum(np.linalg.norm(g, axis=-1, keepdims=True), 1e-9)
    return p


def fake_shape(kind, seed, m=3000, s=2000):
    rng = np.random.default_rng(seed)
    h = np.array([0.5, 0.3 + 0.1 * rng.random(), 0.25 + 0.1 * rng.random()]) if kind == "box" else \
        np.array([0.3 + 0.1 * rng.random(), 0.0, 0.0])
    uni = (rng.random((m, 3)) - 0.5) * 1.1
    near = _surface(kind, h, m, rng) + rng.normal(0, 0.02, (m, 3))
    views, offs = [], [0]
    for _ in range(12):
        d = rng.standard_normal(3)
        d /= np.linalg.norm(d)
        pts = _surface(kind, h, 500, rng)
        pts = pts[pts @ d > 0.05][:150]
        views.append(pts)
        offs.append(offs[-1] + len(pts))
    f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)  # noqa: E731
    return {"uniform": f32(np.c_[uni, _sdf(kind, uni, h)]), "near": f32(np.c_[near, _sdf(kind, near, h)]),
            "surface": f32(_surface(kind, h, s, rng)), "views": f32(np.concatenate(views)),
            "view_offsets": np.array(offs, dtype=np.int64), "_kind": kind, "_h": h}


class FakeCache:
    """The ShapeCache interface in memory: len, [i] -> dict of arrays, names."""

    def __init__(self, kinds, seed=0):
        self.items = [fake_shape(k, seed + i) for i, k in enumerate(kinds)]
        self.names = [f"{k}_{seed + i}" for i, k in enumerate(kinds)]
        self.meta = {"generator": "tests.FakeCache", "seed": seed}

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        return self.items[i]


@pytest.fixture(scope="module")
def caches():
    return FakeCache(["sphere", "box", "cylinder"], seed=0), FakeCache(["box", "sphere"], seed=10)


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Tiny tensors: one thread is faster, and far faster when another process holds a core."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def tiny_cfg(**kw):
    aug = AugmentConfig.for_category("mug", n_points=TINY.n_points, n_uniform=128, n_near=128)
    base = dict(network=TINY, augment=aug, batch_size=3, lr=2e-3, iterations=8, log_every=2, val_every=4,
                checkpoint_every=4, codebook_points=300, val_points=1500)
    base.update(kw)
    return TrainConfig.for_category("mug", **base)


# -- augmentation ----------------------------------------------------------------------------------
def rng(seed):
    return np.random.default_rng(seed)


ONLY = dict(object_prob=0.0, plane_prob=0.0, ball_removal_prob=0.0)


def _base_and_aug(shape, cfg, seed):
    """The sample without augmentation and with it, from the same generator state: augmentation
    draws come after the input's, so `base` is exactly the input before augmentation."""
    return make_sample(shape, rng(seed), cfg, augment=False), make_sample(shape, rng(seed), cfg)


def _rows_in(a, b):
    """Which rows of a are rows of b (exact)."""
    bs = {tuple(r) for r in b.tolist()}
    return np.array([tuple(r) in bs for r in a.tolist()])


def test_sample_shapes_finite_and_deterministic(caches):
    shape = caches[0][1]
    for cat in ("mug", "kitchen", "chair"):
        cfg = AugmentConfig.for_category(cat)
        s = make_sample(shape, rng(3), cfg, others=[c["surface"] for c in caches[0].items])
        n_q = cfg.n_uniform + cfg.n_near
        assert s["points"].shape == (cfg.n_points, 3) and s["points"].dtype == np.float32
        assert s["queries"].shape == (n_q, 3) and s["sdf"].shape == (n_q,)
        assert s["outlier_mask"].shape == (cfg.n_points,) and s["outlier_mask"].dtype == bool
        assert all(np.isfinite(v).all() for v in (s["points"], s["queries"], s["sdf"]))
        again = make_sample(shape, rng(3), cfg, others=[c["surface"] for c in caches[0].items])
        for k in s:
            np.testing.assert_array_equal(s[k], again[k])
        other = make_sample(shape, rng(4), cfg)
        assert not np.array_equal(s["points"], other["points"])
    # queries: uniform rows first, then near rows, with their SDF values
    s = make_sample(shape, rng(0), AugmentConfig(n_uniform=50, n_near=30))
    assert _rows_in(np.c_[s["queries"][:50], s["sdf"][:50]], shape["uniform"]).all()
    assert _rows_in(np.c_[s["queries"][50:], s["sdf"][50:]], shape["near"]).all()


def test_input_comes_from_views_plus_noise(caches):
    shape = caches[0][0]
    s = make_sample(shape, rng(1), AugmentConfig(noise_std=0.0, augment=False))
    assert _rows_in(s["points"], shape["views"]).all()
    noisy = make_sample(shape, rng(1), AugmentConfig(noise_std=0.01, augment=False))
    d = noisy["points"] - s["points"]
    assert 0.005 < d.std() < 0.015


def test_object_crops_change_the_input_and_stay_outside(caches):
    shape = caches[0][0]  # the sphere of radius 0.5: SDF known everywhere
    cfg = AugmentConfig(**{**ONLY, "object_prob": 1.0})
    others = [c["surface"] for c in caches[0].items]
    checked = 0
    for seed in range(6):
        base, aug = _base_and_aug(shape, cfg, seed)
        n_aug = int(aug["outlier_mask"].sum())
        if n_aug == 0:
            continue
        checked += 1
        kept = aug["points"][~aug["outlier_mask"]]
        assert len(kept) == cfg.n_points - n_aug and _rows_in(kept, base["points"]).all()
        added = aug["points"][aug["outlier_mask"]].astype(np.float64)
        assert not _rows_in(added, base["points"]).any()
        # crops are placed where the nearest of the 1024 uniform queries is outside by more than
        # their radius, else at the last of 100 tries: mostly outside, not always
        sdf = np.linalg.norm(added, axis=-1) - 0.5
        assert np.median(sdf) > 0
    assert checked >= 3


def test_planes_change_the_input_z_up(caches):
    shape = caches[0][1]
    bottom = float(shape["surface"][:, 2].min())
    cfg = AugmentConfig(**{**ONLY, "plane_prob": 1.0, "plane_vertical_prob": 0.0})
    base, aug = _base_and_aug(shape, cfg, 2)
    added = aug["points"][aug["outlier_mask"]]
    assert len(added) > 0 and not np.array_equal(base["points"], aug["points"])
    np.testing.assert_allclose(added[:, 2], bottom, atol=1e-6)      # ground: at the bottom, z up
    assert np.ptp(added[:, 0]) > 0.2 and np.ptp(added[:, 1]) > 0.2
    cfg = AugmentConfig.for_category("chair", **{**ONLY, "plane_prob": 1.0, "plane_vertical_prob": 1.0})
    found = False
    for seed in range(10):
        aug = make_sample(shape, rng(seed), cfg)
        added = aug["points"][aug["outlier_mask"]]
        vertical = added[np.abs(added[:, 2] - bottom) > 1e-6]
        if len(vertical) > 10:
            found = True
            r = np.linalg.norm(vertical[:, :2].mean(0))
            assert 0.0 <= r <= 0.85 + 0.5                          # horizon range + half size
            assert vertical[:, 2].min() >= bottom + 0.4 - 0.5 - 1e-6  # height range − half size
            # a vertical plane: its points span z and are coplanar with a horizontal normal
            centred = vertical - vertical.mean(0)
            normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
            assert abs(normal[2]) < 1e-6 and np.abs(centred @ normal).max() < 1e-6
            break
    assert found


def test_ball_removal_and_noise_points(caches):
    shape = caches[0][2]
    cfg = AugmentConfig(**{**ONLY, "ball_removal_prob": 1.0})     # holes only → uniform noise points
    checked = 0
    for seed in range(6):
        base, aug = _base_and_aug(shape, cfg, seed)
        n_aug = int(aug["outlier_mask"].sum())
        if n_aug == 0:
            continue
        checked += 1
        noise = aug["points"][aug["outlier_mask"]]
        assert np.abs(noise).max() <= cfg.noise_box
        kept = aug["points"][~aug["outlier_mask"]]
        assert len(kept) == cfg.n_points - n_aug and _rows_in(kept, base["points"]).all()
    assert checked >= 3
    # a hole is the k points nearest a random anchor (ranked by squared distance + noise)
    pts = rng(0).random((300, 3))
    idx = _ball_removal(pts, rng(1), 25, 0.0)
    anchor = pts[idx[0]]
    d = np.linalg.norm(pts - anchor, axis=-1)
    assert d[idx[0]] == 0 and set(idx) == set(np.argsort(d)[:25])
    noisy = _ball_removal(pts, rng(1), 25, 0.05)
    assert len(noisy) == 25 and set(noisy) != set(idx)


def test_augment_config_presets_and_validation():
    mug, chair = AugmentConfig.for_category("mug"), AugmentConfig.for_category("chair")
    assert (mug.n_points, mug.view_range, mug.noise_std, mug.aug_ratio) == (512, (4, 12), 0.01, 0.7)
    assert (mug.object_prob, mug.plane_prob, mug.ball_removal_prob, mug.ball_max_k) == (0.7, 0.0, 0.7, 25)
    assert (chair.n_points, chair.view_range, chair.noise_std, chair.aug_ratio) == (1024, (1, 12), 0.005, 0.6)
    assert (chair.object_prob, chair.plane_prob, chair.ball_removal_prob, chair.ball_max_k) == (0.7, 0.5, 0.6, 50)
    assert chair.plane_horizon_range == (0.4, 0.85) and mug.object_scale_range == (0.5, 1.5)
    assert AugmentConfig.from_dict(chair.to_dict()) == chair
    with pytest.raises(ValueError, match="view_range"):
        AugmentConfig(view_range=(5, 2))
    with pytest.raises(ValueError, match="object_prob"):
        AugmentConfig(object_prob=1.5)
    with pytest.raises(ValueError, match="category"):
        AugmentConfig.for_category("table")
    with pytest.raises(TypeError, match="Generator"):
        make_sample({}, 3, mug)


def test_random_rotation_is_a_rotation():
    for seed in range(5):
        r = random_rotation(rng(seed))
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)


# -- configuration ---------------------------------------------------------------------------------------
def test_train_config_presets_and_schedule():
    cfg = TrainConfig.for_category("mug")
    assert (cfg.iterations, cfg.lr_milestones, cfg.batch_size, cfg.lr, cfg.seed) == (80_000, (50_000, 60_000, 70_000), 32, 1e-4, 12345)
    assert (cfg.w_uniform, cfg.w_near, cfg.w_scale, cfg.w_center, cfg.loss_clip, cfg.grad_clip) == (0.5, 0.5, 0.001, 0.2, 4.0, 4.0)
    assert cfg.lr_at(0) == cfg.lr_at(49_999) == 1e-4
    assert cfg.lr_at(50_000) == pytest.approx(3e-5) and cfg.lr_at(79_999) == pytest.approx(2.7e-6)
    short = TrainConfig.for_category("mug", iterations=8000)
    assert short.lr_milestones == (5000, 6000, 7000)
    chair = TrainConfig.for_category("chair", width_scale=0.5)
    assert chair.network.n_points == chair.augment.n_points == 1024 and chair.network.atten_head_channels == 8
    half = network_for("mug", 0.5)
    assert half.feat_dims == (16, 16, 32, 32, 64, 128, 256) and (half.c_dim, half.decoder_hidden) == (128, 128)
    quarter = network_for("mug", 0.25)
    assert quarter.feat_dims == (8, 8, 16, 16, 32, 64, 128) and (quarter.c_dim, quarter.decoder_hidden) == (64, 128)
    assert TrainConfig.from_dict(json.loads(json.dumps(short.to_dict()))) == short
    with pytest.raises(ValueError, match="n_points"):
        TrainConfig(network=TINY, augment=AugmentConfig())  # 512 input points for a 256-point network
    with pytest.raises(ValueError, match="width_scale"):
        network_for("mug", 0.0)


def test_shape_stream_covers_every_shape_each_epoch():
    stream = ShapeStream(5, 3, seed=1)
    flat = sum((stream.indices(it) for it in range(10)), [])
    for e in range(6):
        assert sorted(flat[5 * e:5 * e + 5]) == list(range(5))
    assert ShapeStream(5, 3, seed=1).indices(7) == stream.indices(7)


# -- the loop ----------------------------------------------------------------------------------------------
def _loss_on(model, shapes, cfg, it=0):
    surfaces = [s["surface"] for s in shapes]
    pts, q, gt, _ = training_batch(shapes, surfaces, ShapeStream(len(shapes), cfg.batch_size, cfg.seed), cfg, it)
    with torch.no_grad():
        out = model(pts, q)
        uni, nss = sdf_loss_terms(out["sdf"], gt, cfg.augment.n_uniform)
    return float(0.5 * uni + 0.5 * nss)


def test_tiny_run_lowers_the_loss(caches, tmp_path):
    train_cache, val_cache = caches
    cfg = tiny_cfg(iterations=30, augment=tiny_cfg().augment.replace(augment=False), codebook=False, val_every=15)
    torch.manual_seed(cfg.seed)
    initial = ShapePriorNet(cfg.network)
    res = train(train_cache, val_cache, tmp_path, cfg, progress=False, threads=1)
    assert res.finished and res.iterations == 30 and res.weights_path.exists()
    trained = ShapePriorNet(cfg.network)
    trained.load_state_dict(load_checkpoint(res.checkpoint_path)["model"])
    shapes = train_cache.items
    before = np.mean([_loss_on(initial, shapes, cfg, it) for it in range(3)])
    after = np.mean([_loss_on(trained, shapes, cfg, it) for it in range(3)])
    assert after < 0.8 * before, (before, after)
    assert res.history[-1]["loss"] < res.history[0]["loss"]
    lines = [json.loads(x) for x in res.log_path.read_text().splitlines()]
    assert [l["iteration"] for l in lines if l["event"] == "val"] == [0, 15, 30]
    assert all(np.isfinite(l["loss"]) and l["time_s"] >= 0 for l in lines if l["event"] == "train")
    assert 0.0 <= res.best_iou <= 1.0 and res.best_iteration in (0, 15, 30)


def test_resume_is_bitwise_identical(caches, tmp_path):
    train_cache, val_cache = caches
    cfg = tiny_cfg(iterations=6, codebook=False)
    whole = train(train_cache, val_cache, tmp_path / "whole", cfg, progress=False, threads=1)
    part = train(train_cache, val_cache, tmp_path / "part", cfg.replace(iterations=3), progress=False, threads=1)
    assert part.iterations == 3
    rest = train(train_cache, val_cache, tmp_path / "part", cfg, progress=False, threads=1)
    assert rest.iterations == 6 and rest.finished
    a = load_checkpoint(whole.checkpoint_path)
    b = load_checkpoint(rest.checkpoint_path)
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    for sa, sb in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert [h["loss"] for h in a["history"]] == [h["loss"] for h in b["history"]]
    # a checkpoint of another recipe is refused
    with pytest.raises(ValueError, match="different TrainConfig.*lr"):
        train(train_cache, val_cache, tmp_path / "part", cfg.replace(lr=1e-3, iterations=7), progress=False, threads=1)
    # resume=False starts afresh
    fresh = train(train_cache, None, tmp_path / "part", cfg.replace(iterations=2), resume=False, progress=False,
                  threads=1, export=False)
    assert fresh.iterations == 2 and fresh.best_iou is None and fresh.weights_path is None


def test_time_limit_stops_cleanly_and_resumes(caches, tmp_path):
    train_cache, val_cache = caches
    cfg = tiny_cfg(iterations=10_000, codebook=False)
    res = train(train_cache, val_cache, tmp_path, cfg, progress=False, threads=1, time_limit_s=3.0)
    assert not res.finished and 1 <= res.iterations < 10_000
    ckpt = load_checkpoint(res.checkpoint_path)
    assert ckpt["iteration"] == res.iterations
    assert load_weights(res.weights_path).training_card["finished"] is False
    more = train(train_cache, val_cache, tmp_path, cfg.replace(iterations=res.iterations + 2), progress=False,
                 threads=1, export=False)
    assert more.iterations == res.iterations + 2 and more.finished


def test_export_matches_numpy_network_and_holds_the_codebook(caches, tmp_path):
    train_cache, val_cache = caches
    cfg = tiny_cfg(iterations=4, val_every=2)
    res = train(train_cache, val_cache, tmp_path, cfg, progress=False, threads=1)
    weights = load_weights(res.weights_path)
    assert weights.config == cfg.network and weights.up_axis == "z" and weights.categories == ["mug"]
    card = weights.training_card
    assert card["data"]["n_train_shapes"] == 3 and card["data"]["n_val_shapes"] == 2
    assert card["iterations"] == 4 and card["machine"]["cpu_count"] >= 1 and card["wall_time_s"] >= 0
    assert card["val_iou"]["best"] == pytest.approx(res.best_iou) and card["val_iou"]["exported"] == "best"
    assert card["loss_curve"] and card["network"] == cfg.network.to_dict()
    # the exported model is the best one; NumPy reproduces its torch outputs
    ckpt = load_checkpoint(res.checkpoint_path)
    model = ShapePriorNet(cfg.network)
    model.load_state_dict(ckpt["best_model"])
    model.eval()
    g = np.random.default_rng(0)
    pts = (g.normal(size=(2, TINY.n_points, 3)) * [0.3, 0.2, 0.1]).astype(np.float32)
    q = (g.random((2, 100, 3)) - 0.5).astype(np.float32)
    with torch.no_grad():
        z, zi, s, c = model.encode(torch.from_numpy(pts))
        sdf = model.decode(z, zi, s, c, torch.from_numpy(q)).numpy()
    enc = Encoder(weights.params, weights.config)
    dec = Decoder(weights.params, weights.config)
    lat = enc(pts)
    for got, want in zip((lat.z_so3, lat.z_inv, lat.scale, lat.center), (z, zi, s, c)):
        np.testing.assert_allclose(got, want.numpy(), rtol=2e-4, atol=1e-5)
    np.testing.assert_allclose(dec.sdf(Latent(z.numpy(), zi.numpy(), s.numpy(), c.numpy()), q), sdf, rtol=1e-4, atol=1e-5)
    # codebook inside, built with the NumPy encoder from the training shapes
    cb = load_codebook(weights)
    assert cb["z_so3"].shape == (3, TINY.c_dim, 3) and cb["pcl"].shape == (3, 300, 3) and cb["pcl"].dtype == np.float16
    assert list(cb["names"]) == train_cache.names and cb["meta"]["n_store"] == 300
    fresh = build_codebook(res.weights_path, train_cache, n_store=300, noise_std=cfg.augment.noise_std, seed=cfg.seed)
    for k in ("z_so3", "z_inv", "scale", "center", "z_so3_proj", "pcl"):
        np.testing.assert_array_equal(cb[k], fresh[k])


def test_codebook_round_trip_and_pca_signs(caches, tmp_path):
    params = random_parameters(TINY, seed=3, dtype=np.float32)
    cb = build_codebook((params, TINY), caches[0], n_store=400, noise_std=0.01, seed=5)
    n = len(caches[0])
    assert cb["z_so3"].shape == (n, TINY.c_dim, 3) and cb["z_inv"].shape == (n, TINY.c_dim)
    assert cb["scale"].shape == (n,) and cb["center"].shape == cb["center_offset"].shape == (n, 3)
    assert cb["z_so3_basis"].shape == (n, 3, 3) and cb["z_so3_var"].shape == (n, 3)
    assert cb["bbox"].shape == cb["bbox_c"].shape == (n, 3) and cb["pcl"].dtype == np.float16
    np.testing.assert_allclose(cb["z_so3_proj"], cb["z_so3"] @ cb["z_so3_basis"], rtol=1e-5, atol=1e-6)
    # the stored cloud is the shape's surface plus noise, in the canonical frame
    assert np.abs(cb["pcl"].astype(np.float32)).max() < 0.6
    path = save_weights(tmp_path / "w.npz", params, TINY, categories=["mug"], up_axis="z",
                        extra_arrays=codebook_arrays(cb))
    back = load_codebook(path)
    assert set(back) == set(cb)
    for k, v in cb.items():
        if k == "meta":
            assert back[k] == v
        else:
            assert back[k].dtype == np.asarray(v).dtype, k
            np.testing.assert_array_equal(back[k], v)
    assert load_codebook(save_weights(tmp_path / "n.npz", params, TINY, categories=["mug"])) is None
    # deterministic signs: the projection is invariant to rotating the codes
    z = cb["z_so3"].astype(np.float64)
    _, proj, var = pca_basis(z)
    r = random_rotation(rng(7))
    basis_r, proj_r, var_r = pca_basis(z @ r.T)
    np.testing.assert_allclose(proj_r, proj, atol=1e-9)
    np.testing.assert_allclose(var_r, var, rtol=1e-9, atol=1e-15)
    assert np.all(np.diff(var, axis=1) >= 0)
    assert ((proj ** 3).sum(axis=1) > 0).all()
    # by default every category stores 2000 points per shape (weight files under 8 MB)
    for category in ("mug", "kitchen", "chair"):
        default = build_codebook((params, TINY), caches[0], category=category)
        assert default["pcl"].shape == (n, 2000, 3) and default["meta"]["n_store"] == 2000


# -- the fused edge convolutions ---------------------------------------------------------------------------
@pytest.mark.parametrize("atten", [100, 2])
def test_fused_edges_equal_the_literal_formulation(atten):
    cfg = TINY.replace(atten_start_layer=atten, atten_head_channels=4)
    model = ShapePriorNet.from_numpy(random_parameters(cfg, seed=2, dtype=np.float64), cfg)
    g = torch.Generator().manual_seed(0)
    pts = (torch.randn(3, cfg.n_points, 3, generator=g, dtype=torch.float64) * 0.3).requires_grad_(True)
    q = torch.rand(3, 40, 3, generator=g, dtype=torch.float64) - 0.5
    w = torch.randn(3, 40, generator=g, dtype=torch.float64)
    results = []
    for fused in (False, True):
        model.encoder.fused_edges = fused
        model.zero_grad()
        pts.grad = None
        out = model(pts, q)
        loss = (out["sdf"] * w).sum() + out["z_so3"].square().sum() * 3 + out["scale"].sum() + out["center"].sum()
        loss.backward()
        results.append(([out[k].detach().clone() for k in sorted(out)],
                        {n: p.grad.clone() for n, p in model.named_parameters()}, pts.grad.clone()))
    (o0, g0, p0), (o1, g1, p1) = results
    for a, b in zip(o0, o1):
        torch.testing.assert_close(b, a, rtol=1e-10, atol=1e-12)
    for n in g0:
        torch.testing.assert_close(g1[n], g0[n], rtol=1e-9, atol=1e-12, msg=n)
    torch.testing.assert_close(p1, p0, rtol=1e-9, atol=1e-12)
    model.encoder.fused_edges = True


def test_fused_edge_gradcheck():
    cfg = NetworkConfig(feat_dims=(3, 4, 4), down_sample_layers=(2,), down_sample_factors=(2,), num_knn=4, c_dim=3,
                        center_hidden=2, decoder_hidden=4, decoder_blocks=1, n_points=16)
    model = ShapePriorNet.from_numpy(random_parameters(cfg, seed=4, dtype=np.float64), cfg)
    g = torch.Generator().manual_seed(1)
    pts = (torch.randn(2, 16, 3, generator=g, dtype=torch.float64) * 0.3).requires_grad_(True)
    weights = [p for p in model.encoder.parameters()]

    def f(p, *params):
        return model.encode(p)[:3]

    assert torch.autograd.gradcheck(f, (pts, *weights), eps=1e-6, atol=1e-6, rtol=1e-4)


# -- the command line ----------------------------------------------------------------------------------------
def test_cli_train_without_torch_says_what_to_install(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` now raises ImportError
    code = cli.main(["train", "--category", "mug", "--cache", str(tmp_path), "--out", str(tmp_path / "m.npz")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "train needs torch: pip install torch --index-url https://download.pytorch.org/whl/cpu" in err


def test_cli_train_bad_arguments(capsys, tmp_path):
    args = ["train", "--category", "mug", "--cache", str(tmp_path), "--out", str(tmp_path / "m.npz")]
    assert cli.main(args + ["--width-scale", "2"]) == 2
    assert "width_scale" in capsys.readouterr().err
    assert cli.main(["train", "--category", "mug", "--cache", str(tmp_path / "none"), "--out", str(tmp_path / "m.npz")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert cli.main(args[:-1] + [str(tmp_path / "m.pt")]) == 2
    assert ".npz" in capsys.readouterr().err
    assert cli.main(["train", "--category", "table"]) == 2
    capsys.readouterr()
    for bad, said in ((["--set", "w_bogus=1"], "FIELD one of"), (["--set", "w_sign"], "FIELD=VALUE"),
                      (["--set", "clean_iterations=1.5"], "clean_iterations must be an integer"),
                      (["--set", "w_sign=-1"], "w_sign"), (["--views", "0", "3"], "--views takes LO HI"),
                      (["--decoder-hidden", "0"], "--decoder-hidden must be a width >= 1")):
        assert cli.main(args + bad) == 2, bad
        err = capsys.readouterr().err
        assert said in err and err.count("\n") == 1 and "Traceback" not in err, err


def test_train_device_is_checked_and_cpu_is_explicit(caches, tmp_path, capsys):
    train_cache, val_cache = caches
    cfg = tiny_cfg(iterations=2, codebook=False)
    for bad, said in (("gpu", "must name a torch device"), ("mps", "'cpu' or 'cuda"),
                      *((("cuda", "sees no CUDA GPU"),) if not torch.cuda.is_available() else ())):
        with pytest.raises(ValueError, match=said):
            train(train_cache, val_cache, tmp_path / bad, cfg, progress=False, threads=1, device=bad)
        assert not (tmp_path / bad).exists()  # refused before anything is written
    a = train(train_cache, val_cache, tmp_path / "a", cfg, progress=False, threads=1, export=False)
    b = train(train_cache, val_cache, tmp_path / "b", cfg, progress=False, threads=1, export=False,
              device=torch.device("cpu"))
    for k, v in load_checkpoint(a.checkpoint_path)["model"].items():
        assert torch.equal(v, load_checkpoint(b.checkpoint_path)["model"][k]), k
    if not torch.cuda.is_available():
        args = ["train", "--category", "mug", "--cache", str(tmp_path), "--out", str(tmp_path / "m.npz"),
                "--device", "cuda"]
        assert cli.main(args) == 2
        err = capsys.readouterr().err
        assert "CUDA" in err and err.count("\n") == 1


def test_shape_stream_balances_classes():
    from collections import Counter

    classes = ["mug"] * 6 + ["can"] * 2
    stream = ShapeStream(8, 4, seed=0, classes=classes)
    assert stream.n == 12                           # max class size × classes, as the authors
    flat = sum((stream.indices(it) for it in range(30)), [])   # 10 whole epochs
    counts = Counter(classes[i] for i in flat)
    assert counts["mug"] == counts["can"] == 60
    assert set(flat) == set(range(8))


def test_cli_train_end_to_end_on_a_shape_cache(tmp_path, capsys):
    """`efem-np train` on caches built by efem_np.train.data from trimesh primitives."""
    data = pytest.importorskip("efem_np.train.data")
    trimesh = pytest.importorskip("trimesh")
    small = dict(n_uniform=3000, n_near=3000, n_surface=1000, n_views=6, width=64, height=48, progress=False)
    data.build_cache([("mug/ball", trimesh.creation.icosphere(subdivisions=3, radius=0.3)),
                      ("mug/box", trimesh.creation.box(extents=[1.0, 0.6, 0.4]))], tmp_path / "train", seed=1, **small)
    data.build_cache([("mug/capsule", trimesh.creation.capsule(height=0.5, radius=0.2))], tmp_path / "val", seed=2,
                     **small)
    out = tmp_path / "mug.npz"
    code = cli.main(["train", "--category", "mug", "--cache", str(tmp_path / "train"), "--val-cache",
                     str(tmp_path / "val"), "--out", str(out), "--iterations", "2", "--batch", "2",
                     "--width-scale", "0.25", "--decoder-hidden", "48", "--threads", "1", "--quiet",
                     "--views", "1", "2"])
    text = capsys.readouterr()
    assert code == 0, text.err
    assert "wrote" in text.out and out.exists() and (tmp_path / "mug.train" / "checkpoint.pt").exists()
    saved = load_checkpoint(tmp_path / "mug.train" / "checkpoint.pt")["train_config"]
    assert saved["augment"]["view_range"] == [1, 2] and saved["val_view_range"] == [4, 12]
    weights = load_weights(out)
    card = weights.training_card
    assert card["iterations"] == 2 and card["data"]["n_train_shapes"] == 2
    assert card["data"]["train"]["settings"]["seed"] == 1
    assert weights.config.feat_dims == (8, 8, 16, 16, 32, 64, 128)
    assert weights.config.decoder_hidden == 48 and weights.config.center_pred_scale   # the cpu recipe's too
    assert list(load_codebook(weights)["names"]) == ["mug/ball", "mug/box"]
    # The narrower decoder runs in the NumPy network as the torch one trained it.
    pts = np.random.default_rng(0).normal(size=(1, weights.config.n_points, 3)).astype(np.float32) * 0.1
    latent = Encoder(weights.params, weights.config)(pts)
    x = (latent.center[:, None] + np.random.default_rng(1).normal(size=(1, 64, 3)) * 0.05).astype(np.float32)
    model = ShapePriorNet.from_numpy(weights.params, weights.config).eval()
    with torch.no_grad():
        ref = model.decode(*(torch.from_numpy(np.ascontiguousarray(a)) for a in
                             (latent.z_so3, latent.z_inv, latent.scale, latent.center)), torch.from_numpy(x))
    np.testing.assert_allclose(Decoder(weights.params, weights.config).sdf(latent, x), ref.numpy(), atol=1e-4)


# -- the CPU recipe's initialisation -------------------------------------------------------------------
def test_cpu_recipe_fields_and_validation():
    cfg = TrainConfig.for_category("mug", recipe="cpu", iterations=100)
    assert cfg.network.center_pred_scale and cfg.init_scale == 1.0 and cfg.normalize_decoder_inputs
    assert cfg.zero_center_head and cfg.w_scale == 0.01
    authors = TrainConfig.for_category("mug", iterations=100)
    assert authors.init_scale is None and not authors.normalize_decoder_inputs and not authors.zero_center_head
    assert not authors.network.center_pred_scale and authors.w_scale == 0.001
    with pytest.raises(ValueError, match="recipe"):
        TrainConfig.for_category("mug", recipe="gpu")
    with pytest.raises(ValueError, match="init_scale"):
        TrainConfig.for_category("mug", init_scale=0.0)


def _initial_model(cfg, train_cache, tmp_path):
    """The model as `train` leaves it before its first step (0 iterations, exported)."""
    res = train(train_cache, None, tmp_path, cfg.replace(iterations=0), progress=False, threads=1)
    return load_weights(res.weights_path), load_checkpoint(res.checkpoint_path)


def test_calibrated_initialisation(caches, tmp_path):
    from efem_np.train.initial import normalize_decoder_inputs

    train_cache, _ = caches
    cfg = tiny_cfg(recipe="cpu", codebook=False)
    weights, ckpt = _initial_model(cfg, train_cache, tmp_path / "cal")
    factor = weights.config.scale_factor
    assert ckpt["scale_factor"] == factor and factor != cfg.network.scale_factor
    model = ShapePriorNet.from_numpy(weights.params, weights.config)
    shapes = train_cache.items
    stream = ShapeStream(len(shapes), cfg.batch_size, cfg.seed)
    batch = training_batch(shapes, [s["surface"] for s in shapes], stream, cfg, 0)
    with torch.no_grad():
        z_so3, z_inv, scale, center = model.encode(batch[0])
    # the median initial scale is the target, and the centre offset starts at exactly zero
    assert float(scale.median()) == pytest.approx(1.0, rel=1e-4)
    centroid = batch[0].mean(dim=1)
    assert torch.allclose(center, centroid.to(center.dtype), atol=1e-6)
    # each input group's fc_in columns are divided by that group's RMS over the first batch
    torch.manual_seed(cfg.seed)
    plain = ShapePriorNet(weights.config)
    w_before = plain.decoder.fc_in.weight.detach().clone()
    rms = normalize_decoder_inputs(plain, batch)
    c = weights.config.c_dim
    for cols, key in ((slice(0, c), "inner"), (slice(c, c + 1), "length"), (slice(c + 1, 2 * c + 1), "z_inv")):
        assert 0 < rms[key] < 10
        np.testing.assert_allclose(plain.decoder.fc_in.weight[:, cols].detach().numpy(),
                                   w_before[:, cols].numpy() / rms[key], rtol=1e-6)
    # the authors' recipe leaves the factor alone
    weights_a, _ = _initial_model(tiny_cfg(codebook=False), train_cache, tmp_path / "authors")
    assert weights_a.config.scale_factor == cfg.network.scale_factor


def test_cpu_recipe_resume_keeps_the_calibrated_factor(caches, tmp_path):
    train_cache, val_cache = caches
    cfg = tiny_cfg(recipe="cpu", iterations=4, codebook=False)
    whole = train(train_cache, val_cache, tmp_path / "whole", cfg, progress=False, threads=1)
    train(train_cache, val_cache, tmp_path / "part", cfg.replace(iterations=2), progress=False, threads=1)
    rest = train(train_cache, val_cache, tmp_path / "part", cfg, progress=False, threads=1)
    a, b = load_checkpoint(whole.checkpoint_path), load_checkpoint(rest.checkpoint_path)
    assert a["scale_factor"] == b["scale_factor"]
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    assert load_weights(rest.weights_path).config.scale_factor == a["scale_factor"]


def test_init_from_copies_matching_parameters_and_the_scale_factor(caches, tmp_path):
    train_cache, val_cache = caches
    donor = train(train_cache, None, tmp_path / "donor", tiny_cfg(recipe="cpu", iterations=2, codebook=False),
                  progress=False, threads=1)
    donor_ckpt = load_checkpoint(donor.checkpoint_path)
    # a network with attention layers the donor lacks: those start fresh, the rest is copied
    net = TINY.replace(atten_start_layer=2, center_pred_scale=True)
    cfg = tiny_cfg(recipe="cpu", network=net, iterations=0, codebook=False)
    run = train(train_cache, val_cache, tmp_path / "warm", cfg, progress=False, threads=1,
                init_from=donor.checkpoint_path)
    ckpt = load_checkpoint(run.checkpoint_path)
    info = ckpt["init_from"]
    assert info["iteration"] == 2 and info["copied"] > 0 and info["fresh"] > 0
    assert ckpt["scale_factor"] == donor_ckpt["scale_factor"]
    shared = [k for k, v in ckpt["model"].items()
              if k in donor_ckpt["model"] and donor_ckpt["model"][k].shape == v.shape]
    assert len(shared) == info["copied"]
    for k in shared:
        assert torch.equal(ckpt["model"][k], donor_ckpt["model"][k]), k
    assert any(k.startswith("encoder.Q_list.") for k in info["fresh_names"])  # attention queries
    assert load_weights(run.weights_path).training_card["init_from"]["copied"] == info["copied"]
    # nothing in common is an error that names the argument
    from efem_np.train.checkpoint import warm_start
    renamed = dict(donor_ckpt, model={"other." + k: v for k, v in donor_ckpt["model"].items()})
    torch.save(renamed, tmp_path / "renamed.pt")
    with pytest.raises(ValueError, match="init_from"):
        warm_start(ShapePriorNet(TINY), tmp_path / "renamed.pt")


def test_init_from_a_run_with_a_moving_average_takes_the_average(caches, tmp_path):
    train_cache, _ = caches
    donor = train(train_cache, None, tmp_path / "donor", tiny_cfg(iterations=3, ema_decay=0.5, codebook=False),
                  progress=False, threads=1)
    donor_ckpt = load_checkpoint(donor.checkpoint_path)
    from efem_np.train.checkpoint import warm_start
    net, info = warm_start(ShapePriorNet(TINY), donor.checkpoint_path)
    assert info["parameters"] == "average" and info["fresh"] == 0
    own = net.state_dict()
    differs = [k for k, v in donor_ckpt["ema_model"].items() if not torch.equal(v, donor_ckpt["model"][k])]
    assert differs  # three steps apart, so the test can tell the two sets apart
    for k, v in donor_ckpt["ema_model"].items():
        assert torch.equal(own[k], v.cpu()), k


def test_export_checkpoint_current_and_best(caches, tmp_path):
    train_cache, val_cache = caches
    cfg = tiny_cfg(iterations=4, val_every=2, codebook_points=200)
    res = train(train_cache, val_cache, tmp_path / "run", cfg, progress=False, threads=1)
    ckpt = load_checkpoint(res.checkpoint_path)
    best = export_checkpoint(res.checkpoint_path, train_cache, tmp_path / "best.npz", model="best")
    shipped, again = load_weights(res.weights_path), load_weights(best)
    for k, v in shipped.params.items():
        np.testing.assert_array_equal(again.params[k], v)
    assert again.training_card["val_iou"]["exported"] == "best"
    current = load_weights(export_checkpoint(res.checkpoint_path, train_cache, tmp_path / "cur.npz"))
    model = ShapePriorNet(cfg.network)
    model.load_state_dict(ckpt["model"])
    for k, v in export_numpy(model).items():
        np.testing.assert_array_equal(current.params[k], v)
    card = current.training_card
    assert card["iterations"] == 4 and card["val_iou"]["exported"] == "final"
    assert card["val_iou"]["final"] == pytest.approx(ckpt["val_history"][-1][1])
    assert load_codebook(current)["pcl"].shape == (3, 200, 3)
    with pytest.raises(ValueError, match="`model`"):
        export_checkpoint(res.checkpoint_path, train_cache, tmp_path / "x.npz", model="last")


# -- recipe levers beyond the authors' loss -------------------------------------------------------------
def test_sign_term_is_zero_only_for_confident_right_signs():
    from efem_np.train.loop import _extra_losses

    cfg = tiny_cfg(w_sign=1.0, sign_margin=0.01)
    gt = torch.tensor([[0.05, -0.05, 0.004, -0.004]])
    right = {"sdf": torch.tensor([[0.02, -0.02, 0.004, -0.005]])}
    assert float(_extra_losses(right, gt, cfg)["sign"]) == 0.0
    # a wrong sign costs its size plus the margin; a right sign below the margin costs the shortfall
    wrong = {"sdf": torch.tensor([[-0.01, -0.02, 0.004, -0.005]])}
    assert float(_extra_losses(wrong, gt, cfg)["sign"]) == pytest.approx(0.02 / 4)
    short = {"sdf": torch.tensor([[0.004, -0.02, 0.004, -0.005]])}
    assert float(_extra_losses(short, gt, cfg)["sign"]) == pytest.approx(0.006 / 4)
    assert _extra_losses(right, gt, tiny_cfg()) == {}


def test_consistency_pairs_draw_each_shape_twice_with_other_views(caches):
    from efem_np.train.loop import _extra_losses

    train_cache, _ = caches
    shapes = train_cache.items
    clean = tiny_cfg().augment.replace(augment=False)  # views + noise only, so points lie near their surface
    cfg = tiny_cfg(batch_size=4, w_consistency=1.0, augment=clean)
    stream = ShapeStream(len(shapes), cfg.batch_size, cfg.seed)
    pts, _, _, _ = training_batch(shapes, [s["surface"] for s in shapes], stream, cfg, 0)
    idx = stream.indices(0)
    plain = training_batch(shapes, [s["surface"] for s in shapes], stream, tiny_cfg(batch_size=4, augment=clean), 0)[0]
    assert torch.equal(pts[:2], plain[:2])  # the first half is the plain batch's first half
    assert not torch.equal(pts[:2], pts[2:])  # same shapes, other samplings
    # each pair holds points of one shape: the nearest surface point of its own shape is close
    def median_distance(p, shape):
        return np.median(np.linalg.norm(p.numpy()[:50, None] - np.asarray(shape["surface"])[None], axis=-1).min(1))

    for j in range(2):
        for half in (pts[j], pts[j + 2]):
            own = median_distance(half, shapes[idx[j]])
            assert own < 0.03
            assert all(own < median_distance(half, s) for i, s in enumerate(shapes) if i != idx[j])
    same = {"z_so3": torch.ones(4, 2, 3), "z_inv": torch.ones(4, 2), "scale": torch.ones(4), "center": torch.zeros(4, 3)}
    assert float(_extra_losses(same, torch.zeros(4, 1), cfg)["consistency"]) == 0.0
    other = dict(same, scale=torch.tensor([1.0, 1.0, 1.5, 1.0]))
    assert float(_extra_losses(other, torch.zeros(4, 1), cfg)["consistency"]) == pytest.approx(0.25 / 2)
    with pytest.raises(ValueError, match="w_consistency"):
        tiny_cfg(batch_size=1, w_consistency=1.0)


def test_validation_views_follow_val_view_range(caches):
    _, val_cache = caches
    shapes = val_cache.items
    one_view = validation_inputs(shapes, tiny_cfg(val_view_range=(1, 1)))
    own = validation_inputs(shapes, tiny_cfg())
    assert validation_inputs(shapes, tiny_cfg(val_view_range=tiny_cfg().augment.view_range))[0][0].tobytes() == \
        own[0][0].tobytes()
    assert one_view[0][0].tobytes() != own[0][0].tobytes()
    for bad in ((3, 2), (0, 4), (1,)):
        with pytest.raises(ValueError, match="val_view_range"):
            tiny_cfg(val_view_range=bad)


def test_clean_iterations_turn_augmentation_off_then_on(caches):
    train_cache, _ = caches
    shapes = train_cache.items
    surfaces = [s["surface"] for s in shapes]
    aug = tiny_cfg().augment.replace(object_prob=1.0, aug_ratio=0.5)
    cfg = tiny_cfg(augment=aug, clean_iterations=2)
    stream = ShapeStream(len(shapes), cfg.batch_size, cfg.seed)
    for it, clean in ((0, True), (1, True), (2, False)):
        got = training_batch(shapes, surfaces, stream, cfg, it)[0]
        off = training_batch(shapes, surfaces, stream, cfg.replace(augment=aug.replace(augment=False)), it)[0]
        assert torch.equal(got, off) == clean, it
    with pytest.raises(ValueError, match="clean_iterations"):
        tiny_cfg(clean_iterations=-1)


def test_levers_train_log_their_terms_and_resume_old_checkpoints(caches, tmp_path):
    train_cache, val_cache = caches
    cfg = tiny_cfg(iterations=4, codebook=False, w_sign=0.5, w_consistency=0.1, batch_size=4)
    res = train(train_cache, val_cache, tmp_path / "levers", cfg, progress=False, threads=1, export=False)
    lines = [json.loads(x) for x in res.log_path.read_text().splitlines()]
    trained = [l for l in lines if l["event"] == "train"]
    assert trained and all(np.isfinite(l["loss_sign"]) and np.isfinite(l["loss_consistency"]) for l in trained)
    # a checkpoint written before these fields existed resumes under the default recipe
    plain = tiny_cfg(iterations=2, codebook=False)
    train(train_cache, val_cache, tmp_path / "old", plain, progress=False, threads=1, export=False)
    path = tmp_path / "old" / "checkpoint.pt"
    ckpt = torch.load(path, weights_only=True)
    for key in ("w_sign", "sign_margin", "w_consistency", "clean_iterations"):
        del ckpt["train_config"][key]
    torch.save(ckpt, path)
    more = train(train_cache, val_cache, tmp_path / "old", plain.replace(iterations=4), progress=False, threads=1,
                 export=False)
    assert more.iterations == 4


def test_moving_average_is_scored_exported_and_resumed(caches, tmp_path):
    train_cache, val_cache = caches
    decay = 0.6
    plain = tiny_cfg(iterations=6, val_every=3, codebook_points=200)
    cfg = plain.replace(ema_decay=decay)
    # the average does not change the trajectory: the raw parameters equal a run without it
    base = train(train_cache, val_cache, tmp_path / "plain", plain, progress=False, threads=1, export=False)
    whole = train(train_cache, val_cache, tmp_path / "whole", cfg, progress=False, threads=1)
    a, b = load_checkpoint(base.checkpoint_path), load_checkpoint(whole.checkpoint_path)
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    # the average, recomputed from the raw parameters of every iteration (one-iteration runs, resumed)
    steps = []
    for n in range(7):
        r = train(train_cache, None, tmp_path / "steps", plain.replace(iterations=n), progress=False, threads=1,
                  export=False)
        steps.append(load_checkpoint(r.checkpoint_path)["model"])
    for k, v in b["ema_model"].items():
        expect = steps[0][k].double()
        for st in steps[1:]:
            expect = decay * expect + (1 - decay) * st[k].double()
        torch.testing.assert_close(v.double(), expect, rtol=1e-5, atol=1e-6)
    assert any(not torch.equal(v, b["model"][k]) for k, v in b["ema_model"].items())  # not the raw parameters
    # validation scores the average and logs the raw parameters' IoU beside it
    lines = [json.loads(x) for x in whole.log_path.read_text().splitlines() if '"val"' in x]
    assert [l["iteration"] for l in lines] == [0, 3, 6] and all(0 <= l["iou_raw"] <= 1 for l in lines)
    assert lines[0]["iou"] == lines[0]["iou_raw"]  # the average starts at the first parameters
    assert lines[-1]["iou_raw"] == pytest.approx([v for i, v in base.val_history if i == 6][0])
    # resumed halfway, the average continues exactly
    train(train_cache, val_cache, tmp_path / "part", cfg.replace(iterations=3), progress=False, threads=1, export=False)
    rest = train(train_cache, val_cache, tmp_path / "part", cfg, progress=False, threads=1, export=False)
    c = load_checkpoint(rest.checkpoint_path)
    for k, v in b["ema_model"].items():
        assert torch.equal(v, c["ema_model"][k]), k
    # the checkpoint exports its average on request, and a run without one says so
    avg = load_weights(export_checkpoint(whole.checkpoint_path, train_cache, tmp_path / "ema.npz", model="ema"))
    model = ShapePriorNet(cfg.network)
    model.load_state_dict(b["ema_model"])
    for k, v in export_numpy(model).items():
        np.testing.assert_array_equal(avg.params[k], v)
    assert avg.training_card["val_iou"]["final"] == pytest.approx(lines[-1]["iou"])
    raw = load_weights(export_checkpoint(whole.checkpoint_path, train_cache, tmp_path / "raw.npz"))
    assert raw.training_card["val_iou"]["final"] is None  # validation scored the average, not these
    with pytest.raises(ValueError, match="no moving average"):
        export_checkpoint(base.checkpoint_path, train_cache, tmp_path / "x.npz", model="ema")
    with pytest.raises(ValueError, match="ema_decay"):
        plain.replace(ema_decay=1.0)


def test_near_band_draws_near_queries_from_the_band_only(caches):
    train_cache, _ = caches
    shape = train_cache.items[0]
    band = tiny_cfg().augment.replace(near_band=0.01)
    s = make_sample(shape, rng(0), band, augment=False)
    near = s["sdf"][band.n_uniform:]
    assert np.all(np.abs(near) < 0.01)
    plain = make_sample(shape, rng(0), band.replace(near_band=0.0), augment=False)
    assert np.abs(plain["sdf"][band.n_uniform:]).max() > 0.01
    assert np.array_equal(s["sdf"][:band.n_uniform], plain["sdf"][:band.n_uniform])  # uniform rows unchanged
    with pytest.raises(ValueError, match="near_band"):
        band.replace(near_band=-1.0)


# -- the convergence benchmark's own pieces (tools/bench_convergence.py) --------------------------------
def _bench_convergence():
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "tools" / "bench_convergence.py"
    spec = importlib.util.spec_from_file_location("bench_convergence", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_convergence_variants_are_valid_recipes_that_differ_only_in_their_lever():
    bc = _bench_convergence()
    base = bc.variant_config("base", 1500).to_dict()
    for name in bc.VARIANTS:
        cfg = bc.variant_config(name, 1500).to_dict()
        changed = {k for k in cfg if cfg[k] != base[k]}
        if name == "wall-band":
            assert changed == {"augment", "val_view_range"} and cfg["augment"]["near_band"] == 0.02
        elif name == "few-views":
            assert changed == {"augment", "val_view_range"} and cfg["augment"]["view_range"] == [1, 12]
            assert cfg["val_view_range"] == [4, 12]
        elif name in ("pe", "gain"):
            assert changed == set()  # a network change, which run_prior makes in torch
        elif name == "decoder64":
            assert changed == {"network"} and cfg["network"]["decoder_hidden"] == 64
            assert {k for k in cfg["network"] if cfg["network"][k] != base["network"][k]} == {"decoder_hidden"}
        else:
            assert changed == set(bc.VARIANTS[name]), (name, changed)
    assert bc.variant_config("clean-first", 1500).clean_iterations == 750


def test_latent_table_and_positional_encoding_keep_the_encoders_symmetries():
    bc = _bench_convergence()
    torch.manual_seed(0)
    table = bc.LatentTable(5, 8)
    z_so3, z_inv = table(torch.arange(5))
    # the encoder's output space: unit Frobenius norm, and |z_inv| <= 1 (Cauchy-Schwarz)
    np.testing.assert_allclose(z_so3.square().sum(dim=(1, 2)).detach().numpy(), 1.0, rtol=1e-6)
    assert (z_inv.norm(dim=1) <= 1 + 1e-6).all()
    cfg = TINY.replace(c_dim=8)
    dec = bc.PEDecoder(cfg, n_freq=3)
    torch.nn.init.normal_(dec.block0.fc_1.weight)  # non-zero residual branches, so all layers count
    q = torch.rand(5, 30, 3) - 0.5
    r = torch.from_numpy(random_rotation(rng(1))).float()
    with torch.no_grad():
        a = dec(z_so3, z_inv, q)
        b = dec(z_so3 @ r.T, z_inv, q @ r.T)  # a rotation of both the codes and the queries
    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_input_gain_is_the_normalised_function_at_init_and_folds_into_fc_in():
    """The gain lever starts from the same function as the cpu recipe's weight scaling, and a
    trained GainDecoder is an InnerDecoder with ``fc_in.weight * gain`` (what export would store)."""
    bc = _bench_convergence()
    from efem_np.train.initial import scale_decoder_inputs

    torch.manual_seed(0)
    cfg = TINY.replace(c_dim=8)
    z_so3, z_inv = bc.LatentTable(4, 8)(torch.arange(4))
    q = torch.rand(4, 40, 3) - 0.5
    gain = bc.GainDecoder(cfg)
    torch.nn.init.normal_(gain.block0.fc_1.weight)
    scaled = InnerDecoder(cfg)
    scaled.load_state_dict({k: v for k, v in gain.state_dict().items() if k != "gain"})
    w0 = gain.fc_in.weight.detach().clone()
    with torch.no_grad():
        gain.set_gains(z_so3, z_inv, q)
        scale_decoder_inputs(scaled, z_so3, z_inv, q)
        torch.testing.assert_close(gain(z_so3, z_inv, q), scaled(z_so3, z_inv, q), rtol=1e-5, atol=1e-6)
        # the gains leave the weights at their default size; the weight scaling grows them many times
        torch.testing.assert_close(gain.fc_in.weight, w0)
        assert scaled.fc_in.weight.abs().max() > 5 * w0.abs().max()
        gain.fc_in.weight.add_(0.1 * torch.randn_like(gain.fc_in.weight))  # as after training
        folded = InnerDecoder(cfg)
        state = {k: v for k, v in gain.state_dict().items() if k != "gain"}
        state["fc_in.weight"] = gain.fc_in.weight * gain.gain
        folded.load_state_dict(state)
        torch.testing.assert_close(gain(z_so3, z_inv, q), folded(z_so3, z_inv, q), rtol=1e-5, atol=1e-6)
