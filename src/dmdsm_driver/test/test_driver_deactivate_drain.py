"""driver_node's deactivate publishes every pulse it had read before it returns, and says so
when a held-back writer keeps it from doing that in time.

In-process (a real rclpy node on a real pseudo-terminal, loopback-only, in a domain of its
own): the flusher's publication is held back by an event to stand for a /dmdsm/raw
subscriber that does not acknowledge (the RELIABLE writer then blocks).
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import rclpy
from rclpy.lifecycle import TransitionCallbackReturn

from dmdsm_common.diagnostics import WARN
from dmdsm_common.testing import ISOLATED_DOMAINS, LOCALHOST_ENV
from dmdsm_driver import driver_node as dn
from dmdsm_driver.protocol import Frame

POSE = (np.zeros(3), np.eye(3) * 1e-8, np.array([0.0, 0.0, 1.0]), np.eye(3) * 1e-8)


def _frames(n: int) -> list[Frame]:
    return [Frame(seq=i, stamp_ns=1_000_000 * i, sample_rate=40e6, adc_scale=1e-3,
                  samples=np.zeros(64, np.int16)) for i in range(n)]


def _node(monkeypatch, *params: str):
    for k, v in LOCALHOST_ENV.items():
        monkeypatch.setenv(k, v)
    master, slave = os.openpty()
    rclpy.init(args=['--ros-args', '-p', f'port:={os.ttyname(slave)}', *params],
               domain_id=ISOLATED_DOMAINS[-3])
    node = dn.DriverNode()
    writer = threading.Event()
    publish = node._publish_items

    def held(items):
        writer.wait(30.0)
        publish(items)

    monkeypatch.setattr(node, '_publish_items', held)
    return node, writer, (master, slave)


def _close(node, fds) -> None:
    node.destroy_node()
    rclpy.shutdown()
    for fd in fds:
        os.close(fd)


def test_deactivate_waits_until_every_pulse_read_is_published(monkeypatch):
    node, writer, fds = _node(monkeypatch, '-p', 'publish_period_s:=0.05')
    try:
        assert node._lifecycle == 'active'
        for f in _frames(12):
            node._enqueue(f.stamp_ns, f, POSE)
        with node._out_cv:  # only the deactivation's drain may start this batch's flush
            node._outbox_since = time.monotonic() + 60.0
            node._out_cv.notify_all()
        result = []
        t = threading.Thread(target=lambda: result.append(node.trigger_deactivate()))
        t.start()
        time.sleep(0.5)
        assert t.is_alive()  # the flusher holds the batch: deactivate waits for it
        assert node.diag.get('published') == 0
        writer.set()
        t.join(10.0)
        assert result == [TransitionCallbackReturn.SUCCESS]
        # returned once all were published: the drain started the flush, not the period
        assert node.diag.get('published') == 12 and not node._outbox and not node._in_flight
        assert node._lifecycle == 'inactive' and node.diag.get('lifecycle_errors') == 0
    finally:
        writer.set()
        _close(node, fds)


def test_a_deactivation_that_could_not_drain_stays_on_the_diagnostics(monkeypatch):
    """deactivate succeeds (the port is closed) but what it could not publish in time is a
    WARN on /diagnostics until the next transition, not cleared by its own success."""
    node, writer, fds = _node(monkeypatch)
    try:
        for f in _frames(3):
            node._enqueue(f.stamp_ns, f, POSE)
        monkeypatch.setattr(node, '_stop_reading',
                            lambda timeout=2.0, _f=node._stop_reading: _f(timeout))
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert node._lifecycle == 'inactive'
        assert 'not yet published' in node._transition_error
        node._update_diagnostics()
        assert node.diag._level == WARN and 'not yet published' in node.diag._message
        assert node.diag.get('lifecycle_errors') == 1
        writer.set()
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert node._transition_error == ''
    finally:
        writer.set()
        _close(node, fds)


def test_a_writer_held_past_the_timeout_is_reported_and_the_pulses_still_go_out(monkeypatch):
    node, writer, fds = _node(monkeypatch)
    try:
        for f in _frames(5):
            node._enqueue(f.stamp_ns, f, POSE)
        t0 = time.monotonic()
        assert node._stop_reading(timeout=2.0) is False
        assert 1.9 < time.monotonic() - t0 < 10.0
        assert node.diag.get('lifecycle_errors') == 1
        assert 'not yet published' in node._transition_error
        assert node._drain is False  # the flusher goes back to its period
        writer.set()  # the subscriber acknowledges again: nothing was lost
        deadline = time.monotonic() + 10.0
        while node.diag.get('published') < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert node.diag.get('published') == 5
    finally:
        writer.set()
        _close(node, fds)
