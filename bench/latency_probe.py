"""A fused-point consumer in a process of its own: the latency a grasp planner's subscriber sees.

    python bench/latency_probe.py --out TIMES.npy [--priority realtime|normal]

Takes ``/dmdsm/fusion/points`` (RELIABLE, KEEP_ALL, as serialised bytes) with a
:class:`dmdsm_common.node.PolledIntake` polling every 1 ms, in a process that does nothing
else, every thread at ``--priority`` (default ``realtime``, Linux ``SCHED_RR`` 10 where this
user may; a planner that wants the latency runs its perception subscriber so). On SIGTERM or
SIGINT it writes ``TIMES.npy``: int64 (n, 3) rows ``[receive, publication, header stamp]``
in ns since the epoch (publication = the writer's DDS source timestamp), and exits 0.

``bench_live.py`` runs it beside its in-process probe: that one shares the bench process's
GIL with the bench's own bookkeeping (polling ``/proc``, ``/diagnostics``), so its receive
times include the bench's scheduling as well as the graph's.
"""

from __future__ import annotations

import argparse
import array
import signal
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np

FUSED = '/dmdsm/fusion/points'


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--out', type=Path, required=True, help='where to write the times (.npy)')
    ap.add_argument('--priority', choices=('realtime', 'normal'), default='realtime')
    a = ap.parse_args(argv)

    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import PointCloud2

    from dmdsm_common.memory import freeze_startup_objects
    from dmdsm_common.node import PolledIntake
    from dmdsm_common.qos import reliable_keep_all
    from dmdsm_common.threads import set_process_priority

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    # a flat int64 array, not a list of tuples: with 30 000 tuples a full pass of the
    # collector here took ~150 ms, a pause this process then measured as latency
    rows = array.array('q')

    def take(data: bytes, info: dict) -> None:
        t = time.time_ns()
        sec, nsec = struct.unpack_from('<iI', data, 4)  # header.stamp after the CDR head
        rows.extend((t, int(info.get('source_timestamp') or 0), sec * 1_000_000_000 + nsec))

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = Node('latency_probe')
        priority = a.priority
        if priority == 'realtime':
            try:
                set_process_priority('realtime')
            except OSError as exc:
                print(f'latency_probe: normal priority ({exc})', file=sys.stderr, flush=True)
                priority = 'normal'
        intake = PolledIntake(node, 0.001)
        intake.subscribe(PointCloud2, FUSED, take, reliable_keep_all(), raw=True, with_info=True)
        freeze_startup_objects()  # as the nodes do (dmdsm_common.node.process_housekeeping)
        print(f'latency_probe: ready at {priority} priority', flush=True)
        stop.wait()
        intake.close()
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    out = np.frombuffer(rows, np.int64).reshape(-1, 3)
    tmp = a.out.with_suffix('.tmp.npy')
    np.save(tmp, out)
    tmp.replace(a.out)
    print(f'latency_probe: {len(out)} fused clouds -> {a.out}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
