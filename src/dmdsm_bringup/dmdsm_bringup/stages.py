"""``stages``: tof_node, fusion_node and msm_node composed in one process.

    ros2 run dmdsm_bringup stages [--no-msm] --ros-args --params-file FILE

The same node classes as the separate executables, with their own names (``tof_node``,
``fusion_node``, ``msm_node``), so a ROS parameter file with one section per node configures
them exactly as it configures the separate processes; messages between them still go
through rclpy and the RMW (intra-process delivery is not used, so the numbers are the same
as with separate processes). One multi-threaded executor (4 threads) spins all three, each
node keeping its own worker threads. No node's ``cpu_priority`` is applied here (a scheduling
policy is the whole process's: tof's and fusion's ``realtime`` would raise msm's map work
too, msm's ``idle`` would lower the per-pulse path); the process runs at normal priority,
fusion_node's contour child still at idle.
``dmdsm run --composed`` starts this.
"""

from __future__ import annotations

import functools
import sys

from dmdsm_common.node import run_nodes


def main(args: list[str] | None = None) -> int:
    from rclpy.utilities import remove_ros_args

    from dmdsm_fusion.fusion_node import FusionNode
    from dmdsm_tof.tof_node import ToFNode

    argv = sys.argv if args is None else args
    plain = remove_ros_args(argv)[1:]
    unknown = [a for a in plain if a != '--no-msm']
    if unknown:
        print(f'stages: unknown arguments {unknown} (only --no-msm, then --ros-args ...)',
              file=sys.stderr)
        return 2
    # a cpu_priority would be the whole process's, every node's threads included
    factories = [functools.partial(ToFNode, shares_process=True),
                 functools.partial(FusionNode, shares_process=True)]
    if '--no-msm' not in plain:
        from dmdsm_msm.msm_node import MSMNode

        factories.append(functools.partial(MSMNode, shares_process=True))
    return run_nodes(factories, 'stages', argv, threads=4)


if __name__ == '__main__':
    sys.exit(main())
