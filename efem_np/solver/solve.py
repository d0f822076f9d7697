"""The top-level EFEM loop (docs/method.md §3.3).

For each episode:

1. initialise proposals on the available points (per prior, when more than
   ``min_proposal_size`` points are available);
2. **phase 1**, ``phase1_steps`` steps per prior independently: M-step (Bernoulli + multinomial,
   encoder), E-step (neighbourhood SDF and normals → W, S1), removal of small proposals and of
   duplicates within the prior;
3. rejection (mesh, pose, coverage, scale and orientation checks) if phase 1 ran;
4. **phase 2**, ``phase2_steps`` joint steps: one categorical over all priors' proposals per point,
   then per-proposal encoder and E-step, removal of small proposals, and duplicate + inclusion
   removal across all priors;
5. rejection again if phase 2 ran (it recomputes meshes, poses and coverage at the final state);
   the last rejection of an episode also checks each mask's share on the support planes
   (``support_share_th``) and on one plane of its own (``planar_share_th``);
6. every surviving proposal is an instance: output mask |sdf| < ``output_sdf_th`` (and normal
   angle < ``output_normal_th``) on its neighbourhood, confidence C = S1 · min(S2, δ_C) / δ_C;
7. an instance whose reconstructed surface mostly lies on a more confident one's is one object
   fitted twice: it is dropped and its mask joins the other's (`efem_np.solver.removal`);
8. with ``mask_completion``, each mask grows over the points attached to it near its
   reconstruction, and with ``adopt_component_share`` it takes the whole of a connected
   component it mostly holds alone (`efem_np.solver.support`), and with ``mask_support_pieces``
   it sheds the large pieces of the support planes; with ``planar_share_th``, an instance whose
   mask then lies mostly on one plane is dropped (`drop_planar_masks`);
9. the instances are accepted: their points become unavailable to later episodes.

With ``component_seeds``, step 1 also starts one proposal on each connected component off the
support planes that may be one object (`efem_np.solver.support`). With ``latent_memory``, a
proposal goes back to the latent of its step with the most inliers when it shrinks below a share
of them (`_LatentMemory`).

The step index used by the schedules is global (phase 2 continues the count of phase 1). Phase
lengths, Ω_joint and the joint removal thresholds come from the first prior's config; everything
else from each prior's own config. The whole solve is a pure function of its inputs and the
generator's state: every random number is drawn in Python, in an order fixed by the data.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .._validate import as_rng
from .config import SolverConfig
from .estep import e_step
from .joint import sample_joint
from .mstep import encode_pool, sample_independent
from .proposals import Pool, Scene, init_pool
from .reject import output_band, prepare_codebook, reject_pool
from .removal import duplicate_keep, inclusion_keep, mask_matrix, remove_small, surface_overlap_keep
from .support import (adopt_components, complete_masks, component_crops, drop_planar_masks, scene_support,
                      shed_support)

__all__ = ["SolverResult", "solve"]

log = logging.getLogger(__name__)


@dataclass
class SolverResult:
    """Accepted instances of one solve, in acceptance order (not sorted).

    Attributes
    ----------
    masks : list of (M_k,) int64
        Scene indices of each instance's output mask.
    scores, stationarity, coverage : (K,) float64
        Confidence C, stationarity S1 and coverage S2.
    prior_index : (K,) int64
    rotations : (K, 3, 3), translations : (K, 3), scales : (K,), bbox_extents : (K, 3)
        Canonical → world similarity of each instance and its box (see `efem_np.solver.reject`).
    meshes : list of trimesh.Trimesh
        World-frame reconstructions.
    matched_shapes : list of str
        Name of the codebook (training) shape that posed each instance, "" if none; a prior of
        several categories names its shapes ``<category>-<seed>``, which classifies the instance.
    latents : list of Latent
    timings : dict of str → seconds
        Time per stage.
    active_counts : list of (global step, [active proposals per prior])
    step_profile : list of dict
        One per E-step of one prior: ``episode``, ``step`` (global), ``prior`` (index),
        ``proposals`` (entering it), the decoder's work (``queries``, ``in_band``, ``gradients``,
        ``weighted``, ``evaluated``, ``lipschitz_seen``; see `efem_np.solver.estep.e_step`) and
        ``encode_s``, ``estep_s`` (seconds); with ``mstep_guard``, ``guard_checked`` (proposals
        whose new latent lost) and ``guard_kept`` (of them, those that kept their previous one),
        the second evaluations counted in the decoder's work; with ``latent_memory``,
        ``memory_kept`` (proposals sent back to their best latent of the phase).
    """

    masks: list = field(default_factory=list)
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0))
    stationarity: np.ndarray = field(default_factory=lambda: np.zeros(0))
    coverage: np.ndarray = field(default_factory=lambda: np.zeros(0))
    prior_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    rotations: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    translations: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    scales: np.ndarray = field(default_factory=lambda: np.zeros(0))
    bbox_extents: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    meshes: list = field(default_factory=list)
    matched_shapes: list = field(default_factory=list)
    latents: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    active_counts: list = field(default_factory=list)
    step_profile: list = field(default_factory=list)


class _Timer:
    def __init__(self):
        self.seconds = {}

    @contextlib.contextmanager
    def __call__(self, name):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start


def _off_planes(points, cfg: SolverConfig):
    """The points that may anchor initial proposals under `cfg` (None: all of them)."""
    if cfg.anchor_planes == 0:
        return None
    from ..geometry import find_planes

    return ~find_planes(points, max_planes=cfg.anchor_planes, distance=cfg.anchor_plane_distance,
                        min_fraction=cfg.anchor_plane_fraction)


def _codebook(prior) -> dict:
    from .codebook import load_codebook

    cb = load_codebook(prior.weights)
    if cb is None or "z_so3_proj" not in cb or "pcl" not in cb:
        raise ValueError(f"prior {prior.name!r} has no pose-retrieval codebook in its weight file "
                         f"({prior.weights.path}); rebuild it with efem_np.train.codebook.build_codebook")
    return prepare_codebook(cb)


def _estimate(scene, prior, pool, samples, cfg, step, unavailable, timer, last_step, weightless=None,
              profile=None, episode=0, memory=None) -> Pool:
    """Encoder and E-step of one prior's pool; appends this step's work to `profile` (a list)."""
    stats = dict(episode=episode, step=step, prior=pool.prior_index, proposals=len(pool), queries=0, in_band=0,
                 gradients=0, weighted=0, evaluated=0, lipschitz_seen=0.0, encode_s=0.0, estep_s=0.0)
    start = time.perf_counter()
    with timer("encode"):
        latent = encode_pool(prior, scene.points, samples)
    stats["encode_s"] = time.perf_counter() - start
    if profile is not None:
        profile.append(stats)
    # M-step samples that are one point drawn N_O times (a proposal that owns no point in the
    # joint step gets only its best free one) encode to scale 0: no shape can be fitted to them,
    # and the decoder would divide by that scale. Such a proposal ends here.
    fit = np.isfinite(latent.scale) & (latent.scale > 0)
    if not fit.all():
        pool, samples, latent = pool.take(fit), samples[fit], latent[fit]
        if not len(pool):
            return dataclasses.replace(pool, latent=None, inliers=np.zeros(0, np.int64), stationarity=np.zeros(0))
    start = time.perf_counter()
    with timer("estep"):
        out = e_step(scene, prior, pool, latent, samples, cfg, step, unavailable, last_step=last_step,
                     weightless=weightless, stats=stats)
        # Phase 2 only: phase 1 narrows hundreds of proposals down, and holding those that lose
        # there kept too many alive (README); a candidate that passed the first checks and dies
        # in phase 2 is an object lost. Never at the last step: its E-step makes the output
        # masks, so a latent held there is never tested again, and in a pile a latent that
        # fewer points agree with can still be the better mask (neighbours' points count as
        # inliers too).
        if (cfg.mstep_guard > 0 and cfg.phase1_steps <= step < last_step and pool.latent is not None
                and pool.inliers is not None):
            out = _guard_mstep(scene, prior, pool, out, cfg, step, unavailable, last_step, weightless, stats)
        # Inlier counts of two steps compare only once the E-step's thresholds have stopped moving
        # (and the E-step sees every point): before that, the looser early bands favour a latent
        # too large for its object.
        if (memory is not None and cfg.latent_memory > 0 and step >= _memory_start(cfg) and len(out)
                and (cfg.latent_memory_last or step < last_step)):
            out = memory.hold(scene, prior, out, cfg, step, unavailable, last_step, weightless, stats)
    stats["estep_s"] = time.perf_counter() - start
    return out


def _memory_start(cfg) -> int:
    """The first step whose inliers `_LatentMemory` counts (``SolverConfig.latent_memory_start``)."""
    start = cfg.schedule_end_step if cfg.latent_memory_start < 0 else cfg.latent_memory_start
    return max(start, cfg.coarse_steps)


class _LatentMemory:
    """``SolverConfig.latent_memory``: every proposal's best latent of the current phase.

    Only steps from ``latent_memory_start`` (default ``schedule_end_step``, and past
    ``coarse_steps``) on count, and the last step only with ``latent_memory_last``. A proposal
    seen for the first time in a phase only records its state; later, one whose inliers fell
    under ``latent_memory`` times its best count is evaluated again on its best latent and keeps
    whichever explains more. `forget` starts a new phase: a rejection stage has checked the
    current latents, and a phase-2 proposal goes back no further than what passed.
    """

    def __init__(self):
        self.best: dict = {}          # proposal id -> (inliers, Latent of one row)

    def forget(self) -> None:
        self.best = {}

    def hold(self, scene, prior, pool: Pool, cfg, step, unavailable, last_step, weightless, stats) -> Pool:
        from ..nn.encoder import Latent

        ids = [int(i) for i in pool.ids]
        lost = np.array([k for k, i in enumerate(ids) if i in self.best
                         and pool.inliers[k] < cfg.latent_memory * self.best[i][0]], np.int64)
        if len(lost):
            best = Latent.concatenate([self.best[ids[k]][1] for k in lost])
            pool, back = _retry_rows(scene, prior, pool, lost, best, cfg, step, unavailable, last_step, weightless,
                                     stats)
            stats["memory_kept"] = stats.get("memory_kept", 0) + len(back)
        for k, i in enumerate(ids):
            if i not in self.best or pool.inliers[k] > self.best[i][0]:
                self.best[i] = (int(pool.inliers[k]), pool.latent[[k]])   # a list index copies the row
        return pool


def _retry_rows(scene, prior, pool: Pool, rows, latents, cfg, step, unavailable, last_step, weightless, stats):
    """(`pool` with each proposal of `rows` evaluated again on its row of `latents` at this step and
    kept so where it gains inliers, the rows kept so); the second E-step's work joins `stats`."""
    retry_stats = {}
    retry = e_step(scene, prior, pool.take(rows), latents, pool.samples[rows], cfg, step, unavailable,
                   last_step=last_step, weightless=weightless, stats=retry_stats)
    for key in ("queries", "in_band", "gradients", "weighted", "evaluated"):
        stats[key] += retry_stats.get(key, 0)
    stats["lipschitz_seen"] = max(stats["lipschitz_seen"], retry_stats.get("lipschitz_seen", 0.0))
    better = retry.inliers > pool.inliers[rows]
    back = rows[better]
    if len(back):
        rest = np.setdiff1d(np.arange(len(pool)), back)
        merged = Pool.concatenate(pool.take(rest), retry.take(np.flatnonzero(better)))
        pool = merged.take(np.argsort(np.concatenate([rest, back]), kind="stable"))
    return pool, back


def _guard_mstep(scene, prior, before: Pool, after: Pool, cfg, step, unavailable, last_step, weightless,
                 stats) -> Pool:
    """`after`, with the proposals whose new latent lost its object (``SolverConfig.mstep_guard``)
    back on their previous latent where that explains more of the scene; ``extra["held"]`` marks
    them, and a proposal held at the step before is not held again.

    The test is the inlier count (scene points within both weight thresholds), the E-step's own
    measure of how much of the scene a latent explains. S1 would favour the previous latent: the
    samples it is taken on were drawn where that latent's weights are high.
    """
    lost = after.inliers < cfg.mstep_guard * np.asarray(before.inliers)
    if "held" in before.extra:
        # once only: a latent the encoder cannot reproduce from its own points step after step is
        # no fit, and holding it longer would keep it alive where EM lets it die
        lost &= ~np.asarray(before.extra["held"], bool)
    lost = np.flatnonzero(lost)
    stats["guard_checked"] = stats.get("guard_checked", 0) + len(lost)
    held = np.zeros(len(after), bool)
    if not len(lost):
        return dataclasses.replace(after, extra={**after.extra, "held": held})
    after, back = _retry_rows(scene, prior, after, lost, before.latent[lost], cfg, step, unavailable, last_step,
                              weightless, stats)
    stats["guard_kept"] = stats.get("guard_kept", 0) + len(back)
    held[back] = True
    return dataclasses.replace(after, extra={**after.extra, "held": held})


def solve(points, normals, priors, configs, *, up=(0.0, 0.0, 1.0), seed=0, progress: bool = False,
          callback=None) -> SolverResult:
    """Run EFEM on one scene.

    Parameters
    ----------
    points : (N, 3) float32
    normals : (N, 3) float32, unit length, consistently oriented (outward)
    priors : list of ShapePrior
        Each with a codebook in its weight file.
    configs : list of SolverConfig
        One per prior.
    up : (3,)
        The scene's up direction (cylinder crops, orientation check).
    seed : int, np.random.Generator or None
        The randomness of proposals and samples (a Generator is used as is, its state shared).
    progress : bool
        A tqdm bar on stderr over the EM steps.
    callback : callable, optional
        Watches the solve (e.g. to draw the proposals at chosen steps): called as
        ``callback(event, scene=..., episode=..., step=..., pools=...)`` with `event` one of
        ``"init"`` (the initial proposals), ``"estep"`` (after an E-step, before removal: per
        prior in phase 1, once for all in phase 2), ``"removal"`` (after a step's removals),
        ``"checks"`` (a rejection stage's pools before it drops the failures: ``extra["failed"]``
        says which check each proposal failed), ``"reject"`` (after a rejection stage) and
        ``"accept"`` (``accepted``: the episode's instances as dicts, with the proposal ``id`` each
        came from and, where others' masks joined it as second fits of its surface, their ids in
        ``merged``, instead of `pools`). `pools` is a list with one `Pool` per prior, in scene
        indices (this solve's point order). The callback must only read: it sees the solver's live state, and a random draw or
        a change would alter the result.

    Returns
    -------
    SolverResult
    """
    from tqdm import tqdm

    if len(priors) != len(configs) or not priors:
        raise ValueError("solve needs one SolverConfig per prior and at least one prior")
    rng = as_rng(seed)
    timer = _Timer()
    scene = Scene(points, normals, up)
    n = len(scene)
    codebooks = [_codebook(p) for p in priors]
    joint: SolverConfig = configs[0]
    p1, p2 = joint.phase1_steps, joint.phase2_steps
    last_step = p1 + p2 - 1   # its E-step makes the output masks, so it always sees every point

    def notify(event, **info):
        if callback is not None:
            callback(event, scene=scene, **info)

    result = SolverResult()
    accepted = []
    assigned = np.zeros(n, dtype=bool)
    next_id = 0
    bar = tqdm(total=joint.episodes * (p1 + p2), desc="EFEM", unit="step", disable=not progress, leave=False)
    planes: dict = {}  # priors with the same plane settings share one search
    anchors_from = []
    for c in configs:
        key = (c.anchor_planes, c.anchor_plane_distance, c.anchor_plane_fraction)
        if key not in planes:
            planes[key] = _off_planes(scene.points, c)
        anchors_from.append(planes[key])
    support = None   # one per scene: the first prior that uses it sets the plane and link settings
    uses_support = [c.component_seeds or c.mask_completion > 0 or c.adopt_component_share < 1
                    or not c.plane_weight or c.support_share_th < 1 or c.mask_support_pieces for c in configs]
    if any(uses_support):
        with timer("support"):
            support = scene_support(scene, configs[uses_support.index(True)])
    weightless = [None if c.plane_weight else support.on_plane for c in configs]
    memory = _LatentMemory() if any(c.latent_memory > 0 for c in configs) else None
    try:
        for episode in range(joint.episodes):
            unavailable = assigned.copy()
            available = ~unavailable
            pools = []
            with timer("init"):
                for i, cfg in enumerate(configs):
                    enough = available.sum() > cfg.min_proposal_size
                    count = cfg.init_count_for(episode) if enough else 0
                    crops, radii = (component_crops(scene, support, available, cfg) if enough and cfg.component_seeds
                                    else ([], []))
                    pools.append(init_pool(scene, available, count, cfg.init_radius, cfg.init_crop, rng, i, next_id,
                                           anchors_from=anchors_from[i], crops=crops, crop_radii=radii,
                                           region_labels=None if support is None else support.component))
                    next_id += len(pools[-1])
            log.debug("episode %d: %s initial proposals", episode, [len(p) for p in pools])
            notify("init", episode=episode, step=None, pools=list(pools))

            ran1 = False
            for step in range(p1):
                if not any(len(p) for p in pools):
                    break
                ran1 = True
                for i, (prior, cfg) in enumerate(zip(priors, configs)):
                    if not len(pools[i]):
                        continue
                    with timer("mstep"):
                        samples = sample_independent(pools[i], prior.n_points, cfg.background_omega, rng)
                    pool = _estimate(scene, prior, pools[i], samples, cfg, step, unavailable, timer, last_step,
                                     weightless[i], result.step_profile, episode, memory)
                    pools[i] = pool
                    notify("estep", episode=episode, step=step, pools=list(pools))
                    with timer("removal"):
                        pool = pool.take(remove_small(pool, cfg.min_proposal_size))
                        if len(pool) > 1:
                            masks = mask_matrix([pool], cfg.dedup_sdf_th, n)
                            pool = pool.take(duplicate_keep(masks, pool.stationarity, cfg.dedup_iou))
                    pools[i] = pool
                notify("removal", episode=episode, step=step, pools=list(pools))
                result.active_counts.append((step, [len(p) for p in pools]))
                bar.update(1)
                bar.set_postfix(active=sum(len(p) for p in pools))
            if ran1:
                with timer("reject"):
                    checked = _check(scene, priors, codebooks, pools, configs, rng, support, final=p2 == 0)
                if memory is not None:
                    memory.forget()
                notify("checks", episode=episode, step=p1 - 1, pools=list(checked))
                pools = _drop_failed(checked)
                notify("reject", episode=episode, step=p1 - 1, pools=list(pools))

            ran2 = False
            for step in range(p1, p1 + p2):
                if not any(len(p) for p in pools):
                    break
                ran2 = True
                with timer("mstep"):
                    samples = sample_joint(pools, n, [priors[p.prior_index].n_points for p in pools],
                                           joint.joint_omega, rng)
                for i, (prior, cfg) in enumerate(zip(priors, configs)):
                    if len(pools[i]):
                        pools[i] = _estimate(scene, prior, pools[i], samples[i], cfg, step, unavailable, timer,
                                             last_step, weightless[i], result.step_profile, episode, memory)
                notify("estep", episode=episode, step=step, pools=list(pools))
                with timer("removal"):
                    pools = [p.take(remove_small(p, configs[i].min_proposal_size)) for i, p in enumerate(pools)]
                    pools = _joint_removal(pools, joint, n)
                notify("removal", episode=episode, step=step, pools=list(pools))
                result.active_counts.append((step, [len(p) for p in pools]))
                bar.update(1)
                bar.set_postfix(active=sum(len(p) for p in pools))
            if ran2:
                with timer("reject"):
                    checked = _check(scene, priors, codebooks, pools, configs, rng, support)
                if memory is not None:
                    memory.forget()
                notify("checks", episode=episode, step=last_step, pools=list(checked))
                pools = _drop_failed(checked)
                notify("reject", episode=episode, step=last_step, pools=list(pools))

            first_of_episode = len(accepted)
            with timer("accept"):
                candidates = []
                for pool in pools:
                    if not len(pool) or pool.latent is None or "coverage" not in pool.extra:
                        continue
                    cfg = configs[pool.prior_index]
                    own = pool.support.owner()
                    inside = output_band(pool, cfg)
                    confidence = _confidence(pool, cfg)
                    for k in range(len(pool)):
                        candidates.append(dict(id=int(pool.ids[k]), mask=pool.support.index[inside & (own == k)],
                                               score=float(confidence[k]), stationarity=float(pool.stationarity[k]),
                                               coverage=float(pool.extra["coverage"][k]),
                                               prior_index=pool.prior_index,
                                               rotation=pool.extra["rotation"][k],
                                               translation=pool.extra["translation"][k],
                                               scale=pool.extra["scale"][k],
                                               bbox_extents=pool.extra["bbox_extents"][k],
                                               mesh=pool.extra["mesh"][k], latent=pool.latent[k],
                                               matched=_shape_name(codebooks[pool.prior_index],
                                                                   pool.extra["codebook_index"][k])))
                candidates = _merge_one_surface(candidates, joint)
                if support is not None:
                    complete_masks(scene, support, candidates, configs, assigned)
                    adopt_components(scene, support, candidates, configs, assigned)
                    shed_support(support, candidates, configs)
                candidates = drop_planar_masks(scene, candidates, configs)
                for c in candidates:
                    accepted.append(c)
                    assigned[c["mask"]] = True
            notify("accept", episode=episode, step=None, accepted=accepted[first_of_episode:])
    finally:
        bar.close()

    _check_screening(result.step_profile, priors, configs)
    result.masks = [a["mask"] for a in accepted]
    for name, key in (("scores", "score"), ("stationarity", "stationarity"), ("coverage", "coverage"),
                      ("scales", "scale")):
        setattr(result, name, np.array([a[key] for a in accepted], dtype=np.float64))
    result.prior_index = np.array([a["prior_index"] for a in accepted], dtype=np.int64)
    result.rotations = np.array([a["rotation"] for a in accepted], dtype=np.float64).reshape(-1, 3, 3)
    result.translations = np.array([a["translation"] for a in accepted], dtype=np.float64).reshape(-1, 3)
    result.bbox_extents = np.array([a["bbox_extents"] for a in accepted], dtype=np.float64).reshape(-1, 3)
    result.meshes = [a["mesh"] for a in accepted]
    result.matched_shapes = [a["matched"] for a in accepted]
    result.latents = [a["latent"] for a in accepted]
    result.timings = dict(timer.seconds)
    return result


def _check_screening(profile, priors, configs) -> None:
    """Warn where a screened E-step saw its prior's SDF change faster than its Lipschitz bound."""
    for i, cfg in enumerate(configs):
        seen = max((p["lipschitz_seen"] for p in profile if p["prior"] == i), default=0.0)
        if cfg.screen_cell > 0 and seen > cfg.screen_lipschitz:
            warnings.warn(f"prior {priors[i].name!r}: its SDF changed by {seen:.2f} per canonical unit between two "
                          f"points of one screening cell, more than screen_lipschitz = {cfg.screen_lipschitz:g}; "
                          f"screened points may have been left out of the band. Raise screen_lipschitz or set "
                          f"screen_cell to 0", RuntimeWarning, stacklevel=3)


def _shape_name(codebook: dict, j) -> str:
    names = codebook.get("names")
    return str(names[j]) if names is not None and 0 <= int(j) < len(names) else ""


def _check(scene, priors, codebooks, pools, configs, rng, support=None, final=True):
    """Every pool with its rejection checks run (``extra``), nobody dropped yet; `final`: the last
    rejection stage of the episode, where the mask checks run too."""
    on_support = None if support is None else support.on_plane
    return [reject_pool(scene, priors[i], codebooks[i], pool, configs[i], rng, on_support, final)[0]
            if len(pool) else pool for i, pool in enumerate(pools)]


def _drop_failed(pools):
    return [p.take(np.array([not f for f in p.extra["failed"]], bool)) if len(p) else p for p in pools]


def _confidence(pool: Pool, cfg: SolverConfig) -> np.ndarray:
    """C = S1 · min(S2, δ_C) / δ_C of every proposal of a rejected pool."""
    d = cfg.confidence_coverage_th
    return np.asarray(pool.stationarity, np.float64) * np.minimum(np.asarray(pool.extra["coverage"], np.float64), d) / d


def _merge_one_surface(candidates: list, joint: SolverConfig) -> list:
    """The candidates minus those whose surface mostly lies on a more confident one's; each
    removed one's mask joins the one it lies on (both fitted the same object, each explaining a
    part of its points: the union covers more of it than either)."""
    if len(candidates) < 2:
        return candidates
    keep, into = surface_overlap_keep([np.asarray(c["mesh"].vertices, np.float64) for c in candidates],
                                      [c["scale"] for c in candidates], [c["score"] for c in candidates],
                                      joint.surface_overlap_th, joint.surface_overlap_tol,
                                      masks=[c["mask"] for c in candidates], points_th=joint.surface_overlap_points)
    for i in np.flatnonzero(~keep):
        target = candidates[into[i]]
        target["mask"] = np.union1d(target["mask"], candidates[i]["mask"])
        target.setdefault("merged", []).append(candidates[i]["id"])
    return [c for c, k in zip(candidates, keep) if k]


def _joint_removal(pools, joint: SolverConfig, n_points: int):
    sizes = [len(p) for p in pools]
    if sum(sizes) < 2:
        return pools
    masks = mask_matrix(pools, joint.joint_dedup_sdf_th, n_points)
    stationarity = np.concatenate([p.stationarity for p in pools])
    keep = duplicate_keep(masks, stationarity, joint.joint_dedup_iou)
    keep = inclusion_keep(masks, keep, joint.inclusion_th)
    bounds = np.cumsum([0] + sizes)
    return [p.take(keep[bounds[i]:bounds[i + 1]]) for i, p in enumerate(pools)]
