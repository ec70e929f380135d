"""Calibration check of the simulator against the paper's Table I (no rclpy, no tests).

Runs the paper's own integer-index ToF method (eq. 1: argmax over window start j_c of the dot
product of a fixed template with the signal; t_o = j_o / f_s, t_u = j_u / (2 f_s); eq. 2:
x = p + c t v) on simulated ``aluminum_slot`` scans and prints the OA-only and US-only contour
errors (Euclidean distance of x to the true surface, mean +- std over all scan points and
repeats).  Templates are cut from a noise-free simulated pulse (sensor jitters and noise set
to zero), each with its labelled ToF index at the template centre (the pulse's envelope peak).

    PYTHONPATH=src/dmdsm_driver .venv/bin/python -m dmdsm_driver.calibrate_sim [--repeats 20]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from .scene import Scene, load_scene, scene_path
from .simulator import PulseBatch, Simulator

OA_WINDOW = (20e-6, 40e-6)     # s, docs/architecture.md
US_WINDOW = (40.8e-6, 78e-6)   # s (round trip)
HALF_TEMPLATE = 1.0e-6         # s, template = pulse +- 1 us around its labelled index


def noise_free(scene: Scene) -> Scene:
    """The scene with noise, jitters, pose noise and beam footprint switched off."""
    sensor = dataclasses.replace(
        scene.sensor, noise_std=0.0, trigger_jitter=0.0, gain_jitter=0.0, freq_jitter=0.0,
        thickness_jitter=0.0, backing_jitter=0.0, angle_wobble_deg=0.0, oa_phase_jitter=0.0,
        us_phase_jitter=0.0, oa_tof_jitter=0.0, us_tof_jitter=0.0, beam_rays=1)
    rig = dataclasses.replace(scene.rig, sigma_xyz=np.zeros(3), sigma_theta=0.0, sigma_beam=0.0)
    return dataclasses.replace(scene, sensor=sensor, rig=rig)


def templates(scene: Scene, pulse: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(OA, US) templates: +-HALF_TEMPLATE around the noise-free pulse's true ToF."""
    b = Simulator(noise_free(scene), seed=0).pulses(pulse, 1)
    fs, h = b.sample_rate, int(round(HALF_TEMPLATE * b.sample_rate))
    jo = int(round(b.tof_oa[0] * fs))
    ju = int(round(b.tof_us[0] * fs))
    v = b.voltage[0].astype(float)
    return v[jo - h:jo + h + 1], v[ju - h:ju + h + 1]


def integer_index(voltage: np.ndarray, template: np.ndarray, window: tuple[float, float],
                  fs: float) -> np.ndarray:
    """Eq. (1): index (N,) of the template's labelled (centre) sample at the best window."""
    m = len(template)
    j0, j1 = int(window[0] * fs), int(window[1] * fs)
    seg = voltage[:, j0 - m // 2:j1 + m // 2 + 1].astype(float)
    win = np.lib.stride_tricks.sliding_window_view(seg, m, axis=1)
    score = win @ template
    return j0 + np.argmax(score, axis=1)


def envelope_refined(voltage: np.ndarray, template: np.ndarray, window: tuple[float, float],
                     fs: float) -> np.ndarray:
    """A better reference (not the paper's): peak of the envelope of the analytic matched
    filter (immune to carrier phase / cycle skips) with parabolic sub-sample refinement.
    Returns the fractional index (N,) of the template centre."""
    n = voltage.shape[1]
    nfft = 1 << int(np.ceil(np.log2(n + len(template))))
    t = np.zeros(nfft)
    t[:len(template)] = template[::-1]
    X = np.fft.rfft(voltage.astype(float), nfft, axis=1) * np.fft.rfft(t)
    X[:, 1:] *= 2.0          # analytic signal: drop negative frequencies (one-sided x2)
    full = np.zeros((len(voltage), nfft), complex)
    full[:, :X.shape[1]] = X
    env = np.abs(np.fft.ifft(full, axis=1))
    lag = len(template) // 2                  # CC index k <-> template centre at k - lag
    j0, j1 = int(window[0] * fs), int(window[1] * fs)
    seg = env[:, j0 + lag:j1 + lag]
    k = np.clip(np.argmax(seg, axis=1), 1, seg.shape[1] - 2)
    r = np.arange(len(seg))
    y0, y1, y2 = seg[r, k - 1], seg[r, k], seg[r, k + 1]
    den = y0 - 2 * y1 + y2
    delta = np.where(np.abs(den) > 0, 0.5 * (y0 - y2) / np.where(den == 0, 1, den), 0.0)
    return j0 + k + np.clip(delta, -0.5, 0.5)


def contour_errors(scene: Scene, batch: PulseBatch, t_oa: np.ndarray, t_us: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (2) points from one-way ToFs and their distance to the true surface [m]."""
    c = scene.sound_speed
    x_o = batch.position + c * t_oa[:, None] * batch.direction
    x_u = batch.position + c * t_us[:, None] * batch.direction
    return scene.distance_to_surface(x_o), scene.distance_to_surface(x_u)


def run(name: str = 'aluminum_slot', repeats: int = 20, seed0: int | None = None
        ) -> dict[str, tuple[float, float]]:
    scene = load_scene(scene_path(name))
    tpl_o, tpl_u = templates(scene)
    eo, eu, ro, ru, rf = [], [], [], [], []
    m = scene.sensor
    c = scene.sound_speed
    # range sigma per modality from the sensor model's jitter budget (for the fused row)
    s_o = c * np.hypot(m.oa_tof_jitter, m.trigger_jitter)
    s_u = c * np.hypot(m.us_tof_jitter, m.trigger_jitter) / 2
    w_o = s_u ** 2 / (s_o ** 2 + s_u ** 2)
    base = scene.seed if seed0 is None else seed0
    for r in range(repeats):
        b = Simulator(scene, seed=base + r).run()
        fs = b.sample_rate
        jo = integer_index(b.voltage, tpl_o, OA_WINDOW, fs)
        ju = integer_index(b.voltage, tpl_u, US_WINDOW, fs)
        e_o, e_u = contour_errors(scene, b, jo / fs, ju / (2 * fs))
        eo.append(e_o)
        eu.append(e_u)
        ko = envelope_refined(b.voltage, tpl_o, OA_WINDOW, fs) / fs
        ku = envelope_refined(b.voltage, tpl_u, US_WINDOW, fs) / (2 * fs)
        e_o, e_u = contour_errors(scene, b, ko, ku)
        ro.append(e_o)
        ru.append(e_u)
        tf = w_o * ko + (1 - w_o) * ku          # along-beam MLE fusion (eq. 5, 1-D)
        rf.append(contour_errors(scene, b, tf, tf)[0])

    def stat(x: list[np.ndarray]) -> tuple[float, float]:
        a = np.concatenate(x) * 1e3
        return float(a.mean()), float(a.std())
    return {'oa': stat(eo), 'us': stat(eu), 'oa_refined': stat(ro), 'us_refined': stat(ru),
            'fused_refined': stat(rf)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--scene', default='aluminum_slot')
    ap.add_argument('--repeats', type=int, default=20)
    ap.add_argument('--seed', type=int, default=None)
    a = ap.parse_args(argv)
    res = run(a.scene, a.repeats, a.seed)
    print(f'integer-index eq. (1) on {a.scene}, {a.repeats} repeats (paper Table I)')
    print('modality | mean [mm] | std [mm] | paper')
    print(f"OA       | {res['oa'][0]:9.3f} | {res['oa'][1]:8.3f} | 0.06 +- 0.06")
    print(f"US       | {res['us'][0]:9.3f} | {res['us'][1]:8.3f} | 0.15 +- 0.11")
    print('better reference (envelope matched filter + parabolic sub-sample, not the paper):')
    for k, paper in (('oa_refined', ''), ('us_refined', ''), ('fused_refined', '0.05 +- 0.05')):
        print(f"{k:13s} | {res[k][0]:9.3f} | {res[k][1]:8.3f} | {paper}")


if __name__ == '__main__':
    main()
