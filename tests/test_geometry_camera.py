"""The depth camera (`efem_np.geometry.camera`): camera placement around an object and its views."""

import numpy as np

from mesh_helpers import sphere

from efem_np.geometry import MeshSDF, camera_positions, render_depth_views


def test_camera_positions_spread_and_distances():
    eyes = camera_positions(12, seed=0)
    dist = np.linalg.norm(eyes, axis=1)
    assert ((dist >= 1.6) & (dist <= 2.4)).all()
    elev = np.degrees(np.arcsin(eyes[:, 2] / dist))
    assert ((elev >= -30) & (elev <= 75)).all()
    assert (elev < 0).sum() in (4, 5) and (elev > 45).sum() >= 2  # a third below the horizon, some from high
    az = np.arctan2(eyes[:, 1], eyes[:, 0])
    assert np.ptp(np.sort(np.mod(az, 2 * np.pi))) > np.pi  # all around, not bunched


def test_depth_views_on_surface_and_facing_camera():
    r = 0.5  # unit-box object
    m = sphere(r)
    sdf = MeshSDF(m)
    views, eyes = render_depth_views(sdf, 12, seed=np.random.default_rng(6), return_eyes=True)
    assert len(views) == 12
    for pts, eye in zip(views, eyes):
        assert pts.dtype == np.float32 and pts.ndim == 2 and pts.shape[1] == 3
        assert 300 <= len(pts) <= 10_000
        assert sdf.unsigned_distance(pts).max() < 1e-4
        # every seen point lies on a facet that faces the camera (grazing ones included)
        import open3d as o3d

        tri = sdf.scene.compute_closest_points(o3d.core.Tensor(pts))["primitive_ids"].numpy()
        facing = np.einsum("ij,ij->i", m.face_normals[tri], eye - pts)
        assert (facing > 0).all()
        # and only the near half: no point is farther from the camera than the sphere's centre
        assert (np.linalg.norm(pts - eye, axis=1) < np.linalg.norm(eye)).all()


def test_depth_view_names_the_mesh_hit_and_its_normal():
    import trimesh

    from efem_np.geometry import depth_view, raycasting_scene

    ball = sphere(0.2)
    floor = trimesh.creation.box((2.0, 2.0, 0.02))
    floor.apply_translation([0, 0, -0.21])
    scene, ids = raycasting_scene([ball, floor])
    eye, target = (1.0, -1.0, 0.8), (0.0, 0.0, 0.0)
    view = depth_view(scene, eye, target, width=64, height=48, fov_deg=60)
    assert view.points.dtype == np.float64 and view.rays.shape == (len(view.points), 6)
    assert set(np.unique(view.geometry_ids)) == set(ids)
    on_ball = view.geometry_ids == ids[0]
    np.testing.assert_allclose(np.linalg.norm(view.points[on_ball], axis=1), 0.2, atol=2e-3)
    np.testing.assert_allclose(view.points[~on_ball][:, 2], -0.2, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(view.normals, axis=1), 1.0, atol=1e-5)
    assert (np.einsum("ij,ij->i", view.normals, view.rays[:, 3:]) < 0).all()  # both face the camera
    single = depth_view(scene, eye, target, width=64, height=48, fov_deg=60, dtype=np.float32)
    assert single.points.dtype == np.float32
    np.testing.assert_allclose(single.points, view.points, atol=1e-6)
