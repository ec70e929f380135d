"""Thread-safe counters published on /diagnostics.

A node owns one :class:`Diagnostics`; worker threads call :meth:`count` / :meth:`reject`, and
a 1 Hz timer publishes a ``DiagnosticArray`` with one status per node holding every counter,
the rates over the last period and the last rejection reason. A rejected input is logged
with its reason and counted under ``rejected.<reason key>``; the log is throttled per reason
key (at most one line a second for each, saying how many were not logged since), so a burst
of one kind of bad input does not hide another kind.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import QoSProfile, ReliabilityPolicy

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
LOG_PERIOD_S = 1.0  # shortest interval between two log lines of one rejection key


class Diagnostics:
    """Counters, gauges and rates of one node, published on /diagnostics."""

    def __init__(self, node: Any, hardware_id: str = '', period_s: float = 1.0,
                 topic: str = '/diagnostics') -> None:
        self._node = node
        self._lock = threading.Lock()
        self._counters: dict[str, int] = {}
        self._gauges: dict[str, str] = {}
        self._last_counters: dict[str, int] = {}
        self._last_time = time.monotonic()
        self._rates: dict[str, float] = {}
        self._level = OK
        self._message = 'ok'
        self._last_reject = ''
        self._logged: dict[str, tuple[float, int]] = {}  # key: (last log time, unlogged since)
        self.hardware_id = hardware_id
        self._pub = node.create_publisher(DiagnosticArray, topic,
                                          QoSProfile(depth=10,
                                                     reliability=ReliabilityPolicy.RELIABLE))
        self._timer = node.create_timer(period_s, self.publish)

    def count(self, key: str, n: int = 1) -> None:
        """Add n to counter ``key``."""
        with self._lock:
            self._counters[key] = self._counters.get(key, 0) + n

    def set(self, key: str, value: Any) -> None:
        """Set gauge ``key`` (shown as text)."""
        with self._lock:
            self._gauges[key] = str(value)

    def get(self, key: str) -> int:
        """Current value of counter ``key`` (0 if never counted)."""
        with self._lock:
            return self._counters.get(key, 0)

    def counters(self) -> dict[str, int]:
        """A copy of all counters."""
        with self._lock:
            return dict(self._counters)

    def reject(self, key: str, reason: str) -> None:
        """Count a rejected input under ``rejected.<key>`` and log why (at most one line a
        second per ``key``)."""
        now = time.monotonic()
        with self._lock:
            self._counters['rejected.' + key] = self._counters.get('rejected.' + key, 0) + 1
            self._counters['rejected'] = self._counters.get('rejected', 0) + 1
            self._last_reject = f'{key}: {reason}'
            last, unlogged = self._logged.get(key, (-LOG_PERIOD_S, 0))
            log = now - last >= LOG_PERIOD_S
            self._logged[key] = (now, 0) if log else (last, unlogged + 1)
        if log:
            more = f' ({unlogged} more of these since the last line)' if unlogged else ''
            self._node.get_logger().warning(f'rejected input ({key}): {reason}{more}')

    def status(self, level: int, message: str) -> None:
        """Set the overall level (OK/WARN/ERROR) and message of the node's status."""
        with self._lock:
            self._level, self._message = level, message

    def publish(self) -> None:
        """Publish the DiagnosticArray now (also called by the timer)."""
        now = time.monotonic()
        with self._lock:
            dt = max(now - self._last_time, 1e-9)
            self._rates = {k: (v - self._last_counters.get(k, 0)) / dt
                           for k, v in self._counters.items()}
            self._last_counters = dict(self._counters)
            self._last_time = now
            values = [KeyValue(key=k, value=str(v)) for k, v in sorted(self._counters.items())]
            values += [KeyValue(key=k + '.rate_hz', value=f'{r:.2f}')
                       for k, r in sorted(self._rates.items())]
            values += [KeyValue(key=k, value=v) for k, v in sorted(self._gauges.items())]
            if self._last_reject:
                values.append(KeyValue(key='last_rejection', value=self._last_reject))
            status = DiagnosticStatus(level=self._level, name=self._node.get_fully_qualified_name(),
                                      message=self._message, hardware_id=self.hardware_id,
                                      values=values)
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(msg)


def status_values(msg: Any, name: str) -> dict[str, str] | None:
    """Key/values of the status called ``name`` in a DiagnosticArray, or None."""
    for st in msg.status:
        if st.name == name:
            return {kv.key: kv.value for kv in st.values}
    return None
