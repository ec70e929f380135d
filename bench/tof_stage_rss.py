"""tof's per-pulse stage alone (no DDS, no rclpy intake): does its RSS grow after a backlog?

    python bench/tof_stage_rss.py [--duration 150] [--backlog 60 75]

Replays simulated RawScans (CDR) through ``raw_from_cdr`` -> ``ToFStage.process_messages``
-> ``to_cdr`` in calls of 3-7 pulses (what tof_node takes at 1000/s), with calls of 256-512
pulses between the ``--backlog`` times (what it takes while working off a backlog), and
hands free heap back every 10 s as tof_node does (``release_free_memory``). Prints the RSS
every 10 s. A diagnostic, not a benchmark: nothing is written to results.json.
"""

from __future__ import annotations

import os
import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_util import arg_parser, rss_mb, simulated_batch, single_core  # noqa: E402

single_core()



def main() -> int:
    ap = arg_parser(__doc__)
    ap.add_argument('--duration', type=float, default=150.0, help='seconds')
    ap.add_argument('--backlog', type=float, nargs=2, default=(60.0, 75.0),
                    help='start and end [s] of the large calls')
    args = ap.parse_args()
    from rclpy.serialization import serialize_message

    from dmdsm_common.memory import release_free_memory
    from dmdsm_common.messages import batch_to_raw, raw_from_cdr
    from dmdsm_common.params import resolve_table
    from dmdsm_common.pointcloud import to_cdr
    from dmdsm_tof.params import TABLE, estimator_config
    from dmdsm_tof.stage import TOF_DTYPE, ToFStage

    raw = [serialize_message(m) for m in batch_to_raw(simulated_batch(1000).take(slice(0, 512)))]
    stage = ToFStage(estimator_config(resolve_table(TABLE)))
    rng = random.Random(1)
    t0 = last_trim = last_print = time.monotonic()
    while (elapsed := time.monotonic() - t0) < args.duration:
        large = args.backlog[0] < elapsed < args.backlog[1]
        n = rng.choice([256, 512]) if large else rng.choice([3, 5, 5, 7])
        start = rng.randrange(0, len(raw) - n + 1)
        msgs = [raw_from_cdr(bytes(b)) for b in raw[start:start + n]]
        for m, (rows, _) in zip(msgs, stage.process_messages(msgs)):
            if rows is not None:
                to_cdr(rows.astype(TOF_DTYPE, copy=False), m.header.frame_id, m.header.stamp)
        now = time.monotonic()
        if now - last_trim >= 10:
            release_free_memory()
            last_trim = now
        if now - last_print >= 10:
            print(f'{elapsed:6.0f} s  rss {rss_mb(os.getpid()):7.1f} MB', flush=True)
            last_print = now
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
