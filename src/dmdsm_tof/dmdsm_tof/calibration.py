"""Calibration of the ToF estimator: templates and the staircase g(eta) (no rclpy).

* :func:`extract_template` aligns clean (or many noisy) recorded pulses whose true ToF is known
  (e.g. simulator truth) to a common integer sample with a sub-sample FFT shift, averages
  them, and labels the arrival index.
* :func:`calibrate_staircase` runs a Monte Carlo over noise levels: it adds white Gaussian
  noise to clean pulses, estimates, bins the errors by the measured eq. (3) SNR and returns
  a robust spread per bin (made non-increasing in SNR), i.e. g(eta) for sigma_tof.
* :func:`synthetic_pulses` is a small stand-alone pulse generator (Gaussian-modulated sinusoid)
  used by the unit tests and as a fallback calibration source.

Recalibrate the shipped files from the simulator (every shipped scene by default)::

    PYTHONPATH=src/dmdsm_tof:src/dmdsm_driver python -m dmdsm_tof.calibration \\
        --out-dir src/dmdsm_tof/config [--scene src/dmdsm_driver/scenes/aluminum_slot.yaml ...]

or without the simulator (synthetic pulses)::

    python -m dmdsm_tof.calibration --synthetic --out-dir src/dmdsm_tof/config
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .estimator import (
    CONFIG_DIR,
    STAIRCASE_FILE,
    TEMPLATES_FILE,
    EstimatorConfig,
    Staircase,
    Template,
    ToFEstimator,
    save_staircase,
    save_templates,
)

__all__ = [
    'calibrate_staircase',
    'extract_template',
    'fractional_shift',
    'synthetic_pulses',
    'synthetic_waveform',
]

F0 = 2.25e6          # transducer centre frequency of the synthetic model [Hz]
SIGMA_T = 0.3e-6     # Gaussian envelope std of the synthetic model [s]
ONSET = 3.0          # envelope centre sits ONSET * SIGMA_T after the arrival


def synthetic_waveform(t: np.ndarray, f0: float = F0, sigma_t: float = SIGMA_T) -> np.ndarray:
    """Gaussian-modulated sinusoid, arrival (onset) at t = 0 [s]; peak amplitude ~1."""
    u = t - ONSET * sigma_t
    return np.exp(-0.5 * (u / sigma_t) ** 2) * np.sin(2.0 * np.pi * f0 * u + 0.5 * np.pi)


def synthetic_pulses(tof_oa: np.ndarray, tof_us_rt: np.ndarray, amp_oa: np.ndarray | float,
                     amp_us: np.ndarray | float, noise_rms: np.ndarray | float,
                     fs: float = 40e6, n_samples: int = 4096, seed: int | None = 0,
                     f0: float = F0, sigma_t: float = SIGMA_T) -> np.ndarray:
    """N synthetic pulses (N, M) float32 [V] with an OA echo at ``tof_oa`` and a US echo at the
    round-trip time ``tof_us_rt`` [s] (NaN or amplitude 0: echo absent), plus white noise."""
    tof_oa = np.atleast_1d(np.asarray(tof_oa, dtype=np.float64))
    n = tof_oa.size
    tof_us_rt = np.broadcast_to(np.asarray(tof_us_rt, dtype=np.float64), (n,))
    a_o = np.broadcast_to(np.asarray(amp_oa, dtype=np.float64), (n,))
    a_u = np.broadcast_to(np.asarray(amp_us, dtype=np.float64), (n,))
    t = np.arange(n_samples) / fs
    out = np.zeros((n, n_samples))
    for tof, amp in ((tof_oa, a_o), (tof_us_rt, a_u)):
        ok = np.isfinite(tof) & (amp != 0)
        out[ok] += amp[ok, None] * synthetic_waveform(t[None, :] - tof[ok, None], f0, sigma_t)
    rng = np.random.default_rng(seed)
    sig = np.broadcast_to(np.asarray(noise_rms, dtype=np.float64), (n,))
    out += sig[:, None] * rng.standard_normal((n, n_samples))
    return out.astype(np.float32)


def fractional_shift(x: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Delay each row of ``x`` (N, L) by ``shift`` (N,) samples (band-limited FFT shift)."""
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[-1]
    nfft = 2 * n
    f = np.fft.rfftfreq(nfft)
    spec = np.fft.rfft(x, n=nfft, axis=-1) * np.exp(-2j * np.pi * f[None, :] * shift[:, None])
    return np.fft.irfft(spec, n=nfft, axis=-1)[:, :n]


def extract_template(voltage: np.ndarray, true_index: np.ndarray, pre: int, post: int,
                     sample_rate: float, pad: int = 32) -> Template:
    """Template from pulses with known arrival: align to an integer sample, average, label.

    ``voltage`` (N, M) [V]; ``true_index`` (N,) fractional arrival sample index of the echo in
    each record (``tof * f_s``, round-trip samples for US); ``pre``/``post`` samples kept before
    /after the arrival. Each segment is shifted by ``-(true_index - floor(true_index))`` so
    the arrival falls on sample ``pre``; the average is scaled to unit peak magnitude.
    """
    v = np.asarray(voltage, dtype=np.float64)
    idx = np.asarray(true_index, dtype=np.float64)
    ok = np.isfinite(idx)
    if not np.any(ok):
        raise ValueError('no pulse with a known arrival index')
    v, idx = v[ok], idx[ok]
    base = np.floor(idx).astype(np.int64)
    frac = idx - base
    start = base - pre - pad
    span = pre + post + 2 * pad
    if np.any(start < 0) or np.any(start + span > v.shape[1]):
        raise ValueError('template segment runs outside the record')
    cols = start[:, None] + np.arange(span)[None, :]
    seg = v[np.arange(v.shape[0])[:, None], cols]
    seg = fractional_shift(seg, -frac)[:, pad:pad + pre + post]
    avg = seg.mean(axis=0)
    avg /= np.max(np.abs(avg))
    return Template(samples=avg, label=pre, sample_rate=float(sample_rate))


def calibrate_staircase(clean: np.ndarray, true_oa: np.ndarray, true_us: np.ndarray,
                        make_estimator: Callable[[], ToFEstimator],
                        noise_levels: np.ndarray, edges: np.ndarray, reps: int = 4,
                        seed: int = 0, floor: float = 1e-10,
                        min_count: int = 20) -> dict[str, Staircase]:
    """Monte Carlo g(eta): sigma_tof per SNR bin for both modalities.

    ``clean`` (N, M) noise-free pulses [V]; ``true_oa`` (N,) one-way OA ToF [s], ``true_us``
    (N,) one-way-equivalent US ToF [s] (NaN = absent). For each noise RMS in
    ``noise_levels`` [V] and ``reps`` repetitions, white noise is added, the estimator run and
    the errors of found echoes binned by measured SNR; per bin sigma is computed by
    :func:`staircase_from_errors` (robust spread about the truth, non-increasing in SNR).
    """
    rng = np.random.default_rng(seed)
    est = make_estimator()
    fs = est.config.sample_rate
    errs: dict[str, list[np.ndarray]] = {'oa': [], 'us': []}
    snrs: dict[str, list[np.ndarray]] = {'oa': [], 'us': []}
    truth = {'oa': np.asarray(true_oa, float), 'us': np.asarray(true_us, float)}
    for sigma in noise_levels:
        for _ in range(reps):
            v = clean + sigma * rng.standard_normal(clean.shape).astype(np.float32)
            r = est.estimate(v.astype(np.float32), fs)
            for m in ('oa', 'us'):
                mr = r[m]
                ok = mr.found & np.isfinite(truth[m])
                errs[m].append(mr.tof[ok] - truth[m][ok])
                snrs[m].append(mr.snr[ok])
    out = {}
    for m in ('oa', 'us'):
        e = np.concatenate(errs[m]) if errs[m] else np.zeros(0)
        s = np.concatenate(snrs[m]) if snrs[m] else np.zeros(0)
        out[m] = staircase_from_errors(e, s, edges, floor, min_count)
    return out


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------

DEFAULT_EDGES = np.array([0.0, 12, 16, 20, 25, 32, 40, 50, 65, 80, 100, 130, 170, 220, 300,
                          400, 550, 750, 1000, 1e9])


def _synthetic_clean(n: int, seed: int, fs: float, m: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.0075, 0.0125, n)
    t_o = d / 343.0
    t_u = d / 343.0  # one-way equivalent
    clean = synthetic_pulses(t_o, 2 * t_u, 1.0, 1.0, 0.0, fs=fs, n_samples=m, seed=seed)
    return clean, t_o, t_u


def quiet_sensor_fields(sensor) -> dict[str, float]:
    """Every random per-pulse effect of a simulator ``SensorModel`` set to zero: each field
    named ``*_jitter`` or ``*_wobble*`` (generic, so jitters added later are covered too)."""
    import dataclasses

    return {f.name: 0.0 for f in dataclasses.fields(sensor)
            if f.name.endswith('_jitter') or '_wobble' in f.name}


def noise_free_scene(scene):  # pragma: no cover - needs the simulator package
    """Copy of a simulator ``Scene`` with noise, every jitter, pose noise and footprint off."""
    import dataclasses

    sensor = dataclasses.replace(scene.sensor, noise_std=0.0, beam_rays=1,
                                 **quiet_sensor_fields(scene.sensor))
    rig = dataclasses.replace(scene.rig, sigma_xyz=np.zeros(3), sigma_theta=0.0, sigma_beam=0.0)
    return dataclasses.replace(scene, sensor=sensor, rig=rig)


def simulator_fingerprint() -> str:
    """sha256 (first 16 hex digits) of the simulator's signal and simulator modules, stored in
    the calibration files' metadata to tell which simulator version they were made from."""
    import hashlib

    from dmdsm_driver import simulator as sim_mod

    h = hashlib.sha256()
    d = Path(sim_mod.__file__).resolve().parent
    for name in ('signals.py', 'simulator.py', 'materials.py'):
        p = d / name
        if p.exists():
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


def default_scene_paths() -> list[Path]:
    """Every shipped simulator scene (``src/dmdsm_driver/scenes/*.yaml``)."""
    from dmdsm_driver import scene as scene_mod

    d = Path(scene_mod.__file__).resolve().parent.parent / 'scenes'
    return sorted(d.glob('*.yaml'))


def simulator_templates(scene_paths: list[str | Path], pre: int, post: int,
                        fs: float = 40e6) -> tuple[dict[str, Template], str]:
    """OA and US templates from noise-free simulated pulses of the given scenes.

    Every scan point with a true echo contributes; pulses are aligned on the simulator's true
    ToF (``tof_oa`` one way, ``tof_us`` round trip) and averaged (:func:`extract_template`).
    """
    from dmdsm_driver.scene import load_scene
    from dmdsm_driver.simulator import Simulator

    v, jo, ju = [], [], []
    for sp in scene_paths:
        b = Simulator(noise_free_scene(load_scene(sp)), seed=0).run()
        v.append(b.voltage)
        jo.append(b.tof_oa * b.sample_rate)
        ju.append(b.tof_us * b.sample_rate)
    v, jo, ju = np.concatenate(v), np.concatenate(jo), np.concatenate(ju)
    names = ', '.join(Path(x).stem for x in scene_paths)
    tpl = {'oa': extract_template(v, jo, pre, post, fs),
           'us': extract_template(v, ju, pre, post, fs)}
    return tpl, f'noise-free simulator pulses of {names} ({np.isfinite(jo).sum()} OA, ' \
                f'{np.isfinite(ju).sum()} US)'


def simulator_staircase(scene_paths: list[str | Path], templates: dict[str, Template],
                        noise_levels: np.ndarray, edges: np.ndarray, seeds: int = 6,
                        methods: tuple[str, ...] = ('ours', 'paper', 'threshold'),
                        floor: float = 1e-10, min_count: int = 20
                        ) -> dict[str, dict[str, Staircase]]:
    """Monte Carlo g(eta) on the full simulator model (noise, jitters, footprint) with the
    sensor's ``noise_std`` swept over ``noise_levels`` [V] and ``seeds`` seeds per level.

    Errors are ToF estimate minus the simulator's true ToF (one-way equivalent) for found
    echoes; per SNR bin sigma from :func:`staircase_from_errors`.
    """
    from dmdsm_driver.scene import load_scene, replace_sensor
    from dmdsm_driver.simulator import Simulator

    scenes = [load_scene(sp) for sp in scene_paths]
    est = {m: ToFEstimator(EstimatorConfig(method=m, templates=templates, staircase={},
                                           snr_min=0.0, ncc_min=-1.0)) for m in methods}
    errs = {m: {'oa': [], 'us': []} for m in methods}
    snrs = {m: {'oa': [], 'us': []} for m in methods}
    for sc in scenes:
        for k, sigma in enumerate(noise_levels):
            scn = replace_sensor(sc, noise_std=float(sigma))
            for s in range(seeds):
                b = Simulator(scn, seed=1000 * k + s).run()
                truth = {'oa': b.tof_oa, 'us': 0.5 * b.tof_us}
                for m, e in est.items():
                    r = e.estimate(b.voltage, b.sample_rate)
                    for mod in ('oa', 'us'):
                        ok = r[mod].found & np.isfinite(truth[mod])
                        errs[m][mod].append(r[mod].tof[ok] - truth[mod][ok])
                        snrs[m][mod].append(r[mod].snr[ok])
    return {m: {mod: staircase_from_errors(np.concatenate(errs[m][mod]),
                                           np.concatenate(snrs[m][mod]), edges, floor,
                                           min_count)
                for mod in ('oa', 'us')} for m in methods}


def staircase_from_errors(err: np.ndarray, snr: np.ndarray, edges: np.ndarray,
                          floor: float = 1e-10, min_count: int = 20) -> Staircase:
    """Robust ToF sigma [s] per SNR bin from errors ``err`` [s] at measured ``snr``.

    Per bin: ``s0 = 1.4826 median(|err|)`` (a robust spread about the truth), then sigma = RMS
    of the errors with ``|err| <= 5 s0``. The RMS keeps the variance right for heavy-ish
    tails (the simulator's Laplace OA jitter: a MAD alone would be 27 % low); the 5 s0 cut drops
    the few gross errors of mixed-footprint pulses (beam straddling an edge), which are not ToF
    noise and would otherwise dominate. Bins with fewer than ``min_count`` samples take the
    nearest calibrated bin; the result is made non-increasing in SNR and floored at ``floor``.
    """
    edges = np.asarray(edges, dtype=np.float64)
    err = np.asarray(err, dtype=np.float64)
    b = np.clip(np.searchsorted(edges, snr, side='right') - 1, 0, edges.size - 2)
    nb = edges.size - 1
    cnt = np.bincount(b, minlength=nb)
    good = cnt >= min_count
    if not np.any(good):
        raise ValueError(f'no SNR bin has {min_count} samples')
    sig = np.full(nb, np.nan)
    order = np.argsort(b, kind='stable')
    split = np.split(np.abs(err[order]), np.cumsum(cnt)[:-1])
    for i in np.flatnonzero(good):
        e = split[i]
        s0 = 1.4826 * np.median(e)
        sig[i] = np.sqrt(np.mean(np.square(e[e <= 5.0 * s0]))) if s0 > 0 else 0.0
    gi = np.flatnonzero(good)
    near = gi[np.argmin(np.abs(np.arange(nb)[:, None] - gi[None, :]), axis=1)]
    sig = np.where(good, sig, sig[near])
    sig = np.maximum.accumulate(sig[::-1])[::-1]
    return Staircase(edges, np.maximum(sig, floor))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='python -m dmdsm_tof.calibration', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--scene', action='append', default=[],
                    help='scene YAML (repeatable; default: every shipped scene)')
    ap.add_argument('--synthetic', action='store_true', help='use synthetic pulses instead')
    ap.add_argument('--out-dir', default=str(CONFIG_DIR))
    ap.add_argument('--seed', type=int, default=7)
    ap.add_argument('--seeds', type=int, default=6, help='simulator seeds per noise level')
    ap.add_argument('--reps', type=int, default=3, help='synthetic repetitions per level')
    ap.add_argument('--pre', type=int, default=48, help='template samples before the ToF')
    ap.add_argument('--post', type=int, default=48, help='template samples after the ToF')
    ap.add_argument('--templates-only', action='store_true')
    a = ap.parse_args(argv)
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fs, m = 40e6, 4096
    if a.synthetic:
        clean, t_o, t_u = _synthetic_clean(400, a.seed, fs, m)
        source = 'synthetic Gaussian-modulated 2.25 MHz pulses'
        tpl = {'oa': extract_template(clean, t_o * fs, pre=16, post=112, sample_rate=fs),
               'us': extract_template(clean, 2 * t_u * fs, pre=16, post=112, sample_rate=fs)}
    else:
        scenes = a.scene or [str(p) for p in default_scene_paths()]
        tpl, source = simulator_templates(scenes, a.pre, a.post, fs)
        source += f'; simulator sha256 {simulator_fingerprint()}'
    save_templates(out / TEMPLATES_FILE, tpl, source=source)
    print(f'wrote {out / TEMPLATES_FILE} ({source})')
    if a.templates_only:
        return 0
    if a.synthetic:
        noise = np.geomspace(0.5, 1.0 / 600.0, 14)
        stairs = {}
        for method in ('ours', 'paper', 'threshold'):
            def make(method=method):
                return ToFEstimator(EstimatorConfig(method=method, templates=tpl,
                                                    staircase={}, snr_min=0.0, ncc_min=-1.0))
            stairs[method] = calibrate_staircase(clean, t_o, t_u, make, noise, DEFAULT_EDGES,
                                                 reps=a.reps, seed=a.seed)
    else:
        noise = np.geomspace(2e-4, 2e-2, 12)
        stairs = simulator_staircase(scenes, tpl, noise, DEFAULT_EDGES, seeds=a.seeds)
    save_staircase(out / STAIRCASE_FILE, stairs, source=source,
                   command='python -m dmdsm_tof.calibration ' + ' '.join(
                       sys.argv[1:] if argv is None else argv))
    print(f'wrote {out / STAIRCASE_FILE}')
    for method, d in stairs.items():
        for k, st in d.items():
            print(method, k, ' '.join(f'{x * 1e9:.3g}' for x in st.sigma), 'ns')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
