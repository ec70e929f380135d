"""QoS profiles of the dmdsm graph (SPEC §3).

Zero loss is the default: per-pulse topics are RELIABLE + KEEP_ALL (RELIABLE with KEEP_LAST
overwrites unacknowledged samples and was measured to lose 75-82 % of an unpaced burst; see
ROS2_WHEELS.md). A node's ``qos`` parameter selects ``sensor_data`` (best effort, keep last 5)
instead, for users who prefer fresh data to complete data.
"""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

QOS_CHOICES = ('reliable', 'sensor_data')


def reliable_keep_all() -> QoSProfile:
    """RELIABLE, KEEP_ALL, VOLATILE: the lossless default for per-pulse topics."""
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def latched() -> QoSProfile:
    """RELIABLE, TRANSIENT_LOCAL, KEEP_LAST 1: late joiners get the last message."""
    return QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def throttled() -> QoSProfile:
    """RELIABLE, KEEP_LAST 2: whole-state topics republished at a throttled rate (map,
    contour), where only the newest matters."""
    return QoSProfile(depth=2, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def stream_profile(name: str) -> QoSProfile:
    """Profile for a per-pulse stream by parameter value.

    Raises:
        ValueError: ``name`` is not one of QOS_CHOICES.
    """
    if name == 'reliable':
        return reliable_keep_all()
    if name == 'sensor_data':
        return qos_profile_sensor_data
    raise ValueError(f"qos must be one of {', '.join(QOS_CHOICES)}, got {name!r}")
