"""Geometry: meshes in, signed distances, surface samples, depth cameras, point clouds out.

- `mesh`: reading mesh files and folders, cleaning, the canonical frame, `check_mesh`;
- `sdf`: `MeshSDF`, the robust signed distance and the fast winding number, Open3D ray scenes;
- `sampling`: the one seeded surface sampler;
- `camera`: the one pinhole depth camera, and the views around an object;
- `surface`: marching cubes of a signed distance function, coarse to fine;
- `planes`: a scene's dominant planes;
- `pointcloud`: point spacing, surface density, normals, voxel downsampling;
- `neighbors`: every nearest-neighbour and radius search, and connected components, over Open3D.

The names below are importable from here; each module is imported when one of its names is first
used, so that ``import efem_np`` stays light (trimesh, Numba's winding-number kernels and
scikit-image load only when needed).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "mesh": ("SUPPORTED_EXTENSIONS", "MeshReadError", "read_mesh", "find_meshes", "clean_mesh", "normalize_mesh",
             "up_axis_rotation", "check_mesh", "load_mesh_folder"),
    "sdf": ("SIGN_METHODS", "MeshSDF", "as_mesh_sdf", "winding_number", "robust_signed_distance",
            "check_sign_method", "raycasting_scene"),
    "sampling": ("sample_surface", "FACE_PICKS"),
    "camera": ("DepthView", "depth_view", "DEFAULT_ELEVATION_RANGE", "camera_positions", "render_depth_views"),
    "surface": ("extract_surface",),
    "planes": ("find_planes",),
    "pointcloud": ("point_spacing", "surface_density", "NORMALS_METHOD", "estimate_normals", "downsample"),
    "neighbors": ("KnnIndex", "nearest", "RadiusIndex", "BallIndex", "connected_components"),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
