"""Phase 2: the joint M-step over all proposals of all priors (docs/method.md §3.6, §6.1).

Every scene point draws ONE owner from the categorical with unnormalised probabilities
``[Ω_joint, S_1·W_1(p), …, S_K·W_K(p)]`` (0 = background), where S_k is the proposal's
stationarity score of the previous step. Each proposal then draws its N_O points with replacement
from its owned points, with probabilities proportional to its raw W. A proposal that owns no point
gets the single point maximising its W among the points nobody owns (the authors' rule); when all
of its support is owned by others, it gets its overall maximum instead (the authors' argmax over
an all-masked row would return point 0, a point that need not even be near the proposal).

The paper's joint weights are the expectation of this sampling; the E-step stays per proposal.
"""

from __future__ import annotations

import numpy as np

from .mstep import multinomial_rows
from .proposals import Pool, Ragged

__all__ = ["sample_joint"]


def sample_joint(pools: list[Pool], n_points: int, n_samples: list[int], omega: float,
                 rng: np.random.Generator) -> list[np.ndarray]:
    """Joint M-step sampling.

    Parameters
    ----------
    pools : list of Pool
        All priors' pools, each with ``support``, ``weight`` and ``stationarity`` from the latest step.
    n_points : int
        Scene size N.
    n_samples : list of int
        N_O of each pool's prior, in pool order.
    omega : float
        Background weight Ω_joint.
    rng : np.random.Generator

    Returns
    -------
    list of (K_p, N_O_p) int64 scene indices, one per pool.
    """
    sizes = [len(p) for p in pools]
    total_k = sum(sizes)
    if total_k == 0:
        return [np.zeros((0, n), np.int64) for n in n_samples]
    # All (point, proposal, S·W) triples, proposals numbered globally in pool order.
    first = np.cumsum([0] + sizes)
    points = np.concatenate([p.support.index for p in pools])
    owners = np.concatenate([p.support.owner() + first[i] for i, p in enumerate(pools)])
    weights = np.concatenate([np.asarray(p.weight, np.float64) for p in pools])
    # Proposals fresh from initialisation (phase 1 of zero steps) have no S1 yet: weight them by W alone.
    scores = np.concatenate([np.ones(len(p)) if p.stationarity is None else np.asarray(p.stationarity, np.float64)
                             for p in pools])
    value = scores[owners] * weights
    # One row per scene point: a background entry (owner −1, weight Ω) then its proposals.
    row_points = np.concatenate([np.arange(n_points, dtype=np.int64), points])
    row_owner = np.concatenate([np.full(n_points, -1, np.int64), owners])
    row_value = np.concatenate([np.full(n_points, float(omega)), value])
    by_point, order = Ragged.from_rows(row_points, row_owner, n_points)   # sorted by (point, owner)
    pick = multinomial_rows(by_point, row_value[order], 1, rng)[:, 0]
    label = by_point.index[pick]                                          # (N,) −1 = background

    out = []
    for i, pool in enumerate(pools):
        rows = pool.support
        own = rows.owner()
        w = np.asarray(pool.weight, np.float64)
        owned = label[rows.index] == own + first[i]
        kept = np.where(owned, w, 0.0)
        has = np.bincount(own, owned, minlength=len(pool)) > 0
        for k in np.flatnonzero(~has):
            seg = slice(rows.offsets[k], rows.offsets[k + 1])
            free = label[rows.index[seg]] < 0
            candidates = np.where(free, w[seg], -np.inf) if free.any() else w[seg]
            kept[rows.offsets[k] + int(np.argmax(candidates))] = 1.0
        pos = multinomial_rows(rows, kept, n_samples[i], rng)
        out.append(rows.index[pos])
    return out
