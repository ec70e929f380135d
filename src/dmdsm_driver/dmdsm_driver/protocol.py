"""DMDSM serial wire protocol, version 1: frame encoding, decoding and a streaming parser.

One frame carries one laser pulse. The byte-by-byte layout, the CRC spans and the parser's
resynchronisation rules are documented in ``docs/protocol.md``; the constants below are the
normative values. Everything is little-endian. This module imports no rclpy.

Frame layout (offsets in bytes, ``n`` = sample count)::

    0       4   sync word  A5 5A 44 4D
    4       1   version    uint8 (= 1)
    5       1   flags      uint8 (FLAG_*)
    6       2   header_len uint16 (= 80)
    8       8   seq        uint64   pulse counter
    16      8   stamp_ns   uint64   trigger time [ns], device clock
    24      8   sample_rate float64 [Hz]
    32      4   adc_scale  float32 [V / LSB]
    36      4   n_samples  uint32
    40      8   stage_x    float64 [m]   encoder readings latched at the trigger
    48      8   stage_y    float64 [m]
    56      8   stage_z    float64 [m]
    64      8   turntable  float64 [rad]
    72      4   scan_id    uint32
    76      4   header_crc uint32   zlib.crc32(frame[0:76])
    80      2n  samples    int16
    80+2n   4   crc        uint32   zlib.crc32(frame[0:80+2n])  (header + payload)
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field

import numpy as np

SYNC = b"\xa5\x5a\x44\x4d"
"""Sync word: bytes A5 5A 'D' 'M' (uint32 LE 0x4D445AA5). No byte is 0x00 or 0xFF."""

VERSION = 1
"""Protocol version written by :func:`encode_frame`; the only version the parser accepts."""

HEADER_FORMAT = "<4sBBHQQdfI4dII"
"""struct format of the 80-byte header (including the header CRC at offset 76)."""

HEADER_LEN = struct.calcsize(HEADER_FORMAT)
"""Header length in bytes (80), sync word to the end of the header CRC."""

HEADER_CRC_OFFSET = HEADER_LEN - 4
"""The header CRC covers bytes [0, HEADER_CRC_OFFSET) = [0, 76)."""

CRC_LEN = 4
"""Length of the trailing frame CRC in bytes."""

FRAME_OVERHEAD = HEADER_LEN + CRC_LEN
"""Bytes in a frame besides the samples (84): total frame length = 84 + 2 * n_samples."""

MAX_SAMPLES = 65536
"""Largest sample count accepted by default (1.6 ms at 40 MHz; 16x the default record length).
Length fields above the parser's ``max_samples`` are rejected before anything is allocated."""

DEFAULT_FULL_SCALE_V = 2.5
"""Default ADC full scale [V]: int16 covers [-2.5 V, +2.5 V)."""

DEFAULT_ADC_SCALE = DEFAULT_FULL_SCALE_V / 32768.0
"""Default ADC scale [V per LSB] = 2.5 / 32768 = 7.62939453125e-05 (exact in float32)."""

FLAG_ENCODERS_VALID = 0x01
"""Bit 0: the encoder fields hold readings latched at the trigger (else ignore them)."""
FLAG_SIMULATED = 0x02
"""Bit 1: the frame comes from the simulator / virtual device, not from hardware."""
FLAG_CLIPPED = 0x04
"""Bit 2: at least one sample of this pulse saturated the ADC (-32768 or +32767)."""

_HEADER = struct.Struct(HEADER_FORMAT)
_CRC = struct.Struct("<I")
_U8, _U32, _U64 = 0xFF, 0xFFFFFFFF, 0xFFFFFFFFFFFFFFFF
_SAMPLE_DTYPE = np.dtype("<i2")


class ProtocolError(ValueError):
    """A byte string is not one valid frame (raised by :func:`decode_frame` only)."""


@dataclass(eq=False)
class Frame:
    """One decoded laser pulse.

    Attributes:
        seq: pulse counter of the device (uint64); gaps mean lost pulses.
        stamp_ns: laser trigger time [ns] on the device clock (uint64).
        sample_rate: f_s [Hz]; sample 0 is at the trigger.
        adc_scale: volts per LSB [V] (float32 on the wire).
        samples: int16 ADC samples, shape (M,).
        stage_x, stage_y, stage_z: linear stage encoder readings latched at the trigger [m].
        turntable: turntable encoder reading latched at the trigger [rad].
        scan_id: trajectory index within the current object scan (uint32).
        flags: FLAG_* bits (uint8).
        version: protocol version the frame was decoded from.
    """

    seq: int
    stamp_ns: int
    sample_rate: float
    adc_scale: float
    samples: np.ndarray
    stage_x: float = 0.0
    stage_y: float = 0.0
    stage_z: float = 0.0
    turntable: float = 0.0
    scan_id: int = 0
    flags: int = FLAG_ENCODERS_VALID
    version: int = VERSION

    def voltage(self) -> np.ndarray:
        """Samples in volts: float32 array ``samples * adc_scale`` [V], shape (M,)."""
        return self.samples.astype(np.float32) * np.float32(self.adc_scale)

    @property
    def encoders(self) -> np.ndarray:
        """Latched encoder readings as float64 array [x m, y m, z m, theta rad], shape (4,)."""
        return np.array([self.stage_x, self.stage_y, self.stage_z, self.turntable], np.float64)

    @property
    def n_samples(self) -> int:
        """Number of samples M."""
        return int(self.samples.shape[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Frame):
            return NotImplemented
        scalars = ("seq", "stamp_ns", "scan_id", "flags", "version")
        floats = ("sample_rate", "adc_scale", "stage_x", "stage_y", "stage_z", "turntable")
        return (
            all(getattr(self, a) == getattr(other, a) for a in scalars)
            and all(_same_float(getattr(self, a), getattr(other, a)) for a in floats)
            and np.array_equal(np.asarray(self.samples), np.asarray(other.samples))
        )

    __hash__ = None  # type: ignore[assignment]


def _same_float(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def frame_length(n_samples: int) -> int:
    """Total encoded length in bytes of a frame with ``n_samples`` samples (84 + 2 n)."""
    return FRAME_OVERHEAD + 2 * int(n_samples)


def encode_frame(frame: Frame, max_samples: int = MAX_SAMPLES) -> bytes:
    """Encode one frame to bytes (header, int16 LE samples, CRC-32).

    Raises:
        ValueError: a field is out of range (sample count not in [1, max_samples], integer
            fields outside their width, sample rate / ADC scale not finite and > 0, samples not
            representable as int16).
    """
    samples = np.asarray(frame.samples)
    if samples.ndim != 1:
        raise ValueError(f"samples must be 1-D, got shape {samples.shape}")
    if samples.dtype != _SAMPLE_DTYPE:
        if not np.issubdtype(samples.dtype, np.integer):
            raise ValueError(f"samples must be an integer array, got {samples.dtype}")
        if samples.size and (samples.min() < -32768 or samples.max() > 32767):
            raise ValueError("samples out of int16 range")
        samples = samples.astype(_SAMPLE_DTYPE)
    n = int(samples.shape[0])
    if not 1 <= n <= max_samples:
        raise ValueError(f"sample count {n} not in [1, {max_samples}]")
    for name, value, top in (("seq", frame.seq, _U64), ("stamp_ns", frame.stamp_ns, _U64),
                             ("scan_id", frame.scan_id, _U32), ("flags", frame.flags, _U8)):
        if not 0 <= int(value) <= top:
            raise ValueError(f"{name}={value} out of range [0, {top}]")
    if not (math.isfinite(frame.sample_rate) and frame.sample_rate > 0):
        raise ValueError(f"sample_rate must be finite and > 0, got {frame.sample_rate}")
    scale32 = float(np.float32(frame.adc_scale))
    if not (math.isfinite(scale32) and scale32 > 0):
        raise ValueError(f"adc_scale must be finite and > 0 in float32, got {frame.adc_scale}")
    header = bytearray(_HEADER.pack(
        SYNC, VERSION, int(frame.flags), HEADER_LEN, int(frame.seq), int(frame.stamp_ns),
        float(frame.sample_rate), scale32, n, float(frame.stage_x), float(frame.stage_y),
        float(frame.stage_z), float(frame.turntable), int(frame.scan_id), 0))
    _CRC.pack_into(header, HEADER_CRC_OFFSET, zlib.crc32(header[:HEADER_CRC_OFFSET]))
    payload = samples.tobytes()
    crc = zlib.crc32(payload, zlib.crc32(header))
    return bytes(header) + payload + _CRC.pack(crc)


# Header check results (internal).
_OK, _BAD_HEADER, _BAD_LENGTH = 0, 1, 2


def _check_header(buf: bytes | bytearray, i: int, max_samples: int) -> tuple[int, int]:
    """Check the header at ``buf[i:i+80]`` (sync already matched). Returns (status, n)."""
    version = buf[i + 4]
    header_len = buf[i + 6] | (buf[i + 7] << 8)
    if version != VERSION or header_len != HEADER_LEN:
        return _BAD_HEADER, 0
    n = int.from_bytes(buf[i + 36:i + 40], "little")
    if not 1 <= n <= max_samples:
        return _BAD_LENGTH, 0
    stored = int.from_bytes(buf[i + HEADER_CRC_OFFSET:i + HEADER_LEN], "little")
    if zlib.crc32(buf[i:i + HEADER_CRC_OFFSET]) != stored:
        return _BAD_HEADER, 0
    rate, scale = struct.unpack_from("<df", buf, i + 24)
    if not (math.isfinite(rate) and rate > 0 and math.isfinite(scale) and scale > 0):
        return _BAD_HEADER, 0
    return _OK, n


def _build_frame(buf: bytes | bytearray, i: int, n: int) -> Frame:
    (_, version, flags, _, seq, stamp_ns, rate, scale, _, x, y, z, theta, scan_id,
     _) = _HEADER.unpack_from(buf, i)
    samples = np.frombuffer(buf, _SAMPLE_DTYPE, n, i + HEADER_LEN).astype(np.int16)
    return Frame(seq=seq, stamp_ns=stamp_ns, sample_rate=rate, adc_scale=scale,
                 samples=samples, stage_x=x, stage_y=y, stage_z=z, turntable=theta,
                 scan_id=scan_id, flags=flags, version=version)


def _crc_ok(buf: bytes | bytearray, i: int, n: int) -> bool:
    end = i + HEADER_LEN + 2 * n
    stored = int.from_bytes(buf[end:end + CRC_LEN], "little")
    return zlib.crc32(memoryview(buf)[i:end]) == stored


def decode_frame(data: bytes, max_samples: int = MAX_SAMPLES) -> Frame:
    """Decode exactly one frame (no leading or trailing bytes).

    Raises:
        ProtocolError: bad sync, bad header, bad length, wrong total length or CRC mismatch.
    """
    data = bytes(data)
    if len(data) < FRAME_OVERHEAD:
        raise ProtocolError(f"{len(data)} bytes is shorter than a frame ({FRAME_OVERHEAD})")
    if data[:4] != SYNC:
        raise ProtocolError("no sync word at offset 0")
    status, n = _check_header(data, 0, max_samples)
    if status == _BAD_LENGTH:
        raise ProtocolError("sample count out of range")
    if status != _OK:
        raise ProtocolError("bad header (version, header length, header CRC or rate/scale)")
    if len(data) != frame_length(n):
        raise ProtocolError(f"length {len(data)} != {frame_length(n)} for {n} samples")
    if not _crc_ok(data, 0, n):
        raise ProtocolError("frame CRC mismatch")
    return _build_frame(data, 0, n)


def quantize(voltage: np.ndarray, adc_scale: float = DEFAULT_ADC_SCALE
             ) -> tuple[np.ndarray, int]:
    """Quantise volts to int16 ADC counts: ``round(v / adc_scale)`` saturated to int16.

    Args:
        voltage: array of volts [V], any shape.
        adc_scale: volts per LSB [V]; it is rounded to float32 first, as on the wire.

    Returns:
        (samples int16 of the same shape, number of clipped samples). NaN counts as clipped
        and maps to 0.
    """
    scale = np.float64(np.float32(adc_scale))
    counts = np.rint(np.asarray(voltage, np.float64) / scale)
    nan = np.isnan(counts)
    clipped = int(np.count_nonzero((counts < -32768) | (counts > 32767) | nan))
    counts[nan] = 0.0
    return np.clip(counts, -32768, 32767).astype(np.int16), clipped


@dataclass
class ParserStats:
    """Snapshot of :class:`FrameParser` counters (all cumulative since construction).

    Attributes:
        frames_ok: frames that passed every check and were returned.
        crc_errors: complete frames with a valid header whose frame CRC failed and whose
            claimed extent holds no further sync word.
        truncated: frames cut short: by the start of a following frame (a sync word inside
            the 80 header bytes of a rejected header, or inside the claimed extent of a
            CRC-failed frame) or by ``flush()`` (a sync word with too few bytes after it).
        bad_length: headers with sample count 0 or above ``max_samples`` (and no sync word in
            the header bytes).
        bad_header: sync words (with no further sync word in the header bytes) followed by
            a wrong version / header length, a header CRC mismatch or a non-finite /
            non-positive sample rate or ADC scale.
        resyncs: frames accepted after one or more bytes had been discarded since the previous
            accepted frame (or since the start).
        garbage_bytes: every byte discarded, i.e. not part of an accepted frame (injected
            garbage as well as the bytes of rejected frames).
        bytes_fed: bytes given to ``feed``.
    """

    frames_ok: int = 0
    crc_errors: int = 0
    truncated: int = 0
    bad_length: int = 0
    bad_header: int = 0
    resyncs: int = 0
    garbage_bytes: int = 0
    bytes_fed: int = 0


@dataclass
class FrameParser:
    """Streaming frame parser: ``feed(bytes) -> list[Frame]``; never raises on any input.

    Rules (see docs/protocol.md §4): scan for the sync word; with 80 header bytes available
    check version, header length, sample count and header CRC; then wait for the whole frame
    and check the frame CRC. Whenever a candidate is rejected, scanning resumes at the byte
    after its sync word (never after its claimed length), so a corrupt frame cannot swallow
    the good frames behind it. Results do not depend on how the stream is chunked.

    Args:
        max_samples: largest sample count accepted [samples].
    """

    max_samples: int = MAX_SAMPLES
    stats: ParserStats = field(default_factory=ParserStats)
    _buf: bytearray = field(default_factory=bytearray, repr=False)
    _pos: int = field(default=0, repr=False)
    _dirty: bool = field(default=False, repr=False)

    # Counter attributes, for convenience.
    @property
    def frames_ok(self) -> int:
        """Frames accepted."""
        return self.stats.frames_ok

    @property
    def crc_errors(self) -> int:
        """Frames rejected for a frame CRC mismatch."""
        return self.stats.crc_errors

    @property
    def truncated(self) -> int:
        """Frames cut short (by a following frame or by flush())."""
        return self.stats.truncated

    @property
    def bad_length(self) -> int:
        """Headers with an absurd sample count."""
        return self.stats.bad_length

    @property
    def bad_header(self) -> int:
        """Sync words with an invalid header."""
        return self.stats.bad_header

    @property
    def resyncs(self) -> int:
        """Frames accepted after discarding bytes."""
        return self.stats.resyncs

    @property
    def garbage_bytes(self) -> int:
        """Bytes discarded."""
        return self.stats.garbage_bytes

    @property
    def buffered(self) -> int:
        """Bytes held waiting for more data."""
        return len(self._buf) - self._pos

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Append ``data`` and return the frames completed by it, in stream order."""
        try:
            self._buf += data
            self.stats.bytes_fed += len(data)
            return self._parse()
        except Exception:  # pragma: no cover - defensive: the parser must never raise
            self._discard(len(self._buf) - self._pos)
            self._compact()
            return []

    def flush(self) -> list[Frame]:
        """End of stream (timeout, port closed): return any complete frames still buffered,
        count the incomplete candidate as truncated and discard everything left.

        Counters are kept; bytes discarded here still make the next accepted frame a resync.
        """
        out: list[Frame] = []
        try:
            while True:
                out += self._parse(final=True)
                rem = len(self._buf) - self._pos
                if rem == 0:
                    break
                if self._buf[self._pos:self._pos + 4] == SYNC:
                    # A frame start waiting for bytes that will never come: cut short.
                    self.stats.truncated += 1
                    self._discard(1)
                    continue
                self._discard(rem)  # a partial sync word
                break
        except Exception:  # pragma: no cover - defensive
            self._discard(len(self._buf) - self._pos)
        self._compact()
        return out

    def reset_stats(self) -> None:
        """Zero all counters (the buffer is kept)."""
        self.stats = ParserStats()

    def _discard(self, n: int) -> None:
        if n > 0:
            self._pos += n
            self.stats.garbage_bytes += n
            self._dirty = True

    def _compact(self) -> None:
        if self._pos:
            del self._buf[:self._pos]
            self._pos = 0

    def _parse(self, final: bool = False) -> list[Frame]:
        out: list[Frame] = []
        buf = self._buf
        while True:
            i = buf.find(SYNC, self._pos)
            if i < 0:
                self._discard(len(buf) - self._pos - _sync_prefix_suffix(buf, self._pos))
                break
            self._discard(i - self._pos)
            if len(buf) - i < HEADER_LEN:
                break
            status, n = _check_header(buf, i, self.max_samples)
            if status != _OK:
                # A sync word starting inside the header bytes means "cut short"; deciding
                # needs the 3 bytes after the header (unless the stream has ended).
                if not final and len(buf) - i < HEADER_LEN + 3:
                    break
                if buf.find(SYNC, i + 1, i + HEADER_LEN + 3) >= 0:
                    self.stats.truncated += 1  # cut inside its header by the next frame
                elif status == _BAD_LENGTH:
                    self.stats.bad_length += 1
                else:
                    self.stats.bad_header += 1
                self._discard(1)
                continue
            total = frame_length(n)
            if len(buf) - i < total:
                break
            if _crc_ok(buf, i, n):
                out.append(_build_frame(buf, i, n))
                self._pos = i + total
                self.stats.frames_ok += 1
                if self._dirty:
                    self.stats.resyncs += 1
                    self._dirty = False
                continue
            # CRC failed: truncated if a following frame starts inside the claimed extent.
            if not final and len(buf) - i < total + 3:
                break
            if buf.find(SYNC, i + 1, i + total + 3) >= 0:
                self.stats.truncated += 1
            else:
                self.stats.crc_errors += 1
            self._discard(1)
        self._compact()
        return out


def _sync_prefix_suffix(buf: bytearray, start: int) -> int:
    """Length of the longest suffix of buf[start:] that is a proper prefix of SYNC."""
    avail = len(buf) - start
    for k in range(min(len(SYNC) - 1, avail), 0, -1):
        if buf[len(buf) - k:] == SYNC[:k]:
            return k
    return 0


@dataclass
class SequenceTracker:
    """Tracks the device pulse counter for gaps (lost pulses) and counter restarts.

    Attributes:
        last: last seq seen (None before the first).
        received: pulses seen.
        gaps: number of gap events (seq jumped forward by more than 1).
        lost: pulses missing in those gaps (sum of jump - 1).
        restarts: seq went backwards (device counter restarted / device rebooted).
        duplicates: seq equal to the previous one.
    """

    last: int | None = None
    received: int = 0
    gaps: int = 0
    lost: int = 0
    restarts: int = 0
    duplicates: int = 0

    def update(self, seq: int) -> int:
        """Register ``seq``; return the number of pulses lost right before it (0 if none,
        also 0 on a restart or a duplicate)."""
        seq = int(seq)
        self.received += 1
        last, self.last = self.last, seq
        if last is None or seq == last + 1:
            return 0
        if seq == last:
            self.duplicates += 1
            return 0
        if seq < last:
            self.restarts += 1
            return 0
        missing = seq - last - 1
        self.gaps += 1
        self.lost += missing
        return missing
