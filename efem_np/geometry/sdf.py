"""Signed distance to meshes that need not be watertight, and Open3D ray casting.

`MeshSDF` (and the one-call forms `robust_signed_distance`, `winding_number`) takes the unsigned
distance from Open3D's `RaycastingScene` and the sign from ray parity for clean closed meshes or
from the generalised winding number (Jacobson et al. 2013, with the fast tree evaluation of Barill
et al. 2018) otherwise. Real mesh collections are rarely clean: ShapeNet models are polygon soups
with flipped and internal faces, scans have small holes, procedural shapes are unions of
overlapping closed parts; the winding number is robust to all of these (see
`robust_signed_distance` for the choice, and `efem_np.geometry.check_mesh` for a verdict per mesh).

`raycasting_scene` puts several meshes into one Open3D scene, as the depth cameras need.

No torch here; Open3D is imported on first use.
"""

from __future__ import annotations

import numpy as np
import trimesh
from numba import njit

from .._parallel import resolve_threads, run_pieces
from .._validate import check_trimesh

__all__ = ["SIGN_METHODS", "MeshSDF", "as_mesh_sdf", "winding_number", "robust_signed_distance",
           "check_sign_method", "raycasting_scene"]

SIGN_METHODS = ("auto", "parity", "winding", "vote")


def raycasting_scene(meshes):
    """An Open3D `RaycastingScene` holding `meshes` (float32 copies) and the geometry id of each.

    Parameters
    ----------
    meshes : sequence of trimesh.Trimesh or MeshSDF
        Anything with ``vertices`` and ``faces``.

    Returns
    -------
    scene : open3d.t.geometry.RaycastingScene
    ids : (len(meshes),) int64
        What the scene's ``geometry_ids`` call each mesh.
    """
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    ids = []
    for m in meshes:
        ids.append(scene.add_triangles(o3d.core.Tensor(np.asarray(m.vertices, np.float32)),
                                       o3d.core.Tensor(np.asarray(m.faces, np.uint32))))
    return scene, np.asarray(ids, np.int64)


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

        # the kernel releases the GIL; every point is computed the same way in any thread
        run_pieces(run, pieces, resolve_threads(threads))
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
        check_trimesh(mesh)
        if len(mesh.faces) == 0:
            raise ValueError("The parameter `mesh` must have at least one triangle; got an empty mesh")
        self.vertices = np.asarray(mesh.vertices, np.float64)
        self.faces = np.asarray(mesh.faces, np.int64)
        if not np.isfinite(self.vertices).all():
            raise ValueError("The parameter `mesh` has NaN or inf vertex coordinates (clean it with `clean_mesh`)")
        self.threads = resolve_threads(threads)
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
            self._scene = raycasting_scene([self])[0]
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


def as_mesh_sdf(mesh, threads=None) -> MeshSDF:
    """`mesh` if it is a `MeshSDF`, else the `MeshSDF` of a `trimesh.Trimesh` (TypeError for anything else)."""
    if not isinstance(mesh, MeshSDF) and not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"The parameter `mesh` must be a trimesh.Trimesh or an efem_np.geometry.MeshSDF; "
                        f"got {type(mesh).__name__}")
    return _as_sdf(mesh, threads)


def winding_number(mesh, points, *, beta: float = 2.0, threads=None) -> np.ndarray:
    """Generalised winding number of `points` with respect to `mesh`, (N,) float64.

    Parameters
    ----------
    mesh : trimesh.Trimesh or MeshSDF
    points : (N, 3) array_like
    beta : float
        Accuracy (> 1): a tree node is approximated beyond beta times its radius. 2 (the default,
        as in Barill et al.) errs far less than the sign threshold of 1/2; larger is more exact and
        slower; ``np.inf`` is the exact sum over all triangles (O(N F), for references).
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
