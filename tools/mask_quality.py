"""Mask quality of a benchmark run, per set: how whole and how pure the masks of the found objects are.

For every ground-truth object, the output instance of highest IoU with it; an object is found when
that IoU is at least 0.5, and the table gives the found objects' median IoU, recall (share of
the object's points in the mask) and precision (share of the mask on the object), as
`efem_np.evaluation.mask_summary` takes them (the benchmark's own tables show the same per class;
this tool counts every instance, whatever its category, and adds the duplicates). It also counts
duplicates: pairs of instances that share more than half of the smaller one's points, and objects
that two or more instances each mostly lie on.

    python tools/mask_quality.py runs/bench --dev-scenes ../shared/data/scenes [--method efem]

Reads OUT/results/<method>/<source>/<set>/scene_*.result.npz with the scenes of OUT/scenes (the
development scenes from --dev-scenes) and prints a markdown table.
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

from efem_np.fates import best_match
from efem_np.evaluation import mask_summary
from efem_np.io import read_result, read_scene


def object_matches(instance: np.ndarray, masks: np.ndarray) -> list:
    """(IoU, recall, precision) of the best instance for every object, by object id."""
    return [best_match(instance == g, masks) for g in np.unique(instance[instance >= 0])]


def duplicates(instance: np.ndarray, masks: np.ndarray) -> tuple[int, int]:
    """(instance pairs sharing more than half of the smaller one's points, objects two instances lie on)."""
    pairs = sum(1 for i in range(len(masks)) for j in range(i + 1, len(masks))
                if np.count_nonzero(masks[i] & masks[j]) > 0.5 * min(masks[i].sum(), masks[j].sum()))
    on = []
    for m in masks:
        lab = instance[m]
        lab = lab[lab >= 0]
        if len(lab) > 0.5 * m.sum():
            on.append(int(np.bincount(lab).argmax()))
    return pairs, sum(1 for g in set(on) if on.count(g) > 1)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bench", type=pathlib.Path, help="a benchmark output folder (efem-np bench --out)")
    parser.add_argument("--dev-scenes", type=pathlib.Path, help="the development scenes the run used")
    parser.add_argument("--method", default="efem")
    args = parser.parse_args(argv)
    root = args.bench / "results" / args.method
    if not root.is_dir():
        parser.error(f"{root} does not exist: no {args.method} results in {args.bench}")
    print("| source | set | scenes | found | median IoU | median recall | median precision | shared pairs | "
          "objects split |")
    print("|---|---|---|---|---|---|---|---|---|")
    for set_dir in sorted(p for p in root.glob("*/*") if p.is_dir()):
        source, name = set_dir.parent.name, set_dir.name
        scenes_dir = (args.dev_scenes / name) if source == "dev" else args.bench / "scenes" / source / name
        if source == "dev" and args.dev_scenes is None:
            continue
        matches, pairs, split, n = [], 0, 0, 0
        for res in sorted(set_dir.glob("*.result.npz")):
            scene = read_scene(scenes_dir / res.name.replace(".result.npz", ".npz"))
            masks = np.asarray(read_result(res)["masks"], bool)
            matches += object_matches(np.asarray(scene["instance"]), masks)
            p, s = duplicates(np.asarray(scene["instance"]), masks)
            pairs, split, n = pairs + p, split + s, n + 1
        if not n:
            continue
        q = mask_summary(matches)
        med = [f"{q[k]:.3f}" if q["matched"] else "-" for k in ("iou", "recall", "precision")]
        print(f"| {source} | {name} | {n} | {q['matched']} / {q['objects']} | {' | '.join(med)} | {pairs} | {split} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
