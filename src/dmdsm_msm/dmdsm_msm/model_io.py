"""Model files for :class:`dmdsm_msm.boss.BOSSClassifier` and
:class:`dmdsm_msm.ensemble.BOSSEnsemble` (format ``dmdsm-msm-boss``, v2 and v3).

A model file is a single ``.npz`` (zip of ``.npy``) read with ``allow_pickle=False``; it is
untrusted input: every array is checked for presence, dtype, shape and finiteness, and the
JSON header for format, version, parameters and class names.  No pickle, no joblib.

Members:

``header``        0-d unicode array, a JSON object::

                    {"format": "dmdsm-msm-boss", "version": 2,
                     "params": {...BOSSClassifier.get_params()...},
                     "classes": [0, 1], "classes_kind": "int" | "str",
                     "class_names": ["pet|air", "pet|water"],
                     "n_segments": S, "temperature": T, "n_features_in": M,
                     "metadata": {...free JSON, e.g. training scenes...}}
``seg_bounds``    int64 (S, 2)           segment [start, stop) in raw samples
``seg_support``   int64 (S, word_size)   kept DFT coefficients (pyts layout)
``seg_edges``     float64 (S, word_size, n_bins - 1)  MCB edges, non-decreasing
``seg_level_edges`` float64 (S, max(level_bins - 1, 0))  level-symbol edges, non-decreasing
``vocabulary``    int64 (V,)             sorted unique word codes,
                                         0 <= code < S * n_bins**l * max(level_bins, 1)
``idf``           float64 (V,)
``class_tfidf``   float64 (H, V)         BOSS VS class vectors (zeros for method 'knn')
``train_hist``    float64 (n_train, V)   kNN training histograms (0 rows for 'bossvs')
``train_y``       int64 (n_train,)       kNN training labels, 0 <= y < H

Version 2 added the ``level_bins`` parameter and ``seg_level_edges``.  Version 1 files (no
level symbol) still load, as ``level_bins = 0``; any other version is rejected.

Version 3 holds a :class:`~dmdsm_msm.ensemble.BOSSEnsemble`: the header's ``params``,
``n_segments``, ``temperature`` and ``n_features_in`` move into ``"members"`` (a list, one
object per member, at most 16), ``"window_sizes"`` lists the members' windows, and every
array above is stored once per member as ``m<i>_<name>`` (``m0_vocabulary``, ...), each
checked as in v2, except that ``train_hist`` is stored as CSR: ``train_hist_data`` float64
(nnz,) positive counts, ``train_hist_indices`` int64 (nnz,) columns sorted and unique per row,
``train_hist_indptr`` int64 (n_train + 1,) with n_train = len(``train_y``) (a training series
holds a few percent of the vocabulary).  The members must agree on every parameter but
``window_size`` and on ``n_features_in``.  A single BOSSClassifier is still written as v2;
``load_model`` returns a BOSSClassifier for v1 / v2 and a BOSSEnsemble for v3.

``classes`` are the estimator's ``classes_`` (the y values it was fitted on: integers or
strings).  ``class_names`` (one non-empty unique string per class) is what a ClassSet
publishes: column h of ``predict_proba`` is the class ``class_names[h]``.  Models trained by
``dmdsm_msm.train`` use y = label index into the scene's class list, so ``classes == [0..H-1]``
and ``class_names`` is that list.  On load the names are in ``clf.class_names_``.
"""

from __future__ import annotations

import json
import os
import zipfile
from typing import Any

import numpy as np
from scipy import sparse

from .boss import BOSSClassifier, SFASegment
from .ensemble import BOSSEnsemble

__all__ = ['FORMAT', 'VERSION', 'ENSEMBLE_VERSION', 'ModelFormatError', 'save_model',
           'load_model', 'read_class_names']

FORMAT = 'dmdsm-msm-boss'
VERSION = 2           # a single BOSSClassifier
ENSEMBLE_VERSION = 3  # a BOSSEnsemble
_READABLE = (1, 2, 3)
_MAX_MEMBERS = 16
_MAX_HEADER = 1_000_000
_ARRAYS = ('seg_bounds', 'seg_support', 'seg_edges', 'vocabulary', 'idf', 'class_tfidf',
           'train_hist', 'train_y')
_HIST_CSR = ('train_hist_data', 'train_hist_indices', 'train_hist_indptr')  # v3 members
_PARAM_TYPES: dict[str, tuple[type, ...]] = {
    'word_size': (int,), 'n_bins': (int,), 'window_size': (int,), 'window_step': (int,),
    'norm_mean': (bool,), 'norm_std': (bool,), 'drop_sum': (bool,),
    'numerosity_reduction': (bool,), 'segments': (list, type(None)), 'decimate': (int,),
    'envelope': (bool,), 'znorm': (bool,), 'spectrum': (bool,), 'n_fft': (int,),
    'n_freq': (int,), 'method': (str,), 'n_neighbors': (int,), 'alpha': (float, int),
    'cv': (int,), 'prob_floor': (float, int), 'level_bins': (int,),
}
_V2_ONLY_PARAMS = ('level_bins',)


class ModelFormatError(ValueError):
    """The file is not a valid dmdsm BOSS model (message says what is wrong)."""


def _jsonable(v: Any) -> Any:
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, (np.bool_,)):
        return bool(v)
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


def _member_header(clf: BOSSClassifier) -> dict[str, Any]:
    return {'params': {k: _jsonable(v) for k, v in clf.get_params().items()},
            'n_segments': len(clf.sfa_), 'temperature': float(clf.temperature_),
            'n_features_in': int(clf.n_features_in_)}


def _member_arrays(clf: BOSSClassifier, csr_hist: bool = False) -> dict[str, np.ndarray]:
    out = {
        'seg_bounds': np.array([[s.start, s.stop] for s in clf.sfa_], dtype=np.int64),
        'seg_support': np.stack([s.support for s in clf.sfa_]).astype(np.int64),
        'seg_edges': np.stack([s.bin_edges for s in clf.sfa_]).astype(np.float64),
        'seg_level_edges': np.stack([np.asarray(s.level_edges, np.float64).reshape(-1)
                                     for s in clf.sfa_]),
        'vocabulary': clf.vocabulary_.astype(np.int64),
        'idf': clf.idf_.astype(np.float64),
        'class_tfidf': clf.class_tfidf_.astype(np.float64),
        'train_hist': clf.train_hist_.astype(np.float64),
        'train_y': clf.train_y_.astype(np.int64),
    }
    if csr_hist:
        h = sparse.csr_matrix(out.pop('train_hist'))
        h.sort_indices()
        out.update(train_hist_data=h.data.astype(np.float64),
                   train_hist_indices=h.indices.astype(np.int64),
                   train_hist_indptr=h.indptr.astype(np.int64))
    return out


def save_model(path: str | os.PathLike, clf: BOSSClassifier | BOSSEnsemble,
               metadata: dict[str, Any] | None = None) -> None:
    """Write a fitted classifier to ``path`` (``.npz``): a BOSSClassifier as v2, a
    BOSSEnsemble as v3.  Class names must be str or int."""
    members = getattr(clf, 'estimators_', None) if isinstance(clf, BOSSEnsemble) else [clf]
    if not members or not all(hasattr(m, 'vocabulary_') for m in members):
        raise ValueError('classifier is not fitted')
    classes = clf.classes_
    if classes.dtype.kind in 'iu' or (
            classes.dtype.kind == 'f' and np.all(classes == np.round(classes))):
        kind, names = 'int', [int(c) for c in classes]
    elif classes.dtype.kind in 'UO':
        kind, names = 'str', [str(c) for c in classes]
    else:
        raise ValueError(f'unsupported class dtype {classes.dtype}')
    cnames = list(getattr(clf, 'class_names_', None) or [str(c) for c in names])
    if len(cnames) != len(names) or len(set(cnames)) != len(cnames) or not all(
            isinstance(c, str) and c for c in cnames):
        raise ValueError('class_names_ must hold one unique non-empty string per class')
    header: dict[str, Any] = {'format': FORMAT, 'classes': names, 'classes_kind': kind,
                              'class_names': cnames, 'metadata': metadata or {}}
    if isinstance(clf, BOSSEnsemble):
        header.update(version=ENSEMBLE_VERSION, members=[_member_header(m) for m in members],
                      window_sizes=[int(m.window_size) for m in members])
        arrays = {f'm{i}_{k}': a for i, m in enumerate(members)
                  for k, a in _member_arrays(m, csr_hist=True).items()}
    else:
        header.update(version=VERSION, **_member_header(clf))
        arrays = _member_arrays(clf)
    arrays['header'] = np.array(json.dumps(header, sort_keys=True))
    with open(path, 'wb') as f:
        np.savez_compressed(f, **arrays)


def _fail(path: Any, msg: str) -> ModelFormatError:
    return ModelFormatError(f'{os.fspath(path)}: {msg}')


def _check_array(path: Any, name: str, a: np.ndarray, kind: str,
                 shape: tuple[int | None, ...], where: str = '') -> None:
    if a.dtype.kind != kind:
        raise _fail(path, f'{where}array {name!r} has dtype {a.dtype}, expected kind {kind!r}')
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise _fail(path, f'{where}array {name!r} has shape {a.shape}, expected {shape}')
    if kind == 'f' and not np.all(np.isfinite(a)):
        raise _fail(path, f'{where}array {name!r} contains NaN or inf')


def _read_npz(path: Any, header_only: bool = False) -> dict[str, np.ndarray]:
    """Every member of the ``.npz`` (at most one member file's arrays x _MAX_MEMBERS), or
    only its ``header`` (the other members are then not decompressed)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if 'header' not in z.files:
                raise _fail(path, "missing members ['header']")
            if header_only:
                return {'header': z['header']}
            if len(z.files) > 1 + (len(_ARRAYS) + 3) * _MAX_MEMBERS:
                raise _fail(path, f'too many members ({len(z.files)})')
            return {k: z[k] for k in z.files}
    except ModelFormatError:
        raise
    except FileNotFoundError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as e:
        raise _fail(path, f'not a readable .npz model file ({type(e).__name__}: {e})') from e


def _header(path: Any, hdr_arr: np.ndarray) -> dict[str, Any]:
    if hdr_arr.dtype.kind != 'U' or hdr_arr.ndim != 0 or len(str(hdr_arr)) > _MAX_HEADER:
        raise _fail(path, 'header must be a 0-d unicode string')
    try:
        hdr = json.loads(str(hdr_arr))
    except json.JSONDecodeError as e:
        raise _fail(path, f'header is not valid JSON ({e})') from e
    if not isinstance(hdr, dict):
        raise _fail(path, 'header must be a JSON object')
    if hdr.get('format') != FORMAT:
        raise _fail(path, f'not a {FORMAT} model (format={hdr.get("format")!r})')
    version = hdr.get('version')
    if isinstance(version, bool) or version not in _READABLE:
        raise _fail(path, f'unsupported model version {version!r} '
                          f'(this code reads versions {list(_READABLE)})')
    return hdr


def _classes(path: Any, hdr: dict[str, Any]) -> tuple[np.ndarray, list[str]]:
    classes = hdr.get('classes')
    kind = hdr.get('classes_kind')
    if not isinstance(classes, list) or not classes:
        raise _fail(path, 'classes must be a non-empty list')
    if kind == 'str' and all(isinstance(c, str) and c for c in classes):
        cls_arr = np.array(classes, dtype=str)
    elif kind == 'int' and all(isinstance(c, int) and not isinstance(c, bool) for c in classes):
        cls_arr = np.array(classes, dtype=np.int64)
    else:
        raise _fail(path, 'classes must be non-empty strings (kind "str") or integers ("int")')
    if len(set(classes)) != len(classes) or not np.all(np.sort(cls_arr) == cls_arr):
        raise _fail(path, 'classes must be unique and sorted')
    cnames = hdr.get('class_names')
    if (not isinstance(cnames, list) or len(cnames) != len(classes)
            or not all(isinstance(c, str) and c for c in cnames)
            or len(set(cnames)) != len(cnames)):
        raise _fail(path, 'class_names must list one unique non-empty string per class')
    return cls_arr, list(cnames)


def read_class_names(path: str | os.PathLike) -> list[str]:
    """The class names of a model file from its header alone (format, version and classes
    checked; the arrays are not read: ~1 ms against ~0.1 s for a full v3 load)."""
    raw = _read_npz(path, header_only=True)
    return _classes(path, _header(path, raw['header']))[1]


def load_model(path: str | os.PathLike) -> BOSSClassifier | BOSSEnsemble:
    """Read and validate a model file; raises :class:`ModelFormatError` on any defect.

    v1 / v2: a BOSSClassifier; v3: a BOSSEnsemble.  Either has ``class_names_`` and
    ``metadata_``.
    """
    raw = _read_npz(path)
    hdr = _header(path, raw['header'])
    cls_arr, cnames = _classes(path, hdr)
    clf: BOSSClassifier | BOSSEnsemble
    if hdr['version'] == ENSEMBLE_VERSION:
        clf = _ensemble(path, hdr, raw, cls_arr)
    else:
        clf = _member(path, hdr, raw, int(hdr['version']), cls_arr, '')
    clf.class_names_ = cnames
    clf.metadata_ = hdr.get('metadata', {})
    return clf


def _ensemble(path: Any, hdr: dict[str, Any], raw: dict[str, np.ndarray],
              cls_arr: np.ndarray) -> BOSSEnsemble:
    specs, ws = hdr.get('members'), hdr.get('window_sizes')
    if not isinstance(specs, list) or not 1 <= len(specs) <= _MAX_MEMBERS:
        raise _fail(path, f'members must be a list of 1..{_MAX_MEMBERS} objects')
    if (not isinstance(ws, list) or len(ws) != len(specs)
            or not all(isinstance(w, int) and not isinstance(w, bool) for w in ws)):
        raise _fail(path, 'window_sizes must list one integer per member')
    members = []
    for i, spec in enumerate(specs):
        if not isinstance(spec, dict):
            raise _fail(path, f'member {i}: not a JSON object')
        arrays = {k[len(f'm{i}_'):]: a for k, a in raw.items() if k.startswith(f'm{i}_')}
        members.append(_member(path, spec, arrays, 3, cls_arr, f'member {i}: '))
    first = {k: v for k, v in members[0].get_params().items() if k != 'window_size'}
    for i, m in enumerate(members):
        if int(m.window_size) != ws[i]:
            raise _fail(path, f'member {i}: window_size {m.window_size} != window_sizes[{i}] '
                              f'{ws[i]}')
        if {k: v for k, v in m.get_params().items() if k != 'window_size'} != first:
            raise _fail(path, f'member {i}: parameters other than window_size differ from '
                              'member 0')
        if m.n_features_in_ != members[0].n_features_in_:
            raise _fail(path, f'member {i}: n_features_in differs from member 0')
    ens = BOSSEnsemble(window_sizes=tuple(ws), base_params=first)
    try:
        ens._member_params()
    except ValueError as e:
        raise _fail(path, str(e)) from e
    ens.estimators_ = members
    ens.classes_ = cls_arr
    ens.n_features_in_ = members[0].n_features_in_
    return ens


def _csr_hist(path: Any, where: str, raw: dict[str, np.ndarray], n_tr: int, V: int
              ) -> np.ndarray:
    """The dense (n_tr, V) training histograms of a v3 member's CSR arrays, checked."""
    def fail(msg: str) -> ModelFormatError:
        return _fail(path, where + msg)

    data, ind, ptr = (raw[k] for k in _HIST_CSR)
    _check_array(path, 'train_hist_data', data, 'f', (None,), where=where)
    _check_array(path, 'train_hist_indices', ind, 'i', (data.size,), where=where)
    _check_array(path, 'train_hist_indptr', ptr, 'i', (n_tr + 1,), where=where)
    if ptr[0] != 0 or ptr[-1] != data.size or np.any(np.diff(ptr) < 0):
        raise fail('train_hist_indptr must rise from 0 to the number of entries')
    if data.size and (ind.min() < 0 or ind.max() >= V or np.any(data <= 0)):
        raise fail('train_hist entries must be positive counts in columns 0..V-1')
    h = sparse.csr_matrix((data, ind, ptr), shape=(n_tr, V))
    if not h.has_canonical_format:
        raise fail('train_hist columns must be sorted and unique within a row')
    return h.toarray()


def _member(path: Any, hdr: dict[str, Any], raw: dict[str, np.ndarray], version: int,
            cls_arr: np.ndarray, where: str) -> BOSSClassifier:
    """One BOSSClassifier from its header fields (params, n_segments, temperature,
    n_features_in) and arrays (v1 / v2 names; a v3 member's ``train_hist`` as the CSR arrays
    ``_HIST_CSR``); ``where`` prefixes every error."""
    def fail(msg: str) -> ModelFormatError:
        return _fail(path, where + msg)

    needed = set(_ARRAYS) if version < 3 else (set(_ARRAYS) - {'train_hist'}) | set(_HIST_CSR)
    missing = needed - set(raw)
    if version >= 2 and 'seg_level_edges' not in raw:
        missing.add('seg_level_edges')
    if missing:
        raise fail(f'missing members {sorted(missing)}')
    params = hdr.get('params')
    expected = set(_PARAM_TYPES) - (set(_V2_ONLY_PARAMS) if version == 1 else set())
    if not isinstance(params, dict) or set(params) != expected:
        raise fail(f'header params missing or with unknown keys (version {version})')
    if version == 1:  # v1: plain BOSS, no level symbol
        params = {**params, 'level_bins': 0}
        if 'seg_level_edges' in raw:
            raise fail("version 1 file with a 'seg_level_edges' member")
    for k, types in _PARAM_TYPES.items():
        v = params[k]
        if not isinstance(v, types) or (bool not in types and isinstance(v, bool)):
            raise fail(f'param {k!r} has invalid type {type(v).__name__}')
    if params['segments'] is not None:
        segs = params['segments']
        if not all(isinstance(s, list) and len(s) == 2 and all(isinstance(i, int) for i in s)
                   for s in segs):
            raise fail('param segments must be a list of [start, stop] integer pairs')
        params['segments'] = [tuple(s) for s in segs]
    clf = BOSSClassifier(**params)
    try:
        clf._check_params()
    except ValueError as e:
        raise fail(f'invalid parameters: {e}') from e
    n_seg = hdr.get('n_segments')
    temp = hdr.get('temperature')
    n_in = hdr.get('n_features_in')
    if not isinstance(n_seg, int) or n_seg < 1:
        raise fail('n_segments must be a positive integer')
    if not isinstance(temp, (int, float)) or not np.isfinite(temp) or temp <= 0:
        raise fail('temperature must be a positive finite number')
    if not isinstance(n_in, int) or n_in < 1:
        raise fail('n_features_in must be a positive integer')
    H, ws, nb = len(cls_arr), params['word_size'], params['n_bins']
    nl = params['level_bins']
    lev = raw.get('seg_level_edges', np.zeros((n_seg, 0)))
    V = raw['vocabulary'].shape[0] if raw['vocabulary'].ndim == 1 else -1
    _check_array(path, 'seg_bounds', raw['seg_bounds'], 'i', (n_seg, 2), where=where)
    _check_array(path, 'seg_support', raw['seg_support'], 'i', (n_seg, ws), where=where)
    _check_array(path, 'seg_edges', raw['seg_edges'], 'f', (n_seg, ws, nb - 1), where=where)
    _check_array(path, 'seg_level_edges', lev, 'f', (n_seg, max(nl - 1, 0)), where=where)
    _check_array(path, 'vocabulary', raw['vocabulary'], 'i', (None,), where=where)
    _check_array(path, 'idf', raw['idf'], 'f', (V,), where=where)
    _check_array(path, 'class_tfidf', raw['class_tfidf'], 'f', (H, V), where=where)
    if version < 3:
        _check_array(path, 'train_hist', raw['train_hist'], 'f', (None, V), where=where)
        n_tr = raw['train_hist'].shape[0]
        hist = raw['train_hist'].astype(np.float64)
    else:
        _check_array(path, 'train_y', raw['train_y'], 'i', (None,), where=where)
        n_tr = raw['train_y'].shape[0]
        hist = _csr_hist(path, where, raw, n_tr, V)
    _check_array(path, 'train_y', raw['train_y'], 'i', (n_tr,), where=where)
    voc = raw['vocabulary']
    if V and (np.any(np.diff(voc) <= 0) or voc[0] < 0 or voc[-1] >= n_seg * nb ** ws * max(nl, 1)):
        raise fail('vocabulary must be sorted, unique and within the word space')
    if np.any(np.diff(raw['seg_edges'], axis=2) < 0):
        raise fail('seg_edges must be non-decreasing')
    if np.any(np.diff(lev, axis=1) < 0):
        raise fail('seg_level_edges must be non-decreasing')
    b = raw['seg_bounds']
    if np.any(b[:, 0] < 0) or np.any(b[:, 1] <= b[:, 0]):
        raise fail('seg_bounds must be non-negative, non-empty intervals')
    if np.any(b[:, 1] > n_in):
        raise fail('seg_bounds exceed n_features_in')
    if not np.array_equal(raw['seg_support'], np.broadcast_to(np.arange(ws), (n_seg, ws))):
        raise fail('seg_support must be 0..word_size-1 (no ANOVA selection in this format)')
    if n_tr and (raw['train_y'].min() < 0 or raw['train_y'].max() >= H):
        raise fail('train_y out of range')
    if params['method'] == 'knn' and n_tr == 0:
        raise fail("method 'knn' needs training histograms")
    clf.classes_ = cls_arr
    clf.n_features_in_ = n_in
    clf.temperature_ = float(temp)
    clf.sfa_ = [SFASegment(int(b[s, 0]), int(b[s, 1]), raw['seg_support'][s].copy(),
                           raw['seg_edges'][s].copy(), lev[s].astype(np.float64))
                for s in range(n_seg)]
    clf.vocabulary_ = voc.astype(np.int64)
    clf.idf_ = raw['idf'].astype(np.float64)
    clf.class_tfidf_ = raw['class_tfidf'].astype(np.float64)
    clf.train_hist_ = hist
    clf.train_y_ = raw['train_y'].astype(np.int64)
    return clf
