"""Medium boundary searching (MBS), paper eq. (9)-(13), with the LNF / MBS switches.

Inputs: scan-point positions x (N, 3) in {B} [m], the initial BOSS distributions A (N, H)
(rows sum to 1, strictly positive, see ``boss.prob_floor``) and optionally extra points
(interpolated contour points, (N_E - N, 3) [m]) that only receive labels.

Steps (``msm_labels``):

1. LNF (eq. 7 weights; eq. 8's average or, by default, the product rule of ``lnf.py``)
   gives A_hat (switch ``use_lnf``; off: A_hat = A).
2. Cost (eq. 9-10): ``C[p, q] = ||x_p - x_q|| / dist_scale + lam * KL(a_hat_p || a_hat_q)``
   (``dist_scale`` [m], default 5 mm; None = median scan spacing).
   PAM convention ``C[point, medoid]``: the point's distribution is the first (reference)
   argument and the medoid's the second, i.e. the expected extra code length (nats) of
   describing the point with its medoid's distribution.  A medoid that is confident in a
   class other than the point's is penalised heavily, while a point that is merely uncertain
   costs little.  Distributions are floored at ``KL_FLOOR`` and renormalised first so the
   KL stays finite.
3. Initial PAM into ``k_c`` clusters (``min(k_c, N)``); above ``pam_max_n`` points (default
   400) PAM runs as CLARA (Kaufman & Rousseeuw's sampled PAM, 5 draws of 200 points, costs
   computed block-wise) so a 5,000-point map needs no 25M-entry matrix.  A cluster is a
   boundary-crossing cluster (BCC) when its members do not all have the same ``argmax`` of A_hat.
4. ``k_s``-stage bisecting PAM: at each stage every current BCC (with >= 2 members) is split
   into 2 by PAM on its own sub-matrix of C; children that are BCCs go to the next stage,
   the others are final.  Members of the BCCs left after ``k_s`` stages get A_hat_i := a_i
   (LNF undone) when their own a_i puts at least ``restore_min`` (default 0.8) on its top
   class; ``restore_min = 0`` restores every member, as the paper does.  The restore is
   there to protect a boundary point's own evidence from its neighbours across the
   boundary; a member whose own evidence is weak has none to protect and restoring it only
   brings its classification noise back (chosen on the training scenes, docs/msm.md).
   ``k_s = 0`` uses the initial BCCs.  (Switch ``use_mbs``; off: no clustering, no restore.)
5. Scan labels eq. (11): ``l_i = argmax_h a_hat_i`` (ties: lowest class index).
6. Medium boundaries eq. (12): one linear soft-margin SVM (``sklearn.svm.LinearSVC``) per
   pair: coordinates centred on the pair's mean and divided by their RMS spread (isotropic,
   so the geometry is kept), ``C = svm_c`` (default 1000, chosen on the training scenes:
   close to eq. 12's hard margin), squared-hinge loss solved in the primal (default;
   ``svm_loss='hinge'`` gives the classic L1 soft margin, ~70x slower).  Eq. 12's hard margin
   has no solution when a label is wrong away from the boundary, and a soft margin is
   dragged towards such a point, so the fit is *trimmed*: the points the plane puts on the
   wrong side are left out and the SVM refitted, up to ``svm_trim`` (default 3) times,
   stopping when nothing changes or a class would be left without points.  The left-out
   points still get their label from the plane in step 7.  Each point's slack is weighted
   by how sure its label is (``svm_weight='margin'``: the gap between the two largest
   entries of its final a_hat, floored at 1e-3), so a near-tie such as 0.54 / 0.46 costs
   little when the plane leaves it on the other side; ``svm_weight='none'`` is eq. 12's
   unweighted fit.
   Measured on 5,000 noisy collinear points: libsvm ``SVC(kernel='linear')`` 60 s, hinge dual
   0.3 s, squared hinge primal 4 ms, all three at the same boundary (+-0.1 mm).  One SVM
   per *adjacent* pair of classes present in the scan labels.  Classes c and c' are adjacent
   when some scan point of c and some scan point of c' are mutual nearest neighbours among
   the points of a different label (always true for two non-empty classes).  Each hyperplane
   is stored in metres with unit normal: ``k . x >= b`` <=> side of class ``c1``, where c1
   is the SVM's positive class, the larger label index of the pair.
7. Final labels eq. (13) for scan and extra points: take the label c_a of the nearest scan
   point and the label c_b of the nearest scan point labelled differently; if (c_a, c_b) has a
   hyperplane the point gets ``c1`` when ``k . x >= b`` (a point exactly on the hyperplane
   gets c1) and ``c2`` otherwise; else it keeps c_a.  With two classes this is exactly eq.
   (13) with one hyperplane for all points.

Ablations (paper Table II): initial = ``argmax A``; LNF only = ``use_lnf=True,
use_mbs=False`` (LNF then SVM labelling); MBS only = ``use_lnf=False, use_mbs=True``;
LNF + MBS = both on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .lnf import DEFAULT_BETA, DEFAULT_N, DEFAULT_RULE, DEFAULT_SCALE, lnf, median_spacing
from .pam import PAMResult, clara, pam

__all__ = ['KL_FLOOR', 'MBSConfig', 'Hyperplane', 'MBSResult', 'kl_matrix', 'cost_matrix',
           'cost_block', 'find_bccs', 'restore_mask', 'svm_weights', 'fit_boundaries',
           'assign_labels', 'msm_labels']

KL_FLOOR = 1e-6


@dataclass
class MBSConfig:
    """Parameters of LNF + MBS (lengths in metres)."""

    use_lnf: bool = True
    use_mbs: bool = True
    lnf_n: int = DEFAULT_N
    lnf_scale: float | None = DEFAULT_SCALE  # [m]; None = median scan spacing
    lnf_rule: str = DEFAULT_RULE          # 'product' (own a_i x neighbours' prior) or
                                          # 'average' (eq. 8 as printed), see lnf.py
    lnf_beta: float = DEFAULT_BETA        # exponent of the neighbours' prior ('product')
    k_c: int = 6                          # initial PAM clusters
    k_s: int = 2                          # bisecting stages per BCC
    lam: float = 1.0                      # weight of the KL term [1 / nat]
    dist_scale: float | None = 0.005      # [m] distance normalisation of eq. 9; None = median
                                          # nearest-neighbour spacing of the scan
    svm_c: float = 1000.0                 # soft-margin penalty (RMS-normalised coordinates)
    svm_loss: str = 'squared_hinge'       # or 'hinge' (slower dual solver)
    svm_trim: int = 3                     # refits without the points the last plane
                                          # misclassifies (0 = one plain soft-margin fit)
    restore_min: float = 0.8              # LNF undone for a final-BCC member only when its
                                          # own max a_i >= this (0 = every member, the paper)
    svm_weight: str = 'margin'            # slack weight per scan point: 'margin' = top-two
                                          # margin of its final a_hat; 'none' = eq. 12 as is
    pam_max_n: int = 400                  # above this many points PAM runs as CLARA
    seed: int = 0                         # CLARA sampling seed


@dataclass
class Hyperplane:
    """Medium boundary k . x = b in {B}: |k| = 1, b [m]; k . x >= b -> class c1, else c2."""

    k: np.ndarray
    b: float
    c1: int
    c2: int

    def side(self, x: np.ndarray) -> np.ndarray:
        """Signed distance k . x - b [m] of points x (n, 3)."""
        return np.asarray(x, dtype=np.float64) @ self.k - self.b


@dataclass
class MBSResult:
    """labels: final scan-point labels (eq. 13) (N,); labels_eq11: argmax of the final
    distributions (N,); labels_extra: labels of the extra points (N_extra,); probabilities:
    final a_hat (N, H); hyperplanes: medium boundaries; bcc_member: members of the BCCs left
    after k_s stages (N,); bcc_initial: members of the initial BCCs (N,); clusters: initial
    PAM cluster of each point (N,), -1 when MBS is off; restored: the points whose LNF was
    undone (bcc_member with max a_i >= restore_min) (N,)."""

    labels: np.ndarray
    labels_eq11: np.ndarray
    labels_extra: np.ndarray
    probabilities: np.ndarray
    hyperplanes: list[Hyperplane] = field(default_factory=list)
    bcc_member: np.ndarray | None = None
    bcc_initial: np.ndarray | None = None
    clusters: np.ndarray | None = None
    restored: np.ndarray | None = None


def restore_mask(A: np.ndarray, bcc_final: np.ndarray, min_p: float) -> np.ndarray:
    """The final-BCC members whose LNF is undone: those whose own distribution a_i puts at
    least ``min_p`` on its top class (``min_p = 0``: every member, as in the paper)."""
    return np.asarray(bcc_final, bool) & (np.asarray(A).max(axis=1) >= min_p)


def svm_weights(A_hat: np.ndarray, rule: str = 'margin') -> np.ndarray | None:
    """Per-point slack weights of the boundary SVM: ``'margin'`` = the gap between the two
    largest entries of the final a_hat (floored at 1e-3, so a tie still counts a little);
    ``'none'`` (or fewer than two classes) = None, every point weighs 1 (eq. 12 as is)."""
    if rule == 'none' or A_hat.shape[1] < 2:
        return None
    if rule != 'margin':
        raise ValueError(f"svm_weight must be 'margin' or 'none', got {rule!r}")
    top2 = np.partition(A_hat, -2, axis=1)[:, -2:]
    return np.maximum(top2[:, 1] - top2[:, 0], 1e-3)


def _floor(A: np.ndarray) -> np.ndarray:
    A = np.maximum(np.asarray(A, dtype=np.float64), KL_FLOOR)
    return A / A.sum(axis=1, keepdims=True)


def kl_matrix(P: np.ndarray, Q: np.ndarray | None = None) -> np.ndarray:
    """KL[p, q] = sum_h P[p,h] log(P[p,h] / Q[q,h]) [nats], (n_p, n_q); rows floored first."""
    P = _floor(P)
    Q = P if Q is None else _floor(Q)
    return np.maximum((P * np.log(P)).sum(axis=1)[:, None] - P @ np.log(Q).T, 0.0)


def cost_matrix(x: np.ndarray, A: np.ndarray, lam: float, dist_scale: float,
                dtype: type = np.float64) -> np.ndarray:
    """Eq. (9): C[p, q] = ||x_p - x_q|| / dist_scale + lam * KL(a_p || a_q) (dimensionless)."""
    x = np.asarray(x, dtype=np.float64)
    sq = (x * x).sum(axis=1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * x @ x.T, 0.0)
    C = np.sqrt(d2) / dist_scale + lam * kl_matrix(A)
    np.fill_diagonal(C, 0.0)
    return C.astype(dtype, copy=False)


def cost_block(x: np.ndarray, A: np.ndarray, lam: float, dist_scale: float
               ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """``f(rows, cols)`` -> eq. (9) costs C[rows][:, cols] without forming the full matrix."""
    x = np.asarray(x, dtype=np.float64)
    P = _floor(A)
    logP = np.log(P)
    ent = (P * logP).sum(axis=1)

    sq = (x * x).sum(axis=1)

    def f(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        d = np.sqrt(np.maximum(sq[rows, None] + sq[None, cols] - 2.0 * x[rows] @ x[cols].T, 0.0))
        kl = np.maximum(ent[rows, None] - P[rows] @ logP[cols].T, 0.0)
        c = d / dist_scale + lam * kl
        c[rows[:, None] == cols[None, :]] = 0.0
        return c

    return f


def _is_bcc(labels: np.ndarray) -> bool:
    return labels.size > 0 and bool(np.any(labels != labels[0]))


def _cluster(C: np.ndarray | Callable[[np.ndarray, np.ndarray], np.ndarray],
             members: np.ndarray, k: int, pam_max_n: int, seed: int) -> PAMResult:
    """PAM on the sub-problem ``members`` (CLARA above pam_max_n points)."""
    if callable(C):
        if members.size > pam_max_n:
            return clara(lambda r, c: C(members[r], members[c]), members.size, k, seed=seed)
        return pam(C(members, members), k)
    return pam(C[np.ix_(members, members)], k)


def find_bccs(C: np.ndarray | Callable[[np.ndarray, np.ndarray], np.ndarray],
              labels: np.ndarray, k_c: int, k_s: int, pam_max_n: int = 400, seed: int = 0
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 3-4 on a cost matrix C (N, N) or a ``cost_block`` function.

    Returns (clusters (N,), initial BCC members (N,) bool, final BCC members (N,) bool).
    """
    N = labels.size
    res = _cluster(C, np.arange(N), int(min(k_c, N)), pam_max_n, seed)
    clusters = res.labels
    initial = np.zeros(N, dtype=bool)
    queue = []
    for c in range(res.medoids.size):
        members = np.flatnonzero(clusters == c)
        if _is_bcc(labels[members]):
            initial[members] = True
            queue.append(members)
    for _ in range(k_s):
        nxt = []
        for members in queue:
            if members.size < 2:
                continue
            sub = _cluster(C, members, 2, pam_max_n, seed)
            for c in range(sub.medoids.size):
                child = members[sub.labels == c]
                if _is_bcc(labels[child]):
                    nxt.append(child)
        queue = nxt
    final = np.zeros(N, dtype=bool)
    for members in queue:
        final[members] = True
    return clusters, initial, final


def _nearest_other(x: np.ndarray, labels: np.ndarray, q: np.ndarray, q_labels: np.ndarray
                   ) -> np.ndarray:
    """Index (into x) of the nearest point of x whose label differs from q_labels; -1 if none."""
    out = np.full(q.shape[0], -1, dtype=np.int64)
    for c in np.unique(q_labels):
        other = np.flatnonzero(labels != c)
        if other.size == 0:
            continue
        sel = q_labels == c
        _, j = cKDTree(x[other]).query(q[sel], k=1)
        out[sel] = other[j]
    return out


def _fit_pair(z: np.ndarray, y: np.ndarray, C: float, loss: str, trim: int,
              weight: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """(w, w0) of ``w . z + w0 >= 0 <=> y == 1`` on normalised coordinates z (n, 3).

    Eq. (12) is a hard margin, infeasible when a label is wrong far from the boundary; a
    soft margin lets such a point drag the plane towards it (squared hinge: by its squared
    distance).  So after each fit the points the plane puts on the wrong side are left out
    and the SVM is refitted, at most ``trim`` times, stopping when nothing changes or one
    class would be left out entirely.  ``weight`` (n,): per-point slack weights (None = 1).
    """
    from sklearn.svm import LinearSVC  # here: importing scikit-learn costs ~1 s

    keep = np.ones(y.size, dtype=bool)
    for _ in range(max(int(trim), 0) + 1):
        svm = LinearSVC(C=C, loss=loss, dual=(loss == 'hinge'), intercept_scaling=10.0,
                        max_iter=20000).fit(
                            z[keep], y[keep],
                            sample_weight=None if weight is None else weight[keep])
        w, w0 = svm.coef_[0], float(svm.intercept_[0])
        right = (z @ w + w0 >= 0.0) == (y == 1)
        if np.array_equal(right, keep) or np.unique(y[right]).size < 2:
            break
        keep = right
    return w, w0


def fit_boundaries(x: np.ndarray, labels: np.ndarray, C: float = 1.0,
                   loss: str = 'squared_hinge', trim: int = 0,
                   weight: np.ndarray | None = None) -> list[Hyperplane]:
    """Eq. (12): one linear SVM hyperplane per adjacent pair of labels (see module doc);
    ``trim`` refits without the points the previous plane misclassifies (:func:`_fit_pair`);
    ``weight`` (N,): per-point slack weights (:func:`svm_weights`; None = all 1)."""
    x = np.asarray(x, dtype=np.float64)
    labels = np.asarray(labels)
    if np.unique(labels).size < 2:
        return []
    j = _nearest_other(x, labels, x, labels)
    i = np.arange(labels.size)
    mutual = j[j] == i
    pairs = sorted({(int(min(a, b)), int(max(a, b)))
                    for a, b in zip(labels[mutual], labels[j[mutual]])})
    planes = []
    for a, b in pairs:
        sel = (labels == a) | (labels == b)
        xs = x[sel]
        mu = xs.mean(axis=0)
        unit = float(np.sqrt(((xs - mu) ** 2).sum(axis=1).mean())) or 1.0  # RMS spread [m]
        wz, wz0 = _fit_pair((xs - mu) / unit, (labels[sel] == b).astype(int), C, loss, trim,
                            None if weight is None else weight[sel])
        w = wz / unit                                # [1/m]
        off = wz0 - float(w @ mu)                    # w . x + off >= 0 -> b
        nrm = float(np.linalg.norm(w))
        if nrm == 0.0:
            continue
        planes.append(Hyperplane(k=w / nrm, b=-off / nrm, c1=b, c2=a))
    return planes


def assign_labels(points: np.ndarray, x: np.ndarray, labels: np.ndarray,
                  hyperplanes: list[Hyperplane]) -> np.ndarray:
    """Eq. (13), generalised to > 2 classes as in the module doc; returns (n,) labels."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    labels = np.asarray(labels)
    if points.shape[0] == 0:
        return np.zeros(0, dtype=labels.dtype)
    _, near = cKDTree(x).query(points, k=1)
    ca = labels[near]
    out = ca.copy()
    other = _nearest_other(x, labels, points, ca)
    if not hyperplanes:
        return out
    has = other >= 0
    cb = np.where(has, labels[np.maximum(other, 0)], -1)
    for hp in hyperplanes:
        sel = has & (((ca == hp.c1) & (cb == hp.c2)) | ((ca == hp.c2) & (cb == hp.c1)))
        if sel.any():
            out[sel] = np.where(hp.side(points[sel]) >= 0.0, hp.c1, hp.c2)
    return out


def msm_labels(x: np.ndarray, A: np.ndarray, x_extra: np.ndarray | None = None,
               config: MBSConfig | None = None) -> MBSResult:
    """LNF + MBS + SVM labelling of scan points x (N, 3) [m] with BOSS distributions A (N, H)."""
    cfg = config or MBSConfig()
    x = np.asarray(x, dtype=np.float64)
    A = np.asarray(A, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or A.ndim != 2 or A.shape[0] != x.shape[0]:
        raise ValueError(f'x must be (N, 3) and A (N, H); got {x.shape} and {A.shape}')
    N = x.shape[0]
    extra = np.zeros((0, 3)) if x_extra is None else np.asarray(x_extra, np.float64).reshape(-1, 3)
    if N == 0:
        z = np.zeros(0, dtype=np.int64)
        return MBSResult(z, z, np.zeros(extra.shape[0], np.int64), A.copy(), [],
                         np.zeros(0, bool), np.zeros(0, bool), z, np.zeros(0, bool))
    A_hat = (lnf(x, A, cfg.lnf_n, cfg.lnf_scale, cfg.lnf_rule, cfg.lnf_beta) if cfg.use_lnf
             else A.copy())
    clusters = np.full(N, -1, dtype=np.int64)
    bcc_initial = np.zeros(N, dtype=bool)
    bcc_final = np.zeros(N, dtype=bool)
    restored = np.zeros(N, dtype=bool)
    if cfg.use_mbs and N >= 2:
        ds = cfg.dist_scale
        if ds is None:
            ds = median_spacing(x) or 1e-3
        if cfg.pam_max_n < N:
            C = cost_block(x, A_hat, cfg.lam, ds)
        else:
            C = cost_matrix(x, A_hat, cfg.lam, ds)
        clusters, bcc_initial, bcc_final = find_bccs(C, np.argmax(A_hat, axis=1), cfg.k_c,
                                                     cfg.k_s, cfg.pam_max_n, cfg.seed)
        restored = restore_mask(A, bcc_final, cfg.restore_min)
        A_hat[restored] = A[restored]
    l11 = np.argmax(A_hat, axis=1).astype(np.int64)
    planes = fit_boundaries(x, l11, cfg.svm_c, cfg.svm_loss, cfg.svm_trim,
                            svm_weights(A_hat, cfg.svm_weight))
    labels = assign_labels(x, x, l11, planes)
    labels_extra = assign_labels(extra, x, l11, planes)
    return MBSResult(labels, l11, labels_extra, A_hat, planes, bcc_final, bcc_initial, clusters,
                     restored)
