"""The fusion stage: /dmdsm/tof/points rows -> one fused point per pulse (eq. 5-6).

Shared by ``fusion_node`` and ``dmdsm process``: both feed the decoded tof rows (TOF_DTYPE,
float32 positions as carried by the PointCloud2) to :func:`fuse_rows`, so the live graph and
the offline path fuse identical inputs. No rclpy.
"""

from __future__ import annotations

import functools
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
from dmdsm_common.pointcloud import UNIT_TOL as _RAW_UNIT_TOL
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

#: Largest |x|, |y|, |z| [m] accepted. Beyond 10 km a FLOAT32 coordinate (SPEC §5) resolves
#: about 1 mm, coarser than the sensor's errors, and the contour's GP loses its precision
#: with the scale (one point at 1e30 m among good ones gives NaN contours until a reset).
MAX_COORD = 1.0e4
#: Largest | |v| - 1 | of a beam direction: the tof node's check of RawScan.direction
#: (``dmdsm_common.pointcloud.UNIT_TOL``) plus the float32 rounding of the ToF cloud.
UNIT_TOL = _RAW_UNIT_TOL + 1.0e-6
_UINT32_MAX = 2 ** 32 - 1


@functools.lru_cache(maxsize=64)
def _layout_problem(dtype: np.dtype) -> str | None:
    """Why clouds of ``dtype`` cannot be checked row by row, or None: a field of TOF_FIELDS
    missing, or one that is not a single number per point (PointField count > 1)."""
    names = dtype.names or ()
    missing = [f for f in TOF_FIELDS if f not in names]
    if missing:
        return f"cloud lacks fields {', '.join(missing)}"
    for f in TOF_FIELDS:
        fdt = dtype.fields[f][0]
        if fdt.shape != ():
            return f'field {f} has count {int(np.prod(fdt.shape))}, expected 1'
        if fdt.kind not in 'uif':
            return f'field {f} has type {fdt}, expected a number'
    return None


def _not_uint32(col: np.ndarray) -> np.ndarray:
    """Rows of ``col`` (seq or scan_id, any PointField type) whose value is no uint32:
    negative, fractional, non-finite or beyond 2^32 - 1 (a FLOAT64 or INT32 field can hold
    them; fusion and the published UINT32 fields cannot)."""
    if col.dtype.kind == 'u' and col.dtype.itemsize <= 4:
        return np.zeros(col.shape, bool)
    c = col.astype(np.float64)
    with np.errstate(invalid='ignore'):
        return ~(np.isfinite(c) & (c >= 0) & (c <= _UINT32_MAX) & (np.floor(c) == c))


def _row_checks(rows: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The per-row checks of a TOF_FIELDS cloud (of a layout :func:`_layout_problem` accepts),
    in order: (reason, failing rows). Rows failing an earlier check are exempt from the later
    ones (no NaN reaches eigvalsh). Eigenvalues are per matrix (one LAPACK call each), so a
    row's verdict does not depend on the rows it is batched with.

    Besides what fusion needs (finite values, a PSD covariance with sigma_range^2 along the
    beam), the checks keep out what fusion would pass on to the contour and poison it until
    a reset: a zero or non-unit beam direction (the contour's off-surface training points
    are x -+ delta v / |v|: NaN for v = 0), a non-positive sigma_range or no variance along
    the beam (a zero-variance point), a position beyond MAX_COORD, a seq or scan_id that is no
    uint32 (it would wrap when fused and published)."""
    n = rows.size
    x = np.stack([rows['x'], rows['y'], rows['z']], axis=-1).astype(np.float64)
    v = np.stack([rows['vx'], rows['vy'], rows['vz']], axis=-1).astype(np.float64)
    sigma = rows['sigma_range'].astype(np.float64)
    cov = unpack_covariance(rows)  # float64, a new array
    # every field of _FLOATS finite (float64 keeps a float32 NaN / Inf as it is)
    ok = (np.isfinite(x).all(axis=1) & np.isfinite(v).all(axis=1) & np.isfinite(sigma)
          & np.isfinite(cov.reshape(n, 9)).all(axis=1))
    nonfinite = ~ok
    if nonfinite.any():
        x[nonfinite], v[nonfinite], sigma[nonfinite] = 0.0, 0.0, 1.0
        cov[nonfinite] = np.eye(3)
    far = np.abs(x).max(axis=1, initial=0.0) > MAX_COORD
    lam = np.linalg.eigvalsh(cov)
    scale = np.maximum(np.trace(cov, axis1=1, axis2=2), 1e-30)
    not_psd = lam[:, 0] < -1e-6 * scale
    not_unit = np.abs(np.sqrt(np.einsum('ni,ni->n', v, v)) - 1.0) > UNIT_TOL
    no_sigma = ~(sigma > 0)
    along = np.einsum('ni,nij,nj->n', v, cov, v)
    flat = ~not_psd & ~not_unit & ~(along > 0)
    short = ~not_psd & (sigma ** 2 > along * (1 + 1e-3) + 1e-18)
    if nonfinite.any():  # those rows fail the first check only
        far &= ok
        not_psd &= ok
        not_unit &= ok
        no_sigma &= ok
        flat &= ok
        short &= ok
    return [('non-finite', nonfinite),
            ('seq', _not_uint32(rows['seq'])),
            ('scan_id', _not_uint32(rows['scan_id'])),
            ('position', far),
            ('direction', not_unit),
            ('sigma_range not positive', no_sigma),
            ('covariance not positive semi-definite', not_psd),
            ('covariance has no variance along the beam', flat),
            ('sigma_range exceeds the covariance along the beam', short),
            ('modality', (rows['modality'] != OA) & (rows['modality'] != US))]


def _values(col: np.ndarray, bad: np.ndarray, limit: int = 3) -> str:
    """Up to ``limit`` distinct failing values of ``col``, for a reason text."""
    return ', '.join(f'{float(q):.10g}' for q in np.unique(col[bad])[:limit])


def _tof_rows_problem(rows: np.ndarray) -> str | None:
    problem = _layout_problem(rows.dtype)
    if problem is not None or rows.size == 0:
        return problem
    rows = rows.reshape(-1)
    for reason, bad in _row_checks(rows):
        if not bad.any():
            continue
        if reason == 'non-finite':
            fields = [f for f in _FLOATS if not np.all(np.isfinite(rows[f]))]
            return f"non-finite values in {', '.join(fields)}"
        if reason in ('seq', 'scan_id'):
            return (f'{reason} must be an integer in [0, {_UINT32_MAX}], got '
                    f'{_values(rows[reason], bad)}')
        if reason == 'position':
            big = np.max(np.abs(xyz(rows[bad])))
            return f'position beyond {MAX_COORD:g} m of the frame origin (|x|, |y|, |z| up ' \
                   f'to {big:.3g} m)'
        if reason == 'direction':
            v = np.stack([rows['vx'], rows['vy'], rows['vz']], axis=-1)[bad]
            norms = np.unique(np.linalg.norm(v.astype(np.float64), axis=1))[:3]
            return ('beam direction is not a unit vector (|v| = '
                    f"{', '.join(f'{q:.6g}' for q in norms)})")
        if reason == 'sigma_range not positive':
            return f"sigma_range must be positive, got {_values(rows['sigma_range'], bad)}"
        if reason == 'modality':
            return f'modality must be 1 (OA) or 2 (US), got {sorted(set(rows["modality"]))}'
        return reason
    key = rows['seq'].astype(np.uint64) * 4 + rows['modality']
    if np.unique(key).size != key.size:
        return 'more than one row of one modality for a seq'
    return None


def validate_tof_rows(rows: np.ndarray) -> str | None:
    """Why a decoded /dmdsm/tof/points cloud cannot be fused, or None if it can.

    Checked: every field of TOF_FIELDS present, each one number per point (PointField count
    1); positions, covariances, directions and sigma_range finite; seq and scan_id integers
    in the uint32 range (whatever their field type); positions within MAX_COORD of the
    origin; beam directions unit vectors (within UNIT_TOL, as the tof node checks them);
    sigma_range positive; covariances positive semi-definite, with variance along the beam
    and at least sigma_range^2 of it (eq. 4 adds sigma_range^2 v v^T to the pose part;
    fusion relies on it); modality 1 (OA) or 2 (US); at most one row per modality and seq.
    Never raises: a check that fails unexpectedly is a reason too.
    Used by fusion_node and by ``dmdsm process`` alike (through validate_tof_batch).
    """
    try:
        return _tof_rows_problem(rows)
    except Exception as exc:  # noqa: BLE001 - an unforeseen cloud is rejected, not fatal
        return f'cannot check the cloud: {type(exc).__name__}: {exc}'


def _batch_suspects(batch: list[np.ndarray]) -> list[int]:
    """Indices of the clouds of ``batch`` that may fail :func:`validate_tof_rows`: those of
    another layout than the first one (or of a layout it refuses), and those with a failing
    row (one vectorised pass over the others)."""
    dtype = batch[0].dtype
    same = [i for i, r in enumerate(batch) if r.dtype == dtype and r.ndim == 1 and r.size] \
        if _layout_problem(dtype) is None else []
    check = sorted(set(range(len(batch))) - set(same))
    if same:
        rows = concat_rows([batch[i] for i in same], dtype)
        sizes = np.array([batch[i].size for i in same])
        bad = np.zeros(rows.size, bool)
        for _, failing in _row_checks(rows):
            bad |= failing
        owner = np.repeat(np.arange(len(same)), sizes)
        failed = np.bincount(owner, weights=bad, minlength=len(same)) > 0
        # rows that failed a check count as seq 0 / modality 0 (their cloud failed already)
        key = (np.where(bad, 0, rows['seq']).astype(np.uint64) * 4
               + np.where(bad, 0, rows['modality']))
        order = np.lexsort((key, owner))
        o, k = owner[order], key[order]
        failed[o[1:][(o[1:] == o[:-1]) & (k[1:] == k[:-1])]] = True  # a duplicate in a cloud
        check += [same[j] for j in np.flatnonzero(failed)]
    return check


def validate_tof_batch(batch: list[np.ndarray]) -> list[str | None]:
    """``[validate_tof_rows(r) for r in batch]``, with one vectorised pass over the clouds
    that share the first one's layout; the reason is then worked out only for the clouds that
    fail it (and for clouds of another layout). Never raises: should the vectorised pass
    fail, every cloud is checked alone, so a bad cloud costs only itself."""
    out: list[str | None] = [None] * len(batch)
    if not batch:
        return out
    try:
        check: Any = _batch_suspects(batch)
    except Exception:  # noqa: BLE001 - then each cloud alone: validate_tof_rows never raises
        check = range(len(batch))
    for i in check:
        out[i] = validate_tof_rows(batch[i])
    return out


def frame_problem(contour_frame: str | None, frame_id: str) -> str | None:
    """Why a cloud in ``frame_id`` may not join a contour whose points are in
    ``contour_frame`` (None: no points yet, any frame may start it), or None. Frames are
    compared as strings, the empty frame_id being a frame name like any other (the
    project passes header.frame_id through unchanged from the driver on)."""
    if contour_frame is None or frame_id == contour_frame:
        return None
    return f'cloud in frame {frame_id!r}, the contour is in frame {contour_frame!r}'


def reason_key(reason: str) -> str:
    """Diagnostics counter key (``rejected.<key>``) of a :func:`validate_tof_rows` or
    :func:`fuse_batch` reason."""
    for prefix, key in (('cloud lacks', 'missing_fields'), ('field ', 'bad_fields'),
                        ('non-finite', 'non_finite'), ('seq ', 'bad_seq'),
                        ('scan_id ', 'bad_scan_id'), ('position ', 'bad_position'),
                        ('beam direction', 'bad_direction'), ('modality', 'bad_modality'),
                        ('more than one', 'duplicate_rows'), ('covariance', 'bad_covariance'),
                        ('sigma_range', 'bad_covariance'), ('fusion failed', 'fusion_failed'),
                        ('cloud in frame', 'frame_changed'),
                        ('cannot check', 'internal_error')):
        if reason.startswith(prefix):
            return key
    return 'invalid'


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


def _fuse_together(row_sets: list[np.ndarray], shared_pose: bool, gate_chi2: float,
                   stats: dict) -> list[np.ndarray] | None:
    """fuse_batch's vectorised path: one fuse_rows call over all clouds, split per cloud;
    None if the clouds cannot share one call (a seq in two clouds, or two dtypes)."""
    # every row's seq and cloud, sorted by seq: a seq in two clouds makes the batch unsafe
    owner = np.repeat(np.arange(len(row_sets)), [r.size for r in row_sets])
    all_seq = np.concatenate([r['seq'] for r in row_sets])
    order = np.argsort(all_seq, kind='stable')
    seq_sorted, owner_sorted = all_seq[order], owner[order]
    same_seq = seq_sorted[1:] == seq_sorted[:-1]
    if (np.any(same_seq & (owner_sorted[1:] != owner_sorted[:-1]))
            or len({r.dtype for r in row_sets}) != 1):
        return None
    fused = fuse_rows(concat_rows(row_sets, row_sets[0].dtype), shared_pose, gate_chi2, stats)
    stats['finite'] = _finite_fused(fused)  # all of them: no cloud needs a check of its own
    # fused rows follow the first appearance of their seq, i.e. the order of row_sets
    who = owner_sorted[np.searchsorted(seq_sorted, fused['seq'])]
    bounds = [0, *np.searchsorted(who, np.arange(1, len(row_sets))).tolist(), fused.size]
    return [fused[a:b] for a, b in zip(bounds[:-1], bounds[1:])]  # np.split, less overhead


_FUSED_FLOATS = ('x', 'y', 'z', *COV_FIELDS)


def _finite_fused(rows: np.ndarray) -> bool:
    """Whether every position and covariance of FUSED_DTYPE rows is finite (float32: an
    absurd but finite input can overflow); one pass over the 9 fields' bytes."""
    if not rows.size:
        return True
    cols = np.stack([rows[f] for f in _FUSED_FLOATS])
    return bool(np.isfinite(cols).all())


def fuse_batch(row_sets: list[np.ndarray], shared_pose: bool = True,
               gate_chi2: float = GATE_CHI2_999, stats: dict | None = None
               ) -> list[np.ndarray | None]:
    """:func:`fuse_rows` of several validated clouds (e.g. one per /dmdsm/tof/points message)
    in one vectorised call; returns one FUSED_DTYPE array per input, each bit for bit what
    ``fuse_rows`` gives for that input alone (every step of fuse_rows is per pulse).

    Clouds that share a seq, or whose dtypes differ, are fused one by one instead (a seq
    must not pull rows of two messages into one pulse); so is the whole batch when the
    vectorised call raises (anything: it is never the end of the batch), and a cloud that
    raises alone, or whose fused points or covariances are not finite, gets ``None`` (its
    reason, starting 'fusion failed', in ``stats['errors'][index]``) without costing the
    others. ``stats['gated']``: total mixtures.
    """
    gated = 0
    errors: dict[int, str] = {}
    out: list[np.ndarray | None] | None = None
    finite = False  # every fused row of out known finite
    if len(row_sets) > 1:
        st: dict = {}
        try:
            out = _fuse_together(row_sets, shared_pose, gate_chi2, st)  # type: ignore[assignment]
        except Exception:  # noqa: BLE001 - one by one below: a bad cloud costs only itself
            out = None
        if out is not None:
            gated = st.get('gated', 0)
            finite = st.get('finite', False)
    if out is None:
        out = []
        for i, rows in enumerate(row_sets):
            st = {}
            try:
                out.append(fuse_rows(rows, shared_pose, gate_chi2, st))
            except Exception as exc:  # noqa: BLE001 - reported per cloud, never raised
                out.append(None)
                errors[i] = f'fusion failed: {exc}' if isinstance(
                    exc, (ValueError, np.linalg.LinAlgError)) else \
                    f'fusion failed: {type(exc).__name__}: {exc}'
            gated += st.get('gated', 0)
    for i, fused in enumerate(out):
        if not finite and fused is not None and not _finite_fused(fused):
            out[i] = None
            errors[i] = 'fusion failed: non-finite fused position or covariance'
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
