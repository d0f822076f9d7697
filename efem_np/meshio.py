"""Meshes in: reading mesh folders, the canonical frame of our priors, and a robust signed distance.

The shape priors are trained on signed-distance samples of meshes (reference §2.1), and real mesh
collections are rarely clean: ShapeNet models are polygon soups with flipped and internal faces,
scans have small holes, procedural shapes are unions of overlapping closed parts. This module turns
any of them into

- a `trimesh.Trimesh` (`read_mesh`, `find_meshes`, `load_mesh_folder`), cleaned of duplicate and
  degenerate faces, which break both ray-parity and winding-number signs;
- the canonical frame (`normalize_mesh`): Z up, bounding-box centre at the origin, longest
  bounding-box side 1 (ONet's unit box, which the authors' [-0.55, 0.55]^3 extraction box assumes);
- a signed distance (`robust_signed_distance`, `MeshSDF`): the unsigned distance from Open3D's
  `RaycastingScene`, the sign from ray parity for clean closed meshes and from the generalised winding
  number (Jacobson et al. 2013, with the fast tree evaluation of Barill et al. 2018) otherwise;
- a verdict on whether a mesh has a well-defined inside at all (`check_mesh`).

No torch here; Open3D is imported on first use.

Measured on the development meshes (``../shared/data/meshes``: 8-16k-face scans and ShapeNet
soups, in the unit box): the tree winding number (second order, beta 2) deviates from the exact sum
by at most 0.07 (the sign threshold is 0.5) and takes 0.05-1 s per 100k points. A majority vote of
ray parities over independent random directions (our own rays: Open3D's
`compute_occupancy(nsamples=k)` gives the same signs for every k, see `robust_signed_distance`)
gives the same signs on every YCB and GSO scan, holes included, but on the
ShapeNet soups with internal or single-sided faces it is split on twice as many probe points
(8-10 % against 3-4 % for the winding number).
"""

from __future__ import annotations

import concurrent.futures
import os
import pathlib

import numpy as np
import trimesh
from numba import njit

__all__ = [
    "SUPPORTED_EXTENSIONS", "MeshReadError", "read_mesh", "find_meshes", "clean_mesh", "normalize_mesh",
    "up_axis_rotation", "MeshSDF", "winding_number", "robust_signed_distance", "check_mesh",
    "load_mesh_folder", "SIGN_METHODS", "check_sign_method",
]

SUPPORTED_EXTENSIONS = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
SIGN_METHODS = ("auto", "parity", "winding", "vote")

# ShapeNet's file names inside a model folder: ``synset/id/models/model_normalized.obj`` (v2) and
# ``synset/id/model.obj`` (v1). The shape is named after its folder, as the authors' data is.
_SHAPENET_STEMS = ("model_normalized", "model")


class MeshReadError(ValueError):
    """A mesh file could not be read or holds no triangles; the message names the file."""


# ---------------------------------------------------------------------------------------------
# Reading


def _threads(threads) -> int:
    if threads is None:
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # macOS, Windows
            return os.cpu_count() or 1
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise ValueError(f"The parameter `threads` must be None or a positive int; got {threads!r}")
    return int(threads)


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
    _check_trimesh(mesh)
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
    ShapeNet front (+Z) faces -Y; the same convention as ``../shared/data/meshes``. ``"x"`` is -90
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
    (reference §2.1, §8.3): their mesh extraction box [-0.55, 0.55]^3 and their canonical SDF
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
    _check_trimesh(mesh)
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


def _check_trimesh(mesh, name: str = "mesh"):
    if not isinstance(mesh, trimesh.Trimesh):
        hint = ""
        if isinstance(mesh, trimesh.Scene):
            hint = " (flatten a Scene with `read_mesh` or `scene.to_mesh()`)"
        raise TypeError(f"The parameter `{name}` must be a trimesh.Trimesh; got {type(mesh).__name__}{hint}")


# ---------------------------------------------------------------------------------------------
# Fast generalised winding number (Barill et al. 2018, "Fast winding numbers for soups and
# clouds"): a median-split tree over triangles; far from a node (distance > beta * its radius) the
# node's solid angle is its dipole plus second-order term, near it the triangles' exact solid
# angles (Van Oosterom & Strackee) are summed. No maintained package offers this for Python/NumPy
# with soups and holes, hence this implementation.

_LEAF_SIZE = 8
_STACK = 128  # the tree is balanced (median splits): depth <= log2(faces) + 1, far below this


@njit(cache=True)
def _wn_build(tri, leaf_size):
    """Tree over triangles (rows: 9 vertex coordinates). Returns the order and per-node arrays."""
    n_tri = tri.shape[0]
    cen = np.empty((n_tri, 3))
    varea = np.empty((n_tri, 3))
    area = np.empty(n_tri)
    for f in range(n_tri):
        for k in range(3):
            cen[f, k] = (tri[f, k] + tri[f, 3 + k] + tri[f, 6 + k]) / 3.0
        e1x = tri[f, 3] - tri[f, 0]
        e1y = tri[f, 4] - tri[f, 1]
        e1z = tri[f, 5] - tri[f, 2]
        e2x = tri[f, 6] - tri[f, 0]
        e2y = tri[f, 7] - tri[f, 1]
        e2z = tri[f, 8] - tri[f, 2]
        varea[f, 0] = 0.5 * (e1y * e2z - e1z * e2y)
        varea[f, 1] = 0.5 * (e1z * e2x - e1x * e2z)
        varea[f, 2] = 0.5 * (e1x * e2y - e1y * e2x)
        area[f] = np.sqrt(varea[f, 0] ** 2 + varea[f, 1] ** 2 + varea[f, 2] ** 2)
    order = np.arange(n_tri)
    max_nodes = 2 * n_tri + 1
    start = np.empty(max_nodes, np.int64)
    end = np.empty(max_nodes, np.int64)
    child = np.full(max_nodes, -1, np.int64)  # first child; the second is child + 1
    ncen = np.empty((max_nodes, 3))
    nvec = np.empty((max_nodes, 3))
    rad = np.empty(max_nodes)
    mom = np.zeros((max_nodes, 9))
    stack = np.empty(_STACK, np.int64)
    start[0] = 0
    end[0] = n_tri
    n_nodes = 1
    stack[0] = 0
    sp = 1
    lo = np.empty(3)
    hi = np.empty(3)
    while sp > 0:
        sp -= 1
        n = stack[sp]
        s = start[n]
        e = end[n]
        a = 0.0
        c0 = 0.0
        c1 = 0.0
        c2 = 0.0
        v0 = 0.0
        v1 = 0.0
        v2 = 0.0
        for k in range(3):
            lo[k] = np.inf
            hi[k] = -np.inf
        for j in range(s, e):
            f = order[j]
            a += area[f]
            c0 += area[f] * cen[f, 0]
            c1 += area[f] * cen[f, 1]
            c2 += area[f] * cen[f, 2]
            v0 += varea[f, 0]
            v1 += varea[f, 1]
            v2 += varea[f, 2]
            for k in range(3):
                lo[k] = min(lo[k], cen[f, k])
                hi[k] = max(hi[k], cen[f, k])
        if a > 0:
            c0 /= a
            c1 /= a
            c2 /= a
        else:
            c0 = 0.5 * (lo[0] + hi[0])
            c1 = 0.5 * (lo[1] + hi[1])
            c2 = 0.5 * (lo[2] + hi[2])
        r2 = 0.0
        for j in range(s, e):
            f = order[j]
            for v in range(3):
                d2 = ((tri[f, 3 * v] - c0) ** 2 + (tri[f, 3 * v + 1] - c1) ** 2
                      + (tri[f, 3 * v + 2] - c2) ** 2)
                r2 = max(r2, d2)
            # second-order moment M_ij = sum_t a_t,i (c_t - centre)_j
            for i in range(3):
                mom[n, 3 * i] += varea[f, i] * (cen[f, 0] - c0)
                mom[n, 3 * i + 1] += varea[f, i] * (cen[f, 1] - c1)
                mom[n, 3 * i + 2] += varea[f, i] * (cen[f, 2] - c2)
        ncen[n, 0] = c0
        ncen[n, 1] = c1
        ncen[n, 2] = c2
        nvec[n, 0] = v0
        nvec[n, 1] = v1
        nvec[n, 2] = v2
        rad[n] = np.sqrt(r2)
        if e - s > leaf_size:
            ax = 0
            for k in range(1, 3):
                if hi[k] - lo[k] > hi[ax] - lo[ax]:
                    ax = k
            sub = order[s:e].copy()
            keys = np.empty(e - s)
            for j in range(e - s):
                keys[j] = cen[sub[j], ax]
            idx = np.argsort(keys, kind="mergesort")  # stable: the tree is the same on every platform
            for j in range(e - s):
                order[s + j] = sub[idx[j]]
            m = (s + e) // 2
            child[n] = n_nodes
            start[n_nodes] = s
            end[n_nodes] = m
            start[n_nodes + 1] = m
            end[n_nodes + 1] = e
            stack[sp] = n_nodes
            stack[sp + 1] = n_nodes + 1
            sp += 2
            n_nodes += 2
    return (order, start[:n_nodes].copy(), end[:n_nodes].copy(), child[:n_nodes].copy(),
            ncen[:n_nodes].copy(), nvec[:n_nodes].copy(), rad[:n_nodes].copy(), mom[:n_nodes].copy())


@njit(cache=True, nogil=True)
def _wn_query(points, tri, start, end, child, ncen, nvec, rad, mom, beta, out, i0, i1):
    """Winding numbers of points[i0:i1] into out[i0:i1]; beta = inf gives the exact sum."""
    stack = np.empty(_STACK, np.int64)
    b2 = beta * beta
    for i in range(i0, i1):
        qx = points[i, 0]
        qy = points[i, 1]
        qz = points[i, 2]
        w = 0.0
        stack[0] = 0
        sp = 1
        while sp > 0:
            sp -= 1
            n = stack[sp]
            dx = ncen[n, 0] - qx
            dy = ncen[n, 1] - qy
            dz = ncen[n, 2] - qz
            d2 = dx * dx + dy * dy + dz * dz
            if d2 > b2 * rad[n] * rad[n]:
                # solid angle of the node ~ d.N / r^3 + tr(M) / r^3 - 3 d^T M d / r^5, d = centre - q
                r = np.sqrt(d2)
                r3 = d2 * r
                dmd = (dx * (mom[n, 0] * dx + mom[n, 1] * dy + mom[n, 2] * dz)
                       + dy * (mom[n, 3] * dx + mom[n, 4] * dy + mom[n, 5] * dz)
                       + dz * (mom[n, 6] * dx + mom[n, 7] * dy + mom[n, 8] * dz))
                w += ((dx * nvec[n, 0] + dy * nvec[n, 1] + dz * nvec[n, 2])
                      + (mom[n, 0] + mom[n, 4] + mom[n, 8])) / r3 - 3.0 * dmd / (r3 * d2)
            elif child[n] < 0:
                for f in range(start[n], end[n]):
                    ax = tri[f, 0] - qx
                    ay = tri[f, 1] - qy
                    az = tri[f, 2] - qz
                    bx = tri[f, 3] - qx
                    by = tri[f, 4] - qy
                    bz = tri[f, 5] - qz
                    cx = tri[f, 6] - qx
                    cy = tri[f, 7] - qy
                    cz = tri[f, 8] - qz
                    la = np.sqrt(ax * ax + ay * ay + az * az)
                    lb = np.sqrt(bx * bx + by * by + bz * bz)
                    lc = np.sqrt(cx * cx + cy * cy + cz * cz)
                    det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
                    den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc
                           + (bx * cx + by * cy + bz * cz) * la + (cx * ax + cy * ay + cz * az) * lb)
                    w += 2.0 * np.arctan2(det, den)
            else:
                stack[sp] = child[n]
                stack[sp + 1] = child[n] + 1
                sp += 2
        out[i] = w / (4.0 * np.pi)


class _WindingTree:
    """The winding-number tree of one mesh (built once, queried many times)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        tri = np.ascontiguousarray(vertices[faces].reshape(-1, 9), dtype=np.float64)
        order, *self._nodes = _wn_build(tri, _LEAF_SIZE)
        self._tri = np.ascontiguousarray(tri[order])

    def __call__(self, points: np.ndarray, beta: float = 2.0, threads=None) -> np.ndarray:
        pts = np.ascontiguousarray(points, dtype=np.float64)
        out = np.empty(len(pts))
        if len(pts) == 0:
            return out
        chunk = 2048
        pieces = [(i, min(len(pts), i + chunk)) for i in range(0, len(pts), chunk)]

        def run(piece):
            _wn_query(pts, self._tri, *self._nodes, float(beta), out, piece[0], piece[1])

        n_threads = min(_threads(threads), len(pieces))
        if n_threads <= 1:
            for piece in pieces:
                run(piece)
        else:  # the kernel releases the GIL; every point is computed the same way in any thread
            with concurrent.futures.ThreadPoolExecutor(n_threads) as pool:
                list(pool.map(run, pieces))
        return out


# ---------------------------------------------------------------------------------------------
# Signed distance


def _as_query(points, name: str = "points") -> np.ndarray:
    try:
        a = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"The parameter `{name}` must be an (N, 3) array of numbers; "
                        f"got {type(points).__name__}") from exc
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"The parameter `{name}` must be an (N, 3) array; got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"The parameter `{name}` must be finite; got NaN or inf entries")
    return a


class MeshSDF:
    """Distance, inside/outside and ray casting for one mesh, with the acceleration structures kept.

    Build it once per mesh when querying several times (samples, probes, depth views): the Open3D
    scene and the winding-number tree are made on first use.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        At least one triangle; not modified. Clean it first (`clean_mesh`; `read_mesh` does).
    threads : int, optional
        Threads for the winding number (default: all cores of this process).

    Attributes
    ----------
    watertight, single_body, winding_consistent : bool
        trimesh's checks; together they decide the ``"auto"`` sign method.
    """

    def __init__(self, mesh: trimesh.Trimesh, *, threads=None):
        _check_trimesh(mesh)
        if len(mesh.faces) == 0:
            raise ValueError("The parameter `mesh` must have at least one triangle; got an empty mesh")
        self.vertices = np.asarray(mesh.vertices, np.float64)
        self.faces = np.asarray(mesh.faces, np.int64)
        if not np.isfinite(self.vertices).all():
            raise ValueError("The parameter `mesh` has NaN or inf vertex coordinates (clean it with `clean_mesh`)")
        self.threads = _threads(threads)
        self._mesh = mesh
        self._scene = None
        self._tree = None
        self._props = None

    # -- properties of the mesh (trimesh caches them on the mesh object) --
    def _properties(self):
        if self._props is None:
            m = trimesh.Trimesh(self.vertices, self.faces, process=False)
            watertight = bool(m.is_watertight)
            self._props = {
                "watertight": watertight,
                "winding_consistent": bool(m.is_winding_consistent),
                "single_body": bool(m.body_count == 1),
            }
        return self._props

    @property
    def watertight(self) -> bool:
        return self._properties()["watertight"]

    @property
    def winding_consistent(self) -> bool:
        return self._properties()["winding_consistent"]

    @property
    def single_body(self) -> bool:
        return self._properties()["single_body"]

    def auto_method(self) -> str:
        """``"parity"`` for one closed, consistently oriented body, else ``"winding"``.

        Ray parity is exact and fastest for a closed surface, but wrong where closed parts overlap
        (procedural unions: inside both a mug body and its handle is two crossings, "outside") and
        where the surface has holes or internal faces; the winding number counts overlaps as > 1
        and degrades gracefully (a hole lowers it locally, it does not flip it).
        """
        p = self._properties()
        return "parity" if p["watertight"] and p["winding_consistent"] and p["single_body"] else "winding"

    @property
    def scene(self):
        """The Open3D `RaycastingScene` of the mesh (float32 copy of the geometry)."""
        if self._scene is None:
            import open3d as o3d

            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(self.vertices.astype(np.float32)),
                                o3d.core.Tensor(self.faces.astype(np.uint32)))
            self._scene = scene
        return self._scene

    def _tensor(self, a: np.ndarray):
        import open3d as o3d

        return o3d.core.Tensor(np.ascontiguousarray(a, dtype=np.float32))

    # -- queries --
    def unsigned_distance(self, points) -> np.ndarray:
        """Distance to the nearest point of the surface, (N,) float32 (Open3D, exact in float32)."""
        pts = _as_query(points)
        if len(pts) == 0:
            return np.zeros(0, np.float32)
        d = self.scene.compute_distance(self._tensor(pts), nthreads=self.threads)
        return d.numpy().astype(np.float32, copy=False)

    def winding_number(self, points, *, beta: float = 2.0) -> np.ndarray:
        """Generalised winding number, (N,) float64: ~1 inside, ~0 outside, ~-1 inside an inverted mesh.

        `beta` (> 1) trades speed for accuracy: nodes farther than beta times their radius are
        approximated; ``np.inf`` gives the exact (brute-force) sum, for references.
        """
        pts = _as_query(points)
        if not (isinstance(beta, (int, float)) and beta > 1):
            raise ValueError(f"The parameter `beta` must be a number > 1 (or inf); got {beta!r}")
        if self._tree is None:
            self._tree = _WindingTree(self.vertices, self.faces)
        return self._tree(pts, beta, self.threads)

    def ray_votes(self, points, n_rays: int = 9, *, seed: int = 0) -> np.ndarray:
        """Fraction of `n_rays` random rays from each point that cross the surface an odd number of times.

        1 everywhere inside a closed surface, 0 outside; holes, internal and single-sided faces
        make some rays disagree. Deterministic for a given `seed`.
        """
        pts = _as_query(points)
        if isinstance(n_rays, bool) or not isinstance(n_rays, (int, np.integer)) or n_rays < 1:
            raise ValueError(f"The parameter `n_rays` must be a positive int; got {n_rays!r}")
        if len(pts) == 0:
            return np.zeros(0)
        rng = np.random.default_rng(seed)
        out = np.empty(len(pts))
        step = max(1, 1_000_000 // n_rays)  # bounds the ray buffer at 1M rays (24 MB)
        for i in range(0, len(pts), step):
            p = pts[i:i + step]
            d = rng.normal(size=(len(p) * n_rays, 3))
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            rays = np.concatenate([np.repeat(p, n_rays, axis=0), d], axis=1)
            hits = self.scene.count_intersections(self._tensor(rays), nthreads=self.threads).numpy()
            out[i:i + step] = (hits % 2).reshape(len(p), n_rays).mean(axis=1)
        return out

    def inside(self, points, *, method: str = "auto") -> np.ndarray:
        """Inside/outside, (N,) bool, by `method` (see `robust_signed_distance`)."""
        pts = _as_query(points)
        method = self._method(method)
        if len(pts) == 0:
            return np.zeros(0, bool)
        if method == "parity":
            # nsamples=3 against rays through an edge or a vertex (Open3D's documented purpose)
            occ = self.scene.compute_occupancy(self._tensor(pts), nthreads=self.threads, nsamples=3).numpy()
            return occ > 0.5
        if method == "vote":
            return self.ray_votes(pts, 9) > 0.5
        # |w| > 1/2: the sign of w only says whether the faces point outward; closed parts that are
        # inverted individually still count as inside
        return np.abs(self.winding_number(pts)) > 0.5

    def signed_distance(self, points, *, method: str = "auto") -> np.ndarray:
        """Signed distance, (N,) float32, negative inside (see `robust_signed_distance`)."""
        pts = _as_query(points)
        d = self.unsigned_distance(pts)
        return np.where(self.inside(pts, method=method), -d, d).astype(np.float32)

    def cast_rays(self, rays) -> dict:
        """Open3D `cast_rays` on (..., 6) rays (origin, direction); returns the result as NumPy arrays."""
        r = np.asarray(rays, np.float32)
        if r.shape[-1] != 6:
            raise ValueError(f"The parameter `rays` must have a last dimension of 6 (origin, direction); "
                             f"got shape {r.shape}")
        res = self.scene.cast_rays(self._tensor(r), nthreads=self.threads)
        return {k: v.numpy() for k, v in res.items()}

    def _method(self, method):
        check_sign_method(method)
        return self.auto_method() if method == "auto" else method


def check_sign_method(method) -> str:
    """Return `method` if it is one of `SIGN_METHODS`, else raise a ValueError naming the parameter."""
    if not isinstance(method, str) or method not in SIGN_METHODS:
        raise ValueError(f"The parameter `method` must be one of {', '.join(map(repr, SIGN_METHODS))}; "
                         f"got {method!r}")
    return method


def _as_sdf(mesh, threads=None) -> MeshSDF:
    if isinstance(mesh, MeshSDF):
        return mesh
    return MeshSDF(mesh, threads=threads)


def winding_number(mesh, points, *, beta: float = 2.0, threads=None) -> np.ndarray:
    """Generalised winding number of `points` with respect to `mesh`, (N,) float64.

    Parameters
    ----------
    mesh : trimesh.Trimesh or MeshSDF
    points : (N, 3) array_like
    beta : float
        Accuracy (> 1): a tree node is approximated beyond beta times its radius. 2 (the default,
        as in Barill et al.) keeps the error below ~0.07 on spheres and the development meshes (0.03
        with 3, at twice the time); ``np.inf`` is the exact sum over all triangles (O(N F), for
        references).
    threads : int, optional

    Returns
    -------
    (N,) float64
        ~1 inside, ~0 outside (−1 inside a mesh whose faces point inward); fractional near holes
        and open surfaces.
    """
    return _as_sdf(mesh, threads).winding_number(points, beta=beta)


def robust_signed_distance(mesh, points, *, method: str = "auto", threads=None) -> np.ndarray:
    """Signed distance to a mesh that need not be watertight, negative inside.

    The magnitude is the exact distance to the triangles (Open3D `RaycastingScene.compute_distance`);
    only the sign needs robustness.

    Parameters
    ----------
    mesh : trimesh.Trimesh or MeshSDF
        Pass a `MeshSDF` to reuse its acceleration structures across calls.
    points : (N, 3) array_like
    method : {"auto", "parity", "winding", "vote"}
        How inside is decided:

        - ``"parity"``: ray parity (Open3D `compute_occupancy(nsamples=3)`, the sign of its
          `compute_signed_distance`). Exact for one closed surface. Not robust to holes whatever
          `nsamples`: in Open3D 0.20, 1, 3 and 11 samples give identical (wrong) signs for the points
          whose ray leaves a sphere through a hole, so its samples are not independent directions.
        - ``"winding"``: |generalised winding number| > 1/2 (fast tree evaluation). Robust to holes,
          polygon soups, inverted parts and overlapping closed parts; needs only locally
          consistent orientation.
        - ``"vote"``: majority of 9 random rays' parities. Robust to small holes, not to internal
          or single-sided faces.
        - ``"auto"`` (default): ``"parity"`` for a single watertight, consistently oriented body,
          else ``"winding"``.
    threads : int, optional

    Returns
    -------
    (N,) float32
    """
    return _as_sdf(mesh, threads).signed_distance(points, method=method)


# ---------------------------------------------------------------------------------------------
# Robustness check

# Verdict thresholds, set on the development meshes (../shared/data/meshes): every YCB and GSO scan
# (holes included) has < 0.1 % ambiguous probes and the usable ShapeNet soups <= 4.4 %; the soups
# whose inside is genuinely ill-defined (an open liquid surface across a mug, single-sided walls,
# inconsistent orientation) have 8-23 %.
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
        _check_trimesh(mesh)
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
    near = _sample_surface(v, f, n_probe, rng)[0] + rng.normal(0.0, 0.02 * longest, (n_probe, 3))
    probes = np.concatenate([grid, near])
    probes = probes[sdf.unsigned_distance(probes) > 0.005 * longest]
    thin = _sample_surface(v, f, n_probe, rng)[0] + rng.normal(0.0, 0.002 * longest, (n_probe, 3))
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


def _sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator):
    """`n` area-uniform points on the triangles and the index of each one's face (uses `rng` only)."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = area.sum()
    if not total > 0:
        raise ValueError("The parameter `mesh` must have triangles of non-zero area to sample its surface")
    face = rng.choice(len(faces), size=n, p=area / total)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1  # fold the unit square onto the triangle: uniform barycentrics
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[face]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    return pts, face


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
