"""Time-of-flight estimation for the OA and US echoes of a DMDSM pulse (paper §IV-A, eq. 1 and 3).

Everything here is plain numpy (no rclpy) and batched over N pulses: the voltage block is
``(N, M)`` float32 [V], sample 0 is the laser trigger, ``sample_rate`` is f_s [Hz].

Per modality the estimator

1. cuts a fixed window out of every pulse (OA: arrivals in [d_min/c, d_max/c]; US: arrivals
   in [2 d_min/c, 2 d_max/c], i.e. the window is in round-trip time),
2. evaluates eq. (1), ``s_hat^T s_jc`` for every window position ``jc`` at once with one batched
   real FFT correlation (``rfft(block) * conj(rfft(template))``), in float32,
3. picks the peak (``'ours'``: by default the maximum of the correlation envelope, |analytic
   correlation|, which is immune to carrier-phase wobble and cannot cycle-skip; optionally the
   carrier peak nearest the envelope maximum; ``'paper'``: plain integer argmax of eq. 1).
   The default envelope peak does not evaluate the envelope at every position: the
   correlation spectrum is band-limited by the template, so :class:`BandEnvelope` finds the
   maximum on a coarse grid (every 4th position, from the lowest quarter of the spectrum,
   for the shipped templates) and evaluates the same
   band-limited envelope exactly at every sample around it (and around any other lobe that
   might be higher); ``EstimatorConfig(envelope='full')`` is the full-rate reference,
4. refines it to a fractional sample (``'ours'`` only: least-squares parabola on the log
   envelope, or a cosine / parabolic three-point fit on the carrier peak),
5. converts to time: ``t_o = j_o / f_s`` and ``t_u = j_u / (2 f_s)`` (the US result is the one-way
   equivalent, as the rest of the pipeline expects),
6. computes the SNR of eq. (3) and looks ``sigma_tof`` up in the calibrated staircase g(eta),
7. declares the modality missing (``found=False``) when the SNR or the normalised correlation at
   the peak is below a threshold.

The template index convention: a template is a short series ``s_hat[0:L]`` with a labelled
ToF index ``label`` (a sample of the template). If the correlation peaks with the template's
first sample at absolute sample ``k``, the arrival (the ToF sample) is ``k + label``.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from dmdsm_common.pointcloud import COV_ENTRY_MAX as _COV_ENTRY_MAX
from dmdsm_common.pointcloud import COV_PSD_TOL, COV_SYM_TOL, UNIT_TOL

__all__ = [
    'BandEnvelope',
    'COV_ENTRY_MAX',
    'EnvelopePeak',
    'EstimatorConfig',
    'ModalityResult',
    'Staircase',
    'Template',
    'ToFEstimator',
    'ToFResult',
    'Windows',
    'compute_windows',
    'correlate_batch',
    'default_staircase',
    'default_templates',
    'load_staircase',
    'load_templates',
    'save_staircase',
    'save_templates',
    'snr_eq3',
    'validate_raw',
    'validate_raw_batch',
]

CONFIG_DIR = Path(__file__).resolve().parent.parent / 'config'
TEMPLATES_FILE = 'templates.npz'
STAIRCASE_FILE = 'g_eta.json'
MODALITIES = ('oa', 'us')
METHODS = ('ours', 'paper', 'threshold')
REFINES = ('envelope', 'cosine', 'parabolic', 'none')
ENVELOPES = ('band', 'full')


def _config_path(name: str) -> Path:
    """Locate a shipped calibration file: installed share dir first, then the source tree."""
    try:  # pragma: no cover - only inside a built ROS workspace
        from ament_index_python.packages import get_package_share_directory

        p = Path(get_package_share_directory('dmdsm_tof')) / 'config' / name
        if p.exists():
            return p
    except Exception:  # noqa: BLE001 - any failure means "not installed", use source tree
        pass
    return CONFIG_DIR / name


# --------------------------------------------------------------------------------------------
# Templates and staircase (calibration data)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Template:
    """A known echo template: ``samples`` [V, arbitrary scale] at ``sample_rate`` [Hz].

    ``label`` is the integer sample index within the template that corresponds to the
    arrival (the ToF).
    """

    samples: np.ndarray
    label: int
    sample_rate: float

    def __post_init__(self) -> None:
        s = np.asarray(self.samples, dtype=np.float64)
        if s.ndim != 1 or s.size < 4:
            raise ValueError(f'template must be a 1-D series of >= 4 samples, got shape {s.shape}')
        if not np.all(np.isfinite(s)) or not np.any(s):
            raise ValueError('template must be finite and not all zero')
        if not 0 <= int(self.label) < s.size:
            raise ValueError(f'template label {self.label} outside [0, {s.size})')
        object.__setattr__(self, 'samples', s)
        object.__setattr__(self, 'label', int(self.label))

    @property
    def length(self) -> int:
        return int(self.samples.size)


def save_templates(path: str | Path, templates: dict[str, Template], **meta: str) -> None:
    """Write ``{'oa': Template, 'us': Template}`` to an .npz (no pickles)."""
    arrays: dict[str, np.ndarray] = {}
    for name, t in templates.items():
        arrays[f'{name}_samples'] = t.samples.astype(np.float64)
        arrays[f'{name}_label'] = np.array(t.label, dtype=np.int64)
        arrays[f'{name}_sample_rate'] = np.array(t.sample_rate, dtype=np.float64)
    arrays['meta'] = np.array(json.dumps(meta))
    np.savez(path, **arrays)


def load_templates(path: str | Path | None = None) -> dict[str, Template]:
    """Load templates written by :func:`save_templates` (``allow_pickle=False``)."""
    path = _config_path(TEMPLATES_FILE) if path is None else Path(path)
    with np.load(path, allow_pickle=False) as z:
        out = {}
        for name in MODALITIES:
            out[name] = Template(
                samples=z[f'{name}_samples'],
                label=int(z[f'{name}_label']),
                sample_rate=float(z[f'{name}_sample_rate']),
            )
    return out


@dataclass(frozen=True)
class Staircase:
    """Staircase g(eta): ``sigma_tof = sigma[i]`` for ``edges[i] <= snr < edges[i+1]``.

    ``edges`` (K+1,) are SNR bin edges (eq. 3 SNR, dimensionless); ``sigma`` (K,) is the
    one-way-equivalent ToF standard deviation [s]. SNR below ``edges[0]`` uses ``sigma[0]``,
    above ``edges[-1]`` uses ``sigma[-1]``.
    """

    edges: np.ndarray
    sigma: np.ndarray

    def __post_init__(self) -> None:
        e = np.asarray(self.edges, dtype=np.float64)
        s = np.asarray(self.sigma, dtype=np.float64)
        if e.ndim != 1 or s.ndim != 1 or e.size != s.size + 1 or s.size < 1:
            raise ValueError('staircase needs edges (K+1,) and sigma (K,)')
        if np.any(np.diff(e) <= 0) or np.any(~np.isfinite(s)) or np.any(s <= 0):
            raise ValueError('staircase edges must increase and sigma must be finite and > 0')
        object.__setattr__(self, 'edges', e)
        object.__setattr__(self, 'sigma', s)

    def __call__(self, snr: np.ndarray) -> np.ndarray:
        snr = np.asarray(snr, dtype=np.float64)
        i = np.searchsorted(self.edges, snr, side='right') - 1
        return self.sigma[np.minimum(np.maximum(i, 0), self.sigma.size - 1)]


def save_staircase(path: str | Path, stairs: dict[str, dict[str, Staircase]], **meta) -> None:
    """Write ``{method: {modality: Staircase}}`` as JSON."""
    doc = {'meta': meta, 'staircases': {
        m: {k: {'edges': s.edges.tolist(), 'sigma_s': s.sigma.tolist()} for k, s in d.items()}
        for m, d in stairs.items()}}
    Path(path).write_text(json.dumps(doc, indent=1) + '\n')


def load_staircase(path: str | Path | None = None) -> dict[str, dict[str, Staircase]]:
    """Load the g(eta) file: ``{method: {'oa': Staircase, 'us': Staircase}}``."""
    path = _config_path(STAIRCASE_FILE) if path is None else Path(path)
    doc = json.loads(Path(path).read_text())
    return {m: {k: Staircase(np.array(v['edges']), np.array(v['sigma_s'])) for k, v in d.items()}
            for m, d in doc['staircases'].items()}


def default_templates() -> dict[str, Template]:
    return load_templates(None)


def default_staircase() -> dict[str, dict[str, Staircase]]:
    return load_staircase(None)


# --------------------------------------------------------------------------------------------
# Configuration, windows, results
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EstimatorConfig:
    """Estimator parameters. Distances [m], times [s], rates [Hz].

    ``method``: ``'ours'`` (envelope peak + sub-sample refinement), ``'paper'``
    (integer-index eq. 1, no refinement) or ``'threshold'`` (first sample whose magnitude
    exceeds ``threshold_k`` background RMS; a baseline for the accuracy bench).
    ``refine``: ``'envelope'`` (default; ToF = sub-sample maximum of the correlation
    envelope, a least-squares parabola on log|z| over +-6 samples, exact for a Gaussian
    envelope; immune to carrier-phase wobble), ``'cosine'`` (carrier peak, three-point
    cosine fit, exact for a sampled sinusoid), ``'parabolic'`` (carrier peak, parabola) or
    ``'none'`` (integer carrier peak).
    ``envelope`` (``refine='envelope'`` only): ``'band'`` (default; the maximum is searched
    on a coarse grid of the template-band-limited envelope and |z| is evaluated exactly at
    every sample around it, see :class:`BandEnvelope`) or ``'full'`` (|z| at every window
    position from the full spectrum: the previous estimator, kept as the reference; the
    ToF stage runs about 2x slower with it. On 8 600 simulated pulses (noise 0.2-20 mV) both
    give the same detections and ToFs within 6e-3 samples, < 2e-4 sigma_tof).
    ``peak`` (carrier refinements only): ``'envelope'`` (the carrier peak nearest the
    envelope maximum) or ``'carrier'`` (global argmax).
    ``background``: [start, end) of the noise-only window used by eq. (3) [s].
    ``margin``: extra search range on both sides of the working range [s].
    ``snr_min`` / ``ncc_min``: detection thresholds. On 10000 white-noise-only records the eq.
    (3) SNR of the windows never reached 9.5 (median 6.4-6.7: the peak-to-peak of ~900 Gaussian
    samples) and the normalised correlation never 0.57, so SNR >= 10 and NCC >= 0.5 together
    gave no false detection, while a genuine echo at SNR 10 has an NCC of ~0.9.
    ``templates`` / ``staircase``: None loads the shipped calibration files.
    """

    d_min: float = 0.007
    d_max: float = 0.013
    sound_speed: float = 343.0
    sample_rate: float = 40e6
    n_samples: int = 4096
    margin: float = 0.5e-6
    method: str = 'ours'
    refine: str = 'envelope'
    peak: str = 'envelope'
    envelope: str = 'band'
    snr_min: float = 10.0
    ncc_min: float = 0.5
    background: tuple[float, float] = (5.0e-6, 18.0e-6)
    threshold_k: float = 6.0
    templates: dict[str, Template] | None = field(default=None, compare=False)
    staircase: dict[str, dict[str, Staircase]] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f'method must be one of {METHODS}, got {self.method!r}')
        if self.refine not in REFINES:
            raise ValueError(f'refine must be one of {REFINES}, got {self.refine!r}')
        if self.peak not in ('envelope', 'carrier'):
            raise ValueError(f'peak must be envelope|carrier, got {self.peak!r}')
        if self.envelope not in ENVELOPES:
            raise ValueError(f'envelope must be one of {ENVELOPES}, got {self.envelope!r}')
        if not 0 < self.d_min < self.d_max:
            raise ValueError(f'need 0 < d_min < d_max, got {self.d_min}, {self.d_max}')
        for name in ('sound_speed', 'sample_rate'):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f'{name} must be positive and finite, got {v}')
        if self.n_samples <= 0:
            raise ValueError(f'n_samples must be positive, got {self.n_samples}')


@dataclass(frozen=True)
class Windows:
    """Sample index windows [start, stop) for one modality.

    ``arrival_lo``/``arrival_hi``: the arrival (ToF) sample search range; ``start``/``stop``:
    the sub-series cut from each pulse (covers the template at every searched position).
    For US the indices are in round-trip samples.
    """

    arrival_lo: int
    arrival_hi: int
    start: int
    stop: int


def compute_windows(d_min: float, d_max: float, c: float, fs: float, template_len: int,
                    label: int, round_trip: bool, margin: float = 0.0) -> Windows:
    """Fixed window for one modality from the working range (paper §IV-A).

    Arrival times span ``[k d_min / c, k d_max / c]`` with ``k = 2`` for US (round trip) and
    ``k = 1`` for OA, widened by ``margin`` [s]. The cut window starts ``label`` samples
    before the earliest arrival and ends ``template_len - label`` samples after the latest,
    so every searched template position lies fully inside it.
    """
    k = 2.0 if round_trip else 1.0
    lo = int(np.floor((k * d_min / c - margin) * fs))
    hi = int(np.ceil((k * d_max / c + margin) * fs))
    lo = max(lo, label)
    return Windows(arrival_lo=lo, arrival_hi=hi, start=lo - label, stop=hi - label + template_len)


@dataclass
class ModalityResult:
    """Per-modality arrays, each (N,).

    ``tof`` [s] (one-way equivalent; NaN where not found), ``index`` (fractional sample index
    of the arrival in the record, round-trip samples for US; NaN where not found), ``snr``
    (eq. 3 with RMS background), ``sigma_tof`` [s] from g(eta) (NaN where not found),
    ``found`` (bool), ``peak_corr`` (normalised correlation at the peak, in [-1, 1]; for
    ``method='ours'`` the modulus of the normalised analytic correlation, in [0, 1], which does
    not drop when the carrier phase of an echo wobbles).
    """

    tof: np.ndarray
    index: np.ndarray
    snr: np.ndarray
    sigma_tof: np.ndarray
    found: np.ndarray
    peak_corr: np.ndarray


@dataclass
class ToFResult:
    oa: ModalityResult
    us: ModalityResult

    def __getitem__(self, name: str) -> ModalityResult:
        return getattr(self, name)


# --------------------------------------------------------------------------------------------
# Input validation
# --------------------------------------------------------------------------------------------


#: largest |entry| of a covariance :func:`validate_raw_batch` accepts (see
#: :data:`dmdsm_common.pointcloud.COV_ENTRY_MAX`)
COV_ENTRY_MAX = _COV_ENTRY_MAX


def _not_psd(sym: np.ndarray, tol: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(not PSD, eigenvalues not computable) per matrix of the finite symmetric (K, 3, 3)
    stack ``sym``: smallest eigenvalue below ``-tol`` (K,). One batched ``eigvalsh``; only if
    it fails (LAPACK did not converge on some matrix) each matrix again alone, and those that
    fail alone are marked ``not computable`` instead of failing the batch."""
    try:
        return np.linalg.eigvalsh(sym)[:, 0] < -tol, np.zeros(sym.shape[0], dtype=bool)
    except np.linalg.LinAlgError:
        pass
    not_psd = np.zeros(sym.shape[0], dtype=bool)
    failed = np.zeros(sym.shape[0], dtype=bool)
    for k in range(sym.shape[0]):
        try:
            not_psd[k] = np.linalg.eigvalsh(sym[k])[0] < -tol[k]
        except np.linalg.LinAlgError:
            failed[k] = True
    return not_psd, failed


def validate_raw_batch(voltage: np.ndarray, sample_rate: np.ndarray | float,
                       direction: np.ndarray, position_cov: np.ndarray,
                       direction_cov: np.ndarray, expected_length: int | None = None,
                       unit_tol: float = UNIT_TOL, sym_tol: float = COV_SYM_TOL,
                       position: np.ndarray | None = None,
                       psd_tol: float = COV_PSD_TOL) -> list[str | None]:
    """Vectorised check of N raw pulses; returns one reason string (or None if valid) each.

    ``voltage`` (N, M) or a list of N 1-D arrays (ragged lengths allowed), ``sample_rate``
    scalar or (N,) [Hz], ``direction`` (N, 3), ``position_cov`` and ``direction_cov`` (N, 9)
    row-major or (N, 3, 3). Checks, first failing reported: empty voltage, wrong length,
    NaN/Inf voltage, non-positive/non-finite sample rate, NaN/Inf ``position`` (N, 3) if
    given, zero or non-unit direction
    (``| |v| - 1 | > unit_tol``), non-finite / overflowing (an entry beyond
    :data:`COV_ENTRY_MAX`) / non-symmetric / non-PSD covariance (tolerances relative to the
    largest absolute entry). A bad row never affects the result of another row.
    """
    if isinstance(voltage, np.ndarray) and voltage.ndim == 2:
        lengths = np.full(voltage.shape[0], voltage.shape[1])
        finite_v = np.all(np.isfinite(voltage), axis=1) if voltage.shape[1] else np.ones(
            voltage.shape[0], bool)
    else:
        rows = [np.asarray(v, dtype=np.float64).ravel() for v in voltage]
        lengths = np.array([r.size for r in rows], dtype=np.int64)
        finite_v = np.array([bool(np.all(np.isfinite(r))) for r in rows], dtype=bool)
    n = lengths.size
    fs = np.broadcast_to(np.asarray(sample_rate, dtype=np.float64), (n,))
    d = np.asarray(direction, dtype=np.float64).reshape(n, 3)
    norms = np.sqrt(np.sum(d * d, axis=1))  # np.linalg.norm's sum, without its overhead
    # (failing rows, reason or reason(i)) in the order reasons are reported; all masks first
    # and the per-row reasons only if one fails: a valid batch costs no Python loop
    checks: list[tuple[np.ndarray, Any]] = [(lengths == 0, 'empty voltage')]
    if expected_length is not None:
        checks.append((lengths != expected_length,
                       lambda i: f'wrong voltage length {lengths[i]} (expected {expected_length})'))
    checks += [(~finite_v, 'voltage contains NaN/Inf'),
               (~np.isfinite(fs) | (fs <= 0), lambda i: f'non-positive sample rate {fs[i]!r}')]
    if position is not None:
        checks.append((~np.all(np.isfinite(np.asarray(position, dtype=np.float64).reshape(n, 3)),
                               axis=1), 'position contains NaN/Inf'))
    checks += [(~np.all(np.isfinite(d), axis=1), 'direction contains NaN/Inf'),
               (norms == 0, 'zero direction'),
               (np.abs(norms - 1.0) > unit_tol,
                lambda i: f'non-unit direction (|v| = {norms[i]:.6g})')]
    # both covariances of every row in one (2N, 3, 3) stack: position rows, then direction
    c = np.concatenate([np.asarray(position_cov, dtype=np.float64).reshape(n, 3, 3),
                        np.asarray(direction_cov, dtype=np.float64).reshape(n, 3, 3)])
    finite = np.all(np.isfinite(c), axis=(1, 2))
    c = np.where(finite[:, None, None], c, 0.0)
    scale = np.max(np.abs(c), axis=(1, 2))
    # a finite matrix with entries beyond COV_ENTRY_MAX would overflow c + c^T (and the
    # eigen solver: inf in, LinAlgError for the whole stack): rejected on its own, and left
    # out of the checks below like a non-finite one
    huge = scale > COV_ENTRY_MAX
    if np.any(huge):
        c = np.where(huge[:, None, None], 0.0, c)
    ct = np.swapaxes(c, 1, 2)
    asym = np.max(np.abs(c - ct), axis=(1, 2)) > sym_tol * scale
    not_psd, failed = _not_psd(0.5 * (c + ct), psd_tol * scale)
    for j, name in enumerate(('position_covariance', 'direction_covariance')):
        part = slice(j * n, (j + 1) * n)
        checks += [(~finite[part], f'{name} contains NaN/Inf'),
                   (huge[part], lambda i, s=scale[part], name=name:
                    f'{name} overflows (max |entry| {s[i]:.3g} > {COV_ENTRY_MAX:.3g})'),
                   (asym[part], f'{name} not symmetric'),
                   (failed[part], f'{name} eigenvalues not computable'),
                   (not_psd[part], f'{name} not positive semi-definite')]
    reasons: list[str | None] = [None] * n
    if not np.any(np.logical_or.reduce([bad for bad, _ in checks])):
        return reasons
    for bad, msg in checks:
        for i in np.flatnonzero(bad):
            if reasons[i] is None:
                reasons[i] = msg(i) if callable(msg) else msg
    return reasons


def validate_raw(voltage: np.ndarray, sample_rate: float, direction: np.ndarray,
                 position_cov: np.ndarray, direction_cov: np.ndarray,
                 expected_length: int | None = None) -> str | None:
    """Check one raw pulse (RawScan fields); return a reason string, or None if valid."""
    return validate_raw_batch([np.asarray(voltage)], sample_rate, np.reshape(direction, (1, 3)),
                              np.reshape(position_cov, (1, 9)),
                              np.reshape(direction_cov, (1, 9)), expected_length)[0]


# --------------------------------------------------------------------------------------------
# Core numerics
# --------------------------------------------------------------------------------------------


def _fast_len(n: int) -> int:
    """Smallest 2^a 3^b 5^c >= n (a fast FFT length)."""
    best = 1 << max(0, int(np.ceil(np.log2(max(n, 1)))))
    p5 = 1
    while p5 <= best:
        p35 = p5
        while p35 <= best:
            p = p35
            while p < n:
                p *= 2
            best = min(best, p)
            p35 *= 3
        p5 *= 5
    return best


def correlate_batch(block: np.ndarray, template: np.ndarray,
                    analytic: bool = False) -> np.ndarray:
    """Eq. (1) for every window position at once: ``C[i, k] = sum_n t[n] block[i, k + n]``.

    ``block`` (N, W), ``template`` (L,) with L <= W; returns (N, W - L + 1), float32 (or
    complex64 analytic correlation whose real part is C and modulus the envelope when
    ``analytic``). One batched real FFT at a fast length >= W; no wrap-around reaches the
    valid lags because ``k + n <= W - 1``.
    """
    block = np.asarray(block, dtype=np.float32)
    t = np.asarray(template, dtype=np.float32)
    w, m = block.shape[-1], t.size
    if m > w:
        raise ValueError(f'template ({m}) longer than window ({w})')
    nfft = _fast_len(w)
    spec = np.fft.rfft(block, n=nfft, axis=-1) * np.conj(np.fft.rfft(t, n=nfft))
    p = w - m + 1
    if not analytic:
        return np.fft.irfft(spec, n=nfft, axis=-1)[..., :p].astype(np.float32, copy=False)
    h = np.full(spec.shape[-1], 2.0, dtype=np.float32)
    h[0] = 1.0
    if nfft % 2 == 0:
        h[-1] = 1.0
    return np.fft.ifft(spec * h, n=nfft, axis=-1)[..., :p].astype(np.complex64, copy=False)


def snr_eq3(window: np.ndarray, background: np.ndarray) -> np.ndarray:
    """SNR of eq. (3): peak-to-peak voltage of the window over the background RMS.

    The printed eq. (3) divides by ``sqrt(mean(o_BG))``, which lacks the square on o_BG; we use
    the RMS ``sqrt(mean(o_BG^2))``. ``window`` (N, W), ``background`` (N, B); returns (N,).
    """
    return _snr(window, _rms(background))


def _rms(background: np.ndarray) -> np.ndarray:
    """RMS [V] of each row of ``background`` (N, B), float64."""
    return np.sqrt(np.mean(np.square(background, dtype=np.float64), axis=-1))


def _snr(window: np.ndarray, rms: np.ndarray) -> np.ndarray:
    """Eq. (3) from the window (N, W) and the background RMS (N,)."""
    ptp = np.max(window, axis=-1).astype(np.float64) - np.min(window, axis=-1)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(rms > 0, ptp / np.where(rms > 0, rms, 1.0),
                        np.where(ptp > 0, np.inf, 0.0))


ENV_HALF_WIDTH = 6  # samples each side of the envelope maximum used by the log-parabola fit
ENV_BAND_TOL = 1e-6  # template energy fraction a band-limited envelope may leave out
ENV_GRID_TOL = 1e-4  # template energy fraction allowed above half the kept band
ENV_MAX_DECIMATION = 4  # coarsest envelope grid [samples] of the band-limited search
# Assumed bound on how far a lobe of the envelope can rise above its highest sample on the
# coarse grid (measured: <= 1.11 at decimation 4 on simulated echoes and white noise).
ENV_LOBE_EXCESS = 1.25


@functools.lru_cache(maxsize=8)
def _parabola_pinv(h: int) -> np.ndarray:
    """(3, 2h+1) least-squares solution operator of ``y_j = a j^2 + b j + c``, j = -h..h."""
    j = np.arange(-h, h + 1, dtype=np.float64)
    pinv = np.linalg.pinv(np.stack([j * j, j, np.ones_like(j)], axis=1))
    pinv.setflags(write=False)
    return pinv


def _lsq_vertex(win: np.ndarray, h: int, log: bool = False) -> np.ndarray:
    """Sub-sample vertex in [-h, h] of a least-squares parabola through the rows of ``win``
    (N, 2h+1), sample offsets -h..h (through their logarithm if ``log``); 0 where the fit
    has no maximum."""
    pinv = _parabola_pinv(h)
    win = win.astype(np.float64)
    if log:
        win = np.log(np.maximum(win, 1e-300))
    # Per-row reduction, not ``pinv @ win.T``: a BLAS product blocks the batch dimension, so a
    # pulse's result would depend (in the last bits) on how many pulses share its batch, and
    # the live node (any batch) and dmdsm process (chunks of 256) would differ.
    a = np.sum(win * pinv[0], axis=1)
    b = np.sum(win * pinv[1], axis=1)
    with np.errstate(divide='ignore', invalid='ignore'):
        d = np.where(a < 0, -b / (2.0 * a), 0.0)
    return _clip_nan0(d, h)


_F64_MAX = float(np.finfo(np.float64).max)


def _clip_nan0(d: np.ndarray, bound: float) -> np.ndarray:
    """``np.clip(np.nan_to_num(d), -bound, bound)`` (NaN -> 0) in three ufunc calls: the
    wrappers cost ~4x the arithmetic on the node's small batches."""
    return np.minimum(np.maximum(np.where(np.isnan(d), 0.0, d), -bound), bound)


def _refine_lsq(y: np.ndarray, k: np.ndarray, h: int, log: bool = False) -> np.ndarray:
    """Sub-sample vertex of a least-squares parabola through ``y[k-h : k+h+1]`` (N, P)
    (through its logarithm if ``log``).

    On the log envelope this is the exact peak of a Gaussian envelope; using 2h+1 samples
    instead of 3 lowers the noise. Offsets are clipped to [-h, h]; rows whose peak is within
    h of the edge are returned unrefined.
    """
    n, p = y.shape
    kk = np.clip(k, h, p - 1 - h)
    win = y[np.arange(n)[:, None], kk[:, None] + np.arange(-h, h + 1)[None, :]]
    return np.where(kk == k, _lsq_vertex(win, h, log), 0.0)


def _window_energy(block: np.ndarray, k: np.ndarray, length: int) -> np.ndarray:
    """Energy [V^2] of ``block[i, k_i : k_i + length]`` (N,), float64, per-row sums."""
    seg = np.lib.stride_tricks.sliding_window_view(block, length, axis=1)[
        np.arange(block.shape[0]), k]
    return np.sum(np.square(seg, dtype=np.float64), axis=1)


def _cmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a * b`` (complex64, broadcast) into a fresh array.

    The explicit output matters: numpy reuses a large temporary operand (>= 256 KiB) as the
    output of ``a * b`` ("temporary elision") and then evaluates its fused complex product
    with the operands swapped, which rounds the last bit differently; a row's result would
    then depend on the size of its batch.
    """
    return np.multiply(a, b, out=np.empty(np.broadcast_shapes(a.shape, b.shape), np.complex64))


if hasattr(np, 'matvec'):  # numpy >= 2.2: one BLAS matrix-vector product per row
    def _rowwise_matvec(a: np.ndarray, x: np.ndarray) -> np.ndarray:
        return np.matvec(a, x)
else:  # pragma: no cover - older numpy: stacked (1, n) @ (n, m) products, also per row
    def _rowwise_matvec(a: np.ndarray, x: np.ndarray) -> np.ndarray:
        return np.matmul(x[:, None, :], a.T)[:, 0, :]


@dataclass
class EnvelopePeak:
    """Result of :meth:`BandEnvelope.peak`, per row (N,).

    ``index``: integer window position of the envelope maximum, in [0, P); ``window``
    (N, 2h+1) float64: the envelope |z| [V x template units] at ``index - h .. index + h``
    (positions outside [0, P) hold -1; every row's window is complete when ``index`` is at
    least h positions from both ends); ``peak``: |z| at ``index`` (float64); ``full_rate``:
    the row's maximum was taken from the envelope at every window position (step 5 of
    :class:`BandEnvelope`).
    """

    index: np.ndarray
    window: np.ndarray
    peak: np.ndarray
    full_rate: np.ndarray


class BandEnvelope:
    """Maximum of the correlation envelope of eq. (1) without the envelope at every position.

    The analytic correlation ``z[i, k]`` of ``block[i]`` with the template (real part: eq. 1,
    ``C[i, k] = sum_n t[n] block[i, k + n]``; modulus: the envelope that
    ``correlate_batch(..., analytic=True)`` gives) has the spectrum ``X_i(f) conj(T(f))``
    (positive frequencies, doubled), which the template band-limits. ``decimation`` is the
    largest integer <= ``max_decimation`` dividing ``nfft`` for which the bins at and above
    ``nfft / decimation`` hold at most ``band_tol`` of the template's energy and those above
    ``nfft / (2 decimation)`` at most ``grid_tol`` (the grid then oversamples the echo band
    at least twice, which keeps the lobes smooth between grid points). Keeping the lowest
    ``bins <= nfft / decimation`` bins (fewer where the top ones hold < ``band_tol / 100``;
    ``leakage`` is the energy fraction left out: 1.0e-8 OA (97 bins) and 5.3e-7 US (400
    bins) for the shipped templates) defines the band-limited analytic correlation, a
    trigonometric polynomial of those bins that can be evaluated exactly at any position.
    Per batch:

    1. one real FFT of the windows (length ``nfft``, a fast length >= W, as
       ``correlate_batch``), times ``conj(T)``, the analytic weights and ``1 / nfft``;
    2. |z| on the grid of every ``decimation``-th position: one complex inverse FFT of
       ``nfft / decimation`` points (and |z| at the last position, if it is off the grid);
    3. |z| at each of the ``2 (decimation + half_width) + 1`` positions around the grid
       maximum, exactly, by a small per-row DFT of the bins (a tabulated phase ramp times a
       fixed matrix); the lobe maximum is the largest value within one grid step;
    4. the maximum within one grid step of every other lobe of the grid (a grid local
       maximum two or more steps away) whose grid value times ``lobe_excess`` reaches the
       best value found, and the window around it if it is higher: on simulated echoes,
       white noise and random templates within the tolerances a lobe never rose more than
       11 % above its highest grid sample (3 % with the shipped templates), so this finds
       the maximum over all positions;
    5. a row whose envelope still rises at the end of an examined span (the lobe maximum is
       not within one grid step of a grid maximum; rare) gets |z| at every position from an
       inverse FFT of ``nfft`` points of the same bins.

    ``template`` (L,) [template units], ``width`` W >= L: the window length [samples];
    positions ``P = W - L + 1``. With ``decimation == 1`` (a template that is not band-limited
    to ``band_tol``) every position is evaluated. Rows are independent: a row's result does
    not depend on the other rows of its batch (no BLAS product spans rows, see also
    :func:`_cmul`).
    """

    def __init__(self, template: np.ndarray, width: int, half_width: int = ENV_HALF_WIDTH,
                 band_tol: float = ENV_BAND_TOL, grid_tol: float = ENV_GRID_TOL,
                 max_decimation: int = ENV_MAX_DECIMATION,
                 lobe_excess: float = ENV_LOBE_EXCESS) -> None:
        t = np.asarray(template, dtype=np.float64).ravel()
        width = int(width)
        if t.size < 1 or t.size > width:
            raise ValueError(f'template ({t.size}) longer than window ({width}) or empty')
        if half_width < 1 or max_decimation < 1 or not lobe_excess >= 1.0:
            raise ValueError('need half_width >= 1, max_decimation >= 1, lobe_excess >= 1')
        self.length, self.width, self.half_width = t.size, width, int(half_width)
        self.positions = width - t.size + 1
        self.lobe_excess = float(lobe_excess)
        self.nfft = nfft = _fast_len(width)
        nbins = nfft // 2 + 1
        tspec = np.fft.rfft(t, n=nfft)
        power = np.abs(tspec) ** 2
        power[1:nbins - (nfft % 2 == 0)] *= 2.0  # one-sided: count negative frequencies
        tail = np.concatenate([np.cumsum(power[::-1])[::-1], [0.0]]) / power.sum()
        d = 1
        for cand in range(min(int(max_decimation), nfft // 2), 1, -1):
            if (nfft % cand == 0 and tail[nfft // cand] <= band_tol
                    and tail[nfft // (2 * cand)] <= grid_tol):
                d = cand
                break
        self.decimation = d
        # the bins below nfft / d, but for a top end holding < band_tol / 100 of the energy
        keep = int(np.argmax(tail <= max(tail[nfft // d], 1e-2 * band_tol))) if d > 1 else 0
        self.bins = keep if d > 1 else nbins
        self.leakage = float(tail[self.bins]) if self.bins < nbins else 0.0
        self._grid_len = nfft // d   # inverse FFT length of the grid
        hw = np.full(nbins, 2.0)
        hw[0] = 1.0
        if nfft % 2 == 0:
            hw[-1] = 1.0
        # conj(T) x analytic weights; with the 1 / nfft of the forward transform, an unscaled
        # inverse transform gives z
        self._kern = (np.conj(tspec) * hw)[:self.bins].astype(np.complex64)
        self._grid = (self.positions + d - 1) // d     # grid points D q < P
        r = d + self.half_width
        self._r = r
        f = np.arange(self.bins)
        # fine lags k0 - r + j, j = 0..2r: a per-row phase ramp (grid point k0 - r) times a
        # fixed (2r+1, bins) matrix
        self._dft = np.exp(2j * np.pi * np.arange(2 * r + 1)[:, None] * f[None, :] / nfft
                           ).astype(np.complex64)
        # the central 2d+1 of them (lags k0 - d .. k0 + d), to look for a lobe's maximum only
        self._dft_c = np.ascontiguousarray(self._dft[r - d:r + d + 1])
        # the last position closes the grid when it is not a grid point itself (else a maximum
        # at the end of a rising slope past the last grid point could be missed)
        last = self.positions - 1
        self._dft_last = None if last % d == 0 else np.exp(
            2j * np.pi * last * f[None, :] / nfft).astype(np.complex64)
        q = np.arange(self._grid)
        if self._grid * self.bins <= 1 << 18:
            self._tab_hi = None
            self._tab = np.exp(2j * np.pi * f[None, :] * (d * q - r)[:, None] / nfft
                               ).astype(np.complex64)
        else:  # a large window: the ramp of grid point q = a s + b as a product of two tables
            s = int(np.ceil(np.sqrt(self._grid)))
            self._split = s
            a = np.arange((self._grid + s - 1) // s)
            self._tab_hi = np.exp(2j * np.pi * f[None, :] * (d * s * a - r)[:, None] / nfft
                                  ).astype(np.complex64)
            self._tab = np.exp(2j * np.pi * f[None, :] * (d * np.arange(s))[:, None] / nfft
                               ).astype(np.complex64)

    def spectrum(self, block: np.ndarray) -> np.ndarray:
        """(N, bins) complex64: the kept bins of the analytic correlation spectrum (/ nfft)."""
        return np.ascontiguousarray(self._weighted_spectrum(block)[:, :self.bins])

    def _weighted_spectrum(self, block: np.ndarray) -> np.ndarray:
        """(N, max(nfft / decimation, bins)) complex64: rfft(block) / nfft x the kernel on the
        kept bins, zero beyond them (the input of the grid's inverse FFT).

        The zero padding of the window is explicit: numpy's own (``n=``) costs more than the
        copy into a zeroed buffer. Complex products go through :func:`_cmul`, so that no
        row depends on its batch.
        """
        block = np.asarray(block, dtype=np.float32)
        if block.ndim != 2 or block.shape[1] != self.width:
            raise ValueError(f'block must be (N, {self.width}), got shape {block.shape}')
        n = block.shape[0]
        x = np.empty((n, self.nfft), np.float32)
        x[:, :self.width] = block
        x[:, self.width:] = 0.0
        # norm='forward' (the 1 / nfft here): with the default norm numpy 2 passes the
        # transform a Python-int factor, which runs the float32 transform through its
        # float64 loop with casts, 2.5-3.5x slower
        spec = np.empty((n, max(self._grid_len, self.bins)), np.complex64)
        spec[:, self.bins:] = 0.0
        # an explicit output (see _cmul), row by row (the kernel broadcasts)
        np.multiply(np.fft.rfft(x, axis=-1, norm='forward')[:, :self.bins], self._kern,
                    out=spec[:, :self.bins])
        return spec

    def _full_rate(self, spec: np.ndarray) -> np.ndarray:
        z = np.zeros((spec.shape[0], self.nfft), np.complex64)
        z[:, :self.bins] = spec[:, :self.bins]
        # default norm (1 / nfft, a float32 factor: the fast loop), undone on the modulus
        return np.abs(np.fft.ifft(z, axis=-1)[:, :self.positions]) * np.float32(self.nfft)

    def envelope(self, block: np.ndarray) -> np.ndarray:
        """(N, P) float32: the band-limited envelope |z| at every window position (the
        reference the fast search reproduces; ``abs(correlate_batch(block, template, True))``
        up to the discarded ``leakage``)."""
        return self._full_rate(self.spectrum(block))

    def _ramp(self, q: np.ndarray) -> np.ndarray:
        if self._tab_hi is None:
            return self._tab[q]
        return _cmul(self._tab_hi[q // self._split], self._tab[q % self._split])

    def _lobes(self, spec: np.ndarray, rows: np.ndarray | None, q: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Examine the lobe at grid point ``q`` (M,) of spectrum row ``rows`` (M,; None: every
        row in order): |z| at the 2r+1 positions ``decimation * q - r ..``. Returns the
        position of the maximum within one grid step, the 2h+1 values around it (float32, -1
        outside [0, P)), the largest value of the whole span and the value at the maximum."""
        h, d, r = self.half_width, self.decimation, self._r
        k0 = d * q
        fine = np.abs(_rowwise_matvec(self._dft, _cmul(spec if rows is None else spec[rows],
                                                      self._ramp(q))))
        edge = np.flatnonzero((k0 < r) | (k0 + r >= self.positions))
        if edge.size:  # spans reaching past either end of the positions
            lag = k0[edge, None] + np.arange(-r, r + 1)[None, :]
            fine[edge] = np.where((lag >= 0) & (lag < self.positions), fine[edge],
                                  np.float32(-1.0))
        jc = np.argmax(fine[:, r - d:r + d + 1], axis=1) + (r - d)
        win = fine[np.arange(q.size)[:, None], jc[:, None] + np.arange(-h, h + 1)[None, :]]
        return k0 - r + jc, win, np.max(fine, axis=1), win[:, h]

    def _central(self, spec: np.ndarray, rows: np.ndarray, q: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """The maximum of |z| within one grid step of grid point ``q`` (M,) of spectrum row
        ``rows`` (M,): its position and value."""
        d = self.decimation
        k0 = d * q
        fine = np.abs(_rowwise_matvec(self._dft_c, _cmul(spec[rows], self._ramp(q))))
        lag = k0[:, None] + np.arange(-d, d + 1)[None, :]
        fine = np.where((lag >= 0) & (lag < self.positions), fine, np.float32(-1.0))
        j = np.argmax(fine, axis=1)
        return k0 - d + j, fine[np.arange(q.size), j]

    def _other_lobes(self, grid: np.ndarray, q0: np.ndarray, best: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
        """(row, grid point) of every grid local maximum two or more steps from the row's
        grid maximum ``q0`` whose value times ``lobe_excess`` reaches ``best``. ``grid`` may
        end with the last position (off the grid); it counts as grid point ``_grid - 1``."""
        g = grid.shape[1]
        thr = (best / self.lobe_excess).astype(np.float32)
        # (row, grid point) at or above the threshold: few per row but on pure noise
        ri, qi = np.divmod(np.flatnonzero(grid >= thr[:, None]), g)
        val = grid[ri, qi]
        left = np.where(qi > 0, grid[ri, np.maximum(qi - 1, 0)], np.float32(-1.0))
        right = np.where(qi < g - 1, grid[ri, np.minimum(qi + 1, g - 1)], np.float32(-1.0))
        qi = np.minimum(qi, self._grid - 1)
        keep = (val > 0) & (val >= left) & (val >= right) & (np.abs(qi - q0[ri]) >= 2)
        return ri[keep], qi[keep]

    def peak(self, block: np.ndarray) -> EnvelopePeak:
        """Integer maximum over all window positions of the band-limited envelope of every
        row of ``block`` (N, W) [V], and the envelope around it (see the class docstring).

        Ties go to the lowest position, as ``np.argmax`` of the full-rate envelope would.
        """
        full_spec = self._weighted_spectrum(block)
        spec = np.ascontiguousarray(full_spec[:, :self.bins])
        n = spec.shape[0]
        h, d = self.half_width, self.decimation
        if d == 1:
            env = self._full_rate(spec)
            k = np.argmax(env, axis=1)
            win = self._gather(env, k).astype(np.float64)
            return EnvelopePeak(k, win, win[:, h].copy(), np.ones(n, bool))
        grid = np.abs(np.fft.ifft(full_spec[:, :self._grid_len], axis=-1)[:, :self._grid])
        grid *= np.float32(self._grid_len)   # the default norm's 1 / length
        if self._dft_last is not None:
            grid = np.concatenate([grid, np.abs(_rowwise_matvec(self._dft_last, spec))], axis=1)
        q0 = np.minimum(np.argmax(grid, axis=1), self._grid - 1)
        k, win, top, best = self._lobes(spec, None, q0)
        rise = np.zeros(n, bool)
        # every other lobe of the grid (a grid local maximum two or more steps away) that
        # might top the best value found: its maximum within one grid step
        ri, qi = self._other_lobes(grid, q0, best)
        if ri.size:
            kc, bc = self._central(spec, ri, qi)
            # per row the best of them: highest value, then lowest position
            order = np.lexsort((kc, -bc, ri))
            first = order[np.r_[True, np.diff(ri[order]) != 0]]
            rc = ri[first]
            take = (bc[first] > best[rc]) | ((bc[first] == best[rc]) & (kc[first] < k[rc]))
            sel = first[take]
            if sel.size:  # another lobe is higher: the window around its maximum
                kw, ww, tw, bw = self._lobes(spec, ri[sel], qi[sel])
                k[ri[sel]], win[ri[sel]] = kw, ww
                rise[ri[sel]] = tw > bw
        # |z| still rises toward the ends of an examined span above the best value found:
        # that lobe's maximum is not within a grid step of a grid maximum (rare)
        full = rise | (top > win[:, h])
        if np.any(full):
            sel = np.flatnonzero(full)
            env = self._full_rate(spec[sel])
            k[sel] = np.argmax(env, axis=1)
            win[sel] = self._gather(env, k[sel])
        win = win.astype(np.float64)
        return EnvelopePeak(k, win, win[:, h].copy(), full)

    def _gather(self, env: np.ndarray, k: np.ndarray) -> np.ndarray:
        h = self.half_width
        j = k[:, None] + np.arange(-h, h + 1)[None, :]
        ok = (j >= 0) & (j < env.shape[1])
        out = env[np.arange(env.shape[0])[:, None], np.clip(j, 0, env.shape[1] - 1)]
        return np.where(ok, out, np.float32(-1.0))


def _refine(c: np.ndarray, k: np.ndarray, how: str) -> np.ndarray:
    """Fractional offset in (-0.5, 0.5) of the peak of ``c`` (N, P) near integer ``k`` (N,)."""
    n, p = c.shape
    kk = np.clip(k, 1, p - 2)
    rows = np.arange(n)
    y0 = c[rows, kk - 1].astype(np.float64)
    y1 = c[rows, kk].astype(np.float64)
    y2 = c[rows, kk + 1].astype(np.float64)
    if how == 'parabolic':
        den = y0 - 2.0 * y1 + y2
        with np.errstate(divide='ignore', invalid='ignore'):
            d = np.where(den < 0, 0.5 * (y0 - y2) / den, 0.0)
    else:  # cosine: y_j = A cos(w (j - d)) around the peak
        with np.errstate(divide='ignore', invalid='ignore'):
            cw = (y0 + y2) / (2.0 * y1)
            ok = (y1 > 0) & (cw > -1.0) & (cw < 1.0)
            w = np.arccos(np.where(ok, cw, 0.5))
            d = np.where(ok, np.arctan((y2 - y0) / (2.0 * y1 * np.sin(w))) / w, 0.0)
    d = _clip_nan0(d, 0.5)
    return np.where(kk == k, d, 0.0)


class ToFEstimator:
    """Batched OA/US time-of-flight estimator (see module docstring)."""

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        cfg = config or EstimatorConfig()
        templates = cfg.templates if cfg.templates is not None else default_templates()
        for name in MODALITIES:
            if name not in templates:
                raise ValueError(f'templates lack modality {name!r}')
        self.templates = templates
        if cfg.staircase is not None:
            stairs = cfg.staircase
        else:
            try:
                stairs = default_staircase()
            except FileNotFoundError:
                stairs = {}
        self.config = replace(cfg, templates=templates, staircase=stairs)
        self._stairs = stairs.get(cfg.method) or stairs.get('ours') or {}
        self.windows = self._windows(cfg.sample_rate)
        self._carrier = {name: self._carrier_hz(templates[name]) for name in MODALITIES}
        self._tnorm = {name: np.linalg.norm(templates[name].samples) for name in MODALITIES}
        ow, uw = self.windows['oa'], self.windows['us']
        if ow.arrival_hi >= uw.arrival_lo:
            raise ValueError('OA and US arrival windows overlap: narrow [d_min, d_max] or margin')
        b0, b1 = (int(round(x * cfg.sample_rate)) for x in cfg.background)
        if not 0 <= b0 < b1 <= cfg.n_samples:
            raise ValueError(f'background window {cfg.background} outside the record')
        self._bg = (b0, b1)
        if uw.stop > cfg.n_samples:
            raise ValueError(f'US window ends at sample {uw.stop} > record length {cfg.n_samples}')
        self._band: dict[str, BandEnvelope] = {}
        if cfg.method == 'ours' and cfg.refine == 'envelope' and cfg.envelope == 'band':
            for name in MODALITIES:
                w = self.windows[name]
                band = BandEnvelope(templates[name].samples, w.stop - w.start)
                if band.decimation > 1:  # else: not band-limited, the full path is as fast
                    self._band[name] = band

    def _windows(self, fs: float) -> dict[str, Windows]:
        cfg = self.config
        out = {}
        for name in MODALITIES:
            t = self.templates[name]
            out[name] = compute_windows(cfg.d_min, cfg.d_max, cfg.sound_speed, fs, t.length,
                                        t.label, round_trip=(name == 'us'), margin=cfg.margin)
        return out

    def sigma_tof(self, modality: str, snr: np.ndarray) -> np.ndarray:
        """g(eta) for ``modality``: one-way ToF standard deviation [s] (NaN if uncalibrated)."""
        st = self._stairs.get(modality)
        if st is None:
            return np.full(np.shape(snr), np.nan)
        return st(snr)

    def _check(self, voltage: np.ndarray, sample_rate: float) -> np.ndarray:
        v = np.asarray(voltage)
        if v.ndim == 1:
            v = v[None, :]
        if v.ndim != 2:
            raise ValueError(f'voltage must be (N, M), got shape {v.shape}')
        if v.shape[1] != self.config.n_samples:
            raise ValueError(f'wrong voltage length {v.shape[1]} (expected '
                             f'{self.config.n_samples})')
        if not np.isscalar(sample_rate) and np.ndim(sample_rate) != 0:
            raise ValueError('sample_rate must be a scalar [Hz]')
        fs = float(sample_rate)
        if not np.isfinite(fs) or fs <= 0:
            raise ValueError(f'non-positive sample rate {sample_rate!r}')
        if abs(fs - self.config.sample_rate) > 1e-6 * self.config.sample_rate:
            raise ValueError(f'sample rate {fs} Hz does not match the templates/config '
                             f'({self.config.sample_rate} Hz)')
        v = v.astype(np.float32, copy=False)
        if not np.all(np.isfinite(v)):
            raise ValueError('voltage contains NaN/Inf')
        return v

    def estimate(self, voltage: np.ndarray, sample_rate: float) -> ToFResult:
        """Estimate both ToFs for a batch: ``voltage`` (N, M) [V], ``sample_rate`` [Hz].

        Raises ValueError on wrong shape/length, NaN/Inf, or a bad sample rate.
        """
        return self._estimate(self._check(voltage, sample_rate))

    def _estimate(self, v: np.ndarray) -> ToFResult:
        """:meth:`estimate` of a checked (N, M) float32 block (``ToFStage`` has validated
        every pulse already)."""
        rms = _rms(v[:, self._bg[0]:self._bg[1]])
        res = {name: self._modality(v, rms, name) for name in MODALITIES}
        return ToFResult(oa=res['oa'], us=res['us'])

    def _modality(self, v: np.ndarray, rms: np.ndarray, name: str) -> ModalityResult:
        cfg = self.config
        w = self.windows[name]
        t = self.templates[name]
        block = v[:, w.start:w.stop]
        snr = _snr(block, rms)
        scale = 2.0 if name == 'us' else 1.0
        if cfg.method == 'threshold':
            return self._threshold(block, rms, w, snr, scale)
        if name in self._band:
            res = self._band[name].peak(block)
            k = res.index
            p = w.stop - w.start - t.length + 1
            inside = (k >= ENV_HALF_WIDTH) & (k <= p - 1 - ENV_HALF_WIDTH)
            frac = np.where(inside, _lsq_vertex(res.window, ENV_HALF_WIDTH, log=True), 0.0)
            peak = res.peak
        else:
            k, frac, peak = self._peak_full(block, t, name)
        # normalised correlation at the integer peak; for method='ours' the phase-insensitive
        # |z|, so carrier-phase wobble of a genuine echo does not read as a poor match
        e = _window_energy(block, k, t.length)
        with np.errstate(divide='ignore', invalid='ignore'):
            ncc = peak / np.sqrt(np.maximum(e, 1e-300)) / self._tnorm[name]
        ncc = _clip_nan0(ncc, _F64_MAX)  # = np.nan_to_num; peak and e are float64 already
        index = w.start + k + t.label + frac
        found = (snr >= cfg.snr_min) & (ncc >= cfg.ncc_min)
        return self._pack(index, snr, ncc, found, scale, name)

    def _peak_full(self, block: np.ndarray, t: Template,
                   name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Integer peak, fractional offset and correlation value at the peak from the
        correlation at every window position (methods 'paper', 'ours' with a carrier
        refinement or ``envelope='full'``)."""
        cfg = self.config
        fs = cfg.sample_rate
        n = block.shape[0]
        use_env = cfg.method == 'ours' and (cfg.peak == 'envelope' or cfg.refine == 'envelope')
        c = correlate_batch(block, t.samples, analytic=use_env)
        creal = np.real(c)
        p = creal.shape[1]
        rows = np.arange(n)
        if use_env:
            env = np.abs(c)
            ke = np.argmax(env, axis=1)
        if cfg.method == 'ours' and cfg.refine == 'envelope':
            k = ke
        elif cfg.method == 'ours' and cfg.peak == 'envelope':
            half = max(1, int(round(0.5 * fs / self._carrier[name])))
            cand = np.clip(ke[:, None] + np.arange(-half, half + 1)[None, :], 0, p - 1)
            k = cand[rows, np.argmax(creal[rows[:, None], cand], axis=1)]
        else:
            k = np.argmax(creal, axis=1)
        frac = np.zeros(n)
        if cfg.method == 'ours' and cfg.refine == 'envelope':
            frac = _refine_lsq(env, k, ENV_HALF_WIDTH, log=True)
        elif cfg.method == 'ours' and cfg.refine != 'none':
            frac = _refine(creal, k, cfg.refine)
        peak = env[rows, k] if use_env else creal[rows, k]
        return k, frac, peak.astype(np.float64)

    @staticmethod
    def _carrier_hz(t: Template) -> float:
        spec = np.abs(np.fft.rfft(t.samples, n=max(1024, t.length)))
        f = np.fft.rfftfreq(max(1024, t.length), 1.0 / t.sample_rate)
        return float(max(f[np.argmax(spec)], 1.0 / (t.length / t.sample_rate)))

    def _threshold(self, block, rms, w, snr, scale) -> ModalityResult:
        cfg = self.config
        above = np.abs(block) > cfg.threshold_k * rms[:, None]
        # only crossings inside the arrival search range count
        above[:, :w.arrival_lo - w.start] = False
        above[:, w.arrival_hi - w.start:] = False
        hit = np.any(above, axis=1)
        j = np.argmax(above, axis=1)
        index = (w.start + j).astype(np.float64)
        found = hit & (snr >= cfg.snr_min)
        return self._pack(index, snr, np.where(hit, 1.0, 0.0), found, scale, 'threshold')

    def _pack(self, index, snr, ncc, found, scale, name) -> ModalityResult:
        fs = self.config.sample_rate
        mod = 'us' if scale == 2.0 else 'oa'
        index = np.where(found, index, np.nan)
        tof = index / (scale * fs)
        sig = np.where(found, self.sigma_tof(mod, snr), np.nan)
        return ModalityResult(tof=tof, index=index, snr=snr.astype(np.float64),
                              sigma_tof=sig, found=found, peak_corr=ncc)
