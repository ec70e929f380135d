"""Map building cost against the number of scan points: LNF + MBS + SVM and the GP contour.

    python bench/bench_msm.py [--quick] [--json OUT]

* ``msm``: ``dmdsm_msm.mbs.msm_labels(x, A, x_extra, MBSConfig())`` (default configuration:
  CLARA above 400 points) for N = 100 ... 10 000 scan points on the half-filled water bottle
  (turntable rings, 0.1 mm position noise), BOSS-like distributions A (2 classes, water below
  90 mm, 15 % of the points confidently wrong) and 3 N interpolated extra points (what the
  contour's ``per_gap = 3`` gives), with a per-step breakdown (LNF, cost + PAM/CLARA + bisecting
  stages, SVM, eq. 13 labelling). ``msm_5k_s`` is the N = 5000 time.
* Peers: exact PAM on the full N x N cost matrix (``pam_max_n`` above N) where cheap, with the
  objective of the initial clustering CLARA vs PAM; and PAM vs a brute-force search of every
  medoid pair on a small set (is PAM at the optimum?).
* ``boss``: the per-pulse BOSS classification the msm node does for every RawScan.
* ``contour``: ``ContourModel.compute()`` (GP implicit surface + interpolation + projection)
  against N; exact GP up to ``max_exact`` = 600 training points (200 scan points), local GPs
  beyond.

One BLAS/OpenMP thread (the node shares two cores with five other processes).
"""

from __future__ import annotations

import itertools
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_util import (  # noqa: E402
    arg_parser,
    best_of,
    median_of,
    say,
    simulated_batch,
    single_core,
    write_fragment,
)

single_core()

import numpy as np  # noqa: E402

TARGET_5K_S = 0.5
WATER_Z = 0.09
SLOW_S = 20.0  # stop growing N once one size took this long


def bottle_points(n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                   np.ndarray]:
    """Scan points on the bottle (r = 33 mm, rings between 30 and 170 mm): positions (n, 3)
    [m] with 0.1 mm noise, ring index, seq, inward beam direction (n, 3)."""
    rng = np.random.default_rng(seed)
    rings = max(1, min(40, n // 250))
    ring = np.arange(n) % rings
    k = np.arange(n) // rings
    per = np.bincount(ring)
    ang = 2 * np.pi * k / per[ring]
    z = 0.03 + 0.14 * ring / max(1, rings - 1)
    x = np.column_stack([0.033 * np.cos(ang), 0.033 * np.sin(ang), z])
    x += rng.normal(0.0, 1e-4, x.shape)
    v = -np.column_stack([np.cos(ang), np.sin(ang), np.zeros(n)])
    order = np.lexsort((k, ring))
    return x[order], ring[order], np.arange(n), v[order]


def distributions(x: np.ndarray, seed: int = 2, wrong: float = 0.15) -> np.ndarray:
    """BOSS-like A (n, 2): the true class (water below 90 mm) at 0.6-0.95, a fraction
    ``wrong`` of points confidently wrong."""
    rng = np.random.default_rng(seed)
    truth = (x[:, 2] < WATER_Z).astype(int)
    lab = np.where(rng.random(len(x)) < wrong, 1 - truth, truth)
    p = rng.uniform(0.6, 0.95, len(x))
    A = np.empty((len(x), 2))
    A[np.arange(len(x)), lab] = p
    A[np.arange(len(x)), 1 - lab] = 1 - p
    return A


def extra_points(x: np.ndarray, per: int = 3) -> np.ndarray:
    """``per`` points between consecutive scan points (chord points)."""
    f = (np.arange(per) + 1.0) / (per + 1.0)
    a, b = x[:-1], x[1:]
    return (a[:, None, :] * (1 - f)[None, :, None] + b[:, None, :] * f[None, :, None]
            ).reshape(-1, 3)


def msm_breakdown(x: np.ndarray, A: np.ndarray, extra: np.ndarray, cfg) -> dict[str, float]:
    """Wall time [s] of each step of msm_labels (same calls, same order)."""
    from dmdsm_msm.lnf import lnf
    from dmdsm_msm.mbs import (
        assign_labels,
        cost_block,
        cost_matrix,
        find_bccs,
        fit_boundaries,
        restore_mask,
        svm_weights,
    )

    out = {}
    t = time.perf_counter()
    A_hat = lnf(x, A, cfg.lnf_n, cfg.lnf_scale, cfg.lnf_rule, cfg.lnf_beta)
    out['lnf'] = time.perf_counter() - t
    t = time.perf_counter()
    if cfg.pam_max_n < len(x):
        C = cost_block(x, A_hat, cfg.lam, cfg.dist_scale)
    else:
        C = cost_matrix(x, A_hat, cfg.lam, cfg.dist_scale)
    _, _, final = find_bccs(C, np.argmax(A_hat, axis=1), cfg.k_c, cfg.k_s, cfg.pam_max_n,
                            cfg.seed)
    restored = restore_mask(A, final, cfg.restore_min)
    A_hat[restored] = A[restored]
    out['mbs_pam'] = time.perf_counter() - t
    t = time.perf_counter()
    l11 = np.argmax(A_hat, axis=1)
    planes = fit_boundaries(x, l11, cfg.svm_c, cfg.svm_loss, cfg.svm_trim,
                            svm_weights(A_hat, cfg.svm_weight))
    out['svm'] = time.perf_counter() - t
    t = time.perf_counter()
    assign_labels(x, x, l11, planes)
    assign_labels(extra, x, l11, planes)
    out['eq13_labels'] = time.perf_counter() - t
    return out


def pam_peers(sizes: list[int], cfg) -> list[dict]:
    """CLARA (default) vs exact PAM on the full cost matrix: time and objective of the
    initial k_c clustering."""
    from dmdsm_msm.lnf import lnf
    from dmdsm_msm.mbs import cost_block
    from dmdsm_msm.pam import clara, pam

    rows = []
    for n in sizes:
        x, _, _, _ = bottle_points(n)
        A_hat = lnf(x, distributions(x), cfg.lnf_n, cfg.lnf_scale, cfg.lnf_rule,
                    cfg.lnf_beta)
        f = cost_block(x, A_hat, cfg.lam, cfg.dist_scale)
        allp = np.arange(n)
        t = time.perf_counter()
        D = f(allp, allp)
        t_matrix = time.perf_counter() - t
        t = time.perf_counter()
        full = pam(D, cfg.k_c)
        t_pam = time.perf_counter() - t
        t = time.perf_counter()
        cl = clara(f, n, cfg.k_c, seed=cfg.seed)
        t_clara = time.perf_counter() - t
        rows.append({'n': n, 'pam_full_s': t_matrix + t_pam, 'pam_matrix_s': t_matrix,
                     'clara_s': t_clara, 'pam_cost': full.cost, 'clara_cost': cl.cost,
                     'clara_over_pam_cost': cl.cost / full.cost})
        say(f'  pam peer n={n:5d}: full PAM {t_matrix + t_pam:7.3f} s, CLARA {t_clara:7.3f} s, '
            f'cost ratio {cl.cost / full.cost:.4f}')
        del D
    return rows


def brute_force_peer(n: int = 60, k: int = 2) -> dict:
    """PAM vs exhaustive search over every k-subset of medoids on a small set."""
    from dmdsm_msm.mbs import cost_matrix
    from dmdsm_msm.pam import pam

    x, _, _, _ = bottle_points(n, seed=5)
    D = cost_matrix(x, distributions(x, seed=6), 1.0, 0.005)
    t = time.perf_counter()
    res = pam(D, k)
    t_pam = time.perf_counter() - t
    t = time.perf_counter()
    best = min(float(D[:, list(m)].min(axis=1).sum()) for m in itertools.combinations(range(n), k))
    t_bf = time.perf_counter() - t
    return {'n': n, 'k': k, 'pam_s': t_pam, 'brute_force_s': t_bf, 'pam_cost': res.cost,
            'optimum_cost': best, 'pam_at_optimum': bool(abs(res.cost - best) <= 1e-9 * best)}


def boss_rate(quick: bool) -> dict:
    """Pulses/s of the msm node's per-pulse BOSS classification (water_bottle model)."""
    from dmdsm_msm.model_io import load_model
    from dmdsm_msm.stage import MSMStage, resolve_model

    stage = MSMStage(load_model(resolve_model('water_bottle')))
    batch = simulated_batch(1000, log=say)
    v = batch.voltage[:128 if quick else 512]
    t = best_of(lambda: [stage.classify(v[i:i + 256]) for i in range(0, len(v), 256)],
                2 if quick else 3)
    return {'pulses_per_s': len(v) / t, 'n': len(v), 'batch': 256}


def contour_curve(sizes: list[int]) -> list[dict]:
    """ContourModel.compute() time against N (default fusion parameters)."""
    from dmdsm_common.params import resolve_table
    from dmdsm_fusion.contour import ContourModel
    from dmdsm_fusion.params import TABLE, contour_config

    cfg = contour_config(resolve_table(TABLE))
    rows = []
    for n in sizes:
        x, ring, seq, v = bottle_points(n)
        cov = np.tile(np.diag([1e-8, 1e-8, 1e-8]), (n, 1, 1))
        model = ContourModel(cfg)
        model.add(x, cov, ring, seq, direction=v)
        t = time.perf_counter()
        c = model.compute()
        dt = time.perf_counter() - t
        rows.append({'n': n, 's': dt, 'points_out': len(c), 'exact': 3 * n <= cfg.max_exact})
        say(f'  contour n={n:5d}: {dt:7.3f} s ({len(c)} points, '
            f"{'exact' if 3 * n <= cfg.max_exact else 'local'} GP)")
        if dt > SLOW_S:
            say(f'  contour: stopping the curve ({dt:.0f} s > {SLOW_S:.0f} s)')
            break
    return rows


def main() -> int:
    args = arg_parser(__doc__).parse_args()
    from dmdsm_msm.mbs import MBSConfig, msm_labels

    cfg = MBSConfig()
    sizes = [100, 300, 1000, 5000] if args.quick else [100, 300, 1000, 2000, 3000, 5000, 10000]
    curve = []
    for n in sizes:
        x, _, _, _ = bottle_points(n)
        A = distributions(x)
        extra = extra_points(x)
        t = median_of(lambda x=x, A=A, extra=extra: msm_labels(x, A, extra, cfg),
                      1 if (args.quick or n > 5000) else 3)
        parts = msm_breakdown(x, A, extra, cfg)
        res = msm_labels(x, A, extra, cfg)
        truth = (x[:, 2] < WATER_Z).astype(int)
        row = {'n': n, 's': t, 'breakdown_s': parts, 'n_extra': len(extra),
               'tpr_initial': float(np.mean(np.argmax(A, axis=1) == truth)),
               'tpr_final': float(np.mean(res.labels == truth))}
        curve.append(row)
        say(f'  msm n={n:5d}: {t:7.3f} s  ' + '  '.join(f'{k} {v:.3f}' for k, v in parts.items())
            + f"  TPR {row['tpr_initial']:.2f} -> {row['tpr_final']:.2f}")
    out: dict = {'msm_curve': curve,
                 'msm_5k_s': next(r['s'] for r in curve if r['n'] == 5000),
                 'targets': {'msm_5k_s': f'<= {TARGET_5K_S}'}}
    out['pam_peers'] = pam_peers([100, 300, 1000] if args.quick else [100, 300, 1000, 2000],
                                 cfg)
    out['pam_brute_force'] = brute_force_peer(40 if args.quick else 60)
    say(f"  brute force: {out['pam_brute_force']}")
    out['boss'] = boss_rate(args.quick)
    say(f"  BOSS classify: {out['boss']['pulses_per_s']:.0f} pulses/s")
    out['contour_curve'] = contour_curve([100, 200, 300, 1000] if args.quick
                                         else [100, 200, 300, 1000, 2000, 5000, 10000])
    write_fragment(args.json, out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
