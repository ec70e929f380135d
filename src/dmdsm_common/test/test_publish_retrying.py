"""publish_retrying: a RELIABLE KEEP_ALL writer that times out on a reader which does not take
is retried, not dropped; other errors are raised. The first test is real DDS between two
processes (loopback); the others use a stand-in publisher (this module only)."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest
import rclpy
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from std_msgs.msg import UInt64

from dmdsm_common.node import publish_retrying
from dmdsm_common.qos import reliable_keep_all
from dmdsm_common.testing import loopback_env

N = 12_000  # more than the writer + reader histories hold (10 000 here) before a take

READER = r'''
import sys, rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import UInt64
from dmdsm_common.qos import reliable_keep_all
n, topic = int(sys.argv[1]), sys.argv[2]
got = []
with rclpy.init():
    node = rclpy.create_node('retry_reader')
    node.create_subscription(UInt64, topic, lambda m: got.append(m.data), reliable_keep_all())
    print('ready', flush=True)
    sys.stdin.readline()  # nothing is taken until the writer says it had to retry
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    while len(got) < n:
        ex.spin_once(timeout_sec=1.0)
    print('in_order' if got == list(range(n)) else 'OUT_OF_ORDER', len(got), flush=True)
'''


class _Diag:
    def __init__(self, on_first_retry) -> None:
        self.counts: dict[str, int] = {}
        self._on_first = on_first_retry

    def count(self, key: str, n: int = 1) -> None:
        self.counts[key] = self.counts.get(key, 0) + n
        if key == 'publish_retries' and self.counts[key] == 1:
            self._on_first()


def test_reader_that_does_not_take_gets_every_message_once_it_does(tmp_path):
    topic = f'/dmdsm_test/retry_{tmp_path.name}'
    reader = subprocess.Popen([sys.executable, '-c', READER, str(N), topic], env=loopback_env(),
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert reader.stdout.readline().strip() == 'ready'

        def release() -> None:
            reader.stdin.write('go\n')
            reader.stdin.flush()

        diag = _Diag(release)
        with rclpy.init():
            node = rclpy.create_node('retry_writer')
            pub = node.create_publisher(UInt64, topic, reliable_keep_all())
            deadline = time.monotonic() + 30
            while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
                time.sleep(0.01)
            results = [publish_retrying(pub, UInt64(data=i), diag=diag) for i in range(N)]
            out, _ = reader.communicate(timeout=120)
            node.destroy_node()
    finally:
        if reader.poll() is None:
            reader.kill()
    assert all(results)
    assert diag.counts.get('publish_retries', 0) >= 1  # the history did fill up
    assert out.split() == ['in_order', str(N)]


class _Pub:
    def __init__(self, failures: int, text: str = 'Failed to publish: cannot publish data') -> None:
        self.failures, self.text, self.calls = failures, text, 0

    def publish(self, msg) -> None:
        self.calls += 1
        if self.calls <= self.failures:
            raise _rclpy.RCLError(self.text)


def test_timeouts_are_retried_until_published():
    pub = _Pub(3)
    diag = _Diag(lambda: None)
    assert publish_retrying(pub, b'x', diag=diag) is True
    assert pub.calls == 4 and diag.counts['publish_retries'] == 3


def test_other_errors_are_raised():
    with pytest.raises(_rclpy.RCLError, match='invalid'):
        publish_retrying(_Pub(1, 'publisher is invalid'), b'x')


def test_stop_and_max_retries_give_up():
    stop = threading.Event()
    stop.set()
    pub = _Pub(100)
    assert publish_retrying(pub, b'x', stop) is False and pub.calls == 1
    pub = _Pub(100)
    assert publish_retrying(pub, b'x', max_retries=2) is False and pub.calls == 3
