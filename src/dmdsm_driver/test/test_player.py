"""player_node in its own process over real DDS: recorded timing at rate 1 and at another
rate with loop (never faster than recorded, not a wrong rate), record -> play -> record gives
the same messages, QoS as recorded or RELIABLE where asked."""

from __future__ import annotations

import array
import math
import os
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from dmdsm_common.diagnostics import status_values
from dmdsm_common.qos import reliable_keep_all
from dmdsm_common.testing import Graph
from dmdsm_driver import bag as bagmod
from dmdsm_driver.bag import BagReader, BagWriter
from dmdsm_msgs.msg import ClassSet, GroundTruth, RawScan

STRING = 'std_msgs/msg/String'


def string_bag(path: Path, n: int, period_s: float) -> Path:
    with BagWriter(path) as w:
        w.add_topic('/chatter', STRING)
        for i in range(n):
            w.write('/chatter', 1_700_000_000_000_000_000 + int(i * period_s * 1e9),
                    serialize_message(String(data=f'm{i}')))
    return path


def start_player(g: Graph, bag: Path, **params: Any):
    return g.start('dmdsm_driver', 'player_node',
                   params={'bag': str(bag), 'wait_for_subscribers': 1, **params})


def arrivals(g: Graph, topic: str, msg_type: Any):
    """Subscribe the probe; returns a list that fills with (send time [s], message).

    The send time is the DDS source timestamp, i.e. when the player published: that is the
    player's timing. Probe arrival times would add the machine's delivery jitter (on a loaded
    2-core machine, bursts of 0.1 s) and test the scheduler instead of the player.
    """
    got: list[tuple[float, Any]] = []

    def on_message(msg: Any, info: Any) -> None:
        got.append((int(info['source_timestamp']) * 1e-9, msg))

    g.node.create_subscription(msg_type, topic, on_message, reliable_keep_all())
    return got


def test_timing_at_rate_1(tmp_path):
    n, period = 50, 0.05                      # 50 messages at 20 Hz
    bag = string_bag(tmp_path / 'b', n, period)
    with Graph() as g:
        got = arrivals(g, '/chatter', String)
        player = start_player(g, bag, rate=1.0)
        # the player ends by itself; the last messages may still be on their way when it does
        # (a watched process that exits, even with 0, ends a wait: seen in CI rehearsals), so
        # its exit is checked here and the wait for the messages watches no process
        assert player.wait_exit(40) == 0, player.output()
        assert 'playback finished: 50 messages' in player.output()
        g.wait_until(lambda: len(got) >= n, 20, f'{n} messages', processes=[])
    assert [m.data for _, m in got] == [f'm{i}' for i in range(n)]
    # the recorded timing: never faster than recorded (a player that ignored it would send
    # all 50 at once); slower only by what a loaded machine adds, far from a wrong rate
    span = got[-1][0] - got[0][0]
    expected = (n - 1) * period
    assert 0.9 * expected <= span <= 2.0 * expected, np.diff([t for t, _ in got])


def test_rate_and_loop(tmp_path):
    n, period, rate = 20, 0.05, 4.0           # one pass: 20 x 12.5 ms
    bag = string_bag(tmp_path / 'b', n, period)
    with Graph() as g:
        got = arrivals(g, '/chatter', String)
        player = start_player(g, bag, rate=rate, loop=True)
        g.wait_until(lambda: len(got) >= 3 * n, 40, 'three passes', processes=[player])
        os.killpg(player.pid, signal.SIGINT)
        assert player.wait_exit(20) == 0, player.output()
    data = [m.data for _, m in got[:3 * n]]
    assert data == [f'm{i % n}' for i in range(3 * n)]
    span = got[3 * n - 1][0] - got[0][0]      # 59 gaps, the loop gaps included
    expected = (3 * n - 1) * period / rate
    # at rate 4 the passes take a quarter of the recorded time: not faster, and far from the
    # recorded time itself (a rate ignored would give 4 x expected)
    assert 0.9 * expected <= span <= 2.0 * expected, span


def _raw(i: int, rng: np.random.Generator) -> RawScan:
    msg = RawScan()
    msg.header.frame_id = 'base'
    msg.header.stamp.sec, msg.header.stamp.nanosec = 2000 + i // 100, (i % 100) * 10_000_000
    msg.seq, msg.scan_id, msg.sample_rate = i, i // 50, 40e6
    msg.voltage = array.array('f', rng.normal(size=4096).astype(np.float32).tobytes())
    msg.position.x, msg.position.y, msg.position.z = rng.normal(size=3)
    msg.position_covariance = rng.normal(size=9)
    msg.direction.z = 1.0
    msg.direction_covariance = rng.normal(size=9)
    return msg


def _truth(i: int, rng: np.random.Generator) -> GroundTruth:
    msg = GroundTruth()
    msg.header.frame_id = 'base'
    msg.seq, msg.hit, msg.label, msg.label_name = i, i % 3 != 0, i % 2, f'class{i % 2}'
    msg.surface_point.x, msg.surface_point.y, msg.surface_point.z = rng.normal(size=3)
    msg.tof_oa = float('nan') if i % 4 == 0 else float(rng.random())
    msg.tof_us = float(rng.random())
    return msg


def plain(x: Any) -> Any:
    """A decoded rosbags message as nested builtins (NaN as a string, so == works)."""
    if hasattr(x, '__dataclass_fields__'):
        return {k: plain(getattr(x, k)) for k in x.__dataclass_fields__ if k != '__msgtype__'}
    if isinstance(x, np.ndarray):
        return plain(x.tolist())
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, float) and math.isnan(x):
        return 'nan'
    return x


def decoded(bag: Path, topics: list[str]) -> dict[str, list[Any]]:
    with BagReader(bag) as b:
        return {t: [plain(m) for m in b.decoded(t)] for t in topics}


def test_record_play_record_same_messages(tmp_path):
    rng = np.random.default_rng(3)
    src = tmp_path / 'src'
    t0 = 1_700_000_000_000_000_000
    # the source bag is split into several files (a long recording's): played as one
    with BagWriter(src, max_file_bytes=400_000) as w:
        w.add_topic('/dmdsm/raw', 'dmdsm_msgs/msg/RawScan')
        w.add_topic('/dmdsm/sim/truth', 'dmdsm_msgs/msg/GroundTruth')
        w.add_topic('/dmdsm/msm/classes', 'dmdsm_msgs/msg/ClassSet', [bagmod.LATCHED])
        w.write('/dmdsm/msm/classes', t0, serialize_message(ClassSet(names=['a', 'b|c'])))
        for i in range(100):
            w.write('/dmdsm/raw', t0 + i * 5_000_000, serialize_message(_raw(i, rng)))
            w.write('/dmdsm/sim/truth', t0 + i * 5_000_000 + 1,
                    serialize_message(_truth(i, rng)))
            if i % 10 == 9:
                w.flush(metadata=None)  # chunks of 10 pulses, as the recorder's timer makes
    assert len(w.files) >= 3
    topics = ['/dmdsm/raw', '/dmdsm/sim/truth', '/dmdsm/msm/classes']
    counts = {'/dmdsm/raw': 100, '/dmdsm/sim/truth': 100, '/dmdsm/msm/classes': 1}
    out = tmp_path / 'again'
    with Graph() as g:
        diag = g.collect('/diagnostics', DiagnosticArray)
        rec = g.start('dmdsm_driver', 'recorder_node',
                      params={'output': str(out), 'topics': topics})
        player = start_player(g, src, rate=0.0, wait_topics=topics)
        assert player.wait_exit(40) == 0, player.output()

        def all_recorded() -> bool:
            for msg in reversed(diag.snapshot()):
                values = status_values(msg, '/recorder_node')
                if values is not None:
                    return all(int(values.get('recorded' + t, 0)) >= n
                               for t, n in counts.items())
            return False

        g.wait_until(all_recorded, 30, 'everything recorded', processes=[rec])
        os.killpg(rec.pid, signal.SIGINT)
        assert rec.wait_exit(20) == 0, rec.output()
    first, second = decoded(src, topics), decoded(out, topics)
    for t in topics:
        assert len(second[t]) == counts[t]
        assert second[t] == first[t], t
    with BagReader(out) as b:
        assert b.topics['/dmdsm/msm/classes'].offered_qos[0].durability \
            == bagmod.LATCHED.durability


@pytest.fixture(autouse=True)
def _loopback():
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


def test_reliable_topics_reach_reliable_subscribers_of_a_best_effort_recording(tmp_path):
    """A bag recorded from a BEST_EFFORT stream is played BEST_EFFORT (as recorded), which a
    RELIABLE subscriber never matches (the player waits for it in vain, exit 1); named in
    ``reliable_topics`` it is played RELIABLE + KEEP_ALL and every message arrives."""
    from rclpy.qos import qos_profile_sensor_data

    from dmdsm_driver.recorder_node import qos_from_rclpy

    n = 30
    bag = tmp_path / 'b'
    with BagWriter(bag) as w:
        w.add_topic('/chatter', STRING, [qos_from_rclpy(qos_profile_sensor_data)])
        for i in range(n):
            w.write('/chatter', 1_700_000_000_000_000_000 + i * 1_000_000,
                    serialize_message(String(data=f'm{i}')))
    with Graph() as g:
        got = arrivals(g, '/chatter', String)
        as_recorded = start_player(g, bag, rate=0.0, wait_timeout_s=3.0)
        assert as_recorded.wait_exit(40) == 1, as_recorded.output()  # no subscriber matched
        player = start_player(g, bag, rate=0.0, reliable_topics=['/chatter'])
        assert player.wait_exit(40) == 0, player.output()
        g.wait_until(lambda: len(got) >= n, 20, f'{n} messages', processes=[])
    assert [m.data for _, m in got] == [f'm{i}' for i in range(n)]
