"""Point-cloud helpers over Open3D: sampling scale, normals and voxel downsampling.

- `point_spacing`: a cloud's median nearest-neighbour distance, the scale of its sampling.
- `surface_density`: a cloud's median points per unit of surface area, from its k-th neighbours.
- `estimate_normals`: Open3D's PCA normals (hybrid search, radius a multiple of the spacing),
  oriented towards a viewpoint far above the cloud, as for a camera looking down at a table
  (`NORMALS_METHOD` says so in words).
- `downsample`: the finest Open3D voxel downsampling with at most a given number of points, and
  for every input point its nearest kept point.

Open3D is imported on first use.
"""

from __future__ import annotations

import numpy as np

from .neighbors import KnnIndex

__all__ = ["point_spacing", "surface_density", "NORMALS_METHOD", "estimate_normals", "downsample"]


def point_spacing(points: np.ndarray, *, max_queries: int = 50_000) -> float:
    """Median distance from a point to its nearest neighbour (Open3D), in the points' units.

    Over all points up to `max_queries` of them, else over that many points drawn with a fixed
    seed (each still searched against the whole cloud, so the median stays unbiased).
    """
    import open3d as o3d

    if len(points) < 2:
        return 0.0
    if len(points) <= max_queries:
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
        return float(np.median(np.asarray(pcd.compute_nearest_neighbor_distance())))
    pts = np.ascontiguousarray(points, dtype=np.float32)
    _, sq = KnnIndex(pts).search(_queries(pts, max_queries), 2)  # the first neighbour is the query itself
    return float(np.sqrt(np.median(sq[:, 1])))


def _queries(pts: np.ndarray, max_queries: int) -> np.ndarray:
    """All of `pts`, or `max_queries` of them drawn with a fixed seed, so a statistic is repeatable."""
    if len(pts) <= max_queries:
        return pts
    return pts[np.random.default_rng(0).choice(len(pts), max_queries, replace=False)]


def surface_density(points: np.ndarray, *, k: int = 16, max_queries: int = 20_000) -> float:
    """Median points per unit of surface area: k / (π r_k²), r_k the distance to the k-th neighbour.

    A fused multi-view scan has near-duplicate points wherever views overlap, so its nearest
    neighbour (`point_spacing`) can be far closer than its sampling; k neighbours span a patch
    of surface and count what lies on it. Over at most `max_queries` points drawn with a fixed
    seed, each searched against the whole cloud. 0 for a cloud of at most `k` points.
    """
    if not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"The parameter `k` must be an int >= 1, got {k!r}")
    if len(points) <= k:
        return 0.0
    pts = np.ascontiguousarray(points, dtype=np.float32)
    _, sq = KnnIndex(pts).search(_queries(pts, max_queries), k + 1)  # the first neighbour is the query itself
    r2 = float(np.median(sq[:, k]))
    return k / (np.pi * r2) if r2 > 0 else float("inf")


#: How `estimate_normals` orients its normals, in words (`segment` quotes it in its notes).
NORMALS_METHOD = ("Open3D PCA normals (radius 5x the median point spacing, at most 30 neighbours) oriented "
                  "towards a viewpoint far above the scene")


def estimate_normals(points: np.ndarray, up, *, max_nn: int = 30, radius_factor: float = 5.0,
                     spacing: float | None = None) -> np.ndarray:
    """Open3D normals oriented towards a viewpoint far above the centroid, (N, 3) float32.

    Parameters
    ----------
    points : (N, 3) array
    up : (3,) unit vector
        Where "above" is.
    max_nn : int
        At most this many neighbours per plane fit.
    radius_factor : float
        The search radius in units of `spacing`.
    spacing : float, optional
        The cloud's `point_spacing` (computed when not given).
    """
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if spacing is None:
        spacing = point_spacing(points)
    radius = radius_factor * spacing if spacing > 0 else 0.01
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
    extent = float(np.ptp(points, axis=0).max()) if len(points) else 1.0
    viewpoint = np.asarray(points, np.float64).mean(axis=0) + 10.0 * max(extent, 1e-3) * np.asarray(up)
    pcd.orient_normals_towards_camera_location(viewpoint)
    normals = np.asarray(pcd.normals, dtype=np.float32)
    length = np.linalg.norm(normals, axis=1)
    # Isolated points have no neighbourhood to fit: give them the up direction.
    normals[~(length > 0.5)] = np.asarray(up, np.float32)
    return normals


def downsample(points: np.ndarray, normals: np.ndarray, max_points: int, up):
    """An Open3D voxel downsampling with at most `max_points` points.

    The voxel is the smallest that keeps at most `max_points`, found by bisection on a log scale.

    Returns
    -------
    points : (M, 3) float32
    normals : (M, 3) float32
        Each voxel's mean normal, made unit length (`up` where it cancels out).
    nearest : (N,) int64
        For every input point, the index of its nearest downsampled point.
    """
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    pcd.normals = o3d.utility.Vector3dVector(normals.astype(np.float64))
    extent = float(np.ptp(points, axis=0).max())
    lo, hi = 0.0, max(extent, 1e-6) / 10.0
    while len(pcd.voxel_down_sample(hi).points) > max_points:
        lo, hi = hi, hi * 2.0
    for _ in range(14):
        mid = np.sqrt(lo * hi) if lo > 0 else hi / 2.0
        lo, hi = (mid, hi) if len(pcd.voxel_down_sample(mid).points) > max_points else (lo, mid)
    thin = pcd.voxel_down_sample(hi)
    out_pts = np.asarray(thin.points, dtype=np.float32)
    out_nrm = np.asarray(thin.normals, dtype=np.float64)
    length = np.linalg.norm(out_nrm, axis=1, keepdims=True)
    # Averaged normals of a voxel straddling an edge can cancel; keep a unit vector anyway.
    out_nrm = np.where(length > 1e-6, out_nrm / np.maximum(length, 1e-12), np.asarray(up, np.float64)[None])
    out_nrm = out_nrm.astype(np.float32)
    nearest, _ = KnnIndex(out_pts).nearest(points)
    return out_pts, out_nrm, nearest
