"""Where the files that ship with the package live.

The repository keeps the shipped priors in the top-level ``weights/`` folder; setup.cfg installs that
folder as the data-only package ``efem_np.weights`` (``efem_np/weights/`` in site-packages). This
module hides the difference between an installed package and a source checkout.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["shipped_weights_dir"]

_PACKAGE_DIR = Path(__file__).resolve().parent


def shipped_weights_dir() -> Path:
    """The folder holding the shipped priors (``*.npz``) and their ``TRAINING.md``.

    Returns
    -------
    pathlib.Path
        ``efem_np/weights`` inside an installed package; in a source checkout (or an editable
        install), the repository's top-level ``weights/`` folder. If neither exists (a broken
        install), the installed location is returned, so callers can report it.
    """
    installed = _PACKAGE_DIR / "weights"
    if installed.is_dir():
        return installed
    checkout = _PACKAGE_DIR.parent / "weights"
    if checkout.is_dir():
        return checkout
    return installed
