"""Figures and their PNG files: the one place a picture is created and written."""

from __future__ import annotations

import os
from pathlib import Path


def new_figure(figsize, dpi=100):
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
    from ..io import atomic_write

    p = Path(os.fspath(path))
    if p.suffix.lower() != ".png":
        raise ValueError(f"The parameter `path` must be a .png file; got {str(p)!r}")
    if not p.parent.is_dir():
        raise FileNotFoundError(f"The parameter `path` must be in an existing folder; {str(p.parent)!r} does not exist")
    with atomic_write(p) as f:
        fig.savefig(f, format="png", dpi=dpi)
    return p


def save_if_asked(fig, path):
    if path is not None:
        save_png(fig, path)
    return fig


def check_path(path):
    """Fail early (before the work) on a bad `path`."""
    if path is None:
        return
    p = Path(os.fspath(path))
    if p.suffix.lower() != ".png":
        raise ValueError(f"The parameter `path` must be a .png file; got {str(p)!r}")
    if not p.parent.is_dir():
        raise FileNotFoundError(f"The parameter `path` must be in an existing folder; {str(p.parent)!r} does not exist")
