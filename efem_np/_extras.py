"""Optional dependencies (the setup.cfg extras): one error type, one message per extra.

Every place that needs an optional package asks `require` (or `available`, where it can go on
without one), so a missing one always gives the same
`MissingExtraError` naming the pip line that fixes it, and the command line turns it into exit
code 2 with that one line.
"""

from __future__ import annotations

import importlib.util

__all__ = ["MissingExtraError", "require", "available", "install_hint"]

# extra -> the pip line that provides it
_INSTALL = {
    "viz": "pip install 'efem_np[viz]' (or pip install matplotlib)",
    "batch": "pip install 'efem_np[batch]' (or pip install 'dask[distributed]')",
    # torch first and pinned to a CPU build: an unpinned torch request on Linux takes a CUDA build
    # of several GB. Where no local CPU wheel is at hand, PyTorch's own CPU index serves one.
    "train": ("pip install torch --index-url https://download.pytorch.org/whl/cpu (a CPU build; plain "
              "`pip install torch` pulls a multi-GB CUDA build on Linux), then pip install 'efem_np[train]'"),
}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message says how to install it."""


def install_hint(extra: str) -> str:
    """The pip line that installs `extra`."""
    return _INSTALL[extra]


def available(module: str) -> bool:
    """Whether `module` can be imported, without importing it (an import hook that hides it counts as absent)."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def require(module: str, extra: str, who: str, *, shown: str | None = None) -> None:
    """Raise `MissingExtraError` ("<who> needs <shown or module>: <pip line>") unless `module` is there.

    The module is looked up, not imported: the caller imports it where it is used.

    Examples
    --------
    >>> require("matplotlib", "viz", "--png")   # doctest: +SKIP
    """
    if not available(module):
        raise MissingExtraError(f"{who} needs {shown or module}: {install_hint(extra)}")
