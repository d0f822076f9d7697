"""The training recipe: `TrainConfig`, everything that defines a run, with the authors' schedule.

    >>> cfg = TrainConfig.for_category("mug", iterations=20000, batch_size=16, width_scale=0.5)
    >>> cfg.lr_at(15000)                        # the learning rate of step 15000

The per-family numbers (network, schedule, augmentation) come from `efem_np.families`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping

from ..config import NetworkConfig
from ..families import DEFAULT_FAMILY, FAMILIES
from .augment import AugmentConfig

__all__ = ["CPU_RECIPE", "TrainConfig", "network_for"]

#: What ``TrainConfig.for_category(..., recipe="cpu")`` changes beyond the authors' recipe (and
#: ``network.center_pred_scale = True``); the reasons are in TrainConfig's docstring.
CPU_RECIPE = {"init_scale": 1.0, "normalize_decoder_inputs": True, "zero_center_head": True, "w_scale": 0.01}


def network_for(category: str, width_scale: float = 1.0) -> NetworkConfig:
    """The authors' network of `category`, optionally narrowed for CPU training.

    ``width_scale`` s < 1 multiplies every encoder width and ``c_dim`` by s, the centre head's
    hidden width too, and sets the decoder width to ``max(128, 256·s)`` (the SDF MLP is the
    cheapest place to keep capacity). Attention heads keep their count (channels per head × s).
    """
    if category not in FAMILIES:
        raise ValueError(f"The parameter `category` must be one of {', '.join(map(repr, FAMILIES))}; got {category!r}")
    cfg = NetworkConfig(**FAMILIES[category].network)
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
    """Everything that defines a training run (defaults: the authors' mug run, docs/method.md §2).

    Parameters
    ----------
    category : str
        A family of `efem_np.families` ('mug', 'kitchen', 'chair').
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
    ema_decay : float
        When > 0, an exponential moving average of the parameters (``ema ← d·ema + (1 − d)·θ``
        after every step, started from the run's first parameters) is what validation scores,
        what the best model is chosen from and what is exported; the raw parameters' IoU is
        logged beside it (``iou_raw``). Not the authors'. Why: the validation IoU of one run
        swings by 0.1–0.2 between validations while its training loss is flat, the mark of
        parameters that wander about a minimum; their average sits nearer its middle. 0 = off.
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
        with these shapes and this initialisation the authors' factor can leave the initial scale
        far below 1, so the decoder first sees queries magnified many times, and the 0.001-weighted
        scale loss takes thousands of iterations to undo that (weights/TRAINING.md).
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
        Names written into the weight file (default: the family's categories).
    up_axis : {'x', 'y', 'z'}
        The canonical frame's up axis recorded in the weight file (the caches are Z-up).
    """

    category: str = DEFAULT_FAMILY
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
    ema_decay: float = 0.0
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
        if self.category not in FAMILIES:
            raise ValueError(f"invalid TrainConfig: `category` must be one of {', '.join(map(repr, FAMILIES))}; "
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
        if not 0 <= float(self.ema_decay) < 1:
            bad(f"`ema_decay` must lie in [0, 1), got {self.ema_decay}")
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
        if category not in FAMILIES:
            raise ValueError(f"The parameter `category` must be one of {', '.join(map(repr, FAMILIES))}; "
                             f"got {category!r}")
        if recipe not in ("authors", "cpu"):
            raise ValueError(f"The parameter `recipe` must be 'authors' or 'cpu'; got {recipe!r}")
        schedule = FAMILIES[category].schedule
        total, milestones = schedule.iterations, schedule.lr_milestones
        val_every, ckpt_every = schedule.val_every, schedule.checkpoint_every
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

