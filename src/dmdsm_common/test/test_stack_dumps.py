"""A node process that hangs says where: SIGUSR1 dumps its threads' stacks, and so does a
shutdown that outlasts the watchdog (real ``run_node`` processes)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

_PROBE = textwrap.dedent('''
    import sys
    import threading
    import time
    import rclpy
    from rclpy.node import Node
    import dmdsm_common.node as dn

    dn.SHUTDOWN_WATCHDOG_S = float(sys.argv[1])
    TEARDOWN_S = float(sys.argv[2])

    def parked_worker():
        while True:
            time.sleep(0.05)

    class Probe(Node):
        def __init__(self):
            super().__init__('stack_dump_probe')
            threading.Thread(target=parked_worker, daemon=True).start()
            self.create_timer(0.1, lambda: print('SPINNING', flush=True))

        def destroy_node(self):
            def slow_teardown():
                time.sleep(TEARDOWN_S)
            slow_teardown()
            super().destroy_node()

    code = dn.run_node(Probe, 'stack_dump_probe')
    print('RETURNED', flush=True)
    if sys.argv[4] == 'disarm':
        dn.disarm_shutdown_watchdog()
    def after_run_node():
        time.sleep(float(sys.argv[3]))  # the caller goes on in-process
    after_run_node()
    raise SystemExit(code)
''')


def _start(tmp: Path, watchdog_s: float, teardown_s: float, after_s: float = 0.0,
           disarm: bool = False) -> tuple[subprocess.Popen, Path]:
    log = tmp / 'probe.log'
    with log.open('wb') as out:
        argv = [sys.executable, '-c', _PROBE, str(watchdog_s), str(teardown_s), str(after_s),
                'disarm' if disarm else 'keep']
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    return proc, log


def _wait_for(log: Path, text: str, proc: subprocess.Popen, timeout: float = 30.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = log.read_text(errors='replace')
        if text in got:
            return got
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f'{text!r} not in the probe log (exit {proc.poll()}):\n{log.read_text()}')


def test_sigusr1_dumps_every_thread_and_the_node_keeps_spinning(tmp_path) -> None:
    proc, log = _start(tmp_path, watchdog_s=30.0, teardown_s=0.0)
    try:
        _wait_for(log, 'SPINNING', proc)
        os.kill(proc.pid, signal.SIGUSR1)
        text = _wait_for(log, 'parked_worker', proc)
        assert 'Current thread' in text or 'Thread 0x' in text
        spins = text.count('SPINNING')
        deadline = time.monotonic() + 10
        while log.read_text().count('SPINNING') <= spins + 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None and log.read_text().count('SPINNING') > spins + 2
        os.killpg(proc.pid, signal.SIGTERM)
        assert proc.wait(timeout=30) == 0, log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()


def test_a_shutdown_that_outlasts_the_watchdog_dumps_where_it_hangs(tmp_path) -> None:
    proc, log = _start(tmp_path, watchdog_s=0.5, teardown_s=2.0)
    _wait_for(log, 'SPINNING', proc)
    os.killpg(proc.pid, signal.SIGTERM)
    assert proc.wait(timeout=30) == 0
    text = log.read_text()
    assert 'slow_teardown' in text and text.count('Timeout') >= 2, text  # repeated
    assert text.index('slow_teardown') < text.index('RETURNED')


def test_a_process_still_running_after_its_nodes_are_destroyed_is_ended(tmp_path) -> None:
    """Once the nodes are destroyed the watchdog ends a process that has not exited within
    its time (stacks, exit code 1), e.g. one blocked in DDS teardown; a caller that goes on
    in-process and disarms it is left alone."""
    for disarm in (False, True):
        proc, log = _start(tmp_path, watchdog_s=0.5, teardown_s=0.0, after_s=3.0,
                           disarm=disarm)
        _wait_for(log, 'SPINNING', proc)
        os.killpg(proc.pid, signal.SIGTERM)
        code = proc.wait(timeout=30)
        text = log.read_text()
        after = text[text.index('RETURNED'):]
        if disarm:
            assert code == 0 and 'Timeout' not in text, text
        else:
            assert code == 1 and 'Timeout' in after and 'after_run_node' in after, text
