"""MLE fusion of the OA and US points of each pulse (paper eq. 5-6), vectorised over N.

Positions are in {B} [m], covariances [m^2]. For both modalities present, eq. (5) has the
closed form of eq. (6)::

    Sigma_hat = (Sigma_o^-1 + Sigma_u^-1)^-1
    x_hat     = Sigma_hat (Sigma_o^-1 x_o + Sigma_u^-1 x_u)

The per-modality covariances are nearly singular in directions where only pose noise enters
(e.g. a sub-micrometre Sigma_p across the beam), so they are never inverted one by one. We use
the algebraically identical form that only solves with their (much better conditioned) sum
``S = Sigma_o + Sigma_u``::

    Sigma_hat = Sigma_o S^-1 Sigma_u,    x_hat = x_o + Sigma_o S^-1 (x_u - x_o)

with a jitter ``jitter * tr(S) / 3 * I`` added to S (default 1e-12 relative, far below any
physical variance) so an exactly singular sum (both covariances zero along a direction) still
solves. Single-modality pulses pass through unchanged; pulses with no modality are excluded
(NaN position/covariance, modality code 0; use ``modality > 0`` to select valid rows).

Eq. (5)-(6) treat the two points as independent, but they share the pose (p, v), so the
fused covariance understates the pose part. ``fuse(..., cross_cov=Cov(x_o, x_u))`` (see
``dmdsm_tof.positions.cross_covariance``) instead gives the best linear unbiased fusion of
correlated estimates (Bar-Shalom & Campo 1986), which accounts for the shared pose; when
only the per-modality points, covariances, sigma_tof and v are at hand (the /dmdsm/tof/points
fields), :func:`shared_pose_cross_cov` recovers that cross-covariance from them. On the
simulated aluminium slot the eq. (5)-(6) covariance gives a mean NEES of ~5 (3 expected), the
cross-covariance fusion ~3.0 (docs/tof_fusion.md).
"""

from __future__ import annotations

import numpy as np

__all__ = ['FUSED', 'OA_ONLY', 'US_ONLY', 'EXCLUDED', 'fuse', 'fuse_pair',
           'nees', 'nees_interval', 'shared_pose_cross_cov']

EXCLUDED = 0
OA_ONLY = 1
US_ONLY = 2
FUSED = 3


def _as_cov(c: np.ndarray, n: int) -> np.ndarray:
    return np.asarray(c, dtype=np.float64).reshape(n, 3, 3)


def _sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def fuse_pair(x_o: np.ndarray, cov_o: np.ndarray, x_u: np.ndarray, cov_u: np.ndarray,
              cross_cov: np.ndarray | None = None, jitter: float = 1e-12,
              rank_tol: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Fuse N point pairs that both exist. ``x_*`` (N, 3) [m], ``cov_*`` (N, 3, 3) [m^2].

    ``cross_cov``: optional Cov(x_o, x_u) (N, 3, 3); None = independent (paper eq. 5-6).
    With ``cross_cov`` the gain uses a pseudo-inverse of ``D = Cov(x_u - x_o)``, keeping only
    eigen-directions above ``rank_tol`` x its largest eigenvalue. For two points of one pulse
    D is ``c^2 (s_o^2 + s_u^2) v v^T`` plus a transverse ``c^2 (t_o - t_u)^2 Sigma_v``, which
    only comes from evaluating the lever arm c t at two slightly different ToF estimates
    (relative size <~ 10 sigma_v^2, i.e. < 1e-4 for sigma_v < 3 mrad); inverting it would
    claim to observe the beam-direction error, which x_u - x_o (exactly along v) cannot.
    Returns ``x_hat`` (N, 3) and ``cov_hat`` (N, 3, 3).
    """
    x_o = np.asarray(x_o, dtype=np.float64).reshape(-1, 3)
    n = x_o.shape[0]
    x_u = np.asarray(x_u, dtype=np.float64).reshape(n, 3)
    so, su = _sym(_as_cov(cov_o, n)), _sym(_as_cov(cov_u, n))
    eye = np.eye(3)[None]
    if cross_cov is None:
        s = so + su
        s = s + (jitter * np.trace(s, axis1=1, axis2=2) / 3.0)[:, None, None] * eye
        # gain K = Sigma_o S^-1 = (S^-1 Sigma_o)^T
        k = np.swapaxes(np.linalg.solve(s, so), 1, 2)
        cov = _sym(k @ su)
    else:
        sx = _as_cov(cross_cov, n)
        a = so - sx
        d = _sym(so + su - sx - np.swapaxes(sx, 1, 2))
        # D is rank-deficient when the two points differ only along the beam: pseudo-inverse
        w, q = np.linalg.eigh(d)
        tol = np.maximum(w[:, -1:], 0.0) * rank_tol
        winv = np.where(w > tol, 1.0 / np.where(w > tol, w, 1.0), 0.0)
        dp = (q * winv[:, None, :]) @ np.swapaxes(q, 1, 2)
        k = a @ dp
        cov = _sym(so - k @ np.swapaxes(a, 1, 2))
    x = x_o + np.einsum('nij,nj->ni', k, x_u - x_o)
    return x, cov


def shared_pose_cross_cov(cov_o: np.ndarray, sigma_o: np.ndarray, cov_u: np.ndarray,
                          sigma_u: np.ndarray, v: np.ndarray, c: float) -> np.ndarray:
    """Cov(x_o, x_u) of the two points of one pulse from what the ToF points carry.

    Eq. (4) gives ``Sigma_k = Sigma_p + c^2 s_k^2 v v^T + c^2 t_k^2 Sigma_v``; the shared pose
    part ``Sigma_p + c^2 t^2 Sigma_v`` is therefore ``Sigma_k - c^2 s_k^2 v v^T``. We average
    the two modalities' versions (they differ only by the O((t_o - t_u) / t) lever-arm term
    that :func:`fuse_pair` ignores anyway). ``cov_*`` (N, 3, 3) [m^2], ``sigma_*`` (N,) ToF
    std [s], ``v`` (N, 3) beam directions, ``c`` [m/s]. Returns (N, 3, 3).
    """
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    n = v.shape[0]
    vv = v[:, :, None] * v[:, None, :]
    so = np.asarray(sigma_o, dtype=np.float64).reshape(n)
    su = np.asarray(sigma_u, dtype=np.float64).reshape(n)
    return 0.5 * (_as_cov(cov_o, n) - (c * so)[:, None, None] ** 2 * vv
                  + _as_cov(cov_u, n) - (c * su)[:, None, None] ** 2 * vv)


def fuse(x_o: np.ndarray, cov_o: np.ndarray, found_o: np.ndarray, x_u: np.ndarray,
         cov_u: np.ndarray, found_u: np.ndarray, cross_cov: np.ndarray | None = None,
         jitter: float = 1e-12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pulse fusion with pass-through (architecture 'Fusion' contract).

    ``x_o``/``x_u`` (N, 3) [m], ``cov_o``/``cov_u`` (N, 3, 3) [m^2], ``found_*`` (N,) bool.
    Returns ``x`` (N, 3), ``cov`` (N, 3, 3), ``modality`` (N,) uint8: 1 OA only, 2 US only,
    3 fused, 0 excluded (neither found; x and cov NaN).
    """
    x_o = np.asarray(x_o, dtype=np.float64).reshape(-1, 3)
    n = x_o.shape[0]
    x_u = np.asarray(x_u, dtype=np.float64).reshape(n, 3)
    co, cu = _as_cov(cov_o, n), _as_cov(cov_u, n)
    fo = np.asarray(found_o, dtype=bool).reshape(n)
    fu = np.asarray(found_u, dtype=bool).reshape(n)
    x = np.full((n, 3), np.nan)
    cov = np.full((n, 3, 3), np.nan)
    mod = np.zeros(n, dtype=np.uint8)
    oa = fo & ~fu
    us = fu & ~fo
    both = fo & fu
    x[oa], cov[oa], mod[oa] = x_o[oa], co[oa], OA_ONLY
    x[us], cov[us], mod[us] = x_u[us], cu[us], US_ONLY
    if np.any(both):
        xc = None if cross_cov is None else _as_cov(cross_cov, n)[both]
        x[both], cov[both] = fuse_pair(x_o[both], co[both], x_u[both], cu[both], xc, jitter)
        mod[both] = FUSED
    return x, cov, mod


def nees(x: np.ndarray, cov: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared ``e^T Sigma^-1 e`` per point, ``e = x - truth``.

    ``x``, ``truth`` (N, 3) [m] (truth: where the true beam meets the true surface, the
    simulator's ``surface_point``), ``cov`` (N, 3, 3) [m^2]. Returns (N,).
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    e = x - np.asarray(truth, dtype=np.float64).reshape(-1, 3)
    c = _as_cov(cov, x.shape[0])
    return np.einsum('ni,ni->n', e, np.linalg.solve(c, e[..., None])[..., 0])


def nees_interval(n: int, dof: int = 3, level: float = 0.95) -> tuple[float, float]:
    """Two-sided interval of the mean NEES of ``n`` consistent ``dof``-dimensional estimates:
    ``[chi2_{a/2}(dof n) / n, chi2_{1-a/2}(dof n) / n]`` with ``a = 1 - level``."""
    from scipy.stats import chi2

    a = 1.0 - level
    return float(chi2.ppf(a / 2, dof * n) / n), float(chi2.ppf(1 - a / 2, dof * n) / n)
