"""The one formatter of error lines: the CLI, the batch runner and the bench report an exception
as a single line, so a log stays one record per line."""

from __future__ import annotations

__all__ = ["one_line"]


def one_line(exc: BaseException, *, with_type: bool = False) -> str:
    """The message of `exc` on one line (its lines joined by spaces), optionally after its type."""
    text = " ".join(line.strip() for line in str(exc).splitlines() if line.strip())
    if with_type:
        return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return text or type(exc).__name__
