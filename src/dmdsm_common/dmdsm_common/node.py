"""Running a node process: one entry point for every dmdsm node.

* Bad start-up parameters (a ValueError/TypeError from the node's constructor, an
  out-of-range or mistyped override that rclpy refuses) end the process with exit code 2
  and one line naming the problem, not a traceback.
* SIGINT and SIGTERM end it cleanly with exit code 0: the node's ``destroy_node`` runs (its
  worker threads stop, a recorder closes its bag). rclpy's own handler shuts the context
  down and then chains to the previously installed handler, which for SIGTERM would be the
  default (terminate, exit 143) — so a handler raising KeyboardInterrupt is installed first.
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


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
    """
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import (
        ExternalShutdownException,
        MultiThreadedExecutor,
        SingleThreadedExecutor,
    )
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    signal.signal(signal.SIGTERM, _interrupt)
    try:
        with rclpy.init(args=args):
            nodes: list[Any] = []
            try:
                for factory in factories:
                    nodes.append(factory())
            except (ValueError, TypeError, ParameterException) as exc:
                print(f'[{name}] refusing to start: bad parameter: {exc}', file=sys.stderr,
                      flush=True)
                for node in reversed(nodes):
                    node.destroy_node()
                return 2
            executor = (MultiThreadedExecutor(num_threads=threads) if threads > 1
                        else SingleThreadedExecutor())
            for node in nodes:
                executor.add_node(node)
            try:
                executor.spin()
            finally:
                for node in reversed(nodes):
                    node.destroy_node()
    except _rclpy.RCLError as exc:
        print(f'[{name}] refusing to start: {exc}', file=sys.stderr, flush=True)
        return 2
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

