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
