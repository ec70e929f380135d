"""Unit tests of the ToF estimator on a self-contained synthetic pulse model."""

import numpy as np
import pytest

from dmdsm_tof.calibration import extract_template, synthetic_pulses, synthetic_waveform
from dmdsm_tof.estimator import (
    EstimatorConfig,
    Staircase,
    Template,
    ToFEstimator,
    compute_windows,
    correlate_batch,
    load_staircase,
    load_templates,
    save_staircase,
    save_templates,
    snr_eq3,
    validate_raw,
    validate_raw_batch,
)

FS = 40e6
M = 4096
C = 343.0


def make_templates() -> dict[str, Template]:
    """Template sampled straight from the analytic waveform, arrival at sample 16."""
    t = (np.arange(128) - 16) / FS
    s = synthetic_waveform(t)
    return {'oa': Template(s, 16, FS), 'us': Template(s, 16, FS)}


def make_estimator(**kw) -> ToFEstimator:
    stairs = {'ours': {'oa': Staircase(np.array([0.0, 50.0, 1e9]), np.array([5e-9, 1e-9])),
                       'us': Staircase(np.array([0.0, 1e9]), np.array([2e-9]))}}
    kw.setdefault('staircase', stairs)
    return ToFEstimator(EstimatorConfig(templates=make_templates(), **kw))


def pulses(n, noise, seed=0, amp_oa=1.0, amp_us=1.0):
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.0072, 0.0128, n)
    v = synthetic_pulses(d / C, 2 * d / C, amp_oa, amp_us, noise, seed=seed + 1)
    return v, d / C


def test_windows_from_working_range():
    w = compute_windows(0.007, 0.013, C, FS, 128, 16, round_trip=False)
    assert w.arrival_lo == int(np.floor(0.007 / C * FS))
    assert w.arrival_hi == int(np.ceil(0.013 / C * FS))
    assert (w.start, w.stop) == (w.arrival_lo - 16, w.arrival_hi - 16 + 128)
    u = compute_windows(0.007, 0.013, C, FS, 128, 16, round_trip=True)
    assert u.arrival_lo == int(np.floor(2 * 0.007 / C * FS))  # round-trip samples
    assert u.arrival_hi == int(np.ceil(2 * 0.013 / C * FS))
    assert w.arrival_hi < u.arrival_lo


def test_overlapping_windows_rejected():
    with pytest.raises(ValueError, match='overlap'):
        ToFEstimator(EstimatorConfig(d_min=0.004, d_max=0.013, templates=make_templates(),
                                     staircase={}))


def test_fft_correlation_equals_direct_eq1():
    rng = np.random.default_rng(3)
    block = rng.standard_normal((7, 301)).astype(np.float32)
    tpl = rng.standard_normal(37)
    c = correlate_batch(block, tpl)
    direct = np.array([[tpl @ block[i, k:k + 37] for k in range(301 - 37 + 1)]
                       for i in range(7)])
    assert c.shape == direct.shape
    np.testing.assert_allclose(c, direct, rtol=0, atol=1e-4 * np.abs(direct).max())
    z = correlate_batch(block, tpl, analytic=True)
    np.testing.assert_allclose(z.real, direct, atol=1e-4 * np.abs(direct).max())
    assert np.all(np.abs(z) >= np.abs(direct) - 1e-3)
    assert np.argmax(direct[0]) == np.argmax(c[0])


def test_paper_mode_is_integer_argmax_of_direct_eq1():
    est = make_estimator(method='paper', snr_min=0, ncc_min=-1)
    v, _ = pulses(3, 0.05, seed=4)
    r = est.estimate(v, FS)
    w, t = est.windows['oa'], est.templates['oa']
    for i in range(3):
        blk = v[i, w.start:w.stop].astype(np.float64)
        cc = [t.samples @ blk[k:k + t.length] for k in range(blk.size - t.length + 1)]
        assert r.oa.index[i] == w.start + int(np.argmax(cc)) + t.label
    assert np.all(r.oa.index == np.round(r.oa.index))
    np.testing.assert_allclose(r.us.tof, r.us.index / (2 * FS))
    np.testing.assert_allclose(r.oa.tof, r.oa.index / FS)


@pytest.mark.parametrize('refine,bound_ns', [('cosine', 0.2), ('parabolic', 0.5),
                                             ('envelope', 0.5)])
def test_subsample_refinement_bias_high_snr(refine, bound_ns):
    est = make_estimator(refine=refine)
    v, tof = pulses(400, 0.002, seed=5)
    r = est.estimate(v, FS)
    assert r.oa.found.all() and r.us.found.all()
    for err in (r.oa.tof - tof, r.us.tof - tof):
        assert abs(np.mean(err)) * 1e9 < bound_ns
        assert np.max(np.abs(err)) * 1e9 < 5 * bound_ns
    # integer-index paper method: error up to half a sample (12.5 ns OA, 6.25 ns US)
    rp = make_estimator(method='paper').estimate(v, FS)
    assert np.std(rp.oa.tof - tof) > 3 * np.std(r.oa.tof - tof)
    assert np.max(np.abs(rp.oa.tof - tof)) <= 0.5 / FS + 1e-12


def test_envelope_immune_to_carrier_phase_carrier_is_not():
    # same envelope, carrier phase shifted by 1 rad: the carrier peak moves by
    # 1 / (2 pi f0) = 71 ns, the envelope maximum does not move
    t = np.arange(M) / FS
    rng = np.random.default_rng(14)
    d = rng.uniform(0.008, 0.012, 50)
    u = t[None, :] - (d / C)[:, None] - 3 * 0.3e-6
    v = np.exp(-0.5 * (u / 0.3e-6) ** 2) * np.cos(2 * np.pi * 2.25e6 * u + 1.0)
    v = v.astype(np.float32)
    env = make_estimator(refine='envelope').estimate(v, FS).oa.tof - d / C
    car = make_estimator(refine='cosine').estimate(v, FS).oa.tof - d / C
    assert np.max(np.abs(env)) < 1e-9
    np.testing.assert_allclose(np.abs(car), 1.0 / (2 * np.pi * 2.25e6), rtol=0.05)


def test_carrier_peak_selection_modes_agree_at_high_snr():
    v, tof = pulses(100, 0.01, seed=15)
    a = make_estimator(refine='cosine', peak='envelope').estimate(v, FS)
    b = make_estimator(refine='cosine', peak='carrier').estimate(v, FS)
    np.testing.assert_allclose(a.oa.index, b.oa.index, rtol=0, atol=1e-4)  # float32 FFTs
    assert np.max(np.abs(a.oa.tof - tof)) < 2e-9


def test_noise_std_shrinks_with_snr_and_staircase_lookup():
    est = make_estimator()
    stds = []
    for noise in (0.02, 0.1):
        v, tof = pulses(300, noise, seed=6)
        r = est.estimate(v, FS)
        stds.append(np.std(r.oa.tof - tof))
    assert stds[1] > 2.5 * stds[0]  # ~ linear in noise
    v, _ = pulses(50, 0.005, seed=7)
    r = est.estimate(v, FS)
    assert np.all(r.oa.snr > 50)
    np.testing.assert_array_equal(r.oa.sigma_tof, 1e-9)
    np.testing.assert_array_equal(r.us.sigma_tof, 2e-9)


def test_snr_eq3_rms_background():
    win = np.array([[0.0, 3.0, -1.0, 2.0]])
    bg = np.array([[1.0, -1.0, 1.0, -1.0]])  # RMS 1, mean 0 (the printed formula would fail)
    assert snr_eq3(win, bg)[0] == pytest.approx(4.0)
    bg2 = np.array([[2.0, 0.0, 0.0, 0.0]])
    assert snr_eq3(win, bg2)[0] == pytest.approx(4.0 / 1.0)
    bg3 = np.array([[3.0, -3.0, 3.0, -3.0]])
    assert snr_eq3(win, bg3)[0] == pytest.approx(4.0 / 3.0)
    assert snr_eq3(np.zeros((1, 4)), np.zeros((1, 4)))[0] == 0.0  # flat record: no signal
    assert snr_eq3(win, np.zeros((1, 4)))[0] == np.inf


def test_snr_of_synthetic_pulse():
    est = make_estimator()
    v, _ = pulses(20, 0.01, seed=8, amp_oa=1.0)
    r = est.estimate(v, FS)
    ptp = np.ptp(synthetic_waveform(np.arange(200) / FS))
    # window ptp ~ echo ptp (+ a little noise), background RMS ~ noise
    np.testing.assert_allclose(r.oa.snr, ptp / 0.01, rtol=0.1)


def test_missing_modality_detected():
    est = make_estimator()
    v, tof = pulses(40, 0.02, seed=9, amp_oa=0.0, amp_us=1.0)
    r = est.estimate(v, FS)
    assert not r.oa.found.any()
    assert np.all(np.isnan(r.oa.tof)) and np.all(np.isnan(r.oa.sigma_tof))
    assert r.us.found.all()
    np.testing.assert_allclose(r.us.tof, tof, atol=10e-9)
    v, _ = pulses(40, 0.02, seed=10, amp_oa=0.0, amp_us=0.0)
    r = est.estimate(v, FS)
    assert not r.oa.found.any() and not r.us.found.any()


def test_ncc_threshold_rejects_wrong_shape():
    est = make_estimator(snr_min=0.0, ncc_min=0.7)
    rng = np.random.default_rng(11)
    v = (0.01 * rng.standard_normal((10, M))).astype(np.float32)
    v[:, 1000:1100] += np.sign(np.sin(np.arange(100) * 0.02))  # square-ish blob, high SNR
    r = est.estimate(v, FS)
    assert np.all(r.oa.snr > 50)
    assert not r.oa.found.any()
    assert np.all(r.oa.peak_corr < 0.7)


def test_threshold_method():
    est = make_estimator(method='threshold')
    v, tof = pulses(100, 0.01, seed=12)
    r = est.estimate(v, FS)
    assert r.oa.found.all()
    err = r.oa.tof - tof
    # first threshold crossing lies after the onset and within the first envelope lobe
    assert np.all(err >= 0) and np.all(err < 1.5e-6)


@pytest.mark.parametrize('bad,match', [
    (np.zeros((2, 100), np.float32), 'wrong voltage length'),
    (np.full((1, M), np.nan, np.float32), 'NaN'),
    (np.full((1, M), np.inf, np.float32), 'NaN'),
    (np.zeros((1, 2, M), np.float32), 'shape'),
])
def test_estimate_rejects_bad_voltage(bad, match):
    with pytest.raises(ValueError, match=match):
        make_estimator().estimate(bad, FS)


@pytest.mark.parametrize('fs,match', [(0.0, 'non-positive'), (-1.0, 'non-positive'),
                                      (float('nan'), 'non-positive'), (20e6, 'does not match')])
def test_estimate_rejects_bad_sample_rate(fs, match):
    with pytest.raises(ValueError, match=match):
        make_estimator().estimate(np.zeros((1, M), np.float32), fs)


def _good():
    v = np.zeros(M, np.float32)
    pc = (1e-10 * np.eye(3)).ravel()
    dc = (1e-6 * np.eye(3)).ravel()
    return v, FS, np.array([1.0, 0, 0]), pc, dc


def test_validate_raw_each_case():
    v, fs, d, pc, dc = _good()
    assert validate_raw(v, fs, d, pc, dc, M) is None
    assert 'empty' in validate_raw(np.zeros(0), fs, d, pc, dc)
    assert 'wrong voltage length' in validate_raw(v[:10], fs, d, pc, dc, M)
    vn = v.copy()
    vn[5] = np.nan
    assert 'NaN' in validate_raw(vn, fs, d, pc, dc)
    vi = v.copy()
    vi[5] = np.inf
    assert 'NaN' in validate_raw(vi, fs, d, pc, dc)
    assert 'sample rate' in validate_raw(v, 0.0, d, pc, dc)
    assert 'sample rate' in validate_raw(v, -5.0, d, pc, dc)
    assert 'zero direction' in validate_raw(v, fs, np.zeros(3), pc, dc)
    assert 'non-unit' in validate_raw(v, fs, np.array([1.0, 1.0, 0]), pc, dc)
    asym = pc.copy().reshape(3, 3)
    asym[0, 1] = 5e-11
    assert 'position_covariance not symmetric' in validate_raw(v, fs, d, asym, dc)
    npsd = np.diag([1e-6, -1e-6, 1e-6]).ravel()
    assert 'direction_covariance not positive semi-definite' in validate_raw(v, fs, d, pc, npsd)
    assert 'NaN' in validate_raw(v, fs, d, np.full(9, np.nan), dc)


def test_validate_raw_batch_vectorised():
    v, fs, d, pc, dc = _good()
    n = 4
    volt = np.tile(v, (n, 1))
    volt[2, 0] = np.nan
    dirs = np.tile(d, (n, 1))
    dirs[3] = [0, 2.0, 0]
    r = validate_raw_batch(volt, fs, dirs, np.tile(pc, (n, 1)), np.tile(dc, (n, 1)), M)
    assert r[0] is None and r[1] is None
    assert 'NaN' in r[2] and 'non-unit' in r[3]


def test_validate_raw_batch_reasons_per_row_and_first_failing():
    """Each row gets its own first failing check; the covariance checks of one matrix are
    not attributed to the other (both are checked in one stacked pass)."""
    v, fs, d, pc, dc = _good()
    n = 5
    volt, dirs = np.tile(v, (n, 1)), np.tile(d, (n, 1))
    pcs, dcs = np.tile(pc, (n, 1)), np.tile(dc, (n, 1))
    dcs[0, 4] = np.nan                                  # row 0: direction cov NaN
    pcs[1, 1] = 5e-11                                   # row 1: position cov asymmetric
    dcs[3] = np.diag([1e-6, -1e-6, 1e-6]).ravel()       # row 3: direction cov not PSD
    volt[4, 7], dirs[4], pcs[4, 0] = np.nan, 0.0, np.inf  # row 4: three failures
    r = validate_raw_batch(volt, fs, dirs, pcs, dcs, M)
    assert r[0] == 'direction_covariance contains NaN/Inf'
    assert r[1] == 'position_covariance not symmetric'
    assert r[2] is None
    assert r[3] == 'direction_covariance not positive semi-definite'
    assert r[4] == 'voltage contains NaN/Inf'


def test_validate_raw_batch_huge_finite_covariance_rejects_only_its_row():
    """A finite covariance too large to check (it overflowed the stacked eigenvalue check,
    which then raised for every row) is rejected alone as overflowing; the other rows get
    the reasons they get without it, and a large one the float32 cloud can carry still
    passes (one beyond float32, 1e300, is rejected: it was published as inf)."""
    v, fs, d, pc, dc = _good()
    n = 6
    volt, dirs = np.tile(v, (n, 1)), np.tile(d, (n, 1))
    pcs, dcs = np.tile(pc, (n, 1)), np.tile(dc, (n, 1))
    pcs[1] = 1.7e308                                    # all nine entries
    dcs[2] = np.diag([-9e307, 1.0, 1.0]).ravel()
    dcs[3] = np.diag([1e-6, -1e-6, 1e-6]).ravel()       # not PSD, as before
    pcs[4] = np.diag([1e30, 1e30, 1e30]).ravel()        # huge, float32 holds it: valid
    pcs[5] = np.diag([1e300, 1e300, 1e300]).ravel()     # beyond float32
    with np.errstate(all='raise'):  # no overflow anywhere in the check
        r = validate_raw_batch(volt, fs, dirs, pcs, dcs, M)
    assert r[1] == 'position_covariance overflows (max |entry| 1.7e+308 > 4.25e+37)'
    assert r[2].startswith('direction_covariance overflows (max |entry| 9e+307')
    assert r[3] == 'direction_covariance not positive semi-definite'
    assert r[5] == 'position_covariance overflows (max |entry| 1e+300 > 4.25e+37)'
    assert r[0] is None and r[4] is None
    keep = [0, 3, 4]
    assert [r[i] for i in keep] == validate_raw_batch(volt[keep], fs, dirs[keep], pcs[keep],
                                                      dcs[keep], M)


def test_validate_raw_batch_eigen_failure_rejects_only_its_row(monkeypatch):
    """Should LAPACK not converge on one matrix of the stack, that row alone is rejected
    (the others are checked one by one) instead of the batch raising LinAlgError."""
    v, fs, d, pc, dc = _good()
    n = 4
    volt, dirs = np.tile(v, (n, 1)), np.tile(d, (n, 1))
    pcs, dcs = np.tile(pc, (n, 1)), np.tile(dc, (n, 1))
    pcs[1, 0] = 0.125       # the matrix the patched solver "fails" on
    dcs[3] = np.diag([1e-6, -1e-6, 1e-6]).ravel()
    eigvalsh = np.linalg.eigvalsh
    calls = []

    def failing(a):
        calls.append(np.shape(a))
        if np.any(np.asarray(a)[..., 0, 0] == 0.125):
            raise np.linalg.LinAlgError('Eigenvalues did not converge')
        return eigvalsh(a)

    monkeypatch.setattr(np.linalg, 'eigvalsh', failing)
    r = validate_raw_batch(volt, fs, dirs, pcs, dcs, M)
    assert r == [None, 'position_covariance eigenvalues not computable', None,
                 'direction_covariance not positive semi-definite']
    assert calls[0] == (2 * n, 3, 3) and len(calls) == 1 + 2 * n  # the stack, then each


def test_template_extraction_recovers_waveform():
    rng = np.random.default_rng(13)
    d = rng.uniform(0.008, 0.012, 200)
    clean = synthetic_pulses(d / C, 2 * d / C, 1.0, 0.0, 0.0, seed=1)
    tpl = extract_template(clean, d / C * FS, pre=16, post=112, sample_rate=FS)
    truth = synthetic_waveform((np.arange(128) - 16) / FS)
    truth /= np.abs(truth).max()
    assert tpl.label == 16
    np.testing.assert_allclose(tpl.samples, truth, atol=2e-3)
    # also from noisy pulses (averaging beats the noise down)
    noisy = synthetic_pulses(d / C, 2 * d / C, 1.0, 0.0, 0.05, seed=2)
    tpl2 = extract_template(noisy, d / C * FS, pre=16, post=112, sample_rate=FS)
    assert np.max(np.abs(tpl2.samples - truth)) < 0.03


def test_calibration_files_round_trip(tmp_path):
    tpl = make_templates()
    save_templates(tmp_path / 't.npz', tpl, source='test')
    back = load_templates(tmp_path / 't.npz')
    np.testing.assert_array_equal(back['oa'].samples, tpl['oa'].samples)
    assert back['us'].label == 16 and back['us'].sample_rate == FS
    st = {'ours': {'oa': Staircase(np.array([0, 10.0, 1e9]), np.array([3e-9, 1e-9])),
                   'us': Staircase(np.array([0, 1e9]), np.array([1e-9]))}}
    save_staircase(tmp_path / 'g.json', st)
    g = load_staircase(tmp_path / 'g.json')
    np.testing.assert_array_equal(g['ours']['oa'](np.array([5.0, 10.0, 1e3])), [3e-9, 1e-9, 1e-9])


def test_shipped_calibration_loads_and_works():
    est = ToFEstimator()  # shipped templates.npz + g_eta.json
    assert est.windows['oa'].arrival_hi < est.windows['us'].arrival_lo
    for name in ('oa', 'us'):
        g = est.sigma_tof(name, np.array([15.0, 1000.0]))
        assert np.all(np.isfinite(g)) and g[0] >= g[1] > 0
