"""The fusion stage: /dmdsm/tof/points rows -> one fused point per pulse (eq. 5-6).

Shared by ``fusion_node`` and ``dmdsm process``: both feed the decoded tof rows (TOF_DTYPE,
float32 positions as carried by the PointCloud2) to :func:`fuse_rows`, so the live graph and
the offline path fuse identical inputs. No rclpy.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dmdsm_common.pointcloud import (
    COV_FIELDS,
    concat_rows,
    make_dtype,
    pack_covariance,
    unpack_covariance,
    xyz,
)
from dmdsm_fusion.contour import ContourModel
from dmdsm_fusion.mle import fuse, shared_pose_cross_cov

OA, US = 1, 2

_COMMON = [('x', np.float32), ('y', np.float32), ('z', np.float32),
           *((name, np.float32) for name in COV_FIELDS),
           ('vx', np.float32), ('vy', np.float32), ('vz', np.float32),
           ('modality', np.uint8), ('seq', np.uint32), ('scan_id', np.uint32)]
#: Fields of /dmdsm/fusion/points (SPEC §5 plus the beam direction vx, vy, vz).
FUSED_DTYPE = make_dtype(_COMMON)
#: Fields of /dmdsm/fusion/contour: FUSED_DTYPE plus ``band`` (95 % half-width of the contour
#: along its normal [m]), ``gp_variance`` (GP posterior variance of f [m^2]) and the unit
#: outward normal nx, ny, nz. Interpolated points have modality 0 and the beam direction of
#: their first neighbouring scan point.
CONTOUR_DTYPE = make_dtype([*_COMMON, ('band', np.float32), ('gp_variance', np.float32),
                            ('nx', np.float32), ('ny', np.float32), ('nz', np.float32)])


#: Fields fusion needs from a /dmdsm/tof/points cloud.
TOF_FIELDS = ('x', 'y', 'z', *COV_FIELDS, 'vx', 'vy', 'vz', 'sigma_range', 'modality', 'seq',
              'scan_id')


_FLOATS = ('x', 'y', 'z', *COV_FIELDS, 'vx', 'vy', 'vz', 'sigma_range')


def _row_checks(rows: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The per-row checks of a TOF_FIELDS cloud, in order: (reason, failing rows). Rows
    failing an earlier check are exempt from the later ones (no NaN reaches eigvalsh).
    Eigenvalues are per matrix (one LAPACK call each), so a row's verdict does not depend on
    the rows it is batched with."""
    nonfinite = np.zeros(rows.size, bool)
    for f in _FLOATS:
        nonfinite |= ~np.isfinite(rows[f])
    cov = unpack_covariance(rows).astype(np.float64)
    cov[nonfinite] = np.eye(3)
    lam = np.linalg.eigvalsh(cov)
    scale = np.maximum(np.trace(cov, axis1=1, axis2=2), 1e-30)
    not_psd = ~nonfinite & (lam[:, 0] < -1e-6 * scale)
    v = np.stack([rows['vx'], rows['vy'], rows['vz']], axis=-1).astype(np.float64)
    v[nonfinite] = 0.0
    along = np.einsum('ni,nij,nj->n', v, cov, v)
    short = ~nonfinite & ~not_psd & (
        rows['sigma_range'].astype(np.float64) ** 2 > along * (1 + 1e-3) + 1e-18)
    return [('non-finite', nonfinite),
            ('covariance not positive semi-definite', not_psd),
            ('sigma_range exceeds the covariance along the beam', short),
            ('modality', (rows['modality'] != OA) & (rows['modality'] != US))]


def validate_tof_rows(rows: np.ndarray) -> str | None:
    """Why a decoded /dmdsm/tof/points cloud cannot be fused, or None if it can.

    Checked: every field of TOF_FIELDS present; positions, covariances, directions and
    sigma_range finite; covariances positive semi-definite, with at least sigma_range^2 along
    the beam (eq. 4 adds sigma_range^2 v v^T to the pose part; fusion relies on it); modality 1
    (OA) or 2 (US); at most one row per modality and seq.
    Used by fusion_node and by ``dmdsm process`` alike (through validate_tof_batch).
    """
    names = rows.dtype.names or ()
    missing = [f for f in TOF_FIELDS if f not in names]
    if missing:
        return f"cloud lacks fields {', '.join(missing)}"
    if rows.size == 0:
        return None
    for reason, bad in _row_checks(rows):
        if not bad.any():
            continue
        if reason == 'non-finite':
            fields = [f for f in _FLOATS if not np.all(np.isfinite(rows[f]))]
            return f"non-finite values in {', '.join(fields)}"
        if reason == 'modality':
            return f'modality must be 1 (OA) or 2 (US), got {sorted(set(rows["modality"]))}'
        return reason
    key = rows['seq'].astype(np.uint64) * 4 + rows['modality']
    if np.unique(key).size != key.size:
        return 'more than one row of one modality for a seq'
    return None


def validate_tof_batch(batch: list[np.ndarray]) -> list[str | None]:
    """``[validate_tof_rows(r) for r in batch]``, with one vectorised pass over the clouds
    that share the first one's layout; the reason is then worked out only for the clouds that
    fail it (and for clouds of another layout)."""
    out: list[str | None] = [None] * len(batch)
    if not batch:
        return out
    dtype = batch[0].dtype
    same = [i for i, r in enumerate(batch) if r.dtype == dtype and r.size] \
        if all(f in (dtype.names or ()) for f in TOF_FIELDS) else []
    check = sorted(set(range(len(batch))) - set(same))
    if same:
        rows = concat_rows([batch[i] for i in same], dtype)
        sizes = np.array([batch[i].size for i in same])
        bad = np.zeros(rows.size, bool)
        for _, failing in _row_checks(rows):
            bad |= failing
        owner = np.repeat(np.arange(len(same)), sizes)
        failed = np.bincount(owner, weights=bad, minlength=len(same)) > 0
        key = rows['seq'].astype(np.uint64) * 4 + rows['modality']
        order = np.lexsort((key, owner))
        o, k = owner[order], key[order]
        failed[o[1:][(o[1:] == o[:-1]) & (k[1:] == k[:-1])]] = True  # a duplicate in a cloud
        check += [same[j] for j in np.flatnonzero(failed)]
    for i in check:
        out[i] = validate_tof_rows(batch[i])
    return out


#: chi^2 with 3 degrees of freedom at 99.9 %: the default consistency gate of fuse_rows.
GATE_CHI2_999 = 16.266


def consistency(x_o: np.ndarray, c_o: np.ndarray, x_u: np.ndarray, c_u: np.ndarray,
                cross: np.ndarray | None) -> np.ndarray:
    """Squared Mahalanobis distance of x_o - x_u under Cov(x_o - x_u) =
    Sigma_o + Sigma_u - Sigma_ou - Sigma_ou^T (N,); chi^2 with 3 dof if both modalities see
    the same surface point."""
    d = x_o - x_u
    s = c_o + c_u
    if cross is not None:
        s = s - cross - np.swapaxes(cross, 1, 2)
    s = s + 1e-24 * np.eye(3)  # the shared pose part cancels; keep the solve regular
    try:
        sol = np.linalg.solve(s, d[..., None])[..., 0]
    except np.linalg.LinAlgError:
        # some S is singular (e.g. rank 1 along the beam): solve row by row (the same LAPACK
        # call per matrix, so the other rows keep their bits) and use the pseudo-inverse
        # where the matrix is singular
        sol = np.empty_like(d)
        for i in range(d.shape[0]):
            try:
                sol[i] = np.linalg.solve(s[i:i + 1], d[i:i + 1, :, None])[0, :, 0]
            except np.linalg.LinAlgError:
                sol[i] = np.linalg.pinv(s[i]) @ d[i]
    return np.einsum('ni,ni->n', d, sol)


def fuse_rows(rows: np.ndarray, shared_pose: bool = True,
              gate_chi2: float = GATE_CHI2_999, stats: dict | None = None) -> np.ndarray:
    """Fuse the OA and US rows of each pulse (rows grouped by ``seq``, any order).

    ``shared_pose``: the two points of a pulse share the sensor pose p_i, v_i, so their errors
    are correlated; eq. (5)-(6) as printed treat them as independent, which halves the pose
    part of the fused covariance (measured NEES 5.1 instead of 3 on the fixtures). With
    ``shared_pose`` the cross-covariance Sigma_ou = Sigma_k - sigma_range_k^2 v v^T (the
    pose part of eq. 4) enters the closed-form fusion; positions barely change, the
    covariance becomes honest. False gives the paper's literal eq. (5)-(6).

    ``gate_chi2`` (0 disables): eq. (5) assumes both modalities measured the same point. At an
    edge the beam footprint can hold two surfaces (OA from the nearer, stronger absorber, US
    from the hit face), and the MLE gives a confident point on neither (seen on the blocks:
    2 mm apart, NEES 885). Where the two points are inconsistent beyond the gate, the pulse is
    represented by the moment-matched equal mixture of the two: mean (x_o + x_u)/2, covariance
    (Sigma_o + Sigma_u)/2 + d d^T/4 with d = x_o - x_u (modality 3): honest about not knowing
    which surface the beam's axis met. (Keeping the more precise point alone was measured to be
    worse: NEES 13 on the blocks.)

    Returns one FUSED_DTYPE row per seq that has at least one modality, in order of first
    appearance; modality 1 OA only, 2 US only, 3 fused. ``stats``, if given, receives
    ``gated``: the number of pulses represented by the mixture.
    """
    if rows.size == 0:
        return np.zeros(0, FUSED_DTYPE)
    uniq, first, inv = np.unique(rows['seq'], return_index=True, return_inverse=True)
    rank = np.argsort(np.argsort(first))  # pulses in order of first appearance
    k = rank[inv]
    seqs = uniq[np.argsort(first)]
    n = seqs.size
    x_all, cov_all = xyz(rows), unpack_covariance(rows)
    x_o = np.zeros((n, 3))
    x_u = np.zeros((n, 3))
    c_o = np.tile(np.eye(3), (n, 1, 1))
    c_u = np.tile(np.eye(3), (n, 1, 1))
    f_o = np.zeros(n, bool)
    f_u = np.zeros(n, bool)
    scan = np.zeros(n, np.uint32)
    beam = np.zeros((n, 3), np.float32)
    s_o = np.zeros(n)
    s_u = np.zeros(n)
    is_oa = rows['modality'] == OA
    is_us = rows['modality'] == US
    x_o[k[is_oa]], c_o[k[is_oa]], f_o[k[is_oa]] = x_all[is_oa], cov_all[is_oa], True
    x_u[k[is_us]], c_u[k[is_us]], f_u[k[is_us]] = x_all[is_us], cov_all[is_us], True
    s_o[k[is_oa]] = rows['sigma_range'][is_oa]
    s_u[k[is_us]] = rows['sigma_range'][is_us]
    scan[k] = rows['scan_id']
    beam[k] = np.stack([rows['vx'], rows['vy'], rows['vz']], axis=-1)
    cross = shared_pose_cross_cov(c_o, s_o, c_u, s_u, beam, 1.0) if shared_pose else None
    x, cov, mod = fuse(x_o, c_o, f_o, x_u, c_u, f_u, cross_cov=cross)
    if gate_chi2 > 0:
        both = np.flatnonzero(f_o & f_u)
        if both.size:
            d2 = consistency(x_o[both], c_o[both], x_u[both], c_u[both],
                             None if cross is None else cross[both])
            split = both[d2 > gate_chi2]
            d = x_o[split] - x_u[split]
            x[split] = 0.5 * (x_o[split] + x_u[split])
            cov[split] = 0.5 * (c_o[split] + c_u[split]) + 0.25 * d[:, :, None] * d[:, None, :]
            if stats is not None:
                stats['gated'] = int(split.size)
    keep = mod > 0
    out = np.zeros(int(keep.sum()), FUSED_DTYPE)
    out['x'], out['y'], out['z'] = x[keep, 0], x[keep, 1], x[keep, 2]
    pack_covariance(out, cov[keep])
    out['vx'], out['vy'], out['vz'] = beam[keep, 0], beam[keep, 1], beam[keep, 2]
    out['modality'] = mod[keep]
    out['seq'] = seqs[keep]
    out['scan_id'] = scan[keep]
    return out


def fuse_batch(row_sets: list[np.ndarray], shared_pose: bool = True,
               gate_chi2: float = GATE_CHI2_999, stats: dict | None = None
               ) -> list[np.ndarray | None]:
    """:func:`fuse_rows` of several validated clouds (e.g. one per /dmdsm/tof/points message)
    in one vectorised call; returns one FUSED_DTYPE array per input, each bit for bit what
    ``fuse_rows`` gives for that input alone (every step of fuse_rows is per pulse).

    Clouds that share a seq, or whose dtypes differ, are fused one by one instead (a seq
    must not pull rows of two messages into one pulse); so is the whole batch when the
    vectorised call raises, and a cloud that raises alone gets ``None`` (its reason in
    ``stats['errors'][index]``) without costing the others. ``stats['gated']``: total
    mixtures.
    """
    gated = 0
    errors: dict[int, str] = {}
    # every row's seq and cloud, sorted by seq: a seq in two clouds makes the batch unsafe
    owner = np.repeat(np.arange(len(row_sets)), [r.size for r in row_sets])
    all_seq = (np.concatenate([r['seq'] for r in row_sets]) if row_sets
               else np.zeros(0, np.uint32))
    order = np.argsort(all_seq, kind='stable')
    seq_sorted, owner_sorted = all_seq[order], owner[order]
    same_seq = seq_sorted[1:] == seq_sorted[:-1]
    batchable = (len(row_sets) > 1 and not np.any(same_seq & (owner_sorted[1:]
                                                               != owner_sorted[:-1]))
                 and len({r.dtype for r in row_sets}) == 1)
    fused = None
    if batchable:
        st: dict = {}
        try:
            fused = fuse_rows(concat_rows(row_sets, row_sets[0].dtype), shared_pose, gate_chi2,
                              st)
            gated = st.get('gated', 0)
        except (ValueError, np.linalg.LinAlgError):
            fused = None
    if fused is None:
        out: list[np.ndarray | None] = []
        for i, rows in enumerate(row_sets):
            st = {}
            try:
                out.append(fuse_rows(rows, shared_pose, gate_chi2, st))
            except (ValueError, np.linalg.LinAlgError) as exc:
                out.append(None)
                errors[i] = f'fusion failed: {exc}'
            gated += st.get('gated', 0)
    else:
        # fused rows follow the first appearance of their seq, i.e. the order of row_sets
        who = owner_sorted[np.searchsorted(seq_sorted, fused['seq'])]
        bounds = [0, *np.searchsorted(who, np.arange(1, len(row_sets))).tolist(), fused.size]
        out = [fused[a:b] for a, b in zip(bounds[:-1], bounds[1:])]  # np.split, less overhead
    if stats is not None:
        stats['gated'] = gated
        stats['errors'] = errors
    return out


def contour_rows(model: ContourModel, pool: Any = None) -> np.ndarray:
    """The whole contour so far (scan points, then interpolated ones) as CONTOUR_DTYPE rows
    (``pool``: a ``concurrent.futures`` executor for the GP's chunks; same rows without)."""
    c = model.compute(pool)
    out = np.zeros(len(c), CONTOUR_DTYPE)
    out['x'], out['y'], out['z'] = (c.positions[:, i] for i in range(3))
    pack_covariance(out, c.cov)
    direction = getattr(c, 'direction', None)  # beam of the (first neighbouring) scan point
    if direction is not None:
        out['vx'], out['vy'], out['vz'] = (direction[:, i] for i in range(3))
    out['modality'] = c.modality
    out['seq'] = c.seq.astype(np.uint32)
    out['scan_id'] = c.scan_id
    out['band'] = c.band
    out['gp_variance'] = c.variance
    out['nx'], out['ny'], out['nz'] = (c.normal[:, i] for i in range(3))
    return out


def add_fused(model: ContourModel, rows: np.ndarray) -> None:
    """Add FUSED_DTYPE rows (as decoded from /dmdsm/fusion/points) to a contour model."""
    if rows.size:
        model.add(xyz(rows), unpack_covariance(rows), rows['scan_id'], rows['seq'],
                  direction=np.stack([rows['vx'], rows['vy'], rows['vz']], axis=-1),
                  modality=rows['modality'])
