"""Training throughput of the shape prior on this machine (needs torch, the `train` extra).

    python tools/bench_train.py                                  # mug, half and quarter widths
    python tools/bench_train.py --baseline /tmp/model_before.py  # also an older efem_np/train/model.py
    python tools/bench_train.py --json out.json --repeats 5
    python tools/bench_train.py --widths 0.25 --compile          # also torch.compile'd, side by side
    python tools/bench_train.py --widths 0.25 --category chair   # the authors' chair network (attention)
    python tools/bench_train.py --widths 0.25 --decoder-hidden 64  # also with a narrower decoder, side by side

One training iteration as `efem_np.train.loop` runs it: the batch (`make_sample` with augmentation
v1 on analytic stand-in shapes), forward, the loss, backward, the two gradient-norm clips and the
Adam step, at batch 16, N_O 512 and 2048 queries (1024 uniform + 1024 near) unless told
otherwise. Each figure is the best of `--repeats` iterations after one warm-up; the versions are
interleaved iteration by iteration, so a load that comes and goes hits them alike. Other
processes on the machine slow every figure down: take the best of several runs.

An older model file (``--baseline``, e.g. ``git show <commit>:efem_np/train/model.py``) is
imported as a sibling module of `efem_np.train.model`, so it must accept the same constructor and
``forward(points, queries, centroid_noise)``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from efem_np.config import NetworkConfig  # noqa: E402
from efem_np.train.augment import AugmentConfig, make_sample  # noqa: E402
from efem_np.train.config import network_for  # noqa: E402
from efem_np.train.model import ShapePriorNet, sdf_loss_terms  # noqa: E402


def stand_in_shape(seed: int) -> dict:
    """An ellipsoid-like shape with a cache's arrays (for timing only: the SDF is approximate)."""
    rng = np.random.default_rng(seed)
    axes = np.array([0.5, 0.3 + 0.15 * rng.random(), 0.25 + 0.2 * rng.random()])

    def sdf(p):
        k0 = np.linalg.norm(p / axes, axis=-1)
        return (k0 - 1) * axes.min()

    def surface(n):
        v = rng.standard_normal((n, 3))
        return v / np.linalg.norm(v, axis=-1, keepdims=True) * axes

    uni = (rng.random((20_000, 3)) - 0.5) * 1.1
    near = surface(20_000) + rng.normal(0, 0.02, (20_000, 3))
    views, offs = [], [0]
    for _ in range(12):
        d = rng.standard_normal(3)
        pts = surface(4000)
        pts = pts[pts @ d > 0][:1500]
        views.append(pts)
        offs.append(offs[-1] + len(pts))
    f = lambda a: a.astype(np.float32)  # noqa: E731
    return {"uniform": f(np.c_[uni, sdf(uni)]), "near": f(np.c_[near, sdf(near)]), "surface": f(surface(20_000)),
            "views": f(np.concatenate(views)), "view_offsets": np.array(offs, np.int64)}


def load_model_class(path: Path):
    spec = importlib.util.spec_from_file_location("efem_np.train._bench_baseline_model", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module.ShapePriorNet


class Runner:
    def __init__(self, model_cls, cfg: NetworkConfig, batch: int, aug: AugmentConfig, shapes, seed=0,
                 compiled: bool = False):
        torch.manual_seed(seed)
        self.model = model_cls(cfg)
        # torch.compile wraps the same parameters, so Adam and the clips below act on them unchanged
        self.forward = torch.compile(self.model, dynamic=False) if compiled else self.model
        self.opt = torch.optim.Adam(self.model.parameters(), lr=1e-4)
        self.batch, self.aug, self.shapes = batch, aug, shapes
        self.surfaces = [s["surface"] for s in shapes]
        self.enc = list(self.model.encoder.parameters())
        self.dec = list(self.model.decoder.parameters())
        self.it = 0

    def data(self):
        rng = np.random.default_rng(self.it)
        samples = [make_sample(self.shapes[(self.it * self.batch + j) % len(self.shapes)], rng, self.aug,
                               others=self.surfaces) for j in range(self.batch)]
        noise = rng.normal(0, 0.05, (self.batch, 3)).astype(np.float32)
        return (torch.from_numpy(np.stack([s["points"] for s in samples])),
                torch.from_numpy(np.stack([s["queries"] for s in samples])),
                torch.from_numpy(np.stack([s["sdf"] for s in samples])), torch.from_numpy(noise))

    def step(self, batch):
        pts, q, gt, noise = batch
        out = self.forward(pts, q, centroid_noise=noise)
        uni, nss = sdf_loss_terms(out["sdf"], gt, self.aug.n_uniform)
        loss = 0.5 * uni + 0.5 * nss + 0.001 * (out["scale"] - 1).abs().mean() + 0.2 * out["center"].abs().sum(-1).mean()
        self.opt.zero_grad(set_to_none=True)
        loss.clamp(-4, 4).backward()
        torch.nn.utils.clip_grad_norm_(self.enc, 4.0)
        torch.nn.utils.clip_grad_norm_(self.dec, 4.0)
        self.opt.step()
        self.it += 1

    def timed(self):
        t0 = time.perf_counter()
        batch = self.data()
        t1 = time.perf_counter()
        self.step(batch)
        t2 = time.perf_counter()
        return t1 - t0, t2 - t1


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--queries", type=int, default=2048, help="uniform + near-surface queries per shape")
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--widths", default="1,0.5,0.25", help="width scales to time (1 = the authors' mug network)")
    ap.add_argument("--baseline", type=Path, help="an older efem_np/train/model.py to compare against")
    ap.add_argument("--category", default="mug", help="whose network: mug (also kitchen) or chair (VN attention, "
                    "N_O 1024)")
    ap.add_argument("--compile", action="store_true", help="also time the current network under torch.compile "
                    "(its warm-up iteration includes the compilation)")
    ap.add_argument("--decoder-hidden", type=int, metavar="H",
                    help="also time the current network with an SDF decoder of width H (efem-np train --decoder-hidden)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)

    if args.decoder_hidden is not None and args.decoder_hidden < 1:
        ap.error(f"--decoder-hidden must be a positive width; got {args.decoder_hidden}")
    torch.set_num_threads(args.threads)
    shapes = [stand_in_shape(i) for i in range(8)]
    versions = {"current": (ShapePriorNet, False)}
    if args.baseline:
        versions = {"baseline": (load_model_class(args.baseline), False), **versions}
    if args.compile:
        versions["compiled"] = (ShapePriorNet, True)
    rows = []
    for ws in [float(w) for w in args.widths.split(",")]:
        cfg = network_for(args.category, ws)
        aug = AugmentConfig.for_category(args.category, n_uniform=args.queries // 2,
                                         n_near=args.queries - args.queries // 2)
        runners = {name: Runner(cls, cfg, args.batch, aug, shapes, compiled=compiled)
                   for name, (cls, compiled) in versions.items()}
        if args.decoder_hidden is not None:
            runners[f"decoder{args.decoder_hidden}"] = Runner(ShapePriorNet, cfg.replace(decoder_hidden=args.decoder_hidden),
                                                              args.batch, aug, shapes)
        for r in runners.values():  # warm-up (Numba compilation, allocator)
            r.timed()
        best = {name: [np.inf, np.inf] for name in runners}
        for _ in range(args.repeats):
            for name, r in runners.items():
                d, s = r.timed()
                best[name][0] = min(best[name][0], d)
                best[name][1] = min(best[name][1], s)
        for name, (d, s) in best.items():
            total = d + s
            hidden = getattr(runners[name].model, "cfg", cfg).decoder_hidden
            rows.append({"network": f"x{ws:g}", "feat_dims": list(cfg.feat_dims), "c_dim": cfg.c_dim,
                         "decoder_hidden": hidden, "version": name, "data_s": d, "step_s": s,
                         "iter_s": total, "iters_per_hour": 3600.0 / total})
            print(f"width x{ws:<5g} {name:<9} feat {cfg.feat_dims[0]}..{cfg.feat_dims[-1]} c {cfg.c_dim} "
                  f"hidden {hidden}: data {d:.3f} s + step {s:.3f} s = {total:.3f} s/it "
                  f"-> {3600.0 / total:,.0f} it/h", flush=True)
    meta = {"category": args.category, "batch": args.batch, "queries": args.queries, "n_points": aug.n_points,
            "threads": args.threads,
            "cpu_count": os.cpu_count(), "platform": platform.platform(), "torch": torch.__version__,
            "load_avg": os.getloadavg() if hasattr(os, "getloadavg") else None}
    if args.json:
        args.json.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
