"""Every prior in weights/ loads (hash verified), runs, and reconstructs a held-out generated shape."""

import numpy as np
import pytest

from efem_np import shapes
from efem_np.meshio import MeshSDF, normalize_mesh
from efem_np.prior import load_prior, shipped_priors
from efem_np.train.data import render_depth_views

PRIORS = shipped_priors()
# Minimum occupancy IoU of one held-out generated shape reconstructed from 4 depth views. Set
# below what each shipped prior measured (weights/TRAINING.md), so a broken prior or a broken
# inference path fails while retraining noise does not.
MIN_IOU = {"mug": 0.15, "kitchen": 0.15, "chair": 0.15}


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


@pytest.mark.parametrize("name", [p for p in PRIORS if p in MIN_IOU])
def test_shipped_prior_reconstructs_a_held_out_shape(name):
    prior = load_prior(name)
    category = prior.categories[0] if name != "kitchen" else "mug"
    mesh = normalize_mesh(shapes.generate(category, 3_000_000))[0]
    rng = np.random.default_rng(1)
    pts = np.concatenate(render_depth_views(mesh, 4, rng=rng))
    pts = pts[rng.integers(0, len(pts), prior.n_points)]
    lat = prior.encode(pts)
    q = rng.uniform(-0.55, 0.55, size=(20_000, 3))
    truth = MeshSDF(mesh).signed_distance(q) <= 0
    pred = prior.sdf(lat, q) <= 0
    iou = np.sum(truth & pred) / np.sum(truth | pred)
    assert iou >= MIN_IOU[name], f"{name}: IoU {iou:.3f} < {MIN_IOU[name]}"
