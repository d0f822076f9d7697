"""The pose-retrieval codebook of a prior (reference §2.5): training-set latents and point clouds.

Built once from the training shapes with the NumPy encoder (no torch, no augmentation): per shape,
`n_store` surface points drawn with replacement plus the training noise, and a resample of N_O
of them fed to the encoder. Stored in the prior's weight file as extra arrays ``codebook.*``.

    >>> cb = build_codebook("weights/mug.npz", "cache/mug_train")      # dict of arrays
    >>> save_weights(..., extra_arrays=codebook_arrays(cb))            # or train(...) does it
    >>> cb = load_codebook(load_weights("weights/mug.npz"))             # the same dict back

Arrays (N shapes, c = ``c_dim``): ``z_so3`` (N, c, 3), ``z_inv`` (N, c), ``scale`` (N,),
``center`` (N, 3) the predicted centre (canonical frame), ``center_offset`` (N, 3) the encoder's
offset from the input centroid (what the authors store as ``center``), ``z_so3_basis`` (N, 3, 3),
``z_so3_proj`` (N, c, 3), ``z_so3_var`` (N, 3), ``bbox`` / ``bbox_c`` (N, 3) half extents and
centre of the stored cloud about the input centroid, ``pcl`` (N, n_store, 3) float16 (the noisy,
un-centred stored cloud), ``names`` (N,) str, ``meta`` (a JSON string: n_store, noise_std, seed,
conventions).

Differences from the authors, on purpose:

- **Deterministic PCA signs.** The authors take the eigenvectors of ``M = Σ_c z_c z_cᵀ`` as eigh
  returns them, whose signs are arbitrary, so the rotation-invariant descriptor
  ``proj = z_so3 · basis`` is only invariant up to per-column signs. Here every column k is
  flipped so that ``Σ_c proj[c, k]³ > 0`` (the third moment; ties, below 1e-9 of ``Σ|proj|³``,
  fall back to making the largest-magnitude entry positive). The rule depends on ``proj`` only, so
  ``proj`` of a rotated shape equals ``proj`` of the shape. The basis may be improper (det −1): it
  is a descriptor frame, not a pose. Use `pca_basis` on query latents too.
- **Both centres.** The authors keep only the encoder offset as ``center``; both are stored.
- **2000 stored points per shape**, not 5000 (chairs 30000): retrieval is as accurate (see
  `DEFAULT_STORE`), and the clouds are most of a weight file.
- ``pcl`` is float16 (a codebook of ~150 mugs × 5000 points is ~4.5 MB instead of 9). The weight
  format stores floating arrays as float32, so the file holds the float16 bit patterns as uint16
  (``meta["pcl_storage"]``); `load_codebook` turns them back into float16.
"""

from __future__ import annotations

import json
from typing import Any, Mapping

import numpy as np

__all__ = ["CODEBOOK_PREFIX", "DEFAULT_STORE", "pca_basis", "build_codebook", "codebook_arrays",
           "load_codebook"]

CODEBOOK_PREFIX = "codebook."
#: Points stored per shape. The authors store 5000 (chairs 30000, ``database_n_pcl_store``); 2000
#: retrieve poses as accurately on held-out shapes of every category (tools/codebook_size_study.py,
#: weights/TRAINING.md) and keep a 500-shape weight file under 8 MB instead of 16.
DEFAULT_STORE = {"mug": 2000, "kitchen": 2000, "chair": 2000}
_SIGN_RULE = "third-moment: sum_c proj[c,k]^3 > 0; tie (<1e-9 of sum|proj|^3): largest |proj[c,k]| positive"


def pca_basis(z_so3: np.ndarray):
    """PCA frame of equivariant codes with deterministic signs (see the module docstring).

    Parameters
    ----------
    z_so3 : (B, c, 3) or (c, 3)

    Returns
    -------
    basis : (B, 3, 3) float64, eigenvector columns in ascending eigenvalue order
    proj : (B, c, 3) float64, ``z_so3 @ basis``; invariant to rotations of the input
    var : (B, 3) float64, the eigenvalues of ``Σ_c z_c z_cᵀ`` (ascending)
    """
    z = np.asarray(z_so3, dtype=np.float64)
    single = z.ndim == 2
    if single:
        z = z[None]
    if z.ndim != 3 or z.shape[-1] != 3:
        raise ValueError(f"The parameter `z_so3` must have shape (B, c, 3) or (c, 3); got {np.shape(z_so3)}")
    m = np.einsum("bci,bcj->bij", z, z)
    var, basis = np.linalg.eigh(m)
    proj = z @ basis
    third = (proj ** 3).sum(axis=1)                                          # (B, 3)
    scale = (np.abs(proj) ** 3).sum(axis=1)
    arg = np.argmax(np.abs(proj), axis=1)                                    # (B, 3), first maximum
    largest = np.take_along_axis(proj, arg[:, None, :], axis=1)[:, 0]
    sign = np.where(np.abs(third) > 1e-9 * scale, np.sign(third), np.sign(largest))
    sign = np.where(sign == 0, 1.0, sign)
    basis = basis * sign[:, None, :]
    proj = proj * sign[:, None, :]
    if single:
        return basis[0], proj[0], var[0]
    return basis, proj, var


def _params_and_config(model_or_weightfile):
    """(params, NetworkConfig, categories or None) of a torch model, WeightFile, path or (params, config)."""
    from .config import NetworkConfig
    from .nn.params import parameter_shapes
    from .nn.weights import WeightFile, load_weights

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


def _guess_category(categories, config) -> str:
    if categories:
        if "chair" in categories:
            return "chair"
        if len(categories) > 1:
            return "kitchen"
        return "mug"
    return "chair" if config.n_points >= 1024 else "mug"


def build_codebook(model_or_weightfile, cache, *, n_store: int | None = None, noise_std: float | None = None,
                   seed: int = 12345, category: str | None = None, batch: int = 8, dtype=np.float32,
                   progress: bool = False) -> dict:
    """Encode every shape of a cache into the codebook (reference §2.5), with the NumPy encoder.

    Parameters
    ----------
    model_or_weightfile : ShapePriorNet, WeightFile, path, or (params, NetworkConfig)
    cache : shape cache or folder path (`efem_np.train.data.ShapeCache`); only ``surface`` is read
    n_store : int, optional
        Points kept per shape (default `DEFAULT_STORE`: 2000; the authors store 5000, chairs 30000).
    noise_std : float, optional
        Gaussian noise on the stored points, as in training (default: the category's
        `AugmentConfig.noise_std`, 0.01 for mugs/kitchen, 0.005 for chairs; the authors keep it on
        purpose).
    seed : int
        Shape i draws from ``default_rng(SeedSequence([seed, 4, i]))``: the codebook is a pure
        function of (weights, cache, arguments).
    category : {'mug', 'kitchen', 'chair'}, optional
        For the defaults; guessed from the weight file's categories (or N_O) when omitted.
    batch : int
        Shapes per encoder call (the authors use 8; the result does not depend on it).
    dtype : float32 (default, as the authors) or float64
        Encoder precision.

    Returns
    -------
    dict of arrays, see the module docstring (``meta`` is a dict here).
    """
    from .nn import Encoder
    from .train._cache import cache_names, open_cache
    from .train.augment import AugmentConfig

    params, config, categories = _params_and_config(model_or_weightfile)
    category = category or _guess_category(categories, config)
    n_store = int(n_store if n_store is not None else DEFAULT_STORE.get(category, 2000))
    if n_store < 1:
        raise ValueError(f"The parameter `n_store` must be >= 1; got {n_store}")
    if noise_std is None:
        noise_std = AugmentConfig.for_category(category if category in ("mug", "kitchen", "chair") else "mug").noise_std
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
                  "encoder_dtype": np.dtype(dtype).name, "n_points": n_pcl, "pca_sign_rule": _SIGN_RULE,
                  "pcl_storage": "float16 bit patterns in uint16", "center": "predicted centre (canonical frame)",
                  "center_offset": "encoder offset from the input centroid (the authors' `center`)"}
    return cb


def codebook_arrays(codebook: Mapping[str, Any]) -> dict:
    """The codebook as weight-file extra arrays: keys ``codebook.<name>``, pcl as uint16 bits, meta as JSON."""
    out = {}
    for k, v in codebook.items():
        if k == "meta":
            out[CODEBOOK_PREFIX + k] = np.array(json.dumps(dict(v), sort_keys=True))
        elif k == "pcl":
            out[CODEBOOK_PREFIX + k] = np.ascontiguousarray(np.asarray(v, dtype=np.float16)).view(np.uint16)
        else:
            out[CODEBOOK_PREFIX + k] = np.asarray(v)
    return out


def load_codebook(weights) -> dict | None:
    """The codebook stored in a weight file (a `WeightFile` or a path); None when it has none."""
    from .nn.weights import WeightFile, load_weights

    if not isinstance(weights, WeightFile):
        weights = load_weights(weights)
    found = {k[len(CODEBOOK_PREFIX):]: v for k, v in weights.extra.items() if k.startswith(CODEBOOK_PREFIX)}
    if not found:
        return None
    out = dict(found)
    if "meta" in out:
        out["meta"] = json.loads(str(np.asarray(out["meta"]).reshape(-1)[0]))  # stored 1-d (ascontiguousarray)
    if "pcl" in out and out["pcl"].dtype == np.uint16:
        out["pcl"] = out["pcl"].view(np.float16)
    return out
