"""player_node: play a rosbag2 MCAP bag into the graph (thin adapter over
:mod:`dmdsm_driver.bag`).

* Plays any rosbag2 MCAP bag whose message types are installed: the rclpy class of each
  topic is imported from its type string (``pkg/msg/Name`` -> ``pkg.msg.Name``). The recorded
  serialized bytes are published unchanged (``publisher.publish(bytes)``).
* Each topic is published with the QoS recorded in the bag (the offered profiles):
  reliability and durability as recorded; history/depth as recorded when known, else
  KEEP_LAST 1 for transient-local (latched) topics, KEEP_ALL for reliable streams (zero loss)
  and KEEP_LAST 100 for best-effort ones; the topics of ``reliable_topics`` RELIABLE +
  KEEP_ALL whatever was recorded (``dmdsm run --play`` names the per-pulse inputs so).
* Before publishing it waits until every played topic (or those of ``wait_topics``) has
  ``wait_for_subscribers`` matched subscriptions, for at most ``wait_timeout_s``.
* Timing: the recorded log-time gaps scaled by 1 / ``rate``; ``rate`` 0 plays as fast as
  possible with flow control: publishers are KEEP_ALL (never overwrite an unacknowledged
  message), and after every ``flow_window_mb`` of data the player waits until reliable
  subscribers acknowledged it (bounded memory). Fast DDS acknowledges small messages only at
  its heartbeat period (about 3 s), so that wait is rare by design. With ``loop`` the bag
  repeats until stopped.
* Done: after the last message it waits for the acknowledgements of reliable subscribers
  (up to ``ack_timeout_s``; typically up to one 3 s heartbeat period),
  logs ``playback finished: N messages ...`` and exits 0 (unless ``exit_when_done`` is false:
  then it keeps running, e.g. to serve latched topics). Exit codes: 0 done or stopped by
  SIGINT / SIGTERM, 1 subscribers did not appear in time, 2 the bag cannot be read or holds a
  type that is not installed, or a bad start-up parameter (out of range, e.g. ``rate:=-1.0``,
  wrong type, a malformed ``-p`` rule: one line ``[player_node] refusing to start: bad
  parameter: ...`` naming it, as :func:`dmdsm_common.node.run_node` says it for the other
  nodes).
"""

from __future__ import annotations

import functools
import threading
import time
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.task import Future
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosReliability

from dmdsm_common.diagnostics import ERROR, OK, Diagnostics
from dmdsm_common.memory import use_dynamic_dds_history
from dmdsm_common.node import (
    enable_stack_dumps,
    init_context,
    process_housekeeping,
    publish_retrying,
    refuse_to_start,
    shutting_down,
    start_node,
    until_shutdown,
)
from dmdsm_common.params import ParamSpec, declare
from dmdsm_driver.bag import BagError, BagReader, typestore
from dmdsm_driver.recorder_node import message_class

EXIT_OK, EXIT_NO_SUBSCRIBERS, EXIT_BAD_INPUT = 0, 1, 2


#: player_node's parameters (all read-only; an empty list means "all": see their text)
TABLE = {
    'bag': ParamSpec('', 'bag directory to play; required', read_only=True),
    'rate': ParamSpec(1.0, 'speed factor of the recorded timing; 0 = as fast as possible '
                      '(flow-controlled)', 0.0, 1000.0, read_only=True),
    'loop': ParamSpec(False, 'repeat the bag until stopped', read_only=True),
    'topics': ParamSpec([], 'topics to play (default: all topics of the bag)', read_only=True),
    'reliable_topics': ParamSpec([], 'topics published RELIABLE + KEEP_ALL whatever QoS the '
                                 'bag recorded (e.g. /dmdsm/raw of a bag recorded from a '
                                 'sensor_data stream, for the RELIABLE subscribers of the '
                                 'graph: a reliable writer matches every reader)',
                                 read_only=True),
    'wait_for_subscribers': ParamSpec(0, 'matched subscriptions every waited-on topic needs '
                                      'before playback starts', 0, 1000, read_only=True),
    'wait_topics': ParamSpec([], 'topics whose subscribers are waited for (default: all '
                             'played topics)', read_only=True),
    'wait_timeout_s': ParamSpec(30.0, 'longest wait for subscribers [s]', 0.0, 3600.0,
                                read_only=True),
    'flow_window_mb': ParamSpec(64.0, 'at rate 0: data sent before waiting for the '
                                'acknowledgements of reliable subscribers [MB]', 0.01, 1e6,
                                read_only=True),
    'ack_timeout_s': ParamSpec(10.0, 'longest wait for acknowledgements at the end [s]', 0.0,
                               3600.0, read_only=True),
    'exit_when_done': ParamSpec(True, 'exit after the last message (false: keep running)',
                                read_only=True),
    'recover': ParamSpec(False, 'recover a bag whose recorder was killed (in place) before '
                         'playing it', read_only=True),
}


def _ro(node: Node, name: str) -> Any:
    """Declare parameter ``name`` of :data:`TABLE` (None for an unset string array)."""
    spec = TABLE[name]
    return declare(node, name, spec.default, spec.description, lo=spec.lo, hi=spec.hi,
                   read_only=spec.read_only)


class PlayerError(RuntimeError):
    """The bag cannot be played (exit code 2)."""


def _duration(t: Any) -> Duration | None:
    """A finite, non-zero rosbags QosTime as a Duration (None: default / infinite)."""
    if t.sec <= 0 and t.nsec <= 0:
        return None
    if t.sec >= 0x7FFFFFFF:
        return None
    return Duration(seconds=int(t.sec), nanoseconds=int(t.nsec))


def qos_to_rclpy(profiles: list[Qos]) -> QoSProfile:
    """Publisher QoS from a topic's recorded offered profiles (see module doc)."""
    if not profiles:
        return QoSProfile(history=HistoryPolicy.KEEP_ALL,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    reliable = all(q.reliability.value == QosReliability.RELIABLE.value for q in profiles)
    latched = all(q.durability.value == QosDurability.TRANSIENT_LOCAL.value for q in profiles)
    first = profiles[0]
    if first.history.value == QosHistory.KEEP_LAST.value and first.depth > 0:
        history, depth = HistoryPolicy.KEEP_LAST, int(first.depth)
    elif first.history.value == QosHistory.KEEP_ALL.value:
        history, depth = HistoryPolicy.KEEP_ALL, 0
    elif latched:
        history, depth = HistoryPolicy.KEEP_LAST, 1
    elif reliable:
        history, depth = HistoryPolicy.KEEP_ALL, 0
    else:
        history, depth = HistoryPolicy.KEEP_LAST, 100
    profile = QoSProfile(history=history, depth=depth,
                         reliability=(ReliabilityPolicy.RELIABLE if reliable
                                      else ReliabilityPolicy.BEST_EFFORT),
                         durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                     else DurabilityPolicy.VOLATILE))
    for attr in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        d = _duration(getattr(first, attr))
        if d is not None:
            setattr(profile, attr, d)
    if first.liveliness.value == int(LivelinessPolicy.MANUAL_BY_TOPIC):
        profile.liveliness = LivelinessPolicy.MANUAL_BY_TOPIC
    return profile


class PlayerNode(Node):
    """Publishes the messages of a bag with their recorded timing and QoS."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('player_node', **kwargs)
        self._stop = threading.Event()
        self._reader: BagReader | None = None
        self._worker: threading.Thread | None = None
        self.bag_path = _ro(self, 'bag')
        self.rate = _ro(self, 'rate')
        self.loop = _ro(self, 'loop')
        topics = _ro(self, 'topics')
        self.wait_count = _ro(self, 'wait_for_subscribers')
        wait_topics = _ro(self, 'wait_topics')
        reliable_topics = [t for t in (_ro(self, 'reliable_topics') or []) if t]
        self.wait_timeout_s = _ro(self, 'wait_timeout_s')
        self.flow_window_mb = _ro(self, 'flow_window_mb')
        self.ack_timeout_s = _ro(self, 'ack_timeout_s')
        self.exit_when_done = _ro(self, 'exit_when_done')
        self.recover = _ro(self, 'recover')
        if not self.bag_path:
            raise PlayerError('parameter bag (the bag directory to play) is required')
        try:
            self._reader = BagReader(self.bag_path, recover=self.recover,
                                     log=self.get_logger().warning)
        except BagError as exc:
            raise PlayerError(str(exc)) from exc
        bag_topics = self._reader.topics
        wanted = [t for t in (topics or []) if t]
        if wanted:
            missing = [t for t in wanted if t not in bag_topics]
            if missing:
                raise PlayerError(f"topics {', '.join(missing)} are not in bag "
                                  f"{self.bag_path} (it has {', '.join(sorted(bag_topics))})")
        self.topics = wanted or sorted(bag_topics)
        self._pubs: dict[str, Any] = {}
        self._reliable: list[Any] = []
        for topic in self.topics:
            info = bag_topics[topic]
            try:
                cls = message_class(info.msgtype)
            except LookupError as exc:
                raise PlayerError(f'cannot play {topic}: {exc}') from exc
            self._check_hash(topic, info.msgtype, info.rihs01)
            qos = (QoSProfile(history=HistoryPolicy.KEEP_ALL,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
                   if topic in reliable_topics else qos_to_rclpy(info.offered_qos))
            self._pubs[topic] = pub = self.create_publisher(cls, topic, qos)
            if qos.reliability == ReliabilityPolicy.RELIABLE:
                self._reliable.append(pub)
        self.wait_topics = [t for t in (wait_topics or []) if t] or list(self.topics)
        unknown = [t for t in self.wait_topics if t not in self._pubs]
        if unknown:
            raise PlayerError(f"wait_topics {', '.join(unknown)} are not played")
        self.diag = Diagnostics(self)
        self.diag.set('state', 'waiting')
        self.published = 0
        self.exit_code: int | None = None
        self.done = Future()
        self._worker = threading.Thread(target=self._play_guarded, name='player', daemon=True)

    def _check_hash(self, topic: str, msgtype: str, rihs01: str) -> None:
        try:
            installed = typestore().hash_rihs01(msgtype)
        except Exception:  # noqa: BLE001 - type unknown to the typestore: cannot compare
            return
        if rihs01 and installed != rihs01:
            self.get_logger().warning(
                f'{topic}: the bag was recorded with another definition of {msgtype} '
                f'({rihs01}) than the installed one ({installed}); subscribers may fail to '
                'decode it')

    def start(self) -> None:
        """Start the playback thread."""
        assert self._worker is not None
        self._worker.start()

    def stop(self) -> None:
        """Ask the playback thread to stop and wait for it."""
        self._stop.set()
        if self._worker is not None and self._worker.is_alive():
            self._worker.join(timeout=5.0)

    # -- playback (worker thread) -----------------------------------------------------------
    def _finish(self, code: int) -> None:
        self.exit_code = code
        if not self.done.done():
            self.done.set_result(code)

    def _play_guarded(self) -> None:
        try:
            self._finish(self._play())
        except BagError as exc:
            self.get_logger().error(str(exc))
            self._finish(EXIT_BAD_INPUT)
        except Exception as exc:  # noqa: BLE001 - report, never hang
            if self._stop.is_set():
                self._finish(EXIT_OK)
            else:
                self.get_logger().error(f'playback failed: {exc!r}')
                self._finish(EXIT_BAD_INPUT)

    def _wait_for_subscribers(self) -> bool:
        if self.wait_count <= 0:
            return True
        deadline = time.monotonic() + self.wait_timeout_s
        self.get_logger().info(f'waiting for {self.wait_count} subscriber(s) on '
                               f"{', '.join(self.wait_topics)}")
        while not self._stop.is_set():
            lacking = [t for t in self.wait_topics
                       if self._pubs[t].get_subscription_count() < self.wait_count]
            if not lacking:
                return True
            if time.monotonic() > deadline:
                self.get_logger().error(
                    f'no {self.wait_count} subscriber(s) on {", ".join(lacking)} after '
                    f'{self.wait_timeout_s:.1f} s; not playing')
                self.diag.status(ERROR, 'subscribers did not appear')
                return False
            time.sleep(0.01)
        return False

    def _wait_acked(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        for pub in self._reliable:
            left = max(0.0, deadline - time.monotonic())
            if not pub.wait_for_all_acked(Duration(seconds=left)):
                self.get_logger().warning(f'{pub.topic_name}: not every subscriber '
                                          f'acknowledged within {timeout_s:.1f} s')

    def _play(self) -> int:
        if not self._wait_for_subscribers():
            return EXIT_OK if self._stop.is_set() else EXIT_NO_SUBSCRIBERS
        self.diag.set('state', 'playing')
        self.diag.status(OK, 'playing')
        span_ns = max(0, self._reader.end_ns - self._reader.start_ns)
        n_bag = sum(self._reader.topics[t].count for t in self.topics)
        gap_ns = span_ns // max(1, n_bag - 1) if n_bag > 1 else 0
        t_begin = time.monotonic()
        self.get_logger().info(f'playing {n_bag} messages of {self.bag_path} '
                               f'({span_ns / 1e9:.3f} s recorded) at rate {self.rate:g}'
                               + (' in a loop' if self.loop else ''))
        iteration, offset_ns, t0_bag, t0_wall = 0, 0, None, 0.0
        since_ack = 0
        while not self._stop.is_set():
            for rec in self._reader.records(self.topics):
                if self._stop.is_set():
                    break
                if self.rate > 0:
                    t_rec = rec.t_ns + offset_ns
                    if t0_bag is None:
                        t0_bag, t0_wall = t_rec, time.monotonic()
                    delay = t0_wall + (t_rec - t0_bag) / 1e9 / self.rate - time.monotonic()
                    if delay > 0 and self._stop.wait(delay):
                        break
                if not publish_retrying(self._pubs[rec.topic], rec.data, self._stop, self.diag):
                    break  # stopping
                self.published += 1
                self.diag.count('published')
                since_ack += len(rec.data)
                if self.rate == 0 and since_ack >= self.flow_window_mb * 1e6:
                    self._wait_acked(self.ack_timeout_s)
                    since_ack = 0
            iteration += 1
            self.diag.set('iterations', iteration)
            if not self.loop:
                break
            offset_ns += span_ns + gap_ns
        if self._stop.is_set():
            return EXIT_OK
        self._wait_acked(self.ack_timeout_s)
        elapsed = time.monotonic() - t_begin
        self.diag.set('state', 'finished')
        self.diag.status(OK, 'finished')
        self.get_logger().info(f'playback finished: {self.published} messages on '
                               f'{len(self.topics)} topics in {elapsed:.3f} s')
        return EXIT_OK

    def destroy_node(self) -> None:
        self.stop()
        if self._reader is not None:
            self._reader.close()
            self._reader = None
        super().destroy_node()


def run(overrides: dict[str, Any] | None = None, args: list[str] | None = None) -> int:
    """Play a bag until done (or SIGINT / SIGTERM); returns the exit code (see module doc).

    Args:
        overrides: parameter values (e.g. ``{'bag': 'x', 'rate': 2.0}``).
        args: command-line arguments for rclpy (``--ros-args ...``).
    """
    enable_stack_dumps()
    try:
        params = [Parameter(k, value=v) for k, v in (overrides or {}).items()]
    except TypeError as exc:
        return refuse_to_start('player_node', f'bad parameter: {exc}')
    code = EXIT_OK
    try:
        use_dynamic_dds_history()
        context = init_context(args, 'player_node')
        if isinstance(context, int):
            return context
        with context:
            log = rclpy.logging.get_logger('player_node')
            try:
                node = start_node(functools.partial(PlayerNode, parameter_overrides=params),
                                  'player_node')
            except (PlayerError, BagError) as exc:
                log.error(str(exc))
                return EXIT_BAD_INPUT
            if isinstance(node, int):
                return node
            process_housekeeping(node)
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            try:
                with until_shutdown():
                    node.start()
                    executor.spin_until_future_complete(node.done)
                    code = node.exit_code if node.exit_code is not None else EXIT_OK
                    if code == EXIT_OK and not node.exit_when_done:
                        node.get_logger().info('playback done; still running '
                                               '(exit_when_done is false)')
                        executor.spin()
            finally:
                with shutting_down():
                    node.stop()
                    executor.remove_node(node)
                    node.destroy_node()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return code


def main(args: list[str] | None = None) -> int:
    return run(args=args)


if __name__ == '__main__':
    raise SystemExit(main())
