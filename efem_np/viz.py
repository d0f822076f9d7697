"""Pictures of segmentations, EM runs, evaluations and priors: matplotlib figures and PNG files.

    >>> from efem_np import viz
    >>> fig = viz.plot_segmentation(seg, path="scene.png")         # instances, meshes, boxes, scores
    >>> seg, trace = viz.trace_segment("scene.npz", priors=("mug",), seed=0)
    >>> fig = viz.plot_em_steps(trace, seg)                          # initial crops ... final
    >>> fig = viz.plot_pr_curves({"efem_np": res, "DBSCAN": res_db})  # evaluate(..., curves=True)
    >>> fig = viz.plot_prior_sheet("mug", n=8)                       # reconstructions of held-out shapes

Every ``plot_*`` function returns a `matplotlib.figure.Figure` (shown inline in a notebook after
``%matplotlib inline``; no pyplot state is created) and, with ``path=``, also writes it as a PNG
(atomically, `efem_np.io.atomic_write`).

Renderers (``renderer=`` of `plot_segmentation`):

- ``"open3d"``: Open3D's `OffscreenRenderer` (Filament). On Linux it needs a Vulkan driver (a
  GPU's, or Mesa's software one: Debian ``libvulkan1`` + ``mesa-vulkan-drivers``), which headless
  servers and containers usually lack.
- ``"matplotlib"``: an orthographic projection drawn with matplotlib: points as a scatter, far
  to near; meshes as Lambert-shaded, back-face-culled triangles, half transparent, over the
  points; oriented boxes as lines. It runs everywhere.
- ``"auto"`` (default): ``open3d`` when `offscreen_available()` on a GPU's driver, else
  ``matplotlib`` (Mesa's software Vulkan driver, lavapipe, works but takes minutes for a scene
  with several meshes). The environment variable ``EFEM_NP_RENDERER`` (``open3d`` or
  ``matplotlib``) overrides ``auto``. Open3D renders in a child process; if it fails there,
  ``auto`` warns and draws with matplotlib.

Views are ``"oblique"`` (azimuth −60°, elevation 30°), ``"top"``, ``"front"`` (from −y), ``"side"``
(from +x), or an ``(azimuth, elevation)`` pair in degrees, for a scene with Z up.

`trace_segment` records the solver's intermediate proposal pools (initial crops, E-steps, removals,
rejection) through `segment`'s read-only ``callback``. It does not change the result (same inputs and
seed give the same `Segmentation`), and several traces may run at once in different threads.
"""

from __future__ import annotations

import functools
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["RENDERERS", "VIEWS", "offscreen_available", "save_png", "plot_segmentation", "EMStage", "EMTrace",
           "trace_segment", "plot_em_steps", "plot_pr_curves", "plot_prior_sheet"]

RENDERERS = ("auto", "open3d", "matplotlib")
"""The values of ``renderer=`` (see the module docstring)."""

VIEWS = {"oblique": (-60.0, 30.0), "top": (-90.0, 90.0), "front": (-90.0, 0.0), "side": (0.0, 0.0)}
"""Named views: (azimuth, elevation) in degrees, Z up."""

_GREY = (0.72, 0.72, 0.72)
_MESH_ALPHA = 0.55


# -- helpers -----------------------------------------------------------------------------------------

def _figure(figsize, dpi=100):
    # A bare Figure, not pyplot's: no global state, no backend switch (savefig renders with Agg
    # on any machine), and a notebook shows it once, as the cell's value.
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, dpi=dpi)


def save_png(fig, path, *, dpi=None) -> Path:
    """Write a matplotlib figure as a PNG, atomically.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : str or path-like
        Must end in ``.png``; its folder must exist.
    dpi : float, optional
        Default: the figure's.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    from .io import atomic_write

    p = Path(os.fspath(path))
    if p.suffix.lower() != ".png":
        raise ValueError(f"The parameter `path` must be a .png file; got {str(p)!r}")
    if not p.parent.is_dir():
        raise FileNotFoundError(f"The parameter `path` must be in an existing folder; {str(p.parent)!r} does not exist")
    with atomic_write(p) as f:
        fig.savefig(f, format="png", dpi=dpi)
    return p


def _maybe_save(fig, path):
    if path is not None:
        save_png(fig, path)
    return fig


def _check_path(path):
    """Fail early (before the work) on a bad `path`."""
    if path is None:
        return
    p = Path(os.fspath(path))
    if p.suffix.lower() != ".png":
        raise ValueError(f"The parameter `path` must be a .png file; got {str(p)!r}")
    if not p.parent.is_dir():
        raise FileNotFoundError(f"The parameter `path` must be in an existing folder; {str(p.parent)!r} does not exist")


def _view(view, name="view"):
    if isinstance(view, str):
        if view not in VIEWS:
            raise ValueError(f"The parameter `{name}` must be one of {', '.join(map(repr, VIEWS))} or an "
                             f"(azimuth, elevation) pair in degrees; got {view!r}")
        return view, VIEWS[view]
    try:
        az, el = (float(v) for v in view)
    except (TypeError, ValueError):
        raise ValueError(f"The parameter `{name}` must be one of {', '.join(map(repr, VIEWS))} or an "
                         f"(azimuth, elevation) pair in degrees; got {view!r}") from None
    if not (math.isfinite(az) and math.isfinite(el) and -90.0 <= el <= 90.0):
        raise ValueError(f"The parameter `{name}` must have a finite azimuth and an elevation in [-90, 90]; got {view!r}")
    return f"az {az:g}, el {el:g}", (az, el)


def _basis(azimuth: float, elevation: float):
    """(right, up, towards the camera) unit vectors of an orthographic camera, Z up."""
    az, el = math.radians(azimuth), math.radians(elevation)
    toward = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.array([-math.sin(az), math.cos(az), 0.0])
    up = np.cross(toward, right)
    return right, up / np.linalg.norm(up), toward


def _palette():
    """Instance colours: the tab20 cycle of `Segmentation.to_open3d` (same colour per instance)."""
    from .segmentation import _TAB20

    return np.asarray(_TAB20, np.float64) / 255.0


def _label_colours(labels):
    pal = _palette()
    labels = np.asarray(labels)
    out = np.tile(np.asarray(_GREY), (len(labels), 1))
    fg = labels >= 0
    out[fg] = pal[labels[fg] % len(pal)]
    return out


def _proposal_colours(ids):
    """Distinct, repeatable colours for many proposals (golden-ratio hues by proposal id)."""
    from matplotlib.colors import hsv_to_rgb

    ids = np.asarray(ids, np.float64)
    hsv = np.stack([(ids * 0.6180339887) % 1.0, 0.55 + 0.4 * ((ids * 0.3819660113) % 1.0),
                    0.6 + 0.35 * ((ids * 0.7548776662) % 1.0)], axis=1)
    return hsv_to_rgb(hsv)


def _subsample(n, max_points, seed):
    if max_points is None or n <= max_points:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, int(max_points), replace=False))


def _check_max_points(max_points):
    from ._validate import check_scalar

    if max_points is not None:
        check_scalar(max_points, "max_points", kind=int, low=1)


def _draw_points(ax, pts, colours, basis, size, background=None):
    """Points far to near; `background` (bool per point) ones drawn at half size under the others."""
    right, up, toward = basis
    order = np.argsort(pts @ toward, kind="stable")          # far first
    sizes = np.full(len(pts), float(size))
    if background is not None:
        sizes[np.asarray(background, bool)] *= 0.5
    p = pts[order]
    ax.scatter(p @ right, p @ up, c=colours[order], s=sizes[order], linewidths=0, rasterized=True)


def _draw_mesh(ax, mesh, basis, colour, *, alpha=_MESH_ALPHA, max_faces=None, zorder=2, edges=False):
    """A Lambert-shaded mesh in an orthographic view (painter's algorithm, back faces culled)."""
    from matplotlib.collections import PolyCollection

    right, up, toward = basis
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    if len(f) == 0 or len(v) == 0:
        return
    if max_faces is not None and len(f) > max_faces:
        v, f = _decimate(v, f, max_faces)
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


def _decimate(v, f, max_faces):
    """At most `max_faces` faces by quadric decimation (Open3D); the mesh unchanged without Open3D."""
    try:
        import open3d as o3d
    except ImportError:
        return v, f
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32)))
    m = m.simplify_quadric_decimation(target_number_of_triangles=int(max_faces))
    return np.asarray(m.vertices, np.float64), np.asarray(m.triangles, np.int64)


_BOX_EDGES = [(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)]


def _box_corners(rotation, centre, extents):
    """(8, 3) corners of the box with axes ``rotation[:, j]``, full side lengths `extents`."""
    signs = np.array([[i, j, k] for i in (-0.5, 0.5) for j in (-0.5, 0.5) for k in (-0.5, 0.5)])
    return centre + (signs * extents) @ np.asarray(rotation).T


def _instance_boxes(rotations, translations, extents, meshes, masks, points):
    """Oriented boxes (K, 8, 3): axes and sizes from the result; centres from the mesh (or the mask)."""
    out = []
    for k in range(len(rotations)):
        r = np.asarray(rotations[k], np.float64)
        centre = np.asarray(translations[k], np.float64)
        source = None
        if meshes is not None and k < len(meshes) and len(meshes[k].vertices):
            source = np.asarray(meshes[k].vertices, np.float64)
        elif masks is not None and points is not None and masks[k].any():
            source = points[masks[k]]
        if source is not None:
            local = source @ r
            centre = r @ (0.5 * (local.min(axis=0) + local.max(axis=0)))
        out.append(_box_corners(r, centre, np.asarray(extents[k], np.float64)))
    return np.array(out).reshape(-1, 8, 3)


def _draw_box(ax, corners, basis, colour, zorder=3):
    right, up, _ = basis
    u, v = corners @ right, corners @ up
    for a, b in _BOX_EDGES:
        ax.plot([u[a], u[b]], [v[a], v[b]], color=colour, linewidth=1.0, zorder=zorder)


def _frame(ax, pts, basis, margin=0.04):
    right, up, _ = basis
    if not len(pts):
        return (-1.0, 1.0, -1.0, 1.0)
    u, v = pts @ right, pts @ up
    lo_u, hi_u, lo_v, hi_v = u.min(), u.max(), v.min(), v.max()
    pad = margin * max(hi_u - lo_u, hi_v - lo_v, 1e-3)
    extent = (lo_u - pad, hi_u + pad, lo_v - pad, hi_v + pad)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    for s in ax.spines.values():
        s.set_visible(False)
    return extent


def _point_size(n_shown, panels=1):
    return float(np.clip(12000.0 / max(n_shown, 1), 0.15, 6.0)) / max(1, panels) ** 0.5


# -- Open3D offscreen renderer -------------------------------------------------------------------------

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
def _offscreen_probe() -> str:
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
    return _offscreen_probe() != "none"


def _pick_renderer(renderer):
    from ._validate import check_choice

    check_choice(renderer, "renderer", RENDERERS)
    if renderer == "auto":
        env = os.environ.get("EFEM_NP_RENDERER", "").strip().lower()
        if env:
            if env not in ("open3d", "matplotlib"):
                raise ValueError(f"EFEM_NP_RENDERER must be 'open3d' or 'matplotlib'; got {env!r}")
            return env
        # a software Vulkan driver renders several meshes far slower than matplotlib draws them
        return "open3d" if _offscreen_probe() == "gpu" else "matplotlib"
    if renderer == "open3d" and not offscreen_available():
        raise RuntimeError("renderer='open3d' needs Open3D's OffscreenRenderer, which does not work here (no Vulkan "
                           "driver: on Debian, apt-get install libvulkan1 mesa-vulkan-drivers); use "
                           "renderer='matplotlib' or 'auto'")
    return renderer


def _square(extent):
    """`extent` grown to a square about its centre (the renderer's images are square)."""
    u0, u1, v0, v1 = extent
    half = 0.5 * max(u1 - u0, v1 - v0)
    cu, cv = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
    return (cu - half, cu + half, cv - half, cv + half)


def _render_views(path_in: str, path_out: str) -> None:
    """Child-process side of `_render_open3d`: one renderer, the geometry added once, one image per view."""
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
        mm.base_color = [*map(float, d["mesh_colours"][k][:3]), _MESH_ALPHA]
        r.scene.add_geometry(f"mesh{k}", m, mm)
    for k, (corners, colour) in enumerate(zip(d["boxes"], d["box_colours"])):
        ls = o3d.geometry.LineSet(o3d.utility.Vector3dVector(corners.astype(np.float64)),
                                  o3d.utility.Vector2iVector(_BOX_EDGES))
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


def _render_open3d(pts, colours, meshes, mesh_colours, boxes, box_colours, views, *, size=800, point_size=2.0,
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
        code = f"from efem_np.viz import _render_views; _render_views({src!r}, {dst!r})"
        try:
            done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"Open3D's OffscreenRenderer did not finish within {timeout:.0f} s") from None
        if done.returncode != 0 or not os.path.exists(dst):
            tail = " ".join(done.stderr.strip().splitlines()[-2:]) or f"exit code {done.returncode}"
            raise RuntimeError(f"Open3D's OffscreenRenderer failed: {tail}")
        with np.load(dst) as z:
            return z["images"]


# -- segmentations ---------------------------------------------------------------------------------------

def _result_fields(seg, points):
    """(points, labels, masks, scores, categories, rotations, translations, extents, meshes()).

    `meshes` is a function: a `Segmentation` may extract its meshes on first access.
    """
    from .segmentation import Segmentation

    if isinstance(seg, Segmentation):
        fields = {k: getattr(seg, k) for k in ("labels", "masks", "scores", "categories", "rotations",
                                               "translations", "bbox_extents")}
        meshes = lambda: seg.meshes or None          # noqa: E731 - extracted on first use (lazy meshes)
        own_points = seg.points
    elif isinstance(seg, (str, os.PathLike)):
        from .io import read_result

        fields, meshes, own_points = read_result(seg), (lambda: None), None
    elif isinstance(seg, dict):
        fields, meshes, own_points = seg, (lambda: None), None
    else:
        raise TypeError(f"The parameter `seg` must be a Segmentation, a result file path or a result dict; got "
                        f"{type(seg).__name__}")
    if points is None:
        if own_points is None:
            raise ValueError("The parameter `points` must be given: `seg` holds no points (it is a result file); pass "
                             "the scene (its path, a scene dict or an (N, 3) array)")
        pts = np.asarray(own_points, np.float64)
    elif isinstance(points, (str, os.PathLike)):
        from .io import read_points

        pts = np.asarray(read_points(points)[0], np.float64)
    elif isinstance(points, dict):
        pts = np.asarray(points["points"], np.float64)
    else:
        try:
            pts = np.asarray(points, np.float64)
        except (TypeError, ValueError):
            raise TypeError(f"The parameter `points` must be an (N, 3) array, a path or a scene dict; got "
                            f"{type(points).__name__}") from None
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"The parameter `points` must be (N, 3); got shape {pts.shape}")
    labels = np.asarray(fields["labels"], np.int64)
    if len(labels) != len(pts):
        raise ValueError(f"The parameter `points` must have one row per label of `seg` ({len(labels)}); got {len(pts)}")
    k = len(np.asarray(fields["scores"]))
    masks = np.asarray(fields["masks"], bool).reshape(k, len(labels))
    cats = fields.get("categories")
    cats = ["object"] * k if cats is None else [str(c) for c in np.asarray(cats).reshape(-1)]
    return (pts, labels, masks, np.asarray(fields["scores"], np.float64).reshape(k), cats,
            np.asarray(fields.get("rotations", np.tile(np.eye(3), (k, 1, 1))), np.float64).reshape(k, 3, 3),
            np.asarray(fields.get("translations", np.zeros((k, 3))), np.float64).reshape(k, 3),
            np.asarray(fields.get("bbox_extents", np.zeros((k, 3))), np.float64).reshape(k, 3), meshes)


def plot_segmentation(seg, points=None, *, views=("oblique", "top"), meshes: bool = True, boxes: bool = True,
                      scores: bool = True, max_points: int | None = 60_000, max_faces: int | None = 8_000,
                      point_size: float | None = None, renderer: str = "auto", title: str | None = None,
                      path=None, figsize=None, dpi: int = 110, seed: int = 0):
    """The scene coloured by instance, with each instance's mesh, oriented box and confidence.

    Parameters
    ----------
    seg : Segmentation, path or dict
        `efem_np.segment`'s result, a result file (``efem-np segment --out``), or its dict.
    points : (N, 3) array_like, path or scene dict, optional
        The scene; default ``seg.points`` (a result file has none: then it is needed).
    views : sequence of str or (azimuth, elevation)
        One panel per view (see `VIEWS`).
    meshes, boxes, scores : bool
        Draw the reconstructed meshes (a `Segmentation` only: result files hold none), the oriented
        boxes (result axes and `bbox_extents`, centred on the mesh, else on the mask) and the
        ``index category confidence`` labels.
    max_points : int or None
        Points drawn at most (a seeded random subset of larger scenes); None draws all.
    max_faces : int or None
        Faces drawn per mesh at most by the matplotlib renderer: larger meshes are simplified
        (Open3D quadric decimation) for the picture; None draws every face.
    point_size : float, optional
        Marker size (points²) or, for Open3D, pixels; default from the point count.
    renderer : {'auto', 'open3d', 'matplotlib'}
        See the module docstring.
    title : str, optional
        Default: instance count and the scores.
    path : str or path-like, optional
        Also write the figure to this PNG.
    figsize : (float, float), optional
        Default: 6 inches per view wide, 6 high.
    dpi : int
    seed : int
        Seeds the subset of large scenes.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from ._validate import check_scalar

    _check_path(path)
    _check_max_points(max_points)
    if max_faces is not None:
        check_scalar(max_faces, "max_faces", kind=int, low=1)
    if point_size is not None:
        check_scalar(point_size, "point_size", low=0, low_inclusive=False)
    check_scalar(dpi, "dpi", kind=int, low=10)
    if isinstance(views, str) or (len(views) == 2 and all(isinstance(v, (int, float)) for v in views)):
        views = [views]
    named = [_view(v, "views") for v in views]
    if not named:
        raise ValueError("The parameter `views` must hold at least one view; got an empty sequence")
    engine = _pick_renderer(renderer)
    pts, labels, masks, conf, cats, rots, trans, extents, get_meshes = _result_fields(seg, points)
    mesh_list = get_meshes() if (meshes or boxes) else None
    finite = np.isfinite(pts).all(axis=1)
    rows = np.flatnonzero(finite)[_subsample(int(finite.sum()), max_points, seed)]
    p, colours = pts[rows], _label_colours(labels[rows])
    k = len(conf)
    pal = _palette()
    inst_colours = [pal[i % len(pal)] for i in range(k)]
    draw_meshes = list(mesh_list) if (meshes and mesh_list) else []
    # a result without box sizes (a dict without bbox_extents) gets no boxes (and a degenerate
    # line set crashes Filament)
    has_box = (extents.max(axis=1) > 0) if boxes else np.zeros(k, bool)
    box_corners = _instance_boxes(rots, trans, extents, mesh_list, masks, np.where(finite[:, None], pts, 0.0)) \
        if k else np.zeros((0, 8, 3))
    shown_boxes = box_corners[has_box]
    box_colours = [c for c, ok in zip(inst_colours, has_box) if ok]
    extent_pts = np.concatenate([p] + [np.asarray(m.vertices) for m in draw_meshes] + list(shown_boxes)) \
        if len(p) or draw_meshes else p

    fig = _figure(figsize or (6.0 * len(named), 6.0), dpi)
    size = point_size
    axes, bases = [], []
    for i, (name, (az, el)) in enumerate(named):
        axes.append(fig.add_subplot(1, len(named), i + 1))
        bases.append(_basis(az, el))
    images = None
    if engine == "open3d":
        squares = [_square(_frame(ax, extent_pts, b)) for ax, b in zip(axes, bases)]
        try:
            images = _render_open3d(p, colours, draw_meshes, inst_colours, shown_boxes, box_colours,
                                    list(zip(bases, squares)), point_size=size or 2.0)
        except RuntimeError as exc:
            if renderer == "open3d":
                raise
            warnings.warn(f"plot_segmentation: {exc}; drawn with matplotlib instead", RuntimeWarning, stacklevel=2)
    for i, ((name, _), ax, basis) in enumerate(zip(named, axes, bases)):
        _frame(ax, extent_pts, basis)
        if images is not None:
            ax.imshow(images[i], extent=squares[i], origin="upper", interpolation="antialiased")
            _frame(ax, extent_pts, basis)
        else:
            _draw_points(ax, p, colours, basis, size or _point_size(len(p), len(named)),
                         background=labels[rows] < 0)
            for m, c in zip(draw_meshes, inst_colours):
                _draw_mesh(ax, m, basis, c, max_faces=max_faces)
            for corners, c in zip(shown_boxes, box_colours):
                _draw_box(ax, corners, basis, c)
        if scores and k:
            right, up, toward = basis
            for j in range(k):
                anchor = box_corners[j] if has_box[j] else pts[masks[j] & finite]
                if not len(anchor):
                    continue
                u, v = anchor @ right, anchor @ up
                ax.text(float(u.mean()), float(v.max()), f"{j} {cats[j]} {conf[j]:.2f}", fontsize=7, ha="center",
                        va="bottom", color="black", zorder=5,
                        bbox=dict(boxstyle="round,pad=0.15", fc=(*inst_colours[j], 0.35), ec="none"))
        ax.set_title(name, fontsize=9)
    if title is None:
        title = f"{k} instance{'s' if k != 1 else ''}" + (f": confidences {', '.join(f'{c:.2f}' for c in conf[:8])}"
                                                          + (" ..." if k > 8 else "") if k else "")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.96))     # room for the suptitle
    return _maybe_save(fig, path)


# -- EM steps --------------------------------------------------------------------------------------------

@dataclass
class EMStage:
    """The proposals of one prior-pooled solver state, on the solver's (sorted) scene points.

    Attributes
    ----------
    key : str
        ``initial`` (the initial crops), ``step<S>`` (after the E-step of global step S, before
        removal), ``converged`` (after the last E-step of phase 1, before its removal),
        ``deduplicated`` (after that removal of small and duplicate proposals: what the rejection
        stage sees), ``rejected`` (the survivors of the rejection), and for phase 2 ``joint
        converged``, ``joint`` (after the last joint removal) and ``joint rejected``.
    title : str
    episode : int
    step : int or None
        Global EM step of the E-step behind the state (None for the initial crops).
    prior_index, ids : (K,) int64
        Prior and stable id of each proposal.
    centres : (K, 3) float64
        Proposal centres: the latent centre, or the crop's centroid for initial crops.
    offsets : (K + 1,) int64
    index : (T,) int64
        Proposal k's points are ``index[offsets[k]:offsets[k + 1]]`` (solver order): its support
        where the weight W is at least the trace's `min_weight` (the whole crop initially).
    weight : (T,) float32
        W on those points.
    s1 : (K,) float32 or None
        Stationarity score (after an E-step).
    """

    key: str
    title: str
    episode: int
    step: int | None
    prior_index: np.ndarray
    ids: np.ndarray
    centres: np.ndarray
    offsets: np.ndarray
    index: np.ndarray
    weight: np.ndarray
    s1: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.ids)

    def owner(self, n_points: int) -> np.ndarray:
        """The proposal each point is drawn in: the one with the largest W there, ties to the first row.

        Parameters
        ----------
        n_points : int
            Points of the scene (``len(EMTrace.points)``).

        Returns
        -------
        (n_points,) int64
            Row of the owning proposal, −1 where no proposal holds the point.
        """
        out = np.full(n_points, -1, np.int64)
        if not len(self.index):
            return out
        row = np.repeat(np.arange(len(self), dtype=np.int64), np.diff(self.offsets))
        order = np.lexsort((row, -self.weight.astype(np.float64), self.index))
        first = np.ones(len(order), bool)
        first[1:] = self.index[order][1:] != self.index[order][:-1]
        out[self.index[order][first]] = row[order][first]
        return out


@dataclass
class EMTrace:
    """What `trace_segment` recorded.

    Attributes
    ----------
    points : (N, 3) float32
        The scene points in the solver's order (finite rows, sorted), which the stages index.
    stages : list of EMStage
        In the order the solver reached them.
    min_weight : float
    """

    points: np.ndarray | None = None
    stages: list = field(default_factory=list)
    min_weight: float = 0.5

    @property
    def keys(self) -> list:
        """``(episode, key)`` of every stage, in order."""
        return [(s.episode, s.key) for s in self.stages]

    def stage(self, key: str, episode: int = 0) -> EMStage:
        """The recorded stage `key` of `episode`.

        Parameters
        ----------
        key : str
            See `EMStage.key`.
        episode : int

        Returns
        -------
        EMStage

        Raises
        ------
        KeyError
            If it was not recorded; the message lists the keys that were.
        """
        for s in self.stages:
            if s.key == key and s.episode == episode:
                return s
        have = ", ".join(sorted({s.key for s in self.stages if s.episode == episode})) or "none"
        raise KeyError(f"no stage {key!r} in episode {episode} of this trace (recorded: {have})")


def _merge(pools, points, min_weight, key, title, episode, step):
    """One EMStage from the pools of several priors (copies; the pools are not touched)."""
    prior_index, ids, centres, s1, counts, index, weight = [], [], [], [], [], [], []
    for pool in pools:
        k = len(pool)
        if k == 0:
            continue
        sup = pool.support
        w = np.asarray(pool.weight, np.float32)
        keep = w >= min_weight
        row = np.repeat(np.arange(k), np.diff(sup.offsets))
        counts.append(np.bincount(row[keep], minlength=k))
        index.append(np.asarray(sup.index)[keep])
        weight.append(w[keep])
        prior_index.append(np.full(k, pool.prior_index, np.int64))
        ids.append(np.asarray(pool.ids, np.int64))
        if pool.latent is not None:
            centres.append(np.asarray(pool.latent.center, np.float64).reshape(k, 3))
        else:
            sums = np.zeros((k, 3))
            np.add.at(sums, row, points[sup.index])
            centres.append(sums / np.maximum(np.diff(sup.offsets), 1)[:, None])
        s1.append(np.full(k, np.nan, np.float32) if pool.s1 is None else np.asarray(pool.s1, np.float32))
    if not ids:
        return EMStage(key, title, episode, step, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)),
                       np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.float32))
    counts = np.concatenate(counts)
    offsets = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    return EMStage(key, title, episode, step, np.concatenate(prior_index), np.concatenate(ids),
                   np.concatenate(centres), offsets, np.concatenate(index).astype(np.int64),
                   np.concatenate(weight), np.concatenate(s1))


class _Recorder:
    """Builds an EMTrace from `efem_np.segment`'s read-only callback events.

    In phase 1 the solver announces ``estep`` once per prior, in prior order, with the whole
    pool list. Against the previous event's list, the pool of the prior that has just run is new,
    and so is the pool of the prior before it, which its removal has since replaced: the
    E-step's output is the new pool of the highest index. In phase 2 one event follows the
    joint E-step of all priors, and every non-empty pool is new.
    """

    def __init__(self, trace: EMTrace, keep_steps):
        self.trace = trace
        self.keep_steps = set(keep_steps)
        self.episode = -1
        self.rejections = 0              # rejection stages seen this episode: the first ends phase 1
        self.previous = []               # the pool list of the previous event
        self.latest = {}                 # prior index -> (step, pool after its latest E-step)
        self.removed = []                # the pools after the latest removal

    def _put(self, pools, key, title, step):
        stage = _merge(pools, self.trace.points, self.trace.min_weight, key, title, self.episode, step)
        stages = self.trace.stages
        if stages and stages[-1].key == key and stages[-1].episode == self.episode:
            stages[-1] = stage   # phase 1 announces its E-steps prior by prior: keep the fullest
        else:
            stages.append(stage)

    def __call__(self, event, *, scene, episode, step, pools=None, accepted=None):
        if event == "checks":            # the same pools again, before the failures are dropped
            return
        if event == "init":
            if self.trace.points is None:
                self.trace.points = np.array(scene.points, np.float32, copy=True)
            self.episode, self.rejections, self.latest, self.removed = episode, 0, {}, list(pools)
            self._put(pools, "initial", "initial crops", None)
        elif event == "estep":
            changed = [p for i, p in enumerate(pools)
                       if len(p) and (i >= len(self.previous) or p is not self.previous[i])]
            if self.rejections == 0:
                changed = changed[-1:]
            for p in changed:
                self.latest[p.prior_index] = (step, p)
            if step in self.keep_steps:
                self._put([p for s, p in self.latest.values() if s == step], f"step{step}",
                          f"step {step + 1}: after the E-step", step)
        elif event == "removal":
            self.removed = list(pools)
        elif event == "reject":
            phase1 = self.rejections == 0
            self.rejections += 1
            last = max((s for s, _ in self.latest.values()), default=None)
            shown = None if last is None else last + 1
            self._put([p for s, p in self.latest.values() if s == last],
                      "converged" if phase1 else "joint converged",
                      f"converged (step {shown})" if phase1 else f"joint phase converged (step {shown})", last)
            self._put(self.removed, "deduplicated" if phase1 else "joint",
                      "after removal (small, duplicates)" if phase1 else "after joint removal", last)
            self._put(pools, "rejected" if phase1 else "joint rejected",
                      "after rejection" if phase1 else "after the final rejection", last)
        if pools is not None:
            self.previous = list(pools)


def trace_segment(points, normals=None, *, keep_steps=(0,), min_weight: float = 0.5, **segment_kwargs):
    """`efem_np.segment` that also records the proposals at the solver's stages.

    Parameters
    ----------
    points, normals
        As in `efem_np.segment`.
    keep_steps : sequence of int
        Global EM steps (0-based) whose E-step state is kept as stage ``step<S>`` besides the
        fixed stages (initial crops, converged, deduplicated, rejected, and the joint-phase ones).
        Each kept state costs memory in proportion to the proposals' support (about 10 MB for
        400 proposals of 2,000 points).
    min_weight : float
        A proposal's points are those of its support with weight W at least this (0 < w ≤ 1).
    **segment_kwargs
        ``priors``, ``preset``, ``seed``, ``progress``, ``up_axis`` of `efem_np.segment`.

    Returns
    -------
    seg : Segmentation
        Identical to ``efem_np.segment(points, normals, **segment_kwargs)``.
    trace : EMTrace
    """
    from ._validate import check_scalar
    from .segmentation import segment

    check_scalar(min_weight, "min_weight", low=0, high=1, low_inclusive=False)
    try:
        steps = [int(s) for s in keep_steps]
    except (TypeError, ValueError):
        raise TypeError(f"The parameter `keep_steps` must be a sequence of ints; got {keep_steps!r}") from None
    if any(s < 0 for s in steps):
        raise ValueError(f"The parameter `keep_steps` must hold steps >= 0; got {steps}")
    unknown = set(segment_kwargs) - {"priors", "preset", "seed", "progress", "up_axis"}
    if unknown:
        raise TypeError(f"trace_segment got unexpected keyword arguments {sorted(unknown)}; it takes those of "
                        f"efem_np.segment (priors, preset, seed, progress, up_axis)")
    trace = EMTrace(min_weight=float(min_weight))
    seg = segment(points, normals, callback=_Recorder(trace, steps), **segment_kwargs)
    return seg, trace


def _draw_stage(ax, points, stage, basis, size, rng_rows, trajectories_from=None):
    owner = stage.owner(len(points))
    rows = rng_rows
    colours = np.tile(np.asarray(_GREY), (len(rows), 1))
    inside = owner[rows] >= 0
    colours[inside] = _proposal_colours(stage.ids[owner[rows][inside]])
    _draw_points(ax, points[rows], colours, basis, size)
    right, up, _ = basis
    if trajectories_from is not None and len(stage):
        start = {int(i): c for i, c in zip(trajectories_from.ids, trajectories_from.centres)}
        for i, c in zip(stage.ids, stage.centres):
            s = start.get(int(i))
            if s is not None:
                ax.plot([s @ right, c @ right], [s @ up, c @ up], color="black", linewidth=0.5, alpha=0.6, zorder=3)
    if len(stage):
        ax.scatter(stage.centres @ right, stage.centres @ up, s=6, c="black", marker="x", linewidths=0.6, zorder=4)


def plot_em_steps(trace, seg=None, *, stages=("initial", "converged", "deduplicated", "final"), episode: int = 0,
                  view="top", max_points: int | None = 40_000, trajectories: bool = True, path=None, figsize=None,
                  dpi: int = 100, seed: int = 0):
    """The proposals at chosen EM stages, and the active proposals per step.

    Each stage panel colours every point by the proposal holding it (largest weight W; grey:
    none) and marks the proposal centres; ``final`` shows the accepted instances of `seg` with
    their confidences. Below, the number of active proposals at each EM step
    (`Segmentation.active_counts`).

    Parameters
    ----------
    trace : EMTrace or None
        From `trace_segment`. None draws only what a `Segmentation` holds: ``final`` and the
        counts (the solver keeps no intermediate proposals).
    seg : Segmentation, optional
        Needed for ``final`` and the counts.
    stages : sequence of str
        Stage keys (`EMStage.key`: ``initial``, ``step0``, ``converged``, ``deduplicated``,
        ``rejected``, ``joint``, ``joint rejected``, ...) and ``final``.
    episode : int
        The episode of the trace stages.
    view : str or (azimuth, elevation)
        See `VIEWS`; default top-down.
    max_points : int or None
    trajectories : bool
        Draw a line from each proposal's initial crop centre to its centre in the later stages.
    path : str or path-like, optional
        Also write the figure to this PNG.
    figsize : (float, float), optional
    dpi : int
    seed : int

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .segmentation import Segmentation

    _check_path(path)
    _check_max_points(max_points)
    if trace is not None and not isinstance(trace, EMTrace):
        raise TypeError(f"The parameter `trace` must be an EMTrace (from efem_np.viz.trace_segment) or None; got "
                        f"{type(trace).__name__}")
    if seg is not None and not isinstance(seg, Segmentation):
        raise TypeError(f"The parameter `seg` must be a Segmentation or None; got {type(seg).__name__}")
    if isinstance(stages, str):
        stages = [stages]
    stages = list(stages)
    if trace is None:
        stages = [s for s in stages if s == "final"] or ["final"]
    if seg is None and "final" in stages:
        if trace is None:
            raise ValueError("plot_em_steps needs a trace, a Segmentation (`seg`), or both")
        stages = [s for s in stages if s != "final"]
    if not stages:
        raise ValueError("The parameter `stages` must name at least one stage")
    picked = [None if s == "final" else trace.stage(s, episode) for s in stages]   # KeyError lists the keys
    name, (az, el) = _view(view)
    basis = _basis(az, el)

    import matplotlib.gridspec as gridspec

    n = len(stages)
    counts = seg is not None and len(seg.active_counts)
    fig = _figure(figsize or (4.2 * n, 4.6 + (1.9 if counts else 0.0)), dpi)
    grid = gridspec.GridSpec(2 if counts else 1, n, figure=fig, height_ratios=[4.2, 1.5] if counts else [1])
    all_pts = (trace.points if trace is not None and trace.points is not None else
               np.asarray(seg.points)[np.isfinite(seg.points).all(axis=1)])
    initial = None
    if trace is not None and trajectories:
        try:
            initial = trace.stage("initial", episode)
        except KeyError:
            initial = None
    for i, (key, st) in enumerate(zip(stages, picked)):
        ax = fig.add_subplot(grid[0, i])
        _frame(ax, all_pts, basis)
        if st is None:
            finite = np.isfinite(seg.points).all(axis=1)
            pts = np.asarray(seg.points, np.float64)
            rows = np.flatnonzero(finite)[_subsample(int(finite.sum()), max_points, seed)]
            _draw_points(ax, pts[rows], _label_colours(seg.labels[rows]), basis, _point_size(len(rows), n),
                         background=seg.labels[rows] < 0)
            right, up, _ = basis
            pal = _palette()
            for j in range(len(seg)):
                m = seg.masks[j] & finite
                if m.any():
                    q = pts[m]
                    ax.text(float((q @ right).mean()), float((q @ up).max()), f"{seg.scores[j]:.2f}", fontsize=7,
                            ha="center", va="bottom", zorder=5,
                            bbox=dict(boxstyle="round,pad=0.1", fc=(*pal[j % len(pal)], 0.4), ec="none"))
            ax.set_title(f"final: {len(seg)} instance{'s' if len(seg) != 1 else ''}", fontsize=9)
        else:
            rows = _subsample(len(trace.points), max_points, seed)
            _draw_stage(ax, trace.points.astype(np.float64), st, basis, _point_size(len(rows), n), rows,
                        trajectories_from=initial if (initial is not None and st is not initial) else None)
            ax.set_title(f"{st.title}: {len(st)} proposal{'s' if len(st) != 1 else ''}", fontsize=9)
    if counts:
        ax = fig.add_subplot(grid[1, :])
        totals = [sum(c) for _, c in seg.active_counts]
        xs = list(range(1, len(totals) + 1))
        if initial is not None or (trace is not None and any(s.key == "initial" for s in trace.stages)):
            first = initial if initial is not None else trace.stage("initial", episode)
            xs, totals = [0] + xs, [len(first)] + totals             # step 0: the initial crops
        ax.plot(xs, totals, marker="o", markersize=3, color="tab:blue")
        ax.set_xlabel("EM step (0: initial crops; each point after that step's removal)")
        ax.set_ylabel("active proposals")
        ax.set_yscale("log" if max(totals, default=1) > 20 * max(min(totals, default=1), 1) else "linear")
        ax.grid(alpha=0.3)
        marks = {}
        for key, st in zip(stages, picked):
            if st is not None:
                marks.setdefault(0 if st.step is None else st.step + 1, []).append(key)
        for x, keys in marks.items():
            ax.axvline(x, color="grey", linewidth=0.8, linestyle="--")
            ax.text(x, ax.get_ylim()[1], " " + ", ".join(keys), fontsize=7, va="top", color="grey")
    fig.suptitle(f"EFEM proposals, episode {episode} ({name} view)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.96))     # room for the suptitle
    return _maybe_save(fig, path)


# -- precision-recall ------------------------------------------------------------------------------------

def _panels_of(result, where):
    """{panel title: class dict with 'pr'} of an `evaluate` or `evaluate_files` result."""
    if not isinstance(result, dict) or not ("classes" in result or "groups" in result):
        raise TypeError(f"The parameter `results` must hold the dicts of efem_np.evaluate.evaluate or evaluate_files; "
                        f"{where} is {type(result).__name__}")
    if "groups" in result:
        out = {}
        for g in result["groups"]:
            for cname, c in g["classes"].items():
                title = f"{g['category']}/{g['setup']}" + (f" - {cname}" if len(g["classes"]) > 1 else "")
                out[title] = c
    else:
        out = dict(result["classes"])
    for title, c in out.items():
        if "pr" not in c:
            raise ValueError(f"The parameter `results` must be computed with curves=True (efem_np.evaluate.evaluate or "
                             f"evaluate_files); {where} has no precision-recall points for {title!r}")
    return out


def plot_pr_curves(results, *, iou: float = 0.5, path=None, title: str | None = None, figsize=None, dpi: int = 100):
    """Precision-recall curves of one or several methods' evaluations, one panel per class (and group).

    Parameters
    ----------
    results : dict
        An `efem_np.evaluate.evaluate` or `evaluate_files` result computed with ``curves=True``,
        or a mapping ``{method name: such a result}`` to compare methods on the same scenes.
    iou : float
        The IoU threshold: 0.25 or one of ``efem_np.evaluate.IOU_THRESHOLDS`` (0.5 ... 0.9).
    path : str or path-like, optional
        Also write the figure to this PNG.
    title : str, optional
    figsize : (float, float), optional
    dpi : int

    Returns
    -------
    matplotlib.figure.Figure
        The legend gives each method's AP at `iou` (the area ScanNet's formula gives these points).
    """
    from .evaluate import IOU_THRESHOLDS

    _check_path(path)
    allowed = [0.25] + [round(float(t), 2) for t in IOU_THRESHOLDS]
    if isinstance(iou, bool) or not isinstance(iou, (int, float)) or round(float(iou), 2) not in allowed:
        raise ValueError(f"The parameter `iou` must be one of {', '.join(f'{a:g}' for a in allowed)}; got {iou!r}")
    iou = round(float(iou), 2)
    if isinstance(results, dict) and ("classes" in results or "groups" in results):
        results = {"": results}
    if not isinstance(results, dict) or not results:
        raise TypeError("The parameter `results` must be an evaluation dict or a non-empty mapping of method names "
                        "to evaluation dicts")
    methods = {str(m): _panels_of(r, f"results[{m!r}]") for m, r in results.items()}
    titles = []
    for panels in methods.values():
        titles += [t for t in panels if t not in titles]
    ncols = min(3, len(titles)) or 1
    nrows = math.ceil(len(titles) / ncols) if titles else 1
    fig = _figure(figsize or (4.2 * ncols, 3.8 * nrows), dpi)
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown"]
    styles = [("-", "o"), ("--", "s"), (":", "^"), ("-.", "D")]
    for i, t in enumerate(titles):
        ax = fig.add_subplot(nrows, ncols, i + 1)
        for j, (method, panels) in enumerate(methods.items()):
            c = panels.get(t)
            if c is None or c["pr"].get(iou) is None:
                continue
            curve = c["pr"][iou]
            ap = c["ap25"] if iou == 0.25 else c["ap_per_iou"][iou]
            label = f"{method + ' ' if method else ''}AP{round(iou * 100)} {ap:.2f}"
            line, marker = styles[j % len(styles)]
            ax.plot(curve["recall"], curve["precision"], linestyle=line, marker=marker, markersize=4,
                    linewidth=1.4, color=colours[j % len(colours)], label=label, alpha=0.85)
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(-0.02, 1.05)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.grid(alpha=0.3)
        ax.set_title(f"{t} (n_gt {max(p[t]['n_gt'] for p in methods.values() if t in p)})", fontsize=9)
        ax.legend(fontsize=7, loc="lower left")
    fig.suptitle(title or f"precision-recall at IoU {iou:g}", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.96))     # room for the suptitle
    return _maybe_save(fig, path)


# -- priors ----------------------------------------------------------------------------------------------

def _chamfer_percent(a, b, diagonal):
    from scipy.spatial import cKDTree

    d1 = cKDTree(b).query(a)[0].mean()
    d2 = cKDTree(a).query(b)[0].mean()
    return 100.0 * 0.5 * (d1 + d2) / diagonal


def plot_prior_sheet(prior="mug", shapes=None, *, n: int = 8, category: str | None = None, seed: int = 3_000_000,
                     ncols: int = 4, resolution: int = 64, n_points: int | None = None, n_views: int | None = None,
                     show_truth: bool = False, names=None, view="oblique", path=None, title: str | None = None,
                     figsize=None, dpi: int = 100):
    """A contact sheet of a prior's reconstructions: each shape's input points over its reconstructed mesh.

    Each panel encodes ``n_points`` points of a shape (`ShapePrior.encode`): sampled uniformly on
    its surface, or from `n_views` virtual depth views as a scene would show it. It extracts the
    reconstruction (`ShapePrior.mesh`) and labels it with the Chamfer-L1 distance between the
    reconstruction and the shape (mean of both directions, 5,000 surface samples each, % of the
    shape's bounding-box diagonal). With `show_truth`, the true mesh and the input are drawn in a
    panel of their own to the left of each reconstruction.

    Parameters
    ----------
    prior : str, path or ShapePrior
        A shipped prior name, a weight file, or a loaded prior.
    shapes : sequence of trimesh.Trimesh or (M, 3) arrays, optional
        The shapes (metres). Arrays are point clouds: encoded as they are, no Chamfer distance.
        Default: `n` procedural shapes of `category` (`efem_np.shapes.generate`) with seeds from
        `seed` (3,000,000 and up are held out of every prior's training and validation).
    n : int
        Number of procedural shapes.
    category : str, optional
        Procedural category; default the prior's categories in turn.
    seed : int
        First procedural seed.
    ncols : int
    resolution : {16, 32, 64, 128, 256}
        Marching-cubes resolution of the reconstructions, refined from 32³ (16³ for 16); the
        solver uses 128, 64 is about 4× faster.
    n_points : int, optional
        Points fed to the encoder; default the prior's N_O.
    n_views : int, optional
        Take the input from this many virtual depth views of each mesh
        (`efem_np.geometry.render_depth_views`, seeded), fused and resampled to `n_points`:
        the partial input of ``tools/eval_prior.py``. Default: uniform surface samples.
    show_truth : bool
        Draw each true mesh (grey) with the input beside its reconstruction (meshes only).
    names : sequence of str, optional
        Panel labels of `shapes` (default ``shape 0``, ``shape 1``, …).
    view : str or (azimuth, elevation)
    path : str or path-like, optional
        Also write the figure to this PNG.
    title : str, optional
    figsize : (float, float), optional
    dpi : int

    Returns
    -------
    matplotlib.figure.Figure
    """
    import trimesh

    from ._validate import check_scalar
    from .prior import ShapePrior, load_prior

    _check_path(path)
    check_scalar(n, "n", kind=int, low=1, high=200)
    check_scalar(ncols, "ncols", kind=int, low=1)
    if resolution not in (16, 32, 64, 128, 256) or isinstance(resolution, bool):
        raise ValueError(f"The parameter `resolution` must be 16, 32, 64, 128 or 256; got {resolution!r}")
    check_scalar(seed, "seed", kind=int, low=0)
    if isinstance(prior, ShapePrior):
        pr = prior
    elif isinstance(prior, (str, os.PathLike)):
        pr = load_prior(prior)
    else:
        raise TypeError(f"The parameter `prior` must be a prior name, a weight-file path or a ShapePrior; got "
                        f"{type(prior).__name__}")
    n_in = pr.n_points if n_points is None else check_scalar(n_points, "n_points", kind=int,
                                                             low=pr.config.min_input_points())
    if n_views is not None:
        check_scalar(n_views, "n_views", kind=int, low=1, high=64)
    if not isinstance(show_truth, (bool, np.bool_)):
        raise TypeError(f"The parameter `show_truth` must be a bool; got {type(show_truth).__name__}")
    name, (az, el) = _view(view)
    basis = _basis(az, el)
    items = []
    if shapes is None:
        from .shapes import CATEGORIES, generate

        cats = [category] if category is not None else [c for c in pr.categories if c in CATEGORIES] or ["mug"]
        if category is not None and category not in CATEGORIES:
            raise ValueError(f"The parameter `category` must be one of {', '.join(map(repr, CATEGORIES))}; got "
                             f"{category!r}")
        for i in range(n):
            cat = cats[i % len(cats)]
            items.append((f"{cat} seed {seed + i}", generate(cat, seed + i)))
    else:
        shapes = list(shapes)
        if names is not None:
            names = [str(x) for x in names]
            if len(names) != len(shapes):
                raise ValueError(f"The parameter `names` must hold one label per shape ({len(shapes)}); got {len(names)}")
        for i, s in enumerate(shapes):
            if isinstance(s, trimesh.Trimesh):
                items.append((names[i] if names else f"shape {i}", s))
            else:
                a = np.asarray(s, np.float64)
                if a.ndim != 2 or a.shape[1] != 3 or len(a) < pr.config.min_input_points():
                    raise ValueError(f"The parameter `shapes` must hold trimesh meshes or (M, 3) point arrays with M >= "
                                     f"{pr.config.min_input_points()}; item {i} has shape {a.shape}")
                items.append((names[i] if names else f"points {i}", a))
        if not items:
            raise ValueError("The parameter `shapes` must hold at least one shape")
    if (n_views is not None or show_truth) and not any(isinstance(s, trimesh.Trimesh) for _, s in items):
        raise ValueError("The parameters `n_views` and `show_truth` need meshes in `shapes`, not only point clouds")
    rng = np.random.default_rng(0)
    per_shape = 2 if show_truth else 1
    k = len(items) * per_shape
    ncols = max(per_shape, min(ncols, k) // per_shape * per_shape)   # a truth panel stays beside its reconstruction
    nrows = math.ceil(k / ncols)
    fig = _figure(figsize or (3.0 * ncols, 3.2 * nrows), dpi)
    right, up, _ = basis
    for i, (label, shape) in enumerate(items):
        is_mesh = isinstance(shape, trimesh.Trimesh)
        if is_mesh and n_views is not None:
            from .geometry.camera import render_depth_views

            seen = np.concatenate(render_depth_views(shape, n_views, rng=rng))
            pts = seen[rng.integers(0, len(seen), n_in)]
        elif is_mesh:
            pts = np.asarray(trimesh.sample.sample_surface(shape, n_in, seed=rng)[0], np.float64)
        else:
            pts = shape[rng.choice(len(shape), n_in, replace=len(shape) < n_in)]
        latent = pr.encode(pts)
        recon = pr.mesh(latent, resolution=resolution, coarse=min(32, resolution))
        text = label
        if isinstance(shape, trimesh.Trimesh) and len(recon.faces):
            truth = np.asarray(trimesh.sample.sample_surface(shape, 5000, seed=rng)[0])
            got = np.asarray(trimesh.sample.sample_surface(recon, 5000, seed=rng)[0])
            text += f"\nChamfer-L1 {_chamfer_percent(truth, got, float(np.linalg.norm(shape.extents))):.2f} %"
        elif not len(recon.faces):
            text += "\nno surface"
        extent_pts = np.concatenate([pts, np.asarray(recon.vertices).reshape(-1, 3)])
        if show_truth:
            ax = fig.add_subplot(nrows, ncols, per_shape * i + 1)
            if is_mesh:
                extent_pts = np.concatenate([extent_pts, np.asarray(shape.vertices)])
                _frame(ax, extent_pts, basis)
                _draw_mesh(ax, shape, basis, (0.75, 0.75, 0.75), alpha=1.0, zorder=2)
            else:
                _frame(ax, extent_pts, basis)
            ax.scatter(pts @ right, pts @ up, s=2.0, c="tab:red", linewidths=0, alpha=0.8, zorder=3)
            ax.set_title(f"{label}\ntruth and input", fontsize=7)
        ax = fig.add_subplot(nrows, ncols, per_shape * i + per_shape)
        _frame(ax, extent_pts, basis)
        _draw_mesh(ax, recon, basis, (0.55, 0.7, 0.9), alpha=1.0, zorder=2, edges=True)
        ax.scatter(pts @ right, pts @ up, s=2.0, c="tab:red", linewidths=0, alpha=0.8, zorder=3)
        ax.set_title(text, fontsize=7)
    source = f"{n_views} depth views" if n_views is not None else "the surface"
    parts = "truth (grey), " if show_truth else ""
    fig.suptitle(title or f"prior {pr.name!r}: {parts}reconstructions (blue) of {n_in} input points (red) from "
                          f"{source}, {name} view", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.96))     # room for the suptitle
    return _maybe_save(fig, path)
