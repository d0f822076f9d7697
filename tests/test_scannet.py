"""ScanNet's files (efem_np.scannet): small scenes written here in ScanNet's own layout.

A scene folder ``scans/sceneXXXX_XX/`` holds the mesh ``*_vh_clean_2.ply`` (binary PLY, vertices with
colours, faces), ``*_vh_clean_2.0.010000.segs.json`` (``segIndices``, an over-segment per vertex) and
``*.aggregation.json`` (``segGroups``: objects as lists of over-segments, with free-text labels).
"""

import json

import numpy as np
import pytest
import trimesh

import efem_np
import efem_np.scannet
from efem_np.cli import main
from efem_np.evaluation import evaluate, evaluate_files
from efem_np.scannet import LABEL_IDS, read_scannet_scene, read_submission, write_submission
from efem_np.solver.config import load_preset
from solver_helpers import make_sphere_prior

TSV_HEADER = "id\traw_category\tcategory\tcount\tnyu40id\teigen13id\tnyuClass\tnyu40class\n"


def grid(nx, ny, origin, step=0.01):
    """A flat, upward-facing triangulated patch of nx × ny vertices."""
    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    verts = np.stack([gx.ravel() * step, gy.ravel() * step, np.zeros(gx.size)], axis=1) + origin
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return verts, faces


def write_scannet_scene(root, scene_id, parts, groups, *, tsv_rows=None):
    """Write one scene in ScanNet's layout under ``root/scans/<scene_id>/``.

    parts: list of (vertices, faces, segment ids (one per vertex)); groups: list of (label, [segment ids]).
    """
    folder = root / "scans" / scene_id
    folder.mkdir(parents=True)
    verts, faces, segs, offset = [], [], [], 0
    for v, f, s in parts:
        verts.append(v)
        faces.append(f + offset)
        segs.append(np.broadcast_to(s, len(v)))
        offset += len(v)
    verts, faces, segs = np.concatenate(verts), np.concatenate(faces), np.concatenate(segs)
    colours = np.tile(np.array([[200, 100, 50, 255]], np.uint8), (len(verts), 1))
    mesh = trimesh.Trimesh(verts, faces, vertex_colors=colours, process=False)
    mesh.export(folder / f"{scene_id}_vh_clean_2.ply", file_type="ply", encoding="binary")
    (folder / f"{scene_id}_vh_clean_2.0.010000.segs.json").write_text(json.dumps(
        {"params": {"kThresh": "0.0001"}, "sceneId": scene_id, "segIndices": [int(x) for x in segs]}))
    (folder / f"{scene_id}.aggregation.json").write_text(json.dumps(
        {"sceneId": f"scannet.{scene_id}", "appId": "test", "segmentsFile": f"scannet.{scene_id}_vh_clean_2.0.010000.segs.json",
         "segGroups": [{"id": k, "objectId": k, "segments": segs_k, "label": label}
                       for k, (label, segs_k) in enumerate(groups)]}))
    if tsv_rows is not None:
        (root / "scannetv2-labels.combined.tsv").write_text(
            TSV_HEADER + "".join(f"{i}\t{raw}\t{raw}\t1\t{nyu}\t0\t{raw}\t{raw}\n" for i, (raw, nyu) in enumerate(tsv_rows, 1)))
    return folder


@pytest.fixture()
def room(tmp_path):
    """Floor (two over-segments, 400 vertices), chair A (150, two segments), chair B (130), a stool (120), a
    table (110), and 60 vertices in no object. With the label table, the stool counts as a chair (this test's
    own table says so); without it, only labels ending in 'chair' do."""
    floor_v, floor_f = grid(20, 20, (0, 0, 0))
    parts = [(floor_v[:200], floor_f[(floor_f < 200).all(1)], 11), (floor_v[200:], floor_f[(floor_f >= 200).all(1)] - 200, 12)]
    for (nx, ny), origin, seg in [((10, 15), (1, 0, 0.4), 21), ((10, 13), (2, 0, 0.4), 31), ((10, 12), (3, 0, 0.4), 41),
                                  ((10, 11), (4, 0, 0.7), 51), ((6, 10), (5, 0, 0.2), 99)]:
        v, f = grid(nx, ny, origin)
        seg_ids = np.full(len(v), seg)
        if seg == 21:
            seg_ids[len(v) // 2:] = 22
        parts.append((v, f, seg_ids))
    groups = [("floor", [11, 12]), ("office chair", [21, 22]), ("chair", [31]), ("stool", [41]), ("table", [51])]
    folder = write_scannet_scene(tmp_path, "scene0001_00", parts, groups,
                                 tsv_rows=[("floor", 2), ("office chair", 5), ("chair", 5), ("stool", 5), ("table", 7)])
    return tmp_path, folder


def test_read_points_takes_the_scan_and_its_folder_with_mesh_normals(room):
    _, folder = room
    pts, nrm = efem_np.io.read_points(folder)
    pts2, _ = efem_np.io.read_points(folder / "scene0001_00_vh_clean_2.ply")
    assert pts.shape == (970, 3) and pts.dtype == np.float32
    np.testing.assert_array_equal(pts, pts2)
    # every patch faces up: the mesh's vertex normals, not estimated ones
    np.testing.assert_allclose(nrm, np.tile([0, 0, 1], (len(pts), 1)), atol=1e-5)


def test_ground_truth_per_vertex_with_the_label_table(room):
    root, folder = room
    scene = read_scannet_scene(folder)  # the table two folders up is found
    assert scene["scene_id"] == "scene0001_00" and scene["setup"] == "scannet" and scene["notes"] == []
    inst, sem = scene["instance"], scene["semantic"]
    assert np.bincount(inst[inst >= 0]).tolist() == [400, 150, 130, 120, 110]
    assert (inst[-60:] == -1).all() and (sem[-60:] == 0).all()
    assert [int(sem[inst == k][0]) for k in range(5)] == [0, 1, 1, 1, 0]  # the stool is NYU40 5 in this table
    assert scene["object_labels"] == ["floor", "office chair", "chair", "stool", "table"]
    assert scene["colors"].shape == (970, 3) and scene["colors"][0].tolist() == [200, 100, 50]


def test_without_a_label_table_the_free_text_labels_decide_and_a_note_says_so(room):
    root, folder = room
    (root / "scannetv2-labels.combined.tsv").unlink()
    scene = read_scannet_scene(folder)
    inst, sem = scene["instance"], scene["semantic"]
    assert [int(sem[inst == k][0]) for k in range(5)] == [0, 1, 1, 0, 0]
    assert len(scene["notes"]) == 1 and "scannetv2-labels.combined.tsv" in scene["notes"][0]
    assert scene["void"].sum() == 460  # 'floor' and the unannotated vertices
    # categories outside NYU40 go by their labels with or without a table
    assert read_scannet_scene(folder, categories=("mug",))["semantic"].max() == 0


def test_submission_round_trip_and_stale_masks_removed(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    masks = rng.random((3, 50)) < 0.5
    summary = write_submission(tmp_path, "scene0002_00", masks, [0.9, 0.51234, 0.1], ["chair", "mug", "chair"])
    lines = summary.read_text().splitlines()
    assert lines == ["pred_mask/scene0002_00_000.txt 5 0.9000", f"pred_mask/scene0002_00_001.txt {LABEL_IDS['mug']} 0.5123",
                     "pred_mask/scene0002_00_002.txt 5 0.1000"]
    assert (tmp_path / "pred_mask" / "scene0002_00_001.txt").read_text().split() == [str(int(b)) for b in masks[1]]
    back = read_submission(summary, 50)
    np.testing.assert_array_equal(back["masks"], masks)
    assert back["categories"].tolist() == ["chair", "mug", "chair"]
    np.testing.assert_allclose(back["scores"], [0.9, 0.5123, 0.1])
    write_submission(tmp_path, "scene0002_00", masks[:1], [0.7], ["chair"])
    assert sorted(p.name for p in (tmp_path / "pred_mask").iterdir()) == ["scene0002_00_000.txt"]
    assert not list(tmp_path.rglob(".*.tmp"))
    with pytest.raises(ValueError, match="has 50 values; its scene has 49"):
        read_submission(summary, 49)
    with pytest.raises(ValueError, match="no label id for sphere"):
        write_submission(tmp_path, "scene0002_00", masks[:1], [0.7], ["sphere"])
    # a write that fails half-way leaves no summary naming a mix of old and new masks
    with pytest.raises(ValueError, match="`masks` \\(K, N\\), `scores`"):
        write_submission(tmp_path, "scene0002_00", masks[:2], [0.7], ["chair"])
    assert summary.is_file()  # refused before anything was touched
    import efem_np.io as io_module

    real, calls = io_module.atomic_write, []

    def failing_atomic_write(path, mode="wb"):
        calls.append(path)
        if len(calls) == 2:
            raise OSError("disk full")
        return real(path, mode)

    monkeypatch.setattr(io_module, "atomic_write", failing_atomic_write)
    with pytest.raises(OSError, match="disk full"):
        write_submission(tmp_path, "scene0002_00", masks, [0.9, 0.5, 0.1], ["chair"] * 3)
    assert not summary.exists()


def test_eval_of_the_scannet_layout_against_scannet_ground_truth_by_hand(room, capsys):
    """Chairs A (150) and B (130), and the stool (120, a chair by the table). Predictions, by confidence:
    the floor's second half (200 vertices, no chair) 0.95, chair A exactly 0.9, chair B with 70 floor
    vertices (IoU 130/200 = 0.65) 0.8. The stool is found by none.

    Without ScanNet's void discount (this package's scenes): at IoU thresholds 0.50, 0.55, 0.60
    chair B is a true positive. From the lowest confidence up, the (precision, recall) points are
    (2/3, 2/3), (1/2, 1/3), (0, 0), then ScanNet's (1, 0). Recall padded: 2/3, 2/3, 1/3, 0, 0, 0;
    AP = 2/3 · (2/3 − 1/3)/2 + 1/2 · (2/3 − 0)/2 = 1/9 + 1/6 = 5/18. From 0.65 on (IoU 0.65 is not
    > 0.65) it is a false positive: points (1/3, 1/3), (1/2, 1/3), (0, 0), (1, 0); AP = 1/2 · (1/3)/2
    = 1/12. AP = (3 · 5/18 + 6 · 1/12) / 9 = 4/27.

    With it (ScanNet ground truth: the floor is NYU40 2, no instance class, so void): the floor
    prediction lies all on void and is no false positive at any threshold. Chair B's prediction,
    unmatched from 0.65 on, has 70/200 = 0.35 of its points on void, under every such threshold, so
    it still counts. At 0.50-0.60: points (1, 2/3), (1, 1/3), (1, 0); AP = (2/3 − 1/3)/2 + (2/3)/2 +
    (1/3)/2 = 2/3. From 0.65: points (1/2, 1/3), (1, 1/3), (1, 0); AP = 1/2 · 0 + (1/3)/2 + (1/3)/2 = 1/3.
    AP = (3 · 2/3 + 6 · 1/3) / 9 = 4/9.
    """
    root, folder = room
    scene = read_scannet_scene(folder)
    inst = scene["instance"]
    assert scene["void"].sum() == 400 + 60  # the floor and the unannotated vertices; not the table
    n = len(inst)
    floor_half, chair_a, chair_b = np.zeros(n, bool), inst == 1, (inst == 2)
    floor_half[200:400] = True
    b_plus = chair_b.copy()
    b_plus[np.flatnonzero(inst == 0)[:70]] = True
    masks, scores = np.stack([floor_half, chair_a, b_plus]), [0.95, 0.9, 0.8]
    plain = evaluate([{k: v for k, v in scene.items() if k != "void"}],
                     [{"masks": masks, "scores": scores, "categories": ["chair"] * 3}])
    assert plain["ap50"] == pytest.approx(5 / 18) and plain["ap25"] == pytest.approx(5 / 18)
    assert plain["ap"] == pytest.approx(4 / 27)
    write_submission(root / "sub", "scene0001_00", masks, scores, ["chair"] * 3)
    result = evaluate_files(root / "scans", root / "sub")
    (group,) = result["groups"]
    assert (group["category"], group["setup"], group["scenes"]) == ("chair", "scannet", 1)
    assert group["classes"]["chair"]["n_gt"] == 3
    assert group["ap50"] == pytest.approx(2 / 3) and group["ap25"] == pytest.approx(2 / 3)
    assert group["ap"] == pytest.approx(4 / 9)
    assert main(["eval", "--gt", str(root / "scans"), "--pred", str(root / "sub")]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["mean"]["ap"] == pytest.approx(4 / 9)


def test_scannet_errors_are_one_line_and_name_the_file(room, capsys):
    root, folder = room
    write_submission(root / "sub", "scene0001_00", np.ones((1, 970), bool), [0.5], ["chair"])
    segs = folder / "scene0001_00_vh_clean_2.0.010000.segs.json"
    data = json.loads(segs.read_text())
    segs.write_text(json.dumps({**data, "segIndices": data["segIndices"][:-1]}))
    assert main(["eval", "--gt", str(root / "scans"), "--pred", str(root / "sub")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(segs) in err and "one integer `segIndices` per vertex" in err
    (folder / "scene0001_00.aggregation.json").unlink()
    assert main(["eval", "--gt", str(root / "scans"), "--pred", str(root / "sub")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "scene0001_00.aggregation.json" in err and "does not exist" in err
    mask = root / "sub" / "pred_mask" / "scene0001_00_000.txt"
    mask.write_text("1\n" * 969)
    with pytest.raises(ValueError, match="has 969 values; its scene has 970"):
        read_submission(root / "sub" / "scene0001_00.txt", 970)


def test_segment_writes_the_scannet_layout_and_eval_reads_it_back(tmp_path, capsys):
    """A sphere 'chair' on a floor, as a ScanNet scene: segment (API and CLI), --format scannet, and eval."""
    (tmp_path / "prior").mkdir()
    prior = make_sphere_prior(tmp_path / "prior", category="chair")
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    sphere.apply_translation([0.15, 0.15, 0.05])
    floor_v, floor_f = grid(75, 75, (0, 0, 0), step=0.004)
    keep = np.linalg.norm(floor_v[:, :2] - 0.15, axis=1) > 0.03
    remap = np.cumsum(keep) - 1
    floor_f = remap[floor_f[keep[floor_f].all(1)]]
    folder = write_scannet_scene(tmp_path, "scene0003_00", [(floor_v[keep], floor_f, 1), (sphere.vertices, sphere.faces, 2)],
                                 [("floor", [1]), ("chair", [2])], tsv_rows=[("floor", 2), ("chair", 5)])
    # the sphere-fitting prior object finds the sphere (with the mug preset: the chair preset's crops
    # are for chairs); its weight file alone is a random network
    preset = load_preset("mug", {"init_count": [20], "phase1_steps": 3, "phase2_steps": 1})
    seg = efem_np.segment(folder, priors=(prior,), preset=preset)
    assert len(seg) == 1
    seg.save_scannet(tmp_path / "sub", "scene0003_00")
    (tmp_path / "npz").mkdir()
    seg.save(tmp_path / "npz" / "scene0003_00_vh_clean_2.ply.result.npz")
    for pred in (tmp_path / "sub", tmp_path / "npz"):  # the layout, and a result file named as segment names it
        assert main(["eval", "--gt", str(tmp_path / "scans"), "--pred", str(pred)]) == 0
        summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert summary["groups"][0]["setup"] == "scannet" and summary["mean"]["ap50"] == 1.0

    quick = ["--prior", str(prior.weights.path), "--set", "init_count=[20]", "--set", "phase1_steps=3", "--quiet"]
    assert main(["segment", str(folder), "--format", "scannet", "--out", str(tmp_path / "cli"), *quick]) == 0
    assert main(["segment", str(folder), *quick]) == 0
    out = capsys.readouterr().out
    assert "wrote " + str(tmp_path / "cli" / "scene0003_00.txt") in out
    npz = efem_np.io.read_result(folder / "scene0003_00_vh_clean_2.ply.result.npz")
    layout = read_submission(tmp_path / "cli" / "scene0003_00.txt", len(npz["labels"]))
    np.testing.assert_array_equal(layout["masks"], npz["masks"])
    assert main(["segment", str(folder), "--format", "scannet", *quick]) == 2
    assert "--format scannet needs --out DIR" in capsys.readouterr().err


def test_write_scannet_scene_reads_back(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(300, 3))
    inst = np.repeat([-1, 0, 1], 100)
    nrm = np.tile([0.0, 0.0, 1.0], (300, 1))
    scan = efem_np.scannet.write_scannet_scene(tmp_path / "scans" / "scene0042_00", "scene0042_00", pts, inst,
                                               ["office chair", "table"], normals=nrm)
    assert scan.name == "scene0042_00_vh_clean_2.ply"
    scene = read_scannet_scene(scan.parent)
    np.testing.assert_allclose(scene["points"], pts, atol=1e-6)
    np.testing.assert_allclose(scene["normals"], nrm, atol=1e-6)  # no faces: the vertices' own normals
    np.testing.assert_array_equal(scene["instance"], inst)
    np.testing.assert_array_equal(scene["semantic"], np.repeat([0, 1, 0], 100))
    with pytest.raises(FileExistsError, match="exists already"):
        efem_np.scannet.write_scannet_scene(scan.parent, "scene0042_00", pts, inst, ["chair", "table"])
