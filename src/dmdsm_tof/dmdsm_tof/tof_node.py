"""tof_node: RawScan -> /dmdsm/tof/points (thin adapter around :mod:`dmdsm_tof.stage`).

RawScans are taken every ``intake_period`` as CDR bytes by a polling thread (``PolledIntake``,
not the executor) that only enqueues them; a worker thread reads them
(``messages.raw_from_cdr``; bytes that are not a RawScan: ``rejected.unreadable_rawscan``)
and drains the queue in order, in
batches of up to ``batch_max`` pulses (vectorised; results do not depend on the batching),
and publishes one PointCloud2 per accepted pulse with 0, 1 or 2 points (OA, US) and the
pulse's header (trigger stamp, frame {B}). A bad RawScan is rejected: no output, a warning
with the reason, and a ``rejected.<reason>`` counter on /diagnostics. The node keeps going.
With ``debug_echo`` every received RawScan is republished unchanged on /dmdsm/tof/debug/raw.
After a backlog (more than ``TRIM_AFTER_PULSES`` pending) has drained the worker returns the
heap's free pages to the OS once (``dmdsm_common.memory.BacklogTrim``; ``memory_trims``
counter), so RSS follows what is in use instead of the backlog's high-water mark.

Parameters that are not read-only may be changed at run time (``set_parameters``): a new
value is checked against its range / choices and, with the other values, must give a working
estimator (e.g. ``d_min < d_max``, OA and US windows that do not overlap and end inside the
record: the whole stage is built from the would-be values before the change is accepted),
else it is refused with the reason and nothing changes (a refusal past rclpy's own range /
type / read-only checks is also logged, counted as ``parameters_refused`` and shown as
``last_parameter_refusal`` on /diagnostics); an accepted change applies from the next batch.

Counter keys of rejections are the leading words of the reason, lower case, joined by ``_``
(``'non-unit direction (|v| = 2)'`` -> ``rejected.non_unit_direction``).
"""

from __future__ import annotations

import functools
import queue
import re
import sys
import threading
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from dmdsm_common.diagnostics import Diagnostics
from dmdsm_common.memory import BacklogTrim
from dmdsm_common.messages import RawScanView, read_raws
from dmdsm_common.node import PolledIntake, publish_retrying, run_node
from dmdsm_common.params import (
    ParamSpec,
    apply_cpu_priority,
    cpu_priority,
    declare_table,
    intake_period,
)
from dmdsm_common.pointcloud import dense_flags, to_cdr
from dmdsm_common.qos import QOS_CHOICES, stream_profile
from dmdsm_msgs.msg import RawScan
from dmdsm_tof.params import TABLE, estimator_config
from dmdsm_tof.stage import TOF_DTYPE, ToFStage

#: pending pulses (queued + in the batch taken) above which the worker trims the heap once it
#: has caught up: 64 ms of backlog at 1000/s, a batch of at least this size
TRIM_AFTER_PULSES = 64

NODE_TABLE = {
    **TABLE,
    'qos': ParamSpec('reliable', 'QoS of the per-pulse topics', choices=QOS_CHOICES,
                     read_only=True),
    'debug_echo': ParamSpec(False, 'republish every received RawScan on /dmdsm/tof/debug/raw'),
    'intake_period': intake_period(0.002),
    'batch_max': ParamSpec(256, 'most pulses the worker processes in one vectorised batch',
                           1, 100_000),
    'queue_limit': ParamSpec(1_000_000, 'most pulses waiting for the worker; beyond it a '
                             'pulse is rejected and counted, never silently dropped', 1,
                             100_000_000, read_only=True),
    'cpu_priority': cpu_priority('normal'),
}
_WORD = re.compile(r'[A-Za-z][A-Za-z_-]*')


def reason_key(reason: str) -> str:
    """Counter key of a rejection reason: its leading words (letters, ``-``, ``_``) up to the
    first number or punctuation, lower case, ``-`` and ``/`` as word breaks, at most 6 words.

    ``'non-positive sample rate 0.0'`` -> ``'non_positive_sample_rate'``,
    ``'position_covariance not symmetric'`` -> ``'position_covariance_not_symmetric'``,
    ``'voltage contains NaN/Inf'`` -> ``'voltage_contains_nan_inf'``.
    """
    words: list[str] = []
    for token in reason.replace('/', ' ').split():
        if not _WORD.fullmatch(token):
            break
        words.append(token.lower().replace('-', '_'))
    return '_'.join(words[:6]) or 'invalid'


class ToFNode(Node):
    """Estimates the OA / US times of flight of each pulse and publishes surface points."""

    def __init__(self, shares_process: bool = False) -> None:
        """``shares_process``: other nodes run in this process (``stages``), so
        ``cpu_priority`` is left unapplied (it is the whole process's)."""
        super().__init__('tof_node')
        self.values = declare_table(self, NODE_TABLE)
        priority = apply_cpu_priority(self, self.values['cpu_priority'], shares_process)
        self.stage = ToFStage(estimator_config(self.values))
        qos = stream_profile(self.values['qos'])
        self.diag = Diagnostics(self)
        self.diag.set('cpu_priority', priority)
        self._queue: queue.Queue = queue.Queue()
        # a backlog queues 16 KB per pulse (and is worked off in large batches); glibc keeps
        # the heap that grew for it: trim once the worker has caught up (dmdsm_common.memory)
        self._trim = BacklogTrim(TRIM_AFTER_PULSES)
        self._pub = self.create_publisher(PointCloud2, '/dmdsm/tof/points', qos)
        self._echo_pub = self.create_publisher(RawScan, '/dmdsm/tof/debug/raw', qos)
        self._intake = PolledIntake(self, self.values['intake_period'], self.diag)
        # a round's RawScans are queued together, so the worker takes them as one batch
        # (the ToF stage costs 0.85 ms per pulse in batches of 1, 0.12 in batches of 10);
        # taken as CDR bytes and read by messages.raw_from_cdr on the worker (rclpy's
        # RawScan objects cost 0.035-0.08 ms per pulse, the view 0.018)
        self._sub = self._intake.subscribe(RawScan, '/dmdsm/raw', self._on_raws, qos,
                                           raw=True, batch=True)
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._work, name='tof_worker', daemon=True)
        self._worker.start()
        # (params, values, stage or None) checked by _check_params, for _apply_params
        self._pending: tuple[list[Any], dict[str, Any], ToFStage | None] | None = None
        self.add_on_set_parameters_callback(self._check_params)
        self.add_post_set_parameters_callback(self._apply_params)
        self.get_logger().info(f"ready: method={self.values['method']} "
                               f"range={self.values['d_min']}..{self.values['d_max']} m")

    def _prepare(self, params: list[Any]) -> tuple[dict[str, Any], ToFStage | None]:
        """The values after ``params`` and the stage they need (None: the estimator values
        are unchanged, the current stage stays).

        Raises:
            Exception: a value, or the combination, gives no working configuration (ranges,
            choices and read-only flags are enforced by rclpy and :func:`declare_table`
            already; this builds the whole :class:`ToFStage`, whose estimator checks e.g.
            that the OA and US windows do not overlap and fit in the record).
        """
        new = dict(self.values)
        for p in params:
            if p.name in NODE_TABLE:
                new[p.name] = NODE_TABLE[p.name].check(p.name, p.value)
        if all(new[k] == self.values[k] for k in TABLE):
            return new, None
        return new, ToFStage(estimator_config(new))

    def _check_params(self, params: list[Any]) -> SetParametersResult:
        """Refuse a change that does not give a working stage: nothing changes, the reason
        is returned, logged and counted (``parameters_refused``, ``last_parameter_refusal``
        on /diagnostics). An accepted change's stage is built here, so that
        :meth:`_apply_params` only installs it and cannot fail."""
        try:
            new, stage = self._prepare(params)
        except Exception as exc:  # noqa: BLE001 - whatever the stage raises refuses the change
            reason = str(exc) or repr(exc)
            change = ', '.join(f'{p.name}={p.value!r}' for p in params)
            self.diag.count('parameters_refused')
            self.diag.set('last_parameter_refusal', f'{change}: {reason}')
            self.get_logger().warning(f'parameter change refused ({change}): {reason}')
            return SetParametersResult(successful=False, reason=reason)
        self._pending = (params, new, stage)
        return SetParametersResult(successful=True)

    def _apply_params(self, params: list[Any]) -> None:
        """Install the values and stage :meth:`_check_params` built for ``params`` (rclpy
        passes the same list to both); the worker uses the new stage from its next batch."""
        pending, self._pending = self._pending, None
        if pending is None or pending[0] is not params:  # not checked by us: never expected
            try:
                pending = (params, *self._prepare(params))
            except Exception as exc:  # noqa: BLE001 - a post-set callback must not raise
                self.get_logger().error(f'parameter change not applied: {exc}')
                return
        _, new, stage = pending
        if stage is not None:
            self.stage = stage
        self.values = new
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{p.name}={p.value!r}' for p in params))

    def _on_raws(self, msgs: list[bytes]) -> None:
        for data in msgs:
            self._on_raw(data)

    def _on_raw(self, data: bytes) -> None:
        self.diag.count('received')
        if self._queue.qsize() >= self.values['queue_limit']:
            self.diag.reject('queue_full', f"worker queue holds {self.values['queue_limit']}")
            return
        self._queue.put(data)

    def _work(self) -> None:
        while not self._stop.is_set():
            try:
                batch = [self._queue.get(timeout=0.1)]
            except queue.Empty:
                continue
            while len(batch) < self.values['batch_max']:
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            self._trim.note(len(batch) + self._queue.qsize())  # arms after a backlog
            views = read_raws(batch, functools.partial(self.diag.reject, 'unreadable_rawscan'))
            try:
                self._process(views)
            except Exception as exc:  # noqa: BLE001 - a bad batch must never kill the node
                for msg in views:
                    self.diag.reject('internal_error', f'seq {msg.seq}: {exc!r}')
            if self._trim.note(self._queue.qsize()):  # the backlog is gone: RSS back down
                self.diag.count('memory_trims')

    def _process(self, batch: list[RawScanView]) -> None:
        if self.values['debug_echo']:
            for msg in batch:
                self._echo_pub.publish(msg.data)
        stage = self.stage  # one configuration per batch, even if parameters change meanwhile
        results = stage.process_messages(batch)
        clouds = [r.astype(TOF_DTYPE, copy=False) for r, _ in results if r is not None]
        dense = iter(dense_flags(clouds, TOF_DTYPE))  # is_dense of all in one pass
        clouds_it = iter(clouds)
        for msg, (rows, reason) in zip(batch, results):
            if rows is None:
                self.diag.reject(reason_key(reason), f'seq {msg.seq}: {reason}')
                continue
            rows = next(clouds_it)
            # serialised by to_cdr: the bytes rclpy would send, without building the message
            data = to_cdr(rows, msg.header.frame_id, msg.header.stamp, is_dense=next(dense))
            if not publish_retrying(self._pub, data, self._stop, self.diag):
                continue  # stopping
            self.diag.count('published')
            self.diag.count('echo.oa', int((rows['modality'] == 1).sum()))
            self.diag.count('echo.us', int((rows['modality'] == 2).sum()))

    def destroy_node(self) -> None:
        self._intake.close()
        self._stop.set()
        self._worker.join(timeout=2.0)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point: exit code 2 with one line on bad start-up parameters, 0 on SIGINT/SIGTERM."""
    return run_node(ToFNode, 'tof_node', args)


if __name__ == '__main__':
    sys.exit(main())
