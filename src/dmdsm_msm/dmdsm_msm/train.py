"""Training sets from simulated scenes and the shipped BOSS models (no rclpy).

Training scenes live in ``dmdsm_msm/training_scenes/<label set>_<letter>.yaml``: the objects
and materials of a fixture scene placed and scanned differently (other fill levels, stand-
offs, block orders, scan lines) with other seeds.  The fixture scenes themselves
(``dmdsm_driver/scenes``) are never used for training or tuning.

A model is trained with ``y`` = label index into the scene's class list (the same order as
the fixture's ``classes``), so ``predict_proba`` column h is ``class_names[h]``.

    python -m dmdsm_msm.train            # rebuild every config/<fixture>.model.npz

Each label set's view is chosen among ``PARAM_GRID`` by cross-scene validation on its
training scenes (:func:`select_params`); the choice is recorded in the model's metadata.
A model is a BOSS ensemble over the window lengths ``ENSEMBLE_WINDOWS``
(:class:`dmdsm_msm.ensemble.BOSSEnsemble`); ``window_sizes=()`` fits a single BOSS model with
the view's own ``window_size`` instead.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .boss import BOSSClassifier
from .ensemble import DEFAULT_WINDOWS, BOSSEnsemble
from .model_io import save_model

__all__ = ['TrainingSet', 'DEFAULT_PARAMS', 'PARAM_GRID', 'ENSEMBLE_WINDOWS', 'LABEL_SETS',
           'select_params', 'make_classifier', 'training_scene_dir', 'training_scenes',
           'simulate_training_set', 'fit_classifier', 'train_label_set', 'main']

# Chosen by cross-scene validation on the training scenes only (docs/msm.md, "view").
# View: log-magnitude spectra (2048-point rfft, first 200 bins = 0-3.9 MHz) of the OA window
# (samples 800-1600) and the US window (1630-3100), raw amplitude (no z-normalisation).
DEFAULT_PARAMS: dict[str, Any] = dict(
    segments=[(800, 1600), (1630, 3100)], spectrum=True, znorm=False, n_fft=2048, n_freq=200,
    decimate=1, window_size=32, word_size=6, n_bins=4, norm_mean=False, drop_sum=False,
    method='knn', n_neighbors=5, alpha=1.0)

# Candidates for the per-label-set model selection (BOSS chooses window and word length per
# data set by validation on the training data, Schaefer 2015 sec. 4): overrides of
# DEFAULT_PARAMS, in preference order (ties -> first).  ``level_bins`` appends a quantised
# per-window level symbol to every SFA word (docs/msm.md, "Level symbol").
# With the ensemble the window lengths are the ensemble's; the third candidate was
# ``window_size=64, word_size=4, level_bins=24`` for single models.
PARAM_GRID: list[dict[str, Any]] = [
    {},
    dict(level_bins=24),
    dict(word_size=4, level_bins=24),
]

# Window lengths of the BOSS ensemble every shipped model is (docs/msm.md, "BOSS ensemble"):
# chosen on the training scenes against the single window 32 and other sets.
ENSEMBLE_WINDOWS: tuple[int, ...] = DEFAULT_WINDOWS

# fixture scene name -> training scenes prefix (one label set each)
LABEL_SETS = ['aluminum_slot', 'water_bottle', 'coke_bottle', 'multi_material_blocks',
              'wire_cutter', 'conditioner_bottle', 'eraser']


@dataclass
class TrainingSet:
    """voltage (n, M) [V]; y (n,) label index into class_names; source (n,) scene name."""

    voltage: np.ndarray
    y: np.ndarray
    class_names: list[str]
    source: np.ndarray


def training_scene_dir() -> Path:
    """Directory of the training scenes (source tree, else the installed share dir)."""
    here = Path(__file__).resolve().parent.parent / 'training_scenes'
    if here.is_dir():
        return here
    from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415
    return Path(get_package_share_directory('dmdsm_msm')) / 'training_scenes'


def training_scenes(label_set: str) -> list[Path]:
    """Training scene files of one label set (``<label_set>_*.yaml``)."""
    paths = sorted(training_scene_dir().glob(f'{label_set}_*.yaml'))
    if not paths:
        raise FileNotFoundError(f'no training scenes for {label_set!r}')
    return paths


def simulate_training_set(paths: list[Path], repeats: int = 1,
                          seed_offset: int = 0) -> TrainingSet:
    """Simulate every scene ``repeats`` times (seed = scene seed + seed_offset + 1000 r).

    All scenes must have the same class list.  Only pulses that hit an object are kept.
    """
    from dmdsm_driver.scene import load_scene  # noqa: PLC0415 (driver is a run-time dep)
    from dmdsm_driver.simulator import Simulator  # noqa: PLC0415

    volts, ys, src = [], [], []
    names: list[str] | None = None
    for p in paths:
        scene = load_scene(p)
        for r in range(repeats):
            b = Simulator(scene, scene.seed + seed_offset + 1000 * r).run()
            if names is None:
                names = list(b.class_names)
            elif list(b.class_names) != names:
                raise ValueError(f'{p}: classes {b.class_names} differ from {names}')
            keep = np.asarray(b.hit, bool)
            volts.append(np.asarray(b.voltage, np.float32)[keep])
            ys.append(np.asarray(b.label, np.int64)[keep])
            src.append(np.full(int(keep.sum()), scene.name))
    assert names is not None
    return TrainingSet(np.concatenate(volts), np.concatenate(ys), names, np.concatenate(src))


def make_classifier(params: dict[str, Any] | None = None,
                    window_sizes: tuple[int, ...] = ENSEMBLE_WINDOWS
                    ) -> BOSSClassifier | BOSSEnsemble:
    """An unfitted classifier: DEFAULT_PARAMS with ``params`` overrides, as a BOSS ensemble
    over ``window_sizes`` (empty: one BOSSClassifier with the params' own window)."""
    full = {**DEFAULT_PARAMS, **(params or {})}
    if not window_sizes:
        return BOSSClassifier(**full)
    return BOSSEnsemble(window_sizes=tuple(window_sizes), base_params=full)


def fit_classifier(voltage: np.ndarray, y: np.ndarray, class_names: list[str],
                   params: dict[str, Any] | None = None,
                   window_sizes: tuple[int, ...] = ENSEMBLE_WINDOWS
                   ) -> BOSSClassifier | BOSSEnsemble:
    """Fit :func:`make_classifier` on pulses (n, M) [V] with y = index into class_names.

    Raises if a class has no training pulse (its probability column would be missing).
    """
    y = np.asarray(y, np.int64)
    counts = np.bincount(y, minlength=len(class_names))
    if counts.size != len(class_names) or np.any(counts == 0):
        raise ValueError(f'every class needs training pulses; counts {counts.tolist()} for '
                         f'{class_names}')
    clf = make_classifier(params, window_sizes).fit(voltage, y)
    clf.class_names_ = list(class_names)
    return clf


def select_params(ts: TrainingSet, grid: list[dict[str, Any]] | None = None,
                  window_sizes: tuple[int, ...] = ENSEMBLE_WINDOWS
                  ) -> tuple[dict[str, Any], list[float]]:
    """Cross-scene model selection: for every candidate in ``grid`` (default PARAM_GRID),
    fit :func:`make_classifier` (``window_sizes`` as shipped) on all training scenes but one,
    test on that one, mean accuracy over the scenes.

    Returns (best overrides, scores); ties -> the first candidate.  With one training scene
    there is nothing to validate on: (grid[0], []).
    """
    grid = PARAM_GRID if grid is None else grid
    scenes = np.unique(ts.source)
    if scenes.size < 2:
        return dict(grid[0]), []
    scores = []
    for p in grid:
        accs = []
        for s in scenes:
            te = ts.source == s
            clf = make_classifier(p, window_sizes).fit(ts.voltage[~te], ts.y[~te])
            accs.append(float(np.mean(clf.predict(ts.voltage[te]) == ts.y[te])))
        scores.append(float(np.mean(accs)))
    return dict(grid[int(np.argmax(scores))]), scores


def train_label_set(label_set: str, out: Path | None = None, repeats: int = 2,
                    params: dict[str, Any] | None = None,
                    window_sizes: tuple[int, ...] = ENSEMBLE_WINDOWS
                    ) -> BOSSClassifier | BOSSEnsemble:
    """Train the model of one label set from its training scenes; optionally save it.

    ``params`` None: the overrides are chosen by :func:`select_params` (cross-scene).
    """
    paths = training_scenes(label_set)
    ts = simulate_training_set(paths, repeats=repeats)
    scores: list[float] = []
    if params is None:
        params, scores = select_params(ts, window_sizes=window_sizes)
    clf = fit_classifier(ts.voltage, ts.y, ts.class_names, params, window_sizes)
    clf.selection_scores_ = scores
    clf.selected_params_ = dict(params)
    if out is not None:
        save_model(out, clf, metadata={
            'label_set': label_set, 'training_scenes': [p.name for p in paths],
            'repeats': repeats, 'n_train': int(ts.y.size), 'selected_params': params,
            'window_sizes': list(window_sizes), 'selection_scores': scores})
    return clf


def main(argv: list[str] | None = None) -> None:
    """Rebuild the shipped models into ``config/``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('label_sets', nargs='*', default=LABEL_SETS)
    ap.add_argument('-o', '--out-dir', type=Path,
                    default=Path(__file__).resolve().parent.parent / 'config')
    ap.add_argument('--repeats', type=int, default=2)
    ap.add_argument('--windows', default=','.join(map(str, ENSEMBLE_WINDOWS)),
                    help='ensemble window lengths, comma-separated; "" = one BOSS model')
    a = ap.parse_args(argv)
    windows = tuple(int(w) for w in a.windows.split(',') if w.strip())
    a.out_dir.mkdir(parents=True, exist_ok=True)
    for ls in a.label_sets:
        path = a.out_dir / f'{ls}.model.npz'
        clf = train_label_set(ls, path, repeats=a.repeats, window_sizes=windows)
        print(f'{path}: classes {clf.class_names_}, windows {list(windows)}, view '
              f'{clf.selected_params_}, cross-scene '
              f'{[round(x, 3) for x in clf.selection_scores_]}', flush=True)


if __name__ == '__main__':
    main()
