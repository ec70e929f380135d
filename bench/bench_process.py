"""`dmdsm process` on a 10 000-pulse bag, wall clock, with a per-stage profile.

    python bench/bench_process.py [--quick] [--pulses N] [--no-profile] [--json OUT]

The bag is made once with ``simulate_to_bag`` from a synthetic scene (the half-filled water
bottle scanned by 40 turntable rings, ``--pulses`` points, default 10 000; ``--quick`` 1 000)
and cached under ``out/bench/``. Then ``dmdsm process BAG -o OUT`` runs as a subprocess,
exactly as a user types it (interpreter start and imports included); ``process_10k_s`` is its
wall time. A second, in-process run of the same work (``pipeline.run`` + ``write_bag``) under
cProfile, on a smaller bag of the same scene (``--profile-pulses``, default 2 000, to keep
``make bench`` short), attributes the time to the stages (cProfile inflates Python-heavy
parts, so the fractions are indicative).
"""

from __future__ import annotations

import cProfile
import os
import pstats
import shutil
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_util import (  # noqa: E402
    CACHE,
    arg_parser,
    ring_scene,
    say,
    scene_file,
    write_fragment,
)

TARGET_S = 10.0

#: functions whose cumulative time is the stage time (module file name, function name)
STAGES = {
    'read_bag': ('pipeline.py', '_raw_chunks'),
    'tof': ('stage.py', 'process_messages'),
    'fuse': ('stage.py', 'fuse_rows'),
    'contour': ('stage.py', 'contour_rows'),
    'boss_classify': ('stage.py', 'classify'),
    'build_map': ('stage.py', 'build_map'),
    'tpr_ablation': ('pipeline.py', 'tpr_ablation'),
    'metrics': ('pipeline.py', 'metrics'),
    'write_bag': ('pipeline.py', 'write_bag'),
}


def make_bag(n: int) -> tuple[Path, float | None]:
    """The cached bag of ring_scene(n) and the time it took to make (None if cached)."""
    from dmdsm_bringup.simulate import simulate_to_bag
    from dmdsm_driver.scene import scene_from_dict

    d = ring_scene(n)
    scene_path = scene_file(d)
    bag = scene_path.with_name(scene_path.stem + '_bag')
    if bag.exists() and (bag / 'metadata.yaml').exists():
        return bag, None
    if bag.exists():
        shutil.rmtree(bag)
    say(f'process: simulating {n} pulses into {bag} (once) ...')
    t = time.perf_counter()
    simulate_to_bag(scene_from_dict(d), bag, show_progress=False,
                    scene_text=scene_path.read_text())
    return bag, time.perf_counter() - t


def run_cli(bag: Path, out: Path) -> tuple[float, str]:
    """Wall time of ``dmdsm process BAG -o OUT`` and its output."""
    if out.exists():
        shutil.rmtree(out)
    exe = shutil.which('dmdsm') or 'dmdsm'
    t = time.perf_counter()
    proc = subprocess.run([exe, 'process', str(bag), '-o', str(out)], capture_output=True,
                          text=True, env={**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE':
                                          'LOCALHOST'}, check=False)
    dt = time.perf_counter() - t
    if proc.returncode != 0:
        raise RuntimeError(f'dmdsm process failed ({proc.returncode}):\n{proc.stderr[-2000:]}')
    return dt, proc.stdout.strip()


def profile_stages(bag: Path, out: Path) -> dict:
    """pipeline.run + write_bag under cProfile, all in one thread (``dmdsm process`` runs
    BOSS and the bag writing on threads of their own): cumulative seconds per stage and the
    top functions by internal time."""
    from dmdsm_bringup import pipeline

    if out.exists():
        shutil.rmtree(out)
    prof = cProfile.Profile()
    t = time.perf_counter()
    prof.enable()
    result = pipeline.run(bag, threads=False)  # cProfile sees one thread: BOSS inline
    pipeline.write_bag(result, out)
    prof.disable()
    total = time.perf_counter() - t
    st = pstats.Stats(prof)
    stages = {}
    for key, (fname, func) in STAGES.items():
        cum = [v[3] for (f, _, fn), v in st.stats.items()
               if fn == func and Path(f).name == fname and
               (key != 'tof' or 'dmdsm_tof' in f) and
               (key != 'contour' or 'dmdsm_fusion' in f) and
               (key not in ('boss_classify', 'build_map') or 'dmdsm_msm' in f)]
        # build_map is also called by tpr_ablation: report the top-level call separately
        stages[key] = float(sum(cum))
    top = []
    for (f, line, fn), (_, nc, tt, ct, _) in sorted(st.stats.items(),
                                                     key=lambda kv: -kv[1][2])[:12]:
        top.append(f'{tt:7.2f} s tottime  {ct:7.2f} s cum  {nc:7d} calls  '
                   f'{Path(f).parent.name}/{Path(f).name}:{line} {fn}')
    shutil.rmtree(out, ignore_errors=True)
    return {'profiled_total_s': total, 'stages_cum_s': stages, 'top_tottime': top,
            'metrics': result.metrics}


def main() -> int:
    ap = arg_parser(__doc__)
    ap.add_argument('--pulses', type=int, default=None, help='pulses in the bag')
    ap.add_argument('--no-profile', action='store_true', help='skip the cProfile run')
    ap.add_argument('--profile-pulses', type=int, default=2000,
                    help='pulses of the (smaller) bag profiled in-process (default 2000)')
    args = ap.parse_args()
    n = args.pulses or (1000 if args.quick else 10_000)
    bag, t_sim = make_bag(n)
    out = CACHE / f'process_out_{n}'
    say(f'process: dmdsm process {bag.name} ({n} pulses) ...')
    t_cli, text = run_cli(bag, out)
    say(f'  dmdsm process: {t_cli:.1f} s  ({text.splitlines()[0] if text else ""})')
    res = {'n_pulses': n, 'bag': str(bag), 'simulate_to_bag_s': t_sim,
           'process_s': t_cli, 'process_pulses_per_s': n / t_cli,
           'command': f'dmdsm process {bag} -o {out}',
           'targets': {'process_10k_s': f'<= {TARGET_S} (10 000 pulses)'}}
    if n == 10_000:
        res['process_10k_s'] = t_cli
    shutil.rmtree(out, ignore_errors=True)
    if not args.no_profile:
        n_prof = min(n, args.profile_pulses)
        pbag = bag if n_prof == n else make_bag(n_prof)[0]
        say(f'  profiling the same work in-process on {n_prof} pulses (cProfile) ...')
        res['profile'] = profile_stages(pbag, CACHE / f'process_prof_{n_prof}')
        res['profile']['n_pulses'] = n_prof
        for k, v in res['profile']['stages_cum_s'].items():
            say(f'    {k:30s} {v:7.2f} s')
    write_fragment(args.json, res)
    return 0


if __name__ == '__main__':
    sys.exit(main())
