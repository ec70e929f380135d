"""SerialReader with a scripted fake port: reconnect + backoff, counters, delivery, stop."""

import threading
import time

import numpy as np
import pytest
import serial

from dmdsm_driver.protocol import Frame, encode_frame
from dmdsm_driver.serial_reader import SerialReader


def frame(seq: int, n: int = 32) -> Frame:
    return Frame(seq=seq, stamp_ns=seq * 1000, sample_rate=40e6, adc_scale=1e-4,
                 samples=(np.arange(n) * (seq + 1)).astype(np.int16))


class FakeSerial:
    """Returns scripted chunks from read(); an exception in the script is raised."""

    def __init__(self, script, timeout):
        self.script = list(script)
        self.timeout = timeout
        self.closed = False

    @property
    def in_waiting(self):
        return len(self.script[0]) if self.script and isinstance(self.script[0], bytes) else 0

    def read(self, size=1):
        if not self.script:
            time.sleep(self.timeout)
            return b''
        item = self.script.pop(0)
        if isinstance(item, BaseException):
            raise item
        return item

    def close(self):
        self.closed = True


class Factory:
    """Each call opens the next scripted connection (an exception entry fails the open)."""

    def __init__(self, connections):
        self.connections = list(connections)
        self.calls: list[float] = []
        self.opened: list[FakeSerial] = []

    def __call__(self, port, baudrate, timeout):
        self.calls.append(time.monotonic())
        conn = self.connections.pop(0) if self.connections else serial.SerialException('gone')
        if isinstance(conn, BaseException):
            raise conn
        s = FakeSerial(conn, timeout)
        self.opened.append(s)
        return s


def wait_for(pred, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return False


def test_reads_frames_in_order_and_counts():
    data = b''.join(encode_frame(frame(k)) for k in range(10))
    chunks = [data[i:i + 100] for i in range(0, len(data), 100)]
    fac = Factory([chunks])
    with SerialReader('fake', timeout=0.01, serial_factory=fac) as r:
        assert wait_for(lambda: r.frames.qsize() == 10)
        st = r.stats()
        assert st.connected and st.frames == 10 and st.bytes == len(data)
        assert st.rate_hz > 0
    assert [r.frames.get_nowait().seq for _ in range(10)] == list(range(10))
    assert not r.running and fac.opened[0].closed


class _RecordingEvent(threading.Event):
    """The reader's stop event, recording every timed wait (the backoff delays asked for)."""

    def __init__(self) -> None:
        super().__init__()
        self.waits: list[float] = []

    def wait(self, timeout: float | None = None) -> bool:
        if timeout is not None:
            self.waits.append(timeout)
        return super().wait(timeout)


def test_port_vanishing_mid_frame_reconnects_and_counts():
    e = [encode_frame(frame(k)) for k in range(6)]
    conn1 = [e[0], e[1], e[2][:50], serial.SerialException('device disconnected')]
    conn2 = [e[4], e[5]]
    fac = Factory([conn1, OSError(2, 'No such file'), serial.SerialException('busy'), conn2])
    r = SerialReader('fake', timeout=0.01, backoff_initial=0.02, backoff_max=0.05,
                     serial_factory=fac)
    r._stop = stop = _RecordingEvent()
    r.start()
    try:
        assert wait_for(lambda: r.stats().frames == 4)
    finally:
        assert r.stop(2.0)
    st = r.stats()
    assert [r.frames.get_nowait().seq for _ in range(4)] == [0, 1, 4, 5]
    assert st.truncated == 1 and st.disconnects == 1 and st.reconnects == 1
    assert st.open_failures == 2 and st.gaps == 1 and st.lost == 2
    assert 'busy' in st.last_error or 'disconnected' in st.last_error
    # backoff after the two failed opens: 0.02 then 0.04 s; reset once the port opened
    assert stop.waits == pytest.approx([0.02, 0.04])


def test_backoff_is_capped_and_stop_is_prompt():
    fac = Factory([serial.SerialException('no device')] * 1000)
    r = SerialReader('fake', timeout=0.01, backoff_initial=0.01, backoff_max=0.04,
                     serial_factory=fac)
    r._stop = stop = _RecordingEvent()
    r.start()
    assert wait_for(lambda: len(stop.waits) >= 6)
    assert r.stop(2.0)  # joined within 2 s
    # doubling from 0.01 s, capped at 0.04 s (uncapped: 0.08, 0.16, ...)
    assert stop.waits[:6] == pytest.approx([0.01, 0.02, 0.04, 0.04, 0.04, 0.04])
    assert max(stop.waits) == pytest.approx(0.04)
    assert r.stats().reconnects == 0 and r.stats().open_failures == len(fac.calls)


def test_stop_while_backing_off_for_long():
    fac = Factory([serial.SerialException('no device')] * 10)
    r = SerialReader('fake', backoff_initial=30.0, backoff_max=30.0, serial_factory=fac)
    r.start()
    assert wait_for(lambda: len(fac.calls) == 1)
    assert r.stop(2.0)  # joined within 2 s although the next attempt is 30 s away


def test_callback_errors_counted_and_bounded_queue_drops():
    data = b''.join(encode_frame(frame(k)) for k in range(8))
    seen = []

    def cb(f):
        seen.append(f.seq)
        if f.seq == 3:
            raise RuntimeError('bad subscriber')

    r = SerialReader('fake', timeout=0.01, on_frame=cb, queue_size=5,
                     serial_factory=Factory([[data]]))
    r.start()
    try:
        assert wait_for(lambda: len(seen) == 8)
    finally:
        r.stop()
    st = r.stats()
    assert seen == list(range(8))
    assert st.callback_errors == 1 and st.dropped == 3 and r.frames.qsize() == 5


def test_idle_flush_releases_frames_behind_a_cut_frame():
    """A cut frame claims more bytes than follow; idle_flush gives the frames behind it."""
    big = encode_frame(frame(0, n=4000))
    small = [encode_frame(frame(k)) for k in (1, 2)]
    fac = Factory([[big[:200] + small[0] + small[1]]])
    r = SerialReader('fake', timeout=0.01, idle_flush=0.1, serial_factory=fac)
    r.start()
    try:
        assert wait_for(lambda: r.stats().frames == 2, timeout=3.0)
    finally:
        r.stop()
    assert r.stats().truncated == 1


def test_stats_snapshot_is_thread_safe():
    data = b''.join(encode_frame(frame(k, n=8)) for k in range(2000))
    chunks = [data[i:i + 333] for i in range(0, len(data), 333)]
    r = SerialReader('fake', timeout=0.005, serial_factory=Factory([chunks]))
    snaps = []
    stop = threading.Event()

    def poll():
        while not stop.is_set():
            snaps.append(r.stats())

    t = threading.Thread(target=poll)
    r.start()
    t.start()
    try:
        assert wait_for(lambda: r.stats().frames == 2000)
    finally:
        stop.set()
        t.join()
        r.stop()
    frames = [s.frames for s in snaps]
    assert frames == sorted(frames) and all(s.garbage_bytes == 0 for s in snaps)


def test_pulses_fired_while_stopped_are_counted_apart_from_gaps():
    """stop() then start() (a lifecycle deactivate / activate): the counter's jump across the
    pause is ``missed_stopped``, not a gap; a real gap after that still is one."""
    first = b''.join(encode_frame(frame(k)) for k in range(5))
    second = b''.join(encode_frame(frame(k)) for k in (12, 13, 15))
    fac = Factory([[first], [second]])
    r = SerialReader('fake', timeout=0.01, serial_factory=fac)
    r.start()
    assert wait_for(lambda: r.frames.qsize() == 5)
    assert r.stop()
    r.start()
    assert wait_for(lambda: r.frames.qsize() == 8)
    assert r.stop()
    st = r.stats()
    assert st.frames == 8 and st.missed_stopped == 7  # seqs 5..11 fired while stopped
    assert st.gaps == 1 and st.lost == 1  # 13 -> 15 while reading
    assert [r.frames.get_nowait().seq for _ in range(8)] == [0, 1, 2, 3, 4, 12, 13, 15]
