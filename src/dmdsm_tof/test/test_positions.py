"""Eq. (2) and (4): hand calculations, finite-difference Jacobian, Monte Carlo covariance."""

import numpy as np

from dmdsm_tof.positions import cross_covariance, jacobian, point, positions

C = 343.0


def test_eq2_hand_case():
    x = point(np.array([[0.1, 0.2, 0.3]]), np.array([[0.0, -1.0, 0.0]]), np.array([2e-5]), C)
    np.testing.assert_allclose(x, [[0.1, 0.2 - 343.0 * 2e-5, 0.3]])


def test_eq4_hand_case():
    # v along x, t = 3e-5 s: c t = 10.29 mm
    p = np.zeros((1, 3))
    v = np.array([[1.0, 0, 0]])
    cov_p = np.diag([1e-10, 2e-10, 3e-10])[None]
    cov_v = np.diag([0.0, 1e-6, 4e-6])[None]
    t, s = 3e-5, 2e-9
    _, cov = positions(p, cov_p, v, cov_v, np.array([t]), np.array([s]), C)
    ct = C * t
    want = np.diag([1e-10 + (C * s) ** 2, 2e-10 + ct ** 2 * 1e-6, 3e-10 + ct ** 2 * 4e-6])
    np.testing.assert_allclose(cov[0], want, rtol=1e-12)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    n = 5
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    t = rng.uniform(2e-5, 4e-5, n)
    j = jacobian(v, t, C)
    h = 1e-7
    for i in range(n):
        def f(om, i=i):
            return C * om[0] * om[1:]
        om = np.concatenate([[t[i]], v[i]])
        num = np.zeros((3, 4))
        for k in range(4):
            step = h * max(abs(om[k]), 1e-3)
            e = np.zeros(4)
            e[k] = step
            num[:, k] = (f(om + e) - f(om - e)) / (2 * step)
        np.testing.assert_allclose(j[i], num, rtol=1e-6, atol=1e-12)


def test_eq4_equals_generic_jacobian_product():
    rng = np.random.default_rng(1)
    n = 4
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    t = rng.uniform(2e-5, 4e-5, n)
    s = rng.uniform(1e-9, 1e-8, n)
    a = rng.normal(size=(n, 3, 3)) * 1e-5
    cov_p = a @ a.transpose(0, 2, 1)
    b = rng.normal(size=(n, 3, 3)) * 1e-3
    cov_v = b @ b.transpose(0, 2, 1)
    _, cov = positions(np.zeros((n, 3)), cov_p, v, cov_v, t, s, C)
    j = jacobian(v, t, C)
    so = np.zeros((n, 4, 4))
    so[:, 0, 0] = s ** 2
    so[:, 1:, 1:] = cov_v
    np.testing.assert_allclose(cov, cov_p + j @ so @ j.transpose(0, 2, 1), rtol=1e-10)


def test_monte_carlo_covariance():
    rng = np.random.default_rng(2)
    p0 = np.array([0.01, -0.02, 0.05])
    v0 = np.array([0.6, 0.0, -0.8])
    t0, st = 3.2e-5, 5e-9
    cov_p = np.array([[4e-10, 1e-10, 0], [1e-10, 2e-10, 0], [0, 0, 1e-10]])
    cov_v = np.diag([2e-5, 1e-5, 3e-5])
    _, cov = positions(p0[None], cov_p[None], v0[None], cov_v[None], np.array([t0]),
                       np.array([st]), C)
    k = 200_000
    p = rng.multivariate_normal(p0, cov_p, k)
    v = rng.multivariate_normal(v0, cov_v, k)
    t = t0 + st * rng.standard_normal(k)
    x = point(p, v, t, C)
    emp = np.cov(x.T)
    # eq. 4 is exact here: x is bilinear in (t, v) and t, v independent, up to the t-v product
    np.testing.assert_allclose(emp, cov[0], rtol=0.02, atol=0.02 * np.abs(cov[0]).max())


def test_cross_covariance_monte_carlo():
    rng = np.random.default_rng(3)
    p0, v0 = np.zeros(3), np.array([0.0, 0.0, 1.0])
    cov_p = np.diag([1e-10, 2e-10, 3e-10])
    cov_v = np.diag([1e-5, 1e-5, 0.0])
    ta, tb = 2.9e-5, 3.1e-5
    k = 200_000
    p = rng.multivariate_normal(p0, cov_p, k)
    v = rng.multivariate_normal(v0, cov_v, k)
    xa = point(p, v, ta + 1e-9 * rng.standard_normal(k), C)
    xb = point(p, v, tb + 1e-9 * rng.standard_normal(k), C)
    emp = ((xa - xa.mean(0)).T @ (xb - xb.mean(0))) / k
    want = cross_covariance(cov_p[None], cov_v[None], np.array([ta]), np.array([tb]), C)[0]
    np.testing.assert_allclose(emp, want, rtol=0.03, atol=0.03 * np.abs(want).max())


def test_vectorised_shapes_and_nan_passthrough():
    n = 6
    x, cov = positions(np.zeros((n, 3)), np.zeros((n, 9)), np.tile([1.0, 0, 0], (n, 1)),
                       np.zeros((n, 9)), np.r_[np.full(n - 1, 3e-5), np.nan],
                       np.full(n, 1e-9), C)
    assert x.shape == (n, 3) and cov.shape == (n, 3, 3)
    assert np.all(np.isnan(x[-1])) and np.all(np.isfinite(x[:-1]))
