"""Geometry helpers shared by the prior and the solver.

`extract_surface` turns a signed distance function into a mesh coarse-to-fine: the full grid is
evaluated only at the coarse level, and each finer level re-evaluates only the points near the
surface (a narrow band), interpolating the rest. Marching cubes is scikit-image's.

`find_planes` marks the points of a scene's dominant planes (floor, table, walls): Open3D's
RANSAC, one plane after the other, each refitted to its inliers.

`point_spacing` is a cloud's median nearest-neighbour distance, the scale of its sampling.
"""

from __future__ import annotations

import logging
from typing import Callable

import numpy as np

__all__ = ["extract_surface", "find_planes", "point_spacing"]

log = logging.getLogger(__name__)


def _upsample(values: np.ndarray) -> np.ndarray:
    """Trilinear ×2 refinement of a grid of (n+1)³ corner values to (2n+1)³."""
    n = values.shape[0] - 1
    out = np.empty((2 * n + 1,) * 3, dtype=values.dtype)
    out[::2, ::2, ::2] = values
    out[1::2, ::2, ::2] = 0.5 * (values[:-1] + values[1:])
    out[:, 1::2, ::2] = 0.5 * (out[:, :-2:2, ::2] + out[:, 2::2, ::2])
    out[:, :, 1::2] = 0.5 * (out[:, :, :-2:2] + out[:, :, 2::2])
    return out


def extract_surface(sdf: Callable[[np.ndarray], np.ndarray], center, half_size: float, *,
                    resolution: int = 128, coarse: int = 32, band: float = 2.0):
    """Zero level set of a signed distance function, coarse to fine.

    Parameters
    ----------
    sdf : callable
        ``sdf(points (M, 3) float32) -> (M,)``, negative inside. Values should be roughly metric
        distances in the grid's units (a true SDF, or a trained SDF network).
    center : (3,) array
        Centre of the cubic grid.
    half_size : float
        Half the side of the cube.
    resolution : int
        Cells per side of the final grid; must be `coarse` times a power of two.
    coarse : int
        Cells per side of the first, fully evaluated grid.
    band : float
        At each finer level, points whose interpolated |sdf| is below ``band`` times the previous
        level's cell diagonal are evaluated exactly; the others keep interpolated values. Only
        their sign matters to marching cubes, and an SDF cannot change sign within that distance.

    Returns
    -------
    vertices : (V, 3) float64, faces : (F, 3) int64
        Faces are oriented outward (towards increasing sdf). Both are empty when the grid holds no
        surface.
    evaluated : int
        How many points were evaluated (for benchmarks).
    """
    from skimage.measure import marching_cubes

    resolution, coarse = int(resolution), int(coarse)
    levels = resolution // coarse
    if coarse < 2 or resolution < coarse or resolution % coarse or levels & (levels - 1):
        raise ValueError(f"The parameter `resolution` must be `coarse` ({coarse}) times a power of two; "
                         f"got {resolution}")
    if not half_size > 0:
        raise ValueError(f"The parameter `half_size` must be > 0; got {half_size}")
    center = np.asarray(center, dtype=np.float64).reshape(3)

    def grid_points(n, mask=None):
        axis = np.linspace(-half_size, half_size, n + 1)
        if mask is None:
            g = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
        else:
            g = axis[np.argwhere(mask)]
        return (g + center).astype(np.float32)

    n = coarse
    values = np.asarray(sdf(grid_points(n)), dtype=np.float64).reshape((n + 1,) * 3)
    evaluated = values.size
    while n < resolution:
        cell = 2 * half_size / n
        values = _upsample(values)
        n *= 2
        near = np.abs(values) < band * cell * np.sqrt(3.0)
        if near.any():
            values[near] = np.asarray(sdf(grid_points(n, near)), dtype=np.float64)
            evaluated += int(near.sum())
    if not (values.min() < 0 < values.max()):
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), evaluated
    spacing = 2 * half_size / n
    # skimage's "descent" winds faces so that their normals point towards increasing values: out of
    # the object for an SDF (checked in tests/test_prior.py against the SDF gradient).
    verts, faces, _, _ = marching_cubes(values, level=0.0, spacing=(spacing,) * 3, gradient_direction="descent")
    verts = verts - half_size + center
    return verts, faces.astype(np.int64), evaluated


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
    queries = pts[np.random.default_rng(0).choice(len(pts), max_queries, replace=False)]
    nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(pts))
    nns.knn_index()
    _, sq = nns.knn_search(o3d.core.Tensor(queries), 2)
    return float(np.sqrt(np.median(sq.numpy()[:, 1])))
