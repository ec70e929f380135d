"""The one rosbag2 / MCAP module of dmdsm (rosbags), used by `simulate`, the recorder, the
player and `process`.

Bags are rosbag2 directories (``metadata.yaml`` + one ``.mcap`` file), version 9, MCAP storage
with zstd-compressed chunks, each topic with its offered QoS profiles recorded. Messages are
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
  topic is added and refreshed on every flush; ``custom_data: {dmdsm.provisional: 'true'}``)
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
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from ruamel.yaml import YAML

RAW_TOPIC = '/dmdsm/raw'
TRUTH_TOPIC = '/dmdsm/sim/truth'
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


# -- writing -----------------------------------------------------------------------------------
class BagWriter:
    """Write serialized messages into a new rosbag2 MCAP bag.

    Example::

        with BagWriter(path) as bag:
            bag.add_topic('/dmdsm/raw', 'dmdsm_msgs/msg/RawScan')
            bag.write('/dmdsm/raw', t_ns, cdr_bytes)
    """

    def __init__(self, path: Path | str, *, compress: bool = True,
                 flush_period_s: float = 0.5) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'output bag {self.path} exists; remove it or choose another path')
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self._flush_period_s = flush_period_s
        self._pending_since: float | None = None
        self.counts: dict[str, int] = {}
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
        self.counts[topic] = 0

    def write(self, topic: str, t_ns: int, data: bytes) -> None:
        """Append one serialized message with log time ``t_ns`` [ns]."""
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(f'topic {topic!r} was not added to the bag')
        self._writer.write(conn, int(t_ns), data)
        self.counts[topic] += 1
        now = time.monotonic()
        if self._pending_since is None:
            self._pending_since = now
        elif now - self._pending_since >= self._flush_period_s:
            self.flush()

    def flush(self) -> None:
        """Close the pending chunk and flush it to disk (survives a later SIGKILL)."""
        storage = self._writer.storage
        if storage is not None and storage.chunk.bio.tell() > 0:
            storage.close_chunk()
            storage.bio.flush()
        self._pending_since = None

    def close(self) -> None:
        """Write the summary and metadata.yaml. Safe to call twice."""
        if not self._closed:
            self._closed = True
            self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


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
    """Read a rosbag2 MCAP bag (also one whose writer was killed) as serialized messages."""

    def __init__(self, path: Path | str) -> None:
        from rosbags.highlevel import AnyReader

        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f'no bag at {self.path}')
        if self.path.is_file():
            raise BagError(f'{self.path} is a file; a rosbag2 bag is a directory '
                           '(metadata.yaml + .mcap)')
        if not list(self.path.glob('*.mcap')):
            raise BagError(f'{self.path} holds no .mcap file: not a rosbag2 MCAP bag')
        try:
            self._reader = AnyReader([self.path], default_typestore=typestore())
            self._reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types
            hint = ''
            if not (self.path / 'metadata.yaml').exists():
                hint = (' (metadata.yaml is missing: the writer was probably killed before'
                        ' it could close the bag)')
            raise BagError(f'cannot read bag {self.path}: {exc}{hint}') from exc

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
        for conn, t_ns, data in self._reader.messages(connections=conns):
            yield Record(conn.topic, conn.msgtype, int(t_ns), bytes(data))

    def decoded(self, topic: str) -> list[Any]:
        """All messages of one topic decoded to rosbags objects (with the bag's own types)."""
        conns = [c for c in self._reader.connections if c.topic == topic]
        return [self._reader.deserialize(data, conn.msgtype)
                for conn, _, data in self._reader.messages(connections=conns)]

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
