"""Launch-to-ready time of every node, alone and all at once, with the bare-rclpy floor.

    python bench/bench_startup.py [--quick] [--repeat N] [--json OUT]

A node is ready when its log shows its ready line (tof_node, fusion_node, msm_node:
``ready``; driver_node: ``reading <port>``; recorder_node: ``recording ...``), timed from the
``Popen`` of the console script (both interpreter execs of the ROS wheels' bootstrapper,
imports, parameter declaration, model loading included). ``matched``: until the probe sees
the node's subscription on its input topic (DDS discovery on loopback). ``together``: the
five nodes started at once, as ``dmdsm run`` does, worst node. Peers: the interpreter alone
(``python -c pass``) and a bare rclpy node (init, create_node, print) started the same way,
and the interpreter plus the import of each node module (the import share of ready).
``idle_cpu_cores``: each node's CPU over ``IDLE_S`` seconds once all five are up together
and nothing flows (what an idle graph costs the robot computer: intake polling, timers).
"""

from __future__ import annotations

import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_util import arg_parser, cpu_seconds, say, write_fragment  # noqa: E402

TARGET_S = 2.0
IDLE_S = 10.0  # seconds of the idle-CPU window of the round started together
READY = re.compile(r'\]: (ready|reading |recording )')
BARE_NODE = ('import rclpy; rclpy.init(); n = rclpy.create_node("bench_bare"); '
             'print("[INFO] [0] [bench_bare]: ready", flush=True); rclpy.shutdown()')


def _specs(tmp: Path) -> dict[str, tuple[str, str, dict, str | None]]:
    """name -> (package, executable, params, input topic whose subscription means matched)."""
    return {
        'tof_node': ('dmdsm_tof', 'tof_node', {}, '/dmdsm/raw'),
        'fusion_node': ('dmdsm_fusion', 'fusion_node', {}, '/dmdsm/tof/points'),
        'msm_node': ('dmdsm_msm', 'msm_node', {'model': 'water_bottle'}, '/dmdsm/fusion/points'),
        'driver_node': ('dmdsm_driver', 'driver_node', {'port': str(tmp / 'no_such_pty')},
                        None),
        'recorder_node': ('dmdsm_driver', 'recorder_node', {'output': str(tmp / 'rec')}, None),
    }


def _wait_ready(proc, t0: float, timeout: float = 60.0) -> float | None:
    deadline = t0 + timeout
    while time.monotonic() < deadline:
        if READY.search(proc.output(20000)):
            return time.monotonic() - t0
        if not proc.alive():
            return None
        time.sleep(0.005)
    return None


def one_round(names: list[str], together: bool, idle_s: float = 0.0
              ) -> dict[str, dict[str, float | None]]:
    """Start ``names`` (one after the other, each alone, or all at once); their times, and
    with ``idle_s`` > 0 each node's CPU [cores] over ``idle_s`` seconds after all are up."""
    from dmdsm_common.testing import Graph

    out: dict[str, dict[str, float | None]] = {}
    with tempfile.TemporaryDirectory(prefix='bench_startup_') as d:
        specs = _specs(Path(d))
        groups = [names] if together else [[n] for n in names]
        for group in groups:
            with Graph(name='bench_startup_probe', log_dir=Path(d) / 'logs') as g:
                started = []
                for name in group:
                    pkg, exe, params, _ = specs[name]
                    t0 = time.monotonic()
                    started.append((name, g.start(pkg, exe, params=params), t0))
                times = {name: {'ready_s': None, 'matched_s': None} for name in group}
                deadline = time.monotonic() + 60.0
                while time.monotonic() < deadline:
                    now = time.monotonic()
                    for name, proc, t0 in started:
                        t = times[name]
                        if t['ready_s'] is None and READY.search(proc.output(20000)):
                            t['ready_s'] = now - t0
                        topic = specs[name][3]
                        if (topic is not None and t['matched_s'] is None
                                and g.node.count_subscribers(topic) >= 1):
                            t['matched_s'] = now - t0
                    if all(t['ready_s'] is not None and (t['matched_s'] is not None
                                                         or specs[n][3] is None)
                           for n, t in times.items()):
                        break
                    if not all(proc.alive() for _, proc, _ in started):
                        break
                    time.sleep(0.005)
                if idle_s > 0 and all(proc.alive() for _, proc, _ in started):
                    c0 = {name: cpu_seconds(proc.popen.pid) for name, proc, _ in started}
                    time.sleep(idle_s)
                    for name, proc, _ in started:
                        c1 = cpu_seconds(proc.popen.pid)
                        times[name]['idle_cpu_cores'] = (
                            None if c0[name] is None or c1 is None else (c1 - c0[name]) / idle_s)
                out.update(times)
                for _, proc, _ in started:
                    proc.stop()
    return out


def floor_round() -> dict[str, float | None]:
    """The interpreter alone and a bare rclpy node, started like the nodes."""
    from dmdsm_common.testing import Graph

    out: dict[str, float | None] = {}
    with tempfile.TemporaryDirectory(prefix='bench_startup_') as d, \
            Graph(name='bench_startup_floor', log_dir=Path(d)) as g:
        t0 = time.monotonic()
        p = g.start_command([sys.executable, '-c', 'pass'], 'python_pass')
        p.popen.wait(60)
        out['python_pass_s'] = time.monotonic() - t0
        t0 = time.monotonic()
        p = g.start_command([sys.executable, '-c', BARE_NODE], 'bare_rclpy')
        out['bare_rclpy_node_ready_s'] = _wait_ready(p, t0)
        p.popen.wait(60)
    return out


MODULES = {'tof_node': 'dmdsm_tof.tof_node', 'fusion_node': 'dmdsm_fusion.fusion_node',
           'msm_node': 'dmdsm_msm.msm_node', 'driver_node': 'dmdsm_driver.driver_node',
           'recorder_node': 'dmdsm_driver.recorder_node'}


def import_times() -> dict[str, float]:
    """Seconds to start the interpreter and import each node module (no rclpy.init): the
    import share of the ready time."""
    import subprocess

    out = {}
    for name, mod in MODULES.items():
        t = time.monotonic()
        subprocess.run([sys.executable, '-c', f'import {mod}'], check=False)
        out[name] = time.monotonic() - t
    return out


def _median(vals: list[float | None]) -> float | None:
    v = [x for x in vals if x is not None]
    return statistics.median(v) if v else None


def main() -> int:
    ap = arg_parser(__doc__)
    ap.add_argument('--repeat', type=int, default=None, help='rounds (default 3; --quick 1)')
    args = ap.parse_args()
    repeat = args.repeat or (1 if args.quick else 3)
    names = list(_specs(Path('/tmp')).keys())
    alone, together, floors = [], [], []
    for r in range(repeat):
        say(f'startup: round {r + 1}/{repeat}')
        floors.append(floor_round())
        alone.append(one_round(names, together=False))
        together.append(one_round(names, together=True, idle_s=IDLE_S))
    res: dict = {'repeat': repeat, 'rounds_alone': alone, 'rounds_together': together,
                 'rounds_floor': floors}
    summary = {}
    for name in names:
        summary[name] = {
            'alone_ready_s': _median([a[name]['ready_s'] for a in alone]),
            'alone_matched_s': _median([a[name]['matched_s'] for a in alone]),
            'together_ready_s': _median([a[name]['ready_s'] for a in together]),
            'together_matched_s': _median([a[name]['matched_s'] for a in together]),
        }
        say(f'  {name:14s} ' + '  '.join(f'{k} {v:.2f}' if v is not None else f'{k} -'
                                        for k, v in summary[name].items()))
    res['median'] = summary
    res['floor_median'] = {k: _median([f[k] for f in floors]) for k in floors[0]}
    res['python_plus_import_s'] = import_times()
    say(f"  interpreter + import of the node module: {res['python_plus_import_s']}")
    say(f"  floor: {res['floor_median']}")
    worst_alone = max((s['alone_ready_s'] or float('inf')) for s in summary.values())
    worst_together = max((s['together_ready_s'] or float('inf')) for s in summary.values())
    idle = {name: _median([t[name].get('idle_cpu_cores') for t in together]) for name in names}
    res['idle_cpu_cores'] = idle
    res['idle_cpu_cores_total'] = sum(v for v in idle.values() if v is not None)
    say(f"  idle CPU over {IDLE_S:.0f} s, all five up: "
        + ', '.join(f'{k} {v:.3f}' for k, v in idle.items() if v is not None)
        + f" (total {res['idle_cpu_cores_total']:.3f} cores)")
    res['startup_s'] = worst_alone
    res['startup_together_s'] = worst_together
    res['startup_worst_node'] = max(summary, key=lambda k: summary[k]['alone_ready_s'] or 1e9)
    res['targets'] = {'startup_s': f'<= {TARGET_S} (worst node)'}
    write_fragment(args.json, res)
    return 0


if __name__ == '__main__':
    sys.exit(main())
