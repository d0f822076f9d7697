"""Virtual depth cameras: one pinhole camera over Open3D's `RaycastingScene`, and the cameras
around a single object that make its partial views.

- `depth_view`: the camera. A pinhole at ``eye`` looking at ``target`` casts one ray per pixel;
  every ray that hits a surface gives the point ``origin + t_hit * direction``, with the ray, the
  mesh it hit and that triangle's normal. The scene generator (`efem_np.scenes.render`) fuses
  such views into scene clouds; `render_depth_views` below makes an object's views.
- `camera_positions` and `render_depth_views`: cameras spread over a band of the sphere around an
  object in its canonical frame, and the partial point clouds they see, the analogue of the
  authors' ``dep_pcl_{v}`` files (docs/method.md §2.1): the training inputs, and the views of a shape
  that the pictures and the tests reconstruct from.

Open3D is imported on first use.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .._parallel import resolve_threads
from .._validate import as_rng, check_range, check_scalar
from .sdf import as_mesh_sdf

__all__ = ["DepthView", "depth_view", "DEFAULT_ELEVATION_RANGE", "camera_positions", "render_depth_views"]


class DepthView(NamedTuple):
    """What one depth camera saw: one row per pixel whose ray hit a surface, in image order."""

    points: np.ndarray
    """(M, 3) hit points, in the `dtype` asked for."""
    rays: np.ndarray
    """(M, 6) float32: each hit's ray, origin and direction (not unit length; ``t_hit`` is in its units)."""
    geometry_ids: np.ndarray
    """(M,) int64: which mesh of the scene was hit (`raycasting_scene` gives each mesh's id)."""
    normals: np.ndarray
    """(M, 3) float32: the normal of the triangle hit, as its vertex order orients it."""


def depth_view(scene, eye, target, *, width: int, height: int, fov_deg: float, up=(0.0, 0.0, 1.0),
               dtype=np.float64, threads=None) -> DepthView:
    """Ray-cast one depth image of an Open3D scene and return its hits.

    Parameters
    ----------
    scene : open3d.t.geometry.RaycastingScene
        See `efem_np.geometry.raycasting_scene`.
    eye, target : (3,) float
        Where the camera is and the point it looks at (the image centre).
    width, height : int
        Image size in pixels.
    fov_deg : float
        Horizontal field of view, degrees.
    up : (3,) float
        The image's up direction; must not be parallel to ``target - eye``.
    dtype : float32 or float64
        The arithmetic of the hit points. float64 gives the exact point of each float32 ray and
        hit distance; float32 rounds on the way.
    threads : int, optional

    Returns
    -------
    DepthView
    """
    import open3d as o3d

    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        fov_deg=float(fov_deg), center=[float(x) for x in target], eye=[float(x) for x in eye],
        up=[float(x) for x in up], width_px=int(width), height_px=int(height)).numpy().reshape(-1, 6)
    res = scene.cast_rays(o3d.core.Tensor(rays), nthreads=resolve_threads(threads))
    t = res["t_hit"].numpy()
    hit = np.isfinite(t)
    rays = rays[hit]
    points = rays[:, :3].astype(dtype) + t[hit, None].astype(dtype) * rays[:, 3:].astype(dtype)
    return DepthView(points, rays, res["geometry_ids"].numpy()[hit].astype(np.int64),
                     res["primitive_normals"].numpy()[hit])


# ---------------------------------------------------------------------------------------------
# The views of one object

DEFAULT_ELEVATION_RANGE = (-30.0, 75.0)


def camera_positions(n_views: int = 12, *, distance_range=(1.6, 2.4), elevation_range=DEFAULT_ELEVATION_RANGE,
                     seed=None) -> np.ndarray:
    """Eye positions of `n_views` cameras around the origin, (n_views, 3) float64.

    The placement, since the authors' cameras are unknown (docs/method.md §6.4): elevations stratified
    uniformly in sin(elevation) over `elevation_range` (so the views are spread evenly over that
    band of the sphere, one per stratum, jittered within it), azimuths on a golden-angle spiral
    with a random start, distances uniform in `distance_range`. With the default band,
    -30 to 75 degrees, about two thirds of the views look down on the object (7-8 of 12), as a
    robot or a person sees objects on a table, and a third look from below the horizon (4-5 of 12),
    as in piles, on shelves or held up; the last 15 degrees around the top are left out, where the
    up vector degenerates (views from 60-75 degrees still show the inside of a mug or a bowl).
    The object frame is Z up.

    Parameters
    ----------
    n_views : int
    distance_range : (float, float)
        Distance from the origin, in canonical units (object longest side 1).
    elevation_range : (float, float)
        Degrees above the horizontal plane, within [-90, 90].
    seed : int, np.random.Generator or None
    """
    n_views = check_scalar(n_views, "n_views", kind=int, low=1)
    d_lo, d_hi = check_range(distance_range, "distance_range", low=0)
    e_lo, e_hi = check_range(elevation_range, "elevation_range", low=-90, high=90)
    rng = as_rng(seed)
    s_lo, s_hi = math.sin(math.radians(e_lo)), math.sin(math.radians(e_hi))
    z = s_lo + (np.arange(n_views) + rng.random(n_views)) / n_views * (s_hi - s_lo)
    golden = math.pi * (3 - math.sqrt(5))
    az = rng.random() * 2 * math.pi + golden * np.arange(n_views)
    dist = rng.uniform(d_lo, d_hi, n_views)
    horiz = np.sqrt(np.clip(1 - z * z, 0, None))
    return np.stack([horiz * np.cos(az), horiz * np.sin(az), z], axis=1) * dist[:, None]


def render_depth_views(mesh, n_views: int = 12, *, width: int = 160, height: int = 120, fov_deg: float = 60.0,
                       distance_range=(1.6, 2.4), elevation_range=DEFAULT_ELEVATION_RANGE, seed=None,
                       return_eyes: bool = False):
    """Partial point clouds of a mesh seen by virtual depth cameras looking at the origin.

    Each camera (see `camera_positions`) is a pinhole with a horizontal field of view `fov_deg`
    and ``width x height`` pixels, looking at the origin with Z up; its depth image is cast with
    Open3D's `RaycastingScene` and every pixel that hits the surface gives the point
    ``eye + t_hit * direction`` in the object frame, the analogue of the authors' ``dep_pcl_{v}``
    files (docs/method.md §2.1). With the defaults a unit-box object covers about a third of the image
    and each view holds a few thousand points (front surfaces only: a depth camera sees the
    first hit).

    Parameters
    ----------
    mesh : trimesh.Trimesh or MeshSDF
        In the canonical frame.
    n_views : int
    width, height : int
        Image size in pixels.
    fov_deg : float
        Horizontal field of view, degrees.
    distance_range, elevation_range : (float, float)
        See `camera_positions`.
    seed : int, np.random.Generator or None
    return_eyes : bool
        Also return the (n_views, 3) camera positions.

    Returns
    -------
    views : list of (n_i, 3) float32
    eyes : (n_views, 3) float64, only with `return_eyes`
    """
    sdf = as_mesh_sdf(mesh)
    width = check_scalar(width, "width", kind=int, low=1)
    height = check_scalar(height, "height", kind=int, low=1)
    fov_deg = check_scalar(fov_deg, "fov_deg", low=0, high=180, low_inclusive=False, high_inclusive=False)
    eyes = camera_positions(n_views, distance_range=distance_range, elevation_range=elevation_range, seed=seed)
    views = []
    for eye in eyes:
        # the up vector must not be parallel to the viewing direction; elevation_range may reach the poles
        horiz = math.hypot(eye[0], eye[1])
        up = (0.0, 0.0, 1.0) if horiz > 1e-6 * np.linalg.norm(eye) else (1.0, 0.0, 0.0)
        view = depth_view(sdf.scene, eye, (0.0, 0.0, 0.0), width=width, height=height, fov_deg=fov_deg, up=up,
                          threads=sdf.threads)
        views.append(view.points.astype(np.float32))
    return (views, eyes) if return_eyes else views
