"""Contour interpolation with a Gaussian-process implicit surface (paper §IV-B.2), no rclpy.

Frame {B}, metres. The surface is the zero level set of a GP ``f: R^3 -> R`` with the
thin-plate covariance of Williams & Fitzgibbon (2006)::

    k(r) = 2 r^3 - 3 R r^2 + R^3,    0 <= r <= R   (r is clipped to R beyond)

``R`` is ``radius_factor`` (default 2) times the largest pairwise distance of the training
points, or ``ContourConfig.radius``. Williams & Fitzgibbon take the largest distance itself,
but in 3-D the kernel is then not positive definite: we measured kernel matrices with
eigenvalues down to -1e-3 R^3 on random point sets; with R = 2 x the largest distance none
were negative. As a further guard the exact fit retries with a 10x larger nugget while the
Cholesky factorisation fails, and local fits shift an indefinite matrix by its most negative
eigenvalue.

Training set (the classic GPIS construction): for every fused scan point x_i with beam
direction v_i (pointing from the sensor into the object)

* ``f(x_i) = 0``                      (on the surface),
* ``f(x_i - delta v_i) = +delta``     (outside, towards the sensor),
* ``f(x_i + delta v_i) = -delta``     (inside),

so f approximates a signed distance [m] near the surface. Each training value has noise
variance ``sigma_i = tr(Sigma_i)`` [m^2] of its scan point (the paper's implicit-surface
uncertainty) plus a nugget ``nugget * R^3`` for numerical stability. The nugget is 1e-8
relative by default, not 1e-4: with R ~ 0.1-0.4 m a 1e-4 nugget is a noise std of 0.3-2 mm,
larger than the point errors, and would visibly flatten the surface; 1e-8 keeps the
condition number of K around 1e11 for 2000 points (largest eigenvalue ~ n R^3).

Interpolated points: between consecutive scan points of one trajectory (same scan_id,
ordered by seq) ``per_gap`` points are placed on the chord and then projected onto the zero
level set along the local normal (Newton steps ``x <- x - f grad f / |grad f|^2``). For
multi-trajectory objects, each scan point of trajectory s is also linked to its nearest point
of trajectory s+1 (in scan_id order) and ``per_gap_across`` points are placed on that link.
Gaps longer than ``max_gap`` [m] are not bridged. Interpolated points get covariance
``sigma/3 * I_3`` with sigma the larger ``tr(Sigma)`` of their two neighbouring scan points
(the paper's sigma_i/3 I approximation; the larger one to stay conservative), modality 0, and
seq / scan_id of the first neighbour.

For every output point the GP posterior variance of f [m^2] is exposed too, and the 95 %
band half-width along the normal, ``1.96 sqrt(var f) / |grad f|`` [m].

Scale: with up to ``max_exact`` training points (3 per scan point; default 600 = 200 scan
points) the GP is exact (one Cholesky). The exact path costs O(n^2) per query (O(n^3) in all):
on the 1 000-pulse ring scene of the benches its first 300 / 666 / 1 000 scan points took 0.88
/ 4.2 / 11.8 s exact against 0.09 / 0.22 / 0.40 s local, and the local GPs were as accurate
(interpolated points' mean distance to the true surface 0.072 / 0.071 / 0.070 mm exact, 0.072 /
0.070 / 0.069 mm local), hence the default. Beyond that a query is answered by a local GP over
the ``local_k`` nearest training points of a centre, factorised in chunks so memory stays
bounded (O(chunk * local_k^2)). In the contour the centres are the scan points: a scan point
and the chord points on its side of each gap (within half a gap) share its fit, one fit per
scan point instead of one per output point. On the 10 000-pulse ring scene of
``bench/bench_process.py`` that and the batched ``L^-1`` (``_lower_inverse``) took the contour
from 12.0 s to 4.5 s, 3.3 s with ``newton_tol``; the interpolated points' mean distance to the
true surface went from 0.064 to 0.068 mm (p99 0.217 -> 0.222 mm); the scan points' values are
unchanged (one fit per scan point either way).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from concurrent.futures import Executor, Future
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist, pdist

__all__ = ['Contour', 'ContourConfig', 'ContourModel', 'GPImplicitSurface', 'thin_plate']


def thin_plate(r: np.ndarray, radius: float) -> np.ndarray:
    """Thin-plate covariance ``2 r^3 - 3 R r^2 + R^3`` with r clipped to [0, R]."""
    r = np.clip(r, 0.0, radius)
    return r * r * (2.0 * r - 3.0 * radius) + radius ** 3


def _thin_plate_dr_over_r(r: np.ndarray, radius: float) -> np.ndarray:
    """``k'(r) / r = 6 r - 6 R`` (zero beyond R); smooth at r = 0."""
    return np.where(r < radius, 6.0 * r - 6.0 * radius, 0.0)


def _lower_inverse(lo: np.ndarray) -> np.ndarray:
    """Inverses (B, k, k) of a batch of lower-triangular Cholesky factors.

    One batched LAPACK call. scipy's ``solve_triangular`` broadcasts over a batch by looping
    in Python (about 27 us per matrix: 5.6 s of a 12 s contour at 10 000 scan points); with
    ``L^-1`` every later solve is a batched matmul. ``cond(L) = sqrt(cond(K))`` (about 3e5
    at the default nugget), so forming the inverse costs no meaningful accuracy here.
    """
    eye = np.broadcast_to(np.eye(lo.shape[-1]), lo.shape)
    return np.linalg.solve(lo, eye)


def _each(fn: Callable[[Any], None], items: Iterable[Any], pool: Executor | None) -> None:
    """``fn(item)`` for every item: in this thread, or on ``pool`` (at most two chunks ahead
    of the workers, so memory stays O(workers * chunk)); re-raises a worker's exception."""
    if pool is None:
        for item in items:
            fn(item)
        return
    ahead: deque[Future] = deque()
    limit = 2 * max(1, getattr(pool, '_max_workers', 2))
    for item in items:
        ahead.append(pool.submit(fn, item))
        while len(ahead) >= limit:
            ahead.popleft().result()
    while ahead:
        ahead.popleft().result()


def _pairwise(xs: np.ndarray) -> np.ndarray:
    """Distances (B, k, k) [m] within each of B point sets (B, k, 3), via the Gram matrix
    of the set centred on its first point (no (B, k, k, 3) temporary). Centring keeps the
    error of the *squared* distances at ~1e-16 of the squared extent; a distance between
    near-coincident points is then off by up to ~1e-8 of the extent (4e-10 m at 40 mm),
    harmless here because the thin-plate kernel is flat at r = 0."""
    c = xs - xs[:, :1, :]
    sq = np.einsum('bkd,bkd->bk', c, c)
    d2 = sq[:, :, None] + sq[:, None, :] - 2.0 * np.matmul(c, np.swapaxes(c, 1, 2))
    d = np.sqrt(np.maximum(d2, 0.0))
    ar = np.arange(xs.shape[1])
    d[:, ar, ar] = 0.0
    return d


@dataclass(frozen=True)
class ContourConfig:
    """Parameters; lengths in metres."""

    per_gap: int = 3
    per_gap_across: int = 3
    across: bool = True
    max_gap: float = 0.02
    offset: float = 1.0e-3
    radius: float | None = None
    radius_factor: float = 2.0
    nugget: float = 1e-8
    max_exact: int = 600
    local_k: int = 48
    chunk: int = 512
    newton_iters: int = 10
    #: Newton stops early once no point of a chunk moves more than this [m]; the iteration
    #: converges quadratically (largest step on the 10 000-pulse ring scene: 4e-4, 3e-6,
    #: 6e-11, 1e-16 m in steps 1-4), so it ends after 3 steps instead of 10. 1e-9 m is below
    #: the float32 resolution of the published positions (~7e-9 m at 0.1 m).
    newton_tol: float = 1e-9


@dataclass
class Contour:
    """Scan points followed by interpolated points (N_E rows).

    ``positions`` (N_E, 3) [m], ``cov`` (N_E, 3, 3) [m^2], ``sigma`` (N_E,) = tr(cov) of the
    scan point or of the neighbours (interpolated) [m^2], ``variance`` (N_E,) GP posterior
    variance of f [m^2], ``band`` (N_E,) 95 % half-width along ``normal`` [m], ``normal``
    (N_E, 3) unit outward normal (grad f / |grad f|), ``modality`` (N_E,) uint8 (0
    interpolated, else the scan point's code), ``seq`` (N_E,) uint64, ``scan_id`` (N_E,) uint32,
    ``direction`` (N_E, 3) unit beam direction of the scan point (interpolated: of its first
    neighbour; where no direction was given, the fallback inward normal).
    """

    positions: np.ndarray
    cov: np.ndarray
    sigma: np.ndarray
    variance: np.ndarray
    band: np.ndarray
    normal: np.ndarray
    modality: np.ndarray
    seq: np.ndarray
    scan_id: np.ndarray
    direction: np.ndarray

    @property
    def interpolated(self) -> np.ndarray:
        return self.modality == 0

    def __len__(self) -> int:
        return int(self.positions.shape[0])


class GPImplicitSurface:
    """GP regression of f with the thin-plate kernel; exact or local (see module docstring)."""

    def __init__(self, x: np.ndarray, y: np.ndarray, noise: np.ndarray,
                 config: ContourConfig | None = None) -> None:
        self.cfg = config or ContourConfig()
        self.x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
        self.y = np.asarray(y, dtype=np.float64).reshape(-1)
        n = self.x.shape[0]
        if n == 0:
            raise ValueError('no training points')
        self.exact = n <= self.cfg.max_exact
        if self.cfg.radius is not None:
            self.radius = float(self.cfg.radius)
        elif self.exact:
            self.radius = self.cfg.radius_factor * (float(pdist(self.x).max()) if n > 1 else 1.0)
        else:  # bounding-box diagonal >= every pairwise distance, O(n)
            self.radius = self.cfg.radius_factor * float(np.linalg.norm(np.ptp(self.x, axis=0)))
        self.radius = max(self.radius, 1e-6)
        self._noise0 = np.broadcast_to(np.asarray(noise, dtype=np.float64), (n,)).copy()
        self.noise = self._noise0 + self.cfg.nugget * self.radius ** 3
        if self.exact:
            k = thin_plate(cdist(self.x, self.x), self.radius)
            nug = self.cfg.nugget
            while True:  # the kernel is not PD in 3-D in general: grow the nugget if needed
                try:
                    kk = k.copy()
                    kk[np.diag_indices(n)] += self._noise0 + nug * self.radius ** 3
                    self._chol = cho_factor(kk, lower=True)
                    break
                except np.linalg.LinAlgError:
                    if nug >= 1e-2:
                        raise
                    nug = max(nug * 10.0, 1e-10)
            self.nugget_used = nug
            self.noise = self._noise0 + nug * self.radius ** 3
            self._alpha = cho_solve(self._chol, self.y)
        else:
            self.nugget_used = self.cfg.nugget
            self._tree = cKDTree(self.x)

    # -- exact ---------------------------------------------------------------------------
    def _exact_mean_grad(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        diff = q[:, None, :] - self.x[None, :, :]
        r = np.linalg.norm(diff, axis=-1)
        m = thin_plate(r, self.radius) @ self._alpha
        g = np.einsum('bk,bkd->bd', _thin_plate_dr_over_r(r, self.radius) * self._alpha, diff)
        return m, g

    def _exact_var(self, q: np.ndarray) -> np.ndarray:
        r = np.linalg.norm(q[:, None, :] - self.x[None, :, :], axis=-1)
        ks = thin_plate(r, self.radius)
        v = solve_triangular(self._chol[0], ks.T, lower=True)
        return np.maximum(self.radius ** 3 - np.sum(v * v, axis=0), 0.0)

    # -- local ---------------------------------------------------------------------------
    def _local_fit(self, q: np.ndarray):
        """Per-query GP over the ``local_k`` nearest training points, own radius each."""
        k = min(self.cfg.local_k, self.x.shape[0])
        _, idx = self._tree.query(q, k=k)
        idx = np.asarray(idx).reshape(q.shape[0], k)
        xs = self.x[idx]
        d = _pairwise(xs)
        rad = self.cfg.radius_factor * np.maximum(d.max(axis=(1, 2)), 1e-6)
        if self.cfg.radius is not None:
            rad = np.full(len(q), float(self.cfg.radius))
        r3 = rad[:, None, None] ** 3
        kk = thin_plate(d, rad[:, None, None])
        ar = np.arange(k)
        kk[:, ar, ar] += self._noise0[idx] + self.cfg.nugget * r3[:, :, 0]
        try:
            lo = np.linalg.cholesky(kk)
        except np.linalg.LinAlgError:
            # a (rare) indefinite local matrix: shift it by its most negative eigenvalue
            lam = np.linalg.eigvalsh(kk)[:, 0]
            kk[:, ar, ar] += np.where(lam <= 0, 2.0 * np.abs(lam) + 1e-9 * r3[:, 0, 0],
                                      0.0)[:, None]
            lo = np.linalg.cholesky(kk)
        li = _lower_inverse(lo)
        w = np.einsum('bij,bj->bi', li, self.y[idx])
        alpha = np.einsum('bji,bj->bi', li, w)
        return xs, li, alpha, rad

    @staticmethod
    def _local_mean_grad(q, xs, alpha, rad):
        diff = q[:, None, :] - xs
        r = np.linalg.norm(diff, axis=-1)
        m = np.sum(thin_plate(r, rad[:, None]) * alpha, axis=1)
        g = np.einsum('bk,bkd->bd', _thin_plate_dr_over_r(r, rad[:, None]) * alpha, diff)
        return m, g

    def _local_var(self, q, xs, li, rad):
        ks = thin_plate(np.linalg.norm(q[:, None, :] - xs, axis=-1), rad[:, None])
        v = np.einsum('bij,bj->bi', li, ks)
        return np.maximum(rad ** 3 - np.sum(v * v, axis=1), 0.0)

    def _chunks(self, q: np.ndarray, centres: np.ndarray | None, owner: np.ndarray | None):
        """Yield (query indices, fit) per chunk; ``fit()`` returns the chunk's mean-and-gradient
        function and its variance function (the local fits are made when it is called, so
        they can be made on a worker thread).

        Exact GP: chunks of queries. Local GPs: chunks of fits, at ``centres[owner[i]]`` for
        query i (several queries share one fit), or at each query itself without centres.
        """
        chunk = self.cfg.chunk
        if self.exact:
            def exact():
                return self._exact_mean_grad, self._exact_var
            for s in range(0, len(q), chunk):
                yield np.arange(s, min(s + chunk, len(q))), exact
            return
        if centres is None:
            centres, owner = q, np.arange(len(q))
        order = np.argsort(owner, kind='stable')
        sorted_owner = owner[order]
        for s in range(0, len(centres), chunk):
            lo, hi = np.searchsorted(sorted_owner, [s, s + chunk])
            if lo == hi:
                continue
            idx = order[lo:hi]
            used, o = np.unique(sorted_owner[lo:hi] - s, return_inverse=True)

            def fit(where=centres[s + used], o=o):
                xs, li, al, rad = self._local_fit(where)
                xs, li, al, rad = xs[o], li[o], al[o], rad[o]

                def mg(z):
                    return self._local_mean_grad(z, xs, al, rad)

                def var(z):
                    return self._local_var(z, xs, li, rad)
                return mg, var
            yield idx, fit

    def _check_owner(self, q: np.ndarray, centres: np.ndarray | None,
                     owner: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray | None]:
        if centres is None:
            return None, None
        centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
        owner = np.asarray(owner, dtype=np.int64).reshape(-1)
        if owner.shape != (len(q),) or (owner.size and (owner.min() < 0
                                                        or owner.max() >= len(centres))):
            raise ValueError('owner must give, per query, an index into centres')
        return centres, owner

    # -- public --------------------------------------------------------------------------
    def predict(self, q: np.ndarray, centres: np.ndarray | None = None,
                owner: np.ndarray | None = None, pool: Executor | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mean f, gradient of the mean (B, 3) and posterior variance of f at ``q`` (B, 3).

        Local GPs only: ``centres`` (M, 3) and ``owner`` (B,) make query i use the fit at
        ``centres[owner[i]]`` instead of its own (queries close together share one fit).
        ``pool``: evaluate the chunks on this executor's threads (see :meth:`project`).
        """
        q = np.asarray(q, dtype=np.float64).reshape(-1, 3)
        centres, owner = self._check_owner(q, centres, owner)
        m, g, v = np.empty(len(q)), np.empty((len(q), 3)), np.empty(len(q))

        def one(item: tuple) -> None:
            idx, fit = item
            mg, var = fit()
            m[idx], g[idx] = mg(q[idx])
            v[idx] = var(q[idx])
        _each(one, self._chunks(q, centres, owner), pool)
        return m, g, v

    def project(self, q: np.ndarray, max_step: float | None = None,
                centres: np.ndarray | None = None, owner: np.ndarray | None = None,
                fixed: np.ndarray | None = None, pool: Executor | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Project ``q`` (B, 3) onto the zero level set along the gradient (Newton).

        Returns projected points, unit normals (B, 3), posterior variance of f and |grad f|.
        Steps are clipped to ``max_step`` (default 2 * offset) so a flat gradient cannot
        throw a point away. The local fits (neighbour sets) are made once, at ``q`` or at
        ``centres[owner]`` as in :meth:`predict`. Queries where ``fixed`` (B,) is true are
        not moved, only evaluated (scan points sharing their fits with the moved points).
        ``pool``: fit and project the chunks on this executor's threads (numpy releases the
        GIL in the batched products and factorisations). A chunk's result does not depend on
        which thread computes it or when, so the output is identical with or without.
        """
        q = np.asarray(q, dtype=np.float64).reshape(-1, 3).copy()
        centres, owner = self._check_owner(q, centres, owner)
        max_step = 2.0 * self.cfg.offset if max_step is None else max_step
        out_n, out_v, out_g = np.empty_like(q), np.empty(len(q)), np.empty(len(q))
        movable = (np.ones(len(q), bool) if fixed is None
                   else ~np.asarray(fixed, dtype=bool).reshape(len(q)))
        def one(item: tuple) -> None:
            idx, fit = item
            mg, var = fit()
            x = q[idx]
            moves = movable[idx][:, None]
            for _ in range(self.cfg.newton_iters if moves.any() else 0):
                m, g = mg(x)
                g2 = np.sum(g * g, axis=1)
                step = np.where(g2 > 0, m / np.where(g2 > 0, g2, 1.0), 0.0)[:, None] * g
                norm = np.linalg.norm(step, axis=1, keepdims=True)
                step *= np.minimum(1.0, max_step / np.maximum(norm, 1e-300)) * moves
                x = x - step
                if np.max(np.abs(step)) <= self.cfg.newton_tol:
                    break
            m, g = mg(x)
            gn = np.linalg.norm(g, axis=1)
            out_n[idx] = g / np.maximum(gn, 1e-300)[:, None]
            out_g[idx] = gn
            out_v[idx] = var(x)
            q[idx] = x
        _each(one, self._chunks(q, centres, owner), pool)
        return q, out_n, out_v, out_g


class ContourModel:
    """Accumulates fused scan points and builds the interpolated contour.

    ``add(points, cov, scan_id, seq, direction=None, modality=None)``: points (N, 3) [m], cov
    (N, 3, 3) [m^2], scan_id (N,), seq (N,), direction (N, 3) beam directions (into the
    object) used for the off-surface training points; without them normals come from the
    trajectory geometry (see ``_normals``; pass the directions whenever they are known).
    ``compute()`` returns a :class:`Contour`.
    """

    def __init__(self, config: ContourConfig | None = None) -> None:
        self.config = config or ContourConfig()
        self.reset()

    def reset(self) -> None:
        self._x: list[np.ndarray] = []
        self._c: list[np.ndarray] = []
        self._sid: list[np.ndarray] = []
        self._seq: list[np.ndarray] = []
        self._dir: list[np.ndarray] = []
        self._mod: list[np.ndarray] = []

    def __len__(self) -> int:
        return int(sum(len(a) for a in self._x))

    def snapshot(self) -> ContourModel:
        """An independent copy of the points added so far (O(N) array copies), so a caller
        can compute the contour without holding a lock that ``add`` needs."""
        copy = ContourModel(self.config)
        for name in ('_x', '_c', '_sid', '_seq', '_dir', '_mod'):
            parts = getattr(self, name)
            setattr(copy, name, [np.concatenate(parts)] if parts else [])
        return copy

    def add(self, points: np.ndarray, cov: np.ndarray, scan_id: np.ndarray, seq: np.ndarray,
            direction: np.ndarray | None = None, modality: np.ndarray | None = None) -> None:
        x = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = x.shape[0]
        c = np.asarray(cov, dtype=np.float64).reshape(n, 3, 3)
        ok = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(c), axis=(1, 2))
        d = (np.full((n, 3), np.nan) if direction is None
             else np.asarray(direction, dtype=np.float64).reshape(n, 3))
        mod = (np.full(n, 3, np.uint8) if modality is None
               else np.asarray(modality, dtype=np.uint8).reshape(n))
        self._x.append(x[ok])
        self._c.append(c[ok])
        self._sid.append(np.broadcast_to(np.asarray(scan_id, dtype=np.uint32), (n,))[ok])
        self._seq.append(np.broadcast_to(np.asarray(seq, dtype=np.uint64), (n,))[ok])
        self._dir.append(d[ok])
        self._mod.append(mod[ok])

    @staticmethod
    def _normals(x: np.ndarray, d: np.ndarray, sid: np.ndarray, seq: np.ndarray) -> np.ndarray:
        """Beam directions where given; otherwise a normal from the trajectory geometry.

        Fallback (no directions): for each trajectory (scan_id) the plane of its points (PCA)
        and the local tangent (neighbours in seq order) give the in-plane normal
        ``plane_normal x tangent``, oriented towards the trajectory's centroid. Right for the
        planar line / turntable trajectories of a convex-ish profile; a straight trajectory
        has no defined plane, so pass the beam directions whenever they are known.
        """
        d = d.copy()
        missing = ~np.all(np.isfinite(d), axis=1)
        for s in np.unique(sid[missing]):
            idx = np.flatnonzero(sid == s)
            idx = idx[np.argsort(seq[idx], kind='stable')]
            pts = x[idx]
            if len(idx) < 3:
                d[idx[missing[idx]]] = [0.0, 0.0, -1.0]
                continue
            cen = pts.mean(axis=0)
            _, vecs = np.linalg.eigh((pts - cen).T @ (pts - cen))
            plane = vecs[:, 0]
            tan = np.gradient(pts, axis=0)
            nrm = np.cross(plane, tan)
            nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
            nrm *= np.where(np.sum(nrm * (cen - pts), axis=1) < 0, -1.0, 1.0)[:, None]
            sel = missing[idx]
            d[idx[sel]] = nrm[sel]
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def _pairs(self, x: np.ndarray, sid: np.ndarray, seq: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Index pairs (a, b) to bridge and points per pair."""
        cfg = self.config
        order = np.lexsort((seq, sid))
        a, b = order[:-1], order[1:]
        same = sid[a] == sid[b]
        pa, pb = [a[same]], [b[same]]
        kk = [np.full(int(same.sum()), cfg.per_gap)]
        if cfg.across and cfg.per_gap_across > 0:
            ids = np.unique(sid)
            for s0, s1 in zip(ids[:-1], ids[1:]):
                i0, i1 = np.flatnonzero(sid == s0), np.flatnonzero(sid == s1)
                _, j = cKDTree(x[i1]).query(x[i0])
                pa.append(i0)
                pb.append(i1[j])
                kk.append(np.full(i0.size, cfg.per_gap_across))
        pa, pb, kk = np.concatenate(pa), np.concatenate(pb), np.concatenate(kk)
        keep = (np.linalg.norm(x[pa] - x[pb], axis=1) <= cfg.max_gap) & (kk > 0)
        return pa[keep], pb[keep], kk[keep]

    def compute(self, pool: Executor | None = None) -> Contour:
        """The contour of the points added so far (``pool``: threads for the GP's chunks; the
        result is identical without)."""
        cfg = self.config
        if len(self) == 0:
            z = np.zeros(0)
            return Contour(np.zeros((0, 3)), np.zeros((0, 3, 3)), z, z, z, np.zeros((0, 3)),
                           np.zeros(0, np.uint8), np.zeros(0, np.uint64), np.zeros(0, np.uint32),
                           np.zeros((0, 3)))
        x = np.concatenate(self._x)
        cov = np.concatenate(self._c)
        sid = np.concatenate(self._sid)
        seq = np.concatenate(self._seq)
        mod = np.concatenate(self._mod)
        nrm = self._normals(x, np.concatenate(self._dir), sid, seq)
        sig = np.trace(cov, axis1=1, axis2=2)
        dl = cfg.offset
        tx = np.concatenate([x, x - dl * nrm, x + dl * nrm])
        ty = np.concatenate([np.zeros(len(x)), np.full(len(x), dl), np.full(len(x), -dl)])
        gp = GPImplicitSurface(tx, ty, np.tile(sig, 3), cfg)

        pa, pb, kk = self._pairs(x, sid, seq)
        rep = np.repeat(np.arange(pa.size), kk)
        frac = (np.arange(rep.size) - np.repeat(np.cumsum(kk) - kk, kk) + 1) / (kk[rep] + 1)
        ia, ib = pa[rep], pb[rep]
        q0 = (1 - frac)[:, None] * x[ia] + frac[:, None] * x[ib]
        # One pass over the scan points (evaluated in place) and the chord points (projected).
        # Local GPs: every point uses the fit of its nearer scan point, within half a gap:
        # one fit per scan point instead of one per output point (7x fewer at per_gap = 3).
        n = len(x)
        pts, nrm_all, var_all, gn_all = gp.project(
            np.concatenate([x, q0]), centres=x,
            owner=np.concatenate([np.arange(n), np.where(frac <= 0.5, ia, ib)]),
            fixed=np.arange(n + len(q0)) < n, pool=pool)
        q, n_q, var_q, gn_q = pts[n:], nrm_all[n:], var_all[n:], gn_all[n:]
        var_s, gn_s, normal_s = var_all[:n], gn_all[:n], nrm_all[:n]
        sig_q = np.maximum(sig[ia], sig[ib])
        cov_q = (sig_q / 3.0)[:, None, None] * np.eye(3)[None]
        with np.errstate(divide='ignore', invalid='ignore'):
            band = 1.96 * np.sqrt(np.concatenate([var_s, var_q])) / np.concatenate([gn_s, gn_q])
        return Contour(
            positions=np.concatenate([x, q]),
            cov=np.concatenate([cov, cov_q]),
            sigma=np.concatenate([sig, sig_q]),
            variance=np.concatenate([var_s, var_q]),
            band=band,
            normal=np.concatenate([normal_s, n_q]),
            modality=np.concatenate([mod, np.zeros(len(q), np.uint8)]),
            seq=np.concatenate([seq, seq[ia]]),
            scan_id=np.concatenate([sid, sid[ia]]),
            direction=np.concatenate([nrm, nrm[ia]]),
        )
