"""BOSS ensemble over window lengths (Schaefer 2015, sec. 4), soft voting (no rclpy).

BOSS itself is an ensemble: one BOSS model per window length, each a different resolution of
the same series.  :class:`BOSSEnsemble` fits one :class:`~dmdsm_msm.boss.BOSSClassifier` per
entry of ``window_sizes`` (every other parameter shared) and gives the **mean** of their
``predict_proba``.  Deviation from the paper, stated: Schaefer keeps the members within 92 % of
the best training accuracy and takes the majority label; MBS needs a distribution a_i per
pulse, so every member votes with its probabilities.  With kNN members (k = 5) the mean also
refines a_i from steps of 1/7 (two classes) to steps of 1/21, which the SVM's slack weights
(``dmdsm_msm.mbs.svm_weights``) use.  Measured in docs/msm.md, "BOSS ensemble".

The members see the same views (segments, spectrum, decimation do not depend on the window),
so ``predict_proba`` computes the views once and every member only its words and distances.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.utils.validation import check_is_fitted

from .boss import BOSSClassifier

__all__ = ['BOSSEnsemble', 'DEFAULT_WINDOWS']

DEFAULT_WINDOWS: tuple[int, ...] = (24, 32, 48)


class BOSSEnsemble(ClassifierMixin, BaseEstimator):
    """Soft-voting BOSS ensemble: a_i = mean over w in ``window_sizes`` of BOSS(w).predict_proba.

    Parameters
    ----------
    window_sizes: window lengths of the members [points of the view, e.g. spectrum bins];
        unique, each >= the word size.
    base_params: every other :class:`BOSSClassifier` parameter (a ``window_size`` in it is
        ignored).  None = the BOSSClassifier defaults.

    Fitted: ``estimators_`` (one BOSSClassifier per window, in ``window_sizes`` order),
    ``classes_``, ``n_features_in_``.  ``predict_proba`` rows sum to 1 and every entry is
    >= prob_floor / H, as each member's are.
    """

    def __init__(self, window_sizes: tuple[int, ...] = DEFAULT_WINDOWS,
                 base_params: dict[str, Any] | None = None) -> None:
        self.window_sizes = window_sizes
        self.base_params = base_params

    def _member_params(self) -> list[dict[str, Any]]:
        ws = [int(w) for w in self.window_sizes]
        if not ws or len(set(ws)) != len(ws) or min(ws) < 1:
            raise ValueError(f'window_sizes must be unique positive integers, got '
                             f'{list(self.window_sizes)}')
        base = {k: v for k, v in (self.base_params or {}).items() if k != 'window_size'}
        return [{**base, 'window_size': w} for w in ws]

    def fit(self, X: np.ndarray, y: np.ndarray) -> BOSSEnsemble:
        """Fit every member on voltage series X (n_series, M) [V] and labels y (n_series,)."""
        members = [BOSSClassifier(**p) for p in self._member_params()]
        for m in members:
            m._check_params()
        self.estimators_ = [m.fit(X, y) for m in members]
        self.classes_ = self.estimators_[0].classes_
        self.n_features_in_ = self.estimators_[0].n_features_in_
        return self

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Multinomial a_i over classes_ (n, H): the members' mean."""
        check_is_fitted(self, 'estimators_')
        views = self.estimators_[0]._fitted_views(X)  # members differ only in the window
        return np.mean([m._proba_views(views) for m in self.estimators_], axis=0)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Class of maximum mean probability (ties -> lowest class index)."""
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]
