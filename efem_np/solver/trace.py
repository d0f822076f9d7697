"""EM tracing: the solver's intermediate proposal pools, recorded through `segment`'s callback.

    >>> from efem_np.solver.trace import trace_segment
    >>> seg, trace = trace_segment("scene.npz", priors=("mug",), seed=0)
    >>> trace.stage("converged")          # the proposals when phase 1 has converged
    >>> efem_np.viz.plot_em_steps(trace, seg)

`trace_segment` records the initial crops, chosen E-steps, removals and rejections through
`segment`'s read-only ``callback``. It does not change the result (same inputs and seed give the
same `Segmentation`), and several traces may run at once in different threads.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["EMStage", "EMTrace", "trace_segment"]


@dataclass
class EMStage:
    """The proposals of one prior-pooled solver state, on the solver's (sorted) scene points.

    Attributes
    ----------
    key : str
        ``initial`` (the initial crops), ``step<S>`` (after the E-step of global step S, before
        removal), ``converged`` (after the last E-step of phase 1, before its removal),
        ``deduplicated`` (after that removal of small and duplicate proposals: what the rejection
        stage sees), ``rejected`` (the survivors of the rejection), and for phase 2 ``joint
        converged``, ``joint`` (after the last joint removal) and ``joint rejected``.
    title : str
    episode : int
    step : int or None
        Global EM step of the E-step behind the state (None for the initial crops).
    prior_index, ids : (K,) int64
        Prior and stable id of each proposal.
    centres : (K, 3) float64
        Proposal centres: the latent centre, or the crop's centroid for initial crops.
    offsets : (K + 1,) int64
    index : (T,) int64
        Proposal k's points are ``index[offsets[k]:offsets[k + 1]]`` (solver order): its support
        where the weight W is at least the trace's `min_weight` (the whole crop initially).
    weight : (T,) float32
        W on those points.
    stationarity : (K,) float32 or None
        Stationarity score (after an E-step).
    """

    key: str
    title: str
    episode: int
    step: int | None
    prior_index: np.ndarray
    ids: np.ndarray
    centres: np.ndarray
    offsets: np.ndarray
    index: np.ndarray
    weight: np.ndarray
    stationarity: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.ids)

    def owner(self, n_points: int) -> np.ndarray:
        """The proposal each point is drawn in: the one with the largest W there, ties to the first row.

        Parameters
        ----------
        n_points : int
            Points of the scene (``len(EMTrace.points)``).

        Returns
        -------
        (n_points,) int64
            Row of the owning proposal, −1 where no proposal holds the point.
        """
        out = np.full(n_points, -1, np.int64)
        if not len(self.index):
            return out
        row = np.repeat(np.arange(len(self), dtype=np.int64), np.diff(self.offsets))
        order = np.lexsort((row, -self.weight.astype(np.float64), self.index))
        first = np.ones(len(order), bool)
        first[1:] = self.index[order][1:] != self.index[order][:-1]
        out[self.index[order][first]] = row[order][first]
        return out


@dataclass
class EMTrace:
    """What `trace_segment` recorded.

    Attributes
    ----------
    points : (N, 3) float32
        The scene points in the solver's order (finite rows, sorted), which the stages index.
    stages : list of EMStage
        In the order the solver reached them.
    min_weight : float
    """

    points: np.ndarray | None = None
    stages: list = field(default_factory=list)
    min_weight: float = 0.5

    @property
    def keys(self) -> list:
        """``(episode, key)`` of every stage, in order."""
        return [(s.episode, s.key) for s in self.stages]

    def stage(self, key: str, episode: int = 0) -> EMStage:
        """The recorded stage `key` of `episode`.

        Parameters
        ----------
        key : str
            See `EMStage.key`.
        episode : int

        Returns
        -------
        EMStage

        Raises
        ------
        KeyError
            If it was not recorded; the message lists the keys that were.
        """
        for s in self.stages:
            if s.key == key and s.episode == episode:
                return s
        have = ", ".join(sorted({s.key for s in self.stages if s.episode == episode})) or "none"
        raise KeyError(f"no stage {key!r} in episode {episode} of this trace (recorded: {have})")


def _merge(pools, points, min_weight, key, title, episode, step):
    """One EMStage from the pools of several priors (copies; the pools are not touched)."""
    prior_index, ids, centres, stationarity, counts, index, weight = [], [], [], [], [], [], []
    for pool in pools:
        k = len(pool)
        if k == 0:
            continue
        sup = pool.support
        w = np.asarray(pool.weight, np.float32)
        keep = w >= min_weight
        row = np.repeat(np.arange(k), np.diff(sup.offsets))
        counts.append(np.bincount(row[keep], minlength=k))
        index.append(np.asarray(sup.index)[keep])
        weight.append(w[keep])
        prior_index.append(np.full(k, pool.prior_index, np.int64))
        ids.append(np.asarray(pool.ids, np.int64))
        if pool.latent is not None:
            centres.append(np.asarray(pool.latent.center, np.float64).reshape(k, 3))
        else:
            sums = np.zeros((k, 3))
            np.add.at(sums, row, points[sup.index])
            centres.append(sums / np.maximum(np.diff(sup.offsets), 1)[:, None])
        stationarity.append(np.full(k, np.nan, np.float32) if pool.stationarity is None else np.asarray(pool.stationarity, np.float32))
    if not ids:
        return EMStage(key, title, episode, step, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)),
                       np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.float32))
    counts = np.concatenate(counts)
    offsets = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    return EMStage(key, title, episode, step, np.concatenate(prior_index), np.concatenate(ids),
                   np.concatenate(centres), offsets, np.concatenate(index).astype(np.int64),
                   np.concatenate(weight), np.concatenate(stationarity))


class _Recorder:
    """Builds an EMTrace from `efem_np.segment`'s read-only callback events.

    In phase 1 the solver announces ``estep`` once per prior, in prior order, with the whole
    pool list. Against the previous event's list, the pool of the prior that has just run is new,
    and so is the pool of the prior before it, which its removal has since replaced: the
    E-step's output is the new pool of the highest index. In phase 2 one event follows the
    joint E-step of all priors, and every non-empty pool is new.
    """

    def __init__(self, trace: EMTrace, keep_steps):
        self.trace = trace
        self.keep_steps = set(keep_steps)
        self.episode = -1
        self.rejections = 0              # rejection stages seen this episode: the first ends phase 1
        self.previous = []               # the pool list of the previous event
        self.latest = {}                 # prior index -> (step, pool after its latest E-step)
        self.removed = []                # the pools after the latest removal

    def _put(self, pools, key, title, step):
        stage = _merge(pools, self.trace.points, self.trace.min_weight, key, title, self.episode, step)
        stages = self.trace.stages
        if stages and stages[-1].key == key and stages[-1].episode == self.episode:
            stages[-1] = stage   # phase 1 announces its E-steps prior by prior: keep the fullest
        else:
            stages.append(stage)

    def __call__(self, event, *, scene, episode, step, pools=None, accepted=None):
        if event == "checks":            # the same pools again, before the failures are dropped
            return
        if event == "init":
            if self.trace.points is None:
                self.trace.points = np.array(scene.points, np.float32, copy=True)
            self.episode, self.rejections, self.latest, self.removed = episode, 0, {}, list(pools)
            self._put(pools, "initial", "initial crops", None)
        elif event == "estep":
            changed = [p for i, p in enumerate(pools)
                       if len(p) and (i >= len(self.previous) or p is not self.previous[i])]
            if self.rejections == 0:
                changed = changed[-1:]
            for p in changed:
                self.latest[p.prior_index] = (step, p)
            if step in self.keep_steps:
                self._put([p for s, p in self.latest.values() if s == step], f"step{step}",
                          f"step {step + 1}: after the E-step", step)
        elif event == "removal":
            self.removed = list(pools)
        elif event == "reject":
            phase1 = self.rejections == 0
            self.rejections += 1
            last = max((s for s, _ in self.latest.values()), default=None)
            shown = None if last is None else last + 1
            self._put([p for s, p in self.latest.values() if s == last],
                      "converged" if phase1 else "joint converged",
                      f"converged (step {shown})" if phase1 else f"joint phase converged (step {shown})", last)
            self._put(self.removed, "deduplicated" if phase1 else "joint",
                      "after removal (small, duplicates)" if phase1 else "after joint removal", last)
            self._put(pools, "rejected" if phase1 else "joint rejected",
                      "after rejection" if phase1 else "after the final rejection", last)
        if pools is not None:
            self.previous = list(pools)


def trace_segment(points, normals=None, *, keep_steps=(0,), min_weight: float = 0.5, **segment_kwargs):
    """`efem_np.segment` that also records the proposals at the solver's stages.

    Parameters
    ----------
    points, normals
        As in `efem_np.segment`.
    keep_steps : sequence of int
        Global EM steps (0-based) whose E-step state is kept as stage ``step<S>`` besides the
        fixed stages (initial crops, converged, deduplicated, rejected, and the joint-phase ones).
        Each kept state costs memory in proportion to the proposals' support: an index and a
        weight per support entry.
    min_weight : float
        A proposal's points are those of its support with weight W at least this (0 < w ≤ 1).
    **segment_kwargs
        ``priors``, ``preset``, ``seed``, ``progress``, ``up_axis`` of `efem_np.segment`.

    Returns
    -------
    seg : Segmentation
        Identical to ``efem_np.segment(points, normals, **segment_kwargs)``.
    trace : EMTrace
    """
    from .._validate import check_scalar
    from ..segmentation import segment

    check_scalar(min_weight, "min_weight", low=0, high=1, low_inclusive=False)
    try:
        steps = [int(s) for s in keep_steps]
    except (TypeError, ValueError):
        raise TypeError(f"The parameter `keep_steps` must be a sequence of ints; got {keep_steps!r}") from None
    if any(s < 0 for s in steps):
        raise ValueError(f"The parameter `keep_steps` must hold steps >= 0; got {steps}")
    unknown = set(segment_kwargs) - {"priors", "preset", "seed", "progress", "up_axis"}
    if unknown:
        raise TypeError(f"trace_segment got unexpected keyword arguments {sorted(unknown)}; it takes those of "
                        f"efem_np.segment (priors, preset, seed, progress, up_axis)")
    trace = EMTrace(min_weight=float(min_weight))
    seg = segment(points, normals, callback=_Recorder(trace, steps), **segment_kwargs)
    return seg, trace
