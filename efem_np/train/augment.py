"""Per-sample construction of training examples (docs/method.md §2.2), in NumPy.

One training example for a shape of the cache (`efem_np.train.data.ShapeCache`, one dict of arrays
per shape, normalised canonical frame: Z up, bounding-box centre 0, longest side 1, SDF negative
inside) is built as the authors' ``shapenet_new2`` dataset does:

1. queries: `n_uniform` rows of ``uniform`` and `n_near` rows of ``near``, drawn with replacement;
2. input: ``n_views ~ U{min_views..max_views}`` view ids drawn from the 12 with replacement, their
   partial clouds (``views`` split by ``view_offsets``) concatenated and resampled with
   replacement to `n_points` (N_O) points;
3. Gaussian noise of std `noise_std` on every input point;
4. augmentation v1 (training only): a random number of input points is replaced by crops of other
   shapes, planes, uniform noise, after ball-shaped holes and random removals. The added points
   come first; ``outlier_mask`` marks them.

Every random draw comes from the `numpy.random.Generator` passed in, in a fixed order, so a sample
is a pure function of (shape, generator state, config, the pool of other shapes).

Differences from the authors' code, on purpose:

- **Z is up.** The authors' frame is Y-up; ground and vertical planes here use z as the vertical
  axis (ground at the lowest z of the shape's surface, vertical planes rotated about z and shifted
  in the xy-plane).
- **Vertical-plane distance: the key mixing is fixed.** The authors draw the plane's horizontal
  distance as ``U·(horizon[1] − vertical_scale[0]) + horizon[0]``, mixing two config keys; with the
  chair values (horizon [0.4, 0.5], vertical scale [0.05, 0.5]) that is U[0.4, 0.85]. Here it is
  ``U(plane_horizon_range)`` and the chair preset sets ``plane_horizon_range = (0.4, 0.85)``: the
  formula reads one key, and the distribution is the one the authors' chair prior was trained
  with (their config's literal [0.4, 0.5] was never used).
- **Other-object scale.** The authors' code reads ``random_object_center_scale`` (default
  [0.5, 1.5]) and ignores the config's ``random_object_scale`` ([0.5, 2.0] for mugs/kitchen);
  ``object_scale_range`` defaults to the value in effect, (0.5, 1.5), for every preset.
- Random rotations of the other-object crops are drawn from the generator (a normalised Gaussian
  quaternion, uniform on SO(3)) instead of scipy's global random state.
- A shape whose selected views are all empty falls back to its ``surface`` points (the authors'
  code would fail).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ..families import FAMILIES

__all__ = ["AugmentConfig", "make_sample", "sample_queries", "sample_input", "augment_v1",
           "random_rotation"]

_PAIRS = ("view_range", "object_scale_range", "plane_vertical_scale", "plane_vertical_height",
          "plane_horizon_range", "ground_scale_range")


@dataclass(frozen=True)
class AugmentConfig:
    """How training examples are drawn (docs/method.md §2.2; defaults = the authors' mug values).

    Parameters
    ----------
    n_uniform, n_near : int
        Query points per example from the uniform and near-surface samples (with replacement).
    near_band : float
        When > 0, the near-surface queries are drawn only from the cached near samples with
        ``|sdf| < near_band`` (not the authors'): a band about one wall thick puts the queries
        where the sign of a thin wall is decided. 0 draws from all of them, as the authors.
    n_points : int
        N_O, input points per example (must equal the network's ``n_points``).
    view_range : (int, int)
        Inclusive range of the number of depth views drawn (with replacement) per example.
    n_total_views : int
        Views stored per shape.
    noise_std : float
        Gaussian noise on every input point (canonical units).
    augment : bool
        Apply augmentation v1 (the training loop turns it off for validation).
    aug_ratio : float
        At most ``int(aug_ratio·N_O)`` points are replaced; the number is ``int(U·that)``.
    object_prob, plane_prob, ball_removal_prob : float
        Probabilities of adding other-object crops, planes (ground / vertical), and of cutting
        ball-shaped holes. With neither objects nor planes but holes, the replaced points become
        uniform noise in the cube ``[−noise_box, noise_box]³``.
    ball_max_k : int
        Points removed per hole at most.
    ball_noise_std : float
        Std of the noise added to the squared distances that rank the points of a hole.
    object_radius, object_radius_std, object_min_radius : float
        Crop radius of another shape: ``max(object_radius + N(0, std), object_min_radius)``.
    object_scale_range : (float, float)
        Uniform scale of a centred crop.
    object_offset_std : float
        A crop is placed at a random remaining input point plus N(0, this) per axis; it must lie
        where the nearest uniform query has SDF larger than the crop's radius (`object_tries`
        attempts; the last is used if none passes).
    plane_vertical_prob : float
        Given planes, probability that a vertical plane takes a random part of their points (the
        rest is ground).
    plane_vertical_scale, plane_vertical_height, plane_horizon_range : (float, float)
        Vertical plane: half size, height of its centre above the shape's bottom, horizontal
        distance from the origin (uniform in each range).
    ground_scale_range : (float, float)
        Ground plane half size; its centre is uniform in ``[−ground_center_range, +]²``.
    ground_center_range : float
    noise_box : float
        Half side of the cube of uniform noise points.
    """

    n_uniform: int = 1024
    n_near: int = 1024
    near_band: float = 0.0
    n_points: int = 512
    view_range: tuple = (4, 12)
    n_total_views: int = 12
    noise_std: float = 0.01
    augment: bool = True
    aug_ratio: float = 0.7
    object_prob: float = 0.7
    plane_prob: float = 0.0
    ball_removal_prob: float = 0.7
    ball_max_k: int = 25
    ball_noise_std: float = 0.05
    object_radius: float = 0.15
    object_radius_std: float = 0.09
    object_min_radius: float = 0.01
    object_scale_range: tuple = (0.5, 1.5)
    object_offset_std: float = 0.1
    object_tries: int = 100
    plane_vertical_prob: float = 0.0
    plane_vertical_scale: tuple = (0.05, 0.5)
    plane_vertical_height: tuple = (0.4, 1.0)
    plane_horizon_range: tuple = (0.0, 0.45)  # the mug config's effective U[0, 0.45] (unused: no planes)
    ground_scale_range: tuple = (0.4, 1.0)
    ground_center_range: float = 0.2
    noise_box: float = 0.5

    def __post_init__(self):
        for name in _PAIRS:
            v = tuple(getattr(self, name))
            if len(v) != 2:
                raise ValueError(f"invalid AugmentConfig: `{name}` must be a pair (low, high); got {v!r}")
            cast = int if name == "view_range" else float
            object.__setattr__(self, name, (cast(v[0]), cast(v[1])))
        self.validate()

    def validate(self) -> None:
        def bad(msg):
            raise ValueError(f"invalid AugmentConfig: {msg}")

        for name in ("n_uniform", "n_near", "n_points", "n_total_views", "ball_max_k", "object_tries"):
            if int(getattr(self, name)) < 1:
                bad(f"`{name}` must be >= 1, got {getattr(self, name)}")
        lo, hi = self.view_range
        if not 1 <= lo <= hi:
            bad(f"`view_range` must satisfy 1 <= low <= high, got {self.view_range}")
        for name in ("aug_ratio", "object_prob", "plane_prob", "ball_removal_prob", "plane_vertical_prob"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                bad(f"`{name}` must lie in [0, 1], got {getattr(self, name)}")
        for name in ("near_band", "noise_std", "ball_noise_std", "object_radius_std", "object_offset_std", "ground_center_range"):
            if float(getattr(self, name)) < 0:
                bad(f"`{name}` must be >= 0, got {getattr(self, name)}")
        for name in _PAIRS:
            lo, hi = getattr(self, name)
            if lo > hi:
                bad(f"`{name}` must be (low, high) with low <= high, got {(lo, hi)}")

    @classmethod
    def for_category(cls, category: str, **overrides) -> "AugmentConfig":
        """The authors' values for a family of `efem_np.families` (docs/method.md §2.2)."""
        if category not in FAMILIES:
            raise ValueError(f"The parameter `category` must be one of {', '.join(map(repr, FAMILIES))}; "
                             f"got {category!r}")
        return cls(**{**FAMILIES[category].augment, **overrides})

    def replace(self, **changes) -> "AugmentConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "AugmentConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"invalid AugmentConfig: unknown keys {unknown}")
        return cls(**dict(d))


# -- pieces ----------------------------------------------------------------------------------------
def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix (3, 3) from a normalised Gaussian quaternion."""
    q = rng.standard_normal(4)
    q /= max(np.linalg.norm(q), 1e-12)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def sample_queries(shape: Mapping[str, np.ndarray], rng: np.random.Generator, n_uniform: int, n_near: int,
                   near_band: float = 0.0):
    """``(xyz (n_uniform + n_near, 3), sdf (n_uniform + n_near,))``: uniform rows first, with replacement.

    With ``near_band > 0`` the near rows come from those with ``|sdf| < near_band`` (all of them if
    none is that close).
    """
    uni, near = np.asarray(shape["uniform"]), np.asarray(shape["near"])
    if near_band > 0:
        close = near[np.abs(near[:, 3]) < near_band]
        near = close if len(close) else near
    a = uni[rng.integers(0, len(uni), n_uniform)]
    b = near[rng.integers(0, len(near), n_near)]
    rows = np.concatenate([a, b])
    return rows[:, :3], rows[:, 3]


def sample_input(shape: Mapping[str, np.ndarray], rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    """Steps 2–3: views drawn with replacement, concatenated, resampled to N_O points, plus noise.

    Returns (N_O, 3) float64.
    """
    lo, hi = cfg.view_range
    views, off = np.asarray(shape["views"]), np.asarray(shape["view_offsets"])
    n_stored = len(off) - 1
    n_views = int(rng.integers(lo, hi + 1))
    ids = rng.integers(0, min(cfg.n_total_views, n_stored), n_views)
    src = np.concatenate([views[off[v]:off[v + 1]] for v in ids]) if n_views else views[:0]
    if len(src) == 0:
        src = np.asarray(shape["surface"])
    pts = np.asarray(src, dtype=np.float64)[rng.integers(0, len(src), cfg.n_points)]
    return pts + cfg.noise_std * rng.standard_normal(pts.shape)


def _ball_removal(pcl, rng, n, noise_std):
    """Indices of the `n` points nearest a random anchor (squared distance + noise)."""
    anchor = pcl[rng.integers(0, len(pcl))]
    d = ((pcl - anchor) ** 2).sum(-1) + rng.normal(0.0, noise_std, size=len(pcl))
    return np.argsort(d, kind="stable")[:n]


def _other_objects(n_obj, main, rng, cfg, uni_xyz, uni_sdf, others):
    """`n_obj` points from ball crops of other shapes' surfaces, placed outside the shape."""
    pieces, count = [], 0
    uni_sq = (uni_xyz * uni_xyz).sum(1)
    while count < n_obj:
        surf = others[int(rng.integers(0, len(others)))]
        cloud = np.asarray(surf[rng.integers(0, len(surf), cfg.n_points)], dtype=np.float64)
        radius = max(cfg.object_radius + rng.normal(0.0, cfg.object_radius_std), cfg.object_min_radius)
        seed = cloud[rng.integers(0, len(cloud))]
        crop = cloud[np.linalg.norm(cloud - seed, axis=-1) < radius]
        crop = crop - crop.mean(0)
        lo, hi = cfg.object_scale_range
        crop = crop * (rng.random() * (hi - lo) + lo)
        r = np.linalg.norm(crop, axis=-1).max()
        # candidate centres 16 at a time (the authors draw them one by one until one passes: the
        # same distribution); the first that passes, else the last of `object_tries`
        left = cfg.object_tries
        while left > 0:
            m = min(16, left)
            left -= m
            centres = main[rng.integers(0, len(main), m)] + rng.normal(0.0, cfg.object_offset_std, size=(m, 3))
            d2 = (centres * centres).sum(1)[:, None] + uni_sq[None, :] - 2.0 * centres @ uni_xyz.T
            ok = uni_sdf[np.argmin(d2, axis=1)] > r
            if ok.any():
                centre = centres[int(np.argmax(ok))]
                break
            centre = centres[-1]
        crop = crop @ random_rotation(rng) + centre
        pieces.append(crop)
        count += len(crop)
    return np.concatenate(pieces)[:n_obj]


def _planes(n_planes, rng, cfg, bottom_z):
    """A vertical plane (with probability `plane_vertical_prob`) and a ground plane, Z up."""
    out = []
    n_ground = n_planes
    if rng.random() < cfg.plane_vertical_prob:
        n_vertical = int(rng.random() * n_planes)
        n_ground = n_planes - n_vertical
        uv = (rng.random((n_vertical, 2)) - 0.5) * 2
        lo, hi = cfg.plane_vertical_scale
        scale = rng.random() * (hi - lo) + lo
        lo, hi = cfg.plane_vertical_height
        height = rng.random() * (hi - lo) + lo
        plane = np.zeros((n_vertical, 3))
        plane[:, 0] = uv[:, 0] * scale              # horizontal
        plane[:, 2] = uv[:, 1] * scale + height + bottom_z   # vertical (z up)
        yaw = rng.random() * np.pi * 2
        c, s = np.cos(yaw), np.sin(yaw)
        plane = plane @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
        lo, hi = cfg.plane_horizon_range
        r = rng.random() * (hi - lo) + lo           # the authors mix keys here; see the module docstring
        angle = rng.random() * np.pi * 2
        plane[:, 0] += np.cos(angle) * r
        plane[:, 1] += np.sin(angle) * r
        out.append(plane)
    if n_ground > 0:
        uv = (rng.random((n_ground, 2)) - 0.5) * 2
        lo, hi = cfg.ground_scale_range
        scale = rng.random() * (hi - lo) + lo
        centre = (rng.random(2) - 0.5) * 2 * cfg.ground_center_range
        ground = np.zeros((n_ground, 3))
        ground[:, 2] = bottom_z
        ground[:, :2] = uv * scale + centre
        out.append(ground)
    return out


def augment_v1(pcl: np.ndarray, rng: np.random.Generator, cfg: AugmentConfig, *, uni_xyz: np.ndarray,
               uni_sdf: np.ndarray, bottom_z: float, others: Sequence[np.ndarray]):
    """Augmentation v1 of an input cloud (docs/method.md §2.2 (augmentation v1), the authors' ``__augment_v1``).

    Parameters
    ----------
    pcl : (N, 3)
        The noisy input.
    uni_xyz, uni_sdf : (Q, 3), (Q,)
        The example's uniform queries and their SDF (to keep other objects outside the shape).
    bottom_z : float
        Lowest z of the shape's full surface cloud (the ground height).
    others : sequence of (S, 3) arrays
        Surface clouds to crop other objects from (the whole training set, this shape included).

    Returns
    -------
    points : (N, 3)
        ``[other objects, vertical plane, ground, noise, remaining input]``; N is unchanged.
    n_aug : int
        The number of added (leading) points.
    """
    n = len(pcl)
    n_aug = int(rng.random() * int(cfg.aug_ratio * n))
    if n_aug == 0:
        return pcl, 0
    flag_obj, flag_plane, flag_ball = rng.random(3) <= np.array(
        [cfg.object_prob, cfg.plane_prob, cfg.ball_removal_prob])
    if not (flag_obj or flag_plane or flag_ball):
        return pcl, 0
    n_noise = 0
    if flag_obj and flag_plane:
        n_obj = int(rng.random() * n_aug)
        n_plane = n_aug - n_obj
    elif flag_obj:
        n_obj, n_plane = n_aug, 0
    elif flag_plane:
        n_obj, n_plane = 0, n_aug
    else:
        n_obj, n_plane, n_noise = 0, 0, n_aug
    main = pcl
    to_remove = n_aug
    if flag_ball:
        n_ball = int(rng.random() * n_aug)
        removed = 0
        while removed < n_ball:
            idx = _ball_removal(main, rng, min(cfg.ball_max_k, n_ball - removed), cfg.ball_noise_std)
            removed += len(idx)
            main = np.delete(main, idx, axis=0)
        to_remove -= removed
    main = np.delete(main, rng.choice(len(main), to_remove, replace=False), axis=0)
    added = []
    if n_obj > 0:
        added.append(_other_objects(n_obj, main, rng, cfg, uni_xyz, uni_sdf, others))
    if n_plane > 0:
        added += _planes(n_plane, rng, cfg, bottom_z)
    if n_noise > 0:
        added.append((rng.random((n_noise, 3)) - 0.5) * 2 * cfg.noise_box)
    out = np.concatenate(added + [main])
    assert len(out) == n, (len(out), n)
    return out, n_aug


def make_sample(shape: Mapping[str, np.ndarray], rng: np.random.Generator, cfg: AugmentConfig, *,
                others: Sequence[np.ndarray] | None = None, augment: bool | None = None) -> dict:
    """One training (or validation) example of a cached shape.

    Parameters
    ----------
    shape : mapping
        ``uniform`` (M, 4), ``near`` (M', 4), ``surface`` (S, 3), ``views`` (P, 3),
        ``view_offsets`` (V + 1,), as `ShapeCache` returns them.
    rng : numpy.random.Generator
    cfg : AugmentConfig
    others : sequence of (S, 3) arrays, optional
        Surfaces for the other-object augmentation (default: this shape's own surface).
    augment : bool, optional
        Override ``cfg.augment``.

    Returns
    -------
    dict
        ``points`` (N_O, 3) float32 input; ``queries`` (Q, 3) float32 and ``sdf`` (Q,) float32,
        the first ``n_uniform`` of them uniform samples; ``outlier_mask`` (N_O,) bool, the
        augmentation's added points.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"The parameter `rng` must be a numpy.random.Generator; got {type(rng).__name__}")
    q_xyz, q_sdf = sample_queries(shape, rng, cfg.n_uniform, cfg.n_near, cfg.near_band)
    pts = sample_input(shape, rng, cfg)
    n_aug = 0
    if cfg.augment if augment is None else augment:
        surface = np.asarray(shape["surface"])
        pts, n_aug = augment_v1(pts, rng, cfg, uni_xyz=np.asarray(q_xyz[:cfg.n_uniform], dtype=np.float64),
                                uni_sdf=np.asarray(q_sdf[:cfg.n_uniform], dtype=np.float64),
                                bottom_z=float(surface[:, 2].min()), others=others if others else [surface])
    mask = np.zeros(len(pts), dtype=bool)
    mask[:n_aug] = True
    return {"points": pts.astype(np.float32), "queries": np.ascontiguousarray(q_xyz, dtype=np.float32),
            "sdf": np.ascontiguousarray(q_sdf, dtype=np.float32), "outlier_mask": mask}
