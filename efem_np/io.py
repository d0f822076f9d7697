"""Files in and out.

`atomic_write` is how every file of this package is written (weight files, training checkpoints,
data caches, result files): into a temporary file in the target's folder, flushed to disk, then
renamed over the target, so a reader never sees a half-written file and an interrupted write
leaves the old file intact.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile

__all__ = ["atomic_write"]


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb"):
    """Context manager yielding a file object whose content replaces `path` only on success.

    Parameters
    ----------
    path : str or path-like
        The target; its folder must exist.
    mode : "wb" or "w"

    Examples
    --------
    >>> with atomic_write("weights/mug.npz") as f:          # doctest: +SKIP
    ...     np.savez_compressed(f, **arrays)
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"The parameter `mode` must be 'wb' or 'w'; got {mode!r}")
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    if hasattr(os, "O_DIRECTORY"):  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
