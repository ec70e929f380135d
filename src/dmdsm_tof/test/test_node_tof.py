"""tof_node as a real process (DDS, Graph harness): bad input, offline equality, parameters.

One tof_node process serves every test of this module (start-up costs seconds on a shared
machine); each test leaves the node with its default parameters. The probe publishes
RawScans of the ``aluminum_slot`` fixture bag, and the expected rows come from
:meth:`dmdsm_tof.stage.ToFStage.process_messages` on the same messages (bit-identical).
"""

from __future__ import annotations

import array
import math
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2

from dmdsm_common.diagnostics import status_values
from dmdsm_common.messages import stamp_to_ns
from dmdsm_common.params import resolve_table
from dmdsm_common.pointcloud import to_array
from dmdsm_common.testing import (
    Graph,
    HarnessError,
    ProcessDied,
    assert_refuses_parameter,
    assert_sigterm_exits_0,
    expected_policy,
    thread_policies,
)
from dmdsm_driver.bag import RAW_TOPIC, BagReader
from dmdsm_msgs.msg import RawScan
from dmdsm_tof.params import TABLE, estimator_config
from dmdsm_tof.stage import TOF_DTYPE, ToFStage

BAGS = Path(__file__).resolve().parents[3] / 'bags'
NODE = '/tof_node'
TIMEOUT = 30.0


# -- helpers -------------------------------------------------------------------------------
def read_raws(name: str) -> list[RawScan]:
    """The RawScans of fixture bag ``name`` as rclpy messages, in bag order."""
    with BagReader(BAGS / name) as reader:
        return [deserialize_message(rec.data, RawScan) for rec in reader.records([RAW_TOPIC])]


def copy_raw(msg: RawScan, seq: int) -> RawScan:
    """A deep copy of ``msg`` with a new seq and a stamp derived from it (unique key)."""
    out = deserialize_message(serialize_message(msg), RawScan)
    out.seq = seq
    out.header.stamp.sec, out.header.stamp.nanosec = 1000 + seq // 1000, (seq % 1000) * 1000
    return out


def offline_rows(msgs: list[RawScan]) -> list[np.ndarray | None]:
    """Rows ToFStage gives offline for ``msgs`` with the node's default parameters."""
    stage = ToFStage(estimator_config(resolve_table(TABLE)))
    return [rows for rows, _ in stage.process_messages(msgs)]




def latest_status(diag: Any, name: str) -> tuple[int, dict[str, str]] | None:
    """(level, key/values) of the newest status ``name`` collected on /diagnostics."""
    for msg in reversed(diag.snapshot()):
        values = status_values(msg, name)
        if values is not None:
            level = next(int.from_bytes(s.level, 'little') if isinstance(s.level, bytes)
                         else int(s.level) for s in msg.status if s.name == name)
            return level, values
    return None


def wait_status(g: Graph, diag: Any, name: str, predicate: Any, what: str,
                timeout: float = TIMEOUT) -> dict[str, str]:
    """Wait for a /diagnostics status of ``name`` whose values satisfy ``predicate``."""
    found: dict[str, dict[str, str]] = {}

    def ok() -> bool:
        st = latest_status(diag, name)
        if st is not None and predicate(st[1]):
            found['values'] = st[1]
            return True
        return False

    g.wait_until(ok, timeout, what)
    return found['values']


def key_of(msg: Any) -> int:
    """Identity of a RawScan or of its cloud (which carries the pulse's stamp) [ns]."""
    return stamp_to_ns(msg.header.stamp)


class ToFGraph:
    """The probe endpoints around one tof_node process.

    The probe seeing the node's publisher does not mean that publisher has matched the
    probe's subscription yet, and a RELIABLE VOLATILE sample written before that match is
    never delivered: so warm-up pulses are sent until one comes back, and their clouds are
    left out of :meth:`clouds`.
    """

    def __init__(self, g: Graph, template: RawScan) -> None:
        self.g = g
        self.proc = g.start('dmdsm_tof', 'tof_node')
        self.pub = g.publisher('/dmdsm/raw', RawScan)
        self.points = g.collect('/dmdsm/tof/points', PointCloud2)
        self.diag = g.collect('/diagnostics', DiagnosticArray)
        self.params = g.node.create_client(SetParameters, f'{NODE}/set_parameters')
        g.wait_for_subscribers(self.pub, 1, timeout=60.0, processes=[self.proc])
        g.wait_for_publishers(self.points, 1, timeout=60.0, processes=[self.proc])
        self.warm: set[int] = set()
        self.prime(template)

    def prime(self, template: RawScan, timeout: float = 60.0) -> None:
        """Send warm-up pulses (one every few seconds) until the cloud of one arrives."""
        deadline = time.monotonic() + timeout
        while True:
            msg = copy_raw(template, 990_000 + len(self.warm))
            self.warm.add(key_of(msg))
            self.pub.publish(msg)
            try:
                self.g.wait_until(lambda: any(key_of(c) in self.warm
                                              for c in self.points.snapshot()),
                                  3.0, 'a warm-up cloud', [self.proc])
                return
            except ProcessDied:
                raise
            except HarnessError:
                if time.monotonic() > deadline:
                    raise

    def clouds(self) -> list[PointCloud2]:
        """Every cloud received so far but those of warm-up pulses."""
        return [c for c in self.points.snapshot() if key_of(c) not in self.warm]

    def send(self, msgs: list[RawScan | bytes]) -> None:
        for m in msgs:  # bytes: published raw, unchanged
            self.pub.publish(m)

    def outputs_for(self, msgs: list[RawScan], start: int) -> list[PointCloud2]:
        """Wait until the clouds of ``msgs`` arrived after index ``start`` of :meth:`clouds`;
        returns them."""
        self.g.wait_until(lambda: len(self.clouds()) >= start + len(msgs), TIMEOUT,
                          f'{len(msgs)} clouds on /dmdsm/tof/points', [self.proc])
        return self.clouds()[start:]


@pytest.fixture(scope='module')
def raws() -> list[RawScan]:
    msgs = read_raws('aluminum_slot')
    assert len(msgs) == 37
    return msgs


@pytest.fixture(scope='module')
def tof(raws: list[RawScan]) -> Iterator[ToFGraph]:
    with Graph() as g:
        yield ToFGraph(g, raws[0])


# -- bad input (project issue 5 item 3) ---------------------------------------------------------
def bad_pulses(good: RawScan, seq0: int) -> list[tuple[RawScan | bytes, str]]:
    """Invalid RawScans made from a good one (messages, or CDR bytes to publish raw), each
    with the counter key it must produce."""
    out: list[tuple[RawScan | bytes, str]] = []

    def make(key: str) -> RawScan:
        m = copy_raw(good, seq0 + len(out))
        out.append((m, key))
        return m

    make('empty_voltage').voltage = array.array('f')
    v = make('voltage_contains_nan_inf').voltage
    v[100] = math.nan
    v = make('voltage_contains_nan_inf').voltage
    v[2000] = math.inf
    v = make('voltage_contains_nan_inf').voltage
    v[4095] = -math.inf
    make('non_positive_sample_rate').sample_rate = 0.0
    make('non_positive_sample_rate').sample_rate = -40e6
    make('non_positive_sample_rate').sample_rate = math.nan
    m = make('zero_direction')
    m.direction.x = m.direction.y = m.direction.z = 0.0
    make('direction_contains_nan_inf').direction.y = math.nan
    m = make('non_unit_direction')
    m.direction.x, m.direction.y, m.direction.z = 2.0, 0.0, 0.0
    m = make('non_unit_direction')
    m.direction.x, m.direction.y, m.direction.z = 0.6, 0.6, 0.0
    c = np.asarray(good.position_covariance, np.float64).reshape(3, 3).copy()
    scale = max(float(np.abs(c).max()), 1e-8)
    asym = c.copy()
    asym[0, 1] += 0.5 * scale
    make('position_covariance_not_symmetric').position_covariance = asym.reshape(9)
    dc = np.asarray(good.direction_covariance, np.float64).reshape(3, 3).copy()
    dscale = max(float(np.abs(dc).max()), 1e-8)
    dasym = dc.copy()
    dasym[2, 0] -= 0.5 * dscale
    make('direction_covariance_not_symmetric').direction_covariance = dasym.reshape(9)
    nan_cov = c.copy()
    nan_cov[1, 1] = math.inf
    make('position_covariance_contains_nan_inf').position_covariance = nan_cov.reshape(9)
    make('position_covariance_not_positive_semi_definite').position_covariance = \
        np.diag([scale, scale, -scale]).reshape(9)
    make('direction_covariance_not_positive_semi_definite').direction_covariance = \
        np.diag([-dscale, dscale, dscale]).reshape(9)
    # huge but finite: overflowed the batch's eigenvalue check (its whole batch was lost)
    make('position_covariance_overflows').position_covariance = [1.7e308] * 9
    make('direction_covariance_overflows').direction_covariance = [-1.7e308] * 9
    make('wrong_voltage_length').voltage = array.array('f', [0.0] * 12)
    make('wrong_voltage_length').voltage = good.voltage[:-1]
    make('wrong_voltage_length').voltage = good.voltage + array.array('f', [0.0])
    # bytes that are no RawScan, published raw (what a foreign or broken publisher can send)
    data = serialize_message(copy_raw(good, seq0 + len(out)))
    out.append((data[:len(data) // 2], 'unreadable_rawscan'))   # truncated
    out.append((b'\0\7' + data[2:], 'unreadable_rawscan'))      # XCDR2 encapsulation
    return out


def test_bad_rawscans_rejected_and_counted_good_ones_processed(tof: ToFGraph,
                                                               raws: list[RawScan]) -> None:
    """Each bad RawScan: no cloud, counted under rejected.<reason>; every good one: its cloud,
    in order, bit-identical to the offline stage; the node survives and keeps working."""
    start = len(tof.clouds())
    # counters are cumulative over the module's node: what this test adds is compared
    first = latest_status(tof.diag, NODE)
    base = {k: int(v) for k, v in (first[1] if first else {}).items()
            if k in ('rejected', 'received', 'published')
            or (k.startswith('rejected.') and not k.endswith('.rate_hz'))}
    bad = bad_pulses(raws[0], seq0=50_000)
    good = [copy_raw(m, 1_000 + i) for i, m in enumerate(raws)]
    stream: list[RawScan | bytes] = []
    pending = iter(bad)
    for i, msg in enumerate(good):  # a bad pulse after every second good one
        stream.append(msg)
        if i % 2 == 1 and (nxt := next(pending, None)) is not None:
            stream.append(nxt[0])
    stream += [m for m, _ in pending]
    stream.append(copy_raw(raws[1], 1_999))  # a good pulse after the last bad one
    good_sent = [m for m in stream if not isinstance(m, bytes) and m.seq < 50_000]
    assert len(stream) - len(good_sent) == len(bad)

    tof.send(stream)
    clouds = tof.outputs_for(good_sent, start)

    expected = offline_rows(good_sent)
    assert [key_of(c) for c in clouds] == [key_of(m) for m in good_sent]
    for cloud, msg, rows in zip(clouds, good_sent, expected):
        assert cloud.header.frame_id == msg.header.frame_id
        got = to_array(cloud)
        assert got.dtype == TOF_DTYPE
        assert rows is not None and rows.size >= 1
        assert np.all(got['seq'] == msg.seq)
        assert got.tobytes() == rows.astype(TOF_DTYPE).tobytes()

    want = {k: n for k, n in base.items() if k.startswith('rejected.')}
    for _, key in bad:
        want[f'rejected.{key}'] = want.get(f'rejected.{key}', 0) + 1
    rejected0, received0 = base.get('rejected', 0), base.get('received', 0)
    values = wait_status(tof.g, tof.diag, NODE,
                         lambda v: int(v.get('rejected', 0)) >= rejected0 + len(bad)
                         and int(v.get('received', 0)) >= received0 + len(stream)
                         and int(v['received']) == int(v.get('published', 0)) + int(v['rejected']),
                         f'{len(bad)} rejections on /diagnostics of {NODE}')
    got = {k: int(v) for k, v in values.items()
           if k.startswith('rejected.') and not k.endswith('.rate_hz')}
    assert got == want
    assert int(values['rejected']) == rejected0 + len(bad)
    assert int(values['published']) >= len(good_sent)  # warm-up pulses are published too

    # still alive, still working
    tof.proc.check_alive()
    again = [copy_raw(m, 2_000 + i) for i, m in enumerate(raws[:3])]
    before = len(tof.clouds())
    tof.send(again)
    clouds = tof.outputs_for(again, before)
    for cloud, rows in zip(clouds, offline_rows(again)):
        assert to_array(cloud).tobytes() == rows.astype(TOF_DTYPE).tobytes()
    tof.proc.check_alive()


# -- replay equals the offline stage ------------------------------------------------------------
def test_replay_bit_identical_to_offline_stage(tof: ToFGraph, raws: list[RawScan]) -> None:
    """The bag's RawScans unchanged: one cloud per pulse, rows bit-identical to the stage."""
    start = len(tof.clouds())
    tof.send(raws)
    clouds = tof.outputs_for(raws, start)
    for cloud, msg, rows in zip(clouds, raws, offline_rows(raws)):
        assert key_of(cloud) == key_of(msg)
        assert to_array(cloud).tobytes() == rows.astype(TOF_DTYPE).tobytes()


# -- run-time parameters --------------------------------------------------------------------------
@pytest.mark.parametrize('name, value', [('snr_min', -1.0), ('ncc_min', 2.0),
                                         ('d_max', 5.0), ('batch_max', 0),
                                         ('method', 'bogus'), ('snr_min', 'high'),
                                         ('qos', 'sensor_data'), ('d_min', 0.02)])
def test_bad_parameter_rejected_node_keeps_running(tof: ToFGraph, raws: list[RawScan],
                                                   name: str, value: Any) -> None:
    """Out of range / wrong type / not a choice / read-only / inconsistent (d_min > d_max):
    refused by set_parameters, not applied, and the node keeps giving the same rows."""
    result = tof.g.set_parameter(tof.params, name, value)
    assert not result.successful, f'{name} = {value!r} was accepted'
    assert result.reason
    start = len(tof.clouds())
    msgs = [copy_raw(raws[5], 3_000)]
    tof.send(msgs)
    (cloud,) = tof.outputs_for(msgs, start)
    assert to_array(cloud).tobytes() == offline_rows(msgs)[0].astype(TOF_DTYPE).tobytes()
    tof.proc.check_alive()


def test_valid_parameter_change_takes_effect(tof: ToFGraph, raws: list[RawScan]) -> None:
    """An accepted change is applied to the next pulses (snr_min above any echo: no rows);
    restoring it restores the rows."""
    try:
        assert tof.g.set_parameter(tof.params, 'snr_min', 1e6).successful
        start = len(tof.clouds())
        msgs = [copy_raw(raws[6], 4_000)]
        tof.send(msgs)
        (cloud,) = tof.outputs_for(msgs, start)
        assert key_of(cloud) == key_of(msgs[0])
        assert to_array(cloud).size == 0
    finally:
        assert tof.g.set_parameter(tof.params, 'snr_min', TABLE['snr_min'].default).successful
    start = len(tof.clouds())
    msgs = [copy_raw(raws[6], 4_001)]
    tof.send(msgs)
    (cloud,) = tof.outputs_for(msgs, start)
    assert to_array(cloud).tobytes() == offline_rows(msgs)[0].astype(TOF_DTYPE).tobytes()


# in range, but no working estimator (the windows overlap / leave the record; the template is
# longer than a window; the background window leaves the record): (changes, words of the
# reason the refusal must give)
INCONSISTENT = [
    ({'d_max': 0.05}, 'OA and US arrival windows overlap'),
    ({'n_samples': 1000}, 'US window ends at sample 3101 > record length 1000'),
    ({'sound_speed': 200.0}, 'US window ends at sample'),
    ({'sample_rate': 1e5}, 'longer than window'),
    ({'sample_rate': 1e9}, 'background window'),
    ({'d_min': 0.001}, 'OA and US arrival windows overlap'),
    ({'d_min': 0.001, 'd_max': 0.002}, 'OA and US arrival windows overlap'),
]


def set_atomically(tof: ToFGraph, changes: dict[str, Any]) -> Any:
    """SetParametersAtomically of ``changes`` on the node; its SetParametersResult."""
    client = tof.g.node.create_client(SetParametersAtomically,
                                      f'{NODE}/set_parameters_atomically')
    try:
        req = SetParametersAtomically.Request(parameters=[
            Parameter(k, value=v).to_parameter_msg() for k, v in changes.items()])
        return tof.g.call(client, req, TIMEOUT).result
    finally:
        tof.g.node.destroy_client(client)


def get_values(tof: ToFGraph, names: list[str]) -> dict[str, Any]:
    """The node's current values of ``names`` (GetParameters)."""
    client = tof.g.node.create_client(GetParameters, f'{NODE}/get_parameters')
    try:
        res = tof.g.call(client, GetParameters.Request(names=names), TIMEOUT)
    finally:
        tof.g.node.destroy_client(client)
    return {n: parameter_value_to_python(v) for n, v in zip(names, res.values)}


def status_after(tof: ToFGraph, t_ns: int) -> dict[str, str]:
    """Values of the first status of the node on /diagnostics stamped after ``t_ns``
    (wall clock): it holds every count made before ``t_ns``."""
    found: dict[str, dict[str, str]] = {}

    def ok() -> bool:
        for msg in tof.diag.snapshot():
            values = status_values(msg, NODE)
            if values is not None and stamp_to_ns(msg.header.stamp) > t_ns:
                found['values'] = values
                return True
        return False

    tof.g.wait_until(ok, TIMEOUT, f'a status of {NODE} after the changes', [tof.proc])
    return found['values']


def test_in_range_but_inconsistent_parameters_refused_node_keeps_running(
        tof: ToFGraph, raws: list[RawScan]) -> None:
    """Values inside their ranges that give no working estimator (which an EstimatorConfig
    alone does not see): each change refused with the estimator's reason, counted on
    /diagnostics, no value changed, and the node alive and giving the same rows."""
    names = sorted({k for changes, _ in INCONSISTENT for k in changes})
    before = get_values(tof, names)
    assert before == {k: TABLE[k].default for k in names}
    refused0 = int(status_after(tof, time.time_ns()).get('parameters_refused', 0))
    for changes, words in INCONSISTENT:
        result = set_atomically(tof, changes)
        assert not result.successful, f'{changes} was accepted'
        assert words in result.reason, (changes, result.reason)
        tof.proc.check_alive()
        assert get_values(tof, names) == before, changes
    result = tof.g.set_parameter(tof.params, 'd_max', 0.05)  # the same through SetParameters
    assert not result.successful
    assert 'OA and US arrival windows overlap' in result.reason
    values = status_after(tof, time.time_ns())
    assert int(values['parameters_refused']) == refused0 + len(INCONSISTENT) + 1
    assert 'OA and US arrival windows overlap' in values['last_parameter_refusal']
    assert 'd_max=0.05' in values['last_parameter_refusal']
    assert get_values(tof, names) == before
    start = len(tof.clouds())
    msgs = [copy_raw(m, 5_000 + i) for i, m in enumerate(raws[:4])]
    tof.send(msgs)
    clouds = tof.outputs_for(msgs, start)
    for cloud, msg, rows in zip(clouds, msgs, offline_rows(msgs)):
        assert key_of(cloud) == key_of(msg)
        assert to_array(cloud).tobytes() == rows.astype(TOF_DTYPE).tobytes()
    tof.proc.check_alive()


def test_consistent_estimator_change_accepted_and_applied(tof: ToFGraph,
                                                          raws: list[RawScan]) -> None:
    """A change of the windows that gives a working estimator (d_max 13 -> 12 mm, which moves
    the rows by a little) is accepted, reported by get_parameters and used for the next
    pulses; restoring it restores the default rows."""
    msgs = [copy_raw(raws[7], 6_000)]
    changed = ToFStage(estimator_config(resolve_table(TABLE, {'d_max': 0.012})))
    want = changed.process_messages(msgs)[0][0]
    assert want is not None and want.tobytes() != offline_rows(msgs)[0].tobytes()
    try:
        assert set_atomically(tof, {'d_max': 0.012}).successful
        assert get_values(tof, ['d_max']) == {'d_max': 0.012}
        start = len(tof.clouds())
        tof.send(msgs)
        (cloud,) = tof.outputs_for(msgs, start)
        assert to_array(cloud).tobytes() == want.astype(TOF_DTYPE).tobytes()
    finally:
        assert set_atomically(tof, {'d_max': TABLE['d_max'].default}).successful
    assert get_values(tof, ['d_max']) == {'d_max': TABLE['d_max'].default}
    msgs = [copy_raw(raws[7], 6_001)]
    start = len(tof.clouds())
    tof.send(msgs)
    (cloud,) = tof.outputs_for(msgs, start)
    assert to_array(cloud).tobytes() == offline_rows(msgs)[0].astype(TOF_DTYPE).tobytes()
    tof.proc.check_alive()


# -- CPU priority ---------------------------------------------------------------------------
@pytest.mark.skipif(not hasattr(os, 'SCHED_RR'), reason='Linux scheduling only')
def test_cpu_priority_normal_by_default_realtime_on_request(tof: ToFGraph) -> None:
    """Default cpu_priority normal: the threads keep SCHED_OTHER. 'realtime': every thread at
    SCHED_RR where this user may, else a warning and SCHED_OTHER; /diagnostics says which."""
    assert thread_policies(tof.proc.pid) == {os.SCHED_OTHER}
    values = wait_status(tof.g, tof.diag, NODE, lambda v: 'cpu_priority' in v,
                         'cpu_priority on /diagnostics')
    assert values['cpu_priority'] == 'normal'
    rt = tof.g.start('dmdsm_tof', 'tof_node', name='tof_rt', params={'cpu_priority': 'realtime'},
                     ros_args=['-r', '__node:=tof_rt'])
    tof.g.wait_until(lambda: 'ready' in rt.output(), TIMEOUT, 'tof_rt ready', [rt])
    want = expected_policy('realtime')
    assert thread_policies(rt.pid) == {want}
    values = wait_status(tof.g, tof.diag, '/tof_rt', lambda v: 'cpu_priority' in v,
                         'tof_rt cpu_priority on /diagnostics')
    assert values['cpu_priority'] == ('realtime' if want == os.SCHED_RR else 'normal')
    if want != os.SCHED_RR:
        assert "cpu_priority 'realtime' not applied" in rt.output()
    assert_sigterm_exits_0(rt, TIMEOUT)


# -- start-up and shutdown --------------------------------------------------------------------
@pytest.mark.parametrize('override, name', [("method:='bogus'", 'method'),
                                            ('snr_min:=-1.0', 'snr_min'),
                                            ('d_min:=0.02', 'd_min'),
                                            ('snr_min:=abc', 'snr_min')])
def test_bad_start_parameter_exits_2_with_one_line(override: str, name: str) -> None:
    """A bad parameter at start-up: exit code 2 and one line naming it, no traceback."""
    assert_refuses_parameter('dmdsm_tof', 'tof_node', override, name, TIMEOUT)


def test_sigterm_ends_node_cleanly(tof: ToFGraph) -> None:
    """SIGTERM (what a process manager sends) ends the node with exit code 0 (its
    destroy_node ran), not 143. Runs last: it ends the module's node."""
    assert_sigterm_exits_0(tof.proc, TIMEOUT)

