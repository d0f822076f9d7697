"""Vector Neuron primitives in NumPy.

Layout: a VN feature is an array ``(..., 3, C)``: the xyz axis second to last and the C vector
channels last, so that every VN linear layer is a single 2-D BLAS matmul over the flattened
leading axes. (The authors' torch layout is ``[B, C, 3, N, K]``; `efem_np.train.model` keeps it.)

Weights are ``(out, in)`` matrices as in torch; a VN linear layer computes ``out_c = Σ_d W[c, d] v_d``
on each coordinate. There are no biases anywhere in the encoder: together with the degree-1
homogeneous leaky ReLU this is what makes the features scale-equivariant.
"""

from __future__ import annotations

import numpy as np

from ._kernels import NORM_EPS

__all__ = ["matmul_last", "vec_linear", "vec_activation", "vec_lna", "channel_equi_normalize",
           "vec_resblock"]


def matmul_last(x: np.ndarray, weight_t: np.ndarray) -> np.ndarray:
    """``x @ weight_t`` over the last axis as ONE 2-D matmul.

    NumPy's ``matmul`` on a stacked array calls BLAS once per trailing matrix, which for VN
    features of shape (B, N, 3, C) means thousands of tiny 3×C products; flattening first gives
    one large GEMM.
    """
    x2 = np.ascontiguousarray(x).reshape(-1, x.shape[-1])
    return (x2 @ weight_t).reshape(x.shape[:-1] + (weight_t.shape[1],))


def vec_linear(x: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """VN linear layer: (..., 3, C_in) → (..., 3, C_out) with `weight` (C_out, C_in)."""
    return matmul_last(x, weight.T)


def vec_activation(q: np.ndarray, dir_weight: np.ndarray, slope: float,
                   direction: np.ndarray | None = None) -> np.ndarray:
    """VN leaky ReLU with a learned direction.

    k = U q (U = `dir_weight`, (C, C) or (1, C) when shared by all channels), k̂ = k / ‖k‖; the
    component a = ⟨q, k̂⟩ along k̂ goes through a leaky ReLU, the orthogonal part is kept:
    out = q + (leaky(a) − a) k̂. `direction` may pass a precomputed U q.
    """
    k = vec_linear(q, dir_weight) if direction is None else direction
    norm = np.sqrt(np.sum(k * k, axis=-2, keepdims=True))
    k_hat = k / np.maximum(norm, NORM_EPS)
    a = np.sum(q * k_hat, axis=-2, keepdims=True)
    return q + (slope - 1.0) * np.minimum(a, 0) * k_hat


def vec_lna(x: np.ndarray, lin_weight: np.ndarray, dir_weight: np.ndarray, slope: float) -> np.ndarray:
    """VN linear then VN leaky ReLU; the direction is computed from the linear OUTPUT (as EFEM)."""
    return vec_activation(vec_linear(x, lin_weight), dir_weight, slope)


def channel_equi_normalize(x: np.ndarray) -> np.ndarray:
    """Divide by the Frobenius norm over channels and xyz, keeping each channel's direction.

    ``x_c / ‖x_c‖ · ‖x_c‖ / sqrt(Σ_c ‖x_c‖²)`` with torch's 1e-12 floors: rotation-equivariant and
    scale-invariant (EFEM's "scale normalisation").
    """
    norm_c = np.sqrt(np.sum(x * x, axis=-2, keepdims=True))
    direction = x / np.maximum(norm_c, NORM_EPS)
    total = np.sqrt(np.sum(norm_c * norm_c, axis=-1, keepdims=True))
    return direction * (norm_c / np.maximum(total, NORM_EPS))


def vec_resblock(x: np.ndarray, params: dict, prefix: str, slope: float) -> np.ndarray:
    """VN residual block: act2(shortcut(x) + lin1(LNA(x))), shortcut the identity when widths match."""
    h = vec_lna(x, params[f"{prefix}.fc0.lin.weight"], params[f"{prefix}.fc0.act.lin_dir.weight"], slope)
    dx = vec_linear(h, params[f"{prefix}.lin1.weight"])
    shortcut_key = f"{prefix}.shortcut.weight"
    shortcut = vec_linear(x, params[shortcut_key]) if shortcut_key in params else x
    return vec_activation(shortcut + dx, params[f"{prefix}.act2.lin_dir.weight"], slope)
