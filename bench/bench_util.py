"""Shared helpers of the benchmarks (not a benchmark itself).

Single-core set-up, synthetic scenes with many points, cached simulated pulses, timing,
/proc readers and the JSON fragment each ``bench_*.py`` writes for ``run_all.py``.

Benchmarks are not tests: nothing here asserts on a timing.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
CACHE = ROOT / 'out' / 'bench'           # out/ is git-ignored
SINGLE_CORE_ENV = {'OMP_NUM_THREADS': '1', 'OPENBLAS_NUM_THREADS': '1', 'MKL_NUM_THREADS': '1',
                   'NUMEXPR_NUM_THREADS': '1', 'VECLIB_MAXIMUM_THREADS': '1'}


def single_core() -> None:
    """One BLAS/OpenMP thread for this process. Call before numpy is imported (it is also
    enforced afterwards with threadpoolctl where available)."""
    os.environ.update(SINGLE_CORE_ENV)
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:  # pragma: no cover - threadpoolctl ships with scikit-learn
        pass


def ring_scene(n_points: int, rings: int | None = None, seed: int = 7) -> dict[str, Any]:
    """The half-filled water bottle scanned by ``rings`` turntable rings (10 mm stand-off,
    heights 30-170 mm across the water line at 90 mm), ``n_points`` pulses in all.

    A scene dict for :func:`dmdsm_driver.scene.scene_from_dict`; classes pet|air, pet|water
    (the shipped water_bottle classifier fits).
    """
    import yaml

    from dmdsm_driver.scene import scene_path

    d = yaml.safe_load(scene_path('water_bottle').read_text())
    rings = rings or max(1, min(40, n_points // 250))
    per = [n_points // rings + (1 if k < n_points % rings else 0) for k in range(rings)]
    heights = [0.03 + 0.14 * k / max(1, rings - 1) for k in range(rings)]
    d['name'] = f'bench_rings_{n_points}'
    d['description'] = f'water bottle, {rings} turntable rings, {n_points} pulses (bench)'
    d['seed'] = seed
    d['scans'] = [{'type': 'turntable', 'radius': 0.043, 'height': float(h),
                   'angles_deg': [0.0, 360.0 * (1.0 - 1.0 / p)], 'points': int(p)}
                  for h, p in zip(heights, per)]
    return d


def scene_file(d: dict[str, Any]) -> Path:
    """Write a scene dict to a YAML file in the cache (named by its content) and return it."""
    import yaml

    text = yaml.safe_dump(d, sort_keys=False)
    path = CACHE / f"{d['name']}-{hashlib.sha1(text.encode()).hexdigest()[:8]}.yaml"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return path


def simulated_batch(n_points: int, log: Callable[[str], None] = print) -> Any:
    """A simulator PulseBatch of :func:`ring_scene` (n_points), cached as .npz."""
    import numpy as np

    from dmdsm_driver.scene import scene_from_dict
    from dmdsm_driver.simulator import PulseBatch, Simulator

    d = ring_scene(n_points)
    path = scene_file(d).with_suffix('.batch.npz')
    if path.exists():
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z['meta']))
            arrays = {k: z[k] for k in z.files if k != 'meta'}
        return PulseBatch(**meta, **arrays)
    t = time.perf_counter()
    batch = Simulator(scene_from_dict(d)).run()
    log(f'  simulated {n_points} pulses in {time.perf_counter() - t:.1f} s (cached in {path})')
    meta, arrays = {}, {}
    for f in PulseBatch.__dataclass_fields__:
        v = getattr(batch, f)
        if isinstance(v, np.ndarray):
            arrays[f] = v
        elif v is not None:
            meta[f] = list(v) if f == 'class_names' else v
    np.savez(path, meta=np.array(json.dumps(meta)), **arrays)
    return batch


def raw_arrays(batch: Any, idx: Any = None) -> Any:
    """RawArrays (what the tof stage takes) of a PulseBatch, optionally rows ``idx``."""
    import numpy as np

    from dmdsm_common.messages import RawArrays

    n = len(batch.seq)
    idx = np.arange(n) if idx is None else np.asarray(idx)
    return RawArrays(frame_id=[batch.frame_id] * idx.size, stamp_ns=batch.stamp_ns[idx],
                     seq=np.arange(idx.size, dtype=np.uint64),
                     scan_id=batch.scan_id[idx].astype(np.uint32),
                     sample_rate=np.full(idx.size, batch.sample_rate),
                     voltage=np.ascontiguousarray(batch.voltage[idx], dtype=np.float32),
                     position=batch.position[idx], position_cov=batch.position_cov[idx],
                     direction=batch.direction[idx], direction_cov=batch.direction_cov[idx])


def best_of(fn: Callable[[], Any], repeat: int = 5, min_time: float = 0.0) -> float:
    """Best wall time [s] of ``repeat`` calls (after one warm-up call); at least one call
    more while the total is below ``min_time``."""
    fn()
    times: list[float] = []
    total = 0.0
    while len(times) < repeat or total < min_time:
        t = time.perf_counter()
        fn()
        dt = time.perf_counter() - t
        times.append(dt)
        total += dt
        if len(times) > 1000:
            break
    return min(times)


def median_of(fn: Callable[[], Any], repeat: int = 3) -> float:
    """Median wall time [s] of ``repeat`` calls (no warm-up)."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


# -- /proc -------------------------------------------------------------------------------------
CLK_TCK = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid: int) -> float | None:
    """utime + stime of a process (all its threads) [s], None if it is gone."""
    try:
        text = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return None
    fields = text[text.rindex(')') + 2:].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def rss_mb(pid: int) -> float | None:
    """Resident set size of a process [MB], None if it is gone."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def machine_jiffies() -> list[int] | None:
    """The machine's CPU time counters (``/proc/stat`` first line: user, nice, system, idle,
    iowait, irq, softirq, steal) [clock ticks], or None off Linux."""
    try:
        return [int(v) for v in Path('/proc/stat').read_text().split('\n', 1)[0].split()[1:9]]
    except (OSError, ValueError):
        return None


def machine_cpu(j0: list[int] | None, j1: list[int] | None) -> dict[str, float] | None:
    """Fractions of the machine's CPU time between two :func:`machine_jiffies` readings:
    ``busy`` (not idle / iowait), ``user``, ``system`` (+ irq, softirq) and ``steal`` (what
    the hypervisor gave another guest). ``busy`` near 1 means every core was in use: the
    figures of such a run measure the machine's capacity, not only the code."""
    if j0 is None or j1 is None:
        return None
    d = [b - a for a, b in zip(j0, j1)]
    total = sum(d) or 1
    return {'busy': round(1.0 - (d[3] + d[4]) / total, 4),
            'user': round((d[0] + d[1]) / total, 4),
            'system': round((d[2] + d[5] + d[6]) / total, 4),
            'steal': round(d[7] / total, 4)}


def machine_speed_ms(n: int = 1_000_000) -> float:
    """Milliseconds a fixed pure-Python loop takes (best of 3): this machine's speed at the
    moment, to compare runs made hours apart (it drifts by up to 2x here)."""
    best = float('inf')
    for _ in range(3):
        t = time.perf_counter()
        s = 0
        for i in range(n):
            s += i
        best = min(best, time.perf_counter() - t)
    return round(best * 1e3, 1)


def machine() -> dict[str, Any]:
    """Context of a measurement: time, load average, cores."""
    return {'utc': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
            'loadavg_1m': os.getloadavg()[0], 'cores': os.cpu_count(),
            'python': sys.version.split()[0]}


# -- fragments ---------------------------------------------------------------------------------
def arg_parser(doc: str | None) -> argparse.ArgumentParser:
    """Common options: --json OUT (fragment for run_all), --quick."""
    ap = argparse.ArgumentParser(description=(doc or '').split('\n')[0])
    ap.add_argument('--json', type=Path, help='write the result fragment here')
    ap.add_argument('--quick', action='store_true', help='small sizes / short runs')
    return ap


def write_fragment(path: Path | None, data: dict[str, Any]) -> None:
    """Print the fragment and write it for run_all (atomic)."""
    data = {**data, 'machine': machine()}
    text = json.dumps(data, indent=1, sort_keys=True, default=_json_default)
    if path is None:
        print(text)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix('.tmp')
    tmp.write_text(text + '\n')
    tmp.replace(path)


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f'not JSON serialisable: {type(o)}')


def say(text: str) -> None:
    """Progress line on stderr (stdout is left for the fragment)."""
    print(text, file=sys.stderr, flush=True)
