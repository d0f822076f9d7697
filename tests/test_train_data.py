"""Mesh reading and normalisation, the robust signed distance, training samples, depth views and the cache.

efem_np.meshio and efem_np.train.data (neither needs torch). The last tests use the development
meshes in ../shared/data/meshes and skip when that folder is absent.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from efem_np.meshio import (MeshReadError, MeshSDF, check_mesh, clean_mesh, find_meshes, load_mesh_folder,
                            normalize_mesh, read_mesh, robust_signed_distance, up_axis_rotation, winding_number)
from efem_np.train.data import (ShapeCache, build_cache, camera_positions, render_depth_views, sample_sdf,
                                shape_rng)

REAL_MESHES = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes"
ARRAY_KEYS = ("uniform", "near", "surface", "views", "view_offsets", "view_eyes", "normalize_transform")


def _sphere(radius=0.4, subdivisions=4):
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)


def _sphere_with_hole(radius=0.4, n_remove=6):
    """An icosphere missing the faces nearest its north pole: a small hole, not watertight."""
    m = _sphere(radius)
    order = np.argsort(-m.triangles_center[:, 2])
    keep = np.ones(len(m.faces), bool)
    keep[order[:n_remove]] = False
    out = trimesh.Trimesh(m.vertices, m.faces[keep], process=False)
    assert not out.is_watertight
    return out


def _box_sdf(p, half):
    q = np.abs(p) - half
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


# ------------------------------------------------------------------------------------------------
# signed distance


def test_sphere_signed_distance_matches_analytic_within_discretisation():
    r = 0.4
    m = _sphere(r)
    # the flat facets lie inside the sphere by at most r minus the smallest centre-to-face distance
    normals = m.face_normals
    plane_dist = np.abs(np.einsum("ij,ij->i", normals, m.triangles[:, 0]))
    disc = r - plane_dist.min()
    pts = np.random.default_rng(0).uniform(-0.55, 0.55, (20_000, 3))
    exact = np.linalg.norm(pts, axis=1) - r
    for method in ("auto", "winding", "vote", "parity"):
        sdf = robust_signed_distance(m, pts, method=method)
        assert sdf.dtype == np.float32 and sdf.shape == (len(pts),)
        assert np.abs(sdf - exact).max() <= disc + 1e-5, method
        clear = np.abs(exact) > 2 * disc
        assert np.array_equal(sdf[clear] < 0, exact[clear] < 0), method


def test_box_signed_distance_is_exact():
    extents = np.array([0.6, 0.4, 0.2])
    m = trimesh.creation.box(extents=extents)
    pts = np.random.default_rng(1).uniform(-0.55, 0.55, (20_000, 3))
    ref = _box_sdf(pts, extents / 2)
    for method in ("auto", "winding"):
        sdf = robust_signed_distance(m, pts, method=method)
        np.testing.assert_allclose(sdf, ref, atol=2e-6)
        inside = np.all(np.abs(pts) < extents / 2 - 1e-4, axis=1)
        outside = np.any(np.abs(pts) > extents / 2 + 1e-4, axis=1)
        assert (sdf[inside] < 0).all() and (sdf[outside] > 0).all()


def test_mesh_with_hole_gets_correct_signs():
    r = 0.4
    m = _sphere_with_hole(r)
    sdf = MeshSDF(m)
    assert sdf.auto_method() == "winding"
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.55, 0.55, (30_000, 3))
    rad = np.linalg.norm(pts, axis=1)
    well_in, well_out = rad < 0.8 * r, rad > 1.2 * r
    for method in ("auto", "winding", "vote"):
        s = sdf.signed_distance(pts, method=method)
        assert (s[well_in] < 0).all(), method
        assert (s[well_out] > 0).all(), method
    # the winding number dips near the hole but stays far from the 1/2 threshold inside
    w = sdf.winding_number(pts[well_in])
    assert w.min() > 0.8
    # a bigger hole (60 faces): still right, where Open3D's compute_occupancy (any nsamples) is not
    big = MeshSDF(_sphere_with_hole(r, 60))
    s = big.signed_distance(pts)
    assert (s[well_in] < 0).all() and (s[well_out] > 0).all()


def test_overlapping_closed_parts_are_inside_where_parity_fails():
    """A union of two overlapping closed boxes (a procedural shape): ray parity calls the overlap outside."""
    a = trimesh.creation.box(extents=[0.6, 0.2, 0.2])
    b = trimesh.creation.box(extents=[0.3, 0.3, 0.6])  # no coplanar faces
    m = trimesh.util.concatenate([a, b])
    sdf = MeshSDF(m)
    assert sdf.watertight and not sdf.single_body and sdf.auto_method() == "winding"
    overlap = np.random.default_rng(3).uniform(-0.09, 0.09, (500, 3))
    assert (sdf.signed_distance(overlap) < 0).all()
    assert not sdf.inside(overlap, method="parity").any()  # what plain parity would have given


def test_fast_winding_number_matches_exact_sum():
    m = _sphere_with_hole()
    pts = np.random.default_rng(4).uniform(-0.55, 0.55, (3000, 3))
    fast = winding_number(m, pts)
    exact = winding_number(m, pts, beta=np.inf)
    err = np.abs(fast - exact)
    assert err.max() < 0.1 and err.mean() < 0.01  # the sign threshold is 0.5
    inverted = trimesh.Trimesh(m.vertices, m.faces[:, ::-1], process=False)
    np.testing.assert_allclose(winding_number(inverted, pts, beta=np.inf), -exact, atol=1e-9)


def test_signed_distance_errors_name_the_argument():
    with pytest.raises(ValueError, match="`points`"):
        robust_signed_distance(_sphere(), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="`method`"):
        robust_signed_distance(_sphere(), np.zeros((4, 3)), method="magic")
    with pytest.raises(TypeError, match="`mesh`"):
        robust_signed_distance(np.zeros((3, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="`mesh`"):
        MeshSDF(trimesh.Trimesh())


# ------------------------------------------------------------------------------------------------
# check_mesh


def test_check_mesh_verdicts():
    good = check_mesh(_sphere())
    assert good["usable"] and good["reason"] == "ok" and good["watertight"] and good["sign_method"] == "parity"
    assert good["volume"] > 0 and good["ambiguous_fraction"] == 0
    json.dumps(good)  # stored in the cache's meta
    holed = check_mesh(_sphere_with_hole())
    assert holed["usable"] and not holed["watertight"] and holed["sign_method"] == "winding"
    empty = check_mesh(trimesh.Trimesh())
    assert not empty["usable"] and empty["reason"] == "no triangles"
    plane = check_mesh(trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]]))
    assert not plane["usable"] and plane["reason"].startswith("flat")
    # an open, single-sided bowl (the lower half of a sphere): no well-defined inside
    s = _sphere()
    lower = s.faces[s.triangles_center[:, 2] < 0]
    cap = check_mesh(trimesh.Trimesh(s.vertices, lower, process=False))
    assert not cap["usable"] and cap["reason"].startswith("ill-defined inside")


# ------------------------------------------------------------------------------------------------
# reading and normalising


def test_normalize_mesh_unit_box_and_transform():
    m = trimesh.creation.box(extents=[2.0, 3.0, 5.0])
    m.apply_translation([10.0, -4.0, 7.0])
    out, T = normalize_mesh(m)
    lo, hi = out.bounds
    np.testing.assert_allclose(hi - lo, [0.4, 0.6, 1.0], atol=1e-12)
    np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-12)
    homog = np.c_[m.vertices, np.ones(len(m.vertices))]
    np.testing.assert_allclose((homog @ T.T)[:, :3], out.vertices, atol=1e-12)
    assert np.array_equal(m.bounds[0], [9.0, -5.5, 4.5])  # input untouched


def test_normalize_mesh_y_up_to_z_up():
    # a cone along +Y (tip at y = 2): after conversion its tip is at the top, +Z
    cone = trimesh.creation.cone(radius=0.5, height=2.0)  # along +Z in trimesh
    y_up = cone.copy()
    y_up.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))  # +Z -> +Y
    assert np.argmax(y_up.extents) == 1
    out, T = normalize_mesh(y_up, up_axis_in="y")
    assert np.argmax(out.extents) == 2 and np.isclose(out.extents.max(), 1.0)
    tip = out.vertices[np.argmax(y_up.vertices[:, 1])]
    assert np.isclose(tip[2], 0.5)
    np.testing.assert_allclose(up_axis_rotation("y") @ [0, 1, 0], [0, 0, 1])
    for axis in ("x", "-x", "-y", "-z"):
        v = {"x": [1, 0, 0], "-x": [-1, 0, 0], "-y": [0, -1, 0], "-z": [0, 0, -1]}[axis]
        R = up_axis_rotation(axis)
        np.testing.assert_allclose(R @ v, [0, 0, 1], atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1)
    with pytest.raises(ValueError, match="`up_axis_in`"):
        normalize_mesh(cone, up_axis_in="w")


def test_read_mesh_formats_scenes_and_errors(tmp_path):
    box = trimesh.creation.box()
    for ext in ("obj", "ply", "stl", "off", "glb"):
        box.export(tmp_path / f"b.{ext}")
        m = read_mesh(tmp_path / f"b.{ext}")
        assert len(m.faces) == 12 and m.is_watertight, ext  # STL's unshared vertices are merged again
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(), transform=trimesh.transformations.translation_matrix([5, 0, 0]))
    scene.add_geometry(trimesh.creation.icosphere())
    scene.export(tmp_path / "scene.glb")
    flat = read_mesh(tmp_path / "scene.glb")
    assert np.isclose(flat.bounds[1, 0], 5.5) and len(flat.faces) == 12 + 1280
    with pytest.raises(FileNotFoundError, match="missing.obj"):
        read_mesh(tmp_path / "missing.obj")
    (tmp_path / "x.fbx").write_text("")
    with pytest.raises(MeshReadError, match="x.fbx.*unsupported"):
        read_mesh(tmp_path / "x.fbx")
    trimesh.PointCloud(np.random.default_rng(0).random((10, 3))).export(tmp_path / "cloud.ply")
    with pytest.raises(MeshReadError, match="cloud.ply.*no triangles"):
        read_mesh(tmp_path / "cloud.ply")
    (tmp_path / "broken.ply").write_bytes(b"not a ply")
    with pytest.raises(MeshReadError, match="broken.ply"):
        read_mesh(tmp_path / "broken.ply")


def test_clean_mesh_removes_duplicate_and_degenerate_faces():
    box = trimesh.creation.box()
    f = np.concatenate([box.faces, box.faces[:2, ::-1], [[0, 0, 1]]])  # a double-sided pair, a degenerate
    dirty = trimesh.Trimesh(box.vertices, f, process=False)
    clean = clean_mesh(dirty)
    assert len(clean.faces) == 12 and clean.is_watertight


def test_find_meshes_names_and_shapenet_layout(tmp_path):
    box = trimesh.creation.box()
    (tmp_path / "03797390" / "abc123" / "models").mkdir(parents=True)
    box.export(tmp_path / "03797390" / "abc123" / "models" / "model_normalized.obj")
    (tmp_path / "mug").mkdir()
    box.export(tmp_path / "mug" / "cup.ply")
    box.export(tmp_path / "mug" / "cup.stl")
    box.export(tmp_path / "single.off")
    (tmp_path / "notes.txt").write_text("not a mesh")
    (tmp_path / ".hidden").mkdir()
    box.export(tmp_path / ".hidden" / "h.ply")
    names = [n for n, _ in find_meshes(tmp_path)]
    assert names == ["03797390/abc123", "mug/cup.ply", "mug/cup.stl", "single"]
    with pytest.raises(FileNotFoundError, match="`root`"):
        find_meshes(tmp_path / "nope")


def test_load_mesh_folder_reports_skipped(tmp_path):
    _sphere().export(tmp_path / "ball.ply")
    trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 1, 2]]).export(tmp_path / "plane.ply")
    (tmp_path / "broken.obj").write_text("garbage\n")
    meshes, skipped = load_mesh_folder(tmp_path)
    assert [n for n, _ in meshes] == ["ball"]
    assert np.isclose(meshes[0][1].extents.max(), 1.0)
    reasons = dict(skipped)
    assert set(reasons) == {"plane", "broken"}
    assert reasons["plane"].startswith("flat") and "broken.obj" in reasons["broken"]


# ------------------------------------------------------------------------------------------------
# samples and depth views


def test_sample_sdf_shapes_and_values():
    m = _sphere(0.45)
    uni, near, surf = sample_sdf(m, np.random.default_rng(5), n_uniform=5000, n_near=4000, n_surface=1000)
    assert uni.shape == (5000, 4) and near.shape == (4000, 4) and surf.shape == (1000, 3)
    assert uni.dtype == near.dtype == surf.dtype == np.float32
    assert np.abs(uni[:, :3]).max() <= 0.55
    for a in (uni, near):
        assert np.abs(a[:, 3] - (np.linalg.norm(a[:, :3], axis=1) - 0.45)).max() < 5e-3
    # the near set is a mix of the two noise levels: its distances are mostly within a few 0.02
    assert np.median(np.abs(near[:, 3])) < 0.01 and np.abs(near[:, 3]).max() < 0.15
    assert np.abs(np.linalg.norm(surf, axis=1) - 0.45).max() < 5e-3
    again = sample_sdf(m, np.random.default_rng(5), n_uniform=5000, n_near=4000, n_surface=1000)
    assert all(np.array_equal(x, y) for x, y in zip((uni, near, surf), again))
    with pytest.raises(ValueError, match="`near_std`"):
        sample_sdf(m, 0, near_std=(0.01, -1))


def test_camera_positions_spread_and_distances():
    eyes = camera_positions(12, rng=0)
    dist = np.linalg.norm(eyes, axis=1)
    assert ((dist >= 1.6) & (dist <= 2.4)).all()
    elev = np.degrees(np.arcsin(eyes[:, 2] / dist))
    assert ((elev >= -30) & (elev <= 75)).all()
    assert (elev < 0).sum() in (4, 5) and (elev > 45).sum() >= 2  # a third below the horizon, some from high
    az = np.arctan2(eyes[:, 1], eyes[:, 0])
    assert np.ptp(np.sort(np.mod(az, 2 * np.pi))) > np.pi  # all around, not bunched


def test_depth_views_on_surface_and_facing_camera():
    r = 0.5  # unit-box object
    m = _sphere(r)
    sdf = MeshSDF(m)
    views, eyes = render_depth_views(sdf, 12, rng=np.random.default_rng(6), return_eyes=True)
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


# ------------------------------------------------------------------------------------------------
# cache

SMALL = dict(n_uniform=3000, n_near=3000, n_surface=500, n_views=4, width=64, height=48)


def _meshes():
    box = trimesh.creation.box(extents=[1.0, 0.6, 0.4])
    box.apply_translation([3.0, 1.0, 0.0])  # normalised by the cache
    return [("ball", _sphere(0.3, 3)), ("group/box", box),
            ("empty", trimesh.Trimesh()),
            ("plane", trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]]))]


def test_cache_round_trip_resume_and_skipped(tmp_path):
    out = tmp_path / "cache"
    man = build_cache(_meshes(), out, seed=3, progress=False, **SMALL)
    assert man["built"] == 2 and man["cached"] == 0
    assert sorted(man["shapes"]) == ["ball", "group/box"]
    reasons = {s["name"]: s["reason"] for s in man["skipped"]}
    assert set(reasons) == {"empty", "plane"}
    assert reasons["empty"] == "no triangles" and reasons["plane"].startswith("flat")
    on_disk = json.loads((out / "manifest.json").read_text())
    assert on_disk["shapes"].keys() == man["shapes"].keys() and on_disk["skipped"] == man["skipped"]

    cache = ShapeCache(out)
    assert len(cache) == 2 and cache.names == ["ball", "group/box"] and "ball" in cache
    assert dict(cache.skipped) == reasons
    box = cache["group/box"]
    assert set(ARRAY_KEYS) <= set(box) and box["meta"]["name"] == "group/box"
    assert box["uniform"].shape == (3000, 4) and box["uniform"].dtype == np.float32
    assert box["near"].shape == (3000, 4) and box["surface"].shape == (500, 3)
    assert box["view_offsets"].shape == (5,) and box["view_offsets"].dtype == np.int64
    assert box["views"].shape == (box["view_offsets"][-1], 3) and box["views"].dtype == np.float32
    # canonical frame: the box (1 x 0.6 x 0.4, off-centre) became 1 x 0.6 x 0.4 centred at 0
    np.testing.assert_allclose(np.abs(box["surface"]).max(axis=0), [0.5, 0.3, 0.2], atol=1e-6)
    np.testing.assert_allclose(box["uniform"][:, 3], _box_sdf(box["uniform"][:, :3].astype(np.float64),
                                                              np.array([0.5, 0.3, 0.2])), atol=1e-5)
    np.testing.assert_allclose(box["normalize_transform"][:3, 3], [-3.0, -1.0, 0.0])
    views = cache.views(1)
    assert len(views) == 4 and all(len(v) > 50 for v in views)
    assert cache.meta(0)["check"]["usable"] and cache.meta(0)["sign_method"] == "parity"
    assert set(cache.load("ball", ["near"])) == {"near"}
    with pytest.raises(KeyError, match="nope"):
        cache["nope"]
    with pytest.raises(IndexError):
        cache[2]

    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "shapes").iterdir()}
    again = build_cache(_meshes(), out, seed=3, progress=False, **SMALL)
    assert again["built"] == 0 and again["cached"] == 2 and again["shapes"].keys() == man["shapes"].keys()
    assert {p.name: p.stat().st_mtime_ns for p in (out / "shapes").iterdir()} == stamps
    assert not [p for p in (out / "shapes").iterdir() if ".tmp" in p.name]

    with pytest.raises(ValueError, match="other settings.*n_uniform"):
        build_cache(_meshes(), out, seed=3, progress=False, **{**SMALL, "n_uniform": 100})
    assert json.loads((out / "manifest.json").read_text())["settings"]["n_uniform"] == 3000  # untouched

    # a changed mesh under the same name is rebuilt, the other one is kept
    meshes = _meshes()
    meshes[0] = ("ball", _sphere(0.35, 3))
    third = build_cache(meshes, out, seed=3, progress=False, **SMALL)
    assert third["built"] == 1 and third["cached"] == 1

    # other settings with overwrite: rebuilt, and the files of shapes no longer listed are removed
    fourth = build_cache(meshes[:1], out, seed=4, progress=False, overwrite=True, **SMALL)
    assert fourth["built"] == 1 and list(fourth["shapes"]) == ["ball"]
    assert [p.name for p in (out / "shapes").iterdir()] == [Path(fourth["shapes"]["ball"]["file"]).name]
    assert len(ShapeCache(out)) == 1


def test_cache_is_deterministic_and_order_independent(tmp_path):
    a = build_cache(_meshes(), tmp_path / "a", seed=11, progress=False, **SMALL)
    b = build_cache(_meshes()[::-1], tmp_path / "b", seed=11, progress=False, **SMALL)
    c = build_cache(_meshes()[:1], tmp_path / "c", seed=12, progress=False, **SMALL)
    ca, cb, cc = ShapeCache(tmp_path / "a"), ShapeCache(tmp_path / "b"), ShapeCache(tmp_path / "c")
    assert a["shapes"].keys() == b["shapes"].keys()
    for name in ca.names:
        x, y = ca[name], cb[name]
        for k in ARRAY_KEYS:
            assert np.array_equal(x[k], y[k]), (name, k)
    assert not np.array_equal(ca["ball"]["uniform"], cc["ball"]["uniform"])
    r1, r2 = shape_rng(11, "ball").random(3), shape_rng(11, "ball").random(3)
    assert np.array_equal(r1, r2) and not np.array_equal(r1, shape_rng(11, "balls").random(3))


@pytest.mark.slow  # ~5 s: two spawned worker processes import Open3D and load the Numba cache
def test_cache_from_paths_with_two_workers_matches_one(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    _sphere(0.3, 3).export(src / "ball.ply")
    trimesh.creation.box(extents=[0.5, 0.2, 0.3]).export(src / "box.obj")
    (src / "broken.obj").write_text("garbage\n")
    items = find_meshes(src)
    one = build_cache(items, tmp_path / "one", seed=5, progress=False, **SMALL)
    two = build_cache(items, tmp_path / "two", seed=5, workers=2, progress=False, **SMALL)
    assert one["shapes"].keys() == two["shapes"].keys() == {"ball", "box"}
    assert [s["name"] for s in two["skipped"]] == ["broken"] and "broken.obj" in two["skipped"][0]["reason"]
    c1, c2 = ShapeCache(tmp_path / "one"), ShapeCache(tmp_path / "two")
    for name in c1.names:
        for k in ARRAY_KEYS:
            assert np.array_equal(c1[name][k], c2[name][k]), (name, k)
    assert c1.meta("ball")["source"].endswith("ball.ply")


def test_data_modules_do_not_import_torch():
    """The cache is built before any training, on machines without the `train` extra."""
    script = ("import sys; import efem_np.meshio, efem_np.train.data; "
              "assert not any(m == 'torch' or m.startswith('torch.') for m in sys.modules); print('ok')")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_cache_argument_errors(tmp_path):
    with pytest.raises(ValueError, match="`seed`"):
        build_cache([], tmp_path, seed=-1, progress=False)
    with pytest.raises(ValueError, match="appears twice"):
        build_cache([("a", _sphere()), ("a", _sphere())], tmp_path / "d", progress=False, **SMALL)
    with pytest.raises(TypeError, match="trimesh.Trimesh or a file path"):
        build_cache([("a", 3)], tmp_path / "e", progress=False, **SMALL)
    with pytest.raises(FileNotFoundError, match="build_cache"):
        ShapeCache(tmp_path / "none")


# ------------------------------------------------------------------------------------------------
# the development meshes (../shared/data/meshes)

# (file, usable): YCB scans with small holes, a watertight GSO scan, ShapeNet polygon soups (two
# usable, two whose inside is ill-defined: a single-sided mug, and one with overlapping inconsistent parts)
REAL_CASES = [
    ("mug/ycb_025_mug.ply", True), ("bowl/ycb_024_bowl.ply", True), ("cup/ycb_065-d_cups.ply", True),
    ("mug/gso_Room_Essentials_Mug_White_Yellow.ply", True),
    ("bottle/shapenet_1cf98e5b6fff5471c8724d5673a063a6.ply", True),
    ("chair/shapenet_341e24df542e0676d42b9650f19dd425.ply", True),
    ("mug/shapenet_1f035aa5fc6da0983ecac81e09b15ea9.ply", False),
    ("mug/shapenet_3a7439cfaa9af51faf1af397e14a566d.ply", False),
]


def _fill_reference(sdf: MeshSDF, points, res=128):
    """Voxel flood fill: voxels reachable from the border without crossing the (dilated) surface are outside."""
    from scipy import ndimage

    lo, hi = -0.56, 0.56
    h = (hi - lo) / res
    rng = np.random.default_rng(0)
    from efem_np.train.data import sample_surface

    surf = sample_surface(sdf, 400_000, rng)
    shell = np.zeros((res,) * 3, bool)
    idx = np.clip(((surf - lo) / h).astype(int), 0, res - 1)
    shell[tuple(idx.T)] = True
    shell = ndimage.binary_dilation(shell, iterations=1)
    labels, _ = ndimage.label(~shell)
    border = np.unique(np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(),
                                       labels[:, :, [0, -1]].ravel()]))
    outside = np.isin(labels, border[border > 0])
    q = np.clip(((points - lo) / h).astype(int), 0, res - 1)
    return ~outside[tuple(q.T)], 3 * h  # inside; trust only points farther than 3 voxels


@pytest.fixture(scope="module")
def real_meshes():
    if not REAL_MESHES.is_dir():
        pytest.skip(f"the development meshes are not here ({REAL_MESHES} is absent)")
    return {f: normalize_mesh(read_mesh(REAL_MESHES / f))[0] for f, _ in REAL_CASES}


@pytest.mark.parametrize("file,usable", REAL_CASES)
def test_real_meshes_verdict_and_robust_sign(real_meshes, file, usable):
    mesh = real_meshes[file]
    sdf = MeshSDF(mesh)
    info = check_mesh(sdf)
    assert info["usable"] == usable, info["reason"]
    if not usable:
        assert info["reason"].startswith("ill-defined inside")
        return
    rng = np.random.default_rng(7)
    from efem_np.train.data import sample_surface

    pts = np.concatenate([rng.uniform(-0.55, 0.55, (1000, 3)),
                          sample_surface(sdf, 1000, rng) + rng.normal(0, 0.02, (1000, 3))])
    d = sdf.unsigned_distance(pts)
    inside = sdf.signed_distance(pts) < 0
    # reference 1: the exact winding number (every triangle summed), away from the surface
    far = d > 0.005
    exact = np.abs(sdf.winding_number(pts[far], beta=np.inf)) > 0.5
    assert np.mean(inside[far] == exact) >= 0.98
    # reference 2: a voxel flood fill, where it is trustworthy (closed up to holes below a voxel)
    fill, margin = _fill_reference(sdf, pts)
    sure = d > margin
    assert np.mean(inside[sure] == fill[sure]) >= 0.98


def test_real_mesh_folder_cache_smoke(real_meshes, tmp_path):
    """Two real files through the folder path of the cache, in the authors' sample layout."""
    wanted = ("mug/ycb_025_mug", "mug/shapenet_1f035aa5fc6da0983ecac81e09b15ea9")
    items = [(n, p) for n, p in find_meshes(REAL_MESHES) if n in wanted]
    assert len(items) == 2
    man = build_cache(items, tmp_path / "real", seed=0, progress=False, **SMALL)
    assert list(man["shapes"]) == ["mug/ycb_025_mug"]
    assert man["skipped"][0]["name"].endswith("1f035aa5fc6da0983ecac81e09b15ea9")
    shape = ShapeCache(tmp_path / "real")[0]
    assert (shape["uniform"][:, 3] < 0).mean() > 0.01 and (shape["near"][:, 3] < 0).mean() > 0.2


def test_winding_number_kernels_match_naive_twin():
    """The Numba winding number (exact sum and the fast tree) against the NumPy twin in tests/naive.py."""
    import naive

    mesh = trimesh.creation.torus(0.3, 0.1) if hasattr(trimesh.creation, "torus") else trimesh.creation.icosphere(3)
    mesh = mesh.copy()
    keep = np.ones(len(mesh.faces), bool)
    keep[:7] = False                                  # a hole: values strictly between 0 and 1 appear
    mesh.update_faces(keep)
    pts = np.random.default_rng(0).uniform(-0.5, 0.5, size=(300, 3))
    want = naive.winding_number(mesh.vertices, mesh.faces, pts)
    np.testing.assert_allclose(winding_number(mesh, pts, beta=np.inf), want, atol=1e-9)
    assert np.abs(winding_number(mesh, pts) - want).max() < 0.1
