"""The fate report (`efem_np.fates`): every object's fate from the solver's events."""

import json

import numpy as np
import pytest

from efem_np.cli import main
from efem_np.fates import FATES, FateRecorder, _fate_of, _Stage, explain, format_fates, summarise
from solver_helpers import THREE_SPHERES, make_sphere_prior, sphere_scene


def recorder(stages):
    rec = FateRecorder(np.zeros((1, 3)), np.zeros(1, np.int64))
    rec.stages = [_Stage(*s) for s in stages]
    return rec


def test_each_fate_from_a_hand_written_history():
    # proposal id -> object; p1 has 2 steps (0, 1), p2 one step (2)
    rec = recorder([
        ("init", None, {0: 0, 1: 1, 2: 2, 5: 4, 6: 5}),
        ("estep", 0, {0: 0, 1: 1, 2: 2, 5: 4, 6: 5}, {0: 900, 1: 120, 2: 800, 5: 900, 6: 900}),
        ("removal", 0, {0: 0, 2: 2, 5: 4, 6: 5}),
        ("estep", 1, {0: 0, 2: -1, 5: 4, 6: 5}, {0: 900, 2: 400, 5: 900, 6: 900}),
        ("removal", 1, {0: 0, 2: -1, 5: 4, 6: 5}),
        ("checks", 1, {0: 0, 2: -1, 5: 4, 6: 5}, {}, {0: "radial 0.092 m > 0.080", 2: "", 5: "", 6: ""}),
        ("reject", 1, {2: -1, 5: 4, 6: 5}),
        ("estep", 2, {2: -1, 5: 4, 6: 5}, {2: 400, 5: 900, 6: 900}),
        ("removal", 2, {5: 4, 6: 5}),
        ("checks", 2, {5: 4, 6: 5}, {}, {5: "", 6: ""}),
        ("reject", 2, {5: 4, 6: 5}),
        ("accept", None, {5: -3}, {}, {6: "merged"}),
    ])
    fate = {g: _fate_of(g, rec, 300, 2) for g in range(6)}
    assert fate[0][:3] == ("rejected", "radial 0.092 m > 0.080", 1)
    assert fate[1][:3] == ("died in phase 1", "too small (120 inliers < 300)", 0)
    assert fate[2][:3] == ("drifted", "onto the background", 0)
    assert fate[3][0] == "never started" and fate[3][3] == 0
    assert fate[4][0] == "accepted" and fate[4][3] == 1
    assert fate[5][0] == "merged"


def test_an_instance_gone_at_acceptance_was_merged_or_left_on_one_plane():
    # proposals 3 and 4 pass the last checks; at acceptance 3 is gone into 5's mask (the accept
    # event names it in that instance's ``merged``), 4 is gone with no such record: the planar drop
    rec = FateRecorder(np.zeros((1, 3)), np.zeros(1, np.int64))
    rec.labels = np.array([0, 1, 2])
    stages = [("init", None, {3: 0, 4: 1, 5: 2}), ("estep", 0, {3: 0, 4: 1, 5: 2}, {3: 900, 4: 900, 5: 900}),
              ("removal", 0, {3: 0, 4: 1, 5: 2}), ("checks", 0, {3: 0, 4: 1, 5: 2}, {}, {3: "", 4: "", 5: ""}),
              ("reject", 0, {3: 0, 4: 1, 5: 2})]
    rec.stages = [_Stage(*s) for s in stages]
    rec("accept", scene=None, episode=0, step=None, accepted=[{"id": 5, "merged": [3]}])
    assert _fate_of(0, rec, 300, 1)[:2] == ("merged", "its instance's surface lay on a more confident instance's")
    assert _fate_of(1, rec, 300, 1)[:2] == ("rejected", "its completed mask lay on one plane")
    assert _fate_of(2, rec, 300, 1)[0] == "accepted" and rec.accepted_ids == [5]


def test_a_later_episode_gives_the_fate_and_says_which_episode():
    # object 0: removed in phase 2 of episode 0, then a new proposal on it dies in phase 1 of
    # episode 1; object 1: accepted in episode 0
    def stage(event, step, on, inliers=None, episode=0):
        return _Stage(event, step, on, inliers or {}, {}, episode)

    rec = FateRecorder(np.zeros((1, 3)), np.zeros(1, np.int64))
    rec.stages = [
        stage("init", None, {0: 0, 1: 1}),
        stage("estep", 0, {0: 0, 1: 1}, {0: 900, 1: 900}),
        stage("removal", 0, {0: 0, 1: 1}),
        stage("checks", 0, {0: 0, 1: 1}),
        stage("reject", 0, {0: 0, 1: 1}),
        stage("estep", 1, {0: 0, 1: 1}, {0: 200, 1: 900}),
        stage("removal", 1, {1: 1}),
        stage("checks", 1, {1: 1}),
        stage("reject", 1, {1: 1}),
        stage("accept", None, {1: -3}),
        stage("init", None, {7: 0}, episode=1),
        stage("estep", 0, {7: 0}, {7: 150}, episode=1),
        stage("removal", 0, {}, episode=1),
        stage("accept", None, {}, episode=1),
    ]
    assert _fate_of(0, rec, 300, 1) == ("died in phase 1", "too small (150 inliers < 300)", 0, 2, 1)
    assert _fate_of(1, rec, 300, 1) == ("accepted", "", 1, 1, 0)
    assert _fate_of(2, rec, 300, 1)[0] == "never started" and _fate_of(2, rec, 300, 1)[4] is None


@pytest.fixture(scope="module")
def prior(tmp_path_factory):
    return make_sphere_prior(tmp_path_factory.mktemp("sphere"))


def test_explain_accepts_the_spheres_and_counts_their_crops(prior, tmp_path):
    pts, nrm, inst = sphere_scene(THREE_SPHERES)
    seg, fates = explain({"points": pts, "normals": nrm, "instance": inst}, priors=(prior,),
                         preset={"init_count": [60]})
    assert [f.instance for f in fates] == [0, 1, 2]
    for f in fates:
        assert f.fate == "accepted" and f.iou > 0.5 and f.started >= 1 and f.points == np.count_nonzero(inst == f.instance)
        assert f.episode == 0
    summary = summarise(fates)
    assert summary["accepted"] == 3 and sum(summary[k] for k in FATES) == 3 and summary["median_iou"] > 0.5
    assert "| 0 |" in format_fates(fates, "spheres") and len(seg) >= 3
    with pytest.raises(ValueError, match="`scene` must carry ground truth"):
        explain({"points": pts, "normals": nrm}, priors=(prior,))


def test_explain_command_writes_the_fates(prior, tmp_path, capsys, monkeypatch):
    # the analytic sphere prior is a Python object, not a weight file: hand it to the command
    monkeypatch.setattr("efem_np.segmentation.load_priors", lambda priors: ([prior], ["sphere"]))
    pts, nrm, inst = sphere_scene(THREE_SPHERES)
    scene = tmp_path / "scene_000.npz"
    np.savez(scene, points=pts, normals=nrm, instance=inst, semantic=(inst >= 0).astype(np.int32),
             category=np.array("sphere"))
    out = tmp_path / "fates" / "f.json"
    assert main(["explain", str(scene), "--set", "init_count=[60]",
                 "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| accepted |" in text and json.loads(text.strip().splitlines()[-1])["accepted"] == 3
    assert [o["fate"] for o in json.loads(out.read_text())["scenes"][0]["objects"]] == ["accepted"] * 3
    assert main(["explain", str(tmp_path / "missing.npz")]) == 2


def test_explain_command_writes_results_that_eval_scores(prior, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("efem_np.segmentation.load_priors", lambda priors: ([prior], ["sphere"]))
    pts, nrm, inst = sphere_scene(THREE_SPHERES)
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    np.savez(scenes / "scene_000.npz", points=pts, normals=nrm, instance=inst,
             semantic=(inst >= 0).astype(np.int32), category=np.array("sphere"))
    results = tmp_path / "results"
    assert main(["explain", str(scenes / "scene_000.npz"), "--set", "init_count=[60]",
                 "--out-dir", str(results)]) == 0
    capsys.readouterr()
    saved = np.load(results / "scene_000.result.npz")
    assert saved["masks"].shape[1] == len(pts) and len(saved["scores"]) >= 3
    assert main(["eval", "--gt", str(scenes), "--pred", str(results), "--class-agnostic"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["mean"]["ap50"] == 1.0
    # checked before any solve: a file where the folder should be, and two scenes of one name
    other = tmp_path / "other"
    other.mkdir()
    np.savez(other / "scene_000.npz", points=pts, normals=nrm, instance=inst)
    assert main(["explain", str(scenes / "scene_000.npz"), "--out-dir", str(results / "scene_000.result.npz")]) == 2
    assert main(["explain", str(scenes / "scene_000.npz"), str(other / "scene_000.npz"),
                 "--out-dir", str(tmp_path / "twice")]) == 2
    assert "scene_000.result.npz" in capsys.readouterr().err and not (tmp_path / "twice").exists()


def _mask_quality():
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "tools" / "mask_quality.py"
    spec = importlib.util.spec_from_file_location("mask_quality", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_mask_quality_matches_and_duplicates_by_hand():
    mq = _mask_quality()
    instance = np.array([0] * 10 + [1] * 10 + [-1] * 5)
    a = np.zeros(25, bool)
    a[:8] = True                       # 8 of object 0: IoU 0.8, recall 0.8, precision 1
    b = np.zeros(25, bool)
    b[10:20] = True
    b[20:25] = True                    # all of object 1 and 5 background: IoU 10/15
    c = np.zeros(25, bool)
    c[2:6] = True                      # inside a: shares all of its 4 points with it
    masks = np.array([a, b, c])
    got = mq.object_matches(instance, masks)
    assert got[0] == pytest.approx((0.8, 0.8, 1.0)) and got[1] == pytest.approx((10 / 15, 1.0, 10 / 15))
    assert mq.duplicates(instance, masks) == (1, 1)   # (a, c) share c; a and c both lie on object 0
    assert mq.duplicates(instance, masks[:2]) == (0, 0)
