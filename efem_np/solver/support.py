"""The scene's support planes and what hangs together off them: component seeds, mask completion and
component adoption, and the masks' share of the support planes.

None is in the authors' method; all are switches of `SolverConfig` (``component_seeds``,
``mask_completion``, ``adopt_component_share``, ``mask_support_pieces``), and all start from the
same two facts about a scene, computed once:

- the **support planes** (`efem_np.geometry.find_planes`: the largest plane, then further ones that
  hold ``support_plane_fraction`` of the scene), whose points belong to no object;
- the **connected components** of the other points, two points linked when they are closer than
  ``component_link`` median point spacings (`efem_np.geometry.connected_components`).

**Component seeds** add one initial proposal per component that could be one object (enough
points, and small enough to sit inside the E-step neighbourhood of its centroid), its crop the
whole component. A random crop of ``init_radius`` sees part of an object wider than the crop; a
prior fitted to that part can shrink to nothing before EM grows it. With ``seed_reach``, a
component up to that far from its centroid gets a seed too, whose E-step neighbourhood (only
its own) is widened to hold it: by that component's points alone, so that the seed sees no more
of its neighbours than any proposal does.

**Mask completion** grows each output mask, most confident instance first, over the points that
are connected to it and lie within ``mask_completion`` (canonical units, times the instance's
scale) of its reconstructed surface, never onto the support planes (with ``mask_support_pieces``,
their large pieces), another instance's mask or an earlier instance's growth. A prior that
reconstructs a mug without its handle leaves the handle's points outside the |sdf| band of the
output mask; they are still attached to the mug.

**Component adoption** then gives a mask the whole of a component it already holds more than
``adopt_component_share`` of, when no other instance holds any of it and it could be one object
(the size test of component seeds). A fit that explains most of an object standing apart has found
that object; where its reconstruction is off (too small, tilted) the rest of the object lies beyond
any band about the surface, yet the component says where the object ends. Touching objects share a
component, and as soon as a second instance holds part of it nothing is adopted.

**Masks and the support planes** (``mask_support_pieces``). A support plane after the first can be
made of the flat tops of objects of one height (closed or filled mugs, cans), each top a small
piece of it; the output band misses the middle of such a top, which lies far from the prior's open
rim, and mask completion would not grow onto a support plane. With the switch, completion may grow
over the pieces of the later planes that hold under ``support_plane_fraction`` of the scene each,
and every mask then sheds the points of the large pieces: the ring of table about an object's base
that the |sdf| band takes in, a strip of box wall or shelf board. The fits are unchanged; only the
masks are.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import SolverConfig
from .proposals import Scene
from .reject import planar_share

__all__ = ["SceneSupport", "scene_support", "component_crops", "complete_masks", "adopt_components",
           "shed_support", "drop_planar_masks"]


@dataclass
class SceneSupport:
    """The support planes and connected components of one scene.

    Attributes
    ----------
    on_plane : (N,) bool
    component : (N,) int64
        Connected component of every point off the planes, -1 on them.
    link : float
        The linking distance (the scene's units).
    small_piece : (N,) bool, optional
        The points of the planes after the first that lie in connected pieces of under
        ``support_plane_fraction`` of the scene (found only with ``mask_support_pieces``).
    """

    on_plane: np.ndarray
    component: np.ndarray
    link: float
    small_piece: np.ndarray | None = None

    @property
    def large(self) -> np.ndarray:
        """(N,) bool: the support points outside `small_piece`."""
        return self.on_plane if self.small_piece is None else self.on_plane & ~self.small_piece


def _members(labels: np.ndarray) -> dict:
    """Point indices of every label >= 0, by label in ascending order (each in ascending order)."""
    idx = np.flatnonzero(labels >= 0)
    idx = idx[np.argsort(labels[idx], kind="stable")]
    ids, starts, counts = np.unique(labels[idx], return_index=True, return_counts=True)
    return {int(i): idx[s:s + n] for i, s, n in zip(ids, starts, counts)}


def scene_support(scene: Scene, cfg: SolverConfig) -> SceneSupport:
    """Planes and components of `scene` under `cfg`'s ``support_*`` and ``component_link``."""
    from ..geometry import connected_components, find_planes, point_spacing
    from ..geometry.planes import large_pieces

    link = cfg.component_link * point_spacing(scene.points)
    plane = find_planes(scene.points, max_planes=cfg.support_planes, distance=cfg.support_plane_distance,
                        min_fraction=cfg.support_plane_fraction, always_first=True, normals=scene.normals,
                        max_angle=cfg.support_normal_angle, piece_link=link if cfg.support_plane_pieces else 0.0,
                        return_labels=True)
    on_plane = plane >= 0
    component = np.full(len(scene), -1, np.int64)
    off = np.flatnonzero(~on_plane)
    component[off] = connected_components(scene.points[off], link)
    small_piece = None
    if cfg.mask_support_pieces:
        later = np.flatnonzero(plane > 0)
        small_piece = np.zeros(len(scene), bool)
        if len(later):
            small_piece[later] = ~large_pieces(scene.points[later], link, cfg.support_plane_fraction * len(scene))
    return SceneSupport(on_plane, component, float(link), small_piece)


def component_crops(scene: Scene, support: SceneSupport, available: np.ndarray, cfg: SolverConfig) -> tuple:
    """(crops, radii): the available points of every component that may be one object, one index
    array each, by component id, and the E-step neighbourhood radius of each one's proposal.

    A component may be one object with at least ``min_proposal_size`` points, all closer than
    ``error_radius`` to their centroid (beyond it the E-step would not see them; radius 0, the
    config's own), or with ``seed_reach``, closer than that (radius ``seed_reach``).
    """
    crops, radii = [], []
    for members in _members(np.where(available, support.component, -1)).values():
        if len(members) < cfg.min_proposal_size:
            continue
        reach = _reach(scene.points[members])
        if reach < _object_reach(cfg):
            crops.append(members)
            radii.append(0.0 if reach < cfg.error_radius else cfg.seed_reach)
    return crops, radii


def _reach(points: np.ndarray) -> float:
    """The largest distance of `points` from their centroid."""
    pts = np.asarray(points, np.float64)
    return float(np.sqrt(((pts - pts.mean(axis=0)) ** 2).sum(axis=1)).max())


def _object_reach(cfg: SolverConfig) -> float:
    """How far from its centroid a component may reach and still be one object: as far as the
    E-step sees (``error_radius``), or ``seed_reach`` where larger."""
    return max(cfg.error_radius, cfg.seed_reach)


def complete_masks(scene: Scene, support: SceneSupport, candidates: list, configs, blocked: np.ndarray) -> None:
    """Grow the ``mask`` of every candidate instance in place (see the module docstring).

    Parameters
    ----------
    candidates : list of dict
        The episode's instances: ``mask`` (scene indices), ``score``, ``scale`` (canonical → world),
        ``mesh`` (world frame) and ``prior_index``.
    configs : list of SolverConfig
        Per prior; ``mask_completion`` 0 leaves that prior's masks as they are.
    blocked : (N,) bool
        Points no mask may grow onto (earlier episodes' instances).
    """
    from ..geometry.neighbors import BallIndex, connected_components, nearest

    if not candidates:
        return
    original = np.zeros(len(scene), np.int64) - 1
    for j, c in enumerate(candidates):
        original[c["mask"]] = j
    taken = blocked.copy()
    large = support.large
    tree = None
    for j in np.argsort([-c["score"] for c in candidates], kind="stable"):
        c = candidates[j]
        band = configs[c["prior_index"]].mask_completion * float(c["scale"])
        vertices = np.asarray(c["mesh"].vertices, np.float64)
        if not band > 0 or not len(c["mask"]) or not len(vertices):
            continue
        if tree is None:
            tree = BallIndex(scene.points)
        centre = vertices.mean(axis=0)
        reach = float(np.sqrt(((vertices - centre) ** 2).sum(axis=1)).max()) + band
        near = tree.query(centre, reach)
        plane = large if configs[c["prior_index"]].mask_support_pieces else support.on_plane
        near = near[~taken[near] & ~plane[near] & ((original[near] == -1) | (original[near] == j))]
        if len(near):
            _, dist = nearest(vertices, scene.points[near])
            near = near[dist < band]
        region = np.union1d(near, c["mask"])
        labels = connected_components(scene.points[region], support.link)
        touching = np.unique(labels[np.isin(region, c["mask"], assume_unique=True)])
        grown = region[np.isin(labels, touching)]
        c["mask"] = grown
        taken[grown] = True


def adopt_components(scene: Scene, support: SceneSupport, candidates: list, configs, blocked: np.ndarray) -> None:
    """Give every candidate's ``mask``, most confident first, the components it mostly holds (in
    place; see the module docstring).

    A component is adopted by candidate j when more than its prior's ``adopt_component_share`` of
    the component's points are in j's mask, none is in another candidate's mask or in `blocked`
    (earlier episodes' instances), and it fits in the E-step neighbourhood (``error_radius``, or
    ``seed_reach`` where larger) of its centroid. `candidates`, `configs` and `blocked` are as for `complete_masks`.
    """
    shares = [configs[c["prior_index"]].adopt_component_share for c in candidates]
    if not candidates or min(shares) >= 1:
        return
    holder = np.full(len(scene), -1, np.int64)   # the one candidate holding a point; -2: several or blocked
    for j, c in enumerate(candidates):
        m = c["mask"]
        holder[m] = np.where(holder[m] == -1, j, -2)
    holder[blocked] = -2
    members_of = _members(support.component)
    for j in np.argsort([-c["score"] for c in candidates], kind="stable"):
        c = candidates[j]
        if shares[j] >= 1 or not len(c["mask"]):
            continue
        radius = _object_reach(configs[c["prior_index"]])
        touched = np.unique(support.component[c["mask"]])
        for cid in touched[touched >= 0]:
            members = members_of[int(cid)]
            h = holder[members]
            if np.any((h != -1) & (h != j)) or not np.count_nonzero(h == j) > shares[j] * len(members):
                continue
            if not _reach(scene.points[members]) < radius:
                continue
            new = members[h == -1]
            c["mask"] = np.union1d(c["mask"], new)
            holder[new] = j


def shed_support(support: SceneSupport, candidates: list, configs) -> None:
    """Take the points of the large support pieces (`SceneSupport.large`) out of the ``mask`` of every
    candidate whose prior has ``mask_support_pieces``, in place (see the module docstring)."""
    large = support.large
    for c in candidates:
        if configs[c["prior_index"]].mask_support_pieces and len(c["mask"]):
            c["mask"] = c["mask"][~large[c["mask"]]]


def drop_planar_masks(scene: Scene, candidates: list, configs) -> list:
    """The candidates whose final ``mask`` passes its prior's ``planar_share_th`` (all of them where
    that is 1).

    The rejection stage judged each mask before completion, adoption and `shed_support` changed
    it. A fit to a shelf board holds the board's top, on a support plane, and the underside or a
    strip of side panel beside it, on none; shedding the top leaves a mask on one plane, which the
    check exists to reject.
    """
    def passes(c) -> bool:
        cfg = configs[c["prior_index"]]
        return cfg.planar_share_th >= 1 or planar_share(scene, c["mask"], cfg) <= cfg.planar_share_th

    return [c for c in candidates if passes(c)]
