"""Test fixtures for the solver: an analytic sphere "prior" and scenes of spheres on a table.

`SphereFitPrior` is a real `ShapePrior` (the real packed decoder, mesh extraction and encoder code
paths run) whose decoder weights are set so that sdf(q) = ‖q‖ − 0.5 (a sphere of diameter
1 in canonical units, like a shape normalised to a unit box), and whose `encode` replaces the
random encoder's centre and scale by an algebraic least-squares sphere fit of the input. The
random encoder still supplies z_so3 and z_inv, so codebook retrieval and Procrustes run on
SIM(3)-equivariant codes. Everything is exactly similarity-equivariant up to rounding, which the
equivariance tests rely on.
"""

from __future__ import annotations

import numpy as np

from efem_np.solver.codebook import codebook_arrays, pca_basis
from efem_np.config import NetworkConfig
from efem_np.nn import Latent, random_parameters
from efem_np.nn.weights import load_weights, save_weights
from efem_np.prior import ShapePrior

SMALL = NetworkConfig(feat_dims=(8, 8, 16, 16, 32, 32, 64), c_dim=32, center_hidden=16,
                      decoder_hidden=32, decoder_blocks=2, n_points=256, num_knn=8)
RADIUS = 0.5   # canonical radius of the sphere decoder


def fit_sphere(points: np.ndarray):
    """Algebraic least-squares sphere of each cloud (B, N, 3) → centres (B, 3), radii (B,)."""
    p = np.asarray(points, dtype=np.float64)
    mean = p.mean(axis=1, keepdims=True)
    q = p - mean
    spread = np.sqrt((q ** 2).sum(axis=2).mean(axis=1))                      # (B,)
    # one point repeated has no spread: radius 0, as the real encoder gives scale 0 there
    qn = q / np.where(spread > 0, spread, 1.0)[:, None, None]
    a = np.concatenate([2 * qn, np.ones(qn.shape[:2] + (1,))], axis=2)       # |q|² = 2 q·c + d
    b = (qn ** 2).sum(axis=2)
    centres, radii = np.zeros((len(p), 3)), np.zeros(len(p))
    for i in range(len(p)):
        sol, *_ = np.linalg.lstsq(a[i], b[i], rcond=None)
        c, d = sol[:3], sol[3]
        r2 = d + c @ c
        r = np.sqrt(r2) if r2 > 0 else 1.0
        # A flat patch fits a huge sphere; cap it so that the grid of its mesh stays finite.
        if not np.isfinite(r) or r > 100:
            c, r = np.zeros(3), 1.0
        centres[i], radii[i] = mean[i, 0] + c * spread[i], r * spread[i]
    return centres, radii


class SphereFitPrior(ShapePrior):
    """Sphere decoder + sphere-fit centre and scale (see the module docstring)."""

    def encode(self, points):
        pts = np.asarray(points, dtype=np.float64)
        single = pts.ndim == 2
        if single:
            pts = pts[None]
        lat = self.encoder(pts)
        centres, radii = fit_sphere(pts)
        return Latent(lat.z_so3, lat.z_inv, (radii / RADIUS).astype(np.float32), centres.astype(np.float32))


def sphere_params(seed=0):
    p = random_parameters(SMALL, seed=seed)
    for k in p:
        if k.startswith("decoder."):
            p[k] = np.zeros_like(p[k])
    # One hidden unit carries ‖q‖ + 0.5 (always positive, so no ReLU kink sits on the surface,
    # where points lying exactly on the sphere would get a zero gradient); fc_out subtracts 1.
    c = SMALL.c_dim
    p["decoder.fc_in.weight"][0, c] = 1.0
    p["decoder.fc_in.bias"][0] = 1.0 - RADIUS
    p["decoder.fc_out.weight"][0, 0] = 1.0
    p["decoder.fc_out.bias"][0] = -1.0
    return p


def sphere_surface(n, rng, radius=RADIUS):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return radius * v


def make_sphere_prior(tmp_path, n_codebook=6, n_store=2000, seed=0, category="sphere") -> SphereFitPrior:
    """A sphere prior with a small codebook of full canonical spheres (as the real codebooks hold
    full training surfaces: ICP matches centroids, so a partial codebook cloud would shift poses)."""
    params = sphere_params(seed)
    path = save_weights(tmp_path / f"{category}.npz", params, SMALL, categories=[category], up_axis="z")
    base = SphereFitPrior(load_weights(path))
    rng = np.random.default_rng(seed)
    clouds = []
    for i in range(n_codebook):
        clouds.append(sphere_surface(n_store, rng))
    fewer = np.stack([c[rng.integers(0, len(c), SMALL.n_points)] for c in clouds])
    lat = base.encode(fewer)
    basis, proj, var = pca_basis(lat.z_so3)
    cb = {"z_so3": lat.z_so3, "z_inv": lat.z_inv, "scale": lat.scale, "center": lat.center,
          "center_offset": np.zeros((n_codebook, 3), np.float32),
          "z_so3_basis": basis.astype(np.float32), "z_so3_proj": proj.astype(np.float32),
          "z_so3_var": var.astype(np.float32),
          "bbox": np.full((n_codebook, 3), RADIUS, np.float32), "bbox_c": np.zeros((n_codebook, 3), np.float32),
          "pcl": np.stack(clouds).astype(np.float16), "names": np.array([f"{category}{i}" for i in range(n_codebook)]),
          "meta": {"n_store": n_store, "category": category}}
    path = save_weights(tmp_path / f"{category}.npz", params, SMALL, categories=[category], up_axis="z",
                        extra_arrays=codebook_arrays(cb))
    return SphereFitPrior(load_weights(path))


def sphere_scene(centres, radius=0.05, spacing=0.004, table=0.3, seed=0, noise=0.0):
    """Spheres resting on the table z = 0, seen from above (points with z > 0.2 r).

    Returns points (N, 3) float32, normals (N, 3) float32 (outward), instance (N,) int32.
    """
    rng = np.random.default_rng(seed)
    centres = np.asarray(centres, dtype=np.float64)
    axis = np.arange(-table, table, spacing)
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    plane = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    plane[:, :2] += rng.uniform(-0.3, 0.3, size=(len(plane), 2)) * spacing
    under = np.zeros(len(plane), bool)
    for c in centres:
        under |= np.linalg.norm(plane[:, :2] - c[:2], axis=1) < radius * 0.6
    plane = plane[~under]
    pts, nrm, inst = [plane], [np.tile([0.0, 0.0, 1.0], (len(plane), 1))], [np.full(len(plane), -1)]
    n_sphere = int(4 * np.pi * radius ** 2 / spacing ** 2)
    for k, c in enumerate(centres):
        d = sphere_surface(n_sphere, rng, 1.0)
        d = d[d[:, 2] > -0.8]
        pts.append(c + radius * d)
        nrm.append(d)
        inst.append(np.full(len(d), k))
    points = np.concatenate(pts)
    if noise:
        points = points + rng.normal(scale=noise, size=points.shape)
    return points.astype(np.float32), np.concatenate(nrm).astype(np.float32), np.concatenate(inst).astype(np.int32)


THREE_SPHERES = [(-0.15, -0.1, 0.05), (0.12, -0.05, 0.05), (0.0, 0.15, 0.05)]
