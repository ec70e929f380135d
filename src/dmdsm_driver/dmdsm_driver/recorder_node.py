"""recorder_node: record topics of the graph into a rosbag2 MCAP bag (thin adapter over
:mod:`dmdsm_driver.bag`).

* Subscriptions are raw (``raw=True``): the serialized CDR bytes go into the bag unchanged.
* A topic is subscribed when it shows up in the graph with a publisher: the graph is polled
  every ``discovery_period_s`` (default 0.5 s, 2 Hz), the type comes from the graph
  (``get_topic_names_and_types``; :data:`KNOWN_TYPES` names the dmdsm ones) and its rclpy
  class is imported from the type string. So nodes may start before or after the recorder.
* QoS: the subscription matches what the publishers offer (``get_publishers_info_by_topic``):
  RELIABLE if every publisher is reliable, TRANSIENT_LOCAL if every publisher is, always
  KEEP_ALL so a per-pulse stream loses nothing. The publishers' offered profiles are recorded
  per topic in the bag (metadata.yaml and the MCAP channel metadata), as rosbag2 does.
* Log time of a message = its DDS source timestamp (the publisher's send time, ns since the
  epoch), falling back to the reception time. Reception order is not publish order: samples
  that reached a just-matched reader late (repaired by the reliable protocol) arrive after
  later ones (measured: the first 19 of a 50-RawScan burst). With the send time the bag keeps
  each publisher's order and timing, which the player reproduces. The acquisition time stays
  in ``header.stamp``.
* Callbacks only enqueue; a worker thread owns the writer (adds topics, writes, flushes).
  The intake thread that takes the per-pulse topics runs at ``intake_priority`` (default
  ``realtime`` where the OS allows): it keeps acknowledging while the writer falls behind,
  so a slow disk or a busy core queues messages here instead of filling the publishers'
  RELIABLE histories and holding the per-pulse path back.
  A timer flushes every ``flush_period_s``, so after a SIGKILL the bag loses at most about a
  second and :func:`dmdsm_driver.bag.recover` (``dmdsm recover BAG``) makes it readable.
* Long recordings are split into several .mcap files (``max_file_size_mb``, default 1 GiB;
  ``max_file_duration_s``), as rosbag2's ``--max-bag-size`` does: the writer's in-memory
  chunk index is per file, so the recorder's memory stays flat; readers see one bag.
* SIGINT / SIGTERM: rclpy's signal handlers stop the spin, and ``finally`` drains the queue
  and closes the bag (summary + metadata.yaml). Exit code 0; 2 for bad parameters or an
  output that exists. A bad start-up parameter (out of range, wrong type, not one of its
  choices, a malformed ``-p`` rule) is refused as :func:`dmdsm_common.node.run_node` refuses
  it for the other nodes: one line ``[recorder_node] refusing to start: bad parameter: ...``
  naming it, no traceback, no bag created (:func:`dmdsm_common.node.start_node`).
"""

from __future__ import annotations

import functools
import importlib
import queue
import signal
import threading
import time
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from dmdsm_common.diagnostics import ERROR, OK, Diagnostics
from dmdsm_common.memory import BacklogTrim, use_dynamic_dds_history
from dmdsm_common.node import (
    PolledIntake,
    enable_stack_dumps,
    init_context,
    process_housekeeping,
    refuse_to_start,
    shutting_down,
    start_node,
    until_shutdown,
)
from dmdsm_common.params import (
    ParamSpec,
    apply_cpu_priority,
    apply_intake_priority,
    cpu_priority,
    declare_table,
    intake_period,
    intake_priority,
)
from dmdsm_driver.bag import BagError, BagWriter

KNOWN_TYPES: dict[str, str] = {
    '/dmdsm/raw': 'dmdsm_msgs/msg/RawScan',
    '/dmdsm/sim/truth': 'dmdsm_msgs/msg/GroundTruth',
    '/dmdsm/sim/classes': 'dmdsm_msgs/msg/ClassSet',
    '/dmdsm/sim/scene': 'std_msgs/msg/String',
    '/dmdsm/tof/points': 'sensor_msgs/msg/PointCloud2',
    '/dmdsm/fusion/points': 'sensor_msgs/msg/PointCloud2',
    '/dmdsm/fusion/contour': 'sensor_msgs/msg/PointCloud2',
    '/dmdsm/msm/map': 'sensor_msgs/msg/PointCloud2',
    '/dmdsm/msm/classes': 'dmdsm_msgs/msg/ClassSet',
    '/dmdsm/msm/boundaries': 'visualization_msgs/msg/MarkerArray',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
"""Topics of SPEC §3 (plus the simulator's class list) and their types."""

DEFAULT_TOPICS = list(KNOWN_TYPES)
IGNORED_TOPICS = ('/rosout', '/parameter_events')

_LOG = rclpy.logging.get_logger('dmdsm.recorder')  # no rosout: usable after shutdown
_FLUSH = object()
_STOP = object()


class RecorderError(RuntimeError):
    """Bad recorder configuration (printed without a traceback, exit code 2)."""


def message_class(msgtype: str) -> Any:
    """The rclpy message class of a type string such as ``sensor_msgs/msg/PointCloud2``.

    Raises:
        LookupError: malformed type string, or the type's package is not installed.
    """
    parts = msgtype.split('/')
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        raise LookupError(f'{msgtype!r} is not a message type (expected pkg/msg/Name)')
    pkg, _, name = parts
    try:
        module = importlib.import_module(f'{pkg}.msg')
    except ImportError as exc:
        raise LookupError(f'message type {msgtype} is not installed (no Python package '
                          f'{pkg}.msg)') from exc
    cls = getattr(module, name, None)
    if cls is None:
        raise LookupError(f'message type {msgtype} is not installed ({pkg}.msg has no {name})')
    return cls


def _qos_time(d: Duration) -> QosTime:
    ns = int(d.nanoseconds)
    if ns <= 0:
        return QosTime(sec=0, nsec=0)
    if ns >= 0x7FFFFFFF * 1_000_000_000:
        return QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)  # rosbag2's "infinite"
    return QosTime(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def qos_from_rclpy(q: QoSProfile) -> Qos:
    """A publisher's offered rclpy QoS profile as a rosbags ``Qos`` for the bag metadata.
    (DDS discovery does not carry history and depth: they are recorded as UNKNOWN / 0.)"""
    return Qos(history=QosHistory(int(q.history)), depth=int(q.depth),
               reliability=QosReliability(int(q.reliability)),
               durability=QosDurability(int(q.durability)),
               deadline=_qos_time(q.deadline), lifespan=_qos_time(q.lifespan),
               liveliness=QosLiveliness(int(q.liveliness)),
               liveliness_lease_duration=_qos_time(q.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions))


def subscription_qos(offered: list[QoSProfile]) -> QoSProfile:
    """QoS matching every offered profile: RELIABLE if all publishers are reliable,
    TRANSIENT_LOCAL if all are transient-local, KEEP_ALL (lose nothing) in any case."""
    reliable = bool(offered) and all(q.reliability == ReliabilityPolicy.RELIABLE
                                     for q in offered)
    latched = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                    for q in offered)
    return QoSProfile(history=HistoryPolicy.KEEP_ALL,
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                  else DurabilityPolicy.VOLATILE))


#: recorder_node's parameters (all read-only: they shape the bag from its first byte)
TABLE = {
    'output': ParamSpec('', 'bag directory to create (must not exist); required',
                        read_only=True),
    'topics': ParamSpec(list(DEFAULT_TOPICS), 'topics to record (subscribed when a publisher '
                        'appears)', read_only=True),
    'all': ParamSpec(False, 'record every topic of the graph (except /rosout and '
                     '/parameter_events) instead of the list', read_only=True),
    'flush_period_s': ParamSpec(0.5, 'period of writing the pending chunk to disk [s]: what a '
                                'SIGKILL can lose at most', 0.05, 10.0, read_only=True),
    # rosbag2's --max-bag-size / --max-bag-duration: a new .mcap file once the current one
    # reaches either; the writer's chunk index (~210 B per chunk of <= 1 MiB) then stays
    # bounded however long the recording (docs/performance.md, the soak's memory line)
    'max_file_size_mb': ParamSpec(1024.0, 'start a new .mcap file of the bag once the '
                                  'current one holds this many MiB (0: never by size)',
                                  0.0, 1.0e6, read_only=True),
    'max_file_duration_s': ParamSpec(0.0, 'start a new .mcap file of the bag once the current '
                                     'one spans this many seconds of log time (0: never by '
                                     'duration)', 0.0, 1.0e7, read_only=True),
    'queue_limit_mb': ParamSpec(2048.0, 'most message data waiting to be written [MiB] (a '
                                'disk slower than the topics); beyond it a message is '
                                'rejected and counted (rejected.queue_full), never silently',
                                1.0, 1.0e6, read_only=True),
    'discovery_period_s': ParamSpec(0.5, 'period of polling the graph for new publishers [s]',
                                    0.05, 10.0, read_only=True),
    # off by default, as in rosbag2: RawScans are float32 noise (zstd level 1: ratio 1.08)
    # and compressing them took ~0.1 of the two cores at 1000 pulses/s (docs/performance.md)
    'compress': ParamSpec(False, 'zstd-compress the MCAP chunks (about 8 % smaller bags of '
                          'RawScans for ~0.1 core at 1000 pulses/s)', read_only=True),
    'intake_period_s': intake_period(0.02),  # the nodes' spec (the recorder's periods end in _s)
    # normal: idle lowers the fused-point latency but lets the recorder fall behind under a
    # sustained load near capacity (docs/performance.md)
    'cpu_priority': cpu_priority('normal'),
    'intake_priority': intake_priority('realtime'),
}


class RecorderNode(Node):
    """Records listed topics (raw CDR) into a new rosbag2 MCAP bag."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('recorder_node', **kwargs)
        self._closed = True  # until the bag is open
        self._bag: BagWriter | None = None
        values = declare_table(self, TABLE)
        self.output, self.record_all = values['output'], values['all']
        topics = values['topics']
        flush_period_s = values['flush_period_s']
        if not self.output:
            raise RecorderError('parameter output (the bag directory to create) is required')
        priority = apply_cpu_priority(self, values['cpu_priority'])
        self.topics = [t if t.startswith('/') else '/' + t for t in (topics or []) if t]
        if not self.topics and not self.record_all:
            self.topics = list(DEFAULT_TOPICS)
        self._bag = BagWriter(self.output, flush_period_s=flush_period_s,
                              compress=values['compress'],
                              max_file_bytes=int(values['max_file_size_mb'] * 2**20),
                              max_file_duration_s=values['max_file_duration_s'])
        self._closed = False
        self.diag = Diagnostics(self)
        self.diag.set('cpu_priority', priority)
        self._queue: queue.Queue = queue.Queue()
        self._queued_bytes = 0  # message data in the queue (intake adds, the writer takes)
        self._queued_lock = threading.Lock()
        self._queue_limit = int(values['queue_limit_mb'] * 2**20)
        self._trim = BacklogTrim()
        self._subs: dict[str, Any] = {}
        self._intake = PolledIntake(self, values['intake_period_s'], self.diag)
        self.diag.set('intake_priority', apply_intake_priority(self, self._intake,
                                                               values['intake_priority']))
        self._failed: set[str] = set()
        self._worker = threading.Thread(target=self._work, name='recorder_writer',
                                        daemon=True)
        self._worker.start()
        self._discover_timer = self.create_timer(values['discovery_period_s'], self._discover)
        self._flush_timer = self.create_timer(flush_period_s, lambda: self._queue.put(_FLUSH))
        self.diag.status(OK, 'waiting for publishers')
        what = 'every topic' if self.record_all else ', '.join(self.topics)
        self.get_logger().info(f'recording {what} into {self.output}')
        self._discover()

    # -- discovery (executor thread) --------------------------------------------------------
    def _discover(self) -> None:
        if self._closed:
            return
        graph = dict(self.get_topic_names_and_types())
        wanted = ([t for t in graph if t not in IGNORED_TOPICS] if self.record_all
                  else self.topics)
        for topic in wanted:
            if topic in self._subs or topic in self._failed or topic not in graph:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            types = graph[topic]
            known = KNOWN_TYPES.get(topic)
            msgtype = known if known in types else types[0]
            if len(types) > 1:
                self.get_logger().warning(f'{topic} is published with several types '
                                          f'{types}; recording {msgtype}')
            try:
                cls = message_class(msgtype)
            except LookupError as exc:
                self._failed.add(topic)
                self.diag.reject('unknown_type', f'{topic}: {exc}')
                self.get_logger().error(f'cannot record {topic}: {exc}')
                continue
            offered = [i.qos_profile for i in infos]
            self._queue.put(('add', topic, msgtype, [qos_from_rclpy(q) for q in offered]))
            qos = subscription_qos(offered)
            self._subs[topic] = self._intake.subscribe(cls, topic, self._callback(topic), qos,
                                                       raw=True, with_info=True)
            self.diag.set('topics', len(self._subs))
            self.diag.status(OK, f'recording {len(self._subs)} topics')
            self.get_logger().info(
                f'subscribed {topic} ({msgtype}, {qos.reliability.name}, '
                f'{qos.durability.name}, {len(infos)} publisher(s))')

    def _callback(self, topic: str) -> Any:
        put = self._queue.put

        def on_message(data: bytes, info: Any) -> None:
            t_ns = (int(info.get('source_timestamp') or 0)
                    or int(info.get('received_timestamp') or 0) or time.time_ns())
            with self._queued_lock:
                full = self._queued_bytes + len(data) > self._queue_limit
                if not full:
                    self._queued_bytes += len(data)
            if full:
                self.diag.reject('queue_full', f'{topic} message not recorded: '
                                 f'{self._queue_limit / 2**20:g} MiB wait to be written '
                                 '(queue_limit_mb); the disk is slower than the topics')
                return
            put((topic, t_ns, data))

        return on_message

    # -- writer (worker thread) -------------------------------------------------------------
    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            try:
                if item is _FLUSH:
                    self._bag.flush(metadata=None)  # counts in metadata.yaml every 5 s
                    self.diag.set('queue', self._queue.qsize())
                elif item[0] == 'add':
                    _, topic, msgtype, offered = item
                    self._bag.add_topic(topic, msgtype, offered)
                else:
                    topic, t_ns, data = item
                    with self._queued_lock:
                        self._queued_bytes -= len(data)
                    self._bag.write(topic, t_ns, data)
                    self.diag.count('recorded')
                    self.diag.count('recorded' + topic)  # e.g. recorded/dmdsm/raw
                    del item, data
                    if self._trim.note(self._queue.qsize()):  # a backlog drained
                        self.diag.count('memory_trims')
            except Exception as exc:  # a failing write must not kill the recorder silently
                self.diag.reject('write_error', repr(exc))
                self.diag.status(ERROR, f'bag write failed: {exc}')

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far per topic."""
        return dict(self._bag.counts) if self._bag is not None else {}

    def close(self) -> None:
        """Stop subscribing, write everything queued, close the bag. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._intake.close()  # no message is taken after this
        self._queue.put(_STOP)
        self._worker.join()
        assert self._bag is not None
        self._bag.close()
        counts = self._bag.counts
        _LOG.info(f'bag closed: {sum(counts.values())} messages on '
                               f'{len(counts)} topics in {self.output}')

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def _ignore_signals() -> None:
    """Ignore a second Ctrl-C / SIGTERM while the bag is being closed."""
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)


def run(overrides: dict[str, Any] | None = None, args: list[str] | None = None) -> int:
    """Record until SIGINT / SIGTERM; returns the exit code (0, or 2 for bad configuration).

    Args:
        overrides: parameter values (e.g. ``{'output': 'bag', 'topics': [...]}``).
        args: command-line arguments for rclpy (``--ros-args ...``).
    """
    enable_stack_dumps()
    try:
        params = [Parameter(k, value=v) for k, v in (overrides or {}).items()]
    except TypeError as exc:
        return refuse_to_start('recorder_node', f'bad parameter: {exc}')
    code = 0
    try:
        use_dynamic_dds_history()
        context = init_context(args, 'recorder_node')
        if isinstance(context, int):
            return context
        with context:
            try:
                node = start_node(functools.partial(RecorderNode, parameter_overrides=params),
                                  'recorder_node')
            except (RecorderError, BagError) as exc:
                _LOG.error(str(exc))
                return 2
            if isinstance(node, int):
                return node
            process_housekeeping(node)
            try:
                with until_shutdown():
                    rclpy.spin(node)
            finally:
                _ignore_signals()
                with shutting_down():
                    node.destroy_node()  # closes the bag
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return code


def main(args: list[str] | None = None) -> int:
    return run(args=args)


if __name__ == '__main__':
    raise SystemExit(main())
