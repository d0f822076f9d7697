"""The dominant planes of a scene (floor, table, walls): Open3D's RANSAC, one plane after the
other, each refitted to its inliers.
"""

from __future__ import annotations

import numpy as np

__all__ = ["find_planes", "large_pieces"]


def _refit_plane(points: np.ndarray, inliers: np.ndarray, distance: float, rounds: int = 3,
                 facing=None) -> np.ndarray:
    """Least-squares plane through RANSAC's inliers, and the points within `distance` of it.

    `facing`, (normals, min |cos|): a point is on the plane only if its normal is also within
    that angle of the plane's normal (either side).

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
        near = np.abs((points - c) @ normal) <= distance
        if facing is not None:
            near &= np.abs(facing[0] @ normal) >= facing[1]
        new = np.flatnonzero(near)
        if np.array_equal(new, inliers):
            break
        inliers = new
    return inliers


def find_planes(points, *, max_planes: int, distance: float, min_fraction: float, always_first: bool = False,
                ransac_n: int = 3, iterations: int = 1000, seed: int = 0, normals=None,
                max_angle: float = 90.0, piece_link: float = 0.0, return_labels: bool = False) -> np.ndarray:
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
    normals : (N, 3) float, optional
        Unit normals of the points; with `max_angle` under 90, a point within `distance` of a plane
        lies on it only if its normal is within `max_angle` degrees of the plane's normal (either
        way round). The side wall of a mug standing on a table is within a few millimetres of the
        table's plane at its base, yet its normals lie in the plane, not along its normal.
    max_angle : float
        Degrees; 90 (the default) takes every point within `distance`.
    piece_link : float
        0 (the default): off. Otherwise a plane after an `always_first` one keeps only its pieces
        (inliers joined by steps shorter than this) that hold `min_fraction` of all points each;
        its other inliers are set aside, and a plane with no such piece is passed over. The flat
        tops of two tall objects of one height lie on one plane, which can hold `min_fraction` of
        the scene in two pieces that are both parts of objects; a wall or a shelf board is one piece.
    return_labels : bool
        Return each point's plane (0 the first kept, 1 the next, ...; -1 on none) instead of the
        mask, so a caller can tell the first plane from the later ones without a second search.

    Returns
    -------
    (N,) bool, or (N,) int64 with `return_labels`
    """
    import open3d as o3d

    pts = np.asarray(points, np.float64)
    n = len(pts)
    facing = None
    if normals is not None and max_angle < 90:
        nrm = np.asarray(normals, np.float64)
        if nrm.shape != pts.shape:
            raise ValueError(f"The parameter `normals` must have the shape of `points` {pts.shape}; got {nrm.shape}")
        facing = (nrm, float(np.cos(np.radians(max_angle))))
    labels = np.full(n, -1, np.int64)
    set_aside = np.zeros(n, bool)
    kept = 0
    o3d.utility.random.seed(int(seed))
    for p in range(int(max_planes)):
        idx = np.flatnonzero((labels < 0) & ~set_aside)
        if len(idx) < max(ransac_n, 3):
            break
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[idx]))
        _, found = pcd.segment_plane(distance_threshold=float(distance), ransac_n=int(ransac_n),
                                     num_iterations=int(iterations))
        found = np.asarray(found, np.int64)
        inliers = _refit_plane(pts[idx], found, float(distance),
                               facing=None if facing is None else (facing[0][idx], facing[1]))
        if not (always_first and p == 0) and len(inliers) < min_fraction * n:
            if facing is not None and len(found) >= min_fraction * n:
                # a slab through objects (the walls of a row of mugs, cut across), not a surface
                # facing its normal: keep looking, without these points
                set_aside[idx[found]] = True
                continue
            break
        if piece_link > 0 and not (always_first and p == 0):
            keep = large_pieces(pts[idx[inliers]], float(piece_link), min_fraction * n)
            set_aside[idx[inliers[~keep]]] = True
            if not keep.any():
                continue
            inliers = inliers[keep]
        labels[idx[inliers]] = kept
        kept += 1
    return labels if return_labels else labels >= 0


def large_pieces(points: np.ndarray, link: float, min_count: float) -> np.ndarray:
    """Which points belong to a connected piece (steps under `link`) of at least `min_count` points."""
    from .neighbors import connected_components

    piece = connected_components(points, link)
    return (np.bincount(piece) >= min_count)[piece]
