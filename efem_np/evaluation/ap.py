"""ScanNet-style instance segmentation AP, as the EFEM authors compute it (docs/method.md §4).

- IoU thresholds 0.50, 0.55, ..., 0.90; **AP** is their mean, **AP50** and **AP25** are the APs at
  0.5 and 0.25.
- Predicted masks with fewer than `min_region_size` (100) points are dropped. Ground-truth
  instances that small are not counted, but a prediction that matches one is not a false positive.
- Matching per threshold, greedy: ground-truth instances in index order, each over its overlapping
  predictions in file order, skipping predictions already used; a prediction matches when its IoU is
  strictly greater than the threshold. The first match is a true positive with that prediction's
  confidence; a further match of the same instance is a false positive with the lower of the two
  confidences (the instance keeps the higher). Every prediction that matches nothing is a false
  positive (no void discount: the authors run the script without ``--scannet_flag``), except on
  ScanNet ground truth: a scene that carries ``void`` (per point: no object of the benchmark's
  instance classes there, as `efem_np.scannet.read_scannet_scene` marks walls, floors and
  unannotated points) is scored as ScanNet's own script and the authors' ScanNet evaluation
  (``--scannet_flag``) score it. An unmatched prediction is then no false positive when more
  than the IoU threshold of its points lie on void or on ground-truth objects of its class too
  small to count.
- AP is ScanNet's precision-recall area: precision and recall at each distinct confidence, the
  point (recall 0, precision 1) appended, and ``sum(p_i * (r_{i-1} - r_{i+1}) / 2)``.
- **Mask quality**, beside AP: each ground-truth instance's best prediction of its class (highest
  IoU, whatever its confidence) gives its IoU, recall (share of the object covered) and precision
  (share of the mask on the object); `mask_summary` takes their medians over the instances matched
  at IoU 0.5. A mask that leaves out a handle shows in its recall, one that takes in the table in
  its precision.
- Per class, the matches of all scenes are pooled; the class APs are averaged with `nanmean` (a
  class without ground truth is NaN; with ground truth and no prediction, 0).

Examples
--------
>>> from efem_np.evaluation import evaluate
>>> gt = {"instance": instance, "semantic": semantic, "categories": ["mug"]}      # doctest: +SKIP
>>> pred = {"masks": masks, "scores": scores, "categories": ["mug"] * len(masks)}  # doctest: +SKIP
>>> evaluate([gt], [pred])["ap50"]                                                # doctest: +SKIP
>>> evaluate([gt], [efem_np.segment(points, normals)])["ap"]                      # doctest: +SKIP

Reading result files and pairing them with their scenes is `efem_np.evaluation.files`.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["IOU_THRESHOLDS", "MIN_REGION_SIZE", "average_precision", "precision_recall", "evaluate", "mask_summary",
           "format_masks"]

IOU_THRESHOLDS = np.arange(0.5, 0.95, 0.05)
"""The nine thresholds AP averages over (0.50 ... 0.90, as ``np.arange(0.5, 0.95, 0.05)``)."""

MIN_REGION_SIZE = 100
AGNOSTIC = "object"


def precision_recall(y_true, y_score, hard_false_negatives: int):
    """ScanNet's precision-recall points, the ones `average_precision` integrates.

    Parameters
    ----------
    y_true : (M,) bool or int
        1 for a true positive, 0 for a false positive, one entry per matched or unmatched prediction.
    y_score : (M,) float
        Their confidences.
    hard_false_negatives : int
        Ground-truth instances no prediction matched.

    Returns
    -------
    precision, recall : (P + 1,) float64
        At each of the P distinct confidences, in increasing order (the detections are the
        predictions at or above it), then the point (recall 0, precision 1) that ScanNet appends.
    thresholds : (P + 1,) float64
        The distinct confidences, increasing, then ``inf`` for the appended point.
    """
    y_true = np.asarray(y_true, np.float64)
    y_score = np.asarray(y_score, np.float64)
    order = np.argsort(y_score, kind="stable")
    y_score_sorted, y_true_sorted = y_score[order], y_true[order]
    cumsum = np.cumsum(y_true_sorted)
    _, unique_idx = np.unique(y_score_sorted, return_index=True)
    n_pr = len(unique_idx) + 1
    n_examples = len(y_score_sorted)
    n_true = cumsum[-1] if len(cumsum) else 0.0
    precision, recall = np.zeros(n_pr), np.zeros(n_pr)
    cumsum = np.append(cumsum, 0.0)  # so index -1 (the lowest threshold) reads 0
    for k, i in enumerate(unique_idx):
        # predictions at or above this confidence are the detections
        below = cumsum[i - 1]
        tp = n_true - below
        fp = n_examples - i - tp
        fn = below + hard_false_negatives
        precision[k] = tp / (tp + fp)
        recall[k] = tp / (tp + fn) if tp + fn > 0 else 0.0
    precision[-1], recall[-1] = 1.0, 0.0
    thresholds = np.append(y_score_sorted[unique_idx], np.inf)
    return precision, recall, thresholds


def average_precision(y_true, y_score, hard_false_negatives: int) -> float:
    """ScanNet's precision-recall area.

    Parameters
    ----------
    y_true : (M,) bool or int
        1 for a true positive, 0 for a false positive, one entry per matched or unmatched prediction.
    y_score : (M,) float
        Their confidences.
    hard_false_negatives : int
        Ground-truth instances no prediction matched.

    Returns
    -------
    float
        ``sum(p_i * (r_{i-1} - r_{i+1}) / 2)`` over the points of `precision_recall`.
    """
    precision, recall, _ = precision_recall(y_true, y_score, hard_false_negatives)
    r = np.concatenate([[recall[0]], recall, [0.0]])
    widths = np.convolve(r, [-0.5, 0, 0.5], "valid")
    return float(np.dot(precision, widths))


def _prediction_fields(pred):
    """The fields AP reads, of a `Segmentation` or a prediction dict (a dict as it is)."""
    from ..segmentation import Segmentation

    if isinstance(pred, Segmentation):
        return {"masks": pred.masks, "scores": pred.scores, "categories": pred.categories}
    return pred


def _scene_instances(gt: dict, class_agnostic: bool):
    """Ground-truth instances of one scene: (instance id, class name, point count) per instance."""
    instance = np.asarray(gt["instance"])
    semantic = np.asarray(gt["semantic"])
    cats = list(gt.get("categories") or [gt["category"]])
    ids, counts = np.unique(instance[instance >= 0], return_counts=True)
    out = []
    for i, c in zip(ids, counts):
        if class_agnostic:
            out.append((int(i), AGNOSTIC, int(c)))
            continue
        sem = semantic[instance == i]
        s = int(np.bincount(sem).argmax())
        if s >= 1:  # an instance labelled background is not an object to find
            out.append((int(i), cats[s - 1], int(c)))
    return out


def _check_pair(gt: dict, pred: dict, where: str):
    n = len(np.asarray(gt["instance"]))
    masks = np.asarray(pred["masks"])
    if masks.ndim != 2 or masks.shape[1] != n:
        raise ValueError(f"{where}: the prediction's `masks` must be (K, {n}) (one row per instance, one column "
                         f"per scene point); got shape {masks.shape}")
    scores = np.asarray(pred["scores"], np.float64).reshape(-1)
    if len(scores) != len(masks):
        raise ValueError(f"{where}: `scores` must have one entry per mask ({len(masks)}); got {len(scores)}")
    cats = pred.get("categories")
    cats = [AGNOSTIC] * len(masks) if cats is None else [str(c) for c in np.asarray(cats).reshape(-1)]
    if len(cats) != len(masks):
        raise ValueError(f"{where}: `categories` must have one entry per mask ({len(masks)}); got {len(cats)}")
    return masks.astype(bool), scores, cats


def _match_scene(gt: dict, masks, scores, cats, class_agnostic: bool, min_region_size: int):
    """Per class: the GT instances and the predictions with their intersections, ScanNet's association."""
    instance = np.asarray(gt["instance"])
    void = np.asarray(gt["void"], bool) if gt.get("void") is not None else None
    gts = _scene_instances(gt, class_agnostic)
    k_max = int(instance.max()) + 1 if len(instance) and instance.max() >= 0 else 0
    per_class = {}
    for name in {c for _, c, _ in gts} | {AGNOSTIC if class_agnostic else c for c in cats}:
        per_class[name] = {"gt": [(i, n) for i, c, n in gts if c == name], "pred": []}
    for k in range(len(masks)):
        name = AGNOSTIC if class_agnostic else cats[k]
        size = int(masks[k].sum())
        if size < min_region_size:
            continue
        inter = np.bincount(instance[masks[k]] + 1, minlength=k_max + 1)[1:]
        on_void = int(np.count_nonzero(void[masks[k]])) if void is not None else None
        per_class[name]["pred"].append((k, size, float(scores[k]), inter, on_void))
    return per_class


def _class_ap(scenes, th: float, min_region_size: int, curve: bool = False):
    """AP of one class at one IoU threshold over the scenes' (gt, pred) association lists.

    With `curve`, returns (AP, {precision, recall, thresholds} or None where there is no ground truth).
    """
    y_true, y_score, hard_fn = [], [], 0
    has_gt = has_pred = False
    for entry in scenes:
        gts = [(i, n) for i, n in entry["gt"] if n >= min_region_size]
        preds = entry["pred"]
        has_gt |= bool(gts)
        has_pred |= bool(preds)
        used = set()
        cur_true = [1.0] * len(gts)
        cur_score = [-math.inf] * len(gts)
        cur_match = [False] * len(gts)
        for g, (gi, gn) in enumerate(gts):
            found = False
            for k, pn, conf, inter, _ in preds:
                if k in used or inter[gi] == 0:
                    continue
                iou = inter[gi] / (gn + pn - inter[gi])
                if iou > th:
                    if cur_match[g]:
                        # a second match: the lower confidence becomes a false positive
                        lo, hi = min(cur_score[g], conf), max(cur_score[g], conf)
                        cur_score[g] = hi
                        cur_true.append(0.0)
                        cur_score.append(lo)
                        cur_match.append(True)
                    else:
                        found = True
                        cur_match[g] = True
                        cur_score[g] = conf
                        used.add(k)
            if not found:
                hard_fn += 1
        y_true += [t for t, m in zip(cur_true, cur_match) if m]
        y_score += [s for s, m in zip(cur_score, cur_match) if m]
        sizes = {i: n for i, n in entry["gt"]}  # small instances included: they excuse their matches
        for k, pn, conf, inter, on_void in preds:
            hit = any(inter[gi] / (sizes[gi] + pn - inter[gi]) > th for gi in sizes if inter[gi] > 0)
            if hit:
                continue
            if on_void is not None:
                # ScanNet's discount: what lies on void or on too-small objects of the class is ignored
                ignored = on_void + sum(int(inter[gi]) for gi, n in sizes.items() if n < min_region_size)
                if ignored / pn > th:
                    continue
            y_true.append(0.0)
            y_score.append(conf)
    if has_gt and has_pred:
        ap = average_precision(y_true, y_score, hard_fn)
    else:
        ap = 0.0 if has_gt else math.nan
    if not curve:
        return ap
    if not has_gt:
        return ap, None
    # with ground truth and no prediction: the single point (recall 0, precision 1), AP 0
    p, r, t = precision_recall(y_true, y_score, hard_fn) if has_pred else precision_recall([], [], hard_fn)
    return ap, {"precision": p, "recall": r, "thresholds": t}


def _mask_quality(scenes, min_region_size: int) -> list:
    """(IoU, recall, precision) of every counted ground-truth instance's best prediction of its class.

    Best means highest IoU, whatever its confidence; an instance nothing overlaps gets zeros. This
    says how whole and how clean the masks are, which AP mixes with the confidences' order.
    """
    out = []
    for entry in scenes:
        for gi, gn in entry["gt"]:
            if gn < min_region_size:
                continue
            best = (0.0, 0.0, 0.0)
            for _, pn, _, inter, _ in entry["pred"]:
                hit = float(inter[gi])
                if hit and hit / (gn + pn - hit) > best[0]:
                    best = (hit / (gn + pn - hit), hit / gn, hit / pn)
            out.append(best)
    return out


def mask_summary(quality, iou: float = 0.5) -> dict:
    """Median recall, precision and IoU of the instances whose best prediction has IoU of at least `iou`.

    Parameters
    ----------
    quality : list of (IoU, recall, precision)
        One per ground-truth instance (``evaluate``'s ``mask_quality`` of a class, or several joined).
    iou : float

    Returns
    -------
    dict
        ``matched`` and ``objects`` (counts), ``recall``, ``precision``, ``iou`` (medians over the
        matched; NaN when none is).
    """
    q = np.asarray(quality, np.float64).reshape(-1, 3)
    hit = q[q[:, 0] >= iou]
    med = (lambda c: float(np.median(hit[:, c])) if len(hit) else math.nan)
    return {"matched": int(len(hit)), "objects": int(len(q)), "recall": med(1), "precision": med(2), "iou": med(0)}


def format_masks(summary) -> str:
    """A `mask_summary` in one cell: "0.97 / 0.99 (13/16)", recall / precision (matched/objects)."""
    if not summary or not summary.get("objects"):
        return "-"
    if not summary["matched"]:
        return f"- (0/{summary['objects']})"
    return f"{summary['recall']:.2f} / {summary['precision']:.2f} ({summary['matched']}/{summary['objects']})"


def evaluate(gt_scenes, predictions, *, class_agnostic: bool = False,
             min_region_size: int = MIN_REGION_SIZE, curves: bool = False) -> dict:
    """AP, AP50 and AP25 of predictions against ground-truth scenes.

    Parameters
    ----------
    gt_scenes : list of dict
        Scene dicts (`efem_np.io.read_scene`): ``instance`` (N,), ``semantic`` (N,) and
        ``categories`` (or ``category``), semantic c >= 1 meaning ``categories[c - 1]``.
    predictions : list of dict or Segmentation
        One per scene, in the same order: an `efem_np.Segmentation` (of `efem_np.segment` or the
        baseline), or a dict of ``masks`` (K, N) bool, ``scores`` (K,) and ``categories`` (K,) str
        (the result-file contract). If any prediction has no categories (another tool's output),
        everything is scored class-agnostically, and ``notes`` says so.
    class_agnostic : bool
        Score every object against every prediction as one class (for methods that do not
        classify, on multi-category scenes).
    min_region_size : int
    curves : bool
        Also return each class's precision-recall points (for `efem_np.viz.plot_pr_curves`).

    Returns
    -------
    dict
        ``ap``, ``ap50``, ``ap25`` (class means), ``classes`` {name: {ap, ap50, ap25, ap_per_iou,
        n_gt, n_pred}}, ``scenes`` (count). With `curves`, each class also has ``pr``: {IoU
        threshold (0.25, 0.5, 0.55, ..., 0.9, rounded to 2 decimals): {``precision``, ``recall``,
        ``thresholds``}}, the arrays of `precision_recall`, whose area is that threshold's AP.
        ``class_agnostic``: whether it was scored so; ``notes``: list of str, what was assumed.
    """
    if len(gt_scenes) != len(predictions):
        raise ValueError(f"The parameters `gt_scenes` and `predictions` must have the same length; got "
                         f"{len(gt_scenes)} and {len(predictions)}")
    if isinstance(min_region_size, bool) or not isinstance(min_region_size, (int, np.integer)) or min_region_size < 0:
        raise ValueError(f"The parameter `min_region_size` must be a non-negative int; got {min_region_size!r}")
    if not isinstance(curves, (bool, np.bool_)):
        raise TypeError(f"The parameter `curves` must be a bool; got {type(curves).__name__}")
    predictions = [_prediction_fields(pred) for pred in predictions]
    notes = []
    unlabelled = sum(1 for pred in predictions if pred.get("categories") is None and len(np.asarray(pred["masks"])))
    if unlabelled and not class_agnostic:
        # A mask without a category can match no object of a named class: scoring it by class
        # would give AP 0 for a reason that has nothing to do with the masks.
        class_agnostic = True
        notes.append(f"{unlabelled} of {len(predictions)} predictions carry no `categories`: scored "
                     f"class-agnostically (every mask may match every object), as with --class-agnostic")
    by_class: dict = {}
    for s, (gt, pred) in enumerate(zip(gt_scenes, predictions)):
        masks, scores, cats = _check_pair(gt, pred, f"scene {s}")
        for name, entry in _match_scene(gt, masks, scores, cats, class_agnostic, min_region_size).items():
            by_class.setdefault(name, []).append(entry)
    classes = {}
    for name in sorted(by_class):
        scenes = by_class[name]
        n_gt = sum(sum(1 for _, n in e["gt"] if n >= min_region_size) for e in scenes)
        if n_gt == 0:
            continue  # predictions of a class absent from the ground truth: ScanNet gives NaN, skip it
        if curves:
            ths = [0.25] + [float(t) for t in IOU_THRESHOLDS]
            both = [_class_ap(scenes, th, min_region_size, curve=True) for th in ths]
            pr = {round(th, 2): c for th, (_, c) in zip(ths, both)}
            ap25, per_iou = both[0][0], [a for a, _ in both[1:]]
        else:
            per_iou = [_class_ap(scenes, float(th), min_region_size) for th in IOU_THRESHOLDS]
            ap25 = _class_ap(scenes, 0.25, min_region_size)
        classes[name] = {"ap": float(np.nanmean(per_iou)), "ap50": per_iou[0], "ap25": ap25,
                         "ap_per_iou": dict(zip([round(float(t), 2) for t in IOU_THRESHOLDS], per_iou)),
                         "n_gt": int(n_gt), "n_pred": int(sum(len(e["pred"]) for e in scenes)),
                         "mask_quality": _mask_quality(scenes, min_region_size)}
        classes[name]["masks"] = mask_summary(classes[name]["mask_quality"])
        if curves:
            classes[name]["pr"] = pr

    def mean(key):
        vals = [c[key] for c in classes.values()]
        return float(np.nanmean(vals)) if vals and not np.all(np.isnan(vals)) else math.nan

    every = [q for c in classes.values() for q in c["mask_quality"]]
    return {"ap": mean("ap"), "ap50": mean("ap50"), "ap25": mean("ap25"), "classes": classes,
            "masks": mask_summary(every),
            "scenes": len(gt_scenes), "class_agnostic": bool(class_agnostic), "notes": notes}
