"""fusion_node: /dmdsm/tof/points -> /dmdsm/fusion/points + /dmdsm/fusion/contour.

Per pulse, the OA and US points are fused (eq. 5-6, :func:`dmdsm_fusion.stage.fuse_rows`;
the messages that queued up while the worker was busy, up to ``BATCH_MAX``, in one vectorised
call, :func:`dmdsm_fusion.stage.fuse_batch`, equal per message to fusing it alone)
and published as one PointCloud2 with the fused point (empty if the pulse had no echo, so
every pulse yields exactly one message). The fused points accumulate in a contour model; a
separate thread recomputes the GP contour at most ``contour_rate`` times a second when new
points arrived and publishes the whole contour (scan + interpolated points). With
``contour_process`` (default) the GP solve itself runs in a child process of its own at idle
CPU priority (:class:`dmdsm_common.threads.BackgroundProcess`, Linux ``SCHED_IDLE``): it
shares neither this process's GIL nor a core the per-pulse path wants (the in-process
contour was the largest single term of the fused-point latency's p99 at 1000 pulses/s,
docs/performance.md); it is the same function on the same snapshot (the replay test checks
it against the offline contour). A child that dies during a contour is counted
(``rejected.contour_failed``); a dead child is replaced at the next contour. The service
``/dmdsm/fusion/reset`` (std_srvs/Trigger) clears the contour for a new object; the next
contour published is empty, and no contour computed before the reset is published after it.

An input cloud is rejected (no output, counted under ``rejected.<reason>`` on /diagnostics,
logged throttled) when its layout is inconsistent (``bad_cloud``), it lacks a required field
(``missing_fields``) or has one with PointField count > 1 (``bad_fields``), a position,
covariance, beam direction or sigma_range is not finite (``non_finite``), a seq or scan_id is
no uint32 integer (``bad_seq``, ``bad_scan_id``), a position lies beyond 10 km of the origin
(``bad_position``), a beam direction is zero or not unit (``bad_direction``), sigma_range is
not positive or a covariance is not positive semi-definite or holds less than sigma_range^2
along the beam (``bad_covariance``), a modality is not 1 (OA) or 2 (US) (``bad_modality``) or
a seq has two rows of one modality (``duplicate_rows``):
:func:`dmdsm_fusion.stage.validate_tof_rows` (through ``validate_tof_batch``), the check
``dmdsm process`` makes too. A pulse whose fusion fails numerically anyway (or gives a
non-finite point) is rejected alone (``fusion_failed``). The contour is in one frame: the
``header.frame_id`` of the first cloud that adds points after start-up or a reset; a cloud in
another frame is rejected (``frame_changed``) until a reset (the empty frame_id is a frame
name like any other). Each message is accounted for alone: whatever fails while one message
is handled (``internal_error`` if unforeseen) rejects that message, not the others queued
with it.

Parameters that are not read-only may be changed at run time: ``contour_rate`` applies from
the next period, the ``contour.*`` values from the next contour (recomputed at once).
"""

from __future__ import annotations

import queue
import sys
import threading
from typing import Any

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from dmdsm_common.diagnostics import Diagnostics
from dmdsm_common.node import PolledIntake, publish_retrying, run_node
from dmdsm_common.params import (
    QUEUE_LIMIT,
    ParamSpec,
    apply_cpu_priority,
    cpu_priority,
    declare_table,
    intake_period,
)
from dmdsm_common.pointcloud import (
    concat_rows,
    dense_flags,
    from_cdr,
    to_array,
    to_cdr,
)
from dmdsm_common.qos import QOS_CHOICES, stream_profile, throttled
from dmdsm_common.threads import BackgroundProcess, PacedExecutor
from dmdsm_fusion.contour import ContourModel
from dmdsm_fusion.params import TABLE, contour_config
from dmdsm_fusion.stage import (
    CONTOUR_DTYPE,
    FUSED_DTYPE,
    add_fused,
    contour_rows,
    frame_problem,
    fuse_batch,
    reason_key,
    validate_tof_batch,
)

NODE_TABLE = {
    **TABLE,
    'qos': ParamSpec('reliable', 'QoS of the per-pulse topics', choices=QOS_CHOICES,
                     read_only=True),
    'contour_rate': ParamSpec(2.0, 'most contour recomputations per second [Hz]; 0 disables '
                              'the contour', 0.0, 100.0),
    'contour_duty': ParamSpec(0.5, 'most of a core the contour computation (thread or child '
                              'process) keeps busy while it recomputes (it sleeps between GP '
                              'chunks; same contour)',
                              0.05, 1.0),
    'contour_process': ParamSpec(True, 'compute the GP contour in a child process at idle CPU '
                                 'priority (SCHED_IDLE; shares no GIL or core with the '
                                 'per-pulse path); false: in a thread of this process',
                                 read_only=True),
    'queue_limit': QUEUE_LIMIT,
    'intake_period': intake_period(0.002),
    'cpu_priority': cpu_priority('normal'),
}
#: Most queued messages the worker fuses in one call (bounds the latency a batch adds).
BATCH_MAX = 64


def _seqs(rows: np.ndarray) -> str:
    return ','.join(str(int(q)) for q in np.unique(rows['seq'])[:5])




class FusionNode(Node):
    """Fuses per-modality points and maintains the GP contour."""

    def __init__(self, shares_process: bool = False) -> None:
        """``shares_process``: other nodes run in this process (``stages``), so
        ``cpu_priority`` is left unapplied (it is the whole process's). The contour child
        starts at normal priority whatever this process runs at, and goes idle."""
        super().__init__('fusion_node')
        self.values = declare_table(self, NODE_TABLE)
        priority = apply_cpu_priority(self, self.values['cpu_priority'], shares_process)
        qos = stream_profile(self.values['qos'])
        self.diag = Diagnostics(self)
        self.diag.set('cpu_priority', priority)
        self.model = ContourModel(contour_config(self.values))
        self._lock = threading.Lock()
        self._dirty = False
        self._frame_id = ''  # header of the contour (of its last points)
        self._stamp = None
        self._contour_frame: str | None = None  # frame of the contour's points; None: none yet
        self._generation = 0  # bumped by reset / contour parameter changes
        self._object = 0  # bumped by reset only: the object a queued message belongs to
        self._queue: queue.Queue = queue.Queue()
        self._points_pub = self.create_publisher(PointCloud2, '/dmdsm/fusion/points', qos)
        self._contour_pub = self.create_publisher(PointCloud2, '/dmdsm/fusion/contour',
                                                  throttled())
        # raw: the clouds are decoded by from_cdr (no rclpy message with a PointField each)
        self._intake = PolledIntake(self, self.values['intake_period'], self.diag)
        self._sub = self._intake.subscribe(PointCloud2, '/dmdsm/tof/points',
                                           self._on_points_batch, qos, raw=True, batch=True)
        self._srv = self.create_service(Trigger, '/dmdsm/fusion/reset', self._on_reset)
        self._stop = threading.Event()
        self._background = (BackgroundProcess('idle', name='fusion_contour')
                            if self.values['contour_process'] else None)
        self._worker = threading.Thread(target=self._work, name='fusion_worker', daemon=True)
        self._worker.start()
        self._contour_thread = threading.Thread(target=self._contour_loop, daemon=True,
                                                name='contour')
        self._contour_thread.start()
        self.add_on_set_parameters_callback(self._check_params)
        self.add_post_set_parameters_callback(self._apply_params)
        self.get_logger().info('ready')

    def _check_params(self, params: list[Any]) -> SetParametersResult:
        """Refuse a change whose value, with the others, gives no valid contour config."""
        new = dict(self.values)
        try:
            for p in params:
                if p.name in NODE_TABLE:
                    new[p.name] = NODE_TABLE[p.name].check(p.name, p.value)
            contour_config(new)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_params(self, params: list[Any]) -> None:
        """Apply accepted values; a contour change recomputes the contour."""
        with self._lock:
            for p in params:
                if p.name in NODE_TABLE:
                    self.values[p.name] = NODE_TABLE[p.name].check(p.name, p.value)
            self.model.config = contour_config(self.values)
            self._generation += 1
            self._dirty = True
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{p.name}={p.value!r}' for p in params))

    def _on_points_batch(self, datas: list[bytes]) -> None:
        for data in datas:  # queued together: the worker fuses them as one batch
            self._on_points(data)

    def _on_points(self, data: bytes) -> None:
        self.diag.count('received')
        try:
            msg = from_cdr(data)
        except ValueError as exc:  # PointCloudError, or anything else malformed
            self.diag.reject('bad_cloud', str(exc))
            return
        except Exception as exc:  # noqa: BLE001 - a bad message must never kill the node
            self.diag.reject('internal_error', f'decoding: {exc!r}')
            return
        if self._queue.qsize() >= self.values['queue_limit']:
            self.diag.reject('queue_full', f"worker queue holds {self.values['queue_limit']}")
            return
        self._queue.put((self._object, msg))  # taken before a reset: the previous object

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        with self._lock:
            n = len(self.model)
            self.model.reset()
            self._contour_frame = None  # the next object's frame is learned anew
            self._generation += 1
            self._object += 1
            self._dirty = True
        self.diag.count('resets')
        response.success = True
        response.message = f'contour cleared ({n} points)'
        return response

    def _work(self) -> None:
        while not self._stop.is_set():
            try:
                msgs = [self._queue.get(timeout=0.1)]
            except queue.Empty:
                continue
            while len(msgs) < BATCH_MAX:  # what queued up meanwhile: one vectorised fusion
                try:
                    msgs.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            try:
                self._process(msgs)
            except Exception as exc:  # noqa: BLE001 - a bad message must never kill the node
                for _ in msgs:  # not reached unless the accounting itself failed
                    self.diag.reject('internal_error', repr(exc))

    def _process(self, queued: list[tuple[int, Any]]) -> None:
        """Decode and check each (object, message), fuse the good ones together
        (``fuse_batch``: per message equal to fusing it alone), publish one cloud per message
        in arrival order; add to the contour only the points of the current object (a
        message taken before a reset still gets its fused point published, but it does not
        enter the new object's contour). Every message ends published or rejected on its
        own: an unforeseen error rejects the messages not yet settled (``internal_error``,
        one count each), never the others."""
        settled = [False] * len(queued)
        try:
            self._process_batch(queued, settled)
        except Exception as exc:  # noqa: BLE001 - a bad message must never kill the node
            for i, done in enumerate(settled):
                if not done:
                    settled[i] = True
                    self.diag.reject('internal_error', repr(exc))

    def _reject(self, settled: list[bool], i: int, key: str, why: str) -> None:
        settled[i] = True
        self.diag.reject(key, why)

    def _process_batch(self, queued: list[tuple[int, Any]], settled: list[bool]) -> None:
        decoded = []  # (index into queued, object, message, rows)
        for i, (obj, msg) in enumerate(queued):
            try:
                decoded.append((i, obj, msg, to_array(msg)))
            except ValueError as exc:  # PointCloudError (a ValueError) for a bad layout
                self._reject(settled, i, 'bad_cloud', str(exc))
            except Exception as exc:  # noqa: BLE001 - this message only
                self._reject(settled, i, 'internal_error', f'decoding: {exc!r}')
        good = []  # (index, object, message, rows)
        # the same check as dmdsm process (never raises: a cloud it cannot check is a reason)
        for item, why in zip(decoded, validate_tof_batch([d[3] for d in decoded])):
            if why is not None:
                self._reject(settled, item[0], reason_key(why), why)
            else:
                good.append(item)
        if not good:
            return
        stats: dict = {}
        fused_sets = fuse_batch([g[3] for g in good], self.values['shared_pose'],
                                self.values['gate_chi2'], stats)
        if stats.get('gated'):
            self.diag.count('gated', stats['gated'])  # OA and US inconsistent: a mixture
        done = []  # (index, object, message, fused rows)
        for j, ((i, obj, msg, rows), fused) in enumerate(zip(good, fused_sets)):
            if fused is None:
                why = stats['errors'].get(j, 'fusion failed')
                self._reject(settled, i, 'fusion_failed', f'seq {_seqs(rows)}: {why}')
            else:
                done.append((i, obj, msg, fused.astype(FUSED_DTYPE, copy=False)))
        with self._lock:  # one frame per contour: learned and compared under the reset's lock
            accepted = []
            for i, obj, msg, fused in done:
                frame = msg.header.frame_id
                if obj == self._object:  # messages of an earlier object never join it
                    why = frame_problem(self._contour_frame, frame)
                    if why is not None:
                        self._reject(settled, i, 'frame_changed',
                                     f'{why} (call /dmdsm/fusion/reset to start a contour in '
                                     'another frame)')
                        continue
                    if fused.size and self._contour_frame is None:
                        self._contour_frame = frame
                accepted.append((i, obj, msg, fused))
        dense = dense_flags([f for *_, f in accepted], FUSED_DTYPE)  # is_dense of all at once
        for (i, _, msg, fused), is_dense in zip(accepted, dense):
            try:
                data = to_cdr(fused, msg.header.frame_id, msg.header.stamp, is_dense=is_dense)
            except Exception as exc:  # noqa: BLE001 - this message only
                self._reject(settled, i, 'internal_error', f'encoding: {exc!r}')
                continue
            settled[i] = True  # published (or given up while shutting down)
            if publish_retrying(self._points_pub, data, self._stop, self.diag):
                self.diag.count('published')
        with self._lock:  # the object is compared under the lock a reset takes
            added = [(m, f) for _, o, m, f in accepted if f.size and o == self._object]
            if not added:
                return
            add_fused(self.model, concat_rows([f for _, f in added], FUSED_DTYPE))
            self._dirty = True
            self._frame_id, self._stamp = added[-1][0].header.frame_id, added[-1][0].header.stamp

    def _contour_loop(self) -> None:
        while True:
            rate = self.values['contour_rate']
            if self._stop.wait(1.0 / rate if rate > 0 else 0.2):
                return
            if rate <= 0:
                continue
            with self._lock:  # only a snapshot under the lock: the GP solve runs outside it
                if not self._dirty:
                    continue
                self._dirty = False
                snapshot, generation = self.model.snapshot(), self._generation
            try:
                if self._background is not None:
                    rows = self._background.run(paced_contour_rows, snapshot,
                                                self.values['contour_duty'], stop=self._stop)
                else:
                    rows = paced_contour_rows(snapshot, self.values['contour_duty'], self._stop)
            except InterruptedError:  # shutting down
                return
            except Exception as exc:  # noqa: BLE001
                self.diag.reject('contour_failed', repr(exc))
                continue
            if rows is None:
                rows = np.zeros(0, dtype=CONTOUR_DTYPE)
            with self._lock:  # a reset (new generation) since the snapshot: drop this contour
                if generation != self._generation:
                    continue
                self._contour_pub.publish(to_cdr(rows, self._frame_id, self._stamp))
            self.diag.count('contours')
            self.diag.set('contour_points', len(rows))

    def destroy_node(self) -> None:
        self._intake.close()
        self._stop.set()
        self._worker.join(timeout=2.0)
        self._contour_thread.join(timeout=5.0)
        if self._background is not None:
            self._background.close()
        super().destroy_node()


def paced_contour_rows(model: ContourModel, duty: float, stop: Any = None) -> np.ndarray | None:
    """:func:`contour_rows` of ``model`` paced at ``duty`` of a core (None when it has no
    points): the contour thread's job, in this process or in the background child."""
    if not len(model):
        return None
    return contour_rows(model, PacedExecutor(duty, stop))


def main(args: list[str] | None = None) -> int:
    """Entry point: exit code 2 with one line on bad start-up parameters, 0 on SIGINT/SIGTERM."""
    return run_node(FusionNode, 'fusion_node', args, threads=2)


if __name__ == '__main__':
    sys.exit(main())
