"""Model files: round trip and rejection of bad files (no pickle)."""

import io
import json
import zipfile

import numpy as np
import pytest

from dmdsm_msm.boss import BOSSClassifier
from dmdsm_msm.ensemble import BOSSEnsemble
from dmdsm_msm.model_io import (
    ENSEMBLE_VERSION,
    VERSION,
    ModelFormatError,
    load_model,
    read_class_names,
    save_model,
)


def _data(seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(300)
    X = np.array([np.sin(2 * np.pi * (0.03 if i % 3 else 0.08) * t + rng.uniform(0, 6))
                  + 0.1 * rng.standard_normal(300) for i in range(45)])
    y = np.array([0 if i % 3 else 1 for i in range(45)])
    return X, y


@pytest.mark.parametrize('kw', [dict(), dict(method='knn', n_neighbors=3),
                                dict(segments=[(0, 150), (150, 300)], spectrum=True,
                                     n_fft=256, n_freq=100, znorm=True, window_size=16),
                                dict(method='knn', n_neighbors=3, level_bins=6,
                                     segments=[(0, 150), (150, 300)])])
def test_round_trip_identical(tmp_path, kw):
    X, y = _data()
    clf = BOSSClassifier(window_size=kw.pop('window_size', 20), **kw).fit(X, y)
    clf.class_names_ = ['pet|air', 'pet|water']
    path = tmp_path / 'm.model.npz'
    save_model(path, clf, metadata={'note': 'test'})
    back = load_model(path)
    Xt, _ = _data(1)
    np.testing.assert_array_equal(back.predict_proba(Xt), clf.predict_proba(Xt))
    assert back.class_names_ == ['pet|air', 'pet|water']
    assert back.get_params() == clf.get_params()
    assert back.metadata_ == {'note': 'test'}
    # no pickled objects inside
    with np.load(path, allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)


def test_string_classes_round_trip(tmp_path):
    X, y = _data()
    clf = BOSSClassifier(window_size=20).fit(X, np.where(y == 1, 'vinyl', 'paper|air'))
    save_model(tmp_path / 'm.npz', clf)
    back = load_model(tmp_path / 'm.npz')
    np.testing.assert_array_equal(back.classes_, clf.classes_)
    assert back.class_names_ == ['paper|air', 'vinyl']


@pytest.fixture
def saved(tmp_path):
    X, y = _data()
    clf = BOSSClassifier(window_size=20).fit(X, y)
    path = tmp_path / 'good.npz'
    save_model(path, clf)
    with np.load(path, allow_pickle=False) as z:
        members = {k: z[k] for k in z.files}
    return path, members


def _write(tmp_path, members, name='bad.npz'):
    p = tmp_path / name
    with open(p, 'wb') as f:
        np.savez(f, **members)
    return p


def _with_header(arrays, **changes):
    hdr = json.loads(str(arrays['header']))
    for k, v in changes.items():
        if v is None:
            hdr.pop(k)
        else:
            hdr[k] = v
    return {**arrays, 'header': np.array(json.dumps(hdr))}


def test_truncated_file_rejected(tmp_path, saved):
    path, _ = saved
    data = path.read_bytes()
    bad = tmp_path / 'trunc.npz'
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFormatError, match='not a readable'):
        load_model(bad)


def test_garbage_file_rejected(tmp_path):
    bad = tmp_path / 'junk.npz'
    bad.write_bytes(b'\x00' * 100)
    with pytest.raises(ModelFormatError):
        load_model(bad)


def test_wrong_version_rejected(tmp_path, saved):
    _, m = saved
    with pytest.raises(ModelFormatError, match='unsupported model version 99'):
        load_model(_write(tmp_path, _with_header(m, version=99)))
    assert VERSION == 2


def _as_v1(m):
    """A version-1 file (before the level symbol) of a plain-BOSS model."""
    hdr = json.loads(str(m['header']))
    hdr['version'] = 1
    hdr['params'].pop('level_bins')
    return {**{k: v for k, v in m.items() if k != 'seg_level_edges'},
            'header': np.array(json.dumps(hdr))}


def test_version_1_file_still_loads(tmp_path, saved):
    path, m = saved
    old = load_model(_write(tmp_path, _as_v1(m), 'v1.npz'))
    assert old.level_bins == 0
    X, _ = _data(1)
    np.testing.assert_array_equal(old.predict_proba(X), load_model(path).predict_proba(X))
    # a v1 header with v2 members or params is not a v1 file
    with pytest.raises(ModelFormatError, match='seg_level_edges'):
        load_model(_write(tmp_path, {**_as_v1(m), 'seg_level_edges': m['seg_level_edges']}))
    hdr = json.loads(str(m['header']))
    with pytest.raises(ModelFormatError, match='unknown keys'):
        load_model(_write(tmp_path, _with_header(m, version=1)))
    assert hdr['version'] == 2


def test_level_edges_validated(tmp_path):
    X, y = _data()
    clf = BOSSClassifier(window_size=20, level_bins=5).fit(X, y)
    path = tmp_path / 'lev.npz'
    save_model(path, clf)
    with np.load(path, allow_pickle=False) as z:
        m = {k: z[k] for k in z.files}
    assert m['seg_level_edges'].shape == (1, 4)
    with pytest.raises(ModelFormatError, match="'seg_level_edges' has shape"):
        load_model(_write(tmp_path, {**m, 'seg_level_edges': m['seg_level_edges'][:, :-1]}))
    rev = m['seg_level_edges'][:, ::-1].copy()
    with pytest.raises(ModelFormatError, match='non-decreasing'):
        load_model(_write(tmp_path, {**m, 'seg_level_edges': rev}))
    with pytest.raises(ModelFormatError, match='missing members'):
        load_model(_write(tmp_path, {k: v for k, v in m.items() if k != 'seg_level_edges'}))
    hdr = json.loads(str(m['header']))
    with pytest.raises(ModelFormatError, match='word space'):  # codes need the level factor
        load_model(_write(tmp_path, _with_header(
            m, params={**hdr['params'], 'level_bins': 0},
        ) | {'seg_level_edges': np.zeros((1, 0))}))


def test_wrong_format_rejected(tmp_path, saved):
    _, m = saved
    with pytest.raises(ModelFormatError, match='not a dmdsm-msm-boss'):
        load_model(_write(tmp_path, _with_header(m, format='other')))


def test_bad_class_names_rejected(tmp_path, saved):
    _, m = saved
    for names, what in ((['a'], 'class_names'), (['a', 'a'], 'class_names'),
                        (['a', ''], 'class_names')):
        with pytest.raises(ModelFormatError, match=what):
            load_model(_write(tmp_path, _with_header(m, class_names=names)))
    with pytest.raises(ModelFormatError, match='classes'):
        load_model(_write(tmp_path, _with_header(m, classes=[1, 1])))


def test_shape_dtype_and_values_rejected(tmp_path, saved):
    _, m = saved
    with pytest.raises(ModelFormatError, match="'idf' has shape"):
        load_model(_write(tmp_path, {**m, 'idf': m['idf'][:-1]}))
    with pytest.raises(ModelFormatError, match="'vocabulary' has dtype"):
        load_model(_write(tmp_path, {**m, 'vocabulary': m['vocabulary'].astype(float)}))
    nan = m['class_tfidf'].copy()
    nan[0, 0] = np.nan
    with pytest.raises(ModelFormatError, match='NaN'):
        load_model(_write(tmp_path, {**m, 'class_tfidf': nan}))
    missing = {k: v for k, v in m.items() if k != 'seg_edges'}
    with pytest.raises(ModelFormatError, match='missing members'):
        load_model(_write(tmp_path, missing))
    params = json.loads(str(m['header']))['params']
    with pytest.raises(ModelFormatError, match="param 'window_size'"):
        load_model(_write(tmp_path, _with_header(m, params={**params, 'window_size': 'x'})))
    with pytest.raises(ModelFormatError, match='unknown keys'):
        load_model(_write(tmp_path, _with_header(m, params={**params, 'evil': 1})))


def test_pickled_member_rejected(tmp_path, saved):
    _, m = saved
    p = tmp_path / 'pickled.npz'
    buf = io.BytesIO()
    np.save(buf, np.array([{'a': 1}], dtype=object), allow_pickle=True)
    with zipfile.ZipFile(p, 'w') as z:
        for k, v in m.items():
            b = io.BytesIO()
            np.save(b, v if k != 'idf' else np.array([{'a': 1}], dtype=object),
                    allow_pickle=True)
            z.writestr(k + '.npy', b.getvalue())
    with pytest.raises(ModelFormatError, match='not a readable'):
        load_model(p)


@pytest.fixture
def saved_ensemble(tmp_path):
    X, y = _data()
    ens = BOSSEnsemble(window_sizes=(16, 20, 28),
                       base_params=dict(method='knn', n_neighbors=3, level_bins=4)).fit(X, y)
    ens.class_names_ = ['pet|air', 'pet|water']
    path = tmp_path / 'ens.npz'
    save_model(path, ens, metadata={'note': 'ensemble'})
    with np.load(path, allow_pickle=False) as z:
        members = {k: z[k] for k in z.files}
    return ens, path, members


def test_ensemble_round_trip_identical(saved_ensemble):
    ens, path, m = saved_ensemble
    assert json.loads(str(m['header']))['version'] == ENSEMBLE_VERSION
    assert 'm2_train_hist_indptr' in m and 'm2_train_hist' not in m and 'vocabulary' not in m
    back = load_model(path)
    assert isinstance(back, BOSSEnsemble) and back.window_sizes == (16, 20, 28)
    Xt, _ = _data(1)
    np.testing.assert_array_equal(back.predict_proba(Xt), ens.predict_proba(Xt))
    assert back.class_names_ == ['pet|air', 'pet|water']
    assert back.metadata_ == {'note': 'ensemble'}
    assert back.get_params()['base_params']['level_bins'] == 4


def test_ensemble_file_defects_rejected(tmp_path, saved_ensemble):
    _, _, m = saved_ensemble
    hdr = json.loads(str(m['header']))
    with pytest.raises(ModelFormatError, match="member 1: missing members \\['idf'\\]"):
        load_model(_write(tmp_path, {k: v for k, v in m.items() if k != 'm1_idf'}))
    with pytest.raises(ModelFormatError, match="member 2: array 'idf' has shape"):
        load_model(_write(tmp_path, {**m, 'm2_idf': m['m2_idf'][:-1]}))
    with pytest.raises(ModelFormatError, match='window_sizes'):
        load_model(_write(tmp_path, _with_header(m, window_sizes=[16, 20])))
    with pytest.raises(ModelFormatError, match=r'member 1: window_size 20 != window_sizes\[1\]'):
        load_model(_write(tmp_path, _with_header(m, window_sizes=[16, 24, 28])))
    other = [dict(s) for s in hdr['members']]
    other[1] = {**other[1], 'params': {**other[1]['params'], 'n_neighbors': 5}}
    with pytest.raises(ModelFormatError, match='member 1: parameters other than window_size'):
        load_model(_write(tmp_path, _with_header(m, members=other)))
    with pytest.raises(ModelFormatError, match='members must be a list'):
        load_model(_write(tmp_path, _with_header(m, members=[])))
    same = [hdr['members'][0]] * 2
    with pytest.raises(ModelFormatError, match='unique'):
        load_model(_write(tmp_path, _with_header(m, members=same, window_sizes=[16, 16])))
    with pytest.raises(ModelFormatError, match="member 0: missing members \\['train_hist_data'\\]"):
        load_model(_write(tmp_path, {k: v for k, v in m.items() if k != 'm0_train_hist_data'}))
    ptr = m['m0_train_hist_indptr'].copy()
    ptr[-1] -= 1
    with pytest.raises(ModelFormatError, match='member 0: train_hist_indptr must rise'):
        load_model(_write(tmp_path, {**m, 'm0_train_hist_indptr': ptr}))
    ind = m['m1_train_hist_indices'].copy()
    ind[0] = 10 ** 6
    with pytest.raises(ModelFormatError, match='member 1: train_hist entries'):
        load_model(_write(tmp_path, {**m, 'm1_train_hist_indices': ind}))
    data = m['m1_train_hist_data'].copy()
    data[3] = -1.0
    with pytest.raises(ModelFormatError, match='member 1: train_hist entries'):
        load_model(_write(tmp_path, {**m, 'm1_train_hist_data': data}))
    ind = m['m2_train_hist_indices'].copy()
    row = slice(*m['m2_train_hist_indptr'][:2])
    ind[row] = ind[row][::-1].copy()  # unsorted columns within row 0
    with pytest.raises(ModelFormatError, match='sorted and unique'):
        load_model(_write(tmp_path, {**m, 'm2_train_hist_indices': ind}))
    with pytest.raises(ModelFormatError, match='too many members'):
        load_model(_write(tmp_path, {**m, **{f'x{i}': np.zeros(1) for i in range(200)}}))


def test_read_class_names_from_the_header_alone(tmp_path, saved_ensemble, saved):
    _, path, m = saved_ensemble
    assert read_class_names(path) == ['pet|air', 'pet|water']
    # the arrays are not read: a file whose arrays are broken still names its classes
    broken = _write(tmp_path, {k: v for k, v in m.items() if k != 'm1_idf'}, 'broken.npz')
    assert read_class_names(broken) == ['pet|air', 'pet|water']
    with pytest.raises(ModelFormatError, match='member 1'):
        load_model(broken)
    with pytest.raises(ModelFormatError, match='class_names'):
        read_class_names(_write(tmp_path, _with_header(m, class_names=['a'])))
    with pytest.raises(ModelFormatError, match='unsupported model version'):
        read_class_names(_write(tmp_path, _with_header(saved[1], version=7)))
