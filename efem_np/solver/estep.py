"""E-step: network SDF and normal error on each proposal's neighbourhood, weights W, score S1.

For proposal k with latent Θ_k (docs/method.md §3.7):

- neighbourhood: the available scene points within ``error_radius`` of the centre t_k (a ball,
  or a vertical cylinder for ``init_crop='cylinder'``), found by one batched Open3D radius search;
  with ``neighbourhood_scale`` (not the authors'), within that many times the proposal's scale;
  a component seed of a wider object has ``seed_reach`` instead (`Pool.radius`, not the authors'),
  but beyond ``error_radius`` only the points of its own component (`Pool.region`);
- sdf = Ψ(p; Θ_k) (canonical units) and n_pred = ∇sdf/‖∇sdf‖, evaluated for all proposals in one
  packed decoder call (queries of every proposal share the large matmuls);
- deg = angle between the scene normal and n_pred, in degrees (opposite normals give 180°);
- W = exp(−(e_sdf + e_nrm)) with e_sdf = k_sdf·|sdf| if |sdf| ≤ th_sdf else 100 and
  e_nrm = k_nrm·deg if deg ≤ th_nrm else 100; W = 0 outside the neighbourhood and where the
  network gives NaN. The k and th follow truncated-linear schedules over the global step index:
  ``v(step) = v_start + clip(step / end_step, 0, 1)·(v_end − v_start)``;
- inliers: neighbourhood points within both thresholds;
- with ``gradient_band`` (not the authors'), the gradient only where |sdf| is small enough for
  the angle to matter (`gradient_band`): W = 0 elsewhere instead of at most e^-100;
- with ``screen_cell`` (not the authors'), the decoder first runs on one representative point per
  cube (canonical units) of each neighbourhood; a point whose representative's |sdf|, less a Lipschitz margin,
  is beyond every threshold the step reads takes that bound instead of its own SDF (W = 0, as
  outside the gradient band), and only the others are evaluated exactly (`screened_sdf_and_grad`);
- S1: the share of the M-step's N_O samples (duplicates counted) with |sdf| < stationary_sdf_th
  and deg < stationary_angle_th; a sample outside the new neighbourhood counts as a failure.

The paper writes W = e^{−E}/(e^{−E} + Ω); the authors' code uses e^{−E} here and applies Ω only in
the M-step's Bernoulli. This follows the code.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._kernels import group_cells
from .config import SolverConfig
from .proposals import Pool, Ragged, Scene

__all__ = ["schedule", "gradient_band", "screened_sdf_and_grad", "e_step", "stationary_score"]

OUT_OF_THRESHOLD = 100.0


def schedule(pair, step: int, end_step: int) -> float:
    """Truncated-linear schedule: ``pair[0]`` at step 0, ``pair[1]`` from `end_step` on."""
    c = 1.0 if end_step <= 0 else min(max(step, 0), end_step) / end_step
    return float(pair[0] + c * (pair[1] - pair[0]))


def normal_angle(obs: np.ndarray, grad: np.ndarray) -> np.ndarray:
    """Angle in degrees between unit scene normals and SDF gradients (NaN where ‖grad‖ = 0)."""
    grad = np.asarray(grad, dtype=np.float64)
    norm = np.sqrt(np.einsum("ij,ij->i", grad, grad))
    with np.errstate(invalid="ignore", divide="ignore"):
        inner = np.einsum("ij,ij->i", obs, grad) / norm
    return np.degrees(np.arccos(np.clip(inner, -1.0, 1.0)))


def weights_from_errors(sdf, deg, cfg: SolverConfig, step: int):
    """(W, inlier) from the network SDF and normal angle at global `step`."""
    end = cfg.schedule_end_step
    k_sdf, th_sdf = schedule(cfg.sdf_k, step, end), schedule(cfg.sdf_th, step, end)
    k_nrm, th_nrm = schedule(cfg.normal_k, step, end), schedule(cfg.normal_th, step, end)
    a = np.abs(np.asarray(sdf, dtype=np.float64))
    deg = np.asarray(deg, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        sdf_ok = a <= th_sdf
        nrm_ok = deg <= th_nrm
    exponent = np.where(sdf_ok, k_sdf * a, OUT_OF_THRESHOLD) + np.where(nrm_ok, k_nrm * deg, OUT_OF_THRESHOLD)
    w = np.exp(-exponent)
    # A NaN SDF or angle (a zero gradient) fails its threshold test, which alone would leave
    # W = e^-100; it is set to exactly 0 so that it can never be drawn.
    w[~(np.isfinite(w) & np.isfinite(a) & np.isfinite(deg))] = 0.0
    return w, sdf_ok & nrm_ok


def stationary_score(pool: Pool, samples: np.ndarray, cfg: SolverConfig) -> np.ndarray:
    """S1 of every proposal: share of its M-step samples that the new latent explains."""
    k, n = samples.shape
    pos = pool.support.lookup(np.repeat(np.arange(k), n), samples.ravel())
    found = pos >= 0
    ok = np.zeros(k * n, dtype=bool)
    p = pos[found]
    with np.errstate(invalid="ignore"):
        ok[found] = (np.abs(pool.sdf[p]) < cfg.stationary_sdf_th) & (pool.deg[p] < cfg.stationary_angle_th)
    return ok.reshape(k, n).mean(axis=1)


def gradient_band(cfg: SolverConfig, step: int, last_step: int | None) -> float:
    """The largest |sdf| at which `step` reads a normal angle (``SolverConfig.gradient_band``)."""
    band = max(schedule(cfg.sdf_th, step, cfg.schedule_end_step), cfg.stationary_sdf_th)
    if last_step is None or step >= last_step:
        band = max(band, cfg.output_sdf_th)
    return band


def _groups(columns: np.ndarray):
    """(first row of each distinct row of an (T, D) int64 array, group of every row)."""
    low = columns.min(axis=0)
    span = columns.max(axis=0) - low + 1
    if np.sum(np.log2(span.astype(np.float64))) < 62:
        key = np.zeros(len(columns), dtype=np.int64)
        for d in range(columns.shape[1]):
            key = key * span[d] + (columns[:, d] - low[d])
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    else:   # no single int64 key holds them: compare the rows themselves
        _, first, inverse = np.unique(columns, axis=0, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


def _cube_groups(owner: np.ndarray, ijk: np.ndarray):
    """`_groups` of ``[owner, ijk]`` for owners in order, by the linear-time kernel where it applies."""
    span = ijk.max(axis=0, initial=0) - ijk.min(axis=0, initial=0) + 1
    if len(owner) and np.all(owner[1:] >= owner[:-1]) and np.sum(np.log2(span.astype(np.float64))) < 62:
        return group_cells(owner, np.ascontiguousarray(ijk))
    return _groups(np.column_stack([owner, ijk]))


def screened_sdf_and_grad(decoder, latent, x, nbr, cell: float, lipschitz: float, limit: float,
                          band: float | None, owner: np.ndarray | None = None):
    """SDF and gradient of a packed neighbourhood, exact wherever |sdf| may be ≤ `limit`.

    Each proposal's queries are grouped by the cube of side `cell` (canonical units, in the
    proposal's frame) that holds them, and the first query of each cube is its representative. A
    query whose representative has |sdf| − `lipschitz` · distance (canonical) above `limit` is not
    evaluated: if the SDF changes by at most `lipschitz` per canonical unit, its |sdf| is at least
    that bound, which it takes, with the representative's sign, and its gradient is NaN. Every
    other query is evaluated exactly (gradient within `band`, as `Decoder.sdf_and_grad`). The
    grouping only decides how much is saved: the bound uses each query's own distance. `owner`
    is ``nbr.owner()``, where the caller has it already.

    Returns
    -------
    sdf : (T,) float32
    grad : (T, 3) float32
    evaluated : int
        Decoder rows run (representatives and exact queries).
    seen : float
        The largest |sdf(x) − sdf(rep)| per canonical unit of distance over the exactly evaluated
        queries other than representatives (0 if none): evidence for or against `lipschitz`.
    """
    owner = nbr.owner() if owner is None else owner
    inv_scale = 1.0 / np.asarray(latent.scale, dtype=np.float32)
    q = (x - np.asarray(latent.center, dtype=np.float32)[owner]) * inv_scale[owner, None]
    ijk = np.floor(q / np.float32(cell)).astype(np.int64)
    del q
    first, inverse = _cube_groups(owner, ijk)
    rep_sdf = np.asarray(decoder.sdf(latent, x[first], Ragged.offsets_for(owner[first], len(nbr))),
                         dtype=np.float32)[inverse]
    # Float32 distances: the scene's points are float32, and the margin needs no more.
    gap = x - x[first[inverse]]
    del inverse
    dist = np.sqrt(np.einsum("ij,ij->i", gap, gap)) * inv_scale[owner]
    del gap
    # The bound is compared with `limit` in float32, the dtype it is kept in, so a screened value
    # can never read as within a threshold later.
    bound = np.abs(rep_sdf) - np.float32(lipschitz) * dist
    exact = ~(bound > limit)   # NaN representatives are evaluated again, exactly
    sdf = np.copysign(bound, rep_sdf)
    del bound
    grad = np.full((len(x), 3), np.nan, dtype=np.float32)
    rows = np.flatnonzero(exact)
    seen = 0.0
    if len(rows):
        sdf[rows], grad[rows] = decoder.sdf_and_grad(latent, x[rows], Ragged.offsets_for(owner[rows], len(nbr)),
                                                     band=band)
        apart = rows[dist[rows] > 0]
        if len(apart):
            with np.errstate(invalid="ignore"):
                change = np.abs(sdf[apart].astype(np.float64) - rep_sdf[apart]) / dist[apart]
            seen = float(np.nanmax(change, initial=0.0))
    return sdf, grad, len(first) + len(rows), seen


def _own_region_beyond(scene: Scene, nbr, centers: np.ndarray, pool: Pool, cfg: SolverConfig):
    """`nbr` with each limited row (`Pool.region` >= 0) keeping, beyond ``error_radius`` of its
    centre, only the points of its region: a wide seed sees its own component in full, and of the
    rest no more than any proposal sees, so in a pile it cannot take in the neighbours."""
    owner = nbr.owner()
    region = pool.region[owner]
    limited = region >= 0
    if not limited.any():
        return nbr
    cylinder = cfg.init_crop == "cylinder"
    pts = scene.points[nbr.index[limited]].astype(np.float64)
    ctr = centers[owner[limited]].astype(np.float64)
    gap = (scene.flat(pts) - scene.flat(ctr)).astype(np.float64) if cylinder else pts - ctr
    near = np.einsum("ij,ij->i", gap, gap) < cfg.error_radius ** 2
    keep = np.ones(len(owner), bool)
    keep[limited] = near | (pool.region_labels[nbr.index[limited]] == region[limited])
    return Ragged(Ragged.offsets_for(owner[keep], len(nbr)), nbr.index[keep])   # a filter keeps the order


def e_step(scene: Scene, prior, pool: Pool, latent, samples: np.ndarray, cfg: SolverConfig, step: int,
           unavailable: np.ndarray | None = None, *, last_step: int | None = None,
           weightless: np.ndarray | None = None, stats: dict | None = None) -> Pool:
    """The pool after the E-step of global `step`, for the new `latent` and M-step `samples`.

    The returned pool's support is the new neighbourhood, with W, sdf, deg, inlier counts and S1.
    In the first ``cfg.coarse_steps`` steps the neighbourhood holds only the scene's fixed subset
    of share ``cfg.coarse_fraction``, and the inlier counts are scaled to the whole scene; never in
    `last_step`, the solve's final step, whose neighbourhoods make the output masks. Scene points
    marked in `weightless` (N,) stay in the neighbourhood with their SDF, but take W = 0 and are
    nobody's inliers (``SolverConfig.plane_weight``). A `stats` dict receives this step's work:
    ``queries`` (neighbourhood points the decoder evaluated), ``in_band`` (of them, those within
    `gradient_band`, the only ones whose normal angle matters), ``gradients`` (those whose SDF
    gradient was computed) and ``weighted`` (those within both thresholds, the only ones with a
    weight above e^-100).
    """
    coarse = step < cfg.coarse_steps and cfg.coarse_fraction < 1.0 and (last_step is None or step < last_step)
    exclude = unavailable
    if coarse:
        outside = scene.outside_subset(cfg.coarse_fraction)
        exclude = outside if unavailable is None else (outside | unavailable)
    search, radii = cfg.error_radius, None
    if pool.radius is not None and np.any(pool.radius > cfg.error_radius):   # seeds with a wider reach
        radii = np.maximum(cfg.error_radius, pool.radius)
        search = float(radii.max())
    if cfg.neighbourhood_scale > 0:
        radii = np.minimum(search if radii is None else radii,
                           cfg.neighbourhood_scale * np.asarray(latent.scale, np.float64))
    nbr = scene.radius_search(np.asarray(latent.center), search,
                              cylinder=cfg.init_crop == "cylinder", exclude=exclude, radii=radii)
    if search > cfg.error_radius and pool.region is not None and pool.region_labels is not None:
        nbr = _own_region_beyond(scene, nbr, np.asarray(latent.center), pool, cfg)
    x = scene.points[nbr.index]
    limit = gradient_band(cfg, step, last_step)
    band = limit if cfg.gradient_band else None
    owner = nbr.owner()
    evaluated, seen = len(x), 0.0
    if len(x) and cfg.screen_cell > 0:
        # Every threshold any later stage reads on this step's SDF: a point beyond all of them may
        # be screened out, and its exact value would change nothing.
        reads = max(limit, cfg.dedup_sdf_th, cfg.joint_dedup_sdf_th)
        sdf, grad, evaluated, seen = screened_sdf_and_grad(prior.decoder, latent, x, nbr, cfg.screen_cell,
                                                           cfg.screen_lipschitz, reads, band, owner=owner)
    elif len(x):
        sdf, grad = prior.decoder.sdf_and_grad(latent, x, nbr.offsets, band=band)
    else:
        sdf, grad = np.zeros(0, np.float32), np.zeros((0, 3), np.float32)
    deg = normal_angle(scene.normals[nbr.index], grad).astype(np.float32)
    w, inlier = weights_from_errors(sdf, deg, cfg, step)
    if weightless is not None:
        off = weightless[nbr.index]
        w[off], inlier[off] = 0.0, False
    if stats is not None:
        need = int(np.count_nonzero(np.abs(sdf) <= limit))
        stats.update(queries=len(x), in_band=need, gradients=len(x) if band is None else need,
                     weighted=int(inlier.sum()), evaluated=evaluated, lipschitz_seen=seen)
    inliers = np.bincount(owner, inlier, minlength=len(pool))
    if coarse:
        inliers = np.rint(inliers / cfg.coarse_fraction)
    out = dataclasses.replace(pool, support=nbr, weight=w, latent=latent, samples=samples,
                              sdf=np.asarray(sdf, np.float32), deg=deg, inliers=inliers.astype(np.int64))
    out.stationarity = stationary_score(out, samples, cfg)
    return out
