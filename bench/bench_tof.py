"""ToF + positions throughput on one core (M = 4096), with its peers side by side.

    python bench/bench_tof.py [--quick] [--json OUT]

Measured in one run, on the same simulated pulses (the water bottle scanned by turntable
rings, all four windows of the default 7-13 mm working range):

* ``ours``: ``dmdsm_tof.stage.ToFStage.process`` (validation + eq. 1 envelope ToF with
  sub-sample refinement + SNR + eq. 2/4 positions) on ``RawArrays``, in batches of 256 (the
  node's ``batch_max``) and as one batch: the product path, whose envelope maximum comes
  from the band-limited search (``dmdsm_tof.estimator.BandEnvelope``);
* ``ours_full_envelope``: the same stage with ``EstimatorConfig(envelope='full')``, the
  envelope at every window position from the full spectrum (the estimator before the
  band-limited search; its reference), with the agreement of the two on these pulses and on
  the aluminium slot;
* ``paper_batched``: the same stage with ``method='paper'`` (integer argmax of eq. 1);
* ``paper_loop``: the paper's literal eq. (1), a Python/numpy loop over window positions
  computing ``s_hat^T s_jc`` per position, per series (a small subset);
* ``scipy_correlate``: ``scipy.signal.correlate(window, template, 'valid')`` per series
  (both modalities) plus argmax;
* ``fft_bound``: a bare batched ``rfft . conj(template) . irfft`` correlation of the same
  windows at the same FFT length, float32, nothing else: the bound. ``tof_vs_fft_bound`` =
  ours / bound at the same batch size. The forward transform uses ``norm='forward'``, as
  the product does: numpy 2's default norm runs the float32 rfft 2.5-3.5x slower (its
  normalisation factor is a Python int, which selects the float64 loop with casts);
  ``fft_bound_default_norm`` is the bound written the straightforward way, as measured
  before (``tof_vs_fft_bound_default_norm``);
* ``proposed_prototype``: the prototype the band-limited search grew from
  (:class:`ProposedEnvelope`, estimator only; not shipped: it looks at the grid maximum's
  lobe only and uses BLAS products across the batch, so it is neither exact nor
  row-independent), with its agreement with the shipped estimator.

One BLAS/OpenMP thread (numpy's pocketfft is single-threaded anyway).
"""

from __future__ import annotations

import cProfile
import io
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_util import (  # noqa: E402
    arg_parser,
    best_of,
    raw_arrays,
    say,
    simulated_batch,
    single_core,
    write_fragment,
)

single_core()

import numpy as np  # noqa: E402

TARGET_PPS = 20_000
TARGET_BOUND = 0.7
BATCH = 256


def _stage(method: str, envelope: str = 'band'):
    from dataclasses import replace

    from dmdsm_common.params import resolve_table
    from dmdsm_tof.params import TABLE, estimator_config
    from dmdsm_tof.stage import ToFStage

    cfg = estimator_config(resolve_table(TABLE, {'method': method}))
    return ToFStage(replace(cfg, envelope=envelope))


def _batched(fn, n: int, batch: int):
    """Call fn(lo, hi) over [0, n) in batches."""
    def run() -> None:
        for lo in range(0, n, batch):
            fn(lo, min(n, lo + batch))
    return run


def interleaved_best(fns: dict, repeat: int) -> dict[str, float]:
    """Best wall time [s] of each function over ``repeat`` interleaved rounds (one warm-up)."""
    for fn in fns.values():
        fn()
    best = {k: float('inf') for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            t = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t)
    return best


def paper_loop(v: np.ndarray, windows: dict, templates: dict) -> np.ndarray:
    """Eq. (1) literally: for every series and window position jc, ``s_hat^T s_jc``; the
    arrival is the argmax (integer index). Returns (N, 2) arrival indices (OA, US)."""
    out = np.zeros((v.shape[0], 2), dtype=np.int64)
    for i in range(v.shape[0]):
        for m, name in enumerate(('oa', 'us')):
            w, t = windows[name], templates[name]
            s_hat = t.samples.astype(np.float32)
            length = s_hat.size
            block = v[i, w.start:w.stop]
            best, arg = -np.inf, 0
            for jc in range(block.size - length + 1):
                c = float(s_hat @ block[jc:jc + length])
                if c > best:
                    best, arg = c, jc
            out[i, m] = w.start + arg + t.label
    return out


def scipy_per_series(v: np.ndarray, windows: dict, templates: dict) -> np.ndarray:
    """``scipy.signal.correlate`` one series at a time (both modalities), then argmax."""
    from scipy.signal import correlate

    out = np.zeros((v.shape[0], 2), dtype=np.int64)
    ts = {k: t.samples.astype(np.float32) for k, t in templates.items()}
    for i in range(v.shape[0]):
        for m, name in enumerate(('oa', 'us')):
            w = windows[name]
            c = correlate(v[i, w.start:w.stop], ts[name], mode='valid')
            out[i, m] = w.start + int(np.argmax(c)) + templates[name].label
    return out


class FFTBound:
    """Bare batched FFT correlation of the same windows: rfft . conj(T) . irfft, float32.

    ``default_norm=False`` (the bound): the forward transform with ``norm='forward'`` (and
    the template spectrum times nfft, so the result is the same correlation). numpy 2's
    default norm hands its transform a Python-int factor, which runs the float32 rfft
    through its float64 loop with casts: 2.5-3.5x slower. ``default_norm=True`` is the bound
    as measured before (the straightforward call), kept as a peer.
    """

    def __init__(self, windows: dict, templates: dict, default_norm: bool = False) -> None:
        from dmdsm_tof.estimator import _fast_len

        self.norm = None if default_norm else 'forward'
        self.parts = []
        for name in ('oa', 'us'):
            w, t = windows[name], templates[name]
            width = w.stop - w.start
            nfft = _fast_len(width)
            conj_t = np.conj(np.fft.rfft(t.samples.astype(np.float32), n=nfft))
            if not default_norm:
                conj_t = conj_t * nfft
            self.parts.append((w.start, w.stop, nfft, conj_t.astype(np.complex64),
                               width - t.length + 1))

    def __call__(self, v: np.ndarray) -> list[np.ndarray]:
        out = []
        for start, stop, nfft, conj_t, p in self.parts:
            spec = np.fft.rfft(v[:, start:stop], n=nfft, axis=-1, norm=self.norm) * conj_t
            out.append(np.fft.irfft(spec, n=nfft, axis=-1)[:, :p])
        return out


def breakdown(stage, raw, repeat: int) -> dict[str, float]:
    """Microseconds per pulse of each step of the 'ours' path on one batch (both windows)."""
    from dmdsm_tof.estimator import (
        _cmul,
        _lsq_vertex,
        _rms,
        _rowwise_matvec,
        _snr,
        _window_energy,
        correlate_batch,
        validate_raw_batch,
    )

    est = stage.estimator
    v = raw.voltage
    n = v.shape[0]
    rms = _rms(v[:, est._bg[0]:est._bg[1]])

    fns = {'stage_process': lambda: stage.process(raw),
           'estimate': lambda: est._estimate(v),
           'validate_raw_batch': lambda: validate_raw_batch(
               raw.voltage, raw.sample_rate, raw.direction, raw.position_cov,
               raw.direction_cov, expected_length=est.config.n_samples, position=raw.position)}
    for name in ('oa', 'us'):
        w, t, band = est.windows[name], est.templates[name], est._band[name]
        block = v[:, w.start:w.stop]
        spec = band.spectrum(block)
        full_spec = band._weighted_spectrum(block)[:, :band._grid_len]
        q0 = np.argmax(np.abs(np.fft.ifft(full_spec, axis=-1)[:, :band._grid]), axis=1)
        r = band.peak(block)
        fns.update({
            f'band_peak.{name}': lambda b=band, x=block: b.peak(x),
            f'.. spectrum (rfft x kernel).{name}': lambda b=band, x=block:
                b._weighted_spectrum(x),
            f'.. grid envelope (short ifft).{name}': lambda b=band, s=full_spec: np.abs(
                np.fft.ifft(s, axis=-1)[:, :b._grid]),
            f'.. fine lags (per-row DFT).{name}': lambda b=band, s=spec, q=q0: np.abs(
                _rowwise_matvec(b._dft, _cmul(s, b._ramp(q)))),
            f'snr_eq3.{name}': lambda x=block: _snr(x, rms),
            f'ncc_energy.{name}': lambda x=block, k=r.index, m=t.length: _window_energy(
                x, k, m),
            f'refine_lsq.{name}': lambda win=r.window, h=band.half_width: _lsq_vertex(win, h, True),
            f'(full path: correlate_analytic).{name}': lambda x=block, s=t.samples:
                correlate_batch(x, s, True),
        })
    best = interleaved_best(fns, max(5, repeat))
    out: dict[str, float] = {}
    for key, t in best.items():
        base = key.rsplit('.', 1)[0]
        out[base] = out.get(base, 0.0) + t / n * 1e6
    out['positions_and_rows'] = max(0.0, out['stage_process'] - out['estimate']
                                    - out['validate_raw_batch'])
    return out


class ProposedEnvelope:
    """The prototype the band-limited search grew from (a peer, not shipped code).

    The shipped ``BandEnvelope`` differs: it also examines every other grid lobe that might be
    higher (this one only the grid maximum's lobe, so on noise it can stop at a lower lobe),
    closes the grid at the last window position, evaluates the per-row DFT one row at a time
    (``np.matvec``; the BLAS products here block the batch, so a pulse's last bits depend on
    its batch), keeps 97 instead of 216 OA bins and runs its rfft with ``norm='forward'``
    (this one, as prototyped, with numpy's slow default norm).

    The correlation's spectrum is band-limited by the template (< 5e-5 / 7e-4 of the OA / US
    template amplitude lies above f_s / 8), so per modality: one rfft of the window times
    conj(template) x the analytic weights, truncated to the lowest nfft / D bins; the envelope
    on a D-sample grid from a short complex ifft (length nfft / D); the exact analytic
    correlation on +-(D + 6) samples around the coarse maximum by a small DFT (a tabulated
    phase ramp times a fixed (B, 2 D + 13) matrix); then the same log-parabola refinement,
    SNR (eq. 3) and NCC (energy of the L samples at the peak instead of a cumulative sum over
    the window). Returns what ``ToFEstimator.estimate`` decides: index, found, ncc, snr.
    """

    def __init__(self, est, decimation: int = 4) -> None:
        from dmdsm_tof.estimator import ENV_HALF_WIDTH, _fast_len

        self.est, self.D, self.h = est, decimation, ENV_HALF_WIDTH
        self.parts = {}
        for name in ('oa', 'us'):
            w, t = est.windows[name], est.templates[name]
            width = w.stop - w.start
            nfft = _fast_len(width)
            nbins = nfft // 2 + 1
            hw = np.full(nbins, 2.0)
            hw[0] = 1.0
            if nfft % 2 == 0:
                hw[-1] = 1.0
            b = nfft // self.D
            f = np.arange(b)
            d = np.arange(-(self.D + self.h), self.D + self.h + 1)
            p = width - t.length + 1
            q = np.arange((p + self.D - 1) // self.D)
            self.parts[name] = {
                'start': w.start, 'stop': w.stop, 'nfft': nfft, 'B': b, 'd': d, 'P': p,
                'L': t.length, 'label': t.label, 'tnorm': float(np.linalg.norm(t.samples)),
                'kern': (np.conj(np.fft.rfft(t.samples, n=nfft)) * hw)[:b].astype(np.complex64),
                'E': (np.exp(2j * np.pi * f[:, None] * d[None, :] / nfft) / nfft
                      ).astype(np.complex64),
                'tab': np.exp(2j * np.pi * f[None, :] * (self.D * q)[:, None] / nfft
                              ).astype(np.complex64)}
        j = np.arange(-self.h, self.h + 1, dtype=np.float64)
        self.pinv = np.linalg.pinv(np.stack([j * j, j, np.ones_like(j)], axis=1))

    def _modality(self, v: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
        p, D, h = self.parts[name], self.D, self.h
        block = v[:, p['start']:p['stop']]
        n = block.shape[0]
        spec = np.fft.rfft(block, n=p['nfft'], axis=-1)[:, :p['B']] * p['kern']
        coarse = np.abs(np.fft.ifft(spec, axis=-1))[:, :p['tab'].shape[0]]
        qi = np.argmax(coarse, axis=1)
        k0 = D * qi
        fine = np.abs((spec * p['tab'][qi]) @ p['E'])
        ks = k0[:, None] + p['d'][None, :]
        fine[(ks < 0) | (ks >= p['P'])] = 0.0
        r = D + h
        jj = np.clip(np.argmax(fine[:, h:fine.shape[1] - h], axis=1) + h, h, 2 * r - h)
        rows = np.arange(n)
        k = k0 + jj - r
        win = fine[rows[:, None], jj[:, None] + np.arange(-h, h + 1)[None, :]]
        a, b, _ = self.pinv @ np.log(np.maximum(win.astype(np.float64), 1e-300)).T
        with np.errstate(divide='ignore', invalid='ignore'):
            frac = np.clip(np.nan_to_num(np.where(a < 0, -b / (2.0 * a), 0.0)), -h, h)
        seg = np.take_along_axis(block, np.clip(k, 0, p['P'] - 1)[:, None]
                                 + np.arange(p['L'])[None, :], axis=1)
        e = np.einsum('ij,ij->i', seg, seg, dtype=np.float64)
        ncc = fine[rows, jj] / np.sqrt(np.maximum(e, 1e-300)) / p['tnorm']
        return p['start'] + k + p['label'] + frac, ncc

    def estimate(self, v: np.ndarray) -> dict[str, tuple[np.ndarray, ...]]:
        from dmdsm_tof.estimator import snr_eq3

        est = self.est
        bg = v[:, est._bg[0]:est._bg[1]]
        out = {}
        for name in ('oa', 'us'):
            p = self.parts[name]
            idx, ncc = self._modality(v, name)
            snr = snr_eq3(v[:, p['start']:p['stop']], bg)
            found = (snr >= est.config.snr_min) & (ncc >= est.config.ncc_min)
            out[name] = (np.where(found, idx, np.nan), found, ncc, snr)
        return out


def agreement(ref, got: dict) -> dict[str, dict]:
    """How far ``got`` ({modality: (index, found, ncc)}) is from the ToFResult ``ref``."""
    out = {}
    for name in ('oa', 'us'):
        r, (idx, found, ncc) = ref[name], got[name][:3]
        both = r.found & found
        d = np.abs(r.index[both] - idx[both])
        out[name] = {'n': int(r.found.size), 'found_ref': int(r.found.sum()),
                     'found_agree': float(np.mean(r.found == found)),
                     'max_abs_dindex_samples': float(d.max()) if d.size else None,
                     'median_abs_dindex_samples': float(np.median(d)) if d.size else None,
                     'max_abs_dncc': float(np.abs(r.peak_corr[both] - ncc[both]).max())
                     if d.size else None,
                     'max_abs_dtof_over_sigma': float(np.max(np.abs(
                         r.index[both] - idx[both]) / (r.sigma_tof[both] * r.index[both]
                                                       / np.abs(r.tof[both]))))
                     if d.size else None}
    return out


def proposed_agreement(est, proposed: ProposedEnvelope, v: np.ndarray) -> dict[str, dict]:
    """How far the prototype's decisions are from the shipped estimator's on ``v``."""
    return agreement(est.estimate(v, est.config.sample_rate), proposed.estimate(v))


def full_agreement(est, full, v: np.ndarray) -> dict[str, dict]:
    """How far the shipped (band-limited) estimator is from the full-rate one on ``v``."""
    fs = est.config.sample_rate
    got = est.estimate(v, fs)
    return agreement(full.estimate(v, fs), {m: (got[m].index, got[m].found, got[m].peak_corr)
                                            for m in ('oa', 'us')})


def profile_top(fn, n: int = 10) -> list[str]:
    """The ``n`` functions of most internal time in one call of fn (cProfile)."""
    prof = cProfile.Profile()
    prof.enable()
    fn()
    prof.disable()
    buf = io.StringIO()
    st = pstats.Stats(prof, stream=buf)
    st.sort_stats('tottime')
    rows = []
    total = sum(v[2] for v in st.stats.values())
    for (file, line, func), (_, nc, tt, ct, _) in sorted(st.stats.items(),
                                                         key=lambda kv: -kv[1][2])[:n]:
        rows.append(f'{tt / total * 100:5.1f} % tottime {tt * 1e3:8.1f} ms  cum '
                    f'{ct * 1e3:8.1f} ms  {nc:6d} calls  {Path(file).name}:{line} {func}')
    return rows


def main() -> int:
    args = arg_parser(__doc__).parse_args()
    n = 512 if args.quick else 4096
    n_loop = 3 if args.quick else 12
    n_scipy = 128 if args.quick else 512
    repeat = 3 if args.quick else 5
    base = simulated_batch(1000, log=say)
    idx = np.arange(n) % len(base.seq)
    raw = raw_arrays(base, idx)
    v = raw.voltage
    fs = float(base.sample_rate)
    say(f'tof: {n} pulses x {v.shape[1]} samples, batch {BATCH}')

    ours = _stage('ours')
    full = _stage('ours', envelope='full')
    paper = _stage('paper')
    est = ours.estimator
    windows, templates = est.windows, est.templates
    res: dict = {'n_pulses': n, 'n_samples': int(v.shape[1]), 'batch': BATCH,
                 'windows': {k: {'start': w.start, 'stop': w.stop,
                                 'positions': w.stop - w.start - templates[k].length + 1}
                             for k, w in windows.items()},
                 'template_len': {k: t.length for k, t in templates.items()}}

    def sub(lo: int, hi: int):
        return raw_arrays(base, idx[lo:hi])

    batches = [(lo, min(n, lo + BATCH), sub(lo, min(n, lo + BATCH))) for lo in range(0, n, BATCH)]
    bound = FFTBound(windows, templates)
    bound_default = FFTBound(windows, templates, default_norm=True)
    for a, b in zip(bound(v[:8]), bound_default(v[:8])):  # the same correlation
        assert np.max(np.abs(a - b)) <= 1e-5 * np.max(np.abs(b))
    proposed = ProposedEnvelope(est)
    # the contenders are timed in interleaved rounds (best of each), so that a change of the
    # machine's load during the run affects them alike
    best = interleaved_best({
        'ours': lambda: [ours.process(b) for _, _, b in batches],
        'est': lambda: [est.estimate(b.voltage, fs) for _, _, b in batches],
        'full': lambda: [full.process(b) for _, _, b in batches],
        'paper': lambda: [paper.process(b) for _, _, b in batches],
        'bound': _batched(lambda lo, hi: bound(v[lo:hi]), n, BATCH),
        'bound_default': _batched(lambda lo, hi: bound_default(v[lo:hi]), n, BATCH),
        'prop': _batched(lambda lo, hi: proposed.estimate(v[lo:hi]), n, BATCH),
    }, repeat)
    t_ours, t_est, t_full, t_paper, t_bound, t_bound_default, t_prop = (
        best[k] for k in ('ours', 'est', 'full', 'paper', 'bound', 'bound_default', 'prop'))
    best_one = interleaved_best({'ours': lambda: ours.process(raw), 'bound': lambda: bound(v)},
                                max(2, repeat // 2))
    t_ours_one, t_bound_one = best_one['ours'], best_one['bound']
    t_scipy = best_of(lambda: scipy_per_series(v[:n_scipy], windows, templates), 1)
    t0 = time.perf_counter()
    loop_idx = paper_loop(v[:n_loop], windows, templates)
    t_loop = time.perf_counter() - t0

    # the paper loop and the batched paper method must find the same integer arrivals
    ref = est.estimate(v[:n_loop], fs)
    pb = paper.estimator.estimate(v[:n_loop], fs)
    agree = {name: float(np.mean(np.where(pb[name].found,
                                          np.rint(pb[name].index) == loop_idx[:, m], True)))
             for m, name in enumerate(('oa', 'us'))}
    found = {name: float(np.mean(ref[name].found)) for name in ('oa', 'us')}

    pps = {
        'ours_stage_batch256': n / t_ours,
        'ours_stage_one_batch': n / t_ours_one,
        'ours_estimator_only_batch256': n / t_est,
        'ours_full_envelope_stage_batch256': n / t_full,
        'paper_batched_stage_batch256': n / t_paper,
        'paper_loop_eq1': n_loop / t_loop,
        'scipy_correlate_per_series': n_scipy / t_scipy,
        'fft_bound_batch256': n / t_bound,
        'fft_bound_default_norm_batch256': n / t_bound_default,
        'proposed_prototype_estimator_batch256': n / t_prop,
        'fft_bound_one_batch': n / t_bound_one,
    }
    res['pulses_per_s'] = pps
    res['subset'] = {'paper_loop_eq1': n_loop, 'scipy_correlate_per_series': n_scipy}
    res['paper_loop_matches_batched_paper'] = agree
    res['found_fraction'] = found
    from dmdsm_driver.scene import load_scene, scene_path
    from dmdsm_driver.simulator import Simulator

    slot = Simulator(load_scene(scene_path('aluminum_slot'))).run().voltage
    slot = np.ascontiguousarray(slot)
    res['band_vs_full_envelope_agreement'] = {
        'bench_pulses': full_agreement(est, full.estimator, v[:1024]),
        'aluminum_slot': full_agreement(est, full.estimator, slot)}
    res['proposed_prototype_agreement'] = {
        'bench_pulses': proposed_agreement(est, proposed, v[:1024]),
        'aluminum_slot': proposed_agreement(est, proposed, slot)}
    res['tof_pulses_per_s'] = pps['ours_stage_batch256']
    res['tof_vs_fft_bound'] = pps['ours_stage_batch256'] / pps['fft_bound_batch256']
    res['tof_vs_fft_bound_default_norm'] = (pps['ours_stage_batch256']
                                            / pps['fft_bound_default_norm_batch256'])
    res['targets'] = {'tof_pulses_per_s': f'>= {TARGET_PPS}',
                      'tof_vs_fft_bound': f'>= {TARGET_BOUND}'}
    b0 = batches[0][2]
    res['breakdown_us_per_pulse_batch256'] = breakdown(ours, b0, repeat)
    res['profile_ours_one_batch256'] = profile_top(lambda: ours.process(b0))
    for k, x in res['breakdown_us_per_pulse_batch256'].items():
        say(f'  {k:34s} {x:10.1f} us/pulse')
    for k, x in pps.items():
        say(f'  {k:34s} {x:10.0f} pulses/s')
    say(f"  ours / fft bound = {res['tof_vs_fft_bound']:.2f} (target >= {TARGET_BOUND}); "
        f"/ default-norm fft bound = {res['tof_vs_fft_bound_default_norm']:.2f}")
    write_fragment(args.json, res)
    return 0


if __name__ == '__main__':
    sys.exit(main())
