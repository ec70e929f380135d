"""Choose the LNF / MBS / SVM defaults on the training scenes (never on the fixtures).

    PYTHONPATH=src/dmdsm_msm:src/dmdsm_driver .venv/bin/python bench/tune_mbs.py [--seeds 3]

Protocol (docs/msm.md, "Parameters chosen on the training scenes"): for every label set with
two training scenes, a model like the label set's shipped one (``sklearn.base.clone``: the
same view and BOSS ensemble windows) is fitted on one scene's training pulses and applied
to fresh simulations (other seeds) of the other scene; positions are the simulator's true
surface points + N(0, (0.1 mm)^2) noise; every scan point and every 5th point (fixture-like
spacing).  ``--protocol copies`` instead applies each label
set's shipped model (fitted on all its training scenes) to fresh simulations of those scenes,
whose initial TPR lies in the fixtures' range.  Printed: mean TPR of initial / LNF / MBS /
LNF + MBS per candidate configuration, and in how many cases LNF + MBS is below an ablation.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np
from sklearn.base import clone

ROOT = Path(__file__).resolve().parent.parent
for pkg in ('dmdsm_msm', 'dmdsm_driver'):
    if str(ROOT / 'src' / pkg) not in sys.path:
        sys.path.insert(0, str(ROOT / 'src' / pkg))

from dmdsm_driver.scene import load_scene  # noqa: E402
from dmdsm_driver.simulator import Simulator  # noqa: E402
from dmdsm_msm.mbs import MBSConfig, msm_labels  # noqa: E402
from dmdsm_msm.model_io import load_model  # noqa: E402
from dmdsm_msm.train import LABEL_SETS, simulate_training_set, training_scenes  # noqa: E402

# Overrides of MBSConfig(); 'default' = as shipped. Since the fifteenth session the shipped
# LNF is the product rule, so each candidate runs on it unless it sets lnf_rule; the tables
# of earlier sessions in docs/msm.md were measured on eq. 8's average.
CANDIDATES: dict[str, dict] = {
    'default': {},
    'lnf average (eq. 8)': dict(lnf_rule='average'),
    'paper restore, unweighted': dict(restore_min=0.0, svm_weight='none'),
    'trim0 C10 paper': dict(restore_min=0.0, svm_weight='none', svm_trim=0, svm_c=10.0),
    'trim3 C100 paper': dict(restore_min=0.0, svm_weight='none', svm_c=100.0),
    'paper restore, weighted': dict(restore_min=0.0),
    'restore 0.6': dict(restore_min=0.6),
    'restore 0.7': dict(restore_min=0.7),
    'restore 0.74': dict(restore_min=0.74),
    'restore 0.8, unweighted': dict(svm_weight='none'),
    'restore 0.9 (never)': dict(restore_min=0.9),
    'weighted C100': dict(svm_c=100.0),
    'lnf n1': dict(lnf_n=1),
    'lnf n2': dict(lnf_n=2),
    'lnf n2 restore 0.7': dict(lnf_n=2, restore_min=0.7),
    'lnf n2 k_s 3': dict(lnf_n=2, k_s=3),
    'lnf n3': dict(lnf_n=3),
    'lnf n6': dict(lnf_n=6),
    'k_s 3': dict(k_s=3),
}
VARIANTS = {'lnf': (True, False), 'mbs': (False, True), 'lnf_mbs': (True, True)}


def cases(seeds: int, protocol: str = 'cross', first_seed: int = 0
          ) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """(label set, A, truth, positions) for every held-out scene, seed and spacing.

    Simulator seeds ``scene.seed + 555 + k`` for ``k`` in ``first_seed .. first_seed +
    seeds - 1``: a later ``first_seed`` gives fresh simulations to confirm a choice made on
    the first ones.

    ``cross``: model fitted on the other training scene; ``copies``: the shipped model (fitted
    on all training scenes, seed offsets 0 and 1000) on fresh simulations of each of them.
    """
    out = []
    rng = np.random.default_rng(0)
    for ls in LABEL_SETS:
        paths = training_scenes(ls)
        if protocol == 'cross' and len(paths) < 2:
            continue
        shipped = load_model(ROOT / 'src/dmdsm_msm/config' / f'{ls}.model.npz')
        ts = simulate_training_set(paths, repeats=2) if protocol == 'cross' else None
        for p in paths:
            scene = load_scene(p)
            if ts is None:
                clf = shipped
            else:
                train = ts.source != scene.name
                clf = clone(shipped).fit(ts.voltage[train], ts.y[train])
            for k in range(first_seed, first_seed + seeds):
                b = Simulator(scene, scene.seed + 555 + k).run()
                keep = np.asarray(b.hit, bool)
                A = clf.predict_proba(b.voltage[keep])
                y = b.label[keep].astype(np.int64)
                x = b.surface_point[keep]
                for step in (1, 5):
                    xs = x[::step] + rng.normal(0.0, 1e-4, x[::step].shape)
                    out.append((ls, A[::step], y[::step], xs))
    return out


def below_mask(rows: np.ndarray) -> np.ndarray:
    """Per case (rows: initial, lnf, mbs, lnf_mbs): LNF + MBS is below an ablation."""
    return rows[:, 3] < rows[:, 1:3].max(axis=1) - 1e-12


def _below(rows: np.ndarray) -> int:
    """Cases where LNF + MBS is below an ablation (:func:`below_mask`)."""
    return int(np.sum(below_mask(rows)))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, default=3)
    ap.add_argument('--only', default='', help='comma list of candidate names')
    ap.add_argument('--protocol', choices=['cross', 'copies'], default='cross',
                    help='cross: model from the other training scene; copies: shipped model '
                         'on fresh simulations of its training scenes')
    ap.add_argument('--by-set', action='store_true', help='also print each label set')
    a = ap.parse_args(argv)
    warnings.filterwarnings('ignore', module='sklearn')
    data = cases(a.seeds, a.protocol)
    print(f'{len(data)} cases (label sets x held-out scene x seed x spacing)')
    print(f'{"candidate":12s} {"initial":>8s} {"lnf":>8s} {"mbs":>8s} {"lnf_mbs":>8s} below')
    for name, over in CANDIDATES.items():
        if a.only and name not in a.only.split(','):
            continue
        rows = []
        for _, A, y, x in data:
            r = [float(np.mean(A.argmax(axis=1) == y))]
            for lnf_on, mbs_on in VARIANTS.values():
                cfg = MBSConfig(**{**over, 'use_lnf': lnf_on, 'use_mbs': mbs_on})
                r.append(float(np.mean(msm_labels(x, A, config=cfg).labels == y)))
            rows.append(r)
        m = 100 * np.mean(rows, axis=0)
        rows = np.asarray(rows)
        below = _below(rows)
        print(f'{name:12s} ' + ' '.join(f'{v:8.2f}' for v in m) + f' {below:3d}/{len(rows)}',
              flush=True)
        if a.by_set:
            sets = np.array([d[0] for d in data])
            for ls in dict.fromkeys(sets):
                sub = rows[sets == ls]
                print(f'  {ls:22s} ' + ' '.join(f'{v:8.2f}' for v in 100 * sub.mean(axis=0))
                      + f' {_below(sub):3d}/{len(sub)}', flush=True)


if __name__ == '__main__':
    main()
