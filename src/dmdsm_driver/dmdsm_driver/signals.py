"""OA / US waveform synthesis for the DMDSM simulator (no rclpy).

One laser pulse -> one record of ``n_samples`` at ``sample_rate`` (sample 0 = laser trigger):

* main bang: a ring-down of the transducer right after the trigger (gone by 5 us);
* OA echo: the object's optoacoustic emission, one way, centred at t = d / c;
* US echo: the optoacoustic transmitter's pulse reflected by the layer stack
  air | wall (thickness h) | backing, round trip, centred at t = 2 d / c;
* white Gaussian noise.

Pulses are built in the frequency domain (zero padded to ``fft_pad * n_samples`` so that long
reverberation tails never wrap into the record) and vectorised over pulses: arrays are (N, F).
The pulse reference point (the "ToF") is the envelope centre of a zero-phase Gaussian-modulated
cosine; every filter applied (air attenuation, OA source depth) is zero phase, so a matched
filter against the nominal pulse peaks exactly at d/c (OA) and 2d/c (US).  The layer stack is
the only non-zero-phase part (reverberation arrives later than the front echo).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = ['SensorModel', 'freq_axis', 'pulse_spectrum', 'oa_source_filter', 'air_attenuation',
           'stack_reflection', 'oa_stack_emission', 'roughness_factor', 'spectra_to_time',
           'cexp', 'delay_phasor', 'geometric', 'main_bang', 'reference_pulse']

_FWHM = 2.0 * np.sqrt(2.0 * np.log(2.0))  # Gaussian FWHM / sigma


@dataclass
class SensorModel:
    """Sensor model parameters (all overridable from a scene's ``sensor:`` block).

    Units: Hz, s, V, m, rad unless the name says ``_deg``.  Jitters are 1-sigma and are drawn per
    pulse; relative ones are fractions.  See docs/simulator.md for the reason behind each value.
    """

    sample_rate: float = 40e6            # fixed by docs/architecture.md
    n_samples: int = 4096                # fixed by docs/architecture.md
    fft_pad: int = 2                     # synthesis FFT length = fft_pad * n_samples
    center_freq: float = 2.25e6          # transducer centre frequency
    oa_bandwidth: float = 0.60           # -6 dB fractional bandwidth of the OA pulse
    us_bandwidth: float = 0.50           # -6 dB fractional bandwidth of the US pulse
    air_attenuation: float = 16.0        # Np/m at 1 MHz, scales with f^2 (1.4 dB/cm at 1 MHz)
    oa_gain: float = 0.100               # V peak, OA strength 1, 10 mm, normal incidence
    us_gain: float = 0.120               # V peak, |R| = 1, 10 mm, normal incidence
    noise_std: float = 1.0e-3            # V, white Gaussian
    main_bang: float = 0.3               # V, ring-down amplitude at t = 0
    main_bang_decay: float = 0.5e-6      # s, ring-down time constant
    background_start: float = 5e-6       # s, clean background window start (for SNR)
    background_end: float = 18e-6        # s, clean background window end
    trigger_jitter: float = 3e-9         # s, laser-to-DAQ trigger jitter (shifts OA and US)
    oa_phase_jitter: float = 2.0         # rad, carrier phase wobble of the OA pulse
    us_phase_jitter: float = 1.5         # rad, carrier phase wobble of the US pulse
    oa_tof_jitter: float = 180e-9        # s, OA-only arrival-time jitter (Laplace, std)
    us_tof_jitter: float = 1.02e-6       # s, US-only arrival-time jitter (Gaussian, round trip)
    gain_jitter: float = 0.10            # relative, laser energy (common to OA and US)
    freq_jitter: float = 0.02            # relative, transducer centre-frequency drift
    thickness_jitter: float = 0.025      # relative, local wall thickness
    backing_jitter: float = 0.10         # relative, backing impedance (label-confusing)
    angle_wobble_deg: float = 1.0        # deg, incidence angle wobble
    beam_radius: float = 0.5e-3          # m, 1/e^2 intensity radius of the (collimated) beam
    beam_rays: int = 7                   # 1 (centre only) or 7 (centre + hexagonal ring)
    directivity_deg: float = 10.0        # deg, pulse-echo angular acceptance
    wall_coupling: float = 0.3           # effective T12*T21 of a hollow wall (physical ~5e-4)
    solid_coupling: float = 0.05         # effective T12*T21 into a solid at Z = 2.4 MRayl, ~1/Z
    roughness_jitter: float = 0.3        # relative, local rms roughness (scaled by variability)
    reverb_terms: int = 8                # internal wall reverberations summed
    reference_distance: float = 0.010    # m, where the gains are defined (1/d spreading)
    echo_threshold: float = 3.0          # noise-free peak / noise_std below which "no echo"
    min_standoff: float = 0.007          # m, working range (docs/architecture.md)
    max_standoff: float = 0.013          # m

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @property
    def nfft(self) -> int:
        return int(self.fft_pad * self.n_samples)


def freq_axis(model: SensorModel) -> np.ndarray:
    """Positive frequencies [Hz] of the synthesis FFT that are ever non-negligible
    (up to 3.2 x centre frequency, > 7 sigma above the band)."""
    f = np.fft.rfftfreq(model.nfft, 1.0 / model.sample_rate)
    return f[f <= 3.2 * model.center_freq]


def pulse_spectrum(f: np.ndarray, f0: np.ndarray | float, frac_bw: float) -> np.ndarray:
    """Zero-phase spectrum of a Gaussian-modulated cosine, unit peak in time (approx.).

    Args:
        f: (F,) Hz.  f0: centre frequency, scalar or (N, 1) Hz.  frac_bw: -6 dB fractional
        bandwidth (FWHM of |H| / f0).
    Returns:
        real (N, F) or (F,) spectrum, H(0) = 0.
    """
    f0 = np.asarray(f0, float)
    sf = frac_bw * f0 / _FWHM
    # unit time-domain peak: x(t) = exp(-t^2 / 2 st^2) cos(2 pi f0 t) <-> (1/2)(G(f-f0)+G(f+f0))
    # with G of area 1 -> peak amplitude sqrt(2 pi) sf; the rfft convention is handled in
    # spectra_to_time.
    g = (np.exp(-0.5 * ((f - f0) / sf) ** 2) - np.exp(-0.5 * ((f + f0) / sf) ** 2))
    return g / (2.0 * np.sqrt(2.0 * np.pi) * sf)


def oa_source_filter(f: np.ndarray, mu_a: np.ndarray, c_mat: np.ndarray) -> np.ndarray:
    """Magnitude |1 / (1 + i w tau)|, tau = 1/(mu_a c), of a distributed OA source.

    A weakly absorbing material heats a deep layer and emits a slow (low-frequency) pulse.
    mu_a [1/m] and c_mat [m/s] are (N, 1); returns (N, F).  (The simulator uses the complex,
    causal form inside ``oa_stack_emission``; this magnitude is for amplitude estimates.)"""
    with np.errstate(divide='ignore'):
        tau = np.where(mu_a > 0, 1.0 / (np.maximum(mu_a, 1e-300) * c_mat), 1e3)
    return 1.0 / np.sqrt(1.0 + (2 * np.pi * f * tau) ** 2)


def roughness_factor(f: np.ndarray, sigma: np.ndarray, cos_i: np.ndarray,
                     c_air: float) -> np.ndarray:
    """Kirchhoff / Rayleigh coherent-reflection loss of a randomly rough surface,
    exp(-2 (k sigma cos i)^2), k = 2 pi f / c_air (the wavenumber in the incident medium).

    sigma [m] (rms height) and cos_i are (N, 1); returns real (N, F)."""
    k = 2.0 * np.pi * f / c_air
    return np.exp(-2.0 * (k * sigma * cos_i) ** 2)


def air_attenuation(f: np.ndarray, path: np.ndarray, alpha_1mhz: float) -> np.ndarray:
    """Amplitude factor exp(-alpha(f) L) of air, alpha = alpha_1mhz (f / 1 MHz)^2 [Np/m];
    path L (N, 1) [m]; returns (N, F)."""
    return np.exp(-alpha_1mhz * (f / 1e6) ** 2 * path)


def cexp(re: np.ndarray | float, im: np.ndarray) -> np.ndarray:
    """exp(re + i im) via cos/sin (several times faster than np.exp on complex arrays)."""
    out = np.empty(np.broadcast(re, im).shape, complex)
    mag = np.exp(re) if not np.isscalar(re) or re != 0 else 1.0
    out.real = mag * np.cos(im)
    out.imag = mag * np.sin(im)
    return out


def geometric(z: np.ndarray, n_freq: int) -> np.ndarray:
    """z**k for k = 0..n_freq-1 (rows: z (N, 1) complex) -> (N, n_freq), by a 2-level table
    (one complex multiply per element).  On the uniform grid f_k = k df of ``freq_axis`` a
    delay or a linear-in-f attenuation is such a geometric sequence."""
    z = np.asarray(z, complex).reshape(-1, 1)
    b = 32
    nb = -(-n_freq // b)
    small = z ** np.arange(b)
    big = (z ** b) ** np.arange(nb)
    return (big[:, :, None] * small[:, None, :]).reshape(len(z), nb * b)[:, :n_freq]


def _layer_terms(f: np.ndarray, h: np.ndarray, c2: np.ndarray, att2: np.ndarray, x: np.ndarray,
                 terms: int, max_delay: float) -> tuple[np.ndarray, np.ndarray]:
    """E = exp(-2 h (alpha2(f) + i w / c2)) and S = sum_{k=0..K-1} (x E)^k (closed form) with
    K = min(terms, floor(max_delay / (2 h / c2))) per row; x (N, 1) complex.  (N, F) each."""
    dt = 2.0 * h / c2
    kk = np.clip(np.floor(max_delay / dt), 0, terms)          # (N, 1) terms kept per row
    f = np.asarray(f).reshape(-1)
    df = f[1] - f[0]
    # E is geometric in the bin index (alpha2 linear in f, f_k = k df)
    zE = np.exp(-2.0 * h * att2 * 11.5129 * (df / 1e6) - 2j * np.pi * df * dt)
    E = geometric(zE, f.size)
    xE = x * E
    xk = x ** kk * geometric(zE ** kk, f.size)
    den = 1.0 - xE
    small = np.abs(den) < 1e-12
    return E, np.where(small, kk, (1.0 - xk) / np.where(small, 1.0, den))


def stack_reflection(f: np.ndarray, z1: float, z2: np.ndarray, z3: np.ndarray,
                     h: np.ndarray, c2: np.ndarray, att2: np.ndarray,
                     coupling: float | np.ndarray,
                     terms: int, max_delay: float) -> np.ndarray:
    """Pressure reflection spectrum of medium 1 | layer 2 (thickness h) | half-space 3.

    R(f) = R12 + kappa sum_{k=1..K} R23^k R21^(k-1) E^k,  E = exp(-2 h (alpha2(f) + i w / c2)),

    i.e. the front echo plus K internal reverberations (the exact Airy series for
    kappa = T12 T21 = 1 - R12^2 and K -> inf).  Per row K is reduced so that no term's delay
    2 K h / c2 exceeds ``max_delay`` (it would fall outside the record).  z2, z3 (real or
    complex viscoelastic impedances), h, c2, att2 [dB/(cm MHz)] and an array ``coupling`` are
    (N, 1); returns (N, F) complex.
    """
    r12 = (z2 - z1) / (z2 + z1)
    r21 = -r12
    r23 = (z3 - z2) / (z3 + z2)
    E, geo = _layer_terms(f, h, c2, att2, r21 * r23, terms, max_delay)
    return r12 + coupling * r23 * E * geo


def oa_stack_emission(f: np.ndarray, mu_a: np.ndarray, z1: float, z2: np.ndarray,
                      z3: np.ndarray, h: np.ndarray, c2: np.ndarray, att2: np.ndarray,
                      terms: int, max_delay: float) -> np.ndarray:
    """Complex, causal OA emission spectrum of a source mu_a exp(-mu_a z) in layer 2 (air 1 in
    front, thickness h, backing 3), relative to the up-going wave of a thin source.

    A plane source layer at depth z emits up- and down-going waves; referred to the front
    face they sum to U0 = 1 / (1 + i w tau) (up) and D0 = 1 / (1 - i w tau) (down),
    tau = 1/(mu_a c2).  The front face reflects with R21 (a free surface, R21 ~ -1, cancels
    the down-going wave of a thin source: metals emit U0 whatever lies behind), the back face
    with R23 after E = exp(-2 h (alpha2 + i w / c2)):

        U = U0 + R23 E (D0 + R21 U0) sum_{k=0..K-1} (R21 R23 E)^k,

    the exact layer recursion U = U0 + R23 E (D0 + R21 U) truncated to the terms inside the
    record.  The transmission T21 into air is common to all materials and is in the gain.
    mu_a, z2, z3 (complex allowed), h, c2, att2 are (N, 1); returns (N, F).
    """
    with np.errstate(divide='ignore'):
        tau = np.where(mu_a > 0, 1.0 / (np.maximum(mu_a, 1e-300) * c2), 1e3)
    wt = 2.0 * np.pi * np.asarray(f).reshape(1, -1) * tau
    u0 = 1.0 / (1.0 + 1j * wt)
    d0 = 1.0 / (1.0 - 1j * wt)
    r21 = (z1 - z2) / (z1 + z2)
    r23 = (z3 - z2) / (z3 + z2)
    E, geo = _layer_terms(f, h, c2, att2, r21 * r23, terms, max_delay)
    return u0 + r23 * E * (d0 + r21 * u0) * geo


def spectra_to_time(spec: np.ndarray, model: SensorModel) -> np.ndarray:
    """(N, F) one-sided spectra (from ``pulse_spectrum`` x delays x filters) -> (N, M) float64
    time records; the scale makes a unit ``pulse_spectrum`` a unit-peak pulse."""
    n, F = spec.shape
    full = np.zeros((n, model.nfft // 2 + 1), complex)
    full[:, :F] = spec
    # continuous FT -> samples: x[k] = fs * irfft(X) * nfft ... with X sampled at df = fs/nfft
    x = np.fft.irfft(full, n=model.nfft, axis=1) * model.sample_rate
    return x[:, :model.n_samples]


def delay_phasor(f: np.ndarray, t: np.ndarray) -> np.ndarray:
    """exp(-i 2 pi f t) for delays t (N, 1) [s] on the uniform grid f = k df (k = 0..F-1) of
    ``freq_axis``; (N, F)."""
    f = np.asarray(f).reshape(-1)
    return geometric(np.exp(-2j * np.pi * (f[1] - f[0]) * np.asarray(t).reshape(-1, 1)),
                     f.size)


def main_bang(model: SensorModel) -> np.ndarray:
    """(M,) transducer ring-down after the trigger [V]."""
    t = np.arange(model.n_samples) / model.sample_rate
    return (model.main_bang * np.exp(-t / model.main_bang_decay)
            * np.sin(2 * np.pi * model.center_freq * t))


def reference_pulse(model: SensorModel, modality: str, delay: float,
                    path: float | None = None) -> np.ndarray:
    """Noise-free pulse (M,) of ``modality`` ('oa' or 'us') centred at ``delay`` [s], unit peak
    before air attenuation over ``path`` [m] (None: no attenuation).  For templates and tests."""
    f = freq_axis(model)
    bw = model.oa_bandwidth if modality == 'oa' else model.us_bandwidth
    spec = pulse_spectrum(f, model.center_freq, bw)[None, :]
    if path is not None:
        spec = spec * air_attenuation(f, np.array([[path]]), model.air_attenuation)
    spec = spec * delay_phasor(f, np.array([[delay]]))
    return spectra_to_time(spec, model)[0]
