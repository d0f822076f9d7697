"""The classical pipeline a user tries first: remove the support plane, cluster the rest (DBSCAN).

Open3D's RANSAC `segment_plane` removes the table (or floor), then `cluster_dbscan` splits what is
left into connected blobs, and a size filter drops blobs too small or too large to be an object.
Objects that do not touch come out whole; piles merge, and distractors become false positives,
which is what a shape prior has to fix. It returns a `Segmentation` and writes the same result
files as EFEM.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from .._validate import as_points, check_scalar
from ..geometry import find_planes

__all__ = ["DBSCANConfig", "dbscan_segment", "write_baseline_result"]


@dataclass(frozen=True)
class DBSCANConfig:
    """Settings of the plane + DBSCAN baseline (metres).

    Attributes
    ----------
    plane_distance : float
        RANSAC inlier distance of the support plane.
    max_planes : int
        Planes removed at most: the first always, each further one only if it holds at least
        `min_plane_fraction` of the scene (shelf boards, walls), never an object's flat side.
    min_plane_fraction : float
    eps : float
        DBSCAN neighbourhood radius.
    min_points : int
        DBSCAN core-point count.
    min_size, max_size : float
        Bounding-box diagonal range of a kept cluster.
    min_cluster_points : int
    ransac_n, iterations : int
        RANSAC settings.
    seed : int
        Seeds Open3D's RANSAC, so the baseline is deterministic.
    """

    plane_distance: float = 0.006
    max_planes: int = 1
    min_plane_fraction: float = 0.15
    eps: float = 0.005
    min_points: int = 5
    min_size: float = 0.03
    max_size: float = 0.5
    min_cluster_points: int = 100
    ransac_n: int = 3
    iterations: int = 1000
    seed: int = 0

    @classmethod
    def for_category(cls, category: str, setup: str | None = None, *, voxel: float | None = None,
                     **overrides) -> "DBSCANConfig":
        """Defaults for table-top objects (3 mm voxels), or for chairs (1.5 cm voxels, metre-sized objects).

        `eps` is 5/3 of the scenes' voxel size in both: just over the spacing of neighbouring
        surface points, so that blobs touching by a few points still split. For ``setup="shelf"``
        up to six planes holding 5 % of the scene each are removed (the boards and walls, which
        otherwise join every object into one blob); elsewhere that would cut planes through
        groups of objects, so only the support is removed. A chair ``room`` (2.5 cm voxels) removes
        up to six planes too, its floor and walls, each holding at least 3 % of the scene.
        `voxel` (m), for scenes made at another voxel size than the setup's own
        (`efem_np.scenes.generate.scene_defaults`): `eps` and `plane_distance` are scaled by the ratio.
        """
        base = cls()
        if category == "chair":
            base = replace(base, plane_distance=0.02, eps=0.025, min_size=0.3, max_size=2.0)
        if category == "chair" and setup == "room":
            # 2.5 cm voxels; the floor and the walls are planes to remove, the table tops are not
            base = replace(base, plane_distance=0.03, eps=0.042, max_planes=6, min_plane_fraction=0.03)
        if setup == "shelf":
            base = replace(base, max_planes=6, min_plane_fraction=0.05)
        if voxel is not None:
            from ..scenes.generate import scene_defaults

            check_scalar(voxel, "voxel", low=0, low_inclusive=False)
            ratio = float(voxel) / scene_defaults(category, setup)["voxel"]
            base = replace(base, eps=base.eps * ratio, plane_distance=base.plane_distance * ratio)
        return replace(base, **overrides)


def dbscan_segment(points, *, category: str = "object", config: DBSCANConfig | None = None):
    """Segment a scene with plane removal + DBSCAN + a size filter.

    Parameters
    ----------
    points : (N, 3) array_like or point cloud
    category : str
        The category every cluster is labelled with (the baseline does not classify).
    config : DBSCANConfig, optional
        Default: ``DBSCANConfig.for_category(category)``.

    Returns
    -------
    Segmentation
        The clusters, largest first: ``labels``, ``masks``, ``scores``, ``categories``,
        ``rotations`` (identity), ``translations`` (the bounding-box centres), ``scales``
        (bounding-box diagonals), ``bbox_extents`` and ``points``; no meshes, and no
        ``stationarity`` or ``coverage`` (zeros). The score is a cluster's share of the largest
        cluster's points: the baseline has no confidence of its own, and bigger blobs are likelier
        to be whole objects. Write it with `write_baseline_result`.
    """
    import open3d as o3d

    from ..segmentation import Segmentation

    cfg = config or DBSCANConfig.for_category(category)
    if not isinstance(cfg, DBSCANConfig):
        raise TypeError(f"The parameter `config` must be a DBSCANConfig; got {type(cfg).__name__}")
    for name in ("plane_distance", "eps", "min_size", "max_size"):
        check_scalar(getattr(cfg, name), f"config.{name}", low=0, low_inclusive=False)
    pts = as_points(points, "points", dtype=np.float64)
    n = len(pts)
    keep = ~find_planes(pts, max_planes=int(cfg.max_planes), distance=float(cfg.plane_distance),
                        min_fraction=float(cfg.min_plane_fraction), always_first=True, ransac_n=int(cfg.ransac_n),
                        iterations=int(cfg.iterations), seed=int(cfg.seed))
    idx = np.flatnonzero(keep)
    labels = np.full(n, -1, np.int32)
    masks, sizes, boxes = [], [], []
    if len(idx):
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[idx]))
        cl = np.asarray(pcd.cluster_dbscan(eps=float(cfg.eps), min_points=int(cfg.min_points)), np.int64)
        for c in range(int(cl.max()) + 1 if len(cl) else 0):
            members = idx[cl == c]
            lo, hi = pts[members].min(axis=0), pts[members].max(axis=0)
            diag = float(np.linalg.norm(hi - lo))
            if len(members) < cfg.min_cluster_points or not cfg.min_size <= diag <= cfg.max_size:
                continue
            m = np.zeros(n, bool)
            m[members] = True
            masks.append(m)
            sizes.append(len(members))
            boxes.append((lo, hi))
    k = len(masks)
    order = np.argsort(-np.asarray(sizes), kind="stable")  # file order: most confident first
    masks = [masks[i] for i in order]
    boxes = [boxes[i] for i in order]
    sizes = np.asarray(sizes, np.float64)[order]
    for i, m in enumerate(masks):
        labels[m] = i
    lo = np.array([b[0] for b in boxes]).reshape(k, 3)
    hi = np.array([b[1] for b in boxes]).reshape(k, 3)
    # float32 box figures: the result files hold these roundings (in float64)
    return Segmentation(labels=labels, masks=np.array(masks, bool).reshape(k, n),
                        scores=(sizes / sizes.max() if k else sizes).astype(np.float32),
                        categories=np.array([category] * k, dtype=str).reshape(k),
                        rotations=np.tile(np.eye(3), (k, 1, 1)).astype(np.float32),
                        translations=(0.5 * (lo + hi)).astype(np.float32),
                        scales=np.linalg.norm(hi - lo, axis=1).astype(np.float32),
                        bbox_extents=(hi - lo).astype(np.float32), points=pts)


def write_baseline_result(path, segmentation, *, config: DBSCANConfig | None = None) -> None:
    """Write `dbscan_segment`'s result as a result file (`efem_np.io.write_result`), with its settings.

    The file holds the contract's fields and, given `config`, a ``method`` entry (JSON of the
    settings). Unlike `Segmentation.save` it stores no ``score_stationary`` or ``score_coverage``:
    the baseline has neither score. `Segmentation.load` reads it back.
    """
    import json

    from ..io import write_result
    from ..segmentation import Segmentation

    if not isinstance(segmentation, Segmentation):
        raise TypeError(f"The parameter `segmentation` must be the Segmentation of dbscan_segment; got "
                        f"{type(segmentation).__name__}")
    extra = {}
    if config is not None:
        extra["method"] = np.array(json.dumps({"name": "plane+dbscan", **asdict(config)}, sort_keys=True))
    write_result(path, labels=segmentation.labels, masks=segmentation.masks, scores=segmentation.scores,
                 categories=segmentation.categories, rotations=segmentation.rotations,
                 translations=segmentation.translations, scales=segmentation.scales,
                 bbox_extents=segmentation.bbox_extents, **extra)
