"""Precision-recall points of the evaluator (`precision_recall`, `evaluate(curves=True)`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from efem_np.evaluation import IOU_THRESHOLDS, average_precision, evaluate, precision_recall

N = 1000


def _gt(sizes):
    instance = np.full(N, -1, np.int32)
    start = 0
    for k, s in enumerate(sizes):
        instance[start:start + s] = k
        start += s
    return {"instance": instance, "semantic": (instance >= 0).astype(np.int32), "categories": ["mug"]}


def _mask(start, stop):
    m = np.zeros(N, bool)
    m[start:stop] = True
    return m


def test_points_of_a_hand_computed_case():
    # 0.8 T, 0.9 F, 0.95 T (the duplicate-prediction case of test_evaluate): at thresholds
    # 0.8, 0.9, 0.95 the detections are 3, 2, 1 predictions -> (p, r) = (2/3, 1), (1/2, 1/2),
    # (1, 1/2), then ScanNet's appended (1, 0).
    p, r, t = precision_recall([1, 0, 1], [0.8, 0.9, 0.95], 0)
    np.testing.assert_allclose(p, [2 / 3, 1 / 2, 1, 1])
    np.testing.assert_allclose(r, [1, 1 / 2, 1 / 2, 0])
    np.testing.assert_array_equal(t, [0.8, 0.9, 0.95, np.inf])
    assert average_precision([1, 0, 1], [0.8, 0.9, 0.95], 0) == pytest.approx(19 / 24)


def test_hard_false_negatives_lower_the_recall():
    p, r, _ = precision_recall([1], [0.5], 3)
    np.testing.assert_allclose(p, [1, 1])
    np.testing.assert_allclose(r, [0.25, 0])


def test_no_examples_is_the_appended_point_only():
    p, r, t = precision_recall([], [], 2)
    assert (p.tolist(), r.tolist(), t.tolist()) == ([1.0], [0.0], [math.inf])


def test_evaluate_curves_match_the_aps_and_change_nothing_else():
    gt = _gt([200, 200])
    pred = {"masks": np.array([_mask(0, 200), _mask(0, 200), _mask(200, 400)]), "scores": np.array([0.9, 0.95, 0.8]),
            "categories": ["mug"] * 3}
    plain = evaluate([gt], [pred])
    with_curves = evaluate([gt], [pred], curves=True)
    cls = with_curves["classes"]["mug"]
    pr = cls.pop("pr")
    assert with_curves == plain                                   # backward compatible
    assert set(pr) == {0.25} | {round(float(t), 2) for t in IOU_THRESHOLDS}
    np.testing.assert_allclose(pr[0.5]["recall"], [1, 1 / 2, 1 / 2, 0])
    for th, c in pr.items():
        r = np.concatenate([[c["recall"][0]], c["recall"], [0.0]])
        area = float(np.dot(c["precision"], np.convolve(r, [-0.5, 0, 0.5], "valid")))
        assert area == pytest.approx(cls["ap25"] if th == 0.25 else cls["ap_per_iou"][th])


def test_curve_without_predictions_and_argument_check():
    res = evaluate([_gt([200])], [{"masks": np.zeros((0, N), bool), "scores": np.zeros(0)}], curves=True)
    c = res["classes"]["mug"]["pr"][0.5]
    assert c["precision"].tolist() == [1.0] and c["recall"].tolist() == [0.0]
    with pytest.raises(TypeError, match="`curves` must be a bool"):
        evaluate([_gt([200])], [{"masks": np.zeros((0, N), bool), "scores": np.zeros(0)}], curves="yes")
