"""Where AP goes: the fate of every ground-truth object of a scene through one EFEM solve.

`explain` runs `efem_np.segment` with a read-only callback (`FateRecorder`) that notes, at every
event of the solve, which ground-truth object each live proposal sits on. A proposal sits on an
object when at least half of its points lie on it; its points are its initial crop, then its E-step
inliers (W above `INLIER_WEIGHT`: an inlier's W is at least e^-2.5, an outlier's at most e^-100).
Each object then gets the first of these fates that applies:

``accepted``
    An output instance matches it at IoU >= 0.5 (its IoU, recall and precision are given).
``poor mask``
    The best output instance overlaps it at IoU < 0.5.
``never started``
    No initial crop sat on it.
``died in phase 1`` / ``removed in phase 2``
    Its last proposals were removed at that step: ``too small`` (fewer inliers than
    ``min_proposal_size``), or ``duplicate`` / ``included`` (another proposal's mask held theirs).
``drifted``
    Its last proposals stayed alive but moved off it (onto another object or the background).
``rejected``
    Its last proposals failed a rejection check (the check and the measured value are given), or
    its instance's mask, once completed, lay on one plane (``planar_share_th``).
``merged``
    Its instance was dropped as a second fit of a more confident instance's surface.

This explains one solve with one seed; a fate that changes with the seed is a marginal object.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .families import DEFAULT_FAMILY

__all__ = ["FATES", "ObjectFate", "FateRecorder", "explain", "summarise", "format_fates", "best_match"]

FATES = ("accepted", "poor mask", "never started", "died in phase 1", "drifted", "rejected",
         "removed in phase 2", "merged")
"""Every fate, in the order a summary lists them."""

INLIER_WEIGHT = 1e-3
MAJORITY = 0.5


@dataclass
class ObjectFate:
    """What happened to one ground-truth object.

    Attributes
    ----------
    instance : int
        Its id in the scene's ``instance`` labels.
    name : str
        Its mesh or shape name where the scene records one, else "".
    points : int
    fate : str
        One of `FATES`.
    detail : str
        Why, in words (the failed check and its value, what it drifted onto, ...).
    step : int or None
        The global EM step (0-based) of its last proposal's end.
    episode : int or None
        The episode (0-based) of that step: with several episodes, the fate is that of the last
        episode in which a proposal sat on the object.
    started : int
        Initial proposals that sat on it.
    iou, recall, precision : float
        Of the best-overlapping output instance (0 where none overlaps).
    """

    instance: int
    name: str
    points: int
    fate: str
    detail: str = ""
    step: int | None = None
    started: int = 0
    iou: float = 0.0
    recall: float = 0.0
    precision: float = 0.0
    episode: int | None = None


@dataclass
class _Stage:
    event: str
    step: int | None
    on: dict                     # proposal id -> object it sits on (-1: background, -2: no majority)
    inliers: dict = field(default_factory=dict)
    failed: dict = field(default_factory=dict)
    episode: int = 0


class FateRecorder:
    """A `segment` callback recording which object every proposal sits on, event by event.

    Parameters
    ----------
    gt_points : (N, 3)
        The ground-truth scene's points, any order (matched to the solver's by nearest neighbour,
        so a downsampled solve is explained too).
    instance : (N,) int
        Ground-truth instance per point, -1 for background.
    """

    def __init__(self, gt_points, instance):
        self._gt_points = np.asarray(gt_points, np.float32)
        self._gt_instance = np.asarray(instance, np.int64)
        self.labels = None           # the instance of every solver point
        self.solved_points = None    # the points the solver saw (after any downsampling)
        self.stages: list[_Stage] = []
        self.accepted_ids: list[int] = []

    def _label(self, scene) -> None:
        from .geometry.neighbors import nearest

        self.solved_points = scene.points
        idx, _ = nearest(self._gt_points, scene.points)
        self.labels = self._gt_instance[idx]

    def _sits_on(self, pool) -> tuple[dict, dict]:
        on, inliers = {}, {}
        if not len(pool):
            return on, inliers
        w = np.asarray(pool.weight)
        for k, pid in enumerate(np.asarray(pool.ids)):
            lo, hi = pool.support.offsets[k], pool.support.offsets[k + 1]
            pts = pool.support.index[lo:hi][w[lo:hi] > INLIER_WEIGHT]
            lab = self.labels[pts]
            if not len(lab):
                on[int(pid)] = -2
            else:
                values, counts = np.unique(lab, return_counts=True)
                best = int(np.argmax(counts))
                on[int(pid)] = int(values[best]) if counts[best] >= MAJORITY * len(lab) else -2
            if pool.inliers is not None:
                inliers[int(pid)] = int(pool.inliers[k])
        return on, inliers

    def __call__(self, event, *, scene, episode, step, pools=None, accepted=None):
        if self.labels is None:
            self._label(scene)
        if event == "accept":
            self.accepted_ids += [int(a["id"]) for a in accepted]
            merged = {int(m): "merged" for a in accepted for m in a.get("merged", ())}
            self.stages.append(_Stage(event, step, {int(a["id"]): -3 for a in accepted}, failed=merged,
                                      episode=episode))
            return
        on, inliers, failed = {}, {}, {}
        for pool in pools:
            o, i = self._sits_on(pool)
            on.update(o)
            inliers.update(i)
            if event == "checks" and len(pool):
                failed.update({int(pid): f for pid, f in zip(pool.ids, pool.extra["failed"])})
        if event == "estep" and self.stages and self.stages[-1].event == "estep" and self.stages[-1].step == step:
            # phase 1 announces each prior's E-step with the whole pool list: keep the latest
            self.stages[-1] = _Stage(event, step, on, inliers, episode=episode)
        else:
            self.stages.append(_Stage(event, step, on, inliers, failed, episode))


def best_match(gt: np.ndarray, masks) -> tuple[float, float, float]:
    """(IoU, recall, precision) of the mask of highest IoU with the object `gt` ((N,) bool); zeros if none overlaps."""
    best = (0.0, 0.0, 0.0)
    for m in masks:
        inter = np.count_nonzero(m & gt)
        if inter:
            iou = inter / np.count_nonzero(m | gt)
            if iou > best[0]:
                best = (iou, inter / np.count_nonzero(gt), inter / np.count_nonzero(m))
    return best


def _describe(value: int) -> str:
    return {-1: "the background", -2: "no one object"}.get(value, f"object {value}")


def _fate_of(g: int, rec: FateRecorder, min_size: int, p1_steps: int) -> tuple[str, str, int | None, int, int | None]:
    """(fate, detail, step, started, episode) of object `g`: what ended the last proposals that sat on it."""
    stages = rec.stages
    started = sum(1 for s in stages if s.event == "init" for o in s.on.values() if o == g)
    last = None
    for i, s in enumerate(stages):
        if s.event != "accept" and any(o == g for o in s.on.values()):
            last = i
    if last is None:
        return "never started", "", None, started, None
    here = stages[last]
    episode = here.episode
    ids = [pid for pid, o in here.on.items() if o == g]
    if last + 1 >= len(stages):
        return "drifted", "the solve ended", here.step, started, episode
    nxt = stages[last + 1]
    gone = [pid for pid in ids if pid not in nxt.on]
    step = here.step
    phase = "died in phase 1" if step is not None and step < p1_steps else "removed in phase 2"
    if nxt.event == "accept":
        if gone and all(nxt.failed.get(pid) == "merged" for pid in gone):
            return "merged", "its instance's surface lay on a more confident instance's", step, started, episode
        if gone:   # the one other way out between the last rejection and acceptance (`drop_planar_masks`)
            return "rejected", "its completed mask lay on one plane", step, started, episode
        return "accepted", "", step, started, episode
    if here.event == "checks" or nxt.event == "reject":
        fails = sorted({here.failed.get(pid, "") for pid in gone} - {""})
        return "rejected", "; ".join(fails), step, started, episode
    if not gone:
        moved = sorted({_describe(nxt.on[pid]) for pid in ids})
        return "drifted", "onto " + ", ".join(moved), step, started, episode
    if here.event != "estep":
        return phase, "no shape could be fitted to its samples", step, started, episode
    small = [pid for pid in gone if here.inliers.get(pid, min_size) < min_size]
    if small and len(small) == len(gone):
        return phase, f"too small ({max(here.inliers[p] for p in small)} inliers < {min_size})", step, started, episode
    return phase, ("duplicate or included" if phase == "removed in phase 2" else "duplicate"), step, started, episode


def explain(scene, *, priors=(DEFAULT_FAMILY,), preset=None, seed=0, up_axis: str = "z", max_points=None):
    """Segment a ground-truth scene and give every object's fate.

    Parameters
    ----------
    scene : path or dict
        A scene file with ground truth (the scene-file contract: ``points``, ``normals``,
        ``instance``), or its dict (`efem_np.io.read_scene`).
    priors, preset, seed, up_axis, max_points
        As in `efem_np.segment` (``max_points`` None: solved as given).

    Returns
    -------
    seg : Segmentation
    fates : list of ObjectFate
        One per ground-truth object, by instance id.
    """
    from ._validate import as_point_cloud
    from .io import read_scene
    from .segmentation import load_priors, segment, solved_configs, solver_configs

    data = read_scene(scene) if not isinstance(scene, dict) else scene
    if "instance" not in data:
        raise ValueError("The parameter `scene` must carry ground truth (`instance` labels) to be explained")
    points = np.asarray(data["points"], np.float32)
    instance = np.asarray(data["instance"], np.int64)
    prior_objs, names = load_priors(priors)
    configs = solver_configs(preset, prior_objs, names)
    rec = FateRecorder(points, instance)
    seg = segment(points, data.get("normals"), priors=prior_objs, preset=preset, seed=seed, up_axis=up_axis,
                  max_points=max_points, callback=rec)
    object_names = [str(n) for n in np.asarray(data.get("object_names", []))]
    if rec.solved_points is not None:   # the minimum size as the solve had it (density, downsampling)
        # the points segment kept: its own input rule drops rows with a non-finite point or normal
        kept = as_point_cloud(points, "points", normals=data.get("normals"), min_points=0, finite="drop",
                              zero_normals="mask").keep
        configs, _ = solved_configs(configs, rec.solved_points, int(np.count_nonzero(kept)))
    min_size = min(c.min_proposal_size for c in configs)
    fates = []
    for g in np.unique(instance[instance >= 0]):
        gt = instance == g
        iou, recall, precision = best_match(gt, seg.masks)
        fate, detail, step, started, episode = _fate_of(int(g), rec, min_size, configs[0].phase1_steps)
        if iou >= 0.5:
            fate, detail = "accepted", ""
        elif fate == "accepted":
            fate, detail = "poor mask", f"best IoU {iou:.2f}"
        fates.append(ObjectFate(int(g), object_names[g] if g < len(object_names) else "", int(gt.sum()), fate,
                                detail, step, started, iou, recall, precision, episode))
    return seg, fates


def summarise(fates) -> dict:
    """Count of every fate (all of `FATES`, zeros included), and the accepted objects' median
    IoU, recall and precision."""
    out = {f: 0 for f in FATES}
    for f in fates:
        out[f.fate] += 1
    ok = [f for f in fates if f.fate == "accepted"]
    for key in ("iou", "recall", "precision"):
        out[f"median_{key}"] = float(np.median([getattr(f, key) for f in ok])) if ok else float("nan")
    return out


def format_fates(fates, title: str = "") -> str:
    """A markdown table of `fates`, one row per object."""
    lines = [f"### {title}", ""] if title else []
    lines += ["| object | name | points | started | fate | episode | step | IoU | recall | precision | detail |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for f in fates:
        step = "" if f.step is None else str(f.step)
        episode = "" if f.episode is None else str(f.episode)
        lines.append(f"| {f.instance} | {f.name} | {f.points} | {f.started} | {f.fate} | {episode} | {step} | "
                     f"{f.iou:.2f} | {f.recall:.2f} | {f.precision:.2f} | {f.detail} |")
    return "\n".join(lines)
