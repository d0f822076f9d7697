"""Time per phase of `efem_np.segment` on scene files (no torch).

    python tools/bench_segment.py ../shared/data/scenes/mug_z/scene_000.npz            # shipped mug prior
    python tools/bench_segment.py SCENE.npz --prior weights/mug.npz --set init_count=[200]
    python tools/bench_segment.py SCENE.npz --random-width 0.5 --set phase1_steps=1 --set phase2_steps=0

``--random-width S`` builds a prior with random weights at S × the authors' mug widths (encoder
widths and c_dim × S, decoder hidden max(128, 256 S)) and a codebook of 32 generated mugs encoded
by it. Its SDF is meaningless, so proposal counts after the first removals say nothing; use it
with few steps to measure what one step costs at the preset's full proposal count (the dominant
cost of the authors' loop) until a trained prior ships.

Prints per scene a markdown table of seconds per phase (prepare = validation and normals, init,
mstep, encode, estep, removal, reject, accept, total), then a profile of every EM step (last
repeat): proposals entering it, the decoder's queries (neighbourhood points), how many rows the
decoder evaluated (all the queries, or with ``screen_cell`` the cube representatives and the
queries they could not rule out), how many queries lie in the |sdf| band where the normal angle
matters, how many got a gradient, how many carry a weight above e^-100 (within both thresholds),
and the seconds of its encoder and E-step; then the points and the machine (cores,
EFEM_NP_THREADS). ``--repeats`` reports the median.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import efem_np  # noqa: E402
from efem_np.solver.config import parse_override  # noqa: E402

PHASES = ("prepare", "init", "mstep", "encode", "estep", "removal", "reject", "accept", "total")
PROFILE = ("proposals", "queries", "evaluated", "in_band", "gradients", "weighted", "encode_s", "estep_s")


def step_table(profile) -> tuple[list[str], list[dict]]:
    """Markdown lines and rows of the per-step profile, the priors of a step summed."""
    rows = {}
    for entry in profile:
        row = rows.setdefault((entry["episode"], entry["step"]), dict.fromkeys(PROFILE, 0))
        for key in PROFILE:
            row[key] += entry[key]
    total = {key: sum(r[key] for r in rows.values()) for key in PROFILE}
    lines = ["| episode | step | " + " | ".join(PROFILE) + " | share in band | share weighted |",
             "|" + "---|" * (len(PROFILE) + 4)]

    def cells(r):
        q = max(r["queries"], 1)
        return (" | ".join(f"{r[k]:.2f}" if k.endswith("_s") else f"{r[k]:,}" for k in PROFILE)
                + f" | {r['in_band'] / q:.3f} | {r['weighted'] / q:.3f}")

    for (episode, step), r in sorted(rows.items()):
        lines.append(f"| {episode} | {step} | {cells(r)} |")
    lines.append(f"| all | | {cells(total)} |")
    return lines, [dict(episode=e, step=s, **r) for (e, s), r in sorted(rows.items())]


def random_prior(width: float, folder: Path):
    """A random-weight prior at `width` × the mug widths, with a 32-mug codebook (see the docstring)."""
    from efem_np.solver.codebook import codebook_arrays, pca_basis
    from efem_np.config import NetworkConfig
    from efem_np.nn import random_parameters
    from efem_np.nn.weights import load_weights, save_weights
    from efem_np.prior import ShapePrior
    from efem_np.shapes import generate

    base = NetworkConfig.efem_mug()
    cfg = base.replace(feat_dims=tuple(max(4, int(round(c * width))) for c in base.feat_dims),
                       c_dim=max(8, int(round(base.c_dim * width))), center_hidden=max(8, int(round(128 * width))),
                       decoder_hidden=max(128, int(round(256 * width))))
    params = random_parameters(cfg, seed=0)
    path = save_weights(folder / "random.npz", params, cfg, categories=["mug"], up_axis="z")
    prior = ShapePrior(load_weights(path))
    rng = np.random.default_rng(0)
    clouds = []
    for seed in range(32):
        mesh = generate("mug", seed=4_000_000 + seed)
        import trimesh

        pts = np.asarray(trimesh.sample.sample_surface(mesh, 5000, seed=seed)[0], dtype=np.float64)
        ext = mesh.extents.max()
        clouds.append((pts - mesh.bounds.mean(axis=0)) / ext)
    fewer = np.stack([c[rng.integers(0, 5000, cfg.n_points)] for c in clouds])
    lat = prior.encode(fewer)
    basis, proj, var = pca_basis(lat.z_so3)
    cb = {"z_so3": lat.z_so3, "z_inv": lat.z_inv, "scale": lat.scale, "center": lat.center,
          "center_offset": np.zeros((32, 3), np.float32), "z_so3_basis": basis.astype(np.float32),
          "z_so3_proj": proj.astype(np.float32), "z_so3_var": var.astype(np.float32),
          "bbox": np.zeros((32, 3), np.float32), "bbox_c": np.zeros((32, 3), np.float32),
          "pcl": np.stack(clouds).astype(np.float16), "names": np.array([f"mug{i}" for i in range(32)]),
          "meta": {"n_store": 5000, "category": "mug", "note": "random-weight benchmark prior"}}
    path = save_weights(folder / "random.npz", params, cfg, categories=["mug"], up_axis="z",
                        extra_arrays=codebook_arrays(cb))
    return ShapePrior(load_weights(path)), cfg


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenes", nargs="+", help="scene files (.npz with points/normals, or any segment input)")
    parser.add_argument("--prior", action="append", help="prior name or weight file (default: mug)")
    parser.add_argument("--random-width", type=float, help="use a random-weight prior at this width instead")
    parser.add_argument("--set", action="append", default=[], dest="settings", metavar="KEY=VALUE")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--json", help="also write the timings as JSON here")
    args = parser.parse_args(argv)

    overrides = dict(parse_override(s) for s in args.settings)
    tmp = tempfile.TemporaryDirectory()
    if args.random_width:
        prior, cfg = random_prior(args.random_width, Path(tmp.name))
        priors = (prior,)
        label = (f"random weights, widths {cfg.feat_dims[0]}..{cfg.feat_dims[-1]}, c_dim {cfg.c_dim}, "
                 f"decoder {cfg.decoder_blocks}x{cfg.decoder_hidden}")
    else:
        priors = tuple(args.prior or ("mug",))
        label = ", ".join(priors)
    threads = os.environ.get("EFEM_NP_THREADS", f"all ({os.cpu_count()})")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, threads {threads}; "
          f"prior: {label}; overrides: {overrides or 'none'}\n")
    report = []
    for scene in args.scenes:
        runs = []
        for _ in range(max(1, args.repeats)):
            seg = efem_np.segment(scene, priors=priors, preset=overrides or None, seed=args.seed)
            runs.append(seg)
        med = {p: float(np.median([r.timings.get(p, 0.0) for r in runs])) for p in PHASES}
        counts = getattr(runs[-1], "active_counts", None)
        print(f"### {scene}: {len(runs[-1].labels)} points, {len(runs[-1])} instances "
              f"(median of {len(runs)})\n")
        print("| " + " | ".join(PHASES) + " |")
        print("|" + "---|" * len(PHASES))
        print("| " + " | ".join(f"{med[p]:.2f}" for p in PHASES) + " |\n")
        if counts:
            print("active proposals per step: " + ", ".join(f"{s}:{sum(c)}" for s, c in counts) + "\n")
        lines, steps = step_table(runs[-1].step_profile)
        print("\n".join(lines) + "\n")
        report.append({"scene": str(scene), "points": len(runs[-1].labels), "instances": len(runs[-1]),
                       "seconds": med, "active": counts, "steps": steps})
    if args.json:
        Path(args.json).write_text(json.dumps({"prior": label, "overrides": overrides, "scenes": report}, indent=1))
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
