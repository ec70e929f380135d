"""Per-modality surface points and their covariance (paper eq. 2 and 4), vectorised over N.

All positions and directions are in the base frame {B} [m]; ToF is the one-way (equivalent)
time of flight [s]; ``c`` is the sound speed [m/s].

    x = p + c t v                                  (eq. 2)
    Sigma = Sigma_p + J Sigma_Omega J^T            (eq. 4)
    Omega = [t, v^T]^T,  Sigma_Omega = diag(sigma_t^2, Sigma_v),  J = [c v, c t I_3]  (3 x 4)

so ``Sigma = Sigma_p + c^2 sigma_t^2 v v^T + c^2 t^2 Sigma_v`` (p, t and v independent).
"""

from __future__ import annotations

import numpy as np

__all__ = ['cross_covariance', 'jacobian', 'point', 'positions']


def point(p: np.ndarray, v: np.ndarray, tof: np.ndarray, c: float) -> np.ndarray:
    """Eq. (2): ``x = p + c t v``; ``p`` (N, 3) [m], ``v`` (N, 3), ``tof`` (N,) [s] -> (N, 3)."""
    p = np.asarray(p, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    t = np.asarray(tof, dtype=np.float64)
    return p + c * t[..., None] * v


def jacobian(v: np.ndarray, tof: np.ndarray, c: float) -> np.ndarray:
    """Analytic Jacobian of ``c t v`` w.r.t. ``Omega = [t, v]``: (N, 3, 4) = ``[c v, c t I]``."""
    v = np.asarray(v, dtype=np.float64)
    t = np.asarray(tof, dtype=np.float64)
    n = v.shape[0]
    j = np.zeros((n, 3, 4))
    j[:, :, 0] = c * v
    j[:, :, 1:] = (c * t)[:, None, None] * np.eye(3)[None]
    return j


def positions(p: np.ndarray, cov_p: np.ndarray, v: np.ndarray, cov_v: np.ndarray,
              tof: np.ndarray, sigma_tof: np.ndarray, c: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (2) and (4) for N pulses of one modality.

    ``p`` (N, 3) [m], ``cov_p`` (N, 3, 3) or (N, 9) [m^2], ``v`` (N, 3) unit, ``cov_v``
    (N, 3, 3) or (N, 9), ``tof`` (N,) one-way [s], ``sigma_tof`` (N,) [s], ``c`` [m/s].
    Returns ``x`` (N, 3) [m] and ``cov`` (N, 3, 3) [m^2] (NaN rows where ``tof`` is NaN).
    """
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    n = p.shape[0]
    cov_p = np.asarray(cov_p, dtype=np.float64).reshape(n, 3, 3)
    cov_v = np.asarray(cov_v, dtype=np.float64).reshape(n, 3, 3)
    t = np.asarray(tof, dtype=np.float64).reshape(n)
    s = np.asarray(sigma_tof, dtype=np.float64).reshape(n)
    x = point(p, v, t, c)
    # J Sigma_Omega J^T written out (block-diagonal Sigma_Omega), avoiding (N,4,4) products
    cov = (cov_p + (c * s)[:, None, None] ** 2 * v[:, :, None] * v[:, None, :]
           + (c * t)[:, None, None] ** 2 * cov_v)
    return x, cov


def cross_covariance(cov_p: np.ndarray, cov_v: np.ndarray, tof_a: np.ndarray,
                     tof_b: np.ndarray, c: float) -> np.ndarray:
    """Cov(x_a, x_b) of two points of the same pulse (same p and v, independent ToFs):
    ``Sigma_p + c^2 t_a t_b Sigma_v`` (N, 3, 3) [m^2]. Used by correlated fusion."""
    n = np.asarray(tof_a).size
    cov_p = np.asarray(cov_p, dtype=np.float64).reshape(n, 3, 3)
    cov_v = np.asarray(cov_v, dtype=np.float64).reshape(n, 3, 3)
    ta = np.asarray(tof_a, dtype=np.float64).reshape(n)
    tb = np.asarray(tof_b, dtype=np.float64).reshape(n)
    return cov_p + (c * c * ta * tb)[:, None, None] * cov_v
