"""Building the pose-retrieval codebook of a prior from its training shapes (docs/method.md §2.5).

Built once with the NumPy encoder (no torch, no augmentation): per shape, `n_store` surface points
drawn with replacement plus the training noise, and a resample of N_O of them fed to the encoder.
The arrays and their storage in a weight file are described in `efem_np.solver.codebook`.

    >>> cb = build_codebook("weights/mug.npz", "cache/mug_train")      # dict of arrays
    >>> save_weights(..., extra_arrays=codebook_arrays(cb))            # or train(...) does it
"""

from __future__ import annotations

import numpy as np

from ..config import NetworkConfig
from ..families import DEFAULT_FAMILY, FAMILIES, family_covering
from ..solver.codebook import PCA_SIGN_RULE, pca_basis
from ._cache import cache_names, open_cache
from .augment import AugmentConfig

__all__ = ["build_codebook"]


def _params_and_config(model_or_weightfile):
    """(params, NetworkConfig, categories or None) of a torch model, WeightFile, path or (params, config)."""
    from ..config import NetworkConfig
    from ..nn.params import parameter_shapes
    from ..nn.weights import WeightFile, load_weights

    obj = model_or_weightfile
    if isinstance(obj, tuple) and len(obj) == 2 and isinstance(obj[1], NetworkConfig):
        return dict(obj[0]), obj[1], None
    if isinstance(obj, WeightFile):
        return obj.params, obj.config, obj.categories
    if hasattr(obj, "state_dict") and isinstance(getattr(obj, "cfg", None), NetworkConfig):  # ShapePriorNet
        state = obj.state_dict()
        return ({k: state[k].detach().cpu().numpy().astype(np.float32) for k in parameter_shapes(obj.cfg)},
                obj.cfg, None)
    weights = load_weights(obj)
    return weights.params, weights.config, weights.categories


def _family_for(categories, config) -> str:
    exact = family_covering(categories)
    if exact is not None:
        return exact.name
    if categories:
        wider = [f for f in FAMILIES.values() if set(categories) <= set(f.categories)]
        return min(wider, key=lambda f: len(f.categories)).name if wider else DEFAULT_FAMILY
    same_input = [f.name for f in FAMILIES.values() if f.network.get("n_points", NetworkConfig().n_points)
                  == config.n_points]
    return same_input[0] if same_input else DEFAULT_FAMILY


def build_codebook(model_or_weightfile, cache, *, n_store: int | None = None, noise_std: float | None = None,
                   seed: int = 12345, category: str | None = None, batch: int = 8, dtype=np.float32,
                   progress: bool = False) -> dict:
    """Encode every shape of a cache into the codebook (docs/method.md §2.5), with the NumPy encoder.

    Parameters
    ----------
    model_or_weightfile : ShapePriorNet, WeightFile, path, or (params, NetworkConfig)
    cache : shape cache or folder path (`efem_np.train.data.ShapeCache`); only ``surface`` is read
    n_store : int, optional
        Points kept per shape (default: the family's `efem_np.families.Family.n_store`).
    noise_std : float, optional
        Gaussian noise on the stored points, as in training (default: the family's
        `AugmentConfig.noise_std`; the authors keep it on purpose).
    seed : int
        Shape i draws from ``default_rng(SeedSequence([seed, 4, i]))``: the codebook is a pure
        function of (weights, cache, arguments).
    category : str, optional
        The family (`efem_np.families.FAMILIES`) whose defaults apply. When omitted, the family
        that covers exactly the weight file's categories, else the smallest one that covers them
        all; without categories, the first family whose network takes as many input points.
    batch : int
        Shapes per encoder call (the authors use 8; the result does not depend on it).
    dtype : float32 (default, as the authors) or float64
        Encoder precision.

    Returns
    -------
    dict of arrays, see `efem_np.solver.codebook` (``meta`` is a dict here).
    """
    from ..nn import Encoder

    params, config, categories = _params_and_config(model_or_weightfile)
    if category is None:
        category = _family_for(categories, config)
    family = FAMILIES.get(category, FAMILIES[DEFAULT_FAMILY])
    n_store = int(n_store if n_store is not None else family.n_store)
    if n_store < 1:
        raise ValueError(f"The parameter `n_store` must be >= 1; got {n_store}")
    if noise_std is None:
        noise_std = AugmentConfig.for_category(family.name).noise_std
    if int(batch) < 1:
        raise ValueError(f"The parameter `batch` must be >= 1; got {batch}")
    cache = open_cache(cache)
    names = cache_names(cache)
    if not names:
        raise ValueError("the shape cache holds no shapes")
    encoder = Encoder(params, config, dtype=dtype)
    n_pcl = config.n_points
    out = {k: [] for k in ("z_so3", "z_inv", "scale", "center", "center_offset", "bbox", "bbox_c", "pcl")}
    from tqdm import tqdm

    starts = range(0, len(names), int(batch))
    for start in tqdm(starts, desc="codebook", disable=not progress):
        stored, fewer = [], []
        for i in range(start, min(start + int(batch), len(names))):
            surface = np.asarray(cache[i]["surface"], dtype=np.float64)
            if surface.ndim != 2 or surface.shape[1] != 3 or len(surface) == 0:
                raise ValueError(f"shape {names[i]!r}: `surface` must be (S, 3) with S > 0; got {surface.shape}")
            rng = np.random.default_rng(np.random.SeedSequence([int(seed), 4, i]))
            pts = surface[rng.integers(0, len(surface), n_store)] + noise_std * rng.standard_normal((n_store, 3))
            stored.append(pts)
            fewer.append(pts[rng.integers(0, n_store, n_pcl)])
        fewer = np.stack(fewer)
        lat = encoder(fewer)
        centroid = fewer.mean(axis=1)                                  # float64, as the encoder's
        out["z_so3"].append(lat.z_so3)
        out["z_inv"].append(lat.z_inv)
        out["scale"].append(lat.scale)
        out["center"].append(lat.center)
        out["center_offset"].append(np.asarray(lat.center, dtype=np.float64) - centroid)
        for pts, c in zip(stored, centroid):
            rel = pts - c
            lo, hi = rel.min(axis=0), rel.max(axis=0)
            out["bbox"].append((hi - lo) / 2)
            out["bbox_c"].append((hi + lo) / 2)
            out["pcl"].append(pts.astype(np.float16))
    cb = {k: np.concatenate(v).astype(np.float32) if k in ("z_so3", "z_inv", "scale", "center", "center_offset")
          else np.stack(v) for k, v in out.items()}
    cb["bbox"] = cb["bbox"].astype(np.float32)
    cb["bbox_c"] = cb["bbox_c"].astype(np.float32)
    basis, proj, var = pca_basis(cb["z_so3"])
    cb["z_so3_basis"] = basis.astype(np.float32)
    cb["z_so3_proj"] = proj.astype(np.float32)
    cb["z_so3_var"] = var.astype(np.float32)
    cb["names"] = np.array(names, dtype=str)
    cb["meta"] = {"n_store": n_store, "noise_std": float(noise_std), "seed": int(seed), "category": category,
                  "encoder_dtype": np.dtype(dtype).name, "n_points": n_pcl, "pca_sign_rule": PCA_SIGN_RULE,
                  "pcl_storage": "float16 bit patterns in uint16", "center": "predicted centre (canonical frame)",
                  "center_offset": "encoder offset from the input centroid (the authors' `center`)"}
    return cb
