"""The ``inner`` SDF decoder and its analytic gradient with respect to the query point.

For a query x and latent Θ = (z_so3, z_inv, s, t) (docs/method.md §1.4):

    q = (x − t) / s
    input = [⟨z_so3_c, q⟩ for c in 1..C,  ‖q‖,  z_inv]        (2C + 1 values)
    h = fc_in(input);  h += fc_1(relu(fc_0(relu(h)))) per block;  sdf = fc_out(relu(h))

The SDF is in canonical units (not multiplied by s); negative inside.

Two exact rearrangements make this cheap: fc_in's C columns acting on ⟨z_so3, q⟩ collapse, per
shape, to a 3 → H matrix A = W_inner · z_so3 (so the widest layer costs 3 instead of 2C + 1
multiply-adds per output), and its z_inv columns to a per-shape bias. The gradient is ordinary
reverse-mode differentiation through the ReLU MLP, written out by hand.

Queries are *packed*: all proposals' queries in one (T, 3) array with CSR `offsets`, so proposals of
different sizes share the large matmuls of the ResNet blocks.
"""

from __future__ import annotations

import numpy as np

from .._parallel import run_pieces
from ..config import NetworkConfig
from . import _kernels
from .encoder import Latent

__all__ = ["Decoder"]

# Rows per chunk of the MLP: large enough for efficient GEMMs, small enough that the activations
# of one chunk stay in cache between the matmul and the elementwise passes (tools/bench_network.py
# compares chunk sizes).
DEFAULT_CHUNK = 1024


class Decoder:
    """The SDF decoder of a shape prior, ready to run.

    Parameters
    ----------
    params : mapping of name → array
        At least the ``decoder.*`` arrays of `efem_np.nn.params.parameter_shapes(config)`.
    config : NetworkConfig
    dtype : float32 (default) or float64
    chunk : int
        Queries per MLP chunk (memory per thread ≈ chunk × hidden × (2 × blocks + 2) values).
    threads : int, optional
        Threads that evaluate chunks in parallel (default: the cores available; see
        `efem_np._parallel`). Results are identical for every value.
    """

    def __init__(self, params, config: NetworkConfig, dtype=np.float32, chunk: int = DEFAULT_CHUNK,
                 threads: int | None = None):
        self.config = config
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise ValueError(f"The parameter `dtype` must be float32 or float64; got {self.dtype}")
        if int(chunk) < 1:
            raise ValueError(f"The parameter `chunk` must be >= 1; got {chunk}")
        self.chunk = int(chunk)
        self.threads = threads
        c = config.c_dim
        cast = lambda a: np.ascontiguousarray(np.asarray(a, dtype=np.float64), dtype=self.dtype)  # noqa: E731
        w_in = np.asarray(params["decoder.fc_in.weight"], dtype=np.float64)
        self._w_inner = w_in[:, :c]                                  # (H, C), kept in float64
        self._w_len = cast(w_in[:, c])                               # (H,)
        self._w_inv = w_in[:, c + 1:]                                # (H, C)
        self._b_in = np.asarray(params["decoder.fc_in.bias"], dtype=np.float64)
        self._blocks = []
        for b in range(config.decoder_blocks):
            w0 = params[f"decoder.block{b}.fc_0.weight"]
            w1 = params[f"decoder.block{b}.fc_1.weight"]
            self._blocks.append((cast(np.asarray(w0).T), cast(params[f"decoder.block{b}.fc_0.bias"]),
                                 cast(np.asarray(w1).T), cast(params[f"decoder.block{b}.fc_1.bias"]),
                                 cast(w0), cast(w1)))
        self._w_out = cast(np.asarray(params["decoder.fc_out.weight"])[0])   # (H,)
        self._b_out = float(np.asarray(params["decoder.fc_out.bias"])[0])

    # -- per-shape part of the first layer ---------------------------------------------------------
    def _shape_terms(self, latent: Latent):
        """Per shape: A (B, 3, H) with ⟨z_so3, q⟩·W_innerᵀ = q·A, and the bias (B, H)."""
        z = np.asarray(latent.z_so3, dtype=np.float64)                       # (B, C, 3)
        a = np.einsum("hc,bcx->bxh", self._w_inner, z)
        bias = np.asarray(latent.z_inv, dtype=np.float64) @ self._w_inv.T + self._b_in
        return a.astype(self.dtype), bias.astype(self.dtype)

    # -- public ----------------------------------------------------------------------------------
    def sdf(self, latent: Latent, x: np.ndarray, offsets: np.ndarray | None = None) -> np.ndarray:
        """Signed distance (canonical units) at query points.

        Parameters
        ----------
        latent : Latent of B shapes
        x : (B, M, 3), or packed (T, 3) with `offsets`
        offsets : (B + 1,) int, optional
            Packed layout: the queries of shape b are ``x[offsets[b]:offsets[b + 1]]``.

        Returns
        -------
        (B, M) or (T,) in this decoder's dtype.
        """
        return self._run(latent, x, offsets, grad=False)[0]

    def sdf_and_grad(self, latent: Latent, x: np.ndarray, offsets: np.ndarray | None = None,
                     band: float | None = None):
        """Signed distance and its exact gradient ∂sdf/∂x (world frame), same layouts as `sdf`.

        With `band`, the gradient is computed only where |sdf| ≤ `band` and is NaN elsewhere: the
        reverse pass, the larger part of the cost, then runs on those queries alone. The SDF and the
        gradients that are computed are the same as without it.

        Returns
        -------
        sdf : (B, M) or (T,)
        grad : (B, M, 3) or (T, 3)
        """
        if band is not None and not band >= 0:
            raise ValueError(f"The parameter `band` must be a number >= 0 or None; got {band!r}")
        return self._run(latent, x, offsets, grad=True, band=band)

    # -- implementation ----------------------------------------------------------------------------
    def _run(self, latent, x, offsets, grad, band=None):
        x = np.asarray(x)
        b_count = len(latent)
        if offsets is None:
            if x.ndim != 3 or x.shape[0] != b_count or x.shape[-1] != 3:
                raise ValueError(f"The parameter `x` must have shape (B={b_count}, M, 3); got {x.shape}")
            dense_shape = x.shape[:2]
            m = x.shape[1]
            x = x.reshape(-1, 3)
            offsets = np.arange(b_count + 1, dtype=np.int64) * m
        else:
            dense_shape = None
            offsets = np.asarray(offsets, dtype=np.int64)
            if x.ndim != 2 or x.shape[-1] != 3:
                raise ValueError(f"The parameter `x` must have shape (T, 3) when `offsets` is given; got {x.shape}")
            if (offsets.shape != (b_count + 1,) or offsets[0] != 0 or offsets[-1] != x.shape[0]
                    or np.any(np.diff(offsets) < 0)):
                raise ValueError(f"The parameter `offsets` must be non-decreasing, shape ({b_count + 1},), "
                                 f"from 0 to {x.shape[0]}; got shape {offsets.shape}")
        x = np.ascontiguousarray(x, dtype=self.dtype)
        total = x.shape[0]
        a_all, bias_all = self._shape_terms(latent)
        center = np.asarray(latent.center, dtype=self.dtype)
        inv_scale = (1.0 / np.asarray(latent.scale, dtype=np.float64)).astype(self.dtype)
        sdf = np.empty(total, dtype=self.dtype)
        g = np.empty((total, 3), dtype=self.dtype) if grad else None
        owner = np.repeat(np.arange(b_count), np.diff(offsets))

        def run_chunk(start):
            rows = slice(start, min(start + self.chunk, total))
            own = owner[rows]
            q = (x[rows] - center[own]) * inv_scale[own, None]
            norm = np.sqrt(np.einsum("ij,ij->i", q, q))
            h0 = self._first_layer(q, norm, own, a_all, bias_all)
            if not grad:
                sdf[rows] = self._mlp(h0, grad=False)
                return
            sdf[rows], g_h0, keep = self._mlp(h0, grad=True, band=band)
            g_rows = rows
            if keep is not None:
                g[rows.start + np.flatnonzero(~keep)] = np.nan
                g_rows = rows.start + np.flatnonzero(keep)
                own, q, norm = own[keep], q[keep], norm[keep]
            # Back through the first layer: q·A, ‖q‖·w_len, then q = (x − t)/s.
            gq = np.empty_like(q)
            for b, seg in _segments(own):
                gq[seg] = g_h0[seg] @ a_all[b].T
            unit = q / np.maximum(norm, np.finfo(self.dtype).tiny)[:, None]
            gq += (g_h0 @ self._w_len)[:, None] * unit
            g[g_rows] = gq * inv_scale[own, None]

        # Chunks are fixed by `chunk` alone and each is computed by one thread, so the result does
        # not depend on the number of threads.
        run_pieces(run_chunk, range(0, total, self.chunk), self.threads)
        if dense_shape is not None:
            sdf = sdf.reshape(dense_shape)
            if grad:
                g = g.reshape(dense_shape + (3,))
        return sdf, g

    def _first_layer(self, q, norm, own, a_all, bias_all):
        h0 = np.empty((q.shape[0], a_all.shape[-1]), dtype=self.dtype)
        for b, seg in _segments(own):
            np.matmul(q[seg], a_all[b], out=h0[seg])
            h0[seg] += bias_all[b]
        h0 += norm[:, None] * self._w_len
        return h0

    def _mlp(self, h, grad, band=None):
        """The ResNet blocks and fc_out on a chunk (R, H); with `grad`, also ∂sdf/∂h0.

        Every elementwise step is one fused pass (`_kernels`); with `grad`, each block keeps its
        input h and pre-activation u for the reverse pass. With `band`, the reverse pass runs on
        the rows with |sdf| ≤ band only: returns (sdf, ∂sdf/∂h0 of those rows, their mask), the
        mask being None without `band`.
        """
        relu = np.maximum(h, 0)
        saved = []
        for w0t, b0, w1t, b1, _, _ in self._blocks:
            u = relu @ w0t
            _kernels.bias_relu(u, b0, relu)
            v = relu @ w1t
            h_next = np.empty_like(h) if grad else h
            _kernels.residual_bias_relu(h, v, b1, h_next, relu)
            if grad:
                saved.append((h, u))
            h = h_next
        out = relu @ self._w_out + self._b_out
        if not grad:
            return out
        keep = None
        if band is not None:
            keep = np.abs(out) <= band
            if not keep.all():
                h = h[keep]
                saved = [(np.ascontiguousarray(h_in[keep]), np.ascontiguousarray(u[keep])) for h_in, u in saved]
            else:
                keep = None
        # Reverse pass: d sdf / d h for the final relu, then through each block (h += f(h)).
        gh = (h > 0) * self._w_out
        for (h_in, u), (_, _, _, _, w0, w1) in zip(reversed(saved), reversed(self._blocks)):
            gu = gh @ w1
            _kernels.mask_positive(gu, u)
            _kernels.add_masked(gh, gu @ w0, h_in)
        return out, gh, keep


def _segments(owner: np.ndarray):
    """(value, slice) for each run of equal values in a sorted owner array."""
    if owner.size == 0:
        return
    cuts = np.flatnonzero(np.diff(owner)) + 1
    starts = np.concatenate([[0], cuts])
    stops = np.concatenate([cuts, [owner.size]])
    for s, e in zip(starts, stops):
        yield int(owner[s]), slice(int(s), int(e))
