"""Scene loading and validation."""

import copy

import numpy as np
import pytest
import yaml

from dmdsm_driver.scene import SCENE_NAMES, SceneError, load_scene, scene_from_dict, scene_path

BASE = {
    'frame_id': 'base',
    'sound_speed': 343.0,
    'seed': 1,
    'objects': [
        {'name': 'bottle', 'shape': 'cylinder', 'center': [0.0, 0.0, 0.0],
         'axis': [0.0, 0.0, 1.0], 'radius': 0.033, 'height': 0.20,
         'wall': {'material': 'pet', 'thickness': 0.0003},
         'fill': {'material': 'water', 'level': 0.09}},
    ],
    'scans': [
        {'type': 'line', 'start': [0.043, 0.0, 0.02], 'end': [0.043, 0.0, 0.18],
         'beam': [-1.0, 0.0, 0.0], 'points': 20},
        {'type': 'turntable', 'radius': 0.044, 'height': 0.10, 'angles_deg': [0, 180],
         'points': 20},
    ],
}

EXPECTED_N = {'aluminum_slot': 37, 'water_bottle': 20, 'coke_bottle': 43,
              'multi_material_blocks': 98, 'wire_cutter': 45, 'conditioner_bottle': 30,
              'eraser': 49}
EXPECTED_CLASSES = {'aluminum_slot': 1, 'water_bottle': 2, 'coke_bottle': 2,
                    'multi_material_blocks': 8, 'wire_cutter': 2, 'conditioner_bottle': 3,
                    'eraser': 3}


def mutate(fn):
    d = copy.deepcopy(BASE)
    fn(d)
    return d


def test_spec_example_loads():
    sc = scene_from_dict(BASE)
    assert sc.n_points == 40
    assert sc.class_names == ['pet|water', 'pet|air']  # order of first appearance, fill first
    assert sc.rig.beam == pytest.approx([-1.0, 0.0, 0.0])


@pytest.mark.parametrize('fn, words', [
    (lambda d: d['objects'][0].update(shape='sphere'), ['objects[0]', 'shape', "'sphere'"]),
    (lambda d: d['objects'][0].update(radius=-0.01), ['objects[0]', 'radius', '-0.01']),
    (lambda d: d['objects'][0]['wall'].update(material='unobtainium'),
     ['wall.material', "'unobtainium'"]),
    (lambda d: d['objects'][0].pop('height'), ['objects[0]', "'height'", 'missing']),
    (lambda d: d.pop('scans'), ["'scans'", 'missing']),
    (lambda d: d['scans'][0].update(start=[0.050, 0.0, 0.02], end=[0.050, 0.0, 0.18]),
     ['scans[0]', 'stand-off', '17.00 mm', '7-13 mm']),
    (lambda d: d['scans'][1].update(radius=0.039), ['scans[1]', 'stand-off', '6.00 mm']),
    (lambda d: d['objects'][0].update(radious=0.03), ['radious', 'unknown']),
    (lambda d: d['scans'][0].update(points=0), ['scans[0].points', '0']),
    (lambda d: d['scans'][0].update(type='spiral'), ['scans[0].type', "'spiral'"]),
    (lambda d: d.update(sensor={'noise_std': -1.0}), ['sensor.noise_std', '-1.0']),
    (lambda d: d.update(sensor={'noize': 1.0}), ['sensor', "'noize'"]),
    (lambda d: d['scans'].append({'type': 'line', 'start': [0.0, 0.043, 0.05],
                                  'end': [0.0, 0.043, 0.15], 'beam': [0.0, -1.0, 0.0],
                                  'points': 5}), ['scans[2].beam', 'mount']),
    (lambda d: d['scans'][0].update(beam=[0.0, 0.0, -1.0], start=[0.0, 0.0, 0.21],
                                    end=[0.01, 0.0, 0.21]), ['scans[1]', 'horizontal']),
    (lambda d: d['scans'][0].update(start=[0.2, 0.2, 0.02], end=[0.2, 0.2, 0.18]),
     ['scans[0] point 0', 'hits no object']),
])
def test_validation_messages(fn, words):
    with pytest.raises(SceneError) as ei:
        scene_from_dict(mutate(fn))
    msg = str(ei.value)
    for w in words:
        assert w in msg, (w, msg)


def test_scene_error_is_value_error():
    assert issubclass(SceneError, ValueError)


def test_range_check_can_be_disabled():
    d = mutate(lambda d: d['scans'][0].update(start=[0.050, 0.0, 0.02], end=[0.050, 0.0, 0.18]))
    sc = scene_from_dict(d, check_range=False)
    assert sc.n_points == 40


def test_explicit_classes_must_cover_objects():
    d = mutate(lambda d: d.update(classes=['pet|air']))
    with pytest.raises(SceneError, match='pet\\|water'):
        scene_from_dict(d)
    d = mutate(lambda d: d.update(classes=['pet|air', 'pet|water']))
    assert scene_from_dict(d).class_names == ['pet|air', 'pet|water']


def test_sensor_block_overrides_defaults():
    sc = scene_from_dict(mutate(lambda d: d.update(sensor={'noise_std': 0.002,
                                                           'gain_jitter': 0.3})))
    assert sc.sensor.noise_std == 0.002 and sc.sensor.gain_jitter == 0.3


def test_turntable_angles_range_and_list():
    sc = scene_from_dict(BASE)
    p, v, sid = sc.planned_poses()
    ring = p[sid == 1]
    assert np.allclose(np.hypot(ring[:, 0], ring[:, 1]), 0.044)
    assert np.allclose(np.rad2deg(np.arctan2(ring[-1, 1], ring[-1, 0])) % 360, 180.0)
    # the beam looks at the axis
    assert np.allclose(np.cross(v[sid == 1], ring * [1, 1, 0]), 0.0, atol=1e-12)
    d = mutate(lambda d: d['scans'][1].update(angles_deg=[0, 10, 20], points=4))
    with pytest.raises(SceneError, match='angles_deg'):
        scene_from_dict(d)


@pytest.mark.parametrize('name', SCENE_NAMES)
def test_shipped_scene(name):
    path = scene_path(name)
    sc = load_scene(path)  # validates the working range
    assert sc.n_points == EXPECTED_N[name]
    assert len(sc.class_names) == EXPECTED_CLASSES[name]
    assert isinstance(yaml.safe_load(path.read_text())['seed'], int)
    p, v, _ = sc.planned_poses()
    hits = sc.cast(p, v)
    assert hits.hit.all()
    assert np.all((hits.distance >= 0.007) & (hits.distance <= 0.013))
    # every class of the scene is actually scanned
    assert set(np.unique(hits.label)) == set(range(len(sc.class_names)))


def test_expected_class_names():
    assert load_scene(scene_path('water_bottle')).class_names == ['pet|air', 'pet|water']
    assert load_scene(scene_path('coke_bottle')).class_names == ['pet|air', 'pet|coke']
    mm = load_scene(scene_path('multi_material_blocks')).class_names
    assert len(set(mm)) == 8 and all('|' not in c for c in mm)
