"""Sensor pose at the laser trigger time from a stream of timestamped poses (no rclpy).

For a sensor on a robot fingertip the pose comes from a ``geometry_msgs/PoseWithCovarianceStamped``
topic instead of the rig's encoders (SPEC §8). :class:`PoseBuffer` keeps a bounded, time-sorted
buffer of such poses and interpolates one at a trigger time:

- position: linear;
- orientation: spherical linear interpolation (slerp) of unit quaternions, shortest arc;
- covariance (6x6, ROS order x, y, z, rot x, rot y, rot z): linear blend of the two;
- beam direction v = R(q) a, with a the beam axis in the sensor frame (default +z), and its
  covariance from the rotational block: a small rotation dtheta of the sensor, expressed in
  the parent frame (the ROS ``PoseWithCovariance`` convention), moves v by dtheta x v, so
  ``cov_v = [v]x cov_rot [v]x^T`` (rank 2: no variance along v).

Quaternions are (x, y, z, w), as in ``geometry_msgs/Quaternion``. Times are int nanoseconds.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

__all__ = ['Pose', 'InterpolatedPose', 'PoseBuffer', 'slerp', 'quat_to_matrix', 'skew']


@dataclass
class Pose:
    """A PoseWithCovarianceStamped-like sample.

    Attributes:
        stamp_ns: time [ns] (the clock the trigger times are given in).
        position: (3,) [m].
        orientation: (4,) unit quaternion (x, y, z, w) of the sensor frame in the parent frame.
        covariance: (6, 6) over (x, y, z, rot x, rot y, rot z) [m^2, m rad, rad^2]; zeros if
            unknown.
    """

    stamp_ns: int
    position: np.ndarray
    orientation: np.ndarray
    covariance: np.ndarray

    @classmethod
    def make(cls, stamp_ns: int, position, orientation=(0.0, 0.0, 0.0, 1.0),
             covariance=None) -> Pose:
        """Build from array-likes (covariance may be (36,) row-major or (6, 6), default 0)."""
        q = np.asarray(orientation, np.float64).reshape(4)
        norm = np.linalg.norm(q)
        if not np.isfinite(norm) or norm == 0:
            raise ValueError(f'orientation quaternion must be non-zero, got {q}')
        cov = np.zeros((6, 6)) if covariance is None else np.asarray(covariance, np.float64)
        return cls(int(stamp_ns), np.asarray(position, np.float64).reshape(3), q / norm,
                   cov.reshape(6, 6))


@dataclass
class InterpolatedPose:
    """Pose at a trigger time plus the beam direction.

    Attributes:
        stamp_ns: the requested time [ns].
        position: (3,) p [m].
        orientation: (4,) unit quaternion (x, y, z, w).
        covariance: (6, 6) as in :class:`Pose`.
        position_cov: (3, 3) Sigma_p [m^2] (= covariance[:3, :3]).
        direction: (3,) unit beam direction v.
        direction_cov: (3, 3) Sigma_v.
        alpha: interpolation weight of the later pose (0 = the earlier pose / held pose).
    """

    stamp_ns: int
    position: np.ndarray
    orientation: np.ndarray
    covariance: np.ndarray
    position_cov: np.ndarray
    direction: np.ndarray
    direction_cov: np.ndarray
    alpha: float


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of the unit quaternion q = (x, y, z, w)."""
    x, y, z, w = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (x, y, z, w), shortest arc, t in
    [0, 1]. Falls back to normalised linear interpolation for nearly equal inputs."""
    q0 = np.asarray(q0, np.float64)
    q1 = np.asarray(q1, np.float64)
    d = float(np.dot(q0, q1))
    if d < 0.0:  # q and -q are the same rotation: take the short way round
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(min(d, 1.0))
    s = np.sin(theta)
    q = (np.sin((1.0 - t) * theta) * q0 + np.sin(t * theta) * q1) / s
    return q / np.linalg.norm(q)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix [v]x with [v]x u = v x u."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


class PoseBuffer:
    """Bounded, time-sorted buffer of poses with interpolation at trigger times.

    Args:
        max_len: poses kept (the oldest are dropped beyond this).
        tolerance_ns: the poses used must lie within this of the requested time [ns].
        beam_axis: beam direction in the sensor frame (normalised; default +z).
    """

    def __init__(self, max_len: int = 2000, tolerance_ns: int = 50_000_000,
                 beam_axis=(0.0, 0.0, 1.0)) -> None:
        if max_len < 1:
            raise ValueError('max_len must be >= 1')
        self.max_len = int(max_len)
        self.tolerance_ns = int(tolerance_ns)
        a = np.asarray(beam_axis, np.float64).reshape(3)
        self.beam_axis = a / np.linalg.norm(a)
        self._stamps: list[int] = []
        self._poses: list[Pose] = []

    def __len__(self) -> int:
        return len(self._poses)

    @property
    def newest_stamp(self) -> int | None:
        """Stamp of the newest pose [ns] (None if empty): a trigger later than this plus the
        tolerance cannot be served yet."""
        return self._stamps[-1] if self._stamps else None

    @property
    def oldest_stamp(self) -> int | None:
        """Stamp of the oldest pose kept [ns] (None if empty)."""
        return self._stamps[0] if self._stamps else None

    def add(self, pose: Pose) -> None:
        """Insert a pose (out-of-order arrivals are sorted in; an equal stamp replaces)."""
        i = bisect.bisect_left(self._stamps, pose.stamp_ns)
        if i < len(self._stamps) and self._stamps[i] == pose.stamp_ns:
            self._poses[i] = pose
            return
        self._stamps.insert(i, pose.stamp_ns)
        self._poses.insert(i, pose)
        excess = len(self._poses) - self.max_len
        if excess > 0:
            del self._stamps[:excess]
            del self._poses[:excess]

    def clear(self) -> None:
        """Drop every pose."""
        self._stamps.clear()
        self._poses.clear()

    def interpolate(self, stamp_ns: int) -> InterpolatedPose | None:
        """Pose at ``stamp_ns`` [ns], or None.

        - a pose at exactly ``stamp_ns``: that pose;
        - poses on both sides, each within the tolerance: interpolated between them;
        - only on one side (before the oldest / after the newest pose) within the
          tolerance: that end pose, held (alpha 0);
        - otherwise (a gap in the pose stream wider than the tolerance on either side, beyond
          the newest or before the oldest by more than the tolerance, empty buffer): None.
        """
        t = int(stamp_ns)
        n = len(self._stamps)
        if n == 0:
            return None
        tol = self.tolerance_ns
        j = bisect.bisect_left(self._stamps, t)  # first pose at or after t
        if j < n and self._stamps[j] == t:
            return self._result(t, self._poses[j], self._poses[j], 0.0)
        if j == n:  # after the newest
            p = self._poses[-1]
            return self._result(t, p, p, 0.0) if t - p.stamp_ns <= tol else None
        if j == 0:  # before the oldest
            p = self._poses[0]
            return self._result(t, p, p, 0.0) if p.stamp_ns - t <= tol else None
        a, b = self._poses[j - 1], self._poses[j]
        if t - a.stamp_ns > tol or b.stamp_ns - t > tol:
            return None
        alpha = (t - a.stamp_ns) / (b.stamp_ns - a.stamp_ns)
        return self._result(t, a, b, alpha)

    def _result(self, t: int, a: Pose, b: Pose, alpha: float) -> InterpolatedPose:
        p = (1.0 - alpha) * a.position + alpha * b.position
        q = slerp(a.orientation, b.orientation, alpha) if alpha > 0 else a.orientation.copy()
        cov = (1.0 - alpha) * a.covariance + alpha * b.covariance
        v = quat_to_matrix(q) @ self.beam_axis
        v /= np.linalg.norm(v)
        s = skew(v)
        cov_v = s @ cov[3:, 3:] @ s.T
        return InterpolatedPose(stamp_ns=t, position=p, orientation=q, covariance=cov,
                                position_cov=cov[:3, :3].copy(), direction=v,
                                direction_cov=0.5 * (cov_v + cov_v.T), alpha=float(alpha))
