"""tof_node: RawScan -> /dmdsm/tof/points (thin adapter).

Subscriptions are handled by the executor thread, which only enqueues; a worker thread takes
messages off the queue in order and does the work, so a slow pulse never blocks discovery or
the diagnostics timer. With ``debug_echo`` the node republishes every RawScan it received on
``/dmdsm/tof/debug/raw`` unchanged (used by the transport test of the foundation).
"""

from __future__ import annotations

import queue
import threading

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from dmdsm_common.diagnostics import Diagnostics
from dmdsm_common.params import declare, enforce_choices
from dmdsm_common.qos import QOS_CHOICES, stream_profile
from dmdsm_msgs.msg import RawScan


class ToFNode(Node):
    """Estimates the OA / US times of flight of each pulse and publishes surface points."""

    def __init__(self) -> None:
        super().__init__('tof_node')
        qos_name = declare(self, 'qos', 'reliable',
                           'QoS of the per-pulse topics', choices=QOS_CHOICES, read_only=True)
        self.debug_echo = declare(self, 'debug_echo', False,
                                  'republish every received RawScan on /dmdsm/tof/debug/raw')
        self.queue_limit = declare(self, 'queue_limit', 100000,
                                   'maximum pulses waiting for the worker; beyond it a pulse is '
                                   'rejected and counted (never silently dropped)',
                                   lo=1, hi=10_000_000, read_only=True)
        enforce_choices(self)
        qos = stream_profile(qos_name)
        self.diag = Diagnostics(self)
        self._queue: queue.Queue = queue.Queue()
        self._echo_pub = self.create_publisher(RawScan, '/dmdsm/tof/debug/raw', qos)
        self._sub = self.create_subscription(RawScan, '/dmdsm/raw', self._on_raw, qos)
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._work, name='tof_worker', daemon=True)
        self._worker.start()

    def _on_raw(self, msg: RawScan) -> None:
        self.diag.count('received')
        if self._queue.qsize() >= self.queue_limit:
            self.diag.reject('queue_full', f'worker queue holds {self.queue_limit} pulses')
            return
        self._queue.put(msg)

    def _work(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                self._process(msg)
            except Exception as exc:  # a bad pulse must never kill the node
                self.diag.reject('internal_error', f'seq {msg.seq}: {exc!r}')

    def _process(self, msg: RawScan) -> None:
        if self.debug_echo:
            self._echo_pub.publish(msg)
        self.diag.count('processed')

    def destroy_node(self) -> None:
        self._stop.set()
        self._worker.join(timeout=2.0)
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    try:
        with rclpy.init(args=args):
            node = ToFNode()
            try:
                rclpy.spin(node)
            finally:
                node.destroy_node()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


if __name__ == '__main__':
    main()
