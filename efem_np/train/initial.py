"""The network a fresh run starts from: the `cpu` recipe's initialisation
(`efem_np.train.config.CPU_RECIPE`).

Each lever changes only initial values, and each is one `TrainConfig` field whose docstring says
why: `calibrate_scale` (``init_scale``), `normalize_decoder_inputs` (``normalize_decoder_inputs``)
and `zero_center_head` (``zero_center_head``). `with_scale_factor` is also how a checkpoint's
calibrated factor is put back (`efem_np.train.checkpoint`).
"""

from __future__ import annotations

import math

import torch

from .model import ShapePriorNet

__all__ = ["zero_center_head", "with_scale_factor", "calibrate_scale", "normalize_decoder_inputs",
           "decoder_input_rms", "scale_decoder_inputs"]


def zero_center_head(model: ShapePriorNet) -> None:
    """Zero the last linear maps of the centre head, so the predicted offset starts at exactly 0."""
    head = model.encoder.fc_center
    with torch.no_grad():
        head.lin1.weight.zero_()
        if head.shortcut is not None:
            head.shortcut.weight.zero_()


def with_scale_factor(model: ShapePriorNet, factor: float) -> ShapePriorNet:
    """`model` with ``cfg.scale_factor = factor`` (the parameters are shared, not copied)."""
    if factor == model.cfg.scale_factor:
        return model
    cfg = model.cfg.replace(scale_factor=factor)
    model.cfg = cfg
    model.encoder.cfg = cfg
    return model


@torch.no_grad()
def calibrate_scale(model: ShapePriorNet, batch, target: float) -> ShapePriorNet:
    """Rescale ``scale_factor`` so that the median scale predicted for `batch` equals `target`.

    The scale is linear in the factor, and the factor reaches nothing else except the centre
    offset when ``center_pred_scale`` is on, so one forward pass is enough.
    """
    points = batch[0]
    was_training = model.training
    model.eval()
    try:
        scale = model.encode(points)[2]
    finally:
        model.train(was_training)
    median = float(scale.median())
    if not (math.isfinite(median) and median > 0):
        raise ValueError(f"cannot calibrate the scale factor: the initial network predicts a median scale of {median}")
    return with_scale_factor(model, float(model.cfg.scale_factor) * target / median)


@torch.no_grad()
def normalize_decoder_inputs(model: ShapePriorNet, batch) -> dict:
    """Divide ``fc_in``'s columns of each decoder input group by that group's RMS over `batch`."""
    points, queries = batch[0], batch[1]
    was_training = model.training
    model.eval()
    try:
        z_so3, z_inv, scale, center = model.encode(points)
    finally:
        model.train(was_training)
    return scale_decoder_inputs(model.decoder, z_so3, z_inv, (queries - center[:, None, :]) / scale[:, None, None])


def decoder_input_rms(z_so3, z_inv, q) -> dict:
    """RMS of each input group of the decoder's first layer: ``inner`` ⟨z_so3_c, q⟩, ``length`` ‖q‖, ``z_inv``."""
    groups = {"inner": torch.einsum("bcx,bmx->bmc", z_so3, q), "length": torch.linalg.vector_norm(q, dim=-1),
              "z_inv": z_inv}
    return {k: float(v.square().mean().sqrt()) for k, v in groups.items()}


@torch.no_grad()
def scale_decoder_inputs(decoder, z_so3, z_inv, q) -> dict:
    """Divide `decoder`'s ``fc_in`` columns of each input group by its RMS over these inputs; the RMS."""
    rms = decoder_input_rms(z_so3, z_inv, q)
    c = z_so3.shape[1]
    w = decoder.fc_in.weight
    for cols, key in ((slice(0, c), "inner"), (slice(c, c + 1), "length"), (slice(c + 1, 2 * c + 1), "z_inv")):
        if not (math.isfinite(rms[key]) and rms[key] > 0):
            raise ValueError(f"cannot normalise the decoder inputs: the RMS of `{key}` is {rms[key]}")
        w[:, cols] /= rms[key]
    return rms
