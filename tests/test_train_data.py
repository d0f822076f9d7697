"""Training data (`efem_np.train.data`, no torch needed): SDF samples and the shape cache. The last
test uses the development meshes in ../shared/data/meshes and skips when that folder is absent.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from mesh_helpers import REAL_MESHES, box_sdf, sphere

from efem_np.geometry import find_meshes
from efem_np.train.data import ShapeCache, build_cache, sample_sdf, shape_rng

ARRAY_KEYS = ("uniform", "near", "surface", "views", "view_offsets", "view_eyes", "normalize_transform")


# ------------------------------------------------------------------------------------------------
# samples


def test_sample_sdf_shapes_and_values():
    m = sphere(0.45)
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


# ------------------------------------------------------------------------------------------------
# cache

SMALL = dict(n_uniform=3000, n_near=3000, n_surface=500, n_views=4, width=64, height=48)


def _meshes():
    box = trimesh.creation.box(extents=[1.0, 0.6, 0.4])
    box.apply_translation([3.0, 1.0, 0.0])  # normalised by the cache
    return [("ball", sphere(0.3, 3)), ("group/box", box),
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
    np.testing.assert_allclose(box["uniform"][:, 3], box_sdf(box["uniform"][:, :3].astype(np.float64),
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
    meshes[0] = ("ball", sphere(0.35, 3))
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
    sphere(0.3, 3).export(src / "ball.ply")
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
    script = ("import sys; import efem_np.geometry.mesh, efem_np.geometry.sdf, efem_np.train.data; "
              "assert not any(m == 'torch' or m.startswith('torch.') for m in sys.modules); print('ok')")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_cache_argument_errors(tmp_path):
    with pytest.raises(ValueError, match="`seed`"):
        build_cache([], tmp_path, seed=-1, progress=False)
    with pytest.raises(ValueError, match="appears twice"):
        build_cache([("a", sphere()), ("a", sphere())], tmp_path / "d", progress=False, **SMALL)
    with pytest.raises(TypeError, match="trimesh.Trimesh or a file path"):
        build_cache([("a", 3)], tmp_path / "e", progress=False, **SMALL)
    with pytest.raises(FileNotFoundError, match="build_cache"):
        ShapeCache(tmp_path / "none")


# ------------------------------------------------------------------------------------------------
# the development meshes


def test_real_mesh_folder_cache_smoke(tmp_path):
    """Two real files through the folder path of the cache, in the authors' sample layout."""
    if not REAL_MESHES.is_dir():
        pytest.skip(f"the development meshes are not here ({REAL_MESHES} is absent)")
    wanted = ("mug/ycb_025_mug", "mug/shapenet_1f035aa5fc6da0983ecac81e09b15ea9")
    items = [(n, p) for n, p in find_meshes(REAL_MESHES) if n in wanted]
    assert len(items) == 2
    man = build_cache(items, tmp_path / "real", seed=0, progress=False, **SMALL)
    assert list(man["shapes"]) == ["mug/ycb_025_mug"]
    assert man["skipped"][0]["name"].endswith("1f035aa5fc6da0983ecac81e09b15ea9")
    shape = ShapeCache(tmp_path / "real")[0]
    assert (shape["uniform"][:, 3] < 0).mean() > 0.01 and (shape["near"][:, 3] < 0).mean() > 0.2
