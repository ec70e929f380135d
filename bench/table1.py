"""Paper Table I on the simulated aluminium slot: contour error of OA only, US only and fused
scan points, for our ToF estimator and for the paper's integer-index eq. (1), plus NEES.

Error of a scan point = Euclidean distance to the true surface (``scene.distance_to_surface``),
as in SPEC §7 ``contour_error_mm``. OA-only / US-only rows use every pulse where that modality
was found; the fused row uses eq. (5)-(6) (pass-through where only one modality was found).
"repeats" re-runs the N = 37 scan with different simulator seeds (the first seed is the
scene's own, i.e. the shipped bag); figures are mean +- std over all points of all repeats.

NEES: e = x - s with s the truth ``surface_point`` (where the true beam meets the true
surface), NEES = e^T Sigma^-1 e. For n points of a consistent 3-DoF estimate the mean NEES lies
in [chi2_0.025(3n)/n, chi2_0.975(3n)/n] with 95 % probability.

    PYTHONPATH=src/dmdsm_tof:src/dmdsm_fusion:src/dmdsm_driver \\
        .venv/bin/python bench/table1.py [--repeats 20] [--scene aluminum_slot]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

import numpy as np

from dmdsm_fusion.mle import fuse, nees, nees_interval, shared_pose_cross_cov
from dmdsm_tof.estimator import EstimatorConfig, ToFEstimator
from dmdsm_tof.positions import positions

PAPER = {'oa': (0.06, 0.06), 'us': (0.15, 0.11), 'fused': (0.05, 0.05)}


@dataclass
class Points:
    """Per-pulse OA / US / fused points of one batch (NaN where absent)."""

    x_o: np.ndarray
    cov_o: np.ndarray
    found_o: np.ndarray
    x_u: np.ndarray
    cov_u: np.ndarray
    found_u: np.ndarray
    x_f: np.ndarray
    cov_f: np.ndarray
    mod_f: np.ndarray
    x_c: np.ndarray      # fused with the shared-pose cross-covariance
    cov_c: np.ndarray


def process(batch, est: ToFEstimator) -> Points:
    """Estimator -> eq. (2)/(4) per modality -> eq. (5)/(6) fusion for one PulseBatch."""
    c = batch.sound_speed
    r = est.estimate(batch.voltage, batch.sample_rate)
    out = {}
    for name in ('oa', 'us'):
        m = r[name]
        x, cov = positions(batch.position, batch.position_cov, batch.direction,
                           batch.direction_cov, np.where(m.found, m.tof, 0.0),
                           np.where(m.found, m.sigma_tof, 0.0), c)
        x[~m.found] = np.nan
        cov[~m.found] = np.nan
        out[name] = (x, cov, m.found)
    (xo, co, fo), (xu, cu, fu) = out['oa'], out['us']
    xf, cf, mf = fuse(xo, co, fo, xu, cu, fu)
    # the cross-covariance recovered from the tof-point fields (what the fusion stage has);
    # positions.cross_covariance(Sigma_p, Sigma_v, t_o, t_u, c) gives the same up to O(dt/t)
    xc_ = shared_pose_cross_cov(np.nan_to_num(co), np.nan_to_num(r['oa'].sigma_tof),
                                np.nan_to_num(cu), np.nan_to_num(r['us'].sigma_tof),
                                batch.direction, c)
    xc, cc, _ = fuse(xo, co, fo, xu, cu, fu, cross_cov=xc_)
    return Points(xo, co, fo, xu, cu, fu, xf, cf, mf, xc, cc)


def run(scene_name: str, repeats: int) -> dict:
    from dmdsm_driver.scene import load_scene, scene_path
    from dmdsm_driver.simulator import Simulator

    scene = load_scene(scene_path(scene_name))
    ests = {m: ToFEstimator(EstimatorConfig(method=m)) for m in ('ours', 'paper')}
    acc = {m: {k: [] for k in ('oa', 'us', 'fused', 'fused_corr', 'nees_f', 'nees_c',
                               'nees_o', 'nees_u', 'mod')} for m in ests}
    first = {}
    for rep in range(repeats):
        b = Simulator(scene, seed=scene.seed + rep).run()
        hit = b.hit
        for m, est in ests.items():
            p = process(b, est)
            a = acc[m]
            for key, x, ok in (('oa', p.x_o, p.found_o), ('us', p.x_u, p.found_u),
                               ('fused', p.x_f, p.mod_f > 0), ('fused_corr', p.x_c, p.mod_f > 0)):
                a[key].append(scene.distance_to_surface(x[ok]))
            for key, x, cov, ok in (('nees_f', p.x_f, p.cov_f, p.mod_f > 0),
                                    ('nees_c', p.x_c, p.cov_c, p.mod_f > 0),
                                    ('nees_o', p.x_o, p.cov_o, p.found_o),
                                    ('nees_u', p.x_u, p.cov_u, p.found_u)):
                ok = ok & hit
                a[key].append(nees(x[ok], cov[ok], b.surface_point[ok]))
            a['mod'].append(p.mod_f)
            if rep == 0:
                first[m] = {k: scene.distance_to_surface(x[ok]) for k, x, ok in (
                    ('oa', p.x_o, p.found_o), ('us', p.x_u, p.found_u),
                    ('fused', p.x_f, p.mod_f > 0))}
    res = {m: {k: np.concatenate(v) for k, v in a.items()} for m, a in acc.items()}
    return {'all': res, 'first': first, 'n': scene.n_points}


def _ms(e: np.ndarray) -> str:
    return f'{1e3 * e.mean():.3f} +- {1e3 * e.std():.3f}' if e.size else '   n/a'


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--scene', default='aluminum_slot')
    ap.add_argument('--repeats', type=int, default=20)
    a = ap.parse_args(argv)
    r = run(a.scene, a.repeats)
    res, first = r['all'], r['first']
    print(f'Table I on {a.scene} (N = {r["n"]}), contour error [mm], mean +- std')
    print(f'{"modality":10s} | {"paper Table I":14s} | {"ours (1st bag)":16s} | '
          f'{"paper method (1st bag)":22s} | {"ours (" + str(a.repeats) + " seeds)":18s} | '
          f'paper method ({a.repeats} seeds)')
    for k in ('oa', 'us', 'fused'):
        pm = PAPER[k]
        print(f'{k:10s} | {pm[0]:.2f} +- {pm[1]:.2f}   | {_ms(first["ours"][k]):16s} | '
              f'{_ms(first["paper"][k]):22s} | {_ms(res["ours"][k]):18s} | '
              f'{_ms(res["paper"][k])}')
    print(f'{"fused+xcov":10s} | {"":14s} | {"":16s} | {"":22s} | '
          f'{_ms(res["ours"]["fused_corr"]):18s} | {_ms(res["paper"]["fused_corr"])}')
    for m in ('ours', 'paper'):
        mod = res[m]['mod']
        print(f'{m}: modality counts (0 none, 1 OA, 2 US, 3 fused): '
              f'{np.bincount(mod, minlength=4).tolist()}')
    ours_f, pap_f = res['ours']['fused'].mean(), res['paper']['fused'].mean()
    print(f'fused mean, ours vs paper method: {1e3 * ours_f:.4f} vs {1e3 * pap_f:.4f} mm '
          f'({100 * (1 - ours_f / pap_f):+.1f} % reduction)')
    print('NEES (3 DoF), mean over points, with the 95 % interval for a consistent estimator')
    for m in ('ours', 'paper'):
        for key, label in (('nees_o', 'OA'), ('nees_u', 'US'), ('nees_f', 'fused eq.5-6'),
                           ('nees_c', 'fused +xcov')):
            v = res[m][key]
            lo, hi = nees_interval(v.size)
            flag = 'consistent' if lo <= v.mean() <= hi else 'INCONSISTENT'
            print(f'  {m:5s} {label:13s} n={v.size:4d} mean {v.mean():7.2f} median '
                  f'{np.median(v):6.2f}  [{lo:.2f}, {hi:.2f}] {flag}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
