"""tof_node + fusion_node as separate processes (DDS, Graph harness).

The probe replays the RawScans of the ``aluminum_slot`` fixture bag; the per-pulse
/dmdsm/tof/points and /dmdsm/fusion/points must be bit-identical to what
:meth:`dmdsm_tof.stage.ToFStage.process_messages` and :func:`dmdsm_fusion.stage.fuse_rows`
give offline, and the last /dmdsm/fusion/contour must equal :func:`contour_rows` of a
ContourModel fed every fused row. Then: the reset service, bad input clouds published by the
probe straight onto /dmdsm/tof/points, and run-time parameters. One pair of processes serves
the whole module; every test using it starts on a reset, empty contour (``_empty_contour``);
the SIGTERM test ends the node and so runs last (file order).
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import SetParameters
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2, PointField
from std_srvs.srv import Trigger

from dmdsm_common.diagnostics import status_values
from dmdsm_common.messages import stamp_to_ns
from dmdsm_common.params import resolve_table
from dmdsm_common.pointcloud import FLOAT32, from_array, to_array
from dmdsm_common.qos import throttled
from dmdsm_common.testing import (
    Graph,
    HarnessError,
    ProcessDied,
    assert_refuses_parameter,
    assert_sigterm_exits_0,
    child_pids,
    relayout,
    spawned_children,
    thread_policies,
)
from dmdsm_driver.bag import RAW_TOPIC, BagReader
from dmdsm_fusion.contour import ContourModel
from dmdsm_fusion.params import TABLE as FUSION_TABLE
from dmdsm_fusion.params import contour_config
from dmdsm_fusion.stage import CONTOUR_DTYPE, FUSED_DTYPE, add_fused, contour_rows, fuse_rows
from dmdsm_msgs.msg import RawScan
from dmdsm_tof.params import TABLE as TOF_TABLE
from dmdsm_tof.params import estimator_config
from dmdsm_tof.stage import TOF_DTYPE, ToFStage

BAGS = Path(__file__).resolve().parents[3] / 'bags'
NODE = '/fusion_node'
TIMEOUT = 30.0


# -- helpers -------------------------------------------------------------------------------
def offline_fuse(rows: np.ndarray) -> np.ndarray:
    """fuse_rows with the fusion_node's default parameters (as ``dmdsm process`` calls it)."""
    return fuse_rows(rows, resolve_table(FUSION_TABLE)['shared_pose'])


def read_raws(name: str) -> list[RawScan]:
    """The RawScans of fixture bag ``name`` as rclpy messages, in bag order."""
    with BagReader(BAGS / name) as reader:
        return [deserialize_message(rec.data, RawScan) for rec in reader.records([RAW_TOPIC])]


def copy_raw(msg: RawScan, seq: int) -> RawScan:
    """A deep copy of ``msg`` with a new seq and a stamp derived from it."""
    out = deserialize_message(serialize_message(msg), RawScan)
    out.seq = seq
    out.header.stamp.sec, out.header.stamp.nanosec = 1000 + seq // 1000, (seq % 1000) * 1000
    return out


def offline_tof(msgs: list[RawScan]) -> list[np.ndarray]:
    """ToF rows of each message (default parameters, as the node); all must be accepted."""
    stage = ToFStage(estimator_config(resolve_table(TOF_TABLE)))
    out = []
    for rows, reason in stage.process_messages(msgs):
        assert rows is not None, reason
        out.append(rows.astype(TOF_DTYPE, copy=False))
    return out


def offline_contour(fused: list[np.ndarray]) -> np.ndarray:
    """contour_rows of a ContourModel (default parameters) fed ``fused`` in order."""
    model = ContourModel(contour_config(resolve_table(FUSION_TABLE)))
    for rows in fused:
        add_fused(model, rows)
    return contour_rows(model)




def latest_values(diag: Any, name: str) -> dict[str, str] | None:
    """Key/values of the newest /diagnostics status called ``name``."""
    for msg in reversed(diag.snapshot()):
        values = status_values(msg, name)
        if values is not None:
            return values
    return None


def rejected_counts(values: dict[str, str]) -> dict[str, int]:
    """The rejected.<key> counters of a status (rates left out)."""
    return {k: int(v) for k, v in values.items()
            if k.startswith('rejected.') and not k.endswith('.rate_hz')}


def scan_part(contour: np.ndarray) -> np.ndarray:
    """The scan points (modality > 0) of contour rows."""
    return contour[contour['modality'] > 0]


class FusionGraph:
    """The probe endpoints around a tof_node and a fusion_node process.

    A subscription seeing a publisher does not mean that publisher has matched it yet, and a
    RELIABLE VOLATILE sample written before the match is never delivered; the tof_node ->
    fusion_node link is not even visible to the probe. So warm-up pulses are sent until one
    comes back through both nodes (their clouds are left out of :meth:`fused_clouds` and
    :meth:`tof_clouds`), and the contour link is proven by the empty contour after a reset.
    """

    def __init__(self, g: Graph, template: RawScan) -> None:
        self.g = g
        self.tof = g.start('dmdsm_tof', 'tof_node')
        self.fusion = g.start('dmdsm_fusion', 'fusion_node')
        self.procs = [self.tof, self.fusion]
        self.raw_pub = g.publisher('/dmdsm/raw', RawScan)
        self.tof_pub = g.publisher('/dmdsm/tof/points', PointCloud2)  # for bad input
        self.tof_points = g.collect('/dmdsm/tof/points', PointCloud2)
        self.fused = g.collect('/dmdsm/fusion/points', PointCloud2)
        self.contour = g.collect('/dmdsm/fusion/contour', PointCloud2, qos=throttled())
        self.diag = g.collect('/diagnostics', DiagnosticArray)
        self.reset = g.node.create_client(Trigger, '/dmdsm/fusion/reset')
        self.params = g.node.create_client(SetParameters, f'{NODE}/set_parameters')
        g.wait_for_subscribers(self.raw_pub, 1, timeout=60.0, processes=self.procs)
        g.wait_for_subscribers(self.tof_pub, 2, timeout=60.0, processes=self.procs)
        g.wait_for_publishers(self.tof_points, 2, timeout=60.0, processes=self.procs)
        g.wait_for_publishers(self.fused, 1, timeout=60.0, processes=self.procs)
        g.wait_for_publishers(self.contour, 1, timeout=60.0, processes=self.procs)
        self.warm: set[int] = set()
        self.prime(template)
        self.do_reset()

    def prime(self, template: RawScan, timeout: float = 60.0) -> None:
        """Send warm-up pulses (one every few seconds) until one arrived fused and as tof."""
        deadline = time.monotonic() + timeout

        def through() -> bool:
            fused = {stamp_to_ns(c.header.stamp) for c in self.fused.snapshot()}
            tof = {stamp_to_ns(c.header.stamp) for c in self.tof_points.snapshot()}
            return bool(self.warm & fused & tof)

        while True:
            msg = copy_raw(template, 990_000 + len(self.warm))
            self.warm.add(stamp_to_ns(msg.header.stamp))
            self.raw_pub.publish(msg)
            try:
                self.g.wait_until(through, 3.0, 'a warm-up pulse through both nodes',
                                  self.procs)
                return
            except ProcessDied:
                raise
            except HarnessError:
                if time.monotonic() > deadline:
                    raise

    def fused_clouds(self) -> list[PointCloud2]:
        """Every fused cloud received but those of warm-up pulses."""
        return [c for c in self.fused.snapshot() if stamp_to_ns(c.header.stamp) not in self.warm]

    def tof_clouds(self) -> list[PointCloud2]:
        """Every /dmdsm/tof/points cloud received (the probe's own too) but warm-up ones."""
        return [c for c in self.tof_points.snapshot()
                if stamp_to_ns(c.header.stamp) not in self.warm]

    def wait_fused(self, n: int) -> list[PointCloud2]:
        """Wait for ``n`` fused clouds (warm-up ones left out) in total; returns all."""
        self.g.wait_until(lambda: len(self.fused_clouds()) >= n, TIMEOUT,
                          f'{n} fused clouds', self.procs)
        return self.fused_clouds()

    def wait_contour(self, start: int, predicate: Any, what: str,
                     timeout: float = TIMEOUT) -> np.ndarray:
        """The first contour after index ``start`` whose rows satisfy ``predicate``."""
        found: list[np.ndarray] = []

        def ok() -> bool:
            for msg in self.contour.snapshot()[start:]:
                rows = to_array(msg)
                if predicate(rows):
                    found.append(rows)
                    return True
            return False

        self.g.wait_until(ok, timeout, what, self.procs)
        return found[0]

    def do_reset(self, timeout: float = 60.0) -> None:
        """Reset the contour and wait for the empty contour that follows (reset again if it
        does not come: at start-up the contour publisher may not have matched the probe)."""
        deadline = time.monotonic() + timeout
        while True:
            start = len(self.contour)
            res = self.g.call(self.reset, Trigger.Request())
            assert res.success, res.message
            try:
                self.wait_contour(start, lambda rows: rows.size == 0,
                                  'the empty contour after reset', timeout=5.0)
                return
            except ProcessDied:
                raise
            except HarnessError:
                if time.monotonic() > deadline:
                    raise


@pytest.fixture(scope='module')
def raws() -> list[RawScan]:
    msgs = read_raws('aluminum_slot')
    assert len(msgs) == 37
    return msgs


@pytest.fixture(scope='module')
def graph(raws: list[RawScan]) -> Iterator[FusionGraph]:
    with Graph() as g:
        yield FusionGraph(g, raws[0])


@pytest.fixture(autouse=True)
def _empty_contour(request: pytest.FixtureRequest) -> None:
    """Every test that uses the module's node starts on an empty contour, whatever the
    tests before it left (order-independent)."""
    if 'graph' in request.fixturenames:
        request.getfixturevalue('graph').do_reset()


# -- replay -------------------------------------------------------------------------------------
def test_replay_equals_offline_stages(graph: FusionGraph, raws: list[RawScan]) -> None:
    """Per pulse: tof and fused rows bit-identical to the offline stages; the last contour
    equals contour_rows of all fused rows (positions within 1e-9 m, other fields exact)."""
    n0, c0, t0 = len(graph.fused_clouds()), len(graph.contour), len(graph.tof_clouds())
    for m in raws:
        graph.raw_pub.publish(m)
    fused_msgs = graph.wait_fused(n0 + len(raws))[n0:]
    graph.g.wait_until(lambda: len(graph.tof_clouds()) >= t0 + len(raws), TIMEOUT,
                       'the tof clouds of the bag', graph.procs)
    tof_msgs = graph.tof_clouds()[t0:]

    tof_rows = offline_tof(raws)
    fused_rows = [offline_fuse(r) for r in tof_rows]
    for msg, cloud, rows in zip(raws, tof_msgs, tof_rows):
        assert stamp_to_ns(cloud.header.stamp) == stamp_to_ns(msg.header.stamp)
        assert to_array(cloud).tobytes() == rows.tobytes()
    for msg, cloud, rows in zip(raws, fused_msgs, fused_rows):
        assert stamp_to_ns(cloud.header.stamp) == stamp_to_ns(msg.header.stamp)
        assert cloud.header.frame_id == msg.header.frame_id
        got = to_array(cloud)
        assert got.dtype == FUSED_DTYPE
        assert got.size == 1 and int(got['seq'][0]) == msg.seq
        assert got.tobytes() == rows.astype(FUSED_DTYPE).tobytes()

    n_scan = sum(r.size for r in fused_rows)
    live = graph.wait_contour(c0, lambda rows: scan_part(rows).size == n_scan,
                              f'a contour holding all {n_scan} scan points')
    want = offline_contour(fused_rows)
    assert live.dtype == CONTOUR_DTYPE
    assert live.size == want.size > n_scan  # scan + interpolated points
    for f in ('x', 'y', 'z'):
        np.testing.assert_allclose(live[f].astype(np.float64), want[f].astype(np.float64),
                                   rtol=0, atol=1e-9)
    for f in ('modality', 'seq', 'scan_id'):
        np.testing.assert_array_equal(live[f], want[f])


def test_reset_empties_contour(graph: FusionGraph, raws: list[RawScan]) -> None:
    """After /dmdsm/fusion/reset the next contour is empty, and the one after new points
    holds only those (equal to an offline model fed only them)."""
    graph.do_reset()
    new = [copy_raw(m, 5_000 + i) for i, m in enumerate(raws[:10])]
    n0, c0 = len(graph.fused_clouds()), len(graph.contour)
    for m in new:
        graph.raw_pub.publish(m)
    graph.wait_fused(n0 + len(new))
    fused_rows = [offline_fuse(r) for r in offline_tof(new)]
    live = graph.wait_contour(c0, lambda rows: scan_part(rows).size == len(new),
                              'a contour of the 10 new points')
    assert sorted(int(s) for s in scan_part(live)['seq']) == [m.seq for m in new]
    want = offline_contour(fused_rows)
    assert live.size == want.size
    np.testing.assert_allclose(live['x'].astype(float), want['x'].astype(float), atol=1e-9)
    graph.do_reset()


# -- bad input clouds ---------------------------------------------------------------------------
def bad_clouds(good: np.ndarray) -> list[tuple[PointCloud2, str]]:
    """Invalid /dmdsm/tof/points clouds built from good rows, each with its counter key."""
    out: list[tuple[PointCloud2, str]] = []
    base = from_array(good, 'base')

    def clone() -> PointCloud2:
        return deserialize_message(serialize_message(base), PointCloud2)

    xyz_only = np.zeros(2, dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4')])
    out.append((from_array(xyz_only, 'base'), 'missing_fields'))
    no_seq = good[[n for n in good.dtype.names if n != 'seq']]
    out.append((from_array(np.ascontiguousarray(no_seq).copy(), 'base'), 'missing_fields'))
    m = clone()
    m.data = m.data[:-3]  # data shorter than the layout
    out.append((m, 'bad_cloud'))
    m = clone()
    m.row_step = m.point_step * m.width - 1
    out.append((m, 'bad_cloud'))
    m = clone()
    m.fields[0].offset = m.point_step - 2  # x beyond point_step
    out.append((m, 'bad_cloud'))
    m = clone()
    m.fields[1].offset = 2  # y overlaps x
    out.append((m, 'bad_cloud'))
    m = clone()
    m.fields[2].datatype = 42  # unknown datatype
    out.append((m, 'bad_cloud'))
    m = clone()
    m.fields.append(PointField(name='x', offset=0, datatype=FLOAT32, count=1))  # duplicate
    out.append((m, 'bad_cloud'))
    nan = good.copy()
    nan['x'][0] = np.nan
    out.append((from_array(nan, 'base'), 'non_finite'))
    inf = good.copy()
    inf['cov_yy'][-1] = np.inf
    out.append((from_array(inf, 'base'), 'non_finite'))
    weird = good.copy()
    weird['modality'][0] = 7
    out.append((from_array(weird, 'base'), 'bad_modality'))
    twice = np.concatenate([good, good[:1]])  # two rows of one modality for one seq
    out.append((from_array(twice, 'base'), 'duplicate_rows'))
    return out


def test_bad_clouds_rejected_counted_node_keeps_going(graph: FusionGraph,
                                                      raws: list[RawScan]) -> None:
    """Missing fields / inconsistent layout / non-finite / bad modality / duplicate rows:
    no fused output,
    counted per reason; the good clouds between them are fused and published in order."""
    tof_rows = offline_tof([copy_raw(m, 6_000 + i) for i, m in enumerate(raws[:16])])
    bad = bad_clouds(tof_rows[0])
    before = rejected_counts(latest_values(graph.diag, NODE) or {})
    n0 = len(graph.fused_clouds())
    good_sent: list[np.ndarray] = []
    for i, rows in enumerate(tof_rows):
        good_sent.append(rows)
        graph.tof_pub.publish(from_array(rows, 'base'))
        if i < len(bad):
            graph.tof_pub.publish(bad[i][0])
    assert len(bad) < len(tof_rows)  # every bad one is followed by a good one
    fused_msgs = graph.wait_fused(n0 + len(good_sent))[n0:]
    for msg, rows in zip(fused_msgs, good_sent):
        assert to_array(msg).tobytes() == offline_fuse(rows).tobytes()

    want = dict(before)
    for _, key in bad:
        want[f'rejected.{key}'] = want.get(f'rejected.{key}', 0) + 1
    values = wait_counts(graph, before, {k: want[k] - before.get(k, 0) for k in want})
    assert rejected_counts(values) == want
    assert int(values['rejected']) == sum(want.values())
    graph.fusion.check_alive()
    assert len(graph.fused_clouds()) == n0 + len(good_sent)  # nothing for the bad ones
    graph.do_reset()


def wait_counts(graph: FusionGraph, before: dict[str, int], added: dict[str, int]
                ) -> dict[str, str]:
    """Wait until the node's /diagnostics holds ``added`` more rejections than ``before``;
    returns its values then."""
    total = sum(before.values()) + sum(added.values())
    got: dict[str, dict[str, str]] = {}

    def counted() -> bool:
        values = latest_values(graph.diag, NODE)
        if values is not None and int(values.get('rejected', 0)) >= total:
            got['v'] = values
            return True
        return False

    graph.g.wait_until(counted, TIMEOUT, f'{total} rejections on {NODE}', graph.procs)
    return got['v']


def degenerate_clouds(good: np.ndarray) -> list[tuple[PointCloud2, str]]:
    """/dmdsm/tof/points clouds that used to cost a whole batch or poison the contour, each
    with its counter key."""
    out = [(from_array(relayout(good, 'sigma_range', np.float32, 2), 'base'), 'bad_fields')]
    for value in (-1.0, 2.5):  # a FLOAT64 seq that is no uint32
        rows = relayout(good, 'seq', np.float64)
        rows['seq'] = value
        out.append((from_array(rows, 'base'), 'bad_seq'))
    zero = good.copy()  # zero beam direction and sigma_range: NaN contours ever after
    zero['vx'], zero['vy'], zero['vz'], zero['sigma_range'] = 0.0, 0.0, 0.0, 0.0
    out.append((from_array(zero, 'base'), 'bad_direction'))
    long = good.copy()
    long['vx'] *= 3.0
    long['vy'] *= 3.0
    long['vz'] *= 3.0
    out.append((from_array(long, 'base'), 'bad_direction'))
    nosig = good.copy()
    nosig['sigma_range'][-1] = 0.0
    out.append((from_array(nosig, 'base'), 'bad_covariance'))
    far = good.copy()
    far['x'] = 1e30
    out.append((from_array(far, 'base'), 'bad_position'))
    return out


def test_degenerate_clouds_rejected_among_good_ones_contour_stays_sound(
        graph: FusionGraph, raws: list[RawScan]) -> None:
    """Clouds with a count-2 field, a negative or fractional FLOAT64 seq, a zero or non-unit
    beam direction, a zero sigma_range or a position at 1e30 m, sent in a burst between good
    ones (so they share the worker's batches): each is rejected and counted under its key,
    every good one is fused exactly as offline, and the contour of the good ones is computed
    (no contour_failed, finite values)."""
    graph.do_reset()
    tof_rows = offline_tof([copy_raw(m, 10_000 + i) for i, m in enumerate(raws[:12])])
    bad = degenerate_clouds(tof_rows[0])
    assert len(bad) < len(tof_rows)
    before = rejected_counts(latest_values(graph.diag, NODE) or {})
    n0, c0 = len(graph.fused_clouds()), len(graph.contour)
    for i, rows in enumerate(tof_rows):
        graph.tof_pub.publish(from_array(rows, 'base'))
        if i < len(bad):
            graph.tof_pub.publish(bad[i][0])
    fused_msgs = graph.wait_fused(n0 + len(tof_rows))[n0:]
    for msg, rows in zip(fused_msgs, tof_rows):
        assert to_array(msg).tobytes() == offline_fuse(rows).tobytes()
    added: dict[str, int] = {}
    for _, key in bad:
        added[f'rejected.{key}'] = added.get(f'rejected.{key}', 0) + 1
    values = wait_counts(graph, before, added)
    want = dict(before)
    for k, n in added.items():
        want[k] = want.get(k, 0) + n
    assert rejected_counts(values) == want  # no internal_error, no fusion_failed
    live = graph.wait_contour(c0, lambda c: scan_part(c).size == len(tof_rows),
                              f'a contour of the {len(tof_rows)} good points')
    for f in live.dtype.names:
        if live[f].dtype.kind == 'f':
            assert np.all(np.isfinite(live[f])), f
    want_contour = offline_contour([offline_fuse(r) for r in tof_rows])
    assert live.size == want_contour.size
    time.sleep(1.5)  # a few more contour periods and a /diagnostics publication
    assert 'rejected.contour_failed' not in rejected_counts(latest_values(graph.diag, NODE))
    graph.fusion.check_alive()
    assert len(graph.fused_clouds()) == n0 + len(tof_rows)  # nothing for the bad ones
    graph.do_reset()


def test_cloud_in_another_frame_rejected_until_reset(graph: FusionGraph,
                                                     raws: list[RawScan]) -> None:
    """The contour is in the frame of its first points: a cloud in another frame is
    rejected (frame_changed, no fused output) while the others go on; after a reset the
    frame is learned again, and the contour is published in it."""
    graph.do_reset()
    tof_rows = offline_tof([copy_raw(m, 11_000 + i) for i, m in enumerate(raws[:9])])
    before = rejected_counts(latest_values(graph.diag, NODE) or {})
    n0, c0 = len(graph.fused_clouds()), len(graph.contour)
    frames = ['base', 'base', 'odom', 'base', '', 'base']
    for rows, frame in zip(tof_rows, frames):
        graph.tof_pub.publish(from_array(rows, frame))
    kept = [r for r, f in zip(tof_rows, frames) if f == 'base']
    fused_msgs = graph.wait_fused(n0 + len(kept))[n0:]
    values = wait_counts(graph, before, {'rejected.frame_changed': 2})
    assert int(values['rejected.frame_changed']) == before.get('rejected.frame_changed', 0) + 2
    assert 'odom' in values['last_rejection'] or "''" in values['last_rejection']
    for msg, rows in zip(fused_msgs, kept):
        assert msg.header.frame_id == 'base'
        assert to_array(msg).tobytes() == offline_fuse(rows).tobytes()

    def contour_in(start: int, frame: str, n: int) -> PointCloud2:
        found: list[PointCloud2] = []

        def ok() -> bool:
            for msg in graph.contour.snapshot()[start:]:
                if scan_part(to_array(msg)).size == n:
                    found.append(msg)
                    return True
            return False

        graph.g.wait_until(ok, TIMEOUT, f'a contour of {n} points', graph.procs)
        assert found[0].header.frame_id == frame
        return found[0]

    contour_in(c0, 'base', len(kept))
    graph.fusion.check_alive()
    assert len(graph.fused_clouds()) == n0 + len(kept)

    graph.do_reset()  # a new object, in another frame
    n1, c1 = len(graph.fused_clouds()), len(graph.contour)
    for rows in tof_rows[6:8]:
        graph.tof_pub.publish(from_array(rows, 'odom'))
    graph.tof_pub.publish(from_array(tof_rows[8], 'base'))
    fused_msgs = graph.wait_fused(n1 + 2)[n1:]
    assert [m.header.frame_id for m in fused_msgs] == ['odom', 'odom']
    wait_counts(graph, before, {'rejected.frame_changed': 3})
    contour_in(c1, 'odom', 2)
    assert len(graph.fused_clouds()) == n1 + 2
    graph.do_reset()


# -- parameters ---------------------------------------------------------------------------------
@pytest.mark.parametrize('name, value', [('contour_rate', 1000.0), ('contour_rate', -1.0),
                                         ('contour.per_gap', -1), ('contour.max_gap', 'far'),
                                         ('qos', 'sensor_data')])
def test_bad_parameter_rejected_node_keeps_running(graph: FusionGraph, raws: list[RawScan],
                                                   name: str, value: Any) -> None:
    """A refused set_parameters leaves the node running and fusing as before."""
    result = graph.g.set_parameter(graph.params, name, value)
    assert not result.successful, f'{name} = {value!r} was accepted'
    assert result.reason
    (rows,) = offline_tof([copy_raw(raws[3], 7_000)])
    n0 = len(graph.fused_clouds())
    graph.tof_pub.publish(from_array(rows, 'base'))
    (msg,) = graph.wait_fused(n0 + 1)[n0:]
    assert to_array(msg).tobytes() == offline_fuse(rows).tobytes()
    graph.fusion.check_alive()


def test_contour_parameter_change_takes_effect(graph: FusionGraph,
                                               raws: list[RawScan]) -> None:
    """contour.per_gap = 0 and no interpolation across: the next contour has no
    interpolated points; restoring the defaults brings them back."""
    graph.do_reset()
    rows = offline_tof([copy_raw(m, 8_000 + i) for i, m in enumerate(raws[:8])])
    c0 = len(graph.contour)
    try:
        for name, value in (('contour.per_gap', 0), ('contour.per_gap_across', 0)):
            assert graph.g.set_parameter(graph.params, name, value).successful
        for r in rows:
            graph.tof_pub.publish(from_array(r, 'base'))
        live = graph.wait_contour(c0, lambda c: scan_part(c).size == len(rows),
                                  'a contour of the 8 points')
        assert live.size == len(rows)  # no interpolated point
    finally:
        for name in ('contour.per_gap', 'contour.per_gap_across'):
            assert graph.g.set_parameter(graph.params, name, FUSION_TABLE[name].default).successful
    c1 = len(graph.contour)
    live = graph.wait_contour(c1, lambda c: c.size > len(rows),
                              'the contour recomputed with interpolation')
    assert scan_part(live).size == len(rows)
    graph.do_reset()


# -- the contour's background process ---------------------------------------------------------
def _state(pid: int) -> str:
    try:
        return Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return 'gone'


@pytest.mark.skipif(not hasattr(os, 'SCHED_IDLE'), reason='Linux scheduling only')
def test_contour_runs_in_an_idle_child_that_is_replaced_when_killed(
        graph: FusionGraph, raws: list[RawScan]) -> None:
    """contour_process (default): the GP runs in a child process at SCHED_IDLE; killed
    (SIGKILL), it is replaced and the next contour still equals the offline one. (A child of
    a real-time parent starts at normal priority: test_background.py.)"""
    graph.do_reset()
    rows = offline_tof([copy_raw(m, 9_000 + i) for i, m in enumerate(raws[:12])])
    c0 = len(graph.contour)
    for r in rows[:6]:
        graph.tof_pub.publish(from_array(r, 'base'))
    graph.wait_contour(c0, lambda c: scan_part(c).size == 6, 'a contour of 6 points')
    children = spawned_children(graph.fusion.pid)
    assert len(children) == 1, children
    child = children[0]
    assert os.sched_getscheduler(child) == os.SCHED_IDLE
    # the node itself at its default cpu_priority (normal)
    assert thread_policies(graph.fusion.pid) == {os.SCHED_OTHER}
    os.kill(child, signal.SIGKILL)
    c1 = len(graph.contour)
    for r in rows[6:]:
        graph.tof_pub.publish(from_array(r, 'base'))
    live = graph.wait_contour(c1, lambda c: scan_part(c).size == 12,
                              'a contour of 12 points after the child was killed')
    want = offline_contour([offline_fuse(r) for r in rows])
    assert live.size == want.size
    np.testing.assert_allclose(live['x'].astype(float), want['x'].astype(float), atol=1e-9)
    again = spawned_children(graph.fusion.pid)
    assert len(again) == 1 and again[0] != child
    assert os.sched_getscheduler(again[0]) == os.SCHED_IDLE
    graph.do_reset()


# -- start-up and shutdown --------------------------------------------------------------------
@pytest.mark.parametrize('override, name', [('contour_rate:=1000.0', 'contour_rate'),
                                            ('contour.per_gap:=-1', 'contour.per_gap')])
def test_bad_start_parameter_exits_2_with_one_line(override: str, name: str) -> None:
    """A bad parameter at start-up: exit code 2 and one line naming it, no traceback."""
    assert_refuses_parameter('dmdsm_fusion', 'fusion_node', override, name, TIMEOUT)


def test_sigterm_ends_node_cleanly(graph: FusionGraph) -> None:
    """SIGTERM (what a process manager sends) ends the node with exit code 0 (its
    destroy_node ran), not 143. Runs last: it ends the module's node."""
    children = child_pids(graph.fusion.pid)
    assert children  # the contour child (and multiprocessing's resource tracker)
    assert_sigterm_exits_0(graph.fusion, TIMEOUT)
    # the contour's child processes end with the node (none left running)
    graph.g.wait_until(lambda: not any(Path(f'/proc/{c}').exists()
                                       and 'Z' not in _state(c) for c in children),
                       TIMEOUT, 'the contour child processes to end', [])

