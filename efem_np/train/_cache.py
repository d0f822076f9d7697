"""Opening shape caches for training and codebooks (no torch).

A *shape cache* is anything with ``len(cache)``, ``cache[i] -> dict of arrays`` and, optionally,
``cache.names``: `efem_np.train.data.ShapeCache` over a folder, or any object of that shape (the
tests use in-memory ones). Each item holds, in the normalised canonical frame (Z up, bbox centre
0, longest side 1, SDF negative inside): ``uniform`` (M, 4) and ``near`` (M', 4) xyz + SDF,
``surface`` (S, 3), ``views`` (P, 3) with ``view_offsets`` (V + 1,) int64.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

__all__ = ["REQUIRED_KEYS", "open_cache", "cache_names", "cache_source", "shape_classes", "load_shapes"]

REQUIRED_KEYS = ("uniform", "near", "surface", "views", "view_offsets")


def open_cache(cache: Any):
    """A shape cache from a folder path (via `efem_np.train.data.ShapeCache`) or a cache object."""
    if isinstance(cache, (str, os.PathLike)):
        path = os.fspath(cache)
        if not os.path.exists(path):
            raise FileNotFoundError(f"shape cache {path} does not exist")
        from .data import ShapeCache  # the cache format belongs to efem_np.train.data

        return ShapeCache(path)
    if not (hasattr(cache, "__len__") and hasattr(cache, "__getitem__")):
        raise TypeError(f"a shape cache must be a folder path or an object with len() and [i]; "
                        f"got {type(cache).__name__}")
    return cache


def cache_names(cache) -> list:
    """Shape names (``cache.names`` if it has them, else ``shape_<i>``)."""
    names = getattr(cache, "names", None)
    if names is None:
        return [f"shape_{i}" for i in range(len(cache))]
    names = list(names() if callable(names) else names)
    if len(names) != len(cache):
        raise ValueError(f"shape cache has {len(cache)} shapes but {len(names)} names")
    return [str(n) for n in names]


def cache_source(cache, given) -> dict:
    """What a training card records about a cache: its path, settings (seed included) and metadata."""
    out = {"path": os.fspath(given) if isinstance(given, (str, os.PathLike)) else type(cache).__name__}
    settings = getattr(cache, "settings", None)
    if isinstance(settings, dict):
        out["settings"] = settings
    skipped = getattr(cache, "skipped", None)
    if isinstance(skipped, (list, tuple)):
        out["n_skipped"] = len(skipped)
    for attr in ("meta", "info", "metadata"):
        value = getattr(cache, attr, None)
        if isinstance(value, dict):
            out[attr] = value
            break
    return out


def shape_classes(names) -> list:
    """The class of each shape from its name: the part before the first '/' ('' without one)."""
    return [n.split("/", 1)[0] if "/" in n else "" for n in names]


def load_shapes(cache, keys=REQUIRED_KEYS, *, what: str = "shape cache") -> list:
    """Every shape of `cache` as a dict of the requested arrays (checked), read once."""
    if len(cache) == 0:
        raise ValueError(f"{what} holds no shapes")
    out = []
    names = cache_names(cache)
    for i in range(len(cache)):
        item = cache[i]
        missing = [k for k in keys if k not in item]
        if missing:
            raise ValueError(f"{what} shape {names[i]!r} lacks the arrays {missing} (has {sorted(item)})")
        shape = {k: np.asarray(item[k]) for k in keys}
        for k in ("uniform", "near"):
            if k in shape and (shape[k].ndim != 2 or shape[k].shape[1] != 4 or len(shape[k]) == 0):
                raise ValueError(f"{what} shape {names[i]!r}: `{k}` must be (M, 4) xyz + sdf with M > 0; "
                                 f"got {shape[k].shape}")
        if "surface" in shape and (shape["surface"].ndim != 2 or shape["surface"].shape[1] != 3
                                   or len(shape["surface"]) == 0):
            raise ValueError(f"{what} shape {names[i]!r}: `surface` must be (S, 3) with S > 0; got "
                             f"{shape['surface'].shape}")
        if "view_offsets" in shape:
            off = shape["view_offsets"]
            if off.ndim != 1 or len(off) < 2 or off[0] != 0 or off[-1] != len(shape["views"]) or np.any(np.diff(off) < 0):
                raise ValueError(f"{what} shape {names[i]!r}: `view_offsets` must rise from 0 to len(views) "
                                 f"= {len(shape['views'])}; got {off.tolist()}")
        out.append(shape)
    return out
