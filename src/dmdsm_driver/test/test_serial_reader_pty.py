"""SerialReader against the virtual device over a REAL pseudo-terminal (separate process).

The device runs as ``python -m dmdsm_driver.virtual_device``; its first stdout line is the pty
path. Every process started here is killed by pid in a ``finally``.
"""

import contextlib
import json
import os
import queue
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from dmdsm_driver.protocol import FLAG_ENCODERS_VALID, FLAG_SIMULATED, quantize
from dmdsm_driver.serial_reader import SerialReader

PKG = Path(__file__).resolve().parents[1]
SCENE = 'aluminum_slot'
SEED = 4


@contextlib.contextmanager
def virtual_device(tmp_path: Path, *args: str):
    """Start the device; yield (process, first stdout line); always kill it by pid."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(PKG)] + [p for p in [env.get('PYTHONPATH')] if p])
    cmd = [sys.executable, '-m', 'dmdsm_driver.virtual_device', '--scene', SCENE,
           '--seed', str(SEED), *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                            text=True, cwd=tmp_path)
    try:
        line = proc.stdout.readline().strip()
        assert line, f'no pty path printed; stderr: {proc.stderr.read()}'
        yield proc, line
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(5)
        proc.stdout.close()
        proc.stderr.close()


def collect(reader: SerialReader, n: int, timeout: float) -> list:
    out = []
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        with contextlib.suppress(queue.Empty):
            out.append(reader.frames.get(timeout=0.1))
    return out


def expected_pulses():
    from dmdsm_driver.scene import load_scene, scene_path
    from dmdsm_driver.simulator import Simulator
    batch = Simulator(load_scene(scene_path(SCENE)), SEED).run()
    samples, _ = quantize(batch.voltage)
    return batch, samples


def test_1000_pulses_at_200hz_equal_the_simulator(tmp_path):
    report = tmp_path / 'report.json'
    with virtual_device(tmp_path, '--rate', '200', '--count', '1000',
                        '--report', str(report)) as (proc, path):
        assert path.startswith('/dev/pts/')
        reader = SerialReader(path, timeout=0.02)
        reader.start()
        try:
            batch, samples = expected_pulses()  # computed while the device streams
            frames = collect(reader, 1000, timeout=15.0)
            assert reader._fd is not None  # a pty is read through its descriptor
            assert proc.wait(10) == 0
        finally:
            assert reader.stop(2.0)
    assert [f.seq for f in frames] == list(range(1000))
    n = len(batch.seq)
    for k, f in enumerate(frames):
        i = k % n
        assert f.n_samples == samples.shape[1]
        np.testing.assert_array_equal(f.samples, samples[i])
        assert f.scan_id == int(batch.scan_id[i])
        np.testing.assert_array_equal(f.encoders, batch.encoders[i])
        assert f.sample_rate == batch.sample_rate
        assert f.flags & (FLAG_ENCODERS_VALID | FLAG_SIMULATED) == 3
    np.testing.assert_allclose(frames[1].voltage(), batch.voltage[1], atol=f.adc_scale / 2)
    # the latched encoders map to the simulator's measured pose through the rig kinematics
    from dmdsm_driver.rig import forward
    from dmdsm_driver.scene import load_scene, scene_path
    p, _, v, _ = forward(np.array([f.encoders for f in frames[:n]]),
                         load_scene(scene_path(SCENE)).rig)
    np.testing.assert_allclose(p, batch.position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v, batch.direction, rtol=0, atol=1e-12)
    stamps = np.array([f.stamp_ns for f in frames])
    np.testing.assert_allclose(np.diff(stamps), 5e6, atol=1)  # the scheduled trigger times
    st = reader.stats()
    assert st.frames == 1000 and st.gaps == 0 and st.lost == 0
    assert st.crc_errors == st.truncated == st.bad_length == st.bad_header == 0
    assert st.garbage_bytes == 0 and st.resyncs == 0 and st.reconnects == 0
    rep = json.loads(report.read_text())
    assert rep['frames_sent'] == 1000 and rep['bytes_sent'] == st.bytes
    assert rep['clipped_samples'] == 0 and rep['drained']


def test_port_closed_and_reopened_reader_reconnects(tmp_path):
    link = tmp_path / 'dmdsm0'
    with virtual_device(tmp_path, '--rate', '400', '--count', '300', '--link', str(link),
                        '--faults', 'reopen:at=100:ms=150,reopen:at=200:ms=400') as (proc, path):
        assert os.readlink(link) == path
        reader = SerialReader(str(link), timeout=0.02, backoff_initial=0.02, backoff_max=0.2)
        reader.start()
        try:
            frames = collect(reader, 300, timeout=15.0)
            second_path = proc.stdout.readline().strip()
            assert proc.wait(10) == 0
        finally:
            assert reader.stop(2.0)
    assert second_path.startswith('/dev/pts/')
    assert [f.seq for f in frames] == list(range(300))
    st = reader.stats()
    assert st.reconnects == 2 and st.disconnects >= 2
    assert st.gaps == 0 and st.truncated == 0 and st.garbage_bytes == 0
    assert not link.exists()  # the device removes its link at exit
