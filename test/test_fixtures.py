"""The fixture bags in bags/ are exactly what `dmdsm simulate` makes of the shipped scenes."""

from pathlib import Path

import numpy as np
import pytest

from dmdsm_bringup.simulate import simulate_to_bag
from dmdsm_driver.bag import BagReader
from dmdsm_driver.scene import load_scene, scene_path

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = {  # name: scan points (SPEC §6)
    'aluminum_slot': 37, 'water_bottle': 20, 'coke_bottle': 43, 'multi_material_blocks': 98,
    'wire_cutter': 45, 'conditioner_bottle': 30, 'eraser': 49,
}


def _fields(msg, msgtype: str):
    if msgtype.endswith('RawScan'):
        return (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id, msg.seq,
                msg.scan_id, msg.sample_rate, np.asarray(msg.voltage).tobytes(),
                (msg.position.x, msg.position.y, msg.position.z),
                np.asarray(msg.position_covariance).tobytes(),
                (msg.direction.x, msg.direction.y, msg.direction.z),
                np.asarray(msg.direction_covariance).tobytes())
    if msgtype.endswith('GroundTruth'):
        sp = np.array([msg.surface_point.x, msg.surface_point.y, msg.surface_point.z])
        return (msg.seq, sp.tobytes(), msg.hit, msg.label, msg.label_name,
                np.float64(msg.tof_oa).tobytes(), np.float64(msg.tof_us).tobytes(),
                msg.in_range)
    if msgtype.endswith('String'):
        return msg.data
    return tuple(msg.names)


def test_all_fixtures_are_small():
    total = sum(f.stat().st_size for f in (ROOT / 'bags').rglob('*') if f.is_file())
    assert 0 < total < 25e6


@pytest.mark.parametrize('name', sorted(FIXTURES))
def test_fixture_regenerates_identically(name, tmp_path):
    fixture = ROOT / 'bags' / name
    assert (fixture / 'metadata.yaml').exists(), f'missing fixture bag {fixture}'
    scene = load_scene(scene_path(name))
    assert scene.n_points == FIXTURES[name]
    fresh = tmp_path / name
    simulate_to_bag(scene, fresh, show_progress=False,
                    scene_text=scene_path(name).read_text())
    with BagReader(fixture) as a, BagReader(fresh) as b:
        assert {t: i.count for t, i in a.topics.items()} == \
            {t: i.count for t, i in b.topics.items()}
        assert a.topics['/dmdsm/raw'].count == FIXTURES[name]
        for topic, info in a.topics.items():
            got = [_fields(m, info.msgtype) for m in a.decoded(topic)]
            want = [_fields(m, info.msgtype) for m in b.decoded(topic)]
            assert got == want, f'{name}: {topic} differs from a fresh simulation'


@pytest.mark.parametrize('name', sorted(FIXTURES))
def test_fixture_reads_with_mcap_and_mcap_ros2(name):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    counts: dict[str, int] = {}
    seqs = []
    with open(next((ROOT / 'bags' / name).glob('*.mcap')), 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _, msg in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == '/dmdsm/raw':
                assert schema.name == 'dmdsm_msgs/msg/RawScan'
                assert len(msg.voltage) == 4096 and msg.sample_rate == 40e6
                assert len(msg.position_covariance) == 9
                seqs.append(msg.seq)
            elif channel.topic == '/dmdsm/sim/truth':
                assert schema.name == 'dmdsm_msgs/msg/GroundTruth'
                assert isinstance(msg.label_name, str) and isinstance(msg.hit, bool)
    n = FIXTURES[name]
    assert counts == {'/dmdsm/raw': n, '/dmdsm/sim/truth': n, '/dmdsm/sim/classes': 1,
                      '/dmdsm/sim/scene': 1}
    assert seqs == list(range(n))
