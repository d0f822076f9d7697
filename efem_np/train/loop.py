"""Training a shape prior on the CPU (reference §2.3–§2.5; needs torch).

    >>> from efem_np.train.loop import TrainConfig, train
    >>> cfg = TrainConfig.for_category("mug", iterations=20000, batch_size=16, width_scale=0.5)
    >>> result = train("cache/mug_train", "cache/mug_val", "runs/mug", cfg)
    >>> result.weights_path                     # runs/mug/mug.npz, with the codebook inside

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
  from a thin band (`AugmentConfig.near_band`); and training on a CUDA device.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import platform
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import torch

from ..config import NetworkConfig
from ..io import atomic_write
from ._cache import cache_names, cache_source, load_shapes, open_cache, shape_classes
from .augment import AugmentConfig, make_sample
from .model import ShapePriorNet, sdf_loss_terms

__all__ = ["CPU_RECIPE", "TrainConfig", "TrainResult", "train", "network_for", "load_checkpoint", "export_checkpoint",
           "CHECKPOINT_NAME", "LOG_NAME"]

CHECKPOINT_NAME = "checkpoint.pt"
LOG_NAME = "log.jsonl"
_CKPT_FORMAT = "efem_np.train.checkpoint"
_CKPT_VERSION = 1

#: The authors' schedules (reference §2.4): iterations, lr milestones, validation / checkpoint period.
_SCHEDULES = {
    "mug": (80_000, (50_000, 60_000, 70_000), 1000, 1000),
    "kitchen": (80_000, (50_000, 60_000, 70_000), 1000, 1000),
    "chair": (800_000, (300_000, 400_000, 500_000), 2000, 10_000),
}
_CATEGORY_NAMES = {"mug": ["mug"], "kitchen": ["bottle", "bowl", "can", "mug"], "chair": ["chair"]}

#: What ``TrainConfig.for_category(..., recipe="cpu")`` changes beyond the authors' recipe (and
#: ``network.center_pred_scale = True``); the reasons are in TrainConfig's docstring.
CPU_RECIPE = {"init_scale": 1.0, "normalize_decoder_inputs": True, "zero_center_head": True, "w_scale": 0.01}

# TrainConfig fields that may change when resuming (they do not change what an iteration computes).
_RESUMABLE = {"iterations", "val_every", "val_points", "val_max_shapes", "val_view_range", "checkpoint_every",
              "log_every", "codebook", "codebook_points", "categories", "up_axis"}


def network_for(category: str, width_scale: float = 1.0) -> NetworkConfig:
    """The authors' network of `category`, optionally narrowed for CPU training.

    ``width_scale`` s < 1 multiplies every encoder width and ``c_dim`` by s, the centre head's
    hidden width too, and sets the decoder width to ``max(128, 256·s)`` (the SDF MLP is the
    cheapest place to keep capacity). Attention heads keep their count (channels per head × s).
    """
    presets = {"mug": NetworkConfig.efem_mug, "kitchen": NetworkConfig.efem_kitchen, "chair": NetworkConfig.efem_chair}
    if category not in presets:
        raise ValueError(f"The parameter `category` must be one of {', '.join(map(repr, presets))}; got {category!r}")
    cfg = presets[category]()
    s = float(width_scale)
    if not 0 < s <= 1:
        raise ValueError(f"The parameter `width_scale` must lie in (0, 1]; got {width_scale}")
    if s == 1.0:
        return cfg
    scale = lambda v: max(1, int(round(v * s)))  # noqa: E731
    return cfg.replace(feat_dims=tuple(scale(v) for v in cfg.feat_dims), c_dim=scale(cfg.c_dim),
                       center_hidden=scale(cfg.center_hidden), decoder_hidden=max(128, scale(cfg.decoder_hidden)),
                       atten_head_channels=scale(cfg.atten_head_channels))


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (defaults: the authors' mug run, reference §2).

    Parameters
    ----------
    category : {'mug', 'kitchen', 'chair'}
    network : NetworkConfig
    augment : AugmentConfig, optional
        Default: ``AugmentConfig.for_category(category, n_points=network.n_points)``.
    batch_size, lr, iterations : int, float, int
    lr_milestones : tuple of int
        After iteration m (1-based) the learning rate is multiplied by `lr_gamma` (floor `lr_min`).
    seed : int
        Network initialisation (``torch.manual_seed``) and every draw of the data.
    centroid_noise_std : float
        N(0, σ²) added to each input's centroid before it is subtracted.
    w_uniform, w_near, w_scale, w_center : float
        Loss weights of the uniform / near-surface SDF terms, ``mean|s − 1|`` and ``mean‖t‖₁``.
    w_sign : float
        Weight of a sign term (not the authors'): ``mean relu(min(|d|, sign_margin) − d̂·sign(d))``
        over all queries, zero once a prediction has the right sign and at least `sign_margin`
        (or |d|) of size. Why: the L1 terms cost a wrong sign as much as a right one of the same
        error, yet occupancy IoU, marching cubes and the E-step see only the sign, and the walls
        are only 3–5 % of the object thick.
    sign_margin : float
        The margin of the sign term, in canonical units.
    w_consistency : float
        Weight of a view-consistency term (not the authors'). When > 0, each batch holds
        ``batch_size // 2`` shapes drawn twice with independent views, noise and augmentation,
        and the term is the mean over pairs of ``‖Δz_so3‖² + ‖Δz_inv‖² + Δs² + ‖Δt‖²``. Why:
        the encoder must give one code and one frame for every sampling of a shape, and the SDF
        loss teaches that only indirectly.
    clean_iterations : int
        The first this many iterations draw examples without augmentation v1 (a curriculum from
        clean views to the authors' augmentation; 0 = the authors' recipe).
    loss_threshold, near_weight, far_weight : float
        Error-weighted L1: weight `near_weight` where ``|err| < loss_threshold``, else `far_weight`.
    loss_clip, grad_clip : float
        The total loss is clamped to ±`loss_clip`; gradient norms are clipped to `grad_clip`
        separately for the encoder and the decoder.
    val_every, checkpoint_every, log_every : int
        Periods in iterations (validation and checkpoint also happen at the end).
    val_points : int
        The first this many uniform samples of each held-out shape give its IoU.
    val_max_shapes : int, optional
        Validate on the first this many held-out shapes only.
    val_view_range : (int, int), optional
        Depth views per validation input (default: ``augment.view_range``). A run that trains on
        other view counts than the category's own keeps the category's here, so that its
        validation IoU compares with other runs'.
    balanced_classes : bool
        With shapes of several classes (names ``<class>/<shape>``, as `ShapeCache` names them),
        draw classes equally often, as the authors' kitchen prior (``balanced_class``).
    codebook : bool
        Build the pose-retrieval codebook (`efem_np.train.codebook`) from the training shapes into the
        exported weight file.
    codebook_points : int, optional
        Points stored per codebook shape (default: the family's ``n_store``, `efem_np.families`).
    init_scale : float, optional
        At a fresh start, multiply ``network.scale_factor`` so that the median predicted scale of
        the first training batch equals this (the factor found is kept in the checkpoint and in
        the exported weight file). None keeps the given factor, as the authors do (64000). Why:
        with these shapes and this initialisation the authors' factor gives an initial scale of
        about 0.05, so the decoder first sees queries magnified ~20×, and the 0.001-weighted
        scale loss takes thousands of iterations to undo that (measured in weights/TRAINING.md).
    normalize_decoder_inputs : bool
        At a fresh start, divide the decoder's ``fc_in`` columns of each input group (the c inner
        products ``<z_so3_c, q>``, ``‖q‖``, the c invariants ``z_inv``) by the group's RMS over the
        first training batch, so the first layer starts on unit-size inputs. Why: ``z_so3`` has unit
        norm over all c channels, so an inner product is ~‖q‖/√c (~0.02) and ``z_inv`` ~1/c; with
        the default init the decoder starts almost blind to the query's direction and to the shape,
        and Adam, moving each weight by ~lr per step, needs tens of thousands of steps to grow
        those weights to the size that makes them matter. Only the initial weights change: the
        network computes the same function family, and the NumPy decoder needs no change.
    zero_center_head : bool
        Zero the last linear maps of the centre head (``fc_center.lin1`` and its shortcut), so the
        predicted offset starts at exactly 0 instead of a random vector; with
        ``network.center_pred_scale`` and a calibrated scale factor the offset can then learn at
        the size of the objects.
    categories : tuple of str, optional
        Names written into the weight file (default by category).
    up_axis : {'x', 'y', 'z'}
        The canonical frame's up axis recorded in the weight file (the caches are Z-up).
    """

    category: str = "mug"
    network: NetworkConfig = field(default_factory=NetworkConfig.efem_mug)
    augment: AugmentConfig | None = None
    batch_size: int = 32
    lr: float = 1e-4
    iterations: int = 80_000
    lr_milestones: tuple = (50_000, 60_000, 70_000)
    lr_gamma: float = 0.3
    lr_min: float = 1e-8
    seed: int = 12345
    centroid_noise_std: float = 0.05
    w_uniform: float = 0.5
    w_near: float = 0.5
    w_scale: float = 0.001
    w_center: float = 0.2
    w_sign: float = 0.0
    sign_margin: float = 0.01
    w_consistency: float = 0.0
    clean_iterations: int = 0
    loss_threshold: float = 0.1
    near_weight: float = 1.0
    far_weight: float = 0.5
    loss_clip: float = 4.0
    grad_clip: float = 4.0
    val_every: int = 1000
    val_points: int = 10_000
    val_max_shapes: int | None = None
    val_view_range: tuple | None = None
    checkpoint_every: int = 1000
    log_every: int = 10
    balanced_classes: bool = True
    codebook: bool = True
    codebook_points: int | None = None
    init_scale: float | None = None
    normalize_decoder_inputs: bool = False
    zero_center_head: bool = False
    categories: tuple | None = None
    up_axis: str = "z"

    def __post_init__(self):
        if self.category not in _SCHEDULES:
            raise ValueError(f"invalid TrainConfig: `category` must be one of {', '.join(map(repr, _SCHEDULES))}; "
                             f"got {self.category!r}")
        if not isinstance(self.network, NetworkConfig):
            raise TypeError(f"invalid TrainConfig: `network` must be a NetworkConfig; got {type(self.network).__name__}")
        aug = self.augment
        if aug is None:
            aug = AugmentConfig.for_category(self.category, n_points=self.network.n_points)
        elif not isinstance(aug, AugmentConfig):
            raise TypeError(f"invalid TrainConfig: `augment` must be an AugmentConfig; got {type(aug).__name__}")
        object.__setattr__(self, "augment", aug)
        object.__setattr__(self, "lr_milestones", tuple(int(m) for m in self.lr_milestones))
        if self.categories is not None:
            object.__setattr__(self, "categories", tuple(str(c) for c in self.categories))
        if self.val_view_range is not None:
            object.__setattr__(self, "val_view_range", tuple(int(v) for v in self.val_view_range))
        self.validate()

    def validate(self) -> None:
        def bad(msg):
            raise ValueError(f"invalid TrainConfig: {msg}")

        if self.augment.n_points != self.network.n_points:
            bad(f"`augment.n_points` {self.augment.n_points} must equal `network.n_points` {self.network.n_points}")
        for name in ("batch_size", "val_every", "val_points", "checkpoint_every", "log_every"):
            if int(getattr(self, name)) < 1:
                bad(f"`{name}` must be >= 1, got {getattr(self, name)}")
        if int(self.iterations) < 0:
            bad(f"`iterations` must be >= 0, got {self.iterations}")
        if not self.lr > 0:
            bad(f"`lr` must be > 0, got {self.lr}")
        if not 0 < self.lr_gamma <= 1:
            bad(f"`lr_gamma` must lie in (0, 1], got {self.lr_gamma}")
        for name in ("w_sign", "w_consistency", "clean_iterations"):
            if not float(getattr(self, name)) >= 0:
                bad(f"`{name}` must be >= 0, got {getattr(self, name)}")
        if self.w_consistency > 0 and self.batch_size < 2:
            bad(f"`w_consistency` > 0 needs `batch_size` >= 2 (pairs of samplings), got {self.batch_size}")
        for name in ("loss_clip", "grad_clip", "loss_threshold", "sign_margin"):
            if not float(getattr(self, name)) > 0:
                bad(f"`{name}` must be > 0, got {getattr(self, name)}")
        if self.init_scale is not None and not self.init_scale > 0:
            bad(f"`init_scale` must be > 0 or None, got {self.init_scale}")
        if self.up_axis not in ("x", "y", "z"):
            bad(f"`up_axis` must be 'x', 'y' or 'z', got {self.up_axis!r}")
        if self.val_view_range is not None:
            lo, hi = self.val_view_range if len(self.val_view_range) == 2 else (0, -1)
            if not 1 <= lo <= hi:
                bad(f"`val_view_range` must be (lo, hi) with 1 <= lo <= hi, got {self.val_view_range}")

    # -- presets and (de)serialisation ------------------------------------------------------------
    @classmethod
    def for_category(cls, category: str, *, iterations: int | None = None, width_scale: float = 1.0,
                     recipe: str = "authors", **overrides) -> "TrainConfig":
        """The authors' run for `category`; `iterations` rescales the lr milestones proportionally.

        `width_scale` narrows the network (`network_for`); other keywords set any field.
        ``recipe="cpu"`` adds what makes a short CPU run learn (`CPU_RECIPE`): a calibrated
        scale factor, unit-size decoder inputs at initialisation, a centre head that starts at
        zero and predicts at object size (``network.center_pred_scale``), and a scale-loss
        weight of 0.01 instead of 0.001 so the predicted scale, which sets the decoder's frame,
        does not drift while the encoder is young.
        """
        if category not in _SCHEDULES:
            raise ValueError(f"The parameter `category` must be one of {', '.join(map(repr, _SCHEDULES))}; "
                             f"got {category!r}")
        if recipe not in ("authors", "cpu"):
            raise ValueError(f"The parameter `recipe` must be 'authors' or 'cpu'; got {recipe!r}")
        total, milestones, val_every, ckpt_every = _SCHEDULES[category]
        network = overrides.pop("network", None) or network_for(category, width_scale)
        if recipe == "cpu":
            network = network.replace(center_pred_scale=True)
            overrides = {**CPU_RECIPE, **overrides}
        fields = dict(category=category, network=network,
                      iterations=total, lr_milestones=milestones, val_every=val_every, checkpoint_every=ckpt_every)
        if iterations is not None:
            iterations = int(iterations)
            fields["iterations"] = iterations
            fields["lr_milestones"] = tuple(max(1, int(round(m * iterations / total))) for m in milestones)
            fields["val_every"] = max(1, min(val_every, iterations // 10 or 1))
            fields["checkpoint_every"] = max(1, min(ckpt_every, iterations // 10 or 1))
        fields.update(overrides)
        return cls(**fields)

    def replace(self, **changes) -> "TrainConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, NetworkConfig):
                v = v.to_dict()
            elif isinstance(v, AugmentConfig):
                v = v.to_dict()
            elif isinstance(v, tuple):
                v = list(v)
            out[f.name] = v
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "TrainConfig":
        d = dict(d)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"invalid TrainConfig: unknown keys {unknown}")
        if isinstance(d.get("network"), Mapping):
            d["network"] = NetworkConfig.from_dict(d["network"])
        if isinstance(d.get("augment"), Mapping):
            d["augment"] = AugmentConfig.from_dict(d["augment"])
        return cls(**d)

    def lr_at(self, iteration: int) -> float:
        """Learning rate of the 0-based step `iteration` (after the milestones it has passed)."""
        n = sum(1 for m in self.lr_milestones if m <= iteration)
        return max(self.lr * self.lr_gamma ** n, self.lr_min) if n else self.lr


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


# -- data -----------------------------------------------------------------------------------------
class _ShapeStream:
    """Shape indices of iteration ``it``: positions ``[it·B, (it+1)·B)`` of a stream of epochs.

    Epoch e is a permutation (``SeedSequence([seed, 0, e])``) of the dataset's index range. With
    several classes (`classes`, one label per shape) the range is the authors' class-balanced one:
    ``max class size × number of classes`` virtual indices, v → class ``v % n_classes``, member
    ``(v // n_classes) % class size``.
    """

    def __init__(self, n: int, batch: int, seed: int, classes=None):
        self.batch, self.seed = batch, seed
        self._perms: dict = {}
        labels = sorted(set(classes)) if classes is not None else []
        if len(labels) > 1:
            members = [[i for i, c in enumerate(classes) if c == lab] for lab in labels]
            size = max(len(m) for m in members)
            k = len(labels)
            self._table = np.array([members[v % k][(v // k) % len(members[v % k])] for v in range(size * k)])
        else:
            self._table = np.arange(n)
        self.n = len(self._table)

    def _perm(self, epoch: int) -> np.ndarray:
        if epoch not in self._perms:
            if len(self._perms) > 4:
                self._perms.pop(min(self._perms))
            self._perms[epoch] = np.random.default_rng(np.random.SeedSequence([self.seed, 0, epoch])).permutation(self.n)
        return self._perms[epoch]

    def indices(self, it: int) -> list:
        out = []
        for p in range(it * self.batch, (it + 1) * self.batch):
            out.append(int(self._table[self._perm(p // self.n)[p % self.n]]))
        return out


def _batch(shapes, surfaces, stream, cfg: TrainConfig, it: int):
    aug = cfg.augment
    indices = stream.indices(it)
    if cfg.w_consistency > 0:
        # pairs: slot j and slot j + B//2 hold the same shape (an odd last slot repeats shape 0)
        half = cfg.batch_size // 2
        indices = (indices[:half] * 3)[:cfg.batch_size]
    augment = False if it < cfg.clean_iterations else None
    samples = []
    for slot, idx in enumerate(indices):
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 1, it, slot]))
        samples.append(make_sample(shapes[idx], rng, aug, others=surfaces, augment=augment))
    noise = np.random.default_rng(np.random.SeedSequence([cfg.seed, 2, it])).normal(
        0.0, cfg.centroid_noise_std, size=(cfg.batch_size, 3))
    points = torch.from_numpy(np.stack([s["points"] for s in samples]))
    queries = torch.from_numpy(np.stack([s["queries"] for s in samples]))
    sdf = torch.from_numpy(np.stack([s["sdf"] for s in samples]))
    return points, queries, sdf, torch.from_numpy(noise.astype(np.float32))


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


def _val_inputs(shapes, cfg: TrainConfig):
    """Fixed validation examples: inputs (no augmentation) and the first `val_points` uniform samples."""
    aug = cfg.augment if cfg.val_view_range is None else cfg.augment.replace(view_range=cfg.val_view_range)
    out = []
    for i, shape in enumerate(shapes):
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 3, i]))
        sample = make_sample(shape, rng, aug, augment=False)
        uni = np.asarray(shape["uniform"])[:cfg.val_points]
        out.append((sample["points"], uni[:, :3].astype(np.float32), uni[:, 3].astype(np.float32)))
    return out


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


# -- checkpoints ------------------------------------------------------------------------------------
def _atomic_torch_save(obj, path: pathlib.Path) -> None:
    with atomic_write(path) as f:
        torch.save(obj, f)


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
    if not isinstance(ckpt, dict) or ckpt.get("format") != _CKPT_FORMAT:
        raise ValueError(f"checkpoint {path} is not an efem_np training checkpoint (format {ckpt.get('format') if isinstance(ckpt, dict) else None!r})")
    if ckpt.get("version") != _CKPT_VERSION:
        raise ValueError(f"checkpoint {path} has version {ckpt.get('version')!r}; this efem_np reads version {_CKPT_VERSION}")
    return ckpt


def _incompatible(saved: dict, cfg: TrainConfig) -> list:
    now = cfg.to_dict()
    # a field newer than the checkpoint counts as its default there
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig) if f.default is not dataclasses.MISSING}
    return sorted(k for k in now if k not in _RESUMABLE and saved.get(k, defaults.get(k)) != now[k])


def _loss_curve(history: list, points: int = 12) -> list:
    """[iteration, mean loss] over `points` equal windows of the logged history."""
    if not history:
        return []
    chunks = np.array_split(np.arange(len(history)), min(points, len(history)))
    return [[int(history[c[-1]]["iteration"]), float(np.mean([history[i]["loss"] for i in c]))] for c in chunks if len(c)]


def _machine() -> dict:
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu_count": os.cpu_count(), "usable_cpus": usable, "torch_threads": torch.get_num_threads(),
            "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__}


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
        ``os.cpu_count()``). The previous torch setting is restored on return. Small networks on
        a busy machine train several times faster with 1.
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
    n_threads = int(threads) if threads is not None else (os.cpu_count() or 1)
    if n_threads < 1:
        raise ValueError(f"The parameter `threads` must be >= 1; got {threads}")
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
        val = _val_inputs(val_shapes, cfg)

    torch.manual_seed(cfg.seed)
    model = ShapePriorNet(cfg.network)
    if cfg.zero_center_head:
        _zero_center_head(model)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    state = {"iteration": 0, "best_iou": None, "best_iteration": None, "best_model": None, "last_iou": None,
             "elapsed_s": 0.0, "history": [], "val_history": [], "skipped": 0, "window": [],
             "val_s": 0.0, "checkpoint_s": 0.0, "scale_factor": float(cfg.network.scale_factor),
             "init_from": None}
    classes = shape_classes(cache_names(train_cache)) if cfg.balanced_classes else None
    stream = _ShapeStream(len(shapes), cfg.batch_size, cfg.seed, classes)
    if resume and ckpt_path.exists():
        ckpt = load_checkpoint(ckpt_path)
        bad = _incompatible(ckpt["train_config"], cfg)
        if bad:
            raise ValueError(f"checkpoint {ckpt_path} was made with a different TrainConfig (fields {', '.join(bad)}); "
                             f"pass resume=False (--no-resume) to start afresh, or use another output folder")
        if ckpt["iteration"] > cfg.iterations:
            raise ValueError(f"checkpoint {ckpt_path} is at iteration {ckpt['iteration']}, beyond the "
                             f"{cfg.iterations} iterations asked for")
        model = _with_scale_factor(model, float(ckpt.get("scale_factor", cfg.network.scale_factor)))
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        torch.set_rng_state(ckpt["torch_rng"])
        for k in state:
            if k in ckpt:
                state[k] = ckpt[k]
        _log(log_path, {"event": "resume", "iteration": state["iteration"]})
    elif init_from is not None:
        if log_path.exists():
            log_path.unlink()
        model, state["init_from"] = _warm_start(model, init_from)
        optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        state["scale_factor"] = float(model.cfg.scale_factor)
        _log(log_path, {"event": "init_from", **state["init_from"]})
    else:
        if log_path.exists():
            log_path.unlink()
        if cfg.init_scale is not None:
            model = _calibrate_scale(model, _batch(shapes, surfaces, stream, cfg, 0), cfg.init_scale)
            optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
            state["scale_factor"] = float(model.cfg.scale_factor)
            _log(log_path, {"event": "calibrate", "scale_factor": state["scale_factor"],
                            "from": float(cfg.network.scale_factor), "target_scale": float(cfg.init_scale)})
        if cfg.normalize_decoder_inputs:
            rms = _normalize_decoder_inputs(model, _batch(shapes, surfaces, stream, cfg, 0))
            optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
            _log(log_path, {"event": "decoder_input_rms", **rms})
    _to_device(model, optimizer, device)
    model.train()
    enc_params, dec_params = list(model.encoder.parameters()), list(model.decoder.parameters())

    def checkpoint():
        t = time.monotonic()
        _atomic_torch_save({"format": _CKPT_FORMAT, "version": _CKPT_VERSION, "train_config": cfg.to_dict(),
                            "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                            "torch_rng": torch.get_rng_state(), **state}, ckpt_path)
        state["checkpoint_s"] = time.monotonic() - t

    def validate():
        t = time.monotonic()
        iou = _validate(model, val)
        state["last_iou"] = iou
        state["val_history"].append([state["iteration"], iou])
        if state["best_iou"] is None or iou > state["best_iou"]:
            state["best_iou"], state["best_iteration"] = iou, state["iteration"]
            state["best_model"] = {k: v.detach().to("cpu", copy=True) for k, v in model.state_dict().items()}
        _log(log_path, {"event": "val", "iteration": state["iteration"], "iou": iou,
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
            points, queries, sdf_gt, noise = (t.to(device) for t in _batch(shapes, surfaces, stream, cfg, it))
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
        written = _export(model, state, cfg, weights_path, train_cache, cache_dir, val_cache, val_cache_dir,
                          n_val=len(val), finished=finished)
    return TrainResult(weights_path=written, iterations=state["iteration"], finished=finished,
                       best_iou=state["best_iou"], best_iteration=state["best_iteration"], final_iou=state["last_iou"],
                       wall_time_s=state["elapsed_s"], checkpoint_path=ckpt_path, log_path=log_path,
                       history=list(state["history"]), val_history=[tuple(v) for v in state["val_history"]])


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
    model : {"current", "best"}
        The model of the checkpoint's iteration, or the best by validation IoU up to it.
    val_cache_dir : path, optional
        The run's validation cache, recorded in the card only.
    """
    if model not in ("current", "best"):
        raise ValueError(f"The parameter `model` must be 'current' or 'best'; got {model!r}")
    ckpt = load_checkpoint(checkpoint)
    cfg = TrainConfig.from_dict(ckpt["train_config"])
    net = _with_scale_factor(ShapePriorNet(cfg.network), float(ckpt.get("scale_factor", cfg.network.scale_factor)))
    net.load_state_dict(ckpt["model"])
    if model == "best" and ckpt.get("best_model") is None:
        raise ValueError(f"checkpoint {checkpoint} holds no best model (the run had no validation)")
    state = {k: ckpt[k] for k in ("iteration", "best_iou", "best_iteration", "best_model", "last_iou", "elapsed_s",
                                  "history", "val_history", "skipped") if k in ckpt}
    state.setdefault("init_from", ckpt.get("init_from"))
    if model == "current":
        state["best_model"] = None
        # the card's "final" IoU must be this model's: the last validation, if it was of this iteration
        vh = state.get("val_history") or []
        state["last_iou"] = vh[-1][1] if vh and vh[-1][0] == state["iteration"] else None
    train_cache = open_cache(cache_dir)
    val_cache = open_cache(val_cache_dir) if val_cache_dir is not None else None
    n_val = 0 if val_cache is None else min(len(val_cache), cfg.val_max_shapes or len(val_cache))
    return _export(net, state, cfg, weights_path, train_cache, cache_dir, val_cache, val_cache_dir, n_val=n_val,
                   finished=state["iteration"] >= cfg.iterations)


def _warm_start(model: ShapePriorNet, path) -> tuple:
    """Copy into `model` every parameter of checkpoint `path` whose name and shape match."""
    ckpt = load_checkpoint(path)
    own = model.state_dict()
    theirs = ckpt["model"]
    matched = {k: v for k, v in theirs.items() if k in own and tuple(own[k].shape) == tuple(v.shape)}
    if not matched:
        raise ValueError(f"The parameter `init_from` ({path}) shares no parameter (name and shape) with this network")
    own.update(matched)
    model.load_state_dict(own)
    model = _with_scale_factor(model, float(ckpt.get("scale_factor", model.cfg.scale_factor)))
    fresh = sorted(k for k in own if k not in matched)
    info = {"path": str(path), "category": ckpt["train_config"].get("category"),
            "iteration": int(ckpt["iteration"]), "copied": len(matched), "fresh": len(fresh),
            "fresh_names": fresh[:20], "scale_factor": float(model.cfg.scale_factor)}
    return model, info


def _zero_center_head(model: ShapePriorNet) -> None:
    head = model.encoder.fc_center
    with torch.no_grad():
        head.lin1.weight.zero_()
        if head.shortcut is not None:
            head.shortcut.weight.zero_()


def _with_scale_factor(model: ShapePriorNet, factor: float) -> ShapePriorNet:
    """`model` with ``cfg.scale_factor = factor`` (the parameters are shared, not copied)."""
    if factor == model.cfg.scale_factor:
        return model
    cfg = model.cfg.replace(scale_factor=factor)
    model.cfg = cfg
    model.encoder.cfg = cfg
    return model


@torch.no_grad()
def _calibrate_scale(model: ShapePriorNet, batch, target: float) -> ShapePriorNet:
    """Rescale ``scale_factor`` so that the median scale predicted for `batch` equals `target`.

    The scale is linear in the factor, and the factor reaches nothing else except the centre
    offset when ``center_pred_scale`` is on, so one forward pass is enough.
    """
    points = batch[0]
    was_training = model.training
    model.eval()
    try:
        scale = model.encode(points)[2]
    finally:
        model.train(was_training)
    median = float(scale.median())
    if not (math.isfinite(median) and median > 0):
        raise ValueError(f"cannot calibrate the scale factor: the initial network predicts a median scale of {median}")
    return _with_scale_factor(model, float(model.cfg.scale_factor) * target / median)


@torch.no_grad()
def _normalize_decoder_inputs(model: ShapePriorNet, batch) -> dict:
    """Divide ``fc_in``'s columns of each decoder input group by that group's RMS over `batch`."""
    points, queries = batch[0], batch[1]
    was_training = model.training
    model.eval()
    try:
        z_so3, z_inv, scale, center = model.encode(points)
    finally:
        model.train(was_training)
    return _scale_decoder_inputs(model.decoder, z_so3, z_inv, (queries - center[:, None, :]) / scale[:, None, None])


def decoder_input_rms(z_so3, z_inv, q) -> dict:
    """RMS of each input group of the decoder's first layer: ``inner`` ⟨z_so3_c, q⟩, ``length`` ‖q‖, ``z_inv``."""
    groups = {"inner": torch.einsum("bcx,bmx->bmc", z_so3, q), "length": torch.linalg.vector_norm(q, dim=-1),
              "z_inv": z_inv}
    return {k: float(v.square().mean().sqrt()) for k, v in groups.items()}


@torch.no_grad()
def _scale_decoder_inputs(decoder, z_so3, z_inv, q) -> dict:
    """Divide `decoder`'s ``fc_in`` columns of each input group by its RMS over these inputs; the RMS."""
    rms = decoder_input_rms(z_so3, z_inv, q)
    c = z_so3.shape[1]
    w = decoder.fc_in.weight
    for cols, key in ((slice(0, c), "inner"), (slice(c, c + 1), "length"), (slice(c + 1, 2 * c + 1), "z_inv")):
        if not (math.isfinite(rms[key]) and rms[key] > 0):
            raise ValueError(f"cannot normalise the decoder inputs: the RMS of `{key}` is {rms[key]}")
        w[:, cols] /= rms[key]
    return rms


def _log(path: pathlib.Path, line: dict) -> None:
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(line, allow_nan=True) + "\n")


def _export(model, state, cfg: TrainConfig, weights_path, train_cache, cache_dir, val_cache, val_cache_dir, *,
            n_val: int, finished: bool) -> pathlib.Path:
    from ..solver.codebook import codebook_arrays
    from .codebook import build_codebook
    from .export import save_prior

    chosen = "best" if state["best_model"] is not None else "final"
    out_model = model
    if state["best_model"] is not None:
        out_model = ShapePriorNet(model.cfg)
        out_model.load_state_dict(state["best_model"])
    out_model.eval()
    extra = None
    codebook_meta = None
    t0 = time.monotonic()
    if cfg.codebook:
        cb = build_codebook(out_model, train_cache, n_store=cfg.codebook_points, noise_std=cfg.augment.noise_std,
                            seed=cfg.seed, category=cfg.category)
        extra = codebook_arrays(cb)
        codebook_meta = {**cb["meta"], "n_shapes": int(len(cb["names"])), "build_s": round(time.monotonic() - t0, 2)}

    def finite(v):
        return None if v is None or not math.isfinite(v) else float(v)

    card = {
        "trainer": "efem_np.train.loop",
        "category": cfg.category,
        "data": {"n_train_shapes": len(train_cache), "n_val_shapes": n_val,
                 "train": cache_source(train_cache, cache_dir),
                 "val": cache_source(val_cache, val_cache_dir) if val_cache is not None else None,
                 "train_names_head": cache_names(train_cache)[:5], "seed": cfg.seed,
                 "frame": "normalised canonical: Z up, bbox centre 0, longest side 1"},
        "iterations": state["iteration"], "iterations_planned": cfg.iterations, "finished": finished,
        "batch_size": cfg.batch_size, "wall_time_s": round(state["elapsed_s"], 1),
        "s_per_iteration": round(state["elapsed_s"] / max(state["iteration"], 1), 3),
        "machine": _machine(),
        "val_iou": {"final": finite(state["last_iou"]), "best": finite(state["best_iou"]),
                    "best_iteration": state["best_iteration"], "exported": chosen,
                    "curve": [[int(i), float(v)] for i, v in state["val_history"]][-50:]},
        "loss_curve": _loss_curve(state["history"]),
        "skipped_steps": state["skipped"],
        "network": model.cfg.to_dict(),
        "train_config": {k: v for k, v in cfg.to_dict().items() if k != "network"},
        "codebook": codebook_meta,
        "init_from": state.get("init_from"),
    }
    categories = list(cfg.categories) if cfg.categories else _CATEGORY_NAMES[cfg.category]
    return pathlib.Path(save_prior(out_model, weights_path, categories=categories, up_axis=cfg.up_axis,
                                   training_card=card, extra_arrays=extra))
