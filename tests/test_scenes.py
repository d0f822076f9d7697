"""The scene generator: contract, determinism, each setup's geometry, rendering and ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from efem_np.io import read_points, read_scene, write_scene
from efem_np.scenes import SETUPS, make_scene
from efem_np.scenes.generate import HELD_OUT_SEED, load_objects
from efem_np.scenes.layout import _drop, handle_hook, layout_scene
from efem_np.scenes.render import cast_views, oriented_normals, voxel_fuse

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
needs_shared = pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/data is absent (CI): real meshes and "
                                                               "dev scenes are not available")
SMALL = {"width": 240, "height": 180}  # a quarter of the pixels: fast, still hundreds of points per object


def _check_contract(scene):
    n = len(scene["points"])
    assert scene["points"].dtype == np.float32 and scene["points"].shape == (n, 3)
    assert scene["normals"].dtype == np.float32 and scene["normals"].shape == (n, 3)
    np.testing.assert_allclose(np.linalg.norm(scene["normals"], axis=1), 1.0, atol=1e-4)
    ins, sem = scene["instance"], scene["semantic"]
    assert ins.dtype == np.int32 and sem.dtype == np.int32
    k = int(ins.max()) + 1
    assert set(np.unique(ins)) == set(range(-1, k))  # every object is seen, indices contiguous
    assert np.all((ins >= 0) == (sem > 0))
    assert scene["object_poses"].shape == (k, 4, 4) and scene["object_scales"].shape == (k,)
    assert len(scene["object_names"]) == k
    for pose in scene["object_poses"]:
        np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-9)
        assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)
    return k


@pytest.mark.parametrize("setup", SETUPS)
def test_every_setup_makes_a_valid_scene(setup):
    scene = make_scene("mug", setup, 1, n_objects=4, **SMALL)
    k = _check_contract(scene)
    assert k >= 2 and scene["setup"] == setup and scene["category"] == "mug"
    assert all(name.startswith("mug/seed_") and int(name.split("_")[-1]) >= HELD_OUT_SEED
               for name in scene["object_names"])


def test_same_seed_same_scene_and_different_seed_different_scene():
    a = make_scene("mug", "pile", 7, n_objects=3, **SMALL)
    b = make_scene("mug", "pile", 7, n_objects=3, **SMALL)
    c = make_scene("mug", "pile", 8, n_objects=3, **SMALL)
    for key in ("points", "normals", "instance", "object_poses"):
        np.testing.assert_array_equal(a[key], b[key])
    assert len(a["points"]) != len(c["points"]) or not np.array_equal(a["points"], c["points"])


def test_chairs_stand_on_a_floor_with_coarser_voxels():
    scene = make_scene("chair", "z", 0, n_objects=3, **SMALL)
    _check_contract(scene)
    bg = scene["points"][scene["instance"] < 0]
    assert np.ptp(bg[:, 0]) > 1.0  # a floor, not a table top
    d = np.linalg.norm(scene["points"][1:200] - scene["points"][:199], axis=1)
    assert np.median(d) > 0.01  # 1.5 cm voxels
    with pytest.raises(ValueError, match="`setup` must be one of 'z', 'so3', 'pile', 'room' for chair"):
        make_scene("chair", "tree", 0)


def _chairs(n):
    from efem_np.scenes.generate import _recentre
    from efem_np.shapes import generate

    return [_recentre(generate("chair", HELD_OUT_SEED + i)) for i in range(n)]


def test_room_chairs_stand_inside_apart_and_never_under_a_table():
    for seed in range(3):
        objs = _chairs(5)
        lay = layout_scene(objs, [1.0] * 5, "room", np.random.default_rng(seed), support="floor")
        assert lay.cameras == "room" and lay.support == "floor"
        hx, hy = lay.room_half
        names = [n for n, _ in lay.background]
        assert {"floor", "wall_0", "wall_3", "cabinet", "table_0"} <= set(names)
        world = _world(objs, lay.placements)
        tops = [m for n, m in lay.background if n.startswith("table_") and "leg" not in n]
        furniture = [m for n, m in lay.background if n.startswith("table") or n == "cabinet"]
        for p, w in zip(lay.placements, world):
            np.testing.assert_allclose(p.rotation[:, 2], [0, 0, 1], atol=1e-12)
            assert w.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)
            assert np.all(np.abs(w.vertices[:, 0]) < hx) and np.all(np.abs(w.vertices[:, 1]) < hy)
            for top in tops:  # no chair vertex below a table top's footprint
                lo, hi = top.bounds
                rot = np.linalg.svd(top.vertices[:, :2] - top.vertices[:, :2].mean(0))[2]
                local = (w.vertices[:, :2] - top.vertices[:, :2].mean(0)) @ rot.T
                half = np.abs((top.vertices[:, :2] - top.vertices[:, :2].mean(0)) @ rot.T).max(0)
                assert not np.any(np.all(np.abs(local) < half, axis=1))
            assert min(_min_gap(w, f) for f in furniture) > 0.01
        gaps = [_min_gap(world[i], world[j]) for i in range(5) for j in range(i)]
        assert min(gaps) > 0.05


def test_a_room_is_scanned_with_walls_and_holes():
    scene = make_scene("chair", "room", 0, n_objects=3, **SMALL)
    k = _check_contract(scene)
    assert k >= 2 and scene["setup"] == "room"
    bg = scene["points"][scene["instance"] < 0]
    assert np.ptp(bg[:, 0]) > 3.5 and np.ptp(bg[:, 1]) > 3.0  # a room, not a patch of floor
    assert 1.9 < bg[:, 2].max() <= 2.2 + 0.05  # walls, cut at 2.2 m
    d = np.linalg.norm(scene["points"][1:200] - scene["points"][:199], axis=1)
    assert np.median(d) > 0.02  # 2.5 cm voxels
    again = make_scene("chair", "room", 0, n_objects=3, **SMALL)
    np.testing.assert_array_equal(scene["points"], again["points"])


def test_scan_holes_cut_balls_out_of_the_cloud():
    from efem_np.scenes.render import scan_holes

    pts = np.random.default_rng(0).uniform(-1, 1, size=(20000, 3))
    keep = scan_holes(pts, np.random.default_rng(1), n=(3, 3), radius=(0.2, 0.2))
    assert 0 < np.count_nonzero(~keep) < len(pts) // 4
    # the cut is a union of balls of radius 0.2 around cloud points: every cut point lies in such a
    # ball that was cut whole, and no kept point does
    from scipy.spatial import cKDTree

    balls = cKDTree(pts).query_ball_point(pts, 0.2)
    whole = [b for b in balls if not keep[b].any()]
    covered = np.zeros(len(pts), bool)
    for b in whole:
        covered[b] = True
    np.testing.assert_array_equal(covered, ~keep)


def test_kitchen_scenes_hold_several_categories():
    scene = make_scene("kitchen", "pile", 3, n_objects=6, **SMALL)
    assert scene["categories"] == ["bottle", "bowl", "can", "mug"]
    cats = {scene["object_categories"][i] for i in np.unique(scene["instance"][scene["instance"] >= 0])}
    for i in range(len(scene["object_categories"])):
        sem = np.unique(scene["semantic"][scene["instance"] == i])
        assert list(sem) == [scene["categories"].index(scene["object_categories"][i]) + 1]
    assert len(cats) >= 2


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="`category` must be one of"):
        make_scene("teapot", "z", 0)
    with pytest.raises(ValueError, match="`setup` must be one of"):
        make_scene("mug", "heap", 0)
    with pytest.raises(ValueError, match="needs category 'mug'"):
        make_scene("bowl", "tree", 0)
    with pytest.raises(ValueError, match="`seed` must be a non-negative int"):
        make_scene("mug", "z", -1)
    with pytest.raises(ValueError, match="`n_objects` must be an int from 1 to 30"):
        make_scene("mug", "z", 0, n_objects=0)
    for size in ((0.2, 0.1), (0, 0.1), "big", (0.1,)):
        with pytest.raises(ValueError, match="`size` must be"):
            make_scene("mug", "z", 0, size=size)


def test_size_sets_every_objects_longest_side_and_nothing_else():
    from efem_np.shapes import generate

    plain = make_scene("mug", "z", 3, n_objects=4, **SMALL)
    wide = make_scene("mug", "z", 3, n_objects=4, size=(0.17, 0.19), **SMALL)
    assert list(wide["object_names"]) == list(plain["object_names"])    # the same shapes, drawn as before
    for name, scale in zip(wide["object_names"], wide["object_scales"]):
        longest = scale * generate("mug", int(name.split("_")[-1])).extents.max()
        assert 0.17 - 1e-9 <= longest <= 0.19 + 1e-9
    assert not np.allclose(plain["object_scales"], wide["object_scales"])


# -- layouts -------------------------------------------------------------------------------------

def _objects(n, seed=0):
    from efem_np.shapes import generate

    return [generate("mug", HELD_OUT_SEED + seed + i) for i in range(n)]


def _world(objects, placements):
    return [trimesh.Trimesh(p.apply(m.vertices), m.faces, process=False) for m, p in zip(objects, placements)]


def _min_gap(a: trimesh.Trimesh, b: trimesh.Trimesh) -> float:
    from scipy.spatial import cKDTree

    pa = trimesh.sample.sample_surface(a, 3000, seed=0)[0] if hasattr(a, "faces") else a.vertices
    return float(cKDTree(trimesh.sample.sample_surface(b, 3000, seed=1)[0]).query(pa)[0].min())


def _inside_fraction(a: trimesh.Trimesh, b: trimesh.Trimesh) -> float:
    """Share of b's surface samples inside a (closed meshes)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(a.vertices, np.float32)), o3d.core.Tensor(a.faces.astype(np.uint32)))
    occ = scene.compute_occupancy(o3d.core.Tensor(trimesh.sample.sample_surface(b, 3000, seed=2)[0].astype(np.float32))).numpy()
    return float(occ.mean())


def test_z_objects_are_upright_on_the_table_and_apart():
    objs = _objects(5)
    lay = layout_scene(objs, [1.0] * 5, "z", np.random.default_rng(0))
    world = _world(objs, lay.placements)
    for p, w in zip(lay.placements, world):
        np.testing.assert_allclose(p.rotation[:, 2], [0, 0, 1], atol=1e-12)
        assert w.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    gaps = [_min_gap(world[i], world[j]) for i in range(5) for j in range(i)]
    assert min(gaps) > 0.005


def test_so3_objects_rest_on_the_table_in_random_orientations():
    objs = _objects(4)
    lay = layout_scene(objs, [1.0] * 4, "so3", np.random.default_rng(1))
    ups = np.array([p.rotation[:, 2] for p in lay.placements])
    assert np.abs(ups[:, 2]).min() < 0.95  # not all upright
    for w in _world(objs, lay.placements):
        assert w.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)


def test_pile_objects_touch_but_do_not_interpenetrate():
    objs = _objects(5, seed=10)
    placements = _drop(objs, [1.0] * 5, np.random.default_rng(2))
    world = _world(objs, placements)
    assert min(w.vertices[:, 2].min() for w in world) >= -1e-9
    touching = 0
    for i in range(5):
        others = [_min_gap(world[i], world[j]) for j in range(5) if j != i]
        touching += min(others) < 0.004
        for j in range(5):
            if i != j:
                assert _inside_fraction(world[i], world[j]) < 0.01
    assert touching >= 2


def test_tree_hangs_mugs_by_the_handle_above_the_table():
    objs = _objects(5, seed=20)
    lay = layout_scene(objs, [1.0] * 5, "tree", np.random.default_rng(3))
    world = _world(objs, lay.placements)
    assert all(w.vertices[:, 2].min() > 0.02 for w in world)  # hanging, none on the table
    centres = np.array([w.vertices.mean(axis=0) for w in world])
    assert np.ptp(centres[:, 2]) > 0.05  # spread over the tree's height
    assert {name.split("_")[0] for name, _ in lay.background} >= {"table", "tree"}


def test_handle_hook_finds_the_handle_of_a_generated_mug():
    # the generators put the handle along +x
    azimuth, hook, ok = handle_hook(_objects(1)[0])
    assert ok and abs(azimuth) < np.radians(10) and hook[0] > 0.02


def test_box_distractors_are_background():
    scene = make_scene("mug", "box", 2, n_objects=3, **SMALL)
    assert 2 <= len(scene["box_extents"]) <= 4
    pts, ins = scene["points"], scene["instance"]
    for pose, ext in zip(scene["box_poses"], scene["box_extents"]):
        local = (pts - pose[:3, 3]) @ pose[:3, :3]
        on_box = np.all(np.abs(local) <= ext / 2 + 0.002, axis=1) & (pts[:, 2] > 0.01)
        assert on_box.sum() > 50 and np.all(ins[on_box] == -1)


def test_shelf_is_seen_from_the_front_only():
    scene = make_scene("mug", "shelf", 0, n_objects=4, **SMALL)
    assert np.all(scene["cameras"][:, 1] < scene["points"][:, 1].min())


# -- rendering -----------------------------------------------------------------------------------

def test_ray_hits_give_exact_points_and_labels():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.1)
    box = trimesh.creation.box(extents=[2.0, 2.0, 0.02])
    box.apply_translation([0, 0, -0.11])
    eyes = np.array([[0.5, 0.0, 0.3]])
    pts, lab, cam = cast_views([sphere, box], [0, -1], eyes, np.zeros((1, 3)), width=64, height=48)
    r = np.linalg.norm(pts[lab == 0], axis=1)
    assert (lab == 0).sum() > 100 and np.abs(r - 0.1).max() < 2e-4
    assert np.all(pts[lab == -1][:, 2] > -0.1 - 1e-4)
    assert np.all(cam == 0)


def test_depth_noise_has_the_requested_spread():
    plane = trimesh.creation.box(extents=[4.0, 4.0, 0.02])
    plane.apply_translation([0, 0, -0.01])
    pts, _, _ = cast_views([plane], [-1], np.array([[0.0, 0.0, 1.0]]) + [1e-3, 0, 0], np.zeros((1, 3)),
                           width=80, height=60, noise=0.002, seed=0)
    assert np.std(pts[:, 2]) == pytest.approx(0.002, rel=0.1)


def test_voxel_fuse_takes_the_majority_label_and_camera():
    pts = np.array([[0.001, 0.001, 0.001], [0.002, 0.002, 0.002], [0.0025, 0.001, 0.001], [0.05, 0.05, 0.05]])
    out, lab, cam = voxel_fuse(pts, [3, 5, 5, -1], [0, 1, 1, 2], 0.003)
    order = np.argsort(out[:, 0])
    np.testing.assert_allclose(out[order][0], pts[:3].mean(axis=0))
    assert list(lab[order]) == [5, -1] and list(cam[order]) == [1, 2]


def test_normals_face_the_camera_that_saw_them():
    scene = make_scene("mug", "z", 4, n_objects=2, **SMALL)
    eyes = scene["cameras"]
    to_cam = eyes[:, None, :] - scene["points"][None]
    # each normal faces at least one camera (the one that saw its voxel)
    assert np.all((np.einsum("vij,ij->vi", to_cam, scene["normals"]) > 0).any(axis=0))
    n = oriented_normals(np.c_[np.random.default_rng(0).uniform(-1, 1, (500, 2)), np.zeros(500)],
                         np.tile([0.0, 0.0, -1.0], (500, 1)), radius=0.3)
    np.testing.assert_allclose(n, np.tile([0, 0, -1.0], (500, 1)), atol=1e-6)


# -- files ---------------------------------------------------------------------------------------

def test_scene_file_round_trip_and_preview(tmp_path):
    pytest.importorskip("matplotlib")
    from efem_np.scenes import save_preview

    scene = make_scene("mug", "z", 5, n_objects=2, **SMALL)
    write_scene(tmp_path / "s.npz", scene)
    back = read_scene(tmp_path / "s.npz")
    for key in ("points", "normals", "instance", "semantic", "object_poses", "cameras"):
        np.testing.assert_array_equal(back[key], scene[key])
    assert (back["category"], back["setup"], back["seed"]) == ("mug", "z", 5)
    pts, nrm = read_points(tmp_path / "s.npz")
    np.testing.assert_array_equal(pts, scene["points"])
    save_preview(back, tmp_path / "s.png")
    assert (tmp_path / "s.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_write_scene_refuses_broken_scenes(tmp_path):
    pts = np.zeros((10, 3), np.float32)
    with pytest.raises(ValueError, match="no `instance`"):
        write_scene(tmp_path / "a.npz", points=pts, semantic=np.zeros(10, int), category="mug")
    with pytest.raises(ValueError, match=r"`instance` must be \(10,\) integers"):
        write_scene(tmp_path / "a.npz", points=pts, instance=np.zeros(9, int), semantic=np.zeros(10, int),
                    category="mug")
    with pytest.raises(ValueError, match="needs a `category`"):
        write_scene(tmp_path / "a.npz", points=pts, instance=np.zeros(10, int), semantic=np.zeros(10, int))
    assert not (tmp_path / "a.npz").exists()
    with pytest.raises(FileNotFoundError, match="does not exist"):
        read_scene(tmp_path / "missing.npz")


def test_read_points_formats(tmp_path):
    import open3d as o3d

    a = np.random.default_rng(0).normal(size=(50, 6)).astype(np.float32)
    np.save(tmp_path / "p.npy", a)
    pts, nrm = read_points(tmp_path / "p.npy")
    np.testing.assert_array_equal(pts, a[:, :3])
    np.testing.assert_array_equal(nrm, a[:, 3:])
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(a[:, :3].astype(np.float64)))
    o3d.io.write_point_cloud(str(tmp_path / "p.ply"), pcd)
    pts, nrm = read_points(tmp_path / "p.ply")
    np.testing.assert_allclose(pts, a[:, :3], atol=1e-6)
    assert nrm is None
    np.save(tmp_path / "bad.npy", np.zeros((5, 4)))
    with pytest.raises(ValueError, match=r"must hold an \(N, 3\) or \(N, 6\)"):
        read_points(tmp_path / "bad.npy")
    (tmp_path / "p.txt").write_text("1 2 3")
    with pytest.raises(ValueError, match="unsupported extension '.txt'"):
        read_points(tmp_path / "p.txt")


# -- real meshes and the dev scenes (../shared) ----------------------------------------------------

@needs_shared
def test_scene_from_real_mug_meshes():
    pool = load_objects(SHARED / "meshes" / "mug", "mug")
    assert len(pool) == 6
    scene = make_scene("mug", "tree", 0, pool, n_objects=4, **SMALL)
    _check_contract(scene)
    names = {n for n, _, _ in pool}
    assert set(scene["object_names"]) <= names


@needs_shared
def test_dev_scenes_follow_the_contract():
    for path in sorted((SHARED / "scenes").glob("*/*.npz")):
        scene = read_scene(path)
        assert len(scene["points"]) == len(scene["instance"]) and scene["categories"]


def test_tree_draws_again_for_a_generated_mug_without_a_handle():
    # scene seed 8 of mug/tree draws mug/seed_3191964, which has no handle; that used to fail the scene
    from efem_np.scenes.layout import handle_hook
    from efem_np.shapes import generate

    scene = make_scene("mug", "tree", 8, **SMALL)
    seeds = [int(str(name).rsplit("_", 1)[1]) for name in scene["object_names"]]
    assert 3191964 not in seeds and all(handle_hook(generate("mug", s))[2] for s in seeds)
