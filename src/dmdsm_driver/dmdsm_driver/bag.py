"""The one rosbag2 / MCAP module of dmdsm (rosbags), used by `simulate`, the recorder, the
player and `process`.

Bags are rosbag2 directories (``metadata.yaml`` + one ``.mcap`` file, or ``<bag>.mcap``,
``<bag>_1.mcap``, ... once a writer splits them by size or duration), version 9, MCAP storage
with zstd-compressed chunks (``BagWriter(compress=False)``: uncompressed, what recorder_node writes
by default), each topic with its offered QoS profiles recorded. Messages are
written and read as serialized CDR bytes, so that a recorder can store what a raw subscription
delivers and a player can publish it unchanged. Types are registered from the installed
``dmdsm_msgs`` .msg files (or the source tree when running uninstalled), so the RIHS01 hashes
match those of the build.

Crash safety and recovery (design):

* rosbags keeps the open chunk in memory and writes ``metadata.yaml`` and the MCAP summary and
  footer only at close. :meth:`BagWriter.flush` closes the pending chunk and flushes the file;
  the writer calls it when the pending chunk is older than ``flush_period_s`` (default 0.5 s)
  at the next write, and the recorder calls it from a timer as well, so a SIGKILL loses at most
  about a second of the stream.
* While the bag is open the writer keeps a *provisional* ``metadata.yaml`` (written when a
  topic is added and refreshed by an explicit flush, by the periodic ones at most every
  ``METADATA_PERIOD_S``; ``custom_data: {dmdsm.provisional: 'true'}``)
  so the topics, their offered QoS and RIHS01 type hashes survive a crash. ``close()``
  replaces it with the final one.
* A killed writer leaves an MCAP file without summary and footer (rosbags: "File end magic is
  invalid"). Reading never repairs silently: :class:`BagReader` raises a :class:`BagError`
  naming the problem and the fix. Recovery is explicit: :func:`recover` (``dmdsm recover BAG``,
  ``dmdsm play --recover``, ``BagReader(path, recover=True)``, each with a log line) truncates
  the file after the last complete chunk, rewrites that chunk's message indexes, and appends
  DataEnd, a full summary (schemas, channels, chunk indexes, statistics, summary offsets) and
  the footer, so the recovered file is as indexed as a cleanly closed one; then it regenerates
  ``metadata.yaml`` from the file (counts, times, QoS from the MCAP channels, type hashes from
  the provisional metadata or the typestore). Both rosbags' ``AnyReader`` and the ``mcap``
  reader read the result. A bag whose ``metadata.yaml`` is missing but whose MCAP file is
  complete is recovered the same way (only the metadata is written).
"""

from __future__ import annotations

import os
import struct
import time
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from io import BytesIO, StringIO
from pathlib import Path
from typing import Any

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from ruamel.yaml import YAML

RAW_TOPIC = '/dmdsm/raw'
TRUTH_TOPIC = '/dmdsm/sim/truth'
CLASSES_TOPIC = '/dmdsm/sim/classes'
SCENE_TOPIC = '/dmdsm/sim/scene'
MSG_PACKAGE = 'dmdsm_msgs'
MSG_NAMES = ('RawScan', 'ClassSet', 'GroundTruth')


class BagError(RuntimeError):
    """A bag that cannot be read or written, with what to do about it."""


# -- types -------------------------------------------------------------------------------------
def _msg_dir() -> Path:
    try:
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory(MSG_PACKAGE)) / 'msg'
        if path.is_dir():
            return path
    except Exception:  # noqa: BLE001 - not installed: fall back to the source tree
        pass
    path = Path(__file__).resolve().parents[2] / MSG_PACKAGE / 'msg'
    if path.is_dir():
        return path
    raise BagError(f'cannot find the {MSG_PACKAGE} .msg files; run `make setup`')


@lru_cache(maxsize=1)
def typestore() -> Any:
    """rosbags typestore of ROS 2 Kilted plus the dmdsm_msgs types."""
    store = get_typestore(Stores.ROS2_KILTED)
    types: dict[str, Any] = {}
    for name in MSG_NAMES:
        text = (_msg_dir() / f'{name}.msg').read_text()
        types.update(get_types_from_msg(text, f'{MSG_PACKAGE}/msg/{name}'))
    store.register(types)
    return store


def serialize(msg: Any, msgtype: str) -> bytes:
    """CDR bytes of a rosbags message object."""
    return bytes(typestore().serialize_cdr(msg, msgtype))


def deserialize(data: bytes, msgtype: str) -> Any:
    """rosbags message object from CDR bytes (works for rclpy-serialized data too)."""
    return typestore().deserialize_cdr(data, msgtype)


# -- QoS ---------------------------------------------------------------------------------------
_ZERO = QosTime(sec=0, nsec=0)
_INFINITE = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)


def qos(reliable: bool = True, keep_all: bool = True, depth: int = 0,
        transient_local: bool = False) -> Qos:
    """An offered QoS profile for the bag metadata."""
    return Qos(
        history=QosHistory.KEEP_ALL if keep_all else QosHistory.KEEP_LAST,
        depth=depth,
        reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        durability=(QosDurability.TRANSIENT_LOCAL if transient_local
                    else QosDurability.VOLATILE),
        deadline=_INFINITE, lifespan=_INFINITE, liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INFINITE, avoid_ros_namespace_conventions=False)


RELIABLE_KEEP_ALL = qos()
LATCHED = qos(keep_all=False, depth=1, transient_local=True)


#: the periodic flushes refresh the provisional metadata.yaml at most this often [s]
METADATA_PERIOD_S = 5.0

#: zstd level of the chunks. RawScans are float32 noise: on the fixture bags level 1
#: compresses 2.2x faster than rosbags' default 3 (286 vs 128 MB/s) for nearly the same
#: ratio (1.081 vs 1.088); in a 1000 pulses/s live run zstd was half the recorder's CPU.
ZSTD_LEVEL = 1


def _zstd() -> Any:
    try:
        from compression import zstd  # type: ignore[import-not-found]
    except ImportError:
        from backports import zstd
    return zstd


# -- writing -----------------------------------------------------------------------------------
class BagWriter:
    """Write serialized messages into a new rosbag2 MCAP bag.

    Example::

        with BagWriter(path) as bag:
            bag.add_topic('/dmdsm/raw', 'dmdsm_msgs/msg/RawScan')
            bag.write('/dmdsm/raw', t_ns, cdr_bytes)
    """

    def __init__(self, path: Path | str, *, compress: bool = True,
                 flush_period_s: float = 0.5, max_file_bytes: int = 0,
                 max_file_duration_s: float = 0.0) -> None:
        if max_file_bytes < 0 or max_file_duration_s < 0:
            raise ValueError('max_file_bytes and max_file_duration_s must be >= 0 (0: no split)')
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'output bag {self.path} exists; remove it or choose another path')
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._compress = compress
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        if compress:
            zstd = _zstd()
            self._writer.storage.compressor = lambda data: zstd.compress(data, level=ZSTD_LEVEL)
        self._connections: dict[str, Any] = {}
        self._flush_period_s = flush_period_s
        self._pending_since: float | None = None
        self._metadata_at = 0.0  # monotonic time of the last provisional metadata.yaml
        self.counts: dict[str, int] = {}
        self._max_file_bytes = int(max_file_bytes)
        self._max_file_duration_ns = int(max_file_duration_s * 1e9)
        self._files: list[_FileMeta] = [_FileMeta(self._writer.storage.path.name)]
        self._qos_text: dict[int, str] = {}  # connection id -> its QoS as the channel stores it
        self._closed = False

    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Qos] | None = None,
                  msgdef: str | None = None, rihs01: str | None = None) -> None:
        """Register a topic once. With msgdef + rihs01 (from another bag) the type need not
        be known to the typestore."""
        if topic in self._connections:
            return
        qos_list = list(offered_qos) if offered_qos is not None else [RELIABLE_KEEP_ALL]
        if msgdef is not None and rihs01 is not None:
            conn = self._writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01=rihs01,
                                               offered_qos_profiles=qos_list)
        else:
            conn = self._writer.add_connection(topic, msgtype, typestore=typestore(),
                                               offered_qos_profiles=qos_list)
        self._connections[topic] = conn
        self._qos_text[conn.id] = _qos_text(qos_list)
        self.counts[topic] = 0
        self._write_provisional_metadata()

    @property
    def topics(self) -> list[str]:
        """Topics added so far."""
        return list(self._connections)

    def write(self, topic: str, t_ns: int, data: bytes) -> None:
        """Append one serialized message with log time ``t_ns`` [ns]."""
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(f'topic {topic!r} was not added to the bag')
        t_ns = int(t_ns)
        if self._split_due(t_ns):
            self.split()
        self._writer.write(conn, t_ns, data)
        self.counts[topic] += 1
        self._files[-1].note(t_ns)
        now = time.monotonic()
        if self._pending_since is None:
            self._pending_since = now
        elif now - self._pending_since >= self._flush_period_s:
            self.flush(metadata=None)

    def flush(self, metadata: bool | None = True) -> None:
        """Close the pending chunk and flush it to disk (survives a later SIGKILL).

        ``metadata``: refresh the provisional metadata.yaml (message counts, duration) too;
        ``None``: only if :data:`METADATA_PERIOD_S` has passed since the last refresh (the
        periodic flushes: a YAML dump costs ~20 ms, and what a crash needs from it, the
        topics and their QoS and hashes, is written whenever a topic is added)."""
        storage = self._writer.storage
        if storage is not None and storage.chunk.bio.tell() > 0:
            storage.close_chunk()
            storage.bio.flush()
            if metadata or (metadata is None and time.monotonic() - self._metadata_at
                            >= METADATA_PERIOD_S):
                self._write_provisional_metadata()
        self._pending_since = None

    @property
    def files(self) -> list[str]:
        """The bag's .mcap file names so far, in order (more than one once split)."""
        return [f.name for f in self._files]

    def _split_due(self, t_ns: int) -> bool:
        """Whether the next message opens a new file: the current one holds messages and
        its chunks on disk reached ``max_file_bytes`` (so a file ends up to one chunk, <= 1 MiB
        or one flush period of data, above it) or it spans ``max_file_duration_s`` of log
        time with this message."""
        current = self._files[-1]
        if not current.count:
            return False
        if self._max_file_bytes and self._writer.storage.bio.tell() >= self._max_file_bytes:
            return True
        return bool(self._max_file_duration_ns
                    and t_ns - current.start_ns >= self._max_file_duration_ns)

    def split(self) -> None:
        """Close the current .mcap file (summary and footer: readable alone) and go on in a
        new one, ``<bag>_<n>.mcap``, with the same schemas and channels (the ids the
        connections have). The writer's chunk index is per file, so what it holds in memory
        stays bounded however long the recording (rosbag2's ``--max-bag-size``)."""
        w = self._writer
        old = w.storage
        if self._closed or old is None:
            return
        old.close(9, self._metadata_text(provisional=False))
        name = f'{self.path.name}_{len(self._files)}.mcap'
        new = _McapFile(self.path / name, old.compression, old.compressor)
        added: set[str] = set()
        for conn in w.connections:
            if conn.msgtype not in added:
                new.add_msgtype(conn)
                added.add(conn.msgtype)
            new.add_connection(conn, self._qos_text[conn.id])
        w.storage = new
        self._files.append(_FileMeta(name))
        self._pending_since = None
        self._write_provisional_metadata()

    def _metadata_text(self, provisional: bool) -> str:
        w = self._writer
        topics = [_TopicMeta(c.topic, c.msgtype, c.ext.serialization_format,
                             list(c.ext.offered_qos_profiles), c.digest, w.counts[c.id])
                  for c in w.connections]
        return _metadata_text(self._files, topics,
                              {PROVISIONAL_KEY: 'true'} if provisional else None)

    def _write_provisional_metadata(self) -> None:
        """metadata.yaml of what was written so far, marked provisional (see module doc)."""
        if self._closed or self._writer.storage is None:
            return
        _atomic_write(self.path / 'metadata.yaml', self._metadata_text(provisional=True))
        self._metadata_at = time.monotonic()

    def close(self) -> None:
        """Write the summary and metadata.yaml. Safe to call twice."""
        if not self._closed:
            self._closed = True
            self._writer.close()
            if len(self._files) > 1:  # rosbags' own metadata.yaml names only the last file
                _atomic_write(self.path / 'metadata.yaml', self._metadata_text(False))

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# -- metadata.yaml ----------------------------------------------------------------------------
PROVISIONAL_KEY = 'dmdsm.provisional'


@dataclass
class _FileMeta:
    """One .mcap file of a bag: its name, log-time span [ns] and message count."""

    name: str
    start_ns: int = 0
    end_ns: int = 0
    count: int = 0

    def note(self, t_ns: int) -> None:
        if not self.count:
            self.start_ns = self.end_ns = t_ns
        else:
            self.start_ns, self.end_ns = min(self.start_ns, t_ns), max(self.end_ns, t_ns)
        self.count += 1


class _McapFile(McapWriter):
    """rosbags' MCAP storage writer on a file name of our choosing (rosbags names the one
    file of a bag after its directory; split files need others)."""

    def __init__(self, file: Path, compression: str, compressor: Callable[[bytes], bytes]
                 ) -> None:
        class _Target:  # McapWriter opens `path / f'{path.name}.mcap'`
            name = file.stem

            def __truediv__(self, _name: str) -> Path:
                return file

        super().__init__(_Target(), CompressionMode.NONE)  # type: ignore[arg-type]
        self.compression, self.compressor = compression, compressor


def _qos_text(profiles: Sequence[Qos]) -> str:
    """Offered QoS profiles as rosbags' Writer stores them in an MCAP channel (version 9)."""
    dumped = dump_qos_v9(list(profiles))
    if isinstance(dumped, str):
        return dumped
    out = StringIO()
    _yaml().dump(dumped, out)
    return out.getvalue().strip()


@dataclass
class _TopicMeta:
    topic: str
    msgtype: str
    serialization_format: str
    offered_qos: list[Qos]
    digest: str
    count: int


def _yaml() -> YAML:
    yaml = YAML(typ='safe')
    yaml.default_flow_style = False
    return yaml


def _metadata_dict(files: Sequence[_FileMeta], topics: Sequence[_TopicMeta],
                   custom: dict[str, str] | None = None) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` (version 9) as rosbags' Writer.close writes it, one
    ``files`` entry per .mcap file."""
    count = sum(t.count for t in topics)
    used = [f for f in files if f.count]
    start_ns = min((f.start_ns for f in used), default=0)
    duration_ns = max((f.end_ns for f in used), default=0) - start_ns
    return {
        'version': 9,
        'storage_identifier': 'mcap',
        'relative_file_paths': [f.name for f in files],
        'duration': {'nanoseconds': int(duration_ns)},
        'starting_time': {'nanoseconds_since_epoch': int(start_ns)},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': t.topic, 'type': t.msgtype,
                                'serialization_format': t.serialization_format,
                                'offered_qos_profiles': dump_qos_v9(t.offered_qos),
                                'type_description_hash': t.digest},
             'message_count': t.count}
            for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'files': [{'path': f.name, 'starting_time': {'nanoseconds_since_epoch': f.start_ns},
                   'duration': {'nanoseconds': f.end_ns - f.start_ns},
                   'message_count': f.count}
                  for f in files],
        'custom_data': custom or None,
        'ros_distro': 'rosbags',
    }


def _metadata_text(files: Sequence[_FileMeta], topics: Sequence[_TopicMeta],
                   custom: dict[str, str] | None = None) -> str:
    out = StringIO()
    _yaml().dump({'rosbag2_bagfile_information': _metadata_dict(files, topics, custom)}, out)
    return out.getvalue()


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(text, 'utf8')
    os.replace(tmp, path)


def _read_metadata(bag: Path) -> dict[str, Any] | None:
    """``rosbag2_bagfile_information`` of metadata.yaml, or None if missing/unreadable."""
    try:
        data = _yaml().load((bag / 'metadata.yaml').read_text())
        info = data['rosbag2_bagfile_information']
        return info if isinstance(info, dict) else None
    except Exception:  # noqa: BLE001 - any unreadable metadata counts as missing
        return None


# -- MCAP structure and recovery ---------------------------------------------------------------
MCAP_MAGIC = b'\x89MCAP0\r\n'
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MSG_INDEX, _OP_CHUNK_INDEX, _OP_STATISTICS, _OP_METADATA = 7, 8, 0x0B, 0x0C
_OP_METADATA_INDEX, _OP_SUMMARY_OFFSET, _OP_DATA_END = 0x0D, 0x0E, 0x0F
_FOOTER_LEN = 1 + 8 + 20 + 8  # op, length, summary_start, summary_offset_start, crc; magic


def mcap_complete(path: Path | str) -> bool:
    """True if the MCAP file starts with the magic and ends with a footer record + magic."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size < 8 + _FOOTER_LEN:
            return False
        with path.open('rb') as f:
            head = f.read(8)
            f.seek(size - _FOOTER_LEN)
            tail = f.read(_FOOTER_LEN)
    except OSError:
        return False
    return (head == MCAP_MAGIC and tail[-8:] == MCAP_MAGIC
            and tail[:9] == bytes([_OP_FOOTER]) + struct.pack('<Q', 20))


def bag_problems(path: Path | str) -> list[str]:
    """What keeps a bag directory from being read as is (empty list: it looks readable).

    Raises:
        BagError: not a bag at all (missing, a file, no .mcap file).
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f'no bag at {path}')
    if not path.is_dir():
        raise BagError(f'{path} is a file; a rosbag2 bag is a directory '
                       '(metadata.yaml + .mcap)')
    mcaps = _mcap_files(path)
    if not mcaps:
        raise BagError(f'{path} holds no .mcap file: not a rosbag2 MCAP bag')
    problems = []
    for m in mcaps:
        if m.stat().st_size == 0:
            problems.append(f'{m.name} is empty (the writer was killed before its first flush)')
        elif not mcap_complete(m):
            problems.append(f'{m.name} has no MCAP footer (truncated, or its writer was '
                            'killed before closing the bag)')
    meta = _read_metadata(path)
    if meta is None:
        what = 'unreadable' if (path / 'metadata.yaml').exists() else 'missing'
        problems.append(f'metadata.yaml is {what}')
    elif (meta.get('custom_data') or {}).get(PROVISIONAL_KEY) == 'true':
        problems.append('metadata.yaml is provisional (the bag was never closed)')
    return problems


@dataclass
class _Chunk:
    start: int            # file offset of the chunk record (its opcode)
    length: int           # bytes of the chunk record, opcode and length included
    t_start: int
    t_end: int
    uncompressed_size: int
    compression: str
    compressed_size: int
    msgs: dict[int, list[tuple[int, int]]]   # channel -> [(log time, offset in chunk)]
    index_offsets: dict[int, int] = field(default_factory=dict)
    index_end: int = 0


@dataclass
class _Scan:
    data_start: int
    good_end: int = 0                      # end of the last complete, valid record
    complete: bool = False                 # reached DataEnd / Footer
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)
    channels: dict[int, tuple[int, str, str, bytes]] = field(default_factory=dict)
    chunks: list[_Chunk] = field(default_factory=list)
    loose_messages: int = 0                # messages outside chunks (rosbags never writes)
    counts: dict[int, int] = field(default_factory=dict)
    t_min: int = 2**63 - 1
    t_max: int = 0
    stop_reason: str = ''


def _string(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from('<I', buf, pos)
    return buf[pos + 4:pos + 4 + n].decode(), pos + 4 + n


def _blob(buf: bytes, pos: int) -> tuple[bytes, int]:
    (n,) = struct.unpack_from('<I', buf, pos)
    return bytes(buf[pos + 4:pos + 4 + n]), pos + 4 + n


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == '':
        return data
    if compression == 'zstd':
        return _zstd().decompress(data)
    if compression == 'lz4':
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f'unknown chunk compression {compression!r}')


def _scan_records(buf: bytes, scan: _Scan, chunk: _Chunk | None) -> None:
    """Schemas, channels and messages of a record sequence (the inside of a chunk, or
    unchunked records). Raises on any malformed record."""
    pos, end = 0, len(buf)
    while pos < end:
        op = buf[pos]
        (n,) = struct.unpack_from('<Q', buf, pos + 1)
        body_at = pos + 9
        if body_at + n > end:
            raise ValueError('record exceeds its chunk')
        body = buf[body_at:body_at + n]
        if op == _OP_SCHEMA:
            (sid,) = struct.unpack_from('<H', body, 0)
            name, p = _string(body, 2)
            enc, p = _string(body, p)
            data, _ = _blob(body, p)
            scan.schemas[sid] = (name, enc, data)
        elif op == _OP_CHANNEL:
            cid, sid = struct.unpack_from('<HH', body, 0)
            topic, p = _string(body, 4)
            enc, p = _string(body, p)
            meta, _ = _blob(body, p)
            scan.channels[cid] = (sid, topic, enc, meta)
        elif op == _OP_MESSAGE:
            cid, _seq, log_time, _pub = struct.unpack_from('<HIQQ', body, 0)
            if cid not in scan.channels:
                raise ValueError(f'message on unknown channel {cid}')
            scan.counts[cid] = scan.counts.get(cid, 0) + 1
            scan.t_min = min(scan.t_min, log_time)
            scan.t_max = max(scan.t_max, log_time)
            if chunk is not None:
                chunk.msgs.setdefault(cid, []).append((log_time, pos))
            else:
                scan.loose_messages += 1
        pos = body_at + n


def _scan_mcap(f: Any, size: int) -> _Scan:
    """Walk the data section of an MCAP file, validating every chunk (decompression, CRC,
    records), and stop at the first incomplete or invalid record."""
    head = f.read(8)
    if head != MCAP_MAGIC:
        raise BagError('not an MCAP file (bad magic)')
    hdr = f.read(9)
    if len(hdr) < 9 or hdr[0] != _OP_HEADER:
        raise BagError('MCAP header record missing or truncated')
    (n,) = struct.unpack('<Q', hdr[1:])
    if 17 + n > size:
        raise BagError('MCAP header record truncated')
    f.seek(17 + n)
    scan = _Scan(data_start=17 + n)
    pos = scan.good_end = scan.data_start
    while True:
        f.seek(pos)
        rec = f.read(9)
        if len(rec) < 9:
            scan.stop_reason = 'end of file' if not rec else 'truncated record header'
            break
        op = rec[0]
        (n,) = struct.unpack('<Q', rec[1:])
        if pos + 9 + n > size:
            scan.stop_reason = f'truncated record (opcode 0x{op:02x}) at byte {pos}'
            break
        if op in (_OP_DATA_END, _OP_FOOTER):
            scan.complete = True
            scan.stop_reason = 'data end'
            break
        body = f.read(n)
        saved = (dict(scan.counts), scan.t_min, scan.t_max, dict(scan.schemas),
                 dict(scan.channels))
        try:
            if op == _OP_CHUNK:
                t0, t1, usize, crc = struct.unpack_from('<QQQI', body, 0)
                comp, p = _string(body, 28)
                (csize,) = struct.unpack_from('<Q', body, p)
                data = _decompress(body[p + 8:p + 8 + csize], comp, usize)
                if len(data) != usize or (crc and zlib.crc32(data) != crc):
                    raise ValueError('chunk size or CRC mismatch')
                chunk = _Chunk(pos, 9 + n, t0, t1, usize, comp, csize, {})
                _scan_records(data, scan, chunk)
                chunk.index_end = pos + 9 + n
                scan.chunks.append(chunk)
            elif op == _OP_MSG_INDEX:
                if scan.chunks:
                    (cid,) = struct.unpack_from('<H', body, 0)
                    scan.chunks[-1].index_offsets[cid] = pos
                    scan.chunks[-1].index_end = pos + 9 + n
            elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
                _scan_records(rec + body, scan, None)
        except Exception as exc:  # noqa: BLE001 - a damaged record ends the good data
            scan.counts, scan.t_min, scan.t_max, scan.schemas, scan.channels = saved
            scan.stop_reason = f'invalid record (opcode 0x{op:02x}) at byte {pos}: {exc}'
            break
        pos += 9 + n
        scan.good_end = pos
    return scan


def _record(op: int, body: bytes) -> bytes:
    return bytes([op]) + struct.pack('<Q', len(body)) + body


def _pstr(text: str) -> bytes:
    data = text.encode()
    return struct.pack('<I', len(data)) + data


def _message_indexes(chunk: _Chunk) -> bytes:
    """Message index records of a chunk (channel order), setting ``chunk.index_offsets``
    relative to the chunk end."""
    out = BytesIO()
    chunk.index_offsets = {}
    for cid in sorted(chunk.msgs):
        entries = chunk.msgs[cid]
        chunk.index_offsets[cid] = out.tell()
        body = struct.pack('<HI', cid, 16 * len(entries))
        body += b''.join(struct.pack('<QQ', t, off) for t, off in entries)
        out.write(_record(_OP_MSG_INDEX, body))
    return out.getvalue()


def _summary(scan: _Scan, summary_start: int, metadata_start: int, metadata_len: int) -> bytes:
    """Summary section (schemas, channels, chunk indexes, metadata index, statistics, summary
    offsets) and the footer, laid out like rosbags' writer does."""
    out = BytesIO()

    def group(op: int, records: list[bytes]) -> tuple[int, int, int]:
        start = summary_start + out.tell()
        for r in records:
            out.write(r)
        return op, start, summary_start + out.tell() - start

    schemas = [_record(_OP_SCHEMA, struct.pack('<H', sid) + _pstr(name) + _pstr(enc)
                       + struct.pack('<I', len(data)) + data)
               for sid, (name, enc, data) in sorted(scan.schemas.items())]
    channels = [_record(_OP_CHANNEL, struct.pack('<HH', cid, sid) + _pstr(topic) + _pstr(enc)
                        + struct.pack('<I', len(meta)) + meta)
                for cid, (sid, topic, enc, meta) in sorted(scan.channels.items())]
    chunk_idx = []
    for c in scan.chunks:
        offsets = b''.join(struct.pack('<HQ', cid, off)
                           for cid, off in sorted(c.index_offsets.items()))
        body = struct.pack('<QQQQ', c.t_start, c.t_end, c.start, c.length)
        body += struct.pack('<I', len(offsets)) + offsets
        body += struct.pack('<Q', c.index_end - c.start - c.length) + _pstr(c.compression)
        body += struct.pack('<QQ', c.compressed_size, c.uncompressed_size)
        chunk_idx.append(_record(_OP_CHUNK_INDEX, body))
    meta_idx = [_record(_OP_METADATA_INDEX, struct.pack('<QQ', metadata_start, metadata_len)
                        + _pstr('rosbag2'))] if metadata_len else []
    n_msgs = sum(scan.counts.values())
    counts = b''.join(struct.pack('<HQ', cid, n) for cid, n in sorted(scan.counts.items()))
    stats = [_record(_OP_STATISTICS,
                     struct.pack('<QHIIII', n_msgs, len(scan.schemas), len(scan.channels), 0,
                                 1 if metadata_len else 0, len(scan.chunks))
                     + struct.pack('<QQ', scan.t_min if n_msgs else 0,
                                   scan.t_max if n_msgs else 0)
                     + struct.pack('<I', len(counts)) + counts)]
    groups = [group(op, recs) for op, recs in ((_OP_SCHEMA, schemas), (_OP_CHANNEL, channels),
                                               (_OP_CHUNK_INDEX, chunk_idx),
                                               (_OP_METADATA_INDEX, meta_idx),
                                               (_OP_STATISTICS, stats))]
    offsets_start = summary_start + out.tell()
    for op, start, length in groups:
        if length:
            out.write(_record(_OP_SUMMARY_OFFSET, struct.pack('<BQQ', op, start, length)))
    out.write(_record(_OP_FOOTER, struct.pack('<QQI', summary_start, offsets_start, 0)))
    out.write(MCAP_MAGIC)
    return out.getvalue()


@dataclass
class RecoveryReport:
    """What :func:`recover` did to one bag."""

    path: Path
    repaired_files: list[str] = field(default_factory=list)   # .mcap files given a footer
    removed_files: list[str] = field(default_factory=list)    # empty last files deleted
    dropped_bytes: int = 0             # incomplete tail cut off [bytes]
    metadata_written: bool = False
    counts: dict[str, int] = field(default_factory=dict)      # messages per topic now readable
    notes: list[str] = field(default_factory=list)

    @property
    def changed(self) -> bool:
        return bool(self.repaired_files or self.removed_files or self.metadata_written)

    def __str__(self) -> str:
        if not self.changed:
            return f'{self.path}: intact, nothing to recover'
        parts = []
        if self.repaired_files:
            dropped = (f'dropped {self.dropped_bytes} bytes of incomplete data'
                       if self.dropped_bytes else 'no partial record')
            parts.append(f"repaired {', '.join(self.repaired_files)} ({dropped}; index, "
                         'summary and footer written)')
        if self.removed_files:
            parts.append(f"removed the empty {', '.join(self.removed_files)}")
        if self.metadata_written:
            parts.append('regenerated metadata.yaml')
        total = sum(self.counts.values())
        return (f"{self.path}: {'; '.join(parts)}; {total} messages on {len(self.counts)} "
                'topics readable' + ''.join(f'; {n}' for n in self.notes))


def _digest(msgtype: str, schema: tuple[str, str, bytes] | None,
            known: dict[str, str]) -> str:
    """RIHS01 hash of a type: from the provisional metadata, the typestore, or the bag's own
    message definition; '' when none works."""
    if known.get(msgtype):
        return known[msgtype]
    try:
        return typestore().hash_rihs01(msgtype)
    except Exception:  # noqa: BLE001 - type not in the typestore
        pass
    if schema is not None and schema[1] == 'ros2msg':
        try:
            store = get_typestore(Stores.ROS2_KILTED)
            store.register(get_types_from_msg(schema[2].decode(), msgtype))
            return store.hash_rihs01(msgtype)
        except Exception:  # noqa: BLE001 - unparsable definition: leave the hash empty
            pass
    return ''


def recover(path: Path | str, log: Callable[[str], None] | None = None) -> RecoveryReport:
    """Make a bag whose writer was killed (or whose MCAP file was truncated, or whose
    metadata.yaml is missing) readable again, in place.

    Each .mcap file without a footer is scanned (every chunk decompressed and checked) up to
    the first incomplete or damaged record, cut after the last complete chunk before it, and
    given that chunk's message indexes, DataEnd, a summary and the footer. Then metadata.yaml
    is regenerated from the files (type hashes from the provisional metadata when present).
    Intact bags are left untouched. What the writer still held in memory is lost: at most
    about one flush period of the stream.

    Args:
        path: the bag directory.
        log: called with one line describing what was done (e.g. ``print``).

    Raises:
        BagError: not a bag, or an .mcap file is not MCAP at all.
    """
    path = Path(path)
    problems = bag_problems(path)
    report = RecoveryReport(path)
    if not problems:
        return report
    old_meta = _read_metadata(path) or {}
    known = {t['topic_metadata']['type']: t['topic_metadata'].get('type_description_hash', '')
             for t in old_meta.get('topics_with_message_count', []) or []
             if isinstance(t, dict) and 'topic_metadata' in t}
    topics: dict[str, _TopicMeta] = {}
    files: list[_FileMeta] = []
    mcaps = _mcap_files(path)
    for i, mcap in enumerate(mcaps):
        size = mcap.stat().st_size
        if size < len(MCAP_MAGIC):
            if i == len(mcaps) - 1 and files:
                # a split bag's writer killed as it started its next file: nothing of the
                # stream is in it (the previous file was closed complete), so it goes
                mcap.unlink()
                report.removed_files.append(mcap.name)
                report.notes.append(f'{mcap.name}: {size} bytes (the writer was killed as it '
                                    'started this file): removed')
                continue
            raise BagError(f'{mcap} is empty: the writer was killed before anything was '
                           'flushed; nothing to recover')
        complete = mcap_complete(mcap)
        with mcap.open('r+b') as f:
            scan = _scan_mcap(f, size)
            if not complete:
                if scan.loose_messages:
                    raise BagError(f'{mcap}: messages outside chunks; cannot index them')
                if scan.chunks:
                    last = scan.chunks[-1]
                    cut = last.start + last.length
                    indexes = _message_indexes(last)
                    last.index_offsets = {cid: cut + off
                                          for cid, off in last.index_offsets.items()}
                    last.index_end = cut + len(indexes)
                else:
                    cut, indexes = scan.data_start, b''
                report.dropped_bytes += size - scan.good_end
                if scan.stop_reason not in ('end of file', 'data end'):
                    report.notes.append(f'{mcap.name}: stopped at {scan.stop_reason}')
                f.truncate(cut)
                f.seek(cut)
                f.write(indexes)
                meta_text = _metadata_text([_scan_file(mcap.name, scan)],
                                           _scan_topics(scan, known))
                inner = _pstr('serialized_metadata') + _pstr(meta_text)
                meta_body = _pstr('rosbag2') + struct.pack('<I', len(inner)) + inner
                meta_start = f.tell()
                f.write(_record(_OP_METADATA, meta_body))
                meta_len = f.tell() - meta_start
                f.write(_record(_OP_DATA_END, struct.pack('<I', 0)))
                summary_start = f.tell()
                f.write(_summary(scan, summary_start, meta_start, meta_len))
                f.flush()
                os.fsync(f.fileno())
                report.repaired_files.append(mcap.name)
        files.append(_scan_file(mcap.name, scan))
        for meta in _scan_topics(scan, known):
            prev = topics.get(meta.topic)
            if prev is not None:
                meta.count += prev.count
            topics[meta.topic] = meta
    _atomic_write(path / 'metadata.yaml', _metadata_text(files, list(topics.values())))
    report.metadata_written = True
    report.counts = {t.topic: t.count for t in topics.values()}
    if log is not None:
        log(f'recovered bag {report}')
    return report


recover_bag = recover  # alias for scopes where `recover` is a flag


def _mcap_files(path: Path) -> list[Path]:
    """A bag directory's .mcap files in the order they were written: ``<bag>.mcap`` (or
    rosbag2's ``<bag>_0.mcap``) before ``<bag>_1.mcap``, ``_2`` ... ``_10`` (numerically)."""
    def key(p: Path) -> tuple[int, str]:
        stem, _, n = p.stem.rpartition('_')
        return (int(n), stem) if stem and n.isdigit() else (-1, p.stem)

    return sorted(path.glob('*.mcap'), key=key)


def _scan_file(name: str, scan: _Scan) -> _FileMeta:
    count = sum(scan.counts.values())
    return _FileMeta(name, scan.t_min if count else 0, scan.t_max if count else 0, count)


def _scan_topics(scan: _Scan, known: dict[str, str]) -> list[_TopicMeta]:
    """Topic metadata (counts, QoS, type hash) of the channels of a scanned MCAP file."""
    out = []
    for cid, (sid, topic, enc, meta) in sorted(scan.channels.items()):
        schema = scan.schemas.get(sid)
        msgtype = schema[0] if schema else ''
        out.append(_TopicMeta(topic, msgtype, enc, _channel_qos(meta),
                              _digest(msgtype, schema, known), scan.counts.get(cid, 0)))
    return out


def _channel_qos(meta: bytes) -> list[Qos]:
    """Offered QoS profiles stored in an MCAP channel's metadata by rosbags / rosbag2."""
    try:
        from rosbags.rosbag2.storage_mcap import get_qos

        return get_qos(meta)
    except Exception:  # noqa: BLE001 - absent or unparsable: no profiles
        return []


# -- reading -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag."""

    topic: str
    msgtype: str
    count: int
    offered_qos: list[Qos]
    msgdef: str
    rihs01: str


@dataclass(frozen=True)
class Record:
    """One serialized message of a bag."""

    topic: str
    msgtype: str
    t_ns: int
    data: bytes


class BagReader:
    """Read a rosbag2 MCAP bag as serialized messages.

    A bag that was not closed (truncated MCAP, missing or provisional metadata.yaml) raises a
    :class:`BagError` saying so and how to recover it, unless ``recover=True``: then
    :func:`recover` repairs it in place first and ``log`` gets one line saying what it did.
    """

    def __init__(self, path: Path | str, *, recover: bool = False,
                 log: Callable[[str], None] | None = None) -> None:
        from rosbags.highlevel import AnyReader

        self.path = Path(path)
        self.recovery: RecoveryReport | None = None
        problems = bag_problems(self.path)
        if problems and not recover:
            raise BagError(f"bag {self.path} was not closed cleanly: {'; '.join(problems)}. "
                           f'Recover it with `dmdsm recover {self.path}` (or play it with '
                           '--recover)')
        if problems:
            self.recovery = recover_bag(self.path, log=log)
        try:
            self._reader = AnyReader([self.path], default_typestore=typestore())
            self._reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types
            raise BagError(f'cannot read bag {self.path}: {exc}') from exc

    @property
    def message_count(self) -> int:
        """Messages in the bag (all topics)."""
        return int(self._reader.message_count)

    @property
    def start_ns(self) -> int:
        """Log time of the first message [ns] (0 for an empty bag)."""
        return int(self._reader.start_time) if self.message_count else 0

    @property
    def end_ns(self) -> int:
        """Log time of the last message [ns] (0 for an empty bag)."""
        return int(self._reader.end_time) - 1 if self.message_count else 0

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Topics of the bag with message counts and offered QoS."""
        out: dict[str, TopicInfo] = {}
        for conn in self._reader.connections:
            qos_list = list(getattr(conn.ext, 'offered_qos_profiles', []) or [])
            prev = out.get(conn.topic)
            count = conn.msgcount + (prev.count if prev else 0)
            out[conn.topic] = TopicInfo(conn.topic, conn.msgtype, count, qos_list,
                                        conn.msgdef.data, conn.digest)
        return out

    def records(self, topics: Sequence[str] | None = None) -> Iterator[Record]:
        """Messages in log-time order, optionally only those of ``topics``."""
        conns = [c for c in self._reader.connections if topics is None or c.topic in topics]
        if not conns:
            return
        try:
            for conn, t_ns, data in self._reader.messages(connections=conns):
                yield Record(conn.topic, conn.msgtype, int(t_ns), bytes(data))
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types
            raise BagError(f'bag {self.path} is damaged: {exc}. Try `dmdsm recover '
                           f'{self.path}`') from exc

    def decoded(self, topic: str) -> list[Any]:
        """All messages of one topic decoded to rosbags objects (with the bag's own types)."""
        conns = [c for c in self._reader.connections if c.topic == topic]
        return [self._reader.deserialize(data, conn.msgtype)
                for conn, _, data in self._reader.messages(connections=conns)]

    def class_names(self) -> list[str] | None:
        """The class names of the bag's ClassSet (/dmdsm/sim/classes; the last one, as a
        reader taking the bag in order keeps it), or None if it has none."""
        if CLASSES_TOPIC not in self.topics:
            return None
        msgs = self.decoded(CLASSES_TOPIC)
        return list(msgs[-1].names) if msgs else None

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
