"""BOSSEnsemble: the members' mean, computed from views shared between them."""

import numpy as np
import pytest
from sklearn.base import clone

from dmdsm_msm.boss import BOSSClassifier
from dmdsm_msm.ensemble import BOSSEnsemble

BASE = dict(segments=[(0, 150), (150, 300)], spectrum=True, n_fft=256, n_freq=100,
            word_size=4, method='knn', n_neighbors=3)


def _data(seed=0, n=45):
    rng = np.random.default_rng(seed)
    t = np.arange(300)
    X = np.array([np.sin(2 * np.pi * (0.03 + 0.02 * (i % 3)) * t + rng.uniform(0, 6))
                  + 0.3 * rng.standard_normal(300) for i in range(n)])
    return X, np.arange(n) % 3


def test_mean_of_members_fitted_alone():
    X, y = _data()
    ens = BOSSEnsemble(window_sizes=(12, 16, 24), base_params=BASE).fit(X, y)
    Xt, _ = _data(1, 30)
    alone = [BOSSClassifier(**BASE, window_size=w).fit(X, y).predict_proba(Xt)
             for w in (12, 16, 24)]
    P = ens.predict_proba(Xt)
    np.testing.assert_array_equal(P, np.mean(alone, axis=0))
    assert [m.window_size for m in ens.estimators_] == [12, 16, 24]
    np.testing.assert_allclose(P.sum(axis=1), 1.0)
    assert P.min() >= 1e-3 / 3
    # the mean is finer than one member's kNN steps of 1 / (k + H) ...
    assert np.unique(np.round(P * 6 * 3)).size > np.unique(np.round(alone[0] * 6)).size
    np.testing.assert_array_equal(ens.predict(Xt), ens.classes_[P.argmax(axis=1)])


def test_one_window_is_the_single_model():
    X, y = _data()
    Xt, _ = _data(2, 20)
    one = BOSSEnsemble(window_sizes=(16,), base_params={**BASE, 'window_size': 99}).fit(X, y)
    single = BOSSClassifier(**BASE, window_size=16).fit(X, y)
    np.testing.assert_array_equal(one.predict_proba(Xt), single.predict_proba(Xt))


def test_clone_and_params():
    ens = BOSSEnsemble(window_sizes=(12, 16), base_params=BASE)
    c = clone(ens)
    assert c.get_params() == ens.get_params() and not hasattr(c, 'estimators_')
    X, y = _data()
    np.testing.assert_array_equal(c.fit(X, y).predict_proba(X), ens.fit(X, y).predict_proba(X))


@pytest.mark.parametrize('ws', [(), (16, 16), (0, 16)])
def test_bad_windows_rejected(ws):
    X, y = _data()
    with pytest.raises(ValueError, match='window_sizes'):
        BOSSEnsemble(window_sizes=ws, base_params=BASE).fit(X, y)


def test_window_shorter_than_word_rejected():
    X, y = _data()
    with pytest.raises(ValueError, match='window_size must be'):
        BOSSEnsemble(window_sizes=(2, 16), base_params=BASE).fit(X, y)
