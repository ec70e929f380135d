"""`dmdsm train BAG... -o MODEL`: fit the BOSS classifier from bags with GroundTruth labels."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dmdsm_common.messages import raw_to_arrays
from dmdsm_driver import bag as bagmod


def labelled_pulses(bags: list[Path], progress: Any = None,
                    class_sets: list[list[str]] | None = None) -> tuple[np.ndarray, list[str]]:
    """Voltages (n, M) and true class names of every RawScan with a hit in its GroundTruth;
    each bag's ClassSet (/dmdsm/sim/classes, if it has one) is appended to ``class_sets``.

    Raises:
        ValueError: a bag without GroundTruth, or no labelled pulse at all.
    """
    voltages, names = [], []
    for path in bags:
        with bagmod.BagReader(path) as reader:
            if bagmod.TRUTH_TOPIC not in reader.topics:
                raise ValueError(f'{path} has no {bagmod.TRUTH_TOPIC}: cannot label its pulses')
            if class_sets is not None and (names_of_bag := reader.class_names()) is not None:
                class_sets.append(names_of_bag)
            truth = {int(m.seq): m for m in reader.decoded(bagmod.TRUTH_TOPIC)}
            raws = [m for m in reader.decoded(bagmod.RAW_TOPIC)
                    if int(m.seq) in truth and truth[int(m.seq)].hit]
        if raws:
            voltages.append(raw_to_arrays(raws).voltage)
            names += [truth[int(m.seq)].label_name for m in raws]
        if progress is not None:
            progress(1)
    if not names:
        raise ValueError('no labelled pulse (GroundTruth with hit) in the bags')
    lengths = {v.shape[1] for v in voltages}
    if len(lengths) > 1:
        raise ValueError(f'bags have different sample counts {sorted(lengths)}')
    return np.concatenate(voltages), names


def train_from_bags(bags: list[Path], out: Path, params: dict[str, Any] | None = None,
                    window_sizes: tuple[int, ...] | None = None) -> tuple[Any, int]:
    """Fit on the labelled pulses of ``bags`` and save the model to ``out``.

    ``params``: overrides of ``dmdsm_msm.train.DEFAULT_PARAMS``; ``window_sizes``: the BOSS
    ensemble's windows (None: ``ENSEMBLE_WINDOWS``, as the shipped models; empty: one model).
    Class order: the bags' ClassSet (less the classes no pulse shows) when they all carry the
    same one holding every label (as
    the shipped models, trained on scenes: a model found for a bag's classes by
    ``model_for_classes`` must list them in that order), else the sorted class names;
    returns (model, pulses).
    """
    from dmdsm_bringup.progress import Progress
    from dmdsm_msm.model_io import save_model
    from dmdsm_msm.train import ENSEMBLE_WINDOWS, fit_classifier

    class_sets: list[list[str]] = []
    with Progress(len(bags), 'read bags') as prog:
        voltage, names = labelled_pulses(bags, prog.advance, class_sets)
    same = len(class_sets) == len(bags) and all(c == class_sets[0] for c in class_sets)
    seen = set(names)  # a class no pulse of the bags shows cannot be trained: left out
    classes = ([c for c in class_sets[0] if c in seen] if same and seen <= set(class_sets[0])
               else sorted(seen))
    index = {n: i for i, n in enumerate(classes)}
    y = np.array([index[n] for n in names], dtype=np.int64)
    windows = ENSEMBLE_WINDOWS if window_sizes is None else tuple(window_sizes)
    clf = fit_classifier(voltage, y, classes, params, windows)
    save_model(out, clf, metadata={'training_bags': [str(b) for b in bags],
                                   'n_train': int(y.size), 'window_sizes': list(windows)})
    return clf, int(y.size)
