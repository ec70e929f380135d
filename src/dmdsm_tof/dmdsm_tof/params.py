"""Parameters of the ToF stage: one table for ``tof_node`` and ``dmdsm process``."""

from __future__ import annotations

from typing import Any

from dmdsm_common.params import ParamSpec
from dmdsm_tof.estimator import METHODS, EstimatorConfig

TABLE: dict[str, ParamSpec] = {
    'sound_speed': ParamSpec(343.0, 'speed of sound in air c [m/s] (eq. 2)', 200.0, 400.0),
    'd_min': ParamSpec(0.007, 'near end of the working stand-off range [m]', 0.001, 0.05),
    'd_max': ParamSpec(0.013, 'far end of the working stand-off range [m]', 0.002, 0.1),
    'sample_rate': ParamSpec(40e6, 'sample rate f_s the templates are calibrated for [Hz]',
                             1e5, 1e9),
    'n_samples': ParamSpec(4096, 'samples per pulse M; other lengths are rejected', 16,
                           1_000_000),
    'method': ParamSpec('ours', 'ToF estimator: ours (envelope-guided peak + sub-sample '
                        'refinement), paper (integer-index eq. 1), threshold (baseline)',
                        choices=tuple(METHODS)),
    'snr_min': ParamSpec(10.0, 'minimum SNR (eq. 3, RMS background) for an echo to count as '
                         'found', 0.0, 1e6),
    'ncc_min': ParamSpec(0.5, 'minimum normalised template correlation for an echo to count '
                         'as found', 0.0, 1.0),
}


def estimator_config(values: dict[str, Any]) -> EstimatorConfig:
    """EstimatorConfig from resolved parameter values."""
    return EstimatorConfig(
        d_min=values['d_min'], d_max=values['d_max'], sound_speed=values['sound_speed'],
        sample_rate=values['sample_rate'], n_samples=values['n_samples'],
        method=values['method'], snr_min=values['snr_min'], ncc_min=values['ncc_min'])
