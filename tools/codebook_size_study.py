"""How many stored points per codebook shape does pose retrieval need? (the weight files' size)

    python tools/codebook_size_study.py weights/mug.npz --category mug --n 30 --keep 5000 2500 1500 1000

The codebook holds, per training shape, its latent and a noisy cloud of `n_store` surface points
(float16); the clouds are most of a weight file. Retrieval (`efem_np.solver.reject.pose_one`)
aligns those clouds to a proposal's mesh samples by Procrustes + ICP and keeps the candidate whose
points match best in both directions. This study takes held-out generated shapes (seeds from
2,000,000, never trained on), places each at a random pose and scale, encodes 4 virtual depth
views of it, and retrieves its pose with the codebook as stored and with only the first `k`
points of every stored cloud (the points are independent draws, so the first k are a fair
subsample). The proposal's mesh samples are `n_store` (preset) samples of the true surface,
standing in for the reconstruction.

Reported per k: how often the same codebook row wins as with the full codebook, the rotation
between the two poses (median / 90th percentile, degrees), the pose error against the truth
(degrees; and of the up axis alone, which is all a shape symmetric about it determines), the
winning score, and the size the weight file would have. With fewer stored points
than mesh samples the score weighs the two directions unequally (it is a pooled fraction); the
``--balanced`` column scores each direction's fraction separately and averages them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from efem_np import shapes  # noqa: E402
from efem_np.solver.codebook import load_codebook  # noqa: E402
from efem_np.geometry import normalize_mesh, render_depth_views, sample_surface  # noqa: E402
from efem_np.prior import load_prior  # noqa: E402
from efem_np.solver.config import load_preset  # noqa: E402
from efem_np.solver.reject import pose_one, prepare_codebook  # noqa: E402


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(a.T @ b).magnitude()))


def _tilt(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between the canonical up axes two rotations map to the world (what a shape that is
    symmetric about its up axis, a bottle, bowl or can, determines)."""
    return float(np.degrees(np.arccos(np.clip(a[:, 2] @ b[:, 2], -1.0, 1.0))))


def _truncated(codebook: dict, k: int) -> dict:
    cb = dict(codebook)
    cb["pcl"] = np.asarray(codebook["pcl"])[:, :k]
    return prepare_codebook(cb)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights")
    ap.add_argument("--category", default="mug", help="generator category of the held-out shapes")
    ap.add_argument("--preset", help="solver preset (default: the prior's category)")
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--keep", type=int, nargs="+", default=[5000, 2500, 1500, 1000])
    ap.add_argument("--seed0", type=int, default=2_000_000)
    ap.add_argument("--json")
    args = ap.parse_args(argv)

    prior = load_prior(args.weights, threads=1)
    cfg = load_preset(args.preset or args.category)
    full = load_codebook(prior.weights)
    stored = np.asarray(full["pcl"]).shape[1]
    keeps = sorted({min(k, stored) for k in args.keep}, reverse=True)
    books = {k: _truncated(full, k) for k in keeps}
    size_other = Path(args.weights).stat().st_size - np.asarray(full["pcl"]).nbytes
    cats = shapes.KITCHEN if args.category == "kitchen" else (args.category,)
    rows = {k: {"same": [], "rot_vs_full": [], "err": [], "tilt": [], "score": [], "err_bal": [], "same_bal": []}
            for k in keeps}
    for i in range(args.n):
        seed = args.seed0 + i
        rng = np.random.default_rng(seed)
        mesh = normalize_mesh(shapes.generate(cats[i % len(cats)], seed))[0]
        rot = Rotation.random(random_state=seed).as_matrix()
        scale, shift = float(rng.uniform(0.08, 0.2)), rng.normal(size=3)
        views = np.concatenate(render_depth_views(mesh, 4, seed=rng))
        pts = views[rng.integers(0, len(views), prior.n_points)]
        latent = prior.encode(scale * pts @ rot.T + shift)
        samples = scale * sample_surface(mesh, cfg.n_store, rng, pick="choice")[0] @ rot.T + shift
        center, s_obs = np.asarray(latent.center[0], np.float64), float(latent.scale[0])
        ref = None
        for k in keeps:
            out = {}
            for balanced in (False, True):
                r, t, factor, s_db, score, j = pose_one(samples, center, latent.z_so3[0], latent.z_inv[0], s_obs,
                                                        books[k], cfg, balanced_score=balanced)
                out[balanced] = (r, j, score)
            if ref is None:
                ref = out
            rows[k]["same"].append(out[False][1] == ref[False][1])
            rows[k]["rot_vs_full"].append(_angle(out[False][0], ref[False][0]))
            rows[k]["err"].append(_angle(out[False][0], rot))
            rows[k]["tilt"].append(_tilt(out[False][0], rot))
            rows[k]["score"].append(out[False][2])
            rows[k]["same_bal"].append(out[True][1] == ref[False][1])
            rows[k]["err_bal"].append(_angle(out[True][0], rot))
        print(f"shape {i + 1}/{args.n} done", file=sys.stderr, flush=True)
    print(f"{args.weights}: {args.n} held-out {args.category} shapes (seeds {args.seed0}…), mesh samples "
          f"{cfg.n_store}, stored points {stored}")
    print("| stored points | same row as full | rotation vs full, median / p90 (°) | pose error vs truth, median (°) "
          "| up-axis error, median / p90 (°) | score, median | balanced score: same row / error (°) | weight file (MB) |")
    print("|---|---|---|---|---|---|---|---|")
    summary = {}
    for k in keeps:
        r = rows[k]
        size = (size_other + np.asarray(full["pcl"])[:, :k].nbytes) / 1e6
        summary[k] = {key: [float(v) for v in vals] for key, vals in r.items()}
        print(f"| {k} | {np.mean(r['same']):.2f} | {np.median(r['rot_vs_full']):.1f} / "
              f"{np.percentile(r['rot_vs_full'], 90):.1f} | {np.median(r['err']):.1f} | {np.median(r['tilt']):.1f} / "
              f"{np.percentile(r['tilt'], 90):.1f} | {np.median(r['score']):.3f} | "
              f"{np.mean(r['same_bal']):.2f} / {np.median(r['err_bal']):.1f} | {size:.1f} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "rows": summary}, indent=1))


if __name__ == "__main__":
    main()
