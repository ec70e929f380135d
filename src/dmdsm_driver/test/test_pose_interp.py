"""Pose interpolation at trigger times against hand-computed poses."""

import math

import numpy as np
import pytest

from dmdsm_driver.pose_interp import Pose, PoseBuffer, quat_to_matrix, slerp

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
