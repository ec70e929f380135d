"""``pipeline.process`` (the bag written on a thread while the contour is computed) writes
what ``run`` + ``write_bag`` write, and leaves nothing behind when it fails."""

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from dmdsm_bringup import pipeline

BAGS = Path(__file__).resolve().parents[3] / 'bags'


def _messages(bag: Path) -> list[tuple[str, int, object]]:
    """(topic, log time, payload) of every message; the payload is the CDR bytes, or the
    decoded message where rclpy serialised it (its CDR padding is left uninitialised)."""
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import MarkerArray

    from dmdsm_msgs.msg import ClassSet

    decode = {'/dmdsm/msm/boundaries': MarkerArray, '/dmdsm/msm/classes': ClassSet}
    out = []
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        for _, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            cls = decode.get(channel.topic)
            out.append((channel.topic, msg.log_time,
                        deserialize_message(msg.data, cls) if cls else msg.data))
    return sorted(out, key=lambda m: (m[0], m[1]))


def test_process_writes_what_run_and_write_bag_write(tmp_path):
    bag = BAGS / 'water_bottle'
    res = pipeline.process(bag, tmp_path / 'a')
    ref = pipeline.run(bag)
    pipeline.write_bag(ref, tmp_path / 'b')
    assert res.metrics == ref.metrics
    np.testing.assert_array_equal(res.probs, ref.probs)
    a, b = _messages(tmp_path / 'a'), _messages(tmp_path / 'b')
    assert len(a) == len(b) > 40
    assert a == b


def test_a_failing_writer_thread_fails_process_and_removes_the_output(tmp_path, monkeypatch):
    def broken(*_):
        raise OSError('disk full (simulated)')

    monkeypatch.setattr(pipeline, '_write_pulses', broken)
    with pytest.raises(OSError, match='disk full'):
        pipeline.process(BAGS / 'water_bottle', tmp_path / 'out')
    assert not (tmp_path / 'out').exists()


def test_process_of_a_bag_without_rawscans_leaves_no_output(tmp_path):
    from dmdsm_driver.bag import BagWriter

    with BagWriter(tmp_path / 'empty') as w:
        w.add_topic('/dmdsm/sim/scene', 'std_msgs/msg/String')
    with pytest.raises(pipeline.PipelineError, match='no /dmdsm/raw'):
        pipeline.process(tmp_path / 'empty', tmp_path / 'out')
    assert not (tmp_path / 'out').exists()


def test_classification_thread_changes_nothing():
    bag = BAGS / 'coke_bottle'
    a, b = pipeline.run(bag), pipeline.run(bag, threads=False)
    np.testing.assert_array_equal(a.probs, b.probs)
    assert a.metrics == b.metrics
    assert a.map.rows.tobytes() == b.map.rows.tobytes()


def test_scores_only_when_asked():
    bag = BAGS / 'coke_bottle'
    full, counts = pipeline.run(bag), pipeline.run(bag, scores=False)
    assert {'tpr', 'contour_error_mm', 'classes'} <= set(full.metrics)
    assert set(counts.metrics) == {'n_pulses', 'n_rejected', 'n_unreadable', 'n_scan_points',
                                   'n_contour_points'}
    assert all(counts.metrics[k] == full.metrics[k] for k in counts.metrics)
    assert counts.map.rows.tobytes() == full.map.rows.tobytes()  # the map is still built


def _same_topics(reader, writer, drop: tuple[str, ...] = ()) -> None:
    """Add every topic of ``reader``'s bag but those of ``drop`` to ``writer``'s, with its
    type, QoS and hash."""
    for topic, info in reader.topics.items():
        if topic not in drop:
            writer.add_topic(topic, info.msgtype, info.offered_qos or None,
                             msgdef=info.msgdef, rihs01=info.rihs01)


def _rewrite(src, dst, edit, drop_topics: tuple[str, ...] = ()) -> None:
    """Copy bag ``src`` to ``dst``, each record as the list of payloads ``edit(record)``
    returns (``[record.data]``: unchanged), without the topics of ``drop_topics``."""
    from dmdsm_driver.bag import BagReader, BagWriter

    with BagReader(src) as reader, BagWriter(dst) as writer:
        _same_topics(reader, writer, drop_topics)
        for r in reader.records():
            if r.topic not in drop_topics:
                for data in edit(r):
                    writer.write(r.topic, r.t_ns, data)


def _at_raws(which: tuple[int, ...], change):
    """An ``edit`` for :func:`_rewrite`: the k-th RawScan records (1-based, k in ``which``)
    become ``change(data)`` (a list of payloads), every other record stays."""
    seen = [0]

    def edit(r) -> list[bytes]:
        if r.topic != pipeline.bagmod.RAW_TOPIC:
            return [r.data]
        seen[0] += 1
        return change(r.data) if seen[0] in which else [r.data]

    return edit


def test_a_classset_after_the_pulses_gives_the_same_results(tmp_path):
    """The bag is read in chunks and classification starts once the model is known; when the
    ClassSet that names it comes after every RawScan, the pulses wait and are classified at
    the end: the same probabilities, map and metrics as with the ClassSet first."""
    from dmdsm_driver.bag import BagReader, BagWriter

    src = BAGS / 'water_bottle'
    late = tmp_path / 'late'
    with BagReader(src) as reader, BagWriter(late) as writer:
        _same_topics(reader, writer)
        records = list(reader.records())
        t_end = max(r.t_ns for r in records) + 1
        for r in records:
            if r.topic != pipeline.CLASSES_TOPIC:
                writer.write(r.topic, r.t_ns, r.data)
        classes = [r for r in records if r.topic == pipeline.CLASSES_TOPIC]
        assert classes, 'the fixture has a ClassSet'
        for r in classes:
            writer.write(r.topic, t_end, r.data)
    with BagReader(late) as reader:
        assert [r.topic for r in reader.records()][-1] == pipeline.CLASSES_TOPIC
    a, b = pipeline.run(src, chunk=16), pipeline.run(late, chunk=16)
    assert a.msm is not None and b.msm is not None
    np.testing.assert_array_equal(a.probs, b.probs)
    assert a.map.rows.tobytes() == b.map.rows.tobytes()
    assert a.metrics == b.metrics


def test_an_unreadable_rawscan_record_is_skipped_and_counted(tmp_path):
    """A /dmdsm/raw record that is no RawScan (truncated CDR) is skipped and counted, as
    tof_node and msm_node reject it; every other result is that of the bag without it."""
    src = BAGS / 'water_bottle'
    bad = tmp_path / 'bad'
    _rewrite(src, bad, _at_raws((10,), lambda data: [data, data[:100]]))  # + a truncated copy
    a, b = pipeline.run(src), pipeline.run(bad)
    assert (a.metrics['n_unreadable'], b.metrics['n_unreadable']) == (0, 1)
    assert {k: v for k, v in a.metrics.items() if k != 'n_unreadable'} \
        == {k: v for k, v in b.metrics.items() if k != 'n_unreadable'}
    np.testing.assert_array_equal(a.probs, b.probs)
    assert a.map.rows.tobytes() == b.map.rows.tobytes()


def test_pulses_in_another_frame_are_rejected_as_fusion_node_rejects_them(tmp_path):
    """fusion_node keeps one contour in one frame (a cloud in another is rejected until a
    reset); `dmdsm process` applies the same rule, so the live graph and the offline path
    agree on a bag whose frames change: those pulses are left out, the others unchanged."""
    from rclpy.serialization import deserialize_message, serialize_message

    from dmdsm_msgs.msg import RawScan

    src = BAGS / 'water_bottle'
    moved = tmp_path / 'moved'

    def elsewhere(data: bytes) -> list[bytes]:
        msg = deserialize_message(data, RawScan)
        msg.header.frame_id = 'elsewhere'
        return [serialize_message(msg)]

    _rewrite(src, moved, _at_raws((5, 12), elsewhere))
    a, b = pipeline.run(src), pipeline.run(moved)
    assert len(a.pulses) == len(b.pulses)
    for i, (pa, pb) in enumerate(zip(a.pulses, b.pulses)):
        if i in (4, 11):
            assert pb.fused is None and pa.fused is not None
            assert "frame 'elsewhere', the contour is in frame 'base'" in pb.reason
        else:
            assert pb.reason == pa.reason
            assert pb.fused.tobytes() == pa.fused.tobytes()


def test_a_bag_without_the_scene_says_why_it_has_no_contour_errors(tmp_path):
    """Contour errors are distances to the true surface, which only the scene gives: a bag
    with truth but no /dmdsm/sim/scene (e.g. `dmdsm record OUT /dmdsm/raw /dmdsm/sim/truth`)
    says so in the metrics instead of leaving the key out silently."""
    src, bare = BAGS / 'water_bottle', tmp_path / 'bare'
    _rewrite(src, bare, lambda r: [r.data], drop_topics=(pipeline.SCENE_TOPIC,))
    with_scene, without = pipeline.run(src).metrics, pipeline.run(bare).metrics
    assert 'contour_error_mm' in with_scene and 'contour_error' not in with_scene
    assert 'contour_error_mm' not in without and pipeline.SCENE_TOPIC in without['contour_error']
    assert without['tpr'] == with_scene['tpr']  # the labels need the truth only
