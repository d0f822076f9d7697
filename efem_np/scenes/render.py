"""Scene rendering: camera rigs, depth noise, fusion, voxel downsampling and normals.

This mirrors the paper's real rig (four depth cameras at the corners of a table, the views fused
into one cloud) with the depth camera of `efem_np.geometry.camera`. Each pixel's ray records which
mesh it hit first, and that is the point's ground truth: an object's instance index, or background.
"""

from __future__ import annotations

import numpy as np

from .._validate import as_rng, check_scalar
from ..geometry.camera import depth_view
from ..geometry.sdf import raycasting_scene

__all__ = ["camera_rig", "room_rig", "scan_holes", "cast_views", "voxel_fuse", "oriented_normals", "render_scene"]


def camera_rig(kind: str, *, scale: float = 1.0, centre=(0.0, 0.0, 0.0), target_z: float = 0.05,
               jitter: float = 0.0, seed=None):
    """Camera positions and the points they look at.

    Parameters
    ----------
    kind : {"corners", "front"}
        ``corners``: four cameras at the table corners, 0.6 m up, looking at the middle (the
        paper's rig; at ``scale`` 1 the corners are at x = +-0.6, y = +-0.4 m). ``front``: four
        cameras on the -y side only, two low and two high, for a shelf open to -y.
    scale : float
        Multiplies the rig's size (chairs use about 3.3).
    centre : (3,) float
        Where the rig is centred (xy) and what it looks at.
    target_z : float
        Height of the point looked at, before scaling.
    jitter : float
        Standard deviation of a random offset of each camera, metres (before scaling).
    seed : int, np.random.Generator or None

    Returns
    -------
    eyes, targets : (4, 3) float64
    """
    rng = as_rng(seed)
    scale = check_scalar(scale, "scale", low=0, low_inclusive=False)
    if kind == "corners":
        eyes = np.array([[0.6, 0.4, 0.6], [0.6, -0.4, 0.6], [-0.6, 0.4, 0.6], [-0.6, -0.4, 0.6]])
        targets = np.tile([0.0, 0.0, target_z], (4, 1))
    elif kind == "front":
        eyes = np.array([[-0.3, -0.75, 0.12], [0.3, -0.75, 0.12], [-0.25, -0.75, 0.5], [0.25, -0.75, 0.5]])
        targets = np.tile([0.0, 0.0, target_z], (4, 1))
    else:
        raise ValueError(f"The parameter `kind` must be one of 'corners', 'front'; got {kind!r}")
    eyes = eyes + rng.normal(0.0, jitter, size=eyes.shape) if jitter else eyes
    c = np.asarray(centre, np.float64)
    return eyes * scale + c, targets * scale + c


def room_rig(room_half, rng, *, n_views: int = 12, inset: float = 0.4, height=(1.1, 1.7)):
    """Views from inside a room, as a handheld scan sweeps it: eyes spread along the walls, each
    looking across the room at a random point 0.2-0.9 m above the floor.

    Parameters
    ----------
    room_half : (2,) float
        Half the room's inner size in x and y (the room is centred on the origin).
    rng : np.random.Generator
    n_views : int
    inset : float
        Distance of the eyes from the walls, metres.
    height : (float, float)
        Range of the eyes' heights, metres.

    Returns
    -------
    eyes, targets : (n_views, 3) float64
    """
    hx, hy = (float(v) - inset for v in room_half)
    # evenly around the room's perimeter, with a random start, so every wall is seen from afar
    perimeter = 4 * (hx + hy)
    u = (rng.uniform(0, 1) + np.arange(n_views) / n_views) * perimeter
    eyes = np.empty((n_views, 3))
    for k, d in enumerate(u % perimeter):
        for x0, y0, dx, dy, length in ((-hx, -hy, 1, 0, 2 * hx), (hx, -hy, 0, 1, 2 * hy), (hx, hy, -1, 0, 2 * hx),
                                       (-hx, hy, 0, -1, 2 * hy)):
            if d <= length:
                eyes[k, :2] = (x0 + dx * d, y0 + dy * d)
                break
            d -= length
    eyes[:, 2] = rng.uniform(*height, size=n_views)
    targets = np.stack([rng.uniform(-0.7, 0.7, n_views) * hx, rng.uniform(-0.7, 0.7, n_views) * hy,
                        rng.uniform(0.2, 0.9, n_views)], axis=1)
    return eyes, targets


def scan_holes(points, rng, *, n=(4, 10), radius=(0.1, 0.35)):
    """Which points survive the holes of a real scan: balls around random scan points are cut out.

    Reconstructed scans miss what the sweep never covered (dark, shiny or occluded parts); a ball
    around a scan point also cuts into any object there, as such gaps do.

    Returns
    -------
    keep : (N,) bool
    """
    points = np.asarray(points, np.float64)
    keep = np.ones(len(points), bool)
    if not len(points):
        return keep
    for _ in range(int(rng.integers(n[0], n[1] + 1))):
        centre = points[int(rng.integers(len(points)))]
        keep &= np.linalg.norm(points - centre, axis=1) > rng.uniform(*radius)
    return keep


def cast_views(meshes, labels, eyes, targets, *, width: int = 640, height: int = 480, fov_deg: float = 70.0,
               noise: float = 0.0, seed=None):
    """Ray-cast one depth image per camera and turn every hit into a labelled 3D point.

    Parameters
    ----------
    meshes : list of trimesh.Trimesh
        The whole scene in world coordinates.
    labels : (len(meshes),) int
        The label each mesh gives its points (e.g. instance index, -1 for background).
    eyes, targets : (V, 3) float
        Camera positions and the points they look at (Z is up in the image).
    width, height : int
        Image size in pixels.
    fov_deg : float
        Horizontal field of view.
    noise : float
        Standard deviation of Gaussian depth noise, metres along the optical axis.
    seed : int, np.random.Generator or None

    Returns
    -------
    points : (M, 3) float64
    label : (M,) int64
    camera : (M,) int64
        Which camera saw each point.
    """
    rng = as_rng(seed)
    noise = check_scalar(noise, "noise", low=0)
    labels = np.asarray(labels, np.int64)
    scene, ids = raycasting_scene(meshes)
    lut = np.full(int(ids.max()) + 2 if len(ids) else 1, -1, np.int64)
    lut[ids] = labels
    pts_all, lab_all, cam_all = [], [], []
    for v, (eye, target) in enumerate(zip(np.asarray(eyes, np.float64), np.asarray(targets, np.float64))):
        forward = (target - eye) / np.linalg.norm(target - eye)
        up = (0.0, 0.0, 1.0) if abs(forward[2]) < 0.999 else (1.0, 0.0, 0.0)
        view = depth_view(scene, eye, target, width=width, height=height, fov_deg=fov_deg, up=up)
        d = view.rays[:, 3:].astype(np.float64)
        p = view.points
        if noise:
            # depth noise is along the optical axis; moving along the ray by eps / cos keeps the pixel
            u = d / np.linalg.norm(d, axis=1, keepdims=True)
            p += (rng.normal(0.0, noise, size=len(p)) / np.maximum(u @ forward, 0.2))[:, None] * u
        pts_all.append(p)
        lab_all.append(lut[view.geometry_ids])
        cam_all.append(np.full(len(p), v, np.int64))
    return np.concatenate(pts_all), np.concatenate(lab_all), np.concatenate(cam_all)


def _majority(group: np.ndarray, value: np.ndarray, n_groups: int) -> np.ndarray:
    """The most frequent `value` in each group (ties: the smallest value)."""
    vmin = int(value.min()) if len(value) else 0
    span = int(value.max()) - vmin + 1 if len(value) else 1
    pairs, counts = np.unique(group * span + (value - vmin), return_counts=True)
    g, val = pairs // span, pairs % span + vmin
    order = np.lexsort((val, -counts, g))  # per group: largest count first, then smallest value
    g, val = g[order], val[order]
    first = np.ones(len(g), bool)
    first[1:] = g[1:] != g[:-1]
    out = np.empty(n_groups, np.int64)
    out[g[first]] = val[first]
    return out


def voxel_fuse(points, label, camera, voxel: float):
    """Voxel-downsample fused views: one point per occupied voxel, at the mean of its points.

    A voxel takes the label and the camera most of its points have, so a voxel on a boundary
    between two objects goes to the one it mostly covers.

    Returns
    -------
    points : (M, 3) float64
    label, camera : (M,) int64
    """
    voxel = check_scalar(voxel, "voxel", low=0, low_inclusive=False)
    points = np.asarray(points, np.float64)
    key = np.floor(points / voxel).astype(np.int64)
    key -= key.min(axis=0)
    dims = key.max(axis=0) + 1
    code = (key[:, 0] * dims[1] + key[:, 1]) * dims[2] + key[:, 2]
    _, inv, counts = np.unique(code, return_inverse=True, return_counts=True)
    n = len(counts)
    mean = np.stack([np.bincount(inv, weights=points[:, k], minlength=n) for k in range(3)], axis=1) / counts[:, None]
    return mean, _majority(inv, np.asarray(label, np.int64), n), _majority(inv, np.asarray(camera, np.int64), n)


def oriented_normals(points, eyes_per_point, radius: float, max_nn: int = 30) -> np.ndarray:
    """Open3D normals (local plane fit), each flipped to face the camera that saw its point."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=float(radius), max_nn=int(max_nn)))
    n = np.asarray(pcd.normals, np.float64)
    flip = np.einsum("ij,ij->i", n, np.asarray(eyes_per_point) - points) < 0
    n[flip] *= -1
    return n


def render_scene(meshes, labels, eyes, targets, *, width: int = 640, height: int = 480, fov_deg: float = 70.0,
                 noise: float = 0.0015, voxel: float = 0.003, crop=None, normals: bool = True, seed=None) -> dict:
    """Views → fused, cropped, voxel-downsampled cloud with labels and camera-facing normals.

    Parameters
    ----------
    meshes, labels, eyes, targets, width, height, fov_deg, noise, seed
        As in `cast_views`.
    voxel : float
        Voxel size, metres.
    crop : ((3,), (3,)) or None
        Keep only points inside this axis-aligned box (the workspace), before downsampling.
    normals : bool
        Estimate normals (radius 4 voxels).

    Returns
    -------
    dict
        ``points`` (M, 3) float32, ``normals`` (M, 3) float32 (if `normals`), ``label`` (M,) int64,
        ``camera`` (M,) int64.
    """
    pts, lab, cam = cast_views(meshes, labels, eyes, targets, width=width, height=height, fov_deg=fov_deg,
                               noise=noise, seed=seed)
    if crop is not None:
        lo, hi = (np.asarray(c, np.float64) for c in crop)
        keep = np.all((pts >= lo) & (pts <= hi), axis=1)
        pts, lab, cam = pts[keep], lab[keep], cam[keep]
    if len(pts) == 0:
        raise ValueError("no camera sees anything: check the camera positions and the crop box")
    pts, lab, cam = voxel_fuse(pts, lab, cam, voxel)
    out = {"points": pts.astype(np.float32), "label": lab, "camera": cam}
    if normals:
        out["normals"] = oriented_normals(pts, np.asarray(eyes, np.float64)[cam],
                                          radius=max(4 * voxel, 1e-4)).astype(np.float32)
    return out
