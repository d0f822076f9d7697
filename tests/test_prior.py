"""ShapePrior and the coarse-to-fine surface extraction, on analytic truths."""

import numpy as np
import pytest
import trimesh

from efem_np.config import NetworkConfig
from efem_np.geometry import extract_surface
from efem_np.nn import Latent, random_parameters
from efem_np.nn.weights import save_weights
from efem_np.prior import ShapePrior, load_prior
from efem_np.nn.weights import load_weights

SMALL = NetworkConfig(feat_dims=(8, 8, 16, 16, 32, 32, 64), c_dim=32, center_hidden=16,
                      decoder_hidden=32, decoder_blocks=2, n_points=512)


def sphere(radius, center=(0.0, 0.0, 0.0)):
    return lambda p: np.linalg.norm(p - np.asarray(center), axis=-1) - radius


@pytest.mark.parametrize("coarse", [16, 32])
def test_sphere_area_and_orientation(coarse):
    r, c = 0.3, np.array([0.1, -0.2, 0.05])
    verts, faces, evaluated = extract_surface(sphere(r, c), c, 0.5, resolution=128, coarse=coarse)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    exact = 4 * np.pi * r ** 2
    # Marching cubes under-estimates the area slightly (skimage's own test: one-sided 1 %).
    assert exact * 0.99 < mesh.area < exact * 1.001
    assert mesh.volume > 0                          # faces point outward
    assert np.allclose(np.linalg.norm(verts - c, axis=1), r, atol=2e-3)
    assert evaluated < 0.25 * 129 ** 3              # the narrow band is a fraction of the grid


def test_coarse_to_fine_equals_dense_grid():
    f = sphere(0.27, (0.03, 0.0, -0.02))
    dense = extract_surface(f, np.zeros(3), 0.5, resolution=64, coarse=64)
    fine = extract_surface(f, np.zeros(3), 0.5, resolution=64, coarse=8)
    np.testing.assert_allclose(fine[0], dense[0], atol=1e-12)
    np.testing.assert_array_equal(fine[1], dense[1])
    assert fine[2] < dense[2] / 3


def test_no_surface_gives_empty_mesh():
    verts, faces, _ = extract_surface(lambda p: np.ones(len(p)), np.zeros(3), 1.0, resolution=32, coarse=16)
    assert verts.shape == (0, 3) and faces.shape == (0, 3)


def test_extract_surface_rejects_bad_resolution():
    with pytest.raises(ValueError, match="`resolution`"):
        extract_surface(sphere(0.3), np.zeros(3), 0.5, resolution=100, coarse=32)


def sphere_prior(tmp_path, radius=0.3):
    """A weight file whose decoder is exactly sdf(q) = ‖q‖ − radius (canonical units).

    fc_in's ‖q‖ column feeds two hidden units (‖q‖ − r and r − ‖q‖), the ResNet blocks add zero,
    and fc_out takes relu(a) − relu(−a) = a.
    """
    p = random_parameters(SMALL, seed=0)
    for k in p:
        if k.startswith("decoder."):
            p[k] = np.zeros_like(p[k])
    c = SMALL.c_dim
    p["decoder.fc_in.weight"][0, c] = 1.0
    p["decoder.fc_in.weight"][1, c] = -1.0
    p["decoder.fc_in.bias"][:2] = [-radius, radius]
    p["decoder.fc_out.weight"][0, :2] = [1.0, -1.0]
    path = save_weights(tmp_path / "sphere.npz", p, SMALL, categories=["sphere"], up_axis="z")
    return load_prior(path)


def test_prior_sdf_mesh_and_gradient_on_an_analytic_sphere(tmp_path):
    prior = sphere_prior(tmp_path)
    assert prior.categories == ["sphere"] and prior.up_axis == "z" and prior.n_points == 512
    rng = np.random.default_rng(0)
    z = rng.normal(size=(2, SMALL.c_dim, 3)).astype(np.float32)
    lat = Latent(z, rng.normal(size=(2, SMALL.c_dim)).astype(np.float32),
                 np.array([0.1, 0.5], np.float32), np.array([[1.0, 2.0, 0.5], [-1.0, 0.0, 0.0]], np.float32))
    x = lat.center[:, None] + rng.normal(size=(2, 50, 3)) * 0.2
    d, g = prior.sdf_and_grad(lat, x)
    radial = x - lat.center[:, None]
    dist = np.linalg.norm(radial, axis=-1)
    np.testing.assert_allclose(d, dist / lat.scale[:, None] - 0.3, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(g, radial / dist[..., None] / lat.scale[:, None, None], rtol=1e-4, atol=1e-4)
    meshes = prior.mesh(lat)
    for i, mesh in enumerate(meshes):
        r = 0.3 * lat.scale[i]
        assert 0.99 * 4 * np.pi * r ** 2 < mesh.area < 1.001 * 4 * np.pi * r ** 2
        np.testing.assert_allclose(mesh.vertices.mean(0), lat.center[i], atol=1e-3 * lat.scale[i])
        # Outward: face normals agree with the SDF gradient at the face centres.
        _, grad = prior.sdf_and_grad(lat[i], mesh.triangles_center)
        cos = np.sum(mesh.face_normals * grad, axis=1) / np.linalg.norm(grad, axis=1)
        assert np.mean(cos > 0.9) > 0.99
    one = prior.mesh(lat[0])
    assert isinstance(one, trimesh.Trimesh)


def test_load_prior_errors(tmp_path):
    with pytest.raises(ValueError, match="`name_or_path`.*shipped prior"):
        load_prior("no-such-prior")
    with pytest.raises(FileNotFoundError):
        load_prior(tmp_path / "missing.npz")


def test_encode_single_and_batched(tmp_path):
    prior = ShapePrior(load_weights(sphere_prior(tmp_path).weights.path))
    pts = np.random.default_rng(1).normal(size=(2, 600, 3))
    both = prior.encode(pts)
    first = prior.encode(pts[0].tolist())
    np.testing.assert_allclose(first.z_so3[0], both.z_so3[0], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="`points`"):
        prior.encode(np.zeros((10, 3)))


def test_category_of_a_shipped_multi_category_prior_loads_it_restricted(tmp_path, monkeypatch):
    import efem_np.prior as prior_module

    p = random_parameters(SMALL, seed=0)
    save_weights(tmp_path / "kitchen.npz", p, SMALL, categories=["bowl", "can", "mug"], up_axis="z")
    save_weights(tmp_path / "mug.npz", p, SMALL, categories=["mug"], up_axis="z")
    monkeypatch.setattr(prior_module, "shipped_weights_dir", lambda: tmp_path)
    bowl = load_prior("bowl")
    assert bowl.categories == ["bowl"] and bowl.name == "kitchen"
    assert load_prior("kitchen").categories == ["bowl", "can", "mug"]
    # a category with its own prior loads that prior, not the multi-category one
    assert load_prior("mug").weights.path.name == "mug.npz"
    with pytest.raises(ValueError, match="`name_or_path`.*bowl"):
        load_prior("teapot")
    with pytest.raises(ValueError, match="`category`"):
        ShapePrior(load_weights(tmp_path / "kitchen.npz"), category="chair")


def test_instance_category_of_a_multi_category_prior_comes_from_the_matched_shape(tmp_path):
    from efem_np.segmentation import _instance_category

    p = random_parameters(SMALL, seed=0)
    kitchen = load_prior(save_weights(tmp_path / "kitchen.npz", p, SMALL, categories=["bowl", "can"], up_axis="z"))
    assert _instance_category(kitchen, "kitchen", "bowl-0000012") == "bowl"
    assert _instance_category(kitchen, "kitchen", "can-0000003") == "can"
    assert _instance_category(kitchen, "kitchen", "") == "kitchen"
    assert _instance_category(kitchen, "kitchen", "teapot-0000001") == "kitchen"
    only_bowl = ShapePrior(kitchen.weights, category="bowl")
    assert _instance_category(only_bowl, "bowl", "can-0000003") == "bowl"
