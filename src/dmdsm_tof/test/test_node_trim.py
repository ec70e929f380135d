"""tof_node's heap trim after a backlog, in-process: the worker's queue is filled directly
(``_on_raws``, what the intake thread calls), so the backlog does not depend on how DDS
redelivers to a stopped reader."""

from __future__ import annotations

import time
from pathlib import Path

import rclpy

from dmdsm_driver.bag import RAW_TOPIC, BagReader
from dmdsm_tof.tof_node import TRIM_AFTER_PULSES, ToFNode

BAGS = Path(__file__).resolve().parents[3] / 'bags'


def _wait(pred, timeout: float = 30.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def test_heap_trimmed_once_after_a_backlog_drains() -> None:
    with BagReader(BAGS / 'aluminum_slot') as reader:
        raws = [bytes(rec.data) for rec in reader.records([RAW_TOPIC])]
    assert raws
    burst = [raws[i % len(raws)] for i in range(3 * TRIM_AFTER_PULSES)]
    with rclpy.init():
        node = ToFNode()
        try:
            assert node.diag.get('memory_trims') == 0
            node._on_raws(burst)  # what one intake round hands over: a backlog
            assert _wait(lambda: node.diag.get('published') == len(burst))
            assert _wait(lambda: node.diag.get('memory_trims') == 1)
            for data in raws[:5]:  # one at a time, the worker keeping up: no trim
                node._on_raws([data])
                time.sleep(0.05)
            assert _wait(lambda: node.diag.get('published') == len(burst) + 5)
            time.sleep(0.2)
            assert node.diag.get('memory_trims') == 1
        finally:
            node.destroy_node()
