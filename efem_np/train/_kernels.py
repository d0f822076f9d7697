"""Numba kernels for training: the edge convolutions of the encoder, forward AND backward.

An edge convolution of the encoder (a VN linear + VN leaky ReLU on every edge of the kNN graph,
averaged over the K neighbours) is where a plain torch implementation spends most of a training
step: autograd keeps a dozen (B, C, 3, N, K) temporaries alive and walks each one several times.
These kernels do one pass over the edges, with everything of an edge in registers, and recompute
the edge values in the backward pass instead of storing them (nothing of size K is ever kept).

Two kernel pairs:

- `edge_lna_mean_fwd` / `edge_lna_mean_bwd` (layers i >= 1). The caller multiplies every point
  once: with ``W = [W1 | W2]`` acting on ``[f_j − f_i, f_i]`` and U the direction matrix,
  ``src = f_src·[W1; U W1]ᵀ`` and ``dst = f_dst·[W2 − W1; U (W2 − W1)]ᵀ`` (exact algebra, K times
  fewer matmul FLOPs than forming edge features). An edge (i, j) then has the linear output
  ``q = src_j[:C] + dst_i[:C]`` and the direction ``k = src_j[C:] + dst_i[C:]``.
- `first_edge_lna_mean_fwd` / `first_edge_lna_mean_bwd` (layer 0): edge channels
  ``[x̂_i × x_j, x_j − x_i, x_i]`` formed explicitly from the coordinates, weights ``W`` and ``U W``.

The VN leaky ReLU of one channel is ``out = q + (slope − 1)·min(a, 0)·k̂`` with
``k̂ = k / max(‖k‖, 1e-12)`` and ``a = ⟨q, k̂⟩``. Its derivative follows torch's conventions for
the same expression (`efem_np.train.model.VecActivation`): at ``a == 0`` the leaky branch, and
below the 1e-12 clamp ``k̂ = k / 1e-12`` is linear in k.

Layout is channels last, as in `efem_np.nn`: features ``(B, N, 3, C)``, neighbour indices
``(B, N_dst, K)``. The kernels are serial, cached and release the GIL; `run_batch_pieces` splits
the batch over threads in pieces that never depend on the thread count, so results (weight
gradients included: partial sums per piece, added in piece order) are bitwise reproducible.
"""

from __future__ import annotations

import os

import numba
import numpy as np

from .._parallel import default_threads, run_pieces

__all__ = ["NORM_EPS", "make_consts", "edge_lna_mean_fwd", "edge_lna_mean_bwd", "first_edge_lna_mean_fwd",
           "first_edge_lna_mean_bwd", "run_batch_pieces", "using_threads"]

_JIT = dict(cache=True, nogil=True, fastmath=False)

NORM_EPS = 1e-12


def make_consts(dtype, slope: float, k: int) -> np.ndarray:
    """The kernels' scalars in the working dtype: ``[slope − 1, 1 − slope, 1/K, eps, 0]``.

    Passing them as an array of the data's dtype keeps float32 kernels in float32 (a Python float
    would promote every expression that touches it to float64 and halve the SIMD width).
    """
    return np.array([slope - 1.0, 1.0 - slope, 1.0 / k, NORM_EPS, 0.0], dtype=dtype)


@numba.njit(**_JIT)
def _act_mean_add(q0, q1, q2, k0, k1, k2, sm1, inv_k, eps, zero, out, b, n, c):
    """out[b, n, :, c] += inv_k · VN-LeakyReLU(q along k): one edge's share of the mean."""
    nrm = max(np.sqrt(k0 * k0 + k1 * k1 + k2 * k2), eps)
    h0 = k0 / nrm
    h1 = k1 / nrm
    h2 = k2 / nrm
    a = q0 * h0 + q1 * h1 + q2 * h2
    f = sm1 * min(a, zero)
    out[b, n, 0, c] += inv_k * (q0 + f * h0)
    out[b, n, 1, c] += inv_k * (q1 + f * h1)
    out[b, n, 2, c] += inv_k * (q2 + f * h2)


@numba.njit(**_JIT)
def edge_lna_mean_fwd(src, dst, nbr, consts, out):
    """out += mean over the K neighbours of VN-LeakyReLU(q along k).

    src (B, Ns, 3, 2C), dst (B, Nd, 3, 2C), nbr (B, Nd, K) int64, out (B, Nd, 3, C) (zeroed by the
    caller, accumulated into).
    """
    b_count, nd, k_count = nbr.shape
    c_count = out.shape[3]
    sm1, inv_k, eps, zero = consts[0], consts[2], consts[3], consts[4]
    for b in range(b_count):
        for n in range(nd):
            for s in range(k_count):
                j = nbr[b, n, s]
                for c in range(c_count):
                    _act_mean_add(src[b, j, 0, c] + dst[b, n, 0, c], src[b, j, 1, c] + dst[b, n, 1, c],
                                  src[b, j, 2, c] + dst[b, n, 2, c],
                                  src[b, j, 0, c_count + c] + dst[b, n, 0, c_count + c],
                                  src[b, j, 1, c_count + c] + dst[b, n, 1, c_count + c],
                                  src[b, j, 2, c_count + c] + dst[b, n, 2, c_count + c],
                                  sm1, inv_k, eps, zero, out, b, n, c)


@numba.njit(**_JIT)
def edge_lna_mean_bwd(src, dst, nbr, consts, gout, gsrc, gdst):
    """Gradients of `edge_lna_mean_fwd`: gsrc (B, Ns, 3, 2C) and gdst (B, Nd, 3, 2C) += ∂L/∂·.

    gout (B, Nd, 3, C) is ∂L/∂out. gsrc and gdst are zeroed by the caller. Each edge's gradients
    go to a local buffer first (a branch-free loop over channels that vectorises), then are added
    to the neighbour's row of gsrc and to a running sum for the destination point.
    """
    b_count, nd, k_count = nbr.shape
    c_count = gout.shape[3]
    om, inv_k = consts[1], consts[2]
    tmp = np.empty((3, 2 * c_count), dtype=gsrc.dtype)
    acc = np.empty((3, 2 * c_count), dtype=gsrc.dtype)
    for b in range(b_count):
        for n in range(nd):
            acc[:] = 0
            for s in range(k_count):
                j = nbr[b, n, s]
                _edge_grad(src, dst, gout, b, n, j, c_count, inv_k, consts, tmp)
                for x in range(3):
                    for c in range(2 * c_count):
                        gsrc[b, j, x, c] += tmp[x, c]
                        acc[x, c] += tmp[x, c]
            for x in range(3):
                for c in range(2 * c_count):
                    gdst[b, n, x, c] += acc[x, c]


@numba.njit(**_JIT)
def _edge_grad(src, dst, gout, b, n, j, c_count, inv_k, consts, tmp):
    """∂L/∂q (tmp[:, :C]) and ∂L/∂k (tmp[:, C:]) of one edge, from ∂L/∂out = gout[b, n] / K."""
    for c in range(c_count):
        cc = c_count + c
        q0 = src[b, j, 0, c] + dst[b, n, 0, c]
        q1 = src[b, j, 1, c] + dst[b, n, 1, c]
        q2 = src[b, j, 2, c] + dst[b, n, 2, c]
        k0 = src[b, j, 0, cc] + dst[b, n, 0, cc]
        k1 = src[b, j, 1, cc] + dst[b, n, 1, cc]
        k2 = src[b, j, 2, cc] + dst[b, n, 2, cc]
        g0 = gout[b, n, 0, c] * inv_k
        g1 = gout[b, n, 1, c] * inv_k
        g2 = gout[b, n, 2, c] * inv_k
        _act_grad(q0, q1, q2, k0, k1, k2, g0, g1, g2, consts, tmp, c, cc)


@numba.njit(**_JIT)
def _act_grad(q0, q1, q2, k0, k1, k2, g0, g1, g2, consts, tmp, c, cc):
    """Backward of out = q + (slope − 1)·min(⟨q, k̂⟩, 0)·k̂ for one channel, branch-free.

    Writes ∂L/∂q to tmp[:, c] and ∂L/∂k to tmp[:, cc] (`consts`: see `make_consts`).
    """
    om, eps, zero = consts[1], consts[3], consts[4]
    raw = np.sqrt(k0 * k0 + k1 * k1 + k2 * k2)
    nrm = max(raw, eps)
    h0 = k0 / nrm
    h1 = k1 / nrm
    h2 = k2 / nrm
    a = q0 * h0 + q1 * h1 + q2 * h2
    # out = q − sf·a·k̂ with sf = 1 − slope on the leaky side (a <= 0, torch's convention), else 0
    sf = om if not a > zero else zero
    gh = h0 * g0 + h1 * g1 + h2 * g2
    tmp[0, c] = g0 - sf * gh * h0
    tmp[1, c] = g1 - sf * gh * h1
    tmp[2, c] = g2 - sf * gh * h2
    # ∂L/∂k̂ = −sf (⟨k̂, g⟩ q + a g); through k̂ = k / max(‖k‖, eps): project out k̂ unless clamped
    u0 = -sf * (gh * q0 + a * g0)
    u1 = -sf * (gh * q1 + a * g1)
    u2 = -sf * (gh * q2 + a * g2)
    uh = u0 * h0 + u1 * h1 + u2 * h2
    uh = uh if raw > eps else zero
    tmp[0, cc] = (u0 - uh * h0) / nrm
    tmp[1, cc] = (u1 - uh * h1) / nrm
    tmp[2, cc] = (u2 - uh * h2) / nrm


@numba.njit(**_JIT)
def _first_edge(xyz, b, n, j, y, eps):
    """Edge channels [x̂_i × x_j, x_j − x_i, x_i] of edge (n → j) into y (3 channels, 3 xyz).

    Returns (‖x_i‖ before the clamp, the clamped norm).
    """
    xi0, xi1, xi2 = xyz[b, n, 0], xyz[b, n, 1], xyz[b, n, 2]
    raw = np.sqrt(xi0 * xi0 + xi1 * xi1 + xi2 * xi2)
    nrm = max(raw, eps)
    h0, h1, h2 = xi0 / nrm, xi1 / nrm, xi2 / nrm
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
    return raw, nrm


@numba.njit(**_JIT)
def _first_edge_qk(y, w_t, u_t, c_count, qk):
    """q (qk[:, :C]) and k (qk[:, C:]) of one layer-0 edge: weights transposed (3, C)."""
    for x in range(3):
        y0, y1, y2 = y[0, x], y[1, x], y[2, x]
        for c in range(c_count):
            qk[x, c] = w_t[0, c] * y0 + w_t[1, c] * y1 + w_t[2, c] * y2
            qk[x, c_count + c] = u_t[0, c] * y0 + u_t[1, c] * y1 + u_t[2, c] * y2


@numba.njit(**_JIT)
def first_edge_lna_mean_fwd(xyz, nbr, w_t, u_t, consts, out):
    """Layer 0: out (B, N, 3, C) += mean over neighbours of VN-LNA of the edge channels.

    xyz (B, N, 3) centred points (source = destination), nbr (B, N, K), w_t (3, C) the transposed
    linear weight, u_t (3, C) = (U·W)ᵀ.
    """
    b_count, n_count, k_count = nbr.shape
    c_count = w_t.shape[1]
    sm1, inv_k, eps, zero = consts[0], consts[2], consts[3], consts[4]
    y = np.empty((3, 3), dtype=xyz.dtype)
    qk = np.empty((3, 2 * c_count), dtype=xyz.dtype)
    for b in range(b_count):
        for n in range(n_count):
            for s in range(k_count):
                _first_edge(xyz, b, n, nbr[b, n, s], y, eps)
                _first_edge_qk(y, w_t, u_t, c_count, qk)
                for c in range(c_count):
                    _act_mean_add(qk[0, c], qk[1, c], qk[2, c], qk[0, c_count + c], qk[1, c_count + c],
                                  qk[2, c_count + c], sm1, inv_k, eps, zero, out, b, n, c)


@numba.njit(**_JIT)
def first_edge_lna_mean_bwd(xyz, nbr, w_t, u_t, consts, gout, gxyz, gw_t, gu_t, want_xyz):
    """Gradients of `first_edge_lna_mean_fwd`.

    gw_t, gu_t (3, C) float64 (transposed, as the weights) and, if `want_xyz`, gxyz (B, N, 3) are
    accumulated into (zeroed by the caller).
    """
    b_count, n_count, k_count = nbr.shape
    c_count = w_t.shape[1]
    om, inv_k = consts[1], consts[2]
    y = np.empty((3, 3), dtype=xyz.dtype)
    qk = np.empty((3, 2 * c_count), dtype=xyz.dtype)
    tmp = np.empty((3, 2 * c_count), dtype=xyz.dtype)
    gy = np.empty((3, 3), dtype=np.float64)
    for b in range(b_count):
        for n in range(n_count):
            for s in range(k_count):
                j = nbr[b, n, s]
                raw_i, nrm_i = _first_edge(xyz, b, n, j, y, consts[3])
                _first_edge_qk(y, w_t, u_t, c_count, qk)
                for c in range(c_count):
                    cc = c_count + c
                    _act_grad(qk[0, c], qk[1, c], qk[2, c], qk[0, cc], qk[1, cc], qk[2, cc],
                              gout[b, n, 0, c] * inv_k, gout[b, n, 1, c] * inv_k, gout[b, n, 2, c] * inv_k,
                              consts, tmp, c, cc)
                for m in range(3):
                    y0, y1, y2 = y[m, 0], y[m, 1], y[m, 2]
                    for c in range(c_count):
                        cc = c_count + c
                        gw_t[m, c] += tmp[0, c] * y0 + tmp[1, c] * y1 + tmp[2, c] * y2
                        gu_t[m, c] += tmp[0, cc] * y0 + tmp[1, cc] * y1 + tmp[2, cc] * y2
                if not want_xyz:
                    continue
                for m in range(3):
                    for x in range(3):
                        v = 0.0
                        for c in range(c_count):
                            v += w_t[m, c] * tmp[x, c] + u_t[m, c] * tmp[x, c_count + c]
                        gy[m, x] = v
                xi0, xi1, xi2 = xyz[b, n, 0], xyz[b, n, 1], xyz[b, n, 2]
                xj0, xj1, xj2 = xyz[b, j, 0], xyz[b, j, 1], xyz[b, j, 2]
                h0, h1, h2 = xi0 / nrm_i, xi1 / nrm_i, xi2 / nrm_i
                c0, c1, c2 = gy[0, 0], gy[0, 1], gy[0, 2]
                # y0 = x̂_i × x_j: ∂/∂x_j = gy0 × x̂_i, ∂/∂x̂_i = x_j × gy0
                gxyz[b, j, 0] += (c1 * h2 - c2 * h1) + gy[1, 0]
                gxyz[b, j, 1] += (c2 * h0 - c0 * h2) + gy[1, 1]
                gxyz[b, j, 2] += (c0 * h1 - c1 * h0) + gy[1, 2]
                e0 = xj1 * c2 - xj2 * c1
                e1 = xj2 * c0 - xj0 * c2
                e2 = xj0 * c1 - xj1 * c0
                eh = e0 * h0 + e1 * h1 + e2 * h2
                eh = eh if raw_i > consts[3] else consts[4]
                gxyz[b, n, 0] += (e0 - eh * h0) / nrm_i - gy[1, 0] + gy[2, 0]
                gxyz[b, n, 1] += (e1 - eh * h1) / nrm_i - gy[1, 1] + gy[2, 1]
                gxyz[b, n, 2] += (e2 - eh * h2) / nrm_i - gy[1, 2] + gy[2, 2]


# -- threads ---------------------------------------------------------------------------------------


_THREADS = None  # set by `using_threads`; None: `efem_np._parallel.default_threads()`


def _threads() -> int:
    if _THREADS is not None:
        return _THREADS
    return default_threads()


class using_threads:
    """Context manager: the kernels split batches over `n` threads inside it (None: the default)."""

    def __init__(self, n: int | None):
        self.n = None if n is None else max(1, int(n))

    def __enter__(self):
        global _THREADS
        self.before, _THREADS = _THREADS, self.n if self.n is not None else _THREADS
        return self

    def __exit__(self, *exc):
        global _THREADS
        _THREADS = self.before
        return False


def run_batch_pieces(fn, batch: int, piece: int = 1) -> list:
    """``[fn(slice) for slice in pieces of the batch]`` over threads; the pieces never depend on
    the thread count (``EFEM_NP_THREADS`` or the usable cores), so neither do the results."""
    pieces = [slice(s, min(s + piece, batch)) for s in range(0, batch, piece)]
    threads = min(_threads(), len(pieces))
    if threads <= 1 or os.environ.get("NUMBA_DISABLE_JIT") == "1":
        return [fn(p) for p in pieces]
    return run_pieces(fn, pieces, threads)
