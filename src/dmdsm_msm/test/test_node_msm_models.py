"""msm_node with models it cannot use, as real processes (DDS, Graph harness).

Three msm_node processes run side by side (renamed, their reset services remapped):

* ``msm_nomodel``: ``model`` and ``expected_classes`` empty -> no model;
* ``msm_mismatch``: the water bottle's model (shipped, or a tiny one fitted here if none is
  shipped yet) with ``expected_classes`` it does not have -> refused;
* ``msm_shipped``: ``model`` empty, ``expected_classes`` = that model's classes -> the shipped
  model with those classes if the installed share has one (as ``dmdsm process`` picks it),
  else refused with a clear error.

A refused node stays up, reports ERROR on /diagnostics and rejects every RawScan as
``no_model``.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from dmdsm_common.diagnostics import ERROR, OK, status_values
from dmdsm_common.qos import throttled
from dmdsm_common.testing import Graph
from dmdsm_driver.bag import RAW_TOPIC, BagReader
from dmdsm_msgs.msg import RawScan
from dmdsm_msm.stage import class_names_of, model_for_classes

ROOT = Path(__file__).resolve().parents[3]
BAG = 'water_bottle'
SHIPPED = Path(__file__).resolve().parents[1] / 'config' / f'{BAG}.model.npz'
TIMEOUT = 40.0
BAD = ('msm_nomodel', 'msm_mismatch', 'msm_shipped')


def read_raws(name: str) -> list[RawScan]:
    """The RawScans of fixture bag ``name`` as rclpy messages, in bag order."""
    with BagReader(ROOT / 'bags' / name) as reader:
        return [deserialize_message(rec.data, RawScan) for rec in reader.records([RAW_TOPIC])]


def copy_raw(msg: RawScan, seq: int) -> RawScan:
    """A deep copy of ``msg`` with a new seq."""
    out = deserialize_message(serialize_message(msg), RawScan)
    out.seq = seq
    return out



def latest_status(diag: Any, name: str) -> tuple[int, str, dict[str, str]] | None:
    """(level, message, key/values) of the newest /diagnostics status called ``name``."""
    for msg in reversed(diag.snapshot()):
        for st in msg.status:
            if st.name == name:
                level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
                return level, st.message, status_values(msg, name) or {}
    return None


def level_of(const: Any) -> int:
    """A DiagnosticStatus level constant as an int (rclpy gives bytes)."""
    return const[0] if isinstance(const, bytes) else int(const)


def tiny_model(path: Path) -> Path:
    """A small BOSS model with the water bottle's classes, fitted on simulated training
    pulses (training scenes, never the fixture's), saved to ``path``."""
    from dmdsm_msm.model_io import save_model
    from dmdsm_msm.train import fit_classifier, simulate_training_set, training_scenes

    ts = simulate_training_set(training_scenes(BAG)[:2], repeats=1)
    clf = fit_classifier(ts.voltage, ts.y, ts.class_names)
    save_model(path, clf, metadata={'note': 'tiny test model'})
    return path


class ModelsGraph:
    """The probe endpoints around the three msm_node processes."""

    def __init__(self, g: Graph, model_path: Path) -> None:
        from dmdsm_msm.model_io import load_model

        self.g = g
        self.classes = class_names_of(load_model(model_path))
        self.wrong = ['wrong', *self.classes]
        remap = {name: ['-r', f'__node:={name}', '-r', f'/dmdsm/msm/reset:=/{name}/reset']
                 for name in BAD}
        self.bad = {
            'msm_nomodel': g.start('dmdsm_msm', 'msm_node', name='msm_nomodel',
                                   ros_args=remap['msm_nomodel']),
            'msm_mismatch': g.start('dmdsm_msm', 'msm_node', name='msm_mismatch',
                                    params={'model': str(model_path),
                                            'expected_classes': ','.join(self.wrong)},
                                    ros_args=remap['msm_mismatch']),
            'msm_shipped': g.start('dmdsm_msm', 'msm_node', name='msm_shipped',
                                   params={'expected_classes': ','.join(self.classes)},
                                   ros_args=remap['msm_shipped']),
        }
        self.procs = list(self.bad.values())
        self.raw_pub = g.publisher('/dmdsm/raw', RawScan)
        self.diag = g.collect('/diagnostics', DiagnosticArray)
        self.map = g.collect('/dmdsm/msm/map', PointCloud2, qos=throttled())
        self.raw_sent = 0
        g.wait_for_subscribers(self.raw_pub, len(BAD), timeout=60.0, processes=self.procs)

    def send_raw(self, msgs: list[RawScan]) -> None:
        for m in msgs:
            self.raw_pub.publish(m)
        self.raw_sent += len(msgs)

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
    return read_raws(BAG)[:4]


@pytest.fixture(scope='module')
def graph(model_path: Path, raws: list[RawScan]) -> Iterator[ModelsGraph]:
    with Graph() as g:
        mg = ModelsGraph(g, model_path)
        mg.send_raw([copy_raw(m, 100 + i) for i, m in enumerate(raws)])
        yield mg


def test_no_model_stays_up_reports_error_rejects(graph: ModelsGraph, raws: list[RawScan]) -> None:
    """model = '' and no expected_classes: alive, ERROR on /diagnostics, every RawScan
    rejected as no_model, no map."""
    graph.send_raw([copy_raw(raws[2], 80_000)])
    level, message, values = graph.wait_status(
        '/msm_nomodel', lambda lvl, m, v: int(v.get('rejected.no_model', 0)) >= graph.raw_sent,
        f'{graph.raw_sent} no_model rejections on msm_nomodel')
    assert level == level_of(ERROR)
    assert 'no model' in message
    assert int(values['rejected.no_model']) == graph.raw_sent == int(values['received.raw'])
    assert 'maps' not in values
    graph.bad['msm_nomodel'].check_alive()
    assert 'model refused' in graph.bad['msm_nomodel'].output()


def test_mismatched_expected_classes_refused(graph: ModelsGraph) -> None:
    """expected_classes the model does not have: refused with both class lists in the log,
    ERROR on /diagnostics, pulses rejected as no_model."""
    level, message, values = graph.wait_status(
        '/msm_mismatch',
        lambda lvl, m, v: int(v.get('rejected.no_model', 0)) >= graph.raw_sent,
        'no_model rejections on msm_mismatch')
    assert level == level_of(ERROR)
    log = graph.bad['msm_mismatch'].output()
    assert 'model refused' in log and 'expected' in log
    assert str(graph.wrong) in log and str(graph.classes) in log
    assert str(graph.wrong) in message
    graph.bad['msm_mismatch'].check_alive()


def test_empty_model_takes_shipped_model_of_expected_classes(graph: ModelsGraph) -> None:
    """model = '' with expected_classes: the shipped model with those classes (as `dmdsm
    process` picks it) when the installed share has one, else a clear refusal."""
    shipped = model_for_classes(graph.classes)
    proc = graph.bad['msm_shipped']
    if shipped is not None:
        level, _, values = graph.wait_status(
            '/msm_shipped', lambda lvl, m, v: int(v.get('received.raw', 0)) >= graph.raw_sent,
            'msm_shipped receiving')
        assert level == level_of(OK)
        assert 'rejected.no_model' not in values
        assert f'ready: classes {graph.classes}' in proc.output()
    else:
        level, message, _ = graph.wait_status('/msm_shipped', lambda lvl, m, v: True,
                                              'a status of msm_shipped')
        assert level == level_of(ERROR)
        assert 'no shipped model' in message and str(graph.classes) in message
    proc.check_alive()


def test_refused_nodes_publish_no_map_and_serve_reset(graph: ModelsGraph) -> None:
    """A node without a model publishes no map, and its reset service still answers."""
    for name in ('msm_nomodel', 'msm_mismatch'):
        client = graph.g.node.create_client(Trigger, f'/{name}/reset')
        res = graph.g.call(client, Trigger.Request())
        assert res.success, res.message
    assert len(graph.map) == 0  # none of them got a fused point: no map from any
    for proc in graph.procs:
        proc.check_alive()


def test_refused_nodes_end_cleanly_on_sigterm(graph: ModelsGraph) -> None:
    """A node without a model still shuts down cleanly: SIGTERM -> exit code 0 (all three
    signalled at once, which also keeps the module's teardown short)."""
    for proc in graph.procs:
        proc.check_alive()
        proc.popen.send_signal(signal.SIGTERM)
    for proc in graph.procs:
        assert proc.wait_exit(TIMEOUT) == 0, proc.output()

