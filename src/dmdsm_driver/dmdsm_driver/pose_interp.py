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

What the buffer accepts (:meth:`PoseBuffer.offer`; the driver counts and logs every outcome):

- covariance: finite, no entry beyond :data:`COV_ENTRY_MAX`, symmetric within
  :data:`COV_SYM_TOL` and positive semi-definite within :data:`COV_PSD_TOL` (both relative to
  the largest absolute entry), for the 6x6 matrix and for its position and rotation blocks on
  their own scales. These are the tolerances ``dmdsm_tof.estimator.validate_raw_batch``
  applies to a RawScan's covariances, so a pose accepted here never makes tof reject a pulse
  for its covariance; the accepted matrix is stored symmetrised, and the interpolated
  ``position_cov`` / ``direction_cov`` are projected onto the PSD cone in the rare case
  rounding (e.g. ``[v]x cov_rot [v]x^T`` cancelling a large variance about the beam) left
  them below that tolerance.
- stamp, with ``max_ahead_ns`` (the driver's ``pose_max_ahead_s``) as the bound: a pose
  stamped more than that after the trigger clock's "now" (``now_ns``: the driver's
  :class:`TriggerClock` estimate from the pulses read, or the ROS clock with
  ``stamp_source: ros``) is rejected: poses lag the triggers, so such a stamp is a wrong
  clock, and kept it would stay the newest pose (eviction drops the oldest) and stop every
  later pulse from being served. :meth:`PoseBuffer.prune_ahead` drops the poses kept that
  are that far ahead of a new "now" (poses accepted before the first pulse, or a trigger
  clock that went back when the device restarted).
- with no trigger clock yet (no pulse read, ``stamp_source: device``), a pose more than
  ``max_ahead_ns`` older than the newest kept means the pose clock went back (the pose source
  restarted) or the newest pose was bogus: the buffer starts over with it (outcome
  ``restart``) instead of sorting it in before poses it can never be interpolated with.
  With a trigger clock an older pose is sorted in (``out_of_order``): a late pose is
  harmless, and poses on a clock restarted without the trigger clock can serve no pulse
  anyway; when both clocks went back, the first pulse of the new epoch prunes the old poses.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from dmdsm_common.pointcloud import COV_ENTRY_MAX, COV_PSD_TOL, COV_SYM_TOL

__all__ = ['Pose', 'InterpolatedPose', 'PoseBuffer', 'Offer', 'TriggerClock', 'slerp',
           'quat_to_matrix', 'skew', 'covariance_problem', 'psd_projected', 'COV_SYM_TOL',
           'COV_PSD_TOL', 'COV_ENTRY_MAX']

# COV_SYM_TOL, COV_PSD_TOL, COV_ENTRY_MAX: tof's RawScan check uses the same definitions
# (dmdsm_common.pointcloud), so a pose accepted here never makes it reject a pulse for its
# covariance

#: largest absolute entry of an accepted pose covariance: ``[v]x cov_rot [v]x^T`` at most
#: doubles an entry, so every covariance published from it stays within COV_ENTRY_MAX
POSE_COV_ENTRY_MAX = COV_ENTRY_MAX / 2


def _min_eigenvalue(sym: np.ndarray) -> float | None:
    """Smallest eigenvalue of a finite symmetric matrix (None: LAPACK did not converge)."""
    try:
        return float(np.linalg.eigvalsh(sym)[0])
    except np.linalg.LinAlgError:
        return None


def _matrix_problem(c: np.ndarray, name: str) -> str | None:
    """Why the square matrix ``c`` is not a covariance by tof's criteria, or None."""
    if not np.all(np.isfinite(c)):
        return f'{name} contains NaN/Inf'
    scale = float(np.max(np.abs(c))) if c.size else 0.0
    if scale > POSE_COV_ENTRY_MAX:
        return f'{name} has an absurd entry (max |entry| {scale:.3g})'
    asym = float(np.max(np.abs(c - c.T)))
    if asym > COV_SYM_TOL * scale:
        return (f'{name} not symmetric (max |C - C^T| {asym:.3g} > {COV_SYM_TOL:g} x max '
                f'|entry| {scale:.3g})')
    lo = _min_eigenvalue(0.5 * (c + c.T))
    if lo is None:
        return f'{name} eigenvalues not computable'
    if lo < -COV_PSD_TOL * scale:
        return (f'{name} not positive semi-definite (smallest eigenvalue {lo:.3g} < '
                f'-{COV_PSD_TOL:g} x max |entry| {scale:.3g})')
    return None


def covariance_problem(cov: np.ndarray) -> str | None:
    """Why a 6x6 pose covariance (x, y, z, rot x, rot y, rot z) is unusable, or None.

    Checked as ``dmdsm_tof.estimator.validate_raw_batch`` checks a RawScan's covariances
    (finite, no entry beyond :data:`POSE_COV_ENTRY_MAX`, symmetric within :data:`COV_SYM_TOL`,
    PSD within :data:`COV_PSD_TOL`, tolerances relative to the largest absolute entry): the
    whole matrix, then its position and rotation blocks each on its own scale (a block far
    smaller than the rest is held to its own size, as tof holds ``position_covariance``).
    """
    c = np.asarray(cov, np.float64).reshape(6, 6)
    problem = _matrix_problem(c, 'covariance')
    if problem is not None:
        return problem
    sym = 0.5 * (c + c.T)
    return (_matrix_problem(sym[:3, :3], 'position covariance block')
            or _matrix_problem(sym[3:, 3:], 'rotation covariance block'))


def psd_projected(c: np.ndarray) -> np.ndarray:
    """The 3x3 matrix ``c`` exactly symmetrised, and if its smallest eigenvalue is below half
    tof's PSD tolerance (``-COV_PSD_TOL / 2 x max |entry|``: only rounding of an accepted
    covariance gets there) projected onto the PSD cone (negative eigenvalues set to 0)."""
    sym = 0.5 * (c + c.T)
    scale = float(np.max(np.abs(sym)))
    if scale == 0.0 or not np.isfinite(scale):
        return sym
    lo = _min_eigenvalue(sym)
    if lo is None or lo >= -0.5 * COV_PSD_TOL * scale:
        return sym
    w, u = np.linalg.eigh(sym)
    out = (u * np.maximum(w, 0.0)) @ u.T
    return 0.5 * (out + out.T)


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

    def problem(self) -> str | None:
        """Why this pose is unusable (non-finite position, bad covariance: see
        :func:`covariance_problem`), or None."""
        if not np.all(np.isfinite(self.position)):
            return 'position contains NaN/Inf'
        return covariance_problem(self.covariance)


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


@dataclass
class Offer:
    """What :meth:`PoseBuffer.offer` did with a pose.

    Attributes:
        outcome: ``added`` (newest so far), ``out_of_order`` (sorted in before the newest),
            ``replaced`` (same stamp as a pose kept), ``restart`` (the buffer was cleared, then
            the pose added) or ``rejected``.
        key: for ``rejected``: ``bad_pose`` (position / covariance) or ``pose_ahead`` (stamp).
        reason: for ``rejected`` and ``restart``: why, in words.
        dropped: for ``restart``: poses cleared.
    """

    outcome: str
    key: str = ''
    reason: str = ''
    dropped: int = 0


class TriggerClock:
    """The trigger clock's "now" estimated from the pulses read (stamps and times in ns).

    Each pulse gives ``offset = trigger stamp - monotonic time it was read``; the delay
    between trigger and reading only lowers it, so the largest offset seen is the least
    delayed pulse and ``now = offset + monotonic now`` is at most that delay behind the trigger
    clock (a backlog of old pulses read late does not pull it back). A trigger stamp before
    the previous one (the device restarted its clock) starts the estimate over.
    """

    def __init__(self) -> None:
        self._offset: int | None = None
        self._last: int | None = None

    def observe(self, stamp_ns: int, mono_ns: int) -> bool:
        """Take one pulse; returns whether its stamp went back (the estimate started over)."""
        stamp_ns, mono_ns = int(stamp_ns), int(mono_ns)
        went_back = self._last is not None and stamp_ns < self._last
        offset = stamp_ns - mono_ns
        if self._offset is None or went_back or offset > self._offset:
            self._offset = offset
        self._last = stamp_ns
        return went_back

    def now(self, mono_ns: int) -> int | None:
        """Estimated trigger-clock time at monotonic ``mono_ns`` (None before any pulse)."""
        return None if self._offset is None else self._offset + int(mono_ns)


class PoseBuffer:
    """Bounded, time-sorted buffer of poses with interpolation at trigger times.

    Args:
        max_len: poses kept (the oldest are dropped beyond this).
        tolerance_ns: the poses used must lie within this of the requested time [ns].
        beam_axis: beam direction in the sensor frame (normalised; default +z).
        max_ahead_ns: :meth:`offer` rejects a pose stamped more than this after the trigger
            clock's "now", and (with no "now" known) restarts on a pose more than this older
            than the newest kept [ns] (see the module doc).
    """

    def __init__(self, max_len: int = 2000, tolerance_ns: int = 50_000_000,
                 beam_axis=(0.0, 0.0, 1.0), max_ahead_ns: int = 1_000_000_000) -> None:
        if max_len < 1:
            raise ValueError('max_len must be >= 1')
        self.max_len = int(max_len)
        self.tolerance_ns = int(tolerance_ns)
        self.max_ahead_ns = int(max_ahead_ns)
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

    def offer(self, pose: Pose, now_ns: int | None = None) -> Offer:
        """Check a pose and keep it if it is usable (the policy of the module doc).

        Args:
            pose: the pose (its covariance is stored symmetrised if accepted).
            now_ns: the trigger clock's "now" [ns], or None if unknown (no pulse read yet).
        """
        problem = pose.problem()
        if problem is not None:
            return Offer('rejected', 'bad_pose', problem)
        t = int(pose.stamp_ns)
        if now_ns is not None and t - int(now_ns) > self.max_ahead_ns:
            return Offer('rejected', 'pose_ahead',
                         f'stamp {(t - int(now_ns)) * 1e-9:.6g} s ahead of the trigger clock '
                         f'(pose_max_ahead_s {self.max_ahead_ns * 1e-9:g}): a pose clock not '
                         'synchronised with the pulses\' clock?')
        pose = Pose(t, pose.position, pose.orientation,
                    0.5 * (pose.covariance + pose.covariance.T))
        newest = self.newest_stamp
        if now_ns is None and newest is not None and newest - t > self.max_ahead_ns:
            dropped = len(self)
            self.clear()
            self.add(pose)
            return Offer('restart', reason=f'pose stamp went back by {(newest - t) * 1e-9:.6g} s '
                         '(the pose source restarted, or the newest pose was bogus)',
                         dropped=dropped)
        replaced = self._has(t)
        self.add(pose)
        if replaced:
            return Offer('replaced')
        return Offer('out_of_order' if newest is not None and t < newest else 'added')

    def _has(self, t: int) -> bool:
        i = bisect.bisect_left(self._stamps, t)
        return i < len(self._stamps) and self._stamps[i] == t

    def prune_ahead(self, now_ns: int) -> int:
        """Drop the poses stamped more than ``max_ahead_ns`` after ``now_ns`` (the trigger
        clock's "now"); returns how many."""
        limit = int(now_ns) + self.max_ahead_ns
        i = bisect.bisect_right(self._stamps, limit)
        n = len(self._stamps) - i
        if n:
            del self._stamps[i:]
            del self._poses[i:]
        return n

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
                                position_cov=psd_projected(cov[:3, :3]), direction=v,
                                direction_cov=psd_projected(cov_v), alpha=float(alpha))
