"""Numba kernels of the solver.

`group_cells` is the grouping of the screened E-step (`estep.screened_sdf_and_grad`): which cube
of which proposal each query lies in. NumPy's ``unique`` does the same by sorting all T queries;
the kernel counts them into a small dense table per proposal instead, which is linear in T and
gives the same arrays. `estep._groups` is its NumPy twin, and the tests compare the two.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["group_cells"]

# A proposal's dense table may hold this many cells per query of the proposal (plus a floor)
# before the kernel sorts that proposal's keys instead: a tiny proposal scale spreads few queries
# over many cubes, and the table would be mostly empty.
_TABLE_PER_QUERY = 4
_TABLE_FLOOR = 1 << 16


@numba.njit(cache=True, nogil=True)
def group_cells(owner, ijk):
    """Groups of equal rows of ``[owner, ijk]``, as ``np.unique(..., return_index, return_inverse)``.

    Parameters
    ----------
    owner : (T,) int64, non-decreasing
    ijk : (T, 3) int64
        Integer cube coordinates. Within one owner, the product of the three coordinate spans
        must fit an int64 (the caller checks the whole array's).

    Returns
    -------
    first : (G,) int64
        The first row of each group, groups ordered by (owner, i, j, k).
    inverse : (T,) int64
        The group of every row.
    """
    t = owner.shape[0]
    first = np.empty(t, np.int64)
    inverse = np.empty(t, np.int64)
    groups = 0
    start = 0
    while start < t:
        stop = start + 1
        while stop < t and owner[stop] == owner[start]:
            stop += 1
        n = stop - start
        lo0, lo1, lo2 = ijk[start, 0], ijk[start, 1], ijk[start, 2]
        hi0, hi1, hi2 = lo0, lo1, lo2
        for r in range(start + 1, stop):
            lo0, hi0 = min(lo0, ijk[r, 0]), max(hi0, ijk[r, 0])
            lo1, hi1 = min(lo1, ijk[r, 1]), max(hi1, ijk[r, 1])
            lo2, hi2 = min(lo2, ijk[r, 2]), max(hi2, ijk[r, 2])
        s1, s2 = hi1 - lo1 + 1, hi2 - lo2 + 1
        size = (hi0 - lo0 + 1) * s1 * s2
        keys = np.empty(n, np.int64)
        for r in range(start, stop):
            keys[r - start] = ((ijk[r, 0] - lo0) * s1 + (ijk[r, 1] - lo1)) * s2 + (ijk[r, 2] - lo2)
        if size <= max(_TABLE_PER_QUERY * n, _TABLE_FLOOR):
            table = np.full(size, -1, np.int64)
            for r in range(n):          # rows in order: the first one seen is the group's first
                if table[keys[r]] < 0:
                    table[keys[r]] = start + r
            for c in range(size):       # cells in key order: the groups in np.unique's order
                if table[c] >= 0:
                    first[groups] = table[c]
                    table[c] = groups
                    groups += 1
            for r in range(n):
                inverse[start + r] = table[keys[r]]
        else:
            order = np.argsort(keys, kind="mergesort")   # stable: equal keys keep row order
            previous = -1
            for p in range(n):
                r = order[p]
                if p == 0 or keys[r] != previous:
                    first[groups] = start + r
                    groups += 1
                    previous = keys[r]
                inverse[start + r] = groups - 1
        start = stop
    return first[:groups].copy(), inverse
