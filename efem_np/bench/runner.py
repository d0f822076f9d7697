"""Running the suite: make each set's scenes, run every (scene, method) pair in a process of its own,
score the sets, and write the report.

**Timing and memory.** Every (scene, method) pair runs in a fresh Python process
(``python -m efem_np.bench.worker``). Its seconds are the wall time of the method on the loaded
scene (starting Python, importing the libraries and reading the file are not counted); its
memory is that process's peak resident set size, read by the process itself at the end
(``VmHWM`` of ``/proc/self/status`` on Linux; not ``ru_maxrss``, which Linux carries over from
the parent at ``exec``), interpreter and libraries included (``import_rss_mib`` in the JSON is
the same peak just before the method ran). A row gives the median seconds over its scenes and
the largest peak.

**The output folder.** Everything lives under it::

    OUT/scenes/<source>/<set>/scene_000.npz (+ .json: how it was made)
    OUT/results/<method>/<source>/<set>/scene_000.result.npz (+ scene_000.json: time, memory, status)
    OUT/pictures/<source>/<set>.pr.png, <set>.scene_000.efem.png
    OUT/bench.md, OUT/bench.json

A run resumes from the records beside the scenes and results (`efem_np.bench.records`). A scene
or method that fails is recorded with its error and the run goes on; a failed method on a scene
counts as a scene with no detections.
"""

from __future__ import annotations

import datetime
import json
import os
import pathlib
import platform
import subprocess
import sys
import time

import numpy as np

from .._errors import one_line
from ..families import DEFAULT_FAMILY, FAMILIES
from .._json import json_safe
from .._parallel import usable_cores
from ..io import file_digest
from . import records
from .report import README_BEGIN, README_END, format_markdown, set_pictures, update_readme
from .scoring import evaluate_set, means, set_row
from .suite import (DATA_ENV, DEFAULT_SCENES_PER_SETUP, LABELS, METHODS, QUICK_EFEM, QUICK_SCENE, SCENE_SEED,
                    check_methods, default_dev_scenes_dir, default_meshes_dir, prior_state, resolve_priors,
                    scene_plan, select_sets, suite_sets)

__all__ = ["run_suite", "machine_info"]


# -- the machine -------------------------------------------------------------------------------------

def machine_info() -> dict:
    """Cores, CPU model, memory, load, versions and the date, for the table's header."""
    model = None
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem = None
    try:
        mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 30
    except (ValueError, OSError, AttributeError):
        pass
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except (OSError, AttributeError):
        load = None
    from .. import __version__

    return {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "cpu": model or platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "usable_cores": usable_cores(), "memory_gib": None if mem is None else round(mem, 1),
            "load_average": load, "platform": platform.platform(), "python": platform.python_version(),
            "numpy": np.__version__, "efem_np": __version__, "threads": os.environ.get("EFEM_NP_THREADS")}


# -- scenes ------------------------------------------------------------------------------------------

class _MeshPools:
    """Real-mesh object pools, read once per category and only when a scene needs making."""

    def __init__(self, root):
        self.root, self.pools = root, {}

    def get(self, category: str):
        if category not in self.pools:
            from ..scenes.generate import load_objects

            try:
                self.pools[category] = load_objects(self.root, category)
            except (ValueError, OSError) as exc:
                self.pools[category] = exc
        pool = self.pools[category]
        if isinstance(pool, Exception):
            raise pool
        return pool


def _make_scene(path: pathlib.Path, spec: dict, pools: _MeshPools | None) -> dict:
    """Generate one scene into `path` (if its record does not already match `spec`); returns its record."""
    record_path = path.with_suffix(".json")
    old = records.reusable_scene(record_path, spec, path)
    if old is not None:
        return {**old, "skipped": True}
    from ..io import write_scene
    from ..scenes.generate import make_scene

    path.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        pool = pools.get(spec["category"]) if spec["objects"] != "generated" else None
        scene = make_scene(spec["category"], spec["setup"], spec["seed"], pool, **spec["settings"])
        write_scene(path, scene)
        record = {"status": "ok", "spec": spec, "seconds": time.perf_counter() - t0,
                  "n_points": int(len(scene["points"])), "n_objects": int(len(scene["object_scales"])),
                  "sha1": file_digest(path, "sha1")}
    except Exception as exc:  # noqa: BLE001  (recorded; the suite goes on)
        record = {"status": "failed", "spec": spec, "error": one_line(exc, with_type=True),
                  "seconds": time.perf_counter() - t0}
    records.write_json(record_path, record)
    return {**records.as_stored(record), "skipped": False}


def _dev_record(path: pathlib.Path) -> dict:
    """The record of a development scene, read as it is (never made, never written)."""
    from ..io import read_scene

    try:
        scene = read_scene(path)
        return {"status": "ok", "n_points": int(len(scene["points"])),
                "n_objects": int(len(np.unique(scene["instance"][scene["instance"] >= 0]))),
                "sha1": file_digest(path, "sha1"), "skipped": True}
    except Exception as exc:  # noqa: BLE001
        return {"status": "failed", "error": one_line(exc, with_type=True), "skipped": True}


# -- one method on one scene, in a process of its own ------------------------------------------------

def _import_root() -> str:
    """The folder this very `efem_np` was imported from.

    It goes first on the worker's path, so the worker runs the same code as the suite, also when
    that code is not the installed copy.
    """
    import efem_np

    return str(pathlib.Path(efem_np.__file__).resolve().parent.parent)


# `python -m` would put the working folder ahead of PYTHONPATH, and a checkout of another version
# there would then shadow the suite's own code
_WORKER_CODE = ("import sys; sys.path.insert(0, sys.argv[1]); from efem_np.bench.worker import main; "
                "sys.exit(main(sys.argv[2:]))")


def _worker_command(job: dict) -> list:
    """The command line that runs `job` in a fresh process on this very `efem_np`."""
    return [sys.executable, "-c", _WORKER_CODE, _import_root(), json.dumps(json_safe(job))]


def _run_job(job: dict, key: dict, record_path: pathlib.Path, timeout) -> dict:
    """Run one (scene, method) job in a fresh process, unless its record matches `key`; returns the record."""
    old = records.reusable_result(record_path, key, pathlib.Path(job["result"]))
    if old is not None:
        return {**old, "skipped": True}
    record_path.parent.mkdir(parents=True, exist_ok=True)
    report_path = record_path.with_name(record_path.stem + ".worker.json")
    job = {**job, "report": str(report_path)}
    for stale in (report_path, pathlib.Path(job["result"])):
        if stale.exists():
            stale.unlink()
    t0 = time.perf_counter()
    try:
        load = round(os.getloadavg()[0], 2)
    except (OSError, AttributeError):
        load = None
    try:
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([_import_root()] + [p for p in [os.environ.get("PYTHONPATH")]
                                                                            if p]))
        proc = subprocess.run(_worker_command(job), capture_output=True, text=True, timeout=timeout, env=env)
        report = records.read_json(report_path)
        if report is None:
            tail = " ".join((proc.stderr or "").strip().splitlines()[-3:])
            report = {"status": "failed", "error": f"worker exited with code {proc.returncode} and no report"
                                                   + (f": {tail}" if tail else "")}
    except subprocess.TimeoutExpired:
        report = {"status": "failed", "error": f"timed out after {timeout:g} s"}
    if report_path.exists():
        report_path.unlink()
    record = {**report, "key": key, "process_seconds": time.perf_counter() - t0, "load_average": load,
              "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds")}
    records.write_json(record_path, record)
    return {**records.as_stored(record), "skipped": False}


# -- the suite ---------------------------------------------------------------------------------------

def _check_int(value, name: str, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low or (
            high is not None and value > high):
        rng = f"from {low} to {high}" if high is not None else f">= {low}"
        raise ValueError(f"The parameter `{name}` must be an int {rng}; got {value!r}")
    return int(value)


def _check_dir(value, name: str) -> pathlib.Path:
    if not isinstance(value, (str, os.PathLike)):
        raise TypeError(f"The parameter `{name}` must be a folder path, 'auto' or None; got {type(value).__name__}")
    p = pathlib.Path(os.fspath(value))
    if not p.is_dir():
        raise FileNotFoundError(f"The parameter `{name}` must be an existing folder; {str(p)!r} does not exist")
    return p


def _data_folder(value, name: str, default, quick: bool, notes: list, skipped: str):
    """A data folder argument: "auto" takes `default()` (none in the quick suite, and a note
    `skipped` when there is none), anything else is checked as a folder."""
    if isinstance(value, str) and value == "auto":
        value = None if quick else default()
        if value is None and not quick:
            notes.append(skipped)
        return value
    return None if value is None else _check_dir(value, name)


def run_suite(out, *, quick: bool = False, scenes_per_setup=None, setups=None, methods=METHODS, meshes="auto",
              dev_scenes="auto", seed: int = 0, priors=None, efem_settings=None, timeout=None,
              progress: bool = False, readme=None, pictures: bool = True) -> list:
    """Run the benchmark suite into `out`, resuming what is already there, and write its table.

    Parameters
    ----------
    out : str or path-like
        Output folder (created if missing): scenes, result files, per-scene records, ``bench.md``
        (the markdown table) and ``bench.json`` (every number). See `efem_np.bench.runner`.
    quick : bool
        The quick suite: one small generated mug ``z`` scene (3 mugs, 320 x 240 cameras) and EFEM
        with `QUICK_EFEM`; no real-mesh or development scenes unless `meshes` / `dev_scenes` name
        a folder. With `setups`, the chosen sets of the full suite at that scale.
    scenes_per_setup : int, optional
        Scenes per generated set (default `DEFAULT_SCENES_PER_SETUP`, quick: 1), at most 1000.
    setups : str or sequence of str, optional
        Only the sets matching one of these: a set name (``mug_pile``), a category (``chair``)
        or a shell pattern (``*_pile``); a comma-separated string is accepted. Applies to the
        development sets as well.
    methods : sequence of {'efem', 'dbscan'}
    meshes : 'auto', path-like or None
        Mesh root for the real-mesh sets (one folder per category, metres, Z up). ``'auto'``:
        ``$EFEM_NP_DATA/meshes`` if present, else the real-mesh sets are skipped with a note
        (quick: skipped). None: skipped.
    dev_scenes : 'auto', path-like or None
        Development scenes, one set per sub-folder. ``'auto'``: ``$EFEM_NP_DATA/scenes`` if
        present (quick: skipped). None: skipped.
    seed : int
        Scene seeds are ``SCENE_SEED + 1000 * seed + i``; EFEM's solver seed is `seed`.
    priors : mapping, optional
        Per category, a prior name or weight file instead of `PRIOR_FOR`'s shipped prior
        (``{"chair": "runs/chairA.npz"}``); a kitchen prior also serves bowls, bottles, cans.
    efem_settings : mapping, optional
        Solver settings on top of each prior's preset (quick: on top of `QUICK_EFEM`).
    timeout : float, optional
        Seconds one method may take on one scene (process start included); past it the scene
        counts as failed.
    progress : bool
        A tqdm bar on stderr.
    readme : path-like, optional
        Also write the table into this file between the lines ``README_BEGIN`` and
        ``README_END`` (see `update_readme`).
    pictures : bool
        Also draw, per set, the precision-recall curves of the methods and EFEM's result on the
        first scene, under ``OUT/pictures/<source>/`` (see `set_pictures`; ``bench.json`` lists
        them). A failed picture is a note, never a failed run.

    Returns
    -------
    list of dict
        One row per (set, method): ``source``, ``set``, ``category``, ``setup``, ``method``,
        ``label``, ``status`` ('ok', 'partial', 'failed', 'no prior', 'no scenes'), ``scenes``,
        ``ap``, ``ap50``, ``ap25`` (None without numbers), ``median_seconds``,
        ``peak_rss_mib``, ``failed``, ``errors``, ``notes``, ``class_agnostic``,
        ``objects_per_scene``, ``median_points``. ``bench.json`` holds these rows, the means,
        the machine, the settings, the notes, the counts of work done and reused, the pictures
        and one record per scene and method.

    Raises
    ------
    ValueError, TypeError, FileNotFoundError
        For bad arguments, naming the argument, before any work is done.
    """
    from tqdm import tqdm

    if not isinstance(out, (str, os.PathLike)):
        raise TypeError(f"The parameter `out` must be a folder path; got {type(out).__name__}")
    out = pathlib.Path(os.fspath(out))
    if out.exists() and not out.is_dir():
        raise ValueError(f"The parameter `out` must be a folder; {str(out)!r} is a file")
    methods = check_methods(methods)
    if not isinstance(pictures, (bool, np.bool_)):
        raise TypeError(f"The parameter `pictures` must be a bool; got {type(pictures).__name__}")
    seed = _check_int(seed, "seed", 0, 1_000_000)
    n = _check_int(DEFAULT_SCENES_PER_SETUP if scenes_per_setup is None and not quick else
                   (1 if scenes_per_setup is None else scenes_per_setup), "scenes_per_setup", 1, 1000)
    if timeout is not None:
        from .._validate import check_scalar

        timeout = check_scalar(timeout, "timeout", low=0, low_inclusive=False)
    if efem_settings is not None and not isinstance(efem_settings, dict):
        raise TypeError(f"The parameter `efem_settings` must be a mapping of solver settings; got "
                        f"{type(efem_settings).__name__}")
    if readme is not None:
        readme = pathlib.Path(os.fspath(readme))
        if not readme.is_file():
            raise FileNotFoundError(f"The parameter `readme` must be an existing file; {str(readme)!r} does not exist")
        if README_BEGIN not in readme.read_text(encoding="utf-8"):
            raise ValueError(f"The parameter `readme` must be a file with the markers {README_BEGIN} and "
                             f"{README_END}; {str(readme)!r} has none")
    notes = []
    meshes = _data_folder(meshes, "meshes", default_meshes_dir, quick, notes,
                          f"real-mesh scenes skipped: no mesh root (pass --meshes DIR, or set {DATA_ENV} to a folder "
                          f"holding meshes/)")
    dev_scenes = _data_folder(dev_scenes, "dev_scenes", default_dev_scenes_dir, quick, notes,
                              f"development scenes skipped: none given (pass --dev-scenes DIR, or set {DATA_ENV} to "
                              f"a folder holding scenes/)")
    prior_specs = resolve_priors(priors)
    preset = dict(QUICK_EFEM) if quick else {}
    preset.update(efem_settings or {})
    if preset and "efem" in methods:
        from ..solver.config import load_preset

        load_preset(DEFAULT_FAMILY, preset)  # unknown or bad settings fail here, before any work
    preset = preset or None

    # quick with --setups: those sets of the full suite, at the quick suite's scale
    sets = select_sets(suite_sets(quick=quick and setups is None, meshes=meshes, dev_scenes=dev_scenes), setups)
    plan = scene_plan(out, sets, n, seed, quick, meshes)
    pools = _MeshPools(meshes) if meshes is not None else None
    by_spec, prior_info = {}, {}  # prior_info: category -> (spec, path, sha256, note)
    for bset in sets:
        spec = prior_specs.get(bset.category)
        if spec is None:
            prior_info[bset.category] = (None, None, None, f"no prior for category {bset.category!r}")
            continue
        if spec not in by_spec:
            by_spec[spec] = (spec, *prior_state(spec))
        prior_info[bset.category] = by_spec[spec]

    total = sum(len(items) for _, items in plan) * (1 + len(methods))
    counts = {"scenes_made": 0, "scenes_reused": 0, "runs": 0, "runs_reused": 0, "failed": 0}
    rows, scene_log, picture_paths = [], [], []
    bar = tqdm(total=total, desc="bench", disable=not progress, unit="job")
    try:
        for bset, items in plan:
            scene_recs = []
            for path, spec in items:
                bar.set_postfix_str(f"{bset.source}/{bset.name} {path.stem} scene", refresh=False)
                rec = _dev_record(path) if spec is None else _make_scene(path, spec, pools)
                counts["scenes_reused" if rec.get("skipped") else "scenes_made"] += 1
                scene_recs.append(rec)
                bar.update(1)
            paths = [p for p, _ in items]
            set_recs, set_evals = {}, {}
            for method in methods:
                spec_name, _, sha, note = (None, None, None, "") if method != "efem" else prior_info[bset.category]
                label = LABELS[method] + (f" ({spec_name})" if method == "efem" and spec_name else "")
                settings = records.settings_digest(preset, spec_name, bset.category) if method == "efem" else None
                mrecs = []
                for path, srec in zip(paths, scene_recs):
                    bar.set_postfix_str(f"{bset.source}/{bset.name} {path.stem} {method}", refresh=False)
                    if srec.get("status") != "ok" or (method == "efem" and note):
                        mrecs.append({"status": "not run"})
                        bar.update(1)
                        continue
                    rel = pathlib.Path("results", method, bset.source, bset.name)
                    result = out / rel / f"{path.stem}.result.npz"
                    job = {"method": method, "scene": str(path.resolve()), "result": str(result.resolve())}
                    if method == "efem":
                        job.update(prior=str(prior_info[bset.category][1]), preset=preset, seed=seed)
                        key = records.efem_key(spec_name, sha, preset, settings, seed, srec["sha1"])
                    else:
                        group = "+" in bset.category or len(getattr(FAMILIES.get(bset.category), "categories", ())) > 1
                        cat = "object" if group else bset.category
                        voxel = bset.scene_settings.get("voxel")
                        job.update(category=cat, setup=bset.setup, voxel=voxel)
                        key = records.dbscan_key(cat, bset.setup, srec["sha1"], voxel=voxel)
                    rec = _run_job(job, key, out / rel / f"{path.stem}.json", timeout)
                    rec["result"] = str(result)
                    counts["runs_reused" if rec.get("skipped") else "runs"] += 1
                    counts["failed"] += rec.get("status") != "ok"
                    mrecs.append(rec)
                    bar.update(1)
                evaluation = None if note else evaluate_set(bset, paths, scene_recs, mrecs)
                rows.append(set_row(bset, method, label, scene_recs, mrecs, note, evaluation))
                set_recs[method], set_evals[method] = mrecs, evaluation
                for path, srec, mrec in zip(paths, scene_recs, mrecs):
                    scene_log.append({"source": bset.source, "set": bset.name, "scene": str(path), "method": method,
                                      **{k: srec.get(k) for k in ("n_points", "n_objects")},
                                      **{k: mrec.get(k) for k in ("status", "seconds", "cpu_seconds", "peak_rss_mib",
                                                                  "import_rss_mib", "n_instances", "error",
                                                                  "skipped", "date", "load_average")}})
            if pictures:
                bar.set_postfix_str(f"{bset.source}/{bset.name} pictures", refresh=False)
                try:
                    picture_paths += set_pictures(out, bset, paths, set_recs, set_evals)
                except Exception as exc:  # a picture is never worth the table
                    notes.append(f"pictures of {bset.source}/{bset.name} failed: {one_line(exc, with_type=True)}")
    finally:
        bar.close()

    report = {"machine": machine_info(),
              "settings": {"quick": quick, "scenes_per_setup": n, "seed": seed,
                           "scene_seeds": f"{SCENE_SEED + 1000 * seed:,} + i", "methods": list(methods),
                           "setups": None if setups is None else (setups if isinstance(setups, str)
                                                                  else list(setups)),
                           "meshes": None if meshes is None else str(meshes),
                           "dev_scenes": None if dev_scenes is None else str(dev_scenes),
                           "scene_settings": dict(QUICK_SCENE) if quick else "generator defaults",
                           "efem_preset_overrides": preset, "timeout": timeout,
                           "priors": {c: {"prior": v[0], "path": v[1], "sha256": v[2], "note": v[3]}
                                      for c, v in prior_info.items()} if "efem" in methods else {}},
              "notes": notes, "counts": counts, "pictures": [str(p) for p in picture_paths], "rows": rows,
              "means": means(rows), "scenes": scene_log}
    out.mkdir(parents=True, exist_ok=True)
    records.write_json(out / "bench.json", report)
    from ..io import atomic_write

    stored = records.as_stored(report)
    with atomic_write(out / "bench.md", "w") as f:
        f.write(format_markdown(stored))
    if readme is not None:
        update_readme(readme, format_markdown(stored, title=False))
    return stored["rows"]
