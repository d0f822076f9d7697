"""Meshes in: reading mesh files and folders, cleaning them, the canonical frame of our priors,
and a verdict on whether a mesh has a well-defined inside.

The shape priors are trained on signed-distance samples of meshes (docs/method.md §2.1), and real mesh
collections are rarely clean. This module turns any of them into

- a `trimesh.Trimesh` (`read_mesh`, `find_meshes`, `load_mesh_folder`), cleaned of duplicate and
  degenerate faces, which break both ray-parity and winding-number signs;
- the canonical frame (`normalize_mesh`): Z up, bounding-box centre at the origin, longest
  bounding-box side 1 (ONet's unit box, which the authors' [-0.55, 0.55]^3 extraction box assumes);
- a verdict on whether a mesh has a well-defined inside at all (`check_mesh`), from the robust
  signs of `efem_np.geometry.MeshSDF`.

No torch here; Open3D is imported on first use.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np
import trimesh

from .._validate import check_trimesh
from .sampling import sample_surface
from .sdf import MeshSDF

__all__ = [
    "SUPPORTED_EXTENSIONS", "MeshReadError", "read_mesh", "find_meshes", "clean_mesh", "normalize_mesh",
    "up_axis_rotation", "check_mesh", "load_mesh_folder",
]

SUPPORTED_EXTENSIONS = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")

# ShapeNet's file names inside a model folder: ``synset/id/models/model_normalized.obj`` (v2) and
# ``synset/id/model.obj`` (v1). The shape is named after its folder, as the authors' data is.
_SHAPENET_STEMS = ("model_normalized", "model")


class MeshReadError(ValueError):
    """A mesh file could not be read or holds no triangles; the message names the file."""


# ---------------------------------------------------------------------------------------------
# Reading


def read_mesh(path, *, clean: bool = True) -> trimesh.Trimesh:
    """Read one triangle mesh file.

    Parameters
    ----------
    path : str or path-like
        An OBJ, PLY, STL, OFF, GLB or glTF file. Scenes (several objects, node transforms) are
        flattened into one mesh with the transforms applied.
    clean : bool
        Merge coincident vertices and drop degenerate and duplicate faces (`clean_mesh`). Keep it on
        for signed distances: a duplicated face counts twice in a ray-parity test and a double-sided
        one cancels itself in the winding number.

    Returns
    -------
    trimesh.Trimesh
        Geometry only (no colours, textures or normals).

    Raises
    ------
    FileNotFoundError
        The file does not exist.
    MeshReadError
        Unsupported extension, a parse error, or no triangles (a point cloud, an empty file).
    """
    p = pathlib.Path(os.fspath(path))
    if not p.exists():
        raise FileNotFoundError(f"mesh file {str(p)!r} does not exist")
    if not p.is_file():
        raise MeshReadError(f"mesh file {str(p)!r} is not a file")
    ext = p.suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise MeshReadError(f"mesh file {str(p)!r} has an unsupported extension {ext!r}; "
                            f"supported: {', '.join(SUPPORTED_EXTENSIONS)}")
    try:
        # skip_materials: OBJ textures are never needed and may be missing or huge.
        loaded = trimesh.load(str(p), force="mesh", process=False, skip_materials=True)
    except Exception as exc:  # trimesh raises many types (ValueError, KeyError, IndexError, ...)
        raise MeshReadError(f"could not read mesh file {str(p)!r}: {type(exc).__name__}: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh):
        # older trimesh releases load a vertex-only file as a PointCloud, newer ones as an empty Trimesh
        raise MeshReadError(f"mesh file {str(p)!r} holds no triangles (it reads as a {type(loaded).__name__})")
    if len(loaded.faces) == 0:
        raise MeshReadError(f"mesh file {str(p)!r} holds no triangles "
                            f"({len(loaded.vertices)} vertices: a point cloud or an empty file?)")
    mesh = trimesh.Trimesh(np.asarray(loaded.vertices, np.float64), np.asarray(loaded.faces, np.int64),
                           process=False)
    return clean_mesh(mesh) if clean else mesh


def clean_mesh(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Copy of `mesh` with coincident vertices merged and non-finite, degenerate and duplicate faces removed.

    Vertices are merged by position only (not by texture coordinate or normal), so UV seams do not
    leave cracks; faces with the same vertex set are duplicates whatever their orientation, so of a
    double-sided pair one face remains.
    """
    check_trimesh(mesh)
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64).reshape(-1, 3)
    if len(f):
        finite = np.isfinite(v).all(axis=1)
        f = f[finite[f].all(axis=1)]
    out = trimesh.Trimesh(v, f, process=False)
    if len(out.faces) == 0:
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), process=False)
    out.merge_vertices(merge_tex=True, merge_norm=True)
    out.update_faces(out.nondegenerate_faces())
    out.update_faces(out.unique_faces())
    out.remove_unreferenced_vertices()
    return out


def find_meshes(root) -> list[tuple[str, pathlib.Path]]:
    """All mesh files under a folder, with a stable name for each.

    Parameters
    ----------
    root : str or path-like
        A folder, searched recursively (hidden folders skipped), or a single mesh file.

    Returns
    -------
    list of (name, path)
        Sorted by name. The name is the path relative to `root` without the extension, in POSIX
        form (``mug/ycb_025_mug``); for ShapeNet's ``synset/id/models/model_normalized.obj`` (and
        v1's ``synset/id/model.obj``) it is ``synset/id``. Two files that would get the same name
        (``a.obj`` beside ``a.ply``) keep their extensions (``a.obj``, ``a.ply``).
    """
    r = pathlib.Path(os.fspath(root))
    if not r.exists():
        raise FileNotFoundError(f"The parameter `root` must be an existing folder or mesh file; "
                                f"{str(r)!r} does not exist")
    if r.is_file():
        if r.suffix.lower() not in SUPPORTED_EXTENSIONS:
            raise ValueError(f"The parameter `root` is the file {str(r)!r}, which is not a supported mesh "
                             f"({', '.join(SUPPORTED_EXTENSIONS)})")
        return [(r.stem, r)]
    found = []
    for dirpath, dirnames, filenames in os.walk(r, followlinks=True):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for fn in sorted(filenames):
            p = pathlib.Path(dirpath) / fn
            if fn.startswith(".") or p.suffix.lower() not in SUPPORTED_EXTENSIONS:
                continue
            rel = p.relative_to(r)
            parts = list(rel.with_suffix("").parts)
            if parts[-1] in _SHAPENET_STEMS and len(parts) >= 2:
                parts = parts[:-1]
                if parts[-1] == "models" and len(parts) >= 2:
                    parts = parts[:-1]
            found.append(("/".join(parts), p))
    counts: dict[str, int] = {}
    for name, _ in found:
        counts[name] = counts.get(name, 0) + 1
    out = [(name if counts[name] == 1 else f"{name}{p.suffix.lower()}", p) for name, p in found]
    return sorted(out, key=lambda item: item[0])


# ---------------------------------------------------------------------------------------------
# Canonical frame

_UP_AXES = ("z", "y", "x", "-z", "-y", "-x", "+z", "+y", "+x")


def up_axis_rotation(up_axis_in: str = "z") -> np.ndarray:
    """The rotation taking a mesh whose up axis is `up_axis_in` to Z up.

    ``"y"`` (ShapeNet, glTF, most DCC tools) is +90 degrees about X: (x, y, z) -> (x, -z, y), so the
    ShapeNet front (+Z) faces -Y; the same convention as the development meshes. ``"x"`` is -90
    degrees about Y; a negative axis is a half turn more about X (``"-z"``: upside down).

    Returns
    -------
    (3, 3) float64 rotation matrix
    """
    if not isinstance(up_axis_in, str) or up_axis_in.lower() not in _UP_AXES:
        raise ValueError(f"The parameter `up_axis_in` must be one of {', '.join(repr(a) for a in _UP_AXES[:6])}; "
                         f"got {up_axis_in!r}")
    a = up_axis_in.lower().lstrip("+")
    rot = {"z": np.eye(3),
           "y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
           "x": np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]])}[a.lstrip("-")]
    if a.startswith("-"):
        rot = np.diag([1.0, -1.0, -1.0]) @ rot  # the axis now points down: turn over about X
    return rot


def normalize_mesh(mesh: trimesh.Trimesh, *, up_axis_in: str = "z") -> tuple[trimesh.Trimesh, np.ndarray]:
    """Put a mesh into the canonical frame of our priors.

    Z up (rotated from `up_axis_in`), the bounding-box centre at the origin, and the longest
    bounding-box side scaled to 1, so the shape fits [-0.5, 0.5]^3 with one side touching both
    faces. This is ONet's unit-box convention, which the authors' data is assumed to follow
    (docs/method.md §2.1, §6.4): their mesh extraction box [-0.55, 0.55]^3 and their canonical SDF
    thresholds (0.04 etc.) are in these units. The bounding box is used rather than the centroid or
    a bounding sphere because it is the same for a shape and for any partial sampling of its full
    surface, and does not depend on tessellation.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Not modified.
    up_axis_in : {"z", "y", "x", "-z", "-y", "-x"}
        The mesh's up axis.

    Returns
    -------
    mesh : trimesh.Trimesh
        A transformed copy.
    transform : (4, 4) float64
        The applied similarity: ``p_canonical = transform @ [p, 1]`` (scale times rotation, then
        translation). Its inverse maps canonical points (priors' meshes, samples) back.
    """
    check_trimesh(mesh)
    v = np.asarray(mesh.vertices, np.float64)
    if len(v) == 0 or not np.isfinite(v).all():
        raise ValueError("The parameter `mesh` must have finite vertices to be normalised; "
                         f"got {len(v)} vertices" + ("" if len(v) == 0 else " with NaN or inf"))
    rot = up_axis_rotation(up_axis_in)
    vr = v @ rot.T
    faces = np.asarray(mesh.faces, np.int64).reshape(-1, 3)
    used = vr[np.unique(faces)] if len(faces) else vr  # a stray unreferenced vertex must not set the box
    lo, hi = used.min(axis=0), used.max(axis=0)
    longest = float((hi - lo).max())
    if not longest > 0:
        raise ValueError("The parameter `mesh` must have a bounding box of non-zero size to be normalised; "
                         "all its vertices coincide")
    centre = 0.5 * (lo + hi)
    scale = 1.0 / longest
    transform = np.eye(4)
    transform[:3, :3] = scale * rot
    transform[:3, 3] = -scale * centre
    out = trimesh.Trimesh((vr - centre) * scale, faces.copy(), process=False)
    return out, transform


# ---------------------------------------------------------------------------------------------
# Robustness check

# Verdict thresholds, set on the development meshes to fall between the usable ones (scans with
# small holes, clean soups) and the soups whose inside is genuinely ill-defined (an open liquid
# surface across a mug, single-sided walls, inconsistent orientation); the shares each group had
# are in weights/TRAINING.md ("Training data").
_AMBIGUOUS_MAX = 0.06
_WINDING_BAND = (0.35, 0.65)  # |w| here: neither clearly inside (1) nor outside (0)
_VOTE_BAND = (0.3, 0.7)       # 3 to 6 of 9 ray parities disagree with the rest
_INSIDE_NEAR_MIN = 0.05       # a closed surface has ~half of its near-surface points inside
_FLAT_MIN = 1e-3              # smallest / longest bounding-box side


def check_mesh(mesh, *, n_probe: int = 4096, seed: int = 0, threads=None) -> dict:
    """How well-defined the inside of a mesh is, and whether to train on it.

    Sign probes: a grid over the bounding box (enlarged by 10 %) and as many near-surface points
    (area-uniform surface samples + N(0, (0.02 L)^2), L the longest side), dropping those within
    0.005 L of the surface, where a sign is legitimately fragile. On them both robust signs are
    computed, the winding number and the parities of 9 random rays, and the share of probes where
    the sign method `robust_signed_distance` uses is undecided is the main criterion. Volume probes:
    surface samples + N(0, (0.002 L)^2); about half of them are inside any closed surface whose
    walls are thicker than ~0.004 L (thin bowls and chair legs included).

    Parameters
    ----------
    mesh : trimesh.Trimesh or MeshSDF
    n_probe : int
        Number of grid probes (rounded to a cube), near-surface probes and volume probes, each.
    seed : int
        For the probes and the rays (the check is deterministic).
    threads : int, optional

    Returns
    -------
    dict
        JSON-serialisable: ``n_vertices``, ``n_faces``, ``watertight``, ``winding_consistent``,
        ``bodies``, ``volume`` (signed, trimesh; negative: the faces point inward), ``area``,
        ``extents``, ``flatness`` (smallest / longest side), ``sign_method`` (what "auto" uses),
        ``n_probes``, ``vote_ambiguous_fraction`` (probes whose 9 ray parities split 3:6 or
        closer), ``winding_ambiguous_fraction`` (0.35 < |w| < 0.65), ``sign_disagreement``
        (winding number vs ray votes), ``ambiguous_fraction`` (that of the sign method used),
        ``inside_fraction_near`` (of the volume probes), ``usable`` (bool) and ``reason`` ("ok" or
        why not). Meshes rejected early (no triangles, flat) lack the later keys.
    """
    if isinstance(n_probe, bool) or not isinstance(n_probe, (int, np.integer)) or n_probe < 8:
        raise ValueError(f"The parameter `n_probe` must be an int >= 8; got {n_probe!r}")
    if isinstance(mesh, MeshSDF):
        v, f = mesh.vertices, mesh.faces
    else:
        check_trimesh(mesh)
        v, f = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64).reshape(-1, 3)
    out: dict = {"n_vertices": int(len(v)), "n_faces": int(len(f))}

    def verdict(reason):
        out["usable"] = reason == "ok"
        out["reason"] = reason
        return out

    if len(f) == 0:
        return verdict("no triangles")
    if not np.isfinite(v).all():
        return verdict("NaN or inf vertex coordinates")
    tm = trimesh.Trimesh(v, f, process=False)
    area = float(tm.area)
    used = v[np.unique(f)]
    lo, hi = used.min(axis=0), used.max(axis=0)
    ext = hi - lo
    longest = float(ext.max())
    out.update({
        "watertight": bool(tm.is_watertight), "winding_consistent": bool(tm.is_winding_consistent),
        # signed volume by the divergence theorem (trimesh's mass properties warn on flat meshes)
        "bodies": int(tm.body_count), "volume": float(np.linalg.det(v[f]).sum() / 6.0), "area": area,
        "extents": [float(e) for e in ext], "flatness": float(ext.min() / longest) if longest > 0 else 0.0,
    })
    if not (area > 0 and longest > 0):
        return verdict("degenerate: all triangles have zero area")
    if out["flatness"] < _FLAT_MIN:
        return verdict(f"flat: the smallest bounding-box side is {out['flatness']:.2g} of the longest "
                       f"(< {_FLAT_MIN:g}); a surface without thickness encloses no volume")

    sdf = mesh if isinstance(mesh, MeshSDF) else MeshSDF(tm, threads=threads)
    rng = np.random.default_rng(seed)
    g = max(2, round(n_probe ** (1 / 3)))
    margin = 0.1 * longest
    axes = [np.linspace(lo[k] - margin, hi[k] + margin, g) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    near = sample_surface(tm, n_probe, rng, pick="choice")[0] + rng.normal(0.0, 0.02 * longest, (n_probe, 3))
    probes = np.concatenate([grid, near])
    probes = probes[sdf.unsigned_distance(probes) > 0.005 * longest]
    thin = sample_surface(tm, n_probe, rng, pick="choice")[0] + rng.normal(0.0, 0.002 * longest, (n_probe, 3))
    w = np.abs(sdf.winding_number(probes))
    votes = sdf.ray_votes(probes, 9, seed=seed)
    method = sdf.auto_method()
    vote_amb = float(np.mean((votes > _VOTE_BAND[0]) & (votes < _VOTE_BAND[1])))
    wind_amb = float(np.mean((w > _WINDING_BAND[0]) & (w < _WINDING_BAND[1])))
    out.update({
        "sign_method": method, "n_probes": int(len(probes)),
        "vote_ambiguous_fraction": vote_amb, "winding_ambiguous_fraction": wind_amb,
        "sign_disagreement": float(np.mean((w > 0.5) != (votes > 0.5))),
        "ambiguous_fraction": vote_amb if method == "parity" else wind_amb,
        "inside_fraction_near": float(sdf.inside(thin, method=method).mean()),
    })
    if out["ambiguous_fraction"] > _AMBIGUOUS_MAX:
        what = ("the parities of 9 random rays split 3:6 or closer" if method == "parity" else
                f"|winding number| between {_WINDING_BAND[0]} and {_WINDING_BAND[1]}")
        return verdict(f"ill-defined inside: {100 * out['ambiguous_fraction']:.1f} % of probe points have an "
                       f"ambiguous sign ({what}; limit {100 * _AMBIGUOUS_MAX:g} %): an open or single-sided "
                       f"surface, large holes or inconsistent face orientation")
    if out["inside_fraction_near"] < _INSIDE_NEAR_MIN:
        return verdict(f"encloses (almost) no volume: {100 * out['inside_fraction_near']:.1f} % of the points "
                       f"next to the surface are inside (< {100 * _INSIDE_NEAR_MIN:g} %)")
    return verdict("ok")


# ---------------------------------------------------------------------------------------------
# Folders


def load_mesh_folder(root, *, normalize: bool = True, up_axis_in: str = "z", check: bool = True,
                     threads=None) -> tuple[list[tuple[str, trimesh.Trimesh]], list[tuple[str, str]]]:
    """Read every mesh under a folder, skipping (and reporting) the unusable ones.

    Parameters
    ----------
    root : str or path-like
        See `find_meshes`.
    normalize : bool
        Return the meshes in the canonical frame (`normalize_mesh`).
    up_axis_in : str
        The meshes' up axis, for `normalize`.
    check : bool
        Run `check_mesh` and skip meshes it calls unusable.
    threads : int, optional

    Returns
    -------
    meshes : list of (name, trimesh.Trimesh)
    skipped : list of (name, reason)
        Every file that was left out, with the error or the `check_mesh` reason.
    """
    meshes, skipped = [], []
    for name, path in find_meshes(root):
        try:
            mesh = read_mesh(path)
        except (MeshReadError, OSError) as exc:
            skipped.append((name, str(exc)))
            continue
        if check:
            info = check_mesh(mesh, threads=threads)
            if not info["usable"]:
                skipped.append((name, info["reason"]))
                continue
        if normalize:
            mesh, _ = normalize_mesh(mesh, up_axis_in=up_axis_in)
        meshes.append((name, mesh))
    return meshes, skipped
