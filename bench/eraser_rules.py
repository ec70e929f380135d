"""Rules that would keep the eraser bag's edge point, scored on the training scenes.

    source scripts/env.sh && python bench/eraser_rules.py [--seeds 8] [--fixtures]
        [--protocol cross|copies] [--only 'shipped,lnf gated: less sure -> own a_i']
        [--paired 'eq. 8 average,shipped'] [--first-seed 24]

Not in ``make bench``; the table of docs/msm.md ("Twelfth session"). The eraser bag's one
LNF + MBS miss is a scan point whose own a_i is right and which LNF moves across a medium
boundary. Each rule below changes one step of ``dmdsm_msm.mbs.msm_labels`` (LNF's scale,
LNF's weights, which points MBS restores, the SVM's slack weights) and is scored like
``bench/tune_mbs.py``'s candidates: the cross-scene cases (the other training scene's model,
fresh simulations, truth positions + 0.1 mm noise), mean TPR of initial / LNF / MBS /
LNF + MBS and the cases where LNF + MBS is below an ablation. ``--fixtures`` also scores
the six fixture bags' own initial a_i (``dmdsm process``' pipeline; evaluation only: no rule
here is chosen on them).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))
import tune_mbs  # noqa: E402

from dmdsm_msm import lnf as lnf_mod  # noqa: E402
from dmdsm_msm.mbs import (  # noqa: E402
    MBSConfig,
    assign_labels,
    cost_matrix,
    find_bccs,
    fit_boundaries,
    restore_mask,
    svm_weights,
)

FIXTURES = ('coke_bottle', 'water_bottle', 'multi_material_blocks', 'wire_cutter',
            'conditioner_bottle', 'eraser')


def bilateral_lnf(x: np.ndarray, A: np.ndarray, n: int, tau: float) -> np.ndarray:
    """LNF with each neighbour's weight times exp(-KL(a_p || a_q) / tau) (p = the point)."""
    k = int(min(n, x.shape[0] - 1)) + 1
    from scipy.spatial import cKDTree
    d, idx = cKDTree(x).query(x, k=k)
    d, idx = d.reshape(len(x), k), idx.reshape(len(x), k)
    P = np.maximum(A, 1e-6)
    P = P / P.sum(axis=1, keepdims=True)
    kl = np.sum(P[:, None, :] * (np.log(P[:, None, :]) - np.log(P[idx])), axis=2)
    w = lnf_mod.lnf_weights(d, lnf_mod.median_spacing(x) or 1e-3) * np.exp(-kl / tau)
    out = np.einsum('nk,nkh->nh', w, A[idx])
    return out / out.sum(axis=1, keepdims=True)


def labels(x: np.ndarray, A: np.ndarray, use_lnf: bool, use_mbs: bool, *, n: int | None = None,
           scale: float = 1.0, tau: float | None = None, restore_flipped: float | None = None,
           raw_bccs: bool = False, gate: str | None = None, rule: str | None = None,
           beta: float | None = None) -> np.ndarray:
    """``msm_labels`` (scan points only, N <= pam_max_n) with one step changed: LNF's
    neighbours ``n`` and scale (x the median spacing), bilateral LNF (``tau``), BCCs from
    the raw and the filtered labels (``raw_bccs``), and restoring the members of an
    *initial* BCC that LNF flipped whose own top a_i >= ``restore_flipped`` instead of the
    shipped gated restore; ``gate``: keep a point's own a_i where LNF made it less sure (its
    top probability fell: 'any'), or only where it also changed the label ('flipped');
    ``rule`` / ``beta``: LNF's combination rule and prior exponent (default: the shipped)."""
    cfg = MBSConfig() if n is None else MBSConfig(lnf_n=n)
    rule = cfg.lnf_rule if rule is None else rule
    beta = cfg.lnf_beta if beta is None else beta
    if not use_lnf:
        A_hat = A.copy()
    elif tau is not None:
        A_hat = bilateral_lnf(x, A, cfg.lnf_n, tau)
    else:
        A_hat = lnf_mod.lnf(x, A, cfg.lnf_n, scale * (lnf_mod.median_spacing(x) or 1e-3),
                            rule, beta)
    if use_lnf and gate is not None:
        keep = A_hat.max(axis=1) < A.max(axis=1)
        if gate == 'flipped':
            keep &= np.argmax(A_hat, axis=1) != np.argmax(A, axis=1)
        A_hat[keep] = A[keep]
    if use_mbs:
        top = np.argmax(A_hat, axis=1)
        code = top * A.shape[1] + np.argmax(A, axis=1) if raw_bccs else top
        _, initial, final = find_bccs(cost_matrix(x, A_hat, cfg.lam, cfg.dist_scale), code,
                                      cfg.k_c, cfg.k_s, cfg.pam_max_n, cfg.seed)
        if restore_flipped is None:
            restored = restore_mask(A, final, cfg.restore_min)
        else:
            restored = (restore_mask(A, initial, restore_flipped)
                        & (np.argmax(A, axis=1) != top))
        A_hat[restored] = A[restored]
    l11 = np.argmax(A_hat, axis=1).astype(np.int64)
    planes = fit_boundaries(x, l11, cfg.svm_c, cfg.svm_loss, cfg.svm_trim,
                            svm_weights(A_hat, cfg.svm_weight))
    return assign_labels(x, x, l11, planes)


# Rules before 'product lnf' are changes of eq. 8's average LNF (the shipped rule until the
# fifteenth session, now 'eq. 8 average'); 'shipped' is MBSConfig() as it is.
_AVG = {'rule': 'average'}
RULES: dict[str, dict] = {
    'shipped': {},
    'eq. 8 average': _AVG,
    **{f'lnf scale {f}x': {'scale': f, **_AVG} for f in (0.5, 0.6, 0.7, 0.8)},
    **{f'lnf n {n} scale {f}x': {'n': n, 'scale': f, **_AVG} for n in (3, 4)
       for f in (0.5, 0.6, 0.7, 0.8, 1.0)},
    **{f'bilateral tau {t}': {'tau': t} for t in (0.25, 0.5, 1.0, 2.0)},
    **{f'raw+filtered bccs, restore flipped >= {g}': {'raw_bccs': True, 'restore_flipped': g,
                                                      **_AVG}
       for g in (0.0, 0.4, 0.5)},
    **{f'filtered bccs, restore flipped >= {g}': {'restore_flipped': g, **_AVG}
       for g in (0.0, 0.4)},
    **{f'product lnf n {n} beta {b}': {'n': n, 'beta': b, 'rule': 'product'} for n in (2, 3, 4)
       for b in (0.5, 1.0, 2.0)},
    'lnf gated: less sure -> own a_i': {'gate': 'any', **_AVG},
    'lnf gated: less sure and flipped -> own a_i': {'gate': 'flipped', **_AVG},
}


def score(A: np.ndarray, y: np.ndarray, x: np.ndarray, rule: dict) -> list[float]:
    r = [float(np.mean(A.argmax(axis=1) == y))]
    for lnf_on, mbs_on in tune_mbs.VARIANTS.values():
        r.append(float(np.mean(labels(x, A, lnf_on, mbs_on, **rule) == y)))
    return r


def fixture_cases() -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """(name, A, truth, x) of each fixture bag, in scan order (``dmdsm process``' stages)."""
    from dmdsm_bringup import pipeline

    out = []
    for name in FIXTURES:
        r = pipeline.run(ROOT.parent / 'bags' / name)
        order = np.argsort(r.fused_rows['seq'], kind='stable')
        f = r.fused_rows[order]
        out.append((name, r.probs[order], pipeline.true_labels(r)[order],
                    np.stack([f['x'], f['y'], f['z']], axis=1).astype(np.float64)))
    return out


def paired(data: list, rule_a: dict, rule_b: dict, title: str, protocol: str,
           seeds: int) -> None:
    """Print B - A on LNF + MBS TPR, paired by case, with three units of independence.

    ``tune_mbs.cases`` yields, per label set, scene and seed, one simulation scored at two
    spacings (every point, every 5th): consecutive pairs of cases, ``seeds`` simulations per
    scene. Simulations of one scene share its model and geometry, so the scene is the honest
    unit for "does B generalise": its sign count is printed beside the per-simulation
    Wilcoxon test and a bootstrap over simulations.
    """
    from scipy.stats import wilcoxon

    sa = np.asarray([score(A, y, x, rule_a) for _, A, y, x in data])
    sb = np.asarray([score(A, y, x, rule_b) for _, A, y, x in data])
    d = 100 * (sb[:, 3] - sa[:, 3])
    sims = d.reshape(-1, 2).mean(axis=1)
    sets = [c[0] for c in data][::2]
    print(f'{title}, {protocol}: {len(d)} cases, {len(sims)} simulations')
    print(f'  LNF + MBS mean difference {d.mean():+.3f} points; cases B better / worse / same: '
          f'{int((d > 0).sum())} / {int((d < 0).sum())} / {int((d == 0).sum())}')
    below_a, below_b = tune_mbs.below_mask(sa), tune_mbs.below_mask(sb)
    print(f'  below an ablation: A {int(below_a.sum())}, B {int(below_b.sum())} '
          f'(only A {int((below_a & ~below_b).sum())}, only B {int((below_b & ~below_a).sum())})')
    rng = np.random.default_rng(0)
    boot = sims[rng.integers(0, len(sims), (10_000, len(sims)))].mean(axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    nz = sims[sims != 0]
    p = wilcoxon(nz).pvalue if len(nz) else 1.0
    print(f'  per simulation: 95 % bootstrap interval [{lo:+.3f}, {hi:+.3f}] points, '
          f'Wilcoxon signed-rank p = {p:.3g} ({len(nz)} of {len(sims)} differ)')
    per_scene: dict[str, list[float]] = {}
    first = {}
    for i, (lab, v) in enumerate(zip(sets, sims)):
        first.setdefault(lab, i)
        per_scene.setdefault(f'{lab}#{(i - first[lab]) // seeds}', []).append(float(v))
    means = {k: float(np.mean(v)) for k, v in per_scene.items()}
    print(f'  per scene ({len(means)}): B better / worse / same '
          f'{sum(v > 0 for v in means.values())} / {sum(v < 0 for v in means.values())} / '
          f'{sum(v == 0 for v in means.values())}:  '
          + ', '.join(f'{k} {v:+.2f}' for k, v in means.items()))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, default=8)
    ap.add_argument('--fixtures', action='store_true', help='also score the fixture bags')
    ap.add_argument('--protocol', choices=('cross', 'copies'), default='cross',
                    help="tune_mbs.py's cases: the other scene's model, or copies")
    ap.add_argument('--only', default='', help='comma-separated rule names (default: all)')
    ap.add_argument('--first-seed', type=int, default=0,
                    help='first simulator seed offset (fresh seeds confirm a choice)')
    ap.add_argument('--paired', default='', metavar='A,B',
                    help='compare rule B with rule A case by case (paired statistics)')
    a = ap.parse_args(argv)
    warnings.filterwarnings('ignore', module='sklearn')
    data = tune_mbs.cases(a.seeds, a.protocol, a.first_seed)
    if a.paired:
        ra, rb = a.paired.split(',')
        paired(data, RULES[ra], RULES[rb], f'{rb} - {ra}', a.protocol, a.seeds)
        return
    rules = ({n: RULES[n] for n in a.only.split(',') if n} if a.only else RULES)
    fixtures = fixture_cases() if a.fixtures else []
    print(f'{len(data)} {a.protocol} cases; columns: initial lnf mbs lnf_mbs below'
          + ('; fixtures LNF + MBS: ' + ' / '.join(FIXTURES) if fixtures else ''))
    for name, rule in rules.items():
        rows = np.asarray([score(A, y, x, rule) for _, A, y, x in data])
        line = (f'{name:42s} ' + ' '.join(f'{v:6.2f}' for v in 100 * rows.mean(axis=0))
                + f' {tune_mbs._below(rows):3d}')
        if fixtures:
            line += '  ' + ' / '.join(f'{100 * score(A, y, x, rule)[3]:.0f}'
                                      for _, A, y, x in fixtures)
        print(line, flush=True)


if __name__ == '__main__':
    main()
