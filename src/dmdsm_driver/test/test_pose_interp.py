"""Pose interpolation at trigger times against hand-computed poses."""

import math

import numpy as np
import pytest

from dmdsm_driver.pose_interp import Pose, PoseBuffer, TriggerClock, quat_to_matrix, slerp

MS = 1_000_000


def qz(deg: float) -> np.ndarray:
    h = math.radians(deg) / 2
    return np.array([0.0, 0.0, math.sin(h), math.cos(h)])


def cov6(lin: float, rot: tuple[float, float, float]) -> np.ndarray:
    return np.diag([lin, lin, lin, *rot])


@pytest.fixture
def buf():
    b = PoseBuffer(tolerance_ns=80 * MS)
    b.add(Pose.make(0, [0, 0, 0], qz(0), cov6(1e-6, (1e-4, 2e-4, 3e-4))))
    b.add(Pose.make(100 * MS, [1, 2, 3], qz(90), cov6(3e-6, (3e-4, 6e-4, 9e-4))))
    return b


def test_linear_position_slerp_orientation_linear_covariance(buf):
    r = buf.interpolate(25 * MS)  # poses 25 ms before and 75 ms after: both within 80 ms
    assert r is not None and r.alpha == pytest.approx(0.25)
    np.testing.assert_allclose(r.position, [0.25, 0.5, 0.75])
    np.testing.assert_allclose(r.orientation, qz(22.5), atol=1e-12)  # a quarter of 90 deg
    np.testing.assert_allclose(np.diag(r.covariance),
                               [1.5e-6] * 3 + [1.5e-4, 3e-4, 4.5e-4], rtol=1e-12)
    np.testing.assert_allclose(r.position_cov, np.eye(3) * 1.5e-6)
    # beam +z is unchanged by a rotation about z; its covariance: rot x -> y, rot y -> x
    np.testing.assert_allclose(r.direction, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(r.direction_cov, np.diag([3e-4, 1.5e-4, 0.0]), atol=1e-15)


def test_beam_axis_is_rotated(buf):
    b = PoseBuffer(tolerance_ns=50 * MS, beam_axis=(2.0, 0.0, 0.0))
    for p in buf._poses:
        b.add(p)
    r = b.interpolate(50 * MS)
    c, s = math.cos(math.radians(45)), math.sin(math.radians(45))
    np.testing.assert_allclose(r.direction, [c, s, 0.0], atol=1e-12)
    # v = (c, s, 0): a small rotation about z moves v along (-s, c, 0); rotations about x and
    # y move it along z (by -s dx and c dy). Covariances blended at alpha = 0.5.
    rz = 0.5 * (3e-4 + 9e-4)
    expected = rz * np.outer([-s, c, 0], [-s, c, 0])
    expected[2, 2] = s * s * 0.5 * (1e-4 + 3e-4) + c * c * 0.5 * (2e-4 + 6e-4)
    np.testing.assert_allclose(r.direction_cov, expected, atol=1e-15)


def test_exact_stamp_and_held_ends(buf):
    r = buf.interpolate(100 * MS)
    np.testing.assert_allclose(r.position, [1, 2, 3])
    np.testing.assert_allclose(r.orientation, qz(90))
    held = buf.interpolate(140 * MS)  # newest + 40 ms <= tolerance (80 ms): newest pose
    np.testing.assert_allclose(held.position, [1, 2, 3])
    assert held.alpha == 0.0
    assert buf.interpolate(181 * MS) is None  # beyond the newest by more than the tolerance
    np.testing.assert_allclose(buf.interpolate(-30 * MS).position, [0, 0, 0])
    assert buf.interpolate(-81 * MS) is None


def test_gap_wider_than_tolerance_gives_none():
    b = PoseBuffer(tolerance_ns=50 * MS)
    b.add(Pose.make(0, [0, 0, 0]))
    b.add(Pose.make(200 * MS, [1, 0, 0]))
    assert b.interpolate(100 * MS) is None  # no pose within 50 ms on either side
    assert b.interpolate(30 * MS) is None  # the later pose is 170 ms away
    assert b.interpolate(0) is not None
    assert PoseBuffer().interpolate(0) is None  # a pulse with no pose at all


def test_bounded_and_sorted():
    b = PoseBuffer(max_len=3)
    for t in (5, 1, 3, 4, 2):
        b.add(Pose.make(t * MS, [t, 0, 0]))
    assert len(b) == 3 and b.oldest_stamp == 3 * MS and b.newest_stamp == 5 * MS
    np.testing.assert_allclose(b.interpolate(int(3.5 * MS)).position, [3.5, 0, 0])
    b.add(Pose.make(4 * MS, [40, 0, 0]))  # equal stamp replaces
    assert len(b) == 3
    np.testing.assert_allclose(b.interpolate(4 * MS).position, [40, 0, 0])
    b.clear()
    assert len(b) == 0 and b.newest_stamp is None


def test_slerp_shortest_arc_and_quaternion_sign():
    q0, q1 = qz(10), qz(350)  # 20 deg apart the short way
    np.testing.assert_allclose(slerp(q0, q1, 0.5), qz(0), atol=1e-12)
    np.testing.assert_allclose(slerp(q0, -q1, 0.5), qz(0), atol=1e-12)
    np.testing.assert_allclose(slerp(q0, q0, 0.3), q0)


def test_quat_to_matrix_and_flip():
    np.testing.assert_allclose(quat_to_matrix(qz(90)) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    b = PoseBuffer()
    b.add(Pose.make(0, [0, 0, 0], [1.0, 0.0, 0.0, 0.0]))  # 180 deg about x
    np.testing.assert_allclose(b.interpolate(0).direction, [0, 0, -1], atol=1e-12)
    with pytest.raises(ValueError):
        Pose.make(0, [0, 0, 0], [0, 0, 0, 0])
    # ROS row-major (36,) covariance accepted
    p = Pose.make(0, [0, 0, 0], covariance=np.arange(36.0))
    assert p.covariance[1, 0] == 6.0


# ----------------------------------------------------------------------------- acceptance
S = 1_000_000_000


def stream(b: PoseBuffer, stamps_ms, now_ns=None) -> list[str]:
    """Offer plain poses at ``stamps_ms``; returns the outcomes."""
    return [b.offer(Pose.make(t * MS, [t, 0, 0]), now_ns).outcome for t in stamps_ms]


def test_pose_far_ahead_of_the_trigger_clock_is_rejected_and_cannot_poison():
    """Kept, a pose stamped an hour ahead stayed the newest for good (eviction drops the
    oldest) and every later trigger found no pose: rejected, the buffer serves on."""
    b = PoseBuffer(max_len=5, tolerance_ns=20 * MS, max_ahead_ns=S)
    assert stream(b, [0, 10, 20], now_ns=25 * MS) == ['added'] * 3
    off = b.offer(Pose.make(3600 * S, [9, 9, 9]), now_ns=25 * MS)
    assert (off.outcome, off.key) == ('rejected', 'pose_ahead') and 'ahead' in off.reason
    assert b.newest_stamp == 20 * MS
    # a skew within the bound is accepted (a pose clock a bit ahead of the DAQ's)
    assert b.offer(Pose.make(25 * MS + S, [0, 0, 0]), now_ns=25 * MS).outcome == 'added'
    assert b.prune_ahead(25 * MS) == 0
    assert b.prune_ahead(24 * MS) == 1  # 1 ns beyond the bound now
    for t in range(30, 200, 10):  # the stream goes on and overflows the buffer
        assert b.offer(Pose.make(t * MS, [t, 0, 0]), now_ns=(t + 5) * MS).outcome == 'added'
        assert b.offer(Pose.make(t * MS + 3600 * S, [0, 0, 0]),
                       now_ns=(t + 5) * MS).outcome == 'rejected'
    np.testing.assert_allclose(b.interpolate(185 * MS).position, [185, 0, 0])


def test_without_trigger_clock_a_large_backwards_jump_restarts_the_buffer():
    """Before any pulse there is no "now": a bogus future pose is kept, and the next real
    pose (an hour older) clears it; a pose source whose clock went back likewise starts over
    instead of being sorted in before poses it cannot be interpolated with (and, in a full
    buffer, evicted at once as the oldest)."""
    b = PoseBuffer(max_len=3, tolerance_ns=20 * MS, max_ahead_ns=S)
    assert stream(b, [0, 10]) == ['added', 'added']
    assert b.offer(Pose.make(3600 * S, [0, 0, 0])).outcome == 'added'
    off = b.offer(Pose.make(20 * MS, [20, 0, 0]))
    assert off.outcome == 'restart' and off.dropped == 3 and 'went back' in off.reason
    assert len(b) == 1 and b.newest_stamp == 20 * MS
    # small reorderings (< max_ahead) are sorted in, not restarts
    assert stream(b, [40, 30, 50, 30]) == ['added', 'out_of_order', 'added', 'replaced']
    # the pose source restarts its clock at 0 (buffer full): the new poses are kept
    assert stream(b, [5000, 0, 10, 20]) == ['added', 'restart', 'added', 'added']
    assert (b.oldest_stamp, b.newest_stamp) == (0, 20 * MS)
    np.testing.assert_allclose(b.interpolate(15 * MS).position, [15, 0, 0])


def test_with_trigger_clock_older_poses_are_sorted_in_and_prune_drops_stale_future():
    """With a trigger clock a late pose is harmless and sorted in (a restart would throw the
    good poses away); poses kept before the first pulse that are far ahead of it are pruned
    once the trigger clock is known."""
    b = PoseBuffer(max_len=10, tolerance_ns=20 * MS, max_ahead_ns=S)
    assert stream(b, [0, 10, 3600_000]) == ['added'] * 3  # no pulse yet: kept
    assert b.prune_ahead(15 * MS) == 1 and b.newest_stamp == 10 * MS
    assert stream(b, [5000, 20], now_ns=5 * S) == ['added', 'out_of_order']
    assert len(b) == 4


def test_trigger_clock_estimate():
    """The least delayed pulse sets the offset; a backlog read late does not pull "now"
    back; a stamp that goes back (device restarted) starts over."""
    c = TriggerClock()
    assert c.now(0) is None
    assert not c.observe(1000 * S, 5 * S)  # read 0 s late: offset 995 s
    assert not c.observe(1000 * S + 10 * MS, 5 * S + 2 * MS + 10 * MS)  # 2 ms late
    assert c.now(6 * S) == 1001 * S
    assert not c.observe(1000 * S + 20 * MS, 8 * S)  # a backlog pulse read 3 s late
    assert c.now(8 * S) == 1003 * S
    assert c.observe(3 * S, 9 * S)  # device restarted its clock
    assert c.now(10 * S) == 4 * S


def test_bad_covariance_rejected_with_reason():
    """Non-symmetric / non-PSD / non-finite / absurd covariances are rejected with a reason
    saying which; a symmetric PSD one (within tolerance) is kept, symmetrised."""
    good = np.diag([1e-6, 2e-6, 3e-6, 1e-4, 2e-4, 3e-4])
    asym = good.copy()
    asym[0, 1] = 1e-7  # c[1, 0] stays 0
    neg = good.copy()
    neg[2, 2] = -1e-6
    corr = good.copy()
    corr[0, 1] = corr[1, 0] = 5e-6  # |rho| > 1: indefinite position block
    cross = good.copy()
    cross[0, 3] = cross[3, 0] = 1e-4  # blocks fine, 6x6 indefinite
    tiny_block = np.diag([1e-15, 1e-15, 1e-15, 1.0, 1.0, 1.0])
    tiny_block[0, 1] = tiny_block[1, 0] = 2e-15  # negligible for the 6x6, not for the block
    nan = good.copy()
    nan[4, 4] = np.nan
    huge = good.copy()
    huge[3, 3] = 1e308
    cases = {'asym': (asym, 'not symmetric'), 'neg': (neg, 'not positive semi-definite'),
             'corr': (corr, 'covariance not positive semi-definite'),
             'cross': (cross, 'covariance not positive semi-definite'),
             'tiny_block': (tiny_block, 'position covariance block not positive'),
             'nan': (nan, 'NaN'), 'huge': (huge, 'absurd')}
    b = PoseBuffer()
    for name, (cov, text) in cases.items():
        off = b.offer(Pose.make(0, [0, 0, 0], covariance=cov))
        assert (off.outcome, off.key) == ('rejected', 'bad_pose'), name
        assert text in off.reason, (name, off.reason)
    assert b.offer(Pose.make(0, [np.nan, 0, 0])).key == 'bad_pose'
    assert len(b) == 0
    almost = good.copy()
    almost[0, 1] = 1e-13  # asymmetry 1e-13 <= 1e-9 x 3e-4
    assert b.offer(Pose.make(0, [0, 0, 0], covariance=almost)).outcome == 'added'
    np.testing.assert_array_equal(b._poses[0].covariance, b._poses[0].covariance.T)
    assert b.offer(Pose.make(1, [0, 0, 0])).outcome == 'added'  # zeros: unknown, fine
