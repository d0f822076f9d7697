"""Numba kernels for the irregular parts of the network.

Dense layers are BLAS matmuls in `layers`, `encoder` and `decoder`; what stays here is what BLAS
cannot do: farthest point sampling, choosing the k nearest from a distance matrix, and the
gather-activate-pool step of an edge convolution. Each kernel has a slow, obviously correct NumPy
twin in ``tests/naive.py`` that the tests compare against.

The kernels are serial and cached (``cache=True``: a later process loads them in milliseconds).
They release the GIL, so callers may split a batch across threads.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["farthest_point_sampling", "knn_from_gram", "edge_lna_mean", "edge_lna", "first_edge_lna_mean",
           "bias_relu", "residual_bias_relu", "mask_positive", "add_masked"]

# One place for the compilation flags (stumpy's config.py idea). fastmath stays off: parity with
# the torch twin and bitwise determinism matter more here than the last few percent.
_JIT = dict(cache=True, nogil=True, fastmath=False)

# Smallest direction norm before dividing, as torch's F.normalize(eps=1e-12).
NORM_EPS = 1e-12


@numba.njit(**_JIT)
def farthest_point_sampling(xyz, m):
    """Indices of `m` farthest points per batch, starting at index 0.

    Parameters
    ----------
    xyz : (B, N, 3) float32 or float64
    m : int, 1 <= m <= N

    Returns
    -------
    (B, m) int64. Distances are squared Euclidean, accumulated in float64; on ties the lowest
    index wins (as ``argmax``).
    """
    b_count, n = xyz.shape[0], xyz.shape[1]
    out = np.empty((b_count, m), dtype=np.int64)
    best = np.empty(n, dtype=np.float64)
    for b in range(b_count):
        for i in range(n):
            best[i] = np.inf
        cur = 0
        for s in range(m):
            out[b, s] = cur
            cx = np.float64(xyz[b, cur, 0])
            cy = np.float64(xyz[b, cur, 1])
            cz = np.float64(xyz[b, cur, 2])
            arg = 0
            far = -1.0
            for i in range(n):
                dx = np.float64(xyz[b, i, 0]) - cx
                dy = np.float64(xyz[b, i, 1]) - cy
                dz = np.float64(xyz[b, i, 2]) - cz
                d = dx * dx + dy * dy + dz * dz
                if d < best[i]:
                    best[i] = d
                if best[i] > far:
                    far = best[i]
                    arg = i
            cur = arg
    return out


@numba.njit(**_JIT)
def knn_from_gram(gram, sq_dst, sq_src, k):
    """The `k` nearest source points of each destination point, nearest first.

    Squared distances are formed on the fly as ``sq_dst[m] + sq_src[j] - 2 gram[m, j]`` from a Gram
    matrix the caller computed with BLAS, so no distance matrix is ever allocated.

    Parameters
    ----------
    gram : (M, N) float64, ``dst @ srcᵀ``
    sq_dst : (M,) float64, squared norms of the destination points
    sq_src : (N,) float64, squared norms of the source points
    k : int, 1 <= k <= N

    Returns
    -------
    (M, k) int64 column indices sorted by distance; equal distances keep index order.
    """
    m_count, n = gram.shape
    out = np.empty((m_count, k), dtype=np.int64)
    keys = np.empty(k, dtype=np.float64)
    idx = np.empty(k, dtype=np.int64)
    for m in range(m_count):
        # Insertion into a sorted list of the k best so far: k is small (16), N a few hundred.
        filled = 0
        base = sq_dst[m]
        for j in range(n):
            d = base + sq_src[j] - 2.0 * gram[m, j]
            if filled == k and d >= keys[k - 1]:
                continue
            pos = filled if filled < k else k - 1
            while pos > 0 and keys[pos - 1] > d:
                keys[pos] = keys[pos - 1]
                idx[pos] = idx[pos - 1]
                pos -= 1
            keys[pos] = d
            idx[pos] = j
            if filled < k:
                filled += 1
        for s in range(k):
            out[m, s] = idx[s]
    return out


@numba.njit(**_JIT)
def _activate_edge(o, d, slope, out, out_scale):
    """out += out_scale * VN-LeakyReLU(o along d) for one edge; o, d, out: (3, C)."""
    for c in range(o.shape[1]):
        d0, d1, d2 = d[0, c], d[1, c], d[2, c]
        norm = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if norm < NORM_EPS:
            norm = NORM_EPS
        d0 /= norm
        d1 /= norm
        d2 /= norm
        o0, o1, o2 = o[0, c], o[1, c], o[2, c]
        a = o0 * d0 + o1 * d1 + o2 * d2
        if a < 0:
            # leaky(a) - a = (slope - 1) a: only the component along the direction changes.
            f = (slope - 1.0) * a
            o0 += f * d0
            o1 += f * d1
            o2 += f * d2
        out[0, c] += out_scale * o0
        out[1, c] += out_scale * o1
        out[2, c] += out_scale * o2


@numba.njit(**_JIT)
def _gathered_edge(src_lin, dst_lin, src_dir, dst_dir, b, n, j, o, d):
    for x in range(3):
        for c in range(o.shape[1]):
            o[x, c] = src_lin[b, j, x, c] + dst_lin[b, n, x, c]
            d[x, c] = src_dir[b, j, x, c] + dst_dir[b, n, x, c]


@numba.njit(**_JIT)
def edge_lna_mean(src_lin, dst_lin, src_dir, dst_dir, nbr, slope):
    """Edge convolution with a VN linear + leaky ReLU, averaged over the neighbours.

    A VN linear layer on the edge feature [f_j - f_i, f_i] equals W1 f_j + (W2 - W1) f_i, so the
    caller multiplies each point once (``src_lin = f_src W1ᵀ``, ``dst_lin = f_dst (W2-W1)ᵀ``, and
    the same with the direction matrix U·W for ``*_dir``) and this kernel only gathers, adds,
    activates and averages: K times fewer matmul FLOPs than building the edge features.

    Parameters
    ----------
    src_lin, src_dir : (B, Ns, 3, C)
    dst_lin, dst_dir : (B, Nd, 3, C)
    nbr : (B, Nd, K) int64, indices into the source points
    slope : float, negative slope of the leaky ReLU

    Returns
    -------
    (B, Nd, 3, C), same dtype as `src_lin`.
    """
    b_count, nd, k = nbr.shape
    c_count = src_lin.shape[3]
    out = np.zeros((b_count, nd, 3, c_count), dtype=src_lin.dtype)
    o = np.empty((3, c_count), dtype=src_lin.dtype)
    d = np.empty((3, c_count), dtype=src_lin.dtype)
    inv_k = 1.0 / k
    for b in range(b_count):
        for n in range(nd):
            for s in range(k):
                _gathered_edge(src_lin, dst_lin, src_dir, dst_dir, b, n, nbr[b, n, s], o, d)
                _activate_edge(o, d, slope, out[b, n], inv_k)
    return out


@numba.njit(**_JIT)
def edge_lna(src_lin, dst_lin, src_dir, dst_dir, nbr, slope):
    """As `edge_lna_mean`, but returns every edge: (B, Nd, K, 3, C) (for attention layers)."""
    b_count, nd, k = nbr.shape
    c_count = src_lin.shape[3]
    out = np.zeros((b_count, nd, k, 3, c_count), dtype=src_lin.dtype)
    o = np.empty((3, c_count), dtype=src_lin.dtype)
    d = np.empty((3, c_count), dtype=src_lin.dtype)
    for b in range(b_count):
        for n in range(nd):
            for s in range(k):
                _gathered_edge(src_lin, dst_lin, src_dir, dst_dir, b, n, nbr[b, n, s], o, d)
                _activate_edge(o, d, slope, out[b, n, s], 1.0)
    return out


@numba.njit(**_JIT)
def first_edge_lna_mean(xyz, nbr, weight, dir_weight, slope):
    """The first layer's edge convolution, averaged over the neighbours.

    Edge channels are [x̂_i × x_j, x_j − x_i, x_i] (x̂_i = x_i / ‖x_i‖), formed explicitly: the
    difference of two nearby points is exact in floating point, whereas W·x_j − W·x_i is not.

    Parameters
    ----------
    xyz : (B, N, 3) centred points (source = destination in the first layer)
    nbr : (B, N, K) int64
    weight : (C, 3) the VN linear weight; dir_weight : (C, 3) = U·weight, the direction map
    slope : float

    Returns
    -------
    (B, N, 3, C)
    """
    b_count, n_count, k = nbr.shape
    c_count = weight.shape[0]
    out = np.zeros((b_count, n_count, 3, c_count), dtype=xyz.dtype)
    o = np.empty((3, c_count), dtype=xyz.dtype)
    d = np.empty((3, c_count), dtype=xyz.dtype)
    y = np.empty((3, 3), dtype=xyz.dtype)       # (edge channel, xyz)
    inv_k = 1.0 / k
    for b in range(b_count):
        for n in range(n_count):
            xi0, xi1, xi2 = xyz[b, n, 0], xyz[b, n, 1], xyz[b, n, 2]
            norm = np.sqrt(xi0 * xi0 + xi1 * xi1 + xi2 * xi2)
            if norm < NORM_EPS:
                norm = NORM_EPS
            h0, h1, h2 = xi0 / norm, xi1 / norm, xi2 / norm
            for s in range(k):
                j = nbr[b, n, s]
                xj0, xj1, xj2 = xyz[b, j, 0], xyz[b, j, 1], xyz[b, j, 2]
                y[0, 0] = h1 * xj2 - h2 * xj1
                y[0, 1] = h2 * xj0 - h0 * xj2
                y[0, 2] = h0 * xj1 - h1 * xj0
                y[1, 0] = xj0 - xi0
                y[1, 1] = xj1 - xi1
                y[1, 2] = xj2 - xi2
                y[2, 0] = xi0
                y[2, 1] = xi1
                y[2, 2] = xi2
                for x in range(3):
                    for c in range(c_count):
                        o[x, c] = weight[c, 0] * y[0, x] + weight[c, 1] * y[1, x] + weight[c, 2] * y[2, x]
                        d[x, c] = (dir_weight[c, 0] * y[0, x] + dir_weight[c, 1] * y[1, x]
                                   + dir_weight[c, 2] * y[2, x])
                _activate_edge(o, d, slope, out[b, n], inv_k)
    return out


# -- fused elementwise passes of the decoder MLP ------------------------------------------------------
# Each replaces two or three NumPy passes (and their temporaries) over a (R, H) chunk by one; the
# matmuls in between are BLAS. Rows × columns are walked in memory order.

@numba.njit(**_JIT)
def bias_relu(u, bias, relu_out):
    """u += bias (in place); relu_out = max(u, 0). u, relu_out: (R, H); bias: (H,)."""
    rows, cols = u.shape
    for r in range(rows):
        for c in range(cols):
            v = u[r, c] + bias[c]
            u[r, c] = v
            relu_out[r, c] = v if v > 0 else 0.0


@numba.njit(**_JIT)
def residual_bias_relu(h, v, bias, h_out, relu_out):
    """h_out = h + v + bias; relu_out = max(h_out, 0). All (R, H) but bias (H,); h_out may be h."""
    rows, cols = h.shape
    for r in range(rows):
        for c in range(cols):
            x = h[r, c] + v[r, c] + bias[c]
            h_out[r, c] = x
            relu_out[r, c] = x if x > 0 else 0.0


@numba.njit(**_JIT)
def mask_positive(g, pre):
    """g *= (pre > 0), in place: the ReLU's derivative applied to a gradient."""
    rows, cols = g.shape
    for r in range(rows):
        for c in range(cols):
            if not pre[r, c] > 0:
                g[r, c] = 0.0


@numba.njit(**_JIT)
def add_masked(acc, g, pre):
    """acc += g * (pre > 0), in place."""
    rows, cols = acc.shape
    for r in range(rows):
        for c in range(cols):
            if pre[r, c] > 0:
                acc[r, c] += g[r, c]
