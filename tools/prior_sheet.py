"""Contact sheet of a prior's reconstructions of held-out shapes (`efem_np.viz.plot_prior_sheet`).

    python tools/prior_sheet.py mug weights/figures/recon-mug.png
    python tools/prior_sheet.py kitchen weights/figures/recon-kitchen.png --n 8
    python tools/prior_sheet.py chair weights/figures/recon-chair.png --n 8 --ncols 4
    python tools/prior_sheet.py mug weights/figures/real-mug.png --real --views 4

With ``--real`` the shapes are the real meshes of ../shared/data/meshes (the prior's category
folders, those that pass the mesh check; evaluation objects, never trained on), seen from
``--views`` virtual depth views as in tools/eval_prior.py, each drawn beside its truth.

Each panel shows the points the encoder saw over the reconstructed mesh, labelled with the
Chamfer-L1 distance to the shape (% of its bounding-box diagonal). The shapes are procedural ones
with seeds from 3,000,000 (held out of every prior's training and validation); a multi-category
prior (kitchen) takes its categories in turn. No torch. The figures in weights/TRAINING.md are
made by these commands.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("prior", help="a shipped prior name (mug, kitchen, chair) or a weight file")
    ap.add_argument("out", type=Path, help="the PNG to write")
    ap.add_argument("--n", type=int, default=8, help="shapes on the sheet (default 8)")
    ap.add_argument("--ncols", type=int, default=4)
    ap.add_argument("--seed", type=int, default=3_000_000, help="first procedural seed (default 3000000)")
    ap.add_argument("--resolution", type=int, default=64, help="marching-cubes resolution (default 64)")
    ap.add_argument("--real", action="store_true", help="the real meshes of ../shared/data/meshes, beside their truth")
    ap.add_argument("--meshes", type=Path, default=SHARED, help=f"mesh root for --real (default {SHARED})")
    ap.add_argument("--views", type=int, help="input from this many depth views (default with --real: 4)")
    args = ap.parse_args(argv)

    from efem_np import viz

    start = time.perf_counter()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if not args.real:
        viz.plot_prior_sheet(args.prior, n=args.n, ncols=args.ncols, seed=args.seed, resolution=args.resolution,
                             n_views=args.views, path=args.out)
    else:
        from efem_np.geometry import load_mesh_folder
        from efem_np.prior import load_prior

        prior = load_prior(args.prior)
        folders = [c for c in prior.categories if (args.meshes / c).is_dir()]
        if not folders:
            print(f"prior_sheet: no folder of {prior.categories} under {args.meshes}", file=sys.stderr)
            return 2
        usable = {}
        for folder in folders:
            meshes, skipped = load_mesh_folder(args.meshes / folder)
            for name, reason in skipped:
                print(f"skipped {folder}/{name}: {reason}")
            usable[folder] = meshes
        if not any(usable.values()):
            print(f"prior_sheet: no mesh under {args.meshes} of {', '.join(folders)} passes the mesh check",
                  file=sys.stderr)
            return 2
        # the categories in turn, each folder's usable meshes in order, until --n or none are left
        shapes, names = [], []
        for depth in range(max(len(m) for m in usable.values())):
            for folder in folders:
                if depth < len(usable[folder]) and len(shapes) < args.n:
                    names.append(f"{folder}/{usable[folder][depth][0]}")
                    shapes.append(usable[folder][depth][1])
        viz.plot_prior_sheet(prior, shapes, names=names, ncols=args.ncols, resolution=args.resolution,
                             n_views=args.views or 4, show_truth=True, path=args.out)
    print(f"wrote {args.out} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
