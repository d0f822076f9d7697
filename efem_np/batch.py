"""Segment many scene files on a Dask cluster: resumable, failure-isolating, one prior load per worker.

    >>> from efem_np.batch import segment_many
    >>> summary = segment_many("runs/scenes", ("mug",), out_dir="runs/efem", n_workers=2)
    >>> summary.done, summary.skipped, summary.failed               # lists of per-scene dicts

or ``efem-np segment-many runs/scenes --out runs/efem [--workers 2] [--scheduler tcp://host:8786]``.

- **Cluster**: a `distributed.LocalCluster` of `n_workers` processes with one thread each, started
  and closed here; or an existing ``distributed.Client`` / scheduler address, which is used as it
  is (and left running).
- **Priors** given by name or path are loaded once per worker process and kept in a worker-level
  cache; `ShapePrior` objects are sent to every worker once (``Client.scatter(broadcast=True)``).
- **Resumable**: a scene whose result file exists is skipped (``overwrite=True`` redoes it).
  Result files, meshes and pictures are written atomically (`efem_np.io.atomic_write`), so an
  interrupted run leaves only whole files, and running it again finishes the rest.
- **Failure-isolating**: an error in one scene (an unreadable file, too few points, a worker that
  dies) is recorded in the summary with its message and stops nothing else.
- **Same results** as ``efem_np.segment(path, priors=..., preset=..., seed=seed)`` run one by one:
  every scene gets the same `seed`, and a segmentation does not depend on the thread count.

Result files go to ``out_dir/<path inside the scene folder>.result.npz`` (the naming of
``efem-np baseline``), so ``efem-np eval --gt SCENES --pred OUT`` pairs them. A summary of the run
is written to ``out_dir/segment-many.json``.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ._errors import one_line
from .families import DEFAULT_FAMILY
from ._parallel import usable_cores

__all__ = ["BatchSummary", "find_scenes", "result_path", "segment_many"]

log = logging.getLogger(__name__)

SUMMARY_NAME = "segment-many.json"
CONNECT_TIMEOUT = "30s"
"""How long `segment_many` waits for a scheduler given by address."""
_DASK_HINT = "efem_np.batch needs dask.distributed: pip install 'efem_np[batch]' (or pip install 'dask[distributed]')"


@dataclass
class BatchSummary:
    """What `segment_many` did.

    Attributes
    ----------
    done : list of dict
        Per segmented scene: ``scene``, ``result`` (paths), ``instances``, ``points``, ``seconds``
        (the segmentation on its worker), ``worker``.
    skipped : list of dict
        Scenes whose result file existed: ``scene``, ``result``.
    failed : list of dict
        ``scene``, ``result``, ``error`` (one line: the exception type and message).
    wall_s : float
        Seconds of the whole run, cluster start included.
    workers : int
        Workers of the cluster.
    """

    done: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    failed: list = field(default_factory=list)
    wall_s: float = 0.0
    workers: int = 0

    @property
    def ok(self) -> bool:
        """True when no scene failed."""
        return not self.failed

    def to_dict(self) -> dict:
        """A JSON-ready dict of the summary."""
        return {"done": self.done, "skipped": self.skipped, "failed": self.failed, "wall_s": self.wall_s,
                "workers": self.workers, "counts": {"done": len(self.done), "skipped": len(self.skipped),
                                                    "failed": len(self.failed)}}

    def __repr__(self) -> str:
        return (f"BatchSummary(done={len(self.done)}, skipped={len(self.skipped)}, failed={len(self.failed)}, "
                f"wall_s={self.wall_s:.1f}, workers={self.workers})")


# -- inputs ----------------------------------------------------------------------------------------------

def find_scenes(paths) -> list[tuple[Path, Path]]:
    """The scene files of `paths` and their paths relative to the folder they were found in.

    Parameters
    ----------
    paths : str, path-like or sequence of them
        Files, or folders searched recursively for point-cloud files
        (`efem_np.io.POINT_CLOUD_SUFFIXES`), leaving out hidden files and result files
        (``*.result.npz``).

    Returns
    -------
    list of (path, relative path)
        Sorted by relative path within each folder, folders in the order given.
    """
    from .io import POINT_CLOUD_SUFFIXES
    from .scannet import SCAN_SUFFIX

    items = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    if not items:
        raise ValueError("The parameter `paths` must name at least one scene file or folder; got an empty sequence")
    out, seen = [], {}
    for item in items:
        if not isinstance(item, (str, os.PathLike)):
            raise TypeError(f"The parameter `paths` must hold file or folder paths; got {type(item).__name__}")
        p = Path(os.fspath(item))
        if p.is_dir():
            found = [f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in POINT_CLOUD_SUFFIXES
                     and not f.name.startswith(".") and ".result" not in f.name]
            scan_folders = {f.parent for f in found if f.name.endswith(SCAN_SUFFIX)}
            files = sorted(f for f in found if not _scannet_side_file(f, scan_folders))
            if not files:
                raise FileNotFoundError(f"scene folder {str(p)!r} holds no scene or point cloud files")
            pairs = [(f, f.relative_to(p)) for f in files]
        elif p.is_file():
            pairs = [(p, Path(p.name))]
        else:
            raise FileNotFoundError(f"scene {str(p)!r} does not exist")
        for f, rel in pairs:
            key = rel.with_suffix("").as_posix()
            if key in seen:
                raise ValueError(f"scenes {str(seen[key])!r} and {str(f)!r} would both write the result {key}.result.npz; "
                                 f"pass their common parent folder instead")
            seen[key] = f
            out.append((f, rel))
    return out


def _scannet_side_file(path: Path, scan_folders) -> bool:
    """A ScanNet scene folder's other meshes (``_vh_clean.ply``, ``_vh_clean_2.labels.ply``), which are
    not scans to segment: its ``_vh_clean_2.ply`` is the scan the benchmark's labels refer to.
    `scan_folders` holds the folders with such a scan."""
    from .scannet import SCAN_SUFFIX

    return path.suffix.lower() == ".ply" and not path.name.endswith(SCAN_SUFFIX) and path.parent in scan_folders


def result_path(out_dir, rel, format: str = "npz") -> Path:
    """Where `segment_many` writes the result of a scene.

    Parameters
    ----------
    out_dir : str or path-like
    rel : str or path-like
        The scene's path inside its folder (`find_scenes`).

    format : {'npz', 'scannet'}

    Returns
    -------
    pathlib.Path
        ``out_dir/<rel without its suffix>.result.npz``; for the ScanNet layout, the scene's
        summary file ``out_dir/<scene id>.txt`` (its masks in ``out_dir/pred_mask/``).
    """
    rel = Path(rel)
    if format == "scannet":
        from .scannet import scene_id_of

        return Path(out_dir) / f"{scene_id_of(rel)}.txt"
    return Path(out_dir) / rel.with_name(rel.stem + ".result.npz")


def _check_priors(priors, preset):
    """Worker specs of `priors` (a resolved path or name per loaded-by-name prior, else the ShapePrior).

    The priors are loaded here once, and `preset` resolved against them, so that a bad name, file
    or setting fails the call with `segment`'s own message instead of failing every scene.
    """
    from .segmentation import load_priors, solver_configs

    loaded, names = load_priors(priors)
    solver_configs(preset, loaded, names)
    items = [priors] if isinstance(priors, (str, os.PathLike)) or not hasattr(priors, "__iter__") else list(priors)
    specs = []
    for item, prior in zip(items, loaded):
        if isinstance(item, (str, os.PathLike)):
            spec = os.fspath(item)
            specs.append(str(Path(spec).resolve()) if Path(spec).exists() else spec)
        else:
            specs.append(prior)
    return specs


# -- on the workers ------------------------------------------------------------------------------------

_CACHE: dict = {}
_CACHE_LOCK = threading.Lock()


def _cached_prior(spec: str, threads):
    """The prior `spec` (name or path), loaded once per process (and thread count)."""
    from .prior import load_prior

    path = Path(spec)
    stamp = path.stat().st_mtime_ns if path.exists() else None
    key = (spec, threads, stamp)
    with _CACHE_LOCK:
        if key not in _CACHE:
            _CACHE[key] = load_prior(spec, threads=threads)
        return _CACHE[key]


def _segment_task(scene: str, result: str, priors, preset, seed, up_axis, mesh_dir, png, threads,
                  format: str = "npz") -> dict:
    """Segment one scene on a worker; never raises (an error becomes the returned record)."""
    import warnings

    start = time.perf_counter()
    record = {"scene": scene, "result": result}
    try:
        from .segmentation import segment

        loaded = [p if not isinstance(p, str) else _cached_prior(p, threads) for p in priors]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            seg = segment(scene, priors=loaded, preset=preset, seed=seed, up_axis=up_axis)
        Path(result).parent.mkdir(parents=True, exist_ok=True)
        if format == "scannet":
            seg.save_scannet(Path(result).parent, Path(result).stem, mesh_dir=mesh_dir)
        else:
            seg.save(result, mesh_dir=mesh_dir)
        if png:
            from .viz import plot_segmentation

            plot_segmentation(seg, path=str(Path(result).with_suffix("").with_suffix(".png")))
        record.update(status="done", instances=len(seg), points=int(len(seg.labels)),
                      seconds=time.perf_counter() - start,
                      warnings=[str(w.message) for w in caught])
    except Exception as exc:  # noqa: BLE001 - any failure of one scene is that scene's record
        record.update(status="failed", error=one_line(exc, with_type=True), seconds=time.perf_counter() - start)
    try:
        from distributed import get_worker

        record["worker"] = get_worker().address
    except (ImportError, ValueError):
        record["worker"] = f"pid {os.getpid()}"
    return record


# -- the driver ------------------------------------------------------------------------------------------

def _connect(client, n_workers, threads):
    """(client, cluster to close or None, whether the client is ours to close)."""
    try:
        import distributed
    except ImportError as exc:
        raise ImportError(_DASK_HINT) from exc
    if client is None:
        cluster = distributed.LocalCluster(
            n_workers=n_workers, threads_per_worker=threads, processes=True, dashboard_address=None,
            # No dashboard, but the scheduler still serves its health routes over HTTP, by default
            # on port 8787: any free port instead, so a dashboard already there is no conflict.
            scheduler_kwargs={"dashboard_address": ":0"}, silence_logs=logging.ERROR,
            env={"EFEM_NP_THREADS": str(threads), "OMP_NUM_THREADS": str(threads),
                 "NUMBA_NUM_THREADS": str(threads), "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})
        return distributed.Client(cluster), cluster, True
    if isinstance(client, str):
        try:
            return distributed.Client(client, timeout=CONNECT_TIMEOUT), None, True
        except (OSError, TimeoutError) as exc:
            raise ValueError(f"The parameter `client` names a scheduler {client!r} that does not answer: {exc}") from None
    if isinstance(client, distributed.Client):
        return client, None, False
    raise TypeError(f"The parameter `client` must be None, a distributed.Client or a scheduler address; got "
                    f"{type(client).__name__}")


def segment_many(paths, priors=(DEFAULT_FAMILY,), *, out_dir, client=None, n_workers: int | None = None,
                 threads_per_worker: int = 1, preset=None, seed: int = 0, up_axis: str = "z", mesh_dir=None,
                 png: bool = False, overwrite: bool = False, progress: bool = False,
                 format: str = "npz") -> BatchSummary:
    """Segment every scene file of `paths` on a Dask cluster, writing one result file each.

    Parameters
    ----------
    paths : str, path-like or sequence of them
        Scene files or folders (see `find_scenes`).
    priors : sequence of str, path or ShapePrior
        As in `efem_np.segment`.
    out_dir : str or path-like
        Result files go to ``out_dir/<path inside the scene folder>.result.npz`` (created as needed).
    client : None, distributed.Client or str
        None: start a local cluster of `n_workers` processes for this call. A client or a scheduler
        address (``tcp://host:8786``): use that cluster (its workers need efem_np installed and the
        files reachable at the same paths).
    n_workers : int, optional
        Workers of the local cluster; default the cores this process may use. Ignored with `client`.
    threads_per_worker : int
        Threads per local worker, and for each prior's network (default 1).
    preset, seed, up_axis
        As in `efem_np.segment`; every scene gets the same `seed`.
    mesh_dir : str or path-like, optional
        Also write each scene's meshes into `mesh_dir` (in the scene's sub-folder), named as by
        ``efem-np segment --mesh-dir``: ``scene_000.result_000_mug.ply`` ...
    png : bool
        Also draw each scene (`efem_np.viz.plot_segmentation`) beside its result file (needs
        matplotlib).
    overwrite : bool
        Segment scenes whose result file exists instead of skipping them.
    progress : bool
        A tqdm bar on stderr.
    format : {'npz', 'scannet'}
        'scannet': write the ScanNet instance benchmark's layout instead of result files, one
        ``out_dir/<scene id>.txt`` per scene and its masks in ``out_dir/pred_mask/``
        (`efem_np.scannet.write_submission`); scene ids must then be unique across `paths`.

    Returns
    -------
    BatchSummary
        Also written to ``out_dir/segment-many.json``.
    """
    from tqdm import tqdm

    from ._validate import check_choice, check_scalar
    from .io import atomic_write

    start = time.perf_counter()
    scenes = find_scenes(paths)
    if n_workers is not None:
        check_scalar(n_workers, "n_workers", kind=int, low=1)
    check_scalar(threads_per_worker, "threads_per_worker", kind=int, low=1)
    check_scalar(seed, "seed", kind=int, low=0)
    check_choice(up_axis, "up_axis", ("z", "y", "x"))
    check_choice(format, "format", ("npz", "scannet"))
    if format == "scannet":
        by_id = {}
        for scene, rel in scenes:
            target = result_path(out_dir, rel, format)
            if target in by_id:
                raise ValueError(f"scenes {str(by_id[target])!r} and {str(scene)!r} have the same ScanNet scene id "
                                 f"{target.stem!r}; the ScanNet layout holds one file per scene id")
            by_id[target] = scene
    specs = _check_priors(priors, preset)
    if png:
        import importlib.util

        if importlib.util.find_spec("matplotlib") is None:
            raise ValueError("The parameter `png` needs matplotlib (pip install matplotlib)")
    out = Path(os.fspath(out_dir))
    if out.exists() and not out.is_dir():
        raise ValueError(f"The parameter `out_dir` must be a folder; {str(out)!r} is a file")
    out.mkdir(parents=True, exist_ok=True)

    summary = BatchSummary()
    todo = []
    for scene, rel in scenes:
        target = result_path(out, rel, format)
        if target.exists() and not overwrite:
            summary.skipped.append({"scene": str(scene), "result": str(target)})
        else:
            todo.append((scene, rel, target))
    workers = n_workers or usable_cores()
    if todo:
        client_obj, cluster, own = _connect(client, workers, threads_per_worker)
        try:
            summary.workers = _worker_count(client_obj) or workers
            sent = [client_obj.scatter(p, broadcast=True) if not isinstance(p, str) else p for p in specs]
            futures = {}
            for scene, rel, target in todo:
                meshes = None if mesh_dir is None else str(Path(os.fspath(mesh_dir)) / rel.parent)
                fut = client_obj.submit(_segment_task, str(scene), str(target), sent, preset, int(seed), up_axis,
                                        meshes, bool(png), int(threads_per_worker), format, pure=False,
                                        retries=0)
                futures[fut] = (scene, target)
            from distributed import as_completed

            with tqdm(total=len(futures), desc="segment-many", unit="scene", disable=not progress) as bar:
                for fut in as_completed(list(futures)):
                    scene, target = futures[fut]
                    try:
                        record = fut.result()
                    except Exception as exc:  # noqa: BLE001 - a worker died (KilledWorker) or the task was lost
                        record = {"scene": str(scene), "result": str(target), "status": "failed",
                                  "error": one_line(exc, with_type=True)}
                    (summary.done if record.get("status") == "done" else summary.failed).append(record)
                    if record.get("status") != "done":
                        log.warning("segment-many: %s failed: %s", scene, record.get("error"))
                    bar.update(1)
                    bar.set_postfix(failed=len(summary.failed))
        finally:
            if own:
                client_obj.close()
            if cluster is not None:
                cluster.close()
    else:
        summary.workers = 0
    for lst in (summary.done, summary.failed):
        lst.sort(key=lambda r: r["scene"])
    summary.wall_s = time.perf_counter() - start
    with atomic_write(out / SUMMARY_NAME, "w") as f:
        json.dump(summary.to_dict(), f, indent=1, sort_keys=True)
    return summary


def _worker_count(client) -> int:
    try:   # distributed >= 2025 lists only the first 5 workers unless asked for all
        info = client.scheduler_info(n_workers=-1)
    except TypeError:
        info = client.scheduler_info()
    return len(info.get("workers", {}))
