"""The multi-process harness itself: crashed processes are reported, only own pids are ended."""

import subprocess
import sys

import pytest
from std_msgs.msg import String

from dmdsm_common.testing import Graph, HarnessError, ProcessDied, loopback_env


def test_loopback_env_forces_localhost():
    env = loopback_env(7)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert env['ROS_DOMAIN_ID'] == '7'


def test_crashed_process_is_reported_not_hung_on():
    with Graph() as g:
        proc = g.start_command([sys.executable, '-c',
                                'import sys; print("boom"); sys.exit(3)'], 'crasher')
        pub = g.publisher('/dmdsm_test/nobody', String)
        # ProcessDied, not the timeout's HarnessError: reported because it died
        with pytest.raises(ProcessDied, match='exited with code 3') as info:
            g.wait_for_subscribers(pub, 1, timeout=600.0)
        assert 'boom' in str(info.value)
        assert proc.popen.returncode == 3


def test_timeout_names_what_was_awaited():
    with Graph() as g:
        pub = g.publisher('/dmdsm_test/lonely', String)
        with pytest.raises(HarnessError, match='subscriber.*lonely'):
            g.wait_for_subscribers(pub, 1, timeout=0.5)


def test_close_ends_own_processes_only():
    outsider = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'],
                                start_new_session=True)
    try:
        with Graph() as g:
            mine = g.start_command([sys.executable, '-c', 'import time; time.sleep(60)'],
                                   'sleeper')
            assert mine.alive()
        assert mine.popen.poll() is not None
        assert outsider.poll() is None
    finally:
        outsider.kill()
        outsider.wait()


def test_pubsub_between_processes_over_dds():
    script = (
        'import rclpy, sys\n'
        'from std_msgs.msg import String\n'
        'rclpy.init()\n'
        'n = rclpy.create_node("echo")\n'
        'pub = n.create_publisher(String, "/dmdsm_test/out", 10)\n'
        'n.create_subscription(String, "/dmdsm_test/in", '
        'lambda m: pub.publish(String(data=m.data.upper())), 10)\n'
        'rclpy.spin(n)\n'
    )
    with Graph() as g:
        proc = g.start_command([sys.executable, '-c', script], 'echo')
        out = g.collect('/dmdsm_test/out', String)
        pub = g.publisher('/dmdsm_test/in', String)
        g.wait_for_subscribers(pub, 1, processes=[proc])
        g.wait_for_publishers(out, 1, processes=[proc])
        msgs = g.publish_until(pub, String(data='hello'), out, timeout=60, processes=[proc])
        assert msgs[0].data == 'HELLO'
