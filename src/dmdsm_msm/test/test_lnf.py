"""LNF eq. (7)-(8) and the product rule against hand-worked numbers."""

import numpy as np
import pytest

from dmdsm_msm.lnf import PRIOR_FLOOR, RULES, lnf, lnf_weights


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
    out = lnf(x, A, n=2, scale=s, rule='average')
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


def test_three_point_product_by_hand():
    x = np.array([[0.0, 0, 0], [0.001, 0, 0], [0.003, 0, 0]])
    A = np.array([[0.9, 0.1], [0.2, 0.8], [0.5, 0.5]])
    w1, w2, w3 = (1 / (1 + np.exp(k)) for k in (1.0, 2.0, 3.0))
    for beta in (1.0, 2.0):
        out = lnf(x, A, n=2, scale=0.001, rule='product', beta=beta)
        # point 0: its own a times the weighted mean of points 1 (1 mm) and 2 (3 mm)
        prior0 = (w1 * A[1] + w3 * A[2]) / (w1 + w3)
        v0 = A[0] * prior0 ** beta
        np.testing.assert_allclose(out[0], v0 / v0.sum())
        # point 1: neighbours 0 (1 mm) and 2 (2 mm)
        prior1 = (w1 * A[0] + w2 * A[2]) / (w1 + w2)
        v1 = A[1] * prior1 ** beta
        np.testing.assert_allclose(out[1], v1 / v1.sum())
        np.testing.assert_allclose(out.sum(axis=1), 1.0)


def test_product_keeps_a_point_the_average_moves_across_a_boundary():
    """A point between a sure neighbour of the other class and an undecided one: eq. 8's
    average (itself at weight 1/2) flips its label, the product keeps it."""
    x = np.array([[-0.001, 0, 0], [0.0, 0, 0], [0.001, 0, 0]])
    A = np.array([[0.98, 0.02], [0.25, 0.75], [0.5, 0.5]])
    w1 = 1 / (1 + np.e)
    avg = lnf(x, A, n=2, scale=0.001, rule='average')
    v = 0.5 * A[1] + w1 * (A[0] + A[2])  # (0.523, 0.515): class 0
    np.testing.assert_allclose(avg[1], v / v.sum())
    assert np.argmax(avg[1]) == 0
    prod = lnf(x, A, n=2, scale=0.001, rule='product')
    v = A[1] * (A[0] + A[2]) / 2  # (0.185, 0.195): class 1
    np.testing.assert_allclose(prod[1], v / v.sum())
    assert np.argmax(prod[1]) == 1


def test_product_zero_probabilities():
    """A class the point itself gives 0 stays 0; a class no neighbour supports keeps the
    point's own evidence through the prior's floor instead of vanishing."""
    x = np.array([[0.0, 0, 0], [0.001, 0, 0], [0.002, 0, 0]])
    A = np.array([[0.0, 1.0, 0.0], [0.5, 0.5, 0.0], [0.0, 1.0, 0.0]])
    out = lnf(x, A, n=2, scale=0.001, rule='product')
    assert out[1, 2] == 0.0
    v = np.array([0.5 * PRIOR_FLOOR, 0.5, 0.0])
    np.testing.assert_allclose(out[1], v / v.sum())
    np.testing.assert_allclose(out[0], [0, 1, 0])
    assert np.isfinite(out).all()


@pytest.mark.parametrize('rule', RULES)
def test_n_zero_is_identity_and_n_clipped(rule):
    rng = np.random.default_rng(0)
    x = rng.random((5, 3)) * 0.01
    A = rng.dirichlet(np.ones(3), 5)
    np.testing.assert_allclose(lnf(x, A, n=0, scale=0.001, rule=rule), A)
    np.testing.assert_allclose(lnf(x[:1], A[:1], n=3, scale=0.001, rule=rule), A[:1])
    out = lnf(x, A, n=50, scale=0.001, rule=rule)  # more neighbours than points: all of them
    assert out.shape == (5, 3)
    np.testing.assert_allclose(out, lnf(x, A, n=4, scale=0.001, rule=rule))
    assert not np.allclose(out, lnf(x, A, n=3, scale=0.001, rule=rule))


def test_product_beta_zero_is_identity():
    rng = np.random.default_rng(1)
    x = rng.random((7, 3)) * 0.01
    A = rng.dirichlet(np.ones(4), 7)
    np.testing.assert_allclose(lnf(x, A, n=3, rule='product', beta=0.0), A)
    assert not np.allclose(lnf(x, A, n=3, rule='product', beta=1.0), A)


def test_bad_rule_or_beta_refused():
    x, A = np.zeros((2, 3)), np.full((2, 2), 0.5)
    with pytest.raises(ValueError, match='rule'):
        lnf(x, A, rule='median')
    for beta in (-1.0, 10.5, float('inf'), float('nan')):
        with pytest.raises(ValueError, match='beta'):
            lnf(x, A, rule='product', beta=beta)


def test_coincident_points_keep_self():
    x = np.zeros((4, 3))
    A = np.array([[1.0, 0], [0, 1.0], [0, 1.0], [0, 1.0]])
    out = lnf(x, A, n=1, scale=0.001, rule='average')
    # each point sees itself + one other coincident point, equal weights
    assert out[0, 0] == pytest.approx(0.5)
    # the product's prior is that other point alone, whichever order the tree returned:
    # point 0: (0.6, 0.4) x (0.2, 0.8) whichever other point it got; with itself in the
    # prior it would be 0.5 / 0.5
    A = np.array([[0.6, 0.4], [0.2, 0.8], [0.2, 0.8], [0.2, 0.8]])
    out = lnf(x, A, n=1, scale=0.001, rule='product')
    v = A[0] * A[1]
    np.testing.assert_allclose(out[0], v / v.sum())


def test_auto_scale_is_median_spacing():
    from dmdsm_msm.lnf import median_spacing

    x = np.c_[np.array([0.0, 0.002, 0.004, 0.010]), np.zeros(4), np.zeros(4)]
    assert median_spacing(x) == pytest.approx(0.002)
    A = np.random.default_rng(0).dirichlet(np.ones(2), 4)
    for rule in RULES:
        np.testing.assert_allclose(lnf(x, A, n=2, rule=rule),
                                   lnf(x, A, n=2, scale=0.002, rule=rule))
