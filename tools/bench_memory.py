"""Peak memory and time of `efem-np segment` on a dense (about 1M-point) scene.

    python tools/bench_memory.py SCENE.npz --points 1000000 [--prior mug] [--out DIR]

The scene (any scene file, e.g. one of ../shared/data/scenes) is made dense by jittered copies of
its points (Gaussian, 1 mm; normals copied), the way a raw multi-camera scan is denser than the
voxel-downsampled scenes the solver is tuned on. The segmentation runs in a fresh process whose
peak resident memory (its own VmHWM, libraries included) is the whole pipeline's: reading the
file, the downsampling that `segment(max_points=...)` does, the solve, and writing the result.
The ground truth is copied with the points, so the dense result is scored too.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def densify(scene: dict, n_points: int, seed: int = 0, jitter: float = 0.001) -> dict:
    """Jittered copies of a scene's points (ground truth and normals copied) up to `n_points`."""
    rng = np.random.default_rng(seed)
    pts = np.asarray(scene["points"], dtype=np.float32)
    copies = int(np.ceil(n_points / len(pts)))
    idx = np.tile(np.arange(len(pts)), copies)[:n_points]
    out = {k: scene[k] for k in scene if k not in ("points", "normals", "instance", "semantic")}
    out["points"] = (pts[idx] + rng.normal(scale=jitter, size=(len(idx), 3))).astype(np.float32)
    for key in ("normals", "instance", "semantic"):
        if key in scene:
            out[key] = np.asarray(scene[key])[idx]
    return out


_CHILD = """
import json, sys, time
import efem_np
from efem_np.io import read_points
from efem_np.solver.config import parse_override
path, out, prior = sys.argv[1:4]
settings = dict(parse_override(t) for t in sys.argv[4:])
t = time.perf_counter()
points, normals = read_points(path)
seg = efem_np.segment(points, normals, priors=(prior,), preset=settings or None)
seg.save(out)
wall = time.perf_counter() - t
hwm = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM"))
print(json.dumps({"wall_s": round(wall, 1), "peak_rss_mb": round(hwm / 1024), "timings": seg.timings}))
"""


def run(scene_path: Path, result: Path, prior: str, settings: list) -> dict:
    """Segment in a fresh process; its own VmHWM is the peak (ru_maxrss would carry over the
    parent's peak at exec)."""
    cmd = [sys.executable, "-c", _CHILD, str(scene_path), str(result), prior, *settings]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"segment failed: {proc.stderr.strip().splitlines()[-1:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", type=Path)
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--prior", default="mug")
    ap.add_argument("--out", type=Path, default=Path("runs/bench-memory"))
    ap.add_argument("--set", action="append", default=[], dest="settings", metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    from efem_np.evaluation import evaluate
    from efem_np.io import read_result, read_scene

    args.out.mkdir(parents=True, exist_ok=True)
    scene = read_scene(args.scene)
    dense = densify(scene, args.points)
    dense_path = args.out / f"{args.scene.stem}_dense{args.points}.npz"
    np.savez(dense_path, **dense)
    stats = run(dense_path, args.out / f"{dense_path.stem}.result.npz", args.prior, args.settings)
    res = read_result(args.out / f"{dense_path.stem}.result.npz")
    score = evaluate([dense], [res])
    report = {"scene": str(args.scene), "points": int(len(dense["points"])), "prior": args.prior,
              "settings": args.settings, **stats, "instances": int(len(res["scores"])),
              "ap": score["ap"], "ap50": score["ap50"], "machine": f"{platform.machine()}, "
              f"{len(__import__('os').sched_getaffinity(0))} cores", "date": time.strftime("%Y-%m-%d")}
    print(json.dumps(report))


if __name__ == "__main__":
    main()
