"""BOSS (Bag-Of-SFA-Symbols, Schaefer 2015) classifier with calibrated probabilities.

Pipeline per pulse (a voltage time series o_i, M samples [V], sample 0 = laser trigger):

1. *view* of the series: one or more sample ``segments`` ``(start, stop)`` in raw samples
   (e.g. the OA window 800-1600 and the US window 1630-3100 at f_s = 40 MHz; None = whole
   series), each optionally z-normalised, then either its log-magnitude spectrum
   (``spectrum``) or its envelope (|analytic signal|, ``envelope``) or the raw samples, then
   block-mean decimation by ``decimate``.  Each segment gets its own SFA quantiser and its
   own word space, so OA words and US words never mix.
2. sliding windows of ``window_size`` samples every ``window_step``
   (``np.lib.stride_tricks.sliding_window_view``), optional mean removal per window
   (``norm_mean``) and division by the window's std (``norm_std``).
3. SFA: batched ``np.fft.rfft`` of every window; coefficients laid out as pyts does
   ``[Re0, Re1, Im1, Re2, Im2, ...]`` (Im0 is always 0 and dropped; ``drop_sum`` drops Re0);
   the first ``word_size`` of them (``word_size / 2`` complex coefficients) are kept.
4. MCB (multiple coefficient binning) learned on the training windows: per coefficient,
   ``n_bins - 1`` edges at equi-depth quantiles (``np.percentile``, linear interpolation);
   symbol = number of edges strictly below the value (pyts' ``np.digitize(right=True)``).
5. a word is the integer ``sum_j symbol_j * n_bins**(word_size-1-j)`` (+ segment offset);
   with ``level_bins`` > 0 (an extension, off by default) the word also carries a quantised
   per-window level symbol, ``word * level_bins + level`` (MCB's equi-depth quantiles put
   every strong window into the top bin of Re0, so absolute levels are otherwise lost);
   numerosity reduction keeps one word per run of identical consecutive words.
6. histogram of words over the vocabulary seen in training (unknown words are dropped).

Classification (``method``):

* ``'bossvs'`` (default; BOSS VS, Schaefer 2016): one tf-idf vector per class (sublinear tf,
  idf = ln(H / df) + 1, as pyts' ``BOSSVS``), cosine similarity of the query's sublinear tf.
  Probabilities: ``softmax(cos / T)`` with the temperature T fitted by minimising the
  out-of-fold log loss (stratified ``cv`` folds on the training set; BOSS VS refitted on each
  training fold).  If a class has fewer than 2 training series T falls back to ``0.05``.
* ``'knn'`` (BOSS, 1-NN style): BOSS distance (asymmetric: sum over the query's non-zero
  words of squared count differences) to every training histogram; the ``n_neighbors``
  nearest vote, probabilities ``(votes_h + alpha) / (k + H * alpha)`` (Laplace smoothing).

Floor: every probability is mixed with the uniform distribution,
``p <- (1 - prob_floor) * p + prob_floor / H``, so no entry is below ``prob_floor / H`` and the
KL term of MBS (paper eq. 10) stays finite.  Rows still sum to 1.

Nothing here imports pyts (the reference implementation) or rclpy.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.optimize import minimize_scalar
from scipy.signal import hilbert
from scipy.special import log_softmax, softmax
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.model_selection import StratifiedKFold
from sklearn.utils.validation import check_is_fitted

__all__ = ['SFASegment', 'BOSSClassifier', 'sfa_coefficients', 'boss_distance']

_FALLBACK_TEMPERATURE = 0.05
_CHUNK_ELEMENTS = 2_000_000  # window samples per rfft batch (bounds memory)
_LUT_MAX = 1 << 22  # largest word space given a code -> column table (32 MB)


@dataclass
class SFASegment:
    """Fitted SFA state of one segment of the (decimated) series.

    start, stop: slice of the *preprocessed* series (after decimation) [samples].
    support: indices of the kept DFT coefficients in the pyts layout, shape (word_size,).
    bin_edges: MCB edges, shape (word_size, n_bins - 1), non-decreasing along axis 1.
    level_edges: edges of the per-window level symbol, shape (level_bins - 1,),
        non-decreasing (empty without a level symbol).
    """

    start: int
    stop: int
    support: np.ndarray
    bin_edges: np.ndarray
    level_edges: np.ndarray = field(default_factory=lambda: np.zeros(0))


@functools.lru_cache(maxsize=32)
def _dft_basis(w: int, n_coefs: int, drop_sum: bool) -> np.ndarray:
    """(w, n_coefs) real matrix: ``windows @ basis`` is the pyts-layout rfft of the windows."""
    first = 1 if drop_sum else 0
    n_complex = (n_coefs + first + 2) // 2 + 1
    ang = 2.0 * np.pi * np.outer(np.arange(w), np.arange(n_complex)) / w
    lay = np.empty((w, 2 * n_complex))
    lay[:, 0::2] = np.cos(ang)
    lay[:, 1::2] = -np.sin(ang)
    lay = np.delete(lay, 1, axis=-1)  # Im0
    basis = np.ascontiguousarray(lay[:, first:first + n_coefs])
    basis.setflags(write=False)
    return basis


def sfa_coefficients(
    windows: np.ndarray, n_coefs: int, drop_sum: bool, norm_mean: bool, norm_std: bool
) -> np.ndarray:
    """DFT coefficients of windows (..., w) in pyts layout, shape (..., n_coefs).

    Layout ``[Re0, Re1, Im1, Re2, Im2, ...]`` (``drop_sum`` removes Re0).  Units: those of the
    input (V for raw pulses); unnormalised ``np.fft.rfft`` convention. Computed as a product
    with the few DFT basis vectors needed (a BOSS word uses 2-4 of a window's coefficients;
    an FFT of every window computes them all): equal to the rfft to rounding (~1e-15).
    """
    x = np.asarray(windows, dtype=np.float64)
    if norm_mean:
        x = x - x.mean(axis=-1, keepdims=True)
    if norm_std:
        sd = x.std(axis=-1, keepdims=True)
        x = x / np.where(sd > 0, sd, 1.0)
    return x @ _dft_basis(x.shape[-1], int(n_coefs), bool(drop_sum))


class _TrainTerms:
    """The training histograms t (n_train, V) as R = [t*t - 2t ; -2 t]^T (2V, n_train), CSR:
    the BOSS distance is then one sparse-sparse product.  A training series holds a few
    percent of the vocabulary, so R keeps only those non-zeros (~2 MB for a shipped member)."""

    def __init__(self, train: np.ndarray) -> None:
        t = sparse.csr_matrix(np.asarray(train, dtype=np.float64))
        once = t.multiply(t) - 2.0 * t  # a query word counted once; 0 where t = 2
        once.eliminate_zeros()
        self.r = sparse.vstack([once.T, -2.0 * t.T], format='csr')


def boss_distance(query: np.ndarray | sparse.spmatrix, train: np.ndarray,
                  terms: _TrainTerms | None = None) -> np.ndarray:
    """BOSS distance matrix (n_query, n_train): sum over words with query count > 0 of (q-t)^2.

    ``sum_w q_w^2 + sum_{w: q_w > 0} (t_w^2 - 2 q_w t_w)``, and with m = mask(q) (1 where
    q_w > 0) ``t_w^2 - 2 q_w t_w = (t_w^2 - 2 t_w) - 2 (q_w - 1) t_w``: the distance is
    ``|q|^2 + [m | q - m] @ R`` (:class:`_TrainTerms`), all sparse (a pulse uses a few hundred
    of thousands of words, ~96 % of them once, so q - m is nearly empty): the cost is the
    number of (query word, training series holding it) pairs.  Histograms are word counts:
    every product and partial sum is an integer far below 2^53, exact in float64 in any
    summation order, so the result is exact. ``terms``: ``_TrainTerms(train)``, made once
    per model.
    """
    q = sparse.csr_matrix(query, dtype=np.float64, copy=True)  # never touch the caller's
    q.eliminate_zeros()
    terms = _TrainTerms(train) if terms is None else terms
    mask = sparse.csr_matrix((np.ones_like(q.data), q.indices, q.indptr), shape=q.shape)
    extra = sparse.csr_matrix((q.data - 1.0, q.indices.copy(), q.indptr.copy()), shape=q.shape)
    extra.eliminate_zeros()  # compacts its own index arrays (not mask's)
    qq = np.asarray(q.multiply(q).sum(axis=1)).ravel()
    s = (sparse.hstack([mask, extra], format='csr') @ terms.r).toarray()
    return np.maximum(qq[:, None] + s, 0.0)


class BOSSClassifier(ClassifierMixin, BaseEstimator):
    """BOSS / BOSS VS classifier of pulse voltage series with an honest ``predict_proba``.

    Parameters
    ----------
    word_size: number of real DFT coefficients per word (l; l/2 complex coefficients).
    n_bins: alphabet size (symbols per coefficient), 2..26.
    window_size, window_step: sliding window length and hop [samples after decimation].
    norm_mean, norm_std: per-window mean removal / std normalisation before the DFT.
    drop_sum: drop the DC coefficient Re0.
    numerosity_reduction: count a run of identical consecutive words once.
    segments: list of ``(start, stop)`` in raw samples, or None for the whole series.
    decimate: block-mean decimation factor (>= 1) applied after the optional envelope.
    envelope: use |hilbert(o_i)| instead of o_i.
    znorm: z-normalise each segment (zero mean, unit std) before anything else.
    spectrum: the series seen by BOSS is the log-magnitude spectrum of the (z-normalised)
        segment, ``log(|rfft(seg, n_fft)|[:n_freq] + 1e-3)`` (frequency resolution
        f_s / n_fft), instead of the time series; ``decimate`` then averages adjacent bins.
    method: ``'bossvs'`` or ``'knn'``.
    n_neighbors, alpha: kNN vote size and Laplace smoothing (``'knn'`` only).
    cv: folds used to fit the softmax temperature (``'bossvs'`` only).
    prob_floor: mixing weight with the uniform distribution (min probability prob_floor / H).
    level_bins: 0 (plain BOSS) or the alphabet size of a per-window level symbol appended to
        every SFA word: the window's mean (log-spectrum view: its mean log-magnitude) or
        log RMS (other views), quantised with ``level_bins - 1`` equi-depth edges learnt on
        the training windows of the segment.  Word = ``sfa_word * level_bins + level``.
    """

    def __init__(
        self,
        word_size: int = 4,
        n_bins: int = 4,
        window_size: int = 10,
        window_step: int = 1,
        norm_mean: bool = False,
        norm_std: bool = False,
        drop_sum: bool = False,
        numerosity_reduction: bool = True,
        segments: list[tuple[int, int]] | None = None,
        decimate: int = 1,
        envelope: bool = False,
        znorm: bool = False,
        spectrum: bool = False,
        n_fft: int = 2048,
        n_freq: int = 320,
        method: str = 'bossvs',
        n_neighbors: int = 1,
        alpha: float = 1.0,
        cv: int = 3,
        prob_floor: float = 1e-3,
        level_bins: int = 0,
    ) -> None:
        self.word_size = word_size
        self.n_bins = n_bins
        self.window_size = window_size
        self.window_step = window_step
        self.norm_mean = norm_mean
        self.norm_std = norm_std
        self.drop_sum = drop_sum
        self.numerosity_reduction = numerosity_reduction
        self.segments = segments
        self.decimate = decimate
        self.envelope = envelope
        self.znorm = znorm
        self.spectrum = spectrum
        self.n_fft = n_fft
        self.n_freq = n_freq
        self.method = method
        self.n_neighbors = n_neighbors
        self.alpha = alpha
        self.cv = cv
        self.prob_floor = prob_floor
        self.level_bins = level_bins

    # ------------------------------------------------------------------ checks
    def _check_params(self) -> None:
        if not 2 <= int(self.n_bins) <= 26:
            raise ValueError(f"n_bins must be in 2..26, got {self.n_bins}")
        if int(self.word_size) < 1:
            raise ValueError(f"word_size must be >= 1, got {self.word_size}")
        if int(self.window_size) < int(self.word_size) + int(bool(self.drop_sum)):
            raise ValueError("window_size must be >= word_size (+1 with drop_sum)")
        if int(self.window_step) < 1 or int(self.decimate) < 1:
            raise ValueError("window_step and decimate must be >= 1")
        if int(self.level_bins) != 0 and not 2 <= int(self.level_bins) <= 26:
            raise ValueError(f"level_bins must be 0 (off) or in 2..26, got {self.level_bins}")
        if self.method not in ('bossvs', 'knn'):
            raise ValueError(f"method must be 'bossvs' or 'knn', got {self.method!r}")
        if not 0.0 <= float(self.prob_floor) < 1.0:
            raise ValueError("prob_floor must be in [0, 1)")
        if (float(self.n_bins) ** float(self.word_size) * max(1, int(self.level_bins)) * 64
                > 2.0 ** 62):
            raise ValueError("n_bins ** word_size too large for int64 word codes")

    # -------------------------------------------------------------- transform
    def _as_2d(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2:
            raise ValueError(f"X must be 2-D (n_series, n_samples), got shape {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("X contains NaN or inf")
        return X

    def _bounds(self, n_samples: int) -> list[tuple[int, int]]:
        """Raw-sample segment bounds."""
        if self.segments is None:
            return [(0, n_samples)]
        out = []
        for a, b in self.segments:
            a, b = int(a), int(b)
            if not 0 <= a < b:
                raise ValueError(f"bad segment ({a}, {b})")
            if b > n_samples:
                raise ValueError(f"series too short: segment needs {b} samples, got {n_samples}")
            out.append((a, b))
        return out

    def _views(self, X: np.ndarray, bounds: list[tuple[int, int]] | None = None
               ) -> list[np.ndarray]:
        """The series BOSS sees, one (n, L) array per segment (see class doc)."""
        X = self._as_2d(X)
        if bounds is None:
            bounds = self._bounds(X.shape[1])
        views = []
        q = int(self.decimate)
        for a, b in bounds:
            if b > X.shape[1]:
                raise ValueError(f"series too short: segment needs {b} samples, got {X.shape[1]}")
            v = X[:, a:b]
            if self.znorm:
                sd = v.std(axis=1, keepdims=True)
                v = (v - v.mean(axis=1, keepdims=True)) / np.where(sd > 0, sd, 1.0)
            if self.spectrum:
                v = np.log(np.abs(np.fft.rfft(v, n=int(self.n_fft), axis=1))[:, :int(self.n_freq)]
                           + 1e-3)
            elif self.envelope:
                v = np.abs(hilbert(v, axis=1))
            if q > 1:
                m = v.shape[1] // q
                v = v[:, :m * q].reshape(v.shape[0], m, q).mean(axis=2)
            if v.shape[1] < int(self.window_size):
                raise ValueError(
                    f"segment ({a}, {b}) gives a series of {v.shape[1]} points, shorter than "
                    f"window_size {self.window_size}")
            views.append(v)
        return views

    def _coefficients(self, Xs: np.ndarray) -> np.ndarray:
        """(n, n_windows, word_size) SFA coefficients of one segment, chunked over series."""
        w, step = int(self.window_size), int(self.window_step)
        n = Xs.shape[0]
        n_win = (Xs.shape[1] - w) // step + 1
        out = np.empty((n, n_win, int(self.word_size)))
        per = max(1, _CHUNK_ELEMENTS // max(1, n_win * w))
        for i in range(0, n, per):
            view = np.lib.stride_tricks.sliding_window_view(Xs[i:i + per], w, axis=1)[:, ::step]
            out[i:i + per] = sfa_coefficients(
                view, int(self.word_size), bool(self.drop_sum), bool(self.norm_mean),
                bool(self.norm_std))
        return out

    def _levels(self, Xs: np.ndarray) -> np.ndarray:
        """(n, n_windows) level of every window: its mean for a log-spectrum view (the mean
        log-magnitude), else its log RMS (the window's log-energy / 2)."""
        w, step = int(self.window_size), int(self.window_step)
        x = Xs if self.spectrum else Xs * Xs
        c = np.concatenate([np.zeros((x.shape[0], 1)), np.cumsum(x, axis=1)], axis=1)
        m = ((c[:, w:] - c[:, :-w]) / w)[:, ::step]
        return m if self.spectrum else 0.5 * np.log(m + 1e-30)

    def _word_space(self) -> int:
        """Number of word codes per segment."""
        return int(self.n_bins) ** int(self.word_size) * max(1, int(self.level_bins))

    def _words(self, coefs: np.ndarray, seg: SFASegment, seg_index: int,
               levels: np.ndarray | None = None) -> np.ndarray:
        # symbol = number of edges strictly below the value (np.digitize right=True); the word
        # is accumulated edge by edge (integers: the same codes as summing a 4-D comparison,
        # without the temporary)
        base = int(self.n_bins)
        powers = base ** np.arange(int(self.word_size) - 1, -1, -1, dtype=np.int64)
        words = np.zeros(coefs.shape[:-1], dtype=np.int64)
        for j, power in enumerate(powers.tolist()):
            c = coefs[..., j]
            for edge in seg.bin_edges[j].tolist():
                words += (c > edge) * power
        if int(self.level_bins):
            lsym = (levels[..., None] > seg.level_edges[None, None]).sum(axis=-1)
            words = words * int(self.level_bins) + lsym.astype(np.int64)
        return words + seg_index * self._word_space()

    def _fit_sfa(self, views: list[np.ndarray], bounds: list[tuple[int, int]]
                 ) -> list[SFASegment]:
        segs = []
        nb = int(self.n_bins)
        for (a, b), v in zip(bounds, views):
            c3 = self._coefficients(v)
            edges = self._quantile_edges(c3.reshape(-1, int(self.word_size)), nb)
            lev = np.zeros(0)
            if int(self.level_bins):
                lev = self._quantile_edges(self._levels(v).reshape(-1, 1),
                                           int(self.level_bins))[0]
            segs.append(SFASegment(a, b, np.arange(int(self.word_size)),
                                   np.ascontiguousarray(edges, dtype=np.float64),
                                   np.ascontiguousarray(lev, dtype=np.float64)))
        return segs

    @staticmethod
    def _quantile_edges(vals: np.ndarray, nb: int) -> np.ndarray:
        """MCB edges (n_features, nb - 1): equi-depth quantiles of vals (n_values, n_features)."""
        return np.percentile(vals, np.linspace(0, 100, nb + 1)[1:-1], axis=0).T

    def _word_matrix(self, views: list[np.ndarray]) -> list[np.ndarray]:
        """Per segment, word codes (n, n_windows) int64 with -1 for numerosity-removed words."""
        out = []
        for s, (seg, v) in enumerate(zip(self.sfa_, views)):
            lev = self._levels(v) if int(self.level_bins) else None
            words = self._words(self._coefficients(v), seg, s, lev)
            if self.numerosity_reduction:
                dup = np.zeros(words.shape, dtype=bool)
                dup[:, 1:] = words[:, 1:] == words[:, :-1]
                words = np.where(dup, -1, words)
            out.append(words)
        return out

    def _sparse_histograms(self, views: list[np.ndarray]) -> sparse.csr_matrix:
        """Word counts (n_series, n_vocabulary) as CSR (a row's columns sorted and unique).

        Word codes go to vocabulary columns through a lookup table over the whole word space
        (``S * n_bins**l * max(level_bins, 1)`` entries, 8 192 for a shipped view, made once
        per fitted vocabulary; above ``_LUT_MAX`` a binary search); codes outside the
        vocabulary and removed words (-1) are dropped.
        """
        words = np.concatenate(self._word_matrix(views), axis=1)
        vocab = self.vocabulary_
        n, v = words.shape[0], vocab.size
        if len(self.sfa_) * self._word_space() <= _LUT_MAX:
            col = self._vocabulary_lut()[words]  # -1 indexes the last slot, which holds -1
        else:  # a word space too large for a table: binary search in the sorted vocabulary
            col = np.searchsorted(vocab, words)
            colc = np.minimum(col, max(v - 1, 0))
            col = np.where((words >= 0) & (v > 0) & (vocab[colc] == words if v else False),
                           colc, -1)
        keys = (np.arange(n, dtype=np.int64)[:, None] * max(v, 1) + col)[col >= 0]
        uniq, counts = np.unique(keys, return_counts=True)
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(uniq // max(v, 1), minlength=n), out=indptr[1:])
        return sparse.csr_matrix((counts.astype(np.float64), uniq % max(v, 1), indptr),
                                 shape=(n, v))

    def _vocabulary_lut(self) -> np.ndarray:
        """int64 (word space + 1,): code -> vocabulary column, -1 where not in it."""
        cache = getattr(self, '_lut_cache', None)
        if cache is None or cache[0] is not self.vocabulary_:
            lut = np.full(len(self.sfa_) * self._word_space() + 1, -1, dtype=np.int64)
            lut[self.vocabulary_] = np.arange(self.vocabulary_.size)
            cache = (self.vocabulary_, lut)
            self._lut_cache = cache
        return cache[1]

    def _histograms(self, views: list[np.ndarray]) -> np.ndarray:
        return self._sparse_histograms(views).toarray()

    def _knn_distance(self, views: list[np.ndarray]) -> np.ndarray:
        """BOSS distances (n, n_train) of the series to the training histograms."""
        cache = getattr(self, '_terms_cache', None)
        if cache is None or cache[0] is not self.train_hist_:
            cache = (self.train_hist_, _TrainTerms(self.train_hist_))
            self._terms_cache = cache
        return boss_distance(self._sparse_histograms(views), self.train_hist_, cache[1])

    def transform(self, X: np.ndarray) -> np.ndarray:
        """Bag-of-words histograms (n_series, n_vocabulary) [word counts]."""
        check_is_fitted(self, 'vocabulary_')
        return self._histograms(self._fitted_views(X))

    def _fitted_views(self, X: np.ndarray) -> list[np.ndarray]:
        X = self._as_2d(X)
        if X.shape[1] != self.n_features_in_:
            raise ValueError(f"X has {X.shape[1]} samples per series, the model was fitted on "
                             f"{self.n_features_in_}")
        return self._views(X, [(s.start, s.stop) for s in self.sfa_])

    # --------------------------------------------------------------------- fit
    def fit(self, X: np.ndarray, y: np.ndarray) -> BOSSClassifier:
        """Fit on voltage series X (n_series, M) [V] and labels y (n_series,)."""
        self._check_params()
        y = np.asarray(y)
        X = self._as_2d(X)
        if y.shape != (X.shape[0],):
            raise ValueError(f"y must have shape ({X.shape[0]},), got {y.shape}")
        self.classes_, y_ind = np.unique(y, return_inverse=True)
        self.n_features_in_ = X.shape[1]
        bounds = self._bounds(X.shape[1])
        views = self._views(X, bounds)
        self._fit_core(views, bounds, y_ind)
        self.temperature_ = _FALLBACK_TEMPERATURE
        if self.method == 'bossvs':
            self.temperature_ = self._fit_temperature(views, bounds, y_ind)
        return self

    def _fit_core(self, views: list[np.ndarray], bounds: list[tuple[int, int]],
                  y_ind: np.ndarray) -> None:
        self.sfa_ = self._fit_sfa(views, bounds)
        words = np.concatenate(self._word_matrix(views), axis=1)
        self.vocabulary_ = np.unique(words[words >= 0]).astype(np.int64)
        hist = self._histograms(views)
        n_cls = self.classes_.size
        if self.method == 'bossvs':
            tf = np.zeros((n_cls, hist.shape[1]))
            np.add.at(tf, y_ind, hist)
            df = (tf > 0).sum(axis=0)
            self.idf_ = np.log(n_cls / np.maximum(df, 1)) + 1.0
            self.class_tfidf_ = _sublinear(tf) * self.idf_
            self.train_hist_ = np.zeros((0, hist.shape[1]))
            self.train_y_ = np.zeros(0, dtype=np.int64)
        else:
            self.idf_ = np.ones(hist.shape[1])
            self.class_tfidf_ = np.zeros((n_cls, hist.shape[1]))
            self.train_hist_ = hist
            self.train_y_ = y_ind.astype(np.int64)

    def _fit_temperature(self, views: list[np.ndarray], bounds: list[tuple[int, int]],
                         y_ind: np.ndarray) -> float:
        counts = np.bincount(y_ind, minlength=self.classes_.size)
        n_splits = int(min(int(self.cv), counts.min()))
        if self.classes_.size < 2 or n_splits < 2:
            return _FALLBACK_TEMPERATURE
        state = (self.sfa_, self.vocabulary_, self.idf_, self.class_tfidf_,
                 self.train_hist_, self.train_y_)
        cos = np.zeros((y_ind.size, self.classes_.size))
        folds = StratifiedKFold(n_splits, shuffle=True, random_state=0)
        for tr, te in folds.split(np.zeros(y_ind.size), y_ind):
            self._fit_core([v[tr] for v in views], bounds, y_ind[tr])
            cos[te] = self._similarity([v[te] for v in views])
        (self.sfa_, self.vocabulary_, self.idf_, self.class_tfidf_,
         self.train_hist_, self.train_y_) = state

        def nll(log_t: float) -> float:
            lp = log_softmax(cos / np.exp(log_t), axis=1)
            return float(-lp[np.arange(y_ind.size), y_ind].mean())

        res = minimize_scalar(nll, bounds=(np.log(1e-3), np.log(10.0)), method='bounded')
        return float(np.exp(res.x))

    # ----------------------------------------------------------------- predict
    def _similarity(self, views: list[np.ndarray]) -> np.ndarray:
        q = _sublinear(self._histograms(views))
        qn = np.linalg.norm(q, axis=1, keepdims=True)
        cn = np.linalg.norm(self.class_tfidf_, axis=1, keepdims=True)
        return (q @ self.class_tfidf_.T) / np.maximum(qn * cn.T, 1e-300)

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        """BOSS VS: cosine similarity to each class (n, H); kNN: minus the BOSS distance to
        the nearest training series of each class (n, H)."""
        check_is_fitted(self, 'vocabulary_')
        views = self._fitted_views(X)
        if self.method == 'bossvs':
            return self._similarity(views)
        d = self._knn_distance(views)
        out = np.full((d.shape[0], self.classes_.size), -np.inf)
        for h in range(self.classes_.size):
            sel = self.train_y_ == h
            if sel.any():
                out[:, h] = -d[:, sel].min(axis=1)
        return out

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Multinomial a_i over classes_ (n, H): rows sum to 1, entries >= prob_floor / H."""
        check_is_fitted(self, 'vocabulary_')
        return self._proba_views(self._fitted_views(X))

    def _proba_views(self, views: list[np.ndarray]) -> np.ndarray:
        """:meth:`predict_proba` of series already turned into views (``_fitted_views``)."""
        n_cls = self.classes_.size
        n = views[0].shape[0]
        if n_cls == 1:
            return np.ones((n, 1))
        if self.method == 'bossvs':
            p = softmax(self._similarity(views) / self.temperature_, axis=1)
        else:
            d = self._knn_distance(views)
            k = int(min(self.n_neighbors, d.shape[1]))
            votes = _knn_votes(d, self.train_y_, k, n_cls)
            a = float(self.alpha)
            p = (votes + a) / (k + n_cls * a)
        f = float(self.prob_floor)
        return (1.0 - f) * p + f / n_cls

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Class of maximum probability (ties -> lowest class index)."""
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]


def _knn_votes(d: np.ndarray, train_y: np.ndarray, k: int, n_cls: int) -> np.ndarray:
    """Votes (n, n_cls) of the k nearest training series of each row of ``d`` (n, n_train),
    ties at the k-th distance broken by training index (the first k of a stable argsort),
    from a partition instead of a full sort."""
    kth = np.partition(d, k - 1, axis=1)[:, k - 1:k]
    less = d < kth
    tie = d == kth
    need = k - less.sum(axis=1, keepdims=True)
    chosen = less | (tie & (np.cumsum(tie, axis=1) <= need))
    onehot = np.zeros((train_y.size, n_cls))
    onehot[np.arange(train_y.size), train_y] = 1.0
    return chosen.astype(np.float64) @ onehot


def _sublinear(tf: np.ndarray) -> np.ndarray:
    out = np.zeros_like(tf, dtype=np.float64)
    pos = tf > 0
    out[pos] = 1.0 + np.log(tf[pos])
    return out
