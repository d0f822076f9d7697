"""`segment` and `efem-np segment` on bad, unusual and file inputs (issue item 7)."""

import sys
import warnings

import numpy as np
import pytest

import efem_np
from efem_np.cli import main
from solver_helpers import make_sphere_prior, sphere_scene

# Few proposals and steps: these tests are about input handling, not accuracy.
QUICK = {"init_count": [20], "phase1_steps": 3, "phase2_steps": 1}


@pytest.fixture(scope="module")
def prior(tmp_path_factory):
    return make_sphere_prior(tmp_path_factory.mktemp("sphere"))


@pytest.fixture(scope="module")
def scene():
    return sphere_scene([(0.0, 0.0, 0.05)], table=0.15)


def run(points, normals, prior, **kw):
    return efem_np.segment(points, normals, priors=(prior,), preset=kw.pop("preset", QUICK), seed=0, **kw)


def test_inputs_are_not_mutated(prior, scene):
    pts, nrm, _ = scene
    p0, n0 = pts.copy(), nrm.copy()
    run(pts, nrm, prior)
    np.testing.assert_array_equal(pts, p0)
    np.testing.assert_array_equal(nrm, n0)


def test_nan_rows_are_dropped_with_a_warning(prior, scene):
    pts, nrm, _ = scene
    bad = pts.copy()
    bad[[3, 100]] = np.nan
    bad[7, 1] = np.inf
    with pytest.warns(UserWarning, match="dropped 3 of"):
        seg = run(bad, nrm, prior)
    assert seg.labels.shape == (len(pts),) and np.all(seg.labels[[3, 7, 100]] == -1)
    assert not seg.masks[:, [3, 7, 100]].any()
    assert len(seg) == 1


def test_nan_normals_drop_their_rows_too(prior, scene):
    pts, nrm, _ = scene
    bad = nrm.copy()
    bad[5] = np.nan
    with pytest.warns(UserWarning, match="dropped 1 of"):
        seg = run(pts, bad, prior)
    assert seg.labels[5] == -1


@pytest.mark.parametrize("points, exc, match", [
    (np.zeros((0, 3)), ValueError, "at least 300 finite points"),
    (np.random.default_rng(0).normal(size=(50, 3)), ValueError, "at least 300 finite points"),
    (np.full((400, 3), np.nan), ValueError, "at least"),
    (np.zeros((400, 4)), ValueError, r"\(N, 3\) or \(N, 6\)"),
    (np.zeros((400,)), ValueError, r"\(N, 3\)"),
    (np.zeros((400, 3), dtype=bool), ValueError, "boolean"),
    (np.array([["a", "b", "c"]] * 400), ValueError, "astype"),
    ({"points": 1}, TypeError, "`points`"),
    (3.0, TypeError, "`points`"),
])
def test_bad_points_are_refused(prior, points, exc, match):
    with pytest.raises(exc, match=match):
        efem_np.segment(points, priors=(prior,), preset=QUICK)


def test_normals_of_another_length_are_refused(prior, scene):
    pts, nrm, _ = scene
    with pytest.raises(ValueError, match="one normal per point"):
        run(pts, nrm[:-1], prior)
    with pytest.raises(ValueError, match="given twice"):
        run(np.concatenate([pts, nrm], axis=1), nrm, prior)


def test_zero_normals_are_re_estimated(prior, scene):
    pts, nrm, _ = scene
    some_zero = nrm.copy()
    some_zero[:10] = 0
    with pytest.warns(UserWarning, match="10 zero-length normals were re-estimated"):
        seg = run(pts, some_zero, prior)
    assert len(seg) == 1


def test_missing_normals_are_estimated(prior, scene):
    pts, _, inst = scene
    seg = run(pts, None, prior)
    assert seg.labels.shape == (len(pts),)
    # camera-above orientation gets the upper half of the sphere and the table right
    assert len(seg) == 1 and np.count_nonzero(seg.masks[0] & (inst == 0)) > 0.3 * np.count_nonzero(inst == 0)


def test_six_column_and_open3d_inputs_agree(prior, scene):
    import open3d as o3d

    pts, nrm, _ = scene
    a = run(np.concatenate([pts, nrm], axis=1), None, prior)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    pcd.normals = o3d.utility.Vector3dVector(nrm.astype(np.float64))
    b = run(pcd, None, prior)
    np.testing.assert_array_equal(a.labels, b.labels)


def test_file_inputs(prior, scene, tmp_path):
    import open3d as o3d

    pts, nrm, _ = scene
    np.savez(tmp_path / "s.npz", points=pts, normals=nrm, instance=np.zeros(len(pts), np.int32))
    np.save(tmp_path / "s.npy", np.concatenate([pts, nrm], axis=1))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    pcd.normals = o3d.utility.Vector3dVector(nrm.astype(np.float64))
    o3d.io.write_point_cloud(str(tmp_path / "s.ply"), pcd)
    ref = run(pts, nrm, prior)
    for name in ("s.npz", "s.npy", "s.ply"):
        seg = efem_np.segment(tmp_path / name, priors=(prior,), preset=QUICK, seed=0)
        assert np.mean(seg.labels == ref.labels) > 0.99, name
    with pytest.raises(FileNotFoundError, match="does not exist"):
        efem_np.segment(tmp_path / "missing.ply", priors=(prior,))
    (tmp_path / "s.txt").write_text("1 2 3\n")
    with pytest.raises(ValueError, match="suffixes"):
        efem_np.segment(tmp_path / "s.txt", priors=(prior,))
    np.savez(tmp_path / "nopoints.npz", xyz=pts)
    with pytest.raises(ValueError, match="no `points`"):
        efem_np.segment(tmp_path / "nopoints.npz", priors=(prior,))


@pytest.mark.parametrize("priors, exc, match", [
    (("no_such_prior",), ValueError, "unknown prior 'no_such_prior'"),
    ((), ValueError, "at least one prior"),
    ((3,), TypeError, "prior names"),
])
def test_bad_priors_are_refused(scene, priors, exc, match):
    pts, nrm, _ = scene
    with pytest.raises(exc, match=match):
        efem_np.segment(pts, nrm, priors=priors)


def test_bad_preset_and_options_are_refused(prior, scene):
    pts, nrm, _ = scene
    with pytest.raises(ValueError, match="unknown solver setting `init_cnt`"):
        efem_np.segment(pts, nrm, priors=(prior,), preset={"init_cnt": [3]})
    with pytest.raises(ValueError, match="`preset`"):
        efem_np.segment(pts, nrm, priors=(prior,), preset="no_such_preset")
    with pytest.raises(ValueError, match="`up_axis`"):
        efem_np.segment(pts, nrm, priors=(prior,), up_axis="w")
    with pytest.raises(ValueError, match="`seed`"):
        efem_np.segment(pts, nrm, priors=(prior,), seed=-1)


def test_prior_without_codebook_is_refused(tmp_path, scene):
    from solver_helpers import SMALL, SphereFitPrior, sphere_params
    from efem_np.nn.weights import load_weights, save_weights

    path = save_weights(tmp_path / "bare.npz", sphere_params(), SMALL, categories=["bare"], up_axis="z")
    pts, nrm, _ = scene
    with pytest.raises(ValueError, match="no pose-retrieval codebook"):
        efem_np.segment(pts, nrm, priors=(SphereFitPrior(load_weights(path)),), preset=QUICK)


def test_import_does_not_load_open3d_or_torch():
    import subprocess

    code = "import sys, efem_np; print(any(m.split('.')[0] in ('open3d', 'torch') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "False", out.stderr


# -- CLI ---------------------------------------------------------------------------------------------

def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys):
    np.save(tmp_path / "tiny.npy", np.zeros((10, 3)))
    cases = [["segment", str(tmp_path / "missing.npz")],
             ["segment", str(tmp_path / "tiny.npy"), "--quiet"],
             ["segment", str(tmp_path / "tiny.npy"), "--prior", "no_such_prior"],
             ["segment", str(tmp_path / "tiny.npy"), "--set", "bogus=1"],
             ["segment", str(tmp_path / "tiny.npy"), "--out", str(tmp_path / "r.txt")]]
    for argv in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("efem-np: error:") and err.count("\n") == 1 and "Traceback" not in err, err


def test_cli_segments_a_scene_file(prior, scene, tmp_path, capsys):
    pts, nrm, _ = scene
    np.savez(tmp_path / "scene.npz", points=pts, normals=nrm)
    out = tmp_path / "res.npz"
    code = main(["segment", str(tmp_path / "scene.npz"), "--prior", str(prior.weights.path), "--out", str(out),
                 "--set", "init_count=[20]", "--set", "phase1_steps=2", "--quiet", "--seed", "3",
                 "--mesh-dir", str(tmp_path / "meshes")])
    assert code == 0
    text = capsys.readouterr().out
    assert "scene.npz:" in text and "instance" in text and " s; wrote " in text
    res = efem_np.io.read_result(out)
    assert res["labels"].shape == (len(pts),) and res["masks"].shape[1] == len(pts)


# -- units, notes, file names (a new user's first hour) -------------------------------------------

@pytest.mark.parametrize("factor, unit, name", [(1000.0, "mm", "millimetres"), (100.0, "cm", "centimetres")])
def test_a_scene_in_other_units_is_refused_with_the_unit_it_looks_like(prior, scene, factor, unit, name):
    pts, nrm, _ = scene
    with pytest.raises(ValueError, match=rf"`points` must be in metres.*looks like {name}: pass units='{unit}'"):
        run(pts * factor, nrm, prior)


def test_units_convert_in_and_back_out(prior, scene):
    pts, nrm, _ = scene
    ref = run(pts, nrm, prior)
    mm = run(pts * 1000.0, nrm, prior, units="mm")   # any numpy warning would fail this test
    assert len(ref) == len(mm) == 1
    assert np.mean(ref.labels == mm.labels) > 0.99
    np.testing.assert_allclose(mm.translations, ref.translations * 1000.0, rtol=1e-3, atol=0.5)
    np.testing.assert_allclose(mm.scales, ref.scales * 1000.0, rtol=1e-3)
    np.testing.assert_allclose(mm.bbox_extents, ref.bbox_extents * 1000.0, rtol=1e-3, atol=0.5)
    np.testing.assert_allclose(mm.meshes[0].extents, ref.meshes[0].extents * 1000.0, rtol=1e-3)
    np.testing.assert_array_equal(mm.points, (pts * 1000.0).astype(np.float32))
    with pytest.raises(ValueError, match="`units` must be one of"):
        run(pts, nrm, prior, units="inch")
    # a metre scene declared as millimetres is now far too small for a mug
    with pytest.raises(ValueError, match="`points` must be in millimetres.*smaller than the priors' smallest"):
        run(pts, nrm, prior, units="mm")


def test_notes_say_when_normals_were_estimated(prior, scene):
    pts, nrm, _ = scene
    assert run(pts, nrm, prior).notes == []
    notes = run(pts, None, prior).notes
    assert len(notes) == 1 and "normals were not given: estimated them (Open3D" in notes[0]


def test_cli_result_names_keep_the_input_suffix(prior, scene, tmp_path, capsys):
    import open3d as o3d

    pts, nrm, _ = scene
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    for suffix in (".ply", ".pcd"):
        o3d.io.write_point_cloud(str(tmp_path / f"scene{suffix}"), pcd)
    np.savez(tmp_path / "scene.npz", points=pts, normals=nrm)
    quick = ["--prior", str(prior.weights.path), "--set", "init_count=[20]", "--set", "phase1_steps=2", "--quiet"]
    for name in ("scene.ply", "scene.pcd", "scene.npz"):
        assert main(["segment", str(tmp_path / name), *quick]) == 0
    err = capsys.readouterr().err
    # the .ply and .pcd carry no normals: each run says so, in one line
    assert err.count("efem-np: note: normals were not given: estimated them") == 2 and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.glob("*.result.npz")) == ["scene.pcd.result.npz", "scene.ply.result.npz",
                                                                      "scene.result.npz"]


def test_cli_makes_the_out_folder_and_names_a_folder_given_as_the_scene(prior, scene, tmp_path, capsys):
    pts, nrm, _ = scene
    np.savez(tmp_path / "scene.npz", points=pts, normals=nrm)
    out = tmp_path / "new" / "deeper" / "r.npz"
    assert main(["segment", str(tmp_path / "scene.npz"), "--prior", str(prior.weights.path), "--out", str(out),
                 "--set", "init_count=[20]", "--set", "phase1_steps=2", "--quiet"]) == 0
    assert out.is_file()
    capsys.readouterr()
    assert main(["segment", str(tmp_path), "--prior", str(prior.weights.path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"scene {tmp_path} is a folder; expected a file (segment-many takes folders)" in err


def test_cli_millimetres_and_warnings_are_one_line_each(prior, scene, tmp_path, capsys):
    pts, nrm, _ = scene
    mm = pts * 1000.0
    mm[5] = np.nan
    np.savez(tmp_path / "mm.npz", points=mm, normals=nrm)
    quick = ["--prior", str(prior.weights.path), "--set", "init_count=[20]", "--set", "phase1_steps=2", "--quiet"]
    assert main(["segment", str(tmp_path / "mm.npz"), *quick]) == 2
    err = capsys.readouterr().err
    assert err.startswith("efem-np: error: The parameter `points` must be in metres") and "--units mm" in err
    assert err.count("\n") == 1, err
    with warnings.catch_warnings():
        warnings.simplefilter("always")   # as outside pytest, where warnings are not errors
        assert main(["segment", str(tmp_path / "mm.npz"), *quick, "--units", "mm"]) == 0
    err = capsys.readouterr().err
    assert err == "efem-np: warning: segment: dropped 1 of %d points with NaN or inf coordinates or normals; " \
                  "they are labelled background\n" % len(pts)
    assert efem_np.io.read_result(tmp_path / "mm.result.npz")["labels"].shape == (len(pts),)


def test_open3d_chatter_is_folded_into_our_error(tmp_path, capfd):
    (tmp_path / "bad.ply").write_text("not a ply file\n")
    with pytest.raises(ValueError, match=r"holds no points .*: RPly: Wrong magic number"):
        efem_np.io.read_points(tmp_path / "bad.ply")
    out, err = capfd.readouterr()
    assert "RPly" not in err and "Open3D" not in out + err


def test_read_points_takes_open3d_and_trimesh_geometry(scene):
    import open3d as o3d
    import trimesh

    pts, nrm, _ = scene
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    got, normals = efem_np.io.read_points(pcd)
    assert got.dtype == np.float32 and normals is None
    np.testing.assert_allclose(got, pts, atol=1e-6)
    pcd.normals = o3d.utility.Vector3dVector(nrm.astype(np.float64))
    got, normals = efem_np.io.read_points(pcd)
    np.testing.assert_allclose(normals, nrm, atol=1e-6)
    got[0] = 99.0  # a copy: the caller's cloud is untouched
    assert np.asarray(pcd.points)[0, 0] != 99.0

    box = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    got, normals = efem_np.io.read_points(box)
    np.testing.assert_allclose(got, box.vertices, atol=1e-6)
    np.testing.assert_allclose(normals, box.vertex_normals, atol=1e-6)
    got, normals = efem_np.io.read_points(trimesh.PointCloud(box.vertices))
    assert len(got) == 8 and normals is None
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(box.vertices), o3d.utility.Vector3iVector(box.faces))
    got, normals = efem_np.io.read_points(mesh)
    assert len(got) == 8 and normals is None
    mesh.compute_vertex_normals()
    assert efem_np.io.read_points(mesh)[1].shape == (8, 3)
    with pytest.raises(TypeError, match="open3d.geometry.PointCloud or TriangleMesh"):
        efem_np.io.read_points(pts)
    with pytest.raises(ValueError, match="without points"):
        efem_np.io.read_points(o3d.geometry.PointCloud())
