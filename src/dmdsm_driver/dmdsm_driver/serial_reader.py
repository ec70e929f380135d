"""Driver core without ROS: read DMDSM frames from a serial port in a worker thread.

    reader = SerialReader('/dev/ttyUSB0', baudrate=3_000_000)
    reader.start()
    frame = reader.frames.get(timeout=1.0)     # protocol.Frame
    print(reader.stats())                     # thread-safe snapshot of the counters
    reader.stop()

The worker opens the port with pyserial (a pseudo-terminal path works too), feeds every byte
to a :class:`~dmdsm_driver.protocol.FrameParser`, tracks the pulse counter with a
:class:`~dmdsm_driver.protocol.SequenceTracker` and hands decoded frames to a
``queue.Queue`` (unbounded by default: zero loss) and/or a callback. If the port vanishes
(``SerialException`` / ``OSError``) it flushes the parser, closes the port and reopens it
with exponential backoff. This module imports no rclpy.
"""

from __future__ import annotations

import collections
import contextlib
import os
import queue
import select
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import serial

from .protocol import MAX_SAMPLES, Frame, FrameParser, SequenceTracker

__all__ = ['ReaderStats', 'SerialReader']

_READ_MAX = 65536  # bytes per os.read


@dataclass
class ReaderStats:
    """Snapshot of the reader's counters (cumulative since ``start()``).

    Attributes:
        frames: frames decoded and delivered.
        crc_errors, truncated, bad_length, bad_header, resyncs, garbage_bytes: the parser's
            counters (see :class:`~dmdsm_driver.protocol.ParserStats`).
        gaps: forward jumps of the pulse counter (lost-pulse events).
        lost: pulses missing in those jumps.
        missed_stopped: pulses the device fired while the reader was stopped (the jump of the
            counter from the last frame before a ``stop()`` to the first after the next
            ``start()``; not a gap: nobody was reading).
        restarts: the pulse counter went backwards (device restarted).
        duplicates: a pulse counter repeated.
        reconnects: successful re-opens of the port after it was lost or failed to open.
        disconnects: times an open port failed (read error, device gone).
        open_failures: failed attempts to open the port.
        dropped: frames not delivered because a bounded queue was full.
        callback_errors: exceptions raised by the callback (caught, counted).
        bytes: bytes read from the port.
        rate_hz: frames per second over the last ``rate_window`` seconds.
        connected: the port is open now.
        last_error: text of the last port error ('' if none).
    """

    frames: int = 0
    crc_errors: int = 0
    truncated: int = 0
    bad_length: int = 0
    bad_header: int = 0
    resyncs: int = 0
    garbage_bytes: int = 0
    gaps: int = 0
    lost: int = 0
    missed_stopped: int = 0
    restarts: int = 0
    duplicates: int = 0
    reconnects: int = 0
    disconnects: int = 0
    open_failures: int = 0
    dropped: int = 0
    callback_errors: int = 0
    bytes: int = 0
    rate_hz: float = 0.0
    connected: bool = False
    last_error: str = ''

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (for JSON / diagnostics key-values)."""
        return asdict(self)


class SerialReader:
    """Reads frames from ``port`` in a daemon worker thread.

    Args:
        port: device path (``/dev/ttyUSB0``, a pty slave path or a symlink to one).
        baudrate: line rate [baud] (ignored by pseudo-terminals).
        timeout: pyserial read timeout [s]; also the worst-case reaction time to ``stop()``.
        on_frame: optional callback ``f(frame)`` run in the worker thread for each frame.
        queue_size: bound of :attr:`frames` (0 = unbounded, the default: zero loss).
        use_queue: put frames on :attr:`frames` (set False when only the callback is used).
        max_samples: largest sample count the parser accepts.
        backoff_initial: first reconnect delay [s]; doubles after every failure...
        backoff_max: ...up to this [s].
        idle_flush: if no byte arrives for this long [s] while a partial frame is buffered,
            the parser is flushed (the partial frame counts as truncated). 0 disables.
        rate_window: window of :attr:`ReaderStats.rate_hz` [s].
        serial_factory: callable ``(port, baudrate, timeout) -> serial-like`` (for tests).
    """

    def __init__(self, port: str, baudrate: int = 3_000_000, timeout: float = 0.05, *,
                 on_frame: Callable[[Frame], None] | None = None, queue_size: int = 0,
                 use_queue: bool = True, max_samples: int = MAX_SAMPLES,
                 backoff_initial: float = 0.05, backoff_max: float = 2.0,
                 idle_flush: float = 1.0, rate_window: float = 1.0,
                 serial_factory: Callable[..., Any] | None = None) -> None:
        self.port = port
        self.baudrate = int(baudrate)
        self.timeout = float(timeout)
        self.on_frame = on_frame
        self.use_queue = use_queue
        self.frames: queue.Queue[Frame] = queue.Queue(maxsize=queue_size)
        self.backoff_initial = float(backoff_initial)
        self.backoff_max = float(backoff_max)
        self.idle_flush = float(idle_flush)
        self.rate_window = float(rate_window)
        self._factory = serial_factory or _open_serial
        self._parser = FrameParser(max_samples=max_samples)
        self._seq = SequenceTracker()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ser: Any = None
        self._fd: int | None = None  # the open port's descriptor, if it has one
        self._counts = collections.Counter()
        self._arrivals: collections.deque[float] = collections.deque()
        self._connected = False
        self._last_error = ''
        self._resumed = False

    # ------------------------------------------------------------------ public API
    def start(self) -> None:
        """Start the worker thread (returns immediately; the port is opened by the worker)."""
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError('SerialReader already running')
        self._stop.clear()
        with self._lock:
            self._resumed = self._seq.last is not None  # started again after a stop()
        self._thread = threading.Thread(target=self._run, name=f'SerialReader({self.port})',
                                        daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> bool:
        """Stop the worker, close the port, deliver frames still buffered in the parser.

        Args:
            timeout: how long to wait for the worker to finish [s].

        Returns:
            True if the worker thread has finished.
        """
        self._stop.set()
        t = self._thread
        if t is not None:
            t.join(timeout)
            if t.is_alive():
                return False
        return True

    @property
    def running(self) -> bool:
        """The worker thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def stats(self) -> ReaderStats:
        """Thread-safe snapshot of all counters."""
        with self._lock:
            p = self._parser.stats
            now = time.monotonic()
            self._trim_arrivals(now)
            return ReaderStats(
                frames=p.frames_ok, crc_errors=p.crc_errors, truncated=p.truncated,
                bad_length=p.bad_length, bad_header=p.bad_header, resyncs=p.resyncs,
                garbage_bytes=p.garbage_bytes, gaps=self._seq.gaps, lost=self._seq.lost,
                missed_stopped=self._counts['missed_stopped'],
                restarts=self._seq.restarts, duplicates=self._seq.duplicates,
                reconnects=self._counts['reconnects'], disconnects=self._counts['disconnects'],
                open_failures=self._counts['open_failures'], dropped=self._counts['dropped'],
                callback_errors=self._counts['callback_errors'], bytes=p.bytes_fed,
                rate_hz=len(self._arrivals) / self.rate_window, connected=self._connected,
                last_error=self._last_error)

    def __enter__(self) -> SerialReader:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ worker
    def _run(self) -> None:
        backoff = self.backoff_initial
        ever_opened = False
        last_rx = time.monotonic()
        try:
            while not self._stop.is_set():
                if self._ser is None:
                    if not self._open():
                        self._stop.wait(backoff)
                        backoff = min(backoff * 2.0, self.backoff_max)
                        continue
                    if ever_opened:
                        with self._lock:
                            self._counts['reconnects'] += 1
                    ever_opened = True
                    backoff = self.backoff_initial
                    last_rx = time.monotonic()
                try:
                    data = self._read()
                except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                    # TypeError/AttributeError: pyserial internals after the fd vanished
                    self._lost_port(exc)
                    continue
                now = time.monotonic()
                if data:
                    last_rx = now
                    self._feed(data)
                elif (self.idle_flush > 0 and now - last_rx > self.idle_flush
                      and self._parser.buffered > 0):
                    self._flush()
        finally:
            self._close()
            self._flush()

    def _read(self) -> bytes:
        """What the port has now, waiting at most ``timeout`` for the first byte.

        A port with a file descriptor (pyserial on POSIX, a pseudo-terminal) is read with one
        ``select`` and one ``os.read`` of up to 64 KiB: pyserial's ``in_waiting`` + ``read``
        cost ~0.3 ms of CPU per 16 KB frame at 1000 frames/s (a pty passes at most 4 KiB
        per read), half of the driver's CPU. Other port objects go through pyserial's API.

        Raises:
            serial.SerialException: the descriptor is ready but gives no data (the device
                was unplugged: pyserial's own check), or pyserial's errors.
            OSError: the read failed.
        """
        fd = self._fd
        if fd is None:
            waiting = self._ser.in_waiting
            return self._ser.read(waiting if waiting > 0 else 1)
        ready, _, _ = select.select([fd], [], [], self.timeout)
        if not ready:
            return b''
        data = os.read(fd, _READ_MAX)
        if not data:
            raise serial.SerialException('device reports readiness to read but returned no '
                                         'data (device disconnected?)')
        return data

    def _open(self) -> bool:
        try:
            self._ser = self._factory(self.port, self.baudrate, self.timeout)
        except (serial.SerialException, OSError, ValueError) as exc:
            with self._lock:
                self._counts['open_failures'] += 1
                self._last_error = f'open: {exc}'
            self._ser = None
            return False
        fileno = getattr(self._ser, 'fileno', None)
        try:
            self._fd = fileno() if callable(fileno) else None
        except (OSError, ValueError, serial.SerialException):
            self._fd = None
        with self._lock:
            self._connected = True
        return True

    def _lost_port(self, exc: BaseException) -> None:
        with self._lock:
            self._counts['disconnects'] += 1
            self._last_error = f'read: {exc}'
        self._close()
        self._flush()  # a frame cannot continue across a reconnection

    def _close(self) -> None:
        ser, self._ser = self._ser, None
        self._fd = None
        with self._lock:
            self._connected = False
        if ser is not None:
            with contextlib.suppress(Exception):  # closing a vanished port may fail any way
                ser.close()

    def _feed(self, data: bytes) -> None:
        with self._lock:
            frames = self._parser.feed(data)
        self._deliver(frames)

    def _flush(self) -> None:
        with self._lock:
            frames = self._parser.flush()
        self._deliver(frames)

    def _deliver(self, frames: list[Frame]) -> None:
        if not frames:
            return
        now = time.monotonic()
        with self._lock:
            for f in frames:
                if self._resumed:  # the first frame after a restart of the reader
                    self._resumed = False
                    if self._seq.last is not None and f.seq > self._seq.last + 1:
                        self._counts['missed_stopped'] += f.seq - self._seq.last - 1
                        self._seq.last = f.seq - 1
                self._seq.update(f.seq)
                self._arrivals.append(now)
            self._trim_arrivals(now)
        for f in frames:
            if self.on_frame is not None:
                try:
                    self.on_frame(f)
                except Exception:  # noqa: BLE001 - a bad callback must not kill the reader
                    with self._lock:
                        self._counts['callback_errors'] += 1
            if self.use_queue:
                try:
                    self.frames.put_nowait(f)
                except queue.Full:
                    with self._lock:
                        self._counts['dropped'] += 1

    def _trim_arrivals(self, now: float) -> None:
        while self._arrivals and now - self._arrivals[0] > self.rate_window:
            self._arrivals.popleft()


def _open_serial(port: str, baudrate: int, timeout: float) -> serial.Serial:
    """Default factory: ``serial.Serial(port, baudrate, timeout=timeout)``."""
    return serial.Serial(port, baudrate, timeout=timeout)
