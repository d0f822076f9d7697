"""Training data for the shape priors: SDF samples, virtual depth views, and their on-disk cache.

The authors train on precomputed files per shape (docs/method.md §2.1): surface points, uniform volume
samples and near-surface samples with their SDF, and 12 partial point clouds from depth views.
Their generator is not public (docs/method.md §6.4), so this module makes the equivalent from any mesh:

- `sample_sdf`: ``uniform`` (M, 4) and ``near`` (M, 4) = xyz + signed distance (negative inside),
  and ``surface`` (S, 3), in the canonical frame (`efem_np.geometry.normalize_mesh`);
- the partial point clouds seen by virtual depth cameras around the object
  (`efem_np.geometry.render_depth_views`);
- `build_cache` / `ShapeCache`: one compressed ``.npz`` per shape plus ``manifest.json``,
  resumable, deterministic, parallel over shapes.

No torch here (the module lives under ``train/`` because only training needs it). What a cache
costs in time and disk is in weights/TRAINING.md ("Training data").
"""

from __future__ import annotations

import concurrent.futures
from concurrent.futures.process import BrokenProcessPool
import hashlib
import json
import multiprocessing
import os
import pathlib
import re
import time
from collections import OrderedDict
from typing import Iterable

import numpy as np
import trimesh

from .._json import json_safe
from .._parallel import default_threads
from .._validate import as_rng, check_range, check_scalar
from ..geometry.camera import DEFAULT_ELEVATION_RANGE, render_depth_views
from ..geometry.mesh import MeshReadError, check_mesh, clean_mesh, normalize_mesh, read_mesh, up_axis_rotation
from ..geometry.sampling import sample_surface
from ..geometry.sdf import MeshSDF, as_mesh_sdf, check_sign_method
from ..io import atomic_write

__all__ = ["sample_sdf", "build_cache", "ShapeCache", "cache_settings", "shape_rng", "CACHE_FORMAT", "DEFAULT_BOX"]

CACHE_FORMAT = 1
DEFAULT_BOX = 0.55  # half side of the sampling box: the authors' mesh extraction box [-0.55, 0.55]^3


# ---------------------------------------------------------------------------------------------
# Samples


def _count(value, name, low=0):
    return check_scalar(value, name, kind=int, low=low)


def _stds(near_std):
    try:
        stds = tuple(float(s) for s in np.atleast_1d(np.asarray(near_std, dtype=np.float64)))
    except (TypeError, ValueError):
        raise TypeError(f"The parameter `near_std` must be a positive float or a sequence of them; "
                        f"got {near_std!r}") from None
    if not stds or not all(np.isfinite(s) and s > 0 for s in stds):
        raise ValueError(f"The parameter `near_std` must be a positive float or a non-empty sequence of them; "
                         f"got {near_std!r}")
    return stds


def sample_sdf(mesh, seed, *, n_uniform: int = 100_000, n_near: int = 100_000, n_surface: int = 20_000,
               near_std=(0.005, 0.02), box: float = DEFAULT_BOX, method: str = "auto",
               threads=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed-distance samples of one mesh, as in the authors' ``points_uni`` / ``points_nss`` / ``pointcloud``.

    Parameters
    ----------
    mesh : trimesh.Trimesh or efem_np.geometry.MeshSDF
        In the canonical frame (`efem_np.geometry.normalize_mesh`: longest side 1, centred); the
        samples are in the mesh's own frame, which is not changed here.
    seed : int, np.random.Generator or None
    n_uniform : int
        Points uniform in the box [-box, box]^3.
    n_near : int
        Near-surface points: area-uniform surface points plus isotropic Gaussian noise, the
        points split evenly between the standard deviations in `near_std`.
    n_surface : int
        Surface points returned as they are (the encoder's full point cloud, the "other object"
        crops of the augmentation and the codebook, docs/method.md §2.2 and §2.5).
    near_std : float or sequence of float
        The noise standard deviations, in canonical units. The default (0.005, 0.02) is a mix as in
        DeepSDF and ONet-style near-surface sampling (the authors' own value is unknown, docs/method.md §2.1):
        0.005 resolves the zero level set at the resolution the solver's SDF thresholds work at
        (0.01-0.04 canonical, docs/method.md §3.7), and 0.02 covers the band where the
        noisy, occluded inputs of the M-step lie (input noise 0.01, docs/method.md §2.2), which 0.005 leaves
        almost empty.
    box : float
        Half side of the uniform box; the default is the authors' extraction box (0.55).
    method : {"auto", "parity", "winding", "vote"}
        Sign method (`efem_np.geometry.robust_signed_distance`).
    threads : int, optional

    Returns
    -------
    uniform : (n_uniform, 4) float32
        xyz and signed distance (negative inside).
    near : (n_near, 4) float32
    surface : (n_surface, 3) float32
    """
    sdf = as_mesh_sdf(mesh, threads)
    rng = as_rng(seed)
    n_uniform = _count(n_uniform, "n_uniform")
    n_near = _count(n_near, "n_near")
    n_surface = _count(n_surface, "n_surface")
    box = check_scalar(box, "box", low=0, low_inclusive=False)
    stds = _stds(near_std)
    check_sign_method(method)

    uni = rng.uniform(-box, box, size=(n_uniform, 3))
    near = sample_surface(sdf, n_near, rng, pick="choice")[0]
    # an even split, assigned in blocks and then shuffled so any prefix is a fair mix
    which = rng.permutation(np.arange(n_near) * len(stds) // max(n_near, 1))
    near = near + rng.normal(size=(n_near, 3)) * np.asarray(stds)[which][:, None]
    surface = sample_surface(sdf, n_surface, rng, pick="choice")[0]
    # one signed-distance call for both sets: the sign structures are built once
    values = sdf.signed_distance(np.concatenate([uni, near]), method=method)
    uniform = np.concatenate([uni, values[:n_uniform, None]], axis=1).astype(np.float32)
    near_out = np.concatenate([near, values[n_uniform:, None]], axis=1).astype(np.float32)
    return uniform, near_out, surface.astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Cache


def cache_settings(*, n_uniform: int = 80_000, n_near: int = 80_000, n_surface: int = 20_000,
                   near_std=(0.005, 0.02), box: float = DEFAULT_BOX, n_views: int = 12, width: int = 160,
                   height: int = 120, fov_deg: float = 60.0, distance_range=(1.6, 2.4),
                   elevation_range=DEFAULT_ELEVATION_RANGE, normalize: bool = True, up_axis_in: str = "z",
                   check: bool = True, method: str = "auto", seed: int = 0) -> dict:
    """The settings of a cache, checked and in canonical JSON form (what `build_cache` compares)."""
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"The parameter `seed` must be a non-negative int; got {seed!r}")
    check_sign_method(method)
    for name, flag in (("normalize", normalize), ("check", check)):
        if not isinstance(flag, (bool, np.bool_)):
            raise TypeError(f"The parameter `{name}` must be a bool; got {type(flag).__name__}")
    up_axis_rotation(up_axis_in)  # validates
    return {
        "format": CACHE_FORMAT, "seed": int(seed),
        "n_uniform": _count(n_uniform, "n_uniform"), "n_near": _count(n_near, "n_near"),
        "n_surface": _count(n_surface, "n_surface"), "near_std": list(_stds(near_std)),
        "box": check_scalar(box, "box", low=0, low_inclusive=False),
        "n_views": _count(n_views, "n_views", low=1), "width": _count(width, "width", low=1),
        "height": _count(height, "height", low=1),
        "fov_deg": check_scalar(fov_deg, "fov_deg", low=0, high=180, low_inclusive=False, high_inclusive=False),
        "distance_range": list(check_range(distance_range, "distance_range", low=0)),
        "elevation_range": list(check_range(elevation_range, "elevation_range", low=-90, high=90)),
        "normalize": bool(normalize), "up_axis_in": str(up_axis_in).lower(), "check": bool(check),
        "method": method,
    }


def _settings_key(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def shape_rng(seed: int, name: str) -> np.random.Generator:
    """The generator of one shape: from (seed, name) through `np.random.SeedSequence`, never from order.

    So a shape's samples are the same whichever other shapes are in the cache, in which order they
    come and on how many workers they are built.
    """
    words = np.frombuffer(hashlib.sha256(name.encode("utf-8")).digest()[:16], dtype="<u4")
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=tuple(int(w) for w in words)))


def _file_name(name: str) -> str:
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._")[:80] or "shape"
    return f"shapes/{safe}-{hashlib.sha1(name.encode('utf-8')).hexdigest()[:8]}.npz"


def _source_hash(source) -> str:
    h = hashlib.sha256()
    if isinstance(source, trimesh.Trimesh):
        h.update(np.ascontiguousarray(source.vertices, np.float64).tobytes())
        h.update(np.ascontiguousarray(source.faces, np.int64).tobytes())
    else:
        with open(source, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()[:16]


def _read_meta(path: pathlib.Path):
    """The ``meta`` JSON of a cached shape, or None when the file is missing or unreadable."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return json.loads(str(z["meta"]))
    except Exception:  # a truncated or foreign file: rebuild it
        return None


def _atomic_write_json(path: pathlib.Path, obj) -> None:
    with atomic_write(path, "w") as f:
        f.write(json.dumps(json_safe(obj), indent=1, sort_keys=True))


def _build_one(task: dict) -> dict:
    """Make and write one shape's file. Runs in the main process or a worker; returns a report."""
    t0 = time.perf_counter()
    name, source, settings = task["name"], task["source"], task["settings"]
    try:
        if isinstance(source, trimesh.Trimesh):
            mesh = clean_mesh(source)
        else:
            mesh = read_mesh(source)
        if len(mesh.faces) == 0:
            return {"name": name, "status": "skipped", "reason": "no triangles"}
        transform = np.eye(4)
        if settings["normalize"]:
            mesh, transform = normalize_mesh(mesh, up_axis_in=settings["up_axis_in"])
        sdf = MeshSDF(mesh, threads=task["threads"])
        if settings["check"]:
            info = check_mesh(sdf)  # on the MeshSDF: its structures are reused by the sampling
            if not info["usable"]:
                return {"name": name, "status": "skipped", "reason": info["reason"]}
        else:
            info = {"usable": None, "reason": "not checked"}
    except (MeshReadError, OSError, ValueError) as exc:
        return {"name": name, "status": "skipped", "reason": f"{type(exc).__name__}: {exc}"}

    rng = shape_rng(settings["seed"], name)
    uniform, near, surface = sample_sdf(sdf, rng, n_uniform=settings["n_uniform"], n_near=settings["n_near"],
                                        n_surface=settings["n_surface"], near_std=settings["near_std"],
                                        box=settings["box"], method=settings["method"])
    views, eyes = render_depth_views(sdf, settings["n_views"], width=settings["width"], height=settings["height"],
                                     fov_deg=settings["fov_deg"], distance_range=settings["distance_range"],
                                     elevation_range=settings["elevation_range"], seed=rng, return_eyes=True)
    counts = [len(v) for v in views]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    method = sdf.auto_method() if settings["method"] == "auto" else settings["method"]
    meta = {
        "format": CACHE_FORMAT, "name": name, "source": task["source_label"], "source_hash": task["source_hash"],
        "seed": settings["seed"], "settings_key": task["settings_key"], "settings": settings,
        "sign_method": method, "check": info, "view_points": counts,
        "n_faces": int(len(mesh.faces)), "n_vertices": int(len(mesh.vertices)),
    }
    path = pathlib.Path(task["path"])
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as f:
        np.savez_compressed(
            f, uniform=uniform, near=near, surface=surface,
            views=np.concatenate(views) if views else np.zeros((0, 3), np.float32),
            view_offsets=offsets, view_eyes=eyes.astype(np.float32),
            normalize_transform=transform.astype(np.float64),
            meta=np.array(json.dumps(json_safe(meta), sort_keys=True)))
    return {"name": name, "status": "built", "file": task["file"], "source": task["source_label"],
            "source_hash": task["source_hash"], "sign_method": method, "view_points": counts,
            "usable": info.get("usable"), "seconds": round(time.perf_counter() - t0, 3),
            "bytes": path.stat().st_size}


def build_cache(meshes: Iterable, out_dir, *, seed: int = 0, n_uniform: int = 80_000, n_near: int = 80_000,
                n_surface: int = 20_000, near_std=(0.005, 0.02), box: float = DEFAULT_BOX, n_views: int = 12,
                width: int = 160, height: int = 120, fov_deg: float = 60.0, distance_range=(1.6, 2.4),
                elevation_range=DEFAULT_ELEVATION_RANGE, normalize: bool = True, up_axis_in: str = "z",
                check: bool = True, method: str = "auto", workers: int = 1, progress: bool = True,
                overwrite: bool = False) -> dict:
    """Compute and store the training data of many shapes: one compressed ``.npz`` each + ``manifest.json``.

    Each shape's file ``out_dir/shapes/<name>-<hash>.npz`` holds

    - ``uniform`` (n_uniform, 4) float32, ``near`` (n_near, 4) float32: xyz + signed distance;
    - ``surface`` (n_surface, 3) float32;
    - ``views`` (P, 3) float32, all depth views concatenated, view v being
      ``views[view_offsets[v]:view_offsets[v + 1]]``; ``view_offsets`` (n_views + 1,) int64;
      ``view_eyes`` (n_views, 3) float32, the camera positions;
    - ``normalize_transform`` (4, 4) float64: source mesh frame -> the canonical frame of the data;
    - ``meta``: a JSON string (name, source, seed, settings, sign method, `check_mesh` results).

    Everything is in the canonical frame (`efem_np.geometry.normalize_mesh`) unless `normalize` is
    false. ``manifest.json`` lists the settings, the built shapes and the skipped ones with reasons.

    Resumable: a shape whose file exists with the same settings and the same source (content hash
    of the mesh or file) is not recomputed, so an interrupted build continues where it stopped.
    Files are written to a temporary name and renamed, so a killed build leaves no partial file.
    Deterministic: each shape's random stream comes from (seed, name) (`shape_rng`), so the content
    does not depend on order, on the other shapes, or on `workers`. One build per folder at a time.

    The manifest keeps each shape's ``seconds`` and ``bytes``; weights/TRAINING.md ("Training
    data") gives typical figures. Open3D's distance query runs on one core, so two workers help
    when both cores are free; the first shape of each process also pays for loading Open3D and
    the Numba kernels.

    Parameters
    ----------
    meshes : iterable of (name, mesh)
        `mesh` is a `trimesh.Trimesh` or the path of a mesh file (read in the worker, so a folder
        from `efem_np.geometry.find_meshes` streams without holding all meshes in memory). Names
        must be unique; they may contain "/" (``"03797390/1a2b..."``).
    out_dir : str or path-like
        Created if needed.
    seed : int
        Base seed of every shape's random stream.
    n_uniform, n_near, n_surface, near_std, box
        See `sample_sdf`.
    n_views, width, height, fov_deg, distance_range, elevation_range
        See `efem_np.geometry.render_depth_views`.
    normalize : bool
        Bring each mesh into the canonical frame first (`normalize_mesh`); turn off only for meshes
        already in it.
    up_axis_in : str
        The source meshes' up axis (for `normalize`); ``"y"`` for ShapeNet.
    check : bool
        Skip meshes `check_mesh` calls unusable (no inside, flat, ambiguous sign), with the reason.
    method : {"auto", "parity", "winding", "vote"}
        Sign method, see `efem_np.geometry.robust_signed_distance`.
    workers : int
        Processes; > 1 uses a process pool (spawned, so Open3D is never forked), each worker
        with its share of the cores for the winding number.
    progress : bool
        A tqdm progress bar.
    overwrite : bool
        Allow a folder that holds a cache with other settings; its shapes are then rebuilt as they
        come and the ones not in `meshes` are dropped. Without it such a folder is an error.

    Returns
    -------
    dict
        The manifest: ``format``, ``settings``, ``shapes`` (name -> entry with ``file``, ``source``,
        ``view_points`` ...), ``skipped`` (list of {"name", "reason"}), and for this call
        ``built``, ``cached`` (reused) and ``seconds``.
    """
    settings = cache_settings(n_uniform=n_uniform, n_near=n_near, n_surface=n_surface, near_std=near_std, box=box,
                              n_views=n_views, width=width, height=height, fov_deg=fov_deg,
                              distance_range=distance_range, elevation_range=elevation_range, normalize=normalize,
                              up_axis_in=up_axis_in, check=check, method=method, seed=seed)
    workers = _count(workers, "workers", low=1)
    key = _settings_key(settings)
    out = pathlib.Path(os.fspath(out_dir))
    if out.exists() and not out.is_dir():
        raise ValueError(f"The parameter `out_dir` must be a folder; {str(out)!r} is a file")
    (out / "shapes").mkdir(parents=True, exist_ok=True)
    manifest_path = out / "manifest.json"
    old: dict = {}
    old_files: set = set()  # files of a cache with other settings, deleted unless rebuilt
    if manifest_path.exists():
        try:
            old = json.loads(manifest_path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{str(manifest_path)!r} is not valid JSON ({exc}); delete it to rebuild the "
                             f"cache") from None
        if old.get("settings") != settings:
            if not overwrite:
                diff = sorted(k for k in set(settings) | set(old.get("settings", {}))
                              if settings.get(k) != old.get("settings", {}).get(k))
                raise ValueError(f"The folder `out_dir` {str(out)!r} holds a cache built with other settings "
                                 f"(differing: {', '.join(diff)}); pass overwrite=True to rebuild it, or choose "
                                 f"another folder")
            old_files = {e["file"] for e in old.get("shapes", {}).values()}
            old = {}
    for stale in (out / "shapes").glob(".*.tmp*"):  # left by a killed build
        stale.unlink()

    shapes: dict = dict(old.get("shapes", {}))
    skipped: dict = {s["name"]: s["reason"] for s in old.get("skipped", [])}
    stats = {"built": 0, "cached": 0}
    t_start = time.perf_counter()
    seen: set = set()
    threads_each = max(1, default_threads() // workers)

    def tasks():
        for item in meshes:
            try:
                name, source = item
            except (TypeError, ValueError):
                raise TypeError("The parameter `meshes` must yield (name, mesh or path) pairs; "
                                f"got {type(item).__name__}") from None
            if not isinstance(name, str) or not name:
                raise TypeError(f"Shape names in `meshes` must be non-empty str; got {name!r}")
            if name in seen:
                raise ValueError(f"The shape name {name!r} appears twice in `meshes`")
            seen.add(name)
            if not isinstance(source, trimesh.Trimesh):
                if isinstance(source, trimesh.Scene):
                    raise TypeError(f"Shape {name!r}: pass a Trimesh (flatten the Scene with `scene.to_mesh()`) "
                                    f"or a file path")
                try:
                    source = pathlib.Path(os.fspath(source))
                except TypeError:
                    raise TypeError(f"Shape {name!r}: the mesh must be a trimesh.Trimesh or a file path; "
                                    f"got {type(source).__name__}") from None
            try:
                source_hash = _source_hash(source)
            except OSError as exc:
                yield {"name": name, "error": f"{type(exc).__name__}: {exc}"}
                continue
            file = _file_name(name)
            meta = _read_meta(out / file)
            if meta is not None and meta.get("settings_key") == key and meta.get("source_hash") == source_hash:
                yield {"name": name, "cached": True, "file": file, "meta": meta}
                continue
            yield {"name": name, "source": source, "settings": settings, "settings_key": key,
                   "source_hash": source_hash, "file": file, "path": str(out / file), "threads": threads_each,
                   "source_label": "mesh" if isinstance(source, trimesh.Trimesh) else str(source)}

    def record(report):
        name = report["name"]
        if report.get("cached"):
            stats["cached"] += 1
            skipped.pop(name, None)
            if name not in shapes:  # the file survived a build killed before its manifest was written
                meta = report["meta"]
                shapes[name] = {"file": report["file"], "source": meta["source"],
                                "source_hash": meta["source_hash"], "sign_method": meta["sign_method"],
                                "view_points": meta["view_points"],
                                "usable": meta["check"].get("usable"), "seconds": None,
                                "bytes": (out / report["file"]).stat().st_size}
        elif "error" in report:
            skipped[name] = report["error"]
            shapes.pop(name, None)
        elif report["status"] == "skipped":
            skipped[name] = report["reason"]
            shapes.pop(name, None)
            stale = out / _file_name(name)
            if stale.exists():  # an earlier build of a mesh that is now unusable
                stale.unlink()
        else:
            stats["built"] += 1
            skipped.pop(name, None)
            shapes[name] = {k: v for k, v in report.items() if k not in ("name", "status")}

    def manifest(final=False):
        m = {"format": CACHE_FORMAT, "settings": settings, "settings_key": key,
             "shapes": dict(sorted(shapes.items())),
             "skipped": [{"name": n, "reason": r} for n, r in sorted(skipped.items())]}
        if final and overwrite:
            m["shapes"] = {n: e for n, e in m["shapes"].items() if n in seen}
        if final:
            for file in old_files - {e["file"] for e in m["shapes"].values()}:
                (out / file).unlink(missing_ok=True)
        _atomic_write_json(manifest_path, m)
        return m

    try:
        from tqdm.auto import tqdm
    except ImportError:  # tqdm is a dependency, but the bar is not worth failing for
        tqdm = None
    total = len(meshes) if hasattr(meshes, "__len__") else None
    bar = tqdm(total=total, desc="shape cache", unit="shape", disable=not progress) if tqdm else None
    last_write = time.perf_counter()

    def done(report):
        nonlocal last_write
        record(report)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(built=stats["built"], cached=stats["cached"], skipped=len(skipped), refresh=False)
        if time.perf_counter() - last_write > 30:  # a killed build keeps a recent manifest
            manifest()
            last_write = time.perf_counter()

    try:
        if workers == 1:
            for task in tasks():
                done(task if ("cached" in task or "error" in task) else _build_one(task))
        else:
            pool = None  # started on the first shape to compute: a resumed build may need none
            pending: set = set()
            try:
                for task in tasks():
                    if "cached" in task or "error" in task:
                        done(task)
                        continue
                    if pool is None:
                        # spawned, not forked: a fork would copy Open3D's and Numba's thread pools mid-state
                        pool = concurrent.futures.ProcessPoolExecutor(
                            workers, mp_context=multiprocessing.get_context("spawn"))
                    pending.add(pool.submit(_build_one, task))
                    if len(pending) >= 2 * workers:  # bounded: `meshes` may be a lazy generator
                        finished, pending = concurrent.futures.wait(pending, return_when="FIRST_COMPLETED")
                        for fut in finished:
                            done(fut.result())
                for fut in concurrent.futures.as_completed(pending):
                    done(fut.result())
            finally:
                if pool is not None:
                    pool.shutdown(wait=True, cancel_futures=True)
    except BrokenProcessPool as exc:
        raise RuntimeError(
            "build_cache: a worker process died. Workers are spawned and re-import the main module, so a "
            "script calling build_cache(workers > 1) must do it under `if __name__ == '__main__':`; "
            "otherwise see the worker's traceback above (out of memory?), or use workers=1") from exc
    finally:
        if bar is not None:
            bar.close()
        result = manifest(final=True)
    result.update(stats, seconds=round(time.perf_counter() - t_start, 3))
    return result


class ShapeCache:
    """Read a cache written by `build_cache`.

    Parameters
    ----------
    out_dir : str or path-like
        The folder holding ``manifest.json``.
    keep_in_memory : int
        How many shapes to keep loaded (least recently used first out); 0 loads from disk on
        every access. A training loop drawing a batch from a few hundred shapes decompresses a few
        MB per shape per draw, so keeping them all is worth it when memory allows (each takes about
        its file's size).

    Examples
    --------
    >>> cache = ShapeCache("cache/mugs")              # doctest: +SKIP
    >>> len(cache), cache.names[:2]                   # doctest: +SKIP
    >>> shape = cache["mug/ycb_025_mug"]              # dict of arrays; also cache[0]
    >>> cache.views(0)[3].shape                       # the 4th depth view, (n, 3)
    """

    def __init__(self, out_dir, *, keep_in_memory: int = 0):
        self.root = pathlib.Path(os.fspath(out_dir))
        path = self.root / "manifest.json"
        if not path.exists():
            raise FileNotFoundError(f"{str(path)!r} does not exist: `out_dir` must be a folder made by "
                                    f"build_cache")
        self.manifest = json.loads(path.read_text())
        if self.manifest.get("format") != CACHE_FORMAT:
            raise ValueError(f"{str(path)!r} has cache format {self.manifest.get('format')!r}; this version reads "
                             f"{CACHE_FORMAT}")
        self.names: list[str] = sorted(self.manifest["shapes"])
        self._index = {n: i for i, n in enumerate(self.names)}
        self.keep_in_memory = _count(keep_in_memory, "keep_in_memory")
        self._lru: OrderedDict = OrderedDict()

    @property
    def settings(self) -> dict:
        return self.manifest["settings"]

    @property
    def skipped(self) -> list[tuple[str, str]]:
        """(name, reason) of every mesh the build left out."""
        return [(s["name"], s["reason"]) for s in self.manifest.get("skipped", [])]

    def __len__(self) -> int:
        return len(self.names)

    def __contains__(self, name) -> bool:
        return name in self._index

    def __iter__(self):
        return iter(self.names)

    def _name(self, key) -> str:
        if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
            if not -len(self.names) <= key < len(self.names):
                raise IndexError(f"shape index {key} out of range for a cache of {len(self.names)} shapes")
            return self.names[key]
        if isinstance(key, str):
            if key not in self._index:
                raise KeyError(f"no shape named {key!r} in the cache {str(self.root)!r}")
            return key
        raise TypeError(f"A shape is selected by index (int) or name (str); got {type(key).__name__}")

    def path(self, key) -> pathlib.Path:
        return self.root / self.manifest["shapes"][self._name(key)]["file"]

    def load(self, key, keys=None) -> dict:
        """The arrays of one shape (all, or those in `keys`), plus ``meta`` as a dict."""
        name = self._name(key)
        wanted = None if keys is None else set([keys] if isinstance(keys, str) else keys)
        if name in self._lru:
            self._lru.move_to_end(name)
            data = self._lru[name]
            return data if wanted is None else {k: data[k] for k in wanted}
        with np.load(self.path(name), allow_pickle=False) as z:  # npz members decompress on access only
            names = [k for k in z.files if wanted is None or k in wanted]
            missing = (wanted or set()) - set(z.files)
            if missing:
                raise KeyError(f"shape {name!r} has no arrays {sorted(missing)}; it has {sorted(z.files)}")
            data = {k: (json.loads(str(z[k])) if k == "meta" else z[k]) for k in names}
        if wanted is None and self.keep_in_memory:
            self._lru[name] = data
            while len(self._lru) > self.keep_in_memory:
                self._lru.popitem(last=False)
        return data

    def __getitem__(self, key) -> dict:
        return self.load(key)

    def meta(self, key) -> dict:
        return self.load(key, ["meta"])["meta"]

    def views(self, key) -> list[np.ndarray]:
        """The depth views of one shape as a list of (n_i, 3) arrays."""
        d = self.load(key, ["views", "view_offsets"])
        off = d["view_offsets"]
        return [d["views"][off[i]:off[i + 1]] for i in range(len(off) - 1)]

    def __repr__(self) -> str:
        return f"ShapeCache({str(self.root)!r}, {len(self)} shapes, {len(self.skipped)} skipped)"
