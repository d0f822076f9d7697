"""`efem-np bench`: a fixed, resumable benchmark suite of EFEM and the DBSCAN baseline.

    >>> from efem_np.bench import run_suite
    >>> rows = run_suite("runs/bench", methods=("efem", "dbscan"))                # doctest: +SKIP
    >>> rows = run_suite("runs/bench-quick", quick=True)                           # doctest: +SKIP

**The suite.** Fourteen sets of scenes from `efem_np.scenes` (`SUITE`): mugs ``z``, ``so3``,
``pile``, ``tree``, ``box``, ``shelf``; chairs ``z``, ``so3``, ``pile``, ``room``; kitchen ``pile``
(bottles, bowls, cans and mugs); and at the ends of the categories' size ranges
(`RANGE_END_SUITE`), mugs 15-19 cm across with the handle (``mug_z_wide``, ``mug_pile_wide``)
and bowls 20-25 cm across (``bowl_pile_wide``). Each set is made twice:

- ``generated``: procedural shapes. The generator draws their shape seeds from 3,000,000 up
  (`efem_np.scenes.generate.HELD_OUT_SEED`), disjoint from the priors' training (0..499) and
  validation (1,000,000 +) seeds; the scene seeds are ``SCENE_SEED + 1000 * seed + i`` (2,000,000
  and up);
- ``meshes``: real scanned and CAD meshes (novel instances: the priors never saw them), one
  folder per category under ``meshes``, skipped with a note when no mesh root is given.

Then, as an outside check, development scenes (``dev``), one set per sub-folder of
``dev_scenes``, made by a generator independent of this project.

Both folders are given explicitly, or found under the data root that the environment variable
``EFEM_NP_DATA`` names (``$EFEM_NP_DATA/meshes`` and ``$EFEM_NP_DATA/scenes``); nothing is looked
for relative to the package.

**The methods.** ``efem``: `efem_np.segment` with the shipped prior of the set's category
(`PRIOR_FOR`: mug → ``mug``, chair → ``chair``, kitchen and its categories → ``kitchen``) and
that prior's own preset. A prior that is not shipped gives the row "no prior" and nothing runs.
``dbscan``: `efem_np.evaluation.dbscan_segment` with ``DBSCANConfig.for_category(category, setup)``.
Sets whose objects are of several categories, or of a category the prior only covers as part of
a group (kitchen, bowls), are scored class-agnostically for both methods.

**Timing and memory.** Every (scene, method) pair runs in a fresh Python process
(``python -m efem_np._bench_worker``). Its seconds are the wall time of the method on the loaded
scene (starting Python, importing the libraries and reading the file are not counted); its
memory is that process's peak resident set size, read by the process itself at the end
(``VmHWM`` of ``/proc/self/status`` on Linux; not ``ru_maxrss``, which Linux carries over from
the parent at ``exec``), interpreter and libraries included (``import_rss_mib`` in the JSON is
the same peak just before the method ran). A row gives the median seconds over its scenes and
the largest peak.

**Resuming.** Everything lives under the output folder::

    OUT/scenes/<source>/<set>/scene_000.npz (+ .json: how it was made)
    OUT/results/<method>/<source>/<set>/scene_000.result.npz (+ scene_000.json: time, memory, status)
    OUT/pictures/<source>/<set>.pr.png, <set>.scene_000.efem.png
    OUT/bench.md, OUT/bench.json

A scene whose record matches the requested settings, and a result whose record matches the
scene's content hash, the prior's sha256, the settings and the seed, are not made again; anything
else (changed settings, a new prior, an earlier failure) is redone. A scene or method that fails
is recorded with its error and the run goes on; a failed method on a scene counts as a scene with
no detections.

**Quick suite** (``quick=True``, for tests): one generated mug ``z`` scene of 3 mugs seen at
320 x 240, and EFEM with the light settings `QUICK_EFEM`; real-mesh and development scenes only
when asked for. With `setups`, the chosen sets of the full suite at that scale (one scene each).
"""

from __future__ import annotations

import datetime
import fnmatch
import hashlib
import json
import math
import os
import pathlib
import platform
import subprocess
import sys
import time
from dataclasses import asdict

import numpy as np

from .io import file_digest

__all__ = ["SUITE", "RANGE_END_SUITE", "QUICK_SUITE", "QUICK_SCENE", "QUICK_EFEM", "METHODS", "PRIOR_FOR", "SCENE_SEED",
           "DEFAULT_SCENES_PER_SETUP", "PAPER_EFEM", "BenchSet", "suite_sets", "run_suite", "format_markdown",
           "update_readme", "machine_info", "default_meshes_dir", "default_dev_scenes_dir"]

SUITE = (("mug", "z"), ("mug", "so3"), ("mug", "pile"), ("mug", "tree"), ("mug", "box"), ("mug", "shelf"),
         ("chair", "z"), ("chair", "so3"), ("chair", "pile"), ("chair", "room"), ("kitchen", "pile"))
"""(category, setup) of the full suite's sets."""

RANGE_END_SUITE = (("mug", "z", "wide", {"size": [0.15, 0.19]}), ("mug", "pile", "wide", {"size": [0.15, 0.19]}),
                   ("bowl", "pile", "wide", {"size": [0.20, 0.25]}))
"""(category, setup, name suffix, scene settings) of the sets at the ends of a category's sizes:
the widest mugs (the longest side, which holds the handle) and the widest bowls."""

QUICK_SUITE = (("mug", "z"),)
QUICK_SCENE = {"n_objects": 3, "width": 320, "height": 240}
"""Scene settings of the quick suite (3 objects, quarter-size camera images)."""

QUICK_EFEM = {"init_count": [32], "phase1_steps": 4, "phase2_steps": 1, "schedule_end_step": 3,
              "mesh_resolution": 64}
"""EFEM settings of the quick suite (on top of the prior's preset): a few seconds per small scene."""

METHODS = ("efem", "dbscan")
PRIOR_FOR = {"mug": "mug", "chair": "chair", "kitchen": "kitchen", "bowl": "kitchen", "bottle": "kitchen",
             "can": "kitchen"}
"""The shipped prior EFEM uses for a scene category."""

SCENE_SEED = 2_000_000
"""Scene ``i`` of a set has seed ``SCENE_SEED + 1000 * seed + i``."""

DEFAULT_SCENES_PER_SETUP = 5
_RECORD_VERSION = 2
"""Part of every result record's key: bumped when what a record measures changes, so old ones are redone."""
SOURCES = ("generated", "meshes", "dev")
_TITLES = {"generated": "Generated shapes, held-out seeds", "meshes": "Real meshes",
           "dev": "Development scenes from an independent generator"}
_LABELS = {"efem": "EFEM", "dbscan": "DBSCAN"}
_REPO = pathlib.Path(__file__).resolve().parent.parent
README_BEGIN = "<!-- efem-np bench: begin -->"
README_END = "<!-- efem-np bench: end -->"


class BenchSet:
    """One set of scenes of the suite.

    Attributes
    ----------
    source : {'generated', 'meshes', 'dev'}
    name : str
        ``<category>_<setup>`` (``mug_z``), with a suffix for the range-end sets (``mug_z_wide``);
        for development scenes, the folder name.
    category, setup : str
    files : tuple of pathlib.Path
        The scene files of a ``dev`` set (generated sets make theirs under the output folder).
    scene_settings : dict
        Arguments of `efem_np.scenes.make_scene` that this set adds (``size``).
    """

    __slots__ = ("source", "name", "category", "setup", "files", "scene_settings")

    def __init__(self, source: str, name: str, category: str, setup: str, files=(), scene_settings=None):
        self.source, self.name, self.category, self.setup = source, name, category, setup
        self.files = tuple(pathlib.Path(f) for f in files)
        self.scene_settings = dict(scene_settings or {})

    def __repr__(self) -> str:
        return f"BenchSet({self.source}/{self.name})"

    @property
    def class_agnostic(self) -> bool:
        """Whether the set is scored class-agnostically (several categories, or a group prior)."""
        return self.category == "kitchen" or PRIOR_FOR.get(self.category, self.category) != self.category


# -- inputs ------------------------------------------------------------------------------------------

#: The environment variable naming the data root of the real-mesh and development sets.
DATA_ENV = "EFEM_NP_DATA"


def _default_dir(name: str) -> pathlib.Path | None:
    """``$EFEM_NP_DATA/<name>`` if that variable is set and the folder exists, else None."""
    root = os.environ.get(DATA_ENV)
    if not root:
        return None
    p = pathlib.Path(root) / name
    return p if p.is_dir() else None


def default_meshes_dir() -> pathlib.Path | None:
    """``$EFEM_NP_DATA/meshes`` (one folder of meshes per category), if present."""
    return _default_dir("meshes")


def default_dev_scenes_dir() -> pathlib.Path | None:
    """``$EFEM_NP_DATA/scenes`` (one folder of scene files per set), if present."""
    return _default_dir("scenes")


def _param(name: str) -> str:
    """How an error names an argument: a command-line flag as is, a Python parameter in the usual words."""
    return name if name.startswith("--") else f"The parameter `{name}`"


def _check_int(value, name: str, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low or (
            high is not None and value > high):
        rng = f"from {low} to {high}" if high is not None else f">= {low}"
        raise ValueError(f"The parameter `{name}` must be an int {rng}; got {value!r}")
    return int(value)


def check_methods(methods, name: str = "methods") -> tuple:
    """`methods` as a tuple of known method names (a comma-separated string is accepted)."""
    if isinstance(methods, str):
        methods = [m.strip() for m in methods.split(",") if m.strip()]
    try:
        items = [str(m).lower() for m in methods]
    except TypeError:
        raise TypeError(f"{_param(name)} must be a sequence of method names; got "
                        f"{type(methods).__name__}") from None
    bad = [m for m in items if m not in METHODS]
    if bad or not items:
        raise ValueError(f"{_param(name)} must name one or more of {', '.join(METHODS)}; got "
                         f"{', '.join(map(repr, bad)) if bad else 'none'}")
    return tuple(dict.fromkeys(items))


def _dev_sets(root: pathlib.Path) -> list[BenchSet]:
    """One set per sub-folder of `root` holding scene files (or `root` itself if it holds them)."""
    from .io import read_scene
    from .scenes._names import KITCHEN

    folders = [d for d in sorted(root.iterdir()) if d.is_dir() and any(d.glob("*.npz"))]
    if not folders and any(root.glob("*.npz")):
        folders = [root]
    out = []
    for d in folders:
        files = sorted(f for f in d.glob("*.npz") if ".result" not in f.name and not f.name.startswith("."))
        if not files:
            continue
        first = read_scene(files[0])
        cats = first["categories"]
        category = cats[0] if len(cats) == 1 else ("kitchen" if sorted(cats) == sorted(KITCHEN) else "+".join(cats))
        out.append(BenchSet("dev", d.name, category, first["setup"], files))
    if not out:
        raise FileNotFoundError(f"development scene folder {str(root)!r} holds no scene files (.npz)")
    return out


def suite_sets(*, quick: bool = False, meshes=None, dev_scenes=None) -> list[BenchSet]:
    """The sets of the suite, in table order.

    Parameters
    ----------
    quick : bool
        The quick suite (`QUICK_SUITE`) instead of the full one (`SUITE`).
    meshes : path-like, optional
        Mesh root (one folder per category): add the ``meshes`` sets.
    dev_scenes : path-like, optional
        Development scene root: add one ``dev`` set per sub-folder.

    Returns
    -------
    list of BenchSet
    """
    kinds = [(c, s, f"{c}_{s}", {}) for c, s in (QUICK_SUITE if quick else SUITE)]
    if not quick:
        kinds += [(c, s, f"{c}_{s}_{suffix}", settings) for c, s, suffix, settings in RANGE_END_SUITE]
    sets = [BenchSet("generated", name, c, s, scene_settings=settings) for c, s, name, settings in kinds]
    if meshes is not None:
        sets += [BenchSet("meshes", name, c, s, scene_settings=settings) for c, s, name, settings in kinds]
    if dev_scenes is not None:
        sets += _dev_sets(pathlib.Path(os.fspath(dev_scenes)))
    return sets


def select_sets(sets: list, setups, name: str = "setups") -> list:
    """The sets matching any of `setups`: set names (``mug_z``), categories (``mug``) or patterns (``*_pile``)."""
    if setups is None:
        return list(sets)
    if isinstance(setups, str):
        setups = [t.strip() for t in setups.split(",") if t.strip()]
    tokens = [str(t).lower() for t in setups]
    if not tokens:
        raise ValueError(f"{_param(name)} must name at least one set; got none")
    known = sorted({s.name for s in sets} | {s.category for s in sets})
    unmatched = [t for t in tokens if not any(fnmatch.fnmatchcase(k, t) for k in known)]
    if unmatched:
        raise ValueError(f"{_param(name)} must name sets of this suite ({', '.join(known)}) or patterns "
                         f"of them; {', '.join(map(repr, unmatched))} matches none")
    return [s for s in sets if any(fnmatch.fnmatchcase(s.name, t) or fnmatch.fnmatchcase(s.category, t)
                                   for t in tokens)]


def _check_dir(value, name: str) -> pathlib.Path:
    if not isinstance(value, (str, os.PathLike)):
        raise TypeError(f"The parameter `{name}` must be a folder path, 'auto' or None; got {type(value).__name__}")
    p = pathlib.Path(os.fspath(value))
    if not p.is_dir():
        raise FileNotFoundError(f"The parameter `{name}` must be an existing folder; {str(p)!r} does not exist")
    return p


def _resolve_priors(priors) -> dict:
    """{category: name or path} from the defaults and the `priors` overrides."""
    out = dict(PRIOR_FOR)
    if priors is None:
        return out
    if not isinstance(priors, dict):
        raise TypeError(f"The parameter `priors` must be a mapping from categories to prior names or weight "
                        f"files; got {type(priors).__name__}")
    for cat, spec in priors.items():
        if cat not in PRIOR_FOR:
            raise ValueError(f"The parameter `priors` must map scene categories ({', '.join(PRIOR_FOR)}); got "
                             f"{cat!r}")
        if not isinstance(spec, (str, os.PathLike)):
            raise TypeError(f"The parameter `priors` must map {cat!r} to a prior name or a weight file; got "
                            f"{type(spec).__name__}")
        spec = os.fspath(spec)
        if (spec.endswith(".npz") or os.sep in spec) and not os.path.isfile(spec):
            raise FileNotFoundError(f"The parameter `priors` names the weight file {spec!r} for {cat!r}, which "
                                    f"does not exist")
        out[cat] = spec
        if cat == "kitchen":  # the kitchen prior also serves the kitchen categories
            for sub in ("bowl", "bottle", "can"):
                if sub not in priors:
                    out[sub] = spec
    return out


def _prior_state(spec: str) -> tuple:
    """(path or None, sha256 or None, note): where the prior `spec` lives, and why not if it does not."""
    from ._resources import shipped_weights_dir
    from .nn.weights import read_header

    path = pathlib.Path(spec)
    if not (spec.endswith(".npz") or os.sep in spec):
        path = shipped_weights_dir() / f"{spec}.npz"
        if spec not in _shipped_priors():
            return None, None, f"no prior: weights/{spec}.npz is not shipped"
    try:
        return path, str(read_header(path).get("sha256")), ""
    except Exception as exc:  # noqa: BLE001  (a broken weight file is this row's note, not a crash)
        return None, None, f"no prior: {path} is unreadable ({' '.join(str(exc).split())})"


def _shipped_priors() -> list:
    from .prior import shipped_priors

    return shipped_priors()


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
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except (OSError, AttributeError):
        load = None
    from . import __version__

    return {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "cpu": model or platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "usable_cores": usable, "memory_gib": None if mem is None else round(mem, 1),
            "load_average": load, "platform": platform.platform(), "python": platform.python_version(),
            "numpy": np.__version__, "efem_np": __version__, "threads": os.environ.get("EFEM_NP_THREADS")}


# -- files and records -------------------------------------------------------------------------------

def _read_json(path: pathlib.Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _write_json(path: pathlib.Path, data) -> None:
    from .io import atomic_write

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "w") as f:
        json.dump(_json_safe(data), f, indent=1, sort_keys=True)


def _json_safe(value):
    """NaN and inf become null, NumPy scalars plain numbers, paths strings: strict JSON."""
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, pathlib.PurePath):
        return str(value)
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def _normal(data):
    """`data` as it reads back from JSON (for comparing a stored key with a new one)."""
    return json.loads(json.dumps(_json_safe(data), sort_keys=True))


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split()) or type(exc).__name__}"


class _MeshPools:
    """Real-mesh object pools, read once per category and only when a scene needs making."""

    def __init__(self, root):
        self.root, self.pools = root, {}

    def get(self, category: str):
        if category not in self.pools:
            from .scenes.generate import load_objects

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
    old = _read_json(record_path)
    if old and old.get("status") == "ok" and old.get("spec") == _normal(spec) and path.is_file():
        return {**old, "skipped": True}
    from .io import write_scene
    from .scenes.generate import make_scene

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
        record = {"status": "failed", "spec": spec, "error": _error_text(exc), "seconds": time.perf_counter() - t0}
    _write_json(record_path, record)
    return {**_normal(record), "skipped": False}


def _dev_record(path: pathlib.Path) -> dict:
    from .io import read_scene

    try:
        scene = read_scene(path)
        return {"status": "ok", "n_points": int(len(scene["points"])),
                "n_objects": int(len(np.unique(scene["instance"][scene["instance"] >= 0]))),
                "sha1": file_digest(path, "sha1"), "skipped": True}
    except Exception as exc:  # noqa: BLE001
        return {"status": "failed", "error": _error_text(exc), "skipped": True}


def _settings_digest(preset, prior_spec, category) -> str:
    """sha1 of the solver settings EFEM runs a set with: a shipped preset edited since a record was
    made changes it, so that record's scenes are solved again."""
    from .solver.config import load_preset, preset_names

    shipped = set(preset_names())
    default = next((c for c in (prior_spec, category) if c in shipped), "mug")
    settings = load_preset(preset, default=default).to_dict()
    return hashlib.sha1(json.dumps(_normal(settings), sort_keys=True).encode()).hexdigest()


def _run_job(job: dict, key: dict, record_path: pathlib.Path, timeout) -> dict:
    """Run one (scene, method) job in a fresh process, unless its record matches `key`; returns the record."""
    old = _read_json(record_path)
    if (old and old.get("status") == "ok" and old.get("key") == _normal(key)
            and pathlib.Path(job["result"]).is_file()):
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
        # the package's parent folder first on the path, so a source checkout runs without an install
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(_REPO)] + [p for p in [os.environ.get("PYTHONPATH")]
                                                                         if p]))
        proc = subprocess.run([sys.executable, "-m", "efem_np._bench_worker", json.dumps(_json_safe(job))],
                              capture_output=True, text=True, timeout=timeout, env=env)
        report = _read_json(report_path)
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
    _write_json(record_path, record)
    return {**_normal(record), "skipped": False}


# -- the suite ---------------------------------------------------------------------------------------

def _empty_prediction(n: int) -> dict:
    return {"masks": np.zeros((0, n), bool), "scores": np.zeros(0, np.float32), "categories": np.zeros(0, str)}


def _evaluate_set(bset: BenchSet, scene_paths: list, scene_recs: list, method_recs: list) -> dict:
    """`efem_np.evaluation.evaluate` of one method on one set, precision-recall points included (the
    set's row takes its AP numbers, its pictures the curves); failed method runs count as scenes
    with no detections, and a result file that cannot be read marks its record failed.
    """
    from .evaluation import evaluate
    from .io import read_result, read_scene

    scenes, preds = [], []
    for path, srec, mrec in zip(scene_paths, scene_recs, method_recs):
        if srec.get("status") != "ok":
            continue
        scene = read_scene(path)
        scenes.append(scene)
        if mrec.get("status") == "ok":
            try:
                r = read_result(mrec["result"])
                preds.append({"masks": r["masks"], "scores": r["scores"], "categories": r["categories"]})
                continue
            except (ValueError, FileNotFoundError) as exc:
                mrec.update(status="failed", error=_error_text(exc))
        preds.append(_empty_prediction(len(scene["points"])))
    if not scenes:
        return {"ap": math.nan, "ap50": math.nan, "ap25": math.nan}
    return evaluate(scenes, preds, class_agnostic=bset.class_agnostic, curves=True)


def _set_pictures(out: pathlib.Path, bset: BenchSet, paths: list, method_recs: dict, evaluations: dict) -> list:
    """Write a set's pictures under ``OUT/pictures/<source>/``; return the paths written or kept.

    ``<set>.pr.png``: the precision-recall curves at IoU 0.5 of every method that ran, on the
    set's scenes; ``<set>.<scene>.efem.png``: EFEM's result on the set's first scene (points by
    instance, oriented boxes, confidences; result files hold no meshes). A picture newer than
    every result it shows is kept, so a resumed run redraws only what changed.
    """
    from . import viz

    folder = out / "pictures" / bset.source
    ran = {m: recs for m, recs in method_recs.items()
           if any(r.get("status") == "ok" for r in recs)}
    if not ran:
        return []
    folder.mkdir(parents=True, exist_ok=True)
    written = []

    def stale(picture, recs):
        results = [pathlib.Path(r["result"]) for r in recs if r.get("status") == "ok"]
        return not picture.is_file() or any(r.stat().st_mtime > picture.stat().st_mtime for r in results)

    pr = folder / f"{bset.name}.pr.png"
    if stale(pr, [r for recs in ran.values() for r in recs]):
        viz.plot_pr_curves({_LABELS[m]: evaluations[m] for m in ran}, iou=0.5, path=pr,
                           title=f"{bset.source}/{bset.name}, IoU 0.5")
    written.append(pr)
    first = [(p, r) for p, r in zip(paths, method_recs.get("efem", [])) if r.get("status") == "ok"]
    if first:
        path, rec = first[0]
        picture = folder / f"{bset.name}.{path.stem}.efem.png"
        if stale(picture, [rec]):
            viz.plot_segmentation(rec["result"], str(path), views=("oblique",), path=picture,
                                  title=f"{bset.source}/{bset.name}/{path.stem}: EFEM")
        written.append(picture)
    return written


def _row(bset: BenchSet, method: str, label: str, scene_recs, method_recs, prior_note: str, evaluation) -> dict:
    """The set's table row of one method; `evaluation` is `_evaluate_set`'s (None with a prior note)."""
    ok_scenes = [r for r in scene_recs if r.get("status") == "ok"]
    row = {"source": bset.source, "set": bset.name, "category": bset.category, "setup": bset.setup,
           "method": method, "label": label, "scenes": len(ok_scenes),
           "scenes_failed_to_generate": len(scene_recs) - len(ok_scenes),
           "class_agnostic": bset.class_agnostic, "ap": None, "ap50": None, "ap25": None,
           "median_seconds": None, "peak_rss_mib": None, "failed": 0, "errors": [], "notes": []}
    objs = [r["n_objects"] for r in ok_scenes]
    pts = [r["n_points"] for r in ok_scenes]
    if objs:
        row["objects_per_scene"] = [min(objs), max(objs)]
        row["median_points"] = int(np.median(pts))
    if row["scenes_failed_to_generate"]:
        errs = sorted({r.get("error", "?") for r in scene_recs if r.get("status") != "ok"})
        row["notes"].append(f"{row['scenes_failed_to_generate']} of {len(scene_recs)} scenes could not be made "
                            f"({errs[0]})")
    if prior_note:
        row["status"] = "no prior"
        row["notes"].insert(0, prior_note)
        return row
    ran = [m for s, m in zip(scene_recs, method_recs) if s.get("status") == "ok"]
    row.update({k: evaluation[k] for k in ("ap", "ap50", "ap25")})
    good = [m for m in ran if m.get("status") == "ok"]
    row["failed"] = len(ran) - len(good)
    row["errors"] = sorted({m.get("error", "?") for m in ran if m.get("status") != "ok"})
    if good:
        row["median_seconds"] = float(np.median([m["seconds"] for m in good]))
        peaks = [m["peak_rss_mib"] for m in good if m.get("peak_rss_mib") is not None]
        row["peak_rss_mib"] = max(peaks) if peaks else None
        row["median_cpu_seconds"] = float(np.median([m.get("cpu_seconds", math.nan) for m in good]))
    if not ok_scenes:
        row["status"] = "no scenes"
    elif not good:
        row["status"] = "failed"
    else:
        row["status"] = "ok" if not row["failed"] else "partial"
    if row["failed"]:
        row["notes"].append(f"{row['failed']} of {len(ran)} failed, counted as no detections ({row['errors'][0]})")
    if bset.class_agnostic:
        row["notes"].append("class-agnostic")
    return row


def _plan(out: pathlib.Path, sets, n: int, seed: int, quick: bool, meshes) -> list:
    """[(set, [(scene path, spec or None)])]: where each set's scenes are (or will be made)."""
    plan = []
    settings = dict(QUICK_SCENE) if quick else {}
    for bset in sets:
        if bset.source == "dev":
            plan.append((bset, [(f, None) for f in bset.files]))
            continue
        items = []
        for i in range(n):
            spec = {"category": bset.category, "setup": bset.setup, "seed": SCENE_SEED + 1000 * seed + i,
                    # the resolved folder: the same scenes whatever the working folder or spelling
                    "objects": "generated" if bset.source == "generated" else str(pathlib.Path(meshes).resolve()),
                    "settings": {**settings, **bset.scene_settings}}
            items.append((out / "scenes" / bset.source / bset.name / f"scene_{i:03d}.npz", spec))
        plan.append((bset, items))
    return plan


def _run_suite(out, *, quick: bool = False, scenes_per_setup=None, setups=None, methods=METHODS,
               meshes="auto", dev_scenes="auto", seed: int = 0, priors=None, efem_settings=None, timeout=None,
               progress: bool = False, readme=None, pictures: bool = True) -> dict:
    """`run_suite`, returning the whole report (what bench.json holds)."""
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
        from ._validate import check_scalar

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
    if isinstance(meshes, str) and meshes == "auto":
        meshes = None if quick else default_meshes_dir()
        if meshes is None and not quick:
            notes.append(f"real-mesh scenes skipped: no mesh root (pass --meshes DIR, or set {DATA_ENV} to a folder "
                         f"holding meshes/)")
    elif meshes is not None:
        meshes = _check_dir(meshes, "meshes")
    if isinstance(dev_scenes, str) and dev_scenes == "auto":
        dev_scenes = None if quick else default_dev_scenes_dir()
        if dev_scenes is None and not quick:
            notes.append(f"development scenes skipped: none given (pass --dev-scenes DIR, or set {DATA_ENV} to a "
                         f"folder holding scenes/)")
    elif dev_scenes is not None:
        dev_scenes = _check_dir(dev_scenes, "dev_scenes")
    prior_specs = _resolve_priors(priors)
    preset = dict(QUICK_EFEM) if quick else {}
    preset.update(efem_settings or {})
    if preset and "efem" in methods:
        from .solver.config import load_preset

        load_preset("mug", preset)  # unknown or bad settings fail here, before any work
    preset = preset or None

    # quick with --setups: those sets of the full suite, at the quick suite's scale
    sets = select_sets(suite_sets(quick=quick and setups is None, meshes=meshes, dev_scenes=dev_scenes), setups)
    plan = _plan(out, sets, n, seed, quick, meshes)
    pools = _MeshPools(meshes) if meshes is not None else None
    by_spec, prior_info = {}, {}  # prior_info: category -> (spec, path, sha256, note)
    for bset in sets:
        spec = prior_specs.get(bset.category)
        if spec is None:
            prior_info[bset.category] = (None, None, None, f"no prior for category {bset.category!r}")
            continue
        if spec not in by_spec:
            by_spec[spec] = (spec, *_prior_state(spec))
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
                label = _LABELS[method] + (f" ({spec_name})" if method == "efem" and spec_name else "")
                settings = _settings_digest(preset, spec_name, bset.category) if method == "efem" else None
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
                        key = {"version": _RECORD_VERSION, "prior": spec_name, "prior_sha256": sha,
                               "preset": preset, "settings": settings,
                               "seed": seed, "scene_sha1": srec["sha1"]}
                    else:
                        from .evaluation import DBSCANConfig

                        cat = "object" if "+" in bset.category or bset.category == "kitchen" else bset.category
                        job.update(category=cat, setup=bset.setup)
                        key = {"version": _RECORD_VERSION, "category": cat, "scene_sha1": srec["sha1"],
                               "config": asdict(DBSCANConfig.for_category(cat, bset.setup))}
                    rec = _run_job(job, key, out / rel / f"{path.stem}.json", timeout)
                    rec["result"] = str(result)
                    counts["runs_reused" if rec.get("skipped") else "runs"] += 1
                    counts["failed"] += rec.get("status") != "ok"
                    mrecs.append(rec)
                    bar.update(1)
                evaluation = None if note else _evaluate_set(bset, paths, scene_recs, mrecs)
                rows.append(_row(bset, method, label, scene_recs, mrecs, note, evaluation))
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
                    picture_paths += _set_pictures(out, bset, paths, set_recs, set_evals)
                except Exception as exc:  # a picture is never worth the table
                    notes.append(f"pictures of {bset.source}/{bset.name} failed: {_error_text(exc)}")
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
              "means": _means(rows), "scenes": scene_log}
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / "bench.json", report)
    from .io import atomic_write

    with atomic_write(out / "bench.md", "w") as f:
        f.write(format_markdown(_normal(report)))
    if readme is not None:
        update_readme(readme, format_markdown(_normal(report), title=False))
    return _normal(report)


def run_suite(out, *, quick: bool = False, scenes_per_setup=None, setups=None, methods=METHODS, meshes="auto",
              dev_scenes="auto", seed: int = 0, priors=None, efem_settings=None, timeout=None,
              progress: bool = False, readme=None, pictures: bool = True) -> list:
    """Run the benchmark suite into `out`, resuming what is already there, and write its table.

    Parameters
    ----------
    out : str or path-like
        Output folder (created if missing): scenes, result files, per-scene records, ``bench.md``
        (the markdown table) and ``bench.json`` (every number). See the module docstring.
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
        first scene, under ``OUT/pictures/<source>/`` (see `_set_pictures`; ``bench.json`` lists
        them). A failed picture is a note, never a failed run.

    Returns
    -------
    list of dict
        One row per (set, method): ``source``, ``set``, ``category``, ``setup``, ``method``,
        ``label``, ``status`` ('ok', 'partial', 'failed', 'no prior', 'no scenes'), ``scenes``,
        ``ap``, ``ap50``, ``ap25`` (None without numbers), ``median_seconds``,
        ``peak_rss_mib``, ``failed``, ``errors``, ``notes``, ``class_agnostic``,
        ``objects_per_scene``, ``median_points``. ``bench.json`` holds these rows, the means,
        the machine, the settings and one record per scene and method.

    Raises
    ------
    ValueError, TypeError, FileNotFoundError
        For bad arguments, naming the argument, before any work is done.
    """
    return _run_suite(out, quick=quick, scenes_per_setup=scenes_per_setup, setups=setups, methods=methods,
                      meshes=meshes, dev_scenes=dev_scenes, seed=seed, priors=priors, efem_settings=efem_settings,
                      timeout=timeout, progress=progress, readme=readme, pictures=pictures)["rows"]


def _means(rows: list) -> list:
    """Per source and method: the mean AP / AP50 / AP25 over the sets that have numbers."""
    out = []
    for source in SOURCES:
        for method in METHODS:
            sel = [r for r in rows if r["source"] == source and r["method"] == method]
            have = [r for r in sel if r["ap"] is not None and not (isinstance(r["ap"], float) and math.isnan(r["ap"]))]
            if not sel:
                continue
            out.append({"source": source, "method": method, "sets": len(have), "of": len(sel),
                        **{k: (float(np.mean([r[k] for r in have])) if have else None)
                           for k in ("ap", "ap50", "ap25")}})
    return out


# -- the table ---------------------------------------------------------------------------------------

def _num(v, fmt="{:.3f}") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)


def _secs(v) -> str:
    if v is None:
        return "-"
    return f"{v:.1f}" if v >= 10 else f"{v:.2f}"


def _header(report: dict) -> list:
    m, s = report["machine"], report["settings"]
    runs = [r for r in report.get("scenes", []) if r.get("status") == "ok"]
    # the records say when and under what load each result was measured (a rerun may reuse them all)
    dates = sorted(r["date"][:10] for r in runs if r.get("date")) or [m["date"][:10]]
    when = dates[0] if dates[0] == dates[-1] else f"{dates[0]} to {dates[-1]}"
    loads = [r["load_average"] for r in runs if r.get("load_average") is not None]
    if loads:
        load = (f"; 1-minute load average when the methods started: median {np.median(loads):.1f}, "
                f"max {max(loads):.1f}" + (" (other work was running)" if max(loads) >= 0.5 else ""))
    elif m.get("load_average"):  # records from before loads were kept: only the load of this run is known
        load = f"; 1-minute load average when this table was made: {m['load_average'][0]:.1f}"
    else:
        load = ""
    threads = m.get("threads") or "all cores"
    lines = [f"Measured {when} with efem_np {m['efem_np']} on {m['cpu']}, {m['cores']} cores "
             f"({m['usable_cores']} usable)"
             + (f", {m['memory_gib']:g} GiB memory" if m.get("memory_gib") else "")
             + f"; Python {m['python']}, NumPy {m['numpy']}; EFEM threads: {threads}{load}."]
    suite = "quick suite" if s["quick"] else "full suite"
    from .scenes.generate import HELD_OUT_SEED

    n = s["scenes_per_setup"]
    efem = ""
    if "efem" in s["methods"]:
        efem = (f"; EFEM settings on top of each prior's preset: {json.dumps(s['efem_preset_overrides'])}"
                if s.get("efem_preset_overrides") else "; EFEM with each prior's own preset")
    lines.append(f"{suite.capitalize()}, {n} scene{'s' if n != 1 else ''} per generated set (scene seeds "
                 f"{s['scene_seeds']}; generated shapes have seeds from {HELD_OUT_SEED:,}, the priors' training "
                 f"and validation shapes 0-499 and 1,000,000 +); methods: {', '.join(s['methods'])}{efem}"
                 + (f"; sets: {s['setups']}" if s.get("setups") else "") + ".")
    base = [r["import_rss_mib"] for r in report.get("scenes", []) if r.get("import_rss_mib") is not None]
    base = f", about {np.median(base):.0f} MiB of it before the method starts" if base else ""
    lines.append("AP is the mean over IoU 0.50:0.05:0.90 (ScanNet style), AP50 and AP25 at IoU 0.5 and 0.25. "
                 "Seconds: median wall time of the method on one loaded scene. Peak MiB: the largest peak resident "
                 "memory of the process that ran one scene (each scene runs in a fresh process; the figure "
                 f"includes Python and the libraries{base}).")
    return lines


PAPER_EFEM = {("mug", "z"): (78.4, 99.8), ("mug", "so3"): (79.3, 99.8), ("mug", "pile"): (68.2, 96.8),
              ("mug", "tree"): (68.8, 99.0), ("mug", "box"): (59.9, 77.0), ("mug", "shelf"): (48.7, 72.4),
              ("chair", "z"): (93.1, 99.2), ("chair", "so3"): (86.1, 97.4), ("chair", "pile"): (75.3, 88.0),
              ("chair", "room"): (24.6, 50.8),
              ("kitchen", "z"): (69.4, 83.4), ("kitchen", "so3"): (67.6, 83.1), ("kitchen", "pile"): (60.1, 78.9)}
"""The paper's EFEM AP / AP50 (%) on its synthetic test scenes (SynMugs, SynChairs, SynKit: its
compact results tables), per (category, setup); for the chair ``room``, its ScanNet chairs (real
scans, the nearest the paper has to a furnished room)."""


def _paper_table(report: dict) -> list:
    """Lines of the AP / AP50 comparison with the paper's figures, for the sets the paper has."""
    # by set name: a range-end set (mug_z_wide) has the category and setup of the paper's mug_z
    rows = {(r["source"], r["set"], r["method"]): r for r in report["rows"]}
    named = {f"{cat}_{setup}" for cat, setup in PAPER_EFEM}
    if not any(k[0] in ("meshes", "generated") and k[2] == "efem" and k[1] in named
               and rows[k]["ap"] is not None for k in rows):
        return []

    def cell(source, cat, setup, method):
        r = rows.get((source, f"{cat}_{setup}", method))
        if r is None or r["ap"] is None or r["status"] in ("failed", "no prior", "no scenes"):
            return "-"
        return f"{100 * r['ap']:.1f} / {100 * r['ap50']:.1f}"

    lines = ["### Against the paper", "",
             "AP / AP50 in %. The paper's EFEM figures are on its synthetic test scenes of ShapeNet objects "
             "(SynMugs, SynChairs, SynKit), and for chair_room its ScanNet chairs; efem_np's are on this suite's "
             "scenes of the same setup.", "",
             "| set | paper EFEM | EFEM, real meshes | EFEM, generated shapes | DBSCAN, real meshes |",
             "|---|---|---|---|---|"]
    for (cat, setup), (ap, ap50) in PAPER_EFEM.items():
        ours = [cell(src, cat, setup, m) for src, m in (("meshes", "efem"), ("generated", "efem"),
                                                         ("meshes", "dbscan"))]
        if all(c == "-" for c in ours):
            continue
        agnostic = any(r.get("class_agnostic") for k, r in rows.items() if k[1] == f"{cat}_{setup}")
        lines.append(f"| {cat}_{setup}{' (class-agnostic)' if agnostic else ''} | {ap:.1f} / {ap50:.1f} | "
                     + " | ".join(ours) + " |")
    return lines + [""]


def format_markdown(report: dict, *, title: bool = True) -> str:
    """The markdown tables of a report (``bench.json``): one section per source of scenes.

    Parameters
    ----------
    report : dict
        ``bench.json``'s content (`run_suite` writes it).
    title : bool
        Start with a ``# efem_np benchmark`` heading (``bench.md``); without it the text starts
        with the machine and settings, for a README section (the sources are ``###`` headings).
    """
    lines = (["# efem_np benchmark", ""] if title else []) + _header(report) + [""]
    for note in report.get("notes", []):
        lines += [f"Note: {note}.", ""]
    for source in SOURCES:
        rows = [r for r in report["rows"] if r["source"] == source]
        if not rows:
            continue
        title = _TITLES[source]
        where = report["settings"].get("meshes" if source == "meshes" else "dev_scenes" if source == "dev" else "")
        lines += [f"### {title}" + (f" ({where})" if where else ""), "",
                  "| set | scenes | objects | method | AP | AP50 | AP25 | s / scene | peak MiB | notes |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            objs = r.get("objects_per_scene")
            objs = "-" if not objs else (f"{objs[0]}" if objs[0] == objs[1] else f"{objs[0]}-{objs[1]}")
            if r["status"] in ("no prior", "no scenes"):
                cells = [r["status"]] * 3 + ["-", "-"]
            elif r["status"] == "failed":
                cells = ["failed"] * 3 + ["-", "-"]
            else:
                cells = [_num(r["ap"]), _num(r["ap50"]), _num(r["ap25"]), _secs(r["median_seconds"]),
                         _num(r["peak_rss_mib"], "{:.0f}")]
            note = "; ".join(r["notes"]).replace("|", "/")
            lines.append(f"| {r['set']} | {r['scenes']} | {objs} | {r['label']} | " + " | ".join(cells)
                         + f" | {note} |")
        for mean in report.get("means", []):
            if mean["source"] == source and mean["sets"]:
                of = "" if mean["sets"] == mean["of"] else f"over {mean['sets']} of {mean['of']} sets"
                lines.append(f"| mean | | | {_LABELS[mean['method']]} | {_num(mean['ap'])} | {_num(mean['ap50'])} | "
                             f"{_num(mean['ap25'])} | | | {of} |")
        lines.append("")
    return "\n".join(lines + _paper_table(report))


def update_readme(path, table: str) -> None:
    """Replace the text between the lines `README_BEGIN` and `README_END` of `path` with `table`.

    Parameters
    ----------
    path : str or path-like
        A markdown file holding both marker lines, begin before end.
    table : str
        The new text (``format_markdown(report, title=False)``).
    """
    from .io import atomic_write

    p = pathlib.Path(os.fspath(path))
    text = p.read_text(encoding="utf-8")
    i, j = text.find(README_BEGIN), text.find(README_END)
    if i < 0 or j < i:
        raise ValueError(f"The parameter `path` must be a file holding {README_BEGIN} and then {README_END}; "
                         f"{str(p)!r} does not")
    new = text[: i + len(README_BEGIN)] + "\n" + table.strip() + "\n" + text[j:]
    with atomic_write(p, "w") as f:
        f.write(new)
