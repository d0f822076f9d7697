"""Rejection stage: mesh, pose, coverage S2, scale and orientation checks (docs/method.md §3.11).

For each active proposal, on its latest latent:

1. **Mesh**: the zero level set of the prior's SDF, coarse-to-fine marching cubes
   (`ShapePrior.mesh`, 32³ then refined to ``mesh_resolution``), in world coordinates with outward
   faces. The authors also simplify it to 5000 faces; that changes neither the surface samples'
   distribution nor the checks, so it is skipped. A proposal without a surface is rejected.
2. **Samples**: ``n_store`` area-weighted surface samples with their face normals.
3. **Pose** by codebook retrieval: candidates are the nearest codebook shapes by z_inv, by the
   rotation-invariant PCA projection of z_so3 and by both (``retrieval_k``, duplicates kept). Each
   candidate's rotation comes from the latent Procrustes problem
   ``max_R Σ_c ⟨z_obs,c, R z_db,c⟩`` solved by SVD, **with the determinant fixed to +1** (the
   authors' ``U Vᵀ`` may be a reflection, which is not a pose), then ``icp_iterations`` of
   rotation-only ICP (centroids matched, nearest neighbours by Open3D KD-trees, each update again
   reflection-safe). The candidate whose cloud, in canonical units, has the largest share of
   points matched within ``retrieval_inlier_th`` in both directions wins.
4. **Coverage S2**: the share of mesh samples with a neighbourhood scene point within
   ``coverage_sdf_th`` (canonical units: world distance × s_db / s_obs) whose normal is within
   ``coverage_angle_th`` of the face normal. (The authors' ``acos`` is unclamped and may give NaN;
   here the cosine is clamped.)
5. **Support share** and **planar share** (with ``support_share_th`` or ``planar_share_th``
   below 1; neither is the authors'): the share of the proposal's output mask that lies on the
   scene's support planes, and the share that lies on the mask's own largest plane (at the last
   rejection stage of an episode only).
6. **Checks**: in the posed canonical frame (prior axes, metres, origin at the latent centre),
   the largest radius about the up axis and the largest |height| must lie in ``scale_radial`` and
   ``scale_height``; the prior's up axis, posed, must make an angle within ``orientation_range``
   with the scene's up; the two shares must not exceed their thresholds.

The pose maps canonical (codebook) coordinates to the world: ``x_world = scale · R · x_can + t``
with ``scale = s_obs / s_db``. ``bbox_extents`` are the full side lengths (m) of the mesh samples
along the posed canonical axes (the authors store half extents).

The codebook's ``center`` used here is the encoder's predicted centre; the authors store only the
encoder offset there (a quirk that ICP's re-centring hides).
"""

from __future__ import annotations

import numpy as np

from .codebook import pca_basis
from ..geometry.neighbors import KnnIndex, nearest
from ..geometry.sampling import sample_surface
from .config import SolverConfig
from .proposals import Pool, Scene

__all__ = ["proper_procrustes", "retrieve", "reject_pool", "output_band", "output_mask", "support_share", "planar_share"]

_AXES = {"x": 0, "y": 1, "z": 2}


def proper_procrustes(w: np.ndarray) -> np.ndarray:
    """The rotation R (det +1) maximising trace(Rᵀ w) for a 3×3 correlation ``w = Σ a_i b_iᵀ``.

    R maps the b's onto the a's. Without the determinant fix this is the authors' ``U Vᵀ``.
    """
    u, _, vt = np.linalg.svd(np.asarray(w, dtype=np.float64))
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _knn(table: np.ndarray, query: np.ndarray, k: int) -> np.ndarray:
    """The k nearest rows of `table` to `query` (Euclidean, exact; ties by row order)."""
    if k <= 0:
        return np.zeros(0, np.int64)
    d = np.einsum("ij,ij->i", table - query, table - query)
    return np.argsort(d, kind="stable")[:k]


def retrieve(z_so3: np.ndarray, z_inv: np.ndarray, codebook: dict, k=(10, 3, 3)) -> np.ndarray:
    """Codebook candidates of one latent: k_inv by z_inv, k_so3 by PCA projection, k_joint by both."""
    _, proj, _ = pca_basis(np.asarray(z_so3, dtype=np.float64))
    db_proj = codebook["_proj_flat"]
    db_inv = codebook["_inv"]
    q_proj, q_inv = proj.reshape(-1), np.asarray(z_inv, dtype=np.float64)
    n = len(db_inv)
    return np.concatenate([_knn(db_inv, q_inv, min(k[0], n)), _knn(db_proj, q_proj, min(k[1], n)),
                           _knn(np.concatenate([db_proj, db_inv], axis=1), np.concatenate([q_proj, q_inv]),
                                min(k[2], n))])


def prepare_codebook(codebook: dict) -> dict:
    """The codebook with the float64 arrays retrieval needs, computed once."""
    cb = dict(codebook)
    cb["_inv"] = np.asarray(cb["z_inv"], dtype=np.float64)
    cb["_proj_flat"] = np.asarray(cb["z_so3_proj"], dtype=np.float64).reshape(len(cb["_inv"]), -1)
    cb["_z"] = np.asarray(cb["z_so3"], dtype=np.float64)
    cb["_pcl"] = np.asarray(cb["pcl"], dtype=np.float64)
    cb["_scale"] = np.asarray(cb["scale"], dtype=np.float64)
    cb["_center"] = np.asarray(cb["center"], dtype=np.float64).reshape(-1, 3)
    return cb


def pose_one(samples: np.ndarray, center: np.ndarray, z_so3, z_inv, s_obs: float, codebook: dict,
             cfg: SolverConfig, *, balanced_score: bool = False):
    """Pose of one proposal from its mesh samples (world): (R, t, scale, s_db, db_score, j).

    ``j`` is the codebook row that won, which also names the nearest training shape. The score is
    the authors' pooled fraction of points within the inlier distance, both directions together;
    `balanced_score` averages the two directions' fractions instead, which is the same when the
    stored cloud and the samples have equal sizes and weighs them equally when they do not.
    """
    pred = samples - center
    pred_centroid = pred.mean(axis=0)
    pred_c = pred - pred_centroid
    nearest_pred = KnnIndex(pred_c).nearest
    best = None
    z = np.asarray(z_so3, dtype=np.float64)
    for j in retrieve(z, z_inv, codebook, cfg.retrieval_k):
        rot = proper_procrustes(z.T @ codebook["_z"][j])
        s_db = float(codebook["_scale"][j])
        factor = s_obs / s_db
        db = codebook["_pcl"][j]
        db_centroid = db.mean(axis=0)
        src = (db - db_centroid) @ rot.T * factor
        for _ in range(cfg.icp_iterations):
            idx, _ = nearest_pred(src)
            step = proper_procrustes(pred_c[idx].T @ src)
            src = src @ step.T
            rot = step @ rot
        _, d_src = nearest_pred(src)
        _, d_pred = nearest(src, pred_c)
        th = cfg.retrieval_inlier_th * s_obs / s_db                     # canonical → world
        if balanced_score:
            score = 0.5 * (np.count_nonzero(d_src < th) / len(src) + np.count_nonzero(d_pred < th) / len(pred_c))
        else:
            score = (np.count_nonzero(d_src < th) + np.count_nonzero(d_pred < th)) / (len(src) + len(pred_c))
        if best is None or score > best[4]:
            translation = center + pred_centroid - factor * rot @ db_centroid
            best = (rot, translation, factor, s_db, score, int(j))
    return best


def _outside(name: str, value: float, bounds, unit: str) -> str:
    """"" if `value` lies in `bounds`, else what went wrong ("radial 0.092 m > 0.080")."""
    if not np.isfinite(value):
        return f"{name} not finite"
    if value < bounds[0]:
        return f"{name} {value:.3f}{unit} < {bounds[0]:.3f}"
    if value > bounds[1]:
        return f"{name} {value:.3f}{unit} > {bounds[1]:.3f}"
    return ""


PLANAR_ANGLE = 30.0
"""Degrees: a point of a mask lies on its plane only if its normal is this close to the plane's. A
board's normals agree to within the sensor's noise, while a mug's wall turns through every angle."""


def output_band(pool: Pool, cfg: SolverConfig, entries=slice(None)) -> np.ndarray:
    """Which support entries (all, or the slice `entries`) the latest E-step puts in the output mask:
    |sdf| < ``output_sdf_th`` and normal angle < ``output_normal_th``."""
    with np.errstate(invalid="ignore"):   # NaN where the E-step left a point unevaluated: outside
        return (np.abs(pool.sdf[entries]) < cfg.output_sdf_th) & (pool.deg[entries] < cfg.output_normal_th)


def output_mask(pool: Pool, k: int, cfg: SolverConfig) -> np.ndarray:
    """Scene indices of proposal `k`'s output mask, as the accept stage cuts it from the latest E-step."""
    rows = slice(pool.support.offsets[k], pool.support.offsets[k + 1])
    return pool.support.index[rows][output_band(pool, cfg, rows)]


def support_share(pool: Pool, k: int, on_support: np.ndarray, cfg: SolverConfig) -> float:
    """The share of proposal `k`'s output mask that lies on the support planes; 0 for an empty mask."""
    mask = output_mask(pool, k, cfg)
    return float(np.count_nonzero(on_support[mask])) / len(mask) if len(mask) else 0.0


def planar_share(scene: Scene, mask: np.ndarray, cfg: SolverConfig) -> float:
    """The share of the points `mask` (scene indices) on their own largest plane: within
    ``support_plane_distance`` of it, their normals within `PLANAR_ANGLE` of its normal."""
    from ..geometry import find_planes

    if len(mask) < 3:
        return 0.0
    on = find_planes(scene.points[mask], max_planes=1, distance=cfg.support_plane_distance, min_fraction=0.0,
                     always_first=True, normals=scene.normals[mask], max_angle=PLANAR_ANGLE)
    return float(np.count_nonzero(on)) / len(mask)


def reject_pool(scene: Scene, prior, codebook: dict, pool: Pool, cfg: SolverConfig,
                rng: np.random.Generator, on_support: np.ndarray | None = None,
                final: bool = True) -> tuple[Pool, np.ndarray]:
    """Meshes, poses and coverage of every proposal; returns (pool with ``extra``, keep mask).

    `on_support` ((N,) bool, the scene's support-plane points) is needed when ``support_share_th``
    is below 1, for the support-share check. The two share checks judge the output mask, so they
    run only where `final` is True (the solve's last rejection stage): after phase 1 a proposal's
    mask can still hold a ring of table or a piece of a neighbouring wall that phase 2 would shed.

    ``extra`` gains ``mesh`` (list of trimesh), ``rotation`` (K, 3, 3), ``translation`` (K, 3),
    ``scale`` (K,), ``bbox_extents`` (K, 3), ``coverage`` (K,), ``db_score`` (K,),
    ``codebook_index`` (K,), the winning codebook row (-1 where no mesh came out), and ``failed``
    (list of str): the checks each proposal failed, as "radial 0.092 m > 0.080" ("" where it passed).
    """
    k = len(pool)
    up_index = _AXES.get(str(prior.up_axis).lower().lstrip("+"), 2)
    extra = {"mesh": [], "rotation": np.tile(np.eye(3), (k, 1, 1)), "translation": np.zeros((k, 3)),
             "scale": np.zeros(k), "bbox_extents": np.zeros((k, 3)), "coverage": np.zeros(k),
             "db_score": np.zeros(k), "codebook_index": np.full(k, -1, dtype=np.int64), "failed": ["no surface"] * k}
    keep = np.zeros(k, dtype=bool)
    latent = pool.latent
    for i in range(k):
        one = latent[i]
        mesh = prior.mesh(one, resolution=cfg.reject_resolution, coarse=cfg.mesh_coarse)
        extra["mesh"].append(mesh)
        if len(mesh.faces) == 0 or not np.isfinite(mesh.vertices).all():
            continue
        samples, face_normals = sample_surface(mesh, cfg.n_store, rng)
        center = np.asarray(one.center[0], dtype=np.float64)
        s_obs = float(one.scale[0])
        rot, translation, factor, s_db, db_score, j_best = pose_one(samples, center, one.z_so3[0], one.z_inv[0], s_obs,
                                                            codebook, cfg)
        canon = (samples - center) @ rot                                 # canonical axes, metres
        extra["rotation"][i], extra["translation"][i], extra["scale"][i] = rot, translation, factor
        extra["db_score"][i], extra["codebook_index"][i] = db_score, j_best
        extra["bbox_extents"][i] = canon.max(axis=0) - canon.min(axis=0)
        nbr = pool.support.row(i)
        if len(nbr):
            idx, dist = nearest(scene.points[nbr], samples)
            cos = np.einsum("ij,ij->i", face_normals, scene.normals[nbr][idx])
            angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
            dist_can = dist * s_db / s_obs
            extra["coverage"][i] = np.mean((dist_can <= cfg.coverage_sdf_th) & (angle <= cfg.coverage_angle_th))
        radial_axes = [a for a in range(3) if a != up_index]
        radial = float(np.sqrt((canon[:, radial_axes] ** 2).sum(axis=1)).max())
        height = float(np.abs(canon[:, up_index]).max())
        up_world = rot[:, up_index]
        tilt = float(np.degrees(np.arccos(np.clip(up_world @ scene.up, -1.0, 1.0))))
        failed = [_outside(name, value, bounds, unit) for name, value, bounds, unit in
                  (("radial", radial, cfg.scale_radial, " m"), ("height", height, cfg.scale_height, " m"),
                   ("tilt", tilt, cfg.orientation_range, " deg"))]
        if final and cfg.support_share_th < 1 and pool.sdf is not None:
            if on_support is None:
                raise ValueError("reject_pool needs `on_support` when support_share_th < 1")
            share = support_share(pool, i, on_support, cfg)
            if share > cfg.support_share_th:
                failed.append(f"mask on support planes {share:.2f} > {cfg.support_share_th:.2f}")
        if final and cfg.planar_share_th < 1 and pool.sdf is not None:
            share = planar_share(scene, output_mask(pool, i, cfg), cfg)
            if share > cfg.planar_share_th:
                failed.append(f"mask on one plane {share:.2f} > {cfg.planar_share_th:.2f}")
        extra["failed"][i] = ", ".join(f for f in failed if f)
        keep[i] = not extra["failed"][i]
    pool.extra = extra
    return pool, keep
