"""Whole scenes: objects → layout → virtual cameras → a scene dict in the scene-file contract.

Objects come from the procedural generators of `efem_np.shapes`, with shape seeds from
`HELD_OUT_SEED` up (the priors train on seeds below 1,000,000 and validate from 1,000,000, so a
benchmark scene never holds a training or validation shape), or from a folder of real meshes
(metres, Z up, standing on z = 0).
"""

from __future__ import annotations

import os
import pathlib
import time
import zlib

import numpy as np
import trimesh

from .._validate import check_scalar
from ..families import CATEGORIES as _OBJECT_CATEGORIES
from ._names import CATEGORIES, CHAIR_SETUPS, KITCHEN, SETUPS
from .layout import handle_hook, layout_scene
from .render import camera_rig, render_scene, room_rig, scan_holes

__all__ = ["CATEGORIES", "HELD_OUT_SEED", "make_scene", "make_scenes", "load_objects", "scene_defaults"]

HELD_OUT_SEED = 3_000_000
"""First shape seed used for benchmark objects."""


# Longest side (m) that a procedural shape is brought into after its random scale: household sizes.
# Real meshes are metric already and only get the random scale.
_SIZE = {name: c.scene_size for name, c in _OBJECT_CATEGORIES.items()}
_SCALE_JITTER = (0.85, 1.15)
_N_OBJECTS = {"z": (4, 8), "so3": (4, 8), "pile": (5, 8), "tree": (3, 6), "box": (4, 8), "shelf": (4, 8)}
_N_CHAIRS = (3, 5)


def scene_defaults(category: str, setup: str | None = None) -> dict:
    """Rendering defaults: the dev scenes' noise and voxel sizes (1.5 mm / 3 mm; chairs 5 mm / 1.5 cm).

    A chair ``room`` is a ScanNet-like scan instead: 2.5 cm voxels and 6 mm depth noise, and holes
    (`efem_np.scenes.render.scan_holes`). A real ScanNet room of 86k points held chairs of about 620
    points, which is 2.5-3 cm between points on a chair; the walls are kept up to 2.2 m.
    """
    if category == "chair" and setup == "room":
        return {"noise": 0.006, "voxel": 0.025, "rig_scale": 1.0, "margin": 0.02, "support": "floor", "holes": True}
    if category == "chair":
        return {"noise": 0.005, "voxel": 0.015, "rig_scale": 3.3, "margin": 0.4, "support": "floor"}
    return {"noise": 0.0015, "voxel": 0.003, "rig_scale": 1.0, "margin": 0.08, "support": "table"}


def _check_category_setup(category, setup):
    if not isinstance(category, str) or category not in CATEGORIES:
        raise ValueError(f"The parameter `category` must be one of {', '.join(map(repr, CATEGORIES))}; "
                         f"got {category!r}")
    valid = CHAIR_SETUPS if category == "chair" else SETUPS
    if not isinstance(setup, str) or setup.lower() not in valid:
        raise ValueError(f"The parameter `setup` must be one of {', '.join(map(repr, valid))} for {category}; "
                         f"got {setup!r}")
    setup = setup.lower()
    if setup == "tree" and category != "mug":
        raise ValueError(f"The parameter `setup` 'tree' hangs mugs by their handles; it needs category 'mug', "
                         f"got {category!r}")
    return category, setup


def _check_size(size) -> tuple:
    try:
        lo, hi = (float(v) for v in size)
        ok = not isinstance(size, (str, bytes)) and 0 < lo <= hi < 10 and np.isfinite(hi)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"The parameter `size` must be (low, high) in metres with 0 < low <= high < 10; got {size!r}")
    return lo, hi


def _recentre(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Copy in the object frame: xy bounding-box centre at the origin, lowest point on z = 0."""
    v = np.asarray(mesh.vertices, np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    return trimesh.Trimesh(v - [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]],
                           np.asarray(mesh.faces, np.int64), process=False)


def load_objects(meshes, category: str) -> list:
    """Objects for `category` from a mesh folder or a list of meshes, each in the object frame.

    Parameters
    ----------
    meshes : str, path-like, or list
        A folder searched recursively (`efem_np.geometry.find_meshes`): the category's own folder
        (``meshes/mug``), or a root with one folder per category (``meshes``), from which the
        category's folder (for ``kitchen``: those of bottles, bowls, cans and mugs) is taken. A list
        holds `trimesh.Trimesh` or ``(name, mesh)`` pairs, all of `category`. Meshes must be in
        metres with Z up.
    category : str

    Returns
    -------
    list of (name, category, trimesh.Trimesh)
    """
    from ..geometry.mesh import MeshReadError, find_meshes, read_mesh

    if isinstance(meshes, (str, os.PathLike)):
        root = pathlib.Path(meshes)
        found = find_meshes(root)
        wanted = KITCHEN if category == "kitchen" else (category,)
        sub = [(n, p) for n, p in found if n.split("/")[0] in wanted]
        out = []
        for name, path in (sub or found):
            cat = name.split("/")[0] if sub else category
            if category == "kitchen" and cat not in KITCHEN:
                continue
            try:
                out.append((f"{cat}/{name.split('/')[-1]}" if category == "kitchen" else name.split("/")[-1],
                            cat, _recentre(read_mesh(path))))
            except MeshReadError:
                continue  # unreadable files are skipped, as in the shape caches
        if not out:
            raise ValueError(f"The parameter `meshes` must hold {category} meshes; {str(root)!r} has none "
                             f"(looked for {', '.join(wanted)} folders or mesh files)")
        return out
    if isinstance(meshes, (list, tuple)):
        if category == "kitchen":
            raise ValueError("The parameter `meshes` must be a folder for category 'kitchen' (one sub-folder "
                             "per category); got a list")
        out = []
        for i, item in enumerate(meshes):
            name, mesh = item if isinstance(item, tuple) else (f"mesh_{i}", item)
            if not isinstance(mesh, trimesh.Trimesh):
                raise TypeError(f"The parameter `meshes` must hold trimesh.Trimesh or (name, mesh) pairs; item {i} "
                                f"is {type(mesh).__name__}")
            out.append((str(name), category, _recentre(mesh)))
        if not out:
            raise ValueError("The parameter `meshes` must not be empty")
        return out
    raise TypeError(f"The parameter `meshes` must be None, a folder or a list of meshes; got {type(meshes).__name__}")


_TREE_REDRAWS = 20


def _procedural(category: str, rng) -> tuple:
    from ..shapes import generate

    shape_seed = HELD_OUT_SEED + int(rng.integers(0, 1_000_000))
    return f"{category}/seed_{shape_seed}", category, generate(category, shape_seed)


def _scale(mesh, category, procedural, rng, size=None) -> float:
    if size is not None:   # one draw, as the jitter's: the rest of the scene's random stream is unchanged
        return float(rng.uniform(*size)) / float(mesh.extents.max())
    s = float(rng.uniform(*_SCALE_JITTER))
    if procedural:
        longest = float(mesh.extents.max())
        lo, hi = _SIZE[category]
        s = float(np.clip(longest * s, lo, hi)) / longest
    return s


def make_scene(category: str, setup: str, seed: int, meshes=None, *, n_objects=None, width: int = 640,
               height: int = 480, fov_deg: float = 70.0, noise=None, voxel=None, normals: bool = True,
               size=None) -> dict:
    """Generate one scene with ground truth.

    Parameters
    ----------
    category : str
        One of `CATEGORIES`.
    setup : str
        ``z``, ``so3``, ``pile``, ``tree`` (mugs), ``box`` or ``shelf``; chairs ``z``, ``so3``,
        ``pile``, ``room`` (see `efem_np.scenes.layout`).
    seed : int
        The scene is a function of (category, setup, seed, the objects, the settings).
    meshes : None, folder or list, optional
        None for procedural objects with held-out seeds; else see `load_objects` (the result of
        `load_objects` is accepted as well, to read a folder once for many scenes).
    n_objects : int, optional
        Default: random, 4-8 (piles 5-8, trees 3-6, chairs 3-5).
    width, height, fov_deg
        Camera images (640 x 480, 70 degrees horizontal).
    noise, voxel : float, optional
        Depth noise and voxel size, metres (see `scene_defaults`).
    normals : bool
        Estimate camera-facing normals.
    size : (low, high), optional
        Metres: every object is scaled so that its longest side (a mug's includes the handle) is
        drawn uniformly from this range, for scenes at the ends of a category's range (``(0.15,
        0.19)``: the widest mugs). Default: generated shapes within household sizes, real meshes
        at their own size, each times a random 0.85-1.15.

    Returns
    -------
    dict
        The scene-file fields: ``points``, ``normals``, ``instance``, ``semantic``, ``category``
        (``categories`` for kitchen), ``setup``, ``seed``, ``object_names``, ``object_poses``,
        ``object_scales``, plus ``cameras`` (V, 3), ``box_poses`` and ``box_extents``. Objects no
        camera sees are left out; instance indices are 0..K-1 over the visible objects.
    """
    category, setup = _check_category_setup(category, setup)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"The parameter `seed` must be a non-negative int; got {seed!r}")
    defaults = scene_defaults(category, setup)
    noise = defaults["noise"] if noise is None else check_scalar(noise, "noise", low=0)
    voxel = defaults["voxel"] if voxel is None else check_scalar(voxel, "voxel", low=0, low_inclusive=False)
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 8:
            raise ValueError(f"The parameter `{name}` must be an int >= 8; got {v!r}")
    if size is not None:
        size = _check_size(size)
    # one stream per (category, setup, seed): scene 3 of mug/pile shares nothing with scene 3 of mug/z
    rng = np.random.default_rng([int(seed), zlib.crc32(f"{category}/{setup}".encode())])
    lo_n, hi_n = _N_CHAIRS if category == "chair" else _N_OBJECTS[setup]
    if n_objects is None:
        n = int(rng.integers(lo_n, hi_n + 1))
    else:
        if isinstance(n_objects, bool) or not isinstance(n_objects, (int, np.integer)) or not 1 <= n_objects <= 30:
            raise ValueError(f"The parameter `n_objects` must be an int from 1 to 30; got {n_objects!r}")
        n = int(n_objects)

    pool = None
    if meshes is not None:
        is_loaded = (isinstance(meshes, list) and meshes and isinstance(meshes[0], tuple) and len(meshes[0]) == 3)
        pool = meshes if is_loaded else load_objects(meshes, category)
    hangs = (lambda mesh: handle_hook(mesh)[2]) if setup == "tree" else (lambda mesh: True)
    if pool is not None and setup == "tree":
        # a tree hangs mugs by their handles: cups without one cannot go on it
        pool = [item for item in pool if hangs(item[2])]
        if not pool:
            raise ValueError("The tree setup hangs mugs by their handle; none of the meshes has a handle that "
                             "sticks out of its body")
    chosen = []
    for _ in range(n):
        if pool is None:
            cat = KITCHEN[int(rng.integers(len(KITCHEN)))] if category == "kitchen" else category
            name, cat, mesh = _procedural(cat, rng)
            # the generator makes some mugs without a handle: on a tree, draw another (the draws
            # of every scene that never met one are unchanged)
            for _ in range(_TREE_REDRAWS):
                if hangs(mesh):
                    break
                name, cat, mesh = _procedural(cat, rng)
            chosen.append((name, cat, mesh, True))
        else:
            name, cat, mesh = pool[int(rng.integers(len(pool)))]
            chosen.append((name, cat, mesh, False))
    names = [c[0] for c in chosen]
    cats = [c[1] for c in chosen]
    objects = [c[2] for c in chosen]
    scales = [_scale(m, c if c in _SIZE else "mug", proc, rng, size) for _, c, m, proc in chosen]

    lay = layout_scene(objects, scales, setup, rng, names=names, support=defaults["support"])
    world = [trimesh.Trimesh(pl.apply(m.vertices), m.faces, process=False) for m, pl in zip(objects, lay.placements)]
    bg = [m for _, m in lay.background]
    support_names = ("table", "floor")
    extent_meshes = world + [m for name, m in lay.background if name not in support_names]
    allv = np.concatenate([np.asarray(m.vertices) for m in extent_meshes])
    lo, hi = allv.min(axis=0), allv.max(axis=0)
    centre = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.0])
    scale = defaults["rig_scale"]
    if lay.cameras == "room":
        eyes, targets = room_rig(lay.room_half, rng)
    elif lay.cameras == "corners":
        half = float(np.abs(allv[:, :2] - centre[:2]).max())
        scale *= max(1.0, half / (0.3 * defaults["rig_scale"]))
        eyes, targets = camera_rig("corners", scale=scale, centre=centre, target_z=0.35 * hi[2] / scale,
                                   jitter=0.02, seed=rng)
    else:
        scale *= max(1.0, float(hi[0] - lo[0]) / 0.6)
        eyes, targets = camera_rig("front", scale=scale, centre=centre, target_z=0.5 * hi[2] / scale,
                                   jitter=0.01, seed=rng)
    m = defaults["margin"]
    if lay.room_half is not None:  # the room's inside, walls included
        crop = (np.array([-lay.room_half[0] - m, -lay.room_half[1] - m, -0.05]),
                np.array([lay.room_half[0] + m, lay.room_half[1] + m, 2.2]))
    else:
        crop = (np.array([lo[0] - m, lo[1] - m, -0.05]), np.array([hi[0] + m, hi[1] + m, hi[2] + m]))
    labels = list(range(len(world))) + [-1] * len(bg)
    out = render_scene(world + bg, labels, eyes, targets, width=width, height=height, fov_deg=fov_deg,
                       noise=noise, voxel=voxel, crop=crop, normals=normals, seed=rng)
    if defaults.get("holes"):
        keep = scan_holes(out["points"], rng)
        out = {k: v[keep] for k, v in out.items()}

    # keep the objects some camera sees, numbered 0..K-1 in placement order
    seen = np.unique(out["label"][out["label"] >= 0])
    remap = np.full(len(world) + 1, -1, np.int64)
    remap[seen] = np.arange(len(seen))
    instance = np.where(out["label"] >= 0, remap[np.maximum(out["label"], 0)], -1).astype(np.int32)
    cat_list = list(KITCHEN) if category == "kitchen" else [category]  # same indices in every scene
    sem_of_obj = np.array([cat_list.index(c) + 1 for c in cats], np.int32)
    semantic = np.where(instance >= 0, sem_of_obj[np.maximum(out["label"], 0)], 0).astype(np.int32)
    scene = {
        "points": out["points"], "instance": instance, "semantic": semantic,
        "setup": setup, "seed": int(seed),
        "object_names": np.array([names[i] for i in seen], dtype=str).reshape(-1),
        "object_poses": np.array([lay.placements[i].matrix() for i in seen]).reshape(-1, 4, 4),
        "object_scales": np.array([lay.placements[i].scale for i in seen], np.float64),
        "cameras": eyes.astype(np.float64),
        "box_poses": lay.box_poses, "box_extents": lay.box_extents,
    }
    if normals:
        scene["normals"] = out["normals"]
    if category == "kitchen":
        scene["categories"] = cat_list
        scene["object_categories"] = np.array([cats[i] for i in seen], dtype=str).reshape(-1)
    else:
        scene["category"] = category
    return scene


def make_scenes(category: str, setup: str, n: int, out, *, seed: int = 0, meshes=None, preview: bool = True,
                progress: bool = False, **kwargs) -> list:
    """Generate `n` scenes with seeds ``seed .. seed + n - 1`` into `out` (``scene_000.npz`` ...).

    Parameters
    ----------
    category, setup, meshes, **kwargs
        As in `make_scene` (a mesh folder is read once).
    n : int
    out : str or path-like
        Folder, created if missing. Existing scene files of the same name are replaced.
    seed : int
    preview : bool
        Also write ``scene_000.png`` ... coloured by instance (needs matplotlib).
    progress : bool
        Show a tqdm bar.

    Returns
    -------
    list of dict
        Per scene: ``path``, ``seed``, ``n_points``, ``n_objects``, ``seconds``.
    """
    from tqdm import tqdm

    from ..io import write_scene

    category, setup = _check_category_setup(category, setup)
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"The parameter `n` must be a positive int; got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"The parameter `seed` must be a non-negative int; got {seed!r}")
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pool = load_objects(meshes, category) if meshes is not None else None
    if preview:
        from .preview import save_preview
    done = []
    for i in tqdm(range(n), desc=f"{category}/{setup}", disable=not progress):
        t0 = time.perf_counter()
        scene = make_scene(category, setup, int(seed) + i, pool, **kwargs)
        path = out / f"scene_{i:03d}.npz"
        write_scene(path, scene)
        if preview:
            save_preview(scene, path.with_suffix(".png"))
        done.append({"path": str(path), "seed": int(seed) + i, "n_points": int(len(scene["points"])),
                     "n_objects": int(len(scene["object_scales"])), "seconds": time.perf_counter() - t0})
    return done
