"""`dmdsm simulate`: a bag of RawScan + GroundTruth, readable by rosbags and by mcap."""

from pathlib import Path

import numpy as np
import pytest

from dmdsm_bringup.cli import EXIT_USAGE, main
from dmdsm_driver.bag import BagReader
from dmdsm_driver.scene import load_scene, scene_path


def _voltages(bag: Path) -> np.ndarray:
    with BagReader(bag) as r:
        return np.stack([np.asarray(m.voltage) for m in r.decoded('/dmdsm/raw')])


def test_simulate_writes_raw_and_truth_read_by_rosbags_and_mcap(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = tmp_path / 'slot'
    assert main(['simulate', 'aluminum_slot', '-o', str(out)]) == 0
    scene = load_scene(scene_path('aluminum_slot'))
    with BagReader(out) as r:
        topics = r.topics
        assert topics['/dmdsm/raw'].count == scene.n_points
        assert topics['/dmdsm/sim/truth'].count == scene.n_points
        raws = r.decoded('/dmdsm/raw')
        truths = r.decoded('/dmdsm/sim/truth')
        classes = r.decoded('/dmdsm/sim/classes')
    assert [m.seq for m in raws] == list(range(scene.n_points))
    assert [m.seq for m in truths] == [m.seq for m in raws]
    assert all(len(m.voltage) == 4096 and m.sample_rate == 40e6 for m in raws)
    assert all(m.header.frame_id == scene.frame_id for m in raws)
    assert list(classes[0].names) == list(scene.class_names)
    for m in raws:
        d = np.array([m.direction.x, m.direction.y, m.direction.z])
        assert abs(np.linalg.norm(d) - 1.0) < 1e-9
        cov = np.asarray(m.position_covariance).reshape(3, 3)
        np.testing.assert_allclose(cov, cov.T)
        assert np.all(np.linalg.eigvalsh(cov) >= -1e-30)
    counts: dict[str, int] = {}
    with open(next(out.glob('*.mcap')), 'rb') as f:
        for _, channel, _, decoded in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == '/dmdsm/sim/truth' and decoded.hit:
                assert decoded.label_name in scene.class_names
    assert counts == {'/dmdsm/raw': scene.n_points, '/dmdsm/sim/truth': scene.n_points,
                      '/dmdsm/sim/classes': 1, '/dmdsm/sim/scene': 1}


def test_same_seed_same_bag_other_seed_other_noise(tmp_path):
    for name, seed in (('a', 5), ('b', 5), ('c', 6)):
        assert main(['simulate', 'water_bottle', '-o', str(tmp_path / name),
                     '--seed', str(seed)]) == 0
    a, b, c = (_voltages(tmp_path / n) for n in 'abc')
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_bad_scene_and_existing_output_are_usage_errors(tmp_path, capsys):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('frame_id: base\nobjects: []\n')
    assert main(['simulate', str(bad), '-o', str(tmp_path / 'x')]) == EXIT_USAGE
    assert 'error' in capsys.readouterr().err
    assert main(['simulate', 'no_such_scene', '-o', str(tmp_path / 'y')]) == EXIT_USAGE
    (tmp_path / 'z').mkdir()
    assert main(['simulate', 'water_bottle', '-o', str(tmp_path / 'z')]) == EXIT_USAGE


@pytest.mark.parametrize('verb', ['simulate', 'process', 'run', 'record', 'play', 'recover',
                                  'train', 'plot'])
def test_every_verb_has_help(verb, capsys):
    with pytest.raises(SystemExit) as info:
        main([verb, '--help'])
    assert info.value.code == 0
    assert verb in capsys.readouterr().out
