"""ToF bias and std [ns] vs SNR: our estimator, the paper's integer-index eq. (1), threshold.

Simulated pulses of one scene (default ``aluminum_slot``) with the sensor's white-noise level
swept, binned by the measured eq. (3) SNR. Two sensor models:

* ``noise-only``: every simulator jitter (trigger, carrier phase, arrival-time, gain,
  frequency, angle) and the pose noise off, so the figures show the estimators themselves;
* ``full``: the simulator's defaults (its jitters calibrated to the paper's Table I).

Errors are estimate minus the simulator's true ToF (one-way equivalent for US). Per bin:
count, bias (mean) and std of all errors of found echoes, and the fraction of errors beyond
100 ns OA / 50 ns US (~ a quarter / an eighth of a carrier period of the one-way time: cycle
skips or wrong echoes in the noise-only model; in the full model mostly the simulator's own
arrival-time jitter).

    PYTHONPATH=src/dmdsm_tof:src/dmdsm_fusion:src/dmdsm_driver \\
        .venv/bin/python bench/bench_tof_accuracy.py [--seeds 8] [--model noise-only|full|both]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

from dmdsm_tof.calibration import quiet_sensor_fields
from dmdsm_tof.estimator import EstimatorConfig, ToFEstimator

EDGES = np.array([10, 15, 20, 30, 50, 80, 130, 200, 400, 1e9])
METHODS = {
    'ours (envelope)': dict(method='ours', refine='envelope'),
    'ours (carrier+cos)': dict(method='ours', refine='cosine', peak='envelope'),
    'paper (integer)': dict(method='paper'),
    'threshold': dict(method='threshold'),
}
GROSS = {'oa': 100e-9, 'us': 50e-9}


def quiet(scene):
    """The scene with every jitter and the pose noise off (white noise kept)."""
    s = dataclasses.replace(scene.sensor, **quiet_sensor_fields(scene.sensor))
    rig = dataclasses.replace(scene.rig, sigma_xyz=np.zeros(3), sigma_theta=0.0, sigma_beam=0.0)
    return dataclasses.replace(scene, sensor=s, rig=rig)


def collect(scene, seeds: int, noise_levels: np.ndarray) -> dict:
    from dmdsm_driver.scene import replace_sensor
    from dmdsm_driver.simulator import Simulator

    ests = {k: ToFEstimator(EstimatorConfig(**v)) for k, v in METHODS.items()}
    out = {k: {'oa': ([], []), 'us': ([], [])} for k in ests}
    for i, sigma in enumerate(noise_levels):
        sc = replace_sensor(scene, noise_std=float(sigma))
        for s in range(seeds):
            b = Simulator(sc, seed=100 * i + s).run()
            truth = {'oa': b.tof_oa, 'us': 0.5 * b.tof_us}
            for k, e in ests.items():
                r = e.estimate(b.voltage, b.sample_rate)
                for m in ('oa', 'us'):
                    ok = r[m].found & np.isfinite(truth[m])
                    out[k][m][0].append(r[m].tof[ok] - truth[m][ok])
                    out[k][m][1].append(r[m].snr[ok])
    return {k: {m: (np.concatenate(v[0]), np.concatenate(v[1])) for m, v in d.items()}
            for k, d in out.items()}


def table(res: dict, title: str) -> None:
    print(f'\n== {title} ==')
    for m in ('oa', 'us'):
        print(f'-- {m.upper()}: bias / std [ns] (gross-error %) per SNR bin; n per bin from '
              f'"{next(iter(res))}"')
        hdr = ' | '.join(f'{EDGES[i]:.0f}-{EDGES[i + 1]:.0f}' if EDGES[i + 1] < 1e8
                         else f'>{EDGES[i]:.0f}' for i in range(EDGES.size - 1))
        print(f'{"method":20s} | {hdr}')
        for k, d in res.items():
            err, snr = d[m]
            b = np.searchsorted(EDGES, snr, side='right') - 1
            cells = []
            for i in range(EDGES.size - 1):
                e = err[b == i]
                if e.size < 10:
                    cells.append('-')
                    continue
                gross = np.abs(e) > GROSS[m]
                cells.append(f'{1e9 * e.mean():+.1f}/{1e9 * e.std():.1f}'
                             f'({100 * gross.mean():.0f}%)')
            print(f'{k:20s} | ' + ' | '.join(cells))
        err, snr = res[next(iter(res))][m]
        b = np.searchsorted(EDGES, snr, side='right') - 1
        print(f'{"n":20s} | ' + ' | '.join(str(int((b == i).sum()))
                                           for i in range(EDGES.size - 1)))


def main(argv: list[str] | None = None) -> int:
    from dmdsm_driver.scene import load_scene, scene_path

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--scene', default='aluminum_slot')
    ap.add_argument('--seeds', type=int, default=8)
    ap.add_argument('--model', choices=('noise-only', 'full', 'both'), default='both')
    a = ap.parse_args(argv)
    scene = load_scene(scene_path(a.scene))
    noise = np.geomspace(2e-4, 4e-3, 9)
    if a.model in ('noise-only', 'both'):
        table(collect(quiet(scene), a.seeds, noise), f'{a.scene}, noise-only sensor model')
    if a.model in ('full', 'both'):
        table(collect(scene, a.seeds, noise), f'{a.scene}, full simulator model (defaults)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
