"""Meshes in (`efem_np.geometry.mesh`): reading, cleaning, finding, the canonical frame, and the
verdict of `check_mesh`.
"""

import json

import numpy as np
import pytest
import trimesh
from mesh_helpers import sphere, sphere_with_hole

from efem_np.geometry import (MeshReadError, check_mesh, clean_mesh, find_meshes, load_mesh_folder, normalize_mesh,
                              read_mesh, up_axis_rotation)


def test_check_mesh_verdicts():
    good = check_mesh(sphere())
    assert good["usable"] and good["reason"] == "ok" and good["watertight"] and good["sign_method"] == "parity"
    assert good["volume"] > 0 and good["ambiguous_fraction"] == 0
    json.dumps(good)  # stored in the cache's meta
    holed = check_mesh(sphere_with_hole())
    assert holed["usable"] and not holed["watertight"] and holed["sign_method"] == "winding"
    empty = check_mesh(trimesh.Trimesh())
    assert not empty["usable"] and empty["reason"] == "no triangles"
    plane = check_mesh(trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]]))
    assert not plane["usable"] and plane["reason"].startswith("flat")
    # an open, single-sided bowl (the lower half of a sphere): no well-defined inside
    s = sphere()
    lower = s.faces[s.triangles_center[:, 2] < 0]
    cap = check_mesh(trimesh.Trimesh(s.vertices, lower, process=False))
    assert not cap["usable"] and cap["reason"].startswith("ill-defined inside")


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
    sphere().export(tmp_path / "ball.ply")
    trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 1, 2]]).export(tmp_path / "plane.ply")
    (tmp_path / "broken.obj").write_text("garbage\n")
    meshes, skipped = load_mesh_folder(tmp_path)
    assert [n for n, _ in meshes] == ["ball"]
    assert np.isclose(meshes[0][1].extents.max(), 1.0)
    reasons = dict(skipped)
    assert set(reasons) == {"plane", "broken"}
    assert reasons["plane"].startswith("flat") and "broken.obj" in reasons["broken"]
