"""The band-limited envelope search (BandEnvelope, the default 'ours' path) against the
full-rate FFT envelope of ``correlate_batch(..., analytic=True)``."""

import numpy as np
import pytest

from dmdsm_tof.calibration import synthetic_pulses, synthetic_waveform
from dmdsm_tof.estimator import (
    ENV_BAND_TOL,
    ENV_HALF_WIDTH,
    BandEnvelope,
    EstimatorConfig,
    Staircase,
    Template,
    ToFEstimator,
    correlate_batch,
)

FS = 40e6
C = 343.0
M = 4096
H = ENV_HALF_WIDTH
TPL = synthetic_waveform((np.arange(128) - 16) / FS)
W = 900  # window length [samples]; 773 positions


def full_rate(block: np.ndarray, template: np.ndarray = TPL) -> np.ndarray:
    """The reference: |analytic correlation| at every position, from the full spectrum."""
    return np.abs(correlate_batch(block, template, analytic=True))


def around(env: np.ndarray, k: np.ndarray) -> np.ndarray:
    """env[i, k_i - H : k_i + H + 1], -1 outside the positions (as EnvelopePeak.window)."""
    j = k[:, None] + np.arange(-H, H + 1)[None, :]
    ok = (j >= 0) & (j < env.shape[1])
    return np.where(ok, env[np.arange(len(k))[:, None], np.clip(j, 0, env.shape[1] - 1)], -1.0)


def float32_tol(block: np.ndarray, template: np.ndarray = TPL) -> float:
    """Round-off scale of a float32 FFT correlation: 2e-6 |block row| |template|."""
    return 2e-6 * float(np.linalg.norm(block, axis=1).max() * np.linalg.norm(template))


def check_peak(b: BandEnvelope, v: np.ndarray, r, template: np.ndarray = TPL) -> None:
    """``r = b.peak(v)`` is the maximum over all positions of the band-limited envelope (up to
    float32 ties) with the envelope around it, and that envelope is the full-rate FFT one up
    to the band the template leaves out."""
    env = b.envelope(v)
    rows = np.arange(len(v))
    k = np.argmax(env, axis=1)
    tol = float32_tol(v, template)
    assert np.all((r.index == k) | (env[rows, r.index] >= env[rows, k] - tol))
    near = around(env, r.index)
    np.testing.assert_allclose(r.window, near, rtol=0, atol=float32_tol(v, template))
    np.testing.assert_array_equal(r.window == -1.0, near == -1.0)
    ref = full_rate(v, template)
    # Cauchy-Schwarz on the discarded bins: |dz| <= 2 sqrt(leakage) |block row| |template|
    err = (2 * np.sqrt(b.leakage) * np.linalg.norm(v, axis=1) * np.linalg.norm(template)
           + float32_tol(v, template))
    assert np.all(np.abs(env - ref) <= err[:, None])
    assert np.all(ref[rows, r.index] >= ref.max(axis=1) - 2 * err)


def echoes(at: np.ndarray, amp: np.ndarray, width: int = W) -> np.ndarray:
    """(N, width) echoes of the template waveform with their onset at sample ``at``."""
    u = np.arange(width)[None, :] / FS - at[:, None] / FS
    return amp[:, None] * synthetic_waveform(u)


def band_noise(rng, n: int, width: int = W) -> np.ndarray:
    """White noise filtered by the template: band-limited like a real echo."""
    x = rng.standard_normal((n, width + TPL.size))
    y = np.fft.irfft(np.fft.rfft(x) * np.fft.rfft(TPL, n=x.shape[1]), n=x.shape[1])
    return y[:, :width] / np.std(y)


def two_echoes(n: int, seed: int, noise: float = 0.01) -> np.ndarray:
    """Two overlapping echoes of nearly equal amplitude 3-14 samples apart: the envelope has
    close or merged lobes of similar height, the hard case for a coarse grid."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(100, 700, n)
    sep = rng.uniform(3, 14, n) * rng.choice([-1, 1], n)
    v = echoes(d, np.ones(n)) + echoes(d + sep, rng.uniform(0.8, 1.2, n))
    return (v + noise * rng.standard_normal((n, W))).astype(np.float32)


def make_estimator(**kw) -> ToFEstimator:
    t = Template(TPL, 16, FS)
    stairs = {'ours': {'oa': Staircase(np.array([0.0, 1e9]), np.array([2e-9])),
                       'us': Staircase(np.array([0.0, 1e9]), np.array([1e-9]))}}
    return ToFEstimator(EstimatorConfig(templates={'oa': t, 'us': t}, staircase=stairs, **kw))


def test_decimation_follows_the_template_band():
    b = BandEnvelope(TPL, W)
    assert b.decimation == 4 and b.bins <= b.nfft // 4 and b.positions == W - TPL.size + 1
    assert b.leakage <= ENV_BAND_TOL
    # a white template is not band-limited: every sample is a grid point
    white = BandEnvelope(np.random.default_rng(0).standard_normal(128), W)
    assert white.decimation == 1 and white.leakage == 0.0
    # the estimator uses the band path for band-limited templates only
    assert {b.decimation for b in ToFEstimator()._band.values()} == {4}  # shipped templates
    assert make_estimator(envelope='full')._band == {}
    noise_tpl = Template(np.random.default_rng(1).standard_normal(96), 48, FS)
    assert ToFEstimator(EstimatorConfig(templates={'oa': noise_tpl, 'us': noise_tpl},
                                        staircase={}))._band == {}
    with pytest.raises(ValueError, match='envelope'):
        EstimatorConfig(envelope='coarse')
    with pytest.raises(ValueError, match='longer'):
        BandEnvelope(TPL, 100)
    with pytest.raises(ValueError, match=r'\(N, 900\)'):
        b.peak(np.zeros((2, 901), np.float32))


def test_envelope_equals_full_rate_fft_envelope_on_band_limited_signals():
    rng = np.random.default_rng(2)
    n = 300
    v = band_noise(rng, n) * rng.uniform(0.01, 1.0, (n, 1))
    v += echoes(rng.uniform(-50, 850, n), rng.uniform(0.0, 2.0, n))
    v = v.astype(np.float32)
    b = BandEnvelope(TPL, W)
    r = b.peak(v)
    check_peak(b, v, r)
    # the 1e-6 of the template energy left out moves |z| by < 2e-4 of its maximum
    ref = full_rate(v)
    assert np.max(np.abs(b.envelope(v) - ref) / ref.max(axis=1, keepdims=True)) < 2e-4
    np.testing.assert_allclose(r.peak, ref[np.arange(n), r.index], rtol=2e-4)


def test_competing_lobes_and_ambiguous_grid_maxima_are_resolved():
    b = BandEnvelope(TPL, W)
    # two echoes 80-84 samples apart, the second 0.1-3 % stronger, its maximum anywhere
    # between grid points: the grid maximum is often on the weaker echo
    s = np.repeat(np.linspace(0, 4, 17), 4)
    ratio = np.tile([1.001, 1.003, 1.01, 1.03], 17)
    far = (echoes(np.full(s.size, 300.0), np.ones(s.size)) + echoes(380.0 + s, ratio))
    # two overlapping echoes 3-14 samples apart: close or merged lobes
    v = np.concatenate([far.astype(np.float32), two_echoes(4000, seed=1)])
    r = b.peak(v)
    check_peak(b, v, r)
    k = r.index
    # the lobe of another grid maximum than the highest won
    q0 = np.argmax(b.envelope(v)[:, ::b.decimation], axis=1)
    assert np.sum(np.abs(k[:s.size] - b.decimation * q0[:s.size]) > 2 * b.decimation) >= 8


def wideband_template(seed: int, lo_hz: float, hi_hz: float, length: int) -> np.ndarray:
    """A random template with its energy in [lo_hz, hi_hz] (Hann-windowed)."""
    rng = np.random.default_rng(seed)
    nf = 4096
    spec = np.zeros(nf // 2 + 1, complex)
    lo, hi = int(lo_hz / FS * nf), int(hi_hz / FS * nf)
    spec[lo:hi] = rng.standard_normal(hi - lo) + 1j * rng.standard_normal(hi - lo)
    return np.fft.irfft(spec, n=nf)[:length] * np.hanning(length)


@pytest.mark.parametrize('seed', range(6))
def test_random_band_limited_templates(seed):
    # random templates with energy up to 2.5-4.9 MHz, windows of any length: the search
    # finds the maximum of the band-limited envelope over all positions, which is the
    # full-rate FFT envelope's up to the discarded leakage
    rng = np.random.default_rng(100 + seed)
    length, width = int(rng.integers(32, 160)), int(rng.integers(300, 1600))
    t = wideband_template(seed, rng.uniform(0.1, 1.5) * 1e6, rng.uniform(2.5, 4.9) * 1e6,
                          length)
    b = BandEnvelope(t, width)
    assert b.decimation >= 2 and b.leakage <= ENV_BAND_TOL
    n = 300
    white = rng.standard_normal((n, width))
    echo = np.zeros((n, width))
    for i in range(n):
        for at in rng.integers(-length // 2, width - length // 2, 3):
            lo, hi = max(at, 0), min(at + length, width)
            echo[i, lo:hi] += rng.uniform(0.5, 1.0) * t[lo - at:hi - at]
    v = np.concatenate([white, echo + 0.05 * rng.standard_normal((n, width))]
                       ).astype(np.float32)
    check_peak(b, v, b.peak(v), t)


@pytest.mark.parametrize('width', [W, W + 1, W + 3])  # last position on / off the grid
@pytest.mark.parametrize('onset', [-60.0, -25.0, -16.0, -14.3, -12.0, 3.7, 640.0, 755.2,
                                   757.0, 760.0, 790.0, 850.0])
def test_peak_at_the_window_edges(onset, width):
    # the envelope maximum at (or pushed against) the first / last positions
    rng = np.random.default_rng(3)
    v = (echoes(np.full(8, onset + width - W), np.ones(8), width)
         + 1e-3 * band_noise(rng, 8, width)).astype(np.float32)
    b = BandEnvelope(TPL, width)
    assert b.decimation == 4
    check_peak(b, v, b.peak(v))


def test_estimator_at_the_search_edges_same_as_full_path():
    # echoes at the ends of the OA search range and beyond (maximum at the window edge: no
    # sub-sample refinement, as before)
    band, full = make_estimator(snr_min=0.0, ncc_min=0.0), make_estimator(
        envelope='full', snr_min=0.0, ncc_min=0.0)
    w = band.windows['oa']
    onset = np.r_[w.arrival_lo - 30, w.arrival_lo - 3, w.arrival_lo + 2.5, w.arrival_hi - 3,
                  w.arrival_hi, w.arrival_hi + 30] - 16
    v = synthetic_pulses(onset / FS, np.full(onset.size, 2 * 0.01 / C), 1.0, 1.0, 0.002,
                         seed=4)
    a, b = band.estimate(v, FS).oa, full.estimate(v, FS).oa
    np.testing.assert_allclose(a.index, b.index, rtol=0, atol=1e-4)
    frac = a.index - np.round(a.index)
    at_edge = (np.round(a.index) - w.start - 16 < H) | (
        np.round(a.index) - w.start - 16 > w.stop - w.start - 128 - H)
    assert at_edge.sum() >= 2 and np.all(frac[at_edge] == 0.0)


def test_no_echo():
    rng = np.random.default_rng(5)
    b = BandEnvelope(TPL, W)
    v = (0.01 * rng.standard_normal((500, W))).astype(np.float32)  # white: many equal lobes
    check_peak(b, v, b.peak(v))
    z = b.peak(np.zeros((3, W), np.float32))
    np.testing.assert_array_equal(z.index, 0)
    np.testing.assert_array_equal(z.peak, 0.0)
    # whole records: nothing found either way, same peak_corr (but for the odd float32 tie
    # of two adjacent positions: the maximum then moves by one sample, and the energy window
    # of the normalisation with it)
    vv = (0.01 * rng.standard_normal((400, M))).astype(np.float32)
    res = {e: make_estimator(envelope=e).estimate(vv, FS) for e in ('band', 'full')}
    for m in ('oa', 'us'):
        assert not res['band'][m].found.any() and not res['full'][m].found.any()
        same = np.isclose(res['band'][m].peak_corr, res['full'][m].peak_corr, rtol=1e-4)
        assert same.mean() >= 0.99


@pytest.mark.parametrize('noise', [0.002, 0.05, 0.12, 0.25])
def test_band_path_same_tof_as_full_rate_path(noise):
    rng = np.random.default_rng(6)
    n = 300
    d = rng.uniform(0.0072, 0.0128, n)
    v = synthetic_pulses(d / C, 2 * d / C, rng.uniform(0.3, 1.0, n), 1.0, noise, seed=7)
    a = make_estimator().estimate(v, FS)
    b = make_estimator(envelope='full').estimate(v, FS)
    for m in ('oa', 'us'):
        np.testing.assert_array_equal(a[m].found, b[m].found)
        # samples; the 1e-8 of the template energy left out moves noisy peaks a little
        np.testing.assert_allclose(a[m].index, b[m].index, rtol=0, atol=2e-3)
        np.testing.assert_allclose(a[m].peak_corr, b[m].peak_corr, rtol=0, atol=1e-4)
        np.testing.assert_array_equal(a[m].snr, b[m].snr)
        np.testing.assert_array_equal(a[m].sigma_tof, b[m].sigma_tof)


def test_band_path_same_tof_as_full_rate_path_shipped_calibration():
    from dmdsm_driver.scene import load_scene, scene_path
    from dmdsm_driver.simulator import Simulator

    scene = load_scene(scene_path('multi_material_blocks'))
    v = np.concatenate([Simulator(scene, seed=s).run().voltage for s in (1, 2)])
    a = ToFEstimator().estimate(v, FS)
    b = ToFEstimator(EstimatorConfig(envelope='full')).estimate(v, FS)
    for m in ('oa', 'us'):
        assert a[m].found.sum() > 0.5 * len(v)
        np.testing.assert_array_equal(a[m].found, b[m].found)
        # the shipped US template leaves 5e-7 of its energy above f_s / 4
        np.testing.assert_allclose(a[m].index, b[m].index, rtol=0, atol=5e-3)
        ok = a[m].found
        assert np.max(np.abs(a[m].tof[ok] - b[m].tof[ok]) / a[m].sigma_tof[ok]) < 1e-3


def test_band_path_rows_are_independent_of_the_batch():
    # 450 rows x 105 bins of complex64 exceed numpy's 256 KiB temporary-elision threshold,
    # where a careless ``a * b`` would round differently than in a small batch
    rng = np.random.default_rng(8)
    b = BandEnvelope(TPL, W + 1)  # last position off the grid
    s = rng.uniform(0, 4, 100)
    far = echoes(np.full(100, 300.0), np.ones(100), W + 1) + echoes(
        380.0 + s, rng.uniform(1.0, 1.03, 100), W + 1)
    near = np.concatenate([two_echoes(300, seed=1), np.zeros((300, 1))], axis=1)
    v = np.concatenate([far, near, 0.01 * rng.standard_normal((40, W + 1)),
                        echoes(np.array([-20.0, 3.0, 757.0, 801.0]), np.ones(4), W + 1),
                        np.zeros((6, W + 1))]).astype(np.float32)
    v = v[rng.permutation(len(v))]
    whole = b.peak(v)
    q0 = np.argmax(b.envelope(v)[:, ::b.decimation], axis=1)
    assert np.sum(np.abs(whole.index - b.decimation * q0) > 2 * b.decimation) >= 5
    for size in (1, 7, 37, 256):
        parts = [b.peak(v[lo:lo + size]) for lo in range(0, len(v), size)]
        for name in ('index', 'window', 'peak', 'full_rate'):
            joined = np.concatenate([getattr(p, name) for p in parts])
            assert joined.tobytes() == getattr(whole, name).tobytes(), (size, name)


def test_estimator_rows_are_independent_of_the_batch():
    from dmdsm_driver.scene import load_scene, scene_path
    from dmdsm_driver.simulator import Simulator

    scene = load_scene(scene_path('multi_material_blocks'))
    v = np.concatenate([Simulator(scene, seed=s).run().voltage for s in (3, 4)])
    v = np.concatenate([v, (0.003 * np.random.default_rng(9).standard_normal((100, M))
                            ).astype(np.float32)])
    est = ToFEstimator()
    whole = est.estimate(v, FS)
    for size in (1, 13, 256):
        parts = [est.estimate(v[lo:lo + size], FS) for lo in range(0, len(v), size)]
        for m in ('oa', 'us'):
            for name in ('tof', 'index', 'snr', 'sigma_tof', 'found', 'peak_corr'):
                joined = np.concatenate([getattr(p[m], name) for p in parts])
                assert joined.tobytes() == getattr(whole[m], name).tobytes(), (size, m, name)


def test_lobes_off_the_grid_get_the_full_rate_envelope():
    # a template filling 0.5-9.5 MHz is too wideband for a 3-sample grid (the default
    # grid_tol refuses it: every position is evaluated); forced onto the grid, the few rows
    # whose maximum is not within a grid step of a grid maximum take the full-rate path
    t = wideband_template(5, 0.5e6, 9.5e6, 64)
    assert BandEnvelope(t, W).decimation == 1
    b = BandEnvelope(t, W, grid_tol=1.0)
    assert b.decimation == 3
    v = np.random.default_rng(5).standard_normal((2000, W)).astype(np.float32)
    r = b.peak(v)
    assert r.full_rate.sum() >= 3
    env = b.envelope(v)
    np.testing.assert_array_equal(r.index[r.full_rate], np.argmax(env[r.full_rate], axis=1))
    sel = np.flatnonzero(r.full_rate)
    np.testing.assert_array_equal(r.window[sel], around(env[sel], r.index[sel]))
    # and a row's result is the same in any batch
    for i in sel:
        one = b.peak(v[i:i + 1])
        assert one.full_rate[0] and one.index[0] == r.index[i]
        assert one.window.tobytes() == r.window[i:i + 1].tobytes()
