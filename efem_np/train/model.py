"""The torch twin of the shape-prior network, used for training (needs torch).

`ShapePriorNet` mirrors the NumPy inference network (`efem_np.nn`) operation by operation: the
authors' VN-DGCNN encoder (``vecdgcnn_atten``) and ``inner`` SDF decoder (docs/method.md §1). Its
``state_dict()`` uses exactly the names and shapes of `efem_np.nn.params.parameter_shapes`, i.e. the
authors' checkpoint keys without ``network_dict.``, so trained weights export to the ``.npz`` weight
format key by key (`efem_np.train.export`).

Tensors inside the encoder use the authors' layout ``[B, C, 3, N, (K)]``: batch, vector channel,
xyz, point, neighbour.

Deviations from the authors' code, on purpose:

- the layer-0 cross product is taken over the xyz dim for every batch size (the authors'
  ``torch.cross`` without ``dim`` crosses over the batch dim when B == 3);
- farthest point sampling and the kNN distances are computed in float64 whatever the network's
  dtype (the authors use the network dtype), so float32 and float64 runs select the same points.

Exact rearrangements for training speed (same function, different rounding; ``fused_edges =
False`` on the encoder restores the literal formulation, which the tests compare against):

- every edge convolution evaluates ``W·[f_j − f_i, f_i]`` as ``W1·f_j + (W2 − W1)·f_i`` per point
  before gathering, and the activation direction ``U·(W y)`` as ``(U W)·y``;
- the mean-pooled edge convolutions (all of layer 0, and every layer without attention) run as
  one fused Numba pass over the edges, forward and backward (`efem_np.train._kernels`), instead
  of a dozen autograd temporaries of size (B, C, 3, N, K);
- the decoder's first layer folds ``W_inner·<z_so3, q>`` into a per-shape (3, H) matrix and
  ``W_inv·z_inv`` into a per-shape bias, so each query costs 4·H multiply-adds there, not (2c+1)·H.
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..config import NetworkConfig
from ..nn import _kernels as _nn_kernels
from ..nn.params import parameter_shapes
from . import _kernels as _tk

__all__ = [
    "VecLinear", "VecActivation", "VecLNA", "VecResBlock", "channel_equi_vec_normalize",
    "farthest_point_sample", "knn_indices", "gather_points", "gather_neighbours",
    "VecDGCNNEncoder", "InnerDecoder", "ShapePriorNet", "load_numpy_parameters", "sdf_loss_terms",
]

_EPS = 1e-12  # the eps of F.normalize, used by every VN normalisation (docs/method.md §1.2)


def _xyz_norm(x: torch.Tensor) -> torch.Tensor:
    """‖x_c‖ over the xyz dim 2, kept: ``sqrt(max(Σ x², tiny))``.

    Far faster on CPU than `torch.linalg.vector_norm` over a strided middle dim. The
    clamp at the dtype's smallest normal number keeps the gradient finite at zero and changes the
    value only below ~1e-19, far under the 1e-12 of every normalisation that uses it.
    """
    return x.square().sum(dim=2, keepdim=True).clamp_min(torch.finfo(x.dtype).tiny).sqrt()


def _normalize_xyz(x: torch.Tensor) -> torch.Tensor:
    """``x / max(‖x‖, 1e-12)`` over xyz (dim 2), the value of ``F.normalize(x, dim=2)``."""
    return x / _xyz_norm(x).clamp_min(_EPS)


# -- primitive VN layers (docs/method.md §1.2) -----------------------------------------------------------
class VecLinear(nn.Module):
    """Channel mixing of vector features, no bias: ``out[:, o] = Σ_c W[o, c] · x[:, c]``.

    Input ``[B, C_in, 3, ...]``, output ``[B, C_out, 3, ...]``; weight ``(C_out, C_in)``.
    """

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(c_out, c_in))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))  # bound 1/sqrt(fan_in), as torch Linear

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c = x.shape[:2]
        # an explicit bmm: torch.matmul folds (O,C) @ (B,C,L) into one mm through a transposed copy
        # of x when the weight requires grad, which costs more than the product here
        out = torch.bmm(self.weight.expand(b, -1, -1), x.reshape(b, c, -1))  # (B, O, L)
        return out.reshape(b, self.weight.shape[0], *x.shape[2:])


class VecActivation(nn.Module):
    """VN leaky ReLU with a learned direction taken from the input itself.

    ``k = lin_dir(q)``, ``k̂ = k / max(‖k‖, 1e-12)`` per channel over xyz, ``a = <q, k̂>``,
    ``out = q − a k̂ + leaky_relu(a) k̂``. With ``shared`` the direction has one channel (weight
    ``(1, C)``) and is shared by all channels.
    """

    def __init__(self, channels: int, shared: bool = False, negative_slope: float = 0.2):
        super().__init__()
        self.lin_dir = VecLinear(channels, 1 if shared else channels)
        self.negative_slope = float(negative_slope)

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        k_hat = _normalize_xyz(self.lin_dir(q))
        a = (q * k_hat).sum(dim=2, keepdim=True)
        return q - a * k_hat + F.leaky_relu(a, self.negative_slope) * k_hat


class VecLNA(nn.Module):
    """VecLinear followed by VecActivation; the direction is computed from the linear output."""

    def __init__(self, c_in: int, c_out: int, shared: bool = False, negative_slope: float = 0.2):
        super().__init__()
        self.lin = VecLinear(c_in, c_out)
        self.act = VecActivation(c_out, shared=shared, negative_slope=negative_slope)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.lin(x))


class VecResBlock(nn.Module):
    """VN residual block: ``act2(shortcut(v) + lin1(fc0(v)))``, shortcut = identity when in == out."""

    def __init__(self, c_in: int, c_out: int, hidden: int, negative_slope: float = 0.2):
        super().__init__()
        self.fc0 = VecLNA(c_in, hidden, negative_slope=negative_slope)
        self.lin1 = VecLinear(hidden, c_out)
        self.act2 = VecActivation(c_out, negative_slope=negative_slope)
        self.shortcut = VecLinear(c_in, c_out) if c_in != c_out else None

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        dv = self.lin1(self.fc0(v))
        short = v if self.shortcut is None else self.shortcut(v)
        return self.act2(short + dv)


def channel_equi_vec_normalize(x: torch.Tensor) -> torch.Tensor:
    """Scale normalisation over channels: ``x_c / ‖x_c‖ · ‖x_c‖ / sqrt(Σ_c ‖x_c‖²)`` (both with max(·, 1e-12)).

    ``x`` is ``[B, C, 3, ...]``; channels are dim 1, xyz dim 2; every trailing index is separate.
    """
    norm = _xyz_norm(x)
    direction = x / norm.clamp_min(_EPS)
    total = norm.square().sum(dim=1, keepdim=True).sqrt().clamp_min(_EPS)
    return direction * (norm / total)


# -- sampling and graphs ------------------------------------------------------------------------------
def farthest_point_sample(xyz: torch.Tensor, n: int) -> torch.Tensor:
    """Farthest point sampling, deterministic start at index 0 (pytorch3d ``sample_farthest_points``).

    Parameters
    ----------
    xyz : (B, N, 3) tensor
    n : int
        Number of points to select, ``1 <= n <= N``.

    Returns
    -------
    (B, n) int64 tensor
        Indices in selection order. Squared Euclidean distances are computed in float64; the next
        point is the first index of the largest running minimum distance. On the CPU this is the
        Numba kernel of the NumPy network (`efem_np.nn._kernels.farthest_point_sampling`, the
        same arithmetic), elsewhere a torch loop.
    """
    with torch.no_grad():
        p = xyz.detach().to(torch.float64)
        b, npts, _ = p.shape
        if not 1 <= n <= npts:
            raise ValueError(f"farthest_point_sample: cannot select {n} of {npts} points")
        if p.device.type == "cpu":
            arr = p.contiguous().numpy()
            parts = _tk.run_batch_pieces(lambda sl: _nn_kernels.farthest_point_sampling(arr[sl], n), b)
            return torch.from_numpy(np.concatenate(parts))
        rows = torch.arange(b, device=p.device)
        idx = torch.zeros(b, n, dtype=torch.long, device=p.device)
        min_d = torch.full((b, npts), math.inf, dtype=torch.float64, device=p.device)
        last = idx[:, 0]
        for i in range(1, n):
            d = (p - p[rows, last][:, None]).square().sum(-1)
            min_d = torch.minimum(min_d, d)
            last = torch.argmax(min_d, dim=1)
            idx[:, i] = last
    return idx


def knn_indices(query: torch.Tensor, ref: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of the `k` nearest `ref` rows of every `query` row (squared Euclidean, float64).

    ``query`` is ``(B, M, D)``, ``ref`` ``(B, N, D)``; returns ``(B, M, k)`` int64, nearest first.
    Distances use the expansion ``‖a‖² + ‖b‖² − 2 a·b`` (as DGCNN); no gradient flows. On the CPU
    the k smallest are selected by the NumPy network's Numba kernel (`knn_from_gram`: equal
    distances keep index order), elsewhere by `torch.topk`.
    """
    with torch.no_grad():
        a = query.detach().to(torch.float64)
        r = ref.detach().to(torch.float64)
        sq_a, sq_r = a.square().sum(-1), r.square().sum(-1)
        gram = torch.bmm(a, r.transpose(1, 2))
        if a.device.type == "cpu":
            g, sa, sr = gram.numpy(), sq_a.numpy(), sq_r.numpy()
            parts = _tk.run_batch_pieces(
                lambda sl: np.stack([_nn_kernels.knn_from_gram(g[i], sa[i], sr[i], k) for i in range(sl.start, sl.stop)]),
                len(g))
            return torch.from_numpy(np.concatenate(parts))
        d = sq_a[:, :, None] + sq_r[:, None, :] - 2.0 * gram
        return torch.topk(d, k, dim=-1, largest=False, sorted=True).indices


def gather_points(f: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``f[b, ..., idx[b, j]]`` along the last dim: ``[B, *, N]`` and ``(B, M)`` → ``[B, *, M]``."""
    index = idx.reshape(idx.shape[0], *([1] * (f.ndim - 2)), idx.shape[1]).expand(*f.shape[:-1], idx.shape[1])
    return torch.gather(f, f.ndim - 1, index)


def gather_neighbours(f: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``[B, C, 3, N]`` features and ``(B, M, K)`` indices → neighbour features ``[B, C, 3, M, K]``."""
    b, m, k = idx.shape
    return gather_points(f, idx.reshape(b, m * k)).reshape(*f.shape[:-1], m, k)


# -- fused edge convolutions (Numba forward and backward) --------------------------------------------
def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().contiguous().numpy()


class _EdgeLNAMean(torch.autograd.Function):
    """Mean over K of VN-LNA on edges, from per-point products (see `_kernels.edge_lna_mean_fwd`).

    ``src (B, Ns, 3, 2C)``, ``dst (B, Nd, 3, 2C)``, ``nbr (B, Nd, K)`` → ``(B, Nd, 3, C)``.
    """

    @staticmethod
    def forward(ctx, src, dst, nbr, slope):
        s, d, idx = _np(src), _np(dst), _np(nbr)
        consts = _tk.make_consts(s.dtype, slope, idx.shape[2])
        out = np.zeros((idx.shape[0], idx.shape[1], 3, s.shape[3] // 2), dtype=s.dtype)
        _tk.run_batch_pieces(lambda sl: _tk.edge_lna_mean_fwd(s[sl], d[sl], idx[sl], consts, out[sl]), len(idx))
        ctx.save_for_backward(src, dst, nbr)
        ctx.slope = slope
        return torch.from_numpy(out)

    @staticmethod
    def backward(ctx, gout):
        src, dst, nbr = ctx.saved_tensors
        s, d, idx = _np(src), _np(dst), _np(nbr)
        g = _np(gout).astype(s.dtype, copy=False)
        consts = _tk.make_consts(s.dtype, ctx.slope, idx.shape[2])
        gs, gd = np.zeros_like(s), np.zeros_like(d)
        _tk.run_batch_pieces(lambda sl: _tk.edge_lna_mean_bwd(s[sl], d[sl], idx[sl], consts, g[sl], gs[sl], gd[sl]),
                             len(idx))
        return torch.from_numpy(gs), torch.from_numpy(gd), None, None


class _FirstEdgeLNAMean(torch.autograd.Function):
    """Layer 0: mean over K of VN-LNA on ``[x̂_i × x_j, x_j − x_i, x_i]`` (`_kernels.first_edge_lna_mean_fwd`).

    ``xyz (B, N, 3)``, ``nbr (B, N, K)``, ``weight (C, 3)``, ``dir_weight (C, 3) = U·weight`` →
    ``(B, N, 3, C)``.
    """

    @staticmethod
    def forward(ctx, xyz, nbr, weight, dir_weight, slope):
        x, idx = _np(xyz), _np(nbr)
        w_t, u_t = (np.ascontiguousarray(_np(t).T, dtype=x.dtype) for t in (weight, dir_weight))
        consts = _tk.make_consts(x.dtype, slope, idx.shape[2])
        out = np.zeros((idx.shape[0], idx.shape[1], 3, w_t.shape[1]), dtype=x.dtype)
        _tk.run_batch_pieces(lambda sl: _tk.first_edge_lna_mean_fwd(x[sl], idx[sl], w_t, u_t, consts, out[sl]),
                             len(idx))
        ctx.save_for_backward(xyz, nbr, weight, dir_weight)
        ctx.slope = slope
        return torch.from_numpy(out)

    @staticmethod
    def backward(ctx, gout):
        xyz, nbr, weight, dir_weight = ctx.saved_tensors
        x, idx = _np(xyz), _np(nbr)
        w_t, u_t = (np.ascontiguousarray(_np(t).T, dtype=x.dtype) for t in (weight, dir_weight))
        g = _np(gout).astype(x.dtype, copy=False)
        consts = _tk.make_consts(x.dtype, ctx.slope, idx.shape[2])
        want_xyz = bool(ctx.needs_input_grad[0])
        gx = np.zeros_like(x)

        def piece(sl):
            gw, gu = np.zeros(w_t.shape), np.zeros(u_t.shape)
            _tk.first_edge_lna_mean_bwd(x[sl], idx[sl], w_t, u_t, consts, g[sl], gx[sl], gw, gu, want_xyz)
            return gw, gu

        parts = _tk.run_batch_pieces(piece, len(idx))
        gw, gu = parts[0]
        for a, b in parts[1:]:  # in piece order: the sum never depends on the thread count
            gw = gw + a
            gu = gu + b
        dtype = weight.dtype
        return (torch.from_numpy(gx) if want_xyz else None, None,
                torch.from_numpy(gw.T.copy()).to(dtype), torch.from_numpy(gu.T.copy()).to(dtype), None)


def _edge_products(lna: "VecLNA", src_f: torch.Tensor, dst_f: torch.Tensor):
    """Per-point products of an edge VN-LNA on ``[f_j − f_i, f_i]``, channels last.

    ``src_f [B, C, 3, Ns]``, ``dst_f [B, C, 3, Nd]`` → ``src (B, Ns, 3, 2O)``, ``dst (B, Nd, 3, 2O)``:
    the first O channels are the linear output's parts (``W1 f_j`` and ``(W2 − W1) f_i``), the last O
    the direction's (the same through ``U``).
    """
    c = src_f.shape[1]
    w, u = lna.lin.weight, lna.act.lin_dir.weight
    w_nbr = w[:, :c]
    w_ctr = w[:, c:] - w_nbr
    m_src = torch.cat([w_nbr, u @ w_nbr])  # (2O, C)
    m_dst = torch.cat([w_ctr, u @ w_ctr])
    src = torch.matmul(src_f.permute(0, 3, 2, 1), m_src.t())
    dst = torch.matmul(dst_f.permute(0, 3, 2, 1), m_dst.t())
    return src.contiguous(), dst.contiguous()


def _edge_lna_all(lna: "VecLNA", src_f, dst_f, idx) -> torch.Tensor:
    """VN-LNA of every edge ``[B, O, 3, Nd, K]`` (attention layers), from per-point products."""
    src, dst = _edge_products(lna, src_f, dst_f)
    b, nd, k = idx.shape
    o = src.shape[3] // 2
    e = torch.gather(src, 1, idx.reshape(b, nd * k, 1, 1).expand(b, nd * k, 3, 2 * o))
    e = e.reshape(b, nd, k, 3, 2 * o) + dst[:, :, None]
    e = e.permute(0, 4, 3, 1, 2)  # [B, 2O, 3, Nd, K]
    q, kdir = e[:, :o], e[:, o:]
    k_hat = _normalize_xyz(kdir)
    a = (q * k_hat).sum(dim=2, keepdim=True)
    return q - a * k_hat + F.leaky_relu(a, lna.act.negative_slope) * k_hat


# -- encoder (docs/method.md §1.3) ------------------------------------------------------------------------
class VecDGCNNEncoder(nn.Module):
    """The authors' VN-DGCNN encoder with optional VN attention (``VecDGCNN_att``).

    ``forward(x)`` takes centroid-subtracted points ``[B, 3, N]`` and returns
    ``(z_so3 [B, c, 3], z_inv [B, c], scale [B], offset [B, 3])``.

    ``fused_edges`` (default True) computes the edge convolutions by exact rearrangements (module
    docstring) on the CPU; False (or another device) takes the literal path: edge features, then
    VN-LNA on each edge.
    """

    fused_edges: bool = True

    def __init__(self, cfg: NetworkConfig):
        super().__init__()
        self.cfg = cfg
        fd, slope = cfg.feat_dims, cfg.leak_neg_slope
        self.V_list = nn.ModuleList(
            [VecLNA(3 if i == 0 else 2 * fd[i - 1], fd[i], negative_slope=slope) for i in range(cfg.num_layers)])
        self.global_conv_list = nn.ModuleList(
            [VecLNA(2 * fd[i], fd[i], negative_slope=slope) for i in range(cfg.num_layers) if cfg.has_global_conv(i)])
        # dicts keyed by the layer index give the authors' keys `Q_list.{i}...` (their ModuleList holds None below)
        self.Q_list = nn.ModuleDict(
            {str(i): VecLNA(fd[i - 1], fd[i], negative_slope=slope) for i in range(cfg.num_layers) if cfg.has_attention(i)})
        self.K_list = nn.ModuleDict(
            {str(i): VecLNA(2 * fd[i - 1], fd[i], negative_slope=slope) for i in range(cfg.num_layers) if cfg.has_attention(i)})
        c = cfg.c_dim
        self.conv_c = VecLNA(fd[-1], c, shared=True, negative_slope=slope)
        self.fc_inv = VecLinear(c, c)
        self.fc_center = VecResBlock(c, 1, cfg.center_hidden, negative_slope=slope)
        self._down = dict(zip(cfg.down_sample_layers, cfg.down_sample_factors))

    @staticmethod
    def graph_feature(src_f: torch.Tensor, dst_f: torch.Tensor, idx: torch.Tensor, cross: bool) -> torch.Tensor:
        """Edge features ``[B, C', 3, N_dst, K]`` from neighbour indices ``idx (B, N_dst, K)``.

        ``cross`` (layer 0, C = 1): channels ``[x̂_i × x_j, x_j − x_i, x_i]``; else ``[f_j − f_i, f_i]``.
        """
        nb = gather_neighbours(src_f, idx)
        ctr = dst_f[..., None].expand_as(nb)
        if cross:
            ctr_dir = _normalize_xyz(dst_f)[..., None].expand_as(nb)
            return torch.cat([torch.cross(ctr_dir, nb, dim=2), nb - ctr, ctr], dim=1)
        return torch.cat([nb - ctr, ctr], dim=1)

    def attention(self, i: int, y: torch.Tensor | None, dst_f: torch.Tensor, *, src_f: torch.Tensor | None = None,
                  idx: torch.Tensor | None = None) -> torch.Tensor:
        """VN multi-head attention over the K neighbours of layer `i` (docs/method.md §1.3 (VN attention)).

        Pass the edge features `y`, or (fused) ``y=None`` with `src_f` and the neighbours `idx`.
        """
        if y is None:
            kf = channel_equi_vec_normalize(_edge_lna_all(self.K_list[str(i)], src_f, dst_f, idx))
            v = _edge_lna_all(self.V_list[i], src_f, dst_f, idx)
        else:
            kf = channel_equi_vec_normalize(self.K_list[str(i)](y))  # [B,C,3,N,K]
            v = self.V_list[i](y)  # [B,C,3,N,K]
        q = channel_equi_vec_normalize(self.Q_list[str(i)](dst_f))  # [B,C,3,N]
        b, c, _, n, k = v.shape
        hc = self.cfg.atten_head_channels
        qk = (kf * q[..., None]).sum(dim=2)  # [B,C,N,K]
        logits = qk.reshape(b, c // hc, hc, n, k).sum(dim=2) / math.sqrt(3.0 * hc)  # [B,H,N,K]
        alpha = torch.softmax(logits, dim=-1)
        out = (v.reshape(b, c // hc, hc, 3, n, k) * alpha[:, :, None, None]).sum(dim=-1)
        return out.reshape(b, c, 3, n)

    def _fused_edge_conv(self, i: int, src_f, dst_f, idx) -> torch.Tensor:
        """Layer `i`'s edge convolution and pooling, by the exact rearrangements: ``[B, O, 3, Nd]``."""
        lna = self.V_list[i]
        slope = float(lna.act.negative_slope)
        if i == 0:
            w = lna.lin.weight
            xyz = src_f[:, 0].transpose(1, 2).contiguous()  # [B,N,3]; layer 0 never down-samples
            out = _FirstEdgeLNAMean.apply(xyz, idx, w, lna.act.lin_dir.weight @ w, slope)
            return out.permute(0, 3, 2, 1)
        if self.cfg.has_attention(i):
            return self.attention(i, None, dst_f, src_f=src_f, idx=idx)
        src, dst = _edge_products(lna, src_f, dst_f)
        return _EdgeLNAMean.apply(src, dst, idx, slope).permute(0, 3, 2, 1)

    def forward(self, x: torch.Tensor):
        cfg = self.cfg
        src_xyz = x  # [B,3,N]
        src_f = x[:, None]  # [B,1,3,N]
        for i in range(cfg.num_layers):
            # (1) down-sampling on the current 3D coordinates
            if i in self._down:
                n_dst = src_xyz.shape[-1] // self._down[i]
                sel = farthest_point_sample(src_xyz.transpose(1, 2), n_dst)
                dst_xyz, dst_f = gather_points(src_xyz, sel), gather_points(src_f, sel)
            else:
                dst_xyz, dst_f = src_xyz, src_f
            # (2) kNN graph in feature space (or on the coordinates)
            b, c, _, n_src = src_f.shape
            if cfg.use_dg:
                key_src = src_f.reshape(b, c * 3, n_src).transpose(1, 2)
                key_dst = dst_f.reshape(b, c * 3, dst_f.shape[-1]).transpose(1, 2)
            else:
                key_src, key_dst = src_xyz.transpose(1, 2), dst_xyz.transpose(1, 2)
            nn_idx = knn_indices(key_dst, key_src, cfg.num_knn)
            # (3) edge features, (4) aggregation
            if self.fused_edges and src_f.device.type == "cpu":  # the Numba kernels work on CPU memory
                new_f = self._fused_edge_conv(i, src_f, dst_f, nn_idx)
            else:
                y = self.graph_feature(src_f, dst_f, nn_idx, cross=(i == 0))
                if cfg.has_attention(i):
                    new_f = self.attention(i, y, dst_f)
                else:
                    new_f = self.V_list[i](y).mean(dim=-1)
            # (5) global residual convolution
            if cfg.has_global_conv(i):
                g = new_f.mean(dim=-1, keepdim=True).expand_as(new_f)
                new_f = self.global_conv_list[i - cfg.res_global_start_layer](torch.cat([new_f, g], dim=1))
            # (6)
            src_xyz, src_f = dst_xyz, new_f
        # head
        feat = self.conv_c(src_f).mean(dim=-1)  # [B,c,3]
        z_so3 = channel_equi_vec_normalize(feat)
        scale = _xyz_norm(feat).mean(dim=1).reshape(-1) * cfg.scale_factor
        z_inv = (channel_equi_vec_normalize(self.fc_inv(feat)) * z_so3).sum(dim=2)
        offset = self.fc_center(feat[..., None]).reshape(feat.shape[0], 3)
        if cfg.center_pred_scale:
            offset = offset * cfg.scale_factor
        return z_so3, z_inv, scale, offset


# -- decoder (docs/method.md §1.4) ------------------------------------------------------------------------
class ResnetBlockFC(nn.Module):
    """ONet's fully connected ResNet block without shortcut: ``h + fc_1(relu(fc_0(relu(h))))``."""

    def __init__(self, size: int):
        super().__init__()
        self.fc_0 = nn.Linear(size, size)
        self.fc_1 = nn.Linear(size, size)
        nn.init.zeros_(self.fc_1.weight)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.fc_1(F.relu(self.fc_0(F.relu(h))))


class InnerDecoder(nn.Module):
    """The authors' ``inner`` decoder (``DecoderCat``): SDF from invariant features of the query.

    ``forward(z_so3 [B,c,3], z_inv [B,c], q [B,M,3])`` → SDF ``[B, M]``, where ``q`` is the query in
    the object's normalised frame (``(x − centre) / scale``). The MLP input is
    ``[<z_so3_c, q> (c), ‖q‖ (1), z_inv (c)]``.
    """

    def __init__(self, cfg: NetworkConfig):
        super().__init__()
        c, h = cfg.c_dim, cfg.decoder_hidden
        self.n_blocks = cfg.decoder_blocks
        self.fc_in = nn.Linear(2 * c + 1, h)
        for b in range(cfg.decoder_blocks):
            self.add_module(f"block{b}", ResnetBlockFC(h))
        self.fc_out = nn.Linear(h, 1)

    def fc_in_weight(self) -> torch.Tensor:
        """The weight fc_in applies, (H, 2c + 1) on [inner, length, z_inv] (a subclass may reparametrise it)."""
        return self.fc_in.weight

    def forward(self, z_so3: torch.Tensor, z_inv: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        c = z_so3.shape[1]
        w = self.fc_in_weight()
        # fc_in folded per shape (exact): W_inner·<z_so3, q> = q·A with A = (W_inner z_so3)ᵀ (3, H),
        # and W_inv·z_inv + bias is one (H,) row per shape
        a = torch.matmul(z_so3.transpose(1, 2), w[:, :c].t())  # (B, 3, H)
        bias = torch.addmm(self.fc_in.bias, z_inv, w[:, c + 1:].t())  # (B, H)
        length = torch.linalg.vector_norm(q, dim=-1, keepdim=True)
        h = torch.baddbmm(bias[:, None, :], q, a) + length * w[:, c]
        for b in range(self.n_blocks):
            h = getattr(self, f"block{b}")(h)
        return self.fc_out(F.relu(h)).squeeze(-1)


# -- the whole prior ---------------------------------------------------------------------------------
def _check_points(name: str, x: torch.Tensor) -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"The parameter `{name}` must be a torch.Tensor of shape (B, N, 3); got {type(x).__name__}")
    if x.ndim != 3 or x.shape[-1] != 3:
        raise ValueError(f"The parameter `{name}` must have shape (B, N, 3); got {tuple(x.shape)}")


class ShapePriorNet(nn.Module):
    """SIM(3)-equivariant shape prior: VN-DGCNN encoder + ``inner`` SDF decoder (torch, for training).

    Parameters
    ----------
    cfg : NetworkConfig

    Notes
    -----
    Submodules ``encoder`` and ``decoder`` hold exactly the parameters of
    ``parameter_shapes(cfg)``. Initialisation follows the authors: VN weights kaiming-uniform
    (a=√5), torch defaults for `nn.Linear`, and each decoder block's ``fc_1.weight`` zero. Call
    ``.double()`` for float64; inputs are cast to the parameters' dtype.
    """

    def __init__(self, cfg: NetworkConfig):
        super().__init__()
        if not isinstance(cfg, NetworkConfig):
            raise TypeError(f"The parameter `cfg` must be a NetworkConfig; got {type(cfg).__name__}")
        self.cfg = cfg
        self.encoder = VecDGCNNEncoder(cfg)
        self.decoder = InnerDecoder(cfg)

    @classmethod
    def from_numpy(cls, params: Mapping[str, np.ndarray], cfg: NetworkConfig) -> "ShapePriorNet":
        """A network holding `params` (the names of ``parameter_shapes(cfg)``), dtype of the arrays."""
        dtypes = {np.asarray(v).dtype for v in params.values()}
        model = cls(cfg)
        if dtypes == {np.dtype(np.float64)}:
            model = model.double()
        load_numpy_parameters(model, params)
        return model

    @classmethod
    def from_weight_file(cls, path, *, dtype=np.float32) -> "ShapePriorNet":
        """A network loaded from an ``.npz`` weight file (`efem_np.nn.weights.load_weights`)."""
        from ..nn.weights import load_weights

        wf = load_weights(path, dtype=dtype)
        return cls.from_numpy(wf.params, wf.config)

    @property
    def dtype(self) -> torch.dtype:
        return self.decoder.fc_in.weight.dtype

    def encode(self, points: torch.Tensor, centroid_noise: torch.Tensor | None = None):
        """Encode point clouds.

        Parameters
        ----------
        points : (B, N, 3) tensor
            World coordinates, ``N >= cfg.min_input_points()``.
        centroid_noise : (B, 3) tensor, optional
            Added to the centroid before it is subtracted (training augmentation, the authors draw
            N(0, 0.05²) per axis); the predicted centre is relative to the noisy centroid.

        Returns
        -------
        z_so3 : (B, c, 3) tensor
            Equivariant code, unit Frobenius norm; rotating the input by R gives ``z_so3 @ R.T``.
        z_inv : (B, c) tensor
        scale : (B,) tensor
        center : (B, 3) tensor
            World position: centroid (+ noise) + predicted offset.
        """
        _check_points("points", points)
        if points.shape[1] < self.cfg.min_input_points():
            raise ValueError(f"The parameter `points` must hold at least {self.cfg.min_input_points()} points per "
                             f"cloud for this NetworkConfig; got {points.shape[1]}")
        # Centre in float64 (as efem_np.nn.Encoder): a float32 mean over hundreds of points is off
        # by ~1e-7 of the coordinates, and the network amplifies that to ~1e-5 of its outputs.
        points64 = points.to(torch.float64)
        centroid = points64.mean(dim=1)
        if centroid_noise is not None:
            centroid = centroid + centroid_noise.to(torch.float64).reshape(centroid.shape)
        centred = (points64 - centroid[:, None]).to(self.dtype)
        z_so3, z_inv, scale, offset = self.encoder(centred.transpose(1, 2))
        return z_so3, z_inv, scale, centroid.to(self.dtype) + offset

    def decode(self, z_so3: torch.Tensor, z_inv: torch.Tensor, scale: torch.Tensor, center: torch.Tensor,
               x: torch.Tensor) -> torch.Tensor:
        """SDF ``(B, M)`` (canonical units, negative inside) at world queries ``x (B, M, 3)``."""
        _check_points("x", x)
        x = x.to(self.dtype)
        q = (x - center.reshape(-1, 1, 3)) / scale.reshape(-1, 1, 1)
        return self.decoder(z_so3, z_inv, q)

    def forward(self, points: torch.Tensor, queries: torch.Tensor, centroid_noise: torch.Tensor | None = None) -> dict:
        """Encode `points` (B, N, 3) and decode `queries` (B, M, 3).

        Returns a dict with ``z_so3, z_inv, scale, center`` (see `encode`) and ``sdf (B, M)``.
        """
        z_so3, z_inv, scale, center = self.encode(points, centroid_noise)
        sdf = self.decode(z_so3, z_inv, scale, center, queries)
        return {"z_so3": z_so3, "z_inv": z_inv, "scale": scale, "center": center, "sdf": sdf}


def load_numpy_parameters(model: ShapePriorNet, params: Mapping[str, np.ndarray]) -> ShapePriorNet:
    """Copy NumPy arrays named as in ``parameter_shapes(model.cfg)`` into `model` (strict), in place.

    Arrays are cast to the model's dtype. Raises ValueError naming missing, unexpected and
    wrongly shaped parameters.
    """
    expected = parameter_shapes(model.cfg)
    missing = [k for k in expected if k not in params]
    unexpected = sorted(k for k in params if k not in expected)
    bad = [f"{k}: expected {tuple(s)}, got {tuple(np.shape(params[k]))}" for k, s in expected.items()
           if k in params and tuple(np.shape(params[k])) != tuple(s)]
    if missing or unexpected or bad:
        raise ValueError(f"parameters do not match the NetworkConfig: missing {missing}, unexpected {unexpected}, "
                         f"wrong shape {bad}")
    dtype = model.dtype
    state = {k: torch.from_numpy(np.array(params[k], copy=True)).to(dtype) for k in expected}  # copy: arrays may be read-only
    model.load_state_dict(state, strict=True)
    return model


def sdf_loss_terms(sdf_hat: torch.Tensor, sdf_gt: torch.Tensor, n_uni: int, *, loss_th: float = 0.1,
                   near_weight: float = 1.0, far_weight: float = 0.5):
    """The authors' weighted L1 reconstruction terms (docs/method.md §2.3).

    ``e = |sdf_hat − sdf_gt|`` weighted by `near_weight` where ``e < loss_th`` and `far_weight`
    elsewhere (the mask is on the error and carries no gradient). The first `n_uni` queries of each
    row are the uniform samples, the rest the near-surface ones.

    Returns
    -------
    (loss_uni, loss_nss) : scalar tensors, the weighted means over batch × queries.
    """
    err = (sdf_hat - sdf_gt).abs()
    near = (err < loss_th).detach()
    weighted = torch.where(near, err * near_weight, err * far_weight)
    return weighted[:, :n_uni].mean(), weighted[:, n_uni:].mean()
