"""Time to the first result in a fresh process, against a warm call in the same process (no torch).

    python tools/bench_first_call.py                        # a small generated mug scene, quick settings
    python tools/bench_first_call.py SCENE.npz --prior mug --set init_count=[100]

Each run is a new Python process that imports efem_np, then segments the same scene twice and
reports the seconds of the import, of the first call (JIT compilation or cache loading, weight
file, codebook, Open3D's first searches) and of the second. It runs twice: with an empty Numba
cache folder (``NUMBA_CACHE_DIR``, as after a fresh install) and again with the cache that the
first run wrote (every later process). The figure to read is first minus second call, with a
warm cache.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

_CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import efem_np
t1 = time.perf_counter()
from efem_np.io import read_scene
scene = read_scene(sys.argv[1])
preset = json.loads(sys.argv[3]) or None
calls = []
for _ in range(2):
    start = time.perf_counter()
    seg = efem_np.segment(scene["points"], scene["normals"], priors=(sys.argv[2],), preset=preset, seed=0)
    calls.append(time.perf_counter() - start)
print(json.dumps({"import_s": t1 - t0, "first_s": calls[0], "second_s": calls[1], "instances": len(seg)}))
"""


def main(argv=None) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from efem_np.bench import QUICK_EFEM, QUICK_SCENE
    from efem_np.solver.config import parse_override

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scene", nargs="?", help="scene file (default: a quick-suite mug scene, made here)")
    parser.add_argument("--prior", default="mug")
    parser.add_argument("--set", action="append", default=None, dest="settings", metavar="KEY=VALUE",
                        help="solver settings (default: the quick suite's)")
    args = parser.parse_args(argv)

    preset = dict(parse_override(s) for s in args.settings) if args.settings is not None else dict(QUICK_EFEM)
    with tempfile.TemporaryDirectory() as tmp:
        scene = args.scene
        if scene is None:
            from efem_np.io import write_scene
            from efem_np.scenes import make_scene

            scene = str(Path(tmp) / "scene.npz")
            write_scene(scene, make_scene("mug", "z", 0, **QUICK_SCENE))
        cache = Path(tmp) / "numba-cache"
        cache.mkdir()
        env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
        rows = {}
        for label in ("empty Numba cache", "warm Numba cache"):
            out = subprocess.run([sys.executable, "-c", _CHILD, scene, args.prior, json.dumps(preset)], env=env,
                                 capture_output=True, text=True, check=True).stdout
            rows[label] = json.loads(out.strip().splitlines()[-1])
    print(f"scene: {args.scene or 'quick-suite mug_z scene (made here)'}; prior: {args.prior}; settings: {preset}; "
          f"threads: {os.environ.get('EFEM_NP_THREADS', f'all ({os.cpu_count()})')}\n")
    print("| process | import s | first call s | second call s | first - second s |")
    print("|---|---|---|---|---|")
    for label, r in rows.items():
        print(f"| {label} | {r['import_s']:.2f} | {r['first_s']:.2f} | {r['second_s']:.2f} | "
              f"{r['first_s'] - r['second_s']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
