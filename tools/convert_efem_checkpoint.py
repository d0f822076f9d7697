#!/usr/bin/env python
"""Convert an authors' EFEM shape-prior checkpoint (.pt) into an efem_np weight file (.npz).

NEEDS TORCH (the ``train`` extra: ``pip install torch==2.13.0``); the resulting .npz does not.

    python tools/convert_efem_checkpoint.py CKPT.pt OUT.npz --category mug|chair|kitchen
        [--categories NAME ...] [--n-points N] [--up-axis y] [--down-sample-factors 2,4,4]
        [--center-pred-scale | --no-center-pred-scale] [--trust-pickle]

The widths, depths and attention layers are read from the checkpoint's shapes; what the shapes do
not tell (down-sampling factors, N_O, whether the centre offset is scaled) comes from `--category`
(mug: 2,4,4 / 512 / no; kitchen: 2,4,4 / 512 / yes; chair: 4,4,4 / 1024 / no) and may be overridden.
The checkpoint is read with ``torch.load(weights_only=True)``; `--trust-pickle` allows full
unpickling for a file from a trusted source. Exit status 2 with a one-line error on bad input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _factors(text: str) -> tuple:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers like 2,4,4; got {text!r}") from None
    return values


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="convert_efem_checkpoint.py",
                                description="Convert an authors' EFEM checkpoint (.pt) to an efem_np weight file "
                                            "(.npz). Needs torch.")
    p.add_argument("checkpoint", type=Path, help="the authors' .pt checkpoint")
    p.add_argument("out", type=Path, help="the .npz weight file to write")
    p.add_argument("--category", required=True, choices=["mug", "chair", "kitchen"],
                   help="which authors' prior: sets down-sampling factors, n_points and centre scaling")
    p.add_argument("--categories", nargs="+", default=None,
                   help="category names stored in the weight file (default: mug -> mug; chair -> chair; "
                        "kitchen -> bottle bowl can mug)")
    p.add_argument("--n-points", type=int, default=None, help="override N_O, the encoder input size")
    p.add_argument("--up-axis", default="y", choices=["x", "y", "z"], help="canonical up axis (default y)")
    p.add_argument("--down-sample-factors", type=_factors, default=None, help="override, e.g. 2,4,4")
    p.add_argument("--center-pred-scale", action=argparse.BooleanOptionalAction, default=None,
                   help="override whether the centre offset is multiplied by scale_factor")
    p.add_argument("--trust-pickle", action="store_true",
                   help="allow full unpickling if weights_only loading fails (runs code from the file)")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        from efem_np.train.export import convert_checkpoint
    except ModuleNotFoundError as e:
        if e.name == "efem_np":  # run from a source checkout without installing
            sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
            from efem_np.train.export import convert_checkpoint
        elif e.name == "torch":
            print("error: this tool needs torch (pip install torch==2.13.0)", file=sys.stderr)
            return 2
        else:
            raise
    overrides = {}
    if args.n_points is not None:
        overrides["n_points"] = args.n_points
    if args.down_sample_factors is not None:
        overrides["down_sample_factors"] = args.down_sample_factors
    if args.center_pred_scale is not None:
        overrides["center_pred_scale"] = args.center_pred_scale
    if args.out.parent and not args.out.parent.exists():
        print(f"error: the output folder {args.out.parent} does not exist", file=sys.stderr)
        return 2
    try:
        cfg = convert_checkpoint(args.checkpoint, args.out, category=args.category, categories=args.categories,
                                 up_axis=args.up_axis, trust_pickle=args.trust_pickle, **overrides)
    except (FileNotFoundError, ValueError, TypeError) as e:
        msg = " ".join(str(e).split())
        print(f"error: {msg}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: feat_dims {list(cfg.feat_dims)}, c_dim {cfg.c_dim}, attention from layer "
          f"{cfg.atten_start_layer if cfg.atten_start_layer < cfg.num_layers else 'none'}, n_points {cfg.n_points}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
