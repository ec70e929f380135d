"""Partitioning Around Medoids (PAM: BUILD + SWAP, Kaufman & Rousseeuw 1990).

Works on a precomputed dissimilarity matrix ``D`` (n, n), which may be asymmetric.
Convention: ``D[i, m]`` is the dissimilarity of *point* i to *medoid* m; the objective is
``cost = sum_i min_{m in medoids} D[i, m]``.

BUILD: the first medoid minimises ``sum_i D[i, m]``; each next one maximises the total gain
``sum_i max(d_near_i - D[i, j], 0)``.  SWAP: every (medoid, non-medoid) exchange is evaluated
at once with the FastPAM1 decomposition (Schubert & Rousseeuw 2019) of the cost change, and
the best exchange is applied while it lowers the cost (classic "best swap" PAM; result is the
same local optimum class as the original algorithm).  Vectorised in numpy, chunked over
candidates to bound memory.  Deterministic: ties go to the lowest index (medoid slot first,
then candidate).  Own implementation (no GPL code).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ['PAMResult', 'pam', 'clara', 'assign', 'total_cost']

_CHUNK = 4_000_000  # matrix entries per SWAP evaluation block


@dataclass
class PAMResult:
    """medoids: sorted point indices (k,); labels: index into medoids (n,); cost: objective;
    n_swaps: number of SWAP steps applied (at most max_iter)."""

    medoids: np.ndarray
    labels: np.ndarray
    cost: float
    n_swaps: int


def assign(D: np.ndarray, medoids: np.ndarray) -> np.ndarray:
    """Index (into ``medoids``) of each point's nearest medoid by D[point, medoid]."""
    return np.argmin(D[:, medoids], axis=1)


def total_cost(D: np.ndarray, medoids: np.ndarray) -> float:
    """sum_i min_m D[i, m]."""
    return float(D[:, medoids].min(axis=1).sum())


def _build(D: np.ndarray, k: int) -> list[int]:
    n = D.shape[0]
    medoids = [int(np.argmin(D.sum(axis=0)))]
    dn = D[:, medoids[0]].copy()
    is_med = np.zeros(n, dtype=bool)
    is_med[medoids[0]] = True
    for _ in range(1, k):
        gain = np.zeros(n)
        step = max(1, _CHUNK // n)
        for a in range(0, n, step):
            gain[a:a + step] = np.maximum(dn[:, None] - D[:, a:a + step], 0.0).sum(axis=0)
        gain[is_med] = -np.inf
        j = int(np.argmax(gain))
        medoids.append(j)
        is_med[j] = True
        dn = np.minimum(dn, D[:, j])
    return medoids


def _cluster_sum(out: np.ndarray, near: np.ndarray, t: np.ndarray) -> None:
    """out[c] += sum of rows of t whose point belongs to cluster c (sorted reduceat)."""
    order = np.argsort(near, kind='stable')
    labs = near[order]
    starts = np.flatnonzero(np.r_[True, labs[1:] != labs[:-1]])
    out[labs[starts]] += np.add.reduceat(t[order], starts, axis=0)


def pam(D: np.ndarray, k: int, max_iter: int = 200) -> PAMResult:
    """Cluster n points into k clusters from D (n, n) [any units]; see module docstring."""
    D = np.asarray(D)
    if D.dtype != np.float32:
        D = D.astype(np.float64)  # float32 input is kept (half the memory traffic)
    if D.ndim != 2 or D.shape[0] != D.shape[1]:
        raise ValueError(f'D must be square, got {D.shape}')
    if not np.all(np.isfinite(D)):
        raise ValueError('D contains NaN or inf')
    n = D.shape[0]
    if k < 1:
        raise ValueError('k must be >= 1')
    if n == 0:
        return PAMResult(np.zeros(0, int), np.zeros(0, int), 0.0, 0)
    if k >= n:
        med = np.arange(n)
        return PAMResult(med, assign(D, med), total_cost(D, med), 0)
    medoids = np.array(_build(D, k), dtype=np.int64)
    is_med = np.zeros(n, dtype=bool)
    is_med[medoids] = True
    n_swaps = 0
    tol = 1e-12 * max(1.0, float(np.abs(D).max()))
    rows = np.arange(n)
    step = int(min(n, max(16, _CHUNK // n)))

    def state() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        Dm = D[:, medoids]
        order = np.argsort(Dm, axis=1, kind='stable')
        near = order[:, 0]
        dn = Dm[rows, near]
        ds = Dm[rows, order[:, 1]] if k > 1 else np.full(n, np.inf, dtype=D.dtype)
        return near, dn, ds

    near, dn, ds = state()
    since_swap = 0  # candidates evaluated since the last applied swap
    a = 0
    for _ in range(max_iter * max(1, n // step + 1)):
        Dc = D[:, a:a + step]
        # FastPAM1: delta(m_i, j) = sum_o min(D[o,j] - dn_o, 0)
        #                         + sum_{o in C_i} max(min(D[o,j], ds_o) - dn_o, 0)
        shared = np.minimum(Dc - dn[:, None], 0.0).sum(axis=0)
        t = np.maximum(np.minimum(Dc, ds[:, None]) - dn[:, None], 0.0)
        per = np.zeros((k, Dc.shape[1]), dtype=D.dtype)
        np.add.at(per, near, t) if n < 64 else _cluster_sum(per, near, t)
        delta = shared[None, :] + per
        delta[:, is_med[a:a + step]] = np.inf
        best = int(np.argmin(delta))
        i, jj = divmod(best, Dc.shape[1])
        width = Dc.shape[1]
        if delta[i, jj] < -tol:
            is_med[medoids[i]] = False
            medoids[i] = a + jj
            is_med[a + jj] = True
            n_swaps += 1
            near, dn, ds = state()
            since_swap = 0
            if n_swaps >= max_iter:
                break
            continue  # re-evaluate the same block with the new medoids
        since_swap += width
        if since_swap >= n:
            break  # a full pass without an improving swap: local optimum
        a = a + step if a + step < n else 0
    medoids = np.sort(medoids)
    return PAMResult(medoids, assign(D, medoids), total_cost(D, medoids), n_swaps)


def clara(cost_block: Callable[[np.ndarray, np.ndarray], np.ndarray], n: int, k: int,
          n_draws: int = 5, sample_size: int | None = None, seed: int = 0) -> PAMResult:
    """CLARA (Kaufman & Rousseeuw 1990, ch. 3): PAM on random samples, for large n.

    ``cost_block(rows, cols)`` returns the dissimilarities D[rows][:, cols] (same convention
    D[point, medoid]); the full n x n matrix is never formed.  Each draw runs PAM on a sample
    of ``sample_size`` points (default max(40 + 2k, 200)) that also holds the best medoids so
    far, assigns all n points to its medoids, and the draw of least total cost wins.
    Deterministic for a given ``seed``.
    """
    if k < 1:
        raise ValueError('k must be >= 1')
    m = int(min(n, sample_size or max(40 + 2 * k, 200)))
    if m >= n or k >= n:
        allp = np.arange(n)
        return pam(cost_block(allp, allp), k)
    rng = np.random.default_rng(seed)
    allp = np.arange(n)
    best: PAMResult | None = None
    for _ in range(max(1, n_draws)):
        keep = best.medoids if best is not None else np.zeros(0, np.int64)
        rest = np.setdiff1d(allp, keep)
        idx = np.union1d(keep, rng.choice(rest, size=m - keep.size, replace=False))
        sub = pam(cost_block(idx, idx), k)
        med = idx[sub.medoids]
        Dm = cost_block(allp, med)
        cost = float(Dm.min(axis=1).sum())
        if best is None or cost < best.cost:
            best = PAMResult(med, np.argmin(Dm, axis=1), cost, sub.n_swaps)
    assert best is not None
    return best
