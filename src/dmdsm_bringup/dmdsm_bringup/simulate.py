"""`dmdsm simulate SCENE -o BAG`: RawScan + GroundTruth of a scene straight into a bag."""

from __future__ import annotations

from pathlib import Path

from dmdsm_bringup.progress import Progress
from dmdsm_common.messages import batch_to_raw, batch_to_truth
from dmdsm_driver import bag as bagmod
from dmdsm_driver.scene import Scene, scene_path
from dmdsm_driver.simulator import Simulator

CLASSES_TOPIC = bagmod.CLASSES_TOPIC
SCENE_TOPIC = bagmod.SCENE_TOPIC


def resolve_scene(arg: str) -> Path:
    """A scene file path, or the name of a shipped scene (e.g. ``water_bottle``)."""
    path = Path(arg)
    if path.suffix in ('.yaml', '.yml') or path.exists():
        return path
    return scene_path(arg)


def simulate_to_bag(scene: Scene, out: Path, seed: int | None = None,
                    chunk: int = 256, show_progress: bool = True,
                    scene_text: str | None = None) -> int:
    """Simulate every pulse of ``scene`` into a new bag at ``out``; returns the pulse count.

    Topics: /dmdsm/raw (RawScan), /dmdsm/sim/truth (GroundTruth), /dmdsm/sim/classes
    (ClassSet, latched) and, given ``scene_text``, /dmdsm/sim/scene (std_msgs/String, latched:
    the scene YAML, so that ``dmdsm process`` can measure errors against the true surface).
    Log time = trigger time.
    """
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from dmdsm_msgs.msg import ClassSet

    sim = Simulator(scene, seed=seed)
    total = scene.n_points
    with bagmod.BagWriter(out) as bag, \
            Progress(total, 'simulate', enabled=show_progress) as prog:
        bag.add_topic(bagmod.RAW_TOPIC, 'dmdsm_msgs/msg/RawScan')
        bag.add_topic(bagmod.TRUTH_TOPIC, 'dmdsm_msgs/msg/GroundTruth')
        bag.add_topic(CLASSES_TOPIC, 'dmdsm_msgs/msg/ClassSet', [bagmod.LATCHED])
        if scene_text is not None:
            bag.add_topic(SCENE_TOPIC, 'std_msgs/msg/String', [bagmod.LATCHED])
        first = True
        for batch in sim.iter_chunks(0, chunk, total):
            if first:
                classes = ClassSet(names=list(batch.class_names))
                classes.header.frame_id = batch.frame_id
                t0 = int(batch.stamp_ns[0])
                classes.header.stamp.sec, classes.header.stamp.nanosec = divmod(t0, 10**9)
                bag.write(CLASSES_TOPIC, t0, serialize_message(classes))
                if scene_text is not None:
                    bag.write(SCENE_TOPIC, t0, serialize_message(String(data=scene_text)))
                first = False
            for raw, truth in zip(batch_to_raw(batch), batch_to_truth(batch)):
                t_ns = int(raw.header.stamp.sec) * 10**9 + int(raw.header.stamp.nanosec)
                bag.write(bagmod.RAW_TOPIC, t_ns, serialize_message(raw))
                bag.write(bagmod.TRUTH_TOPIC, t_ns, serialize_message(truth))
            prog.advance(len(batch))
    return total
