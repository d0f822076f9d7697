"""Accuracy with the shipped mug prior: an easy scene of 3 upright mugs is fully found (AP50 = 1).

The scene is built here, self-contained: three generated mugs (`efem_np.shapes.generate`, seeds
not used for training) stand on a table plane, and four virtual depth cameras above the table
corners ray-cast the visible points (Open3D RaycastingScene), with normals from the hit faces
turned towards the camera. Skips when ``weights/mug.npz`` is not shipped.
"""

import numpy as np
import pytest

import efem_np
from efem_np._resources import shipped_weights_dir

MUG = shipped_weights_dir() / "mug.npz"
pytestmark = pytest.mark.skipif(not MUG.exists(), reason="no trained mug prior: weights/mug.npz is not shipped yet")

SPACING = 0.003


def render_mug_scene(seed=0):
    """Points (N, 3), normals (N, 3) and instance ids (N,) of 3 upright mugs on a 0.6 m table."""
    import open3d as o3d
    import trimesh

    from efem_np.shapes import generate

    rng = np.random.default_rng(seed)
    positions = [(-0.12, -0.08), (0.13, -0.05), (0.0, 0.14)]
    meshes = []
    for k, (x, y) in enumerate(positions):
        m = generate("mug", seed=3_000_000 + seed * 10 + k)
        m = m.copy()
        m.apply_transform(trimesh.transformations.rotation_matrix(rng.uniform(0, 2 * np.pi), [0, 0, 1]))
        m.apply_translation([x, y, -m.bounds[0, 2]])
        meshes.append(m)
    table = trimesh.creation.box((0.6, 0.6, 0.02))
    table.apply_translation([0, 0, -0.01])
    ray_scene = o3d.t.geometry.RaycastingScene()
    for mesh in meshes + [table]:
        ray_scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                                o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    points, normals, owner = [], [], []
    for cx, cy in [(0.5, 0.5), (-0.5, 0.5), (0.5, -0.5), (-0.5, -0.5)]:
        eye = np.array([cx, cy, 0.5])
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            fov_deg=60, center=[0, 0, 0.03], eye=eye, up=[0, 0, 1], width_px=320, height_px=240)
        hit = ray_scene.cast_rays(rays)
        t = hit["t_hit"].numpy().ravel()
        ok = np.isfinite(t)
        r = rays.numpy().reshape(-1, 6)[ok]
        p = r[:, :3] + t[ok, None] * r[:, 3:]
        n = hit["primitive_normals"].numpy().reshape(-1, 3)[ok]
        n *= np.where((n * r[:, 3:]).sum(axis=1) > 0, -1.0, 1.0)[:, None]
        points.append(p), normals.append(n), owner.append(hit["geometry_ids"].numpy().ravel()[ok].astype(int))
    points, normals, owner = np.concatenate(points), np.concatenate(normals), np.concatenate(owner)
    # Fuse the views on a voxel grid, one point per voxel, as the development scenes do.
    _, keep = np.unique(np.floor(points / SPACING).astype(np.int64), axis=0, return_index=True)
    points, normals, owner = points[keep], normals[keep], owner[keep]
    instance = np.where(owner < len(meshes), owner, -1)
    return points.astype(np.float32), normals.astype(np.float32), instance.astype(np.int32)


def test_three_upright_mugs_are_found():
    from test_segment import ap50

    points, normals, instance = render_mug_scene()
    assert 10_000 < len(points) < 120_000 and set(np.unique(instance)) == {-1, 0, 1, 2}
    seg = efem_np.segment(points, normals, priors=("mug",), seed=0)
    assert ap50(instance, seg.masks, seg.scores) == 1.0, seg
    assert set(seg.categories) == {"mug"}
    # no duplicates: no two instances share more than half of the smaller one's points
    sizes = seg.masks.sum(axis=1)
    for i in range(len(seg)):
        for j in range(i + 1, len(seg)):
            assert np.count_nonzero(seg.masks[i] & seg.masks[j]) <= 0.5 * min(sizes[i], sizes[j]), (i, j)
