"""`dmdsm train`: a model fitted from bags with GroundTruth, loadable without pickle."""

from pathlib import Path

import numpy as np

from dmdsm_bringup.cli import EXIT_USAGE, main
from dmdsm_bringup.train import labelled_pulses
from dmdsm_driver.bag import BagWriter
from dmdsm_msm.boss import BOSSClassifier
from dmdsm_msm.ensemble import BOSSEnsemble
from dmdsm_msm.model_io import load_model

BAGS = Path(__file__).resolve().parents[3] / 'bags'


def test_train_writes_a_model_with_the_bags_classes(tmp_path):
    out = tmp_path / 'wb.model.npz'
    assert main(['train', str(BAGS / 'water_bottle'), '-o', str(out)]) == 0
    model = load_model(out)
    assert list(model.class_names_) == ['pet|air', 'pet|water']
    voltage, names = labelled_pulses([BAGS / 'water_bottle'])
    proba = model.predict_proba(voltage)
    assert proba.shape == (len(names), 2)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)
    assert isinstance(model, BOSSEnsemble) and model.window_sizes == (24, 32, 48)


def test_train_windows_option(tmp_path, capsys):
    one = tmp_path / 'one.model.npz'
    assert main(['train', str(BAGS / 'water_bottle'), '-o', str(one), '--windows', '']) == 0
    assert isinstance(load_model(one), BOSSClassifier)
    assert 'one BOSS model' in capsys.readouterr().out
    two = tmp_path / 'two.model.npz'
    assert main(['train', str(BAGS / 'water_bottle'), '-o', str(two), '--windows', '16,40']) == 0
    assert load_model(two).window_sizes == (16, 40)
    assert main(['train', str(BAGS / 'water_bottle'), '-o', str(two), '--windows', 'x']) \
        == EXIT_USAGE
    assert '--windows' in capsys.readouterr().err


def test_train_refuses_a_bag_without_truth(tmp_path, capsys):
    bag = tmp_path / 'notruth'
    with BagWriter(bag) as w:
        w.add_topic('/dmdsm/raw', 'dmdsm_msgs/msg/RawScan')
    assert main(['train', str(bag), '-o', str(tmp_path / 'm.npz')]) == EXIT_USAGE
    assert '/dmdsm/sim/truth' in capsys.readouterr().err


def test_train_keeps_the_bags_class_order(tmp_path):
    """The eraser's ClassSet is not in sorted order; a model trained on its bag lists the
    classes as the bag does (as the shipped models do, so that the model found for a bag's
    classes matches it), not sorted."""
    from dmdsm_driver import bag as bagmod
    from dmdsm_driver.bag import BagReader

    with BagReader(BAGS / 'eraser') as reader:
        names = [list(m.names) for m in reader.decoded(bagmod.CLASSES_TOPIC)][0]
    assert names != sorted(names)
    out = tmp_path / 'eraser.model.npz'
    assert main(['train', str(BAGS / 'eraser'), '-o', str(out), '--windows', '']) == 0
    assert list(load_model(out).class_names_) == names
