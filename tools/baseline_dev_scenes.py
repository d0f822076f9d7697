"""Score the plane + DBSCAN baseline on the development scenes in ../shared/data/scenes.

Prints a markdown table of AP / AP50 / AP25 per scene set next to the scores published in that
folder's README, and the seconds per scene. Result files go to --out (default runs/baseline_dev).

    python tools/baseline_dev_scenes.py [--scenes ../shared/data/scenes] [--out runs/baseline_dev]
"""

from __future__ import annotations

import argparse
import pathlib
import re
import sys
import time


def published(readme: pathlib.Path) -> dict:
    """{set: (AP, AP50, AP25)} from the README's table."""
    out = {}
    if readme.is_file():
        for m in re.finditer(r"^\|\s*(\w+)\s*\|\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|", readme.read_text(),
                             re.M):
            out[m.group(1)] = tuple(float(x) for x in m.groups()[1:])
    return out


def main(argv=None) -> int:
    from efem_np.evaluation import DBSCANConfig, dbscan_segment, evaluate, write_baseline_result
    from efem_np.io import read_scene

    here = pathlib.Path(__file__).resolve().parent.parent
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=str(here.parent / "shared" / "data" / "scenes"))
    ap.add_argument("--out", default=str(here / "runs" / "baseline_dev"))
    args = ap.parse_args(argv)
    root = pathlib.Path(args.scenes)
    if not root.is_dir():
        print(f"no development scenes at {root} (../shared is absent): nothing to score", file=sys.stderr)
        return 1
    ref = published(root / "README.md")
    rows, times = [], []
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        scenes, preds = [], []
        for f in sorted(folder.glob("*.npz")):
            scene = read_scene(f)
            cfg = DBSCANConfig.for_category(scene["categories"][0], scene["setup"])
            t0 = time.perf_counter()
            res = dbscan_segment(scene["points"], category=scene["categories"][0], config=cfg)
            times.append(time.perf_counter() - t0)
            out = pathlib.Path(args.out) / folder.name
            out.mkdir(parents=True, exist_ok=True)
            write_baseline_result(out / f.name, res, config=cfg)
            scenes.append(scene)
            preds.append(res)
        if scenes:
            r = evaluate(scenes, preds)
            rows.append((folder.name, len(scenes), r["ap"], r["ap50"], r["ap25"], ref.get(folder.name)))
    print("| set | scenes | AP | AP50 | AP25 | published AP / AP50 / AP25 |")
    print("|---|---|---|---|---|---|")
    for name, n, a, a50, a25, pub in rows:
        p = " / ".join(f"{x:.3f}" for x in pub) if pub else "-"
        print(f"| {name} | {n} | {a:.3f} | {a50:.3f} | {a25:.3f} | {p} |")
    if times:
        print(f"\n{len(times)} scenes, median {sorted(times)[len(times) // 2]:.2f} s per scene (segmentation only)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
