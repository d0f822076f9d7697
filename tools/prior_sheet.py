"""Contact sheet of a prior's reconstructions of held-out shapes (`efem_np.viz.plot_prior_sheet`).

    python tools/prior_sheet.py mug weights/figures/recon-mug.png
    python tools/prior_sheet.py kitchen weights/figures/recon-kitchen.png --n 8
    python tools/prior_sheet.py chair weights/figures/recon-chair.png --n 8 --ncols 4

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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("prior", help="a shipped prior name (mug, kitchen, chair) or a weight file")
    ap.add_argument("out", type=Path, help="the PNG to write")
    ap.add_argument("--n", type=int, default=8, help="shapes on the sheet (default 8)")
    ap.add_argument("--ncols", type=int, default=4)
    ap.add_argument("--seed", type=int, default=3_000_000, help="first procedural seed (default 3000000)")
    ap.add_argument("--resolution", type=int, default=64, help="marching-cubes resolution (default 64)")
    args = ap.parse_args(argv)

    from efem_np import viz

    start = time.perf_counter()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    viz.plot_prior_sheet(args.prior, n=args.n, ncols=args.ncols, seed=args.seed, resolution=args.resolution,
                         path=args.out)
    print(f"wrote {args.out} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
