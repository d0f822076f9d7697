"""Running independent pieces of work on several cores, with results independent of the core count.

The decoder's query chunks, the encoder's sub-batches, the winding-number queries and the
training kernels' batches are independent pieces, so each thread takes whole pieces and BLAS runs
single-threaded inside each (threadpoolctl): the elementwise passes between matmuls then run in
parallel too, and because a piece is always computed the same way, by one thread, the results are
bitwise identical whatever the thread count. This module is also the one place that decides how
many threads that is.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Sequence

import numpy as np

__all__ = ["usable_cores", "default_threads", "resolve_threads", "run_pieces"]


def default_threads() -> int:
    """Threads to use when the caller names none: ``EFEM_NP_THREADS`` if set, else `usable_cores()`."""
    env = os.environ.get("EFEM_NP_THREADS")
    if env:
        try:
            value = int(env)
        except ValueError:
            raise ValueError(f"EFEM_NP_THREADS must be a positive integer; got {env!r}") from None
        if value < 1:
            raise ValueError(f"EFEM_NP_THREADS must be a positive integer; got {env!r}")
        return value
    return usable_cores()


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS has one), ignoring the override."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def resolve_threads(threads, name: str = "threads") -> int:
    """`threads` checked as a positive int; None means `default_threads()`."""
    if threads is None:
        return default_threads()
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise ValueError(f"The parameter `{name}` must be None or a positive int; got {threads!r}")
    return int(threads)


_CONTROLLER = None
_EXECUTORS: dict = {}
_LOCK = threading.Lock()


def _blas_controller():
    # Building a ThreadpoolController scans every loaded shared library (milliseconds); the
    # decoder runs thousands of small batches during mesh extraction, so build it once.
    global _CONTROLLER
    if _CONTROLLER is None:
        from threadpoolctl import ThreadpoolController

        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER


def _executor(threads: int) -> ThreadPoolExecutor:
    # One long-lived pool per thread count: starting threads on every call costs more than a
    # small decoder batch, and on a busy machine a new thread may wait a whole time slice to run.
    with _LOCK:
        pool = _EXECUTORS.get(threads)
        if pool is None:
            pool = _EXECUTORS[threads] = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="efem_np")
        return pool


def run_pieces(fn: Callable, pieces: Sequence, threads: int | None = None) -> list:
    """``[fn(p) for p in pieces]``, spread over `threads` threads with single-threaded BLAS."""
    threads = default_threads() if threads is None else int(threads)
    with _blas_controller().limit(limits=1, user_api="blas"):
        if threads <= 1 or len(pieces) <= 1 or threading.current_thread().name.startswith("efem_np"):
            return [fn(p) for p in pieces]
        return list(_executor(threads).map(fn, pieces))
