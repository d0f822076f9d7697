"""Export a trained `ShapePriorNet`, and convert the authors' EFEM checkpoints (needs torch).

- `export_numpy` / `save_prior`: our ``.npz`` weight format (`efem_np.nn.weights`).
- `export_run`: the weight file of a training run, with its codebook and training card.
- `to_authors_state_dict` / `write_authors_checkpoint`: the authors' checkpoint layout (docs/method.md §1.5),
  e.g. to feed our priors to their code or to test the converter.
- `state_dict_from_authors`, `config_from_state_dict`, `check_state_dict`, `convert_checkpoint`: the
  other way round, used by ``tools/convert_efem_checkpoint.py``.
"""

from __future__ import annotations

import os
import pathlib
import platform
import pickle
import re
import time
from collections import OrderedDict
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from .._json import json_safe
from .._parallel import usable_cores
from ..config import NetworkConfig
from ..families import FAMILIES
from ..io import file_digest
from ..nn.params import parameter_shapes
from ..solver.codebook import codebook_arrays
from ._cache import cache_names, cache_source
from .codebook import build_codebook
from .model import ShapePriorNet

__all__ = ["export_numpy", "save_prior", "export_run", "to_authors_state_dict",
           "write_authors_checkpoint", "state_dict_from_authors", "config_from_state_dict",
           "check_state_dict", "load_authors_checkpoint", "convert_checkpoint"]

AUTHORS_PREFIX = "network_dict."

#: The `NetworkConfig` fields that the shapes of a checkpoint do not tell: the family's (docs/method.md §1.1).
_NOT_IN_SHAPES = ("down_sample_factors", "n_points", "center_pred_scale")


# -- our format ----------------------------------------------------------------------------------------
def export_numpy(model: ShapePriorNet) -> "OrderedDict[str, np.ndarray]":
    """float32 copies of every parameter, keyed and ordered as ``parameter_shapes(model.cfg)``."""
    state = model.state_dict()
    return OrderedDict((k, state[k].detach().cpu().numpy().astype(np.float32, copy=True))
                       for k in parameter_shapes(model.cfg))


def save_prior(model: ShapePriorNet, path, *, categories: Sequence[str], up_axis: str = "y",
               training_card: Mapping | None = None, extra_arrays: Mapping[str, np.ndarray] | None = None):
    """Write `model` as an ``.npz`` weight file (`efem_np.nn.weights.save_weights`); returns the path."""
    from ..nn.weights import save_weights

    return save_weights(path, export_numpy(model), model.cfg, categories=categories, up_axis=up_axis,
                        training_card=training_card, extra_arrays=extra_arrays)


# -- the weight file of a training run ---------------------------------------------------------------------
def export_run(model, state: dict, cfg, weights_path, train_cache, cache_dir, val_cache, val_cache_dir, *,
               n_val: int, finished: bool) -> pathlib.Path:
    """Write the weight file of a training run: its best model (else `model`), the codebook built
    from `train_cache`, and the training card (data, schedule, IoUs, losses, machine)."""
    chosen = "best" if state["best_model"] is not None else "final"
    out_model = model
    if state["best_model"] is not None:
        out_model = ShapePriorNet(model.cfg)
        out_model.load_state_dict(state["best_model"])
    out_model.eval()
    extra = None
    codebook_meta = None
    t0 = time.monotonic()
    if cfg.codebook:
        cb = build_codebook(out_model, train_cache, n_store=cfg.codebook_points, noise_std=cfg.augment.noise_std,
                            seed=cfg.seed, category=cfg.category)
        extra = codebook_arrays(cb)
        codebook_meta = {**cb["meta"], "n_shapes": int(len(cb["names"])), "build_s": round(time.monotonic() - t0, 2)}

    card = {
        "trainer": "efem_np.train.loop",
        "category": cfg.category,
        "data": {"n_train_shapes": len(train_cache), "n_val_shapes": n_val,
                 "train": cache_source(train_cache, cache_dir),
                 "val": cache_source(val_cache, val_cache_dir) if val_cache is not None else None,
                 "train_names_head": cache_names(train_cache)[:5], "seed": cfg.seed,
                 "frame": "normalised canonical: Z up, bbox centre 0, longest side 1"},
        "iterations": state["iteration"], "iterations_planned": cfg.iterations, "finished": finished,
        "batch_size": cfg.batch_size, "wall_time_s": round(state["elapsed_s"], 1),
        "s_per_iteration": round(state["elapsed_s"] / max(state["iteration"], 1), 3),
        "machine": _machine(),
        "val_iou": {"final": json_safe(state["last_iou"]), "best": json_safe(state["best_iou"]),
                    "best_iteration": state["best_iteration"], "exported": chosen,
                    "curve": [[int(i), float(v)] for i, v in state["val_history"]][-50:]},
        "loss_curve": _loss_curve(state["history"]),
        "skipped_steps": state["skipped"],
        "network": model.cfg.to_dict(),
        "train_config": {k: v for k, v in cfg.to_dict().items() if k != "network"},
        "codebook": codebook_meta,
        "init_from": state.get("init_from"),
    }
    categories = list(cfg.categories) if cfg.categories else list(FAMILIES[cfg.category].categories)
    return pathlib.Path(save_prior(out_model, weights_path, categories=categories, up_axis=cfg.up_axis,
                                   training_card=card, extra_arrays=extra))


def _loss_curve(history: list, points: int = 12) -> list:
    """[iteration, mean loss] over `points` equal windows of the logged history."""
    if not history:
        return []
    chunks = np.array_split(np.arange(len(history)), min(points, len(history)))
    return [[int(history[c[-1]]["iteration"]), float(np.mean([history[i]["loss"] for i in c]))] for c in chunks if len(c)]


def _machine() -> dict:
    return {"cpu_count": os.cpu_count(), "usable_cpus": usable_cores(), "torch_threads": torch.get_num_threads(),
            "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__}


# -- the authors' format ---------------------------------------------------------------------------------
def to_authors_state_dict(model: ShapePriorNet) -> "OrderedDict[str, torch.Tensor]":
    """``model.state_dict()`` with every key prefixed ``network_dict.`` (CPU tensor copies)."""
    return OrderedDict((AUTHORS_PREFIX + k, v.detach().cpu().clone()) for k, v in model.state_dict().items())


def write_authors_checkpoint(model: ShapePriorNet, path, epoch: int = 0) -> pathlib.Path:
    """``torch.save`` a checkpoint laid out as the authors' (``model_state_dict`` etc., docs/method.md §1.5)."""
    path = pathlib.Path(path)
    torch.save({"model_state_dict": to_authors_state_dict(model), "optimizers_state_dict": [],
                "batch": 0, "epoch": int(epoch)}, path)
    return path


def _to_numpy(name: str, v) -> np.ndarray:
    if isinstance(v, torch.Tensor):
        return v.detach().cpu().numpy()
    if isinstance(v, np.ndarray):
        return v
    raise ValueError(f"state dict entry {name!r} is a {type(v).__name__}, not a tensor")


def _looks_like_state_dict(obj) -> bool:
    return isinstance(obj, Mapping) and len(obj) > 0 and all(
        isinstance(k, str) and isinstance(v, (torch.Tensor, np.ndarray)) for k, v in obj.items())


def state_dict_from_authors(sd: Mapping[str, Any]) -> "OrderedDict[str, np.ndarray]":
    """Map an authors' state dict (or a checkpoint holding ``model_state_dict``) to our names.

    A leading ``module.`` (DataParallel) and then ``network_dict.`` are stripped; as the authors'
    inference loader does, only the encoder and decoder are kept (keys now starting with
    ``encoder.`` or ``decoder.``), everything else is ignored. Values become NumPy arrays of their
    own dtype, in the checkpoint's order.

    Raises
    ------
    ValueError
        Not a state dict, a non-tensor entry, two keys that map to the same name, or no
        encoder/decoder key at all.
    """
    if isinstance(sd, Mapping) and "model_state_dict" in sd:
        sd = sd["model_state_dict"]
    if not isinstance(sd, Mapping):
        raise ValueError(f"expected a state dict (a mapping of names to tensors); got {type(sd).__name__}")
    out = OrderedDict()
    for key, value in sd.items():
        if not isinstance(key, str):
            raise ValueError(f"state dict keys must be strings; got {key!r}")
        name = key[len("module."):] if key.startswith("module.") else key
        name = name[len(AUTHORS_PREFIX):] if name.startswith(AUTHORS_PREFIX) else name
        if name.split(".", 1)[0] not in ("encoder", "decoder"):
            continue
        if name in out:
            raise ValueError(f"state dict keys {key!r} and another key both map to {name!r}")
        out[name] = _to_numpy(key, value)
    if not out:
        raise ValueError("state dict has no encoder or decoder parameters (no key like "
                         "'network_dict.encoder.V_list.0.lin.weight')")
    return out


def _shape(sd: Mapping, key: str, why: str) -> tuple:
    if key not in sd:
        raise ValueError(f"state dict lacks {key!r}, needed to infer {why}")
    return tuple(np.shape(sd[key]))


def _indices(sd: Mapping, prefix: str, suffix: str) -> list:
    out = []
    for k in sd:
        if k.startswith(prefix) and k.endswith(suffix):
            mid = k[len(prefix):len(k) - len(suffix)]
            if mid.isdigit():
                out.append(int(mid))
    return sorted(out)


def config_from_state_dict(sd: Mapping[str, Any], category: str, **overrides) -> NetworkConfig:
    """Infer the `NetworkConfig` of a state dict in our names (see `state_dict_from_authors`).

    From the shapes: ``feat_dims`` (``V_list.{i}.lin``), ``atten_start_layer`` (lowest ``Q_list``
    index, else 100), ``res_global_start_layer`` (layers minus the number of global convs, None if
    there are none), ``c_dim`` (``conv_c``), ``center_hidden`` (``fc_center.fc0``),
    ``decoder_hidden`` and ``decoder_blocks``. From `category`, a family of `efem_np.families` ('mug',
    'kitchen', 'chair'): ``down_sample_factors``, ``n_points``, ``center_pred_scale``. Every other field keeps the
    authors' value (the `NetworkConfig` defaults). Keyword `overrides` replace any field last.

    The result is not checked against the shapes; call `check_state_dict` for that.
    """
    if category not in FAMILIES:
        raise ValueError(f"The parameter `category` must be one of {', '.join(map(repr, FAMILIES))}; "
                         f"got {category!r}")
    layers = _indices(sd, "encoder.V_list.", ".lin.weight")
    if not layers:
        raise ValueError("state dict lacks 'encoder.V_list.0.lin.weight', needed to infer `feat_dims`")
    if layers != list(range(len(layers))):
        raise ValueError(f"state dict has encoder layers {layers}; expected consecutive layers from 0 "
                         f"(missing 'encoder.V_list.<i>.lin.weight')")
    feat_dims = tuple(_shape(sd, f"encoder.V_list.{i}.lin.weight", "`feat_dims`")[0] for i in layers)
    attn = _indices(sd, "encoder.Q_list.", ".lin.weight")
    n_global = len(_indices(sd, "encoder.global_conv_list.", ".lin.weight"))
    blocks = _indices(sd, "decoder.block", ".fc_0.weight")
    fields = dict(
        feat_dims=feat_dims,
        atten_start_layer=attn[0] if attn else 100,
        res_global_start_layer=len(layers) - n_global if n_global else None,
        c_dim=_shape(sd, "encoder.conv_c.lin.weight", "`c_dim`")[0],
        center_hidden=_shape(sd, "encoder.fc_center.fc0.lin.weight", "`center_hidden`")[0],
        decoder_hidden=_shape(sd, "decoder.fc_in.weight", "`decoder_hidden`")[0],
        decoder_blocks=len(blocks),
    )
    family = NetworkConfig(**FAMILIES[category].network)
    fields.update({k: getattr(family, k) for k in _NOT_IN_SHAPES})
    fields.update(overrides)
    return NetworkConfig(**fields)


def _listing(names: list, limit: int = 8) -> str:
    shown = ", ".join(names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def check_state_dict(sd: Mapping[str, Any], cfg: NetworkConfig) -> None:
    """Raise ValueError naming the missing, extra and wrongly shaped keys of `sd` for `cfg`."""
    expected = parameter_shapes(cfg)
    missing = [k for k in expected if k not in sd]
    extra = [k for k in sd if k not in expected]
    bad = [f"{k} {tuple(np.shape(sd[k]))} (expected {tuple(s)})" for k, s in expected.items()
           if k in sd and tuple(np.shape(sd[k])) != tuple(s)]
    problems = []
    if missing:
        problems.append(f"missing keys: {_listing(missing)}")
    if extra:
        problems.append(f"extra keys: {_listing(extra)}")
    if bad:
        problems.append(f"mismatched shapes: {_listing(bad)}")
    if problems:
        raise ValueError("state dict does not match the inferred network config; " + "; ".join(problems))


def _numpy_safe_globals() -> list:
    """NumPy scalars and dtypes, which checkpoints often hold in their metadata (e.g. a metric)."""
    try:
        from numpy._core.multiarray import scalar
    except ImportError:  # NumPy < 2
        from numpy.core.multiarray import scalar
    out = [scalar, (scalar, "numpy.core.multiarray.scalar"), (scalar, "numpy._core.multiarray.scalar"), np.dtype]
    dtypes = getattr(np, "dtypes", None)
    if dtypes is not None:
        out += [getattr(dtypes, n) for n in dir(dtypes) if n.endswith("DType")]
    return out


def _torch_reason(e: BaseException) -> str:
    """The informative line of a torch.load error, without ANSI codes."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(e))
    m = re.search(r"WeightsUnpickler error:\s*(.+)", text)
    if m:
        return m.group(1).strip().split(" was not an allowed global")[0]
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[0] if lines else type(e).__name__


def load_authors_checkpoint(path, *, trust_pickle: bool = False):
    """Read an authors' ``.pt`` file; returns ``(state_dict in our names, epoch or None)``.

    Loads with ``weights_only=True`` (tensors, containers and NumPy scalars only). A checkpoint
    holding other Python objects is refused unless `trust_pickle` is true, which unpickles it fully
    and so runs code from the file: only for files from a trusted source.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        with torch.serialization.safe_globals(_numpy_safe_globals()):
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        reason = _torch_reason(e)
        if not reason.startswith("Unsupported global"):
            raise ValueError(f"checkpoint {path} is not a readable torch checkpoint ({reason})") from None
        if not trust_pickle:
            raise ValueError(f"checkpoint {path} holds Python objects that weights_only loading refuses "
                             f"({reason}); if you trust the file, pass --trust-pickle") from None
        obj = torch.load(path, map_location="cpu", weights_only=False)
    except (RuntimeError, EOFError, OSError) as e:
        raise ValueError(f"checkpoint {path} is not a readable torch checkpoint ({_torch_reason(e)})") from None
    epoch = None
    if isinstance(obj, Mapping) and "model_state_dict" in obj:
        epoch = obj.get("epoch")
        sd = obj["model_state_dict"]
    elif _looks_like_state_dict(obj):
        sd = obj
    else:
        raise ValueError(f"checkpoint {path} holds neither `model_state_dict` nor a state dict "
                         f"(got {type(obj).__name__})")
    if epoch is not None:
        epoch = int(epoch)
    return state_dict_from_authors(sd), epoch


def convert_checkpoint(ckpt_path, out_path, *, category: str, categories: Sequence[str] | None = None,
                       up_axis: str = "y", trust_pickle: bool = False, **overrides) -> NetworkConfig:
    """Convert an authors' EFEM checkpoint into our ``.npz`` weight file; returns the inferred config.

    `category` picks the preset of `config_from_state_dict` ('mug', 'kitchen' or 'chair');
    `categories` are the names written into the file (default: the preset's). Keyword `overrides`
    set any `NetworkConfig` field (e.g. ``n_points=1024``). The training card records the source
    file name, its sha256 and epoch.
    """
    from ..nn.weights import save_weights

    ckpt_path = pathlib.Path(ckpt_path)
    sd, epoch = load_authors_checkpoint(ckpt_path, trust_pickle=trust_pickle)
    cfg = config_from_state_dict(sd, category, **overrides)
    check_state_dict(sd, cfg)
    if categories is None:
        categories = FAMILIES[category].categories
    card = {
        "source": "converted from an authors' EFEM checkpoint (JiahuiLei/EFEM)",
        "source_checkpoint": os.path.basename(str(ckpt_path)),
        "source_sha256": file_digest(ckpt_path),
        "source_epoch": epoch,
        "preset": category,
        "converted_by": "tools/convert_efem_checkpoint.py",
    }
    params = {k: np.asarray(sd[k], dtype=np.float32) for k in parameter_shapes(cfg)}
    save_weights(out_path, params, cfg, categories=list(categories), up_axis=up_axis, training_card=card)
    return cfg
