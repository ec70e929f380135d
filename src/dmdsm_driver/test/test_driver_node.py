"""driver_node as a process, reading the virtual device (another process) over a REAL pty.

virtual_device -> pty (``--link`` in tmp) -> driver_node -> /dmdsm/raw, /diagnostics -> probe.
The driver is started first: it retries opening the not-yet-existing link with backoff; the
device waits for a reader before streaming. Every process is started by the
:class:`~dmdsm_common.testing.Graph` harness and ended by pid.

Rig (encoder) mode here; pose-topic mode and start-up / run-time parameters are in
``test_driver_node_pose.py``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dmdsm_common.testing import Collector, Graph, NodeProcess, expected_policy, thread_policies

SCENE = 'aluminum_slot'
SEED = 4
DRIVER = '/driver_node'
FRAME_ID = 'turntable_test'


# ----------------------------------------------------------------------------- helpers
def scene_rig() -> Any:
    """The aluminium-slot scene's rig parameters."""
    from dmdsm_driver.scene import load_scene, scene_path

    return load_scene(scene_path(SCENE)).rig


def start_driver(g: Graph, link: Path, **params: Any) -> NodeProcess:
    """driver_node on ``link`` with the scene's rig and a short reconnect backoff."""
    from dmdsm_driver.driver_node import rig_parameters

    p = {'port': str(link), 'frame_id': FRAME_ID, 'reconnect_max_s': 0.05,
         'timeout_s': 0.02, **rig_parameters(scene_rig())}
    p.update(params)
    return g.start('dmdsm_driver', 'driver_node', params=p)


def start_device(g: Graph, tmp: Path, link: Path, *args: str) -> NodeProcess:
    """virtual_device serving the scene on ``link`` with report and truth files in ``tmp``."""
    return g.start('dmdsm_driver', 'virtual_device',
                   args=['--scene', SCENE, '--seed', str(SEED), '--link', str(link),
                         '--report', str(tmp / 'report.json'),
                         '--truth-out', str(tmp / 'truth.jsonl'), *args])



def read_run(tmp: Path) -> tuple[dict, list[dict]]:
    """The device's JSON report and its truth lines."""
    rep = json.loads((tmp / 'report.json').read_text())
    truth = [json.loads(s) for s in (tmp / 'truth.jsonl').read_text().splitlines()]
    return rep, truth


def driver_values(diag: Collector) -> dict[str, str] | None:
    """Key/values of the driver's status in the newest /diagnostics message holding it."""
    from dmdsm_common.diagnostics import status_values

    for msg in reversed(diag.snapshot()):
        vals = status_values(msg, DRIVER)
        if vals is not None:
            return vals
    return None


def wait_diag(g: Graph, diag: Collector, want: dict[str, int], procs: list[NodeProcess],
              timeout: float = 8.0) -> dict[str, str]:
    """Wait until the driver's diagnostics show the counters ``want``; returns the values."""
    def ok() -> bool:
        vals = driver_values(diag)
        return vals is not None and all(vals.get(k) == str(v) for k, v in want.items())

    try:
        g.wait_until(ok, timeout, f'driver diagnostics {want}', processes=procs)
    except Exception as exc:  # noqa: BLE001 - show the difference, not only the timeout
        vals = driver_values(diag) or {}
        got = {k: vals.get(k) for k in want}
        raise AssertionError(f'diagnostics differ: want {want}, got {got}') from exc
    return driver_values(diag)


def setup_graph(g: Graph, tmp: Path, **params: Any) -> tuple[NodeProcess, Collector,
                                                               Collector, Path]:
    """Driver started, /dmdsm/raw and /diagnostics collected and matched."""
    from diagnostic_msgs.msg import DiagnosticArray

    from dmdsm_msgs.msg import RawScan

    link = tmp / 'dmdsm0'
    raw = g.collect('/dmdsm/raw', RawScan)
    diag = g.collect('/diagnostics', DiagnosticArray)
    driver = start_driver(g, link, **params)
    g.wait_for_publishers(raw, 1, timeout=30, processes=[driver])
    g.wait_until(lambda: driver_values(diag) is not None, 30, 'driver diagnostics',
                 processes=[driver])
    return driver, raw, diag, link


def stop_cleanly(proc: NodeProcess) -> None:
    """SIGINT ends the driver with exit code 0 and no traceback."""
    rc = proc.stop()
    out = proc.output(20000)
    assert rc == 0, out
    assert 'Traceback' not in out, out


# ----------------------------------------------------------------------------- tests
@pytest.mark.parametrize('period', [None, 0.0, 0.1], ids=['default_5ms', 'at_once', '100ms'])
def test_1000_pulses_at_200hz_equal_the_simulator(tmp_path, period):
    """Every pulse, in order, equal to the simulator's, whether the driver publishes each at
    once or gathers what it read within ``publish_period_s`` (default 5 ms; 100 ms holds ~20)."""
    from dmdsm_common.diagnostics import status_values
    from dmdsm_driver.protocol import quantize
    from dmdsm_driver.scene import load_scene, scene_path
    from dmdsm_driver.simulator import Simulator

    n_pulses = 1000
    with Graph() as g:
        params = {} if period is None else {'publish_period_s': period}
        driver, raw, diag, link = setup_graph(g, tmp_path, **params)
        vals = driver_values(diag)
        assert vals['serial.connected'] == 'False'  # no device yet: retrying with backoff
        g.wait_until(lambda: int(driver_values(diag)['serial.open_failures']) >= 2, 10,
                     'open retries', processes=[driver])
        dev = start_device(g, tmp_path, link, '--count', str(n_pulses), '--rate', '200')
        g.wait_for_count(raw, 1, timeout=30, processes=[driver])
        # default cpu_priority: the driver normal, the device (a DAQ's stand-in) realtime
        # where this user may
        assert thread_policies(driver.pid) == {os.SCHED_OTHER}
        assert vals['cpu_priority'] == 'normal'
        assert thread_policies(dev.pid) == {expected_policy('realtime')}
        # computed while the device streams
        batch = Simulator(load_scene(scene_path(SCENE)), SEED).run()
        got = g.wait_for_count(raw, n_pulses, timeout=30, processes=[driver])
        assert dev.wait_exit(10) == 0
        vals = wait_diag(g, diag, {'serial.frames': n_pulses, 'published': n_pulses,
                                   'serial.gaps': 0, 'serial.lost': 0, 'serial.crc_errors': 0,
                                   'serial.garbage_bytes': 0, 'serial.reconnects': 0},
                         [driver])
        g.wait_until(lambda: driver_values(diag)['serial.connected'] == 'False', 5,
                     'the driver to see the port vanish', processes=[driver])  # device exited
        assert any((status_values(m, DRIVER) or {}).get('serial.connected') == 'True'
                   for m in diag.snapshot())  # ...and it was open while streaming
        time.sleep(0.3)  # nothing more may come
        assert len(raw) == n_pulses
        stop_cleanly(driver)
    rep, truth = read_run(tmp_path)
    assert rep['frames_sent'] == n_pulses and rep['drained']
    assert [m.seq for m in got] == list(range(n_pulses))  # in order, no gaps, no duplicates
    scale = rep['adc_scale']
    samples, clipped = quantize(batch.voltage, scale)
    assert clipped == 0
    volts = samples.astype(np.float32) * np.float32(scale)
    n = len(batch)
    for k, m in enumerate(got):
        i = k % n
        assert m.header.frame_id == FRAME_ID
        t = truth[k]
        assert t['seq'] == m.seq and t['index'] == i
        assert m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec == t['stamp_ns']
        assert m.scan_id == int(batch.scan_id[i])
        assert m.sample_rate == batch.sample_rate
        np.testing.assert_array_equal(np.frombuffer(m.voltage, np.float32), volts[i])
        pos = [m.position.x, m.position.y, m.position.z]
        direction = [m.direction.x, m.direction.y, m.direction.z]
        np.testing.assert_array_equal(pos, batch.position[i])
        np.testing.assert_array_equal(direction, batch.direction[i])
        np.testing.assert_array_equal(np.asarray(m.position_covariance),
                                      batch.position_cov[i].reshape(9))
        np.testing.assert_array_equal(np.asarray(m.direction_covariance),
                                      batch.direction_cov[i].reshape(9))
    stamps = np.array([t['stamp_ns'] for t in truth])
    np.testing.assert_allclose(np.diff(stamps), 5e6, atol=1)  # the 200 Hz trigger schedule


FAULTS = 'garbage:every=50,crc:every=97,truncate:every=131,length:every=173'


def test_injected_faults_equal_the_diagnostics_counters(tmp_path):
    n_frames = 600
    with Graph() as g:
        driver, raw, diag, link = setup_graph(g, tmp_path)
        dev = start_device(g, tmp_path, link, '--count', str(n_frames), '--rate', '300',
                           '--faults', FAULTS)
        assert dev.wait_exit(25) == 0
        rep, truth = read_run(tmp_path)
        exp, inj = rep['expected'], rep['injected']
        want = {'serial.' + k: v for k, v in exp.items()}
        want['published'] = exp['frames']
        vals = wait_diag(g, diag, want, [driver])
        got = g.wait_for_count(raw, exp['frames'], timeout=10, processes=[driver])
    # frames k = 0..599: garbage before 50, ..., 550; crc on 97, ..., 582; ...
    assert inj == {'garbage': 11, 'crc': 6, 'truncate': 4, 'length': 3, 'pause': 0,
                   'reopen': 0, 'garbage_bytes': 11 * 32}
    assert exp['crc_errors'] == 6 and exp['truncated'] == 4 and exp['bad_length'] == 3
    assert vals['serial.bad_header'] == '0' and vals['serial.reconnects'] == '0'
    assert len(truth) == n_frames
    good = [t['seq'] for t in truth if t['fault'] is None]
    assert len(good) == n_frames - 6 - 4 - 3 == exp['frames']
    assert [m.seq for m in got] == good  # every good frame, in order, nothing else
    by_seq = {t['seq']: t['stamp_ns'] for t in truth}
    assert all(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec == by_seq[m.seq]
               for m in got)


def test_port_closed_and_reopened_driver_reconnects(tmp_path):
    n_frames = 300
    with Graph() as g:
        driver, raw, diag, link = setup_graph(g, tmp_path)
        dev = start_device(g, tmp_path, link, '--count', str(n_frames), '--rate', '300',
                           '--faults', 'reopen:at=100:ms=150,reopen:at=200:ms=500')
        assert dev.wait_exit(25) == 0
        got = g.wait_for_count(raw, n_frames, timeout=10, processes=[driver])
        vals = wait_diag(g, diag, {'serial.frames': n_frames, 'serial.reconnects': 2,
                                   'serial.gaps': 0, 'serial.truncated': 0,
                                   'serial.garbage_bytes': 0, 'published': n_frames},
                         [driver])
        assert int(vals['serial.disconnects']) >= 2
        stop_cleanly(driver)
    rep, _ = read_run(tmp_path)
    assert rep['injected']['reopen'] == 2
    assert [m.seq for m in got] == list(range(n_frames))  # all frames, across both reopens


def test_frames_without_valid_encoders_are_rejected_in_encoders_mode(tmp_path):
    """pose_source: encoders turns the latched encoder readings into the pose; a frame whose
    FLAG_ENCODERS_VALID bit is clear carries none (docs/protocol.md): rejected with its
    reason and counted, the frames around it published. Written by the test onto a real
    pseudo-terminal, the driver reading the other end."""
    from dmdsm_driver.protocol import FLAG_ENCODERS_VALID, FLAG_SIMULATED, Frame, encode_frame

    master, slave = os.openpty()
    try:
        link = tmp_path / 'dmdsm0'
        link.symlink_to(os.ttyname(slave))
        with Graph() as g:
            driver, raw, diag, _ = setup_graph(g, tmp_path)
            g.wait_until(lambda: (driver_values(diag) or {}).get('serial.connected') == 'True',
                         20, 'the driver to open the pty', processes=[driver])
            invalid = {3, 7}
            for seq in range(10):
                flags = FLAG_SIMULATED | (0 if seq in invalid else FLAG_ENCODERS_VALID)
                f = Frame(seq=seq, stamp_ns=1_000_000 * (seq + 1), sample_rate=40e6,
                          adc_scale=1e-4, samples=np.arange(256, dtype=np.int16),
                          stage_x=0.1, stage_y=0.15, stage_z=0.05, flags=flags)
                os.write(master, encode_frame(f))
            got = g.wait_for_count(raw, 8, timeout=10, processes=[driver])
            vals = wait_diag(g, diag, {'rejected.encoders_invalid': 2, 'published': 8},
                             [driver])
            assert vals['serial.frames'] == '10'
            time.sleep(0.3)  # nothing more may come
            assert [m.seq for m in raw.snapshot()] == [s for s in range(10) if s not in invalid]
            assert len(got) == 8
            assert 'encoder readings are not valid' in driver.output()
            stop_cleanly(driver)
    finally:
        os.close(master)
        os.close(slave)
