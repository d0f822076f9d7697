"""Accuracy with the shipped mug prior: an easy scene of 3 upright mugs is fully found (AP50 = 1).

The scene is built here, self-contained: three generated mugs (`efem_np.shapes.generate`, seeds
not used for training) stand on a table plane, and four virtual depth cameras above the table
corners ray-cast the visible points (`efem_np.geometry.depth_view`), with normals from the hit faces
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
    import trimesh

    from efem_np.geometry import depth_view, raycasting_scene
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
    ray_scene, _ = raycasting_scene(meshes + [table])
    points, normals, owner = [], [], []
    for cx, cy in [(0.5, 0.5), (-0.5, 0.5), (0.5, -0.5), (-0.5, -0.5)]:
        view = depth_view(ray_scene, (cx, cy, 0.5), (0, 0, 0.03), width=320, height=240, fov_deg=60,
                          dtype=np.float32)
        n = view.normals
        n *= np.where((n * view.rays[:, 3:]).sum(axis=1) > 0, -1.0, 1.0)[:, None]
        points.append(view.points), normals.append(n), owner.append(view.geometry_ids)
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
