"""Diagnostics.reject: every rejection counted, the log throttled per reason key.

A unit test of the one module: the node is a stand-in that records what is logged (the
publishing side is exercised by every node test that reads /diagnostics).
"""

from __future__ import annotations

from typing import Any

import pytest

from dmdsm_common import diagnostics
from dmdsm_common.diagnostics import Diagnostics


class _Logger:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def warning(self, msg: str, **kwargs: Any) -> None:
        assert not kwargs  # throttling is ours, not rclpy's (one throttle per call site)
        self.lines.append(msg)


class _Node:
    def __init__(self) -> None:
        self.logger = _Logger()

    def get_logger(self) -> _Logger:
        return self.logger

    def create_publisher(self, *args: Any) -> None:
        return None

    def create_timer(self, *args: Any) -> None:
        return None


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    now = [1000.0]
    monkeypatch.setattr(diagnostics.time, 'monotonic', lambda: now[0])
    return now


def test_each_reason_key_is_logged_in_a_burst_of_another(clock: list[float]) -> None:
    node = _Node()
    d = Diagnostics(node)
    for _ in range(50):
        d.reject('bad_cloud', 'point_step 0')
    d.reject('frame_changed', "frame 'a', the map is in 'b'")
    lines = node.logger.lines
    assert lines == ['rejected input (bad_cloud): point_step 0',
                     "rejected input (frame_changed): frame 'a', the map is in 'b'"]
    assert d.get('rejected.bad_cloud') == 50 and d.get('rejected.frame_changed') == 1
    assert d.get('rejected') == 51


def test_a_throttled_key_says_how_many_went_unlogged(clock: list[float]) -> None:
    node = _Node()
    d = Diagnostics(node)
    d.reject('nan', 'first')
    clock[0] += 0.5
    for _ in range(7):
        d.reject('nan', 'within the second')
    assert node.logger.lines == ['rejected input (nan): first']
    clock[0] += diagnostics.LOG_PERIOD_S
    d.reject('nan', 'later')
    assert node.logger.lines[-1] == ('rejected input (nan): later (7 more of these since the '
                                     'last line)')
    clock[0] += diagnostics.LOG_PERIOD_S
    d.reject('nan', 'again')
    assert node.logger.lines[-1] == 'rejected input (nan): again'
    assert d.get('rejected.nan') == 10
