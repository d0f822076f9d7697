"""How often one object comes out as two instances, and how well the one-surface rule tells them apart.

Segments each scene with the one-surface rule turned off (``surface_overlap_th = 1``) and, for
every pair of accepted instances whose reconstructions come near each other, prints the share of
the less confident one's surface that lies within `--tol` (canonical units x the larger scale) of
the other's, the share of its scene points that are the other's too (the rule needs both above
`surface_overlap_th` and `surface_overlap_points`), and whether the two are one ground-truth
object (each has its best IoU, > 0.25, with the same object) or two. A threshold on that share that removes every "same" pair and no
"different" one is what `surface_overlap_th` should be.

    python tools/duplicate_study.py SCENE.npz [SCENE.npz ...] [--prior mug] [--json out.json]

Scenes whose file names no prior is given for take the prior named by the scene's category
(chair -> chair, mug -> mug, anything else -> kitchen).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from scipy.spatial import cKDTree

import efem_np
from efem_np.io import read_scene


def _prior_for(category: str) -> str:
    return category if category in ("mug", "chair") else "kitchen"


def _best_object(mask, instance):
    """(object id, IoU) of the ground-truth object a mask overlaps best."""
    ids = np.unique(instance[instance >= 0])
    if not len(ids):
        return -1, 0.0
    ious = [np.sum(mask & (instance == k)) / np.sum(mask | (instance == k)) for k in ids]
    j = int(np.argmax(ious))
    return int(ids[j]), float(ious[j])


def study(path, prior=None, tol=0.1, seed=0):
    scene = read_scene(path)
    prior = prior or _prior_for(scene["categories"][0])
    start = time.perf_counter()
    seg = efem_np.segment(scene["points"], scene.get("normals"), priors=(prior,), seed=seed,
                          preset={"surface_overlap_th": 1.0})
    seconds = time.perf_counter() - start
    verts = [np.asarray(m.vertices, np.float64) for m in seg.meshes]
    matches = [_best_object(seg.masks[k], scene["instance"]) for k in range(len(seg))]
    pairs = []
    for i in range(len(seg)):              # most confident first: j < i is the more confident one
        for j in range(i):
            if not len(verts[i]) or not len(verts[j]):
                continue
            dist = tol * max(seg.scales[i], seg.scales[j])
            gap, _ = cKDTree(verts[j]).query(verts[i], distance_upper_bound=dist)
            share = float(np.mean(np.isfinite(gap)))
            if share == 0.0:
                continue
            points = float(np.sum(seg.masks[i] & seg.masks[j]) / max(1, np.sum(seg.masks[i])))
            (oi, ii), (oj, ij) = matches[i], matches[j]
            same = oi == oj and oi >= 0 and ii > 0.25 and ij > 0.25
            pairs.append({"less_confident": i, "more_confident": j, "share": share,
                          "points_share": points, "same_object": bool(same),
                          "objects": [oi, oj],
                          "ious": [ii, ij], "scores": [float(seg.scores[i]), float(seg.scores[j])]})
    return {"scene": str(path), "prior": prior, "instances": len(seg), "objects": int(scene["instance"].max()) + 1,
            "seconds": seconds, "pairs": pairs}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--prior", help="prior for every scene (default: by the scene's category)")
    ap.add_argument("--tol", type=float, default=0.1, help="distance in canonical units (default: 0.1)")
    ap.add_argument("--json", help="also write every record to this file")
    args = ap.parse_args(argv)
    records = []
    for path in args.scenes:
        rec = study(path, args.prior, args.tol)
        records.append(rec)
        print(f"{rec['scene']}: {rec['instances']} instances, {rec['objects']} objects, {rec['seconds']:.0f} s",
              flush=True)
        for p in rec["pairs"]:
            print(f"  {p['less_confident']} on {p['more_confident']}: share {p['share']:.2f} "
                  f"points {p['points_share']:.2f}  objects {p['objects'][0]}/{p['objects'][1]}  "
                  f"{'SAME object' if p['same_object'] else 'different objects'}  IoU {p['ious'][0]:.2f}/"
                  f"{p['ious'][1]:.2f}  scores {p['scores'][0]:.2f}/{p['scores'][1]:.2f}", flush=True)
        if args.json:
            with open(args.json, "w") as f:
                json.dump(records, f, indent=1)
    for key in ("share", "points_share"):
        same = [p[key] for r in records for p in r["pairs"] if p["same_object"]]
        diff = [p[key] for r in records for p in r["pairs"] if not p["same_object"]]
        print(f"{key}: same-object pairs {len(same)}: {sorted(np.round(same, 2).tolist())}; different-object "
              f"pairs {len(diff)}, largest: {sorted(np.round(diff, 2).tolist())[-8:]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
