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

import contextlib
import os
from collections.abc import Iterator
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


#: values of the ``cpu_priority`` parameter (:func:`set_process_priority`)
CPU_PRIORITIES = ('normal', 'idle', 'realtime')

#: the ``SCHED_RR`` priority of ``'realtime'`` (1..99; above every normal thread, below the
#: kernel's own real-time threads and a robot's control loop, which ROS 2 setups run at 50-98)
REALTIME_PRIORITY = 10


def set_process_priority(priority: str) -> int:
    """Put every thread of this process (and the threads it starts later, which inherit the
    policy) under the scheduling policy of ``priority``; returns how many threads changed.

    ``'realtime'``: Linux ``SCHED_RR`` at :data:`REALTIME_PRIORITY`, for the per-pulse path
    (driver, tof, fusion): a thread that wakes up takes a core from any normal thread at once
    instead of waiting its turn. Its RELIABLE writers wait for their slowest reader, so the
    readers off that path (msm, recorder) take their input with a real-time intake thread
    (``intake_priority``; docs/performance.md). Round-robin, not
    FIFO, so that two busy threads of equal priority share a core. Threads and processes
    started later inherit it, except :class:`BackgroundProcess` children. Needs
    ``CAP_SYS_NICE`` (root) or an ``rtprio`` limit of at least :data:`REALTIME_PRIORITY`
    (``ulimit -r``; ``/etc/security/limits.conf``). The kernel's real-time throttling
    (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) keeps a little of each core
    for normal work even if a real-time thread never sleeps.

    ``'idle'``: Linux ``SCHED_IDLE``, a thread that runs only when no normal thread wants the
    core, and gives it up as soon as one wakes. For work off the per-pulse path (the GP
    contour; optionally the map and the recorder): on two cores shared by six processes it
    halved the fused-point latency's p99 at 1000 pulses/s, but work that must keep up with
    every pulse falls behind at that priority when the load nears capacity
    (docs/performance.md). Any user may lower a thread's priority; raising it back needs
    privileges, so this is meant for start-up. ``'normal'``: no change (the process keeps
    the policy it was started with, e.g. by ``chrt``).

    Raises:
        ValueError: ``priority`` is not one of :data:`CPU_PRIORITIES`.
        OSError: the platform lacks the policy or refused it (``PermissionError`` for
            ``'realtime'`` without the privilege; the message says how to grant it).
    """
    _check_priority(priority)
    if priority == 'normal':
        return 0
    return sum(set_thread_priority(tid, priority) for tid in _thread_ids())


def set_thread_priority(tid: int, priority: str) -> bool:
    """:func:`set_process_priority` for the one thread ``tid`` (a ``threading.Thread``'s
    ``native_id``; 0: the calling thread); returns whether it changed (False also when the
    thread has ended). Same errors."""
    _check_priority(priority)
    if priority == 'normal':
        return False
    if priority == 'idle':
        if not hasattr(os, 'SCHED_IDLE'):
            raise OSError('SCHED_IDLE is not available on this platform')
        policy, param = os.SCHED_IDLE, os.sched_param(0)
    else:
        if not hasattr(os, 'SCHED_RR'):
            raise OSError('SCHED_RR is not available on this platform')
        policy, param = os.SCHED_RR, os.sched_param(REALTIME_PRIORITY)
    try:
        if os.sched_getscheduler(tid) == policy:
            return False
        os.sched_setscheduler(tid, policy, param)
    except ProcessLookupError:  # the thread ended meanwhile
        return False
    except PermissionError as exc:
        raise PermissionError(
            exc.errno, f'{priority} scheduling refused ({exc.strerror}): it needs root '
            f'(CAP_SYS_NICE) or an rtprio limit >= {REALTIME_PRIORITY} (ulimit -r is '
            f'{_rtprio_limit()}; e.g. "@robot - rtprio {REALTIME_PRIORITY}" in '
            '/etc/security/limits.conf)') from None
    return True


def _rtprio_limit() -> str:
    try:
        import resource

        soft = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    except (ImportError, AttributeError, OSError):
        return 'unknown'
    return 'unlimited' if soft == resource.RLIM_INFINITY else str(soft)


def _check_priority(priority: str) -> None:
    if priority not in CPU_PRIORITIES:
        raise ValueError(f'cpu priority must be one of {CPU_PRIORITIES}, got {priority!r}')


def _thread_ids() -> list[int]:
    try:
        return [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:  # no procfs: the calling thread only
        return [0]


@contextlib.contextmanager
def _children_start_normal() -> Iterator[None]:
    """Within: processes the calling thread starts begin at normal priority even if the
    thread runs at a real-time one (``SCHED_RESET_ON_FORK`` on the thread, cleared after where
    the OS lets us; a real-time child would otherwise run its interpreter start-up ahead of
    the per-pulse threads)."""
    flag = getattr(os, 'SCHED_RESET_ON_FORK', 0)
    try:
        policy = os.sched_getscheduler(0)
        param = os.sched_getparam(0)
    except (AttributeError, OSError):
        policy = None
    realtime = bool(policy is not None and flag
                    and (policy & ~flag) in (os.SCHED_RR, os.SCHED_FIFO))
    if realtime:
        os.sched_setscheduler(0, policy | flag, param)
    try:
        yield
    finally:
        if realtime and not policy & flag:
            with contextlib.suppress(OSError):  # clearing it needs CAP_SYS_NICE
                os.sched_setscheduler(0, policy, param)


class BackgroundProcess:
    """Runs ``fn(*args)`` in a child process of its own (spawned, ``cpu_priority`` applied
    there) and waits for the result: background work that must share neither this process's
    GIL nor, with ``'idle'``, the cores the per-pulse threads need.

    ``fn`` and its arguments and result travel by pickle between this process and its own
    child (never across a trust boundary). The child is started at the first :meth:`run`
    and kept; one that died is replaced at the next call (the call that saw it die raises
    :class:`ChildProcessError`). Not thread-safe: one caller thread.
    """

    def __init__(self, priority: str = 'idle', name: str = 'background') -> None:
        _check_priority(priority)
        self.priority, self.name = priority, name
        self._proc: Any = None
        self._conn: Any = None

    @property
    def pid(self) -> int | None:
        """The child's pid, or None before the first call / after :meth:`close`."""
        return self._proc.pid if self._proc is not None else None

    def _start(self) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context('spawn')  # never fork a process with DDS threads
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, self.priority), daemon=True,
                                 name=self.name)
        with _children_start_normal():
            self._proc.start()
        child.close()
        self._conn = parent

    def run(self, fn: Any, *args: Any, stop: Any = None, poll: float = 0.1) -> Any:
        """``fn(*args)`` in the child; its result, or its exception re-raised here.

        ``stop``: a ``threading.Event``; when it is set while waiting, the child is stopped
        and :class:`InterruptedError` raised.

        Raises:
            ChildProcessError: the child died during the call.
            InterruptedError: ``stop`` was set.
        """
        if self._proc is None or not self._proc.is_alive():
            self._discard()
            self._start()
        try:
            self._conn.send((fn, args))
            while not self._conn.poll(poll):
                if stop is not None and stop.is_set():
                    self.close()
                    raise InterruptedError(f'{self.name}: stopped while waiting')
                if not self._proc.is_alive():
                    raise ChildProcessError(
                        f'{self.name} process died (exit code {self._proc.exitcode})')
            ok, value = self._conn.recv()
        except (EOFError, BrokenPipeError, ConnectionResetError) as exc:
            code = self._proc.exitcode if self._proc is not None else None
            self._discard()
            raise ChildProcessError(f'{self.name} process died ({exc!r}, exit code {code})'
                                    ) from None
        if not ok:
            raise value
        return value

    def _discard(self) -> None:
        if self._conn is not None:
            self._conn.close()
        if self._proc is not None and self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=2.0)
        self._proc = self._conn = None

    def close(self) -> None:
        """Stop the child (at once: its work in progress is dropped)."""
        self._discard()


def _serve(conn: Any, priority: str) -> None:
    """Child side of :class:`BackgroundProcess`: run what arrives until the pipe closes."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the group: the parent stops us
    default_one_blas_thread()
    with contextlib.suppress(OSError):  # no SCHED_IDLE: the work is done at normal priority
        set_process_priority(priority)
    while True:
        try:
            fn, args = conn.recv()
        except (EOFError, OSError):
            return
        except Exception as exc:  # noqa: BLE001 - e.g. a function this child cannot import
            conn.send((False, RuntimeError(f'cannot read the call: {exc!r}')))
            continue
        try:
            reply = (True, fn(*args))
        except Exception as exc:  # noqa: BLE001 - handed to the caller
            reply = (False, exc)
        try:
            conn.send(reply)
        except Exception as exc:  # noqa: BLE001 - an unpicklable result or exception
            conn.send((False, RuntimeError(f'cannot return the result: {exc!r}')))
