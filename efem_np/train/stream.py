"""What each training iteration sees: the shuffled stream of shapes, the batch of examples drawn
for it, and the fixed validation inputs.

Nothing random is carried from one iteration to the next: iteration ``it`` takes its shapes from
the stream (epoch e is ``default_rng(SeedSequence([seed, 0, e]))``'s permutation), its examples
from ``SeedSequence([seed, 1, it, slot])`` and its centroid noise from ``SeedSequence([seed, 2,
it])``. Validation inputs are fixed per held-out shape (``SeedSequence([seed, 3, i])``, no
augmentation, no centroid noise).
"""

from __future__ import annotations

import numpy as np
import torch

from .augment import make_sample
from .config import TrainConfig

__all__ = ["ShapeStream", "training_batch", "validation_inputs"]


class ShapeStream:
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


def training_batch(shapes, surfaces, stream: ShapeStream, cfg: TrainConfig, it: int):
    """(points, queries, sdf, centroid noise) of iteration `it` as CPU tensors (see the module docstring)."""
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


def validation_inputs(shapes, cfg: TrainConfig):
    """Fixed validation examples: inputs (no augmentation) and the first `val_points` uniform samples."""
    aug = cfg.augment if cfg.val_view_range is None else cfg.augment.replace(view_range=cfg.val_view_range)
    out = []
    for i, shape in enumerate(shapes):
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 3, i]))
        sample = make_sample(shape, rng, aug, augment=False)
        uni = np.asarray(shape["uniform"])[:cfg.val_points]
        out.append((sample["points"], uni[:, :3].astype(np.float32), uni[:, 3].astype(np.float32)))
    return out

