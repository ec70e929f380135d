"""The virtual device as a process: injected faults vs the reader's counters, truth output,
SIGTERM / SIGINT handling. Every process started here is killed by pid in a ``finally``."""

import contextlib
import json
import os
import queue
import signal
import subprocess
import sys
import time
from pathlib import Path

from dmdsm_driver.serial_reader import SerialReader

PKG = Path(__file__).resolve().parents[1]
FAULTS = ('garbage:every=50,crc:every=97,truncate:every=131,length:every=173,'
          'pause:at=500:ms=300,reopen:at=700')


@contextlib.contextmanager
def virtual_device(tmp_path: Path, *args: str):
    """Start the device; yield (process, first stdout line); always kill it by pid."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(PKG)] + [p for p in [env.get('PYTHONPATH')] if p])
    cmd = [sys.executable, '-m', 'dmdsm_driver.virtual_device', '--scene', 'aluminum_slot',
           *args]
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


def drain_queue(reader: SerialReader) -> list:
    out = []
    while True:
        try:
            out.append(reader.frames.get_nowait())
        except queue.Empty:
            return out


def test_injected_faults_equal_reader_counters(tmp_path):
    report, truth = tmp_path / 'report.json', tmp_path / 'truth.jsonl'
    link = tmp_path / 'dev'
    with virtual_device(tmp_path, '--rate', '400', '--count', '1000', '--seed', '11',
                        '--link', str(link), '--faults', FAULTS, '--report', str(report),
                        '--truth-out', str(truth)) as (proc, _path):
        reader = SerialReader(str(link), timeout=0.02, backoff_initial=0.02, backoff_max=0.2)
        reader.start()
        try:
            assert proc.wait(20) == 0
            time.sleep(0.1)
        finally:
            assert reader.stop(2.0)
    rep = json.loads(report.read_text())
    inj, exp = rep['injected'], rep['expected']
    # frames k = 0..999: garbage before 50, 100, ..., 950; crc on 97, ..., 970; ...
    assert inj == {'garbage': 19, 'crc': 10, 'truncate': 7, 'length': 5, 'pause': 1,
                   'reopen': 1, 'garbage_bytes': 19 * 32}
    st = reader.stats()
    got = {k: getattr(st, k) for k in exp}
    assert got == exp
    assert st.crc_errors == inj['crc'] and st.truncated == inj['truncate']
    assert st.bad_length == inj['length'] and st.bad_header == 0
    assert st.reconnects == inj['reopen']
    # every good frame arrived, in order; the faulted ones did not
    lines = [json.loads(s) for s in truth.read_text().splitlines()]
    assert len(lines) == 1000
    good = [t['seq'] for t in lines if t['fault'] is None]
    assert [f.seq for f in drain_queue(reader)] == good
    assert len(good) == 1000 - inj['crc'] - inj['truncate'] - inj['length']
    t0 = lines[0]
    assert {'seq', 'stamp_ns', 'scan_id', 'hit', 'label', 'label_name', 'surface_point',
            'tof_oa', 'tof_us', 'distance', 'in_range', 'fault'} <= set(t0)


def test_sigterm_while_streaming_exits_0_with_report(tmp_path):
    report = tmp_path / 'report.json'
    with virtual_device(tmp_path, '--rate', '500', '--report', str(report)) as (proc, path):
        reader = SerialReader(path, timeout=0.02)
        reader.start()
        try:
            reader.frames.get(timeout=10)
            time.sleep(0.2)
            os.kill(proc.pid, signal.SIGTERM)
            assert proc.wait(5) == 0
        finally:
            assert reader.stop(2.0)
    rep = json.loads(report.read_text())
    assert rep['stopped_by_signal'] is True
    assert rep['frames_sent'] >= reader.stats().frames >= 1


def test_sigint_while_waiting_for_a_reader(tmp_path):
    report = tmp_path / 'report.json'
    link = tmp_path / 'dev'
    with virtual_device(tmp_path, '--link', str(link), '--report', str(report)) as (proc, path):
        assert os.readlink(link) == path
        time.sleep(0.2)
        os.kill(proc.pid, signal.SIGINT)
        assert proc.wait(5) == 0
    rep = json.loads(report.read_text())
    assert rep['stopped_by_signal'] is True and rep['frames_sent'] == 0
    assert not os.path.lexists(link)


def test_bad_fault_spec_exits_2(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(PKG)] + [p for p in [os.environ.get('PYTHONPATH')] if p]))  # + dmdsm_common
    r = subprocess.run([sys.executable, '-m', 'dmdsm_driver.virtual_device', '--faults',
                        'meteor:every=3'], env=env, capture_output=True, text=True, timeout=30,
                       check=False)
    assert r.returncode == 2 and 'meteor' in r.stderr
