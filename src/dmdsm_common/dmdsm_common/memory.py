"""Hand the heap memory a drained backlog freed back to the OS (glibc ``malloc_trim``).

Why: a node off the per-pulse path (msm_node, the recorder) queues what its worker has not
handled yet, so a slow stretch of the machine leaves thousands of 16 KB RawScans in its
queue. Once the worker has caught up, CPython frees them, but glibc keeps the pages of a
heap whose top is pinned by a few live objects: the process's RSS stays at the backlog's
high-water mark for the rest of its life (measured in the 10-minute soak: msm_node +113 MB,
the recorder +68 MB after one transient backlog, then flat; docs/performance.md). A leak
and a drained queue then look the same. ``malloc_trim(0)`` returns every free page of every
arena (``madvise(MADV_DONTNEED)`` on the free chunks), so RSS follows what is in use.

Elsewhere than glibc (musl, macOS) the call does not exist: :func:`release_free_memory`
returns False and nothing else changes.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
from collections.abc import Callable

__all__ = ['BacklogTrim', 'release_free_memory']

@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6')
        fn = libc.malloc_trim
    except (OSError, AttributeError):
        return None
    fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
    return fn


def release_free_memory() -> bool:
    """``malloc_trim(0)``: return the free heap pages of this process to the OS; returns
    whether any memory was released (False also where the C library lacks the call)."""
    fn = _malloc_trim()
    return bool(fn(0)) if fn is not None else False


class BacklogTrim:
    """Trims the heap once after each backlog: call :meth:`note` with the queue's length
    whenever the worker has taken from it. After the queue held more than ``threshold``
    items, the first ``note(0)`` calls ``trim`` (default :func:`release_free_memory`) and
    the next trim waits for the next backlog, so a queue that keeps up costs nothing."""

    def __init__(self, threshold: int = 1000,
                 trim: Callable[[], bool] = release_free_memory) -> None:
        if threshold < 1:
            raise ValueError(f'threshold must be >= 1, got {threshold!r}')
        self.threshold, self._trim = int(threshold), trim
        self._armed = False
        self.trims = 0

    def note(self, queued: int) -> bool:
        """Record the queue length; returns True when this call trimmed."""
        if queued > self.threshold:
            self._armed = True
            return False
        if queued == 0 and self._armed:
            self._armed = False
            self._trim()
            self.trims += 1
            return True
        return False
