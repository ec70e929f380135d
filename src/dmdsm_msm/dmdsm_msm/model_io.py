"""Model files for :class:`dmdsm_msm.boss.BOSSClassifier` (format ``dmdsm-msm-boss``, v2).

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

from .boss import BOSSClassifier, SFASegment

__all__ = ['FORMAT', 'VERSION', 'ModelFormatError', 'save_model', 'load_model']

FORMAT = 'dmdsm-msm-boss'
VERSION = 2
_READABLE = (1, 2)
_MAX_HEADER = 1_000_000
_ARRAYS = ('seg_bounds', 'seg_support', 'seg_edges', 'vocabulary', 'idf', 'class_tfidf',
           'train_hist', 'train_y')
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


def save_model(path: str | os.PathLike, clf: BOSSClassifier,
               metadata: dict[str, Any] | None = None) -> None:
    """Write a fitted classifier to ``path`` (``.npz``).  Class names must be str or int."""
    if not hasattr(clf, 'vocabulary_'):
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
    params = {k: _jsonable(v) for k, v in clf.get_params().items()}
    header = {
        'format': FORMAT, 'version': VERSION, 'params': params, 'classes': names,
        'classes_kind': kind, 'class_names': cnames, 'n_segments': len(clf.sfa_),
        'temperature': float(clf.temperature_), 'n_features_in': int(clf.n_features_in_),
        'metadata': metadata or {},
    }
    arrays = {
        'header': np.array(json.dumps(header, sort_keys=True)),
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
    with open(path, 'wb') as f:
        np.savez_compressed(f, **arrays)


def _fail(path: Any, msg: str) -> ModelFormatError:
    return ModelFormatError(f'{os.fspath(path)}: {msg}')


def _check_array(path: Any, name: str, a: np.ndarray, kind: str,
                 shape: tuple[int | None, ...]) -> None:
    if a.dtype.kind != kind:
        raise _fail(path, f'array {name!r} has dtype {a.dtype}, expected kind {kind!r}')
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise _fail(path, f'array {name!r} has shape {a.shape}, expected {shape}')
    if kind == 'f' and not np.all(np.isfinite(a)):
        raise _fail(path, f'array {name!r} contains NaN or inf')


def load_model(path: str | os.PathLike) -> BOSSClassifier:
    """Read and validate a model file; raises :class:`ModelFormatError` on any defect."""
    try:
        with np.load(path, allow_pickle=False) as z:
            names = set(z.files)
            missing = {'header', *_ARRAYS} - names
            if missing:
                raise _fail(path, f'missing members {sorted(missing)}')
            raw = {k: z[k] for k in ('header', *_ARRAYS)}
            if 'seg_level_edges' in names:
                raw['seg_level_edges'] = z['seg_level_edges']
    except ModelFormatError:
        raise
    except FileNotFoundError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as e:
        raise _fail(path, f'not a readable .npz model file ({type(e).__name__}: {e})') from e
    hdr_arr = raw['header']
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
    params = hdr.get('params')
    expected = set(_PARAM_TYPES) - (set(_V2_ONLY_PARAMS) if version == 1 else set())
    if not isinstance(params, dict) or set(params) != expected:
        raise _fail(path, f'header params missing or with unknown keys (version {version})')
    if version == 1:  # v1: plain BOSS, no level symbol
        params = {**params, 'level_bins': 0}
        if 'seg_level_edges' in raw:
            raise _fail(path, "version 1 file with a 'seg_level_edges' member")
    elif 'seg_level_edges' not in raw:
        raise _fail(path, "missing members ['seg_level_edges']")
    for k, types in _PARAM_TYPES.items():
        v = params[k]
        if not isinstance(v, types) or (bool not in types and isinstance(v, bool)):
            raise _fail(path, f'param {k!r} has invalid type {type(v).__name__}')
    if params['segments'] is not None:
        segs = params['segments']
        if not all(isinstance(s, list) and len(s) == 2 and all(isinstance(i, int) for i in s)
                   for s in segs):
            raise _fail(path, 'param segments must be a list of [start, stop] integer pairs')
        params['segments'] = [tuple(s) for s in segs]
    clf = BOSSClassifier(**params)
    try:
        clf._check_params()
    except ValueError as e:
        raise _fail(path, f'invalid parameters: {e}') from e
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
    n_seg = hdr.get('n_segments')
    temp = hdr.get('temperature')
    n_in = hdr.get('n_features_in')
    if not isinstance(n_seg, int) or n_seg < 1:
        raise _fail(path, 'n_segments must be a positive integer')
    if not isinstance(temp, (int, float)) or not np.isfinite(temp) or temp <= 0:
        raise _fail(path, 'temperature must be a positive finite number')
    if not isinstance(n_in, int) or n_in < 1:
        raise _fail(path, 'n_features_in must be a positive integer')
    H, ws, nb = len(classes), params['word_size'], params['n_bins']
    nl = params['level_bins']
    lev = raw.get('seg_level_edges', np.zeros((n_seg, 0)))
    V = raw['vocabulary'].shape[0] if raw['vocabulary'].ndim == 1 else -1
    _check_array(path, 'seg_bounds', raw['seg_bounds'], 'i', (n_seg, 2))
    _check_array(path, 'seg_support', raw['seg_support'], 'i', (n_seg, ws))
    _check_array(path, 'seg_edges', raw['seg_edges'], 'f', (n_seg, ws, nb - 1))
    _check_array(path, 'seg_level_edges', lev, 'f', (n_seg, max(nl - 1, 0)))
    _check_array(path, 'vocabulary', raw['vocabulary'], 'i', (None,))
    _check_array(path, 'idf', raw['idf'], 'f', (V,))
    _check_array(path, 'class_tfidf', raw['class_tfidf'], 'f', (H, V))
    _check_array(path, 'train_hist', raw['train_hist'], 'f', (None, V))
    n_tr = raw['train_hist'].shape[0]
    _check_array(path, 'train_y', raw['train_y'], 'i', (n_tr,))
    voc = raw['vocabulary']
    if V and (np.any(np.diff(voc) <= 0) or voc[0] < 0 or voc[-1] >= n_seg * nb ** ws * max(nl, 1)):
        raise _fail(path, 'vocabulary must be sorted, unique and within the word space')
    if np.any(np.diff(raw['seg_edges'], axis=2) < 0):
        raise _fail(path, 'seg_edges must be non-decreasing')
    if np.any(np.diff(lev, axis=1) < 0):
        raise _fail(path, 'seg_level_edges must be non-decreasing')
    b = raw['seg_bounds']
    if np.any(b[:, 0] < 0) or np.any(b[:, 1] <= b[:, 0]):
        raise _fail(path, 'seg_bounds must be non-negative, non-empty intervals')
    if np.any(b[:, 1] > n_in):
        raise _fail(path, 'seg_bounds exceed n_features_in')
    if not np.array_equal(raw['seg_support'], np.broadcast_to(np.arange(ws), (n_seg, ws))):
        raise _fail(path, 'seg_support must be 0..word_size-1 (no ANOVA selection in this format)')
    if n_tr and (raw['train_y'].min() < 0 or raw['train_y'].max() >= H):
        raise _fail(path, 'train_y out of range')
    if params['method'] == 'knn' and n_tr == 0:
        raise _fail(path, "method 'knn' needs training histograms")
    clf.classes_ = cls_arr
    clf.n_features_in_ = n_in
    clf.temperature_ = float(temp)
    clf.sfa_ = [SFASegment(int(b[s, 0]), int(b[s, 1]), raw['seg_support'][s].copy(),
                           raw['seg_edges'][s].copy(), lev[s].astype(np.float64))
                for s in range(n_seg)]
    clf.vocabulary_ = voc.astype(np.int64)
    clf.idf_ = raw['idf'].astype(np.float64)
    clf.class_tfidf_ = raw['class_tfidf'].astype(np.float64)
    clf.train_hist_ = raw['train_hist'].astype(np.float64)
    clf.train_y_ = raw['train_y'].astype(np.int64)
    clf.class_names_ = list(cnames)
    clf.metadata_ = hdr.get('metadata', {})
    return clf
