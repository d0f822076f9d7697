"""Generate procedural shapes of a category and build their training-data cache.

    python tools/make_shape_cache.py --category mug --n 500 --seed0 0 --out runs/cache/mug-train
    python tools/make_shape_cache.py --category mug --n 40 --seed0 1000000 --out runs/cache/mug-val

Training and validation use disjoint seed ranges (validation from 1,000,000 up), so validation IoU
is measured on shapes the prior never saw. `--category kitchen` draws bottle, bowl, can and mug in
turn. The cache is resumable: run the same command again after an interruption.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from efem_np import shapes  # noqa: E402
from efem_np.train.data import build_cache  # noqa: E402


def shape_stream(category: str, seeds):
    cats = shapes.KITCHEN if category == "kitchen" else (category,)
    for i, seed in enumerate(seeds):
        cat = cats[i % len(cats)]
        yield f"{cat}-{seed:07d}", shapes.generate(cat, seed)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--category", required=True, choices=list(shapes.CATEGORIES) + ["kitchen"])
    ap.add_argument("--n", type=int, required=True)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--samples", type=int, default=50_000, help="uniform and near-surface SDF samples each")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    seeds = range(args.seed0, args.seed0 + args.n)
    manifest = build_cache(shape_stream(args.category, seeds), args.out, seed=args.seed0,
                           n_uniform=args.samples, n_near=args.samples, workers=args.workers)
    print(f"{len(manifest.get('shapes', []))} shapes in {args.out}, {len(manifest.get('skipped', []))} skipped")


if __name__ == "__main__":
    main()
