"""`dmdsm run`'s warm-up (graph._warm_up) against stand-in stages, without a ROS graph.

The stand-in reproduces the race a CI run hung on: copies of the warm-up pulse take longer
to come out than the warm-up's publish period, so a copy is still in flight when the first
one has come out of the map; if the reset is served then, that copy enters the new object's
contour (21 scan points in the contour for a 20-pulse bag, and the run never ended).
"""

import threading
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time

from dmdsm_bringup import graph
from dmdsm_common.pointcloud import from_array, make_dtype
from dmdsm_common.testing import Collector, HarnessError
from dmdsm_msgs.msg import RawScan

ROWS = make_dtype([('x', np.float32), ('seq', np.uint32)])
DELAY_S = 0.6  # publication of a copy -> its fused cloud (longer than the 0.5 s resend period)


def _cloud(n: int, nanosec: int):
    rows = np.zeros(n, ROWS)
    rows['seq'] = graph.WARM_SEQ
    return from_array(rows, 'base', Time(sec=0, nanosec=nanosec))


class Stages:
    """tof + fusion + msm as the probe sees them. The first copy of the warm-up pulse is lost
    (sent before a reader matched); every later one reaches fusion DELAY_S after it was
    published (its fused cloud with the pulse's stamp, then the contour with every copy
    since the last reset) and the map 0.1 s later. A reset empties the contour and map and
    publishes both empty."""

    def __init__(self) -> None:
        self.fused, self.contour, self.maps = (Collector(t) for t in ('fused', 'contour', 'map'))
        self.in_contour: list[int] = []
        self.lock = threading.Lock()
        self.timers: list[threading.Timer] = []
        self.sent: list[int] = []

    def publish(self, msg: RawScan) -> None:
        i = len(self.sent)  # the copy's index: the stages carry the pulse's stamp along
        self.sent.append(msg.header.stamp.nanosec)
        if i >= 1:
            self._later(DELAY_S, self._through_fusion, msg.header.stamp.nanosec)

    def _later(self, delay: float, fn, *args) -> None:
        t = threading.Timer(delay, fn, args)
        self.timers.append(t)
        t.start()

    def _through_fusion(self, stamp_ns: int) -> None:
        with self.lock:
            self.in_contour.append(stamp_ns)
            n = len(self.in_contour)
        self.fused.add(_cloud(1, stamp_ns))
        self.contour.add(_cloud(n, stamp_ns))
        self._later(0.1, lambda: self.maps.add(_cloud(n, stamp_ns)))

    def reset(self) -> None:
        with self.lock:
            self.in_contour.clear()
        self.contour.add(_cloud(0, 0))
        self.maps.add(_cloud(0, 0))

    def close(self) -> None:
        for t in self.timers:
            t.cancel()


class FakeGraph:
    """The part of dmdsm_common.testing.Graph that _warm_up uses."""

    def __init__(self, stages: Stages) -> None:
        self.stages = stages
        self.node = self
        self.resets = 0

    def publisher(self, topic, msg_type):
        return self.stages

    def create_client(self, srv_type, name):
        return self

    def wait_for_service(self, timeout_sec: float) -> bool:
        return True

    def call(self, client, request):
        self.resets += 1
        self.stages.reset()

    def wait_until(self, predicate, timeout: float, what: str, processes=None) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise HarnessError(f'timed out waiting for {what}')
            time.sleep(0.01)


@pytest.fixture
def stages(monkeypatch):
    msg = RawScan()
    monkeypatch.setattr(graph, '_first_raw', lambda opts, scene: msg)
    s = Stages()
    yield s
    s.close()


def test_no_warm_up_copy_enters_the_contour_after_the_reset(stages):
    g = FakeGraph(stages)
    collectors = [stages.fused, stages.contour, stages.maps]
    graph._warm_up(g, None, None, collectors, stages.maps, [], timeout=30.0)
    assert g.resets >= 2  # fusion's and msm's reset services were called
    # a copy was resent while the first delivered one was in flight (the race) ...
    assert len(stages.sent) >= 3
    time.sleep(DELAY_S + 0.5)  # ... and any copy still in flight has landed by now
    assert stages.in_contour == [], 'a warm-up copy entered the new object\'s contour'
    assert all(len(c) == 0 or all(m.width == 0 for m in c.snapshot()) for c in collectors)
