"""DMDSM sensor simulator: scene -> batch of laser pulses with ground truth (no rclpy).

    batch = Simulator(load_scene(path)).run()          # all N scan points, seq 0..N-1
    chunk = sim.pulses(start_seq=1000, count=256)      # any window; repeats the scan cyclically

Truth vs measurement: the signal is synthesised from the TRUE pose (planned encoders, beam
pointing wobble applied); the batch reports the MEASURED pose, i.e. ``rig.forward`` of the
noisy encoder readings (true + N(0, sigma)) with the nominal stage beam, plus the covariances
from the rig's stated accuracy.  ``encoders`` are those noisy readings, so a driver calling
``rig.forward(encoders, scene.rig)`` reproduces ``position``/``direction`` exactly.

Determinism: noise for pulse ``seq`` comes from ``np.random.default_rng([seed, seq // 256])``
(blocks of 256 pulses), so any chunking of the same seq range gives identical pulses.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, fields

import numpy as np

from .materials import MATERIALS
from .rig import forward
from .scene import Scene
from .signals import (
    SensorModel,
    air_attenuation,
    delay_phasor,
    freq_axis,
    main_bang,
    oa_source_filter,
    oa_stack_emission,
    pulse_spectrum,
    roughness_factor,
    spectra_to_time,
    stack_reflection,
)

__all__ = ['PulseBatch', 'Simulator', 'BLOCK']

BLOCK = 256  # pulses per noise block
_Z_SOLID_REF = 2.4e6  # Rayl: impedance at which a solid's effective coupling is solid_coupling


@dataclass
class PulseBatch:
    """N simulated pulses (what RawScan + GroundTruth carry).  Frame {B}, SI units.

    Fields beyond docs/architecture.md: ``sound_speed`` (m/s, the scene's c),
    ``true_position``/``true_direction`` (the pose the signal was synthesised from),
    ``oa_amplitude``/``us_amplitude`` (noise-free peak echo amplitude [V], 0 if no echo).
    """

    frame_id: str
    sample_rate: float            # Hz
    class_names: list[str]        # index = label value
    seq: np.ndarray               # (N,) uint64
    scan_id: np.ndarray           # (N,) uint32
    stamp_ns: np.ndarray          # (N,) int64, laser trigger time
    voltage: np.ndarray           # (N, M) float32 [V]
    position: np.ndarray          # (N, 3) measured sensor position p_i [m]
    position_cov: np.ndarray      # (N, 3, 3) [m^2]
    direction: np.ndarray         # (N, 3) measured unit beam direction v_i
    direction_cov: np.ndarray     # (N, 3, 3)
    encoders: np.ndarray          # (N, 4) latched x, y, z [m], theta [rad] (measured)
    surface_point: np.ndarray     # (N, 3), NaN where no hit
    hit: np.ndarray               # (N,) bool
    label: np.ndarray             # (N,) uint32 index into class_names (0 where no hit)
    tof_oa: np.ndarray            # (N,) s, NaN where no OA echo
    tof_us: np.ndarray            # (N,) s (round trip), NaN where no US echo
    distance: np.ndarray          # (N,) m along the beam, NaN where no hit
    in_range: np.ndarray          # (N,) bool
    sound_speed: float = 343.0
    true_position: np.ndarray | None = None   # (N, 3)
    true_direction: np.ndarray | None = None  # (N, 3)
    oa_amplitude: np.ndarray | None = None    # (N,) V
    us_amplitude: np.ndarray | None = None    # (N,) V

    def __len__(self) -> int:
        return len(self.seq)

    @property
    def label_name(self) -> list[str]:
        """Per pulse class name ('' where no hit)."""
        return [self.class_names[int(k)] if h else '' for k, h in zip(self.label, self.hit)]

    def take(self, idx: np.ndarray | slice) -> PulseBatch:
        """Sub-batch (row selection on every per-pulse array)."""
        kw = {}
        for f in fields(self):
            v = getattr(self, f.name)
            kw[f.name] = v[idx] if isinstance(v, np.ndarray) else v
        return PulseBatch(**kw)

    @staticmethod
    def concat(batches: list[PulseBatch]) -> PulseBatch:
        b0 = batches[0]
        kw = {}
        for f in fields(b0):
            v = getattr(b0, f.name)
            kw[f.name] = (np.concatenate([getattr(b, f.name) for b in batches])
                          if isinstance(v, np.ndarray) else v)
        return PulseBatch(**kw)


def _hex_offsets(model: SensorModel) -> tuple[np.ndarray, np.ndarray]:
    """Beam footprint sample points (R, 2) in the beam's transverse plane [m] and weights (R,)
    (Gaussian intensity exp(-2 r^2 / w^2), ring at r = w / sqrt(2))."""
    if model.beam_rays == 1 or model.beam_radius <= 0:
        return np.zeros((1, 2)), np.ones(1)
    r = model.beam_radius / np.sqrt(2.0)
    a = np.arange(6) * np.pi / 3
    off = np.vstack([[0.0, 0.0], np.column_stack([r * np.cos(a), r * np.sin(a)])])
    w = np.exp(-2.0 * (np.hypot(off[:, 0], off[:, 1]) / model.beam_radius) ** 2)
    return off, w / w.sum()


def _transverse_basis(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (N, 3) perpendicular to unit v (N, 3)."""
    ref = np.where(np.abs(v[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]),
                   np.array([[1.0, 0.0, 0.0]]))
    e1 = np.cross(v, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(v, e1)


class Simulator:
    """Physics-grounded DMDSM simulator for one scene.

    Args:
        scene: a validated ``Scene``.
        seed: noise seed (default: the scene's ``seed``).
    """

    def __init__(self, scene: Scene, seed: int | None = None) -> None:
        self.scene = scene
        self.seed = int(scene.seed if seed is None else seed)
        self.model = scene.sensor
        self.enc_true, self.scan_ids = scene.planned_encoders()
        self.n_points = len(self.enc_true)
        m = self.model
        self._f = freq_axis(m)
        self._bang = main_bang(m)
        self._off, self._w = _hex_offsets(m)
        mats = [MATERIALS[n] for n in scene.materials]
        self._z = np.array([x.impedance for x in mats])
        self._zc = np.array([x.impedance_complex for x in mats])   # viscoelastic Z*
        self._rough = np.array([x.roughness for x in mats])
        self._c = np.array([x.sound_speed for x in mats])
        self._att = np.array([x.attenuation for x in mats])
        self._mua = np.array([x.optical_absorption for x in mats])
        self._oa = np.array([x.oa_strength for x in mats])
        self._objvar = np.array([o.variability for o in scene.objects] + [1.0])

    # ------------------------------------------------------------------ public API
    def run(self) -> PulseBatch:
        """All N scan points once: seq 0..N-1."""
        return self.pulses(0, self.n_points)

    def pulses(self, start_seq: int, count: int) -> PulseBatch:
        """Pulses seq = start_seq .. start_seq+count-1; seq k is scan point k mod N (the scan
        repeats cyclically, so a virtual device can serve pulses for hours)."""
        if count <= 0:
            raise ValueError(f'count must be > 0, got {count}')
        seqs = np.arange(start_seq, start_seq + count, dtype=np.int64)
        blocks = np.unique(seqs // BLOCK)
        parts = []
        for b in blocks:
            lo, hi = max(b * BLOCK, start_seq), min((b + 1) * BLOCK, start_seq + count)
            parts.append(self._block(int(b), int(lo), int(hi)))
        return PulseBatch.concat(parts) if len(parts) > 1 else parts[0]

    def iter_chunks(self, start_seq: int = 0, chunk: int = BLOCK,
                    total: int | None = None) -> Iterator[PulseBatch]:
        """Yield consecutive chunks from ``start_seq`` (forever if ``total`` is None)."""
        seq = start_seq
        end = None if total is None else start_seq + total
        while end is None or seq < end:
            n = chunk if end is None else min(chunk, end - seq)
            yield self.pulses(seq, n)
            seq += n

    # ------------------------------------------------------------------ internals
    def _block(self, block: int, lo: int, hi: int) -> PulseBatch:
        """Synthesise the whole noise block ``block`` and return pulses lo..hi-1."""
        sc, m = self.scene, self.model
        rng = np.random.default_rng([self.seed, block])
        seqs = np.arange(block * BLOCK, (block + 1) * BLOCK, dtype=np.int64)
        n = len(seqs)
        idx = seqs % self.n_points
        enc_true = self.enc_true[idx]
        rig = sc.rig
        # draw every random number of the block in a fixed order
        enc_noise = rng.standard_normal((n, 4)) * np.r_[rig.sigma_xyz, rig.sigma_theta]
        point_noise = rng.standard_normal((n, 2)) * rig.sigma_beam
        jit = rng.standard_normal((n, 10))
        lap = rng.laplace(0.0, 1.0 / np.sqrt(2.0), n)     # unit-variance Laplace
        noise = rng.standard_normal((n, m.n_samples)) * m.noise_std
        # selection of the requested rows (all work below is on those rows only)
        sel = slice(lo - block * BLOCK, hi - block * BLOCK)
        seqs, idx, enc_true = seqs[sel], idx[sel], enc_true[sel]
        enc_noise, point_noise, jit, noise = enc_noise[sel], point_noise[sel], jit[sel], noise[sel]
        lap = lap[sel]
        n = len(seqs)

        # true pose: planned encoders + beam pointing wobble
        p_true, _, v_nom, _ = forward(enc_true, rig)
        b1, b2 = _transverse_basis(v_nom)
        v_true = v_nom + point_noise[:, :1] * b1 + point_noise[:, 1:2] * b2
        v_true /= np.linalg.norm(v_true, axis=1, keepdims=True)
        # measured pose
        enc_meas = enc_true + enc_noise
        p_meas, cov_p, v_meas, cov_v = forward(enc_meas, rig)

        # centre ray -> truth
        c = sc.sound_speed
        centre = sc.cast(p_true, v_true)
        obj_c = np.where(centre.hit, centre.obj, -1)
        var = sc.variability * self._objvar[obj_c]           # (n,)

        # per-pulse jitters (scaled by the object's / scene's variability)
        gain = np.exp(m.gain_jitter * var * jit[:, 0])
        f0 = m.center_freq * (1.0 + m.freq_jitter * var * jit[:, 1])
        t_jit = m.trigger_jitter * jit[:, 2]
        thick_f = np.clip(1.0 + m.thickness_jitter * var * jit[:, 3], 0.2, None)
        back_f = np.clip(1.0 + m.backing_jitter * var * jit[:, 4], 0.05, None)
        wobble = np.deg2rad(m.angle_wobble_deg) * var * jit[:, 5]
        ph_oa = m.oa_phase_jitter * jit[:, 6]
        ph_us = m.us_phase_jitter * jit[:, 7]
        rough_f = np.clip(1.0 + m.roughness_jitter * var * jit[:, 8], 0.2, None)

        f = self._f[None, :]
        spec = np.zeros((n, self._f.size), complex)
        e1, e2 = _transverse_basis(v_true)
        oa_amp = np.zeros(n)
        us_amp = np.zeros(n)
        max_delay = m.n_samples / m.sample_rate
        h_oa = pulse_spectrum(f, f0[:, None], m.oa_bandwidth)
        h_us = pulse_spectrum(f, f0[:, None], m.us_bandwidth)
        # trigger jitter and carrier phase wobble: one phasor per pulse and modality
        t_oa = t_jit + m.oa_tof_jitter * lap          # heavy tailed, see docs
        t_us = t_jit + m.us_tof_jitter * jit[:, 9]
        j_oa = delay_phasor(self._f, t_oa[:, None]) * np.exp(1j * ph_oa)[:, None]
        j_us = delay_phasor(self._f, t_us[:, None]) * np.exp(1j * ph_us)[:, None]
        for r, (off, w) in enumerate(zip(self._off, self._w)):
            hits = centre if r == 0 else sc.cast(
                p_true + off[0] * e1 + off[1] * e2, v_true)
            hit = hits.hit
            if not hit.any():
                continue
            d = np.where(hit, hits.distance, 1.0)
            cos_i = np.clip(-np.einsum('ij,ij->i', np.nan_to_num(hits.normal), v_true), 0, 1)
            inc = np.abs(np.arccos(cos_i) + wobble)
            wall = np.where(hit, hits.wall, 0)
            back = np.where(hit, hits.backing, 0)
            spread = m.reference_distance / d
            # effective coupling into the first layer: a shell's knob, or for a solid the
            # solid knob scaled like the physical T12 T21 ~ 4 Z_air / Z (only low-impedance
            # solids show their internal echoes)
            coupling = np.where(hits.hollow, m.wall_coupling,
                                m.solid_coupling * np.minimum(1.0, _Z_SOLID_REF / self._z[wall]))
            # OA: one way, Gamma x absorptance of the surface material (x the fraction absorbed
            # within a thin wall), cos (Lambert-like) emission
            thick_all = np.where(hit, hits.thickness, 1.0) * thick_f
            absorbed = np.where(hits.hollow, -np.expm1(-self._mua[wall] * thick_all), 1.0)
            a_oa = (w * m.oa_gain * self._oa[wall] * absorbed
                    * np.cos(np.minimum(inc, np.pi / 2)) * spread * gain * hit)
            # US: round trip, pulse-echo directivity of a specular reflector tilted by inc
            a_us = (w * m.us_gain * np.exp(-(2.0 * inc / np.deg2rad(m.directivity_deg)) ** 2)
                    * spread * gain * hit)
            keep = hit & ((a_oa > 0) | (a_us > 0))
            if not keep.any():
                continue
            k = slice(None) if keep.all() else np.flatnonzero(keep)
            dk = d[k, None]
            att = air_attenuation(f, dk, m.air_attenuation)          # one way, real
            q = delay_phasor(f, dk / c)                               # one way
            wk = wall[k]
            thick = thick_all[k, None]
            z2 = self._zc[wk, None]
            z3 = (self._zc[back[k]] * np.where(back[k] > 0, back_f[k], 1.0))[:, None]
            c2, att2 = self._c[wk, None], self._att[wk, None]
            mag_oa = (a_oa[k, None] * h_oa[k] * att
                      * oa_stack_emission(f, self._mua[wk, None], self._z[0], z2, z3, thick,
                                          c2, att2, m.reverb_terms, max_delay))
            refl = stack_reflection(f, self._z[0], z2, z3, thick, c2, att2, coupling[k, None],
                                    m.reverb_terms, max_delay)
            refl = refl * roughness_factor(f, (self._rough[wk] * rough_f[k])[:, None],
                                           np.cos(np.minimum(inc[k], np.pi / 2))[:, None], c)
            mag_us = a_us[k, None] * h_us[k] * att * att
            spec[k] += q * (mag_oa * j_oa[k] + mag_us * refl * q * j_us[k])
            if r == 0:
                oa_amp[k] = a_oa[k]
                us_amp[k] = a_us[k] * roughness_factor(
                    np.array([m.center_freq]), (self._rough[wk] * rough_f[k])[:, None],
                    np.cos(np.minimum(inc[k], np.pi / 2))[:, None], c)[:, 0]
        volt = spectra_to_time(spec, m) + self._bang[None, :] + noise

        # truth
        hit = centre.hit
        dist = np.where(hit, centre.distance, np.nan)
        # noise-free peak after air attenuation, for the "has an echo" decision (approx.)
        att = np.exp(-m.air_attenuation * (m.center_freq / 1e6) ** 2 * np.nan_to_num(dist))
        # whole footprint on the same surface; the source filter taken at the centre frequency
        wall_c = np.where(hit, centre.wall, 0)
        src = oa_source_filter(np.array([m.center_freq]), self._mua[wall_c, None],
                               self._c[wall_c, None])[:, 0]
        oa_peak = oa_amp / self._w[0] * att * src
        us_peak = us_amp / self._w[0] * att ** 2
        has_oa = hit & (oa_peak >= m.echo_threshold * m.noise_std)
        has_us = hit & (us_peak >= m.echo_threshold * m.noise_std)
        # working range inclusive, 1 um tolerance (beam wobble lengthens a path by ~nm)
        in_range = hit & (dist >= m.min_standoff - 1e-6) & (dist <= m.max_standoff + 1e-6)
        stamp = (np.int64(round(sc.start_stamp * 1e9))
                 + np.round(seqs * (1e9 / sc.pulse_rate)).astype(np.int64))
        return PulseBatch(
            frame_id=sc.frame_id, sample_rate=m.sample_rate, class_names=list(sc.class_names),
            seq=seqs.astype(np.uint64), scan_id=self.scan_ids[idx].astype(np.uint32),
            stamp_ns=stamp, voltage=volt.astype(np.float32),
            position=p_meas, position_cov=cov_p, direction=v_meas, direction_cov=cov_v,
            encoders=enc_meas, surface_point=np.where(hit[:, None], centre.point, np.nan),
            hit=hit, label=np.where(hit, centre.label, 0).astype(np.uint32),
            tof_oa=np.where(has_oa, dist / c, np.nan),
            tof_us=np.where(has_us, 2 * dist / c, np.nan),
            distance=dist, in_range=in_range, sound_speed=c,
            true_position=p_true, true_direction=v_true,
            oa_amplitude=np.where(has_oa, oa_peak, 0.0),
            us_amplitude=np.where(has_us, us_peak, 0.0))


def simulate(scene: Scene, seed: int | None = None) -> PulseBatch:
    """Shorthand for ``Simulator(scene, seed).run()``."""
    return Simulator(scene, seed).run()


__all__ += ['simulate']
