"""recorder_node's queue_limit_mb: a disk slower than the topics costs counted rejections,
not the whole process's memory.

In-process (a real rclpy node, loopback-only, in a domain of its own): the bag writer is
held back by an event to stand for a stalled disk; messages are handed to the recorder's
subscription callback as the intake thread hands them.
"""

from __future__ import annotations

import threading
import time

import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter

from dmdsm_common.testing import ISOLATED_DOMAINS, LOCALHOST_ENV
from dmdsm_driver.bag import BagReader
from dmdsm_driver.recorder_node import RecorderNode


def test_messages_beyond_the_queue_limit_are_rejected_and_counted(tmp_path, monkeypatch):
    for k, v in LOCALHOST_ENV.items():
        monkeypatch.setenv(k, v)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ISOLATED_DOMAINS[-1])
    try:
        node = RecorderNode(context=ctx, parameter_overrides=[
            Parameter('output', value=str(tmp_path / 'bag')),
            Parameter('queue_limit_mb', value=1.0), Parameter('topics', value=['/x'])])
        node._bag.add_topic('/x', 'std_msgs/msg/String', [])
        disk = threading.Event()
        write = node._bag.write

        def stalled_write(*args):
            disk.wait(30.0)
            return write(*args)

        node._bag.write = stalled_write
        on_message = node._callback('/x')
        payload = bytes(8) + b'x' * 300_000  # CDR of a std_msgs/String-sized blob
        for _ in range(5):  # 3 fit in 1 MiB (the first may already be taken by the writer)
            on_message(payload, {})
        assert node.diag.get('rejected.queue_full') >= 1
        rejected = node.diag.get('rejected.queue_full')
        assert rejected in (1, 2)
        disk.set()
        deadline = time.monotonic() + 30.0
        while node.diag.get('recorded') < 5 - rejected and time.monotonic() < deadline:
            time.sleep(0.01)
        on_message(payload, {})  # the queue drained: taken again
        node.close()
        assert node.diag.get('rejected.queue_full') == rejected
        assert node.diag.get('recorded') == 6 - rejected
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    with BagReader(tmp_path / 'bag') as reader:
        assert reader.topics['/x'].count == 6 - rejected
