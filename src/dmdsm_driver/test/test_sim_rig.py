"""Rig kinematics: forward/inverse round trip, frame conventions, covariance vs Monte Carlo."""

import numpy as np
import pytest

from dmdsm_driver.rig import RigParams, forward, inverse, theta_for_beam


def params(**kw):
    base = dict(axis=np.array([0.15, 0.12, 0.05]), mount=np.array([0.01, -0.02, -0.03]),
                beam=np.array([-1.0, 0.0, 0.0]), sigma_xyz=np.array([10e-6, 20e-6, 5e-6]),
                sigma_theta=np.deg2rad(0.5), sigma_beam=np.deg2rad(0.2))
    base.update(kw)
    return RigParams(**base)


def test_round_trip():
    rng = np.random.default_rng(1)
    rp = params()
    p = rng.uniform(-0.05, 0.05, (50, 3))
    th = rng.uniform(-np.pi, np.pi, 50)
    enc = inverse(p, th, rp)
    p2, _, v, _ = forward(enc, rp)
    assert np.allclose(p2, p, atol=1e-15)
    assert np.allclose(enc[:, 3], th)
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0)


def test_frame_convention():
    rp = params()
    # at theta = 0, {B} is the stage frame shifted to the axis point
    p, _, v, _ = forward(np.array([[0.2, 0.1, 0.09, 0.0]]), rp)
    assert np.allclose(p[0], np.array([0.2, 0.1, 0.09]) + rp.mount - rp.axis)
    assert np.allclose(v[0], rp.beam)
    # the object turning by +90 deg makes a fixed sensor on +x appear at -90 deg in {B}
    q = rp.axis - rp.mount + [0.04, 0.0, 0.0]
    p, _, v, _ = forward(np.array([[*q, np.pi / 2]]), rp)
    assert np.allclose(p[0], [0.0, -0.04, 0.0], atol=1e-15)
    assert np.allclose(v[0], [0.0, 1.0, 0.0], atol=1e-15)     # still looking at the axis


def test_theta_for_beam():
    rp = params()
    for ang in (0.0, 30.0, 120.0, -150.0):
        a = np.deg2rad(ang)
        want_v = np.array([-np.cos(a), -np.sin(a), 0.0])
        th = theta_for_beam(want_v, rp)
        _, _, v, _ = forward(np.array([[0, 0, 0, th]]), rp)
        assert np.allclose(v[0], want_v, atol=1e-12)
    with pytest.raises(ValueError):
        theta_for_beam([0.0, 0.0, -1.0], rp)


@pytest.mark.parametrize('theta', [0.0, 0.7, 2.5])
def test_covariance_matches_monte_carlo(theta):
    rng = np.random.default_rng(7)
    rp = params()
    enc0 = inverse(np.array([[0.03, -0.01, 0.08]]), np.array([theta]), rp)[0]
    n = 100_000
    enc = enc0 + rng.standard_normal((n, 4)) * np.r_[rp.sigma_xyz, rp.sigma_theta]
    # beam pointing: perturb the stage beam perpendicular to it
    b = rp.beam
    e1, e2 = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    db = rng.standard_normal((n, 2)) * rp.sigma_beam
    beams = b + db[:, :1] * e1 + db[:, 1:] * e2
    beams /= np.linalg.norm(beams, axis=1, keepdims=True)
    p, _, _, _ = forward(enc, rp)
    c, s = np.cos(enc[:, 3]), np.sin(enc[:, 3])
    v = np.column_stack([c * beams[:, 0] + s * beams[:, 1], -s * beams[:, 0] + c * beams[:, 1],
                         beams[:, 2]])
    _, cov_p, _, cov_v = forward(enc0[None, :], rp)
    emp_p, emp_v = np.cov(p.T), np.cov(v.T)
    scale_p, scale_v = np.abs(cov_p[0]).max(), np.abs(cov_v[0]).max()
    assert np.allclose(emp_p, cov_p[0], atol=0.03 * scale_p)
    assert np.allclose(emp_v, cov_v[0], atol=0.03 * scale_v)
    # Sigma_v has no component along v (unit vector, first order)
    _, _, v0, _ = forward(enc0[None, :], rp)
    assert v0[0] @ cov_v[0] @ v0[0] == pytest.approx(0.0, abs=1e-12 * scale_v)
