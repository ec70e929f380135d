"""RawScan / GroundTruth messages <-> numpy arrays.

The one place where pulses cross between messages and arrays: the simulator's bags, the
driver, the nodes and the offline pipeline all convert here, so the live graph and
``dmdsm process`` see the same numbers. Builds rclpy message objects (``dmdsm_msgs.msg``);
decodes any object with the RawScan attributes (rclpy or rosbags). No rclpy node involved.
"""

from __future__ import annotations

import array
import struct
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np


@dataclass
class RawArrays:
    """N pulses as arrays (frame {B}, SI units)."""

    frame_id: list[str]
    stamp_ns: np.ndarray        # (N,) int64, laser trigger time
    seq: np.ndarray             # (N,) uint64
    scan_id: np.ndarray         # (N,) uint32
    sample_rate: np.ndarray     # (N,) float64 [Hz]
    voltage: np.ndarray         # (N, M) float32 [V]; all pulses of a batch share M
    position: np.ndarray        # (N, 3) [m]
    position_cov: np.ndarray    # (N, 3, 3) [m^2]
    direction: np.ndarray       # (N, 3)
    direction_cov: np.ndarray   # (N, 3, 3)

    def __len__(self) -> int:
        return int(self.seq.shape[0])


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(t_ns: int, stamp: Any) -> Any:
    """Fill a builtin_interfaces/Time from integer nanoseconds (t_ns >= 0)."""
    stamp.sec, stamp.nanosec = divmod(int(t_ns), 1_000_000_000)
    return stamp


def voltage_array(values: Any) -> np.ndarray:
    """A RawScan's ``voltage`` (``array.array('f')`` of rclpy, list of rosbags, ndarray of
    :class:`RawScanView`) as a float32 array, without a copy where it already is one."""
    if isinstance(values, array.array):
        return np.frombuffer(values, dtype=np.float32)
    return np.asarray(values, dtype=np.float32)


def raw_to_arrays(msgs: list[Any]) -> RawArrays:
    """Stack RawScan messages into arrays.

    Raises:
        ValueError: the messages have different sample counts (stack them in groups).
    """
    n = len(msgs)
    lengths = {len(m.voltage) for m in msgs}
    if len(lengths) > 1:
        raise ValueError(f'RawScans of one batch must share M, got lengths {sorted(lengths)}')
    m_len = lengths.pop() if lengths else 0
    voltage = np.empty((n, m_len), dtype=np.float32)
    for i, m in enumerate(msgs):
        voltage[i] = voltage_array(m.voltage)
    return RawArrays(
        frame_id=[m.header.frame_id for m in msgs],
        stamp_ns=np.array([stamp_to_ns(m.header.stamp) for m in msgs], dtype=np.int64),
        seq=np.array([m.seq for m in msgs], dtype=np.uint64),
        scan_id=np.array([m.scan_id for m in msgs], dtype=np.uint32),
        sample_rate=np.array([m.sample_rate for m in msgs], dtype=np.float64),
        voltage=voltage,
        position=np.array([[m.position.x, m.position.y, m.position.z] for m in msgs],
                          dtype=np.float64).reshape(n, 3),
        position_cov=np.array([np.asarray(m.position_covariance, np.float64) for m in msgs],
                              dtype=np.float64).reshape(n, 3, 3),
        direction=np.array([[m.direction.x, m.direction.y, m.direction.z] for m in msgs],
                           dtype=np.float64).reshape(n, 3),
        direction_cov=np.array([np.asarray(m.direction_covariance, np.float64) for m in msgs],
                               dtype=np.float64).reshape(n, 3, 3),
    )


def make_raw(frame_id: str, stamp_ns: int, seq: int, scan_id: int, sample_rate: float,
             voltage: np.ndarray, position: np.ndarray, position_cov: np.ndarray,
             direction: np.ndarray, direction_cov: np.ndarray) -> Any:
    """One ``dmdsm_msgs/RawScan`` (rclpy message) from arrays (SI units, frame {B})."""
    from dmdsm_msgs.msg import RawScan

    msg = RawScan()
    msg.header.frame_id = frame_id
    ns_to_stamp(stamp_ns, msg.header.stamp)
    msg.seq = int(seq)
    msg.scan_id = int(scan_id)
    msg.sample_rate = float(sample_rate)
    msg.voltage = array.array('f', np.ascontiguousarray(voltage, dtype=np.float32).tobytes())
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in position)
    msg.position_covariance = np.asarray(position_cov, dtype=np.float64).reshape(9)
    msg.direction.x, msg.direction.y, msg.direction.z = (float(v) for v in direction)
    msg.direction_covariance = np.asarray(direction_cov, dtype=np.float64).reshape(9)
    return msg


def raw_cdr(frame_id: str, stamp_ns: int, seq: int, scan_id: int, sample_rate: float,
            voltage: np.ndarray, position: np.ndarray, position_cov: np.ndarray,
            direction: np.ndarray, direction_cov: np.ndarray) -> bytes:
    """The serialised ``dmdsm_msgs/RawScan`` of :func:`make_raw`'s arguments, as
    ``rclpy.serialization.serialize_message(make_raw(...))`` writes it (CDR little endian,
    XCDR1 alignment counted after the 4-byte encapsulation header), without building the
    message: what the driver publishes (a RawScan object plus its serialisation took ~0.13 ms
    per pulse, this ~0.02 ms)."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    name = frame_id.encode() + b'\0'
    head = struct.pack('<iII', sec, nsec, len(name)) + name
    at = len(head)
    head += b'\0' * (-at % 8)  # seq is 8-aligned
    v = np.ascontiguousarray(voltage, dtype='<f4')
    mid = struct.pack('<QI4xdI', int(seq), int(scan_id), float(sample_rate), v.size)
    at = len(head) + len(mid) + 4 * v.size
    tail = (b'\0' * (-at % 8)
            + np.concatenate([np.asarray(position, '<f8').reshape(3),
                              np.asarray(position_cov, '<f8').reshape(9),
                              np.asarray(direction, '<f8').reshape(3),
                              np.asarray(direction_cov, '<f8').reshape(9)]).tobytes())
    return b''.join((b'\0\1\0\0', head, mid, v.tobytes(), tail))


class Stamp(NamedTuple):
    """builtin_interfaces/Time of a :class:`RawScanView`."""

    sec: int
    nanosec: int


class Header(NamedTuple):
    """std_msgs/Header of a :class:`RawScanView`."""

    stamp: Stamp
    frame_id: str


class Vector(NamedTuple):
    """geometry_msgs/Point or Vector3 of a :class:`RawScanView` [m or 1]."""

    x: float
    y: float
    z: float


class RawScanView(NamedTuple):
    """A ``dmdsm_msgs/RawScan`` read from its CDR bytes (:func:`raw_from_cdr`), with the
    message's attribute names, so every function that reads a RawScan reads it too.
    ``voltage`` and the covariances are read-only numpy views into ``data``."""

    header: Header
    seq: int
    scan_id: int
    sample_rate: float
    voltage: np.ndarray            # (M,) float32 [V]
    position: Vector               # {B} [m]
    position_covariance: np.ndarray  # (9,) row-major [m^2]
    direction: Vector
    direction_covariance: np.ndarray  # (9,)
    data: bytes                    # the CDR bytes (what a raw publisher sends on)


#: CDR encapsulation identifiers (XCDR1 plain CDR) -> struct / numpy byte order
_ENCAPSULATION = {b'\x00\x01': '<', b'\x00\x00': '>'}
#: after the voltage: position, its covariance, direction, its covariance (float64)
_TAIL_DOUBLES = 3 + 9 + 3 + 9


def raw_from_cdr(data: bytes) -> RawScanView:
    """Decode one serialised RawScan (what a ``raw=True`` subscription or a bag gives).

    The layout :func:`raw_cdr` writes and rclpy's serialiser produces: plain CDR (XCDR1),
    either byte order, alignment counted after the 4-byte encapsulation header. Costs a
    few microseconds: no message object, the samples are not copied (rclpy's
    deserialisation into a RawScan took 0.035-0.1 ms per pulse). Trailing bytes (padding)
    are ignored, as rclpy does.

    Raises:
        ValueError: the bytes are not a RawScan of this layout (too short, another
            encapsulation, a frame_id that is not NUL-terminated UTF-8), with the reason.
    """
    data = bytes(data) if not isinstance(data, bytes) else data
    order = _ENCAPSULATION.get(data[:2])
    if order is None:
        raise ValueError(f'RawScan CDR: unsupported encapsulation {data[:2].hex() or "(none)"}'
                         ' (plain CDR 0001 / 0000 expected)')
    try:
        sec, nsec, n = struct.unpack_from(order + 'iII', data, 4)
        at = 16
        if n == 0 or at + n > len(data) or data[at + n - 1] != 0:
            raise ValueError(f'RawScan CDR: frame_id of {n} bytes does not fit or is not '
                             'NUL-terminated')
        frame_id = data[at:at + n - 1].decode('utf-8')
        at += n
        at += -(at - 4) % 8
        seq, scan_id, sample_rate, m = struct.unpack_from(order + 'QI4xdI', data, at)
        at += 28  # struct.calcsize('<QI4xdI')
        tail = at + 4 * m
        tail += -(tail - 4) % 8
        if tail + 8 * _TAIL_DOUBLES > len(data):
            raise ValueError(f'RawScan CDR: {len(data)} bytes, too short for {m} samples')
    except struct.error as exc:
        raise ValueError(f'RawScan CDR: truncated ({len(data)} bytes): {exc}') from None
    except UnicodeDecodeError as exc:
        raise ValueError(f'RawScan CDR: frame_id is not UTF-8: {exc}') from None
    voltage = np.frombuffer(data, dtype=order + 'f4', count=m, offset=at)
    d = np.frombuffer(data, dtype=order + 'f8', count=_TAIL_DOUBLES, offset=tail)
    p, v = d[0:3].tolist(), d[12:15].tolist()
    return RawScanView(Header(Stamp(sec, nsec), frame_id), seq, scan_id, sample_rate, voltage,
                       Vector(*p), d[3:12], Vector(*v), d[15:24], data)


def read_raws(blobs: list[bytes], reject: Any) -> list[RawScanView]:
    """:func:`raw_from_cdr` of each of ``blobs`` in order; the bytes that are no RawScan are
    left out and handed to ``reject(reason)`` (a node's ``diag.reject`` partial)."""
    out = []
    for data in blobs:
        try:
            out.append(raw_from_cdr(data))
        except ValueError as exc:
            reject(str(exc))
    return out


def batch_to_raw(batch: Any) -> list[Any]:
    """RawScan messages of a simulator PulseBatch (measured pose, as a rig would report)."""
    return [make_raw(batch.frame_id, int(batch.stamp_ns[i]), int(batch.seq[i]),
                     int(batch.scan_id[i]), batch.sample_rate, batch.voltage[i],
                     batch.position[i], batch.position_cov[i], batch.direction[i],
                     batch.direction_cov[i]) for i in range(len(batch))]


def batch_to_truth(batch: Any) -> list[Any]:
    """GroundTruth messages of a simulator PulseBatch."""
    from dmdsm_msgs.msg import GroundTruth

    out = []
    names = batch.class_names
    for i in range(len(batch)):
        msg = GroundTruth()
        msg.header.frame_id = batch.frame_id
        ns_to_stamp(int(batch.stamp_ns[i]), msg.header.stamp)
        msg.seq = int(batch.seq[i])
        sp = batch.surface_point[i]
        msg.surface_point.x, msg.surface_point.y, msg.surface_point.z = (float(v) for v in sp)
        msg.hit = bool(batch.hit[i])
        msg.label = int(batch.label[i])
        msg.label_name = names[int(batch.label[i])] if batch.hit[i] else ''
        msg.tof_oa = float(batch.tof_oa[i])
        msg.tof_us = float(batch.tof_us[i])
        msg.distance = float(batch.distance[i])
        msg.in_range = bool(batch.in_range[i])
        msg.scan_id = int(batch.scan_id[i])
        out.append(msg)
    return out


@dataclass
class TruthArrays:
    """Ground truth of N pulses."""

    seq: np.ndarray            # (N,) uint64
    surface_point: np.ndarray  # (N, 3) [m], NaN where no hit
    hit: np.ndarray            # (N,) bool
    label: np.ndarray          # (N,) uint32
    label_name: list[str]
    tof_oa: np.ndarray         # (N,) s
    tof_us: np.ndarray         # (N,) s
    in_range: np.ndarray       # (N,) bool


def truth_to_arrays(msgs: list[Any]) -> TruthArrays:
    """Stack GroundTruth messages (rclpy or rosbags objects) into arrays."""
    n = len(msgs)
    return TruthArrays(
        seq=np.array([m.seq for m in msgs], dtype=np.uint64),
        surface_point=np.array([[m.surface_point.x, m.surface_point.y, m.surface_point.z]
                                for m in msgs], dtype=np.float64).reshape(n, 3),
        hit=np.array([m.hit for m in msgs], dtype=bool),
        label=np.array([m.label for m in msgs], dtype=np.uint32),
        label_name=[m.label_name for m in msgs],
        tof_oa=np.array([m.tof_oa for m in msgs], dtype=np.float64),
        tof_us=np.array([m.tof_us for m in msgs], dtype=np.float64),
        in_range=np.array([getattr(m, 'in_range', True) for m in msgs], dtype=bool),
    )
