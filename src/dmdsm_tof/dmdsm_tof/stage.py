"""The ToF stage: RawScan arrays -> per-modality surface points (the /dmdsm/tof/points rows).

Shared by ``tof_node`` and ``dmdsm process`` so that both give the same numbers: each takes
:class:`~dmdsm_common.messages.RawArrays`, calls :meth:`ToFStage.process`, and turns the rows
of each pulse into one PointCloud2 with :data:`TOF_DTYPE`. Processing is row-independent (a
pulse's result does not depend on which other pulses share its batch), which the tests check.
No rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dmdsm_common.messages import RawArrays, raw_to_arrays
from dmdsm_common.pointcloud import COV_FIELDS, make_dtype, pack_covariance
from dmdsm_tof.estimator import EstimatorConfig, ToFEstimator, validate_raw_batch
from dmdsm_tof.positions import positions

OA, US = 1, 2

#: Fields of /dmdsm/tof/points (SPEC §5 plus scan_id, peak_corr, ``sigma_range`` = c
#: sigma_tof [m] (lets fusion separate the shared pose part of the covariance without knowing
#: c) and the beam direction vx, vy, vz of the pulse, which the contour needs).
TOF_DTYPE = make_dtype([('x', np.float32), ('y', np.float32), ('z', np.float32),
                        *((name, np.float32) for name in COV_FIELDS),
                        ('vx', np.float32), ('vy', np.float32), ('vz', np.float32),
                        ('modality', np.uint8), ('tof', np.float64), ('snr', np.float32),
                        ('sigma_tof', np.float32), ('sigma_range', np.float32),
                        ('peak_corr', np.float32),
                        ('seq', np.uint32), ('scan_id', np.uint32)])


@dataclass
class StageOutput:
    """Result of one batch.

    ``points``: rows of TOF_DTYPE, grouped by pulse in input order, OA before US.
    ``pulse``: (len(points),) index of the input pulse of each row.
    ``accepted``: (N,) bool, the pulse passed validation (it may still have 0 rows).
    ``reasons``: (N,) rejection reason or None.
    """

    points: np.ndarray
    pulse: np.ndarray
    accepted: np.ndarray
    reasons: list[str | None]

    def rows_of(self, i: int) -> np.ndarray:
        """The rows of input pulse ``i`` (0, 1 or 2); ``pulse`` is sorted."""
        lo, hi = np.searchsorted(self.pulse, (i, i + 1))
        return self.points[lo:hi]


class ToFStage:
    """Validation + ToF estimation + eq. (2)/(4) positions for batches of pulses."""

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        self.estimator = ToFEstimator(config)
        self.config = self.estimator.config

    def process(self, raw: RawArrays) -> StageOutput:
        """Rows for every valid pulse of ``raw``; invalid pulses get a reason and no rows."""
        cfg = self.config
        reasons = validate_raw_batch(raw.voltage, raw.sample_rate, raw.direction,
                                     raw.position_cov, raw.direction_cov,
                                     expected_length=cfg.n_samples, position=raw.position)
        off_rate = np.abs(raw.sample_rate - cfg.sample_rate) > 1e-6 * cfg.sample_rate
        for i in np.flatnonzero(off_rate):
            if reasons[i] is None:
                reasons[i] = (f'sample rate {raw.sample_rate[i]:.6g} Hz differs from the '
                              f'calibrated {cfg.sample_rate:.6g} Hz')
        ok = np.array([r is None for r in reasons], dtype=bool)
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return StageOutput(np.zeros(0, TOF_DTYPE), np.zeros(0, np.int64), ok, reasons)
        # every pulse left is validated (length, finite, sample rate): no second check, and
        # no copy of the voltage block when all are valid
        volt = raw.voltage if idx.size == ok.size else raw.voltage[idx]
        res = self.estimator._estimate(np.asarray(volt, dtype=np.float32))
        # the rows of both modalities in their final order (by pulse, OA before US), then
        # eq. (2)/(4) and the fields once for all of them
        sel = np.concatenate([idx[res.oa.found], idx[res.us.found]])
        code = np.repeat(np.array([OA, US], np.uint8), [res.oa.found.sum(), res.us.found.sum()])
        order = np.lexsort((code, sel))
        sel, code = sel[order], code[order]

        def field(name: str) -> np.ndarray:
            return np.concatenate([getattr(res.oa, name)[res.oa.found],
                                   getattr(res.us, name)[res.us.found]])[order]

        tof, sigma = field('tof'), field('sigma_tof')
        x, cov = positions(raw.position[sel], raw.position_cov[sel], raw.direction[sel],
                           raw.direction_cov[sel], tof, sigma, cfg.sound_speed)
        rows = np.zeros(sel.size, TOF_DTYPE)
        rows['x'], rows['y'], rows['z'] = x[:, 0], x[:, 1], x[:, 2]
        pack_covariance(rows, cov)
        v = raw.direction[sel]
        rows['vx'], rows['vy'], rows['vz'] = v[:, 0], v[:, 1], v[:, 2]
        rows['modality'] = code
        rows['tof'] = tof
        rows['snr'] = field('snr')
        rows['sigma_tof'] = sigma
        rows['sigma_range'] = cfg.sound_speed * sigma
        rows['peak_corr'] = field('peak_corr')
        rows['seq'] = raw.seq[sel].astype(np.uint32)
        rows['scan_id'] = raw.scan_id[sel]
        return StageOutput(rows, sel, ok, reasons)

    def process_messages(self, msgs: list) -> list[tuple[np.ndarray | None, str | None]]:
        """Per RawScan message (rclpy or rosbags): (rows, None) or (None, reason), in order.

        Consecutive messages with equal sample counts are batched together; a message whose
        fields cannot even be read is rejected with the exception's text as reason.
        """
        out: list[tuple[np.ndarray | None, str | None]] = []
        start = 0
        while start < len(msgs):
            m0 = len(msgs[start].voltage)
            stop = start + 1
            while stop < len(msgs) and len(msgs[stop].voltage) == m0:
                stop += 1
            run = msgs[start:stop]
            try:
                res = self.process(raw_to_arrays(run))
            except (ValueError, TypeError, AttributeError) as exc:
                out += [(None, f'unreadable RawScan: {exc}')] * len(run)
            else:
                for i in range(len(run)):
                    if res.accepted[i]:
                        out.append((res.rows_of(i), None))
                    else:
                        out.append((None, res.reasons[i]))
            start = stop
        return out


def reason_key(reason: str) -> str:
    """Short diagnostics counter key of a rejection reason ('wrong voltage length 12 ...' ->
    'wrong_voltage_length')."""
    words = []
    for word in reason.replace('/', ' ').split():
        if not word.isalpha():
            break
        words.append(word.lower())
    return '_'.join(words[:4]) or 'invalid'
