"""The MSM stage shared by msm_node and dmdsm process: results independent of batching and of
the order in which scan points arrive."""

from pathlib import Path

import numpy as np

from dmdsm_common.messages import raw_to_arrays
from dmdsm_driver.bag import BagReader
from dmdsm_fusion.stage import FUSED_DTYPE
from dmdsm_msm.model_io import load_model
from dmdsm_msm.stage import MSMStage, map_dtype

ROOT = Path(__file__).resolve().parents[3]


def _stage() -> MSMStage:
    return MSMStage(load_model(ROOT / 'src/dmdsm_msm/config/water_bottle.model.npz'))


def test_classification_is_row_independent():
    stage = _stage()
    with BagReader(ROOT / 'bags/water_bottle') as r:
        voltage = raw_to_arrays(r.decoded('/dmdsm/raw')).voltage
    batch = stage.classify(voltage)
    singles = np.concatenate([stage.classify(v) for v in voltage])
    assert batch.tobytes() == singles.tobytes()
    np.testing.assert_allclose(batch.sum(axis=1), 1.0)
    assert np.all(batch > 0)  # smoothed: the KL term of eq. 10 stays finite


def test_map_does_not_depend_on_arrival_order():
    stage = _stage()
    n = 30
    fused = np.zeros(n, FUSED_DTYPE)
    fused['seq'] = np.arange(n)
    fused['x'] = 0.033
    fused['z'] = np.linspace(0.02, 0.18, n)
    fused['cov_xx'] = fused['cov_yy'] = fused['cov_zz'] = 1e-8
    fused['modality'] = 2
    probs = np.where((fused['z'] < 0.09)[:, None], [0.2, 0.8], [0.8, 0.2])
    probs[[5, 22]] = probs[[5, 22], ::-1]  # two noisy points
    a = stage.build_map(fused, probs)
    perm = np.random.default_rng(1).permutation(n)
    b = stage.build_map(fused[perm], probs[perm])
    assert a.rows.dtype == map_dtype(2)
    assert a.rows.tobytes() == b.rows.tobytes()
    # the two noisy points are relabelled by LNF + MBS, the boundary sits near z = 0.09
    truth = (fused['z'] < 0.09).astype(int)
    assert np.mean(a.rows['label'] == truth) >= 0.95
    assert len(a.hyperplanes) == 1


def test_validate_cloud_rows_names_each_problem() -> None:
    """What msm_node checks before a fused cloud or contour enters the map."""
    from dmdsm_msm.stage import FUSED_FIELDS, validate_cloud_rows

    dt = np.dtype([(f, np.float32) for f in FUSED_FIELDS[:-3]]
                  + [('modality', np.uint8), ('seq', np.uint32), ('scan_id', np.uint32)])
    rows = np.zeros(3, dt)
    rows['modality'], rows['seq'] = 3, [1, 2, 3]
    assert validate_cloud_rows(rows, FUSED_FIELDS, FUSED_FIELDS[:-3]) is None
    assert validate_cloud_rows(rows[:0], FUSED_FIELDS) is None
    bad = rows.copy()
    bad['cov_zz'][1] = np.inf
    assert validate_cloud_rows(bad, FUSED_FIELDS, FUSED_FIELDS[:-3]) == \
        'non-finite values in cov_zz'
    bad = rows.copy()
    bad['modality'][0] = 7
    assert 'modality must be 0..3' in validate_cloud_rows(bad, FUSED_FIELDS)
    fseq = np.zeros(3, [(n, np.float64 if n == 'seq' else dt[n]) for n in dt.names])
    fseq['modality'] = 3
    for value, says in ((2.5, 'whole number'), (np.nan, 'whole number'),
                        (-1.0, 'outside [0, 2**32)'), (2.0 ** 32, 'outside [0, 2**32)')):
        fseq['seq'][2] = value
        assert says in validate_cloud_rows(fseq, FUSED_FIELDS), value
    sub = np.zeros(2, [*[(n, dt[n]) for n in dt.names if n != 'x'], ('x', np.float32, (2,))])
    assert 'x have count > 1' in validate_cloud_rows(sub, FUSED_FIELDS)
    assert validate_cloud_rows(rows[['x', 'y']], FUSED_FIELDS).startswith('cloud lacks fields z')


def test_every_lnf_mbs_svm_parameter_reaches_the_config() -> None:
    """mbs_config maps each lnf.* / mbs.* / svm.* parameter of the table: changing one
    changes the MBSConfig the stage runs with (a parameter it dropped would do nothing)."""
    from dmdsm_common.params import resolve_table
    from dmdsm_msm.params import TABLE
    from dmdsm_msm.stage import mbs_config

    values = resolve_table(TABLE)
    base = mbs_config(values)
    other = {bool: lambda v: not v, int: lambda v: v + 1, float: lambda v: v / 2 + 0.25}
    for name, spec in TABLE.items():
        if not name.startswith(('lnf.', 'mbs.', 'svm.')):
            continue
        v = values[name]
        changed = ([c for c in spec.choices if c != v][0] if spec.choices
                   else other[type(v)](v))
        assert mbs_config({**values, name: changed}) != base, name
