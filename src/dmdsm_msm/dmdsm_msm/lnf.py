"""Local noise filtering (LNF), paper eq. (7)-(8).

For every scan point q, its n nearest neighbours (scipy ``cKDTree``, Euclidean, positions in
{B} [m]) *and the point itself* (d = 0) are combined::

    w_{p,q} = 1 / (1 + exp(d_{p,q} / s))                       (eq. 7 with a length scale s)
    a_hat_q = A_{q(0:n)} w_q / || A_{q(0:n)} w_q ||_1          (eq. 8)

Eq. (7) as printed uses the raw distance; in metres at millimetre spacing every weight would
be ~1/2 (a plain average), so the distance is divided by an explicit scale ``s`` [m].  The
point itself always has weight 1/2.  ``scale=None`` (the default) sets s to the median
nearest-neighbour spacing of the scan points (so the first neighbour weighs ~1/(1+e) = 0.27,
the second ~0.12): the measured spacing of the shipped scenes spans 0.5-8.4 mm
(docs/msm.md), so no fixed length suits them all.  A fixed ``scale`` [m] may be given.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import expit

__all__ = ['DEFAULT_N', 'DEFAULT_SCALE', 'lnf_weights', 'median_spacing', 'lnf']

DEFAULT_N = 2  # chosen on the training scenes with the BOSS ensemble (docs/msm.md)
DEFAULT_SCALE: float | None = None  # None: median nearest-neighbour spacing of the scan


def lnf_weights(d: np.ndarray, scale: float) -> np.ndarray:
    """Sigmoid weights of eq. (7): 1 / (1 + exp(d / scale)); d and scale in metres."""
    if not scale > 0:
        raise ValueError(f'scale must be > 0 [m], got {scale}')
    return expit(-np.asarray(d, dtype=np.float64) / scale)


def median_spacing(x: np.ndarray) -> float:
    """Median distance [m] from each point to its nearest other point (0 if < 2 points)."""
    x = np.asarray(x, dtype=np.float64)
    if x.shape[0] < 2:
        return 0.0
    d, _ = cKDTree(x).query(x, k=2)
    return float(np.median(d[:, 1]))


def lnf(x: np.ndarray, A: np.ndarray, n: int = DEFAULT_N,
        scale: float | None = DEFAULT_SCALE) -> np.ndarray:
    """Filtered distributions A_hat (N, H) from positions x (N, 3) [m] and A (N, H).

    ``n`` neighbours besides the point itself (clipped to N - 1); ``scale`` [m] or None for
    the median nearest-neighbour spacing.  Rows of the result sum to 1.
    """
    x = np.asarray(x, dtype=np.float64)
    A = np.asarray(A, dtype=np.float64)
    if x.ndim != 2 or A.ndim != 2 or x.shape[0] != A.shape[0]:
        raise ValueError(f'x (N, D) and A (N, H) must agree, got {x.shape} and {A.shape}')
    if n < 0:
        raise ValueError('n must be >= 0')
    N = x.shape[0]
    if N == 0:
        return A.copy()
    k = int(min(n, N - 1)) + 1
    d, idx = cKDTree(x).query(x, k=k)
    d = d.reshape(N, k)
    idx = idx.reshape(N, k)
    # coincident points may push the point itself out of its own list: put it back first
    rows = np.arange(N)
    has_self = (idx == rows[:, None]).any(axis=1)
    idx[~has_self, -1] = rows[~has_self]
    d[~has_self, -1] = 0.0
    if scale is None:
        scale = median_spacing(x)
        if not scale > 0:
            scale = 1e-3  # all points coincide: any scale gives equal weights
    w = lnf_weights(d, scale)
    out = np.einsum('nk,nkh->nh', w, A[idx])
    return out / out.sum(axis=1, keepdims=True)
