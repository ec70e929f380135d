"""Training scenes, training sets and the shipped models (needs dmdsm_driver's simulator)."""

from pathlib import Path

import numpy as np
import pytest

import dmdsm_driver.scene as scene_mod  # noqa: E402 - a dependency, never a skip
from dmdsm_msm.boss import BOSSClassifier
from dmdsm_msm.ensemble import BOSSEnsemble
from dmdsm_msm.model_io import load_model
from dmdsm_msm.train import (
    DEFAULT_PARAMS,
    ENSEMBLE_WINDOWS,
    LABEL_SETS,
    PARAM_GRID,
    TrainingSet,
    fit_classifier,
    select_params,
    simulate_training_set,
    training_scenes,
)

CONFIG = Path(__file__).resolve().parent.parent / 'config'


@pytest.mark.parametrize('label_set', LABEL_SETS)
def test_training_scenes_match_fixture_classes_and_differ(label_set):
    fixture = scene_mod.load_scene(scene_mod.scene_path(label_set))
    for p in training_scenes(label_set):
        sc = scene_mod.load_scene(p)
        assert sc.class_names == fixture.class_names
        assert sc.seed != fixture.seed
        assert p.read_text() != scene_mod.scene_path(label_set).read_text()


@pytest.mark.parametrize('label_set', LABEL_SETS)
def test_shipped_model_loads_with_fixture_classes(label_set):
    fixture = scene_mod.load_scene(scene_mod.scene_path(label_set))
    clf = load_model(CONFIG / f'{label_set}.model.npz')
    assert clf.class_names_ == fixture.class_names
    assert clf.metadata_['label_set'] == label_set
    assert all(n.startswith(label_set + '_') for n in clf.metadata_['training_scenes'])


def test_training_set_and_fit_on_simulated_pulses():
    ts = simulate_training_set(training_scenes('wire_cutter')[:1], repeats=1)
    assert ts.voltage.shape[0] == ts.y.size and ts.voltage.shape[1] == 4096
    assert ts.class_names == ['steel', 'rubber']
    clf = fit_classifier(ts.voltage, ts.y, ts.class_names)
    assert isinstance(clf, BOSSEnsemble) and clf.class_names_ == ts.class_names
    single = fit_classifier(ts.voltage, ts.y, ts.class_names, window_sizes=())
    assert isinstance(single, BOSSClassifier) and single.window_size == 32
    P = clf.predict_proba(ts.voltage[:10])
    np.testing.assert_allclose(P.sum(axis=1), 1.0)
    assert (clf.predict(ts.voltage) == ts.y).mean() > 0.8  # training fit, sanity only
    with pytest.raises(ValueError, match='every class'):
        fit_classifier(ts.voltage[ts.y == 0], ts.y[ts.y == 0], ts.class_names)


def test_select_params_cross_scene():
    ts = simulate_training_set(training_scenes('wire_cutter'), repeats=1)
    grid = [dict(level_bins=4), {}]
    best, scores = select_params(ts, grid)
    assert len(scores) == 2 and all(0.0 <= s <= 1.0 for s in scores)
    assert best == grid[int(np.argmax(scores))]  # ties -> first candidate
    one = ts.source == ts.source[0]
    single = TrainingSet(ts.voltage[one], ts.y[one], ts.class_names, ts.source[one])
    assert select_params(single, grid) == (grid[0], [])


@pytest.mark.parametrize('label_set', LABEL_SETS)
def test_shipped_model_records_its_selection(label_set):
    clf = load_model(CONFIG / f'{label_set}.model.npz')
    sel = clf.metadata_['selected_params']
    assert sel in [dict(p) for p in PARAM_GRID]
    # shipped models are BOSS ensembles over ENSEMBLE_WINDOWS with the selected view
    assert isinstance(clf, BOSSEnsemble)
    assert clf.window_sizes == ENSEMBLE_WINDOWS == tuple(clf.metadata_['window_sizes'])
    for m, w in zip(clf.estimators_, ENSEMBLE_WINDOWS):
        params = m.get_params()
        assert params['window_size'] == w
        assert all(params[k] == v for k, v in {**DEFAULT_PARAMS, **sel}.items()
                   if k != 'window_size')
