"""ScanNet's own files: a scan and its ground truth in, the instance benchmark's submission layout out.

A ScanNet v2 scene as distributed is a folder ``scans/sceneXXXX_XX/`` holding

- ``sceneXXXX_XX_vh_clean_2.ply``: the cleaned, decimated mesh; its vertices (Z up, metres, with
  colours) are the points every label of the benchmark refers to;
- ``sceneXXXX_XX_vh_clean_2.0.010000.segs.json``: ``segIndices``, an over-segment id per vertex;
- ``sceneXXXX_XX.aggregation.json``: ``segGroups``, the annotated objects, each a list of
  over-segments (``segments``) with a free-text ``label`` ("office chair");

and the label table ``scannetv2-labels.combined.tsv`` (distributed at the top of the dataset) maps
each free-text label to its NYU40 class. The benchmark, and the EFEM authors' evaluation of chairs
(docs/method.md §4), count an object as a chair when its label's NYU40 id is 5.

`read_scannet_scene` turns such a folder into a scene of this package's contract (instance per
vertex, semantic 1..C for the requested categories), so `efem_np.evaluation` scores it like any
other scene. `write_submission` and `read_submission` handle the benchmark's prediction layout:
``<scene>.txt`` with one line ``pred_mask/<scene>_<k:03d>.txt <label id> <confidence>`` per
instance, and one mask file per instance with a 0 or 1 per vertex, one per line.

Label ids of the layout are NYU40 ids where the category has one (chair: 5). Mugs, bowls,
bottles and cans have none (NYU40 files them all under "otherprop"), so they get this package's
ids from 101 on (`LABEL_IDS`), outside NYU40's 1–40, and the layout reads back to the same names.
"""

from __future__ import annotations

import csv
import json
import os
import pathlib
import re

import numpy as np

__all__ = ["LABEL_IDS", "NYU40_IDS", "RAW_LABELS", "LABEL_TABLE_NAME", "is_scannet_scan", "scannet_files",
           "read_label_table", "read_scannet_scene", "read_scan", "write_scannet_scene", "write_submission",
           "read_submission"]

SCAN_SUFFIX = "_vh_clean_2.ply"
SEGS_SUFFIX = "_vh_clean_2.0.010000.segs.json"
AGGREGATION_SUFFIX = ".aggregation.json"
LABEL_TABLE_NAME = "scannetv2-labels.combined.tsv"

NYU40_IDS = {"chair": 5}
"""Each category's NYU40 ids: with the label table, an object is of the category when its label maps there."""

RAW_LABELS = {
    "chair": ("chair", "armchair"),  # and every label whose last word is "chair" ("office chair")
    "mug": ("mug", "cup", "coffee mug"),
    "bowl": ("bowl",),
    "bottle": ("bottle", "water bottle"),
    "can": ("can", "soda can"),
}
"""Free-text labels per category, used where no label table is at hand (an approximation of the table:
`read_scannet_scene` says so in its ``notes``) and for the categories NYU40 does not have."""

INSTANCE_NYU40_IDS = (3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39)
"""The NYU40 ids of the ScanNet instance benchmark's 18 classes (cabinet ... otherfurniture). A point
on none of them (wall, floor, ceiling, other props, unannotated) is void in ScanNet's evaluation."""

VOID_RAW_LABELS = ("wall", "floor", "ceiling")
"""Free-text labels taken as void where no label table is at hand (with it, `INSTANCE_NYU40_IDS` decides)."""

LABEL_IDS = {"chair": 5, "bottle": 101, "bowl": 102, "can": 103, "mug": 104}
"""Label id of each category in the submission layout: NYU40 (chair), else this package's own."""

_SCENE_ID = re.compile(r"^(scene\d{4}_\d{2})")


def is_scannet_scan(path) -> bool:
    """Whether `path` is a ScanNet scan (``*_vh_clean_2.ply``) or a folder holding exactly one."""
    p = pathlib.Path(os.fspath(path))
    if p.is_dir():
        return len(list(p.glob("*" + SCAN_SUFFIX))) == 1
    return p.name.endswith(SCAN_SUFFIX)


def scannet_files(path) -> dict:
    """The files of one ScanNet scene: ``scan``, ``segs``, ``aggregation`` and ``scene_id``.

    Parameters
    ----------
    path : str or path-like
        The scene folder, or its ``*_vh_clean_2.ply``.

    Only the scan has to exist; the caller checks the others when it needs the ground truth.
    """
    p = pathlib.Path(os.fspath(path))
    if p.is_dir():
        scans = sorted(p.glob("*" + SCAN_SUFFIX))
        if len(scans) != 1:
            raise FileNotFoundError(f"ScanNet folder {str(p)!r} must hold one *{SCAN_SUFFIX}; it holds {len(scans)}")
        p = scans[0]
    if not p.name.endswith(SCAN_SUFFIX):
        raise ValueError(f"ScanNet scan {str(p)!r} must be named <scene>{SCAN_SUFFIX}")
    if not p.is_file():
        raise FileNotFoundError(f"ScanNet scan {str(p)!r} does not exist")
    scene_id = p.name[: -len(SCAN_SUFFIX)]
    return {"scan": p, "segs": p.with_name(scene_id + SEGS_SUFFIX),
            "aggregation": p.with_name(scene_id + AGGREGATION_SUFFIX), "scene_id": scene_id}


def find_label_table(scan) -> pathlib.Path | None:
    """``scannetv2-labels.combined.tsv`` in the scan's folder or up to three folders above it."""
    folder = pathlib.Path(os.fspath(scan)).resolve().parent
    for candidate in [folder, *folder.parents][:4]:
        if (candidate / LABEL_TABLE_NAME).is_file():
            return candidate / LABEL_TABLE_NAME
    return None


def read_label_table(path) -> dict:
    """{free-text label (lower case): NYU40 id} from ScanNet's ``scannetv2-labels.combined.tsv``.

    The columns are found by their header names (``raw_category``, ``nyu40id``), not their order.
    """
    p = pathlib.Path(os.fspath(path))
    if not p.is_file():
        raise FileNotFoundError(f"ScanNet label table {str(p)!r} does not exist")
    with open(p, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f, delimiter="\t"))
    if not rows or "raw_category" not in rows[0] or "nyu40id" not in rows[0]:
        raise ValueError(f"ScanNet label table {str(p)!r} must be tab-separated with the columns raw_category "
                         f"and nyu40id in its header")
    raw, nyu = rows[0].index("raw_category"), rows[0].index("nyu40id")
    table = {}
    for line, row in enumerate(rows[1:], start=2):
        if len(row) <= max(raw, nyu) or not row[nyu].strip():
            continue
        try:
            table[row[raw].strip().lower()] = int(row[nyu])
        except ValueError:
            raise ValueError(f"ScanNet label table {str(p)!r}, line {line}: nyu40id {row[nyu]!r} is not an integer") from None
    return table


def _category_of(label: str, categories, table) -> int:
    """1-based index into `categories` of a free-text label, 0 when it is none of them."""
    label = label.strip().lower()
    for c, name in enumerate(categories, start=1):
        if table is not None and name in NYU40_IDS:
            if table.get(label) == NYU40_IDS[name]:
                return c
            continue
        words = label.split()
        if label in RAW_LABELS.get(name, (name,)) or (name == "chair" and words and words[-1] == "chair"):
            return c
    return 0


def _check_scene_id(scene_id: str) -> None:
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", scene_id):
        raise ValueError(f"The parameter `scene_id` must be a plain file name (letters, digits, _ . -); got {scene_id!r}")


def _read_json(path: pathlib.Path, what: str, key: str):
    """`key` of a JSON file whose existence the caller has checked."""
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, ValueError) as exc:
        raise ValueError(f"ScanNet {what} {str(path)!r} is not readable JSON: {exc}") from exc
    if not isinstance(data, dict) or key not in data:
        raise ValueError(f"ScanNet {what} {str(path)!r} has no `{key}`")
    return data[key]


def read_scannet_scene(path, categories=("chair",), label_table=None) -> dict:
    """A ScanNet scene and its ground truth as a scene of this package's contract.

    Parameters
    ----------
    path : str or path-like
        The scene folder (``scans/scene0000_00``) or its ``*_vh_clean_2.ply``; the segs and
        aggregation JSON files beside it.
    categories : sequence of str
        The categories to score (semantic 1..C); every other annotated object is an instance of
        semantic 0, which `efem_np.evaluation` does not count as an object to find.
    label_table : str, path-like, dict or None
        ScanNet's ``scannetv2-labels.combined.tsv`` (or `read_label_table`'s dict). None: the one
        in the scan's folder or up to three folders above, if any; else the free-text labels of
        `RAW_LABELS`, and ``notes`` says so.

    Returns
    -------
    dict
        ``points`` (N, 3) float32, ``normals`` (N, 3) float32 (of the mesh), ``colors`` (N, 3)
        uint8, ``instance`` (N,) int32 (the object's index in ``segGroups``, −1 unannotated),
        ``semantic`` (N,) int32, ``categories``, ``setup`` ``"scannet"``, ``seed`` −1,
        ``scene_id``, ``object_labels`` (the free-text label of each instance), ``void`` (N,)
        bool (unannotated, or an object of no class of the instance benchmark: with the label
        table, an NYU40 id outside `INSTANCE_NYU40_IDS`; without it, the labels of
        `VOID_RAW_LABELS`), which `efem_np.evaluation` uses as ScanNet's script does, and ``notes``.
    """
    files = scannet_files(path)
    for key, what in (("segs", "segments file"), ("aggregation", "aggregation file")):
        if not files[key].is_file():  # before reading the scan: a missing file is the likelier mistake
            raise FileNotFoundError(f"ScanNet {what} {str(files[key])!r} does not exist (needed for the ground truth)")
    categories = [str(c) for c in ([categories] if isinstance(categories, str) else categories)]
    if not categories:
        raise ValueError("The parameter `categories` must name at least one category; got none")
    notes = []
    if label_table is None:
        found = find_label_table(files["scan"])
        if found is not None:
            label_table = found
        else:
            said = [repr(r) for c in categories for r in RAW_LABELS.get(c, (c,))]
            said += ["any label ending in 'chair'"] if "chair" in categories else []
            notes.append(f"no {LABEL_TABLE_NAME} beside {files['scan'].name} or above it: objects matched to "
                         f"{', '.join(categories)} by their free-text labels ({', '.join(said)}), and the labels "
                         f"{', '.join(repr(v) for v in VOID_RAW_LABELS)} taken as void, instead of by NYU40 ids")
    table = read_label_table(label_table) if isinstance(label_table, (str, os.PathLike)) else label_table
    points, normals, colors = read_scan(files["scan"])
    seg_ids = np.asarray(_read_json(files["segs"], "segments file", "segIndices"))
    if seg_ids.ndim != 1 or seg_ids.dtype.kind not in "iu" or len(seg_ids) != len(points):
        raise ValueError(f"ScanNet segments file {str(files['segs'])!r} must hold one integer `segIndices` per "
                         f"vertex of {files['scan'].name} ({len(points)}); got {seg_ids.shape[0] if seg_ids.ndim else 0} "
                         f"of {seg_ids.dtype}")
    groups = _read_json(files["aggregation"], "aggregation file", "segGroups")
    if not isinstance(groups, list):
        raise ValueError(f"ScanNet aggregation file {str(files['aggregation'])!r}: `segGroups` must be a list")
    # segment id -> vertices, once, instead of one scan of all vertices per object
    order = np.argsort(seg_ids, kind="stable")
    uniq, starts = np.unique(seg_ids[order], return_index=True)
    bounds = dict(zip(uniq.tolist(), zip(starts.tolist(), np.append(starts[1:], len(order)).tolist())))
    instance = np.full(len(points), -1, np.int32)
    semantic = np.zeros(len(points), np.int32)
    void_object = []
    labels = []
    for k, group in enumerate(groups):
        if not isinstance(group, dict) or "segments" not in group or "label" not in group:
            raise ValueError(f"ScanNet aggregation file {str(files['aggregation'])!r}: segGroups[{k}] needs "
                             f"`segments` and `label`")
        rows = [order[slice(*bounds[s])] for s in group["segments"] if s in bounds]
        verts = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        # a vertex in two groups goes to the later one, as ScanNet's own export does
        instance[verts] = k
        semantic[verts] = _category_of(str(group["label"]), categories, table)
        label = str(group["label"]).strip().lower()
        void_object.append(table.get(label) not in INSTANCE_NYU40_IDS if table is not None else label in VOID_RAW_LABELS)
        labels.append(str(group["label"]))
    void = np.ones(len(points), bool)
    annotated = instance >= 0
    void[annotated] = np.asarray(void_object, bool)[instance[annotated]]
    return {"points": points, "normals": normals, "colors": colors, "instance": instance, "semantic": semantic,
            "categories": categories, "setup": "scannet", "seed": -1, "scene_id": files["scene_id"],
            "object_labels": labels, "void": void, "notes": notes}


def read_scan(path):
    """(points float32, normals float32, colours uint8) of a ScanNet ``*_vh_clean_2.ply``.

    The normals are the mesh's vertex normals (area-weighted face normals, as the authors take
    them from this file), which a reconstructed mesh orients consistently outwards; a scan without
    faces has those its vertices carry, if any, else None.
    """
    import open3d as o3d

    from .io import captured_stderr

    p = pathlib.Path(os.fspath(path))
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error), captured_stderr() as said:
        mesh = o3d.io.read_triangle_mesh(str(p))
    points = np.asarray(mesh.vertices, dtype=np.float32)
    if len(points) == 0:
        reader = " ".join(said.text.split())
        raise ValueError(f"ScanNet scan {str(p)!r} holds no vertices (unreadable or empty)" +
                         (f": {reader}" if reader else ""))
    normals = None
    if len(mesh.triangles):
        mesh.compute_vertex_normals()
        normals = np.asarray(mesh.vertex_normals, dtype=np.float32)
    elif mesh.has_vertex_normals():  # a vertex-only file that carries its normals
        normals = np.asarray(mesh.vertex_normals, dtype=np.float32)
    colors = (np.clip(np.asarray(mesh.vertex_colors) * 255.0 + 0.5, 0, 255).astype(np.uint8)
              if mesh.has_vertex_colors() else None)
    return points, normals, colors


def scene_id_of(path) -> str:
    """ScanNet's scene id (``scene0000_00``) in a file or folder name, else the name without suffixes."""
    name = pathlib.Path(os.fspath(path)).name
    m = _SCENE_ID.match(name)
    if m:
        return m.group(1)
    return name.split(".")[0]


def write_scannet_scene(folder, scene_id: str, points, instance, labels, *, normals=None, colors=None,
                        faces=None) -> pathlib.Path:
    """Write a labelled cloud or mesh in ScanNet's layout, so ScanNet's tools (and this package's) read it.

    Parameters
    ----------
    folder : str or path-like
        The scene folder to create (``scans/scene0000_00``); it must not exist yet, so that nothing
        is overwritten.
    scene_id : str
    points : (N, 3) float
    instance : (N,) int
        Object index per point, −1 for none.
    labels : sequence of str
        The free-text label of each object index (``labels[k]`` for instance k), e.g. "chair".
    normals : (N, 3) float, optional
        Stored with the vertices (read back where the file has no faces).
    colors : (N, 3) uint8, optional
        Grey where absent.
    faces : (F, 3) int, optional

    Each object is one over-segment (segment id = instance index), and the unlabelled points are
    segment −1, which no group names. Returns the scan's path.
    """
    import open3d as o3d

    from .io import atomic_write

    out = pathlib.Path(os.fspath(folder))
    if out.exists():
        raise FileExistsError(f"ScanNet folder {str(out)!r} exists already; write a new scene into a new folder")
    points = np.asarray(points, np.float64)
    instance = np.asarray(instance).astype(np.int64)
    if points.ndim != 2 or points.shape[1] != 3 or instance.shape != (len(points),):
        raise ValueError(f"The parameters `points` (N, 3) and `instance` (N,) must agree; got {points.shape} and "
                         f"{instance.shape}")
    k = int(instance.max()) + 1 if len(instance) else 0
    if len(labels) < k:
        raise ValueError(f"The parameter `labels` must name each of the {k} objects; got {len(labels)}")
    _check_scene_id(scene_id)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(points), o3d.utility.Vector3iVector(
        np.zeros((0, 3), np.int32) if faces is None else np.asarray(faces, np.int32)))
    if normals is not None:
        mesh.vertex_normals = o3d.utility.Vector3dVector(np.asarray(normals, np.float64))
    rgb = np.full((len(points), 3), 128, np.uint8) if colors is None else np.asarray(colors, np.uint8)
    mesh.vertex_colors = o3d.utility.Vector3dVector(rgb / 255.0)
    out.mkdir(parents=True)
    tmp = out / f".{scene_id}{SCAN_SUFFIX}"  # Open3D writes by name: write beside, then rename
    if not o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False, write_vertex_normals=normals is not None,
                                      write_vertex_colors=True):
        raise OSError(f"could not write {str(tmp)!r}")
    os.replace(tmp, out / f"{scene_id}{SCAN_SUFFIX}")
    with atomic_write(out / f"{scene_id}{SEGS_SUFFIX}", "w") as f:
        json.dump({"sceneId": scene_id, "segIndices": instance.tolist()}, f)
    groups = [{"id": i, "objectId": i, "segments": [i], "label": str(labels[i])} for i in range(k)]
    with atomic_write(out / f"{scene_id}{AGGREGATION_SUFFIX}", "w") as f:
        json.dump({"sceneId": f"scannet.{scene_id}", "segGroups": groups,
                   "segmentsFile": f"scannet.{scene_id}{SEGS_SUFFIX}"}, f)
    return out / f"{scene_id}{SCAN_SUFFIX}"


# -- the benchmark's prediction layout ------------------------------------------------------------

def write_submission(out_dir, scene_id: str, masks, scores, categories) -> pathlib.Path:
    """Write one scene's instances in the ScanNet instance benchmark's layout; returns ``<scene>.txt``.

    Parameters
    ----------
    out_dir : str or path-like
        The submission folder (created if needed); masks go to its ``pred_mask/``.
    scene_id : str
        ``scene0000_00``: the names of the summary and mask files.
    masks : (K, N) bool
        One row per instance over the scan's vertices, in their order.
    scores : (K,) float
    categories : (K,) str
        Each a key of `LABEL_IDS`.

    Every file is written atomically: an earlier summary of the scene is removed, then the mask
    files are written and the summary last, so a summary never names a missing or an older mask. Mask files of this scene beyond the K written (left by an earlier
    run with more instances) are removed, so the folder holds one consistent answer.
    """
    from .io import atomic_write

    masks = np.asarray(masks, dtype=bool)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    categories = [str(c) for c in np.asarray(categories).reshape(-1)]
    if masks.ndim != 2 or len(masks) != len(scores) or len(categories) != len(scores):
        raise ValueError(f"The parameters `masks` (K, N), `scores` (K,) and `categories` (K,) must agree; got "
                         f"{masks.shape}, {scores.shape} and {len(categories)}")
    unknown = sorted({c for c in categories if c not in LABEL_IDS})
    if unknown:
        raise ValueError(f"The ScanNet layout has no label id for {', '.join(unknown)}; known: "
                         f"{', '.join(sorted(LABEL_IDS))}")
    _check_scene_id(scene_id)
    out = pathlib.Path(os.fspath(out_dir))
    (out / "pred_mask").mkdir(parents=True, exist_ok=True)
    # an earlier summary goes first: were this write to stop half-way, no summary would name a
    # mix of old and new masks (and segment-many would redo the scene)
    (out / f"{scene_id}.txt").unlink(missing_ok=True)
    lines = []
    for k in range(len(masks)):
        rel = f"pred_mask/{scene_id}_{k:03d}.txt"
        with atomic_write(out / rel, "w") as f:
            f.write("\n".join(np.where(masks[k], "1", "0")) + "\n")
        lines.append(f"{rel} {LABEL_IDS[categories[k]]} {scores[k]:.4f}")
    with atomic_write(out / f"{scene_id}.txt", "w") as f:
        f.write("".join(line + "\n" for line in lines))
    stale = re.compile(re.escape(scene_id) + r"_(\d{3,})\.txt$")
    for old in (out / "pred_mask").glob(f"{scene_id}_*.txt"):
        m = stale.match(old.name)
        if m and int(m.group(1)) >= len(masks):
            old.unlink()
    return out / f"{scene_id}.txt"


def read_submission(path, n_points: int | None = None) -> dict:
    """One scene's predictions in the benchmark layout: ``masks`` (K, N) bool, ``scores``, ``categories``.

    Parameters
    ----------
    path : str or path-like
        The scene's summary file ``<scene>.txt``; the mask paths in it are relative to its folder.
    n_points : int, optional
        The scan's vertex count; every mask must have it.

    Label ids map back to names through `LABEL_IDS`; any other id becomes ``label_<id>``, which
    matches no object of a named category.
    """
    p = pathlib.Path(os.fspath(path))
    names = {v: k for k, v in LABEL_IDS.items()}
    masks, scores, cats = [], [], []
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"ScanNet prediction file {str(p)!r} is not readable: {exc}") from exc
    for line_no, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        try:
            rel, label, score = parts[0], int(parts[1]), float(parts[2])
            if len(parts) != 3:
                raise ValueError
        except (ValueError, IndexError):
            raise ValueError(f"ScanNet prediction file {str(p)!r}, line {line_no}: expected 'MASK_FILE LABEL_ID "
                             f"CONFIDENCE'; got {line.strip()!r}") from None
        mask_path = p.parent / rel
        if not mask_path.is_file():
            raise FileNotFoundError(f"ScanNet prediction file {str(p)!r}, line {line_no}: mask file "
                                    f"{str(mask_path)!r} does not exist")
        try:
            mask = np.loadtxt(mask_path, dtype=np.int64, ndmin=1)
        except ValueError as exc:
            raise ValueError(f"ScanNet mask file {str(mask_path)!r} must hold one integer per line: {exc}") from None
        if mask.ndim != 1 or (n_points is not None and len(mask) != n_points):
            raise ValueError(f"ScanNet mask file {str(mask_path)!r} has {len(mask)} values; its scene has "
                             f"{n_points} points")
        masks.append(mask != 0)
        scores.append(score)
        cats.append(names.get(label, f"label_{label}"))
    n = n_points if n_points is not None else (len(masks[0]) if masks else 0)
    if masks and len({len(m) for m in masks}) > 1:
        raise ValueError(f"ScanNet prediction file {str(p)!r}: its masks have different lengths")
    return {"masks": np.array(masks, dtype=bool).reshape(len(masks), n), "scores": np.array(scores),
            "categories": np.array(cats, dtype=str)}
