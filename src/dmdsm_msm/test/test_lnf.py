"""LNF eq. (7)-(8) against hand-worked numbers."""

import numpy as np
import pytest

from dmdsm_msm.lnf import lnf, lnf_weights


def test_weights_by_hand():
    s = 0.001
    d = np.array([0.0, 0.001, 0.002])
    w = lnf_weights(d, s)
    np.testing.assert_allclose(w, [0.5, 1 / (1 + np.e), 1 / (1 + np.e ** 2)])
    # the paper's raw form (metres, no scale) would make every weight ~1/2
    assert lnf_weights(d, 1.0)[2] == pytest.approx(0.5, abs=1e-3)
    with pytest.raises(ValueError):
        lnf_weights(d, 0.0)


def test_three_point_average_by_hand():
    x = np.array([[0.0, 0, 0], [0.001, 0, 0], [0.003, 0, 0]])
    A = np.array([[0.9, 0.1], [0.2, 0.8], [0.5, 0.5]])
    s = 0.001
    out = lnf(x, A, n=2, scale=s)
    w0 = 0.5
    w1 = 1 / (1 + np.exp(1.0))
    w3 = 1 / (1 + np.exp(3.0))
    w2 = 1 / (1 + np.exp(2.0))
    # point 0: itself (d=0), point 1 (1 mm), point 2 (3 mm)
    v0 = w0 * A[0] + w1 * A[1] + w3 * A[2]
    np.testing.assert_allclose(out[0], v0 / v0.sum())
    # point 2: itself, point 1 (2 mm), point 0 (3 mm)
    v2 = w0 * A[2] + w2 * A[1] + w3 * A[0]
    np.testing.assert_allclose(out[2], v2 / v2.sum())
    np.testing.assert_allclose(out.sum(axis=1), 1.0)


def test_n_zero_is_identity_and_n_clipped():
    rng = np.random.default_rng(0)
    x = rng.random((5, 3)) * 0.01
    A = rng.dirichlet(np.ones(3), 5)
    np.testing.assert_allclose(lnf(x, A, n=0, scale=0.001), A)
    out = lnf(x, A, n=50, scale=0.001)  # more neighbours than points: all of them
    assert out.shape == (5, 3)
    np.testing.assert_allclose(out, lnf(x, A, n=4, scale=0.001))
    assert not np.allclose(out, lnf(x, A, n=3, scale=0.001))


def test_coincident_points_keep_self():
    x = np.zeros((4, 3))
    A = np.array([[1.0, 0], [0, 1.0], [0, 1.0], [0, 1.0]])
    out = lnf(x, A, n=1, scale=0.001)
    # each point sees itself + one other coincident point, equal weights
    assert out[0, 0] == pytest.approx(0.5)


def test_auto_scale_is_median_spacing():
    from dmdsm_msm.lnf import median_spacing

    x = np.c_[np.array([0.0, 0.002, 0.004, 0.010]), np.zeros(4), np.zeros(4)]
    assert median_spacing(x) == pytest.approx(0.002)
    A = np.random.default_rng(0).dirichlet(np.ones(2), 4)
    np.testing.assert_allclose(lnf(x, A, n=2), lnf(x, A, n=2, scale=0.002))
