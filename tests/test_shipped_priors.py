"""Every prior in weights/ loads (hash verified), runs, and reconstructs a held-out generated shape."""

import numpy as np
import pytest
import trimesh

from efem_np import shapes
from efem_np.evaluation import chamfer_l1
from efem_np.geometry import MeshSDF, normalize_mesh, render_depth_views
from efem_np.prior import load_prior, shipped_priors

PRIORS = shipped_priors()
# Minimum median occupancy IoU of five held-out generated shapes, each reconstructed from 4 depth
# views. Set just below what each shipped prior measured (weights/TRAINING.md), so a broken prior
# or a broken inference path fails. The median, because one shape swings between exports far
# more than the prior's quality does.
MIN_IOU = {"mug": 0.40, "kitchen": 0.38, "chair": 0.37}
HELD_OUT_SHAPES = 5


@pytest.mark.parametrize("name", PRIORS)
def test_shipped_prior_loads_and_runs(name):
    prior = load_prior(name)                            # verifies the sha256 of every array
    assert prior.categories and prior.up_axis in "xyz"
    card = prior.training_card
    assert card, f"{name} has no training card"
    pts = np.random.default_rng(0).normal(size=(prior.n_points, 3)) * 0.05
    lat = prior.encode(pts)
    d, g = prior.sdf_and_grad(lat, pts[:50])
    assert np.isfinite(d).all() and np.isfinite(g).all()


@pytest.mark.parametrize("name", PRIORS)
def test_shipped_weight_files_stay_small(name):
    # every committed weight file stays in the history: each is kept under 8 MB, its codebook
    # clouds cut to what pose retrieval needs (weights/TRAINING.md, "Codebook size")
    path = load_prior(name).weights.path
    assert path.stat().st_size < 8_000_000, f"{path}: {path.stat().st_size / 1e6:.1f} MB"


def _views_input(prior, mesh, n_views, rng, **camera):
    """`prior.n_points` points resampled from `n_views` virtual depth views of `mesh`."""
    pts = np.concatenate(render_depth_views(mesh, n_views, seed=rng, **camera))
    return pts[rng.integers(0, len(pts), prior.n_points)]


@pytest.mark.parametrize("name", [p for p in PRIORS if p in MIN_IOU])
def test_shipped_prior_reconstructs_held_out_shapes(name):
    prior = load_prior(name)
    category = prior.categories[0] if name != "kitchen" else "mug"
    ious = []
    for seed in range(3_000_000, 3_000_000 + HELD_OUT_SHAPES):
        mesh = normalize_mesh(shapes.generate(category, seed))[0]
        rng = np.random.default_rng(1)
        lat = prior.encode(_views_input(prior, mesh, 4, rng))
        q = rng.uniform(-0.55, 0.55, size=(20_000, 3))
        truth = MeshSDF(mesh).signed_distance(q) <= 0
        pred = prior.sdf(lat, q) <= 0
        ious.append(np.sum(truth & pred) / np.sum(truth | pred))
    assert np.median(ious) >= MIN_IOU[name], f"{name}: median IoU {np.median(ious):.3f} < {MIN_IOU[name]}"


def _chamfer_percent(mesh, truth, rng):
    """Symmetric Chamfer-L1 between two meshes' surfaces, in % of the truth's bbox diagonal."""
    a = trimesh.sample.sample_surface(mesh, 5000, seed=rng)[0]
    b = trimesh.sample.sample_surface(truth, 5000, seed=rng)[0]
    return 100.0 * chamfer_l1(a, b) / float(np.linalg.norm(truth.extents))


def test_encode_takes_a_whole_fused_scan():
    """A 20k-point fused scan reconstructs about as well as the same scan cut to `n_points`.

    Feeding all the points to the encoder's kNN graphs once gave Chamfer-L1 of 11-18 % of the
    diagonal against about 2 % from `n_points` points: `encode` now resamples large clouds.
    """
    prior = load_prior("mug")
    mesh = normalize_mesh(shapes.generate("mug", 3_000_001))[0]
    rng = np.random.default_rng(2)
    scan = np.concatenate(render_depth_views(mesh, 4, seed=rng))
    assert len(scan) > 10 * prior.n_points
    few = scan[rng.choice(len(scan), prior.n_points, replace=False)]
    chamfer_few = _chamfer_percent(prior.mesh(prior.encode(few), resolution=64), mesh, rng)
    chamfer_all = _chamfer_percent(prior.mesh(prior.encode(scan), resolution=64), mesh, rng)
    assert chamfer_all <= 1.5 * chamfer_few + 0.5, (chamfer_all, chamfer_few)
    # the subset is seeded: the same call gives the same latent
    np.testing.assert_array_equal(prior.encode(scan, seed=5).z_so3, prior.encode(scan, seed=5).z_so3)
    with pytest.raises(ValueError, match=r"`points` must hold at least 512 points.*got 100"):
        prior.encode(scan[:100])


@pytest.mark.skipif("mug" not in PRIORS, reason="no shipped mug prior")
def test_mug_prior_sizes_mugs_seen_from_one_side():
    # One camera sees one side of a mug. The prior trained on 4-12 views guessed such mugs about
    # 25 % too small (median 0.75 of the true scale on these six), and EM then shrank the fit
    # until it died; the shipped one is trained on 1-12 views (weights/TRAINING.md).
    prior = load_prior("mug")
    scales = []
    for seed in range(3_000_000, 3_000_006):
        mesh = normalize_mesh(shapes.generate("mug", seed))[0]
        pts = _views_input(prior, mesh, 1, np.random.default_rng(1), elevation_range=(0, 10))
        scales.append(float(np.asarray(prior.encode(pts).scale).reshape(-1)[0]))
    assert np.median(scales) >= 0.85, np.round(scales, 3)
