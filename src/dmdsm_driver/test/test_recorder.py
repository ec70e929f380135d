"""recorder_node in its own process over real DDS: what the probe publishes is what the bag
holds (rosbags and mcap readers), SIGINT / SIGTERM close the bag, SIGKILL + recovery loses at
most about a second, offered QoS is recorded."""

from __future__ import annotations

import array
import itertools
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosReliability

from dmdsm_common.diagnostics import status_values
from dmdsm_common.qos import latched
from dmdsm_common.testing import Graph, assert_intake_realtime, thread_policies
from dmdsm_driver import bag as bagmod
from dmdsm_driver.bag import BagReader
from dmdsm_msgs.msg import ClassSet, RawScan

M = 4096


def raw_scan(i: int, rng: np.random.Generator) -> RawScan:
    """A RawScan with distinct, random content (seq = i)."""
    msg = RawScan()
    msg.header.frame_id = 'base'
    msg.header.stamp.sec = 1000 + i
    msg.header.stamp.nanosec = 7 * i
    msg.seq = 10_000_000_000 + i
    msg.scan_id = i % 3
    msg.sample_rate = 40e6
    msg.voltage = array.array('f', rng.normal(size=M).astype(np.float32).tobytes())
    msg.position.x, msg.position.y, msg.position.z = rng.normal(size=3)
    msg.position_covariance = rng.normal(size=9)
    msg.direction.x, msg.direction.y, msg.direction.z = 0.0, 0.0, 1.0
    msg.direction_covariance = rng.normal(size=9)
    return msg


def last_recorded(diag, node: str, topic: str) -> int:
    """The newest count of messages of ``topic`` written, from the recorder's /diagnostics."""
    for msg in reversed(diag.snapshot()):
        values = status_values(msg, '/' + node)
        if values is not None:
            return int(values.get('recorded' + topic, 0))
    return 0


def wait_recorded(g: Graph, diag, node: str, topic: str, n: int, proc,
                  timeout: float = 30.0) -> None:
    """Wait until the recorder's /diagnostics report ``n`` messages written on ``topic``."""
    def done() -> bool:
        return last_recorded(diag, node, topic) >= n

    g.wait_until(done, timeout, f'{n} messages of {topic} recorded', processes=[proc])


def assert_raw_equal(a, b) -> None:
    """rclpy RawScan ``a`` vs decoded (rosbags or mcap) RawScan ``b``."""
    assert b.seq == a.seq and b.scan_id == a.scan_id and b.sample_rate == a.sample_rate
    assert (b.header.stamp.sec, b.header.stamp.nanosec) == (a.header.stamp.sec,
                                                            a.header.stamp.nanosec)
    assert b.header.frame_id == a.header.frame_id
    np.testing.assert_array_equal(np.asarray(b.voltage, np.float32),
                                  np.frombuffer(a.voltage, np.float32))
    assert (b.position.x, b.position.y, b.position.z) == (a.position.x, a.position.y,
                                                          a.position.z)
    np.testing.assert_array_equal(np.asarray(b.position_covariance), a.position_covariance)
    np.testing.assert_array_equal(np.asarray(b.direction_covariance), a.direction_covariance)


# the stream lasts 4.5 s after the kill point: the kill follows a /diagnostics count (1 Hz)
# and must land mid-stream even on a loaded machine (300 pulses once saw all 300 recorded)
RATE_HZ, N, KILL_AT = 100.0, 600, 150
NAMES = {'sigint': signal.SIGINT, 'sigterm': signal.SIGTERM, 'sigkill': signal.SIGKILL}
SPLIT, SPLIT_MB = ('sigterm', 'sigkill'), 1.0  # these two split their bags into several files


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """One graph, three recorders on the same stream (N RawScans of 4096 samples at RATE_HZ
    plus a latched ClassSet): one SIGKILLed mid-stream, then SIGINT and SIGTERM for the
    others once they wrote everything."""
    tmp = tmp_path_factory.mktemp('rec')
    rng = np.random.default_rng(1)
    sent = [raw_scan(i, rng) for i in range(N)]
    outs = {name: tmp / name for name in NAMES}
    logs = {}
    with Graph() as g:
        recs = {name: g.start('dmdsm_driver', 'recorder_node', name=name,
                              params={'output': str(out), 'flush_period_s': 0.5,
                                      'topics': ['/dmdsm/raw', '/dmdsm/msm/classes'],
                                      # the default (uncompressed) and zstd both recorded
                                      **({'compress': True} if name == 'sigterm' else {}),
                                      # ~9.8 MB of RawScans: split into 1 MiB files
                                      **({'max_file_size_mb': SPLIT_MB}
                                         if name in SPLIT else {})},
                              ros_args=['-r', f'__node:={name}'])
                for name, out in outs.items()}
        diag = g.collect('/diagnostics', DiagnosticArray)
        pub = g.publisher('/dmdsm/raw', RawScan)
        classes = g.publisher('/dmdsm/msm/classes', ClassSet, latched())
        classes.publish(ClassSet(names=['air', 'pet|water']))
        g.wait_for_subscribers(pub, len(recs), timeout=30)

        def stream() -> None:
            t0 = time.monotonic()
            for i, msg in enumerate(sent):
                delay = t0 + i / RATE_HZ - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                pub.publish(msg)

        streamer = threading.Thread(target=stream, daemon=True)
        streamer.start()
        # kill one recorder mid-stream, once it reports KILL_AT messages written
        wait_recorded(g, diag, 'sigkill', '/dmdsm/raw', KILL_AT, recs['sigkill'])
        written = last_recorded(diag, 'sigkill', '/dmdsm/raw')
        os.killpg(recs['sigkill'].pid, signal.SIGKILL)
        recs['sigkill'].wait_exit(10)
        streamer.join(timeout=60)
        assert not streamer.is_alive()
        for name in ('sigint', 'sigterm'):
            wait_recorded(g, diag, name, '/dmdsm/raw', N, recs[name])
            wait_recorded(g, diag, name, '/dmdsm/msm/classes', 1, recs[name])
            os.killpg(recs[name].pid, NAMES[name])
        for name in ('sigint', 'sigterm'):
            logs[name] = (recs[name].wait_exit(20), recs[name].output())
    return sent, outs, logs, written


def read_rosbags(out: Path, topic: str) -> list:
    with AnyReader([out], default_typestore=bagmod.typestore()) as r:
        conns = [c for c in r.connections if c.topic == topic]
        assert sum(c.msgcount for c in conns) == len(list(r.messages(conns)))
        return [r.deserialize(d, c.msgtype) for c, _, d in r.messages(conns)]


def read_mcap(out: Path, topic: str, decode: int = 20) -> list:
    """Messages through the mcap library: the first ``decode`` decoded by mcap_ros2 (its pure
    Python decoder takes ~25 ms per RawScan), the rest by rosbags from mcap's raw bytes."""
    files = mcap_files(out)
    with files[0].open('rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        first = [dec for _, _, _, dec in itertools.islice(
            reader.iter_decoded_messages(topics=[topic], log_time_order=True), decode)]
    rest = []
    for mcap in files:  # the mcap library reads one file at a time
        with mcap.open('rb') as f:
            rest += [bagmod.deserialize(msg.data, schema.name) for schema, _, msg
                     in make_reader(f).iter_messages(topics=[topic], log_time_order=True)]
    return first + rest[len(first):]


def mcap_files(out: Path) -> list[Path]:
    """The bag's .mcap files in metadata.yaml's order."""
    meta = bagmod._read_metadata(out)
    return [out / name for name in meta['relative_file_paths']]


@pytest.mark.parametrize('name', ['sigint', 'sigterm'])
def test_signal_gives_complete_bag(recorded, name):
    sent, outs, logs, _ = recorded
    code, output = logs[name]
    assert code == 0, output
    assert 'bag closed' in output
    out = outs[name]
    assert bagmod.bag_problems(out) == []          # footer + final metadata.yaml
    files = mcap_files(out)
    assert sorted(files) == sorted(out.glob('*.mcap'))
    chunks = []
    for mcap in files:
        with mcap.open('rb') as f:
            chunks += bagmod._scan_mcap(f, mcap.stat().st_size).chunks
    assert chunks and {c.compression for c in chunks} == {'zstd' if name == 'sigterm' else ''}
    if name in SPLIT:  # each file but the last reached SPLIT_MB, none passed it by a chunk
        assert len(files) >= 4  # 9.8 MB in files of at most 2.1 MiB
        assert all(f.stat().st_size >= SPLIT_MB * 2**20 for f in files[:-1])
        assert all(f.stat().st_size < (SPLIT_MB + 1.1) * 2**20 for f in files)
    else:
        assert len(files) == 1
    for got in (read_rosbags(out, '/dmdsm/raw'), read_mcap(out, '/dmdsm/raw')):
        assert len(got) == N
        for a, b in zip(sent, got):
            assert_raw_equal(a, b)
    assert [list(c.names) for c in read_rosbags(out, '/dmdsm/msm/classes')] \
        == [['air', 'pet|water']]
    assert [list(c.names) for c in read_mcap(out, '/dmdsm/msm/classes')] \
        == [['air', 'pet|water']]


def test_offered_qos_is_recorded(recorded):
    with BagReader(recorded[1]['sigint']) as b:
        raw, cls = b.topics['/dmdsm/raw'], b.topics['/dmdsm/msm/classes']
    assert raw.msgtype == 'dmdsm_msgs/msg/RawScan' and cls.msgtype == 'dmdsm_msgs/msg/ClassSet'
    assert [q.reliability for q in raw.offered_qos] == [QosReliability.RELIABLE]
    assert [q.durability for q in raw.offered_qos] == [QosDurability.VOLATILE]
    assert [q.durability for q in cls.offered_qos] == [QosDurability.TRANSIENT_LOCAL]


def test_sigkill_then_recover_loses_at_most_a_second(recorded):
    sent, outs, _, written = recorded
    out = outs['sigkill']
    assert bagmod.bag_problems(out)                # not closed: needs recovery
    report = bagmod.recover(out)
    # the file it was writing repaired, or, killed as it started a new one, that empty file
    # removed (the previous file was closed complete)
    assert report.repaired_files or report.removed_files
    with BagReader(out) as b:
        got = [bagmod.deserialize(r.data, r.msgtype) for r in b.records(['/dmdsm/raw'])]
    # a prefix of the stream, in order, with everything the recorder had written up to ~1 s
    # before the kill (``written``: its last /diagnostics count, a lower bound)
    assert [m.seq for m in got] == [s.seq for s in sent[:len(got)]]
    assert len(got) >= written - 1.0 * RATE_HZ, f'{len(got)} survived, {written} written'
    assert len(got) < N                            # it really was killed mid-stream
    for a, b in zip(sent, got):
        assert_raw_equal(a, b)
    # it was killed in its second file or later
    assert len(mcap_files(out)) + len(report.removed_files) >= 2
    seqs = []
    for mcap in mcap_files(out):                   # the mcap reader agrees, file by file
        with mcap.open('rb') as f:
            seqs += [bagmod.deserialize(msg.data, 'dmdsm_msgs/msg/RawScan').seq
                     for _, _, msg in make_reader(f).iter_messages(topics=['/dmdsm/raw'])]
    assert seqs == [m.seq for m in got]


@pytest.mark.skipif(not hasattr(os, 'SCHED_IDLE'), reason='Linux scheduling only')
def test_cpu_priority_normal_by_default_idle_on_request(tmp_path):
    """cpu_priority: the normal policy by default but for the intake thread
    (intake_priority 'realtime', default: SCHED_RR where permitted); 'idle' with
    intake_priority 'normal' puts every thread at SCHED_IDLE."""
    extra = {'default': {}, 'idle': {'cpu_priority': 'idle', 'intake_priority': 'normal'}}
    with Graph() as g:
        procs = {p: g.start('dmdsm_driver', 'recorder_node', name=f'rec_{p}',
                            params={'output': str(tmp_path / p), **extra[p]},
                            ros_args=['-r', f'__node:=rec_{p}'])
                 for p in extra}
        for p in procs:  # ready: the bag directory exists
            g.wait_until(lambda p=p: (tmp_path / p / 'metadata.yaml').exists()
                         or any((tmp_path / p).glob('*.mcap')), 30.0, f'recorder {p}',
                         list(procs.values()))
        assert_intake_realtime(g, procs['default'], os.SCHED_OTHER)
        assert thread_policies(procs['idle'].pid) == {os.SCHED_IDLE}
