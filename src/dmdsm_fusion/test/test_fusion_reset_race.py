"""fusion_node: a message taken from DDS before a reset is fused and published, but its
point does not enter the next object's contour (the node's own methods, in-process: one
module, a real rclpy context)."""

from __future__ import annotations

import rclpy
from std_srvs.srv import Trigger
from test_node_fusion import offline_tof, read_raws

from dmdsm_common.pointcloud import from_array
from dmdsm_fusion.fusion_node import FusionNode


def test_points_taken_before_a_reset_stay_out_of_the_new_contour():
    tof = offline_tof(read_raws('water_bottle')[:6])
    clouds = [from_array(rows, 'base') for rows in tof]
    with rclpy.init():
        node = FusionNode()
        try:
            node._stop.set()  # the worker and contour threads out of the way: we drive it
            node._worker.join(timeout=2.0)
            node._process([(node._object, clouds[0]), (node._object, clouds[1])])
            assert len(node.model) == 2
            before = node._object
            node._on_reset(Trigger.Request(), Trigger.Response())
            assert len(node.model) == 0
            # queued before the reset (old object), processed after it: published, not added
            node._process([(before, clouds[2]), (node._object, clouds[3])])
            assert len(node.model) == 1
            assert node.model.snapshot()._seq[0].tolist() == [int(tof[3]['seq'][0])]
            node._process([(node._object, clouds[4])])
            assert len(node.model) == 2
            assert node.diag.get('published') == 5
        finally:
            node.destroy_node()
