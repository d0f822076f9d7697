"""M-step: draw each proposal's N_O points and encode them (docs/method.md §3.5–3.6).

Phase 1 (isolated proposals): a Bernoulli keeps each point with probability W / (W + Ω), then N_O
indices are drawn **with replacement** with probabilities proportional to the raw W of the kept
points (not to W / (W + Ω)): the authors' code, where the paper's W already contains Ω.
Phase 2 draws the kept points by the joint categorical instead (`efem_np.solver.joint`) and then
uses the same multinomial.

All random numbers come from one `np.random.Generator`, in an order fixed by the pool alone.
"""

from __future__ import annotations

import numpy as np

from .proposals import Pool, Ragged

__all__ = ["NEGLIGIBLE_WEIGHT", "multinomial_rows", "sample_independent", "encode_pool"]

NEGLIGIBLE_WEIGHT = 1e-30
"""E-step weights below this are never kept by the phase-1 Bernoulli (see `sample_independent`)."""


def multinomial_rows(rows: Ragged, weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """`n` draws with replacement per row, with probabilities proportional to `weights`.

    Parameters
    ----------
    rows : Ragged
        Every row must be non-empty.
    weights : (T,) non-negative, aligned with ``rows.index``
        A row whose weights are all zero is drawn uniformly.
    n : int
    rng : np.random.Generator

    Returns
    -------
    (K, n) int64
        Entry positions into ``rows.index`` (not scene indices).
    """
    k = len(rows)
    counts = rows.counts
    if np.any(counts == 0):
        raise ValueError("every row must hold at least one point to draw from")
    owner = rows.owner()
    w = np.asarray(weights, dtype=np.float64)
    totals = np.bincount(owner, w, minlength=k)
    empty = ~(totals > 0)
    w = np.where(empty[owner], 1.0, w)
    totals = np.where(empty, counts.astype(np.float64), totals)
    # Rows are normalised before one global cumulative sum, so row k spans [k, k + 1) up to
    # rounding of order k·eps: draws stay exact even for rows whose weights are all ~1e-30.
    cum = np.cumsum(w / totals[owner])
    u = rng.random((k, n))
    target = np.arange(k, dtype=np.float64)[:, None] + u
    pos = np.searchsorted(cum, target.ravel(), side="right").reshape(k, n)
    return np.clip(pos, rows.offsets[:-1, None], rows.offsets[1:, None] - 1)


def sample_independent(pool: Pool, n_samples: int, omega: float, rng: np.random.Generator) -> np.ndarray:
    """Phase-1 M-step sampling: (K, n_samples) scene indices.

    A proposal whose W is zero everywhere on its support is treated as W = 1 there (the authors
    replace an all-zero row by ones). Ω only enters the Bernoulli.
    """
    rows = pool.support
    owner = rows.owner()
    w = np.asarray(pool.weight, dtype=np.float64)
    totals = np.bincount(owner, w, minlength=len(rows))
    w = np.where((totals > 0)[owner], w, 1.0)
    # Only points that can be kept draw a number: below NEGLIGIBLE_WEIGHT the Bernoulli's chance
    # is under 1e-26. The stream then does not depend on how many weightless points the
    # neighbourhoods hold (SolverConfig.neighbourhood_scale, gradient_band).
    live = w >= NEGLIGIBLE_WEIGHT
    u = np.ones(len(w))
    u[live] = rng.random(int(np.count_nonzero(live)))
    kept = w * (u < w / (w + omega))
    # If the Bernoulli keeps nothing of a row (torch would raise there; the removal of small
    # proposals makes it rare), draw from the row's W alone.
    kept_totals = np.bincount(owner, kept, minlength=len(rows))
    pos = multinomial_rows(rows, np.where((kept_totals > 0)[owner], kept, w), n_samples, rng)
    return rows.index[pos]


def encode_pool(prior, points: np.ndarray, samples: np.ndarray):
    """Θ of every proposal from its M-step points ``points[samples]`` (B, N_O, 3)."""
    if len(samples) == 0:
        return None
    return prior.encode(points[samples])
