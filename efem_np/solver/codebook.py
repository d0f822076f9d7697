"""The pose-retrieval codebook of a prior (docs/method.md §2.5): training-set latents and point clouds.

Built once from the training shapes (`efem_np.train.codebook.build_codebook`) and stored in the
prior's weight file as extra arrays ``codebook.*``; the solver reads it back here.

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
  `efem_np.families`), and the clouds are most of a weight file.
- ``pcl`` is float16, half the size of float32 at a precision far below the mesh error. The weight
  format stores floating arrays as float32, so the file holds the float16 bit patterns as uint16
  (``meta["pcl_storage"]``); `load_codebook` turns them back into float16.
"""

from __future__ import annotations

import json
from typing import Any, Mapping

import numpy as np

from .._json import json_safe

__all__ = ["CODEBOOK_PREFIX", "PCA_SIGN_RULE", "pca_basis", "codebook_arrays", "load_codebook"]

CODEBOOK_PREFIX = "codebook."
PCA_SIGN_RULE = "third-moment: sum_c proj[c,k]^3 > 0; tie (<1e-9 of sum|proj|^3): largest |proj[c,k]| positive"
"""`pca_basis`'s sign rule, as a codebook's ``meta`` records it."""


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


def codebook_arrays(codebook: Mapping[str, Any]) -> dict:
    """The codebook as weight-file extra arrays: keys ``codebook.<name>``, pcl as uint16 bits, meta as JSON."""
    out = {}
    for k, v in codebook.items():
        if k == "meta":
            out[CODEBOOK_PREFIX + k] = np.array(json.dumps(json_safe(dict(v)), sort_keys=True))
        elif k == "pcl":
            out[CODEBOOK_PREFIX + k] = np.ascontiguousarray(np.asarray(v, dtype=np.float16)).view(np.uint16)
        else:
            out[CODEBOOK_PREFIX + k] = np.asarray(v)
    return out


def load_codebook(weights) -> dict | None:
    """The codebook stored in a weight file (a `WeightFile` or a path); None when it has none."""
    from ..nn.weights import WeightFile, load_weights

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
