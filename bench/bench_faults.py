"""Kill each node with SIGKILL mid-stream and restart it: do the others keep running, and how
fast does the pulse stream recover?

    python bench/bench_faults.py [--quick] [--rate 100] [--down 3] [--json OUT]

The live graph on the simulated sensor (virtual device on a pty, looping the half-filled water
bottle scan forever, ``--rate`` pulses/s) -> driver_node -> tof_node -> fusion_node ->
msm_node, recorder_node recording. For each victim in turn (driver_node, tof_node,
fusion_node, msm_node, recorder_node): SIGKILL, ``--down`` seconds down, restart with the
same parameters, then wait (at most 60 s) for the stream to come back. Reported per victim:

* ``others_alive``: every other process still running during and after the outage;
* ``recovery_s``: restart -> the stream flows again: more fused points (msm_node: a map from
  the new process; recorder_node: its new bag records /dmdsm/raw and fused points flow);
  ``restarted_bag_raw``: RawScans in the restarted recorder's bag;
* ``missing_seqs``: seqs the probe never received on /dmdsm/fusion/points between the last
  one fused before the kill and the newest one 1 s after recovery (the device numbers its
  pulses consecutively): what the outage cost (VOLATILE topics: what is published while no
  reader exists is gone by design);
* a killed recorder's own bag is left provisional (``dmdsm recover`` makes it readable; its
  loss, <= 1 s, is measured in ``make test``).

Loopback only (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, set by the harness).
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_util import CACHE, arg_parser, say, write_fragment  # noqa: E402

VICTIMS = ('driver_node', 'tof_node', 'fusion_node', 'msm_node', 'recorder_node')


def main() -> int:
    ap = arg_parser(__doc__)
    ap.add_argument('--rate', type=float, default=100.0, help='pulses/s')
    ap.add_argument('--down', type=float, default=3.0, help='seconds each victim stays dead')
    args = ap.parse_args()
    from sensor_msgs.msg import PointCloud2

    from dmdsm_bringup.graph import _exe
    from dmdsm_common.pointcloud import to_array
    from dmdsm_common.qos import throttled
    from dmdsm_common.testing import Graph
    from dmdsm_driver.driver_node import rig_parameters
    from dmdsm_driver.scene import load_scene, scene_path

    scene_file = scene_path('water_bottle')
    scene = load_scene(scene_file)
    work = CACHE / 'faults'
    if work.exists():
        import shutil

        shutil.rmtree(work)
    work.mkdir(parents=True)
    link = work / 'sensor.pty'
    victims = VICTIMS[1:3] if args.quick else VICTIMS
    params = {
        'tof_node': ('dmdsm_tof', {}),
        'fusion_node': ('dmdsm_fusion', {}),
        'msm_node': ('dmdsm_msm', {'model': 'water_bottle'}),
        'recorder_node': ('dmdsm_driver', {'output': str(work / 'bag')}),
        'driver_node': ('dmdsm_driver', {'port': str(link), 'frame_id': scene.frame_id,
                                         'reconnect_max_s': 0.2,
                                         **rig_parameters(scene.rig)}),
    }
    results: dict[str, Any] = {}
    with Graph(name='bench_faults', log_dir=work / 'logs') as g:
        fused = g.collect('/dmdsm/fusion/points', PointCloud2)
        maps = g.collect('/dmdsm/msm/map', PointCloud2, qos=throttled())
        procs: dict[str, Any] = {}

        def start(name: str, bag_suffix: str = '') -> None:
            pkg, p = params[name]
            if name == 'recorder_node' and bag_suffix:
                p = {**p, 'output': str(work / f'bag{bag_suffix}')}
            procs[name] = g.start(pkg, name, params=p)

        for name in ('tof_node', 'fusion_node', 'msm_node', 'recorder_node', 'driver_node'):
            start(name)
        g.wait_until(lambda: g.node.count_subscribers('/dmdsm/raw') >= 3, 60.0,
                     'tof, msm and recorder on /dmdsm/raw', list(procs.values()))
        device = g.start_command([str(_exe('dmdsm_driver', 'virtual_device')), '--scene',
                                  str(scene_file), '--count', '0', '--rate', str(args.rate),
                                  '--link', str(link)], 'virtual_device')
        g.wait_until(lambda: len(fused) >= 50, 90.0, 'the first 50 fused pulses',
                     [*procs.values(), device])

        def seqs() -> np.ndarray:
            out = [to_array(m)['seq'] for m in fused.snapshot()]
            return np.concatenate(out) if out else np.zeros(0, np.uint32)

        for k, victim in enumerate(victims):
            time.sleep(2.0)
            before = seqs()
            last_seq = int(before.max()) if before.size else -1
            os.killpg(procs[victim].pid, signal.SIGKILL)
            procs[victim].popen.wait(timeout=10)
            t_kill = time.monotonic()
            others = [p for n, p in procs.items() if n != victim] + [device]
            time.sleep(args.down)
            alive_down = all(p.alive() for p in others)
            start(victim, bag_suffix=f'_{k}')
            t_start = time.monotonic()
            n_at_start, n_maps = len(fused), len(maps)
            recovered = None
            deadline = t_start + 60.0
            while time.monotonic() < deadline:
                if victim == 'msm_node':  # a map from the new process
                    ok = len(maps) > n_maps
                elif victim == 'recorder_node':  # it records /dmdsm/raw again
                    meta = work / f'bag_{k}' / 'metadata.yaml'
                    ok = (meta.exists() and '/dmdsm/raw' in meta.read_text()
                          and len(fused) > n_at_start)
                else:
                    ok = len(fused) > n_at_start + 5
                if ok:
                    recovered = time.monotonic() - t_start
                    break
                time.sleep(0.05)
            time.sleep(1.0)
            after = seqs()
            newer = np.unique(after[after > last_seq])
            first_new = int(newer[0]) if newer.size else None
            # pulses sent after the last one fused before the kill that never came out, up to
            # the newest fused one (at 100/s the graph keeps up: nothing is still in flight)
            missing = int(newer[-1]) - last_seq - newer.size if newer.size else None
            results[victim] = {
                'others_alive': bool(alive_down and all(p.alive() for p in others)),
                'recovery_s': recovered, 'down_s': t_start - t_kill,
                'missing_seqs': missing, 'first_seq_after_kill': first_new,
                'restarted_alive': procs[victim].alive()}
            say(f'faults: {victim}: others alive {results[victim]["others_alive"]}, '
                f'recovered in {recovered if recovered is None else round(recovered, 2)} s '
                f'after restart, {missing} pulses missing')
        device.stop()
        for name in ('driver_node', 'tof_node', 'fusion_node', 'msm_node', 'recorder_node'):
            procs[name].stop()
    if 'recorder_node' in results:
        from dmdsm_driver.bag import BagReader

        k = victims.index('recorder_node')
        with BagReader(work / f'bag_{k}') as r:
            raw = r.topics.get('/dmdsm/raw')
            results['recorder_node']['restarted_bag_raw'] = raw.count if raw else 0
    all_ok = all(r['others_alive'] and r['recovery_s'] is not None and r['restarted_alive']
                 for r in results.values())
    write_fragment(args.json, {'faults': results, 'faults_all_recovered': all_ok,
                               'rate': args.rate, 'down_s': args.down,
                               'command': 'python bench/bench_faults.py'})
    return 0


if __name__ == '__main__':
    sys.exit(main())
