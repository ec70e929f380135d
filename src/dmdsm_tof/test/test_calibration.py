"""Calibration helpers: staircase from errors, Monte Carlo g(eta), fractional shift."""

import numpy as np
import pytest

from dmdsm_tof.calibration import (
    calibrate_staircase,
    fractional_shift,
    staircase_from_errors,
    synthetic_pulses,
    synthetic_waveform,
)
from dmdsm_tof.estimator import EstimatorConfig, Staircase, Template, ToFEstimator

FS, C = 40e6, 343.0


def test_staircase_from_errors_gaussian_bins_and_monotone():
    g = np.random.default_rng(0)
    n = 20000
    snr = np.r_[np.full(n, 15.0), np.full(n, 60.0), np.full(n, 300.0)]
    true_sigma = np.r_[np.full(n, 9e-9), np.full(n, 3e-9), np.full(n, 1e-9)]
    err = true_sigma * g.standard_normal(3 * n)
    err[:50] = 1e-5  # a few gross errors must not matter
    st = staircase_from_errors(err, snr, np.array([10, 30, 100, 1e9]))
    np.testing.assert_allclose(st.sigma, [9e-9, 3e-9, 1e-9], rtol=0.03)
    # a noisier high-SNR bin is lifted to keep g non-increasing in SNR
    err2 = err.copy()
    err2[2 * n:] *= 5.0
    st2 = staircase_from_errors(err2, snr, np.array([10, 30, 100, 1e9]))
    assert np.all(np.diff(st2.sigma) <= 0)
    assert st2.sigma[1] == pytest.approx(st2.sigma[2])


def test_staircase_bias_counts_and_empty_bins_filled():
    snr = np.full(1000, 50.0)
    err = np.full(1000, 4e-9)  # pure bias
    st = staircase_from_errors(err, snr, np.array([0, 20, 100, 200, 1e9]))
    np.testing.assert_allclose(st.sigma, 4e-9)  # empty bins take the calibrated neighbour
    with pytest.raises(ValueError):
        staircase_from_errors(err, snr, np.array([0, 20, 100, 1e9]), min_count=5000)


def test_staircase_call_edges():
    st = Staircase(np.array([0.0, 10.0, 20.0]), np.array([2.0, 1.0]))
    np.testing.assert_array_equal(st(np.array([-5.0, 0.0, 9.99, 10.0, 19.0, 1e6])),
                                  [2, 2, 2, 1, 1, 1])


def test_fractional_shift_moves_a_pulse():
    t = (np.arange(256) - 100) / FS
    x = synthetic_waveform(t)[None, :]
    y = fractional_shift(x, np.array([2.5]))
    want = synthetic_waveform(t - 2.5 / FS)
    np.testing.assert_allclose(y[0], want, atol=1e-3)


def test_monte_carlo_staircase_on_synthetic_pulses():
    g = np.random.default_rng(1)
    d = g.uniform(0.008, 0.012, 60)
    clean = synthetic_pulses(d / C, 2 * d / C, 1.0, 1.0, 0.0, seed=0)
    t = (np.arange(128) - 16) / FS
    tpl = {'oa': Template(synthetic_waveform(t), 16, FS), 'us': Template(synthetic_waveform(t),
                                                                          16, FS)}

    def make():
        return ToFEstimator(EstimatorConfig(templates=tpl, staircase={}, snr_min=0.0,
                                            ncc_min=-1.0, refine='cosine'))
    edges = np.array([0, 20, 60, 1e9])
    st = calibrate_staircase(clean, d / C, d / C, make, np.array([0.1, 0.02]), edges, reps=3,
                             min_count=10)
    for m in ('oa', 'us'):
        assert np.all(np.diff(st[m].sigma) <= 0)
        assert st[m].sigma[0] > 2 * st[m].sigma[-1]  # noise 0.1 vs 0.02: ~5x
    assert st['us'].sigma[-1] < st['oa'].sigma[-1]  # US one-way time is halved


def _simulator():
    import dmdsm_driver.simulator as sim  # a dependency: failing to import must fail the test

    return sim


def test_shipped_templates_match_current_simulator():
    # fails when the simulator's pulse model changed without recalibrating the shipped files
    _simulator()
    from dmdsm_driver.scene import scene_path
    from dmdsm_tof.calibration import simulator_templates
    from dmdsm_tof.estimator import load_templates

    shipped = load_templates()
    fresh, _ = simulator_templates([scene_path('aluminum_slot')], shipped['oa'].label,
                                   shipped['oa'].length - shipped['oa'].label)
    for m in ('oa', 'us'):
        a, b = shipped[m].samples, fresh[m].samples
        corr = a @ b / np.linalg.norm(a) / np.linalg.norm(b)
        assert corr > 0.98, (m, corr)


def test_shipped_staircase_consistent_on_simulated_slot():
    # per-modality NEES of eq. (4) points with g(eta) sigmas ~ 3 on the simulator's slot
    sim = _simulator()
    from dmdsm_driver.scene import load_scene, scene_path
    from dmdsm_tof.positions import positions

    scene = load_scene(scene_path('aluminum_slot'))
    est = ToFEstimator()
    q = {'oa': [], 'us': []}
    for s in range(6):
        b = sim.Simulator(scene, seed=100 + s).run()
        r = est.estimate(b.voltage, b.sample_rate)
        for m in ('oa', 'us'):
            ok = r[m].found & b.hit
            x, cov = positions(b.position[ok], b.position_cov[ok], b.direction[ok],
                               b.direction_cov[ok], r[m].tof[ok], r[m].sigma_tof[ok],
                               b.sound_speed)
            e = x - b.surface_point[ok]
            q[m].append(np.einsum('ni,ni->n', e, np.linalg.solve(cov, e[..., None])[..., 0]))
    for m in ('oa', 'us'):
        mean = np.concatenate(q[m]).mean()
        assert 2.3 < mean < 3.9, (m, mean)
