"""Removal of small, duplicate and included proposals (docs/method.md §3.10).

- **small** ("termination"): fewer than ``min_proposal_size`` inlier points.
- **duplicates**: with B_k = {points of the neighbourhood with |sdf_k| < sdf_th}, proposals are
  visited in pool order; for a still-active i, every active j with IoU(B_i, B_j) ≥ iou_th (i
  itself included) forms its group, and only the group's member with the highest S1 stays active
  (ties: the first in pool order). Phase 1 runs it per prior, phase 2 across all priors.
- **inclusion** (phase 2): visited in pool order, an active i is removed when some other active j
  holds more than ``inclusion_th`` of B_i.
- **one surface, two instances** (after the last rejection; not in the authors' code): visited by
  confidence, an instance is removed when more than ``surface_overlap_th`` of its reconstructed
  surface lies within ``surface_overlap_tol`` (canonical units, times the larger of the two
  scales) of the surface of a more confident instance kept before it, and more than
  ``surface_overlap_points`` of its points are that instance's too; its mask then joins that
  instance's. Two solid objects cannot share most of their surface, so such a pair is one object
  fitted twice. The mask tests above cannot see this case: two fits of one tall mug that settle on
  its upper and lower parts share only part of their points (too few for either mask rule), while
  their reconstructions coincide.

Differences from the authors' code, on purpose: when every member of a group has S1 = 0 the
authors' ``argmax`` over all proposals re-activates proposal 0 even if it is not in the group;
here the group's first member stays.

The pairwise intersections come from one sparse product B·Bᵀ (scipy), so the cost is the number
of overlapping point pairs, not K² × N.
"""

from __future__ import annotations

import numpy as np

from .proposals import Pool

__all__ = ["remove_small", "mask_matrix", "duplicate_keep", "inclusion_keep", "surface_overlap_keep"]


def remove_small(pool: Pool, min_size: int) -> np.ndarray:
    """(K,) bool: proposals with at least `min_size` inliers."""
    return np.asarray(pool.inliers) >= int(min_size)


def mask_matrix(pools: list[Pool], sdf_th: float, n_points: int):
    """Sparse (ΣK, N) 0/1 matrix of the masks |sdf| < sdf_th of all pools, stacked in order."""
    from scipy.sparse import vstack

    from scipy.sparse import csr_matrix

    mats = [p.support.to_sparse((np.abs(p.sdf) < sdf_th).astype(np.float64), n_points) if len(p)
            else csr_matrix((0, n_points)) for p in pools]
    out = vstack(mats, format="csr")
    out.eliminate_zeros()
    return out


def _intersections(masks):
    inter = (masks @ masks.T).toarray()
    return inter, np.diag(inter).copy()


def duplicate_keep(masks, stationarity: np.ndarray, iou_th: float) -> np.ndarray:
    """(K,) bool: the proposals that survive duplicate removal (see the module docstring)."""
    k = masks.shape[0]
    active = np.ones(k, dtype=bool)
    if k < 2:
        return active
    inter, size = _intersections(masks)
    stationarity = np.asarray(stationarity, dtype=np.float64)
    for i in range(k):
        if not active[i]:
            continue
        iou = inter[i] / (size[i] + size - inter[i] + 1e-6)
        group = np.flatnonzero(active & (iou >= iou_th))
        if len(group) > 1:
            active[group] = False
            active[group[int(np.argmax(stationarity[group]))]] = True
    return active


def inclusion_keep(masks, active: np.ndarray, inclusion_th: float) -> np.ndarray:
    """(K,) bool: `active` minus the proposals mostly contained in another active one."""
    active = np.asarray(active, dtype=bool).copy()
    k = masks.shape[0]
    if k < 2:
        return active
    inter, size = _intersections(masks)
    for i in range(k):
        if not active[i]:
            continue
        ratio = inter[i] / (size[i] + 1e-6)
        ratio[i] = 0.0
        if np.any(ratio[active] > inclusion_th):
            active[i] = False
    return active


def surface_overlap_keep(surfaces, scales, scores, overlap_th: float, tol: float, masks=None,
                         points_th: float = 0.0):
    """The instances kept by the one-surface rule (see the module docstring).

    Parameters
    ----------
    surfaces : list of (V_k, 3) arrays
        Points on each instance's reconstructed surface, world frame (the mesh vertices: marching
        cubes spaces them evenly). An empty one is never removed and removes nothing.
    scales : (K,) float
        World size of one canonical unit of each instance.
    scores : (K,) float
        Confidences; ties keep the earlier instance.
    overlap_th, tol : float
        Share of the surface, and distance in canonical units.
    masks : list of sorted unique int arrays, optional
        Each instance's scene points.
    points_th : float
        With `masks`, a pair is one object only if also more than this share of the weaker
        instance's points are the stronger one's: thin-walled objects that touch, a bowl nested
        in a bowl, have surfaces a wall's thickness apart, but each sees its own points.

    Returns
    -------
    keep : (K,) bool
    into : (K,) int
        For a removed instance, the kept one its surface lies on; −1 for kept ones.
    """
    from scipy.spatial import cKDTree

    k = len(surfaces)
    keep = np.ones(k, dtype=bool)
    into = np.full(k, -1, dtype=np.int64)
    if k < 2 or overlap_th >= 1.0:
        return keep, into
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    boxes = [(v.min(axis=0), v.max(axis=0)) if len(v) else None for v in surfaces]
    trees: dict = {}
    kept: list = []
    for i in order:
        if boxes[i] is None:
            continue
        for j in kept:
            dist = tol * max(float(scales[i]), float(scales[j]))
            lo, hi = boxes[i]
            if np.any(lo > boxes[j][1] + dist) or np.any(hi < boxes[j][0] - dist):
                continue
            if masks is not None and points_th > 0:
                common = len(np.intersect1d(masks[i], masks[j], assume_unique=True))
                if common <= points_th * max(len(masks[i]), 1):
                    continue
            if j not in trees:
                trees[j] = cKDTree(surfaces[j])
            gap, _ = trees[j].query(surfaces[i], distance_upper_bound=dist)   # inf beyond `dist`
            if np.mean(np.isfinite(gap)) > overlap_th:
                keep[i], into[i] = False, j
                break
        if keep[i]:
            kept.append(i)
    return keep, into
