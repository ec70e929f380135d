"""Eq. (5)-(6) fusion: hand calculations, pass-through, exclusion, near-singular input."""

import numpy as np
import pytest

from dmdsm_fusion.mle import (
    FUSED,
    OA_ONLY,
    US_ONLY,
    fuse,
    fuse_pair,
    nees,
    nees_interval,
    shared_pose_cross_cov,
)

rng = np.random.default_rng(0)


def test_isotropic_is_weighted_mean():
    xo = np.array([[1.0, 2.0, 3.0]])
    xu = np.array([[2.0, 0.0, 3.0]])
    so, su = 1.0, 3.0
    x, cov = fuse_pair(xo, so * np.eye(3)[None], xu, su * np.eye(3)[None])
    w_o, w_u = 1 / so, 1 / su
    np.testing.assert_allclose(x[0], (w_o * xo[0] + w_u * xu[0]) / (w_o + w_u))
    np.testing.assert_allclose(cov[0], np.eye(3) / (w_o + w_u))


def test_matches_textbook_inverse_form():
    n = 20
    a = rng.normal(size=(n, 3, 3))
    b = rng.normal(size=(n, 3, 3))
    so = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(3)
    su = b @ b.transpose(0, 2, 1) + 0.1 * np.eye(3)
    xo, xu = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    x, cov = fuse_pair(xo, so, xu, su)
    io, iu = np.linalg.inv(so), np.linalg.inv(su)
    want_cov = np.linalg.inv(io + iu)
    want_x = np.einsum('nij,nj->ni', want_cov,
                       np.einsum('nij,nj->ni', io, xo) + np.einsum('nij,nj->ni', iu, xu))
    np.testing.assert_allclose(cov, want_cov, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(x, want_x, rtol=1e-8, atol=1e-10)
    # x_hat minimises eq. (5): gradient zero
    g = (np.einsum('nij,nj->ni', io, x - xo) + np.einsum('nij,nj->ni', iu, x - xu))
    assert np.abs(g).max() < 1e-8


def test_passthrough_and_exclusion():
    n = 4
    xo, xu = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    co = np.tile(np.eye(3), (n, 1, 1))
    cu = 2 * co
    fo = np.array([True, True, False, False])
    fu = np.array([True, False, True, False])
    x, cov, mod = fuse(xo, co, fo, xu, cu, fu)
    assert mod.dtype == np.uint8
    assert list(mod) == [FUSED, OA_ONLY, US_ONLY, 0]
    np.testing.assert_array_equal(x[1], xo[1])
    np.testing.assert_array_equal(cov[2], cu[2])
    assert np.all(np.isnan(x[3])) and np.all(np.isnan(cov[3]))
    np.testing.assert_allclose(x[0], (2 * xo[0] + xu[0]) / 3)


def test_near_singular_pose_only_directions():
    # realistic: 1 um pose noise across the beam, 50 um along the beam (ToF)
    v = np.array([0.0, 0.0, 1.0])
    pose = 1e-12 * np.eye(3)
    so = pose + (50e-6) ** 2 * np.outer(v, v)
    su = pose + (100e-6) ** 2 * np.outer(v, v)
    xo = np.array([[0.0, 0.0, 0.010]])
    xu = np.array([[0.0, 0.0, 0.0101]])
    x, cov = fuse_pair(xo, so[None], xu, su[None])
    wo, wu = 1 / (50e-6 ** 2 + 1e-12), 1 / (100e-6 ** 2 + 1e-12)
    np.testing.assert_allclose(x[0, 2], (wo * 0.010 + wu * 0.0101) / (wo + wu), rtol=1e-9)
    np.testing.assert_allclose(cov[0, 0, 0], 0.5e-12, rtol=1e-6)
    assert np.all(np.isfinite(cov)) and np.all(np.linalg.eigvalsh(cov) > 0)
    # exactly singular (no pose noise at all): still finite, correct along the beam
    x2, cov2 = fuse_pair(xo, ((50e-6) ** 2 * np.outer(v, v))[None], xu,
                         ((100e-6) ** 2 * np.outer(v, v))[None])
    assert np.all(np.isfinite(x2)) and np.all(np.isfinite(cov2))
    wo, wu = 1 / 50e-6 ** 2, 1 / 100e-6 ** 2
    np.testing.assert_allclose(x2[0, 2], (wo * 0.010 + wu * 0.0101) / (wo + wu), rtol=1e-9)
    np.testing.assert_allclose(cov2[0, 2, 2], 1 / (wo + wu), rtol=1e-6)


def test_correlated_fusion_shared_pose():
    # same p, v; on-ray points: BLUE = inverse-variance ToF average, pose part not shrunk
    c, t_o, t_u, s_o, s_u = 343.0, 3.0e-5, 3.02e-5, 4e-9, 8e-9
    v = np.array([1.0, 0, 0])
    cov_p = 1e-10 * np.eye(3)
    co = cov_p + (c * s_o) ** 2 * np.outer(v, v)
    cu = cov_p + (c * s_u) ** 2 * np.outer(v, v)
    xo, xu = c * t_o * v[None], c * t_u * v[None]
    x, cov = fuse_pair(xo, co[None], xu, cu[None], cross_cov=cov_p[None])
    w = np.array([1 / s_o ** 2, 1 / s_u ** 2])
    t_hat = (w[0] * t_o + w[1] * t_u) / w.sum()
    np.testing.assert_allclose(x[0], c * t_hat * v, rtol=1e-9)
    np.testing.assert_allclose(cov[0], cov_p + c ** 2 / w.sum() * np.outer(v, v), rtol=1e-6)
    _, cov_ind = fuse_pair(xo, co[None], xu, cu[None])
    assert cov_ind[0, 1, 1] == pytest.approx(0.5e-10, rel=1e-6)  # independence halves pose


def test_correlated_fusion_monte_carlo_consistent():
    # two ToFs of one pulse sharing a noisy pose (p, v): eq. 5-6 understates the fused
    # covariance (NEES > 3), the cross-covariance fusion does not (NEES ~ 3)
    r = np.random.default_rng(7)
    c, d, n = 343.0, 0.010, 20000
    p0, v0 = np.zeros(3), np.array([0.0, 0.0, -1.0])
    cov_p = (10e-6) ** 2 * np.eye(3)
    cov_v = (1e-3) ** 2 * (np.eye(3) - np.outer(v0, v0))
    s_o, s_u = 200e-9, 500e-9
    p = p0 + r.multivariate_normal(np.zeros(3), cov_p, n)
    v = v0 + r.multivariate_normal(np.zeros(3), cov_v, n)
    t_o = d / c + s_o * r.standard_normal(n)
    t_u = d / c + s_u * r.standard_normal(n)
    truth = p0 + d * v0
    # measured p, v are the truth plus the errors, so x = p + c t v per modality
    xo, xu = p + c * t_o[:, None] * v, p + c * t_u[:, None] * v

    def cov_of(t, s):
        return (cov_p + (c * s) ** 2 * np.einsum('ni,nj->nij', v, v)
                + (c * t)[:, None, None] ** 2 * cov_v)
    co, cu = cov_of(t_o, s_o), cov_of(t_u, s_u)
    xc = cov_p + (c * c * t_o * t_u)[:, None, None] * cov_v
    xc2 = shared_pose_cross_cov(co, np.full(n, s_o), cu, np.full(n, s_u), v, c)
    np.testing.assert_allclose(xc2, xc, rtol=0, atol=5e-3 * np.abs(xc).max())  # O(dt / t)
    for cross, lo, hi in ((None, 4.0, 7.0), (xc, 2.9, 3.1), (xc2, 2.9, 3.1)):
        x, cov = fuse_pair(xo, co, xu, cu, cross_cov=cross)
        q = nees(x, cov, np.tile(truth, (n, 1)))
        assert lo < q.mean() < hi, (cross is None, q.mean())


def test_nees_hand_case_and_interval():
    cov = np.diag([1.0, 4.0, 9.0])[None]
    assert nees(np.array([[1.0, 2.0, 3.0]]), cov, np.zeros((1, 3)))[0] == pytest.approx(3.0)
    lo, hi = nees_interval(100)
    assert lo < 3.0 < hi and hi - lo < 1.0
    # Monte Carlo: the mean NEES of consistent samples falls inside ~95 % of the time
    g = np.random.default_rng(3)
    inside = [lo <= nees(g.normal(size=(100, 3)) * [1, 2, 3], np.tile(cov, (100, 1, 1)),
                         np.zeros((100, 3))).mean() <= hi for _ in range(400)]
    assert 0.92 < np.mean(inside) < 0.98
