"""The contract between driver_node's pose checks and tof_node's RawScan checks: a pose the
driver accepts (dmdsm_driver.pose_interp) never gives a pulse whose covariances tof rejects
(dmdsm_tof.estimator.validate_raw_batch). Here, in dmdsm_tof's tests, because tof depends on
the driver for its tests (the other direction would be a cycle)."""

import os

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dmdsm_driver.pose_interp import Pose, PoseBuffer

MS = 1_000_000


def _tof_reasons(r) -> str | None:
    from dmdsm_tof.estimator import validate_raw_batch

    return validate_raw_batch([np.zeros(4)], 1.0, r.direction[None],
                              r.position_cov.reshape(1, 9), r.direction_cov.reshape(1, 9))[0]


def test_blend_of_accepted_covariances_is_accepted_by_tof():
    """Two covariances each PSD within the tolerance (smallest eigenvalue -0.9e-9 x scale) on
    different axes blend to one at -1.8e-9 x its scale, which tof rejects: the interpolated
    covariance is projected onto the PSD cone."""
    a = np.diag([1.0, 0.0, -0.9e-9, 1e-4, 1e-4, 1e-4])
    c = np.diag([0.0, 1.0, -0.9e-9, 1e-4, 1e-4, 1e-4])
    b = PoseBuffer(tolerance_ns=100 * MS)
    assert b.offer(Pose.make(0, [0, 0, 0], covariance=a)).outcome == 'added'
    assert b.offer(Pose.make(100 * MS, [0, 0, 0], covariance=c)).outcome == 'added'
    r = b.interpolate(50 * MS)
    raw = 0.5 * (a + c)[:3, :3]
    assert np.linalg.eigvalsh(raw)[0] < -1e-9 * np.max(np.abs(raw))  # what tof would reject
    assert _tof_reasons(r) is None
    np.testing.assert_allclose(r.position_cov, np.diag([0.5, 0.5, 0.0]), atol=1e-15)


@settings(max_examples=int(os.environ.get('DMDSM_HYPOTHESIS_EXAMPLES', '60')), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), alpha=st.floats(0.0, 1.0),
       asym=st.sampled_from([0.0, 0.5e-9, 2e-9, 1e-6]),
       neg=st.sampled_from([0.0, 0.5e-9, 0.99e-9, 1.5e-9, 1e-3]),
       log_ratio=st.floats(-14.0, 0.0))
def test_accepted_pose_never_gives_a_pulse_tof_rejects(seed, alpha, asym, neg, log_ratio):
    """Random covariances (position and rotation blocks on scales up to 1e14 apart, cross
    terms, asymmetry and negative eigenvalues around the tolerance): a pose the driver
    accepts, held or blended with another accepted one at any orientation, gives covariances
    tof accepts; a pose whose position block tof would reject is rejected."""
    from dmdsm_tof.estimator import validate_raw_batch

    rng = np.random.default_rng(seed)

    def random_cov() -> np.ndarray:
        m = rng.normal(size=(6, 6))
        m[:3] *= 10.0 ** (0.5 * log_ratio)
        c = m @ m.T
        w, u = np.linalg.eigh(c)
        w[rng.integers(6)] = -neg * np.max(np.abs(c))
        c = (u * w) @ u.T
        c = 0.5 * (c + c.T)
        c[rng.integers(6), rng.integers(6)] += asym * np.max(np.abs(c))
        return c

    b = PoseBuffer(tolerance_ns=100 * MS, beam_axis=rng.normal(size=3))
    kept = 0
    for t in (0, 100 * MS):
        cov = random_cov()
        q = rng.normal(size=4)
        off = b.offer(Pose.make(t, rng.normal(size=3), q, cov))
        sym = 0.5 * (cov + cov.T)
        tof_pos = validate_raw_batch([np.zeros(4)], 1.0, np.array([[0.0, 0.0, 1.0]]),
                                     sym[:3, :3].reshape(1, 9), np.zeros((1, 9)))[0]
        if tof_pos is not None:
            assert off.outcome == 'rejected', tof_pos
        kept += off.outcome != 'rejected'
    for t in (0, int(alpha * 100 * MS), 100 * MS):
        r = b.interpolate(t)
        if r is not None:
            assert kept and _tof_reasons(r) is None, (t, _tof_reasons(r))
