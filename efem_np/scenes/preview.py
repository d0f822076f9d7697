"""A PNG per scene, coloured by instance (matplotlib, headless)."""

from __future__ import annotations

import numpy as np

__all__ = ["save_preview"]

_MAX_POINTS = 40_000  # a subsample is enough to see the instances, and keeps a preview under a second


def save_preview(scene: dict, path, *, labels=None, title: str | None = None, seed: int = 0) -> None:
    """Write a top view and an oblique view of a scene, objects coloured by instance, background grey.

    Parameters
    ----------
    scene : dict
        With ``points`` (N, 3) and ``instance`` (N,) (a scene dict or `efem_np.io.read_scene` result).
    path : str or path-like
        The PNG to write (atomically).
    labels : (N,) int, optional
        Colour by these labels instead of ``instance`` (e.g. a result file's ``labels``).
    title : str, optional
        Default: category, setup, seed and instance count.
    seed : int
        For the subsample of large scenes.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    from ..io import atomic_write

    pts = np.asarray(scene["points"], np.float64)
    lab = np.asarray(scene["instance"] if labels is None else labels, np.int64)
    if lab.shape != (len(pts),):
        raise ValueError(f"The parameter `labels` must have one label per point ({len(pts)}); got shape {lab.shape}")
    if len(pts) > _MAX_POINTS:
        idx = np.sort(np.random.default_rng(seed).choice(len(pts), _MAX_POINTS, replace=False))
        pts, lab = pts[idx], lab[idx]
    ids = np.unique(lab[lab >= 0])
    cmap = matplotlib.colormaps["tab20"]
    colours = np.tile([0.72, 0.72, 0.72, 1.0], (len(pts), 1))
    for k, i in enumerate(ids):
        colours[lab == i] = cmap(k % 20)
    if title is None:
        cat = scene.get("category") or ",".join(map(str, scene.get("categories", [])))
        title = f"{cat} {scene.get('setup', '')} seed {scene.get('seed', '')}: {len(ids)} instances"
    fig = Figure(figsize=(10, 5), dpi=100)
    ax = fig.add_subplot(1, 2, 1)
    order = np.argsort(pts[:, 2])  # draw low points first so the tops of objects stay visible
    ax.scatter(pts[order, 0], pts[order, 1], c=colours[order], s=1.0, linewidths=0)
    ax.set_aspect("equal")
    ax.set_title("top")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    ax3.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c=colours, s=0.5, linewidths=0, depthshade=False)
    ax3.view_init(elev=30, azim=-60)
    span = (pts.max(axis=0) - pts.min(axis=0)).max() / 2 if len(pts) else 1.0
    mid = (pts.max(axis=0) + pts.min(axis=0)) / 2 if len(pts) else np.zeros(3)
    for setter, m in zip((ax3.set_xlim, ax3.set_ylim, ax3.set_zlim), mid):
        setter(m - span, m + span)
    ax3.set_title("oblique")
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_write(path) as f:
        fig.savefig(f, format="png")
