"""Open3D's offscreen renderer: whether it works here (a subprocess probe), and rendering in a child process.

Filament needs a Vulkan driver on Linux, and a broken driver may abort or hang the process that
uses it, so both the probe and the rendering run in a child process.
"""

from __future__ import annotations

import functools
import os

import numpy as np

from ._draw import BOX_EDGES, MESH_ALPHA

RENDERERS = ("auto", "open3d", "matplotlib")
"""The values of ``renderer=`` of `efem_np.viz.plot_segmentation` (see `efem_np.viz.scene`)."""

_PROBE = ("import open3d as o3d\n"
          "r = o3d.visualization.rendering.OffscreenRenderer(16, 16)\n"
          "r.render_to_image()\n"
          "print('efem-np-offscreen-ok')\n")


def _vulkan_loadable() -> bool:
    """Whether the Vulkan loader can be opened (Open3D's renderer needs it on Linux)."""
    import ctypes

    for name in ("libvulkan.so.1", "libvulkan.so"):
        try:
            ctypes.CDLL(name)
            return True
        except OSError:
            continue
    return False


@functools.lru_cache(maxsize=1)
def probe() -> str:
    """'gpu', 'software' (a CPU Vulkan driver such as Mesa's lavapipe) or 'none'."""
    import subprocess
    import sys

    if sys.platform.startswith("linux") and not _vulkan_loadable():
        return "none"
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired):
        return "none"
    if done.returncode != 0 or "efem-np-offscreen-ok" not in done.stdout:
        return "none"
    text = (done.stdout + done.stderr).lower()
    return "software" if ("software device" in text or "llvmpipe" in text) else "gpu"


def offscreen_available() -> bool:
    """Whether Open3D's `OffscreenRenderer` works here (checked once per process, in a subprocess).

    On Linux it needs the Vulkan loader (``libvulkan.so.1``) and a driver (a GPU's, or Mesa's
    software ``lavapipe``); when the loader is missing the answer is False at once. Otherwise a
    16 × 16 render is tried in a child process (a broken driver may abort a process, so never in
    this one).

    Returns
    -------
    bool
    """
    return probe() != "none"


def pick_renderer(renderer) -> str:
    """The renderer ``renderer=`` asks for: ``auto`` resolved (`EFEM_NP_RENDERER`, else the probe)."""
    from .._validate import check_choice

    check_choice(renderer, "renderer", RENDERERS)
    if renderer == "auto":
        env = os.environ.get("EFEM_NP_RENDERER", "").strip().lower()
        if env:
            if env not in ("open3d", "matplotlib"):
                raise ValueError(f"EFEM_NP_RENDERER must be 'open3d' or 'matplotlib'; got {env!r}")
            return env
        # a software Vulkan driver renders several meshes far slower than matplotlib draws them
        return "open3d" if probe() == "gpu" else "matplotlib"
    if renderer == "open3d" and not offscreen_available():
        raise RuntimeError("renderer='open3d' needs Open3D's OffscreenRenderer, which does not work here (no Vulkan "
                           "driver: on Debian, apt-get install libvulkan1 mesa-vulkan-drivers); use "
                           "renderer='matplotlib' or 'auto'")
    return renderer


def render_views(path_in: str, path_out: str) -> None:
    """Child-process side of `render`: one renderer, the geometry added once, one image per view."""
    import open3d as o3d

    rendering = o3d.visualization.rendering
    with np.load(path_in) as z:
        d = {k: z[k] for k in z.files}
    size = int(d["size"])
    r = rendering.OffscreenRenderer(size, size)
    r.scene.set_background([1.0, 1.0, 1.0, 1.0])
    r.scene.view.set_post_processing(False)     # no tone mapping: white stays white, colours stay ours
    r.scene.scene.set_sun_light([-0.35, 0.25, -0.9], [1.0, 1.0, 1.0], 90000)
    r.scene.scene.enable_sun_light(True)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(d["points"].astype(np.float64)))
    pcd.colors = o3d.utility.Vector3dVector(np.clip(d["colours"], 0, 1).astype(np.float64))
    mat = rendering.MaterialRecord()
    mat.shader = "defaultUnlit"
    mat.point_size = float(d["point_size"])
    r.scene.add_geometry("points", pcd, mat)
    vo, fo = d["vertex_offsets"], d["face_offsets"]
    for k in range(len(vo) - 1):
        v, f = d["vertices"][vo[k]:vo[k + 1]], d["faces"][fo[k]:fo[k + 1]]
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v.astype(np.float64)),
                                      o3d.utility.Vector3iVector(f.astype(np.int32)))
        m.compute_vertex_normals()
        mm = rendering.MaterialRecord()
        mm.shader = "defaultLitTransparency"
        mm.base_color = [*map(float, d["mesh_colours"][k][:3]), MESH_ALPHA]
        r.scene.add_geometry(f"mesh{k}", m, mm)
    for k, (corners, colour) in enumerate(zip(d["boxes"], d["box_colours"])):
        ls = o3d.geometry.LineSet(o3d.utility.Vector3dVector(corners.astype(np.float64)),
                                  o3d.utility.Vector2iVector(BOX_EDGES))
        ls.paint_uniform_color([float(c) for c in colour[:3]])
        lm = rendering.MaterialRecord()
        lm.shader = "unlitLine"
        lm.line_width = 1.5
        r.scene.add_geometry(f"box{k}", ls, lm)
    everything = np.concatenate([d["points"], d["vertices"], d["boxes"].reshape(-1, 3)])
    images = []
    for (right, up, toward), extent in zip(d["bases"], d["extents"]):
        depth = everything @ toward
        span = float(depth.max() - depth.min()) + 1.0
        u0, u1, v0, v1 = extent
        cu, cv = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
        centre = cu * right + cv * up + float(depth.mean()) * toward
        r.scene.camera.look_at(centre, centre + span * toward, up)
        r.scene.camera.set_projection(rendering.Camera.Projection.Ortho, u0 - cu, u1 - cu, v0 - cv, v1 - cv,
                                      0.01, 3 * span)
        images.append(np.asarray(r.render_to_image()))
    np.savez(path_out, images=np.stack(images))


def render(pts, colours, meshes, mesh_colours, boxes, box_colours, views, *, size=800, point_size=2.0,
           timeout=120.0):
    """(V, size, size, 3) uint8 images of the scene, one per (basis, square extent) of `views`.

    Filament runs in a child process: a driver problem (it may crash or hang a process, as on
    degenerate geometry) then costs that process only, and reads as a RuntimeError here.
    """
    import subprocess
    import sys
    import tempfile

    meshes = [m for m in meshes if len(m.faces)]
    with tempfile.TemporaryDirectory(prefix="efem-np-render-") as tmp:
        src, dst = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        vs = [np.asarray(m.vertices, np.float32).reshape(-1, 3) for m in meshes]
        fs = [np.asarray(m.faces, np.int32).reshape(-1, 3) for m in meshes]
        np.savez(src, points=np.asarray(pts, np.float32), colours=np.asarray(colours, np.float32),
                 vertices=np.concatenate(vs) if vs else np.zeros((0, 3), np.float32),
                 faces=np.concatenate(fs) if fs else np.zeros((0, 3), np.int32),
                 vertex_offsets=np.cumsum([0] + [len(v) for v in vs]), face_offsets=np.cumsum([0] + [len(f) for f in fs]),
                 mesh_colours=np.asarray(mesh_colours[:len(meshes)], np.float64).reshape(-1, 3),
                 boxes=np.asarray(boxes, np.float64).reshape(-1, 8, 3),
                 box_colours=np.asarray(box_colours, np.float64).reshape(-1, 3),
                 bases=np.array([np.stack(b) for b, _ in views]), extents=np.array([e for _, e in views]),
                 size=int(size), point_size=float(point_size))
        code = f"from efem_np.viz._offscreen import render_views; render_views({src!r}, {dst!r})"
        try:
            done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"Open3D's OffscreenRenderer did not finish within {timeout:.0f} s") from None
        if done.returncode != 0 or not os.path.exists(dst):
            tail = " ".join(done.stderr.strip().splitlines()[-2:]) or f"exit code {done.returncode}"
            raise RuntimeError(f"Open3D's OffscreenRenderer failed: {tail}")
        with np.load(dst) as z:
            return z["images"]
