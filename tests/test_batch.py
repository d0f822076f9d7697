"""efem_np.batch.segment_many and `efem-np segment-many` on a local Dask cluster.

A cluster of 2 worker processes with 1 thread each segments a handful of small sphere scenes
(the analytic sphere prior of solver_helpers.py), a corrupt file and a cloud too small to hold an
object: the results must equal sequential `efem_np.segment` runs with the same seed, the two bad
files must be reported while the others complete, and a second run must skip the done scenes.
"""

from __future__ import annotations

import socket
import subprocess
import sys

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

import efem_np  # noqa: E402
from efem_np import batch  # noqa: E402
from efem_np.io import read_points, read_result, write_scene  # noqa: E402
from solver_helpers import make_sphere_prior, sphere_scene  # noqa: E402

LIGHT = {"init_count": [30], "phase1_steps": 4, "phase2_steps": 1, "mesh_resolution": 32, "mesh_coarse": 16}
CENTRES = [[(-0.12, -0.1, 0.05), (0.1, 0.05, 0.05)], [(0.0, 0.12, 0.05), (-0.1, -0.12, 0.05)],
           [(0.12, -0.12, 0.05)], [(-0.05, 0.0, 0.05), (0.12, 0.12, 0.05)]]


def _write(folder, name, centres, seed):
    pts, nrm, inst = sphere_scene(centres, seed=seed)
    write_scene(folder / name, points=pts, normals=nrm, instance=inst, semantic=(inst >= 0).astype(np.int32),
                category="sphere", setup="z")


@pytest.fixture(scope="module")
def prior(tmp_path_factory):
    import cloudpickle

    import solver_helpers

    # the sphere prior's class lives in tests/, which workers need not be able to import
    cloudpickle.register_pickle_by_value(solver_helpers)
    yield make_sphere_prior(tmp_path_factory.mktemp("sphere"))
    cloudpickle.unregister_pickle_by_value(solver_helpers)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("scenes")
    (root / "sub").mkdir()
    for i, c in enumerate(CENTRES):
        _write(root / ("sub" if i == 3 else ""), f"scene_{i:03d}.npz", c, seed=i)
    (root / "broken.npz").write_bytes(b"this is not a zip archive")
    few = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)
    np.save(root / "few.npy", few)
    (root / "notes.txt").write_text("not a scene")
    return root


@pytest.fixture(scope="module")
def client():
    # the cluster segment_many starts for itself, here shared by the module's tests
    c, cluster, _ = batch._connect(None, 2, 1)
    try:
        yield c
    finally:
        c.close()
        cluster.close()


@pytest.fixture(scope="module")
def first_run(prior, scenes, client, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    return out, batch.segment_many(scenes, (prior,), out_dir=out, client=client, preset=LIGHT, seed=0)


def test_results_equal_sequential_segment(prior, scenes, first_run):
    out, summary = first_run
    assert summary.workers == 2
    assert sorted(r["scene"] for r in summary.done) == sorted(
        str(p) for p in [scenes / "scene_000.npz", scenes / "scene_001.npz", scenes / "scene_002.npz",
                         scenes / "sub" / "scene_003.npz"])
    assert len({r["worker"] for r in summary.done}) == 2                 # both workers took scenes
    for record in summary.done:
        seg = efem_np.segment(record["scene"], priors=(prior,), preset=LIGHT, seed=0)
        seg.save(out / "sequential.npz")
        want, got = read_result(out / "sequential.npz"), read_result(record["result"])
        assert set(want) == set(got)
        for key in want:
            np.testing.assert_array_equal(got[key], want[key], err_msg=f"{record['scene']}: {key}")
        assert record["instances"] == len(seg) >= 1
    assert (out / "sub" / "scene_003.result.npz").is_file()              # the folder layout is kept


def test_bad_scenes_are_reported_and_stop_nothing(scenes, first_run):
    out, summary = first_run
    failed = {r["scene"]: r["error"] for r in summary.failed}
    assert set(failed) == {str(scenes / "broken.npz"), str(scenes / "few.npy")}
    assert "not a readable .npz (not a zip archive)" in failed[str(scenes / "broken.npz")]
    assert "at least 300 finite points" in failed[str(scenes / "few.npy")]
    assert not summary.ok
    import json

    written = json.loads((out / batch.SUMMARY_NAME).read_text())
    assert written["counts"] == {"done": 4, "skipped": 0, "failed": 2}


def test_second_run_skips_done_scenes(prior, scenes, client, first_run):
    out, summary = first_run
    stamps = {r["result"]: __import__("os").stat(r["result"]).st_mtime_ns for r in summary.done}
    again = batch.segment_many(scenes, (prior,), out_dir=out, client=client, preset=LIGHT, seed=0)
    assert sorted(r["scene"] for r in again.skipped) == sorted(r["scene"] for r in summary.done)
    assert not again.done and len(again.failed) == 2                     # the bad files are tried again
    assert stamps == {p: __import__("os").stat(p).st_mtime_ns for p in stamps}


def test_named_priors_load_once_per_worker(prior, scenes, client, tmp_path):
    # a prior given by path is loaded by each worker once, whatever the number of scenes it takes
    summary = batch.segment_many(scenes, (prior.weights.path,), out_dir=tmp_path, client=client,
                                 preset={**LIGHT, "init_count": [5], "phase1_steps": 2, "phase2_steps": 0})
    assert len(summary.done) == 4
    sizes = client.run(lambda: sorted(k[0] for k in __import__("efem_np.batch").batch._CACHE))
    assert sorted(sizes.values()) == [[str(prior.weights.path)]] * 2


def test_worker_cache_in_process():
    a = batch._cached_prior("mug", 1)
    assert batch._cached_prior("mug", 1) is a
    assert batch._cached_prior("mug", 2) is not a


def test_find_scenes(scenes, tmp_path):
    found = batch.find_scenes(scenes)
    rel = [r.as_posix() for _, r in found]
    assert rel == ["broken.npz", "few.npy", "scene_000.npz", "scene_001.npz", "scene_002.npz", "sub/scene_003.npz"]
    assert batch.result_path("o", found[-1][1]).as_posix() == "o/sub/scene_003.result.npz"
    with pytest.raises(ValueError, match="would both write the result scene_000.result.npz"):
        batch.find_scenes([scenes, scenes / "scene_000.npz"])
    with pytest.raises(FileNotFoundError, match="holds no scene"):
        batch.find_scenes(tmp_path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        batch.find_scenes(tmp_path / "nope")
    with pytest.raises(ValueError, match="at least one"):
        batch.find_scenes([])


@pytest.mark.parametrize("kwargs, exc, match", [
    ({"priors": ("no-such-prior",)}, ValueError, "unknown prior 'no-such-prior'"),
    ({"preset": {"no_such_setting": 1}}, ValueError, "no_such_setting"),
    ({"n_workers": 0}, ValueError, "`n_workers`"),
    ({"seed": -1}, ValueError, "`seed`"),
    ({"client": 3}, TypeError, "`client` must be None, a distributed.Client"),
])
def test_bad_arguments_fail_before_any_work(scenes, tmp_path, kwargs, exc, match):
    kwargs = {"priors": ("mug",), **kwargs}
    with pytest.raises(exc, match=match):
        batch.segment_many(scenes / "scene_000.npz", out_dir=tmp_path / "o", **kwargs)


def test_a_scheduler_that_does_not_answer(scenes, tmp_path, monkeypatch):
    monkeypatch.setattr(batch, "CONNECT_TIMEOUT", "1s")
    with pytest.raises(ValueError, match="does not answer"):
        batch.segment_many(scenes / "scene_000.npz", ("mug",), out_dir=tmp_path, client="tcp://127.0.0.1:9")


def test_corrupt_npz_is_named_as_such(tmp_path):
    (tmp_path / "x.npz").write_bytes(b"junk")
    with pytest.raises(ValueError, match="is not a readable .npz \\(not a zip archive\\)"):
        read_points(tmp_path / "x.npz")
    np.save(tmp_path / "a.npy", np.zeros((4, 3)))
    (tmp_path / "a.npz").write_bytes((tmp_path / "a.npy").read_bytes())
    with pytest.raises(ValueError, match="not a .npz archive"):
        read_points(tmp_path / "a.npz")


def test_cli_segment_many(prior, tmp_path):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    _write(scenes, "a.npz", CENTRES[0], seed=0)
    (scenes / "b.npz").write_bytes(b"junk")
    cmd = [sys.executable, "-m", "efem_np", "segment-many", str(scenes), "--out", str(tmp_path / "out"),
           "--workers", "1", "--prior", str(prior.weights.path), "--quiet", "--png",
           "--set", "init_count=[5]", "--set", "phase1_steps=2", "--set", "phase2_steps=0"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 1, res.stderr                                # one scene failed
    assert "1 segmented, 0 skipped (result exists), 1 failed, on 1 worker" in res.stdout
    assert f"failed: {scenes / 'b.npz'}: ValueError" in res.stdout
    assert (tmp_path / "out" / "a.result.npz").is_file() and (tmp_path / "out" / "a.png").is_file()
    for bad, msg in ((["--workers", "0"], "--workers must be >= 1"),
                     (["--set", "bogus=1"], "bogus")):
        res = subprocess.run(cmd + bad, capture_output=True, text=True, timeout=300)
        assert res.returncode == 2 and res.stderr.count("\n") == 1 and msg in res.stderr, res.stderr


def test_scannet_folders_give_their_scans_and_the_scannet_layout(prior, client, tmp_path):
    """A ScanNet tree: only each folder's *_vh_clean_2.ply is a scene (not _vh_clean.ply or .labels.ply);
    --format scannet writes <scene id>.txt + pred_mask/, as `Segmentation.save_scannet` of a sequential run.
    (`prior` keeps solver_helpers registered for pickling by value, which the chair prior below needs.)"""
    from efem_np.scannet import read_submission
    from efem_np.solver.config import load_preset

    for k, centres in enumerate(CENTRES[:2]):
        pts, nrm, _ = sphere_scene(centres, seed=k)
        folder = tmp_path / "scans" / f"scene{k:04d}_00"
        folder.mkdir(parents=True)
        for name in ("_vh_clean_2.ply", "_vh_clean.ply", "_vh_clean_2.labels.ply"):
            (folder / f"scene{k:04d}_00{name}").write_bytes(b"")
        np.save(folder / "other.npy", pts)  # any other cloud in the folder is still a scene
        import open3d as o3d

        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
        pcd.normals = o3d.utility.Vector3dVector(nrm.astype(np.float64))
        o3d.io.write_point_cloud(str(folder / f"scene{k:04d}_00_vh_clean_2.ply"), pcd)
    rel = [r.as_posix() for _, r in batch.find_scenes(tmp_path / "scans")]
    assert rel == ["scene0000_00/other.npy", "scene0000_00/scene0000_00_vh_clean_2.ply",
                   "scene0001_00/other.npy", "scene0001_00/scene0001_00_vh_clean_2.ply"]
    scans = [tmp_path / "scans" / f"scene{k:04d}_00" / f"scene{k:04d}_00_vh_clean_2.ply" for k in range(2)]
    (tmp_path / "copy").mkdir()
    np.save(tmp_path / "copy" / "scene0000_00.npy", pts)
    with pytest.raises(ValueError, match="same ScanNet scene id 'scene0000_00'"):
        batch.segment_many([scans[0], tmp_path / "copy"], ("mug",), out_dir=tmp_path / "o", format="scannet")
    chair = make_sphere_prior(tmp_path, category="chair")
    mug_light = load_preset("mug", LIGHT)  # the chair preset's crops are for chairs, not these spheres
    summary = batch.segment_many(scans, (chair,), out_dir=tmp_path / "sub", client=client, preset=mug_light,
                                 format="scannet")
    assert summary.ok and len(summary.done) == 2
    for k, scan in enumerate(scans):
        seg = efem_np.segment(scan, priors=(chair,), preset=mug_light, seed=0)
        seg.save_scannet(tmp_path / "seq", f"scene{k:04d}_00")
        got = read_submission(tmp_path / "sub" / f"scene{k:04d}_00.txt")
        want = read_submission(tmp_path / "seq" / f"scene{k:04d}_00.txt")
        np.testing.assert_array_equal(got["masks"], want["masks"])
        np.testing.assert_array_equal(got["scores"], want["scores"])


def test_its_own_cluster_starts_while_the_default_dashboard_port_is_taken():
    # another cluster's dashboard (or anything else) on port 8787 must not stop segment_many
    with socket.socket() as taken:
        try:
            taken.bind(("0.0.0.0", 8787))
            taken.listen()
        except OSError:
            pass                      # already taken by something else: the case itself
        client, cluster, ours = batch._connect(None, 1, 1)
        try:
            assert ours and client.submit(sum, [1, 2]).result() == 3
        finally:
            client.close()
            cluster.close()
