"""Local noise filtering (LNF), paper eq. (7)-(8), and the product rule (the default).

For every scan point q, its n nearest neighbours (scipy ``cKDTree``, Euclidean, positions in
{B} [m]) are combined with the sigmoid weights of eq. (7)::

    w_{p,q} = 1 / (1 + exp(d_{p,q} / s))                       (eq. 7 with a length scale s)

``rule='average'``, eq. (8) as printed: the weighted sum of the distributions, the point
itself with weight 1/2::

    a_hat_q = A_{q(0:n)} w_q / || A_{q(0:n)} w_q ||_1          (eq. 8)

``rule='product'`` (default): the neighbours as a prior and the point's own distribution as
its likelihood, one step of a Markov-random-field update::

    prior_q = sum_{p=1..n} w_{p,q} a_{q(p)} / sum_{p=1..n} w_{p,q}    (itself left out)
    a_hat_q = a_q * max(prior_q, 1e-6)^beta / || ... ||_1

Eq. (8) averages a point's evidence away whenever its neighbours disagree, so a point whose
own a_i is right but which sits at a medium boundary (its neighbours across it sure of the
other class) is moved across it; the product keeps a sure a_i and lets the neighbours
decide where a_i is unsure.  Chosen on the training scenes (``python bench/eraser_rules.py
--seeds 48 --first-seed 24 --paired 'eq. 8 average,shipped'``, docs/msm.md): LNF + MBS
+0.20 points on held-out scenes (Wilcoxon p < 0.001, fewer cases below an ablation), no
difference on fresh copies of the training scenes.  ``beta = 0`` leaves A unchanged.

Eq. (7) as printed uses the raw distance; in metres at millimetre spacing every weight would
be ~1/2 (a plain average), so the distance is divided by an explicit scale ``s`` [m].  In
eq. (8) the point itself has weight 1/2; the product rule leaves it out of the prior.
``scale=None`` (the default) sets s to the median nearest-neighbour spacing of the scan
points (so the first neighbour weighs ~1/(1+e) = 0.27, the second ~0.12): the measured
spacing of the shipped scenes spans 0.5-8.4 mm (docs/msm.md), so no fixed length suits them
all.  A fixed ``scale`` [m] may be given.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import expit

__all__ = ['DEFAULT_N', 'DEFAULT_SCALE', 'DEFAULT_RULE', 'DEFAULT_BETA', 'RULES', 'PRIOR_FLOOR',
           'MAX_BETA',
           'lnf_weights', 'median_spacing', 'lnf']

DEFAULT_N = 2  # chosen on the training scenes with the BOSS ensemble (docs/msm.md)
DEFAULT_SCALE: float | None = None  # None: median nearest-neighbour spacing of the scan
RULES = ('product', 'average')  # 'average' = eq. (8) as printed
DEFAULT_RULE = 'product'  # chosen on the training scenes (docs/msm.md)
DEFAULT_BETA = 1.0  # exponent of the neighbours' prior (rule 'product')
PRIOR_FLOOR = 1e-6  # a class no neighbour supports keeps this much of the point's own a_i
MAX_BETA = 10.0  # PRIOR_FLOOR ** beta stays a normal float64 (1e-60); beyond ~50 it underflows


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
        scale: float | None = DEFAULT_SCALE, rule: str = DEFAULT_RULE,
        beta: float = DEFAULT_BETA) -> np.ndarray:
    """Filtered distributions A_hat (N, H) from positions x (N, 3) [m] and A (N, H).

    ``n`` neighbours besides the point itself (clipped to N - 1); ``scale`` [m] or None for
    the median nearest-neighbour spacing; ``rule`` 'product' or 'average' (eq. 8), ``beta``
    >= 0 the prior's exponent of 'product'.  Rows of the result sum to 1.
    """
    if rule not in RULES:
        raise ValueError(f'rule must be one of {RULES}, got {rule!r}')
    if not 0.0 <= beta <= MAX_BETA:
        raise ValueError(f'beta must be in [0, {MAX_BETA}], got {beta}')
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
    if rule == 'average':
        out = np.einsum('nk,nkh->nh', w, A[idx])
    else:
        w = np.where(idx == rows[:, None], 0.0, w)  # the prior is the neighbours' alone
        prior = np.einsum('nk,nkh->nh', w, A[idx]) / np.maximum(w.sum(axis=1, keepdims=True),
                                                                 1e-300)
        out = A * np.maximum(prior, PRIOR_FLOOR) ** beta
    return out / out.sum(axis=1, keepdims=True)
