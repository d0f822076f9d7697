"""Keep only the first k stored points per codebook shape of a weight file (a smaller file).

    python tools/trim_codebook.py weights/chair.npz runs/chair-2000.npz --points 2000

The codebook's point clouds are most of a weight file, and pose retrieval is as accurate with
2000 stored points per shape as with 5000 (weights/TRAINING.md, "Codebook size"; measured with
`tools/codebook_size_study.py`, which cuts the clouds the same way). The stored points are
independent draws, so the first k are a fair subsample; everything else in the file (network,
latents, bounding boxes, card) is kept as it is, and the codebook's ``meta`` and the training card
record the cut. Rebuilding the codebook at export (``n_store``) gives a file of the same size, but
needs the training cache and draws other points.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from efem_np.nn.weights import load_weights, save_weights  # noqa: E402
from efem_np.solver.codebook import CODEBOOK_PREFIX, codebook_arrays, load_codebook  # noqa: E402


def trim_codebook(weights_path, out_path, points: int) -> Path:
    """Write `weights_path` to `out_path` with each stored codebook cloud cut to its first `points`."""
    if int(points) < 1:
        raise ValueError(f"The parameter `points` must be >= 1; got {points}")
    src = load_weights(weights_path)
    codebook = load_codebook(src)
    if codebook is None or "pcl" not in codebook:
        raise ValueError(f"{weights_path} holds no codebook")
    stored = codebook["pcl"].shape[1]
    if points > stored:
        raise ValueError(f"The parameter `points` ({points}) is more than the {stored} points per shape that "
                         f"{weights_path} stores")
    if Path(out_path).resolve() == Path(weights_path).resolve():
        raise ValueError("The output must be another file than the input (the input is kept)")
    codebook["pcl"] = codebook["pcl"][:, :points]
    codebook["meta"] = {**codebook.get("meta", {}), "n_store": int(points), "trimmed_from": int(stored)}
    extra = {k: np.asarray(v) for k, v in src.extra.items()}
    extra.update(codebook_arrays(codebook))
    card = dict(src.header.get("training_card") or {})
    card["codebook_trimmed"] = {"from_points": int(stored), "to_points": int(points),
                                "how": "the first points of each stored cloud (independent draws)"}
    return save_weights(out_path, src.params, src.config, categories=src.categories, up_axis=src.up_axis,
                        training_card=card, extra_arrays=extra)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("weights", help="the weight file to read (kept as it is)")
    p.add_argument("out", help="the .npz to write")
    p.add_argument("--points", type=int, default=2000, help="stored points kept per shape (default 2000)")
    args = p.parse_args(argv)
    try:
        path = trim_codebook(args.weights, args.out, args.points)
    except (ValueError, FileNotFoundError) as e:
        print(f"trim_codebook: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
