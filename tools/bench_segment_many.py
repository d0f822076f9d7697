"""Scaling of `efem_np.batch.segment_many` with the number of local Dask workers.

    python tools/bench_segment_many.py --scenes 6 --workers 1 2 --out runs/bench-segment-many

Generates `--scenes` small mug scenes (3 generated mugs, 320 x 240 cameras) once, then segments
them all with a fresh local cluster of each worker count (1 thread per worker), writing into a
fresh output folder each time, and prints, per worker count: the wall time of the whole call
(cluster start included), the sum of the per-scene segmentation seconds on the workers, scenes
per minute and the speed-up over the first count. It also checks that every worker count wrote
identical result files. The 1-minute load average before each run is printed: other processes on
the machine change the figures.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

LIGHT = {"init_count": [60], "phase1_steps": 6, "phase2_steps": 2, "mesh_resolution": 64}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=6)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", type=Path, default=Path("runs/bench-segment-many"))
    ap.add_argument("--full", action="store_true", help="the mug preset as shipped instead of light settings")
    args = ap.parse_args(argv)

    from efem_np.batch import segment_many
    from efem_np.io import read_result, write_scene
    from efem_np.scenes import make_scene

    scenes = args.out / "scenes"
    scenes.mkdir(parents=True, exist_ok=True)
    for i in range(args.scenes):
        path = scenes / f"scene_{i:03d}.npz"
        if not path.exists():
            write_scene(path, make_scene("mug", "z", seed=100 + i, n_objects=3, width=320, height=240))
    rows, first = [], None
    for n in args.workers:
        out = args.out / f"results-{n}"
        shutil.rmtree(out, ignore_errors=True)
        load = os.getloadavg()[0]
        start = time.perf_counter()
        summary = segment_many(scenes, ("mug",), out_dir=out, n_workers=n, preset=None if args.full else LIGHT)
        wall = time.perf_counter() - start
        assert summary.ok, summary.failed
        busy = sum(r["seconds"] for r in summary.done)
        rows.append((n, wall, busy, load))
        if first is None:
            first = out
        else:
            for f in sorted(first.glob("*.result.npz")):
                a, b = read_result(f), read_result(out / f.name)
                assert all(np.array_equal(a[k], b[k]) for k in a), f"{f.name} differs between worker counts"
    base = rows[0][1]
    print(f"{args.scenes} scenes ({'mug preset' if args.full else 'light settings'}), {os.cpu_count()} CPUs")
    print("| workers | wall s | sum of scene s | scenes / min | speed-up | load avg before |")
    print("|---|---|---|---|---|---|")
    for n, wall, busy, load in rows:
        print(f"| {n} | {wall:.1f} | {busy:.1f} | {60 * args.scenes / wall:.1f} | {base / wall:.2f}x | {load:.1f} |")
    print("results identical across worker counts")


if __name__ == "__main__":
    main()
