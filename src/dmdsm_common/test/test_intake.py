"""PolledIntake: a thread takes the subscriptions of a hidden helper node every period, in
order, nothing lost or repeated, with the owner's remappings; a raising callback is counted
and the intake goes on. Real rclpy, one process, loopback DDS, no executor at all (nothing but
the intake takes the messages)."""

from __future__ import annotations

import os
import threading
import time

import rclpy
from std_msgs.msg import UInt64

from dmdsm_common.node import PolledIntake
from dmdsm_common.qos import reliable_keep_all


class _Counts:
    def __init__(self) -> None:
        self.counts: dict[str, int] = {}

    def count(self, key: str, n: int = 1) -> None:
        self.counts[key] = self.counts.get(key, 0) + n


def _topic(name: str) -> str:
    return f'/dmdsm_test/intake_{name}_{os.getpid()}'


def _wait(pred, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while not pred() and time.monotonic() < deadline:
        time.sleep(0.01)
    return pred()


def _run(name: str, n: int, callback, cli_args=None, pub_topic=None, sub_topic=None,
         limit: int = 256, with_info: bool = False, batch: bool = False):
    node = rclpy.create_node(f'intake_{name}', cli_args=cli_args)
    diag = _Counts()
    intake = PolledIntake(node, 0.01, diag, limit=limit)
    try:
        sub = intake.subscribe(UInt64, sub_topic or _topic(name), callback, reliable_keep_all(),
                               with_info=with_info, batch=batch)
        pub = node.create_publisher(UInt64, pub_topic or _topic(name), reliable_keep_all())
        assert _wait(lambda: pub.get_subscription_count() >= 1 and sub.get_publisher_count() >= 1)
        for i in range(n):
            pub.publish(UInt64(data=i))
        return node, intake, sub, diag
    except BaseException:
        intake.close()
        node.destroy_node()
        raise


def test_all_taken_in_order_on_the_intake_thread_with_info():
    got, threads = [], set()

    def cb(msg, info):
        got.append((msg.data, info['source_timestamp']))
        threads.add(threading.current_thread().name)

    with rclpy.init():
        node, intake, _, _ = _run('order', 1500, cb, limit=100, with_info=True)
        try:
            assert _wait(lambda: len(got) >= 1500)
            time.sleep(0.2)  # nothing more arrives
        finally:
            intake.close()
            node.destroy_node()
    assert [g[0] for g in got] == list(range(1500))
    assert all(g[1] > 0 for g in got)
    assert threads == {'intake'}


def test_batch_mode_hands_each_round_as_one_list():
    lists = []

    def cb(items):
        lists.append([(m.data, info['source_timestamp'] > 0) for m, info in items])

    with rclpy.init():
        node, intake, _, _ = _run('batch', 1500, cb, limit=100, with_info=True, batch=True)
        try:
            assert _wait(lambda: sum(map(len, lists)) >= 1500)
            time.sleep(0.2)
        finally:
            intake.close()
            node.destroy_node()
    flat = [d for lst in lists for d, _ in lst]
    assert flat == list(range(1500))
    assert all(ok for lst in lists for _, ok in lst)
    assert all(1 <= len(lst) <= 100 for lst in lists)
    assert len(lists) < 1500  # rounds, not messages


def test_owner_remapping_applies():
    got = []
    src, dst = _topic('remap_from'), _topic('remap_to')
    with rclpy.init():
        node, intake, sub, _ = _run('remap', 5, lambda m: got.append(m.data),
                                    cli_args=['--ros-args', '-r', f'{src}:={dst}'],
                                    pub_topic=dst, sub_topic=src)
        try:
            assert sub.topic_name == dst
            assert _wait(lambda: len(got) >= 5)
        finally:
            intake.close()
            node.destroy_node()
    assert got == [0, 1, 2, 3, 4]


def test_raising_callback_is_counted_and_the_rest_arrive():
    got = []

    def cb(msg):
        if msg.data % 10 == 3:
            raise ValueError('bad message')
        got.append(msg.data)

    with rclpy.init():
        node, intake, _, diag = _run('raise', 50, cb)
        try:
            assert _wait(lambda: len(got) >= 45)
        finally:
            intake.close()
            node.destroy_node()
    assert got == [i for i in range(50) if i % 10 != 3]
    assert diag.counts == {'intake_errors': 5}


def test_close_removes_the_helper_node():
    with rclpy.init():
        node = rclpy.create_node('intake_close')
        intake = PolledIntake(node, 0.01)
        try:
            names = lambda: {n for n, _ in node.get_node_names_and_namespaces()}  # noqa: E731
            assert _wait(lambda: '_intake_close_intake' in names())
            intake.close()
            assert not intake._thread.is_alive()
            assert _wait(lambda: '_intake_close_intake' not in names())
        finally:
            node.destroy_node()


def test_idle_intake_waits_for_a_message_and_takes_it():
    """With nothing arriving the thread stops polling and waits in a wait set; a message, a
    new subscription and close() each wake it."""
    got, late = [], []
    with rclpy.init():
        node = rclpy.create_node('intake_idle')
        intake = PolledIntake(node, 0.01, idle_after=0.02)
        try:
            sub = intake.subscribe(UInt64, _topic('idle'), lambda m: got.append(m.data),
                                   reliable_keep_all())
            pub = node.create_publisher(UInt64, _topic('idle'), reliable_keep_all())
            assert _wait(lambda: pub.get_subscription_count() >= 1
                         and sub.get_publisher_count() >= 1)
            assert _wait(lambda: intake.waiting)  # idle: blocked, not polling
            pub.publish(UInt64(data=7))
            assert _wait(lambda: got == [7])
            assert _wait(lambda: intake.waiting)  # idle again after the message
            # a subscription added while it waits is waited on too
            sub2 = intake.subscribe(UInt64, _topic('idle_late'), lambda m: late.append(m.data),
                                    reliable_keep_all())
            pub2 = node.create_publisher(UInt64, _topic('idle_late'), reliable_keep_all())
            assert _wait(lambda: pub2.get_subscription_count() >= 1
                         and sub2.get_publisher_count() >= 1)
            assert _wait(lambda: intake.waiting)
            pub2.publish(UInt64(data=8))
            assert _wait(lambda: late == [8])
            assert _wait(lambda: intake.waiting)
        finally:
            intake.close()
            assert not intake._thread.is_alive()  # close() woke the waiting thread
            node.destroy_node()
    assert got == [7] and late == [8]


def test_bursts_with_idle_gaps_arrive_whole_and_in_order():
    """Bursts separated by more than ``idle_after``: the intake waits in every gap and wakes
    for the next burst; nothing is lost, repeated or reordered across the transitions."""
    lists = []
    with rclpy.init():
        node = rclpy.create_node('intake_bursts')
        intake = PolledIntake(node, 0.005, idle_after=0.02)
        try:
            sub = intake.subscribe(UInt64, _topic('bursts'), lists.append,
                                   reliable_keep_all(), batch=True)
            pub = node.create_publisher(UInt64, _topic('bursts'), reliable_keep_all())
            assert _wait(lambda: pub.get_subscription_count() >= 1
                         and sub.get_publisher_count() >= 1)
            for burst in range(5):
                assert _wait(lambda: intake.waiting)  # the gap: waiting, not polling
                for i in range(20):
                    pub.publish(UInt64(data=20 * burst + i))
                assert _wait(lambda b=burst: sum(map(len, lists)) >= 20 * (b + 1))
        finally:
            intake.close()
            node.destroy_node()
    assert [m.data for lst in lists for m in lst] == list(range(100))
