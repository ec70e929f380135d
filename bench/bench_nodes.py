"""CPU cost per pulse of each node's per-pulse path, in-process (no DDS), on one core.

    python bench/bench_nodes.py [--quick] [--json OUT]

The live graph runs six processes on two cores, so at R pulses/s the per-pulse work of all
nodes together must stay below 2 / R core-seconds (2 ms at 1000/s). This bench replays
what each node does per pulse, with the nodes' own functions and rclpy's (de)serialisation
(which the DDS publish / take also pays), on the same simulated pulses, batches of 256:

* driver: ``FrameParser.feed`` of the wire bytes, ``rig.forward``, ``make_raw``, serialise;
* tof: read the RawScan CDR (``raw_from_cdr``), ``ToFStage.process_messages``, ``to_cdr``
  (what it publishes);
* fusion: per batch of queued clouds as the node drains them (the batch here: 256):
  ``from_cdr``, ``to_array``, ``validate_tof_batch``, ``fuse_batch``, ``to_cdr`` per pulse,
  one ``add_fused`` (the contour thread not included);
* msm: read the RawScan CDR (``raw_from_cdr``), BOSS ``classify``, decode the fused cloud
  (``from_cdr``), the per-row join;
* recorder: ``BagWriter.write`` of the raw, tof and fused messages (uncompressed chunks,
  recorder_node's default).

``pulses_per_s_2_cores`` = 2 / (sum of the per-pulse costs): the most the graph could carry
if nothing else ran (DDS transport, executors and the throttled contour/map threads excluded).
``per_call_ms``: tof's and fusion's path per call of ``BURST`` = 5 pulses, what they take per
call live at 1000/s (the driver publishes a burst every 5 ms): their cost is mostly per call.
"""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_util import (  # noqa: E402
    CACHE,
    arg_parser,
    say,
    simulated_batch,
    single_core,
    write_fragment,
)

single_core()

import numpy as np  # noqa: E402

BATCH = 256
BURST = 5  # pulses per driver publication at 1000/s (publish_period_s = 5 ms)


def timed(fn, repeat: int = 3) -> float:
    """Best of ``repeat`` wall times of fn() [s] after a warm-up."""
    fn()
    best = float('inf')
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> int:
    args = arg_parser(__doc__).parse_args()
    from rclpy.serialization import deserialize_message, serialize_message

    from dmdsm_common.messages import batch_to_raw, make_raw, raw_from_cdr, raw_to_arrays
    from dmdsm_common.params import resolve_table
    from dmdsm_common.pointcloud import concat_rows, from_cdr, to_array, to_cdr
    from dmdsm_driver import bag as bagmod
    from dmdsm_driver.protocol import Frame, FrameParser, encode_frame, quantize
    from dmdsm_driver.rig import RigParams, forward
    from dmdsm_fusion.contour import ContourModel
    from dmdsm_fusion.stage import FUSED_DTYPE, add_fused, fuse_batch, validate_tof_batch
    from dmdsm_msgs.msg import RawScan
    from dmdsm_msm.model_io import load_model
    from dmdsm_msm.stage import MSMStage, resolve_model
    from dmdsm_tof.params import TABLE, estimator_config
    from dmdsm_tof.stage import TOF_DTYPE, ToFStage

    n = BATCH
    batch = simulated_batch(1000, log=say).take(slice(0, n))
    rig = RigParams()
    scale = float(np.float32(2.5 / 32768.0))
    samples, _ = quantize(batch.voltage, scale)
    wire = b''.join(encode_frame(Frame(seq=i, stamp_ns=int(batch.stamp_ns[i]),
                                       sample_rate=batch.sample_rate, adc_scale=scale,
                                       samples=samples[i], stage_x=float(batch.encoders[i, 0]),
                                       stage_y=float(batch.encoders[i, 1]),
                                       stage_z=float(batch.encoders[i, 2]),
                                       turntable=float(batch.encoders[i, 3])))
                    for i in range(n))

    def driver() -> list[bytes]:
        out = []
        for f in FrameParser().feed(wire):
            p, cp, v, cv = (a[0] for a in forward(f.encoders[None, :], rig))
            out.append(serialize_message(make_raw('base', f.stamp_ns, f.seq, f.scan_id,
                                                  f.sample_rate, f.voltage(), p, cp, v, cv)))
        return out

    raw_bytes = [serialize_message(m) for m in batch_to_raw(batch)]
    tof_stage = ToFStage(estimator_config(resolve_table(TABLE)))

    def tof(chunk: list[bytes] = raw_bytes) -> list[bytes]:
        msgs = [raw_from_cdr(b) for b in chunk]
        out = []
        for m, (rows, _) in zip(msgs, tof_stage.process_messages(msgs)):
            if rows is not None:
                out.append(to_cdr(rows.astype(TOF_DTYPE, copy=False), m.header.frame_id,
                                  m.header.stamp))
        return out

    tof_bytes = tof()
    model = ContourModel()

    def fusion(chunk: list[bytes] = tof_bytes) -> list[bytes]:
        msgs = [from_cdr(b) for b in chunk]
        sets = [to_array(m) for m in msgs]
        assert all(why is None for why in validate_tof_batch(sets))
        out, added = [], []
        for msg, fused in zip(msgs, fuse_batch(sets)):
            out.append(to_cdr(fused.astype(FUSED_DTYPE, copy=False), msg.header.frame_id,
                              msg.header.stamp))
            added.append(fused)
        add_fused(model, concat_rows(added, FUSED_DTYPE))
        return out

    fused_bytes = fusion()
    msm_stage = MSMStage(load_model(resolve_model('water_bottle')))

    def msm() -> None:
        msgs = [raw_from_cdr(b) for b in raw_bytes]
        probs = msm_stage.classify(raw_to_arrays(msgs).voltage)
        table = {int(m.seq) & 0xFFFFFFFF: a for m, a in zip(msgs, probs)}
        joined = {}
        for b in fused_bytes:
            for row in to_array(from_cdr(b)):
                seq = int(row['seq'])
                if seq in table:
                    joined[seq] = row

    work = CACHE / 'nodes_bag'

    def recorder() -> None:
        shutil.rmtree(work, ignore_errors=True)
        with bagmod.BagWriter(work, compress=False) as w:  # recorder_node's default
            w.add_topic(bagmod.RAW_TOPIC, 'dmdsm_msgs/msg/RawScan')
            w.add_topic('/dmdsm/tof/points', 'sensor_msgs/msg/PointCloud2')
            w.add_topic('/dmdsm/fusion/points', 'sensor_msgs/msg/PointCloud2')
            for i, (r, t, f) in enumerate(zip(raw_bytes, tof_bytes, fused_bytes)):
                w.write(bagmod.RAW_TOPIC, i, r)
                w.write('/dmdsm/tof/points', i, t)
                w.write('/dmdsm/fusion/points', i, f)

    def msm_classify_only() -> None:
        msm_stage.classify(batch.voltage)

    def deserialize_raw_only() -> None:
        [deserialize_message(b, RawScan) for b in raw_bytes]

    def raw_from_cdr_only() -> None:
        [raw_from_cdr(b) for b in raw_bytes]

    repeat = 2 if args.quick else 3
    per_pulse_ms = {}
    for name, fn in (('driver', driver), ('tof', tof), ('fusion', fusion), ('msm', msm),
                     ('recorder', recorder)):
        if name == 'fusion':
            def fn(f=fusion) -> None:  # fresh contour model each time
                model.reset()
                f()
        per_pulse_ms[name] = timed(fn, repeat) / n * 1e3
        say(f'  {name:10s} {per_pulse_ms[name]:7.3f} ms/pulse')
    parts = {'msm.classify_only': timed(msm_classify_only, repeat) / n * 1e3,
             'deserialize_rawscan': timed(deserialize_raw_only, repeat) / n * 1e3,
             'raw_from_cdr': timed(raw_from_cdr_only, repeat) / n * 1e3,
             'raw_message_bytes': len(raw_bytes[0])}
    # What the live nodes pay: the driver publishes a burst every publish_period_s (5 ms), so
    # at 1000/s tof and fusion take ~5 pulses per call, ~200 calls a second
    calls = range(0, n, BURST)
    per_call_ms = {}
    for name, fn, data in (('tof', tof, raw_bytes), ('fusion', fusion, tof_bytes)):
        def bursts(f=fn, d=data) -> None:
            model.reset()
            for i in calls:
                f(d[i:i + BURST])
        per_call_ms[name] = timed(bursts, repeat) / len(calls) * 1e3
        say(f'  {name:10s} {per_call_ms[name]:7.3f} ms per call of {BURST} pulses')
    shutil.rmtree(work, ignore_errors=True)
    total = sum(per_pulse_ms.values())
    res = {'per_pulse_ms': per_pulse_ms, 'parts_ms': parts, 'total_ms_per_pulse': total,
           'pulses_per_s_2_cores': 2.0 / (total / 1e3), 'batch': n,
           'per_call_ms': per_call_ms, 'burst': BURST}
    say(f'  total {total:.3f} ms/pulse -> at most {res["pulses_per_s_2_cores"]:.0f} pulses/s on '
        '2 cores')
    write_fragment(args.json, res)
    return 0


if __name__ == '__main__':
    sys.exit(main())
