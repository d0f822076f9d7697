"""Nearest neighbours and radius searches, all over Open3D's KD-trees.

- `KnnIndex`: the k nearest of fixed points (Open3D's ``core.nns`` knn index, float32), built
  once and queried many times; `nearest` is its one-shot form for k = 1.
- `RadiusIndex`: every fixed point strictly within one radius of each query (Open3D's
  fixed-radius index, float32).
- `BallIndex`: the points within a ball of any radius around one centre at a time (Open3D's
  ``KDTreeFlann``, float64).
- `connected_components`: the pieces of the graph linking points closer than one distance.

Open3D is imported on first use.
"""

from __future__ import annotations

import numpy as np

__all__ = ["KnnIndex", "nearest", "RadiusIndex", "BallIndex", "connected_components"]


def _tensor(a):
    import open3d as o3d

    return o3d.core.Tensor(np.ascontiguousarray(a, dtype=np.float32))


class KnnIndex:
    """k-nearest-neighbour search among fixed `points` (float32 copies).

    Parameters
    ----------
    points : (N, 3) array_like
    """

    def __init__(self, points):
        import open3d as o3d

        self._nns = o3d.core.nns.NearestNeighborSearch(_tensor(points))
        self._nns.knn_index()

    def search(self, queries, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The `k` nearest points of each query, nearest first.

        Returns
        -------
        indices : (M, k) int64
        squared_distances : (M, k) float32
            As Open3D computes them (squared, in float32).
        """
        idx, d2 = self._nns.knn_search(_tensor(queries), int(k))
        return idx.numpy().astype(np.int64), d2.numpy()

    def nearest(self, queries) -> tuple[np.ndarray, np.ndarray]:
        """(index (M,) int64, distance (M,) float64) of each query's nearest point."""
        idx, d2 = self.search(queries, 1)
        return idx[:, 0], np.sqrt(d2[:, 0].astype(np.float64))


def nearest(points, queries) -> tuple[np.ndarray, np.ndarray]:
    """(index (M,) int64, distance (M,) float64) of each query's nearest point among `points`."""
    return KnnIndex(points).nearest(queries)


class RadiusIndex:
    """Every one of fixed `points` (float32 copies) strictly within `radius` of a query.

    Parameters
    ----------
    points : (N, 3) array_like
    radius : float
        Fixed when the index is built.
    """

    def __init__(self, points, radius: float):
        import open3d as o3d

        self.radius = float(radius)
        self._nns = o3d.core.nns.NearestNeighborSearch(_tensor(points))
        if not self._nns.fixed_radius_index(self.radius):
            raise RuntimeError("Open3D could not build its fixed-radius index")

    def search(self, queries) -> tuple[np.ndarray, np.ndarray]:
        """The points within the radius of each query, as compressed rows.

        Returns
        -------
        indices : (P,) int64
            Row k is ``indices[splits[k]:splits[k + 1]]``, nearest first.
        splits : (M + 1,) int64
        """
        idx, _, splits = self._nns.fixed_radius_search(_tensor(queries), self.radius)
        return idx.numpy().astype(np.int64), splits.numpy().astype(np.int64)


class BallIndex:
    """The points within a ball around one centre at a time, any radius (float64 copies of `points`)."""

    def __init__(self, points):
        import open3d as o3d

        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
        self._tree = o3d.geometry.KDTreeFlann(cloud)

    def query(self, centre, radius: float) -> np.ndarray:
        """Indices (int64) of the points within `radius` of `centre`, in Open3D's order."""
        _, idx, _ = self._tree.search_radius_vector_3d(np.asarray(centre, np.float64), float(radius))
        return np.asarray(idx, np.int64)


def connected_components(points, link: float) -> np.ndarray:
    """(N,) int64 component labels 0..K-1 of `points`, two points linked when closer than `link`.

    Open3D's DBSCAN with one point per core is exactly the connected components of that radius graph.
    """
    import open3d as o3d

    if not len(points):
        return np.zeros(0, np.int64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    return np.asarray(pcd.cluster_dbscan(eps=float(link), min_points=1), np.int64)
