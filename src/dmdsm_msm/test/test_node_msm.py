"""msm_node as a real process (DDS, Graph harness): map, classes, reset, parameters.

The node runs with the model of the ``water_bottle`` fixture: the shipped
``config/water_bottle.model.npz``, or, if it does not exist yet, a tiny model fitted here with
:func:`dmdsm_msm.train.fit_classifier` on simulated training pulses. The probe publishes the
bag's RawScans, the fused points and the contour that the offline stages (ToFStage,
fuse_rows, ContourModel) give, and the map must equal :meth:`MSMStage.build_map` on the same
inputs. Refused models are tested in ``test_node_msm_models.py``.
"""

from __future__ import annotations

import array
import math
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
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from dmdsm_common.diagnostics import status_values
from dmdsm_common.messages import raw_to_arrays
from dmdsm_common.params import resolve_table
from dmdsm_common.pointcloud import from_array, to_array
from dmdsm_common.qos import latched, throttled
from dmdsm_common.testing import (
    Graph,
    HarnessError,
    ProcessDied,
    assert_intake_realtime,
    assert_refuses_parameter,
    assert_sigterm_exits_0,
    relayout,
    spawned_children,
)
from dmdsm_driver.bag import RAW_TOPIC, BagReader
from dmdsm_fusion.contour import ContourModel
from dmdsm_fusion.params import TABLE as FUSION_TABLE
from dmdsm_fusion.params import contour_config
from dmdsm_fusion.stage import add_fused, contour_rows, fuse_rows
from dmdsm_msgs.msg import ClassSet, RawScan
from dmdsm_msm.params import TABLE as MSM_TABLE
from dmdsm_msm.stage import MSMStage, class_names_of, load_stage
from dmdsm_tof.params import TABLE as TOF_TABLE
from dmdsm_tof.params import estimator_config
from dmdsm_tof.stage import ToFStage

ROOT = Path(__file__).resolve().parents[3]
BAG = 'water_bottle'
SHIPPED = Path(__file__).resolve().parents[1] / 'config' / f'{BAG}.model.npz'
TIMEOUT = 40.0


# -- helpers -------------------------------------------------------------------------------
def offline_fuse(rows: np.ndarray) -> np.ndarray:
    """fuse_rows with the fusion_node's default parameters (as ``dmdsm process`` calls it)."""
    return fuse_rows(rows, resolve_table(FUSION_TABLE)['shared_pose'])


def read_raws(name: str) -> list[RawScan]:
    """The RawScans of fixture bag ``name`` as rclpy messages, in bag order."""
    with BagReader(ROOT / 'bags' / name) as reader:
        return [deserialize_message(rec.data, RawScan) for rec in reader.records([RAW_TOPIC])]


def copy_raw(msg: RawScan, seq: int) -> RawScan:
    """A deep copy of ``msg`` with a new seq."""
    out = deserialize_message(serialize_message(msg), RawScan)
    out.seq = seq
    return out




def rejected_of(values: dict[str, str]) -> dict[str, int]:
    """The ``rejected`` counters among a status's key/values."""
    return {k: int(v) for k, v in values.items()
            if k.startswith('rejected') and not k.endswith('.rate_hz')}


def rejection_counts(diag: Any, name: str) -> dict[str, int]:
    """The ``rejected`` counters of the newest status of ``name`` (empty before one)."""
    st = latest_status(diag, name)
    return rejected_of(st[2]) if st else {}


def latest_status(diag: Any, name: str) -> tuple[int, str, dict[str, str]] | None:
    """(level, message, key/values) of the newest /diagnostics status called ``name``."""
    for msg in reversed(diag.snapshot()):
        for st in msg.status:
            if st.name == name:
                level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
                return level, st.message, status_values(msg, name) or {}
    return None


def tiny_model(path: Path) -> Path:
    """A small BOSS model with the water bottle's classes, fitted on simulated training
    pulses (training scenes, never the fixture's), saved to ``path``."""
    from dmdsm_msm.model_io import save_model
    from dmdsm_msm.train import fit_classifier, simulate_training_set, training_scenes

    ts = simulate_training_set(training_scenes(BAG)[:2], repeats=1)
    clf = fit_classifier(ts.voltage, ts.y, ts.class_names)
    save_model(path, clf, metadata={'note': 'tiny test model'})
    return path


class Offline:
    """What the offline stages give on the bag: per-pulse fused rows, contour, a_i, map."""

    def __init__(self, raws: list[RawScan], model_path: Path) -> None:
        tof = ToFStage(estimator_config(resolve_table(TOF_TABLE)))
        self.fused: list[np.ndarray] = []
        for rows, reason in tof.process_messages(raws):
            assert rows is not None, reason
            self.fused.append(offline_fuse(rows))
        model = ContourModel(contour_config(resolve_table(FUSION_TABLE)))
        for rows in self.fused:
            add_fused(model, rows)
        self.contour = contour_rows(model)
        self.stage: MSMStage = load_stage(resolve_table(MSM_TABLE, {'model': str(model_path)}))
        self.scan = [i for i, f in enumerate(self.fused) if f.size]
        self.raws = raws

    def build(self, idx: list[int], contour: np.ndarray | None) -> np.ndarray:
        """The map rows of the pulses ``idx`` (each classified alone) and a contour."""
        fused = np.concatenate([self.fused[i] for i in idx])
        probs = np.concatenate([self.stage.classify(raw_to_arrays([self.raws[i]]).voltage)
                                for i in idx])
        return self.stage.build_map(fused, probs, contour).rows


class MSMGraph:
    """The probe endpoints around one msm_node process.

    The probe seeing the map publisher does not mean that publisher has matched the probe's
    subscription yet (a RELIABLE VOLATILE sample written before the match is never
    delivered): the node is reset until the empty map that follows a reset arrives.
    """

    def __init__(self, g: Graph, model_path: Path) -> None:
        self.g = g
        self.model_path = model_path
        from dmdsm_msm.model_io import load_model

        self.classes = class_names_of(load_model(model_path))
        self.msm = g.start('dmdsm_msm', 'msm_node', params={'model': str(model_path)})
        self.procs = [self.msm]
        self.raw_pub = g.publisher('/dmdsm/raw', RawScan)
        self.fused_pub = g.publisher('/dmdsm/fusion/points', PointCloud2)
        self.contour_pub = g.publisher('/dmdsm/fusion/contour', PointCloud2, qos=throttled())
        self.map = g.collect('/dmdsm/msm/map', PointCloud2, qos=throttled())
        self.diag = g.collect('/diagnostics', DiagnosticArray)
        self.reset = g.node.create_client(Trigger, '/dmdsm/msm/reset')
        self.params = g.node.create_client(SetParameters, '/msm_node/set_parameters')
        self.raw_sent = 0
        for pub in (self.raw_pub, self.fused_pub, self.contour_pub):
            g.wait_for_subscribers(pub, 1, timeout=60.0, processes=self.procs)
        g.wait_for_publishers(self.map, 1, timeout=60.0, processes=self.procs)
        self.prime()

    def prime(self, timeout: float = 60.0) -> None:
        """Reset (again every few seconds) until an empty map arrives."""
        deadline = time.monotonic() + timeout
        while True:
            start = len(self.map)
            assert self.g.call(self.reset, Trigger.Request()).success
            try:
                self.wait_map(start, lambda r: r.size == 0, 'the empty map after a reset',
                              timeout=5.0)
                return
            except ProcessDied:
                raise
            except HarnessError:
                if time.monotonic() > deadline:
                    raise

    def send_raw(self, msgs: list[RawScan | bytes]) -> None:
        for m in msgs:  # bytes: published raw, unchanged
            self.raw_pub.publish(m)
        self.raw_sent += len(msgs)

    def wait_map(self, start: int, predicate: Any, what: str,
                 timeout: float = TIMEOUT) -> np.ndarray:
        """The first map after index ``start`` whose rows satisfy ``predicate``."""
        found: list[np.ndarray] = []

        def ok() -> bool:
            for msg in self.map.snapshot()[start:]:
                rows = to_array(msg)
                if predicate(rows):
                    found.append(rows)
                    return True
            return False

        self.g.wait_until(ok, timeout, what, self.procs)
        return found[0]

    def wait_status(self, name: str, predicate: Any, what: str) -> tuple[int, str, dict]:
        """The newest status of node ``name`` once it satisfies ``predicate``."""
        found: list[tuple[int, str, dict]] = []

        def ok() -> bool:
            st = latest_status(self.diag, name)
            if st is not None and predicate(*st):
                found.append(st)
                return True
            return False

        self.g.wait_until(ok, TIMEOUT, what, self.procs)
        return found[0]


@pytest.fixture(scope='module')
def model_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if SHIPPED.exists():
        return SHIPPED
    return tiny_model(tmp_path_factory.mktemp('model') / f'{BAG}.model.npz')


@pytest.fixture(scope='module')
def raws() -> list[RawScan]:
    msgs = read_raws(BAG)
    assert len(msgs) == 20
    return msgs


@pytest.fixture(scope='module')
def offline(raws: list[RawScan], model_path: Path) -> Offline:
    return Offline(raws, model_path)


@pytest.fixture(scope='module')
def graph(model_path: Path) -> Iterator[MSMGraph]:
    with Graph() as g:
        yield MSMGraph(g, model_path)


def assert_same_map(live: np.ndarray, want: np.ndarray) -> None:
    """Identical labels, seq, modality; positions within 1e-9 m; probabilities close."""
    assert live.dtype == want.dtype
    assert live.size == want.size
    np.testing.assert_array_equal(live['label'], want['label'])
    for f in ('seq', 'modality', 'scan_id'):
        np.testing.assert_array_equal(live[f], want[f])
    for f in ('x', 'y', 'z'):
        np.testing.assert_allclose(live[f].astype(float), want[f].astype(float), rtol=0,
                                   atol=1e-9)
    for f in [n for n in want.dtype.names if n.startswith('prob_')] + ['confidence']:
        np.testing.assert_allclose(live[f], want[f], rtol=0, atol=1e-6)


# -- the map -------------------------------------------------------------------------------
def test_replay_map_equals_offline(graph: MSMGraph, offline: Offline,
                                   raws: list[RawScan]) -> None:
    """Raw + fused + contour in: the map equals MSMStage.build_map offline. A wrong-length
    and a NaN RawScan and bytes that are no RawScan (published raw) among them are rejected
    alone, counted, and change nothing."""
    garbage = serialize_message(copy_raw(raws[2], 90_002))[:-8]  # truncated
    bad_len = copy_raw(raws[0], 90_000)
    bad_len.voltage = array.array('f', [0.0] * 100)
    bad_nan = copy_raw(raws[1], 90_001)
    bad_nan.voltage[10] = math.nan
    counts0 = rejection_counts(graph.diag, '/msm_node')  # cumulative over the module's node
    m0 = len(graph.map)
    graph.contour_pub.publish(from_array(offline.contour, 'base'))
    stream = [*raws[:5], bad_len, *raws[5:12], bad_nan, garbage, *raws[12:]]
    graph.send_raw(stream)
    for rows, msg in zip(offline.fused, raws):
        graph.fused_pub.publish(from_array(rows, msg.header.frame_id, msg.header.stamp))
    want = offline.build(offline.scan, offline.contour)
    n_scan = len(offline.scan)
    live = graph.wait_map(m0, lambda r: r.size == want.size
                          and int((r['modality'] > 0).sum()) == n_scan,
                          f'a map of {want.size} rows ({n_scan} scan points)')
    assert want.size > n_scan  # interpolated contour points are in it
    assert_same_map(live, want)
    _, _, values = graph.wait_status('/msm_node', lambda lvl, msg, v: int(
        v.get('rejected', 0)) >= counts0.get('rejected', 0) + 3,
        'the three rejections of msm_node')
    grew = {k: n - counts0.get(k, 0) for k, n in rejected_of(values).items()}
    assert {k: n for k, n in grew.items() if n} == {
        'rejected': 3, 'rejected.wrong_length': 1, 'rejected.voltage_contains_nan': 1,
        'rejected.unreadable_rawscan': 1}
    graph.msm.check_alive()


def test_classes_latched_for_late_subscriber(graph: MSMGraph) -> None:
    """/dmdsm/msm/classes is transient local: a subscriber created long after the node
    published it still gets the model's class names."""
    late = graph.g.collect('/dmdsm/msm/classes', ClassSet, qos=latched())
    (msg,) = graph.g.wait_for_count(late, 1, timeout=TIMEOUT, processes=graph.procs)
    assert list(msg.names) == graph.classes
    assert late.subscription.get_publisher_count() == 1


def test_parameter_change_rebuilds_map(graph: MSMGraph, offline: Offline) -> None:
    """lnf.enable / mbs.enable = false at run time: the map is rebuilt with them (equal to
    build_map offline with that configuration); the defaults restore the original map."""
    from dataclasses import replace

    base = offline.stage.config
    want = offline.build(offline.scan, offline.contour)
    m0 = len(graph.map)
    try:
        for name in ('lnf.enable', 'mbs.enable'):
            assert graph.g.set_parameter(graph.params, name, False).successful
        plain = MSMStage(offline.stage.model, replace(base, use_lnf=False, use_mbs=False))
        fused = np.concatenate([offline.fused[i] for i in offline.scan])
        probs = np.concatenate([offline.stage.classify(raw_to_arrays([offline.raws[i]]).voltage)
                                for i in offline.scan])
        want_plain = plain.build_map(fused, probs, offline.contour).rows
        live = graph.wait_map(m0, lambda r: r.size == want_plain.size
                              and np.array_equal(r['label'], want_plain['label'])
                              and np.array_equal(r['bcc'], want_plain['bcc']),
                              'the map rebuilt without LNF and MBS')
        assert_same_map(live, want_plain)
    finally:
        m1 = len(graph.map)
        for name in ('lnf.enable', 'mbs.enable'):
            assert graph.g.set_parameter(graph.params, name, True).successful
    live = graph.wait_map(m1, lambda r: r.size == want.size
                          and np.array_equal(r['label'], want['label'])
                          and np.array_equal(r['bcc'], want['bcc']),
                          'the map rebuilt with the defaults')
    assert_same_map(live, want)


def test_reset_clears_map(graph: MSMGraph, offline: Offline, raws: list[RawScan]) -> None:
    """After /dmdsm/msm/reset the next map is empty; new pulses then give a map of only
    them (no contour: it was cleared too), equal to the offline map of those pulses."""
    m0 = len(graph.map)
    res = graph.g.call(graph.reset, Trigger.Request())
    assert res.success, res.message
    graph.wait_map(m0, lambda r: r.size == 0, 'the empty map after reset')
    idx = offline.scan[:12]
    new = [copy_raw(raws[i], 70_000 + i) for i in idx]
    m1 = len(graph.map)
    graph.send_raw(new)
    for i, msg in zip(idx, new):
        rows = offline.fused[i].copy()
        rows['seq'] = msg.seq
        graph.fused_pub.publish(from_array(rows, msg.header.frame_id, msg.header.stamp))
    live = graph.wait_map(m1, lambda r: r.size == len(idx), 'a map of the 12 new points')
    assert sorted(live['seq'].tolist()) == [m.seq for m in new]
    fused = np.concatenate([offline.fused[i] for i in idx])
    fused['seq'] = [m.seq for m in new]
    probs = np.concatenate([offline.stage.classify(raw_to_arrays([raws[i]]).voltage)
                            for i in idx])
    assert_same_map(live, offline.stage.build_map(fused, probs, None).rows)


def test_bad_clouds_rejected_alone_map_goes_on(graph: MSMGraph, offline: Offline,
                                              raws: list[RawScan]) -> None:
    """Fused clouds and contours that cannot enter the map (NaN position, a NaN float seq,
    a missing covariance field, a PointField count numpy cannot build, another frame, a
    contour without normals, a contour of point_step 0) are each rejected with its reason on
    /diagnostics; the node and its classify thread go on: the map of the good pulses equals
    the offline one. After a reset a map in another frame is accepted."""
    assert graph.g.call(graph.reset, Trigger.Request()).success
    idx = offline.scan[:10]
    new = [copy_raw(raws[i], 50_000 + i) for i in idx]
    fused = np.concatenate([offline.fused[i] for i in idx])
    fused['seq'] = [m.seq for m in new]
    stamp = new[0].header.stamp
    float_nan_seq = relayout(fused[:1], 'seq', np.float64)
    float_nan_seq['seq'] = math.nan
    nan_x = fused[:1].copy()
    nan_x['x'] = math.nan
    no_cov = fused[:1][[n for n in fused.dtype.names if n != 'cov_yy']]
    huge = from_array(fused[:1], 'base', stamp)
    huge.fields[0].count = 2**31 - 1
    no_normals = offline.contour[[n for n in offline.contour.dtype.names if n != 'nx']]
    step0 = from_array(offline.contour, 'base', stamp)
    step0.fields, step0.point_step, step0.row_step = [], 0, 0
    counts0 = rejection_counts(graph.diag, '/msm_node')
    m0 = len(graph.map)
    graph.send_raw(new)
    bad = [from_array(nan_x, 'base', stamp),
           from_array(float_nan_seq, 'base', stamp),
           from_array(no_cov, 'base', stamp), huge,
           from_array(fused[1:2], 'elsewhere', stamp)]
    for k, (rows, msg) in enumerate(zip(fused, new)):
        graph.fused_pub.publish(from_array(rows[None], 'base', msg.header.stamp))
        if k < len(bad):
            graph.fused_pub.publish(bad[k])
    graph.contour_pub.publish(from_array(no_normals, 'base', stamp))
    graph.contour_pub.publish(step0)
    probs = np.concatenate([offline.stage.classify(raw_to_arrays([raws[i]]).voltage)
                            for i in idx])
    live = graph.wait_map(m0, lambda r: r.size == len(idx), f'a map of the {len(idx)} good '
                          'points')
    assert_same_map(live, offline.stage.build_map(fused, probs, None).rows)

    def grew(key: str) -> int:
        return int(values.get(key, 0)) - counts0.get(key, 0)

    want = {'rejected.bad_fused_cloud': 3, 'rejected.bad_cloud': 2,
            'rejected.frame_changed': 1, 'rejected.bad_contour': 1}
    values: dict[str, str] = {}

    def all_counted(lvl: int, msg: str, v: dict) -> bool:
        values.clear()
        values.update(v)
        return all(grew(k) >= n for k, n in want.items())

    graph.wait_status('/msm_node', all_counted, 'the seven rejections of msm_node')
    assert {k: grew(k) for k in want} == want
    said = ('non-finite values in x', "in frame 'elsewhere', the map is in 'base'",
            'lacks fields nx', 'point_step 0')  # the first line of each reason key
    graph.g.wait_until(lambda: all(s in graph.msm.output() for s in said), TIMEOUT,
                       'the reasons in the log', graph.procs)
    graph.msm.check_alive()
    # a reset forgets the frame: a map in another frame is then accepted
    m1 = len(graph.map)
    assert graph.g.call(graph.reset, Trigger.Request()).success
    graph.wait_map(m1, lambda r: r.size == 0, 'the empty map after reset')
    m2 = len(graph.map)
    for rows, msg in zip(fused[:4], new[:4]):
        graph.fused_pub.publish(from_array(rows[None], 'elsewhere', msg.header.stamp))
    moved = [copy_raw(m, m.seq) for m in new[:4]]
    graph.send_raw(moved)
    live = graph.wait_map(m2, lambda r: r.size == 4, 'a map of 4 points in frame elsewhere')
    assert graph.map.snapshot()[-1].header.frame_id == 'elsewhere'


@pytest.mark.skipif(not hasattr(os, 'SCHED_IDLE'), reason='Linux scheduling only')
def test_map_built_in_an_idle_child_that_is_replaced_when_killed(
        graph: MSMGraph, offline: Offline, raws: list[RawScan]) -> None:
    """map_process (default): the map is rebuilt in a child process at SCHED_IDLE while the
    node's own threads keep their policy; killed (SIGKILL), the child is replaced and the
    next map still equals the offline one."""
    m0 = len(graph.map)
    assert graph.g.call(graph.reset, Trigger.Request()).success
    graph.wait_map(m0, lambda r: r.size == 0, 'the empty map after reset')
    idx = offline.scan[:12]
    new = [copy_raw(raws[i], 60_000 + i) for i in idx]
    fused = np.concatenate([offline.fused[i] for i in idx])
    fused['seq'] = [m.seq for m in new]
    probs = np.concatenate([offline.stage.classify(raw_to_arrays([raws[i]]).voltage)
                            for i in idx])

    def send(part: slice) -> None:
        graph.send_raw(new[part])
        for rows, msg in zip(fused[part], new[part]):
            graph.fused_pub.publish(from_array(rows[None], msg.header.frame_id,
                                               msg.header.stamp))

    m1 = len(graph.map)
    send(slice(0, 6))
    graph.wait_map(m1, lambda r: r.size == 6, 'a map of 6 points')
    children = spawned_children(graph.msm.pid)
    assert len(children) == 1, children
    assert os.sched_getscheduler(children[0]) == os.SCHED_IDLE
    # the node at its defaults: cpu_priority normal, the intake thread alone realtime
    assert_intake_realtime(graph.g, graph.msm, os.SCHED_OTHER, TIMEOUT)
    os.kill(children[0], signal.SIGKILL)
    m2 = len(graph.map)
    send(slice(6, 12))
    live = graph.wait_map(m2, lambda r: r.size == 12,
                          'a map of 12 points after the child was killed')
    assert_same_map(live, offline.stage.build_map(fused, probs, None).rows)
    again = spawned_children(graph.msm.pid)
    assert len(again) == 1 and again[0] != children[0]
    assert os.sched_getscheduler(again[0]) == os.SCHED_IDLE


# -- parameters -----------------------------------------------------------------------------
@pytest.mark.parametrize('name, value', [('map_rate', 0.0), ('map_rate', 1000.0),
                                         ('lnf.n', 0), ('mbs.k_c', -1), ('svm.C', 'big'),
                                         ('classify_batch', 0), ('classify_batch', 257),
                                         ('model', 'other'), ('expected_classes', 'a,b')])
def test_bad_parameter_rejected_node_keeps_running(graph: MSMGraph, name: str,
                                                   value: Any) -> None:
    """Out of range, wrong type or read-only: refused, and the node keeps running."""
    result = graph.g.set_parameter(graph.params, name, value)
    assert not result.successful, f'{name} = {value!r} was accepted'
    assert result.reason
    graph.msm.check_alive()
    res = graph.g.call(graph.reset, Trigger.Request())  # still serving
    assert res.success


@pytest.mark.skipif(not hasattr(os, 'SCHED_IDLE'), reason='Linux scheduling only')
def test_cpu_priority_normal_by_default_idle_on_request(graph: MSMGraph,
                                                       model_path: Path) -> None:
    """cpu_priority 'normal' (default) leaves the node's threads alone but for the intake
    thread (intake_priority 'realtime', default: SCHED_RR where this user may, else it
    stays as it was and the node says why); 'idle' puts every thread, those DDS started
    before the parameter was read included, at SCHED_IDLE, and the intake then goes from
    there to SCHED_RR."""
    assert_intake_realtime(graph.g, graph.msm, os.SCHED_OTHER, TIMEOUT)
    idle = graph.g.start('dmdsm_msm', 'msm_node', name='msm_idle',
                         params={'model': str(model_path), 'cpu_priority': 'idle',
                                 'intake_priority': 'realtime'},
                         ros_args=['-r', '__node:=msm_idle'])
    graph.g.wait_until(lambda: 'msm_idle' in graph.g.node.get_node_names(), TIMEOUT,
                       'msm_idle in the graph', [idle])
    assert_intake_realtime(graph.g, idle, os.SCHED_IDLE, TIMEOUT)
    idle.stop(timeout=TIMEOUT)


# -- start-up and shutdown --------------------------------------------------------------------
@pytest.mark.parametrize('override, name', [('map_rate:=0.0', 'map_rate'), ('lnf.n:=0', 'lnf.n'),
                                            ('cpu_priority:=high', 'cpu_priority')])
def test_bad_start_parameter_exits_2_with_one_line(override: str, name: str) -> None:
    """A bad parameter at start-up: exit code 2 and one line naming it, no traceback."""
    assert_refuses_parameter('dmdsm_msm', 'msm_node', override, name, TIMEOUT)


def test_sigterm_ends_node_cleanly(graph: MSMGraph) -> None:
    """SIGTERM (what a process manager sends) ends the node with exit code 0 (its
    destroy_node ran), not 143. Runs last: it ends the module's node."""
    assert_sigterm_exits_0(graph.msm, TIMEOUT)

