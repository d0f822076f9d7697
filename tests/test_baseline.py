"""The plane + DBSCAN baseline: separate blobs come out whole, touching ones merge, sizes filter; its file."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from efem_np.evaluation import DBSCANConfig, dbscan_segment, evaluate, write_baseline_result
from efem_np.io import read_result
from efem_np.segmentation import Segmentation

SCENES = Path(__file__).resolve().parents[2] / "shared" / "data" / "scenes"


def _table_with_spheres(centres, radius=0.04, seed=0):
    """A 3 mm grid table top at z = 0 and sphere surfaces resting on it, with per-point instance ids."""
    rng = np.random.default_rng(seed)
    g = np.arange(-0.3, 0.3, 0.003)
    table = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    parts, ins = [np.c_[table, rng.normal(0, 0.0005, len(table))]], [np.full(len(table), -1)]
    for k, c in enumerate(centres):
        d = rng.normal(size=(int(4 * np.pi * radius ** 2 / 0.003 ** 2), 3))
        p = d / np.linalg.norm(d, axis=1, keepdims=True) * radius + [c[0], c[1], radius + 0.002]
        parts.append(p)
        ins.append(np.full(len(p), k))
    return np.concatenate(parts), np.concatenate(ins)


def _gt(instance):
    return {"instance": instance, "semantic": (instance >= 0).astype(np.int32), "categories": ["mug"]}


def test_separate_objects_come_out_whole():
    pts, ins = _table_with_spheres([(-0.15, 0.0), (0.15, 0.05), (0.0, -0.15)])
    res = dbscan_segment(pts, category="mug")
    assert isinstance(res, Segmentation) and len(res) == 3
    assert evaluate([_gt(ins)], [res])["ap"] == pytest.approx(1.0)
    # labels and masks agree, most confident first
    for k, m in enumerate(res.masks):
        assert np.all(res.labels[m] == k)
    assert np.all(np.diff(res.scores) <= 0) and res.scores[0] == 1.0
    assert list(res.categories) == ["mug"] * 3
    np.testing.assert_array_equal(res.points, pts.astype(np.float32))
    assert res.meshes == [] and not res.stationarity.any()


def test_touching_objects_merge():
    pts, ins = _table_with_spheres([(-0.04, 0.0), (0.0405, 0.0)])
    res = dbscan_segment(pts, category="mug")
    assert len(res) == 1
    assert evaluate([_gt(ins)], [res])["ap50"] == 0.0


def test_size_filter_drops_blobs_that_are_no_object():
    pts, ins = _table_with_spheres([(-0.15, 0.0), (0.15, 0.0)], radius=0.04)
    small, _ = _table_with_spheres([(0.0, 0.2)], radius=0.008, seed=1)
    pts = np.concatenate([pts, small[small[:, 2] > 0.003]])
    res = dbscan_segment(pts, category="mug", config=DBSCANConfig(min_size=0.05))
    assert len(res) == 2
    res = dbscan_segment(pts, category="mug", config=DBSCANConfig(min_size=0.01, min_cluster_points=10))
    assert len(res) == 3


def test_deterministic_and_input_untouched():
    pts, _ = _table_with_spheres([(-0.15, 0.0), (0.15, 0.05)])
    before = pts.copy()
    a, b = dbscan_segment(pts), dbscan_segment(pts)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(pts, before)


def test_result_file_follows_the_contract(tmp_path):
    pts, _ = _table_with_spheres([(-0.15, 0.0), (0.15, 0.05)])
    res = dbscan_segment(pts, category="mug")
    write_baseline_result(tmp_path / "r.npz", res, config=DBSCANConfig())
    back = read_result(tmp_path / "r.npz")
    np.testing.assert_array_equal(back["masks"], res.masks)
    assert back["rotations"].shape == (2, 3, 3) and '"plane+dbscan"' in str(back["method"])
    # the baseline has no stationarity or coverage: the file holds none (unlike Segmentation.save)
    assert sorted(back) == ["bbox_extents", "categories", "labels", "masks", "method", "rotations", "scales",
                            "scores", "translations"]
    loaded = Segmentation.load(tmp_path / "r.npz")
    for name in ("labels", "masks", "scores", "categories", "rotations", "translations", "scales", "bbox_extents"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(res, name), err_msg=name)
    with pytest.raises(TypeError, match="`segmentation` must be the Segmentation of dbscan_segment"):
        write_baseline_result(tmp_path / "r.npz", {"masks": res.masks})


def test_setup_and_category_defaults():
    assert DBSCANConfig.for_category("mug").max_planes == 1
    assert DBSCANConfig.for_category("mug", "shelf").max_planes == 6
    room, sparse = DBSCANConfig.for_category("chair", "room"), DBSCANConfig.for_category("chair", "room", voxel=0.04)
    assert sparse.eps == pytest.approx(room.eps * 0.04 / 0.025)
    assert sparse.plane_distance == pytest.approx(room.plane_distance * 0.04 / 0.025)
    assert DBSCANConfig.for_category("mug", voxel=0.003) == DBSCANConfig.for_category("mug")
    with pytest.raises(ValueError, match="`voxel`"):
        DBSCANConfig.for_category("chair", "room", voxel=0.0)
    chair = DBSCANConfig.for_category("chair", eps=0.03)
    assert (chair.eps, chair.plane_distance, chair.max_size) == (0.03, 0.02, 2.0)


def test_a_room_loses_its_floor_and_walls_before_clustering():
    from efem_np.scenes import make_scene

    scene = make_scene("chair", "room", 1, n_objects=3, width=240, height=180)
    pts, bg = scene["points"], scene["instance"] < 0
    res = dbscan_segment(pts, config=DBSCANConfig.for_category("chair", "room"))
    assert len(res) >= 3
    taken = res.masks.any(axis=0)
    on_planes = bg & ((pts[:, 2] < 0.02) | (np.abs(pts[:, 0]) > np.abs(pts[:, 0]).max() - 0.03)
                      | (np.abs(pts[:, 1]) > np.abs(pts[:, 1]).max() - 0.03))
    assert on_planes.sum() > 0.3 * len(pts)
    assert np.count_nonzero(taken & on_planes) < 0.02 * np.count_nonzero(taken)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match=r"`points` must be an \(N, 3\) array"):
        dbscan_segment(np.zeros((10, 2)))
    with pytest.raises(TypeError, match="`config` must be a DBSCANConfig"):
        dbscan_segment(np.zeros((10, 3)), config={"eps": 0.01})
    with pytest.raises(ValueError, match="`config.eps` must be"):
        dbscan_segment(np.zeros((10, 3)), config=DBSCANConfig(eps=0.0))


@pytest.mark.skipif(not SCENES.is_dir(), reason="../shared/data/scenes is absent (CI): no dev scenes")
def test_dev_scenes_near_the_published_baseline():
    """On the independent dev scenes our pipeline lands near the README's DBSCAN figures."""
    from efem_np.io import read_scene

    published = {m.group(1): [float(x) for x in m.groups()[1:]] for m in re.finditer(
        r"^\| (\w+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \|", (SCENES / "README.md").read_text(), re.M)}
    for name in ("mug_z", "mug_box", "bowl_pile"):
        scenes = [read_scene(p) for p in sorted((SCENES / name).glob("*.npz"))]
        r = evaluate(scenes, [dbscan_segment(s["points"], category=s["categories"][0]) for s in scenes])
        np.testing.assert_allclose([r["ap"], r["ap50"], r["ap25"]], published[name], atol=0.05)
