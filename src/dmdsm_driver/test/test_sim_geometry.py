"""Ray casting and surface distance against hand-computed geometry."""

import numpy as np
import pytest

from dmdsm_driver.geometry import (
    Box,
    Cylinder,
    Extrusion,
    cast_rays,
    distance_to_surface,
    rotation_from_deg,
)

MATS = ['air', 'pet', 'water', 'aluminum', 'steel']


def cast(objs, o, d, classes):
    return cast_rays(objs, np.asarray(o, float), np.asarray(d, float), MATS, classes)


def bottle():
    return Cylinder(name='b', wall='pet', wall_thickness=0.0003, fill='water', fill_level=0.09,
                    center=np.zeros(3), axis=np.array([0.0, 0.0, 1.0]), radius=0.033,
                    height=0.2)


def test_cylinder_side_hits_and_layer_stack():
    c = bottle()
    classes = c.class_labels()
    assert classes == ['pet|water', 'pet|air']
    o = [[0.043, 0.0, 0.05], [0.043, 0.0, 0.15], [0.043, 0.010, 0.05]]
    h = cast([c], o, [[-1, 0, 0]] * 3, classes)
    assert h.hit.all()
    assert h.distance[:2] == pytest.approx([0.010, 0.010], abs=1e-12)
    # off-centre chord: x = sqrt(r^2 - y^2)
    assert h.distance[2] == pytest.approx(0.043 - np.sqrt(0.033 ** 2 - 0.01 ** 2), abs=1e-12)
    assert np.allclose(h.normal[2], [np.sqrt(0.033 ** 2 - 0.01 ** 2) / 0.033, 0.01 / 0.033, 0])
    assert list(h.filled) == [True, False, True]
    assert [classes[k] for k in h.label] == ['pet|water', 'pet|air', 'pet|water']
    assert [MATS[k] for k in h.wall] == ['pet'] * 3
    assert [MATS[k] for k in h.backing] == ['water', 'air', 'water']
    assert h.thickness == pytest.approx([0.0003] * 3)


def test_cylinder_tilted_axis_and_caps():
    c = Cylinder(name='s', material='steel', center=np.array([0.0, 0.0, 0.01]),
                 axis=np.array([1.0, 0.0, 0.0]), radius=0.005, height=0.04)
    # from above onto the lateral surface of a cylinder lying along x
    h = cast([c], [[0.02, 0.0, 0.03]], [[0, 0, -1]], ['steel'])
    assert h.distance[0] == pytest.approx(0.03 - 0.015, abs=1e-12)
    assert h.thickness[0] == pytest.approx(0.01, abs=1e-12)      # chord = diameter
    # along the axis onto the end cap at x = 0.04
    h = cast([c], [[0.05, 0.001, 0.011]], [[-1, 0, 0]], ['steel'])
    assert h.distance[0] == pytest.approx(0.01, abs=1e-12)
    assert np.allclose(h.normal[0], [1, 0, 0])
    assert h.thickness[0] == pytest.approx(0.04, abs=1e-12)
    # a ray passing beside it misses
    h = cast([c], [[0.02, 0.0, 0.03], [0.02, 0.006, 0.03]], [[0, 0, -1], [0, 0, -1]], ['steel'])
    assert list(h.hit) == [True, False]
    assert np.isinf(h.distance[1]) and h.obj[1] == -1 and h.label[1] == -1


def test_box_rotated():
    R = rotation_from_deg([0.0, 0.0, 30.0])
    b = Box(name='b', material='aluminum', center=np.array([0.0, 0.0, 0.01]),
            size=np.array([0.02, 0.01, 0.02]), rotation=R)
    # ray along the box's own -x axis from 20 mm away from the centre
    ax = R[:, 0]
    o = np.array([0.0, 0.0, 0.01]) + 0.02 * ax
    h = cast([b], [o], [-ax], ['aluminum'])
    assert h.distance[0] == pytest.approx(0.01, abs=1e-12)
    assert np.allclose(h.normal[0], ax)
    assert h.thickness[0] == pytest.approx(0.02, abs=1e-12)
    # oblique ray onto the top face: distance = height / cos
    th = np.deg2rad(20.0)
    d = np.array([np.sin(th), 0.0, -np.cos(th)])
    h = cast([b], [[0.0, 0.0, 0.03]], [d], ['aluminum'])
    assert h.distance[0] == pytest.approx(0.01 / np.cos(th), abs=1e-12)
    assert np.allclose(h.normal[0], [0, 0, 1])


def test_extrusion_slot_profile():
    e = Extrusion(name='slot', material='aluminum',
                  profile=np.array([[-0.02, 0.03], [-0.005, 0.03], [-0.005, 0.026],
                                    [0.005, 0.026], [0.005, 0.03], [0.02, 0.03]]),
                  length=0.03, depth=0.02, center=np.zeros(3), rotation=np.eye(3))
    o = [[-0.01, 0.0, 0.038], [0.0, 0.0, 0.038], [0.0, 0.0, 0.038], [0.03, 0, 0.028]]
    d = [[0, 0, -1], [0, 0, -1], [1.0, 0, -1.0], [-1, 0, 0]]
    h = cast([e], o, d, ['aluminum'])
    assert h.hit.all()
    assert h.distance[0] == pytest.approx(0.008, abs=1e-12)
    assert h.distance[1] == pytest.approx(0.012, abs=1e-12)
    assert h.thickness[1] == pytest.approx(0.026 - 0.006, abs=1e-12)   # down to min z - depth
    # 45 deg ray from the slot centre: crosses x = 0.005 at z = 0.033 (above the ridge), hits
    # the top at z = 0.03 where x = 0.008
    assert h.distance[2] == pytest.approx(np.sqrt(2) * 0.008, abs=1e-12)
    # horizontal ray into the slot's right wall at z = 0.028 -> hits the outer right side x=0.02
    assert h.distance[3] == pytest.approx(0.01, abs=1e-12)
    assert np.allclose(h.normal[3], [1, 0, 0])
    # inside the slot, horizontal ray hits the slot wall at x = 0.005 from the inside
    h = cast([e], [[0.0, 0.0, 0.028]], [[1, 0, 0]], ['aluminum'])
    assert h.distance[0] == pytest.approx(0.005, abs=1e-12)
    assert np.allclose(h.normal[0], [-1, 0, 0])
    # end cap at y = +0.015
    h = cast([e], [[-0.01, 0.03, 0.02]], [[0, -1, 0]], ['aluminum'])
    assert h.distance[0] == pytest.approx(0.015, abs=1e-12)


def test_nearest_object_wins():
    a = Box(name='a', material='aluminum', center=np.array([0.0, 0.0, 0.0]),
            size=np.full(3, 0.01))
    b = Box(name='b', material='steel', center=np.array([0.0, 0.0, 0.02]),
            size=np.full(3, 0.01))
    h = cast([a, b], [[0, 0, 0.04]], [[0, 0, -1]], ['aluminum', 'steel'])
    assert h.obj[0] == 1 and h.distance[0] == pytest.approx(0.015)
    h = cast([b, a], [[0, 0, -0.04]], [[0, 0, 1]], ['steel', 'aluminum'])
    assert h.obj[0] == 1 and h.distance[0] == pytest.approx(0.035)


def test_distance_to_surface_box_and_cylinder():
    b = Box(name='b', material='aluminum', center=np.zeros(3), size=np.array([0.02, 0.02, 0.02]))
    pts = np.array([[0.0, 0.0, 0.0],      # centre: 10 mm to every face
                    [0.013, 0.0, 0.0],    # 3 mm outside a face
                    [0.013, 0.014, 0.0],  # outside an edge: hypot(3, 4) = 5 mm
                    [0.008, 0.0, 0.0]])   # inside, 2 mm from a face
    assert distance_to_surface([b], pts) == pytest.approx([0.01, 0.003, 0.005, 0.002], abs=1e-12)
    c = bottle()
    pts = np.array([[0.040, 0.0, 0.1],   # 7 mm outside the side
                    [0.030, 0.0, 0.1],   # 3 mm inside the side
                    [0.0, 0.0, 0.205],   # 5 mm above the top cap
                    [0.036, 0.0, 0.204], # outside the rim: hypot(3, 4) = 5 mm
                    [0.0, 0.0, 0.1]])    # on the axis: 33 mm to the wall (the axis is no surface)
    assert distance_to_surface([c], pts) == pytest.approx([0.007, 0.003, 0.005, 0.005, 0.033],
                                                          abs=1e-12)


def test_distance_to_surface_extrusion():
    e = Extrusion(name='slot', material='aluminum',
                  profile=np.array([[-0.02, 0.03], [-0.005, 0.03], [-0.005, 0.026],
                                    [0.005, 0.026], [0.005, 0.03], [0.02, 0.03]]),
                  length=0.03, depth=0.02, center=np.zeros(3), rotation=np.eye(3))
    pts = np.array([[-0.01, 0.0, 0.0301],    # 0.1 mm above the top
                    [0.0, 0.0, 0.0262],      # 0.2 mm above the slot floor
                    [0.0045, 0.0, 0.028],    # 0.5 mm from the slot wall
                    [0.008, 0.0, 0.033],     # above the top, nearer than the corner
                    [0.003, 0.0, 0.033],     # above the slot: corner (0.005, 0.03) is nearest
                    [-0.01, 0.02, 0.02],     # 5 mm beyond the end cap, inside the profile
                    [-0.01, 0.0, 0.02]])     # inside the solid
    # last point: top face 10 mm, side 10 mm, bottom 14 mm, end caps 15 mm, but the slot's
    # floor corner (-0.005, 0.026) is hypot(5, 6) mm away
    want = [0.0001, 0.0002, 0.0005, 0.003, np.hypot(0.002, 0.003), 0.005, np.hypot(0.005, 0.006)]
    assert distance_to_surface([e], pts) == pytest.approx(want, abs=1e-12)


def test_distance_zero_on_cast_points():
    rng = np.random.default_rng(0)
    objs = [bottle(), Box(name='k', material='steel', center=np.array([0.05, 0.05, 0.01]),
                          size=np.array([0.02, 0.01, 0.02]),
                          rotation=rotation_from_deg([10, 20, 30]))]
    o = rng.uniform(-0.1, 0.1, (500, 3)) + [0, 0, 0.1]
    d = rng.normal(size=(500, 3))
    h = cast_rays(objs, o, d, MATS, ['pet|water', 'pet|air', 'steel'])
    assert h.hit.sum() > 50
    assert np.allclose(distance_to_surface(objs, h.point[h.hit]), 0.0, atol=1e-12)
    # no surface is nearer to an outside origin than the first hit along any ray
    outside = h.hit & (distance_to_surface(objs, o) > 0)
    inside_any = np.zeros(len(o), bool)
    for ob in objs:   # origins inside an object are excluded (the caster assumes outside)
        hh = cast_rays([ob], o, -d, MATS, ['pet|water', 'pet|air', 'steel'])
        inside_any |= hh.hit & cast_rays([ob], o, d, MATS, ['pet|water', 'pet|air', 'steel']).hit
    sel = outside & ~inside_any
    assert sel.sum() > 20
    assert np.all(distance_to_surface(objs, o[sel]) <= h.distance[sel] + 1e-12)
