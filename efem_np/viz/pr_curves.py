"""Precision-recall curves of one or several methods' evaluations."""

from __future__ import annotations

import math

from ._figure import check_path, new_figure, save_if_asked

__all__ = ["plot_pr_curves"]


def _panels_of(result, where):
    """{panel title: class dict with 'pr'} of an `evaluate` or `evaluate_files` result."""
    if not isinstance(result, dict) or not ("classes" in result or "groups" in result):
        raise TypeError(f"The parameter `results` must hold the dicts of efem_np.evaluation.evaluate or "
                        f"evaluate_files; {where} is {type(result).__name__}")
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
            raise ValueError(f"The parameter `results` must be computed with curves=True (efem_np.evaluation.evaluate "
                             f"or evaluate_files); {where} has no precision-recall points for {title!r}")
    return out


def plot_pr_curves(results, *, iou: float = 0.5, path=None, title: str | None = None, figsize=None, dpi: int = 100):
    """Precision-recall curves of one or several methods' evaluations, one panel per class (and group).

    Parameters
    ----------
    results : dict
        An `efem_np.evaluation.evaluate` or `evaluate_files` result computed with ``curves=True``,
        or a mapping ``{method name: such a result}`` to compare methods on the same scenes.
    iou : float
        The IoU threshold: 0.25 or one of ``efem_np.evaluation.IOU_THRESHOLDS`` (0.5 ... 0.9).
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
    from ..evaluation import IOU_THRESHOLDS

    check_path(path)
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
    fig = new_figure(figsize or (4.2 * ncols, 3.8 * nrows), dpi)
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
    return save_if_asked(fig, path)
