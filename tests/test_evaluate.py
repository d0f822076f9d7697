"""ScanNet-style AP (docs/method.md §4) against cases computed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from efem_np.evaluation import IOU_THRESHOLDS, average_precision, evaluate, evaluate_files, format_table, pair_files
from efem_np.io import write_result, write_scene

N = 1000


def _gt(sizes, n=N, categories=("mug",), classes=None):
    """A scene whose objects are consecutive runs of points of the given sizes; the rest background."""
    instance = np.full(n, -1, np.int32)
    semantic = np.zeros(n, np.int32)
    start = 0
    for k, s in enumerate(sizes):
        instance[start:start + s] = k
        semantic[start:start + s] = 1 if classes is None else classes[k]
        start += s
    return {"instance": instance, "semantic": semantic, "categories": list(categories)}


def _pred(masks, scores, cats=None):
    masks = np.asarray(masks, bool).reshape(-1, N)
    return {"masks": masks, "scores": np.asarray(scores, float),
            "categories": cats if cats is not None else ["mug"] * len(masks)}


def _mask(start, stop):
    m = np.zeros(N, bool)
    m[start:stop] = True
    return m


def test_thresholds_are_the_authors_nine():
    np.testing.assert_allclose(IOU_THRESHOLDS, [0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9])


def test_perfect_prediction_scores_one():
    gt = _gt([200, 300])
    r = evaluate([gt], [_pred([_mask(0, 200), _mask(200, 500)], [0.9, 0.8])])
    assert (r["ap"], r["ap50"], r["ap25"]) == pytest.approx((1.0, 1.0, 1.0))
    assert r["classes"]["mug"]["n_gt"] == 2


def test_no_prediction_scores_zero():
    r = evaluate([_gt([200, 300])], [_pred(np.zeros((0, N)), [])])
    assert (r["ap"], r["ap50"], r["ap25"]) == (0.0, 0.0, 0.0)


def test_merge_of_two_equal_objects():
    # IoU with either object is exactly 200/400 = 0.5: not > 0.5, so nothing matches from 0.5 up.
    # At 0.25 it matches the first object (TP, precision 1) and the second is missed: recall 1/2,
    # and the area under the single point (r 0.5, p 1) is 0.5.
    r = evaluate([_gt([200, 200])], [_pred([_mask(0, 400)], [1.0])])
    assert r["ap50"] == 0.0 and r["ap"] == 0.0
    assert r["ap25"] == pytest.approx(0.5)


def test_merge_of_a_large_and_a_small_object():
    # IoU with the 300-point object is 300/400 = 0.75: a match at 0.50 ... 0.70 (AP 0.5 each, one
    # of two objects found), none at 0.75 (strict) and above, so AP = 5 * 0.5 / 9.
    r = evaluate([_gt([300, 100])], [_pred([_mask(0, 400)], [1.0])])
    assert r["ap50"] == pytest.approx(0.5)
    assert r["ap"] == pytest.approx(2.5 / 9)
    assert r["classes"]["mug"]["ap_per_iou"][0.75] == 0.0


def test_mask_quality_of_each_object_by_hand():
    # object 0 (0-199): best mask 0-150 + 200-250 (IoU 150/250, recall 0.75, precision 0.75) rather
    # than the low-confidence 0-100 (IoU 0.5, recall 0.5, precision 1); object 1 (200-399): 200-400
    # with 50 points of the other mask's overlap not counted twice; object 2 (400-599): nothing.
    gt = _gt([200, 200, 200])
    a = _mask(0, 150) | _mask(200, 250)
    r = evaluate([gt], [_pred([a, _mask(0, 100), _mask(250, 400)], [0.9, 0.1, 0.5])])
    q = r["classes"]["mug"]["mask_quality"]
    assert q[0] == pytest.approx((0.6, 0.75, 0.75))
    assert q[1] == pytest.approx((0.75, 0.75, 1.0))
    assert q[2] == (0.0, 0.0, 0.0)
    m = r["masks"]
    assert (m["matched"], m["objects"]) == (2, 3)
    assert (m["recall"], m["precision"], m["iou"]) == pytest.approx((0.75, 0.875, 0.675))


def test_mask_quality_with_nothing_matched_is_nan():
    r = evaluate([_gt([200])], [_pred(np.zeros((0, N)), [])])
    assert (r["masks"]["matched"], r["masks"]["objects"]) == (0, 1) and math.isnan(r["masks"]["recall"])


def test_duplicate_prediction():
    # Object 0 is predicted twice (0.9 then 0.95 in file order), object 1 once (0.8). The first
    # match takes 0.9, the second raises object 0's score to 0.95 and leaves a FP at 0.9.
    # Sorted: 0.8 T, 0.9 F, 0.95 T -> (p, r) = (2/3, 1), (1/2, 1/2), (1, 1/2), then (1, 0):
    # AP = 2/3 * 1/4 + 1/2 * 1/4 + 1 * 1/4 + 1 * 1/4 = 19/24.
    gt = _gt([200, 200])
    r = evaluate([gt], [_pred([_mask(0, 200), _mask(0, 200), _mask(200, 400)], [0.9, 0.95, 0.8])])
    assert r["ap50"] == pytest.approx(19 / 24)
    assert r["ap"] == pytest.approx(19 / 24)


@pytest.mark.parametrize("tp_score, fp_score, expected", [(0.9, 0.1, 1.0), (0.1, 0.9, 0.25)])
def test_confidence_order(tp_score, fp_score, expected):
    # One object, one correct and one wrong prediction. Ranked first, the correct one gives the
    # point (r 1, p 1): AP 1. Ranked second: (p, r) = (1/2, 1), (0, 0), (1, 0): AP = 1/2 * 1/2.
    gt = _gt([200])
    r = evaluate([gt], [_pred([_mask(0, 200), _mask(500, 700)], [tp_score, fp_score])])
    assert r["ap50"] == pytest.approx(expected)


def test_small_predictions_are_ignored():
    gt = _gt([200])
    r = evaluate([gt], [_pred([_mask(0, 200), _mask(500, 599)], [0.5, 0.9])])
    assert r["ap"] == 1.0
    assert r["classes"]["mug"]["n_pred"] == 1


def test_small_object_is_not_counted_but_excuses_its_prediction():
    # Object 1 has 80 points (< 100): not ground truth, but the prediction covering it (IoU 80/120)
    # is no false positive at 0.5. At 0.7 it no longer matches and becomes one.
    gt = _gt([200, 80])
    pred = _pred([_mask(0, 200), _mask(200, 320)], [0.5, 0.9])
    r = evaluate([gt], [pred])
    assert r["classes"]["mug"]["n_gt"] == 1
    assert r["ap50"] == 1.0
    assert r["classes"]["mug"]["ap_per_iou"][0.7] == pytest.approx(0.25)


def test_every_unmatched_prediction_is_a_false_positive():
    # no void discount: a prediction lying on background only is a FP
    gt = _gt([200])
    r = evaluate([gt], [_pred([_mask(0, 200), _mask(600, 800)], [0.9, 0.95])])
    assert r["ap50"] == pytest.approx(0.25)


def test_scenes_are_pooled_per_class():
    # scene 1 perfect, scene 2 one FP ranked above its TP: pooled, not averaged per scene
    gts = [_gt([200]), _gt([200])]
    preds = [_pred([_mask(0, 200)], [0.5]), _pred([_mask(0, 200), _mask(600, 800)], [0.4, 0.6])]
    r = evaluate(gts, preds)
    # sorted 0.4 T, 0.5 T, 0.6 F -> (2/3, 1), (1/2, 1/2), (0, 0), (1, 0)
    expected = 2 / 3 * 0.25 + 0.5 * 0.5 + 0.0
    assert r["ap50"] == pytest.approx(expected)


def test_categories_must_agree_unless_class_agnostic():
    gt = _gt([200, 200], categories=("bowl", "mug"), classes=[1, 2])
    pred = _pred([_mask(0, 200), _mask(200, 400)], [0.9, 0.8], cats=["mug", "mug"])
    r = evaluate([gt], [pred])
    assert r["classes"]["bowl"]["ap50"] == 0.0
    # for class mug, the mask on the bowl is a FP ranked above the TP: 1/2 * 1/2, as in confidence order
    assert r["classes"]["mug"]["ap50"] == pytest.approx(0.25)
    assert r["ap50"] == pytest.approx(0.125)  # the mean over the two classes
    assert evaluate([gt], [pred], class_agnostic=True)["ap50"] == 1.0


def test_class_without_ground_truth_is_left_out():
    gt = _gt([200])
    pred = _pred([_mask(0, 200), _mask(600, 800)], [0.9, 0.8], cats=["mug", "chair"])
    r = evaluate([gt], [pred])
    assert set(r["classes"]) == {"mug"} and r["ap"] == 1.0


def test_average_precision_without_examples_is_zero():
    assert average_precision([], [], 3) == 0.0


def test_no_ground_truth_gives_nan():
    r = evaluate([_gt([])], [_pred([_mask(0, 200)], [0.9])])
    assert math.isnan(r["ap"])


def test_bad_prediction_shapes_are_refused():
    gt = _gt([200])
    with pytest.raises(ValueError, match=r"`masks` must be \(K, 1000\)"):
        evaluate([gt], [{"masks": np.zeros((1, 10), bool), "scores": [1.0]}])
    with pytest.raises(ValueError, match="`scores` must have one entry per mask"):
        evaluate([gt], [{"masks": np.zeros((2, N), bool), "scores": [1.0]}])
    with pytest.raises(ValueError, match="same length"):
        evaluate([gt], [])


def _write_pair(folder, name, gt, pred, setup="z"):
    pts = np.random.default_rng(0).normal(size=(N, 3)).astype(np.float32)
    (folder / "gt").mkdir(exist_ok=True)
    (folder / "pred").mkdir(exist_ok=True)
    write_scene(folder / "gt" / f"{name}.npz", points=pts, instance=gt["instance"], semantic=gt["semantic"],
                category=gt["categories"][0], setup=setup, seed=0)
    k = len(pred["masks"])
    labels = np.full(N, -1, np.int32)
    for i in range(k):
        labels[pred["masks"][i]] = i
    write_result(folder / "pred" / f"{name}.result.npz", labels=labels, masks=pred["masks"],
                 scores=pred["scores"].astype(np.float32), categories=np.array(pred["categories"]),
                 rotations=np.tile(np.eye(3), (k, 1, 1)), translations=np.zeros((k, 3)), scales=np.ones(k),
                 bbox_extents=np.ones((k, 3)))


def test_evaluate_files_pairs_by_name_and_groups_by_setup(tmp_path):
    _write_pair(tmp_path, "scene_000", _gt([200, 200]), _pred([_mask(0, 200), _mask(200, 400)], [0.9, 0.8]))
    _write_pair(tmp_path, "scene_001", _gt([200, 200]), _pred([_mask(0, 400)], [1.0]), setup="pile")
    pairs = pair_files(tmp_path / "gt", tmp_path / "pred")
    assert [(g.name, p.name) for g, p in pairs] == [("scene_000.npz", "scene_000.result.npz"),
                                                    ("scene_001.npz", "scene_001.result.npz")]
    res = evaluate_files(tmp_path / "gt", tmp_path / "pred")
    by_setup = {g["setup"]: g for g in res["groups"]}
    assert by_setup["z"]["ap"] == 1.0 and by_setup["pile"]["ap25"] == pytest.approx(0.5)
    assert res["mean"]["ap50"] == pytest.approx(0.5)
    # the merged mask has IoU 0.5 with each object: matched at 0.5 (the summary's >=), recall 1, precision 0.5
    assert by_setup["pile"]["masks"] == pytest.approx({"matched": 2, "objects": 2, "recall": 1.0, "precision": 0.5,
                                                       "iou": 0.5})
    assert "| mug | pile | 1 | 0.000 | 0.000 | 0.500 | 1.00 / 0.50 (2/2) |" in format_table(res).splitlines()


def test_missing_prediction_is_an_error(tmp_path):
    _write_pair(tmp_path, "scene_000", _gt([200]), _pred([_mask(0, 200)], [0.9]))
    _write_pair(tmp_path, "scene_001", _gt([200]), _pred([_mask(0, 200)], [0.9]))
    (tmp_path / "pred" / "scene_001.result.npz").unlink()
    with pytest.raises(FileNotFoundError, match="no prediction for 1 of 2"):
        pair_files(tmp_path / "gt", tmp_path / "pred")


def test_two_folders_with_the_same_inner_names_are_refused(tmp_path):
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        np.savez(tmp_path / sub / "scene_000.npz", points=np.zeros((1, 3)))
    with pytest.raises(ValueError, match="both hold 'scene_000'"):
        pair_files([tmp_path / "a", tmp_path / "b"], [tmp_path / "a", tmp_path / "b"])
