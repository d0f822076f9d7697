"""Metrics shared by the evaluation scripts, the pictures and the tests."""

from __future__ import annotations

import numpy as np

__all__ = ["chamfer_l1"]


def chamfer_l1(a, b) -> float:
    """Symmetric Chamfer-L1 distance between two point sets: the mean of both directions.

    Parameters
    ----------
    a, b : (M, 3) and (P, 3) array_like
        Points, typically surface samples of a reconstruction and of its true shape.

    Returns
    -------
    float
        ``0.5 * (mean over a of the distance to the nearest point of b + the same from b to a)``,
        in the points' unit. Divide by the true shape's bounding-box diagonal for the
        scale-free figure the reconstruction reports give (in %, times 100).
    """
    from scipy.spatial import cKDTree

    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    return float(0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean()))
