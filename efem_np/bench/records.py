"""The records that make a rerun resume: one JSON file beside every scene and every result.

A scene's record holds the spec it was made from (`efem_np.bench.suite.scene_plan`); a result's
record holds its key: the scene's content hash, the method's settings, for EFEM the prior's
sha256 and the seed, and `RECORD_VERSION`. A scene whose record matches the requested spec, and a
result whose record matches its key, are not made again; anything else (changed settings, a new
prior, an earlier failure, a missing file) is redone.

Records are compared as they read back from JSON (`as_stored`), so a key built in this run
equals the same key written by an earlier one.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
from dataclasses import asdict

from .._json import json_safe
from ..families import DEFAULT_FAMILY

__all__ = ["RECORD_VERSION", "read_json", "write_json", "as_stored", "reusable_scene", "reusable_result",
           "efem_key", "dbscan_key", "settings_digest"]

RECORD_VERSION = 2
"""Part of every result record's key: bumped when what a record measures changes, so old ones are redone."""


def read_json(path: pathlib.Path):
    """The content of the JSON file `path`, or None if it is missing or unreadable."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def write_json(path: pathlib.Path, data) -> None:
    """Write `data` as strict JSON into `path` (atomically; its folder is created)."""
    from ..io import atomic_write

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "w") as f:
        json.dump(json_safe(data), f, indent=1, sort_keys=True)


def as_stored(data):
    """`data` as it reads back from JSON (for comparing a stored key with a new one)."""
    return json.loads(json.dumps(json_safe(data), sort_keys=True))


def reusable_scene(record_path: pathlib.Path, spec: dict, scene_path: pathlib.Path) -> dict | None:
    """The record of a scene made from `spec` whose file is still there, else None."""
    old = read_json(record_path)
    if old and old.get("status") == "ok" and old.get("spec") == as_stored(spec) and scene_path.is_file():
        return old
    return None


def reusable_result(record_path: pathlib.Path, key: dict, result_path: pathlib.Path) -> dict | None:
    """The record of a finished run with this `key` whose result file is still there, else None."""
    old = read_json(record_path)
    if old and old.get("status") == "ok" and old.get("key") == as_stored(key) and result_path.is_file():
        return old
    return None


def efem_key(prior, prior_sha256, preset, settings: str, seed: int, scene_sha1: str) -> dict:
    """The key of an EFEM result: the prior (name and content), the settings (see `settings_digest`),
    the seed and the scene's content."""
    return {"version": RECORD_VERSION, "prior": prior, "prior_sha256": prior_sha256, "preset": preset,
            "settings": settings, "seed": seed, "scene_sha1": scene_sha1}


def dbscan_key(category: str, setup: str, scene_sha1: str, voxel: float | None = None) -> dict:
    """The key of a DBSCAN result: the label and the configuration it clusters with (`voxel`: the
    set's own voxel size, where not the setup's), and the scene's content."""
    from ..evaluation import DBSCANConfig

    return {"version": RECORD_VERSION, "category": category, "scene_sha1": scene_sha1,
            "config": asdict(DBSCANConfig.for_category(category, setup, voxel=voxel))}


def settings_digest(preset, prior_spec, category) -> str:
    """sha1 of the solver settings EFEM runs a set with: a shipped preset edited since a record was
    made changes it, so that record's scenes are solved again."""
    from ..solver.config import load_preset, preset_names

    shipped = set(preset_names())
    default = next((c for c in (prior_spec, category) if c in shipped), DEFAULT_FAMILY)
    settings = load_preset(preset, default=default).to_dict()
    return hashlib.sha1(json.dumps(as_stored(settings), sort_keys=True).encode()).hexdigest()
