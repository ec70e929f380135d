"""Paper Table II on the simulated fixture scenes: initial / LNF / MBS / LNF+MBS TPR.

    PYTHONPATH=src/dmdsm_msm:src/dmdsm_driver:src/dmdsm_tof:src/dmdsm_fusion \
        .venv/bin/python bench/table2.py [--positions truth|fused] [--sigma 1e-4] [--seeds 1]

TPR = fraction of scan points whose final label equals the simulator's true class.  The
classifier is the shipped model ``src/dmdsm_msm/config/<object>.model.npz`` (trained on the
training scenes only; the fixture scene is never seen in training).  Positions are a
function argument: ``truth`` = the simulator's true surface point + isotropic Gaussian noise
``sigma`` [m]; ``fused`` = the ToF estimator + MLE fusion of the other packages (if present).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
for pkg in ('dmdsm_msm', 'dmdsm_driver', 'dmdsm_tof', 'dmdsm_fusion'):
    p = str(ROOT / 'src' / pkg)
    if p not in sys.path:
        sys.path.insert(0, p)

from dmdsm_driver.scene import load_scene, scene_path  # noqa: E402
from dmdsm_driver.simulator import PulseBatch, Simulator  # noqa: E402
from dmdsm_msm.mbs import MBSConfig, msm_labels  # noqa: E402
from dmdsm_msm.model_io import load_model  # noqa: E402

OBJECTS = ['coke_bottle', 'water_bottle', 'multi_material_blocks', 'wire_cutter',
           'conditioner_bottle', 'eraser']
PAPER = {  # Table II: initial, LNF, MBS, LNF+MBS [%]
    'coke_bottle': (95.3, 93.0, 97.7, 100.0),
    'water_bottle': (90.0, 95.0, 100.0, 100.0),
    'multi_material_blocks': (93.9, 98.0, 98.0, 98.0),
    'wire_cutter': (93.3, 100.0, 97.8, 100.0),
    'conditioner_bottle': (96.7, 100.0, 100.0, 100.0),
    'eraser': (95.9, 98.0, 100.0, 100.0),
}
VARIANTS = {'lnf': (True, False), 'mbs': (False, True), 'lnf_mbs': (True, True)}


def truth_positions(batch: PulseBatch, sigma: float = 1e-4, seed: int = 0) -> np.ndarray:
    """True surface points (N, 3) [m] + N(0, sigma^2 I) noise."""
    rng = np.random.default_rng(seed)
    return batch.surface_point + rng.normal(0.0, sigma, batch.surface_point.shape)


def fused_positions(batch: PulseBatch, sigma: float = 0.0, seed: int = 0) -> np.ndarray:
    """ToF estimator + per-modality points + MLE fusion (dmdsm_tof, dmdsm_fusion)."""
    from dmdsm_fusion.mle import fuse
    from dmdsm_tof.estimator import ToFEstimator
    from dmdsm_tof.positions import positions

    est = ToFEstimator().estimate(batch.voltage, batch.sample_rate)
    pts = {}
    for name in ('oa', 'us'):
        m = getattr(est, name)
        x, cov = positions(batch.position, batch.position_cov, batch.direction,
                           batch.direction_cov, m.tof, m.sigma_tof, batch.sound_speed)
        pts[name] = (x, cov, m.found)
    x, _, _ = fuse(*pts['oa'], *pts['us'])
    bad = ~np.all(np.isfinite(x), axis=1)
    x[bad] = batch.surface_point[bad]  # no echo at all: fall back to truth (counted below)
    return x


def run_object(name: str, positions: Callable[..., np.ndarray], sigma: float, seed: int,
               config: MBSConfig | None = None) -> dict[str, float]:
    scene = load_scene(scene_path(name))
    batch = Simulator(scene, scene.seed + seed).run()
    clf = load_model(ROOT / 'src/dmdsm_msm/config' / f'{name}.model.npz')
    if clf.class_names_ != list(batch.class_names):
        raise ValueError(f'{name}: model classes {clf.class_names_} != {batch.class_names}')
    A = clf.predict_proba(batch.voltage)
    truth = batch.label.astype(np.int64)
    x = positions(batch, sigma, seed)
    out = {'n': float(len(truth)), 'initial': float((A.argmax(axis=1) == truth).mean())}
    base = config or MBSConfig()
    for key, (lnf_on, mbs_on) in VARIANTS.items():
        cfg = MBSConfig(**{**base.__dict__, 'use_lnf': lnf_on, 'use_mbs': mbs_on})
        r = msm_labels(x, A, config=cfg)
        out[key] = float((r.labels == truth).mean())
    return out


def timing(n: int = 5000, seed: int = 0) -> float:
    """Seconds for LNF + MBS + SVM on an n-point synthetic two-class line map."""
    rng = np.random.default_rng(seed)
    z = np.linspace(0.0, 0.1, n)
    x = np.c_[np.full(n, 0.03) + rng.normal(0, 2e-5, n), np.zeros(n), z]
    lab = (z > 0.05).astype(int)
    flip = rng.random(n) < 0.05
    lab[flip] = 1 - lab[flip]
    A = np.full((n, 2), 0.2)
    A[np.arange(n), lab] = 0.8
    t = time.perf_counter()
    msm_labels(x, A)
    return time.perf_counter() - t


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--positions', choices=['truth', 'fused'], default='truth')
    ap.add_argument('--sigma', type=float, default=1e-4, help='[m] noise on truth positions')
    ap.add_argument('--seeds', type=int, default=1, help='simulator seed offsets 0..S-1')
    ap.add_argument('--timing', type=int, default=0, help='also time an N-point map')
    a = ap.parse_args(argv)
    pos = truth_positions if a.positions == 'truth' else fused_positions
    cols = ['initial', 'lnf', 'mbs', 'lnf_mbs']
    print(f'positions={a.positions} sigma={a.sigma} seeds={a.seeds}')
    print(f'{"object":24s} {"N":>4s} ' + ' '.join(f'{c:>15s}' for c in cols))
    for name in OBJECTS:
        runs = [run_object(name, pos, a.sigma, s) for s in range(a.seeds)]
        mean = {c: 100 * np.mean([r[c] for r in runs]) for c in cols}
        cells = ' '.join(f'{mean[c]:6.1f} ({p:5.1f})' for c, p in zip(cols, PAPER[name]))
        print(f'{name:24s} {int(runs[0]["n"]):4d} {cells}')
    print('cells: ours (paper) [%]')
    if a.timing:
        print(f'LNF + MBS + SVM on {a.timing} points: {timing(a.timing):.2f} s')


if __name__ == '__main__':
    main()
