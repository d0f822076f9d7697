"""The one place that coerces and checks user input.

Every public function of efem_np passes its arguments through these helpers before any kernel sees
them. The rules:

- Arrays come back as new C-contiguous arrays in the requested dtype, never views of the caller's
  data, and the caller's objects are never modified.
- Messages read ``The parameter `points` must be ...; got ...``, naming the argument, what was
  expected and what was given (shape and dtype).
- `TypeError` when the Python type is plainly wrong (a dict for an array, a str for a number, an
  Open3D mesh for a point cloud); `ValueError` for everything else, array dtypes included.

Point clouds may be given as (N, 3) array-likes (ndarray, lists, tuples, CPU torch tensors, ...),
as `open3d.geometry.PointCloud`, `open3d.t.geometry.PointCloud`, Open3D tensors / vectors, or
`trimesh.PointCloud`. Open3D and trimesh are never imported here: an object is recognised by the
module of its type, whose package is then already imported.
"""

from __future__ import annotations

import numbers
import sys
from typing import NamedTuple

import numpy as np

__all__ = ["PointArrays", "as_points", "as_point_cloud", "as_normals", "check_scalar", "check_range",
           "check_choice", "check_trimesh", "as_rng"]

_ZERO_NORMAL = 1e-6  # normals shorter than this are treated as missing


def _fail(name: str, expected: str, got: str, exc=ValueError):
    raise exc(f"The parameter `{name}` must be {expected}; got {got}")


def _desc(a: np.ndarray) -> str:
    return f"shape {a.shape} of {a.dtype}"


def _float_dtype(dtype, name="dtype") -> np.dtype:
    dt = np.dtype(dtype)
    if dt not in (np.float32, np.float64):
        _fail(name, "float32 or float64", str(dt))
    return dt


def _unwrap(value, name: str, clouds: bool = True):
    """Split a point-cloud object into (points, normals or None); other values pass through.

    Open3D tensors become NumPy arrays (``np.asarray`` would make object arrays of them). With
    `clouds` false, point-cloud objects are refused (e.g. where normals are expected).
    """
    module = type(value).__module__ or ""
    expected = "an (N, 3) array or a point cloud" if clouds else "an (N, 3) array"
    if module.startswith("open3d"):
        import open3d as o3d  # already imported by whoever made `value`

        if isinstance(value, o3d.core.Tensor):
            return value.cpu().numpy(), None
        if isinstance(value, o3d.utility.Vector3dVector):
            return np.asarray(value), None
        if clouds and isinstance(value, o3d.geometry.PointCloud):
            return np.asarray(value.points), np.asarray(value.normals) if value.has_normals() else None
        if clouds and isinstance(value, o3d.t.geometry.PointCloud):
            pts = value.point.positions.cpu().numpy() if "positions" in value.point else np.zeros((0, 3))
            return pts, value.point.normals.cpu().numpy() if "normals" in value.point else None
        _fail(name, expected, f"an {module}.{type(value).__name__}", TypeError)
    if module.startswith("trimesh") and type(value).__name__ == "PointCloud":
        if not clouds:
            _fail(name, expected, "a trimesh.PointCloud", TypeError)
        return value.vertices, None
    return value, None


def _as_array(value, name: str, expected: str) -> np.ndarray:
    """`np.asarray` with the errors a user can act on; the result may still be a view."""
    if value is None or isinstance(value, (str, bytes, dict, set, numbers.Number)):
        _fail(name, expected, f"{type(value).__name__} {value!r:.60}", TypeError)
    try:
        a = np.asarray(value)
    except (ValueError, TypeError) as e:
        _fail(name, expected, f"a sequence that is not an array ({e})")
    if a.dtype.kind == "b":
        _fail(name, expected, f"{_desc(a)} (boolean arrays are not coordinates)")
    if a.dtype.kind == "c":
        _fail(name, expected, f"{_desc(a)} (complex); take `.real` if the imaginary part is zero")
    if a.dtype.kind not in "iuf":
        _fail(name, expected, f"{_desc(a)}; convert it with `.astype(np.float32)`")
    return a


def _cast(a: np.ndarray, dtype) -> np.ndarray:
    with np.errstate(over="ignore", invalid="ignore"):  # float64 beyond float32's range becomes inf: checked later
        return np.array(a, dtype=dtype, order="C", copy=True)


def _check_rows(a: np.ndarray, name: str, cols, dtype) -> None:
    cols = (cols,) if isinstance(cols, int) else cols
    shape = " or ".join(f"(N, {c})" for c in cols)
    if a.ndim != 2 or a.shape[1] not in cols:
        hint = "; for a single point use `point[None]`" if a.shape in {(c,) for c in cols} else ""
        _fail(name, f"an {shape} array of {np.dtype(dtype)}", f"{_desc(a)}{hint}")


def _check_count(n: int, name: str, min_points: int, note: str = "") -> None:
    if n < min_points:
        _fail(name, f"an array of at least {min_points} point{'s' if min_points != 1 else ''}", f"{n}{note}")


def as_points(value, name: str = "points", *, dtype=np.float32, min_points: int = 1,
              finite: str = "error") -> np.ndarray:
    """Coerce plain 3D coordinates to a new ``(N, 3)`` array.

    Parameters
    ----------
    value : array_like or point cloud
        (N, 3) numbers, or a point cloud object (see the module docstring; its normals are ignored).
        Integers are converted. Use `as_point_cloud` for (N, 6) input or to keep normals.
    name : str
        The argument's name, used in error messages.
    dtype : {np.float32, np.float64}
    min_points : int
        Fewest rows accepted.
    finite : {'error', 'allow'}
        Whether rows holding NaN or inf raise (with their count) or are passed through. To drop them
        and keep track of the input order, use `as_point_cloud(..., finite='drop')`.

    Returns
    -------
    (N, 3) ndarray of `dtype`
        A new C-contiguous array.
    """
    check_choice(finite, "finite", ("error", "allow"))
    dtype = _float_dtype(dtype)
    pts, _ = _unwrap(value, name)
    a = _as_array(pts, name, f"an (N, 3) array of {dtype}")
    _check_rows(a, name, 3, dtype)
    _check_count(len(a), name, min_points)
    out = _cast(a, dtype)
    if finite == "error":
        bad = int(np.count_nonzero(~np.isfinite(out).all(axis=1)))
        if bad:
            _fail(name, f"finite (as {dtype})", f"{bad} of {len(out)} rows with NaN or inf")
    return out


class PointArrays(NamedTuple):
    """The result of `as_point_cloud`.

    Attributes
    ----------
    points : (M, 3) ndarray
        The kept points, in input order.
    normals : (M, 3) ndarray or None
        Their normals (unit length if `normalize`), or None when none were given.
    keep : (N,) bool ndarray
        Which input rows were kept (M = ``keep.sum()``); all True unless ``finite='drop'``. Per-point
        results map back to input order with ``full = np.full(N, -1); full[keep] = labels``.
    normals_valid : (M,) bool ndarray or None
        False where a normal was zero (only possible with ``zero_normals='mask'``; such normals are
        left zero for the caller to re-estimate), None when there are no normals.
    """

    points: np.ndarray
    normals: np.ndarray | None
    keep: np.ndarray
    normals_valid: np.ndarray | None


def as_point_cloud(value, name: str = "points", *, normals=None, dtype=np.float32, min_points: int = 1,
                   finite: str = "error", zero_normals: str = "error", normalize: bool = True) -> PointArrays:
    """Coerce a point cloud with optional normals.

    Parameters
    ----------
    value : array_like or point cloud
        (N, 3) points, (N, 6) points and normals side by side, or a point cloud object (see the module
        docstring) whose normals are used when it has them.
    name : str
        The argument's name, used in error messages.
    normals : array_like, None or False
        (N, 3) normals given separately. None takes them from `value` if it has them; False ignores
        any normals in `value`. Giving normals both ways is an error.
    dtype : {np.float32, np.float64}
    min_points : int
        Fewest rows accepted (after dropping).
    finite : {'error', 'drop'}
        Rows whose point or normal holds NaN or inf raise (with their count) or are dropped; `keep`
        records which rows remain.
    zero_normals, normalize
        As in `as_normals`.

    Returns
    -------
    PointArrays
        ``(points, normals, keep, normals_valid)``, all new arrays.
    """
    check_choice(finite, "finite", ("error", "drop"))
    dtype = _float_dtype(dtype)
    pts, own_normals = _unwrap(value, name)
    a = _as_array(pts, name, f"an (N, 3) or (N, 6) array of {dtype}")
    _check_rows(a, name, (3, 6) if own_normals is None else 3, dtype)
    nname = f"{name}.normals"
    if a.shape[1] == 6:
        a, own_normals, nname = a[:, :3], a[:, 3:], f"{name}[:, 3:6]"
    if normals is False:
        own_normals = None
    elif normals is not None:
        if own_normals is not None:
            raise ValueError(f"Normals were given twice: in `{name}` and as `normals`; pass normals=False to "
                             f"ignore those in `{name}`")
        own_normals, nname = _unwrap(normals, "normals", clouds=False)[0], "normals"
    _check_count(len(a), name, min_points)
    out = _cast(a, dtype)
    keep = np.isfinite(out).all(axis=1)
    nrm = None
    if own_normals is not None:
        nrm = _as_array(own_normals, nname, f"an (N, 3) array of {dtype}")
        _check_rows(nrm, nname, 3, dtype)
        if len(nrm) != len(out):
            _fail(nname, f"one normal per point ({len(out)} rows, as `{name}`)", f"{len(nrm)} rows")
        nrm = _cast(nrm, dtype)
        keep &= np.isfinite(nrm).all(axis=1)
    n_bad = len(out) - int(np.count_nonzero(keep))
    if n_bad and finite == "error":
        what = f"`{name}`" + (f" and `{nname}`" if nrm is not None else "")
        raise ValueError(f"The parameter {what} must be finite (as {dtype}); got {n_bad} of {len(out)} rows "
                         f"with NaN or inf (pass finite='drop' to drop them)")
    if n_bad:
        out = out[keep]
        _check_count(len(out), name, min_points, f" finite rows of {len(keep)}")
    valid = None
    if nrm is not None:
        nrm = as_normals(nrm[keep] if n_bad else nrm, len(out), nname, dtype=dtype, zero=zero_normals,
                         normalize=normalize)
        nrm, valid = nrm if zero_normals == "mask" else (nrm, np.ones(len(out), bool))
    return PointArrays(out, nrm, keep, valid)


def as_normals(value, n_points: int, name: str = "normals", *, dtype=np.float32, zero: str = "error",
               normalize: bool = True):
    """Coerce normals to a new ``(n_points, 3)`` array.

    Parameters
    ----------
    value : array_like
        (N, 3) numbers with N = `n_points`, all finite.
    n_points : int
        The number of points the normals belong to.
    name : str
        The argument's name, used in error messages.
    dtype : {np.float32, np.float64}
    zero : {'error', 'mask'}
        Normals shorter than 1e-6 raise (with their count), or are set to exactly zero and reported
        by a mask, e.g. for the caller to re-estimate them.
    normalize : bool
        Scale the other normals to unit length.

    Returns
    -------
    normals : (n_points, 3) ndarray of `dtype`
    valid : (n_points,) bool ndarray
        Only with ``zero='mask'``: False where a normal was zero.
    """
    check_choice(zero, "zero", ("error", "mask"))
    dtype = _float_dtype(dtype)
    a = _as_array(_unwrap(value, name, clouds=False)[0], name, f"an (N, 3) array of {dtype}")
    _check_rows(a, name, 3, dtype)
    if len(a) != n_points:
        _fail(name, f"one normal per point ({n_points} rows)", f"{len(a)} rows")
    out = _cast(a, dtype)
    bad = int(np.count_nonzero(~np.isfinite(out).all(axis=1)))
    if bad:
        _fail(name, f"finite (as {dtype})", f"{bad} of {len(out)} rows with NaN or inf")
    length = np.linalg.norm(out, axis=1)
    valid = length >= _ZERO_NORMAL
    n_zero = len(out) - int(np.count_nonzero(valid))
    if n_zero and zero == "error":
        _fail(name, "non-zero vectors", f"{n_zero} of {len(out)} normals of length < {_ZERO_NORMAL:g} "
                                        f"(re-estimate them, e.g. with Open3D's `estimate_normals`)")
    out[~valid] = 0
    if normalize:
        out[valid] /= length[valid, None]
    return (out, valid) if zero == "mask" else out


def check_scalar(value, name: str, *, kind=float, low=None, high=None, low_inclusive: bool = True,
                 high_inclusive: bool = True, finite: bool = True):
    """Check a number and return it as a Python `float` or `int`.

    Parameters
    ----------
    value : number
        Python or NumPy scalar. Booleans are refused; for ``kind=int`` so are floats (even 2.0).
    name : str
    kind : {float, int}
    low, high : number, optional
        Bounds; None means unbounded.
    low_inclusive, high_inclusive : bool
        Whether the bounds themselves are allowed.
    finite : bool
        Refuse NaN and inf (floats only).

    Returns
    -------
    float or int
    """
    check_choice(kind, "kind", (float, int))
    abc = numbers.Integral if kind is int else numbers.Real
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, abc):
        _fail(name, f"{'an int' if kind is int else 'a float'}", f"{type(value).__name__} {value!r:.60}",
              TypeError)
    v = kind(value)
    if kind is float and np.isnan(v):
        _fail(name, "a number", "nan")
    if finite and kind is float and not np.isfinite(v):
        _fail(name, "finite", repr(v))
    conds = []
    if low is not None:
        conds.append((f"{'>=' if low_inclusive else '>'} {low}", v >= low if low_inclusive else v > low))
    if high is not None:
        conds.append((f"{'<=' if high_inclusive else '<'} {high}", v <= high if high_inclusive else v < high))
    if not all(ok for _, ok in conds):
        _fail(name, f"{'an int' if kind is int else 'a float'} {' and '.join(c for c, _ in conds)}", repr(v))
    return v


def check_range(value, name: str, low=None, high=None) -> tuple[float, float]:
    """Check a (low, high) pair of finite numbers with low <= high, ``low > `low` `` and ``high <= `high` ``."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TypeError(f"The parameter `{name}` must be a (low, high) pair of numbers; got {value!r}") from None
    ok = np.isfinite([lo, hi]).all() and lo <= hi and (low is None or lo > low) and (high is None or hi <= high)
    if not ok:
        bounds = ((f" with low > {low}" if low is not None else "")
                  + (f" and high <= {high}" if high is not None else ""))
        raise ValueError(f"The parameter `{name}` must be a (low, high) pair, low <= high{bounds}; got {value!r}")
    return lo, hi


def check_choice(value, name: str, choices):
    """Return `value` if it is one of `choices`; otherwise raise a ValueError listing them."""
    choices = tuple(choices)
    try:  # True == 1, but a bool is not a valid int choice (nor 1 a bool one)
        ok = not isinstance(value, np.ndarray) and any(
            value is c or (isinstance(value, bool) == isinstance(c, bool) and bool(value == c)) for c in choices)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        listed = ", ".join(getattr(c, "__name__", None) or repr(c) for c in choices)
        _fail(name, f"one of {listed}", f"{value!r:.60}")
    return value


def check_trimesh(value, name: str = "mesh"):
    """Return `value` if it is a `trimesh.Trimesh`, else raise a TypeError (with a hint for a Scene)."""
    # A Trimesh can only exist once trimesh is imported, so it is looked up, never imported, here.
    trimesh = sys.modules.get("trimesh")
    if trimesh is None or not isinstance(value, trimesh.Trimesh):
        hint = ""
        if trimesh is not None and isinstance(value, trimesh.Scene):
            hint = " (flatten a Scene with `read_mesh` or `scene.to_mesh()`)"
        _fail(name, "a trimesh.Trimesh", f"{type(value).__name__}{hint}", TypeError)
    return value


def as_rng(seed) -> np.random.Generator:
    """Turn None, a non-negative int, a `SeedSequence` or a `Generator` into a `np.random.Generator`.

    A Generator is returned as is (its state is shared with the caller, as in NumPy and scikit-learn).
    """
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is None or isinstance(seed, np.random.SeedSequence):
        return np.random.default_rng(seed)
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, numbers.Integral):
        hint = " (use np.random.default_rng instead)" if isinstance(seed, np.random.RandomState) else ""
        _fail("seed", "None, a non-negative int or a np.random.Generator", f"{type(seed).__name__}{hint}",
              TypeError)
    if seed < 0:
        _fail("seed", "a non-negative int", repr(int(seed)))
    return np.random.default_rng(int(seed))
