"""The scene's support planes and what hangs together off them: component seeds and mask completion.

Neither is in the authors' method; both are switches of `SolverConfig` (``component_seeds``,
``mask_completion``), and both start from the same two facts about a scene, computed once:

- the **support planes** (`efem_np.geometry.find_planes`: the largest plane, then further ones that
  hold ``support_plane_fraction`` of the scene), whose points belong to no object;
- the **connected components** of the other points, two points linked when they are closer than
  ``component_link`` median point spacings (Open3D's DBSCAN with one point per core, which is
  exactly the connected components of that radius graph).

**Component seeds** add one initial proposal per component that could be one object (enough
points, and small enough to sit inside the E-step neighbourhood of its centroid), its crop the
whole component. A random crop of ``init_radius`` sees part of an object wider than the crop; a
prior fitted to that part can shrink to nothing before EM grows it.

**Mask completion** grows each output mask, most confident instance first, over the points that
are connected to it and lie within ``mask_completion`` (canonical units, times the instance's
scale) of its reconstructed surface, never onto the support planes, another instance's mask or an
earlier instance's growth. A prior that reconstructs a mug without its handle leaves the handle's
points outside the |sdf| band of the output mask; they are still attached to the mug.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import SolverConfig
from .proposals import Scene

__all__ = ["SceneSupport", "scene_support", "component_crops", "complete_masks"]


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
    """

    on_plane: np.ndarray
    component: np.ndarray
    link: float


def _components(points: np.ndarray, link: float) -> np.ndarray:
    import open3d as o3d

    if not len(points):
        return np.zeros(0, np.int64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    return np.asarray(pcd.cluster_dbscan(eps=float(link), min_points=1), np.int64)


def scene_support(scene: Scene, cfg: SolverConfig) -> SceneSupport:
    """Planes and components of `scene` under `cfg`'s ``support_*`` and ``component_link``."""
    from ..geometry import find_planes, point_spacing

    on_plane = find_planes(scene.points, max_planes=cfg.support_planes, distance=cfg.support_plane_distance,
                           min_fraction=cfg.support_plane_fraction, always_first=True, normals=scene.normals,
                           max_angle=cfg.support_normal_angle)
    link = cfg.component_link * point_spacing(scene.points)
    component = np.full(len(scene), -1, np.int64)
    off = np.flatnonzero(~on_plane)
    component[off] = _components(scene.points[off], link)
    return SceneSupport(on_plane, component, float(link))


def component_crops(scene: Scene, support: SceneSupport, available: np.ndarray, cfg: SolverConfig) -> list:
    """The available points of every component that may be one object, one index array each, by
    component id: at least ``min_proposal_size`` of them, all closer than ``error_radius`` to their
    centroid (beyond it the E-step would not see them)."""
    comp = np.where(available, support.component, -1)
    keep = comp >= 0
    idx = np.flatnonzero(keep)
    if not len(idx):
        return []
    order = np.argsort(comp[idx], kind="stable")
    idx = idx[order]
    labels, starts, counts = np.unique(comp[idx], return_index=True, return_counts=True)
    crops = []
    for start, count in zip(starts, counts):
        if count < cfg.min_proposal_size:
            continue
        members = idx[start:start + count]
        pts = scene.points[members].astype(np.float64)
        if np.sqrt(((pts - pts.mean(axis=0)) ** 2).sum(axis=1)).max() < cfg.error_radius:
            crops.append(members)
    return crops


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
    from ..geometry.neighbors import BallIndex, nearest

    if not candidates:
        return
    original = np.zeros(len(scene), np.int64) - 1
    for j, c in enumerate(candidates):
        original[c["mask"]] = j
    taken = blocked | support.on_plane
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
        near = near[~taken[near] & ((original[near] == -1) | (original[near] == j))]
        if len(near):
            _, dist = nearest(vertices, scene.points[near])
            near = near[dist < band]
        region = np.union1d(near, c["mask"])
        labels = _components(scene.points[region], support.link)
        touching = np.unique(labels[np.isin(region, c["mask"], assume_unique=True)])
        grown = region[np.isin(labels, touching)]
        c["mask"] = grown
        taken[grown] = True
