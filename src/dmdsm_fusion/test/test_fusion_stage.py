"""The fusion stage shared by fusion_node and dmdsm process."""

import numpy as np

from dmdsm_common.pointcloud import pack_covariance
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
        return rows

    kinds = ['nan', 'psd', 'short', 'modality', 'dup']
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
