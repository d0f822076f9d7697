"""Training a shape prior on the CPU (docs/method.md §2.3–2.5; needs torch).

    >>> from efem_np.train import TrainConfig, train
    >>> cfg = TrainConfig.for_category("mug", iterations=20000, batch_size=16, width_scale=0.5)
    >>> result = train("cache/mug_train", "cache/mug_val", "runs/mug", cfg)
    >>> result.weights_path                     # runs/mug/mug.npz, with the codebook inside

The recipe is a `efem_np.train.config.TrainConfig`; the shapes and examples of each iteration come
from `efem_np.train.stream`, checkpoints from `efem_np.train.checkpoint`, the `cpu` recipe's
initialisation from `efem_np.train.initial`, and the weight file from `efem_np.train.export`.

What `train` does, as the authors' ``solver_v2`` + ``SIM3Recon`` do:

- examples built by `efem_np.train.augment.make_sample` (queries, views, noise, augmentation v1);
- the centroid of each input jittered by N(0, 0.05²) per axis;
- loss ``0.5·L_uni + 0.5·L_nss + 0.001·mean|s − 1| + 0.2·mean‖t‖₁`` with the error-weighted L1
  terms (`sdf_loss_terms`), clamped to ±4 (no gradient when clamped);
- gradient norms clipped to 4.0 separately over the encoder's and the decoder's parameters;
- Adam, lr 1e-4, ×0.3 at each milestone (floored at 1e-8);
- every `val_every` iterations the occupancy IoU (``sdf ≤ 0``) on the first 10,000 uniform samples
  of each held-out shape; the best model by IoU is the one exported (``selected.pt``);
- a checkpoint every `checkpoint_every` iterations, written atomically.

Reproducibility. Nothing random is carried from one iteration to the next: iteration ``it`` draws
its shapes from a shuffled stream (epoch e is ``default_rng(SeedSequence([seed, 0, e]))``'s
permutation), its examples from ``SeedSequence([seed, 1, it, slot])`` and its centroid noise from
``SeedSequence([seed, 2, it])``; the learning rate is a function of ``it``. A run resumed from
its checkpoint therefore continues exactly as an uninterrupted run (bitwise, on the same machine
and thread count). Validation inputs are fixed per held-out shape (``SeedSequence([seed, 3, i])``,
no augmentation, no centroid noise), so IoUs of different iterations are comparable.

Choices beyond the authors' code (see the docstrings for the details):

- validation after iteration 0 too (a baseline for the loss curve, and the time it takes sizes
  the reserve that `time_limit_s` keeps for the final validation, checkpoint and export);
- a step whose loss is NaN or inf is skipped (counted in the log) instead of poisoning Adam;
- `TrainConfig.for_category(..., iterations=N)` scales the authors' lr milestones with N (they
  are 5/8, 6/8, 7/8 of 80k for mugs): a short CPU run keeps the shape of the schedule;
- the shuffled stream has no ``drop_last``: every shape appears once per epoch, a batch may
  straddle two epochs (batches are also formed when there are fewer shapes than the batch size);
- optional levers, all off by default and measured by ``tools/bench_convergence.py``: a sign
  term, a view-consistency term over pairs of samplings, clean views first, near-surface queries
  from a thin band (`AugmentConfig.near_band`), a moving average of the parameters as the model
  that is validated and exported (`TrainConfig.ema_decay`); and training on a CUDA device.
"""

from __future__ import annotations

import copy
import json
import pathlib
import time
from dataclasses import dataclass

import numpy as np
import torch

from .._parallel import resolve_threads
from ._cache import cache_names, load_shapes, open_cache, shape_classes
from .checkpoint import CHECKPOINT_NAME, restore, save_checkpoint, warm_start
from .config import TrainConfig
from .export import export_run
from .initial import calibrate_scale, normalize_decoder_inputs, zero_center_head
from .model import ShapePriorNet, sdf_loss_terms
from .stream import ShapeStream, training_batch, validation_inputs

__all__ = ["TrainResult", "train", "LOG_NAME"]

LOG_NAME = "log.jsonl"


@dataclass
class TrainResult:
    """What `train` returns.

    Attributes
    ----------
    weights_path : pathlib.Path or None
        The exported weight file (None when `export` was false).
    iterations : int
        Iterations done in total (all sessions).
    finished : bool
        Whether ``iterations == cfg.iterations`` (False when stopped by the time limit).
    best_iou, best_iteration, final_iou : float or None, int or None, float or None
    wall_time_s : float
        Training time of all sessions (the loop, validations and checkpoints).
    checkpoint_path, log_path : pathlib.Path
    history : list of dict
        The logged loss lines (iteration, loss, terms, lr, time).
    val_history : list of (int, float)
        (iteration, mean IoU) of every validation.
    """

    weights_path: pathlib.Path | None
    iterations: int
    finished: bool
    best_iou: float | None
    best_iteration: int | None
    final_iou: float | None
    wall_time_s: float
    checkpoint_path: pathlib.Path
    log_path: pathlib.Path
    history: list
    val_history: list


_EXTRA_TERMS = ("sign", "consistency")


def _extra_losses(out: dict, sdf_gt: torch.Tensor, cfg: TrainConfig) -> dict:
    """The terms beyond the authors' loss whose weight is > 0 (see `TrainConfig`)."""
    terms = {}
    if cfg.w_sign > 0:
        margin = sdf_gt.abs().clamp(max=cfg.sign_margin)
        terms["sign"] = torch.relu(margin - out["sdf"] * torch.sign(sdf_gt)).mean()
    if cfg.w_consistency > 0:
        half = cfg.batch_size // 2
        a, b = slice(0, half), slice(half, 2 * half)
        diff = ((out["z_so3"][a] - out["z_so3"][b]).square().sum(dim=(1, 2))
                + (out["z_inv"][a] - out["z_inv"][b]).square().sum(dim=1)
                + (out["scale"][a] - out["scale"][b]).square()
                + (out["center"][a] - out["center"][b]).square().sum(dim=1))
        terms["consistency"] = diff.mean()
    return terms


@torch.no_grad()
def _validate(model: ShapePriorNet, val, batch: int = 8) -> float:
    """Mean over shapes of the IoU of {sdf_hat ≤ 0} and {sdf ≤ 0} (1.0 when both are empty)."""
    was_training = model.training
    model.eval()
    ious = []
    try:
        device = model.decoder.fc_in.weight.device
        for start in range(0, len(val), batch):
            chunk = val[start:start + batch]
            pts = torch.from_numpy(np.stack([c[0] for c in chunk])).to(device)
            lat = model.encode(pts)
            for j, (_, q, gt) in enumerate(chunk):
                pred = model.decode(*(t[j:j + 1] for t in lat), torch.from_numpy(q)[None].to(device))[0].cpu().numpy() <= 0
                inside = gt <= 0
                union = np.count_nonzero(pred | inside)
                ious.append(1.0 if union == 0 else np.count_nonzero(pred & inside) / union)
    finally:
        model.train(was_training)
    return float(np.mean(ious))


# -- the loop -----------------------------------------------------------------------------------------
def train(cache_dir, val_cache_dir, out_dir, cfg: TrainConfig, *, resume: bool = True, progress: bool = True,
          time_limit_s: float | None = None, weights_path=None, export: bool = True,
          threads: int | None = None, init_from=None, device="cpu") -> TrainResult:
    """Train a prior; checkpoint, resume, validate, and export it with its codebook.

    Parameters
    ----------
    cache_dir : path or shape cache
        Training shapes (`efem_np.train.data.ShapeCache` folder, or a cache object).
    val_cache_dir : path or shape cache, optional
        Held-out shapes for the IoU; None disables validation (the final model is exported).
    out_dir : path
        Receives ``checkpoint.pt``, ``log.jsonl`` and (by default) ``<category>.npz``.
    cfg : TrainConfig
    resume : bool
        Continue from ``out_dir/checkpoint.pt`` when it exists (its TrainConfig must match `cfg`
        except for `iterations`, the periods and the export options). False starts afresh and
        overwrites it.
    progress : bool
        A tqdm bar with the loss and the last IoU.
    time_limit_s : float, optional
        Stop the loop early enough that the final validation, checkpoint and export fit in this
        many seconds of this call (estimated from the last ones measured); run again with
        ``resume=True`` to continue. An interrupt (Ctrl-C) instead loses the iterations since
        the last periodic checkpoint, which stays intact (checkpoints are written atomically).
    weights_path : path, optional
        Where to export (default ``out_dir/<category>.npz``).
    export : bool
        Write the weight file at the end.
    threads : int, optional
        torch intra-op threads and threads of the edge-convolution kernels (default
        ``EFEM_NP_THREADS``, else the usable cores). The previous torch setting is restored on
        return. Small networks on a busy machine may train faster with 1 (thread contention).
    init_from : path, optional
        A fresh start (not a resume) takes its initial parameters from this training checkpoint,
        typically another category's prior: every parameter whose name and shape match is
        copied, the rest keep their fresh initialisation, and the checkpoint's scale factor is
        used instead of a new calibration. The optimiser starts afresh. A CPU budget goes much
        further this way, because the encoder's equivariant frame, the slowest thing to learn,
        carries over between categories. Recorded in the checkpoint and the training card.
    device : str or torch.device
        Where the network trains: ``'cpu'`` (default), ``'cuda'`` or ``'cuda:N'``. Examples are
        drawn on the CPU either way; checkpoints and the exported file are device-free, so a run
        may move between a CPU and a GPU machine at any checkpoint. On a GPU the encoder takes its
        literal edge-convolution path (the fused kernels are CPU code), so results agree with a
        CPU run to rounding, not bitwise.

    Returns
    -------
    TrainResult
    """
    from . import _kernels

    before = torch.get_num_threads()
    n_threads = resolve_threads(threads)
    device = _training_device(device)
    torch.set_num_threads(n_threads)
    try:
        with _kernels.using_threads(n_threads):
            return _train(cache_dir, val_cache_dir, out_dir, cfg, resume=resume, progress=progress,
                          time_limit_s=time_limit_s, weights_path=weights_path, export=export,
                          init_from=init_from, device=device)
    finally:
        torch.set_num_threads(before)


def _training_device(device) -> torch.device:
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise ValueError(f"The parameter `device` must name a torch device such as 'cpu' or 'cuda'; got {device!r} "
                         f"({e})") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"The parameter `device` is {str(device)!r}, but this torch ({torch.__version__}) sees no "
                             f"CUDA GPU; train with device 'cpu', or install a CUDA build of torch on a GPU machine")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"The parameter `device` is {str(device)!r}, but only {torch.cuda.device_count()} CUDA "
                             f"device(s) are visible")
    elif dev.type != "cpu":
        raise ValueError(f"The parameter `device` must be 'cpu' or 'cuda[:N]'; got {str(device)!r}")
    return dev


def _to_device(model: ShapePriorNet, optimizer, device: torch.device) -> None:
    """Move the parameters in place (the optimiser keeps the same Parameter objects) and its state."""
    model.to(device)
    for st in optimizer.state.values():
        for k, v in st.items():
            if isinstance(v, torch.Tensor) and k != "step":
                st[k] = v.to(device)


def _train(cache_dir, val_cache_dir, out_dir, cfg, *, resume, progress, time_limit_s, weights_path, export,
           init_from=None, device=torch.device("cpu")):
    from tqdm import tqdm

    t_call = time.monotonic()
    if not isinstance(cfg, TrainConfig):
        raise TypeError(f"The parameter `cfg` must be a TrainConfig; got {type(cfg).__name__}")
    if time_limit_s is not None and not time_limit_s > 0:
        raise ValueError(f"The parameter `time_limit_s` must be > 0; got {time_limit_s}")
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path, log_path = out_dir / CHECKPOINT_NAME, out_dir / LOG_NAME
    weights_path = pathlib.Path(weights_path) if weights_path is not None else out_dir / f"{cfg.category}.npz"

    train_cache = open_cache(cache_dir)
    shapes = load_shapes(train_cache, what="training cache")
    surfaces = [s["surface"] for s in shapes]
    val_cache = open_cache(val_cache_dir) if val_cache_dir is not None else None
    val = []
    if val_cache is not None:
        val_shapes = load_shapes(val_cache, what="validation cache")
        if cfg.val_max_shapes is not None:
            val_shapes = val_shapes[:cfg.val_max_shapes]
        val = validation_inputs(val_shapes, cfg)

    torch.manual_seed(cfg.seed)
    model = ShapePriorNet(cfg.network)
    if cfg.zero_center_head:
        zero_center_head(model)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    state = {"iteration": 0, "best_iou": None, "best_iteration": None, "best_model": None, "last_iou": None,
             "elapsed_s": 0.0, "history": [], "val_history": [], "skipped": 0, "window": [],
             "val_s": 0.0, "checkpoint_s": 0.0, "scale_factor": float(cfg.network.scale_factor),
             "init_from": None, "ema_model": None}
    classes = shape_classes(cache_names(train_cache)) if cfg.balanced_classes else None
    stream = ShapeStream(len(shapes), cfg.batch_size, cfg.seed, classes)
    if resume and ckpt_path.exists():
        model = restore(ckpt_path, cfg, model, optimizer, state)
        _log(log_path, {"event": "resume", "iteration": state["iteration"]})
    elif init_from is not None:
        if log_path.exists():
            log_path.unlink()
        model, state["init_from"] = warm_start(model, init_from)
        optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        state["scale_factor"] = float(model.cfg.scale_factor)
        _log(log_path, {"event": "init_from", **state["init_from"]})
    else:
        if log_path.exists():
            log_path.unlink()
        if cfg.init_scale is not None:
            model = calibrate_scale(model, training_batch(shapes, surfaces, stream, cfg, 0), cfg.init_scale)
            optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
            state["scale_factor"] = float(model.cfg.scale_factor)
            _log(log_path, {"event": "calibrate", "scale_factor": state["scale_factor"],
                            "from": float(cfg.network.scale_factor), "target_scale": float(cfg.init_scale)})
        if cfg.normalize_decoder_inputs:
            rms = normalize_decoder_inputs(model, training_batch(shapes, surfaces, stream, cfg, 0))
            optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
            _log(log_path, {"event": "decoder_input_rms", **rms})
    _to_device(model, optimizer, device)
    model.train()
    enc_params, dec_params = list(model.encoder.parameters()), list(model.decoder.parameters())
    ema = _MovingAverage(model, cfg.ema_decay, state) if cfg.ema_decay > 0 else None

    def checkpoint():
        t = time.monotonic()
        save_checkpoint(ckpt_path, cfg, model, optimizer, state)
        state["checkpoint_s"] = time.monotonic() - t

    def validate():
        t = time.monotonic()
        scored = model if ema is None else ema.model()
        iou = _validate(scored, val)
        raw = {} if ema is None else {"iou_raw": _validate(model, val)}
        state["last_iou"] = iou
        state["val_history"].append([state["iteration"], iou])
        if state["best_iou"] is None or iou > state["best_iou"]:
            state["best_iou"], state["best_iteration"] = iou, state["iteration"]
            state["best_model"] = {k: v.detach().to("cpu", copy=True) for k, v in scored.state_dict().items()}
        _log(log_path, {"event": "val", "iteration": state["iteration"], "iou": iou, **raw,
                        "time_s": state["elapsed_s"] + (time.monotonic() - t_session)})
        state["val_s"] = time.monotonic() - t

    t_session = time.monotonic()
    if val and state["iteration"] == 0 and not state["val_history"]:
        validate()
    window = state["window"]
    t_iter_avg = None
    stopped_by_time = False
    bar = tqdm(total=cfg.iterations, initial=state["iteration"], disable=not progress, desc=f"train {cfg.category}",
               dynamic_ncols=True)
    try:
        while state["iteration"] < cfg.iterations:
            if time_limit_s is not None and t_iter_avg is not None:
                # what must still fit: two iterations, the final validation, the codebook (sized
                # like a validation per shape) and two checkpoints (periodic + final)
                reserve = (2 * t_iter_avg + state["val_s"] * (1 + len(shapes) / max(len(val), 1))
                           + 2 * state["checkpoint_s"])
                if time.monotonic() - t_call + reserve > time_limit_s:
                    stopped_by_time = True
                    break
            t0 = time.monotonic()
            it = state["iteration"]
            for group in optimizer.param_groups:
                group["lr"] = cfg.lr_at(it)
            points, queries, sdf_gt, noise = (t.to(device) for t in training_batch(shapes, surfaces, stream, cfg, it))
            out = model(points, queries, centroid_noise=noise)
            uni, nss = sdf_loss_terms(out["sdf"], sdf_gt, cfg.augment.n_uniform, loss_th=cfg.loss_threshold,
                                      near_weight=cfg.near_weight, far_weight=cfg.far_weight)
            loss_s = (out["scale"] - 1.0).abs().mean()
            loss_t = out["center"].abs().sum(dim=-1).mean()
            total = cfg.w_uniform * uni + cfg.w_near * nss + cfg.w_scale * loss_s + cfg.w_center * loss_t
            extra = _extra_losses(out, sdf_gt, cfg)
            for name, value in extra.items():
                total = total + getattr(cfg, f"w_{name}") * value
            optimizer.zero_grad(set_to_none=True)
            if torch.isfinite(total):
                total.clamp(-cfg.loss_clip, cfg.loss_clip).backward()
                torch.nn.utils.clip_grad_norm_(enc_params, cfg.grad_clip)
                torch.nn.utils.clip_grad_norm_(dec_params, cfg.grad_clip)
                optimizer.step()
                if ema is not None:
                    ema.update(model)
            else:
                state["skipped"] += 1
            state["iteration"] = it + 1
            dt = time.monotonic() - t0
            t_iter_avg = dt if t_iter_avg is None else 0.9 * t_iter_avg + 0.1 * dt
            window.append([float(v) for v in (total.detach(), uni.detach(), nss.detach(), loss_s.detach(), loss_t.detach(),
                                              *(extra[k].detach() if k in extra else float("nan") for k in _EXTRA_TERMS))])
            bar.update(1)
            done = state["iteration"]
            if done % cfg.log_every == 0 or done == cfg.iterations:
                # a window cut short by the end of this call is logged as partial and carried on in
                # the checkpoint, so the history of a resumed run equals an uninterrupted one
                partial = done % cfg.log_every != 0
                width = 5 + len(_EXTRA_TERMS)  # rows of a checkpoint older than the extra terms are shorter
                w = np.array([list(r) + [float("nan")] * (width - len(r)) for r in window])
                line = {"event": "train", "iteration": done, "loss": float(w[:, 0].mean()),
                        "loss_uniform": float(w[:, 1].mean()), "loss_near": float(w[:, 2].mean()),
                        "loss_scale": float(w[:, 3].mean()), "loss_center": float(w[:, 4].mean()),
                        **{f"loss_{k}": float(w[:, 5 + i].mean()) for i, k in enumerate(_EXTRA_TERMS) if k in extra},
                        "lr": cfg.lr_at(it), "skipped": state["skipped"],
                        "time_s": state["elapsed_s"] + (time.monotonic() - t_session),
                        "s_per_iter": t_iter_avg, **({"partial": True} if partial else {})}
                if not partial:
                    state["history"].append({k: line[k] for k in ("iteration", "loss", "loss_uniform", "loss_near",
                                                                  "loss_scale", "loss_center", "lr", "time_s")})
                    window.clear()
                _log(log_path, line)
                bar.set_postfix(loss=f"{line['loss']:.4f}", iou="-" if state["last_iou"] is None else f"{state['last_iou']:.3f}")
            if val and (done % cfg.val_every == 0 or done == cfg.iterations):
                validate()
                last = state["history"][-1]["loss"] if state["history"] else float("nan")
                bar.set_postfix(loss=f"{last:.4f}", iou=f"{state['last_iou']:.3f}")
            if done % cfg.checkpoint_every == 0 and done < cfg.iterations:
                state["elapsed_s"] += time.monotonic() - t_session
                t_session = time.monotonic()
                checkpoint()
    finally:
        bar.close()
        state["elapsed_s"] += time.monotonic() - t_session
        t_session = time.monotonic()
        _to_device(model, optimizer, torch.device("cpu"))  # validation, checkpoint and export below are CPU work
        if ema is not None:
            ema.to(torch.device("cpu"))
    if val and (not state["val_history"] or state["val_history"][-1][0] != state["iteration"]):
        validate()
        state["elapsed_s"] += time.monotonic() - t_session
        t_session = time.monotonic()
    checkpoint()
    finished = state["iteration"] >= cfg.iterations
    _log(log_path, {"event": "stop", "iteration": state["iteration"], "finished": finished,
                    "reason": "done" if finished else "time limit" if stopped_by_time else "stopped",
                    "time_s": state["elapsed_s"]})

    written = None
    if export:
        final = model if ema is None else ema.model()
        written = export_run(final, state, cfg, weights_path, train_cache, cache_dir, val_cache, val_cache_dir,
                             n_val=len(val), finished=finished)
    return TrainResult(weights_path=written, iterations=state["iteration"], finished=finished,
                       best_iou=state["best_iou"], best_iteration=state["best_iteration"], final_iou=state["last_iou"],
                       wall_time_s=state["elapsed_s"], checkpoint_path=ckpt_path, log_path=log_path,
                       history=list(state["history"]), val_history=[tuple(v) for v in state["val_history"]])


class _MovingAverage:
    """The exponential moving average of a model's parameters (`TrainConfig.ema_decay`).

    Its tensors live in ``state["ema_model"]`` (a state dict on the training device), so they
    are checkpointed and resumed with the rest of the loop's state; a fresh run starts the average
    at its first parameters (after any warm start). Integer entries are copied, not averaged.
    """

    def __init__(self, model: ShapePriorNet, decay: float, state: dict):
        self.decay = float(decay)
        self.state = state
        device = model.decoder.fc_in.weight.device
        if state["ema_model"] is None:
            state["ema_model"] = {k: v.detach().clone() for k, v in model.state_dict().items()}
        else:
            state["ema_model"] = {k: v.to(device) for k, v in state["ema_model"].items()}
        self._net = copy.deepcopy(model)

    def to(self, device: torch.device) -> None:
        self.state["ema_model"] = {k: v.to(device) for k, v in self.state["ema_model"].items()}

    @torch.no_grad()
    def update(self, model: ShapePriorNet) -> None:
        for k, v in model.state_dict().items():
            avg = self.state["ema_model"][k]
            if avg.is_floating_point():
                avg.mul_(self.decay).add_(v.detach(), alpha=1.0 - self.decay)
            else:
                avg.copy_(v)

    def model(self) -> ShapePriorNet:
        """A network (built once, reused) holding the average; on the average's device."""
        avg = self.state["ema_model"]
        device = next(iter(avg.values())).device
        self._net.load_state_dict(avg)
        self._net.to(device)
        self._net.eval()
        return self._net


def _log(path: pathlib.Path, line: dict) -> None:
    # not json_safe: a window holding a skipped step logs NaN, which readers of the log expect (not null)
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(line, allow_nan=True) + "\n")

