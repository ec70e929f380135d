"""Kinematics of the 4-DoF scanning rig (paper §III-A): a 1-DoF turntable on a 3-DoF linear
stage (no rclpy).

Frames:
    {S} stage frame: the linear stage axes; encoder x, y, z [m] give the carriage position s.
        The sensor is rigidly mounted on the carriage: its acoustic centre is at s + mount and
        its beam points along ``beam`` (unit, in {S}; fixed, one mount per scene).
    {B} turntable (object) frame: origin on the rotation axis at the table plane, axes
        parallel to {S} at theta = 0, rotating with the object by the encoder angle theta
        [rad] about +z.  ``axis`` is that origin expressed in {S}.

Forward kinematics (encoders -> pose in {B}):
    p_B = Rz(theta)^T (s + mount - axis),   v_B = Rz(theta)^T beam.

Uncertainty (first order): the stage encoders have independent errors sigma_xyz, the
turntable sigma_theta, and the beam pointing (mount alignment + wobble) an isotropic angular
error sigma_beam perpendicular to the beam:
    Sigma_p = R^T diag(sigma_xyz^2) R + (dR^T/dtheta q)(dR^T/dtheta q)^T sigma_theta^2
    Sigma_v = R^T sigma_beam^2 (I - b b^T) R + (dR^T/dtheta b)(...)^T sigma_theta^2
with q = s + mount - axis, b = beam.  Sigma_v is rank 2 (no error along v: it is unit).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ['RigParams', 'forward', 'inverse', 'rotz']


@dataclass
class RigParams:
    """Rig calibration and accuracy.

    Attributes:
        axis: (3,) turntable axis point (table plane) in stage coordinates [m].
        mount: (3,) sensor acoustic centre relative to the carriage reference, in {S} [m].
        beam: (3,) unit beam direction in {S}.
        sigma_xyz: (3,) stage encoder accuracy (1 sigma) [m]; default 10 um per axis.
        sigma_theta: turntable encoder accuracy (1 sigma) [rad]; default 0.01 deg.
        sigma_beam: beam pointing accuracy (1 sigma, per perpendicular axis) [rad];
            default 0.05 deg.
    """

    axis: np.ndarray = field(default_factory=lambda: np.array([0.150, 0.150, 0.050]))
    mount: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -0.030]))
    beam: np.ndarray = field(default_factory=lambda: np.array([-1.0, 0.0, 0.0]))
    sigma_xyz: np.ndarray = field(default_factory=lambda: np.full(3, 10e-6))
    sigma_theta: float = float(np.deg2rad(0.01))
    sigma_beam: float = float(np.deg2rad(0.05))

    def __post_init__(self) -> None:
        self.axis = np.asarray(self.axis, float).reshape(3)
        self.mount = np.asarray(self.mount, float).reshape(3)
        b = np.asarray(self.beam, float).reshape(3)
        self.beam = b / np.linalg.norm(b)
        self.sigma_xyz = np.broadcast_to(np.asarray(self.sigma_xyz, float), (3,)).copy()


def rotz(theta: np.ndarray) -> np.ndarray:
    """Rz(theta) stacked: (N, 3, 3) for theta (N,) [rad]."""
    th = np.atleast_1d(np.asarray(theta, float))
    c, s = np.cos(th), np.sin(th)
    R = np.zeros(th.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
    R[..., 2, 2] = 1.0
    return R


def _drotz_t(theta: np.ndarray) -> np.ndarray:
    """d Rz(theta)^T / d theta, (N, 3, 3)."""
    c, s = np.cos(theta), np.sin(theta)
    D = np.zeros(theta.shape + (3, 3))
    # Rz^T = [[c, s, 0], [-s, c, 0], [0, 0, 1]]
    D[..., 0, 0], D[..., 0, 1], D[..., 1, 0], D[..., 1, 1] = -s, c, -c, -s
    return D


def forward(encoders: np.ndarray, params: RigParams
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Encoder readings -> sensor pose in {B} with covariances.

    Args:
        encoders: (N, 4) latched [x, y, z] stage position [m] and turntable angle theta [rad].
        params: rig parameters.
    Returns:
        p (N, 3) [m], cov_p (N, 3, 3) [m^2], v (N, 3) unit, cov_v (N, 3, 3).
    """
    e = np.atleast_2d(np.asarray(encoders, float))
    th = e[:, 3]
    RT = np.swapaxes(rotz(th), -1, -2)
    q = e[:, :3] + params.mount - params.axis
    p = np.einsum('nij,nj->ni', RT, q)
    v = RT @ params.beam
    D = _drotz_t(th)
    jq = np.einsum('nij,nj->ni', D, q)
    jv = D @ params.beam
    s2 = params.sigma_theta ** 2
    Sxyz = np.diag(params.sigma_xyz ** 2)
    cov_p = RT @ Sxyz @ np.swapaxes(RT, -1, -2) + s2 * jq[:, :, None] * jq[:, None, :]
    b = params.beam
    Sb = params.sigma_beam ** 2 * (np.eye(3) - np.outer(b, b))
    cov_v = RT @ Sb @ np.swapaxes(RT, -1, -2) + s2 * jv[:, :, None] * jv[:, None, :]
    return p, cov_p, v, cov_v


def inverse(p_b: np.ndarray, theta: np.ndarray, params: RigParams) -> np.ndarray:
    """Plan encoder readings that put the sensor at ``p_b`` (N, 3) in {B} with the turntable at
    ``theta`` (N,) [rad].  Returns encoders (N, 4).  The beam in {B} is then
    Rz(theta)^T beam; callers choose theta so that it is the wanted one."""
    p = np.atleast_2d(np.asarray(p_b, float))
    th = np.broadcast_to(np.asarray(theta, float), (len(p),))
    s = np.einsum('nij,nj->ni', rotz(th), p) + params.axis - params.mount
    return np.column_stack([s, th])


def theta_for_beam(v_b: np.ndarray, params: RigParams) -> float:
    """Turntable angle [rad] that makes the fixed stage beam appear as ``v_b`` in {B}.

    Requires v_b and the stage beam to have the same z component (the turntable rotates about
    z only); raises ``ValueError`` otherwise.  For a vertical beam any angle works: returns 0.
    """
    v = np.asarray(v_b, float) / np.linalg.norm(v_b)
    b = params.beam
    if abs(v[2] - b[2]) > 1e-6:
        raise ValueError(f'beam {v.tolist()} in {{B}} is not reachable with stage beam '
                         f'{b.tolist()} (turntable rotates about z only)')
    if np.hypot(b[0], b[1]) < 1e-9:
        return 0.0
    # v = Rz(th)^T b  =>  angle(v) = angle(b) - th
    return float(np.arctan2(b[1], b[0]) - np.arctan2(v[1], v[0]))
