"""What the benchmark runs: its sets of scenes, where their scenes come from, and the methods' priors.

**The sets.** Fifteen sets of scenes from `efem_np.scenes` (`SUITE`): mugs ``z``, ``so3``,
``pile``, ``tree``, ``box``, ``shelf``; chairs ``z``, ``so3``, ``pile``, ``room``; kitchen ``pile``
(bottles, bowls, cans and mugs); and at the ends of the categories' size ranges
(`RANGE_END_SUITE`), mugs 15-19 cm across with the handle (``mug_z_wide``, ``mug_pile_wide``)
and bowls 20-25 cm across (``bowl_pile_wide``), and at the sparse end of real scans, chair rooms
at 4 cm voxels (``chair_room_sparse``; DBSCAN's lengths follow the voxel). Each set is made twice:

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

**Quick suite** (``quick=True``, for tests): one generated mug ``z`` scene of 3 mugs seen at
320 x 240, and EFEM with the light settings `QUICK_EFEM`.
"""

from __future__ import annotations

import fnmatch
import os
import pathlib

from ..families import FAMILIES, family_covering

__all__ = ["SUITE", "RANGE_END_SUITE", "QUICK_SUITE", "QUICK_SCENE", "QUICK_EFEM", "METHODS", "LABELS",
           "PRIOR_FOR", "SCENE_SEED", "DEFAULT_SCENES_PER_SETUP", "SOURCES", "DATA_ENV", "BenchSet",
           "default_meshes_dir", "default_dev_scenes_dir", "check_methods", "suite_sets", "select_sets",
           "scene_plan", "resolve_priors", "prior_state"]

SUITE = (("mug", "z"), ("mug", "so3"), ("mug", "pile"), ("mug", "tree"), ("mug", "box"), ("mug", "shelf"),
         ("chair", "z"), ("chair", "so3"), ("chair", "pile"), ("chair", "room"), ("kitchen", "pile"))
"""(category, setup) of the full suite's sets."""

RANGE_END_SUITE = (("mug", "z", "wide", {"size": [0.15, 0.19]}), ("mug", "pile", "wide", {"size": [0.15, 0.19]}),
                   ("bowl", "pile", "wide", {"size": [0.20, 0.25]}), ("chair", "room", "sparse", {"voxel": 0.04}))
"""(category, setup, name suffix, scene settings) of the sets at the ends of a category's sizes and
densities: the widest mugs (the longest side, which holds the handle), the widest bowls, and rooms
as sparse as a real ScanNet scan (chairs of 500-1,000 points)."""

QUICK_SUITE = (("mug", "z"),)
QUICK_SCENE = {"n_objects": 3, "width": 320, "height": 240}
"""Scene settings of the quick suite (3 objects, quarter-size camera images)."""

QUICK_EFEM = {"init_count": [32], "phase1_steps": 4, "phase2_steps": 1, "schedule_end_step": 3,
              "mesh_resolution": 64}
"""EFEM settings of the quick suite (on top of the prior's preset): few proposals and steps, a coarse mesh."""

METHODS = ("efem", "dbscan")
LABELS = {"efem": "EFEM", "dbscan": "DBSCAN"}
"""How the tables and pictures name each method."""

PRIOR_FOR = {f: f for f in FAMILIES}
for _family in FAMILIES.values():
    for _category in _family.categories:
        PRIOR_FOR.setdefault(_category, _family.name)
del _family, _category
"""The shipped prior EFEM uses for a scene category: a family's own, else the family that covers it."""

SCENE_SEED = 2_000_000
"""Scene ``i`` of a set has seed ``SCENE_SEED + 1000 * seed + i``."""

DEFAULT_SCENES_PER_SETUP = 5
SOURCES = ("generated", "meshes", "dev")
"""Where a set's scenes come from, in table order."""

#: The environment variable naming the data root of the real-mesh and development sets.
DATA_ENV = "EFEM_NP_DATA"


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
        family = FAMILIES.get(self.category)
        return ((family is not None and len(family.categories) > 1)
                or PRIOR_FOR.get(self.category, self.category) != self.category)


# -- the data root -----------------------------------------------------------------------------------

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


# -- methods and sets --------------------------------------------------------------------------------

def _argument_name(name: str) -> str:
    """How an error names an argument: a command-line flag as is, a Python parameter in the usual words."""
    return name if name.startswith("--") else f"The parameter `{name}`"


def check_methods(methods, name: str = "methods") -> tuple:
    """`methods` as a tuple of known method names (a comma-separated string is accepted)."""
    if isinstance(methods, str):
        methods = [m.strip() for m in methods.split(",") if m.strip()]
    try:
        items = [str(m).lower() for m in methods]
    except TypeError:
        raise TypeError(f"{_argument_name(name)} must be a sequence of method names; got "
                        f"{type(methods).__name__}") from None
    bad = [m for m in items if m not in METHODS]
    if bad or not items:
        raise ValueError(f"{_argument_name(name)} must name one or more of {', '.join(METHODS)}; got "
                         f"{', '.join(map(repr, bad)) if bad else 'none'}")
    return tuple(dict.fromkeys(items))


def _dev_sets(root: pathlib.Path) -> list[BenchSet]:
    """One set per sub-folder of `root` holding scene files (or `root` itself if it holds them)."""
    from ..io import read_scene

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
        family = family_covering(cats)
        category = cats[0] if len(cats) == 1 else (family.name if family else "+".join(cats))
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
        raise ValueError(f"{_argument_name(name)} must name at least one set; got none")
    known = sorted({s.name for s in sets} | {s.category for s in sets})
    unmatched = [t for t in tokens if not any(fnmatch.fnmatchcase(k, t) for k in known)]
    if unmatched:
        raise ValueError(f"{_argument_name(name)} must name sets of this suite ({', '.join(known)}) or patterns "
                         f"of them; {', '.join(map(repr, unmatched))} matches none")
    return [s for s in sets if any(fnmatch.fnmatchcase(s.name, t) or fnmatch.fnmatchcase(s.category, t)
                                   for t in tokens)]


def scene_plan(out: pathlib.Path, sets, n: int, seed: int, quick: bool, meshes) -> list:
    """[(set, [(scene path, spec or None)])]: where each set's scenes are (or will be made).

    A spec is what `efem_np.scenes.make_scene` makes the scene from (None: a development scene,
    read as it is); a scene's record keeps it, so a changed spec makes the scene again.
    """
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


# -- the priors --------------------------------------------------------------------------------------

def resolve_priors(priors) -> dict:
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
        for sub in (c for c, f in PRIOR_FOR.items() if f == cat and c != cat):  # a family serves its categories
            if sub not in priors:
                out[sub] = spec
    return out


def prior_state(spec: str) -> tuple:
    """(path or None, sha256 or None, note): where the prior `spec` lives, and why not if it does not."""
    from .._errors import one_line
    from .._resources import shipped_weights_dir
    from ..nn.weights import read_header

    path = pathlib.Path(spec)
    if not (spec.endswith(".npz") or os.sep in spec):
        path = shipped_weights_dir() / f"{spec}.npz"
        if spec not in _shipped_priors():
            return None, None, f"no prior: weights/{spec}.npz is not shipped"
    try:
        return path, str(read_header(path).get("sha256")), ""
    except Exception as exc:  # noqa: BLE001  (a broken weight file is this row's note, not a crash)
        return None, None, f"no prior: {path} is unreadable ({one_line(exc)})"


def _shipped_priors() -> list:
    from ..prior import shipped_priors

    return shipped_priors()
