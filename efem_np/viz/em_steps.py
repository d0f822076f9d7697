"""Pictures of an EM run: the proposals at chosen solver stages, and the active proposals per step."""

from __future__ import annotations

import numpy as np

from ..solver.trace import EMTrace
from ._camera import frame, parse_view, view_basis
from ._draw import GREY, check_max_points, default_point_size, draw_points, label_colours, palette, subsample
from ._figure import check_path, new_figure, save_if_asked

__all__ = ["plot_em_steps"]


def _proposal_colours(ids):
    """Distinct, repeatable colours for many proposals (golden-ratio hues by proposal id)."""
    from matplotlib.colors import hsv_to_rgb

    ids = np.asarray(ids, np.float64)
    hsv = np.stack([(ids * 0.6180339887) % 1.0, 0.55 + 0.4 * ((ids * 0.3819660113) % 1.0),
                    0.6 + 0.35 * ((ids * 0.7548776662) % 1.0)], axis=1)
    return hsv_to_rgb(hsv)


def _draw_stage(ax, points, stage, basis, size, rng_rows, trajectories_from=None):
    owner = stage.owner(len(points))
    rows = rng_rows
    colours = np.tile(np.asarray(GREY), (len(rows), 1))
    inside = owner[rows] >= 0
    colours[inside] = _proposal_colours(stage.ids[owner[rows][inside]])
    draw_points(ax, points[rows], colours, basis, size)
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
        From `efem_np.solver.trace.trace_segment`. None draws only what a `Segmentation` holds: ``final`` and the
        counts (the solver keeps no intermediate proposals).
    seg : Segmentation, optional
        Needed for ``final`` and the counts.
    stages : sequence of str
        Stage keys (`EMStage.key`: ``initial``, ``step0``, ``converged``, ``deduplicated``,
        ``rejected``, ``joint``, ``joint rejected``, ...) and ``final``.
    episode : int
        The episode of the trace stages.
    view : str or (azimuth, elevation)
        See `efem_np.viz.VIEWS`; default top-down.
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
    from ..segmentation import Segmentation

    check_path(path)
    check_max_points(max_points)
    if trace is not None and not isinstance(trace, EMTrace):
        raise TypeError(f"The parameter `trace` must be an EMTrace (from efem_np.solver.trace.trace_segment) or "
                        f"None; got {type(trace).__name__}")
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
    name, (az, el) = parse_view(view)
    basis = view_basis(az, el)

    import matplotlib.gridspec as gridspec

    n = len(stages)
    counts = seg is not None and len(seg.active_counts)
    fig = new_figure(figsize or (4.2 * n, 4.6 + (1.9 if counts else 0.0)), dpi)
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
        frame(ax, all_pts, basis)
        if st is None:
            finite = np.isfinite(seg.points).all(axis=1)
            pts = np.asarray(seg.points, np.float64)
            rows = np.flatnonzero(finite)[subsample(int(finite.sum()), max_points, seed)]
            draw_points(ax, pts[rows], label_colours(seg.labels[rows]), basis, default_point_size(len(rows), n),
                         background=seg.labels[rows] < 0)
            right, up, _ = basis
            pal = palette()
            for j in range(len(seg)):
                m = seg.masks[j] & finite
                if m.any():
                    q = pts[m]
                    ax.text(float((q @ right).mean()), float((q @ up).max()), f"{seg.scores[j]:.2f}", fontsize=7,
                            ha="center", va="bottom", zorder=5,
                            bbox=dict(boxstyle="round,pad=0.1", fc=(*pal[j % len(pal)], 0.4), ec="none"))
            ax.set_title(f"final: {len(seg)} instance{'s' if len(seg) != 1 else ''}", fontsize=9)
        else:
            rows = subsample(len(trace.points), max_points, seed)
            _draw_stage(ax, trace.points.astype(np.float64), st, basis, default_point_size(len(rows), n), rows,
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
    return save_if_asked(fig, path)
