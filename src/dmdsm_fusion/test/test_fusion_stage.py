"""The fusion stage shared by fusion_node and dmdsm process."""

import numpy as np
import pytest

from dmdsm_common.pointcloud import pack_covariance
from dmdsm_common.testing import relayout
from dmdsm_fusion.stage import (
    FUSED_DTYPE,
    fuse_batch,
    fuse_rows,
    validate_tof_batch,
    validate_tof_rows,
)
from dmdsm_tof.stage import TOF_DTYPE


def _rows(spec: list[tuple[int, int, float]]) -> np.ndarray:
    """(seq, modality, z [m]) rows with isotropic 1e-8 m^2 covariance and beam -z."""
    rows = np.zeros(len(spec), TOF_DTYPE)
    rows['seq'] = [s for s, _, _ in spec]
    rows['modality'] = [m for _, m, _ in spec]
    rows['z'] = [z for _, _, z in spec]
    rows['vz'] = -1.0
    rows['sigma_range'] = 5e-5
    pack_covariance(rows, np.tile(1e-8 * np.eye(3), (len(spec), 1, 1)))
    return rows


def test_fuses_per_seq_in_order_of_first_appearance():
    rows = _rows([(7, 1, 0.010), (7, 2, 0.012), (3, 2, 0.020), (5, 1, 0.030)])
    out = fuse_rows(rows, shared_pose=False, gate_chi2=0.0)  # the plain MLE of eq. (5)-(6)
    assert out.dtype == FUSED_DTYPE
    assert list(out['seq']) == [7, 3, 5]
    assert list(out['modality']) == [3, 2, 1]
    # equal isotropic covariances, independent: the fused point is the mean, variance halved
    assert np.isclose(out['z'][0], 0.011, atol=1e-9)
    assert np.isclose(out['cov_zz'][0], 0.5e-8, rtol=1e-5)
    assert out['z'][1] == np.float32(0.020) and out['z'][2] == np.float32(0.030)


def test_one_pulse_alone_equals_it_in_a_batch():
    rows = _rows([(1, 1, 0.010), (1, 2, 0.0101), (2, 1, 0.02), (2, 2, 0.0203), (3, 2, 0.03)])
    batch = fuse_rows(rows)
    single = np.concatenate([fuse_rows(rows[rows['seq'] == s]) for s in (1, 2, 3)])
    assert batch.tobytes() == single.tobytes()


def test_fuse_batch_equals_each_message_alone():
    rng = np.random.default_rng(4)
    sets = []
    for m in range(20):  # 20 messages of 1-3 pulses, OA and/or US, rows in any order
        spec = []
        for s in range(m * 3, m * 3 + int(rng.integers(1, 4))):
            z = 0.01 + 1e-3 * s
            mods = [(1,), (2,), (1, 2)][int(rng.integers(0, 3))]
            spec += [(s, mod, z + 1e-5 * mod) for mod in mods]
        rows = _rows(spec)
        sets.append(rows[rng.permutation(rows.size)])
    sets[5] = _rows([(500, 1, 0.010), (500, 2, 0.012)])  # 2 mm apart: gated into a mixture
    sets[9] = _rows([])                                  # an empty cloud (no echo)
    stats: dict = {}
    got = fuse_batch(sets, stats=stats)
    alone = [fuse_rows(r) for r in sets]
    assert len(got) == len(sets)
    assert all(a.tobytes() == b.tobytes() for a, b in zip(got, alone))
    assert stats['gated'] == 1 and stats['errors'] == {}
    assert got[5]['modality'].tolist() == [3] and got[9].size == 0


def test_fuse_batch_rejects_only_the_message_that_cannot_be_fused():
    bad = _rows([(7, 1, 0.010), (7, 2, 0.0101)])
    pack_covariance(bad, np.zeros((2, 3, 3)))  # zero covariance: the plain MLE is singular
    sets = [_rows([(1, 1, 0.01)]), bad, _rows([(2, 2, 0.02), (2, 1, 0.0201)])]
    stats: dict = {}
    got = fuse_batch(sets, shared_pose=False, stats=stats)
    assert got[1] is None and 'fusion failed' in stats['errors'][1]
    assert got[0].tobytes() == fuse_rows(sets[0], shared_pose=False).tobytes()
    assert got[2].tobytes() == fuse_rows(sets[2], shared_pose=False).tobytes()


def test_consistency_survives_a_rank_one_difference_covariance():
    # shared pose, beam at 45 deg in x-y, the covariance holding exactly sigma_range^2 along
    # the beam: Cov(x_o - x_u) is rank 1 along v; the gate must not raise
    v = np.array([np.sqrt(0.5), np.sqrt(0.5), 0.0])
    rows = _rows([(1, 1, 0.010), (1, 2, 0.0101)])
    rows['vx'], rows['vy'], rows['vz'] = v
    rows['sigma_range'] = 3e-4
    pack_covariance(rows, np.tile(1e-9 * np.eye(3) + 9e-8 * np.outer(v, v), (2, 1, 1)))
    assert validate_tof_rows(rows) is None
    out = fuse_rows(rows)
    assert out.size == 1 and np.all(np.isfinite(out['x']))


def test_covariance_checks():
    rows = _rows([(1, 1, 0.01)])
    rows['sigma_range'] = 1e-3  # 1e-6 m^2 along the beam, the covariance holds 1e-8
    assert 'sigma_range exceeds' in validate_tof_rows(rows)
    rows = _rows([(1, 1, 0.01)])
    pack_covariance(rows, np.diag([1e-8, 1e-8, -1e-8])[None])
    assert 'positive semi-definite' in validate_tof_rows(rows)


def test_fuse_batch_does_not_merge_a_seq_across_messages():
    a = _rows([(5, 1, 0.010)])
    b = _rows([(5, 2, 0.012)])  # the same seq in another message: two pulses, not one
    got = fuse_batch([a, b])
    assert [g['modality'].tolist() for g in got] == [[1], [2]]
    assert fuse_batch([]) == []


def test_shared_pose_keeps_more_uncertainty_than_independent_fusion():
    rows = _rows([(1, 1, 0.010), (1, 2, 0.0101)])
    shared, indep = fuse_rows(rows, True), fuse_rows(rows, False)
    # only 5e-5^2 of each 1e-8 is range noise; the rest (the pose) is common to both points
    assert shared['cov_xx'][0] > indep['cov_xx'][0]


def test_validation_reasons():
    good = _rows([(1, 1, 0.01), (1, 2, 0.01)])
    assert validate_tof_rows(good) is None
    assert validate_tof_rows(np.zeros(0, TOF_DTYPE)) is None
    bad = good.copy()
    bad['x'][0] = np.nan
    assert 'non-finite' in validate_tof_rows(bad)
    bad = good.copy()
    bad['modality'][1] = 5
    assert 'modality' in validate_tof_rows(bad)
    assert 'more than one' in validate_tof_rows(_rows([(1, 1, 0.01), (1, 1, 0.02)]))
    missing = np.zeros(1, np.dtype([('x', np.float32), ('y', np.float32)]))
    assert 'lacks fields' in validate_tof_rows(missing)


def test_contour_snapshot_equals_and_is_independent():
    from dmdsm_fusion.contour import ContourModel
    from dmdsm_fusion.stage import add_fused, contour_rows

    z = np.linspace(0.02, 0.06, 9)
    fused = fuse_rows(_rows([(i, 2, 0.0) for i in range(9)]))
    fused['z'] = z
    fused['x'] = 0.033
    fused['vx'], fused['vz'] = -1.0, 0.0
    model = ContourModel()
    add_fused(model, fused)
    snap = model.snapshot()
    assert contour_rows(snap).tobytes() == contour_rows(model).tobytes()
    add_fused(model, fused[:3])
    assert len(snap) == 9 and len(model) == 12


def test_inconsistent_modalities_become_a_mixture_not_an_mle():
    # OA 2 mm in front of US (two surfaces in the footprint); each sigma = 0.1 mm
    rows = _rows([(1, 1, 0.010), (1, 2, 0.012), (2, 1, 0.010), (2, 2, 0.01001)])
    stats: dict = {}
    out = fuse_rows(rows, shared_pose=False, stats=stats)
    assert stats['gated'] == 1
    assert list(out['modality']) == [3, 3]
    assert np.isclose(out['z'][0], 0.011, atol=1e-9)
    # mixture: (s^2 + s^2) / 2 + d^2 / 4 = 1e-8 + 1e-6 along z; an MLE would give 0.5e-8
    assert np.isclose(out['cov_zz'][0], 1e-8 + 1e-6, rtol=1e-4)
    assert np.isclose(out['cov_xx'][0], 1e-8, rtol=1e-4)
    ungated = fuse_rows(rows, shared_pose=False, gate_chi2=0.0)
    assert np.isclose(ungated['cov_zz'][0], 0.5e-8, rtol=1e-4)
    # the consistent pulse 2 is an ordinary MLE either way
    assert out[1:].tobytes() == ungated[1:].tobytes()


def test_batch_validation_equals_one_by_one():
    """validate_tof_batch gives each cloud exactly validate_tof_rows' answer, whatever its
    neighbours in the batch: every kind of fault, alone and together, in random batches
    (including a cloud of another layout and empty clouds)."""
    rng = np.random.default_rng(4)

    def corrupt(rows, kind):
        i = rng.integers(rows.size)
        if kind == 'nan':
            rows[rng.choice(['x', 'cov_yy', 'vz', 'sigma_range'])][i] = np.nan
        elif kind == 'psd':
            pack_covariance(rows[i:i + 1], np.diag([1e-8, 1e-8, -1e-8])[None])
        elif kind == 'short':
            rows['sigma_range'][i] = 1e-3
        elif kind == 'modality':
            rows['modality'][i] = 7
        elif kind == 'dup':
            rows['modality'][:] = 1
        elif kind == 'zero_dir':
            rows['vz'][i] = 0.0
            rows['sigma_range'][i] = rng.choice([0.0, 5e-5])
        elif kind == 'non_unit':
            rows['vz'][i] = -1.01
        elif kind == 'sigma':
            rows['sigma_range'][i] = rng.choice([0.0, -1e-4])
        elif kind == 'far':
            rows['y'][i] = rng.choice([2e4, -1e30])
        elif kind == 'flat':
            rows['sigma_range'][i] = 1e-20
            pack_covariance(rows[i:i + 1], np.zeros((1, 3, 3)))
        return rows

    kinds = ['nan', 'psd', 'short', 'modality', 'dup', 'zero_dir', 'non_unit', 'sigma', 'far',
             'flat']
    for _ in range(40):
        batch = []
        for _ in range(rng.integers(1, 12)):
            seq = int(rng.integers(1000))
            rows = _rows([(seq, 1, 0.01), (seq, 2, 0.0101)])
            for kind in rng.choice(kinds, size=rng.integers(0, 3), replace=False):
                rows = corrupt(rows, kind)
            batch.append(rows)
        if rng.random() < 0.3:
            batch.insert(rng.integers(len(batch) + 1), np.zeros(0, TOF_DTYPE))
        if rng.random() < 0.3:
            batch.insert(rng.integers(len(batch) + 1),
                         np.zeros(1, np.dtype([('x', np.float32)])))
        assert validate_tof_batch(batch) == [validate_tof_rows(r) for r in batch]
    assert validate_tof_batch([]) == []
    # a batch that is all fine, and one that is all bad in every way at once
    assert validate_tof_batch([_rows([(1, 1, 0.01)])] * 3) == [None] * 3
    worst = [corrupt(corrupt(_rows([(1, 1, 0.01), (1, 2, 0.01)]), 'psd'), 'nan')]
    assert validate_tof_batch(worst)[0].startswith('non-finite')


# -- robustness: a bad cloud is rejected with a reason and costs only itself -------------------
def test_a_field_of_count_2_rejects_that_cloud_only():
    good = [_rows([(1, 1, 0.01), (1, 2, 0.0101)]), _rows([(2, 2, 0.02)])]
    bad = relayout(_rows([(3, 1, 0.03)]), 'sigma_range', np.float32, 2)
    assert validate_tof_rows(bad) == 'field sigma_range has count 2, expected 1'
    # first in the batch (its layout is the one the vectorised pass would use) and in between
    for batch in ([bad, *good], [good[0], bad, good[1]]):
        whys = validate_tof_batch(batch)
        assert [w is None for w in whys] == [b is not bad for b in batch]
    assert 'count 2' in validate_tof_rows(relayout(good[0], 'seq', np.uint32, 2))
    assert 'expected 1' in validate_tof_rows(relayout(good[0], 'x', np.float32, 3))


def test_a_seq_or_scan_id_that_is_no_uint32_is_rejected():
    base = _rows([(1, 1, 0.01), (2, 2, 0.02)])
    for field, typ, value in [('seq', np.float64, -1.0), ('seq', np.float64, 2.5),
                              ('seq', np.float64, np.nan), ('seq', np.float64, np.inf),
                              ('seq', np.float64, 2.0 ** 32), ('seq', np.int32, -7),
                              ('scan_id', np.float64, -1.0), ('scan_id', np.int16, -1)]:
        rows = relayout(base, field, typ)
        assert validate_tof_rows(rows) is None  # the same values in another field type: fine
        rows[field][1] = value
        why = validate_tof_rows(rows)
        assert why is not None and why.startswith(f'{field} must be an integer'), (field, why)
        good = relayout(_rows([(5, 1, 0.01)]), field, typ)
        assert validate_tof_batch([good, rows, good]) == [None, why, None]


def test_valid_float64_seq_fuses_exactly_as_uint32():
    rows = _rows([(1, 1, 0.010), (1, 2, 0.0101), (4_000_000_000, 2, 0.02)])
    as_f64 = relayout(rows, 'seq', np.float64)
    assert validate_tof_rows(as_f64) is None
    assert fuse_rows(as_f64).tobytes() == fuse_rows(rows).tobytes()
    other = relayout(_rows([(9, 1, 0.03)]), 'seq', np.float64)
    got = fuse_batch([as_f64, other])
    assert got[0].tobytes() == fuse_rows(rows).tobytes()
    assert got[1].tobytes() == fuse_rows(_rows([(9, 1, 0.03)])).tobytes()


def test_fuse_batch_never_raises_a_bad_cloud_costs_only_itself():
    # a FLOAT64 seq of -1 (unvalidated) in a batch of two used to raise IndexError
    a = relayout(_rows([(1, 1, 0.01)]), 'seq', np.float64)
    b = relayout(_rows([(2, 1, 0.02)]), 'seq', np.float64)
    b['seq'] = -1.0
    got = fuse_batch([a, b])
    assert got[0].tobytes() == fuse_rows(a).tobytes()
    # a cloud fuse_rows cannot take at all (no seq): None with a reason, the others fused
    no_seq = _rows([(3, 1, 0.03)])[['x', 'y', 'z', 'modality']]
    sets = [_rows([(4, 1, 0.04)]), no_seq, _rows([(5, 2, 0.05), (5, 1, 0.0501)])]
    stats: dict = {}
    got = fuse_batch(sets, stats=stats)
    assert got[1] is None and stats['errors'][1].startswith('fusion failed')
    assert got[0].tobytes() == fuse_rows(sets[0]).tobytes()
    assert got[2].tobytes() == fuse_rows(sets[2]).tobytes()


@pytest.mark.filterwarnings('ignore:overflow encountered:RuntimeWarning')
def test_fuse_batch_rejects_a_non_finite_fused_point():
    # absurd but finite inputs (not what validation lets through) whose mixture overflows
    # float32: that cloud gets None, it never reaches a contour; the other one is fused
    huge = _rows([(1, 1, 3e38), (1, 2, -3e38)])
    good = _rows([(2, 1, 0.01)])
    for batch in ([good, huge], [huge]):
        stats: dict = {}
        got = fuse_batch(batch, stats=stats)
        i = len(batch) - 1
        assert got[i] is None and 'non-finite' in stats['errors'][i]
        if len(batch) > 1:
            assert got[0].tobytes() == fuse_rows(good).tobytes()


def _degenerate(kind: str) -> np.ndarray:
    rows = _rows([(s, 2, 0.0) for s in range(12)])
    rows['x'], rows['z'] = 0.033, np.linspace(0.02, 0.06, 12)
    rows['vx'], rows['vz'] = -1.0, 0.0
    if kind == 'zero direction and sigma':   # the reviewer's case: passed, then NaN contours
        rows['vx'][4], rows['sigma_range'][4] = 0.0, 0.0
    elif kind == 'zero direction':
        rows['vx'][4] = 0.0
    elif kind == 'non-unit direction':
        rows['vx'][4] = -2.0
    elif kind == 'zero sigma':
        rows['sigma_range'][4] = 0.0
    elif kind == 'negative sigma':
        rows['sigma_range'][4] = -5e-5
    elif kind == 'zero covariance':  # no variance along the beam; sigma_range ~ 0 too
        rows['sigma_range'][4] = 1e-20
        pack_covariance(rows[4:5], np.zeros((1, 3, 3)))
    elif kind == 'far':              # one point 1e30 m away: the contour goes NaN
        rows['x'][4] = 1e30
    return rows


DEGENERATE = {'zero direction and sigma': 'beam direction', 'zero direction': 'beam direction',
              'non-unit direction': 'beam direction', 'zero sigma': 'sigma_range must be',
              'negative sigma': 'sigma_range must be',
              'zero covariance': 'covariance has no variance', 'far': 'position beyond'}


def test_degenerate_rows_are_rejected_and_never_reach_the_contour():
    import warnings

    from dmdsm_fusion.contour import ContourModel
    from dmdsm_fusion.stage import add_fused, contour_rows, reason_key

    keys = set()
    for kind, reason in DEGENERATE.items():
        rows = _degenerate(kind)
        why = validate_tof_rows(rows)
        assert why is not None and why.startswith(reason), (kind, why)
        assert validate_tof_batch([_degenerate('none'), rows]) == [None, why]
        keys.add(reason_key(why))
        # what would have happened had it been let through: the contour model poisoned
        if kind in ('zero direction and sigma', 'far'):
            model = ContourModel()
            with warnings.catch_warnings():
                warnings.simplefilter('ignore', RuntimeWarning)
                add_fused(model, fuse_rows(rows))
                try:
                    c = contour_rows(model)
                except ValueError:
                    pass  # 'array must not contain infs or NaNs'
                else:  # NaN band and GP variance on every point
                    assert not np.all(np.isfinite(c['band']))
    assert keys == {'bad_direction', 'bad_covariance', 'bad_position'}
    rows = _degenerate('none')
    assert validate_tof_rows(rows) is None
    model = ContourModel()
    add_fused(model, fuse_rows(rows))
    c = contour_rows(model)
    assert c.size > rows.size
    assert all(np.all(np.isfinite(c[f])) for f in c.dtype.names if c[f].dtype.kind == 'f')


def test_validate_batch_never_raises(monkeypatch):
    from dmdsm_fusion import stage

    real = stage._row_checks

    def flaky(rows):  # a check that raises on one cloud's rows
        if np.any(rows['seq'] == 13):
            raise FloatingPointError('boom')
        return real(rows)

    monkeypatch.setattr(stage, '_row_checks', flaky)
    batch = [_rows([(1, 1, 0.01)]), _rows([(13, 1, 0.01)]), _rows([(2, 2, 0.02)])]
    whys = validate_tof_batch(batch)
    assert whys[0] is None and whys[2] is None
    assert whys[1].startswith('cannot check the cloud: FloatingPointError')
    assert stage.reason_key(whys[1]) == 'internal_error'


def test_frame_problem_and_reason_keys():
    from dmdsm_fusion.stage import frame_problem, reason_key

    assert frame_problem(None, 'odom') is None and frame_problem('base', 'base') is None
    why = frame_problem('base', 'odom')
    assert "'odom'" in why and "'base'" in why and reason_key(why) == 'frame_changed'
    # the empty frame_id is a frame like any other: it never matches a named one
    assert frame_problem('base', '') is not None and frame_problem('', 'base') is not None
    assert frame_problem('', '') is None and frame_problem(None, '') is None
    for reason, key in [('cloud lacks fields seq', 'missing_fields'),
                        ('field sigma_range has count 2, expected 1', 'bad_fields'),
                        ('non-finite values in x', 'non_finite'),
                        ('seq must be an integer in [0, 4294967295], got -1', 'bad_seq'),
                        ('scan_id must be an integer in [0, 4294967295], got -1',
                         'bad_scan_id'),
                        ('position beyond 10000 m of the frame origin', 'bad_position'),
                        ('beam direction is not a unit vector (|v| = 0)', 'bad_direction'),
                        ('sigma_range must be positive, got 0', 'bad_covariance'),
                        ('covariance has no variance along the beam', 'bad_covariance'),
                        ('covariance not positive semi-definite', 'bad_covariance'),
                        ('sigma_range exceeds the covariance along the beam', 'bad_covariance'),
                        ('modality must be 1 (OA) or 2 (US), got [7]', 'bad_modality'),
                        ('more than one row of one modality for a seq', 'duplicate_rows')]:
        assert reason_key(reason) == key, reason
