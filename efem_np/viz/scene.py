"""Pictures of a segmented scene: points by instance, reconstructed meshes, oriented boxes, confidences.

Renderers (``renderer=`` of `plot_segmentation`):

- ``"open3d"``: Open3D's `OffscreenRenderer` (Filament). On Linux it needs a Vulkan driver (a
  GPU's, or Mesa's software one: Debian ``libvulkan1`` + ``mesa-vulkan-drivers``), which headless
  servers and containers usually lack.
- ``"matplotlib"``: an orthographic projection drawn with matplotlib: points as a scatter, far
  to near; meshes as Lambert-shaded, back-face-culled triangles, half transparent, over the
  points; oriented boxes as lines. It runs everywhere.
- ``"auto"`` (default): ``open3d`` when `efem_np.viz.offscreen_available()` on a GPU's driver,
  else ``matplotlib`` (Mesa's software Vulkan driver, lavapipe, works but takes minutes for a
  scene with several meshes). The environment variable ``EFEM_NP_RENDERER`` (``open3d`` or
  ``matplotlib``) overrides ``auto``. Open3D renders in a child process; if it fails there,
  ``auto`` warns and draws with matplotlib.
"""

from __future__ import annotations

import os
import warnings

import numpy as np

from . import _offscreen
from ._camera import frame, parse_view, square, view_basis
from ._draw import (check_max_points, default_point_size, draw_box, draw_mesh, draw_points,
                    label_colours, palette, subsample)
from ._figure import check_path, new_figure, save_if_asked

__all__ = ["plot_segmentation"]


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


def _result_fields(seg, points):
    """(points, labels, masks, scores, categories, rotations, translations, extents, meshes()).

    `meshes` is a function: a `Segmentation` may extract its meshes on first access.
    """
    from ..segmentation import Segmentation

    if isinstance(seg, (str, os.PathLike)):
        seg = Segmentation.load(seg)                 # no points, no meshes
    if isinstance(seg, Segmentation):
        fields = {k: getattr(seg, k) for k in ("labels", "masks", "scores", "categories", "rotations",
                                               "translations", "bbox_extents")}
        meshes = lambda: seg.meshes or None          # noqa: E731 - extracted on first use (lazy meshes)
        own_points = seg.points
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
        from ..io import read_points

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
        One panel per view (see `efem_np.viz.VIEWS`).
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
    from .._validate import check_scalar

    check_path(path)
    check_max_points(max_points)
    if max_faces is not None:
        check_scalar(max_faces, "max_faces", kind=int, low=1)
    if point_size is not None:
        check_scalar(point_size, "point_size", low=0, low_inclusive=False)
    check_scalar(dpi, "dpi", kind=int, low=10)
    if isinstance(views, str) or (len(views) == 2 and all(isinstance(v, (int, float)) for v in views)):
        views = [views]
    named = [parse_view(v, "views") for v in views]
    if not named:
        raise ValueError("The parameter `views` must hold at least one view; got an empty sequence")
    engine = _offscreen.pick_renderer(renderer)
    pts, labels, masks, conf, cats, rots, trans, extents, get_meshes = _result_fields(seg, points)
    mesh_list = get_meshes() if (meshes or boxes) else None
    finite = np.isfinite(pts).all(axis=1)
    rows = np.flatnonzero(finite)[subsample(int(finite.sum()), max_points, seed)]
    p, colours = pts[rows], label_colours(labels[rows])
    k = len(conf)
    pal = palette()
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

    fig = new_figure(figsize or (6.0 * len(named), 6.0), dpi)
    size = point_size
    axes, bases = [], []
    for i, (name, (az, el)) in enumerate(named):
        axes.append(fig.add_subplot(1, len(named), i + 1))
        bases.append(view_basis(az, el))
    images = None
    if engine == "open3d":
        squares = [square(frame(ax, extent_pts, b)) for ax, b in zip(axes, bases)]
        try:
            images = _offscreen.render(p, colours, draw_meshes, inst_colours, shown_boxes, box_colours,
                                       list(zip(bases, squares)), point_size=size or 2.0)
        except RuntimeError as exc:
            if renderer == "open3d":
                raise
            warnings.warn(f"plot_segmentation: {exc}; drawn with matplotlib instead", RuntimeWarning, stacklevel=2)
    for i, ((name, _), ax, basis) in enumerate(zip(named, axes, bases)):
        frame(ax, extent_pts, basis)
        if images is not None:
            ax.imshow(images[i], extent=squares[i], origin="upper", interpolation="antialiased")
            frame(ax, extent_pts, basis)
        else:
            draw_points(ax, p, colours, basis, size or default_point_size(len(p), len(named)),
                         background=labels[rows] < 0)
            for m, c in zip(draw_meshes, inst_colours):
                draw_mesh(ax, m, basis, c, max_faces=max_faces)
            for corners, c in zip(shown_boxes, box_colours):
                draw_box(ax, corners, basis, c)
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
    return save_if_asked(fig, path)
