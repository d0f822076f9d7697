"""The registry of shape categories and prior families: every per-category number lives here.

A *category* is a kind of object: its procedural generator (`efem_np.shapes`) and the size it is
given in generated scenes. A *family* is one shape prior: the categories it covers, the authors'
network, training schedule and augmentation for it, the points its pose-retrieval codebook stores
per shape, and the solver presets (``efem_np/presets/<name>.yaml``) written for it.

Adding a category is one `Category` entry plus its generator under ``efem_np/shapes/``; a prior of
its own is one `Family` entry more (or the category joins an existing family's `categories`).

This module imports nothing, so the CLI can read it to build its ``--help``.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

__all__ = ["Category", "Schedule", "Family", "CATEGORIES", "FAMILIES", "DEFAULT_FAMILY", "family_covering"]


@dataclass(frozen=True)
class Category:
    """One kind of object.

    Attributes
    ----------
    name : str
    generator : str
        ``"module:function"`` under `efem_np.shapes`: the function takes a `numpy.random.Generator`
        and returns the shape's closed parts.
    scene_size : (float, float)
        Range (metres) of the longest side a generated shape is brought to in a scene.
    """

    name: str
    generator: str
    scene_size: tuple


@dataclass(frozen=True)
class Schedule:
    """A training schedule: iterations, the lr milestones, and the validation / checkpoint periods."""

    iterations: int
    lr_milestones: tuple
    val_every: int
    checkpoint_every: int


@dataclass(frozen=True)
class Family:
    """One shape prior.

    Attributes
    ----------
    name : str
        The prior's name: its weight file ``weights/<name>.npz`` and its training recipe.
    categories : tuple of str
        The categories it covers, as written into its weight file.
    network : mapping
        The `efem_np.config.NetworkConfig` fields that differ from the defaults (the mug network).
    schedule : Schedule
        The authors' schedule.
    augment : mapping
        The `efem_np.train.augment.AugmentConfig` fields that differ from the defaults (the mug values).
    n_store : int
        Points the codebook stores per training shape.
    presets : tuple of str
        Its solver presets, the default first.
    """

    name: str
    categories: tuple
    network: Mapping
    schedule: Schedule
    augment: Mapping
    n_store: int
    presets: tuple

    def __post_init__(self):
        # read-only views: a registry entry is shared by every caller
        object.__setattr__(self, "network", MappingProxyType(dict(self.network)))
        object.__setattr__(self, "augment", MappingProxyType(dict(self.augment)))


CATEGORIES = {c.name: c for c in (
    Category("mug", "mug:mug", (0.09, 0.14)),
    Category("bowl", "kitchen:bowl", (0.12, 0.22)),
    Category("bottle", "kitchen:bottle", (0.15, 0.30)),
    Category("can", "kitchen:can", (0.06, 0.15)),
    Category("jar", "kitchen:jar", (0.06, 0.15)),
    Category("chair", "chair:chair", (0.75, 1.05)),
)}
"""Every category a generator exists for, in the order the CLI and the scene generator list them."""

# Networks, schedules and augmentations are the authors' (mugs.yaml, kit4cates.yaml, chairs.yaml).
# The codebooks store 2000 points per shape where the authors store 5000 (chairs 30000): poses are
# retrieved as accurately on held-out shapes (tools/codebook_size_study.py, weights/TRAINING.md).
FAMILIES = {f.name: f for f in (
    Family("mug", categories=("mug",), network={},
           schedule=Schedule(80_000, (50_000, 60_000, 70_000), 1000, 1000),
           augment={}, n_store=2000, presets=("mug", "mug_synthetic")),
    Family("kitchen", categories=("bottle", "bowl", "can", "mug"), network={"center_pred_scale": True},
           schedule=Schedule(80_000, (50_000, 60_000, 70_000), 1000, 1000),
           augment={},  # kit4cates.yaml has the mug values
           n_store=2000, presets=("kitchen",)),
    Family("chair", categories=("chair",), network={"down_sample_factors": (4, 4, 4), "atten_start_layer": 2,
                                                    "n_points": 1024},
           schedule=Schedule(800_000, (300_000, 400_000, 500_000), 2000, 10_000),
           augment=dict(n_points=1024, view_range=(1, 12), noise_std=0.005, aug_ratio=0.6, object_prob=0.7,
                        plane_prob=0.5, ball_removal_prob=0.6, ball_max_k=50, ball_noise_std=0.05,
                        object_radius=0.15, object_radius_std=0.07, object_offset_std=0.15,
                        plane_vertical_prob=0.5, plane_vertical_scale=(0.05, 0.5),
                        plane_vertical_height=(0.4, 1.0), plane_horizon_range=(0.4, 0.85),
                        ground_scale_range=(0.4, 1.0), ground_center_range=0.2),
           n_store=2000, presets=("chair", "chair_synthetic", "chair_scannet", "chair_room")),
)}
"""Every prior family, by name."""

DEFAULT_FAMILY = "mug"
"""The family used where none is named."""


def family_covering(categories) -> Family | None:
    """The family whose categories are exactly `categories` (in any order), or None."""
    wanted = sorted(str(c) for c in categories or ())
    return next((f for f in FAMILIES.values() if sorted(f.categories) == wanted), None)
