"""Names and shapes of every parameter of a shape-prior network.

The names are the authors' state_dict keys (docs/method.md §1.5) with the leading ``network_dict.``
removed, e.g. ``encoder.V_list.0.lin.weight`` or ``decoder.block3.fc_1.bias``. The NumPy network,
the torch twin (`efem_np.train.model`), the weight format and the checkpoint converter all use this
one table, so a state_dict, a weight file and the authors' checkpoint map onto each other key by key.

Weights are stored as ``(out, in)`` matrices, as in torch.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from ..config import NetworkConfig

__all__ = ["encoder_parameter_shapes", "decoder_parameter_shapes", "parameter_shapes",
           "random_parameters"]


def _lna(prefix: str, c_in: int, c_out: int, shared: bool = False) -> list:
    """A VN linear layer followed by a VN leaky ReLU with a learned direction."""
    return [(f"{prefix}.lin.weight", (c_out, c_in)),
            (f"{prefix}.act.lin_dir.weight", (1 if shared else c_out, c_out))]


def encoder_parameter_shapes(cfg: NetworkConfig) -> "OrderedDict[str, tuple]":
    fd = cfg.feat_dims
    shapes = []
    for i in range(cfg.num_layers):
        c_in = 3 if i == 0 else 2 * fd[i - 1]
        shapes += _lna(f"encoder.V_list.{i}", c_in, fd[i])
    for i in range(cfg.num_layers):
        if cfg.has_global_conv(i):
            j = i - cfg.res_global_start_layer
            shapes += _lna(f"encoder.global_conv_list.{j}", 2 * fd[i], fd[i])
    for i in range(cfg.num_layers):
        if cfg.has_attention(i):
            shapes += _lna(f"encoder.Q_list.{i}", fd[i - 1], fd[i])
            shapes += _lna(f"encoder.K_list.{i}", 2 * fd[i - 1], fd[i])
    c, h = cfg.c_dim, cfg.center_hidden
    shapes += _lna("encoder.conv_c", fd[-1], c, shared=True)
    shapes += [("encoder.fc_inv.weight", (c, c))]
    shapes += _lna("encoder.fc_center.fc0", c, h)
    shapes += [("encoder.fc_center.lin1.weight", (1, h)),
               ("encoder.fc_center.act2.lin_dir.weight", (1, 1))]
    if c != 1:
        shapes += [("encoder.fc_center.shortcut.weight", (1, c))]
    return OrderedDict(shapes)


def decoder_parameter_shapes(cfg: NetworkConfig) -> "OrderedDict[str, tuple]":
    c, h = cfg.c_dim, cfg.decoder_hidden
    shapes = [("decoder.fc_in.weight", (h, 2 * c + 1)), ("decoder.fc_in.bias", (h,))]
    for b in range(cfg.decoder_blocks):
        for fc in ("fc_0", "fc_1"):
            shapes += [(f"decoder.block{b}.{fc}.weight", (h, h)), (f"decoder.block{b}.{fc}.bias", (h,))]
    shapes += [("decoder.fc_out.weight", (1, h)), ("decoder.fc_out.bias", (1,))]
    return OrderedDict(shapes)


def parameter_shapes(cfg: NetworkConfig) -> "OrderedDict[str, tuple]":
    """Every parameter name of the network described by `cfg`, in a fixed order, with its shape."""
    out = encoder_parameter_shapes(cfg)
    out.update(decoder_parameter_shapes(cfg))
    return out


def random_parameters(cfg: NetworkConfig, seed: int = 0, dtype=np.float32) -> dict:
    """Random weights for tests and benchmarks: U(-1/sqrt(fan_in), 1/sqrt(fan_in)) everywhere.

    Unlike the training initialisation, nothing is zero (the authors zero-initialise each ResNet
    block's second layer), so that every parameter influences the output that tests compare.
    """
    rng = np.random.default_rng(seed)
    params = {}
    for name, shape in parameter_shapes(cfg).items():
        fan_in = shape[1] if len(shape) == 2 else shape[0]
        bound = 1.0 / np.sqrt(fan_in)
        params[name] = rng.uniform(-bound, bound, size=shape).astype(dtype)
    return params
