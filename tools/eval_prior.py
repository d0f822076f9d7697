"""Reconstruction quality of a prior: held-out generated shapes and the real meshes in ../shared.

    python tools/eval_prior.py weights/mug.npz --category mug --json runs/eval-mug.json

For each object (normalised to the canonical unit box, Z up):
- input: `--views` (4) virtual depth views (at elevations in `--elevation`, default the training
  views' range) fused and resampled to N_O points, optionally under a
  random rotation and scale ("so3": R ∈ SO(3), s ∈ [0.5, 2]) — the prior is SIM(3)-equivariant,
  so the figures should not change;
- reconstruction: `ShapePrior.encode` then `ShapePrior.mesh` (128³ coarse-to-fine), mapped back
  to the object frame;
- Chamfer-L1 (mean of both directions, 20k surface samples each), as a percentage of the object's
  bounding-box diagonal; occupancy IoU on 20k uniform points of the [-0.55, 0.55]³ box
  against the robust signed distance of the truth; the predicted scale over the true one (1 for
  a unit-size object: a prior that sees too little of an object tends to guess it smaller).

    python tools/eval_prior.py weights/mug.npz --category mug --views 1 --elevation 0 10   # one side view

Real meshes are evaluation objects only (never trained on). Runs on the NumPy network, no torch.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from efem_np import shapes  # noqa: E402
from efem_np.evaluation import chamfer_l1  # noqa: E402
from efem_np.geometry import MeshSDF, load_mesh_folder, normalize_mesh, render_depth_views, sample_surface  # noqa: E402
from efem_np.prior import load_prior  # noqa: E402

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes"
REAL_FOLDERS = {"mug": ("mug",), "chair": ("chair",), "kitchen": ("bottle", "bowl", "can", "mug")}
GENERATED = {"mug": ("mug",), "chair": ("chair",), "kitchen": shapes.KITCHEN}


def reconstruct(prior, mesh, rng, *, n_views, transform, elevation=None):
    """Chamfer-L1 (% of diagonal), IoU and relative scale of the prior's reconstruction of a canonical mesh."""
    views = render_depth_views(mesh, n_views, seed=rng, **({} if elevation is None else {"elevation_range": elevation}))
    pts = np.concatenate(views)
    pts = pts[rng.integers(0, len(pts), prior.n_points)]
    rot, scale = np.eye(3), 1.0
    if transform == "so3":
        rot = Rotation.random(random_state=rng.integers(2 ** 31)).as_matrix()
        scale = float(rng.uniform(0.5, 2.0))
    shift = rng.normal(size=3)
    latent = prior.encode(scale * pts @ rot.T + shift)
    relative_scale = float(np.asarray(latent.scale).reshape(-1)[0]) / scale
    recon = prior.mesh(latent)
    diag = float(np.linalg.norm(mesh.extents))
    if len(recon.faces) == 0:
        return {"chamfer_pct": float("inf"), "iou": 0.0, "scale": relative_scale}
    back = ((np.asarray(recon.vertices) - shift) @ rot) / scale          # into the object frame
    recon.vertices = back
    a = sample_surface(recon, 20_000, rng, pick="choice")[0]
    b = sample_surface(mesh, 20_000, rng, pick="choice")[0]
    chamfer = chamfer_l1(a, b)
    q = rng.uniform(-0.55, 0.55, size=(20_000, 3))
    truth = MeshSDF(mesh).signed_distance(q) <= 0
    pred = prior.sdf(latent, scale * q @ rot.T + shift) <= 0
    iou = float(np.sum(truth & pred) / max(np.sum(truth | pred), 1))
    return {"chamfer_pct": float(100 * chamfer / diag), "iou": iou, "scale": relative_scale}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("weights")
    ap.add_argument("--category", required=True, choices=sorted(REAL_FOLDERS))
    ap.add_argument("--generated", type=int, default=20, help="held-out generated shapes (seeds from 2,000,000)")
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--elevation", type=float, nargs=2, metavar=("LO", "HI"),
                    help="camera elevations in degrees (default: the training views' range)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    prior = load_prior(args.weights)
    rng = np.random.default_rng(args.seed)
    objects = []
    cats = GENERATED[args.category]
    for i in range(args.generated):
        cat = cats[i % len(cats)]
        objects.append(("generated", f"{cat}-{2_000_000 + i}", normalize_mesh(shapes.generate(cat, 2_000_000 + i))[0]))
    if SHARED.exists():
        for folder in REAL_FOLDERS[args.category]:
            meshes, skipped = load_mesh_folder(SHARED / folder)
            objects += [("real", f"{folder}/{name}", m) for name, m in meshes]
            for name, reason in skipped:
                print(f"skipped {folder}/{name}: {reason}")
    else:
        print(f"{SHARED} not found: real meshes skipped")
    rows = []
    t0 = time.perf_counter()
    for kind, name, mesh in objects:
        for transform in ("none", "so3"):
            r = reconstruct(prior, mesh, rng, n_views=args.views, transform=transform, elevation=args.elevation)
            rows.append({"set": kind, "name": name, "transform": transform, **r})
    summary = {}
    for kind in ("generated", "real"):
        for transform in ("none", "so3"):
            sel = [r for r in rows if r["set"] == kind and r["transform"] == transform]
            if sel:
                summary[f"{kind}/{transform}"] = {
                    "n": len(sel),
                    "chamfer_pct_median": float(np.median([r["chamfer_pct"] for r in sel])),
                    "chamfer_pct_mean": float(np.mean([r["chamfer_pct"] for r in sel])),
                    "iou_mean": float(np.mean([r["iou"] for r in sel])),
                    "scale_median": float(np.median([r["scale"] for r in sel]))}
    print(f"{'set/transform':22s}{'n':>4s}{'Chamfer-L1 % diag (median / mean)':>36s}{'IoU':>8s}{'scale':>8s}")
    for key, s in summary.items():
        print(f"{key:22s}{s['n']:4d}{s['chamfer_pct_median']:18.2f} / {s['chamfer_pct_mean']:<15.2f}{s['iou_mean']:8.3f}"
              f"{s['scale_median']:8.3f}")
    print(f"{len(rows)} reconstructions in {time.perf_counter() - t0:.0f} s")
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "rows": rows}, indent=1))
    return summary


if __name__ == "__main__":
    main()
