"""From a set's scenes and method records to its table row: AP per set and method, and the means.

A failed method run counts as a scene with no detections; a row gives the median seconds over its
scenes and the largest peak memory.
"""

from __future__ import annotations

import math

import numpy as np

from .._errors import one_line
from .suite import METHODS, SOURCES, BenchSet

__all__ = ["evaluate_set", "set_row", "means"]


def _empty_prediction(n: int) -> dict:
    return {"masks": np.zeros((0, n), bool), "scores": np.zeros(0, np.float32), "categories": np.zeros(0, str)}


def evaluate_set(bset: BenchSet, scene_paths: list, scene_recs: list, method_recs: list) -> dict:
    """`efem_np.evaluation.evaluate` of one method on one set, precision-recall points included (the
    set's row takes its AP numbers, its pictures the curves); failed method runs count as scenes
    with no detections, and a result file that cannot be read marks its record failed.
    """
    from ..evaluation import evaluate
    from ..io import read_result, read_scene

    scenes, preds = [], []
    for path, srec, mrec in zip(scene_paths, scene_recs, method_recs):
        if srec.get("status") != "ok":
            continue
        scene = read_scene(path)
        scenes.append(scene)
        if mrec.get("status") == "ok":
            try:
                r = read_result(mrec["result"])
                preds.append({"masks": r["masks"], "scores": r["scores"], "categories": r["categories"]})
                continue
            except (ValueError, FileNotFoundError) as exc:
                mrec.update(status="failed", error=one_line(exc, with_type=True))
        preds.append(_empty_prediction(len(scene["points"])))
    if not scenes:
        return {"ap": math.nan, "ap50": math.nan, "ap25": math.nan}
    return evaluate(scenes, preds, class_agnostic=bset.class_agnostic, curves=True)


def set_row(bset: BenchSet, method: str, label: str, scene_recs, method_recs, prior_note: str, evaluation) -> dict:
    """The set's table row of one method; `evaluation` is `evaluate_set`'s (None with a prior note)."""
    ok_scenes = [r for r in scene_recs if r.get("status") == "ok"]
    row = {"source": bset.source, "set": bset.name, "category": bset.category, "setup": bset.setup,
           "method": method, "label": label, "scenes": len(ok_scenes),
           "scenes_failed_to_generate": len(scene_recs) - len(ok_scenes),
           "class_agnostic": bset.class_agnostic, "ap": None, "ap50": None, "ap25": None, "masks": None,
           "median_seconds": None, "peak_rss_mib": None, "failed": 0, "errors": [], "notes": []}
    objs = [r["n_objects"] for r in ok_scenes]
    pts = [r["n_points"] for r in ok_scenes]
    if objs:
        row["objects_per_scene"] = [min(objs), max(objs)]
        row["median_points"] = int(np.median(pts))
    if row["scenes_failed_to_generate"]:
        errs = sorted({r.get("error", "?") for r in scene_recs if r.get("status") != "ok"})
        row["notes"].append(f"{row['scenes_failed_to_generate']} of {len(scene_recs)} scenes could not be made "
                            f"({errs[0]})")
    if prior_note:
        row["status"] = "no prior"
        row["notes"].insert(0, prior_note)
        return row
    ran = [m for s, m in zip(scene_recs, method_recs) if s.get("status") == "ok"]
    row.update({k: evaluation[k] for k in ("ap", "ap50", "ap25")})
    row["masks"] = evaluation.get("masks")
    good = [m for m in ran if m.get("status") == "ok"]
    row["failed"] = len(ran) - len(good)
    row["errors"] = sorted({m.get("error", "?") for m in ran if m.get("status") != "ok"})
    if good:
        row["median_seconds"] = float(np.median([m["seconds"] for m in good]))
        peaks = [m["peak_rss_mib"] for m in good if m.get("peak_rss_mib") is not None]
        row["peak_rss_mib"] = max(peaks) if peaks else None
        row["median_cpu_seconds"] = float(np.median([m.get("cpu_seconds", math.nan) for m in good]))
    if not ok_scenes:
        row["status"] = "no scenes"
    elif not good:
        row["status"] = "failed"
    else:
        row["status"] = "ok" if not row["failed"] else "partial"
    if row["failed"]:
        row["notes"].append(f"{row['failed']} of {len(ran)} failed, counted as no detections ({row['errors'][0]})")
    if bset.class_agnostic:
        row["notes"].append("class-agnostic")
    return row


def means(rows: list) -> list:
    """Per source and method: the mean AP / AP50 / AP25 over the sets that have numbers."""
    out = []
    for source in SOURCES:
        for method in METHODS:
            sel = [r for r in rows if r["source"] == source and r["method"] == method]
            have = [r for r in sel if r["ap"] is not None and not (isinstance(r["ap"], float) and math.isnan(r["ap"]))]
            if not sel:
                continue
            out.append({"source": source, "method": method, "sets": len(have), "of": len(sel),
                        **{k: (float(np.mean([r[k] for r in have])) if have else None)
                           for k in ("ap", "ap50", "ap25")}})
    return out
