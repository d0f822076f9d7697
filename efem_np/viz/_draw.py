"""Drawing primitives in an orthographic view: colours, points, shaded meshes, boxes."""

from __future__ import annotations

import numpy as np

GREY = (0.72, 0.72, 0.72)
MESH_ALPHA = 0.55


def palette():
    """Instance colours: the tab20 cycle of `Segmentation.to_open3d` (same colour per instance)."""
    from ..segmentation import INSTANCE_COLOURS

    return np.asarray(INSTANCE_COLOURS, np.float64) / 255.0


def label_colours(labels):
    pal = palette()
    labels = np.asarray(labels)
    out = np.tile(np.asarray(GREY), (len(labels), 1))
    fg = labels >= 0
    out[fg] = pal[labels[fg] % len(pal)]
    return out


def subsample(n, max_points, seed):
    if max_points is None or n <= max_points:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, int(max_points), replace=False))


def check_max_points(max_points):
    from .._validate import check_scalar

    if max_points is not None:
        check_scalar(max_points, "max_points", kind=int, low=1)


def draw_points(ax, pts, colours, basis, size, background=None):
    """Points far to near; `background` (bool per point) ones drawn at half size under the others."""
    right, up, toward = basis
    order = np.argsort(pts @ toward, kind="stable")          # far first
    sizes = np.full(len(pts), float(size))
    if background is not None:
        sizes[np.asarray(background, bool)] *= 0.5
    p = pts[order]
    ax.scatter(p @ right, p @ up, c=colours[order], s=sizes[order], linewidths=0, rasterized=True)


def draw_mesh(ax, mesh, basis, colour, *, alpha=MESH_ALPHA, max_faces=None, zorder=2, edges=False):
    """A Lambert-shaded mesh in an orthographic view (painter's algorithm, back faces culled)."""
    from matplotlib.collections import PolyCollection

    right, up, toward = basis
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    if len(f) == 0 or len(v) == 0:
        return
    if max_faces is not None and len(f) > max_faces:
        v, f = decimate(v, f, max_faces)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1)
    ok = length > 0
    tri, n = tri[ok], n[ok] / length[ok, None]
    facing = n @ toward
    front = facing > 0                                          # outward faces towards the camera
    tri, n = tri[front], n[front]
    if not len(tri):
        return
    light = 0.6 * np.array([0.35, -0.25, 0.9]) + 0.4 * toward
    light /= np.linalg.norm(light)
    shade = 0.35 + 0.65 * np.clip(n @ light, 0.0, 1.0)
    order = np.argsort((tri @ toward).mean(axis=1))             # far to near
    tri, shade = tri[order], shade[order]
    xy = np.stack([tri @ right, tri @ up], axis=-1)
    rgb = np.clip(np.asarray(colour)[None, :] * shade[:, None] + 0.12 * shade[:, None], 0.0, 1.0)
    rgba = np.concatenate([rgb, np.full((len(rgb), 1), alpha)], axis=1)
    # opaque meshes get edges in their face colour, which hides the antialiasing seams between triangles
    ax.add_collection(PolyCollection(xy, facecolors=rgba, edgecolors=rgba if edges else "none",
                                     linewidths=0.3 if edges else 0, zorder=zorder, rasterized=True))


def decimate(v, f, max_faces):
    """At most `max_faces` faces by quadric decimation (Open3D); the mesh unchanged without Open3D."""
    try:
        import open3d as o3d
    except ImportError:
        return v, f
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32)))
    m = m.simplify_quadric_decimation(target_number_of_triangles=int(max_faces))
    return np.asarray(m.vertices, np.float64), np.asarray(m.triangles, np.int64)


BOX_EDGES = [(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)]


def draw_box(ax, corners, basis, colour, zorder=3):
    right, up, _ = basis
    u, v = corners @ right, corners @ up
    for a, b in BOX_EDGES:
        ax.plot([u[a], u[b]], [v[a], v[b]], color=colour, linewidth=1.0, zorder=zorder)



def default_point_size(n_shown, panels=1):
    return float(np.clip(12000.0 / max(n_shown, 1), 0.15, 6.0)) / max(1, panels) ** 0.5
