"""Foundation: RawScans of 4096 samples cross process boundaries over DDS intact, none lost."""

import array

import numpy as np

from dmdsm_common.testing import Graph
from dmdsm_msgs.msg import RawScan

N_MSGS = 200
M = 4096
SEQ0 = 10_000_000_000  # beyond 32 bits: the uint64 must survive


def _raw(i: int, rng: np.random.Generator) -> RawScan:
    msg = RawScan()
    msg.header.frame_id = 'base'
    msg.header.stamp.sec = 1000 + i
    msg.header.stamp.nanosec = 123 * i
    msg.seq = SEQ0 + i
    msg.scan_id = i % 3
    msg.sample_rate = 40e6
    msg.voltage = array.array('f', rng.normal(size=M).astype(np.float32).tobytes())
    msg.position.x, msg.position.y, msg.position.z = rng.normal(size=3)
    msg.position_covariance = rng.normal(size=9)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    msg.direction.x, msg.direction.y, msg.direction.z = d
    msg.direction_covariance = rng.normal(size=9)
    return msg


def test_raw_scans_echo_through_tof_node_process():
    rng = np.random.default_rng(42)
    sent = [_raw(i, rng) for i in range(N_MSGS)]
    with Graph() as g:
        tof = g.start('dmdsm_tof', 'tof_node', params={'debug_echo': True})
        out = g.collect('/dmdsm/tof/debug/raw', RawScan)
        pub = g.publisher('/dmdsm/raw', RawScan)
        g.wait_for_subscribers(pub, 1, timeout=30, processes=[tof])
        g.wait_for_publishers(out, 1, timeout=30, processes=[tof])
        # Seeing tof_node's echo writer does not mean it has matched our reader yet (discovery
        # is asymmetric, and a volatile message sent before the match is dropped): echo a
        # warm-up pulse first. Its seq is below SEQ0, so it is told apart from the 200.
        warm = _raw(0, np.random.default_rng(7))
        warm.seq = 1
        g.publish_until(pub, warm, out, timeout=60, period=0.5, processes=[tof])
        for msg in sent:
            pub.publish(msg)

        def scans() -> list[RawScan]:
            return [m for m in out.snapshot() if m.seq != warm.seq]

        g.wait_until(lambda: len(scans()) >= N_MSGS, 60, f'{N_MSGS} echoed scans',
                     processes=[tof])
        got = scans()
        assert len(got) == N_MSGS  # none lost, none duplicated (checked below)
        assert [m.seq for m in got] == [m.seq for m in sent]
        for a, b in zip(sent, got):
            assert a.header == b.header
            assert a.scan_id == b.scan_id and a.sample_rate == b.sample_rate
            np.testing.assert_array_equal(np.frombuffer(a.voltage, np.float32),
                                          np.frombuffer(b.voltage, np.float32))
            assert a.position == b.position and a.direction == b.direction
            np.testing.assert_array_equal(a.position_covariance, b.position_covariance)
            np.testing.assert_array_equal(a.direction_covariance, b.direction_covariance)
