"""Virtual DMDSM device: a scene served through the simulator over a pseudo-terminal.

    python -m dmdsm_driver.virtual_device --scene aluminum_slot --rate 200 --count 1000 \\
        --link /tmp/dmdsm0 --faults garbage:every=50,crc:every=97 --report report.json

The first stdout line is the pty slave path (open it with pyserial like a serial port); after
each ``reopen`` fault the new slave path is printed as a further line. Frames use the wire
protocol of ``docs/protocol.md``; the simulated voltages are quantised with ``--full-scale``
(default 2.5 V, ADC scale 2.5 / 32768 V per LSB) and clipped samples are counted.

Trigger stamps (``stamp_ns``, the device clock) are the scheduled trigger times: the wall
clock (CLOCK_REALTIME) at the first frame plus the monotonic schedule ``k / rate``, shifted by
pauses and reopens (the schedule is re-anchored after them, never caught up in a burst).

Pulses: the scene's scan is simulated once (``Simulator(scene, seed).run()``, N pulses); frame
k (0-based, counted from the start of this run) carries pulse ``k mod N`` with
``seq = start_seq + k`` (the scan repeats, seq continues). ``--count 0`` loops forever.

Fault injection (``--faults``, comma separated, ``kind:key=value:key=value``; ``every=E``
selects frames k = E, 2E, 3E, ... and ``at=K`` the single frame k = K):

    garbage:every=50[:bytes=32]   random bytes (never 0xA5, so no false sync word) before frame k
    crc:every=97                  one bit of frame k's payload / trailing CRC flipped
    truncate:every=131            frame k cut inside its payload (82 bytes .. half its length)
    length:every=173              frame k's sample count set to an absurd value (> 65536)
    pause:at=500[:ms=300]         the line goes silent for ms before frame k
    reopen:at=700[:ms=200]        the pty is closed (after the reader drained it), a new one is
                                  opened ms later at the same --link path, frame k follows

At most one of crc / truncate / length is applied to a frame (priority length, truncate, crc).
All randomness comes from ``--seed``, so a given command line injects identical faults (frames,
bits, cut lengths, garbage bytes); only the trigger stamps follow the wall clock. The JSON
``--report`` holds the injected counts and the counters a correct reader must end with.
SIGTERM / SIGINT stop the device cleanly: no new frame, then up to 5 s for the reader to read
what was sent (as it would arrive from a real port), exit 0, report written.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import math
import os
import select
import signal
import struct
import sys
import termios
import threading
import time
import tty
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from dmdsm_common.node import enable_stack_dumps
from dmdsm_common.threads import CPU_PRIORITIES, set_process_priority

from .protocol import (
    DEFAULT_FULL_SCALE_V,
    FLAG_CLIPPED,
    FLAG_ENCODERS_VALID,
    FLAG_SIMULATED,
    HEADER_LEN,
    MAX_SAMPLES,
    SYNC,
    Frame,
    encode_frame,
    quantize,
)

__all__ = ['FaultRule', 'parse_faults', 'FaultInjector', 'PulseSource', 'PtyPort',
           'VirtualDevice', 'main']

FAULT_KINDS = ('garbage', 'crc', 'truncate', 'length', 'pause', 'reopen')
FRAME_FAULTS = ('length', 'truncate', 'crc')  # priority order; one per frame
MAX_GARBAGE_BYTES = 1024


# ---------------------------------------------------------------------------- faults
@dataclass
class FaultRule:
    """One fault of ``--faults``.

    Attributes:
        kind: one of FAULT_KINDS.
        every: apply to frames k = every, 2 every, ... (k counted from 0 in this run).
        at: apply to frame k = at only.
        nbytes: garbage length [bytes] (garbage only; 1..1024).
        ms: silence (pause) or port absence (reopen) [ms].
    """

    kind: str
    every: int | None = None
    at: int | None = None
    nbytes: int = 32
    ms: float = 100.0

    def applies(self, k: int) -> bool:
        """True if this rule selects frame ``k``."""
        if self.at is not None and k == self.at:
            return True
        return self.every is not None and k > 0 and k % self.every == 0


def parse_faults(spec: str | None) -> list[FaultRule]:
    """Parse a fault spec such as ``garbage:every=50,pause:at=500:ms=300``.

    Raises:
        ValueError: unknown kind or key, missing every/at, bad number.
    """
    rules: list[FaultRule] = []
    if not spec:
        return rules
    for item in spec.split(','):
        item = item.strip()
        if not item:
            continue
        kind, *params = item.split(':')
        if kind not in FAULT_KINDS:
            raise ValueError(f'unknown fault kind {kind!r} (known: {", ".join(FAULT_KINDS)})')
        rule = FaultRule(kind, ms=300.0 if kind == 'pause' else 200.0)
        for p in params:
            key, sep, value = p.partition('=')
            if not sep:
                raise ValueError(f'{item!r}: expected key=value, got {p!r}')
            try:
                if key == 'every':
                    rule.every = int(value)
                    if rule.every < 1:
                        raise ValueError
                elif key == 'at':
                    rule.at = int(value)
                    if rule.at < 0:
                        raise ValueError
                elif key == 'bytes' and kind == 'garbage':
                    rule.nbytes = int(value)
                    if not 1 <= rule.nbytes <= MAX_GARBAGE_BYTES:
                        raise ValueError
                elif key == 'ms' and kind in ('pause', 'reopen'):
                    rule.ms = float(value)
                    if not (math.isfinite(rule.ms) and rule.ms >= 0):
                        raise ValueError
                else:
                    raise KeyError(key)
            except KeyError:
                raise ValueError(f'{item!r}: unknown key {key!r}') from None
            except ValueError:
                raise ValueError(f'{item!r}: bad value for {key}: {value!r}') from None
        if rule.every is None and rule.at is None:
            raise ValueError(f'{item!r}: needs every=N or at=K')
        rules.append(rule)
    return rules


@dataclass
class FramePlan:
    """What happens around frame k: silence / reopen before it, garbage, a frame fault."""

    pause_ms: float = 0.0
    reopen_ms: float | None = None
    garbage: int = 0
    fault: str | None = None


@dataclass
class FaultInjector:
    """Deterministic fault injection and the counters a correct reader must end with.

    Args:
        rules: parsed fault rules.
        seed: random seed for garbage bytes, flipped bits and cut lengths.
        max_samples: the reader's limit; ``length`` faults write a count above it.
    """

    rules: list[FaultRule]
    seed: int = 0
    max_samples: int = MAX_SAMPLES
    injected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(
        FAULT_KINDS + ('garbage_bytes',), 0))
    expected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(
        ('frames', 'crc_errors', 'truncated', 'bad_length', 'bad_header', 'resyncs',
         'garbage_bytes', 'gaps', 'lost'), 0))
    frames_sent: int = 0
    bytes_sent: int = 0

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng([int(self.seed), 0x5EED])
        self._budget: int | None = None  # after a cut frame: the next sync must come sooner
        self._dirty = False
        self._seen_ok = False
        self._pending_lost = 0

    def plan(self, k: int) -> FramePlan:
        """The faults selected for frame ``k`` (no state change)."""
        plan = FramePlan()
        for r in self.rules:
            if not r.applies(k):
                continue
            if r.kind == 'pause':
                plan.pause_ms += r.ms
            elif r.kind == 'reopen':
                plan.reopen_ms = max(plan.reopen_ms or 0.0, r.ms)
            elif r.kind == 'garbage':
                plan.garbage += r.nbytes
        for kind in FRAME_FAULTS:
            if any(r.kind == kind and r.applies(k) for r in self.rules):
                plan.fault = kind
                break
        return plan

    def note_pause(self) -> None:
        """Count one pause."""
        self.injected['pause'] += 1

    def note_reopen(self) -> None:
        """Count one reopen (a frame cannot continue across it)."""
        self.injected['reopen'] += 1
        self._budget = None

    def render(self, plan: FramePlan, frame_bytes: bytes) -> bytes:
        """Bytes to write for one frame: garbage (if planned) + the frame, possibly corrupted.
        Updates the injected and expected counters."""
        garbage = b''
        n_garbage = min(plan.garbage, MAX_GARBAGE_BYTES)
        if self._budget is not None:
            n_garbage = min(n_garbage, max(0, self._budget - 1))
        if n_garbage:
            g = self._rng.integers(0, 255, n_garbage, dtype=np.uint8)
            g[g >= SYNC[0]] += 1  # 0..255 without 0xA5
            garbage = g.tobytes()
            self.injected['garbage'] += 1
            self.injected['garbage_bytes'] += n_garbage
        self._budget = None
        b = bytearray(frame_bytes)
        total = len(b)
        if plan.fault == 'length':
            bad = int(self._rng.integers(self.max_samples + 1, 2**32))
            struct.pack_into('<I', b, 36, bad)
        elif plan.fault == 'truncate':
            cut = int(self._rng.integers(HEADER_LEN + 2, max(HEADER_LEN + 3, total // 2 + 1)))
            b = b[:cut]
            self._budget = total - cut
        elif plan.fault == 'crc':
            pos = int(self._rng.integers(HEADER_LEN, total))
            b[pos] ^= 1 << int(self._rng.integers(0, 8))
        if plan.fault is not None:
            self.injected[plan.fault] += 1
        out = garbage + bytes(b)
        self._expect(len(garbage), len(b), plan.fault)
        self.frames_sent += 1
        self.bytes_sent += len(out)
        return out

    def _expect(self, n_garbage: int, n_frame: int, fault: str | None) -> None:
        e = self.expected
        e['garbage_bytes'] += n_garbage
        self._dirty |= n_garbage > 0
        if fault is None:
            e['frames'] += 1
            if self._dirty:
                e['resyncs'] += 1
            self._dirty = False
            if self._seen_ok and self._pending_lost:
                e['gaps'] += 1
                e['lost'] += self._pending_lost
            self._pending_lost = 0
            self._seen_ok = True
            return
        e[{'crc': 'crc_errors', 'truncate': 'truncated', 'length': 'bad_length'}[fault]] += 1
        e['garbage_bytes'] += n_frame
        self._dirty = True
        self._pending_lost += 1

    def report(self) -> dict[str, Any]:
        """Injected counts, expected reader counters, totals."""
        return {'injected': dict(self.injected), 'expected': dict(self.expected),
                'frames_sent': self.frames_sent, 'bytes_sent': self.bytes_sent}


# ---------------------------------------------------------------------------- pulses
@dataclass
class PulseSource:
    """Quantised pulses of one simulated scan, served cyclically.

    Attributes:
        samples: (N, M) int16 ADC counts.
        adc_scale: volts per LSB [V].
        sample_rate: f_s [Hz].
        encoders: (N, 4) latched x, y, z [m] and turntable angle [rad].
        scan_id: (N,) trajectory index.
        clipped: (N,) number of saturated samples per pulse.
        truth: per pulse ground-truth dicts (JSON-ready).
    """

    samples: np.ndarray
    adc_scale: float
    sample_rate: float
    encoders: np.ndarray
    scan_id: np.ndarray
    clipped: np.ndarray
    truth: list[dict[str, Any]]

    @classmethod
    def from_batch(cls, batch: Any, full_scale: float = DEFAULT_FULL_SCALE_V) -> PulseSource:
        """Quantise a simulator ``PulseBatch`` with ADC scale ``full_scale / 32768`` [V/LSB]."""
        scale = float(np.float32(full_scale / 32768.0))
        v = np.asarray(batch.voltage)
        samples, _ = quantize(v, scale)
        counts = np.rint(np.asarray(v, np.float64) / scale)
        clipped = np.count_nonzero((counts < -32768) | (counts > 32767) | np.isnan(counts),
                                   axis=1)
        names = list(getattr(batch, 'class_names', []))
        truth = []
        for i in range(samples.shape[0]):
            hit = bool(batch.hit[i])
            label = int(batch.label[i])
            truth.append({
                'index': i,
                'hit': hit,
                'label': label,
                'label_name': names[label] if hit and label < len(names) else '',
                'surface_point': _json_floats(batch.surface_point[i]) if hit else None,
                'tof_oa': _json_float(batch.tof_oa[i]),
                'tof_us': _json_float(batch.tof_us[i]),
                'distance': _json_float(batch.distance[i]),
                'in_range': bool(batch.in_range[i]),
            })
        return cls(samples=samples, adc_scale=scale, sample_rate=float(batch.sample_rate),
                   encoders=np.asarray(batch.encoders, np.float64),
                   scan_id=np.asarray(batch.scan_id, np.int64), clipped=clipped, truth=truth)

    def __len__(self) -> int:
        return int(self.samples.shape[0])

    def frame(self, k: int, seq: int, stamp_ns: int) -> Frame:
        """Frame for the k-th pulse sent (pulse ``k mod N``)."""
        i = k % len(self)
        x, y, z, theta = (float(a) for a in self.encoders[i])
        flags = FLAG_ENCODERS_VALID | FLAG_SIMULATED | (FLAG_CLIPPED if self.clipped[i] else 0)
        return Frame(seq=seq, stamp_ns=stamp_ns, sample_rate=self.sample_rate,
                     adc_scale=self.adc_scale, samples=self.samples[i], stage_x=x, stage_y=y,
                     stage_z=z, turntable=theta, scan_id=int(self.scan_id[i]), flags=flags)


def _json_float(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _json_floats(a: np.ndarray) -> list[float | None]:
    return [_json_float(x) for x in np.asarray(a).ravel()]


def load_source(scene: str, seed: int | None = None,
                full_scale: float = DEFAULT_FULL_SCALE_V) -> PulseSource:
    """Simulate ``scene`` (a YAML path or a shipped scene name) once and quantise it."""
    from .scene import load_scene, scene_path
    from .simulator import Simulator

    path = Path(scene)
    if not path.exists():
        path = scene_path(scene)
    batch = Simulator(load_scene(path), seed).run()
    return PulseSource.from_batch(batch, full_scale)


# ---------------------------------------------------------------------------- the pty
class PtyPort:
    """Master side of a raw pseudo-terminal, optionally behind a stable symlink.

    Args:
        link: symlink path to (re)point at the slave on every open (None: no link).
    """

    def __init__(self, link: str | None = None) -> None:
        self.link = link
        self.master: int | None = None
        self.slave_name = ''

    def open(self) -> str:
        """Open a new pty (raw, non-blocking master); returns the slave path."""
        master, slave = os.openpty()
        tty.setraw(slave)
        self.slave_name = os.ttyname(slave)
        os.close(slave)  # POLLHUP on the master now tells "no reader has the slave open"
        os.set_blocking(master, False)
        self.master = master
        if self.link:
            tmp = f'{self.link}.tmp{os.getpid()}'
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(self.slave_name, tmp)
            os.replace(tmp, self.link)
        return self.slave_name

    def reader_present(self) -> bool:
        """Some process has the slave open."""
        if self.master is None:
            return False
        p = select.poll()
        p.register(self.master, select.POLLHUP)
        return not any(ev & select.POLLHUP for _, ev in p.poll(0))

    def wait_reader(self, stop: threading.Event, grace: float) -> bool:
        """Block until a reader opened the slave, then ``grace`` [s] more (pyserial flushes
        the input right after opening). Returns False if ``stop`` was set."""
        while not self.reader_present():
            if stop.wait(0.01):
                return False
        return not stop.wait(grace)

    def unread(self) -> int:
        """Bytes written but not yet read by the reader (-1 if unknown)."""
        try:
            fd = os.open(self.slave_name, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            return -1
        try:
            return struct.unpack('i', fcntl.ioctl(fd, termios.FIONREAD, b'\0' * 4))[0]
        except OSError:
            return -1
        finally:
            os.close(fd)

    def drain(self, stop: threading.Event, timeout: float = 2.0) -> bool:
        """Wait until the reader has read everything (3 consecutive empty polls, 10 ms apart)
        or ``timeout`` [s]. Closing the master earlier would discard unread bytes."""
        deadline = time.monotonic() + timeout
        empty = 0
        while empty < 3 and time.monotonic() < deadline and self.reader_present():
            n = self.unread()
            empty = empty + 1 if n == 0 else 0
            if n < 0 or stop.wait(0.01):
                return False
        if empty >= 3:
            stop.wait(0.05)  # margin for bytes still between the master and the line discipline
        return empty >= 3

    def write_all(self, data: bytes, stop: threading.Event) -> bool:
        """Write every byte (waiting while the pty is full). False if stopped first."""
        assert self.master is not None
        view = memoryview(data)
        while view:
            if stop.is_set():
                return False
            try:
                n = os.write(self.master, view)
                view = view[n:]
            except BlockingIOError:
                select.select([], [self.master], [], 0.05)
        return True

    def close(self, unlink: bool = False) -> None:
        """Close the master (the reader sees the port vanish); optionally remove the link."""
        if self.master is not None:
            os.close(self.master)
            self.master = None
        if (unlink and self.link and os.path.islink(self.link)
                and os.readlink(self.link) == self.slave_name):
            os.unlink(self.link)


# ---------------------------------------------------------------------------- the device
class VirtualDevice:
    """Streams frames of a :class:`PulseSource` to a :class:`PtyPort` at a fixed rate.

    Args:
        source: the pulses.
        port: the pty.
        rate: pulse rate [Hz] (0 = as fast as the reader takes them).
        count: frames to send (0 = forever).
        injector: fault injection (None = no faults).
        start_seq: seq of the first frame.
        wait_reader: wait for a reader before the first frame and after each reopen.
        connect_grace: extra wait after a reader appeared [s].
        truth_out: text stream for JSON-lines truth (one line per frame sent), or None.
        out: where slave paths are printed (first line: the first slave path).
        stop: event that ends :meth:`run` (e.g. set by a signal handler).
    """

    def __init__(self, source: PulseSource, port: PtyPort, rate: float, count: int = 0, *,
                 injector: FaultInjector | None = None, start_seq: int = 0,
                 wait_reader: bool = True, connect_grace: float = 0.2,
                 truth_out: TextIO | None = None, out: TextIO | None = None,
                 stop: threading.Event | None = None) -> None:
        self.source = source
        self.port = port
        self.rate = float(rate)
        self.count = int(count)
        self.injector = injector or FaultInjector([])
        self.start_seq = int(start_seq)
        self.wait_reader = wait_reader
        self.connect_grace = float(connect_grace)
        self.truth_out = truth_out
        self.out = out if out is not None else sys.stdout
        self.stop = stop if stop is not None else threading.Event()
        self.clipped_samples = 0
        self.clipped_frames = 0
        self.stopped_by_signal = False
        self.drained = False

    def _say(self, line: str) -> None:
        with contextlib.suppress(BrokenPipeError, ValueError):
            print(line, file=self.out, flush=True)

    def run(self) -> dict[str, Any]:
        """Serve until ``count`` frames were sent or :attr:`stop` is set; returns the report."""
        self._say(self.port.open())
        if self.wait_reader and not self.port.wait_reader(self.stop, self.connect_grace):
            return self.report()
        period = 1.0 / self.rate if self.rate > 0 else 0.0
        mono0 = time.monotonic()
        wall0_ns = time.time_ns()
        anchor_t, anchor_k = mono0, 0
        k = 0
        while (self.count == 0 or k < self.count) and not self.stop.is_set():
            plan = self.injector.plan(k)
            if plan.pause_ms > 0:
                self.injector.note_pause()
                if self.stop.wait(plan.pause_ms / 1000.0):
                    break
                anchor_t, anchor_k = time.monotonic(), k
            if plan.reopen_ms is not None:
                if not self._reopen(plan.reopen_ms):
                    break
                anchor_t, anchor_k = time.monotonic(), k
            target = anchor_t + (k - anchor_k) * period
            delay = target - time.monotonic()
            if delay > 0 and self.stop.wait(delay):
                break
            stamp_ns = wall0_ns + int(round((target - mono0) * 1e9))
            frame = self.source.frame(k, self.start_seq + k, stamp_ns)
            data = self.injector.render(plan, encode_frame(frame))
            if not self.port.write_all(data, self.stop):
                break
            i = k % len(self.source)
            self.clipped_samples += int(self.source.clipped[i])
            self.clipped_frames += bool(self.source.clipped[i])
            if self.truth_out is not None:
                rec = {'seq': frame.seq, 'k': k, 'stamp_ns': stamp_ns, 'scan_id': frame.scan_id,
                       'fault': plan.fault, **self.source.truth[i]}
                self.truth_out.write(json.dumps(rec) + '\n')
            k += 1
        # Also when stopped: what was sent is on the wire and a real port would deliver it;
        # closing the master at once would discard the bytes the reader has not read yet
        # (seen as 1-3 lost pulses at the end of every lagging live run).
        self.drained = self.port.drain(threading.Event(), timeout=5.0)
        return self.report()

    def _reopen(self, gap_ms: float) -> bool:
        self.port.drain(self.stop)
        self.port.close()
        self.injector.note_reopen()
        if self.stop.wait(gap_ms / 1000.0):
            return False
        self._say(self.port.open())
        return not self.wait_reader or self.port.wait_reader(self.stop, self.connect_grace)

    def report(self) -> dict[str, Any]:
        """JSON-ready summary: injected faults, expected reader counters, totals."""
        rep = self.injector.report()
        rep.update({
            'seq_first': self.start_seq,
            'seq_last': self.start_seq + rep['frames_sent'] - 1,
            'pulses_in_scan': len(self.source),
            'adc_scale': self.source.adc_scale,
            'sample_rate': self.source.sample_rate,
            'clipped_samples': self.clipped_samples,
            'clipped_frames': self.clipped_frames,
            'stopped_by_signal': self.stopped_by_signal,
            'drained': self.drained,
        })
        return rep


def build_arg_parser() -> argparse.ArgumentParser:
    """Command-line options of ``virtual_device``."""
    ap = argparse.ArgumentParser(prog='virtual_device', description=__doc__.split('\n')[0],
                                 epilog='\n'.join(__doc__.split('\n')[1:]),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--scene', default='aluminum_slot',
                    help='scene YAML path or shipped scene name (default aluminum_slot)')
    ap.add_argument('--seed', type=int, default=None, help='noise seed (default: the scene\'s)')
    ap.add_argument('--rate', type=float, default=None,
                    help='pulse rate [Hz] (default: the scene\'s pulse_rate; 0 = unpaced)')
    ap.add_argument('--count', type=int, default=0, help='frames to send (0 = forever)')
    ap.add_argument('--start-seq', type=int, default=0, help='seq of the first frame')
    ap.add_argument('--link', default=None, help='stable symlink to the pty slave')
    ap.add_argument('--faults', default='', help='fault spec, e.g. garbage:every=50,crc:at=7')
    ap.add_argument('--report', default=None, help='write the JSON report here at exit')
    ap.add_argument('--truth-out', default=None,
                    help='write JSON-lines ground truth here (one line per frame sent: seq, k, '
                         'stamp_ns, scan_id, fault, index, hit, label, label_name, '
                         'surface_point, tof_oa, tof_us (round trip, as PulseBatch), distance, '
                         'in_range; NaN written as null)')
    ap.add_argument('--full-scale', type=float, default=DEFAULT_FULL_SCALE_V,
                    help='ADC full scale [V] (int16 spans +-full scale)')
    ap.add_argument('--no-wait', action='store_true',
                    help='stream at once instead of waiting for a reader to open the pty')
    ap.add_argument('--connect-grace', type=float, default=0.2,
                    help='wait after a reader opened the pty before sending [s]')
    ap.add_argument('--cpu-priority', default='realtime', choices=CPU_PRIORITIES,
                    help='CPU scheduling of the device process (default realtime: it stands '
                         'in for a DAQ, whose triggers no host load delays; where the OS '
                         'refuses, a warning and normal priority)')
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (``virtual_device = dmdsm_driver.virtual_device:main``)."""
    args = build_arg_parser().parse_args(argv)
    enable_stack_dumps()
    try:
        set_process_priority(args.cpu_priority)
    except OSError as exc:
        print(f'virtual_device: --cpu-priority {args.cpu_priority} not applied ({exc}); '
              'running at normal priority', file=sys.stderr)
    try:
        rules = parse_faults(args.faults)
    except ValueError as exc:
        print(f'virtual_device: --faults: {exc}', file=sys.stderr)
        return 2
    stop = threading.Event()
    signalled: list[int] = []

    def on_signal(signum: int, _frame: Any) -> None:
        signalled.append(signum)
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    truth = None
    port = PtyPort(args.link)
    try:
        source = load_source(args.scene, args.seed, args.full_scale)
        rate = args.rate
        if rate is None:
            from .scene import load_scene, scene_path
            p = Path(args.scene) if Path(args.scene).exists() else scene_path(args.scene)
            rate = load_scene(p).pulse_rate
        seed = 0 if args.seed is None else args.seed
        truth = open(args.truth_out, 'w') if args.truth_out else None  # noqa: SIM115
        dev = VirtualDevice(source, port, rate, args.count,
                            injector=FaultInjector(rules, seed=seed), start_seq=args.start_seq,
                            wait_reader=not args.no_wait, connect_grace=args.connect_grace,
                            truth_out=truth, stop=stop)
        report = dev.run() if not stop.is_set() else dev.report()
        report['stopped_by_signal'] = bool(signalled)
    finally:
        port.close(unlink=True)
        if truth is not None:
            truth.close()
        for s, h in old.items():
            signal.signal(s, h)
    if args.report:
        tmp = f'{args.report}.tmp'
        with open(tmp, 'w') as f:
            json.dump(report, f, indent=1)
        os.replace(tmp, args.report)
    return 0


if __name__ == '__main__':
    sys.exit(main())
