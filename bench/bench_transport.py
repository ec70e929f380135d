"""rclpy's cost per message on this machine: the executor's wake-up per message against
taking the waiting messages in one callback (``create_draining_subscription``), with the
publisher sending evenly or in bursts.

    python bench/bench_transport.py [--quick] [--rate R] [--seconds S] [--json OUT]

Two processes over loopback DDS (RELIABLE, KEEP_ALL): a publisher of 16 KB RawScans
(M = 4096) at ``--rate`` (default 1000/s), either one message every 1/rate s ("even") or ten
back to back every 10/rate s ("burst 10"), and a subscriber taking them with a plain rclpy
subscription ("executor": one wait-set round per message), a draining one ("drained"), or a
``PolledIntake`` thread taking what waits every 2 or 20 ms ("polled2", "polled20"; what the
nodes use).
The figure is the subscriber's CPU (all threads, DDS included) per message, from its first
message to its last; the publisher's CPU per publish beside it. This is the transport floor
under every node of the live graph (docs/performance.md).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_util import arg_parser, say, write_fragment  # noqa: E402

CHILD = r'''
import json, sys, time
import rclpy
from rclpy.executors import SingleThreadedExecutor
from dmdsm_common.node import PolledIntake, create_draining_subscription
from dmdsm_common.qos import reliable_keep_all
from dmdsm_msgs.msg import RawScan

role, mode, rate, seconds, burst, topic = sys.argv[1:7]
rate, seconds, burst = float(rate), float(seconds), int(burst)
with rclpy.init():
    node = rclpy.create_node('bench_transport_' + role)
    if role == 'pub':
        pub = node.create_publisher(RawScan, topic, reliable_keep_all())
        msg = RawScan(sample_rate=1e6)
        msg.voltage = [0.0] * 4096
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.5)
        n, total = 0, int(rate * seconds)
        c0, t0 = time.process_time(), time.monotonic()
        while n < total:
            delay = t0 + n / rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            for _ in range(min(burst, total - n)):
                msg.seq = n
                pub.publish(msg)
                n += 1
        cpu = time.process_time() - c0
        time.sleep(2.0)  # let the reader acknowledge before the writer goes
        print(json.dumps({'sent': n, 'cpu_ms_per_msg': 1000 * cpu / n}), flush=True)
    else:
        got, first = [0], [None]
        def on_msg(m):
            got[0] += 1
            if first[0] is None:
                first[0] = time.process_time()
        qos = reliable_keep_all()
        intake = None
        if mode == 'drained':
            create_draining_subscription(node, RawScan, topic, on_msg, qos, raw=True)
        elif mode.startswith('polled'):  # polled<period in ms>
            intake = PolledIntake(node, float(mode[6:]) / 1000.0)
            intake.subscribe(RawScan, topic, on_msg, qos, raw=True)
        else:
            node.create_subscription(RawScan, topic, on_msg, qos, raw=True)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        total = int(rate * seconds)
        deadline = time.monotonic() + seconds + 60.0
        while got[0] < total and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.2)
        cpu = time.process_time() - (first[0] or time.process_time())
        if intake is not None:
            intake.close()
        print(json.dumps({'got': got[0], 'cpu_ms_per_msg': 1000 * cpu / max(1, got[0] - 1)}),
              flush=True)
'''


def one_case(mode: str, burst: int, rate: float, seconds: float) -> dict:
    """Start the subscriber, then the publisher; both report JSON on their last line."""
    from dmdsm_common.testing import loopback_env

    topic = f'/bench_transport/{mode}_{burst}_{time.monotonic_ns()}'
    env = loopback_env()
    args = [str(rate), str(seconds), str(burst), topic]
    sub = subprocess.Popen([sys.executable, '-c', CHILD, 'sub', mode, *args], env=env,
                           stdout=subprocess.PIPE, text=True)
    time.sleep(1.0)
    pub = subprocess.run([sys.executable, '-c', CHILD, 'pub', mode, *args], env=env,
                         capture_output=True, text=True, timeout=seconds + 90, check=True)
    out_sub, _ = sub.communicate(timeout=seconds + 90)
    s = json.loads(out_sub.strip().splitlines()[-1])
    p = json.loads(pub.stdout.strip().splitlines()[-1])
    return {'mode': mode, 'burst': burst, 'sent': p['sent'], 'got': s['got'],
            'sub_cpu_ms_per_msg': s['cpu_ms_per_msg'], 'pub_cpu_ms_per_msg': p['cpu_ms_per_msg']}


def main() -> int:
    ap = arg_parser(__doc__)
    ap.add_argument('--rate', type=float, default=1000.0, help='messages per second')
    ap.add_argument('--seconds', type=float, default=None, help='per case (default 8; --quick 3)')
    args = ap.parse_args()
    seconds = args.seconds or (3.0 if args.quick else 8.0)
    cases = []
    for burst in (1, 10):
        for mode in ('executor', 'drained', 'polled2', 'polled20'):
            say(f'transport: {mode}, bursts of {burst}, {args.rate:.0f}/s for {seconds:.0f} s')
            r = one_case(mode, burst, args.rate, seconds)
            say(f"  got {r['got']} of {r['sent']}: subscriber {r['sub_cpu_ms_per_msg']:.3f} ms, "
                f"publisher {r['pub_cpu_ms_per_msg']:.3f} ms of CPU per message")
            cases.append(r)
    by = {(c['mode'], c['burst']): c['sub_cpu_ms_per_msg'] for c in cases}
    res = {'rate': args.rate, 'seconds': seconds, 'cases': cases,
           'transport_take_ms': {f'{m}_burst{b}': v for (m, b), v in by.items()},
           'drained_over_executor_burst10': by[('drained', 10)] / by[('executor', 10)],
           'polled20_over_drained_burst10': by[('polled20', 10)] / by[('drained', 10)]}
    write_fragment(args.json, res)
    return 0


if __name__ == '__main__':
    sys.exit(main())
