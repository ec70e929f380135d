"""One BLAS / OpenMP thread per dmdsm process unless the user says otherwise.

Every dmdsm package calls :func:`default_one_blas_thread` first thing in its ``__init__``, so
it runs before numpy / scipy load OpenBLAS (which reads these variables once, at load time).
Why one thread, measured on the 2-core machine (docs/performance.md):

* Same numbers everywhere: threaded BLAS sums in an order that depends on the thread count,
  so a node and ``dmdsm process`` with different pools differed in the last bits of the GP
  contour. With the same setting in every process they are identical on any machine.
* The live graph runs five processes on two cores; OpenBLAS worker threads spin-wait after
  each call and took CPU the nodes needed (tof_node at 100 pulses/s: 0.65 -> 0.30 cores;
  500 pulses/s went from cut after 15 s to lossless).
* ``dmdsm process`` on the 10 000-pulse bag: 14.9 s -> 13.2 s (its matrices are small).

A value the user set (e.g. ``OPENBLAS_NUM_THREADS=2``) is kept: ``setdefault`` only. Set it
for the whole graph and the offline path alike to keep their results identical.
"""

from __future__ import annotations

import os
from typing import Any

#: the variables BLAS / OpenMP runtimes read at load time
BLAS_THREAD_VARS = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS',
                    'VECLIB_MAXIMUM_THREADS', 'NUMEXPR_NUM_THREADS')


def default_one_blas_thread() -> None:
    """Set each of :data:`BLAS_THREAD_VARS` to ``1`` where the environment does not set it.

    Has an effect only on libraries loaded afterwards (and on child processes)."""
    for name in BLAS_THREAD_VARS:
        os.environ.setdefault(name, '1')


class PacedExecutor:
    """A ``concurrent.futures``-style executor that runs each task at once in the calling
    thread and then sleeps so that the thread is busy at most ``duty`` of the time.

    For background work split into chunks (the GP contour): the results and their order are
    those of running the chunks in a loop, but the work never holds a whole core for long, so
    the per-pulse threads of the graph keep their share of the two cores while it runs.
    """

    _max_workers = 1  # what dmdsm_fusion.contour._each reads to bound its look-ahead

    def __init__(self, duty: float, stop: Any = None) -> None:
        if not 0.0 < duty <= 1.0:
            raise ValueError(f'duty must be in (0, 1], got {duty!r}')
        self.duty, self._stop = float(duty), stop

    def submit(self, fn: Any, *args: Any, **kwargs: Any) -> Any:
        """Run ``fn(*args, **kwargs)`` now; returns a done Future with its result or error."""
        import time
        from concurrent.futures import Future

        future: Future = Future()
        t0 = time.monotonic()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - handed to the caller by result()
            future.set_exception(exc)
        rest = (time.monotonic() - t0) * (1.0 / self.duty - 1.0)
        if rest > 0:
            if self._stop is not None:
                self._stop.wait(rest)
            else:
                time.sleep(rest)
        return future
