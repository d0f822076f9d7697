"""The dominant planes of a scene (floor, table, walls): Open3D's RANSAC, one plane after the
other, each refitted to its inliers.
"""

from __future__ import annotations

import numpy as np

__all__ = ["find_planes"]


def _refit_plane(points: np.ndarray, inliers: np.ndarray, distance: float, rounds: int = 3) -> np.ndarray:
    """Least-squares plane through RANSAC's inliers, and the points within `distance` of it.

    Open3D runs its RANSAC iterations on several threads drawing from one random stream, so even
    seeded, the best plane can change with thread timing; refitting to the inliers lands on the
    same plane from any of those nearly equal hypotheses, which makes the result repeatable.
    """
    for _ in range(rounds):
        if len(inliers) < 3:
            break
        q = points[inliers]
        c = q.mean(axis=0)
        normal = np.linalg.svd(q - c, full_matrices=False)[2][-1]
        new = np.flatnonzero(np.abs((points - c) @ normal) <= distance)
        if np.array_equal(new, inliers):
            break
        inliers = new
    return inliers


def find_planes(points, *, max_planes: int, distance: float, min_fraction: float, always_first: bool = False,
                ransac_n: int = 3, iterations: int = 1000, seed: int = 0) -> np.ndarray:
    """Which points lie on the scene's dominant planes.

    Parameters
    ----------
    points : (N, 3) float
    max_planes : int
        Planes to look for, largest first.
    distance : float
        A point within this distance of a plane is on it (the scene's units).
    min_fraction : float
        A plane must hold at least this share of all points; the search stops at the first that
        does not (an object's flat side is no support or wall).
    always_first : bool
        Take the first plane whatever its size (the support of a table-top scene).
    ransac_n, iterations : int
        Open3D's ``segment_plane`` settings.
    seed : int
        Open3D's random seed (set globally, as Open3D has no other way).

    Returns
    -------
    (N,) bool
    """
    import open3d as o3d

    pts = np.asarray(points, np.float64)
    n = len(pts)
    on_plane = np.zeros(n, bool)
    o3d.utility.random.seed(int(seed))
    for p in range(int(max_planes)):
        idx = np.flatnonzero(~on_plane)
        if len(idx) < max(ransac_n, 3):
            break
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[idx]))
        _, inliers = pcd.segment_plane(distance_threshold=float(distance), ransac_n=int(ransac_n),
                                       num_iterations=int(iterations))
        inliers = _refit_plane(pts[idx], np.asarray(inliers, np.int64), float(distance))
        if not (always_first and p == 0) and len(inliers) < min_fraction * n:
            break
        on_plane[idx[inliers]] = True
    return on_plane
