"""VN-DGCNN encoder (optionally with VN attention) and the heads that give the latent Θ.

For each layer i (docs/method.md §1.3): farthest point sampling at the down-sampling layers, a kNN graph
in the current feature space, an edge convolution (VN linear + leaky ReLU on [f_j − f_i, f_i], or
[x̂_i × x_j, x_j − x_i, x_i] in the first layer) pooled by the mean or by VN attention, and a global
residual convolution with the mean feature. The heads turn the pooled feature into
Θ = (z_so3, z_inv, scale, centre).

Everything is exact arithmetic rearranged for speed: the edge linear map W·[f_j − f_i, f_i] is
evaluated as W1·f_j + (W2 − W1)·f_i once per point instead of once per edge (see
`_kernels.edge_lna_mean`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._parallel import run_pieces
from ..config import NetworkConfig
from . import _kernels
from .layers import channel_equi_normalize, matmul_last, vec_activation, vec_lna, vec_resblock

__all__ = ["Latent", "Encoder"]


@dataclass(frozen=True)
class Latent:
    """The SIM(3) latent Θ of a batch of shapes (proposals).

    Attributes
    ----------
    z_so3 : (B, C, 3)
        Rotation-equivariant code (unit Frobenius norm per shape); rotates with the input.
    z_inv : (B, C)
        SIM(3)-invariant code.
    scale : (B,)
        Object scale s: multiplies by σ when the input is scaled by σ.
    center : (B, 3)
        Object centre t in the input frame.
    """

    z_so3: np.ndarray
    z_inv: np.ndarray
    scale: np.ndarray
    center: np.ndarray

    def __len__(self) -> int:
        return self.z_so3.shape[0]

    def __getitem__(self, index) -> "Latent":
        if isinstance(index, (int, np.integer)):
            index = slice(index, index + 1) if index != -1 else slice(-1, None)
        return Latent(self.z_so3[index], self.z_inv[index], self.scale[index], self.center[index])

    @property
    def dtype(self):
        return self.z_so3.dtype

    def astype(self, dtype) -> "Latent":
        return Latent(*(np.asarray(a, dtype=dtype) for a in (self.z_so3, self.z_inv, self.scale, self.center)))

    @staticmethod
    def concatenate(latents) -> "Latent":
        latents = list(latents)
        return Latent(*(np.concatenate([getattr(l, f) for l in latents])
                        for f in ("z_so3", "z_inv", "scale", "center")))

    def transformed(self, rotation=None, scale: float = 1.0, translation=None) -> "Latent":
        """Θ of the input transformed by x → scale·R·x + translation (what equivariance predicts)."""
        r = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
        t = np.zeros(3) if translation is None else np.asarray(translation, dtype=np.float64)
        dt = self.dtype
        return Latent((self.z_so3 @ r.T).astype(dt), self.z_inv.copy(), (self.scale * scale).astype(dt),
                      (scale * self.center @ r.T + t).astype(dt))


class Encoder:
    """The encoder of a shape prior, ready to run.

    Parameters
    ----------
    params : mapping of name → array
        At least the ``encoder.*`` arrays of `efem_np.nn.params.parameter_shapes(config)`.
    config : NetworkConfig
    dtype : float32 (default) or float64
        Working precision. Products of weight matrices are formed in float64 first.
    threads : int, optional
        Threads that encode sub-batches in parallel (default: the cores available). Results are
        identical for every value.
    batch_piece : int
        Clouds per sub-batch.
    """

    def __init__(self, params, config: NetworkConfig, dtype=np.float32, threads: int | None = None,
                 batch_piece: int = 4):
        self.config = config
        self.threads = threads
        if int(batch_piece) < 1:
            raise ValueError(f"The parameter `batch_piece` must be >= 1; got {batch_piece}")
        self.batch_piece = int(batch_piece)
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise ValueError(f"The parameter `dtype` must be float32 or float64; got {self.dtype}")
        p64 = {k: np.asarray(v, dtype=np.float64) for k, v in params.items() if k.startswith("encoder.")}
        cast = lambda a: np.ascontiguousarray(a, dtype=self.dtype)  # noqa: E731
        self._p = {k: cast(v) for k, v in p64.items()}
        self._slope = float(config.leak_neg_slope)
        self._edge = []
        fd = config.feat_dims
        for i in range(config.num_layers):
            kinds = ["V"] + (["K"] if config.has_attention(i) else [])
            layer = {}
            for kind in kinds:
                w = p64[f"encoder.{kind}_list.{i}.lin.weight"]
                u = p64[f"encoder.{kind}_list.{i}.act.lin_dir.weight"]
                if i == 0:
                    # Edge channels [x̂_i × x_j, x_j − x_i, x_i] are formed per edge (see the kernel).
                    layer[kind] = dict(weight=cast(w), dir_weight=cast(u @ w))
                else:
                    c = fd[i - 1]
                    w_nbr, w_ctr = w[:, :c], w[:, c:] - w[:, :c]
                    layer[kind] = dict(src=cast(np.concatenate([w_nbr, u @ w_nbr]).T),   # (C_in, 2 C_out)
                                       dst=cast(np.concatenate([w_ctr, u @ w_ctr]).T))
            self._edge.append(layer)

    # -- public ----------------------------------------------------------------------------------
    def __call__(self, points: np.ndarray) -> Latent:
        """Encode point clouds.

        Parameters
        ----------
        points : (B, N, 3) or (N, 3)
            Any frame; each cloud's centroid is subtracted first and added back to the centre.
            N must be at least ``config.min_input_points()``.

        Returns
        -------
        Latent of batch size B (1 for a single cloud), in this encoder's dtype.
        """
        pts = np.asarray(points)
        if pts.ndim == 2:
            pts = pts[None]
        if pts.ndim != 3 or pts.shape[-1] != 3:
            raise ValueError(f"The parameter `points` must have shape (B, N, 3) or (N, 3); got {np.shape(points)}")
        need = self.config.min_input_points()
        if pts.shape[1] < need:
            raise ValueError(f"The parameter `points` must have at least {need} points per cloud for this "
                             f"network; got {pts.shape[1]}")
        # Centre in float64: a float32 mean over hundreds of points (NumPy sums a strided axis
        # sequentially) is off by ~1e-6, which the network amplifies.
        pts = pts.astype(np.float64)
        centroid = pts.mean(axis=1)
        centred = (pts - centroid[:, None]).astype(self.dtype)
        # Fixed-size sub-batches, one thread each: the split never depends on the thread count.
        pieces = [slice(s, s + self.batch_piece) for s in range(0, len(centred), self.batch_piece)]
        outs = run_pieces(lambda sl: self.forward_centered(centred[sl]), pieces, self.threads)
        z_so3, z_inv, scale, offset = (np.concatenate(parts) for parts in zip(*outs))
        return Latent(z_so3, z_inv, scale, (centroid + offset).astype(self.dtype))

    def forward_centered(self, x: np.ndarray):
        """The raw network on centred clouds (B, N, 3): returns (z_so3, z_inv, scale, offset)."""
        cfg, p, slope = self.config, self._p, self._slope
        x = np.ascontiguousarray(x, dtype=self.dtype)
        factors = dict(zip(cfg.down_sample_layers, cfg.down_sample_factors))
        src_xyz, src_f = x, x[..., None]
        for i in range(cfg.num_layers):
            if i in factors:
                idx = _kernels.farthest_point_sampling(src_xyz, src_xyz.shape[1] // factors[i])
                dst_xyz = np.take_along_axis(src_xyz, idx[..., None], axis=1)
                dst_f = np.take_along_axis(src_f, idx[..., None, None], axis=1)
            else:
                dst_xyz, dst_f = src_xyz, src_f
            nbr = self._knn(dst_xyz, src_xyz, dst_f, src_f)
            if cfg.has_attention(i):
                new_f = self._attention(i, src_xyz, dst_xyz, src_f, dst_f, nbr)
            else:
                new_f = self._edge_conv(i, "V", src_xyz, dst_xyz, src_f, dst_f, nbr, mean=True)
            if cfg.has_global_conv(i):
                new_f = self._global_conv(i, new_f)
            src_xyz, src_f = dst_xyz, np.ascontiguousarray(new_f)
        return self._heads(src_f)

    # -- layers ----------------------------------------------------------------------------------
    def _knn(self, dst_xyz, src_xyz, dst_f, src_f):
        """K nearest source points of each destination point, in feature space (or xyz)."""
        if self.config.use_dg:
            a = dst_f.reshape(dst_f.shape[0], dst_f.shape[1], -1)
            b = src_f.reshape(src_f.shape[0], src_f.shape[1], -1)
        else:
            a, b = dst_xyz, src_xyz
        # float64 so that the expansion ‖a‖² + ‖b‖² − 2ab does not reorder near-equal neighbours;
        # one batch item at a time into a reused buffer (large temporaries are slow to fault in).
        a = a.astype(np.float64)
        b = b.astype(np.float64)
        sq_a = np.einsum("bnd,bnd->bn", a, a)
        sq_b = np.einsum("bnd,bnd->bn", b, b)
        gram = np.empty((a.shape[1], b.shape[1]))
        out = np.empty((a.shape[0], a.shape[1], self.config.num_knn), dtype=np.int64)
        for i in range(a.shape[0]):
            np.matmul(a[i], b[i].T, out=gram)
            out[i] = _kernels.knn_from_gram(gram, sq_a[i], sq_b[i], self.config.num_knn)
        return out

    def _edge_conv(self, i, kind, src_xyz, dst_xyz, src_f, dst_f, nbr, mean):
        """VN linear + leaky ReLU on the edges of layer i, pooled by the mean (or every edge)."""
        w = self._edge[i][kind]
        if i == 0:
            if not mean:
                raise NotImplementedError("attention is never used in the first layer")
            return _kernels.first_edge_lna_mean(np.ascontiguousarray(src_xyz), nbr, w["weight"], w["dir_weight"],
                                                self._slope)
        c_out = w["src"].shape[1] // 2
        s = matmul_last(src_f, w["src"])
        d = matmul_last(dst_f, w["dst"])
        args = [np.ascontiguousarray(a) for a in (s[..., :c_out], d[..., :c_out], s[..., c_out:], d[..., c_out:])]
        kernel = _kernels.edge_lna_mean if mean else _kernels.edge_lna
        return kernel(*args, nbr, self._slope)

    def _attention(self, i, src_xyz, dst_xyz, src_f, dst_f, nbr):
        """VN attention over the neighbours (docs/method.md §1.3 (VN attention), chairs)."""
        cfg, p, slope = self.config, self._p, self._slope
        keys = channel_equi_normalize(self._edge_conv(i, "K", src_xyz, dst_xyz, src_f, dst_f, nbr, mean=False))
        values = self._edge_conv(i, "V", src_xyz, dst_xyz, src_f, dst_f, nbr, mean=False)
        query = channel_equi_normalize(vec_lna(dst_f, p[f"encoder.Q_list.{i}.lin.weight"],
                                               p[f"encoder.Q_list.{i}.act.lin_dir.weight"], slope))
        qk = np.einsum("bnkxc,bnxc->bnkc", keys, query)                      # (B, Nd, K, C)
        b, nd, k, c = qk.shape
        hc = cfg.atten_head_channels
        logits = qk.reshape(b, nd, k, c // hc, hc).sum(-1) * (1.0 / math.sqrt(3.0 * hc))  # (B, Nd, K, H)
        logits = logits - logits.max(axis=2, keepdims=True)
        weights = np.exp(logits)
        weights /= weights.sum(axis=2, keepdims=True)
        weights = np.repeat(weights, hc, axis=-1)                             # (B, Nd, K, C)
        return np.einsum("bnkc,bnkxc->bnxc", weights, values)

    def _global_conv(self, i, f):
        """VN LNA on [f, mean_N f]: each point sees the whole shape."""
        p, slope = self._p, self._slope
        j = i - self.config.res_global_start_layer
        w = p[f"encoder.global_conv_list.{j}.lin.weight"]
        c = f.shape[-1]
        g = f.mean(axis=1)                                                   # (B, 3, C)
        lin = matmul_last(f, np.ascontiguousarray(w[:, :c].T)) + matmul_last(g, np.ascontiguousarray(w[:, c:].T))[:, None]
        return vec_activation(lin, p[f"encoder.global_conv_list.{j}.act.lin_dir.weight"], slope)

    def _heads(self, f):
        cfg, p, slope = self.config, self._p, self._slope
        x = vec_lna(f, p["encoder.conv_c.lin.weight"], p["encoder.conv_c.act.lin_dir.weight"], slope).mean(axis=1)
        z_so3 = channel_equi_normalize(x)                                    # (B, 3, C)
        scale = np.sqrt(np.sum(x * x, axis=-2)).mean(axis=-1) * cfg.scale_factor
        inv_dir = channel_equi_normalize(matmul_last(x, p["encoder.fc_inv.weight"].T))
        z_inv = np.sum(inv_dir * z_so3, axis=-2)                             # (B, C)
        offset = vec_resblock(x[:, None], p, "encoder.fc_center", slope)[:, 0, :, 0]   # (B, 3)
        if cfg.center_pred_scale:
            offset = offset * cfg.scale_factor
        z_so3 = np.ascontiguousarray(z_so3.transpose(0, 2, 1), dtype=self.dtype)
        return z_so3, z_inv.astype(self.dtype), scale.astype(self.dtype), offset.astype(self.dtype)
