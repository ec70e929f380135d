"""PointCloud2 <-> numpy structured arrays.

`sensor_msgs_py` is not published as a wheel, so this module carries the small amount of
logic it has: the mapping between a PointField list and a numpy dtype with explicit offsets
and ``itemsize == point_step``, ``row_step = point_step * width``, byte order
(``is_bigendian``), fields with ``count > 1`` (numpy sub-arrays) and the fast byte assignment
(never element by element).

Decoding works on any object with the PointCloud2 attributes (rclpy messages and rosbags
messages alike); encoding builds ``sensor_msgs.msg.PointCloud2`` unless another message class
is given. Nothing here imports rclpy.
"""

from __future__ import annotations

import array
import functools
import struct
import sys
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

# sensor_msgs/PointField datatype constants.
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)

_TYPE_TO_NUMPY: dict[int, np.dtype] = {
    INT8: np.dtype(np.int8),
    UINT8: np.dtype(np.uint8),
    INT16: np.dtype(np.int16),
    UINT16: np.dtype(np.uint16),
    INT32: np.dtype(np.int32),
    UINT32: np.dtype(np.uint32),
    FLOAT32: np.dtype(np.float32),
    FLOAT64: np.dtype(np.float64),
}
_NUMPY_TO_TYPE: dict[str, int] = {dt.str[1:]: t for t, dt in _TYPE_TO_NUMPY.items()}


class PointCloudError(ValueError):
    """A PointCloud2 whose layout is inconsistent (overlapping fields, short data, ...)."""


def _field_attrs(field: Any) -> tuple[str, int, int, int]:
    return str(field.name), int(field.offset), int(field.datatype), int(field.count)


def fields_to_dtype(
    fields: Sequence[Any], point_step: int, is_bigendian: bool = False
) -> np.dtype:
    """Build the numpy dtype of one point from a PointField list.

    Args:
        fields: objects with ``name``, ``offset`` [bytes], ``datatype`` and ``count``.
        point_step: bytes per point; becomes the dtype's itemsize (trailing padding kept).
        is_bigendian: byte order of the data.

    Raises:
        PointCloudError: unknown datatype, a field beyond point_step, duplicate names or
            overlapping fields.
    """
    return _dtype_of(tuple(_field_attrs(f) for f in fields), int(point_step), bool(is_bigendian))


@functools.lru_cache(maxsize=256)
def _dtype_of(attrs: tuple[tuple[str, int, int, int], ...], point_step: int,
              is_bigendian: bool) -> np.dtype:
    """fields_to_dtype on the fields' (name, offset, datatype, count); cached, since a topic
    carries one layout and building the dtype costs more than decoding a small cloud."""
    order = '>' if is_bigendian else '<'
    names, formats, offsets = [], [], []
    spans: list[tuple[int, int, str]] = []
    for name, offset, datatype, count in attrs:
        if datatype not in _TYPE_TO_NUMPY:
            raise PointCloudError(f'field {name!r}: unknown PointField datatype {datatype}')
        count = max(count, 1)  # count 0 is used by some publishers to mean 1
        base = _TYPE_TO_NUMPY[datatype].newbyteorder(order)
        if offset < 0 or offset + count * base.itemsize > point_step:  # before numpy sees it
            raise PointCloudError(f'field {name!r} ({count} x {base.itemsize} bytes at offset '
                                  f'{offset}) reaches beyond point_step {point_step}')
        fmt = base if count == 1 else np.dtype((base, (count,)))
        end = offset + fmt.itemsize
        if name in names:
            raise PointCloudError(f'duplicate field name {name!r}')
        spans.append((offset, end, name))
        names.append(name)
        formats.append(fmt)
        offsets.append(offset)
    spans.sort()
    for (_, end_a, name_a), (start_b, _, name_b) in zip(spans, spans[1:]):
        if start_b < end_a:
            raise PointCloudError(f'fields {name_a!r} and {name_b!r} overlap')
    return np.dtype(
        {'names': names, 'formats': formats, 'offsets': offsets, 'itemsize': point_step})


def dtype_to_fields(dtype: np.dtype, field_cls: Any = None) -> list[Any]:
    """PointField list for a structured dtype (offsets and counts taken from the dtype).

    Args:
        dtype: structured dtype; each field a scalar or a 1-D sub-array of a PointField type.
        field_cls: message class to build; defaults to ``sensor_msgs.msg.PointField``.
    """
    if field_cls is None:
        from sensor_msgs.msg import PointField as field_cls  # noqa: N813
    return [field_cls(name=name, offset=offset, datatype=datatype, count=count)
            for name, offset, datatype, count in _field_attrs_of(dtype)]


@functools.lru_cache(maxsize=256)
def _field_attrs_of(dtype: np.dtype) -> tuple[tuple[str, int, int, int], ...]:
    """(name, offset, datatype, count) of every field of a structured dtype (cached)."""
    if dtype.names is None:
        raise PointCloudError('a point cloud needs a structured dtype with named fields')
    out = []
    for name in dtype.names:
        fdt, offset = dtype.fields[name][:2]
        count = 1
        if fdt.subdtype is not None:
            fdt, shape = fdt.subdtype
            if len(shape) != 1:
                raise PointCloudError(f'field {name!r}: only 1-D sub-arrays are supported')
            count = int(shape[0])
        key = fdt.str[1:]
        if key not in _NUMPY_TO_TYPE:
            raise PointCloudError(f'field {name!r}: dtype {fdt} has no PointField datatype')
        out.append((name, int(offset), _NUMPY_TO_TYPE[key], count))
    return tuple(out)


def to_array(msg: Any, keep_organized: bool = False) -> np.ndarray:
    """Decode a PointCloud2 into a structured array (a view on a copy of its data).

    Args:
        msg: a PointCloud2 (rclpy or rosbags message).
        keep_organized: return shape (height, width) instead of (height * width,).

    Returns:
        Structured array with one field per PointField, in the message's byte order.
        Padding bytes between rows (``row_step > point_step * width``) are skipped.

    Raises:
        PointCloudError: any layout the data cannot be read with (never a bare numpy error).
    """
    try:
        return _to_array(msg, keep_organized)
    except PointCloudError:
        raise
    except (ValueError, TypeError, OverflowError, MemoryError) as exc:
        raise PointCloudError(f'unreadable PointCloud2 layout: {exc}') from exc


def _to_array(msg: Any, keep_organized: bool) -> np.ndarray:
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    dtype = fields_to_dtype(msg.fields, point_step, bool(msg.is_bigendian))
    raw = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray)
                        else msg.data.tobytes(), dtype=np.uint8)
    if height * width == 0:
        out = np.zeros(0, dtype=dtype)
        return out.reshape(height, width) if keep_organized else out
    if point_step <= 0:
        raise PointCloudError(f'point_step {point_step} with {height * width} points')
    if row_step < point_step * width:
        raise PointCloudError(f'row_step {row_step} < point_step {point_step} * width {width}')
    if raw.size < row_step * (height - 1) + point_step * width:
        raise PointCloudError(
            f'data holds {raw.size} bytes, layout needs {row_step * height}')
    if row_step == point_step * width:
        # copy the bytes, then view: a copy of the structured view need not copy the padding
        # between fields, and the round trip is meant to be bit-exact
        out = raw[: row_step * height].copy().view(dtype)
    else:
        rows = np.lib.stride_tricks.as_strided(
            raw, shape=(height, point_step * width), strides=(row_step, 1))
        out = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    return out.reshape(height, width) if keep_organized else out


def _layout(points: np.ndarray, is_dense: bool | None) -> tuple[int, int, bool, bool]:
    """(height, width, is_bigendian, is_dense) of the cloud of a structured array."""
    if points.ndim == 1:
        height, width = 1, points.shape[0]
    elif points.ndim == 2:
        height, width = points.shape
    else:
        raise PointCloudError('points must be 1-D or 2-D')
    is_bigendian = _big_endian(points.dtype)
    if is_dense is None:
        is_dense = bool(_finite_rows(points.reshape(-1)).all())
    return int(height), int(width), is_bigendian, bool(is_dense)


@functools.lru_cache(maxsize=256)
def _big_endian(dtype: np.dtype) -> bool:
    """Whether the fields of ``dtype`` are big endian (they must share one byte order)."""
    native = '>' if sys.byteorder == 'big' else '<'
    endian = {native if b == '=' else b
              for b in (dtype.fields[n][0].base.byteorder for n in dtype.names or ())
              if b != '|'}
    if len(endian) > 1:
        raise PointCloudError('all fields must share one byte order')
    return endian == {'>'}


def _finite_rows(points: np.ndarray) -> np.ndarray:
    """Per point of a 1-D structured array: every float field finite (bool array)."""
    dtype = points.dtype
    ok = np.ones(len(points), bool)
    raw = np.ascontiguousarray(points).view(np.uint8).reshape(-1, dtype.itemsize)
    for base, cols in _float_columns(dtype):
        ok &= np.isfinite(raw[:, cols].copy().view(base)).all(axis=1)
    return ok


def dense_flags(parts: Sequence[np.ndarray], dtype: np.dtype) -> list[bool]:
    """``is_dense`` of each 1-D structured array in ``parts`` (all of ``dtype``), in one pass
    over their concatenation: what :func:`to_cdr` would compute per part, for a caller that
    serialises many small clouds (an empty part is dense)."""
    if not parts:
        return []
    bad = np.concatenate([[0], np.cumsum(~_finite_rows(concat_rows(parts, dtype)))])
    ends = np.cumsum([len(p) for p in parts])
    starts = np.concatenate([[0], ends[:-1]])
    return (bad[ends] == bad[starts]).tolist()  # no non-finite row between start and end


@functools.lru_cache(maxsize=256)
def _float_columns(dtype: np.dtype) -> tuple[tuple[np.dtype, np.ndarray], ...]:
    """Per float type of ``dtype``: the byte columns of a point holding its values, so a
    finiteness check is one gather instead of one pass per field (cached per layout)."""
    cols: dict[np.dtype, list[int]] = {}
    for name in dtype.names or ():
        fdt, offset = dtype.fields[name][:2]
        base = fdt.base
        if base.kind == 'f':
            n = int(np.prod(fdt.shape)) if fdt.shape else 1
            cols.setdefault(base, []).extend(range(offset, offset + n * base.itemsize))
    return tuple((base, np.array(c, dtype=np.intp)) for base, c in cols.items())


def from_array(
    points: np.ndarray,
    frame_id: str = '',
    stamp: Any = None,
    *,
    is_dense: bool | None = None,
    msg_cls: Any = None,
) -> Any:
    """Build a PointCloud2 from a structured array.

    Args:
        points: structured array, shape (n,) for an unorganised or (h, w) for an organised
            cloud. Its dtype (offsets, itemsize, byte order of the fields) is kept as is.
        frame_id: header.frame_id.
        stamp: header.stamp (a builtin_interfaces Time); default zero.
        is_dense: default True iff no float field holds NaN/Inf.
        msg_cls: PointCloud2 class to build; default ``sensor_msgs.msg.PointCloud2``.
    """
    if msg_cls is None:
        from sensor_msgs.msg import PointCloud2 as msg_cls  # noqa: N813
    from sensor_msgs.msg import PointField

    height, width, is_bigendian, is_dense = _layout(points, is_dense)
    msg = msg_cls()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = height, width
    msg.fields = dtype_to_fields(points.dtype, PointField)
    msg.is_bigendian = is_bigendian
    msg.point_step = int(points.dtype.itemsize)
    msg.row_step = int(points.dtype.itemsize * width)
    msg.is_dense = is_dense
    msg.data = array.array('B', np.ascontiguousarray(points).tobytes())
    return msg


class CloudField(NamedTuple):
    """A PointField as decoded from CDR."""

    name: str
    offset: int
    datatype: int
    count: int


class CloudHeader(NamedTuple):
    """std_msgs/Header as decoded from CDR (``stamp`` is a builtin_interfaces Time)."""

    stamp: Any
    frame_id: str


class CloudCDR(NamedTuple):
    """A PointCloud2 decoded from its serialised bytes by :func:`from_cdr`: the attributes
    :func:`to_array` and the nodes read, without building an rclpy message (whose
    conversion makes one Python PointField per field and per message)."""

    header: CloudHeader
    height: int
    width: int
    fields: tuple[CloudField, ...]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: bytes
    is_dense: bool


class _CdrIn:
    """Little-endian CDR reader with bounds checks (alignment from the body start)."""

    def __init__(self, data: bytes) -> None:
        self.buf = memoryview(data)
        self.at = 4  # after the encapsulation header

    def take(self, fmt: str, align: int) -> tuple:
        self.at += -(self.at - 4) % align
        try:
            out = struct.unpack_from(fmt, self.buf, self.at)
        except struct.error:
            raise PointCloudError(f'truncated PointCloud2 CDR at byte {self.at}') from None
        self.at += struct.calcsize(fmt)
        return out

    def octets(self) -> bytes:
        (n,) = self.take('<I', 4)
        if self.at + n > len(self.buf):
            raise PointCloudError(f'PointCloud2 CDR: {n} bytes claimed at {self.at}, '
                                  f'{len(self.buf) - self.at} left')
        out = bytes(self.buf[self.at:self.at + n])
        self.at += n
        return out

    def string(self) -> str:
        raw = self.octets()
        if not raw or raw[-1] != 0:
            raise PointCloudError('PointCloud2 CDR: a string without its terminating NUL')
        try:
            return raw[:-1].decode('utf-8')
        except UnicodeDecodeError as exc:
            raise PointCloudError(f'PointCloud2 CDR: a string is not UTF-8 ({exc})') from None


#: the CDR of more fields than this is refused (a corrupt count, not a real cloud)
_MAX_CDR_FIELDS = 1024


def from_cdr(data: bytes) -> CloudCDR:
    """Decode serialised ``sensor_msgs/msg/PointCloud2`` bytes (as a ``raw=True``
    subscription delivers them; little-endian CDR) into a :class:`CloudCDR`, which
    :func:`to_array` accepts like a message. Malformed bytes raise PointCloudError."""
    from builtin_interfaces.msg import Time

    if not isinstance(data, bytes):
        data = bytes(data)
    if len(data) < 4 or data[:2] != b'\0\1':
        raise PointCloudError('not little-endian CDR (encapsulation header '
                              f'{bytes(data[:4])!r})')
    r = _CdrIn(data)
    sec, nanosec = r.take('<iI', 4)
    frame_id = r.string()
    height, width, n_fields = r.take('<III', 4)
    if n_fields > _MAX_CDR_FIELDS:
        raise PointCloudError(f'PointCloud2 CDR claims {n_fields} fields')
    known = _FIELD_BLOCKS.find(data, r.at, n_fields)
    if known is None:
        start, parsed = r.at, []
        for _ in range(n_fields):
            name = r.string()
            offset, datatype = r.take('<IB', 4)
            (count,) = r.take('<I', 4)
            parsed.append(CloudField(name, offset, datatype, count))
        fields = tuple(parsed)
        _FIELD_BLOCKS.add(bytes(r.buf[start:r.at]), n_fields, fields)
    else:
        fields, size = known
        r.at += size
    (is_bigendian,) = r.take('<?', 1)
    point_step, row_step = r.take('<II', 4)
    payload = r.octets()
    (is_dense,) = r.take('<?', 1)
    return CloudCDR(CloudHeader(Time(sec=sec, nanosec=nanosec), frame_id), height, width,
                    fields, is_bigendian, point_step, row_step, payload, is_dense)


class _FieldBlocks:
    """PointField sequences decoded before, as (n_fields, their CDR bytes, fields). A
    stream's clouds all carry the same fields, whose parse (a few struct calls per field) was
    70 % of from_cdr; a byte comparison now finds them (the block always starts 4-aligned, so
    the same bytes always decode to the same fields). ``entries`` is replaced, never
    mutated, so that decoding threads need no lock; at most ``limit`` layouts are kept."""

    def __init__(self, limit: int = 32) -> None:
        self.limit = limit
        self.entries: tuple[tuple[int, bytes, tuple[CloudField, ...]], ...] = ()

    def find(self, data: bytes, at: int, n_fields: int
             ) -> tuple[tuple[CloudField, ...], int] | None:
        """The fields and their block's length in bytes if ``data`` holds a known block at
        ``at``, else None."""
        for n, block, fields in self.entries:
            if n == n_fields and data.startswith(block, at):
                return fields, len(block)
        return None

    def add(self, block: bytes, n_fields: int, fields: tuple[CloudField, ...]) -> None:
        if len(self.entries) < self.limit:
            self.entries = (*self.entries, (n_fields, block, fields))


_FIELD_BLOCKS = _FieldBlocks()


def _cdr_string(text: str, at: int) -> bytes:
    """A CDR string (uint32 length with the NUL, bytes, NUL) starting at body offset ``at``
    (a multiple of 4), padded so that the next field starts 4-aligned."""
    raw = text.encode('utf-8') + b'\0'
    pad = -(at + 4 + len(raw)) % 4
    return struct.pack('<I', len(raw)) + raw + b'\0' * pad


@functools.lru_cache(maxsize=256)
def _cdr_fields(dtype: np.dtype) -> bytes:
    """The CDR of a PointField sequence for ``dtype``, assuming it starts 4-aligned."""
    out = [struct.pack('<I', len(_field_attrs_of(dtype)))]
    at = 4
    for name, offset, datatype, count in _field_attrs_of(dtype):
        part = _cdr_string(name, at) + struct.pack('<IB', offset, datatype)
        part += b'\0' * (-(at + len(part)) % 4) + struct.pack('<I', count)
        out.append(part)
        at += len(part)
    return b''.join(out)


def to_cdr(points: np.ndarray, frame_id: str = '', stamp: Any = None, *,
           is_dense: bool | None = None) -> bytes:
    """The serialised ``sensor_msgs/msg/PointCloud2`` that ``from_array`` would build, as
    ``rclpy.serialization.serialize_message`` writes it (CDR little endian, XCDR1 alignment),
    without building the message: for writing bags and publishing serialised messages.
    ``stamp``: anything with ``sec`` and ``nanosec`` (default zero)."""
    height, width, is_bigendian, is_dense = _layout(points, is_dense)
    sec, nanosec = (0, 0) if stamp is None else (int(stamp.sec), int(stamp.nanosec))
    head = struct.pack('<4siI', b'\0\1\0\0', sec, nanosec) + _cdr_string(frame_id, 8)
    step = int(points.dtype.itemsize)
    data = np.ascontiguousarray(points).tobytes()
    # after the header everything up to ``data`` is 4-byte units, so alignment is static
    return b''.join((head, struct.pack('<II', height, width), _cdr_fields(points.dtype),
                     struct.pack('<B3xIII', is_bigendian, step, step * width, len(data)),
                     data, struct.pack('<B', is_dense)))


def make_dtype(fields: Sequence[tuple[str, Any] | tuple[str, Any, int]],
               align: int = 1) -> np.dtype:
    """Packed little-endian structured dtype from ``(name, numpy type[, count])`` tuples.

    Args:
        fields: in order; a count > 1 makes a sub-array field.
        align: round point_step up to a multiple of this (e.g. 4 or 8); default packed.
    """
    names, formats, offsets = [], [], []
    offset = 0
    for spec in fields:
        name, typ = spec[0], np.dtype(spec[1]).newbyteorder('<')
        count = spec[2] if len(spec) > 2 else 1
        fmt = typ if count == 1 else np.dtype((typ, (count,)))
        names.append(name)
        formats.append(fmt)
        offsets.append(offset)
        offset += fmt.itemsize
    itemsize = -(-offset // align) * align
    return np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                     'itemsize': itemsize})


def concat_rows(parts: Sequence[np.ndarray], dtype: np.dtype) -> np.ndarray:
    """``np.concatenate`` of 1-D structured arrays, without numpy's structured-dtype
    promotion when every part has ``dtype`` (numpy 2 promotes pairwise in Python, about 46 us
    per part: 1.8 s of a 10 000-pulse ``dmdsm process``). Parts of another dtype fall back to
    ``np.concatenate``; no parts give an empty array of ``dtype``."""
    if not parts:
        return np.zeros(0, dtype)
    if any(p.dtype != dtype for p in parts):
        return np.concatenate(parts)
    void = np.dtype((np.void, dtype.itemsize))
    return np.concatenate([np.ascontiguousarray(p).reshape(-1).view(void)
                           for p in parts]).view(dtype)


COV_FIELDS = ('cov_xx', 'cov_xy', 'cov_xz', 'cov_yy', 'cov_yz', 'cov_zz')

# What a covariance must satisfy to enter the graph (tof's RawScan check, the driver's pose
# check): one definition, so that what one stage accepts the next never refuses.
#: asymmetry allowed, relative to the largest absolute entry
COV_SYM_TOL = 1e-9
#: most negative eigenvalue allowed, relative to the largest absolute entry
COV_PSD_TOL = 1e-9
#: largest absolute entry: a point's covariance built from it (eq. 4: pose part + direction
#: part + sigma_range^2 v v^T, each far smaller) stays finite in the FLOAT32 cloud fields, and
#: the symmetrised matrix and its eigenvalues in float64 (larger: inf in the cloud downstream)
COV_ENTRY_MAX = float(np.finfo(np.float32).max) / 8
#: largest | |v| - 1 | of a unit beam direction
UNIT_TOL = 1e-3
_COV_INDEX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def pack_covariance(points: np.ndarray, cov: np.ndarray) -> None:
    """Write the upper triangle of ``cov`` (n, 3, 3) [m^2] into the cov_* fields of points."""
    for name, (i, j) in zip(COV_FIELDS, _COV_INDEX):
        points[name] = cov[:, i, j]


def unpack_covariance(points: np.ndarray) -> np.ndarray:
    """Symmetric (n, 3, 3) covariance [m^2] from the cov_* fields of a decoded cloud."""
    cov = np.empty((points.shape[0], 3, 3), dtype=np.float64)
    for name, (i, j) in zip(COV_FIELDS, _COV_INDEX):
        cov[:, i, j] = points[name]
        cov[:, j, i] = points[name]
    return cov


def xyz(points: np.ndarray) -> np.ndarray:
    """(n, 3) float64 positions [m] from the x, y, z fields."""
    return np.stack([points['x'], points['y'], points['z']], axis=-1).astype(np.float64)
