"""Slow, obviously correct NumPy twins of the Numba kernels in `efem_np.nn._kernels`.

Each function builds what the kernel avoids building (full distance rows, explicit edge
features) so that a test can compare the two with assert_allclose.
"""

import numpy as np

EPS = 1e-12


def farthest_point_sampling(xyz, m):
    xyz = np.asarray(xyz, dtype=np.float64)
    out = np.zeros((xyz.shape[0], m), dtype=np.int64)
    for b in range(xyz.shape[0]):
        best = np.full(xyz.shape[1], np.inf)
        cur = 0
        for s in range(m):
            out[b, s] = cur
            best = np.minimum(best, ((xyz[b] - xyz[b, cur]) ** 2).sum(-1))
            cur = int(np.argmax(best))
    return out


def knn_from_gram(gram, sq_dst, sq_src, k):
    dist = sq_dst[:, None] + sq_src[None, :] - 2.0 * gram
    return np.argsort(dist, axis=-1, kind="stable")[:, :k]


def vn_leaky_relu(o, d, slope):
    """o, d: (..., 3, C). Leaky ReLU of o along the unit direction of d."""
    d_hat = d / np.maximum(np.linalg.norm(d, axis=-2, keepdims=True), EPS)
    a = (o * d_hat).sum(-2, keepdims=True)
    return o - a * d_hat + np.where(a >= 0, a, slope * a) * d_hat


def edge_lna(src_lin, dst_lin, src_dir, dst_dir, nbr, slope):
    b_idx = np.arange(nbr.shape[0])[:, None, None]
    o = src_lin[b_idx, nbr] + dst_lin[:, :, None]          # (B, Nd, K, 3, C)
    d = src_dir[b_idx, nbr] + dst_dir[:, :, None]
    return vn_leaky_relu(o, d, slope)


def edge_lna_mean(*args):
    return edge_lna(*args).mean(axis=2)


def first_edge_lna_mean(xyz, nbr, weight, dir_weight, slope):
    """Builds the (B, N, K, 3 channels, 3) edge features of the first layer explicitly."""
    b_idx = np.arange(nbr.shape[0])[:, None, None]
    x_i = np.broadcast_to(xyz[:, :, None, :], nbr.shape + (3,))
    x_j = xyz[b_idx, nbr]
    x_hat = x_i / np.maximum(np.linalg.norm(x_i, axis=-1, keepdims=True), EPS)
    y = np.stack([np.cross(x_hat, x_j), x_j - x_i, x_i], axis=-1)   # (B, N, K, xyz, channel)
    return vn_leaky_relu(y @ weight.T, y @ dir_weight.T, slope).mean(axis=2)


def bias_relu(u, bias):
    """Returns (u + bias, relu(u + bias)) instead of writing in place."""
    v = u + bias
    return v, np.maximum(v, 0)


def residual_bias_relu(h, v, bias):
    x = h + v + bias
    return x, np.maximum(x, 0)


def mask_positive(g, pre):
    return g * (pre > 0)


def add_masked(acc, g, pre):
    return acc + g * (pre > 0)


def winding_number(vertices, faces, points):
    """Exact generalised winding number: Σ solid angles / 4π (Van Oosterom & Strackee), all triangles."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]        # (F, 3, 3)
    out = np.empty(len(points))
    for i, p in enumerate(np.asarray(points, dtype=np.float64)):
        a, b, c = (tri[:, k] - p for k in range(3))
        la, lb, lc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", b, c) * la
               + np.einsum("ij,ij->i", c, a) * lb)
        out[i] = np.sum(2.0 * np.arctan2(num, den)) / (4.0 * np.pi)
    return out
