"""Scoring files: pair scene files with result files, read the predictions, AP per scene group.

`evaluate_files` is what ``efem-np eval`` runs: it pairs ground-truth scenes (scene .npz files,
or ScanNet scans as distributed) with predictions (result files, or the ScanNet benchmark's
``<scene id>.txt`` layout), groups them by (category, setup) and scores each group with
`efem_np.evaluation.ap.evaluate`. `format_table` prints its result as markdown.
"""

from __future__ import annotations

import math
import os
import pathlib

import numpy as np

from ..families import family_covering
from .ap import MIN_REGION_SIZE, evaluate, format_masks

__all__ = ["pair_files", "evaluate_files", "format_table"]


def _read_prediction(path, n_points: int | None = None) -> dict:
    """A result file's masks, scores and categories.

    Lenient on purpose (unlike `efem_np.io.read_result`): another method's predictions need only
    ``masks`` and ``scores`` (or ``labels`` alone, every instance at confidence 1) to be scored.
    A ``.txt`` is a scene's summary file of the ScanNet benchmark layout (`efem_np.scannet`).
    """
    p = pathlib.Path(path)
    if p.suffix == ".txt":
        from ..scannet import read_submission

        return read_submission(p, n_points)
    try:
        with np.load(p, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"result file {str(p)!r} is not a readable .npz: {exc}") from exc
    if "masks" not in data:
        if "labels" not in data:
            raise ValueError(f"result file {str(p)!r} has neither `masks` nor `labels`")
        labels = data["labels"].astype(np.int64)
        ids = np.unique(labels[labels >= 0])
        data["masks"] = labels[None, :] == ids[:, None]
        data.setdefault("scores", np.ones(len(ids)))
    if "scores" not in data:
        raise ValueError(f"result file {str(p)!r} has `masks` but no `scores`")
    return {"masks": data["masks"], "scores": data["scores"], "categories": data.get("categories")}


_RESULT_TAILS = (".result", "_result", ".pred", "_pred")


def _collect(items, what: str, results: bool) -> dict:
    """{key: path} for files and folders; a folder's files are keyed by their path inside it.

    Result files may sit beside their scenes (``scene_000.npz``, ``scene_000.result.npz``): a
    ground-truth folder skips files with a result ending, a prediction folder prefers them.
    """
    from ..scannet import SCAN_SUFFIX

    def wanted(f: pathlib.Path, top: pathlib.Path) -> bool:
        if f.name.startswith(".") or not f.is_file():
            return False
        if f.suffix == ".npz":
            return True
        if results:  # a ScanNet layout's summary files, not its masks
            return f.suffix == ".txt" and "pred_mask" not in f.relative_to(top).parts[:-1]
        return f.name.endswith(SCAN_SUFFIX)

    kinds = ".npz result files or ScanNet <scene>.txt files" if results else f".npz scene files or ScanNet *{SCAN_SUFFIX}"
    out, tailed, origin = {}, set(), {}
    for item in items:
        p = pathlib.Path(os.fspath(item))
        if p.is_dir():
            files = sorted(f for f in p.rglob("*") if wanted(f, p))
            if not files:
                raise FileNotFoundError(f"{what} folder {str(p)!r} holds no {kinds}")
            pairs = [(f, f.relative_to(p)) for f in files]
        elif p.is_file():
            pairs = [(p, pathlib.Path(p.name))]
        else:
            raise FileNotFoundError(f"{what} {str(p)!r} does not exist")
        for f, rel in pairs:
            key, is_result = _key(rel)
            if p.is_dir() and is_result and not results:
                continue
            if origin.setdefault(key, p) != p:
                # two folders (or files) with the same inner path: silently keeping one would
                # score the wrong scenes, e.g. --gt mug_z mug_pile both holding scene_000.npz
                raise ValueError(f"{what} {str(origin[key])!r} and {str(p)!r} both hold {key!r}; pass their common "
                                 f"parent folder instead, so files pair by their path inside it")
            if key not in out or (results and is_result and key not in tailed):
                out[key] = f
                if is_result:
                    tailed.add(key)
    return out


def _key(rel: pathlib.Path):
    """(pairing key, whether the name has a result ending): scene_000.npz <-> scene_000.result.npz."""
    stem, is_result = rel.with_suffix("").as_posix(), False
    for tail in _RESULT_TAILS:
        if stem.endswith(tail):
            stem, is_result = stem[: -len(tail)], True
            break
    # a ScanNet scan pairs by its scene id: scene0000_00_vh_clean_2.ply <-> scene0000_00.txt, and
    # <-> scene0000_00_vh_clean_2.ply.result.npz (segment) or ..._vh_clean_2.result.npz (segment-many)
    for tail in ("_vh_clean_2.ply", "_vh_clean_2"):
        if stem.endswith(tail):
            stem = stem[: -len(tail)]
            break
    return stem, is_result


def pair_files(gt, pred):
    """Pair ground-truth scene files with result files.

    Parameters
    ----------
    gt, pred : str, path-like or list of them
        Files or folders (searched recursively for .npz). Files are paired by their path inside
        the folder without the extension (``mug_z/scene_000``), a ``.result``/``_result`` ending
        ignored (``efem-np segment`` and ``efem-np baseline`` write ``scene_000.result.npz``);
        then by file name alone; and two lists of files of the same length in order. ScanNet
        scans (``*_vh_clean_2.ply``) and the ScanNet layout's ``<scene id>.txt`` pair by scene id.

    Returns
    -------
    list of (gt_path, pred_path)
    """
    gt_items = [gt] if isinstance(gt, (str, os.PathLike)) else list(gt)
    pred_items = [pred] if isinstance(pred, (str, os.PathLike)) else list(pred)
    gmap, pmap = _collect(gt_items, "--gt", False), _collect(pred_items, "--pred", True)
    missing = [k for k in gmap if k not in pmap]
    if not missing:
        return [(gmap[k], pmap[k]) for k in sorted(gmap)]
    # by path inside the folders failed: try the file names alone, then the order of two equal lists
    gname = {pathlib.PurePosixPath(k).name: v for k, v in gmap.items()}
    pname = {pathlib.PurePosixPath(k).name: v for k, v in pmap.items()}
    if len(gname) == len(gmap) and len(pname) == len(pmap) and all(k in pname for k in gname):
        return [(gname[k], pname[k]) for k in sorted(gname)]
    if len(gmap) == len(pmap) and all(pathlib.Path(os.fspath(i)).is_file() for i in gt_items + pred_items):
        return list(zip(gmap.values(), pmap.values()))
    shown = ", ".join(missing[:3]) + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
    raise FileNotFoundError(f"no prediction for {len(missing)} of {len(gmap)} ground-truth scenes: {shown}")


def _group_name(scene: dict) -> str:
    if "category" in scene:
        return scene["category"]
    cats = scene["categories"]
    family = family_covering(cats)
    return family.name if family is not None else "+".join(cats)


def evaluate_files(gt, pred, *, class_agnostic: bool = False, min_region_size: int = MIN_REGION_SIZE,
                   curves: bool = False, scannet_categories=("chair",), scannet_labels=None) -> dict:
    """`evaluate` per (category, setup) group of scene files and their result files.

    `curves` adds each class's precision-recall points, as in `evaluate`.

    Ground truth may also be ScanNet scenes as distributed (``*_vh_clean_2.ply`` with its segs
    and aggregation JSON files, `efem_np.scannet.read_scannet_scene`), scored for
    `scannet_categories` (setup ``scannet``), their labels mapped by `scannet_labels` (ScanNet's
    ``scannetv2-labels.combined.tsv``; None: found beside the scans, else the free-text labels).
    Predictions may be result files or the ScanNet layout's ``<scene id>.txt``.

    Returns
    -------
    dict
        ``groups``: list of {category, setup, scenes, ap, ap50, ap25, classes, class_agnostic,
        notes}, sorted; ``mean``: {ap, ap50, ap25} averaged over the groups; ``notes``: each
        group's notes, prefixed with its name.
    """
    from ..io import read_scene
    from ..scannet import SCAN_SUFFIX, read_label_table, read_scannet_scene

    if isinstance(scannet_labels, (str, os.PathLike)):
        scannet_labels = read_label_table(scannet_labels)
    groups: dict = {}
    scannet_notes: list = []
    for gpath, ppath in pair_files(gt, pred):
        if pathlib.Path(gpath).name.endswith(SCAN_SUFFIX):
            scene = read_scannet_scene(gpath, scannet_categories, scannet_labels)
            scannet_notes += scene.pop("notes")
        else:
            scene = read_scene(gpath)
        n = len(scene["points"])
        prediction = _read_prediction(ppath, n)
        if np.asarray(prediction["masks"]).shape[-1] != n:
            raise ValueError(f"result file {str(ppath)!r} has masks over {np.asarray(prediction['masks']).shape[-1]} "
                             f"points, but its scene {str(gpath)!r} has {n}")
        key = (_group_name(scene), scene["setup"])
        groups.setdefault(key, ([], []))
        groups[key][0].append(scene)
        groups[key][1].append(prediction)
    out = []
    for (cat, setup), (scenes, preds) in sorted(groups.items()):
        res = evaluate(scenes, preds, class_agnostic=class_agnostic, min_region_size=min_region_size,
                       curves=curves)
        out.append({"category": cat, "setup": setup, **res})

    def mean(key):
        vals = [g[key] for g in out if not math.isnan(g[key])]
        return float(np.mean(vals)) if vals else math.nan

    notes = [f"{g['category']}/{g['setup']}: {n}" for g in out for n in g["notes"]]
    if scannet_notes:
        more = f" (so for {len(scannet_notes)} scans)" if len(scannet_notes) > 1 else ""
        notes.append(f"scannet: {scannet_notes[0]}{more}")
    return {"groups": out, "mean": {"ap": mean("ap"), "ap50": mean("ap50"), "ap25": mean("ap25")}, "notes": notes}


def format_table(result: dict) -> str:
    """A markdown table of `evaluate_files`'s result: one row per group (and per class of mixed groups)."""
    lines = ["| category | setup | scenes | AP | AP50 | AP25 | mask recall / precision |",
             "|---|---|---|---|---|---|---|"]
    for g in result["groups"]:
        lines.append(f"| {g['category']} | {g['setup']} | {g['scenes']} | {g['ap']:.3f} | {g['ap50']:.3f} | "
                     f"{g['ap25']:.3f} | {format_masks(g.get('masks'))} |")
        if len(g["classes"]) > 1:
            for name, c in g["classes"].items():
                lines.append(f"| - {name} | | | {c['ap']:.3f} | {c['ap50']:.3f} | {c['ap25']:.3f} | "
                             f"{format_masks(c.get('masks'))} |")
    m = result["mean"]
    lines.append(f"| mean | | | {m['ap']:.3f} | {m['ap50']:.3f} | {m['ap25']:.3f} | |")
    return "\n".join(lines)
