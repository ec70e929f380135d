"""create_draining_subscription: one executor callback takes every message already waiting
(up to ``limit``), in order, nothing lost or repeated. Real rclpy, one process, loopback DDS;
a unique topic per test so other processes on the machine cannot interfere."""

from __future__ import annotations

import os
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import UInt64

from dmdsm_common.node import create_draining_subscription
from dmdsm_common.qos import reliable_keep_all


def _topic(name: str) -> str:
    return f'/dmdsm_test/drain_{name}_{os.getpid()}'


def _queued(n: int, limit: int, name: str, **kw):
    """Publish n messages while nothing spins, then spin once; what each callback got."""
    got: list = []
    node = rclpy.create_node(f'drain_{name}')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        topic = _topic(name)
        sub = create_draining_subscription(
            node, UInt64, topic, lambda *a: got.append(a), reliable_keep_all(), limit=limit,
            **kw)
        pub = node.create_publisher(UInt64, topic, reliable_keep_all())
        deadline = time.monotonic() + 10.0
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        for i in range(n):
            pub.publish(UInt64(data=i))
        time.sleep(0.5)  # intra-host delivery; the reader queues them (KEEP_ALL)
        executor.spin_once(timeout_sec=5.0)
        first = list(got)
        while len(got) < n and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.5)
        return first, got, sub
    finally:
        executor.remove_node(node)
        node.destroy_node()


def test_one_callback_takes_all_waiting_in_order():
    with rclpy.init():
        first, got, _ = _queued(120, 256, 'all')
    assert [m[0].data for m in first] == list(range(120))
    assert len(got) == 120


def test_limit_bounds_one_callback_and_the_rest_follow():
    with rclpy.init():
        first, got, _ = _queued(120, 50, 'limit')
    assert [m[0].data for m in first] == list(range(50))
    assert [m[0].data for m in got] == list(range(120))  # the rest on later spins, in order


def test_limit_one_is_a_plain_subscription():
    with rclpy.init():
        first, got, _ = _queued(5, 1, 'one')
    assert [m[0].data for m in first] == [0]
    assert [m[0].data for m in got] == list(range(5))


def test_raw_with_info_gives_bytes_and_timestamps():
    with rclpy.init():
        first, got, _ = _queued(10, 256, 'raw', raw=True, with_info=True)
    assert len(first) == 10
    for data, info in first:
        assert isinstance(data, bytes) and len(data) == 12  # CDR header + uint64
        assert int(info['source_timestamp']) > 0
    # the payload is the counter (little-endian after the 4-byte encapsulation header)
    assert [int.from_bytes(d[4:12], 'little') for d, _ in first] == list(range(10))
