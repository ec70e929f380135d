"""Simulator: PulseBatch contract, determinism, chunking, truth, pose reporting."""


import numpy as np
import pytest

from dmdsm_driver.rig import forward
from dmdsm_driver.scene import load_scene, scene_from_dict, scene_path
from dmdsm_driver.simulator import BLOCK, PulseBatch, Simulator


@pytest.fixture(scope='module')
def slot():
    return load_scene(scene_path('aluminum_slot'))


def test_batch_contract(slot):
    b = Simulator(slot).run()
    n, m = slot.n_points, slot.sensor.n_samples
    assert isinstance(b, PulseBatch) and len(b) == n
    assert b.voltage.shape == (n, m) and b.voltage.dtype == np.float32
    assert b.seq.dtype == np.uint64 and list(b.seq) == list(range(n))
    assert b.scan_id.dtype == np.uint32 and b.label.dtype == np.uint32
    assert b.stamp_ns.dtype == np.int64 and np.all(np.diff(b.stamp_ns) == 10_000_000)  # 100 Hz
    for name, shape in [('position', (n, 3)), ('position_cov', (n, 3, 3)), ('direction', (n, 3)),
                        ('direction_cov', (n, 3, 3)), ('encoders', (n, 4)),
                        ('surface_point', (n, 3))]:
        assert getattr(b, name).shape == shape, name
    for name in ('hit', 'tof_oa', 'tof_us', 'distance', 'in_range'):
        assert getattr(b, name).shape == (n,), name
    assert b.sample_rate == 40e6 and b.frame_id == 'base' and b.class_names == ['aluminum']
    assert np.allclose(np.linalg.norm(b.direction, axis=1), 1.0)
    assert b.hit.all() and b.in_range.all()


def test_same_seed_same_batch_other_seed_other_noise(slot):
    a = Simulator(slot).run()
    b = Simulator(slot, seed=slot.seed).run()
    c = Simulator(slot, seed=slot.seed + 1).run()
    assert np.array_equal(a.voltage, b.voltage) and np.array_equal(a.encoders, b.encoders)
    assert not np.allclose(a.voltage, c.voltage)
    assert not np.array_equal(a.encoders, c.encoders)
    # truth does not depend on the measurement noise... except via the beam wobble
    assert np.allclose(a.distance, c.distance, atol=1e-6)
    assert np.array_equal(a.label, c.label)


def test_chunks_equal_one_run_and_repeat_cyclically(slot):
    sim = Simulator(slot)
    whole = sim.pulses(0, 3 * BLOCK // 2)
    parts = PulseBatch.concat([sim.pulses(0, 100), sim.pulses(100, 200),
                               sim.pulses(300, 3 * BLOCK // 2 - 300)])
    assert np.array_equal(whole.voltage, parts.voltage)
    assert np.array_equal(whole.seq, parts.seq)
    it = list(sim.iter_chunks(0, 50, total=120))
    assert [len(x) for x in it] == [50, 50, 20]
    assert np.array_equal(PulseBatch.concat(it).voltage, whole.voltage[:120])
    n = slot.n_points
    # seq k is scan point k mod N: same truth, new noise
    assert np.array_equal(whole.scan_id[n:2 * n], whole.scan_id[:n])
    assert np.allclose(whole.distance[n:2 * n], whole.distance[:n], atol=1e-6)
    assert not np.allclose(whole.voltage[n:2 * n], whole.voltage[:n])
    assert np.array_equal(Simulator(slot).run().voltage, whole.voltage[:n])


def test_measured_pose_is_forward_of_encoders(slot):
    b = Simulator(slot).run()
    p, cp, v, cv = forward(b.encoders, slot.rig)
    assert np.array_equal(p, b.position) and np.array_equal(v, b.direction)
    assert np.array_equal(cp, b.position_cov) and np.array_equal(cv, b.direction_cov)
    # measured differs from true by about the stated stage accuracy
    err = b.position - b.true_position
    assert 2e-6 < np.sqrt(np.mean(err ** 2)) < 30e-6
    # the true surface point lies on the true beam at the true distance
    assert np.allclose(b.true_position + b.distance[:, None] * b.true_direction, b.surface_point)
    assert np.allclose(slot.distance_to_surface(b.surface_point), 0.0, atol=1e-12)


def test_truth_tofs_and_out_of_range_flag():
    d = {'seed': 5,
         'objects': [{'name': 'k', 'shape': 'box', 'center': [0, 0, 0.01],
                      'size': [0.02, 0.02, 0.02], 'material': 'steel'}],
         'scans': [{'type': 'line', 'start': [0.0, 0.0, 0.030], 'end': [0.0, 0.0, 0.036],
                    'beam': [0, 0, -1], 'points': 7}]}
    with pytest.raises(ValueError, match='stand-off'):
        scene_from_dict(d)
    sc = scene_from_dict(d, check_range=False)
    b = Simulator(sc).run()
    assert np.allclose(b.distance, np.linspace(0.010, 0.016, 7), atol=1e-6)
    assert list(b.in_range) == [True, True, True, True, False, False, False]
    assert np.allclose(b.tof_oa, b.distance / 343.0)
    assert np.allclose(b.tof_us, 2 * b.distance / 343.0)


def test_miss_has_nan_truth():
    d = {'seed': 5,
         'objects': [{'name': 'k', 'shape': 'box', 'center': [0, 0, 0.01],
                      'size': [0.02, 0.02, 0.02], 'material': 'steel'}],
         'scans': [{'type': 'line', 'start': [0.0, 0.0, 0.030], 'end': [0.05, 0.0, 0.030],
                    'beam': [0, 0, -1], 'points': 2, 'allow_miss': True}]}
    b = Simulator(scene_from_dict(d)).run()
    assert list(b.hit) == [True, False]
    assert np.isnan(b.distance[1]) and np.isnan(b.tof_oa[1]) and np.isnan(b.tof_us[1])
    assert np.isnan(b.surface_point[1]).all() and not b.in_range[1]
    assert b.label_name == ['steel', '']


def test_labels_follow_geometry():
    sc = load_scene(scene_path('water_bottle'))
    b = Simulator(sc).run()
    z = b.surface_point[:, 2]
    names = np.array(b.label_name)
    assert np.all(names[z < 0.09] == 'pet|water') and np.all(names[z > 0.09] == 'pet|air')


def test_variability_knob_scales_jitter():
    sc = load_scene(scene_path('water_bottle'))
    import dataclasses
    calm = dataclasses.replace(sc, variability=0.0)
    amp = [Simulator(s).run().us_amplitude for s in (sc, calm)]
    assert np.std(amp[0]) > 3 * np.std(amp[1])


def test_chunking_does_not_change_the_pulses():
    # Speed is measured in bench/, never asserted in a test; this checks the chunked path.
    sim = Simulator(load_scene(scene_path('multi_material_blocks')))
    whole = sim.pulses(0, 600)
    parts = [sim.pulses(k, 100) for k in range(0, 600, 100)]
    np.testing.assert_array_equal(whole.voltage, np.concatenate([p.voltage for p in parts]))
    np.testing.assert_array_equal(whole.position, np.concatenate([p.position for p in parts]))
