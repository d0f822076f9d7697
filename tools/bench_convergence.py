"""How fast does a training recipe learn? The convergence benchmark of the shape prior (needs torch).

Two parts, each writing one folder per run under ``--out`` and a markdown table on ``table``:

    # (a) the decoder alone, fitting 1 or 16 mugs with fixed random latents (no encoder)
    python tools/bench_convergence.py decoder --shapes 16 --steps 2000 --cache runs/cache/mug-train
    # (b) the whole prior, one recipe variant, a fixed number of iterations
    python tools/bench_convergence.py prior base --iterations 1500 --threads 1 --out runs/convergence \\
        --cache runs/cache/mug-train --val-cache runs/cache/mug-val
    # (b') two stages: fit latents for every training shape (part (a) on the whole cache), then
    #      regress the encoder onto them and fine-tune end to end
    python tools/bench_convergence.py decoder --shapes 500 --shapes-per-step 16 --latent-lr 1e-2 \\
        --steps 3000 --eval-shapes 40 --tag stage1 --cache runs/cache/mug-train
    python tools/bench_convergence.py twostage runs/convergence/decoder/stage1 --cache ... --val-cache ...
    python tools/bench_convergence.py table runs/convergence          # both parts, as markdown

Part (b) runs `efem_np.train.loop.train` exactly as ``efem-np train`` does, with the variant's
fields of `TrainConfig` changed (``VARIANTS`` below; every variant starts from the `cpu` recipe
at quarter width, batch 16, lr 3e-4, with its lr milestones scaled to ``--iterations``). The
validation IoU (40 held-out mugs, fixed inputs) is logged every ``--val-every`` iterations with
the wall time. Runs that share the machine slow each other, so the table gives iterations and
the seconds each run measured; compare wall times only between runs made side by side.

Part (a) fits `InnerDecoder` to the SDF samples of training-cache shapes, each with its own free
or fixed latent (``z_so3`` with unit Frobenius norm, ``z_inv`` unit length, as the encoder makes
them); the IoU is taken on 10,000 of each shape's cached uniform samples, sign ≤ 0.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from efem_np.train._cache import load_shapes, open_cache  # noqa: E402
from efem_np.train.augment import AugmentConfig  # noqa: E402
from efem_np.train.config import TrainConfig, network_for  # noqa: E402
from efem_np.train.initial import decoder_input_rms, scale_decoder_inputs  # noqa: E402
from efem_np.train.loop import LOG_NAME, train  # noqa: E402
from efem_np.train.model import InnerDecoder, channel_equi_vec_normalize, sdf_loss_terms  # noqa: E402

#: Recipe variants of part (b): TrainConfig fields on top of the `cpu` recipe (quarter width,
#: batch 16, lr 3e-4). Each is one lever of the recipe, so the table isolates it.
VARIANTS = {
    "base": {},
    "frame": {"w_scale": 1.0, "w_center": 1.0},
    "sign": {"w_sign": 1.0},
    "consistency": {"w_consistency": 0.1},
    "wall-band": {"near_band": 0.02},
    "clean-first": {"clean_iterations": "half"},
    "lr1e-3": {"lr": 1e-3},
    "no-augment": {"clean_iterations": "all"},
    "few-views": {"view_range": (1, 12)},
    "pe": {"pe_freqs": 6},
    "gain": {"input_gain": True},
    # a network change that the weight format and the NumPy decoder already take: the decoder at
    # half of the quarter-width prior's 128, about half the segmentation E-step's cost per query
    "decoder64": {"decoder_hidden": 64},
    # validation and export score a moving average of the parameters (the raw ones are logged as
    # iou_raw, so one run gives both curves); its horizon of about 200 steps is below val_every
    "ema": {"ema_decay": 0.995},
}


def variant_config(name: str, iterations: int, *, category: str = "mug", width_scale: float = 0.25,
                   batch: int = 16, lr: float = 3e-4, val_every: int = 250, extra: dict | None = None) -> TrainConfig:
    fields = dict(VARIANTS[name])
    fields.update(extra or {})
    if fields.get("clean_iterations") == "half":
        fields["clean_iterations"] = iterations // 2
    elif fields.get("clean_iterations") == "all":
        fields["clean_iterations"] = iterations
    fields = {"lr": lr, **fields}
    fields.pop("pe_freqs", None)  # a network change, made by `run_prior` (the NumPy network has no PE yet)
    fields.pop("input_gain", None)  # likewise (it would fold into fc_in at export)
    decoder_hidden = fields.pop("decoder_hidden", None)
    augment = {k: fields.pop(k) for k in ("near_band", "view_range") if k in fields}
    if augment:
        network = network_for(category, width_scale)
        fields["augment"] = AugmentConfig.for_category(category, n_points=network.n_points, **augment)
        # validation keeps the category's own view counts, so that IoUs compare across variants
        fields["val_view_range"] = AugmentConfig.for_category(category).view_range
    cfg = TrainConfig.for_category(category, iterations=iterations, width_scale=width_scale, recipe="cpu",
                                   batch_size=batch, **fields)
    if decoder_hidden is not None:
        cfg = cfg.replace(network=cfg.network.replace(decoder_hidden=decoder_hidden))
    return cfg.replace(val_every=val_every, checkpoint_every=val_every)


def run_prior(args) -> None:
    unknown = [n for n in args.variants if n not in VARIANTS]
    if unknown:
        raise SystemExit(f"bench_convergence: unknown variant(s) {unknown}; known: {', '.join(VARIANTS)}")
    extra = json.loads(args.set) if args.set else {}
    for name in args.variants:
        cfg = variant_config(name, args.iterations, category=args.category, width_scale=args.width_scale,
                             batch=args.batch, lr=args.lr, val_every=args.val_every, extra=extra)
        tag = args.tag or name
        out = Path(args.out) / "prior" / tag
        out.mkdir(parents=True, exist_ok=True)
        (out / "variant.json").write_text(json.dumps({"variant": name, "extra": extra, "threads": args.threads,
                                                      "config": cfg.to_dict()}, indent=1, default=str))
        import efem_np.train.initial as initial
        import efem_np.train.loop as loop

        n_freq = VARIANTS[name].get("pe_freqs", 0)
        original, original_scaling = loop.ShapePriorNet, initial.scale_decoder_inputs
        if n_freq:
            # measured in torch only: the weight format and the NumPy decoder have no PE yet
            loop.ShapePriorNet = _with_pe_decoder(original, n_freq)
        if VARIANTS[name].get("input_gain"):
            if not cfg.normalize_decoder_inputs:
                raise SystemExit("bench_convergence: the gain variant replaces the input normalisation; leave it on")
            loop.ShapePriorNet = _with_decoder(original, GainDecoder)
            initial.scale_decoder_inputs = lambda dec, z_so3, z_inv, q: dec.set_gains(z_so3, z_inv, q)
        try:
            result = train(args.cache, args.val_cache, out, cfg, threads=args.threads, export=False,
                           progress=not args.quiet)
        finally:
            loop.ShapePriorNet, initial.scale_decoder_inputs = original, original_scaling
        print(f"{tag}: {result.iterations} iterations, best IoU {result.best_iou:.3f} at {result.best_iteration}, "
              f"{result.wall_time_s / 60:.1f} min")


# -- part (a): the decoder alone, and the latents of an auto-decoder -------------------------------------
def _iou(pred: np.ndarray, gt: np.ndarray) -> float:
    p, g = pred <= 0, gt <= 0
    union = np.count_nonzero(p | g)
    return 1.0 if union == 0 else np.count_nonzero(p & g) / union


class LatentTable(torch.nn.Module):
    """One latent per shape, in the encoder's output space: ``z_so3 = cevn(Z)`` (unit Frobenius norm)
    and ``z_inv = Σ_xyz cevn(U) ⊙ z_so3``, as `VecDGCNNEncoder` forms them, so an encoder can reach
    every latent of the table."""

    def __init__(self, n: int, c: int, init_std: float = 1.0):
        super().__init__()
        self.z = torch.nn.Parameter(init_std * torch.randn(n, c, 3))
        self.u = torch.nn.Parameter(init_std * torch.randn(n, c, 3))

    def forward(self, ids):
        z_so3 = channel_equi_vec_normalize(self.z[ids])
        z_inv = (channel_equi_vec_normalize(self.u[ids]) * z_so3).sum(dim=2)
        return z_so3, z_inv


class PEDecoder(InnerDecoder):
    """`InnerDecoder` with the authors' optional positional encoding (``use_pe``, off in their
    configs), here only to measure it: ``sin/cos(2^k π ⟨z_c, q⟩ / r)`` for k < K are appended to
    the input, r being the RMS of the inner products at initialisation. The products are
    invariant under a rotation of both z and q, so the encoding keeps the prior's equivariance."""

    def __init__(self, cfg, n_freq: int, calibrate: bool = False):
        super().__init__(cfg)
        c, h = cfg.c_dim, cfg.decoder_hidden
        self.n_freq = n_freq
        self.fc_in = torch.nn.Linear(2 * c + 1 + 2 * n_freq * c, h)
        self.register_buffer("inner_rms", torch.tensor(1.0))
        self._calibrate = calibrate  # take r from the first call's inner products

    def forward(self, z_so3, z_inv, q):
        inner = torch.einsum("bcx,bmx->bmc", z_so3, q)
        if self._calibrate:
            self.inner_rms.fill_(float(inner.detach().square().mean().sqrt()))
            self._calibrate = False
        length = torch.linalg.vector_norm(q, dim=-1, keepdim=True)
        feats = [inner, length, z_inv[:, None, :].expand(-1, q.shape[1], -1)]
        base = inner / self.inner_rms
        for k in range(self.n_freq):
            feats += [torch.sin(base * (math.pi * 2 ** k)), torch.cos(base * (math.pi * 2 ** k))]
        h = self.fc_in(torch.cat(feats, dim=-1))
        for b in range(self.n_blocks):
            h = getattr(self, f"block{b}")(h)
        return self.fc_out(torch.relu(h)).squeeze(-1)


class GainDecoder(InnerDecoder):
    """`InnerDecoder` whose first layer sees its three input groups multiplied by fixed gains
    (``fc_in.weight * gain`` column-wise), to measure the lever: the gains bring each group to RMS 1
    at initialisation while the weights keep their default size, so Adam's steps are as large
    relative to them as anywhere else. (`scale_decoder_inputs` gives the same function at
    initialisation by scaling the weights up instead.) The gains fold into ``fc_in`` at export."""

    def __init__(self, cfg):
        super().__init__(cfg)
        self.register_buffer("gain", torch.ones(2 * cfg.c_dim + 1))

    def set_gains(self, z_so3, z_inv, q):
        c = z_so3.shape[1]
        rms = decoder_input_rms(z_so3, z_inv, q)
        self.gain[:c], self.gain[c], self.gain[c + 1:] = 1 / rms["inner"], 1 / rms["length"], 1 / rms["z_inv"]
        return rms

    def fc_in_weight(self):
        return self.fc_in.weight * self.gain


def _with_decoder(network_class, decoder_class):
    """`network_class` (ShapePriorNet) with a decoder of `decoder_class`."""

    class PriorNet(network_class):
        def __init__(self, net_cfg):
            super().__init__(net_cfg)
            self.decoder = decoder_class(net_cfg)

    return PriorNet


def _with_pe_decoder(network_class, n_freq: int):
    """`network_class` (ShapePriorNet) with a `PEDecoder`, calibrated on its first call."""

    class PEPriorNet(network_class):
        def __init__(self, net_cfg):
            super().__init__(net_cfg)
            self.decoder = PEDecoder(net_cfg, n_freq, calibrate=True)

    return PEPriorNet


class _Fit:
    """Decoder + latent table fitted to the SDF samples of cached shapes (part (a) and stage 1)."""

    def __init__(self, shapes, args, net):
        self.shapes, self.args = shapes, args
        if args.gain and args.pe:
            raise SystemExit("bench_convergence: --gain and --pe are separate levers; give one")
        self.dec = PEDecoder(net, args.pe) if args.pe else GainDecoder(net) if args.gain else InnerDecoder(net)
        self.table = LatentTable(len(shapes), net.c_dim, args.latent_init)
        self.rng = np.random.default_rng(args.seed)
        self.uni = [np.asarray(s["uniform"], dtype=np.float32) for s in shapes]
        self.near = [np.asarray(s["near"], dtype=np.float32) for s in shapes]
        self.held = [u[-10_000:] for u in self.uni]  # never drawn for training below
        groups = [{"params": self.dec.parameters(), "lr": args.lr}]
        if args.latent_lr > 0:
            groups.append({"params": self.table.parameters(), "lr": args.latent_lr})
        else:
            self.table.requires_grad_(False)
        self.opt = torch.optim.Adam(groups)
        ids = np.arange(min(len(shapes), 16))
        with torch.no_grad():
            z_so3, z_inv = self.table(torch.from_numpy(ids))
            q0 = self._queries(ids)[..., :3]
            if args.pe:
                self.dec.inner_rms.fill_(float(torch.einsum("bcx,bmx->bmc", z_so3, q0).square().mean().sqrt()))
        if args.normalize_inputs:
            scale_decoder_inputs(self.dec, z_so3, z_inv, q0)
        if args.gain:
            with torch.no_grad():
                self.dec.set_gains(z_so3, z_inv, q0)

    def _queries(self, ids):
        a, rng, n = self.args, self.rng, self.args.queries // 2
        return torch.from_numpy(np.stack([np.concatenate([self.uni[i][:-10_000][rng.integers(0, len(self.uni[i]) - 10_000, n)],
                                                          self.near[i][rng.integers(0, len(self.near[i]), n)]])
                                          for i in ids]))

    def step(self):
        k = len(self.shapes)
        ids = self.rng.choice(k, min(self.args.shapes_per_step, k), replace=False)
        q = self._queries(ids)
        z_so3, z_inv = self.table(torch.from_numpy(ids))
        a, b = sdf_loss_terms(self.dec(z_so3, z_inv, q[..., :3]), q[..., 3], self.args.queries // 2)
        loss = 0.5 * a + 0.5 * b
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        return float(loss.detach())

    @torch.no_grad()
    def evaluate(self, limit=None):
        ious = []
        for i in range(min(len(self.shapes), limit or len(self.shapes))):
            z_so3, z_inv = self.table(torch.tensor([i]))
            pred = self.dec(z_so3, z_inv, torch.from_numpy(self.held[i][None, :, :3]))[0].numpy()
            ious.append(_iou(pred, self.held[i][:, 3]))
        return float(np.mean(ious)), float(np.min(ious))


def run_decoder(args) -> None:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    shapes = load_shapes(open_cache(args.cache), what="training cache")[:args.shapes]
    if len(shapes) < args.shapes:
        raise SystemExit(f"bench_convergence: the cache holds {len(shapes)} shapes, fewer than --shapes {args.shapes}")
    fit = _Fit(shapes, args, network_for(args.category, args.width_scale))
    curve = []
    t0 = time.monotonic()
    for step in range(args.steps + 1):
        if step % args.eval_every == 0 or step == args.steps:
            mean, low = fit.evaluate(args.eval_shapes)
            curve.append({"step": step, "iou": mean, "min_iou": low, "time_s": time.monotonic() - t0})
            if not args.quiet:
                print(f"step {step}: IoU {mean:.3f} (min {low:.3f}), {time.monotonic() - t0:.0f} s", flush=True)
        if step < args.steps:
            fit.step()
    tag = args.tag or (f"k{len(shapes)}-{'free' if args.latent_lr > 0 else 'fixed'}-lr{args.lr:g}-zlr{args.latent_lr:g}"
                       f"{'-norm' if args.normalize_inputs else ''}{f'-pe{args.pe}' if args.pe else ''}"
                       f"{'-gain' if args.gain else ''}")
    out = Path(args.out) / "decoder" / tag
    out.mkdir(parents=True, exist_ok=True)
    record = {k: v for k, v in vars(args).items() if k != "func"}
    (out / "curve.json").write_text(json.dumps({"args": record, "curve": curve}, indent=1))
    torch.save({"decoder": fit.dec.state_dict(), "table": fit.table.state_dict(),
                "names": [str(i) for i in range(len(shapes))]}, out / "fit.pt")
    print(f"{tag}: IoU {curve[-1]['iou']:.3f} (min {curve[-1]['min_iou']:.3f}) after {args.steps} steps, "
          f"{curve[-1]['time_s']:.0f} s")


# -- part (b'), two stages: regress the encoder onto auto-decoded latents, then fine-tune ---------------
def run_twostage(args) -> None:
    """Stage 2 of the two-stage recipe, from a stage-1 fit of part (a) over the whole training cache.

    The encoder (cpu-recipe initialisation) learns to output each training shape's latent from
    its views: ``w_latent · (‖Δz_so3‖² + ‖Δz_inv‖²)`` plus the frame terms, with the stage-1
    decoder frozen for `--freeze` iterations; after that the SDF loss trains both (end-to-end
    fine-tune). The training shapes are canonical, so the target needs no rotation.
    """
    from efem_np.train.initial import calibrate_scale, zero_center_head
    from efem_np.train.loop import _log, _validate
    from efem_np.train.stream import ShapeStream, training_batch, validation_inputs
    from efem_np.train.model import ShapePriorNet

    torch.set_num_threads(args.threads)
    shapes = load_shapes(open_cache(args.cache), what="training cache")
    val = validation_inputs(load_shapes(open_cache(args.val_cache), what="validation cache"),
                      variant_config("base", args.iterations))
    fit = torch.load(Path(args.fit) / "fit.pt", weights_only=True)
    n_freq = json.loads((Path(args.fit) / "curve.json").read_text())["args"].get("pe", 0)
    cfg = variant_config("base", args.iterations, batch=args.batch, lr=args.lr)
    torch.manual_seed(cfg.seed)
    model = (_with_pe_decoder(ShapePriorNet, n_freq) if n_freq else ShapePriorNet)(cfg.network)
    zero_center_head(model)
    stream = ShapeStream(len(shapes), cfg.batch_size, cfg.seed)
    surfaces = [s["surface"] for s in shapes]
    model = calibrate_scale(model, training_batch(shapes, surfaces, stream, cfg, 0), 1.0)
    model.decoder.load_state_dict(fit["decoder"])
    model.decoder._calibrate = False  # the fit's inner-product RMS came with its state
    if fit["table"]["z"].shape[0] != len(shapes):
        raise SystemExit(f"bench_convergence: the fit holds {fit['table']['z'].shape[0]} latents for {len(shapes)} "
                         f"training shapes; fit the whole cache")
    table = LatentTable(len(shapes), cfg.network.c_dim)
    table.load_state_dict(fit["table"])
    opt = torch.optim.Adam([{"params": model.encoder.parameters(), "lr": args.lr},
                            {"params": model.decoder.parameters(), "lr": args.lr * args.decoder_lr_scale}])
    out = Path(args.out) / "prior" / (args.tag or "twostage")
    out.mkdir(parents=True, exist_ok=True)
    (out / "variant.json").write_text(json.dumps({"variant": "twostage", "extra": {
        "fit": str(args.fit), "freeze": args.freeze, "w_latent": args.w_latent, "lr": args.lr}}, indent=1))
    log = out / LOG_NAME
    if log.exists():
        log.unlink()
    t0 = time.monotonic()
    _log(log, {"event": "val", "iteration": 0, "iou": _validate(model, val), "time_s": 0.0})
    window = []
    for it in range(args.iterations):
        for g, scale in zip(opt.param_groups, (1.0, args.decoder_lr_scale)):
            g["lr"] = cfg.lr_at(it) * scale
        t_it = time.monotonic()
        points, queries, sdf_gt, noise = training_batch(shapes, surfaces, stream, cfg, it)
        ids = torch.tensor(stream.indices(it))
        with torch.no_grad():
            z_t, zi_t = table(ids)
        z_so3, z_inv, s, t = model.encode(points, noise)
        lat = ((z_so3 - z_t).square().sum(dim=(1, 2)) + (z_inv - zi_t).square().sum(dim=1)).mean()
        frame = (s - 1).abs().mean() + t.abs().sum(dim=-1).mean()
        total = args.w_latent * lat + args.w_frame * frame
        if it >= args.freeze:
            sdf = model.decode(z_so3, z_inv, s, t, queries)
            uni, nss = sdf_loss_terms(sdf, sdf_gt, cfg.augment.n_uniform)
            total = total + 0.5 * uni + 0.5 * nss
        opt.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.encoder.parameters(), cfg.grad_clip)
        torch.nn.utils.clip_grad_norm_(model.decoder.parameters(), cfg.grad_clip)
        if it < args.freeze:
            model.decoder.zero_grad(set_to_none=True)
        opt.step()
        window.append((float(lat.detach()), float(frame.detach()), time.monotonic() - t_it))
        if (it + 1) % 10 == 0:
            w = np.array(window)
            _log(log, {"event": "train", "iteration": it + 1, "loss_latent": float(w[:, 0].mean()),
                       "loss_frame": float(w[:, 1].mean()), "s_per_iter": float(w[:, 2].mean()),
                       "time_s": time.monotonic() - t0})
            window.clear()
        if (it + 1) % args.val_every == 0 or it + 1 == args.iterations:
            iou = _validate(model, val)
            _log(log, {"event": "val", "iteration": it + 1, "iou": iou, "time_s": time.monotonic() - t0})
            if not args.quiet:
                print(f"iteration {it + 1}: IoU {iou:.3f}, latent {float(lat.detach()):.4f}, {time.monotonic() - t0:.0f} s",
                      flush=True)
    torch.save({"model": model.state_dict(), "scale_factor": model.cfg.scale_factor}, out / "model.pt")


# -- the tables ----------------------------------------------------------------------------------------
def _prior_rows(folder: Path):
    for run in sorted(p for p in (folder / "prior").glob("*") if (p / LOG_NAME).exists()):
        vals, speed = [], []
        for line in (run / LOG_NAME).read_text().splitlines():
            rec = json.loads(line)
            if rec.get("event") == "val":
                vals.append((rec["iteration"], rec["iou"], rec.get("time_s", float("nan"))))
            elif rec.get("event") == "train" and "s_per_iter" in rec:
                speed.append(rec["s_per_iter"])
        meta = json.loads((run / "variant.json").read_text()) if (run / "variant.json").exists() else {}
        yield run.name, meta, vals, (float(np.median(speed)) if speed else float("nan"))


def table(args) -> None:
    folder = Path(args.folder)
    rows = list(_prior_rows(folder))
    if rows:
        its = sorted({v[0] for _, _, vals, _ in rows for v in vals})
        print("| run | changed fields | " + " | ".join(str(i) for i in its) + " | best | min (wall) | s / it |")
        print("|---|---|" + "---|" * len(its) + "---|---|---|")
        for name, meta, vals, speed in rows:
            by_it = {i: iou for i, iou, _ in vals}
            changed = {k: v for k, v in {**VARIANTS.get(meta.get("variant"), {}), **meta.get("extra", {})}.items()}
            best = max(vals, key=lambda v: v[1]) if vals else None
            cells = [f"{by_it[i]:.3f}" if i in by_it else "" for i in its]
            wall = f"{vals[-1][2] / 60:.0f}" if vals else ""
            print(f"| {name} | {json.dumps(changed) if changed else '(cpu recipe)'} | " + " | ".join(cells)
                  + f" | {best[1]:.3f} @ {best[0]} | {wall} | {speed:.2f} |" if best else " |  |  |  |")
    curves = sorted((folder / "decoder").glob("*/curve.json"))
    if curves:
        print()
        print("| decoder run | shapes | latents | lr | latent lr | inputs | steps | IoU mean / min | s |")
        print("|---|---|---|---|---|---|---|---|---|")
        for path in curves:
            rec = json.loads(path.read_text())
            a, last = rec["args"], rec["curve"][-1]
            inputs = "RMS-normalised" if a.get("normalize_inputs") else "gain to RMS 1" if a.get("gain") else "raw"
            if a.get("pe"):
                inputs += f" + PE {a['pe']}"
            print(f"| {path.parent.name} | {a['shapes']} | {'free' if a['latent_lr'] > 0 else 'fixed'} | {a['lr']:g} | "
                  f"{a['latent_lr']:g} | {inputs} | {last['step']} | {last['iou']:.3f} / {last['min_iou']:.3f} | "
                  f"{last['time_s']:.0f} |")


def _run_options(parser, *, val_cache: bool) -> None:
    """What every kind of run takes: threads, where the data is and where the run goes."""
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--tag", help="folder name of the run (default: from its settings)")
    parser.add_argument("--cache", required=True)
    if val_cache:
        parser.add_argument("--val-cache", required=True)
    parser.add_argument("--out", default="runs/convergence")
    parser.add_argument("--quiet", action="store_true")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("prior", help="(b) train the whole prior with recipe variant(s)")
    p.add_argument("variants", nargs="+", metavar="VARIANT", help=f"one or more of: {', '.join(VARIANTS)}")
    p.add_argument("--iterations", type=int, default=1500)
    p.add_argument("--val-every", type=int, default=250)
    p.add_argument("--category", default="mug")
    p.add_argument("--width-scale", type=float, default=0.25)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--set", help="JSON of further TrainConfig fields, e.g. '{\"w_sign\": 5}'")
    _run_options(p, val_cache=True)
    p.set_defaults(func=run_prior)
    d = sub.add_parser("decoder", help="(a) the decoder alone with fixed or free latents")
    d.add_argument("--shapes", type=int, default=1)
    d.add_argument("--steps", type=int, default=2000)
    d.add_argument("--shapes-per-step", type=int, default=4)
    d.add_argument("--queries", type=int, default=2048)
    d.add_argument("--lr", type=float, default=1e-3)
    d.add_argument("--latent-lr", type=float, default=0.0, help="0: the latents stay fixed (random)")
    d.add_argument("--latent-init", type=float, default=1.0, help="std of the raw latent parameters")
    d.add_argument("--gain", action="store_true",
                   help="fixed gains that bring each input group to RMS 1, the weights left at their default size")
    d.add_argument("--normalize-inputs", action="store_true",
                   help="divide fc_in's input groups by their initial RMS, as the cpu recipe does")
    d.add_argument("--pe", type=int, default=0, metavar="K",
                   help="K frequencies of the authors' positional encoding of the inner products (0: off)")
    d.add_argument("--eval-shapes", type=int, help="IoU on the first this many shapes only (default: all)")
    d.add_argument("--eval-every", type=int, default=250)
    d.add_argument("--category", default="mug")
    d.add_argument("--width-scale", type=float, default=0.25)
    d.add_argument("--seed", type=int, default=0)
    _run_options(d, val_cache=False)
    d.set_defaults(func=run_decoder)
    w = sub.add_parser("twostage", help="(b) stage 2: regress the encoder onto the latents of a stage-1 fit")
    w.add_argument("fit", help="a `decoder` run folder fitted on the whole training cache")
    w.add_argument("--iterations", type=int, default=1500)
    w.add_argument("--val-every", type=int, default=250)
    w.add_argument("--freeze", type=int, default=750, help="iterations with the decoder frozen and no SDF loss")
    w.add_argument("--w-latent", type=float, default=10.0)
    w.add_argument("--w-frame", type=float, default=1.0)
    w.add_argument("--lr", type=float, default=3e-4)
    w.add_argument("--decoder-lr-scale", type=float, default=0.3)
    w.add_argument("--batch", type=int, default=16)
    _run_options(w, val_cache=True)
    w.set_defaults(func=run_twostage)
    t = sub.add_parser("table", help="markdown tables of the runs in a folder")
    t.add_argument("folder")
    t.set_defaults(func=table)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
