"""Training checkpoints: save, load, resume, warm start (``--init-from``) and export (needs torch).

A checkpoint (``checkpoint.pt`` in a run's folder, written atomically) holds the run's
`TrainConfig` as a dict, the model's and the optimiser's state, torch's RNG state and the loop's
own state (iteration, best model, histories, the partial loss window, the calibrated scale
factor). With it a resumed run continues exactly as an uninterrupted one; it is device-free, so a
run may move between a CPU and a GPU machine at any checkpoint.
"""

from __future__ import annotations

import dataclasses
import pathlib

import torch

from ..io import atomic_write
from ._cache import open_cache
from .config import TrainConfig
from .export import export_run
from .initial import with_scale_factor
from .model import ShapePriorNet

__all__ = ["CHECKPOINT_NAME", "save_checkpoint", "load_checkpoint", "restore", "warm_start", "export_checkpoint"]

CHECKPOINT_NAME = "checkpoint.pt"
_FORMAT = "efem_np.train.checkpoint"
_VERSION = 1

# TrainConfig fields that may change when resuming (they do not change what an iteration computes).
_RESUMABLE = {"iterations", "val_every", "val_points", "val_max_shapes", "val_view_range", "checkpoint_every",
              "log_every", "codebook", "codebook_points", "categories", "up_axis"}


def save_checkpoint(path: pathlib.Path, cfg: TrainConfig, model: ShapePriorNet, optimizer, state: dict) -> None:
    """Write the checkpoint of a run atomically: the interrupted write of a new one keeps the old."""
    with atomic_write(path) as f:
        torch.save({"format": _FORMAT, "version": _VERSION, "train_config": cfg.to_dict(),
                    "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                    "torch_rng": torch.get_rng_state(), **state}, f)


def load_checkpoint(path) -> dict:
    """Read a checkpoint written by `train` (``weights_only`` loading: tensors and plain data)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is reported the same way
        raise ValueError(f"checkpoint {path} is not a readable efem_np training checkpoint ({type(e).__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else ''})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != _FORMAT:
        raise ValueError(f"checkpoint {path} is not an efem_np training checkpoint (format {ckpt.get('format') if isinstance(ckpt, dict) else None!r})")
    if ckpt.get("version") != _VERSION:
        raise ValueError(f"checkpoint {path} has version {ckpt.get('version')!r}; this efem_np reads version {_VERSION}")
    return ckpt


def _incompatible(saved: dict, cfg: TrainConfig) -> list:
    now = cfg.to_dict()
    # a field newer than the checkpoint counts as its default there
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig) if f.default is not dataclasses.MISSING}
    return sorted(k for k in now if k not in _RESUMABLE and saved.get(k, defaults.get(k)) != now[k])


def restore(path: pathlib.Path, cfg: TrainConfig, model: ShapePriorNet, optimizer, state: dict) -> ShapePriorNet:
    """Put the checkpoint at `path` back into `model`, `optimizer`, torch's RNG and `state` (the
    keys `state` already has); returns the model (its scale factor is the checkpoint's)."""
    ckpt = load_checkpoint(path)
    bad = _incompatible(ckpt["train_config"], cfg)
    if bad:
        raise ValueError(f"checkpoint {path} was made with a different TrainConfig (fields {', '.join(bad)}); "
                         f"pass resume=False (--no-resume) to start afresh, or use another output folder")
    if ckpt["iteration"] > cfg.iterations:
        raise ValueError(f"checkpoint {path} is at iteration {ckpt['iteration']}, beyond the "
                         f"{cfg.iterations} iterations asked for")
    model = with_scale_factor(model, float(ckpt.get("scale_factor", cfg.network.scale_factor)))
    model.load_state_dict(ckpt["model"])
    optimizer.load_state_dict(ckpt["optimizer"])
    torch.set_rng_state(ckpt["torch_rng"])
    for k in state:
        if k in ckpt:
            state[k] = ckpt[k]
    return model


def warm_start(model: ShapePriorNet, path) -> tuple:
    """Copy into `model` every parameter of checkpoint `path` whose name and shape match.

    A checkpoint that keeps a moving average of its parameters gives the average: that is the
    model its run validated and exported, the raw parameters being one swing about it.

    Returns ``(model, info)``: the model with the checkpoint's scale factor, and what was copied
    (recorded in the new run's checkpoint and training card).
    """
    ckpt = load_checkpoint(path)
    own = model.state_dict()
    source = "average" if ckpt.get("ema_model") is not None else "current"
    theirs = {k: v.cpu() for k, v in (ckpt["ema_model"] if source == "average" else ckpt["model"]).items()}
    matched = {k: v for k, v in theirs.items() if k in own and tuple(own[k].shape) == tuple(v.shape)}
    if not matched:
        raise ValueError(f"The parameter `init_from` ({path}) shares no parameter (name and shape) with this network")
    own.update(matched)
    model.load_state_dict(own)
    model = with_scale_factor(model, float(ckpt.get("scale_factor", model.cfg.scale_factor)))
    fresh = sorted(k for k in own if k not in matched)
    info = {"path": str(path), "category": ckpt["train_config"].get("category"),
            "iteration": int(ckpt["iteration"]), "parameters": source, "copied": len(matched), "fresh": len(fresh),
            "fresh_names": fresh[:20], "scale_factor": float(model.cfg.scale_factor)}
    return model, info


def export_checkpoint(checkpoint, cache_dir, weights_path, *, model: str = "current", val_cache_dir=None) -> pathlib.Path:
    """Export one training checkpoint as a weight file, with its codebook and training card.

    `train` exports only the best model by validation IoU, and that IoU can rank models of one run
    the wrong way round for segmentation (weights/TRAINING.md). Copies of ``checkpoint.pt`` taken
    during a run, exported with this, let models of chosen iterations be compared by scene AP.

    Parameters
    ----------
    checkpoint : path
        A ``checkpoint.pt`` written by `train`.
    cache_dir : path
        The run's training cache (the codebook is built from it; the card records it).
    weights_path : path
        The ``.npz`` to write (atomically).
    model : {"current", "best", "ema"}
        The model of the checkpoint's iteration, the best by validation IoU up to it, or the
        moving average of the parameters at the checkpoint's iteration (runs with
        `TrainConfig.ema_decay` > 0; ``current`` is then the raw parameters).
    val_cache_dir : path, optional
        The run's validation cache, recorded in the card only.
    """
    if model not in ("current", "best", "ema"):
        raise ValueError(f"The parameter `model` must be 'current', 'best' or 'ema'; got {model!r}")
    ckpt = load_checkpoint(checkpoint)
    cfg = TrainConfig.from_dict(ckpt["train_config"])
    net = with_scale_factor(ShapePriorNet(cfg.network), float(ckpt.get("scale_factor", cfg.network.scale_factor)))
    if model == "ema" and ckpt.get("ema_model") is None:
        raise ValueError(f"checkpoint {checkpoint} holds no moving average (the run had ema_decay 0)")
    net.load_state_dict(ckpt["ema_model"] if model == "ema" else ckpt["model"])
    if model == "best" and ckpt.get("best_model") is None:
        raise ValueError(f"checkpoint {checkpoint} holds no best model (the run had no validation)")
    state = {k: ckpt[k] for k in ("iteration", "best_iou", "best_iteration", "best_model", "last_iou", "elapsed_s",
                                  "history", "val_history", "skipped") if k in ckpt}
    state.setdefault("init_from", ckpt.get("init_from"))
    if model in ("current", "ema"):
        state["best_model"] = None
        # the card's "final" IoU must be this model's: the last validation, if it was of this
        # iteration (with a moving average, validation scored the average, so "current" has none)
        vh = state.get("val_history") or []
        scored = model == "ema" or not cfg.ema_decay > 0
        state["last_iou"] = vh[-1][1] if scored and vh and vh[-1][0] == state["iteration"] else None
    train_cache = open_cache(cache_dir)
    val_cache = open_cache(val_cache_dir) if val_cache_dir is not None else None
    n_val = 0 if val_cache is None else min(len(val_cache), cfg.val_max_shapes or len(val_cache))
    return export_run(net, state, cfg, weights_path, train_cache, cache_dir, val_cache, val_cache_dir, n_val=n_val,
                      finished=state["iteration"] >= cfg.iterations)
