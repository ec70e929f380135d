"""driver_node: the DMDSM sensor's DAQ over a serial port -> /dmdsm/raw (RawScan).

A :class:`~dmdsm_driver.serial_reader.SerialReader` reads and parses frames in its own worker
thread (resynchronising after garbage, counting CRC errors, truncated frames, absurd
lengths, sequence gaps, and reconnecting with backoff when the port vanishes); the node never
blocks in ``main``. Each good frame becomes one RawScan:

* ``pose_source: encoders`` (rig): the encoder readings latched at the trigger are mapped to
  p_i, v_i and their covariances through the rig's kinematic parameters
  (:func:`dmdsm_driver.rig.forward`, parameters ``rig.*``);
* ``pose_source: topic`` (fingertip on a manipulator): the sensor pose comes from a
  ``geometry_msgs/PoseWithCovarianceStamped`` topic, interpolated at the trigger time; a
  pulse with no pose within ``pose_tolerance_s`` is dropped and counted (``dropped.no_pose``).
  A live pose stream lags the trigger: a pulse whose trigger is newer than the newest pose
  waits (pulses stay in seq order) for a pose at or after its trigger, at most
  ``pose_tolerance_s`` of wall time after its reception, so that it is interpolated instead of
  given the last pose held; after that wait it gets what the buffer holds (the newest pose if
  within the tolerance, else it is dropped).
  Poses are checked before they are kept (:meth:`~dmdsm_driver.pose_interp.PoseBuffer.offer`,
  the policy in :mod:`dmdsm_driver.pose_interp`); a rejected one is counted under
  ``rejected.<key>`` with its reason logged, and the node goes on:

  - ``bad_pose``: non-finite position, or a covariance that is not finite, symmetric and
    positive semi-definite within the tolerances tof applies to a RawScan (so no pulse made
    from an accepted pose is rejected by tof for its covariance);
  - ``pose_ahead``: stamped more than ``pose_max_ahead_s`` (default 1 s) after the trigger
    clock's "now": the ROS clock with ``stamp_source: ros``, else estimated from the pulses
    read (:class:`~dmdsm_driver.pose_interp.TriggerClock`: the least delayed pulse's trigger
    stamp advanced by the monotonic time since). Poses lag the triggers, so the bound is the
    clock skew between pose source and DAQ a deployment may have. Kept, such a pose would
    stay the newest for good and every later pulse would be dropped (``dropped.no_pose``).
    Poses kept that far ahead of a new "now" (accepted before the first pulse, or a trigger
    clock that went back when the device restarted) are dropped (``poses_pruned``, logged).
  - before the first pulse (``stamp_source: device``), a pose more than ``pose_max_ahead_s``
    older than the newest kept (the pose source restarted, or the newest was bogus) clears
    the buffer and starts it over (``pose_restarts``, logged). Afterwards an older pose is
    sorted in (``poses_out_of_order``): a late pose is harmless; a pose source restarted on
    its own clock serves no pulse (they are dropped, ``dropped.no_pose``) until its stamps are
    on the trigger clock again; when both clocks went back, the first pulse of the new epoch
    prunes the old poses and the next poses serve it.

Publication: the RawScans made within ``publish_period_s`` (default 5 ms) are published back
to back by a flusher thread, in seq order, instead of one at a time as they are read: the
nodes downstream take what waits every ``intake_period`` (``PolledIntake``) and work on a
burst as one batch, and a publisher costs less per message in a burst
(``bench/bench_transport.py``). The price is at most ``publish_period_s`` of latency; 0
publishes each pulse as it is read. The flusher also computes the encoder poses of its batch in one
``rig.forward`` call and serialises each RawScan straight from the arrays
(``messages.raw_cdr``), outside the lock the reader thread takes.

Stamps: ``header.stamp`` is the trigger time from the frame (device clock, ns) with
``stamp_source: device`` (default), or the ROS clock at reception with ``ros``. In topic mode
the pose stamps must be on the same clock as the trigger stamps.

Lifecycle: a managed node (``rclpy.lifecycle``; the ``~/change_state``, ``~/get_state``, ...
services of ROS 2 managed nodes). ``configure`` builds the serial reader (the port is not
opened yet), ``activate`` opens the port and starts reading, ``deactivate`` stops reading and
closes the port, then publishes every whole pulse it had read (what waited for a pose too:
with the poses held, or dropped and counted as ``dropped.no_pose``; a frame cut off by the
stop counts as ``serial.truncated``), so another program may use the port; the pulses the
sensor fires while the port is closed are counted as ``serial.missed_stopped`` on the next
activation (not as a gap). ``cleanup`` drops the reader, ``shutdown`` does both. A
transition that cannot be made (a reader still blocked publishing: a subscriber holds the
RELIABLE writer back) is refused with the reason, logged and counted
(``lifecycle_errors``); /diagnostics then says WARN with it. The publisher, the pose
subscription (the pose buffer keeps following the robot while inactive) and /diagnostics
(``lifecycle``: the state) stay up in every state. With ``autostart`` (default true) the
node configures and activates itself at start-up, i.e. behaves as an unmanaged node; with
``autostart:=false`` it waits unconfigured for a lifecycle manager.

Parameters: read-only ones are checked at start-up; a bad value (wrong type, out of range, a
vector without 3 finite entries, a zero beam) makes the node refuse to start with one error
line and exit code 2. ``pose_tolerance_s`` can be changed at run time (it applies at once);
rclpy rejects out-of-range values and the node keeps running.
"""

from __future__ import annotations

import collections
import sys
import threading
import time
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from dmdsm_common.diagnostics import ERROR, OK, WARN, Diagnostics
from dmdsm_common.messages import raw_cdr
from dmdsm_common.node import publish_retrying, run_node
from dmdsm_common.params import ParamSpec, apply_cpu_priority, cpu_priority, declare_table
from dmdsm_common.qos import QOS_CHOICES, stream_profile
from dmdsm_driver.pose_interp import Pose, PoseBuffer, TriggerClock
from dmdsm_driver.protocol import FLAG_ENCODERS_VALID, MAX_SAMPLES, Frame
from dmdsm_driver.rig import RigParams, forward
from dmdsm_driver.serial_reader import SerialReader
from dmdsm_msgs.msg import RawScan

_DEFAULT_RIG = RigParams()

TABLE: dict[str, ParamSpec] = {
    'port': ParamSpec('/dev/ttyUSB0', 'serial device (or pty path) of the sensor DAQ',
                      read_only=True),
    'baudrate': ParamSpec(3_000_000, 'line rate [baud] (ignored by pseudo-terminals)', 300,
                          100_000_000, read_only=True),
    'timeout_s': ParamSpec(0.05, 'serial read timeout [s]', 0.001, 5.0, read_only=True),
    'reconnect_max_s': ParamSpec(2.0, 'longest wait between reconnect attempts [s]', 0.01,
                                 60.0, read_only=True),
    'max_samples': ParamSpec(65536, 'largest sample count a frame may claim', 16, MAX_SAMPLES,
                             read_only=True),
    'frame_id': ParamSpec('base', 'base frame {B} of positions and directions',
                          read_only=True),
    'stamp_source': ParamSpec('device', 'header.stamp from the frame trigger time (device) or '
                              'the ROS clock at reception (ros)', choices=('device', 'ros'),
                              read_only=True),
    'pose_source': ParamSpec('encoders', 'sensor pose from the latched rig encoders or from a '
                             'PoseWithCovarianceStamped topic', choices=('encoders', 'topic'),
                             read_only=True),
    'pose_topic': ParamSpec('/dmdsm/sensor_pose', 'pose topic (pose_source: topic)',
                            read_only=True),
    'pose_qos': ParamSpec('reliable', 'QoS of the pose subscription: reliable (no pose lost; '
                          'matches RELIABLE publishers only) or sensor_data (best effort: '
                          'matches every publisher, e.g. a robot driver publishing with '
                          'sensor-data QoS); an incompatible publisher is logged and counted '
                          '(pose_qos_incompatible)', choices=QOS_CHOICES, read_only=True),
    'pose_tolerance_s': ParamSpec(0.05, 'a pulse needs poses within this of its trigger [s]',
                                  0.0, 10.0),
    'pose_max_ahead_s': ParamSpec(1.0, 'a pose stamped more than this after the trigger clock '
                                  '(its "now" estimated from the pulses read, or the ROS clock '
                                  'with stamp_source: ros) is rejected: the largest clock '
                                  'skew between pose source and DAQ; before the first pulse '
                                  'a pose this much older than the newest kept restarts the '
                                  'buffer [s]', 0.01, 3600.0),
    'pose_buffer': ParamSpec(2000, 'poses kept for interpolation', 2, 1_000_000,
                             read_only=True),
    'beam_axis': ParamSpec([0.0, 0.0, 1.0], 'beam direction in the sensor frame (topic mode)',
                           read_only=True),
    'rig.axis': ParamSpec([float(v) for v in _DEFAULT_RIG.axis], 'turntable axis point (table '
                          'plane) in stage coordinates [m]', read_only=True),
    'rig.mount': ParamSpec([float(v) for v in _DEFAULT_RIG.mount], 'sensor acoustic centre '
                           'relative to the carriage reference [m]', read_only=True),
    'rig.beam': ParamSpec([float(v) for v in _DEFAULT_RIG.beam], 'beam direction in the stage '
                          'frame', read_only=True),
    'rig.sigma_xyz': ParamSpec([float(v) for v in _DEFAULT_RIG.sigma_xyz], 'stage encoder '
                               'accuracy per axis, 1 sigma [m]', read_only=True),
    'rig.sigma_theta': ParamSpec(float(_DEFAULT_RIG.sigma_theta), 'turntable encoder accuracy, '
                                 '1 sigma [rad]', 0.0, 1.0, read_only=True),
    'rig.sigma_beam': ParamSpec(float(_DEFAULT_RIG.sigma_beam), 'beam pointing accuracy, '
                                '1 sigma [rad]', 0.0, 1.0, read_only=True),
    'qos': ParamSpec('reliable', 'QoS of /dmdsm/raw', choices=QOS_CHOICES, read_only=True),
    'wait_for_subscribers': ParamSpec(0, 'hold the first pulse until /dmdsm/raw has matched this '
                                      'many subscriptions (frames wait in the port buffer, '
                                      'none is lost); 0 = publish at once', 0, 1000,
                                      read_only=True),
    'publish_period_s': ParamSpec(0.005, 'publish the pulses read within this period back to '
                                  'back (fewer wake-ups downstream); adds at most this much '
                                  'latency [s]; 0 = each pulse at once', 0.0, 0.1,
                                  read_only=True),
    'wait_timeout_s': ParamSpec(30.0, 'longest hold for wait_for_subscribers [s]; then publish '
                                'anyway (logged)', 0.0, 3600.0, read_only=True),
    'outbox_limit': ParamSpec(100_000, 'most pulses read and waiting to be published (a '
                              'subscriber that stopped acknowledging holds the RELIABLE writer '
                              'back); beyond it a pulse is dropped and counted '
                              '(dropped.outbox_full), never silently', 10, 10_000_000,
                              read_only=True),
    'cpu_priority': cpu_priority('normal'),
    'autostart': ParamSpec(True, 'configure and activate at start-up; false: start '
                           'unconfigured and wait for a lifecycle manager (change_state)',
                           read_only=True),
}


def rig_from_values(values: dict) -> RigParams:
    """RigParams from resolved ``rig.*`` parameter values.

    Raises:
        ValueError: a vector parameter without 3 finite entries or a zero beam.
    """
    vecs = {}
    for key in ('axis', 'mount', 'beam', 'sigma_xyz'):
        v = np.asarray(values['rig.' + key], dtype=np.float64)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ValueError(f'rig.{key} must be 3 finite numbers, got {values["rig." + key]}')
        vecs[key] = v
    if np.linalg.norm(vecs['beam']) == 0:
        raise ValueError('rig.beam must not be zero')
    if np.any(vecs['sigma_xyz'] < 0):
        raise ValueError(f'rig.sigma_xyz must not be negative, got {values["rig.sigma_xyz"]}')
    return RigParams(axis=vecs['axis'], mount=vecs['mount'], beam=vecs['beam'],
                     sigma_xyz=vecs['sigma_xyz'], sigma_theta=values['rig.sigma_theta'],
                     sigma_beam=values['rig.sigma_beam'])


def beam_axis_from_values(values: dict) -> np.ndarray:
    """The ``beam_axis`` parameter as a unit vector.

    Raises:
        ValueError: not 3 finite numbers, or zero.
    """
    a = np.asarray(values['beam_axis'], dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) == 0:
        raise ValueError(f'beam_axis must be 3 finite numbers, not all zero, got '
                         f'{values["beam_axis"]}')
    return a / np.linalg.norm(a)


def rig_parameters(rig: RigParams) -> dict:
    """Driver parameter overrides that reproduce ``rig`` (e.g. a scene's rig)."""
    return {'rig.axis': [float(v) for v in rig.axis], 'rig.mount': [float(v) for v in rig.mount],
            'rig.beam': [float(v) for v in rig.beam],
            'rig.sigma_xyz': [float(v) for v in rig.sigma_xyz],
            'rig.sigma_theta': float(rig.sigma_theta), 'rig.sigma_beam': float(rig.sigma_beam)}


class _DriverDiagnostics(Diagnostics):
    """Diagnostics whose gauges are refreshed right before every publication (so the first
    /diagnostics message already holds the serial counters, and none is a period stale)."""

    def __init__(self, node: Any, refresh: Any, **kw: Any) -> None:
        self._refresh = refresh
        super().__init__(node, **kw)

    def publish(self) -> None:
        """Refresh the gauges, then publish."""
        self._refresh()
        super().publish()


class DriverNode(LifecycleNode):
    """Publishes one RawScan per good frame read from the sensor's serial port (a managed
    node: the port is open while it is active, see the module docstring).

    Raises (from the constructor):
        ValueError, rclpy ParameterException: a bad parameter value (see :func:`main`).
    """

    def __init__(self) -> None:
        super().__init__('driver_node')
        self.reader: SerialReader | None = None
        self.values = declare_table(self, TABLE)
        priority = apply_cpu_priority(self, self.values['cpu_priority'])
        self.rig = rig_from_values(self.values)
        beam_axis = beam_axis_from_values(self.values)
        self.add_post_set_parameters_callback(self._on_params_set)
        self._lock = threading.RLock()  # pose buffer, pending pulses, publication order
        self._poses: PoseBuffer | None = None
        self._trigger_clock = TriggerClock()  # "now" on the trigger clock (stamp_source device)
        self._pending: collections.deque[tuple[float, int, Frame]] = collections.deque()
        self._pub = self.create_publisher(RawScan, '/dmdsm/raw',
                                          stream_profile(self.values['qos']))
        self.diag = _DriverDiagnostics(self, self._update_diagnostics,
                                       hardware_id=self.values['port'])
        self.diag.set('cpu_priority', priority)
        if self.values['pose_source'] == 'topic':
            self._poses = PoseBuffer(max_len=self.values['pose_buffer'],
                                     tolerance_ns=int(round(self.values['pose_tolerance_s']
                                                            * 1e9)),
                                     beam_axis=beam_axis,
                                     max_ahead_ns=int(round(self.values['pose_max_ahead_s']
                                                            * 1e9)))
            self._pose_sub = self.create_subscription(
                PoseWithCovarianceStamped, self.values['pose_topic'], self._on_pose,
                stream_profile(self.values['pose_qos']),
                event_callbacks=SubscriptionEventCallbacks(
                    incompatible_qos=self._on_pose_qos_incompatible))
            self._release_timer = self.create_timer(0.01, self._release)
        self._matched = self.values['wait_for_subscribers'] == 0
        # (stamp_ns, frame, pose or None) read, not yet published (publish_period_s)
        self._outbox: list[tuple[int, Frame, tuple[np.ndarray, ...] | None]] = []
        self._outbox_since = 0.0
        self._out_cv = threading.Condition(self._lock)
        self._closing = False
        self._in_flight = 0  # pulses the flusher took from the outbox and is publishing
        self._stopping = threading.Event()  # set while a transition stops the reader
        self._drain = False  # _stop_reading waits: the flusher publishes without its period
        self._old_reader: SerialReader | None = None  # told to stop, not yet finished
        self._transition_error = ''  # why the last transition failed ('' if it did not)
        self._flusher: threading.Thread | None = None
        if self.values['publish_period_s'] > 0:
            self._flusher = threading.Thread(target=self._flush_loop, name='raw_flusher',
                                             daemon=True)
            self._flusher.start()
        self._lifecycle = 'unconfigured'
        self.diag.set('lifecycle', self._lifecycle)
        if self.values['autostart']:
            for step in (self.trigger_configure, self.trigger_activate):
                if step() != TransitionCallbackReturn.SUCCESS:
                    raise ValueError(f'autostart: {step.__name__} failed: '
                                     f'{self._transition_error or "see the log"}')

    # -- lifecycle ---------------------------------------------------------------------------
    def _set_lifecycle(self, state: str) -> None:
        self._lifecycle = state
        self.diag.set('lifecycle', state)

    def _transition(self, name: str, step: Any, state: LifecycleState
                    ) -> TransitionCallbackReturn:
        """Run a transition's work; an exception is logged and counted (rclpy would turn it
        into a silent ERROR) and handled by :meth:`on_error`. What went wrong in it stays on
        /diagnostics until the next transition."""
        self._transition_error = ''
        try:
            return step(state)
        except Exception as exc:  # noqa: BLE001 - reported, then the state machine's error path
            self._refused(f'{name} failed from {state.label}: {exc!r}')
            return TransitionCallbackReturn.ERROR

    def _refused(self, why: str) -> TransitionCallbackReturn:
        """Log and count a transition that cannot be made; it fails, the node goes on."""
        self._transition_error = why
        self.diag.count('lifecycle_errors')
        self.get_logger().error(why)
        return TransitionCallbackReturn.FAILURE

    def _reader_running(self, wait: float = 2.0) -> bool:
        """A reader thread of an earlier activation is still alive after ``wait`` [s] (it was
        told to stop while blocked publishing): no second reader may open the port."""
        for reader in (self.reader, self._old_reader):
            if reader is not None and reader.running and not reader.stop(wait):
                return True
        self._old_reader = None
        return False

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition('configure', self._configure, state)

    def _configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Build the serial reader; the port is opened on activate."""
        if self._reader_running():
            return self._refused('configure refused: the reader of the last activation has '
                                 'not stopped yet (blocked publishing?); try again')
        self.reader = SerialReader(self.values['port'], self.values['baudrate'],
                                   self.values['timeout_s'], on_frame=self._on_frame,
                                   use_queue=False, max_samples=self.values['max_samples'],
                                   backoff_max=self.values['reconnect_max_s'])
        self._set_lifecycle('inactive')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition('activate', self._activate, state)

    def _activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the port (retried with backoff while it is missing) and start reading."""
        if self._reader_running():
            return self._refused('activate refused: the reader of the last activation has '
                                 'not stopped yet (blocked publishing?); try again')
        self._stopping.clear()
        self.reader.start()
        self._set_lifecycle('active')
        self.get_logger().info(f"reading {self.values['port']} "
                               f"(pose from {self.values['pose_source']})")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition('deactivate', self._deactivate, state)

    def _deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop reading (the port is closed), then publish every pulse read."""
        if self._stop_reading():
            self.get_logger().info(f"stopped reading {self.values['port']} (port closed, "
                                   'every pulse read published)')
        self._set_lifecycle('inactive')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition('cleanup', self._cleanup, state)

    def _cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drop the reader (its counters stay on /diagnostics until the next configure)."""
        if self._reader_running():
            return self._refused('cleanup refused: the reader has not stopped yet (blocked '
                                 'publishing?); try again')
        self._drop_reader()
        self._set_lifecycle('unconfigured')
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._transition('shutdown', self._shutdown, state)

    def _shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """From any state: stop reading (publishing what was read) and drop the reader."""
        if self.reader is not None:
            self._stop_reading()
        self._drop_reader()
        self._set_lifecycle('finalized')
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """After a failed transition: stop reading and drop the reader (-> unconfigured)."""
        try:
            if self.reader is not None:
                self._stop_reading()
        except Exception as exc:  # noqa: BLE001 - the node stays up, unconfigured
            self.get_logger().error(f'error processing: {exc!r}')
        self._drop_reader()
        self._set_lifecycle('unconfigured')
        return TransitionCallbackReturn.SUCCESS

    def _drop_reader(self) -> None:
        """Forget the reader; one still finishing is kept to be waited for."""
        if self.reader is not None and self.reader.running:
            self._old_reader = self.reader
        self.reader = None
        self.diag.set('serial.connected', False)

    def _stop_reading(self, timeout: float = 10.0) -> bool:
        """Stop the reader (it closes the port and delivers the whole frames its parser still
        holds; a frame cut off by the stop counts as truncated), release the pulses waiting
        for a pose, and wait until the flusher has published the outbox. Returns whether all
        of it happened within ``timeout`` [s]; what did not is logged and counted
        (``lifecycle_errors``) and finishes by itself (a subscriber that holds the RELIABLE
        writer back delays it)."""
        deadline = time.monotonic() + timeout
        self._stopping.set()  # ends a hold for wait_for_subscribers
        if self.reader is not None and not self.reader.stop(timeout):
            self._refused(f'the serial reader did not stop within {timeout} s (blocked '
                          'publishing: a subscriber of /dmdsm/raw holds the writer back?); it '
                          'stops once that publication is done')
            return False
        if self._poses is not None:
            self._release(force=True)
        if self._flusher is None:
            return True
        with self._out_cv:
            try:
                while self._outbox or self._in_flight:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        n = len(self._outbox) + self._in_flight
                        self._refused(f'{n} pulses read were not yet published {timeout} s '
                                      'after the reader stopped (a subscriber of /dmdsm/raw '
                                      'holds the writer back?); they are published when it '
                                      'lets them')
                        return False
                    self._drain = True  # the flusher publishes at once, without its period
                    self._out_cv.notify_all()
                    self._out_cv.wait(left)
            finally:
                self._drain = False
        return True

    def _on_pose_qos_incompatible(self, event: Any) -> None:
        """A pose publisher this subscription cannot match (e.g. BEST_EFFORT against
        pose_qos reliable): no pose of it will arrive, so say how to fix it."""
        self.diag.count('pose_qos_incompatible')
        self.get_logger().error(
            f"a publisher of {self.values['pose_topic']} offers a QoS the pose subscription "
            f"(pose_qos {self.values['pose_qos']!r}) cannot match (policy "
            f'{getattr(event, "last_policy_kind", "?")}); its poses never arrive: start the '
            'driver with pose_qos:=sensor_data for a best-effort publisher',
            throttle_duration_sec=5.0)

    def _on_params_set(self, params: list[Any]) -> None:
        """Apply run-time changes (rclpy has already checked types and ranges)."""
        with self._lock:
            for prm in params:
                if prm.name == 'pose_tolerance_s':
                    self.values[prm.name] = float(prm.value)
                    if self._poses is not None:
                        self._poses.tolerance_ns = int(round(float(prm.value) * 1e9))
                elif prm.name == 'pose_max_ahead_s':
                    self.values[prm.name] = float(prm.value)
                    if self._poses is not None:
                        self._poses.max_ahead_ns = int(round(float(prm.value) * 1e9))

    def _trigger_now(self) -> int | None:
        """The trigger clock's "now" [ns]: the ROS clock with ``stamp_source: ros``, else the
        estimate from the pulses read (None before the first)."""
        if self.values['stamp_source'] == 'ros':
            return self.get_clock().now().nanoseconds
        return self._trigger_clock.now(time.monotonic_ns())

    def _prune_ahead(self, now_ns: int | None, why: str) -> None:
        """Drop the poses kept that are stamped too far after ``now_ns`` (lock held)."""
        if now_ns is None:
            return
        n = self._poses.prune_ahead(now_ns)
        if n:
            self.diag.count('poses_pruned', n)
            self.get_logger().warning(
                f'{n} pose(s) stamped more than pose_max_ahead_s '
                f'{self.values["pose_max_ahead_s"]} s after the trigger clock dropped ({why})',
                throttle_duration_sec=1.0)

    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        try:
            pose = Pose.make(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                             (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), msg.pose.covariance)
        except ValueError as exc:
            self.diag.reject('bad_pose', str(exc))
            return
        with self._lock:
            now_ns = self._trigger_now()
            self._prune_ahead(now_ns, 'the trigger clock went back')
            offer = self._poses.offer(pose, now_ns)
        if offer.outcome == 'rejected':
            self.diag.reject(offer.key, f'stamp {pose.stamp_ns} ns: {offer.reason}')
            return
        if offer.outcome == 'restart':
            self.diag.count('pose_restarts')
            self.get_logger().warning(f'{offer.reason}: {offer.dropped} pose(s) dropped, '
                                      'the pose buffer starts over', throttle_duration_sec=1.0)
        elif offer.outcome == 'out_of_order':
            self.diag.count('poses_out_of_order')
        self.diag.count('poses')
        self._release()

    def _hold_until_matched(self) -> None:
        """Before the first pulse: wait (in the reader thread) until our publisher has matched
        ``wait_for_subscribers`` subscriptions. Seeing a subscriber in the graph does not mean
        the publisher has matched it yet; a RELIABLE VOLATILE sample published before the
        match is never delivered to it."""
        want = self.values['wait_for_subscribers']
        deadline = time.monotonic() + self.values['wait_timeout_s']
        while (self._pub.get_subscription_count() < want and time.monotonic() < deadline
               and not self._stopping.is_set()):
            time.sleep(0.01)
        if self._stopping.is_set():
            return  # cut short by a deactivation: the next activation holds again
        if self._pub.get_subscription_count() < want:
            self.get_logger().warning(f'only {self._pub.get_subscription_count()} of {want} '
                                      'subscriptions matched; publishing anyway')
        self._matched = True

    def _on_frame(self, frame: Frame) -> None:
        """Runs in the reader thread for every good frame."""
        t_read = time.monotonic_ns()  # before a hold: the trigger clock's offset (TriggerClock)
        if not self._matched:
            self._hold_until_matched()
        try:
            if frame.n_samples == 0:
                self.diag.reject('empty_frame', f'seq {frame.seq}: no samples')
                return
            if self.values['stamp_source'] == 'device':
                stamp_ns = int(frame.stamp_ns)
            else:
                stamp_ns = self.get_clock().now().nanoseconds
            if self._poses is None:
                if not frame.flags & FLAG_ENCODERS_VALID:
                    # the encoder fields mean nothing then (docs/protocol.md): no pose
                    self.diag.reject('encoders_invalid', f'seq {frame.seq}: the frame says its '
                                     'encoder readings are not valid (pose_source: encoders)')
                    return
                if self._flusher is not None:  # the flusher computes the poses of its batch
                    self._enqueue(stamp_ns, frame, None)
                    return
                p, cov_p, v, cov_v = (a[0] for a in forward(frame.encoders[None, :], self.rig))
                self._publish(frame, stamp_ns, p, cov_p, v, cov_v)
                return
            with self._lock:
                if self.values['stamp_source'] == 'device':
                    went_back = self._trigger_clock.observe(stamp_ns, t_read)
                    self._prune_ahead(self._trigger_clock.now(time.monotonic_ns()),
                                      'the trigger clock went back: device restarted?'
                                      if went_back else 'kept before a pulse showed the '
                                      'trigger clock')
                else:
                    self._prune_ahead(stamp_ns, 'the ROS clock went back')
                self._pending.append((time.monotonic(), stamp_ns, frame))
            self._release()
        except Exception as exc:
            self.diag.count('dropped.error')
            self.get_logger().error(f'seq {frame.seq}: pulse dropped: {exc!r}',
                                    throttle_duration_sec=1.0)
            raise

    def _release(self, force: bool = False) -> None:
        """Publish the pending pulses (oldest first) that have a pose at or after their trigger,
        or waited ``pose_tolerance_s`` since reception (or all, ``force``); interpolate their
        pose, or drop them if there is none within the tolerance. Holds the lock while
        publishing, so the order stays that of the seqs."""
        with self._lock:
            now = time.monotonic()
            while self._pending:
                t_rx, stamp_ns, frame = self._pending[0]
                newest = self._poses.newest_stamp
                if (not force and (newest is None or newest < stamp_ns)
                        and now - t_rx < self.values['pose_tolerance_s']):
                    break
                self._pending.popleft()
                pose = self._poses.interpolate(stamp_ns)
                if pose is None:
                    self.diag.count('dropped.no_pose')
                    self.get_logger().warning(
                        f'seq {frame.seq}: no pose within {self.values["pose_tolerance_s"]} s of '
                        'the trigger; pulse dropped', throttle_duration_sec=1.0)
                    continue
                try:
                    self._publish(frame, stamp_ns, pose.position, pose.position_cov,
                                  pose.direction, pose.direction_cov)
                except Exception as exc:  # noqa: BLE001 - one bad pulse must not stall the rest
                    self.diag.count('dropped.error')
                    self.get_logger().error(f'seq {frame.seq}: pulse dropped: {exc!r}',
                                            throttle_duration_sec=1.0)

    def _publish(self, frame: Frame, stamp_ns: int, p: np.ndarray, cov_p: np.ndarray,
                 v: np.ndarray, cov_v: np.ndarray) -> None:
        if self._flusher is not None:
            self._enqueue(stamp_ns, frame, (p, cov_p, v, cov_v))
            return
        publish_retrying(self._pub, self._cdr(frame, stamp_ns, (p, cov_p, v, cov_v)),
                         diag=self.diag)
        self.diag.count('published')

    def _cdr(self, frame: Frame, stamp_ns: int, pose: tuple[np.ndarray, ...]) -> bytes:
        """The RawScan of a frame and its pose, serialised (published as bytes)."""
        return raw_cdr(self.values['frame_id'], stamp_ns, frame.seq, frame.scan_id,
                       frame.sample_rate, frame.voltage(), *pose)

    def _enqueue(self, stamp_ns: int, frame: Frame, pose: tuple[np.ndarray, ...] | None
                 ) -> None:
        """Hand a pulse to the flusher; ``pose`` None: from the frame's encoders, computed
        by the flusher for its whole batch (``rig.forward`` costs ~0.1 ms per call)."""
        with self._out_cv:
            if len(self._outbox) >= self.values['outbox_limit']:
                full = True
            else:
                full = False
                if not self._outbox:
                    self._outbox_since = time.monotonic()
                    self._out_cv.notify()
                self._outbox.append((stamp_ns, frame, pose))
        if full:
            self.diag.count('dropped.outbox_full')
            self.get_logger().error(
                f"pulse seq {frame.seq} dropped: {self.values['outbox_limit']} pulses wait to "
                'be published (outbox_limit); a subscriber of /dmdsm/raw stopped '
                'acknowledging?', throttle_duration_sec=1.0)

    def _flush_loop(self) -> None:
        """Flusher thread: publish the outbox ``publish_period_s`` after its first pulse."""
        period = self.values['publish_period_s']
        while True:
            with self._out_cv:
                while not self._outbox and not self._closing:
                    self._out_cv.wait()
                if self._closing and not self._outbox:
                    return
                delay = self._outbox_since + period - time.monotonic()
                if delay > 0 and not self._closing and not self._drain:
                    self._out_cv.wait(delay)  # woken early by close or a deactivation
            self._flush_outbox()

    def _flush_outbox(self) -> None:
        """Publish what the outbox holds, oldest first. Only the flusher publishes, so the
        order is the outbox's without holding the lock (the reader keeps reading)."""
        with self._lock:
            items, self._outbox = self._outbox, []
            self._in_flight = len(items)
        try:
            self._publish_items(items)
        finally:
            with self._out_cv:
                self._in_flight = 0
                self._out_cv.notify_all()

    def _publish_items(self, items: list[tuple[int, Frame, tuple[np.ndarray, ...] | None]]
                       ) -> None:
        """Publish the flusher's batch in order, computing the encoder poses it lacks."""
        need = [i for i, (_, _, pose) in enumerate(items) if pose is None]
        poses: dict[int, tuple[np.ndarray, ...]] = {}
        forward_error: Exception | None = None
        if need:
            try:
                p, cov_p, v, cov_v = forward(np.stack([items[i][1].encoders for i in need]),
                                             self.rig)
                poses = {i: (p[k], cov_p[k], v[k], cov_v[k]) for k, i in enumerate(need)}
            except Exception as exc:  # noqa: BLE001 - reported per pulse below
                forward_error = exc
        for i, (stamp_ns, frame, pose) in enumerate(items):
            try:
                if pose is None:
                    if forward_error is not None:
                        raise forward_error
                    pose = poses[i]
                publish_retrying(self._pub, self._cdr(frame, stamp_ns, pose), diag=self.diag)
            except Exception as exc:  # noqa: BLE001 - one bad pulse must not stop the rest
                self.diag.count('dropped.error')
                self.get_logger().error(f'seq {frame.seq}: pulse dropped: {exc!r}',
                                        throttle_duration_sec=1.0)
            else:
                self.diag.count('published')

    def _update_diagnostics(self) -> None:
        if self.reader is None:
            if self._transition_error:
                self.diag.status(WARN, f'{self._lifecycle}: {self._transition_error}')
            else:
                self.diag.status(OK, f'{self._lifecycle}: not reading (lifecycle)')
            return
        st = self.reader.stats()
        for key in ('frames', 'crc_errors', 'truncated', 'bad_length', 'bad_header', 'resyncs',
                    'garbage_bytes', 'gaps', 'lost', 'restarts', 'duplicates', 'reconnects',
                    'disconnects', 'open_failures', 'callback_errors', 'bytes',
                    'missed_stopped'):
            self.diag.set('serial.' + key, getattr(st, key))
        self.diag.set('serial.rate_hz', f'{st.rate_hz:.1f}')
        self.diag.set('serial.connected', st.connected)
        if self._poses is not None:
            with self._lock:
                self.diag.set('pending', len(self._pending))
        if self._lifecycle != 'active':
            self.diag.status(WARN if self._transition_error else OK,
                             f'{self._lifecycle}: port {self.values["port"]} closed (lifecycle)'
                             + (f'; {self._transition_error}' if self._transition_error
                                else ''))
        elif not st.connected:
            self.diag.status(ERROR, f'port {self.values["port"]} not open: {st.last_error}')
        elif st.gaps or st.crc_errors:
            self.diag.status(WARN, f'{st.lost} pulses lost in {st.gaps} gaps, '
                             f'{st.crc_errors} CRC errors')
        else:
            self.diag.status(OK, f'{st.rate_hz:.0f} pulses/s')

    def destroy_node(self) -> None:
        """Stop the reader (safe on a node whose constructor failed), publish what waits."""
        if getattr(self, '_stopping', None) is not None:
            self._stopping.set()  # ends a hold for wait_for_subscribers
        readers = [r for r in (getattr(self, 'reader', None), getattr(self, '_old_reader', None))
                   if r is not None]
        for reader in readers:
            reader.stop(5.0)
        if readers and self._poses is not None:
            self._release(force=True)
        if getattr(self, '_flusher', None) is not None:
            with self._out_cv:
                self._closing = True
                self._out_cv.notify_all()
            self._flusher.join(timeout=5.0)  # it publishes what the outbox holds, then ends
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Console entry point: exit 2 with one line on a bad parameter, 0 on SIGINT/SIGTERM."""
    return run_node(DriverNode, 'driver_node', args)


if __name__ == '__main__':
    sys.exit(main())
