"""`make bench`: every benchmark, a table of measured figures against their targets with the
peers side by side, and ``bench/results.json``.

    python bench/run_all.py [--quick] [--only tof,msm,...] [--skip live,...]
                            [--duration S] [--rates 500,1000,2000,5000]

Each benchmark runs as its own process (``bench/bench_<name>.py --json FRAGMENT``; the
compute benchmarks pin themselves to one BLAS/OpenMP thread), in this order: tof, nodes,
transport,
msm, process, startup, live. ``--quick`` shrinks sizes and runs the live rates for 10 s
(default 60 s, ``--duration``). With ``--only`` / ``--skip`` the other entries of an existing
results.json are kept. Benchmarks are not tests: nothing fails on a missed target; the table
says met / MISSED.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_util import CACHE, SINGLE_CORE_ENV, machine  # noqa: E402

ORDER = ('tof', 'nodes', 'transport', 'msm', 'process', 'startup', 'fuzz', 'faults', 'live',
         'soak')
RESULTS = HERE / 'results.json'

#: headline key -> (bench, target text, predicate on the value)
TARGETS: dict[str, tuple[str, str, Any]] = {
    'tof_pulses_per_s': ('tof', '>= 20000 /s', lambda v: v >= 20_000),
    'tof_vs_fft_bound': ('tof', '>= 0.7', lambda v: v >= 0.7),
    'live_max_rate_zero_loss': ('live', '>= 1000 /s', lambda v: v >= 1000),
    'live_p99_ms': ('live', '<= 20 ms @1000/s', lambda v: v <= 20.0),
    'msm_5k_s': ('msm', '<= 0.5 s', lambda v: v <= 0.5),
    'process_10k_s': ('process', '<= 10 s', lambda v: v <= 10.0),
    'startup_s': ('startup', '<= 2 s', lambda v: v <= 2.0),
    'fuzz_failures': ('fuzz', '0 of >= 100000', lambda v: v == 0),
    'faults_all_recovered': ('faults', 'each node killed', lambda v: v is True),
    'soak_worst_growth_pct': ('soak', '< 5 % (10 min soak)', lambda v: v < 5.0),
}


def run_bench(name: str, args: argparse.Namespace) -> dict[str, Any] | None:
    """Run bench_<name>.py in its own process; its JSON fragment (None if it failed)."""
    frag = CACHE / f'fragment_{name}.json'
    frag.unlink(missing_ok=True)
    argv = [sys.executable, str(HERE / f'bench_{name}.py'), '--json', str(frag)]
    if args.quick:
        argv.append('--quick')
    if name == 'live':
        if args.duration:
            argv += ['--duration', str(args.duration)]
        if args.rates:
            argv += ['--rates', args.rates]
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if name in ('tof', 'nodes', 'msm'):
        env.update(SINGLE_CORE_ENV)
    print(f'== bench_{name} ({time.strftime("%H:%M:%S")}, load {os.getloadavg()[0]:.2f})',
          flush=True)
    t = time.monotonic()
    proc = subprocess.run(argv, env=env, check=False)
    dt = time.monotonic() - t
    if proc.returncode != 0 or not frag.exists():
        print(f'   bench_{name} FAILED (exit {proc.returncode}) after {dt:.0f} s', flush=True)
        return None
    data = json.loads(frag.read_text())
    data['bench_wall_s'] = dt
    return data


def _fmt(v: Any, unit: str = '', digits: int = 0) -> str:
    if v is None:
        return '-'
    if isinstance(v, bool):
        return 'yes' if v else 'no'
    if isinstance(v, (int, float)):
        return f'{v:,.{digits}f}{unit}'
    return str(v)


def peers(key: str, d: dict[str, Any]) -> str:
    """The side-by-side peer figures of a headline key."""
    if key == 'tof_pulses_per_s' and 'tof' in d:
        p = d['tof']['pulses_per_s']
        return (f"paper batched {_fmt(p['paper_batched_stage_batch256'])}, paper eq.1 loop "
                f"{_fmt(p['paper_loop_eq1'], digits=1)}, scipy per series "
                f"{_fmt(p['scipy_correlate_per_series'])}, FFT bound "
                f"{_fmt(p['fft_bound_batch256'])} /s; proposed-fix prototype (estimator) "
                f"{_fmt(p.get('proposed_prototype_estimator_batch256'))} /s")
    if key == 'tof_vs_fft_bound' and 'tof' in d:
        p = d['tof']['pulses_per_s']
        proto = p.get('proposed_prototype_estimator_batch256', float('nan'))
        return (f"estimator alone {p['ours_estimator_only_batch256'] / p['fft_bound_batch256']:.2f}"
                f" of the bound; one batch of {d['tof']['n_pulses']}: "
                f"{p['ours_stage_one_batch'] / p['fft_bound_one_batch']:.2f}; prototype "
                f"estimator {proto / p['fft_bound_batch256']:.2f}")
    if key == 'live_max_rate_zero_loss' and 'live' in d:
        lv = d['live']
        runs = ', '.join(f"{r['rate']:.0f}/s lost {r['lost']}" for r in lv['runs'])
        txt = f'{runs}; keeps up at {_fmt(lv.get("live_max_rate_keeps_up"))}/s'
        pr = lv.get('peer_contour_off_1k')
        if pr:
            txt += f"; contour off @1000/s: lost {pr['lost']}"
        if 'process' in d:
            txt += f"; offline process {_fmt(d['process'].get('process_pulses_per_s'))}/s"
        if 'nodes' in d:
            txt += f"; per-pulse CPU bound {_fmt(d['nodes'].get('pulses_per_s_2_cores'))}/s"
        tr = (d.get('transport') or {}).get('transport_take_ms')
        if tr:
            txt += (f"; rclpy CPU per message taken: alone {tr['executor_burst1']:.2f} ms, "
                    f"bursts of 10 {tr['executor_burst10']:.2f} ms (executor) / "
                    f"{tr['drained_burst10']:.2f} ms (drained)")
            if 'polled20_burst10' in tr:  # fragments written before the intake lack it
                txt += (f" / {tr['polled20_burst10']:.2f} ms (polled every 20 ms, the "
                        f"nodes' intake)")
        return txt
    if key == 'live_p99_ms' and 'live' in d:
        lv = d['live']
        r1 = next((r for r in lv['runs'] if r['rate'] == 1000), None)
        txt = f"p50 {_fmt(r1['latency_ms']['p50'], ' ms', 1)}" if r1 else 'no 1000/s run'
        cl = (r1 or {}).get('consumer_latency_ms')
        if cl and cl.get('p99') is not None:
            txt += (f"; a consumer process of its own ({r1.get('consumer_priority')}): p50 "
                    f"{_fmt(cl['p50'], ' ms', 1)} p99 {_fmt(cl['p99'], ' ms', 1)}")
        if r1 and r1.get('publish_latency_ms'):
            pl = r1['publish_latency_ms']
            txt += (f"; at fusion_node's publication p50 {_fmt(pl['p50'], ' ms', 1)} p99 "
                    f"{_fmt(pl['p99'], ' ms', 1)}")
        pr = lv.get('peer_contour_off_1k')
        if pr:
            txt += (f"; contour off: p50 {_fmt(pr['latency_ms']['p50'], ' ms', 1)} p99 "
                    f"{_fmt(pr['latency_ms']['p99'], ' ms', 1)}")
        rt = lv.get('peer_realtime_1k')
        if rt:
            txt += (f"; per-pulse path at cpu_priority:=realtime: p50 "
                    f"{_fmt(rt['latency_ms']['p50'], ' ms', 1)} p99 "
                    f"{_fmt(rt['latency_ms']['p99'], ' ms', 1)} (probe at "
                    f"{rt.get('probe_priority')} priority; at fusion_node's publication p99 "
                    f"{_fmt(rt['publish_latency_ms']['p99'], ' ms', 1)})")
        low = lv.get('peer_low_rate')
        if low:
            txt += (f"; at {low['rate']:.0f}/s: p50 {_fmt(low['latency_ms']['p50'], ' ms', 1)} "
                    f"p99 {_fmt(low['latency_ms']['p99'], ' ms', 1)}")
        wk = (r1 or {}).get('wakeup_streaming_ms') or {}
        if wk.get('n'):
            idle = (r1 or {}).get('wakeup_idle_ms') or {}
            txt += (f"; OS wake-up of a 1 ms sleeper p99.9 {_fmt(wk['p999'], ' ms', 1)} max "
                    f"{_fmt(wk['max'], ' ms', 1)} while streaming (idle: "
                    f"{_fmt(idle.get('p999'), ' ms', 1)} / {_fmt(idle.get('max'), ' ms', 1)})")
        return txt
    if key == 'msm_5k_s' and 'msm' in d:
        m = d['msm']
        curve = ', '.join(f"{r['n']}: {r['s']:.2f}" for r in m['msm_curve'])
        pam = m.get('pam_peers') or []
        big = pam[-1] if pam else None
        txt = f'curve [N: s] {curve}'
        if big:
            txt += (f"; N={big['n']}: exact PAM {big['pam_full_s']:.2f} s vs CLARA "
                    f"{big['clara_s']:.2f} s (cost ratio {big['clara_over_pam_cost']:.3f})")
        gp = m.get('contour_curve') or []
        if gp:
            txt += '; GP contour ' + ', '.join(f"{r['n']}: {r['s']:.2f}" for r in gp)
        return txt
    if key == 'process_10k_s' and 'process' in d:
        p = d['process']
        txt = f"{_fmt(p.get('process_pulses_per_s'))} pulses/s"
        st = (p.get('profile') or {}).get('stages_cum_s')
        if st:
            top = sorted(st.items(), key=lambda kv: -kv[1])[:4]
            txt += (f"; profile ({p['profile']['n_pulses']} pulses, cProfile s): "
                    + ', '.join(f'{k} {v:.1f}' for k, v in top))
        return txt
    if key == 'startup_s' and 'startup' in d:
        s = d['startup']
        return (f"worst {s.get('startup_worst_node')}; all five at once "
                f"{_fmt(s.get('startup_together_s'), ' s', 2)}; bare rclpy node "
                f"{_fmt(s['floor_median'].get('bare_rclpy_node_ready_s'), ' s', 2)}, python "
                f"{_fmt(s['floor_median'].get('python_pass_s'), ' s', 2)}")
    if key == 'fuzz_failures' and 'fuzz' in d:
        f = d['fuzz']
        return (f"{f['fuzz_cases']:,} generated streams (garbage, bit flips, truncation, bad "
                f"lengths, random chunking) in {f['fuzz_seconds']:.0f} s")
    if key == 'faults_all_recovered' and 'faults' in d:
        f = d['faults']['faults']
        return '; '.join(f"{n}: back in {_fmt(r['recovery_s'], ' s', 1)}, "
                         f"{r['missing_seqs']} pulses missed" for n, r in f.items())
    if key == 'soak_worst_growth_pct' and 'soak' in d:
        k = d['soak']
        t = k.get('soak_target_rate_run') or {}
        txt = (f"at {_fmt(k['soak_rate'], '/s')} for {_fmt(k['soak_duration_s'], ' s')}: sent "
               f"{_fmt(k['soak_sent'])}, lost {k['soak_lost']}")
        if t.get('aborted'):
            txt += f"; {_fmt(t['rate'], '/s')} aborted: {t['aborted']}"
        return txt
    return ''


def headline(d: dict[str, Any]) -> dict[str, Any]:
    """The top-level keys of results.json from the fragments."""
    out: dict[str, Any] = {}
    for key, (bench, _, _) in TARGETS.items():
        if bench in d and key in d[bench]:
            out[key] = d[bench][key]
    if 'live' in d:
        for k in ('live_max_rate_keeps_up', 'live_cpu_cores_1k', 'live_rss_mb_1k',
                  'live_machine_cpu_1k', 'live_machine_speed_ms_1k'):
            if k in d['live']:
                out[k] = d['live'][k]
    if 'startup' in d:
        out['startup_together_s'] = d['startup'].get('startup_together_s')
    if 'process' in d:
        out['process_pulses_per_s'] = d['process'].get('process_pulses_per_s')
    if 'fuzz' in d:
        out['fuzz_cases'] = d['fuzz'].get('fuzz_cases')
    return out


def table(d: dict[str, Any], head: dict[str, Any]) -> str:
    units = {'tof_pulses_per_s': (' /s', 0), 'tof_vs_fft_bound': ('', 2),
             'live_max_rate_zero_loss': (' /s', 0), 'live_p99_ms': (' ms', 1),
             'msm_5k_s': (' s', 3), 'process_10k_s': (' s', 1), 'startup_s': (' s', 2),
             'fuzz_failures': ('', 0), 'faults_all_recovered': ('', 0),
             'soak_worst_growth_pct': (' %', 1)}
    lines = [f"{'key':26s} {'measured':>14s}  {'target':18s} {'':7s} peers / context",
             '-' * 120]
    for key, (_, target, ok) in TARGETS.items():
        v = head.get(key)
        unit, digits = units[key]
        status = '-' if v is None else ('met' if ok(v) else 'MISSED')
        lines.append(f'{key:26s} {_fmt(v, unit, digits):>14s}  {target:18s} {status:7s} '
                     f'{peers(key, d)}')
    return '\n'.join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='small sizes, 10 s live runs')
    ap.add_argument('--only', default='', help=f'comma list out of {",".join(ORDER)}')
    ap.add_argument('--skip', default='', help='comma list of benchmarks to leave out')
    ap.add_argument('--duration', type=float, default=None, help='live: seconds per rate')
    ap.add_argument('--rates', default=None, help='live: pulse rates, e.g. 500,1000,2000,5000')
    args = ap.parse_args()
    chosen = [b for b in ORDER if (not args.only or b in args.only.split(','))
              and b not in args.skip.split(',')]
    CACHE.mkdir(parents=True, exist_ok=True)
    previous: dict[str, Any] = {}
    if RESULTS.exists() and (args.only or args.skip):
        previous = json.loads(RESULTS.read_text()).get('details', {})
    details = dict(previous)
    t0 = time.monotonic()
    start = machine()
    for name in chosen:
        frag = run_bench(name, args)
        if frag is not None:
            details[name] = frag
    head = headline(details)
    res = {**head,
           'targets': {k: t for k, (_, t, _) in TARGETS.items()},
           'met': {k: bool(TARGETS[k][2](v)) for k, v in head.items() if k in TARGETS
                   and v is not None},
           'command': ' '.join(['python bench/run_all.py', *sys.argv[1:]]),
           'quick': args.quick, 'machine_at_start': start, 'machine_at_end': machine(),
           'wall_s': time.monotonic() - t0, 'details': details}
    RESULTS.write_text(json.dumps(res, indent=1, sort_keys=False) + '\n')
    print()
    print(table(details, head))
    print(f'\nwritten {RESULTS.relative_to(HERE.parent)}  ({res["wall_s"]:.0f} s, load '
          f'{start["loadavg_1m"]:.2f} at start)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
