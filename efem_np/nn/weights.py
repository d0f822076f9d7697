"""The ``.npz`` weight format of a shape prior: save, load and verify.

A weight file is a NumPy ``.npz`` archive (loadable with ``allow_pickle=False``) holding

- one float32 array per network parameter, named as in `efem_np.nn.params.parameter_shapes`
  (the authors' state_dict keys without ``network_dict.``);
- optional auxiliary arrays (e.g. the pose-retrieval codebook) under the prefix ``extra.``;
- ``__header__``: a 0-d unicode array holding a JSON object with ``schema`` ("efem_np.weights"),
  ``schema_version``, ``config`` (`NetworkConfig.to_dict`), ``up_axis``, ``categories``,
  ``training_card``, ``parameters`` and ``extra_arrays`` (name, shape, dtype of each array) and
  ``sha256``.

The hash covers every array but the header: for each stored name in sorted order it takes the name
(utf-8), a NUL byte, the little-endian dtype string (``<f4``), a NUL byte, the shape as
comma-separated decimals, a NUL byte, then the array's C-contiguous bytes. Any tool can recompute
it with `array_digest`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import pathlib
import zipfile
import zlib
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from ..config import NetworkConfig
from ..io import atomic_write
from .params import parameter_shapes

__all__ = ["SCHEMA", "SCHEMA_VERSION", "SUPPORTED_SCHEMA_VERSIONS", "EXTRA_PREFIX", "WeightFileError",
           "WeightFile", "save_weights", "load_weights", "read_header", "array_digest"]

SCHEMA = "efem_np.weights"
SCHEMA_VERSION = 1
SUPPORTED_SCHEMA_VERSIONS = (1,)
EXTRA_PREFIX = "extra."
HEADER_KEY = "__header__"
UP_AXES = ("x", "y", "z")
_STORED_KINDS = "biufU"  # bool, int, uint, float, unicode: everything np.load reads without pickle


class WeightFileError(ValueError):
    """A weight file cannot be read or fails its checks; the message names the file and the fault."""


@dataclass(frozen=True)
class WeightFile:
    """A loaded weight file.

    Attributes
    ----------
    params : dict of str to ndarray
        The network parameters, read-only, in the dtype asked of `load_weights`, in the order of
        `parameter_shapes`.
    extra : dict of str to ndarray
        The auxiliary arrays, read-only, keyed without the ``extra.`` prefix. Floating arrays are
        cast like `params`; integer, bool and string arrays keep their dtype.
    config : NetworkConfig
        The architecture the parameters belong to.
    header : dict
        The parsed JSON header.
    path : pathlib.Path
    """

    params: dict
    extra: dict
    config: NetworkConfig
    header: dict
    path: pathlib.Path

    @property
    def up_axis(self) -> str:
        return self.header["up_axis"]

    @property
    def categories(self) -> list:
        return list(self.header["categories"])

    @property
    def training_card(self) -> dict:
        return self.header["training_card"]

    @property
    def sha256(self) -> str:
        return self.header["sha256"]


def array_digest(arrays: Mapping[str, np.ndarray]) -> str:
    """The sha256 hex digest of `arrays` as stored in a weight file (see the module docstring)."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}\0{a.dtype.str}\0{','.join(map(str, a.shape))}\0".encode())
        h.update(a.reshape(-1).view(np.uint8))
    return h.hexdigest()


def _describe(arrays: Mapping[str, np.ndarray]) -> list:
    return [{"name": k, "shape": list(a.shape), "dtype": a.dtype.str} for k, a in arrays.items()]


def _json_default(obj):
    if isinstance(obj, (np.ndarray, np.generic)):
        return obj.tolist()
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serialisable")


def _check_meta(up_axis, categories, training_card, where: str) -> list:
    """Check the metadata; raise ValueError (saving) or WeightFileError (`where` names the file)."""
    err = WeightFileError if where else ValueError
    if not isinstance(up_axis, str) or up_axis not in UP_AXES:
        raise err(f"{where}`up_axis` must be one of {', '.join(map(repr, UP_AXES))}; got {up_axis!r}")
    if isinstance(categories, str) or not isinstance(categories, Iterable):
        raise err(f"{where}`categories` must be a non-empty list of str (e.g. ['mug']); got {categories!r}")
    categories = list(categories)
    if not categories:
        raise err(f"{where}`categories` must be a non-empty list of str (e.g. ['mug']); got []")
    if not all(isinstance(c, str) and c for c in categories) or len(set(categories)) != len(categories):
        raise err(f"{where}`categories` must be distinct non-empty strings; got {categories!r}")
    if not isinstance(training_card, Mapping):
        raise err(f"{where}`training_card` must be a dict; got {type(training_card).__name__}")
    return [str(c) for c in categories]


def save_weights(path, params: Mapping[str, np.ndarray], config: NetworkConfig, *,
                 categories: Sequence[str], up_axis: str = "y", training_card: Mapping | None = None,
                 extra_arrays: Mapping[str, np.ndarray] | None = None) -> pathlib.Path:
    """Write a weight file atomically.

    Parameters
    ----------
    path : str or path-like
        Target file, written as given (no suffix is added). The folder must exist. The file is
        written to a temporary file in the same folder, synced and renamed over `path`, so a failure
        leaves any previous file untouched.
    params : mapping of str to array_like
        Exactly the names and shapes of ``parameter_shapes(config)``, finite; stored as float32.
    config : NetworkConfig
    categories : sequence of str
        Category names of the prior, non-empty and distinct.
    up_axis : {'x', 'y', 'z'}
        The up axis of the prior's canonical frame.
    training_card : mapping, optional
        JSON-serialisable description of how the weights were made (data, iterations, time,
        metrics). NumPy scalars and arrays are converted to lists; NaN and inf are refused.
    extra_arrays : mapping of str to array_like, optional
        Auxiliary arrays (e.g. codebook latents and point clouds), stored as ``extra.<key>``.
        Floating arrays are stored as float32; bool, integer and unicode arrays keep their dtype.

    Returns
    -------
    pathlib.Path
        The path written.

    Raises
    ------
    ValueError
        Parameters missing, unexpected or of the wrong shape (all named), bad metadata, or a
        training card that is not JSON.
    TypeError
        `config` is not a `NetworkConfig`.
    """
    if not isinstance(config, NetworkConfig):
        raise TypeError(f"`config` must be a NetworkConfig; got {type(config).__name__}")
    training_card = {} if training_card is None else training_card
    categories = _check_meta(up_axis, categories, training_card, "")
    expected = parameter_shapes(config)
    missing = [k for k in expected if k not in params]
    unexpected = sorted(k for k in params if k not in expected)
    if missing or unexpected:
        raise ValueError(f"`params` do not match the NetworkConfig: missing {missing}, unexpected {unexpected}")
    arrays = {}
    bad = []
    for k, shape in expected.items():
        a = np.asarray(params[k])
        if a.shape != tuple(shape):
            bad.append(f"{k}: expected {tuple(shape)}, got {a.shape}")
        elif a.dtype.kind not in "biuf":
            bad.append(f"{k}: expected a real array, got dtype {a.dtype}")
        else:
            with np.errstate(over="ignore", invalid="ignore"):  # out of float32 range becomes inf: caught below
                arrays[k] = np.ascontiguousarray(a, dtype="<f4")
            if not np.isfinite(arrays[k]).all():
                bad.append(f"{k}: {np.count_nonzero(~np.isfinite(arrays[k]))} values are NaN or inf as float32")
    if bad:
        raise ValueError("`params` have wrong shapes, dtypes or values: " + "; ".join(bad))
    extra_meta = {}
    for k, v in (extra_arrays or {}).items():
        if not isinstance(k, str) or not k or k in expected or k == HEADER_KEY:
            raise ValueError(f"`extra_arrays` keys must be non-empty strings other than parameter names; got {k!r}")
        a = np.asarray(v)
        if a.dtype.kind not in _STORED_KINDS:
            raise ValueError(f"`extra_arrays[{k!r}]` must be a bool, integer, float or str array; got dtype "
                             f"{a.dtype} (convert it, e.g. with `.astype(np.float32)`)")
        a = np.ascontiguousarray(a, dtype="<f4" if a.dtype.kind == "f" else a.dtype.newbyteorder("<"))
        arrays[EXTRA_PREFIX + k] = extra_meta[k] = a
    header = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "config": config.to_dict(),
              "up_axis": up_axis, "categories": categories, "training_card": dict(training_card),
              "parameters": _describe({k: arrays[k] for k in expected}), "extra_arrays": _describe(extra_meta),
              "sha256": array_digest(arrays)}
    try:
        header_json = json.dumps(header, default=_json_default, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"`training_card` must be JSON-serialisable without NaN or inf: {e}") from None
    return _write_atomic(pathlib.Path(path), {**arrays, HEADER_KEY: np.array(header_json)})


def _write_atomic(path: pathlib.Path, arrays: dict) -> pathlib.Path:
    with atomic_write(path) as f:
        np.savez_compressed(f, **arrays)
    return path


# -- reading ---------------------------------------------------------------------------------------
_READ_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError)


@contextlib.contextmanager
def _open(path: pathlib.Path):
    if not path.exists():
        raise FileNotFoundError(f"weight file {path} does not exist")
    if path.is_dir():
        raise WeightFileError(f"weight file {path} is a folder, not an .npz weight file")
    with open(path, "rb") as f:  # our own handle: np.load leaks its own when the zip is broken
        try:
            npz = np.load(f, allow_pickle=False)
        except _READ_ERRORS as e:
            raise WeightFileError(f"weight file {path} is truncated or not an .npz weight file ({e})") from None
        if not isinstance(npz, np.lib.npyio.NpzFile):
            raise WeightFileError(f"weight file {path} is truncated or not an .npz weight file (it holds a "
                                  f"single .npy array)")
        with npz:
            yield npz


def _get(npz, key: str, path: pathlib.Path) -> np.ndarray:
    try:
        return npz[key]
    except _READ_ERRORS as e:
        raise WeightFileError(f"weight file {path} is truncated or not an .npz weight file "
                              f"(cannot read {key!r}: {e})") from None


def _parse_header(npz, path: pathlib.Path) -> dict:
    if HEADER_KEY not in npz.files:
        raise WeightFileError(f"weight file {path} has no {HEADER_KEY!r} array; it is not an efem_np weight file")
    raw = _get(npz, HEADER_KEY, path)
    if raw.ndim != 0 or raw.dtype.kind != "U":
        raise WeightFileError(f"weight file {path}: {HEADER_KEY!r} must be a 0-d unicode array holding JSON; "
                              f"got shape {raw.shape} of {raw.dtype}")
    try:
        header = json.loads(str(raw[()]))
    except json.JSONDecodeError as e:
        raise WeightFileError(f"weight file {path}: {HEADER_KEY!r} is not valid JSON ({e})") from None
    if not isinstance(header, dict):
        raise WeightFileError(f"weight file {path}: the header must be a JSON object; got {type(header).__name__}")
    if header.get("schema") != SCHEMA:
        raise WeightFileError(f"weight file {path} has schema {header.get('schema')!r}; expected {SCHEMA!r}")
    version = header.get("schema_version")
    if type(version) is not int or version not in SUPPORTED_SCHEMA_VERSIONS:
        raise WeightFileError(f"weight file {path} has schema_version {version!r}; this efem_np supports "
                              f"versions {', '.join(map(str, SUPPORTED_SCHEMA_VERSIONS))} (a newer file needs "
                              f"a newer efem_np)")
    missing = [k for k in ("config", "up_axis", "categories", "sha256") if k not in header]
    if missing:
        raise WeightFileError(f"weight file {path}: the header lacks the keys {missing}")
    header.setdefault("training_card", {})
    header.setdefault("extra_arrays", [])
    header["categories"] = _check_meta(header["up_axis"], header["categories"], header["training_card"],
                                       f"weight file {path}: ")
    return header


def read_header(path) -> dict:
    """Read and check only the JSON header of a weight file (cheap: no parameter is decompressed).

    Raises
    ------
    FileNotFoundError
        No such file.
    WeightFileError
        Not an ``.npz`` weight file, or the header is missing, not JSON, of another schema or of an
        unsupported schema version.
    """
    path = pathlib.Path(path)
    with _open(path) as npz:
        return _parse_header(npz, path)


def load_weights(path, *, dtype=np.float32, verify: bool = True) -> WeightFile:
    """Load and check a weight file.

    Parameters
    ----------
    path : str or path-like
    dtype : {np.float32, np.float64}
        The dtype of the returned parameters (and floating extra arrays). Files store float32.
    verify : bool
        Check the sha256 of the arrays. Every other check runs regardless.

    Returns
    -------
    WeightFile

    Raises
    ------
    FileNotFoundError
        No such file.
    WeightFileError
        Anything else: truncated or not an npz, header missing or invalid, unsupported schema version,
        invalid config, missing, unexpected or wrongly shaped arrays, or a hash mismatch.
    """
    path = pathlib.Path(path)
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise ValueError(f"The parameter `dtype` must be float32 or float64; got {dtype}")
    with _open(path) as npz:
        header = _parse_header(npz, path)
        try:
            config = NetworkConfig.from_dict(header["config"])
        except (TypeError, ValueError) as e:
            raise WeightFileError(f"weight file {path} has an invalid config: {e}") from None
        expected = dict(parameter_shapes(config))
        try:
            extra_shapes = {EXTRA_PREFIX + e["name"]: tuple(e["shape"]) for e in header["extra_arrays"]}
        except (TypeError, KeyError) as e:
            raise WeightFileError(f"weight file {path}: the header's `extra_arrays` is malformed ({e!r})") from None
        expected.update(extra_shapes)
        stored = [k for k in npz.files if k != HEADER_KEY]
        missing = [k for k in expected if k not in stored]
        if missing:
            raise WeightFileError(f"weight file {path} lacks the arrays {missing}")
        unexpected = sorted(set(stored) - set(expected))
        if unexpected:
            raise WeightFileError(f"weight file {path} has unexpected arrays {unexpected}")
        arrays = {k: _get(npz, k, path) for k in expected}
    bad = [f"{k}: expected {tuple(s)}, got {arrays[k].shape}" for k, s in expected.items()
           if arrays[k].shape != tuple(s)]
    bad += [f"{k}: expected float32, got {arrays[k].dtype}" for k in parameter_shapes(config)
            if arrays[k].dtype != np.float32]
    if bad:
        raise WeightFileError(f"weight file {path} has arrays of the wrong shape or dtype: " + "; ".join(bad))
    if verify:
        digest = array_digest(arrays)
        if digest != header["sha256"]:
            raise WeightFileError(f"weight file {path} fails its hash check: expected sha256 {header['sha256']}, "
                                  f"computed {digest}; the file was modified or corrupted")

    def out(a):
        a = a.astype(dtype, copy=False) if a.dtype.kind == "f" else a
        a.flags.writeable = False
        return a

    params = {k: out(arrays[k]) for k in parameter_shapes(config)}
    extra = {k[len(EXTRA_PREFIX):]: out(arrays[k]) for k in extra_shapes}
    return WeightFile(params=params, extra=extra, config=config, header=header, path=path)
