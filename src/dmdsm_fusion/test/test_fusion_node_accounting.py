"""fusion_node in-process (its own methods, a real rclpy context, the worker stopped so the
test drives ``_process``): every message of a batch is accounted for on its own, and the
contour stays in one frame until a reset."""

from __future__ import annotations

import numpy as np
import rclpy
from std_srvs.srv import Trigger
from test_node_fusion import offline_tof, read_raws

from dmdsm_common.pointcloud import from_array
from dmdsm_fusion import fusion_node
from dmdsm_fusion.fusion_node import FusionNode
from dmdsm_tof.stage import TOF_DTYPE


def _node() -> FusionNode:
    node = FusionNode()
    node._stop.set()  # the worker and contour threads out of the way: we drive it
    node._worker.join(timeout=2.0)
    return node


def test_a_message_that_raises_costs_only_itself(monkeypatch):
    tof = offline_tof(read_raws('water_bottle')[:5])
    clouds = [from_array(rows, 'base') for rows in tof]
    poisoned = clouds[1]
    real = fusion_node.to_array

    def flaky(msg):  # an unforeseen error while decoding one message
        if msg is poisoned:
            raise RuntimeError('decoder bug')
        return real(msg)

    monkeypatch.setattr(fusion_node, 'to_array', flaky)
    with rclpy.init():
        node = _node()
        try:
            node._process([(node._object, c) for c in clouds[:4]])
            assert node.diag.get('rejected.internal_error') == 1
            assert node.diag.get('published') == 3  # the three good ones of the batch
            assert len(node.model) == 3

            def boom(*args, **kwargs):
                raise RuntimeError('fusion bug')

            # a step of the whole batch failing: one count per message it lost, not one
            monkeypatch.setattr(fusion_node, 'fuse_batch', boom)
            node._process([(node._object, c) for c in (clouds[0], clouds[2], clouds[4])])
            assert node.diag.get('rejected.internal_error') == 1 + 3
            assert node.diag.get('rejected') == 4
            assert node.diag.get('published') == 3 and len(node.model) == 3
        finally:
            node.destroy_node()


def test_the_contour_keeps_one_frame_until_a_reset():
    tof = offline_tof(read_raws('water_bottle')[:8])
    empty = np.zeros(0, TOF_DTYPE)
    with rclpy.init():
        node = _node()
        try:
            obj = node._object
            # an empty cloud (no echo) adds no point: it does not choose the frame
            node._process([(obj, from_array(empty, 'odom')), (obj, from_array(tof[0], 'base')),
                           (obj, from_array(tof[1], 'odom')), (obj, from_array(tof[2], 'base')),
                           (obj, from_array(empty, 'odom'))])
            assert node.diag.get('rejected.frame_changed') == 2
            assert node.diag.get('published') == 3 and len(node.model) == 2
            assert node._frame_id == 'base'
            node._process([(obj, from_array(tof[3], ''))])  # empty frame_id: not 'base'
            assert node.diag.get('rejected.frame_changed') == 3 and len(node.model) == 2
            node._on_reset(Trigger.Request(), Trigger.Response())
            # the frame is learned again after the reset; a message of the old object is
            # published (not frame-checked: it never joins the new contour)
            node._process([(obj, from_array(tof[4], 'base')),
                           (node._object, from_array(tof[5], 'odom')),
                           (node._object, from_array(tof[6], 'base'))])
            assert node.diag.get('rejected.frame_changed') == 4
            assert node.diag.get('published') == 5 and len(node.model) == 1
            assert node._frame_id == 'odom'
            node._on_reset(Trigger.Request(), Trigger.Response())
            node._process([(node._object, from_array(tof[7], ''))])  # '' may start a contour
            assert len(node.model) == 1 and node.diag.get('rejected') == 4
        finally:
            node.destroy_node()
