"""Signal synthesis: arrival times, layer physics, OA strength, spectra."""

import dataclasses

import numpy as np
import pytest

from dmdsm_driver.calibrate_sim import noise_free
from dmdsm_driver.materials import MATERIALS
from dmdsm_driver.scene import load_scene, scene_from_dict, scene_path
from dmdsm_driver.signals import (
    SensorModel,
    freq_axis,
    oa_stack_emission,
    pulse_spectrum,
    reference_pulse,
    roughness_factor,
    stack_reflection,
)
from dmdsm_driver.simulator import Simulator


def matched_peak(v, fs, f0, bw, window):
    """Index of the peak of the matched filter (zero-phase nominal pulse) within ``window``."""
    n = v.shape[1]
    f = np.fft.rfftfreq(n, 1 / fs)
    h = pulse_spectrum(f, f0, bw)
    cc = np.fft.irfft(np.fft.rfft(v, axis=1) * h, n=n, axis=1)
    j0, j1 = int(window[0] * fs), int(window[1] * fs)
    return j0 + np.argmax(cc[:, j0:j1], axis=1)


@pytest.mark.parametrize('name', ['aluminum_slot', 'wire_cutter', 'multi_material_blocks'])
def test_noise_free_arrivals(name):
    sc = noise_free(load_scene(scene_path(name)))
    sc = dataclasses.replace(sc, sensor=dataclasses.replace(sc.sensor, main_bang=0.0))
    b = Simulator(sc).run()
    m = sc.sensor
    fs = b.sample_rate
    d = b.distance
    has_oa = ~np.isnan(b.tof_oa)
    assert np.isfinite(b.tof_us).all()  # every point of these scenes is hit
    np.testing.assert_allclose(b.tof_us[has_oa], 2 * b.tof_oa[has_oa])
    us = matched_peak(b.voltage, fs, m.center_freq, m.us_bandwidth, (40e-6, 80e-6))
    assert np.all(np.abs(us - 2 * d / sc.sound_speed * fs) <= 1.0)
    assert has_oa.sum() >= 0.8 * len(b)
    oa = matched_peak(b.voltage, fs, m.center_freq, m.oa_bandwidth, (19e-6, 40e-6))
    # a deep (slow) OA source, tau = 1/(mu_a c) >= 20 ns (wood, ABS), arrives later by its
    # source depth and carrier phase atan(w tau): physical, tested below; here fast sources only
    tau = np.array([1.0 / (MATERIALS[x].optical_absorption * MATERIALS[x].sound_speed)
                    for x in b.label_name])
    fast = has_oa & (tau < 20e-9)
    assert fast.sum() >= 0.5 * len(b)
    assert np.all(np.abs(oa - d / sc.sound_speed * fs)[fast] <= 1.0)
    slow = has_oa & ~fast
    assert np.all((oa - d / sc.sound_speed * fs)[slow] >= -1.0)
    assert np.allclose(b.tof_oa[has_oa], d[has_oa] / sc.sound_speed)


def test_windows_do_not_overlap_over_working_range():
    """OA from 13 mm has ended (3 sigma envelope) before US from 7 mm begins."""
    m = SensorModel()
    c = 343.0
    oa = reference_pulse(m, 'oa', 0.013 / c, path=0.013)
    us = reference_pulse(m, 'us', 0.014 / c, path=0.014)
    fs = m.sample_rate
    thr = 0.01
    oa_end = np.flatnonzero(np.abs(oa) > thr * np.abs(oa).max())[-1] / fs
    us_start = np.flatnonzero(np.abs(us) > thr * np.abs(us).max())[0] / fs
    assert oa_end < us_start
    assert oa_end < 40e-6 and us_start > 38e-6


def test_stack_reflection_is_airy_formula_with_physical_coupling():
    f = freq_axis(SensorModel())[None, :]
    z1, z2, z3 = 413.0, 3.3e6, 1.48e6
    r12 = (z2 - z1) / (z2 + z1)
    r23 = (z3 - z2) / (z3 + z2)
    h, c2, att = np.array([[3e-4]]), np.array([[2400.0]]), np.array([[3.0]])
    R = stack_reflection(f, z1, np.array([[z2]]), np.array([[z3]]), h, c2, att,
                         coupling=1 - r12 ** 2, terms=400, max_delay=1.0)
    E = np.exp(-2 * h * (att * 11.5129 * f / 1e6 + 2j * np.pi * f / c2))
    airy = (r12 + r23 * E) / (1 + r12 * r23 * E)
    assert np.allclose(R, airy, atol=1e-9)
    # a half-space of the same impedance reflects nothing beyond the front face
    R0 = stack_reflection(f, z1, np.array([[z2]]), np.array([[z2]]), h, c2, att, 0.2, 8, 1.0)
    assert np.allclose(R0, r12)


def bottle_scene(fill_level):
    return scene_from_dict({
        'seed': 3,
        'objects': [{'name': 'b', 'shape': 'cylinder', 'radius': 0.033, 'height': 0.2,
                     'wall': {'material': 'pet', 'thickness': 0.0003},
                     'fill': {'material': 'water', 'level': fill_level}}],
        'scans': [{'type': 'line', 'start': [0.043, 0, 0.05], 'end': [0.043, 0, 0.06],
                   'beam': [-1, 0, 0], 'points': 40}]})


def us_spectrum(b, fs):
    seg = b.voltage[:, int(54e-6 * fs):int(66e-6 * fs)].astype(float)
    S = np.abs(np.fft.rfft(seg, n=2048, axis=1))
    f = np.fft.rfftfreq(2048, 1 / fs)
    band = (f > 1.0e6) & (f < 3.5e6)
    S = S[:, band]
    return S / np.linalg.norm(S, axis=1, keepdims=True)


def test_filled_and_empty_wall_sound_different():
    full, empty = bottle_scene(0.15), bottle_scene(0.0)
    fs = full.sensor.sample_rate
    # noise-free: clearly different normalised US spectra
    bf, be = Simulator(noise_free(full)).pulses(0, 1), Simulator(noise_free(empty)).pulses(0, 1)
    a, e = us_spectrum(bf, fs)[0], us_spectrum(be, fs)[0]
    assert np.linalg.norm(a - e) > 0.03
    # the air-backed wall rings on (R23 = -1), the water-backed one is damped (R23 ~ -0.38)
    j = int(round(bf.tof_us[0] * fs))
    tail_f = np.abs(bf.voltage[0, j + 40:j + 200]).max()
    tail_e = np.abs(be.voltage[0, j + 40:j + 200]).max()
    assert tail_e > 3 * tail_f
    # with all default noise and jitters: the class means differ by many standard errors
    A = us_spectrum(Simulator(full, seed=1).run(), fs)
    E = us_spectrum(Simulator(empty, seed=2).run(), fs)
    t = np.abs(A.mean(0) - E.mean(0)) / np.sqrt(A.var(0) / len(A) + E.var(0) / len(E))
    assert t.max() > 8


def test_pet_gives_no_oa_but_rubber_does():
    sc = load_scene(scene_path('water_bottle'))
    b = Simulator(sc).run()
    fs = b.sample_rate
    assert np.isnan(b.tof_oa).all() and not np.isnan(b.tof_us).any()
    oa_win = b.voltage[:, int(20e-6 * fs):int(40e-6 * fs)]
    bg = b.voltage[:, int(5e-6 * fs):int(18e-6 * fs)]
    assert np.abs(oa_win).max(axis=1).mean() < 1.5 * np.abs(bg).max(axis=1).mean()
    wc = Simulator(load_scene(scene_path('wire_cutter'))).run()
    rubber = np.array(wc.label_name) == 'rubber'
    oa_r = wc.voltage[rubber][:, int(20e-6 * fs):int(40e-6 * fs)]
    assert np.abs(oa_r).max(axis=1).min() > 5 * sc.sensor.noise_std


def test_background_window_is_clean():
    b = Simulator(load_scene(scene_path('aluminum_slot'))).run()
    m = SensorModel()
    fs = b.sample_rate
    bg = b.voltage[:, int(m.background_start * fs):int(m.background_end * fs)]
    assert bg.std() == pytest.approx(m.noise_std, rel=0.05)
    assert abs(bg.mean()) < 0.1 * m.noise_std
    # the main bang is there, before the window
    assert np.abs(b.voltage[:, :40]).max() > 10 * m.noise_std


def test_gain_knob_changes_amplitudes():
    sc = load_scene(scene_path('aluminum_slot'))
    lo = Simulator(noise_free(sc)).run()
    hi_sc = dataclasses.replace(noise_free(sc), sensor=dataclasses.replace(
        noise_free(sc).sensor, us_gain=2 * sc.sensor.us_gain))
    hi = Simulator(hi_sc).run()
    fs = lo.sample_rate
    w = slice(int(41e-6 * fs), int(78e-6 * fs))
    ratio = np.abs(hi.voltage[:, w]).max(1) / np.abs(lo.voltage[:, w]).max(1)
    assert np.allclose(ratio, 2.0, rtol=1e-3)


def test_roughness_factor_is_kirchhoff_and_lowers_high_frequencies():
    f = freq_axis(SensorModel())
    g = roughness_factor(f[None, :], np.array([[20e-6]]), np.array([[1.0]]), 343.0)[0]
    k = 2 * np.pi * f / 343.0
    assert np.allclose(g, np.exp(-2 * (k * 20e-6) ** 2))
    assert g[0] == 1.0 and np.all(np.diff(g) <= 0)
    smooth = roughness_factor(f[None, :], np.array([[0.5e-6]]), np.array([[1.0]]), 343.0)
    assert smooth.min() > 0.98


def test_oa_stack_metal_ignores_backing_thin_absorber_layer_does_not():
    """A strong absorber's source sits at the free surface: the backing cannot change its OA;
    a 0.2 mm paper layer (1/mu_a = 0.1 mm) emits differently over air and over vinyl."""
    m = SensorModel()
    f = freq_axis(m)
    M = MATERIALS

    def em(wall, back, h):
        w, b = M[wall], M[back]
        return oa_stack_emission(f, np.array([[w.optical_absorption]]), M['air'].impedance,
                                 np.array([[w.impedance_complex]]),
                                 np.array([[b.impedance_complex]]), np.array([[h]]),
                                 np.array([[w.sound_speed]]), np.array([[w.attenuation]]),
                                 8, 1e-4)[0]
    band = (f > 1.5e6) & (f < 3e6)
    al_air, al_water = em('aluminum', 'air', 1e-3), em('aluminum', 'water', 1e-3)
    assert np.max(np.abs(al_air - al_water)[band]) < 1e-3
    p_air, p_vin = em('paper', 'air', 2e-4), em('paper', 'vinyl', 2e-4)
    assert np.mean(np.abs(np.log(np.abs(p_air[band]) / np.abs(p_vin[band])))) > 0.2


def test_eraser_classes_have_distinct_mean_spectra():
    """paper|air, paper|vinyl and bare vinyl differ through the layer stack (OA and US)."""
    b = Simulator(noise_free(load_scene(scene_path('eraser')))).run()
    spec = np.log(np.abs(np.fft.rfft(b.voltage[:, 800:3100], 4096, axis=1))[:, 150:400] + 1e-6)
    names = np.array(b.label_name)
    mean = {c: spec[names == c].mean(0) for c in ('paper|air', 'paper|vinyl', 'vinyl')}
    for a, c in [('paper|air', 'paper|vinyl'), ('paper|vinyl', 'vinyl'), ('paper|air', 'vinyl')]:
        assert np.mean(np.abs(mean[a] - mean[c])) > 0.2, (a, c)
