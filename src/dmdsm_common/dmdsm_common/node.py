"""Running a node process: one entry point for every dmdsm node.

* Bad start-up parameters (a ValueError/TypeError from the node's constructor, an
  out-of-range or mistyped override that rclpy refuses) end the process with exit code 2
  and one line naming the problem, not a traceback.
* SIGINT and SIGTERM end it cleanly with exit code 0: the node's ``destroy_node`` runs (its
  worker threads stop, a recorder closes its bag). rclpy's own handler shuts the context
  down and then chains to the previously installed handler, which for SIGTERM would be the
  default (terminate, exit 143) — so a handler raising KeyboardInterrupt is installed first.
* A process that hangs can say where: SIGUSR1 writes every thread's Python stack to stderr
  (the node's log), a shutdown still running after ``SHUTDOWN_WATCHDOG_S`` writes them by
  itself, and a process still alive that long after its nodes were destroyed writes them and
  exits with code 1 (:func:`shutting_down`, :func:`arm_shutdown_watchdog`).
"""

from __future__ import annotations

import contextlib
import faulthandler
import math
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

#: seconds a shutdown may take before every thread's stack is written to stderr
SHUTDOWN_WATCHDOG_S = 10.0


def arm_shutdown_watchdog(seconds: float | None = None, *, exit: bool = False) -> None:
    """Watch a process that is shutting down; ``seconds`` defaults to ``SHUTDOWN_WATCHDOG_S``.

    ``exit=False`` (armed when the spin returns): every ``seconds`` write every thread's
    Python stack to stderr (the node's log) for as long as the shutdown takes, so a hang
    says where; a long but legitimate one (a recorder writing its backlog) goes on.
    ``exit=True`` (armed once the nodes are destroyed: what they had is written and closed):
    if the process has still not ended ``seconds`` later (the rclpy context's shutdown, DDS
    teardown, the interpreter's exit), write the stacks once and end it with exit code 1.
    A deadlock inside Fast DDS (eProsima/Fast-DDS#6502, seen here at start-up) then ends
    the process instead of keeping it, and whoever waits for it, forever.

    The dump and the exit come from faulthandler's own C thread, so they work while the
    main thread is blocked in C code holding the GIL. Re-arming replaces the previous
    watch; a caller that goes on in-process after a node's run returns calls
    :func:`disarm_shutdown_watchdog`.
    """
    faulthandler.dump_traceback_later(SHUTDOWN_WATCHDOG_S if seconds is None else seconds,
                                      repeat=not exit, file=sys.stderr, exit=exit)


@contextlib.contextmanager
def shutting_down() -> Iterator[None]:
    """Around a process's node teardown (once its spin returned): the stacks every
    ``SHUTDOWN_WATCHDOG_S`` while it runs, and the exit watch once it is done
    (:func:`arm_shutdown_watchdog`)."""
    arm_shutdown_watchdog()
    yield
    arm_shutdown_watchdog(exit=True)


def disarm_shutdown_watchdog() -> None:
    """Cancel :func:`arm_shutdown_watchdog` (nothing happens if it was not armed)."""
    faulthandler.cancel_dump_traceback_later()


def enable_stack_dumps() -> bool:
    """SIGUSR1 writes every thread's Python stack to stderr (``kill -USR1 <pid>`` on a node
    that seems stuck). Only from the main thread; returns whether it was installed."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return False
    faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True)
    return True


@contextlib.contextmanager
def until_shutdown(context: Any = None) -> Iterator[None]:
    """Around a spin: the end a SIGINT / SIGTERM gives it is a clean end, whichever way it
    surfaces: KeyboardInterrupt, ExternalShutdownException, or an RCLError the executor
    raises because rclpy's signal handler shut the context down under it (seen: SIGTERM
    while it was building its next wait set, "the given context is not valid"). An RCLError
    while ``context`` (default: rclpy's) is still up is a real error and propagates."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    try:
        yield
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy.RCLError:
        if rclpy.ok(context=context):
            raise


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def bad_parameter_errors() -> tuple[type[BaseException], ...]:
    """What a node's constructor raises for a bad start-up parameter: rclpy's
    ParameterException family (out of range: InvalidParameterValueException, wrong type:
    InvalidParameterTypeException, ...) and ValueError / TypeError from the node's own
    checks (rclpy imported here, as everywhere in this module, only when a node runs)."""
    from rclpy.exceptions import ParameterException

    return (ValueError, TypeError, ParameterException)


def refuse_to_start(name: str, what: Any) -> int:
    """Say in one line why node ``name`` does not start; returns the exit code, 2."""
    print(f'[{name}] refusing to start: {what}', file=sys.stderr, flush=True)
    return 2


def start_node(factory: Callable[[], Any], name: str) -> Any:
    """Build a node (:func:`_construct`), or refuse to start: returns the node, or exit code
    2 after one line on stderr for a bad start-up parameter (:func:`bad_parameter_errors`).
    Any other exception propagates (the caller reports its own configuration errors)."""
    try:
        return _construct(factory)
    except bad_parameter_errors() as exc:
        return refuse_to_start(name, f'bad parameter: {exc}')


def init_context(args: list[str] | None, name: str) -> Any:
    """``rclpy.init(args=args)``, or exit code 2 after one line if rcl cannot parse the
    arguments (e.g. a malformed ``-p`` rule)."""
    import rclpy
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    try:
        return rclpy.init(args=args)
    except _rclpy.RCLError as exc:
        return refuse_to_start(name, exc)


def _construct(factory: Callable[[], Any]) -> Any:
    """``factory()``; for a node class (or a ``functools.partial`` of one), a node whose
    constructor raises is destroyed before the exception propagates. Left to the garbage
    collector, its handles outlived the rclpy context and the process sometimes ended with
    SIGSEGV instead of exit code 2 (seen in a loaded test run of a refused driver_node)."""
    cls = getattr(factory, 'func', factory)
    if not isinstance(cls, type):
        return factory()
    from rclpy.node import Node

    args, kwargs = getattr(factory, 'args', ()), getattr(factory, 'keywords', None) or {}
    node = cls.__new__(cls)
    try:
        node.__init__(*args, **kwargs)
    except BaseException:
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001 - the subclass's cleanup met a half-built node
            with contextlib.suppress(Exception):  # rclpy's own init may not have completed
                Node.destroy_node(node)
        raise
    return node


def attach_periodic_trim(node: Any, period: float | None = None,
                         trim: Callable[[], bool] | None = None) -> Any:
    """Return this process's free heap pages to the OS every ``period`` seconds (default
    ``TRIM_PERIOD_S``) on ``node``'s executor; a trim that released memory is counted as
    ``memory_trims`` on the node's diagnostics when it has them (:mod:`dmdsm_common.memory`).
    One per process. Returns the timer."""
    from dmdsm_common.memory import TRIM_PERIOD_S, release_free_memory

    do_trim = trim or release_free_memory

    def tick() -> None:
        if do_trim() and getattr(node, 'diag', None) is not None:
            node.diag.count('memory_trims')

    return node.create_timer(TRIM_PERIOD_S if period is None else period, tick)


def process_housekeeping(node: Any) -> Any:
    """What every dmdsm node process does once its nodes are built: the periodic heap trim
    on ``node`` (:func:`attach_periodic_trim`), its start-up objects frozen out of the
    cyclic collector's passes (:func:`dmdsm_common.memory.freeze_startup_objects`; their
    number is the ``gc_frozen_objects`` gauge of the node's diagnostics when it has them).
    Returns the trim timer."""
    from dmdsm_common.memory import freeze_startup_objects

    timer = attach_periodic_trim(node)
    frozen = freeze_startup_objects()
    if getattr(node, 'diag', None) is not None:
        node.diag.set('gc_frozen_objects', frozen)
    return timer


def run_node(factory: Callable[[], Any], name: str, args: list[str] | None = None,
             threads: int = 1) -> int:
    """Create the node with ``factory`` and spin it until shutdown; returns the exit code."""
    return run_nodes([factory], name, args, threads)


def run_nodes(factories: Sequence[Callable[[], Any]], name: str,
              args: list[str] | None = None, threads: int = 1) -> int:
    """Several nodes in one process (composition): created in order with one rclpy context,
    spun by one executor (``threads`` > 1: multi-threaded), destroyed in reverse order.

    Each node reads its parameters from the context's arguments as it would alone
    (``--params-file`` sections per node name). Exit codes as for :func:`run_node`; a bad
    parameter of any node refuses the whole process (the nodes created so far are destroyed).
    The process gets dmdsm's DDS endpoint profiles, a periodic heap trim and its start-up
    objects frozen out of the cyclic collector's passes (:mod:`dmdsm_common.memory`), stack
    dumps on SIGUSR1 (:func:`enable_stack_dumps`), and a shutdown that hangs writes every
    thread's stack to the log (:func:`arm_shutdown_watchdog`).
    """
    import rclpy
    from rclpy.executors import (
        ExternalShutdownException,
        MultiThreadedExecutor,
        SingleThreadedExecutor,
    )
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    from dmdsm_common.memory import use_dynamic_dds_history

    enable_stack_dumps()  # from the start: a hang creating the DDS participant shows too
    signal.signal(signal.SIGTERM, _interrupt)
    use_dynamic_dds_history()
    try:
        with rclpy.init(args=args):
            nodes: list[Any] = []
            try:
                for factory in factories:
                    nodes.append(_construct(factory))
            except bad_parameter_errors() as exc:
                for node in reversed(nodes):
                    node.destroy_node()
                return refuse_to_start(name, f'bad parameter: {exc}')
            process_housekeeping(nodes[0])
            executor = (MultiThreadedExecutor(num_threads=threads) if threads > 1
                        else SingleThreadedExecutor())
            for node in nodes:
                executor.add_node(node)
            try:
                with until_shutdown():
                    executor.spin()
            finally:
                with shutting_down():
                    for node in reversed(nodes):
                        node.destroy_node()
    except _rclpy.RCLError as exc:
        return refuse_to_start(name, exc)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return 0


def create_draining_subscription(node: Any, msg_type: Any, topic: str,
                                 callback: Callable[..., None], qos: Any, *,
                                 raw: bool = False, with_info: bool = False,
                                 limit: int = 256) -> Any:
    """A subscription whose callback also takes the messages already waiting behind the one
    the executor took, up to ``limit`` per call, in arrival order.

    Why: on this machine rclpy spends ~0.5 ms of CPU per executor wake-up (the wait set is
    rebuilt and waited on in Python) and ~0.1 ms per message taken straight from the handle
    (``bench/bench_transport.py``). Under load messages queue up, and taking them in one
    callback makes the cost per message fall as the rate rises instead of staying at the
    wake-up cost. ``limit`` bounds one call so that timers and services of the node still
    run. Order is preserved: the executor takes from a subscription only inside its
    (mutually exclusive) callback group, so nothing else takes from it meanwhile.

    ``callback(msg)``, or ``callback(msg, info)`` with ``with_info`` (``info`` is the
    message-info dict rclpy gives: ``source_timestamp``, ``received_timestamp``, ...).

    The dmdsm nodes take their per-pulse inputs with :class:`PolledIntake` instead (cheaper
    still); this stays for subscriptions that must run in the executor, and as the
    ``drained`` peer of ``bench/bench_transport.py``.
    """
    from rclpy.exceptions import InvalidHandle

    subscription: list[Any] = []

    def take_rest() -> None:
        handle = subscription[0].handle
        for _ in range(limit - 1):
            try:
                with handle:
                    taken = handle.take_message(msg_type, raw)
            except InvalidHandle:  # destroyed meanwhile (node shutting down)
                return
            if taken is None:
                return
            if with_info:
                callback(taken[0], taken[1])
            else:
                callback(taken[0])

    if with_info:
        def on_message(msg: Any, info: Any) -> None:
            callback(msg, info)
            take_rest()
    else:
        def on_message(msg: Any) -> None:  # type: ignore[misc]
            callback(msg)
            take_rest()

    subscription.append(node.create_subscription(msg_type, topic, on_message, qos, raw=raw))
    return subscription[0]


#: seconds without a message after which a :class:`PolledIntake` stops polling and waits
INTAKE_IDLE_AFTER_S = 0.01


class PolledIntake:
    """Subscriptions taken by one thread every ``period`` seconds instead of by the executor.

    Why: rclpy's executor rebuilds and waits on its wait set in Python at every wake-up. For
    16 KB RawScans at 1000/s (``bench/bench_transport.py``, one run) a plain subscription took
    0.53 ms of CPU per message arriving alone and 0.24 ms in bursts of 10, a draining one 0.50
    / 0.11 ms; a thread that sleeps ``period`` and takes what waits took 0.10 / 0.08 ms (2 ms)
    and 0.06 / 0.04 ms (20 ms). The price is up to ``period`` of latency per hop.

    Idle, it does not poll: after ``idle_after`` seconds of rounds that took nothing it waits
    in an rcl wait set on its subscriptions until one holds a message (then takes at once) or
    ``subscribe`` / ``close`` wakes it. A wake-up costs ~70 us of CPU on this machine, so a
    2 ms poll alone was ~0.04 cores per node with nothing arriving (``bench_startup.py``'s
    ``idle_cpu_cores``). ``idle_after`` (default 10 ms) is above the driver's 5 ms publish
    period, so a stream at any rate keeps the intake polling and its batches as they were.

    The subscriptions live on a hidden helper node (``_<node>_intake``, no parameter services,
    no rosout) that no executor spins, so nothing else takes from them: each is taken in
    arrival order, all that waits each round (``limit`` per subscription per round; a round
    that hit the limit is followed at once by the next). Topic names are resolved with the
    owning node's remappings. ``callback(msg)`` or ``callback(msg, info)`` runs on the intake
    thread: it must be thread-safe against the node's executor callbacks. A callback that
    raises is logged and counted (``intake_errors``) and the intake goes on. Call
    :meth:`close` before destroying the owning node.
    """

    def __init__(self, node: Any, period: float, diag: Any = None, limit: int = 256,
                 idle_after: float = INTAKE_IDLE_AFTER_S) -> None:
        import threading

        from rclpy.node import Node

        if not period > 0:
            raise ValueError(f'intake period must be > 0 s, got {period!r}')
        self.period, self.limit, self._diag = float(period), int(limit), diag
        # empty rounds in a row after which the thread waits for a message instead of polling
        self._idle_rounds = max(1, math.ceil(float(idle_after) / self.period))
        #: True while the thread waits for a message (idle); for tests and diagnostics
        self.waiting = False
        self._logger = node.get_logger()
        self._resolve = node.resolve_topic_name
        self._helper = Node(f'_{node.get_name()}_intake', namespace=node.get_namespace(),
                            context=node.context, use_global_arguments=False,
                            start_parameter_services=False, enable_rosout=False)
        # (subscription, type, raw, callback, with_info, batch)
        self._subs: list[tuple[Any, Any, bool, Callable[..., None], bool, bool]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = self._helper.create_guard_condition(lambda: None)  # subscribe / close
        self._wait_failed = False
        self._thread = threading.Thread(target=self._run, name='intake', daemon=True)
        self._thread.start()

    @property
    def native_id(self) -> int | None:
        """The OS thread id of the intake thread (for its scheduling policy)."""
        return self._thread.native_id

    def subscribe(self, msg_type: Any, topic: str, callback: Callable[..., None], qos: Any, *,
                  raw: bool = False, with_info: bool = False, batch: bool = False) -> Any:
        """Subscribe ``topic`` (resolved with the owning node's remappings); returns the
        rclpy Subscription (for its matched-publisher count). ``batch``: the callback gets
        the list of what one round took (``msg`` or ``(msg, info)`` items), never empty, so a
        worker downstream can process a burst as one vectorised batch."""
        sub = self._helper.create_subscription(msg_type, self._resolve(topic),
                                               lambda _msg: None, qos, raw=raw)
        with self._lock:
            self._subs.append((sub, msg_type, raw, callback, with_info, batch))
        self._wake.trigger()  # a thread waiting for a message waits on the new one too
        return sub

    def _call(self, sub: Any, callback: Callable[..., None], *args: Any) -> None:
        try:
            callback(*args)
        except Exception as exc:  # noqa: BLE001 - the intake must go on
            self._logger.error(f'intake callback on {sub.topic_name} raised {exc!r}')
            if self._diag is not None:
                self._diag.count('intake_errors')

    def _run(self) -> None:
        from rclpy.exceptions import InvalidHandle

        full = False
        empty = 0  # rounds in a row that took nothing
        while not self._stop.is_set():
            if not full:
                if empty >= self._idle_rounds:
                    self._wait_for_message()
                else:
                    # time.sleep, not self._stop.wait(period): a Condition wait with a
                    # timeout costs ~2x the CPU per wake-up (55 vs 29 us here)
                    time.sleep(self.period)
                if self._stop.is_set():
                    return
            with self._lock:
                subs = list(self._subs)
            full = False
            took = False
            for sub, msg_type, raw, callback, with_info, batch in subs:
                got = []
                for _ in range(self.limit):
                    try:
                        with sub.handle:
                            taken = sub.handle.take_message(msg_type, raw)
                    except InvalidHandle:  # destroyed meanwhile (shutting down)
                        return
                    if taken is None:
                        break
                    took = True
                    item = taken if with_info else taken[0]
                    if batch:
                        got.append(item)
                    elif with_info:
                        self._call(sub, callback, *item)
                    else:
                        self._call(sub, callback, item)
                else:
                    full = True  # the limit was reached: the next round follows at once
                if got:
                    self._call(sub, callback, got)
            empty = 0 if took else empty + 1

    def _wait_for_message(self) -> None:
        """Block until a subscription holds a message, the guard condition is triggered, or
        1 s passed (rcl_wait on a wait set of our own; the executor's Python machinery is not
        involved). If the wait set cannot be used the intake goes back to polling."""
        if self._wait_failed:
            time.sleep(self.period)
            return
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        with self._lock:
            subs = [entry[0] for entry in self._subs]
        try:
            with contextlib.ExitStack() as held:
                for sub in subs:
                    held.enter_context(sub.handle)
                held.enter_context(self._wake.handle)
                held.enter_context(self._helper.context.handle)
                wait_set = _rclpy.WaitSet(len(subs), 1, 0, 0, 0, 0,
                                          self._helper.context.handle)
                wait_set.clear_entities()
                for sub in subs:
                    wait_set.add_subscription(sub.handle)
                wait_set.add_guard_condition(self._wake.handle)
                self.waiting = True
                wait_set.wait(1_000_000_000)
        except Exception as exc:  # noqa: BLE001 - e.g. shutting down; never die, poll instead
            if not self._stop.is_set():
                self._wait_failed = True
                self._logger.warning(f'intake: waiting for messages failed ({exc!r}); '
                                     'polling every period instead')
            time.sleep(self.period)
        finally:
            self.waiting = False

    def close(self) -> None:
        """Stop the thread (after the round in progress) and destroy the helper node."""
        self._stop.set()
        self._wake.trigger()
        self._thread.join(timeout=5.0)
        self._helper.destroy_node()


#: how rmw_fastrtps reports a RELIABLE KEEP_ALL writer whose history stayed full (a reader
#: not acknowledging) for the writer's max_blocking_time
PUBLISH_TIMEOUT_TEXT = 'cannot publish data'


def publish_retrying(publisher: Any, msg: Any, stop: Any = None, diag: Any = None,
                     max_retries: int | None = None) -> bool:
    """``publisher.publish(msg)``, retried while the writer times out on a full history.

    A RELIABLE KEEP_ALL writer blocks while a reader has not acknowledged what it holds; after
    its max_blocking_time rmw_fastrtps gives up with "cannot publish data". That is flow
    control (a slow reader downstream), not a bad message: dropping the message there would
    lose a pulse, so it is published again (counted as ``publish_retries`` in ``diag``) until
    it goes out, ``stop`` (a ``threading.Event``) is set, or ``max_retries`` is reached. Other
    errors are raised. Returns whether the message was published.
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    tries = 0
    while True:
        try:
            publisher.publish(msg)
            return True
        except _rclpy.RCLError as exc:
            if PUBLISH_TIMEOUT_TEXT not in str(exc):
                raise
        tries += 1
        time.sleep(0.001)  # the write blocked max_blocking_time already; never spin hot
        if diag is not None:
            diag.count('publish_retries')
        if (stop is not None and stop.is_set()) or (max_retries is not None
                                                    and tries > max_retries):
            return False

