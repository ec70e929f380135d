"""How late the OS wakes a thread that sleeps 1 ms: a lower bound on every hop's latency.

    python bench/wakeup_probe.py [--duration S] [--period S]   # prints one JSON object

A process of its own (no GIL shared with anything measured) sleeps ``period`` (default
1 ms) in a loop for ``duration`` seconds and records how much later than asked it woke up
(``time.sleep`` oversleep, monotonic clock). Each stage of the live graph waits for such a
wake-up at least once per hop (a poll period or a DDS listener thread), so this is what the
machine adds to a hop before any of our code runs. ``bench_live.py`` runs it alone before
the graph starts (idle machine) and again while the graph streams, side by side.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def measure(duration: float, period: float = 0.001) -> dict[str, float]:
    """Oversleep percentiles [ms] of ``time.sleep(period)`` repeated for ``duration`` s."""
    late: list[float] = []
    end = time.monotonic() + duration
    while time.monotonic() < end:
        t = time.monotonic()
        time.sleep(period)
        late.append(time.monotonic() - t - period)
    d = np.asarray(late) * 1e3
    if d.size == 0:
        return {'n': 0}
    return {'n': int(d.size), 'p50': float(np.percentile(d, 50)),
            'p99': float(np.percentile(d, 99)), 'p999': float(np.percentile(d, 99.9)),
            'max': float(d.max()), 'over_20ms': int((d > 20.0).sum())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--duration', type=float, default=10.0, help='seconds to measure')
    ap.add_argument('--period', type=float, default=0.001, help='sleep per loop [s]')
    args = ap.parse_args()
    print(json.dumps(measure(args.duration, args.period)), flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
