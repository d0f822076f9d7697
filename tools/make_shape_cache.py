"""Build a training-data cache from procedural shapes of a category, or from a folder of meshes.

    python tools/make_shape_cache.py --category mug --n 500 --seed0 0 --out runs/cache/mug-train
    python tools/make_shape_cache.py --category mug --n 40 --seed0 1000000 --out runs/cache/mug-val
    python tools/make_shape_cache.py --meshes ~/ShapeNetCore.v1/03797390 --up-axis y --out runs/cache/shapenet-mug

A mesh folder may hold OBJ/PLY/STL/OFF/GLB files or the ShapeNet layout
``synset/id/models/model_normalized.obj``; meshes whose inside is ill-defined are skipped and
listed with the reason.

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
from efem_np.geometry import find_meshes  # noqa: E402
from efem_np.train.data import build_cache  # noqa: E402


def shape_stream(category: str, seeds):
    cats = shapes.KITCHEN if category == "kitchen" else (category,)
    for i, seed in enumerate(seeds):
        cat = cats[i % len(cats)]
        yield f"{cat}-{seed:07d}", shapes.generate(cat, seed)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--category", choices=list(shapes.CATEGORIES) + ["kitchen"], help="generate shapes")
    ap.add_argument("--n", type=int, help="how many shapes to generate")
    ap.add_argument("--meshes", type=Path, help="use the meshes of this folder instead of generating")
    ap.add_argument("--up-axis", choices=("x", "y", "z"), default="z", help="up axis of the --meshes files")
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--samples", type=int, default=50_000, help="uniform and near-surface SDF samples each")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    if (args.meshes is None) == (args.category is None) or (args.category is not None and not args.n):
        ap.error("give either --category with --n, or --meshes")
    if args.meshes is not None:
        if not args.meshes.is_dir():
            ap.error(f"--meshes {args.meshes} is not a folder")
        stream, up = find_meshes(args.meshes), args.up_axis
    else:
        stream, up = shape_stream(args.category, range(args.seed0, args.seed0 + args.n)), "z"
    manifest = build_cache(stream, args.out, seed=args.seed0, n_uniform=args.samples, n_near=args.samples,
                           workers=args.workers, up_axis_in=up)
    skipped = manifest.get("skipped", [])
    for entry in skipped:
        print(f"skipped {entry['name']}: {entry['reason']}")
    print(f"{len(manifest.get('shapes', []))} shapes in {args.out}, {len(skipped)} skipped")


if __name__ == "__main__":
    main()
