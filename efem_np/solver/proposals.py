"""The proposal pool: packed per-proposal point sets, the scene's KD-trees, and initialisation.

Every per-proposal set of scene points (an initial crop, an E-step neighbourhood) is *packed*:
one array of scene indices with CSR offsets (`Ragged`), indices sorted within each row. Values
that live on those points (weights W, network SDF, normal angle) are flat arrays aligned with
``Ragged.index``. A scene of 60k points with 400 proposals of ~5k points each is then ~2M
entries instead of a dense 400 × 60k matrix.

Initialisation (docs/method.md §3.4): anchors are scene points drawn uniformly **with replacement**
from the available points; W0 is 1 inside a ball (``sphere``) or an infinite vertical cylinder
(``cylinder``, distance measured perpendicular to the scene's up axis) of radius
``init_radius`` around the anchor, 0 elsewhere.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..geometry.neighbors import RadiusIndex

__all__ = ["Ragged", "Scene", "Pool", "init_pool"]


@dataclass(frozen=True)
class Ragged:
    """Rows of scene indices in CSR layout.

    Attributes
    ----------
    offsets : (K + 1,) int64
        Row k is ``index[offsets[k]:offsets[k + 1]]``.
    index : (T,) int64
        Scene point indices, increasing within each row.
    """

    offsets: np.ndarray
    index: np.ndarray

    def __len__(self) -> int:
        return len(self.offsets) - 1

    @property
    def counts(self) -> np.ndarray:
        return np.diff(self.offsets)

    def owner(self) -> np.ndarray:
        """(T,) the row of every entry."""
        return np.repeat(np.arange(len(self), dtype=np.int64), self.counts)

    def row(self, k: int) -> np.ndarray:
        return self.index[self.offsets[k]:self.offsets[k + 1]]

    @staticmethod
    def offsets_for(owner: np.ndarray, n_rows: int) -> np.ndarray:
        """(n_rows + 1,) CSR offsets of entries whose rows are `owner` (sorted by row)."""
        offsets = np.zeros(n_rows + 1, dtype=np.int64)
        np.cumsum(np.bincount(owner, minlength=n_rows), out=offsets[1:])
        return offsets

    @staticmethod
    def from_rows(owner: np.ndarray, index: np.ndarray, n_rows: int) -> tuple["Ragged", np.ndarray]:
        """Pack (owner, index) pairs in any order; returns the Ragged and the permutation applied."""
        owner = np.asarray(owner, dtype=np.int64)
        index = np.asarray(index, dtype=np.int64)
        # One stable sort of (row, index) keys: lexsort's permutation at the cost of one argsort. Indices may
        # be negative (the joint step's background owner), hence the shift.
        low = int(index.min(initial=0))
        span = int(index.max(initial=low)) - low + 1
        order = np.argsort(owner * span + (index - low), kind="stable")
        return Ragged(Ragged.offsets_for(owner, n_rows), index[order]), order

    def take(self, rows) -> tuple["Ragged", np.ndarray]:
        """The sub-pool of `rows` (indices or a boolean mask) and the entries it keeps."""
        rows = np.asarray(rows)
        if rows.dtype == bool:
            rows = np.flatnonzero(rows)
        counts = self.counts[rows]
        offsets = np.zeros(len(rows) + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        starts = self.offsets[rows]
        entries = np.repeat(starts - offsets[:-1], counts) + np.arange(offsets[-1], dtype=np.int64)
        return Ragged(offsets, self.index[entries]), entries

    def lookup(self, rows: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Entry position of scene point ``points[i]`` in row ``rows[i]``, or −1 where absent."""
        rows = np.asarray(rows, dtype=np.int64)
        points = np.asarray(points, dtype=np.int64)
        n = int(max(self.index.max(initial=0), points.max(initial=0))) + 1
        keys = self.owner() * n + self.index                        # increasing: rows in order, sorted inside
        want = rows * n + points
        if len(keys) == 0:
            return np.full(want.shape, -1, dtype=np.int64)
        pos = np.minimum(np.searchsorted(keys, want), len(keys) - 1)
        return np.where(keys[pos] == want, pos, -1)

    def to_sparse(self, values=None, n_points: int | None = None):
        """A ``scipy.sparse.csr_matrix`` (K, n_points) of `values` (default 1) on the entries."""
        from scipy.sparse import csr_matrix

        data = np.ones(len(self.index), dtype=np.float64) if values is None else np.asarray(values)
        n = int(self.index.max(initial=-1)) + 1 if n_points is None else int(n_points)
        return csr_matrix((data, self.index, self.offsets), shape=(len(self), n))


class Scene:
    """The scene points with their normals, up direction, and cached Open3D radius searches.

    Parameters
    ----------
    points : (N, 3) float32
    normals : (N, 3) float32, unit length
    up : (3,) the scene's up direction (unit)
    """

    def __init__(self, points: np.ndarray, normals: np.ndarray, up=(0.0, 0.0, 1.0)):
        self.points = np.ascontiguousarray(points, dtype=np.float32)
        self.normals = np.ascontiguousarray(normals, dtype=np.float32)
        up = np.asarray(up, dtype=np.float64).reshape(3)
        self.up = up / np.linalg.norm(up)
        self._indices = {}
        self._outside_subset = {}

    def outside_subset(self, fraction: float) -> np.ndarray:
        """(N,) bool: the points outside this scene's fixed random subset of share `fraction`.

        The subset depends only on the point order (a constant seed), not on the solver's random
        stream, so configurations with and without it draw the same proposals.
        """
        key = float(fraction)
        if key not in self._outside_subset:
            self._outside_subset[key] = np.random.default_rng(20230613).random(len(self)) >= key
        return self._outside_subset[key]

    def __len__(self) -> int:
        return len(self.points)

    def flat(self, x: np.ndarray) -> np.ndarray:
        """Points projected on the plane through the origin perpendicular to `up` (cylinder crops)."""
        x = np.asarray(x, dtype=np.float64)
        return (x - np.outer(x @ self.up, self.up)).astype(np.float32)

    def _index(self, radius: float, cylinder: bool) -> RadiusIndex:
        key = (float(radius), bool(cylinder))
        if key not in self._indices:
            self._indices[key] = RadiusIndex(self.flat(self.points) if cylinder else self.points, radius)
        return self._indices[key]

    def radius_search(self, centers, radius: float, *, cylinder: bool = False, exclude=None, radii=None) -> Ragged:
        """Scene points within `radius` of each centre (strictly, as Open3D), as a `Ragged`.

        Parameters
        ----------
        centers : (K, 3)
        radius : float
        cylinder : bool
            Measure the distance perpendicular to `up` only.
        exclude : (N,) bool, optional
            Points never returned (the unavailable ones).
        radii : (K,), optional
            A smaller radius per centre (at most `radius`): row k keeps the points closer than
            ``radii[k]``. The search itself runs at `radius`, whose index is cached.
        """
        centers = np.asarray(centers, dtype=np.float32).reshape(-1, 3)
        k = len(centers)
        if k == 0 or len(self) == 0:
            return Ragged(np.zeros(k + 1, np.int64), np.zeros(0, np.int64))
        query = self.flat(centers) if cylinder else np.ascontiguousarray(centers)
        idx, splits = self._index(radius, cylinder).search(query)
        owner = np.repeat(np.arange(k, dtype=np.int64), np.diff(splits))
        if exclude is not None:
            keep = ~exclude[idx]
            idx, owner = idx[keep], owner[keep]
        if radii is not None:
            radii = np.asarray(radii, dtype=np.float64).reshape(k)
            data = self.flat(self.points[idx]) if cylinder else self.points[idx]
            gap = data.astype(np.float64) - query[owner]
            keep = np.einsum("ij,ij->i", gap, gap) < radii[owner] ** 2
            idx, owner = idx[keep], owner[keep]
        # Open3D orders a row by distance; sort by index so that every later reduction (sampling,
        # IoU) runs in an order that depends on the point set alone.
        ragged, _ = Ragged.from_rows(owner, idx, k)
        return ragged


# Pool fields with one value per support entry, and with one value per proposal: what `take` and
# `concatenate` carry along (the latent and `extra` have their own rules).
_PER_ENTRY = ("weight", "sdf", "deg")
_PER_ROW = ("ids", "samples", "stationarity", "inliers", "radius", "region")


@dataclass
class Pool:
    """The active proposals of one prior.

    Per-proposal arrays have length K; entry arrays are aligned with ``support.index``.

    Attributes
    ----------
    prior_index : int
    ids : (K,) int64
        Stable proposal ids (creation order), used to break ties.
    support : Ragged
        Points where W may be non-zero: the initial crop, then the E-step neighbourhood.
    weight : (T,) float64
        W on the support.
    latent : Latent or None
        Θ of the latest M-estimate.
    samples : (K, N_O) int64 or None
        Scene indices drawn by the latest M-step.
    sdf, deg : (T,) float32 or None
        The latest E-step's network SDF (canonical units) and normal angle (degrees) on the support.
    stationarity : (K,) float64
        Stationarity score of the latest step.
    inliers : (K,) int64
        Inlier count of the latest step.
    radius : (K,) float64 or None
        Each proposal's E-step neighbourhood radius where it differs from the config's
        ``error_radius`` (0: that radius; None: all of them); see ``seed_reach``.
    region : (K,) int64 or None
        For a proposal with a wider radius, the label in `region_labels` of the only points its
        neighbourhood holds beyond ``error_radius`` (its seed's component); -1: no such limit.
    region_labels : (N,) int64 or None
        A label per scene point (the scene's connected components), one array for the whole pool.
    extra : dict of per-proposal arrays or lists
        Results of the rejection stage (pose, coverage, meshes).
    """

    prior_index: int
    ids: np.ndarray
    support: Ragged
    weight: np.ndarray
    latent: object = None
    samples: np.ndarray | None = None
    sdf: np.ndarray | None = None
    deg: np.ndarray | None = None
    stationarity: np.ndarray | None = None
    inliers: np.ndarray | None = None
    radius: np.ndarray | None = None
    region: np.ndarray | None = None
    region_labels: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.ids)

    def take(self, rows) -> "Pool":
        """The proposals `rows` (indices or a boolean mask), in that order."""
        rows = np.asarray(rows)
        if rows.dtype == bool:
            rows = np.flatnonzero(rows)
        support, entries = self.support.take(rows)
        per_entry = {k: (None if getattr(self, k) is None else getattr(self, k)[entries]) for k in _PER_ENTRY}
        per_row = {k: (None if getattr(self, k) is None else getattr(self, k)[rows]) for k in _PER_ROW}
        extra = {k: ([v[i] for i in rows] if isinstance(v, list) else v[rows]) for k, v in self.extra.items()}
        return dataclasses.replace(self, support=support, latent=None if self.latent is None else self.latent[rows],
                                   extra=extra, **per_entry, **per_row)

    @staticmethod
    def concatenate(a: "Pool", b: "Pool") -> "Pool":
        """The proposals of `a`, then those of `b`: two pools of one prior after the same step."""
        from ..nn.encoder import Latent

        cat = lambda x, y: None if x is None else np.concatenate([x, y])  # noqa: E731
        support = Ragged(np.concatenate([a.support.offsets, a.support.offsets[-1] + b.support.offsets[1:]]),
                         np.concatenate([a.support.index, b.support.index]))
        per_array = {k: cat(getattr(a, k), getattr(b, k))
                     for k in _PER_ENTRY + _PER_ROW}
        extra = {k: (list(v) + list(b.extra[k]) if isinstance(v, list) else np.concatenate([v, b.extra[k]]))
                 for k, v in a.extra.items()}
        latent = None if a.latent is None else Latent.concatenate([a.latent, b.latent])
        return dataclasses.replace(a, support=support, latent=latent, extra=extra, **per_array)


def init_pool(scene: Scene, available: np.ndarray, count: int, radius: float, crop: str, rng,
              prior_index: int, first_id: int, anchors_from: np.ndarray | None = None, crops=(),
              crop_radii=None, region_labels=None) -> Pool:
    """`count` initial proposals (docs/method.md §3.4).

    Parameters
    ----------
    scene : Scene
    available : (N,) bool
        Points not yet owned by an accepted instance; anchors and crops use only these.
    count : int
    radius : float
        Crop radius (m).
    crop : {'sphere', 'cylinder'}
    rng : np.random.Generator
    prior_index, first_id : int
        The pool's prior and the id of its first proposal.
    anchors_from : (N,) bool, optional
        Draw the anchors only from these of the available points (``anchor_planes``), or from all
        available points where none of them is left.
    crops : sequence of (M_j,) int arrays
        Further proposals after the `count` random ones, each with W0 = 1 on exactly these
        (available) scene points (``component_seeds``).
    crop_radii : sequence of float, optional
        The E-step neighbourhood radius of each crop's proposal (0: the config's; `Pool.radius`).
    region_labels : (N,) int, optional
        The scene's component labels (`Pool.region_labels`). A crop with a wider radius holds one
        component, and its proposal's neighbourhood holds nothing else beyond the config's radius
        (`Pool.region`).
    """
    candidates = np.flatnonzero(available)
    if anchors_from is not None and np.any(available & anchors_from):
        candidates = np.flatnonzero(available & anchors_from)
    if count < 1 or len(candidates) == 0:
        count = 0
    anchors = candidates[rng.integers(0, len(candidates), count)] if count else np.zeros(0, np.int64)
    support = scene.radius_search(scene.points[anchors], radius, cylinder=crop == "cylinder", exclude=~available)
    neighbourhood = np.zeros(count + len(crops))
    region = np.full(count + len(crops), -1, np.int64)
    if crop_radii is not None:
        neighbourhood[count:] = crop_radii
        if region_labels is not None:
            for j, (c, r) in enumerate(zip(crops, crop_radii)):
                if r > 0 and len(c):
                    region[count + j] = region_labels[c[0]]
    if len(crops):
        owner = np.concatenate([support.owner()] + [np.full(len(c), count + j, np.int64) for j, c in enumerate(crops)])
        index = np.concatenate([support.index] + [np.asarray(c, np.int64) for c in crops])
        count += len(crops)
        support, _ = Ragged.from_rows(owner, index, count)
    return Pool(prior_index=prior_index, ids=np.arange(first_id, first_id + count, dtype=np.int64),
                support=support, weight=np.ones(len(support.index), dtype=np.float64),
                radius=neighbourhood, region=region,
                region_labels=None if region_labels is None else np.asarray(region_labels, np.int64))
