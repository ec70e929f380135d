"""driver_node's outbox_limit: a /dmdsm/raw subscriber that stops acknowledging holds the
RELIABLE writer, and so the flusher, back; the pulses the serial reader goes on reading are
then bounded and the excess counted, not kept until the process runs out of memory.

In-process (a real rclpy node on a real pseudo-terminal, loopback-only, in a domain of its
own): the flusher is held back by an event to stand for the blocked writer.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import rclpy

from dmdsm_common.testing import ISOLATED_DOMAINS, LOCALHOST_ENV
from dmdsm_driver import driver_node as dn
from dmdsm_driver.protocol import Frame


def test_pulses_beyond_the_outbox_limit_are_dropped_and_counted(monkeypatch):
    for k, v in LOCALHOST_ENV.items():
        monkeypatch.setenv(k, v)
    master, slave = os.openpty()
    rclpy.init(args=['--ros-args', '-p', f'port:={os.ttyname(slave)}',
                     '-p', 'outbox_limit:=10'], domain_id=ISOLATED_DOMAINS[-2])
    node = None
    try:
        node = dn.DriverNode()
        writer = threading.Event()
        flush = node._flush_outbox

        def blocked_flush() -> None:
            writer.wait(30.0)
            flush()

        monkeypatch.setattr(node, '_flush_outbox', blocked_flush)
        frames = [Frame(seq=i, stamp_ns=1_000_000 * i, sample_rate=40e6, adc_scale=1e-3,
                        samples=np.zeros(64, np.int16)) for i in range(15)]
        pose = (np.zeros(3), np.eye(3) * 1e-8, np.array([0.0, 0.0, 1.0]), np.eye(3) * 1e-8)
        for f in frames:
            node._enqueue(f.stamp_ns, f, pose)
        assert node.diag.get('dropped.outbox_full') >= 4
        dropped = node.diag.get('dropped.outbox_full')
        writer.set()
        deadline = time.monotonic() + 10.0
        while node.diag.get('published') < 15 - dropped and time.monotonic() < deadline:
            time.sleep(0.01)
        assert node.diag.get('published') == 15 - dropped and not node._outbox
        node._enqueue(frames[0].stamp_ns, frames[0], pose)  # room again: kept
        assert node.diag.get('dropped.outbox_full') == dropped
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.shutdown()
        os.close(master)
        os.close(slave)
