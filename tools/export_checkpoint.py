"""Export one training checkpoint (not only the run's best) as a weight file.

    python tools/export_checkpoint.py runs/mugD.train/checkpoint-6400.pt runs/cache/mug-train runs/mugD-6400.npz

`efem-np train` exports the best model by validation IoU; that IoU has ranked models of one run
the wrong way round for segmentation (weights/TRAINING.md). Copy ``checkpoint.pt`` while a run
goes on, export the copies with this, and compare them by scene AP with
``efem-np bench --prior mug=runs/mugD-6400.npz``.
"""

import argparse
import sys


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", help="a checkpoint.pt written by efem-np train")
    p.add_argument("cache", help="the run's training cache (the codebook is built from it)")
    p.add_argument("out", help="the .npz to write")
    p.add_argument("--model", choices=("current", "best", "ema"), default="current",
                   help="the checkpoint iteration's model (default), the best by validation IoU so far, or the "
                        "moving average of the parameters (runs with ema_decay > 0)")
    p.add_argument("--val-cache", help="the run's validation cache (recorded in the card)")
    args = p.parse_args(argv)
    from efem_np.train.checkpoint import export_checkpoint
    try:
        path = export_checkpoint(args.checkpoint, args.cache, args.out, model=args.model, val_cache_dir=args.val_cache)
    except (ValueError, FileNotFoundError) as e:
        print(f"export_checkpoint: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
