"""msm_node: /dmdsm/raw + /dmdsm/fusion/points (+ contour) -> the labelled map M.

RawScans are classified (BOSS MSL distribution a_i) in a worker thread as they arrive and
joined with the fused points by ``seq`` in bounded buffers (``join_limit`` unmatched entries
each; beyond it the oldest are evicted and counted). A map thread rebuilds the map (LNF + MBS
+ SVM over every scan point, interpolated contour points labelled by the hyperplanes) at most
``map_rate`` times a second when something changed, by default in a child process at idle
CPU priority (``map_process``, :class:`dmdsm_common.threads.BackgroundProcess`, Linux
``SCHED_IDLE``: the rebuild, most of this node's CPU at 1000 pulses/s, then shares neither
the GIL with the intake and the classification nor a core the per-pulse path wants; the same
function on the same snapshot, so the same map; starved, fewer maps are published, none
queues; a dead child is replaced at the next rebuild), and publishes /dmdsm/msm/map,
/dmdsm/msm/boundaries (MarkerArray: one plane patch per hyperplane and the 95 % contour
band) and, once, /dmdsm/msm/classes (transient local). ``/dmdsm/msm/reset`` (Trigger) clears
the map for a new object: the next map published is empty. With ``model`` empty the node
takes the shipped model whose classes equal ``expected_classes`` (as ``dmdsm process``
does). A model that cannot be found or loaded, or whose classes do not fit
``expected_classes``, is refused with a clear error; the node then stays up, reports ERROR
on /diagnostics and rejects pulses with reason ``no_model``. A RawScan whose length differs
from the model's, or whose voltage holds NaN/Inf, is rejected alone (the other pulses of its
batch are classified). RawScans are taken as CDR bytes and read on the classify thread
(``messages.raw_from_cdr``); bytes that are not a RawScan are rejected as
``unreadable_rawscan``.

Parameters that are not read-only (``lnf.*``, ``mbs.*``, ``svm.*``, ``map_rate``) may be
changed at run time; the map is rebuilt with the new values.

The node is off the per-pulse path (nothing waits for the map pulse by pulse); with
``cpu_priority:=idle`` all its threads run at Linux ``SCHED_IDLE``, on the cores the
per-pulse stages leave free: lower fused-point latency, but under a sustained load near the
machine's capacity the map falls behind without bound (a 10-minute soak at 1000/s on two
cores: 2.5 GB of queued pulses), so the default is ``normal`` (docs/performance.md). Composed
with the per-pulse nodes in one process (``stages``) it keeps the process's priority.
The intake thread alone runs at ``intake_priority`` (default ``realtime``): it takes and
acknowledges every RawScan and fused cloud as they come even while classification falls
behind, so the backlog waits in this node's queue instead of filling the driver's and
fusion's RELIABLE writer histories and holding the per-pulse path back.
"""

from __future__ import annotations

import collections
import functools
import queue
import sys
import threading
import time
from typing import Any

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from dmdsm_common.diagnostics import ERROR, OK, Diagnostics
from dmdsm_common.memory import BacklogTrim
from dmdsm_common.messages import RawScanView, raw_to_arrays, read_raws, voltage_array
from dmdsm_common.node import PolledIntake, run_node
from dmdsm_common.params import (
    QUEUE_LIMIT,
    ParamSpec,
    apply_cpu_priority,
    apply_intake_priority,
    cpu_priority,
    declare_table,
    intake_period,
    intake_priority,
)
from dmdsm_common.pointcloud import PointCloudError, from_cdr, to_array, to_cdr
from dmdsm_common.qos import QOS_CHOICES, latched, stream_profile, throttled
from dmdsm_common.threads import BackgroundProcess
from dmdsm_msgs.msg import ClassSet, RawScan
from dmdsm_msm.markers import boundary_cdr
from dmdsm_msm.params import TABLE
from dmdsm_msm.stage import (
    CONTOUR_FIELDS,
    FUSED_FIELDS,
    MapResult,
    MSMStage,
    build_map,
    load_stage,
    map_dtype,
    mbs_config,
    model_for_classes,
    validate_cloud_rows,
)

CLASSIFY_BATCH_MAX = 256  # RawScans a classify call takes at most, when more are queued

NODE_TABLE = {
    **TABLE,
    'qos': ParamSpec('reliable', 'QoS of the per-pulse input topics', choices=QOS_CHOICES,
                     read_only=True),
    'map_rate': ParamSpec(2.0, 'most map rebuilds per second [Hz]', 0.01, 100.0),
    'map_process': ParamSpec(True, 'rebuild the map in a child process at idle CPU priority '
                             '(SCHED_IDLE; shares no GIL or core with the intake, the '
                             'classification or the per-pulse path); false: in a thread of '
                             'this process', read_only=True),
    'intake_period': intake_period(0.02),
    'cpu_priority': cpu_priority('normal'),
    'intake_priority': intake_priority('realtime'),
    'classify_wait': ParamSpec(0.15, 'longest wait [s] after a RawScan for more to classify in '
                               'the same BOSS call (up to classify_batch); 0 classifies what '
                               'is queued', 0.0, 1.0),
    'classify_batch': ParamSpec(128, 'RawScans a BOSS call waits for (at most classify_wait); '
                                'larger calls cost less per pulse, the map waits longer',
                                1, CLASSIFY_BATCH_MAX),
    'queue_limit': QUEUE_LIMIT,
    'join_limit': ParamSpec(100_000, 'unmatched pulses kept per input while waiting for the '
                            'other input', 10, 10_000_000, read_only=True),
}


class MSMNode(Node):
    """Keeps the labelled map of the current object."""

    def __init__(self, shares_process: bool = False) -> None:
        """``shares_process``: other nodes run in this process (``stages``); the CPU priority
        is a property of the whole process, so ``cpu_priority`` is then left unapplied."""
        super().__init__('msm_node')
        self.values = declare_table(self, NODE_TABLE)
        priority = apply_cpu_priority(self, self.values['cpu_priority'], shares_process)
        qos = stream_profile(self.values['qos'])
        self.diag = Diagnostics(self)
        self.diag.set('cpu_priority', priority)
        self.stage: MSMStage | None = None
        try:
            self.stage = load_stage(self._model_values())
        except Exception as exc:  # noqa: BLE001 - any failure to load: refuse, stay up
            self.get_logger().error(f'model refused: {exc}')
            self.diag.status(ERROR, f'model refused: {exc}')
        self._lock = threading.Lock()
        self._probs: dict[int, np.ndarray] = {}
        self._fused: dict[int, np.void] = {}
        # row layout of the first fused cloud: later rows are kept in it, so the map thread
        # builds its array with a known dtype (numpy's dtype discovery over thousands of
        # structured scalars took ~10x longer, under the lock)
        self._fused_dtype: np.dtype | None = None
        self._pending_raw: collections.OrderedDict = collections.OrderedDict()
        self._pending_fused: collections.OrderedDict = collections.OrderedDict()
        self._contour: np.ndarray | None = None
        self._frame_id, self._stamp = '', None
        self._map_frame: str | None = None  # the frame of every cloud in the map
        self._dirty = False
        self._generation = 0  # bumped by a reset: a map built before it is not published
        self._queue: queue.Queue = queue.Queue()
        self._fused_in: queue.Queue = queue.Queue()  # (generation, CDR) from the intake
        self._trim = BacklogTrim()
        self._map_pub = self.create_publisher(PointCloud2, '/dmdsm/msm/map', throttled())
        self._bnd_pub = self.create_publisher(MarkerArray, '/dmdsm/msm/boundaries', throttled())
        self._cls_pub = self.create_publisher(ClassSet, '/dmdsm/msm/classes', latched())
        if self.stage is not None:
            msg = ClassSet(names=self.stage.class_names)
            msg.header.stamp = self.get_clock().now().to_msg()
            self._cls_pub.publish(msg)
        # not latency-critical inputs (the map is rebuilt at map_rate): taken by a polling
        # thread, ~4x less CPU per message than executor wake-ups (see PolledIntake)
        self._intake = PolledIntake(self, self.values['intake_period'], self.diag)
        self.diag.set('intake_priority', apply_intake_priority(
            self, self._intake, self.values['intake_priority']))
        self._intake.subscribe(RawScan, '/dmdsm/raw', self._on_raw, qos,
                               raw=True)  # read by raw_from_cdr on the classify thread
        self._intake.subscribe(PointCloud2, '/dmdsm/fusion/points', self._on_fused, qos,
                               raw=True)  # decoded by from_cdr
        self.create_subscription(PointCloud2, '/dmdsm/fusion/contour', self._on_contour,
                                 throttled())
        self.create_service(Trigger, '/dmdsm/msm/reset', self._on_reset)
        self._stop = threading.Event()
        self._background = (BackgroundProcess('idle', name='msm_map')
                            if self.values['map_process'] else None)
        self._threads = [threading.Thread(target=self._classify_loop, daemon=True),
                         threading.Thread(target=self._map_loop, daemon=True)]
        for t in self._threads:
            t.start()
        self.add_on_set_parameters_callback(self._check_params)
        self.add_post_set_parameters_callback(self._apply_params)
        if self.stage is not None:
            self.diag.status(OK, f'model with classes {self.stage.class_names}')
            self.get_logger().info(f'ready: classes {self.stage.class_names}')

    def _model_values(self) -> dict[str, Any]:
        """Parameter values with ``model`` resolved: empty means the shipped model whose
        classes equal ``expected_classes``."""
        values = dict(self.values)
        if not values['model']:
            wanted = [c.strip() for c in values['expected_classes'].split(',') if c.strip()]
            if wanted:
                path = model_for_classes(wanted)
                if path is None:
                    raise ValueError(f'no model given and no shipped model has the classes '
                                     f'{wanted} (parameter model)')
                values['model'] = str(path)
        return values

    def _check_params(self, params: list[Any]) -> SetParametersResult:
        """Refuse a change whose value, with the others, gives no valid MBS config."""
        new = dict(self.values)
        try:
            for p in params:
                if p.name in NODE_TABLE:
                    new[p.name] = NODE_TABLE[p.name].check(p.name, p.value)
            mbs_config(new)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_params(self, params: list[Any]) -> None:
        """Apply accepted values; the map is rebuilt with them."""
        with self._lock:
            for p in params:
                if p.name in NODE_TABLE:
                    self.values[p.name] = NODE_TABLE[p.name].check(p.name, p.value)
            if self.stage is not None:
                self.stage.config = mbs_config(self.values)
            self._dirty = True
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{p.name}={p.value!r}' for p in params))

    # -- inputs --------------------------------------------------------------------------
    def _on_raw(self, data: bytes) -> None:
        self.diag.count('received.raw')
        if self.stage is None:
            self.diag.reject('no_model', 'RawScan: no usable classifier model')
            return
        if self._queue.qsize() >= self.values['queue_limit']:
            self.diag.reject('queue_full', f"worker queue holds {self.values['queue_limit']}")
            return
        self._queue.put(data)

    def _on_fused(self, data: bytes) -> None:
        # the intake thread only enqueues (it may run real-time: a lock shared with the
        # normal-priority workers would make it wait for them); the classify loop joins
        self.diag.count('received.fused')
        if self._fused_in.qsize() >= self.values['queue_limit']:
            self.diag.reject('queue_full', f"fused queue holds {self.values['queue_limit']}")
            return
        self._fused_in.put((self._generation, data))

    def _join_fused(self) -> None:
        """Decode the fused clouds the intake queued and join them with the a_i by seq
        (on the classify thread); clouds received before the last reset are dropped."""
        while True:
            try:
                generation, data = self._fused_in.get_nowait()
            except queue.Empty:
                return
            if generation == self._generation:
                try:
                    self._add_fused(data, generation)
                except Exception as exc:  # noqa: BLE001 - never end the classify thread
                    self.diag.reject('bad_cloud', f'fused cloud: {exc!r}')

    def _add_fused(self, data: bytes, generation: int) -> None:
        try:
            msg = from_cdr(data)
            rows = to_array(msg)
        except PointCloudError as exc:
            self.diag.reject('bad_cloud', str(exc))
            return
        problem = validate_cloud_rows(rows, FUSED_FIELDS, FUSED_FIELDS[:-3])
        if problem is not None:
            self.diag.reject('bad_fused_cloud', f'fused cloud: {problem}')
            return
        with self._lock:  # a reset clears the layout and the frame with the map
            if generation != self._generation:  # a reset came after it was queued
                return
            if not self._same_frame(msg.header.frame_id, 'fused cloud', learn=rows.size > 0):
                return
            if self._fused_dtype is None:
                self._fused_dtype = rows.dtype
            elif rows.dtype != self._fused_dtype:
                try:
                    rows = _in_layout(rows, self._fused_dtype)
                except ValueError as exc:
                    self.diag.reject('layout_changed', str(exc))
                    return
            self._frame_id, self._stamp = msg.header.frame_id, msg.header.stamp
            for row in rows:
                seq = int(row['seq'])
                if seq in self._fused:
                    # the newest measurement of a seq wins; a sensor restarted without a
                    # reset re-uses seqs, which would mix two scans in one map
                    self.diag.count('seq_reused')
                    self.get_logger().warning(
                        f'seq {seq} is already in the map: replaced (a new object or a '
                        f'restarted sensor needs /dmdsm/msm/reset)', throttle_duration_sec=5.0)
                if seq in self._probs:
                    self._fused[seq] = row
                    self._dirty = True
                else:
                    self._remember(self._pending_fused, seq, row, 'fused')

    def _on_contour(self, msg: PointCloud2) -> None:
        try:
            rows = to_array(msg)
        except PointCloudError as exc:
            self.diag.reject('bad_cloud', str(exc))
            return
        problem = validate_cloud_rows(rows, CONTOUR_FIELDS)
        if problem is not None:
            self.diag.reject('bad_contour', f'contour: {problem}')
            return
        with self._lock:
            if not self._same_frame(msg.header.frame_id, 'contour', learn=rows.size > 0):
                return
            self._contour = rows
            self._dirty = True

    def _same_frame(self, frame_id: str, what: str, learn: bool) -> bool:
        """Whether a cloud in ``frame_id`` may join the map (call with the lock held, in the
        same block that adds it): the map is in one frame, that of its first point after
        start-up or a reset (``learn``: the cloud has points); another frame is rejected."""
        if self._map_frame is None:
            if learn:
                self._map_frame = frame_id
            return True
        if frame_id == self._map_frame:
            return True
        self.diag.reject('frame_changed', f'{what} in frame {frame_id!r}, the map is in '
                         f'{self._map_frame!r} (call /dmdsm/msm/reset to start a map in '
                         'another frame)')
        return False

    def _remember(self, buf: collections.OrderedDict, seq: int, value: Any, what: str) -> None:
        buf[seq] = value
        if len(buf) > self.values['join_limit']:
            old, _ = buf.popitem(last=False)
            self._evicted(what, old)

    def _evicted(self, what: str, seq: int) -> None:
        other = 'RawScan' if what == 'fused' else 'fused point'
        self.diag.count(f'evicted.{what}')
        self.get_logger().warning(
            f'{what} seq {seq} dropped: no {other} of that seq among the last '
            f"{self.values['join_limit']} (join_limit)", throttle_duration_sec=5.0)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        with self._lock:
            n = len(self._fused)
            self._probs.clear()
            self._fused.clear()
            self._pending_raw.clear()
            self._pending_fused.clear()
            self._contour = None
            self._map_frame = None
            self._fused_dtype = None
            self._dirty = True
            self._generation += 1
        self.diag.count('resets')
        response.success, response.message = True, f'map cleared ({n} points)'
        return response

    # -- work ----------------------------------------------------------------------------
    def _classify_loop(self) -> None:
        # A BOSS call has a fixed cost: per pulse it falls with the call's size (ensemble,
        # water bottle model: 0.56 / 0.39 / 0.30 ms in calls of 16 / 64 / 128). The map is
        # rebuilt at map_rate, so waiting classify_wait for a fuller batch delays little a
        # user sees, and the raw -> fused path is elsewhere.
        while not self._stop.is_set():
            self._join_fused()
            try:
                batch = [self._queue.get(timeout=0.1)]
            except queue.Empty:
                continue
            deadline = time.monotonic() + self.values['classify_wait']
            while len(batch) < CLASSIFY_BATCH_MAX:
                wait = deadline - time.monotonic()
                try:
                    if len(batch) < self.values['classify_batch'] and wait > 0:
                        batch.append(self._queue.get(timeout=wait))
                    else:
                        batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            views = read_raws(batch, functools.partial(self.diag.reject, 'unreadable_rawscan'))
            try:
                self._classify(views)
            except Exception as exc:  # noqa: BLE001 - never die on a bad batch
                for msg in views:
                    self.diag.reject('classify_failed', f'seq {msg.seq}: {exc!r}')
            del batch, views
            self._join_fused()
            if self._trim.note(self._queue.qsize()):  # a backlog drained: RSS back down
                self.diag.count('memory_trims')

    def _classify(self, batch: list[RawScanView]) -> None:
        m = getattr(self.stage.model, 'n_features_in_', None)  # samples per pulse it expects
        good = []
        for msg in batch:
            if m is not None and len(msg.voltage) != m:
                self.diag.reject('wrong_length', f'seq {msg.seq}: {len(msg.voltage)} samples, '
                                 f'model expects {m}')
            elif not np.all(np.isfinite(voltage_array(msg.voltage))):
                self.diag.reject('voltage_contains_nan', f'seq {msg.seq}: NaN/Inf voltage')
            else:
                good.append(msg)
        if not good:
            return
        probs = self.stage.classify(raw_to_arrays(good).voltage)
        with self._lock:
            for msg, a in zip(good, probs):
                seq = int(msg.seq) & 0xFFFFFFFF  # the clouds carry seq as UINT32
                self._probs[seq] = a
                row = self._pending_fused.pop(seq, None)
                if row is not None:
                    self._fused[seq] = row
                    self._dirty = True
            while len(self._probs) > self.values['join_limit'] + len(self._fused):
                oldest = next(s for s in self._probs if s not in self._fused)
                del self._probs[oldest]
                self._evicted('raw', oldest)
        self.diag.count('classified', len(good))

    def _map_loop(self) -> None:
        while not self._stop.wait(1.0 / self.values['map_rate']):
            with self._lock:
                if not self._dirty or self.stage is None:
                    continue
                self._dirty = False
                seqs = sorted(self._fused)
                fused = (np.array([self._fused[s] for s in seqs], dtype=self._fused_dtype)
                         if seqs else None)
                probs = np.array([self._probs[s] for s in seqs]) if seqs else None
                contour = self._contour
                frame_id, stamp = self._frame_id, self._stamp
                generation = self._generation
            if fused is None:  # nothing yet, or just reset: publish the empty map
                empty = np.zeros(0, map_dtype(self.stage.n_classes))
                self._map_pub.publish(to_cdr(empty, frame_id, stamp))
                self._bnd_pub.publish(boundary_cdr(MapResult(empty), None, frame_id, stamp,
                                                   self.stage.class_names))
                self.diag.set('map_points', 0)
                continue
            try:
                args = (self.stage.config, self.stage.n_classes, fused, probs, contour)
                result = (self._background.run(build_map, *args, stop=self._stop)
                          if self._background is not None else build_map(*args))
                # serialised straight from numpy (the band's points: no Point objects)
                markers = boundary_cdr(result, contour, frame_id, stamp,
                                       self.stage.class_names)
            except InterruptedError:  # stopping
                return
            except Exception as exc:  # noqa: BLE001 - incl. a child that died (replaced next)
                self.diag.reject('map_failed', repr(exc))
                continue
            with self._lock:
                if generation != self._generation:  # reset while building: drop it
                    continue
                self._map_pub.publish(to_cdr(result.rows, frame_id, stamp))
                self._bnd_pub.publish(markers)
            self.diag.count('maps')
            self.diag.set('map_points', len(result.rows))
            self.diag.set('boundaries', len(result.hyperplanes))

    def destroy_node(self) -> None:
        self._intake.close()
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
        if self._background is not None:
            self._background.close()
        super().destroy_node()


def _in_layout(rows: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """``rows`` copied field by field (by name) into ``dtype``.

    Raises:
        ValueError: a field of ``dtype`` is missing from ``rows``.
    """
    missing = [n for n in dtype.names or () if n not in (rows.dtype.names or ())]
    if missing:
        raise ValueError(f"fused cloud lacks the fields {', '.join(missing)} of the first "
                         f"fused cloud")
    out = np.zeros(rows.shape, dtype)
    for name in dtype.names or ():
        out[name] = rows[name]
    return out


def main(args: list[str] | None = None) -> int:
    """Entry point: exit code 2 with one line on bad start-up parameters, 0 on SIGINT/SIGTERM."""
    return run_node(MSMNode, 'msm_node', args, threads=2)


if __name__ == '__main__':
    sys.exit(main())
