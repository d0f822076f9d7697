"""Files in and out.

`atomic_write` is how every file of this package is written (weight files, training checkpoints,
data caches, result files): into a temporary file in the target's folder, flushed to disk, then
renamed over the target, so a reader never sees a half-written file and an interrupted write
leaves the old file intact.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile

__all__ = ["atomic_write", "file_digest"]


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb"):
    """Context manager yielding a file object whose content replaces `path` only on success.

    Parameters
    ----------
    path : str or path-like
        The target; its folder must exist.
    mode : "wb" or "w"

    Examples
    --------
    >>> with atomic_write("weights/mug.npz") as f:          # doctest: +SKIP
    ...     np.savez_compressed(f, **arrays)
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"The parameter `mode` must be 'wb' or 'w'; got {mode!r}")
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    if hasattr(os, "O_DIRECTORY"):  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def file_digest(path, algorithm: str = "sha256") -> str:
    """The hex digest of a file's bytes, read in 1 MiB blocks (`hashlib.file_digest` is 3.11+).

    The benchmark keys its reusable results on scene digests, and weight exports record the
    checkpoint's digest.
    """
    import hashlib

    h = hashlib.new(algorithm)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# -- scene files and point clouds (the benchmark's scene generator, `segment` and `eval`) ---------
# The scene-file contract is in the design's architecture.md: `points` (N, 3) float32, optional
# `normals`, `instance` (N,) int32 with -1 for background, `semantic` (N,) int32 with 0 for
# background, `category` (str) or `categories` (list), `setup`, `seed`, and the optional
# `object_names`, `object_poses` (K, 4, 4) and `object_scales` (K,). Other arrays pass through.

__all__ += ["read_scene", "write_scene", "read_points", "POINT_CLOUD_SUFFIXES"]

POINT_CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".xyzn", ".xyzrgb", ".pts", ".npy", ".npz")
"""File types `read_points` reads (from a .npz, its `points` and optional `normals`)."""

_SCENE_OPTIONAL = ("object_names", "object_poses", "object_scales")


def _scene_arrays(scene: dict, where: str) -> dict:
    """Check a scene mapping against the contract and return new arrays in the contract's dtypes."""
    import numpy as np

    def fail(msg):
        raise ValueError(f"{where}: {msg}")

    for key in ("points", "instance", "semantic"):
        if key not in scene:
            fail(f"the scene has no `{key}`; a scene needs points, instance and semantic")
    pts = np.array(scene["points"], dtype=np.float32, copy=True)
    if pts.ndim != 2 or pts.shape[1] != 3:
        fail(f"`points` must be (N, 3); got shape {pts.shape}")
    if not np.isfinite(pts).all():
        fail("`points` must be finite")
    n = len(pts)
    out = {"points": pts}
    if scene.get("normals") is not None:
        nrm = np.array(scene["normals"], dtype=np.float32, copy=True)
        if nrm.shape != (n, 3):
            fail(f"`normals` must be (N, 3) with N = {n}, as `points`; got shape {nrm.shape}")
        out["normals"] = nrm
    for key, low in (("instance", -1), ("semantic", 0)):
        a = np.asarray(scene[key])
        if a.shape != (n,) or a.dtype.kind not in "iu":
            fail(f"`{key}` must be ({n},) integers, one per point; got shape {a.shape} of {a.dtype}")
        if n and a.min() < low:
            fail(f"`{key}` must be >= {low}; got {a.min()}")
        out[key] = a.astype(np.int32)
    cats = scene.get("categories")
    cat = scene.get("category")
    if cats is None and cat is None:
        fail("the scene needs a `category` (str) or `categories` (list of str)")
    if cats is not None:
        cats = [str(c) for c in np.atleast_1d(np.asarray(cats))]
        out["categories"] = np.array(cats, dtype=str)
        n_cls = len(cats)
    else:
        out["category"] = np.array(str(np.asarray(cat).item() if isinstance(cat, np.ndarray) else cat))
        n_cls = 1
    if n and out["semantic"].max() > n_cls:
        fail(f"`semantic` holds {out['semantic'].max()} but there are only {n_cls} categories")
    out["setup"] = np.array(str(scene.get("setup", "")))
    seed = scene.get("seed", -1)
    out["seed"] = np.array(int(np.asarray(seed).item()), dtype=np.int64)
    k = int(out["instance"].max()) + 1 if n else 0
    for key in _SCENE_OPTIONAL:
        if scene.get(key) is None:
            continue
        a = np.asarray(scene[key])
        shape = {"object_names": (None,), "object_poses": (None, 4, 4), "object_scales": (None,)}[key]
        if a.ndim != len(shape) or a.shape[1:] != shape[1:] or len(a) < k:
            fail(f"`{key}` must be ({k}{', 4, 4' if key == 'object_poses' else ''}), one per instance; "
                 f"got shape {a.shape}")
        out[key] = a.astype(str) if key == "object_names" else a.astype(np.float64)
    for key, value in scene.items():  # extras (cameras, distractor boxes, ...) pass through unchecked
        if key not in out and key not in ("category", "categories") and value is not None:
            a = np.asarray(value)
            if a.dtype == object:
                fail(f"`{key}` cannot be stored without pickling (an object array)")
            out[key] = a
    return out


def write_scene(path, scene=None, **fields) -> None:
    """Write a scene file (.npz, the scene-file contract), atomically.

    Parameters
    ----------
    path : str or path-like
        The target; its folder must exist.
    scene : mapping, optional
        The fields (`read_scene`'s result, or `efem_np.scenes.make_scene`'s).
    **fields
        Fields given as keywords; they override those in `scene`.

    The arrays are checked against the contract (shapes, one label per point, -1/0 for background)
    and stored compressed without pickling, so any NumPy reads them back.
    """
    import numpy as np

    merged = dict(scene or {})
    merged.update(fields)
    arrays = _scene_arrays(merged, f"write_scene({str(path)!r})")
    with atomic_write(path) as f:
        np.savez_compressed(f, **arrays)


def read_scene(path) -> dict:
    """Read a scene file (.npz) and check it against the scene-file contract.

    Returns
    -------
    dict
        ``points`` (N, 3) float32, ``normals`` (N, 3) float32 or absent, ``instance`` and
        ``semantic`` (N,) int32, ``categories`` (list of str: ``[category]`` for a single-category
        scene, whose ``category`` is kept as well), ``setup`` (str), ``seed`` (int), the optional
        object fields and any extra arrays the file holds.
    """
    import numpy as np

    p = pathlib.Path(os.fspath(path))
    if not p.is_file():
        raise FileNotFoundError(f"scene file {str(p)!r} does not exist")
    try:
        with np.load(p, allow_pickle=False) as z:
            raw = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"scene file {str(p)!r} is not a readable .npz: {exc}") from exc
    arrays = _scene_arrays(raw, f"scene file {str(p)!r}")
    scene = dict(arrays)
    scene["setup"] = str(arrays["setup"])
    scene["seed"] = int(arrays["seed"])
    if "category" in arrays:
        scene["category"] = str(arrays["category"])
        scene["categories"] = [scene["category"]]
    else:
        scene["categories"] = [str(c) for c in arrays["categories"]]
    return scene


def read_points(path):
    """Read a point cloud: .ply/.pcd/.xyz/.xyzn/.pts through Open3D, raw .npy, or a scene .npz.

    Parameters
    ----------
    path : str, path-like, or a geometry object
        A .npy holds an (N, 3) array of points or (N, 6) of points and normals. A ScanNet scan
        (``*_vh_clean_2.ply``, or the scene folder holding it) gives its mesh's vertices and their
        normals (`efem_np.scannet.read_scan`). Objects of the
        libraries a pipeline already holds are taken as they are: an `open3d.geometry.PointCloud`
        (its points, and its normals if it has them), an `open3d.geometry.TriangleMesh` (its
        vertices and vertex normals), a `trimesh.PointCloud` (its vertices) or a `trimesh.Trimesh`
        (its vertices and vertex normals). The object is not changed.

    Returns
    -------
    points : (N, 3) float32, or as stored in a .npz (checked by the caller)
    normals : (N, 3) float32 or None
    """
    import numpy as np

    if not isinstance(path, (str, bytes, os.PathLike)):
        return _points_of_geometry(path)
    from .scannet import SCAN_SUFFIX, is_scannet_scan, read_scan, scannet_files

    p = pathlib.Path(os.fspath(path))
    if p.is_dir() and is_scannet_scan(p):
        p = scannet_files(p)["scan"]
    elif p.is_dir():
        raise ValueError(f"point cloud file {str(p)!r} is a folder; expected one file ({', '.join(POINT_CLOUD_SUFFIXES)}) "
                         f"or a ScanNet scene folder (one *{SCAN_SUFFIX})")
    if not p.is_file():
        raise FileNotFoundError(f"point cloud file {str(p)!r} does not exist")
    ext = p.suffix.lower()
    if ext not in POINT_CLOUD_SUFFIXES:
        raise ValueError(f"point cloud file {str(p)!r} has an unsupported extension {ext!r}; "
                         f"supported suffixes: {', '.join(POINT_CLOUD_SUFFIXES)}")
    if ext == ".npz":
        # Only the cloud is needed here, so a .npz needs `points` (and optional `normals`), not the
        # whole scene contract: `segment` reads clouds with no ground truth, and non-finite rows,
        # which it drops with a warning.
        try:
            z = np.load(p, allow_pickle=False)
        except (OSError, EOFError) as exc:
            raise ValueError(f"scene file {str(p)!r} is not a readable .npz: {exc}") from exc
        except ValueError as exc:
            # not a zip at all: NumPy falls back to unpickling, refuses, and speaks only of pickled data
            raise ValueError(f"scene file {str(p)!r} is not a readable .npz (not a zip archive)") from exc
        if not hasattr(z, "files"):
            raise ValueError(f"scene file {str(p)!r} is not a .npz archive (it holds a single array; save "
                             f".npy files with the .npy suffix)")
        try:
            with z:
                if "points" not in z.files:
                    raise ValueError(f"scene file {str(p)!r} has no `points` array (it holds {z.files})")
                pts, normals = z["points"], (z["normals"] if "normals" in z.files else None)
        except (OSError, EOFError) as exc:
            raise ValueError(f"scene file {str(p)!r} is not a readable .npz: {exc}") from exc
        return pts, normals
    if ext == ".npy":
        try:
            a = np.load(p, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise ValueError(f"point cloud file {str(p)!r} is not a readable .npy: {exc}") from exc
        if a.ndim != 2 or a.shape[1] not in (3, 6) or a.dtype.kind not in "iuf":
            raise ValueError(f"point cloud file {str(p)!r} must hold an (N, 3) or (N, 6) numeric array; "
                             f"got shape {a.shape} of {a.dtype}")
        a = a.astype(np.float32)
        return np.ascontiguousarray(a[:, :3]), (np.ascontiguousarray(a[:, 3:]) if a.shape[1] == 6 else None)
    if p.name.endswith(SCAN_SUFFIX):
        pts, normals, _ = read_scan(p)
        return pts, normals
    import open3d as o3d

    # Open3D warns on stdout and its PLY reader prints on the C stderr; a bad file should give
    # our one error, with what the reader said in it, and a good one nothing at all.
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error), captured_stderr() as said:
        pcd = o3d.io.read_point_cloud(str(p))
    pts = np.asarray(pcd.points, dtype=np.float32)
    if len(pts) == 0:
        reader = " ".join(said.text.split())
        raise ValueError(f"point cloud file {str(p)!r} holds no points (unreadable, empty, or a mesh "
                         f"without vertices)" + (f": {reader}" if reader else ""))
    normals = np.asarray(pcd.normals, dtype=np.float32) if pcd.has_normals() else None
    return pts, normals


def _points_of_geometry(obj):
    """(points, normals) of an Open3D or trimesh geometry object, as float32 copies."""
    import numpy as np

    kind = f"{type(obj).__module__}.{type(obj).__name__}"
    if kind.startswith("open3d") and type(obj).__name__ == "PointCloud":
        pts, normals = np.asarray(obj.points), (np.asarray(obj.normals) if obj.has_normals() else None)
    elif kind.startswith("open3d") and type(obj).__name__ == "TriangleMesh":
        pts = np.asarray(obj.vertices)
        normals = np.asarray(obj.vertex_normals) if obj.has_vertex_normals() else None
    elif kind.startswith("trimesh") and type(obj).__name__ == "PointCloud":
        pts, normals = np.asarray(obj.vertices), None
    elif kind.startswith("trimesh") and type(obj).__name__ == "Trimesh":
        pts = np.asarray(obj.vertices)
        normals = np.asarray(obj.vertex_normals) if len(obj.faces) else None
    else:
        raise TypeError(f"The parameter `path` must be a file path, an open3d.geometry.PointCloud or TriangleMesh, "
                        f"or a trimesh.PointCloud or Trimesh; got {kind}")
    if len(pts) == 0:
        raise ValueError(f"The parameter `path` is a {kind} without points")
    pts = np.array(pts, dtype=np.float32)
    return pts, (None if normals is None or len(normals) != len(pts) else np.array(normals, dtype=np.float32))


class _Said:
    text = ""


@contextlib.contextmanager
def captured_stderr():
    """Collect what C code writes to file descriptor 2 while the block runs (into `.text`)."""
    import sys

    said = _Said()
    try:
        saved = os.dup(2)
    except OSError:  # no stderr at all: nothing to capture
        yield said
        return
    with tempfile.TemporaryFile() as sink:
        try:
            sys.stderr.flush()
        except (AttributeError, ValueError, OSError):
            pass
        os.dup2(sink.fileno(), 2)
        try:
            yield said
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            said.text = sink.read().decode("utf-8", "replace")


# -- result files (written by `efem-np segment` / `Segmentation.save`, read by `eval`) -------------
# The result-file contract is in the design's architecture.md: `labels` (N,) int32 (-1 background),
# `masks` (K, N) bool, `scores` (K,) float32, `categories` (K,) str, `rotations` (K, 3, 3),
# `translations` (K, 3), `scales` (K,) (canonical -> world), `bbox_extents` (K, 3). Extra per-instance
# arrays (e.g. `score_stationary`, `score_coverage`) may follow; readers ignore what they do not know.

__all__ += ["write_result", "read_result"]

_RESULT_SHAPES = {"scores": (), "categories": (), "rotations": (3, 3), "translations": (3,), "scales": (),
                  "bbox_extents": (3,)}


def _result_arrays(fields: dict, where: str) -> dict:
    import numpy as np

    def fail(msg):
        raise ValueError(f"{where}: {msg}")

    for key in ("labels", "masks", *_RESULT_SHAPES):
        if key not in fields or fields[key] is None:
            fail(f"the result has no `{key}`")
    labels = np.asarray(fields["labels"])
    if labels.ndim != 1 or labels.dtype.kind not in "iu":
        fail(f"`labels` must be (N,) integers; got shape {labels.shape} of {labels.dtype}")
    n = len(labels)
    masks = np.asarray(fields["masks"])
    if masks.ndim != 2 or masks.shape[1] != n or masks.dtype != bool:
        fail(f"`masks` must be (K, {n}) bool; got shape {masks.shape} of {masks.dtype}")
    k = len(masks)
    if n and (labels.min() < -1 or labels.max() >= k):
        fail(f"`labels` must lie in -1..{k - 1}; got {labels.min()}..{labels.max()}")
    out = {"labels": labels.astype(np.int32), "masks": masks}
    for key, tail in _RESULT_SHAPES.items():
        a = np.asarray(fields[key])
        if a.shape != (k, *tail):
            fail(f"`{key}` must have shape {(k, *tail)}, one per instance; got {a.shape}")
        if key == "categories":
            out[key] = a.astype(str) if k else np.zeros(0, dtype="<U1")
        else:
            if not np.isfinite(a).all():
                fail(f"`{key}` must be finite")
            out[key] = a.astype(np.float32 if key == "scores" else np.float64)
    for key, value in fields.items():
        if key not in out and value is not None:
            a = np.asarray(value)
            if a.dtype == object:
                fail(f"`{key}` cannot be stored without pickling (an object array)")
            out[key] = a
    return out


def write_result(path, **fields) -> None:
    """Write a result file (.npz, the result-file contract), atomically and compressed.

    Parameters
    ----------
    path : str or path-like
        The target; its folder must exist.
    **fields
        ``labels``, ``masks``, ``scores``, ``categories``, ``rotations``, ``translations``,
        ``scales``, ``bbox_extents`` (see the contract above), plus any extra arrays.
    """
    import numpy as np

    arrays = _result_arrays(dict(fields), f"write_result({str(path)!r})")
    with atomic_write(path) as f:
        np.savez_compressed(f, **arrays)


def read_result(path) -> dict:
    """Read a result file and check it against the contract; returns a dict of arrays."""
    import numpy as np

    p = pathlib.Path(os.fspath(path))
    if not p.is_file():
        raise FileNotFoundError(f"result file {str(p)!r} does not exist")
    try:
        with np.load(p, allow_pickle=False) as z:
            raw = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise ValueError(f"result file {str(p)!r} is not a readable .npz: {exc}") from exc
    return _result_arrays(raw, f"result file {str(p)!r}")
