"""Soak: the live graph for 10 minutes at one rate; loss and memory growth after warm-up.

    python bench/bench_soak.py [--quick] [--rate 1000] [--duration 600] [--warmup 60]
                               [--realtime] [--json OUT]

The same graph and counting as ``bench_live.py`` (virtual device -> driver -> tof -> fusion ->
msm, recorder on, the object reset after every scene repetition so the map and contour do
not grow without bound), one rate for ``--duration`` seconds (``--quick``: 60 s, warm-up 20
s). Reported: sent / fused / lost (``zero_loss``), and per node the peak RSS over the two
reset cycles after the warm-up and over the last two cycles while the device streamed, and
the growth between them (target < 5 %). ``--realtime``: driver, tof and fusion at
``cpu_priority:=realtime`` (and the probe's intake thread, as in bench_live's peer); like
bench_live, a rate the graph cannot keep up with is aborted after 15 s of growing backlog
(``aborted`` says so) and the soak runs at ``--fallback-rate`` instead (default 100/s).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_live import REALTIME_PATH, SCENE_POINTS, run_rate  # noqa: E402
from bench_util import CACHE, arg_parser, ring_scene, say, scene_file, write_fragment  # noqa: E402


def main() -> int:
    ap = arg_parser(__doc__)
    ap.add_argument('--rate', type=float, default=1000.0, help='pulses/s')
    ap.add_argument('--duration', type=float, default=None, help='seconds (default 600)')
    ap.add_argument('--warmup', type=float, default=None, help='seconds (default 60)')
    ap.add_argument('--fallback-rate', type=float, default=100.0,
                    help='soak at this rate when --rate is aborted (0: none)')
    ap.add_argument('--realtime', action='store_true',
                    help='the per-pulse path (driver, tof, fusion) at cpu_priority:=realtime')
    args = ap.parse_args()
    params = REALTIME_PATH if args.realtime else None
    duration = args.duration or (60.0 if args.quick else 600.0)
    warmup = args.warmup or (20.0 if args.quick else 60.0)
    work = CACHE / 'soak'
    work.mkdir(parents=True, exist_ok=True)
    scene_path = scene_file(ring_scene(SCENE_POINTS, rings=10))
    say(f'soak: {args.rate:.0f} pulses/s for {duration:.0f} s ...')
    r = run_rate(args.rate, duration, scene_path, SCENE_POINTS, work, params=params)
    target = {'rate': args.rate, 'aborted': r.get('aborted'), 'lost': r.get('lost')}
    rate = args.rate
    if r.get('aborted') and args.fallback_rate > 0:
        rate = args.fallback_rate
        say(f'soak: {args.rate:.0f}/s aborted ({r["aborted"]}); soaking at {rate:.0f}/s')
        r = run_rate(rate, duration, scene_path, SCENE_POINTS, work, params=params)
    series = r.get('counter_series', [])
    # Compare like with like: the object is reset every SCENE_POINTS pulses, so RSS rises and
    # falls with that cycle; take the peak over two cycles right after the warm-up and over
    # the last two cycles while the device was still streaming.
    period = 2.0 * SCENE_POINTS / rate
    total = r.get('fused_received') or 0
    streaming = [(t, rec) for t, rec in series if (rec.get('probe:fused') or 0) < total]
    t_end = streaming[-1][0] if streaming else 0.0
    first = [rec for t, rec in streaming if warmup <= t < warmup + period]
    last = [rec for t, rec in streaming if t_end - period < t <= t_end]
    growth = {}
    if first and last and t_end - period >= warmup + period:
        for key in first[0]:
            if not key.startswith('rss_mb:'):
                continue
            a = max((rec.get(key) or 0) for rec in first)
            b = max((rec.get(key) or 0) for rec in last)
            if a > 0 and b > 0:
                growth[key.split(':', 1)[1]] = {'peak_after_warmup_mb': a, 'peak_at_end_mb': b,
                                                'growth_pct': 100.0 * (b - a) / a}
    worst = max((g['growth_pct'] for g in growth.values()), default=None)
    # to tell a leak (grows steadily) from queued pulses (grows with the backlog): per 30 s,
    # the peak RSS of each node and the peak backlog (RawScans published by the driver, not
    # yet fused at the probe)
    buckets: dict[int, dict[str, Any]] = {}
    for t, rec in series:
        b = buckets.setdefault(int(t // 30) * 30, {'t_s': int(t // 30) * 30, 'backlog': 0,
                                                   'rss_mb': {}})
        pub, fused = rec.get('driver_node:published'), rec.get('probe:fused')
        if pub is not None and fused is not None:
            b['backlog'] = max(b['backlog'], int(pub) - int(fused))
        for key, v in rec.items():
            if key.startswith('rss_mb:') and v:
                name = key.split(':', 1)[1]
                b['rss_mb'][name] = max(b['rss_mb'].get(name, 0.0), float(v))
    out = {'soak_rate': rate, 'soak_target_rate_run': target,
           'soak_duration_s': duration, 'soak_warmup_s': warmup,
           'soak_sent': r.get('device_sent'), 'soak_fused': r.get('fused_received'),
           'soak_lost': r.get('lost'), 'soak_zero_loss': r.get('zero_loss'),
           'soak_aborted': r.get('aborted'), 'soak_rss': growth,
           'soak_worst_growth_pct': worst,
           'soak_rss_series': [buckets[k] for k in sorted(buckets)],
           'soak_latency_ms': r.get('latency_ms'),
           'soak_per_pulse_priority': 'realtime' if args.realtime else 'default',
           'command': f'python bench/bench_soak.py --rate {args.rate:g} --duration {duration:g}'
                      + (' --realtime' if args.realtime else '')}
    say(f'soak: sent {out["soak_sent"]} fused {out["soak_fused"]} lost {out["soak_lost"]}; '
        f'worst RSS growth after warm-up {worst}')
    write_fragment(args.json, out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
