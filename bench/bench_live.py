"""The live graph at rising pulse rates: loss, latency, CPU and memory per node.

    python bench/bench_live.py [--quick] [--duration S] [--rates 500,1000,2000,5000]
                               [--all-rates] [--no-reset] [--json OUT]

For each rate the graph of ``dmdsm run --sim`` is started with the process harness
(:class:`dmdsm_common.testing.Graph`): ``virtual_device`` serving a synthetic scene (the
half-filled water bottle, 10 turntable rings, 2 000 pulses, repeated with seq continuing) on
a pseudo-terminal at ``--rate`` for ``--duration`` seconds (default 60, ``--quick`` 10),
``driver_node`` reading it byte for byte, ``tof_node``, ``fusion_node``, ``msm_node``
(shipped water_bottle model) and ``recorder_node`` recording every topic. Default
parameters everywhere.

Counted end to end: frames the device sent (its ``--report``), RawScans the driver published
and pulses the tof node published (their /diagnostics counters), fused-point messages the
probe received (one per pulse, also for a pulse without echo) and messages in the recorded
bag (its metadata). ``lost`` = sent - fused received by the end of the drain (all received,
no new fused message for 20 s, or 30 s after the device finished): pulses still queued in
the KEEP_ALL queues then count as lost. A rate whose backlog exceeds 10 s of pulses after
15 s of streaming is aborted (the device is stopped) and counts as lossy. Latency: probe
receive time (wall clock) - header stamp (the device's trigger time on the wall clock) of
every fused message; per stage (``stage_latency_ms``), from the recorded bag, whose log
times are the writers' publication times: device trigger -> driver publication -> tof
publication -> fusion publication. CPU per node:
utime + stime from /proc/<pid>/stat between the first fused message and the end of the drain,
in cores (1.0 = one core busy; the device: its last reading before it exited, over the
same window). Before the recorder is stopped (last), the bench waits until its per-pulse
``recorded/<topic>`` counters have not grown for 3 s (at most 30 s), so that a recorder
backlog still in DDS is not cut off by the stop. Memory: RSS at the first fused message
and at the end. OS wake-up latency (``wakeup_probe.py``, a process that sleeps 1 ms in a
loop and records how late it woke): 5 s on the idle machine before the graph starts, and
while the graph streams, side by side; no hop of the graph can be faster than that.
The machine: ``machine_cpu``, the busy / user / system / steal fractions of all cores over the
same window (``/proc/stat``; busy near 1: the run measured the machine's capacity, and its
latency is queueing), and ``machine_speed_ms``, a fixed pure-Python loop timed before the
graph starts (this VM's speed drifts by up to 2x over hours; compare runs with it).

Each repetition of the scene is one object scan: unless ``--no-reset``, the probe calls
``/dmdsm/fusion/reset`` and ``/dmdsm/msm/reset`` every 2 000 fused pulses, as a robot does
between objects (without it the contour and map grow to rate x duration points, which no
real scan has).

The escalation stops after the first rate at or above the 1000/s target that loses pulses
(``--all-rates`` runs them all); the lower rates and 1000/s always run. When none of them is
lossless, ``--fallback-rate`` (default 100/s) is tried, so the result names a working rate.

Priorities: every node at its default ``cpu_priority`` (``normal``; msm_node's and the
recorder's intake threads at their default ``intake_priority`` ``realtime``), the virtual
device at its default ``realtime`` (Linux ``SCHED_RR`` where this user may: it stands in for
a DAQ, whose triggers no host load delays), the probe at the driver's priority (recorded as
``probe_priority``).

Latency is taken twice: by the probe in this process (``latency_ms``, the headline; its
intake thread shares the GIL with this script's bookkeeping) and by a consumer process that
does nothing else (``latency_probe.py``, at the driver's priority: ``consumer_latency_ms``),
as a grasp planner's perception subscriber would run.

Peer runs (unless ``--no-peer``), at most 30 s each: 1000 pulses/s with fusion_node's
contour off (``contour_rate:=0``), to separate the per-pulse path from the contour thread;
1000 pulses/s with driver, tof and fusion at ``cpu_priority:=realtime`` and the probe's
intake thread so too (a grasp planner that wants the latency runs its subscriber so): what
real-time priority for the per-pulse path buys (it is not the default: on slow stretches of
this machine it stalls for seconds at the device -> driver hop, docs/performance.md); 100
pulses/s with default parameters, the same graph at a tenth of the load.
"""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from bench_util import (  # noqa: E402
    CACHE,
    arg_parser,
    cpu_seconds,
    machine_cpu,
    machine_jiffies,
    machine_speed_ms,
    ring_scene,
    rss_mb,
    say,
    scene_file,
    write_fragment,
)

TARGET_RATE = 1000
TARGET_P99_MS = 20.0
SCENE_POINTS = 2000
FUSED = '/dmdsm/fusion/points'
RAW = '/dmdsm/raw'
QUIET_S = 20.0     # drain: stop after this long without a new fused message
DRAIN_S = 30.0     # drain: at most this long after the device finished
BACKLOG_AFTER_S = 15.0
BACKLOG_S = 10.0   # abort a rate whose backlog exceeds this many seconds of pulses
#: /diagnostics counters sampled once a second (per-stage rates during the run)
SERIES = (('driver_node', 'published'), ('tof_node', 'received'), ('tof_node', 'published'),
          ('fusion_node', 'received'), ('fusion_node', 'published'),
          ('msm_node', 'received.raw'), ('msm_node', 'received.fused'),
          ('msm_node', 'classified'), ('recorder_node', 'recorded/dmdsm/raw'),
          ('recorder_node', 'recorded/dmdsm/fusion/points'))
#: the nodes every pulse passes through before it is a fused point (the real-time peer)
PER_PULSE_NODES = ('driver_node', 'tof_node', 'fusion_node')
#: overrides that put the per-pulse path at real-time priority (the peer; bench_soak --realtime)
REALTIME_PATH: dict[str, dict[str, Any]] = {n: {'cpu_priority': 'realtime'}
                                            for n in PER_PULSE_NODES}
NODES = ('driver_node', 'tof_node', 'fusion_node', 'msm_node', 'recorder_node',
         'virtual_device')


class FusedProbe:
    """Receive times, publication times (the writer's source timestamp) and header stamps of
    every fused-point message, taken as serialised bytes (the stamp read from the CDR)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.recv_ns: list[int] = []
        self.pub_ns: list[int] = []
        self.stamp_ns: list[int] = []

    def __call__(self, data: bytes, info: dict[str, Any]) -> None:
        t = time.time_ns()
        sec, nsec = struct.unpack_from('<iI', data, 4)  # header.stamp after the CDR head
        with self.lock:
            self.recv_ns.append(t)
            self.pub_ns.append(int(info.get('source_timestamp') or 0))
            self.stamp_ns.append(sec * 1_000_000_000 + nsec)

    def __len__(self) -> int:
        with self.lock:
            return len(self.recv_ns)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(receive, publication, stamp) times [ns]."""
        with self.lock:
            return (np.array(self.recv_ns, np.int64), np.array(self.pub_ns, np.int64),
                    np.array(self.stamp_ns, np.int64))


class DiagProbe:
    """Last /diagnostics key/values per status name."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.last: dict[str, dict[str, str]] = {}

    def __call__(self, msg: Any) -> None:
        with self.lock:
            for st in msg.status:
                self.last[st.name] = {kv.key: kv.value for kv in st.values}

    def snapshot(self) -> dict[str, dict[str, str]]:
        with self.lock:
            return {k: dict(v) for k, v in self.last.items()}

    def get(self, node: str, key: str) -> int | None:
        with self.lock:
            v = self.last.get('/' + node, {}).get(key)
        return int(v) if v is not None and v.lstrip('-').isdigit() else None


def probe_thread_priority(intake: Any) -> str:
    """Put the probe's intake thread at ``realtime`` (the stages' priority); returns the
    priority it runs at (``normal`` where the OS refuses)."""
    from dmdsm_common.threads import set_thread_priority

    try:
        set_thread_priority(intake.native_id, 'realtime')
    except OSError as exc:
        say(f'  probe stays at normal priority: {exc}')
        return 'normal'
    return 'realtime'


def _percentiles(lat_ms: np.ndarray) -> dict[str, float | None]:
    if lat_ms.size == 0:
        return {k: None for k in ('p50', 'p90', 'p99', 'max', 'mean')}
    return {'p50': float(np.percentile(lat_ms, 50)), 'p90': float(np.percentile(lat_ms, 90)),
            'p99': float(np.percentile(lat_ms, 99)), 'max': float(lat_ms.max()),
            'mean': float(lat_ms.mean())}


def bag_counts(bag: Path) -> dict[str, int]:
    """Messages per topic of a closed bag (its summary), {} if unreadable."""
    from dmdsm_driver.bag import BagReader

    try:
        with BagReader(bag) as r:
            return {t: info.count for t, info in r.topics.items()}
    except Exception as exc:  # noqa: BLE001 - report, do not crash the bench
        say(f'  cannot read the recorded bag {bag}: {exc}')
        return {}


WAKEUP_PROBE = Path(__file__).resolve().parent / 'wakeup_probe.py'


def start_wakeup_probe(duration: float) -> subprocess.Popen:
    """``wakeup_probe.py`` in a process of its own for ``duration`` s (JSON on stdout)."""
    return subprocess.Popen([sys.executable, str(WAKEUP_PROBE), '--duration', f'{duration:.1f}'],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)


def wakeup_result(proc: subprocess.Popen) -> dict[str, Any]:
    """The probe's percentiles, or {} if it failed (the bench goes on)."""
    try:
        out, _ = proc.communicate(timeout=60.0)
        return json.loads(out)
    except Exception as exc:  # noqa: BLE001 - a diagnostic, not a result
        proc.kill()
        say(f'  wake-up probe failed: {exc!r}')
        return {}


#: pulse rate [1/s] of the low-load peer run
LOW_RATE = 100.0

#: stages of the per-stage latency: (name, topic whose publication ends it)
STAGES = (('device_to_driver', RAW), ('tof', '/dmdsm/tof/points'), ('fusion', FUSED))


def stage_latency(bag: Path) -> dict[str, Any]:
    """Per-stage latency percentiles [ms] from the recorded bag: a message's log time there
    is its writer's source timestamp (publication time), and every stage copies the pulse's
    header stamp (the device's trigger time), so for each pulse: driver publication - trigger,
    tof publication - driver publication, fusion publication - tof publication."""
    from dmdsm_driver.bag import BagReader

    pub: dict[str, dict[int, int]] = {t: {} for _, t in STAGES}
    try:
        with BagReader(bag) as r:
            for rec in r.records(list(pub)):
                sec, nsec = struct.unpack_from('<iI', rec.data, 4)  # header.stamp after CDR head
                pub[rec.topic].setdefault(sec * 1_000_000_000 + nsec, rec.t_ns)
    except Exception as exc:  # noqa: BLE001 - report, do not crash the bench
        say(f'  cannot read the recorded bag {bag}: {exc}')
        return {}
    stamps = sorted(set.intersection(*(set(v) for v in pub.values())))
    if not stamps:
        return {}
    st = np.array(stamps, np.int64)
    times = [st] + [np.array([pub[t][s] for s in stamps], np.int64) for _, t in STAGES]
    return {name: _percentiles((times[i + 1] - times[i]) / 1e6)
            for i, (name, _) in enumerate(STAGES)}


def run_rate(rate: float, duration: float, scene_path: Path, reset_every: int | None,
             work: Path, params: dict[str, dict[str, Any]] | None = None, tag: str = '',
             keep_bag: bool = False, composed: bool = False) -> dict[str, Any]:
    """One run of the graph at ``rate`` pulses/s for ``duration`` s; see module doc.
    ``params``: parameter overrides per node name (``{'fusion_node': {'contour_rate': 0.0}}``);
    ``tag``: suffix of this run's files in ``work`` (a peer run). The probe's intake thread
    runs at driver_node's ``cpu_priority`` when that is ``realtime`` (a grasp planner that
    wants the latency runs its subscriber so as well), else at normal priority.
    ``keep_bag``: leave the recorded bag in ``work`` (``rec_<rate><tag>``) for a look at
    single pulses; otherwise it is removed. ``composed``: tof, fusion and msm in one process
    (``dmdsm run --composed``'s ``stages``; CPU reported as ``stages``)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import PointCloud2
    from std_srvs.srv import Trigger

    from dmdsm_common.memory import freeze_startup_objects
    from dmdsm_common.node import PolledIntake
    from dmdsm_common.qos import reliable_keep_all
    from dmdsm_common.testing import Graph, executable
    from dmdsm_driver.driver_node import TABLE, rig_parameters
    from dmdsm_driver.scene import load_scene

    scene = load_scene(scene_path)
    count = int(round(rate * duration))
    params = params or {}
    tag = f'{int(rate)}{tag}'
    record = work / f'rec_{tag}'
    report_path = work / f'device_{tag}.json'
    for p in (record, report_path):
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
    log_dir = work / f'logs_{tag}'
    shutil.rmtree(log_dir, ignore_errors=True)
    out: dict[str, Any] = {'rate': rate, 'duration_s': duration, 'count': count,
                           'params': params}
    out['machine_speed_ms'] = machine_speed_ms()  # before the graph starts: the idle machine
    probe, diag = FusedProbe(), DiagProbe()
    # the OS wake-up latency on the idle machine, before any node runs (the peer of the one
    # measured while the graph streams)
    out['wakeup_idle_ms'] = wakeup_result(start_wakeup_probe(min(5.0, duration)))
    with Graph(name='bench_live_probe', log_dir=log_dir) as g:
        # taken every millisecond by a thread, not the executor (cheaper, and the probe's
        # own scheduling delay is what the receive latency adds to the publication latency)
        intake = PolledIntake(g.node, 0.001)
        intake.subscribe(PointCloud2, FUSED, probe, reliable_keep_all(), raw=True,
                         with_info=True)
        g.node.create_subscription(DiagnosticArray, '/diagnostics', diag, 100)
        # the collector's full passes over this process's start-up objects would stall the
        # probe's thread (GIL) and count as latency: frozen, as the nodes freeze theirs
        freeze_startup_objects()
        resets = [g.node.create_client(Trigger, s) for s in ('/dmdsm/fusion/reset',
                                                              '/dmdsm/msm/reset')]
        driver_priority = params.get('driver_node', {}).get(
            'cpu_priority', TABLE['cpu_priority'].default)
        out['probe_priority'] = (probe_thread_priority(intake)
                                 if driver_priority == 'realtime' else 'normal')
        # the consumer in a process of its own (latency_probe.py), at the driver's priority
        consumer_path = work / f'consumer_{tag}.npy'
        consumer_path.unlink(missing_ok=True)
        consumer = g.start_command(
            [sys.executable, str(Path(__file__).resolve().parent / 'latency_probe.py'),
             '--out', str(consumer_path), '--priority',
             'realtime' if driver_priority == 'realtime' else 'normal'], 'latency_probe')
        procs = {'recorder_node': g.start('dmdsm_driver', 'recorder_node', params={
            'output': str(record), **params.get('recorder_node', {})})}
        stage_params = {'tof_node': params.get('tof_node') or {},
                        'fusion_node': params.get('fusion_node') or {},
                        'msm_node': {'model': 'water_bottle', **params.get('msm_node', {})}}
        if composed:
            # per-node values in a parameter file: a -p would reach all three nodes
            overrides = log_dir / 'stages_overrides.yaml'
            overrides.write_text(yaml.safe_dump({n: {'ros__parameters': p}
                                                 for n, p in stage_params.items() if p}))
            procs['stages'] = g.start('dmdsm_bringup', 'stages',
                                      ros_args=['--params-file', str(overrides)])
        else:
            for node, pkg in (('tof_node', 'dmdsm_tof'), ('fusion_node', 'dmdsm_fusion'),
                              ('msm_node', 'dmdsm_msm')):
                procs[node] = g.start(pkg, node, params=stage_params[node] or None)
        plist = list(procs.values())
        g.wait_until(lambda: g.node.count_subscribers(RAW) >= 2, 60.0, 'tof + msm on raw', plist)
        g.wait_until(lambda: g.node.count_publishers(FUSED) >= 1, 60.0, 'fusion_node', plist)
        link = log_dir / 'sensor.pty'
        procs['driver_node'] = g.start('dmdsm_driver', 'driver_node', params={
            'port': str(link), 'frame_id': scene.frame_id, 'reconnect_max_s': 0.2,
            **rig_parameters(scene.rig), **params.get('driver_node', {})})
        plist = list(procs.values())
        g.wait_until(lambda: g.node.count_subscribers(RAW) >= 3, 60.0,
                     'tof, msm and the recorder on raw', plist)
        g.wait_until(lambda: g.node.count_subscribers(FUSED) >= 4, 60.0,
                     'the two probes, msm and the recorder on fused', [*plist, consumer])
        t_dev = time.monotonic()
        procs['virtual_device'] = g.start_command(
            [str(executable('dmdsm_driver', 'virtual_device')), '--scene', str(scene_path),
             '--count', str(count), '--rate', str(rate), '--link', str(link), '--report',
             str(report_path)], 'virtual_device')
        g.wait_until(lambda: len(probe) >= 1, 120.0, 'the first fused point', plist)
        t0 = time.monotonic()
        out['device_start_to_first_fused_s'] = t0 - t_dev
        pids = {k: p.pid for k, p in procs.items()}
        cpu0 = {k: cpu_seconds(pid) for k, pid in pids.items()}
        jiffies0 = machine_jiffies()
        rss0 = {k: rss_mb(pid) for k, pid in pids.items()}
        next_reset = reset_every
        n_resets = 0
        last_n, last_change = 0, time.monotonic()
        dev = procs['virtual_device']
        t_dev_end = None
        rss_peak = dict(rss0)
        wakeup = start_wakeup_probe(max(1.0, min(count / rate, duration) - 2.0))
        cpu_dev_last = cpu0['virtual_device']
        series: list[tuple[float, dict[str, int | None]]] = []
        next_sample = time.monotonic()
        while True:
            now = time.monotonic()
            n = len(probe)
            if n != last_n:
                last_n, last_change = n, now
            if next_reset is not None and n >= next_reset:
                for c in resets:
                    if c.service_is_ready():
                        c.call_async(Trigger.Request())
                n_resets += 1
                next_reset += reset_every
            for k, pid in pids.items():
                r = rss_mb(pid)
                if r is not None and (rss_peak.get(k) or 0) < r:
                    rss_peak[k] = r
            c = cpu_seconds(pids['virtual_device'])
            if c is not None:
                cpu_dev_last = c
            if now >= next_sample:
                series.append((now - t0, {f'{nd}:{k}': diag.get(nd, k) for nd, k in SERIES}
                               | {'probe:fused': n}
                               | {f'rss_mb:{k}': rss_mb(pid) for k, pid in pids.items()}))
                next_sample = now + 1.0
            if t_dev_end is None and not dev.alive():
                t_dev_end = now
            backlog = min(count, rate * (now - t0)) - n
            if t_dev_end is None and now - t0 > BACKLOG_AFTER_S and backlog > BACKLOG_S * rate:
                out['aborted'] = (f'backlog of {backlog:.0f} pulses ({backlog / rate:.0f} s) '
                                  f'after {now - t0:.0f} s: the graph does not keep up')
                say(f'  rate {rate}: {out["aborted"]}; stopping this rate')
                dev.stop(timeout=10.0)
                t_dev_end = time.monotonic()
            if t_dev_end is not None and (n >= count or now - last_change > QUIET_S
                                          or now - t_dev_end > DRAIN_S):
                break
            for k, p in procs.items():
                if k != 'virtual_device' and not p.alive():
                    out['died'] = f'{k}: {p.output(1500)}'
                    break
            if 'died' in out:
                break
            time.sleep(0.05)
        t1 = time.monotonic()
        out['wakeup_streaming_ms'] = wakeup_result(wakeup)
        cpu1 = {k: cpu_seconds(pid) for k, pid in pids.items()}
        out['machine_cpu'] = machine_cpu(jiffies0, machine_jiffies())
        cpu1['virtual_device'] = cpu_dev_last  # it has exited: its last reading
        rss1 = {k: rss_mb(pid) for k, pid in pids.items()}
        # let the recorder catch up with what DDS still holds for it (its counter stops
        # growing), so that stopping it does not cut off a backlog
        def per_pulse_recorded() -> tuple:
            return tuple(diag.get('recorder_node', 'recorded' + t)
                         for t in (RAW, '/dmdsm/tof/points', FUSED))

        t_rec = time.monotonic()
        last_rec, last_rec_change = per_pulse_recorded(), time.monotonic()
        while time.monotonic() - last_rec_change < 3.0 and time.monotonic() - t_rec < DRAIN_S:
            time.sleep(0.2)
            cur = per_pulse_recorded()
            if cur != last_rec:
                last_rec, last_rec_change = cur, time.monotonic()
        out['recorder_catch_up_s'] = last_rec_change - t_rec
        time.sleep(1.5)  # one more /diagnostics period for the final counters
        out['driver_published'] = diag.get('driver_node', 'published')
        out['tof_published'] = diag.get('tof_node', 'published')
        out['fusion_published'] = diag.get('fusion_node', 'published')
        out['msm_classified'] = diag.get('msm_node', 'classified')
        out['msm_maps'] = diag.get('msm_node', 'maps')
        out['fusion_contours'] = diag.get('fusion_node', 'contours')
        out['recorder_recorded'] = diag.get('recorder_node', 'recorded')
        window = t1 - t0
        out['window_s'] = window
        out['cpu_cores'] = {k: (None if cpu1[k] is None or cpu0[k] is None
                                else (cpu1[k] - cpu0[k]) / window) for k in pids}
        out['rss_mb'] = {k: {'start': rss0[k], 'end': rss1[k], 'peak': rss_peak.get(k)}
                         for k in pids}
        out['resets'] = n_resets
        out['counter_series'] = series
        # stop in pipeline order, the recorder last (it closes the bag)
        for name in ('virtual_device', 'driver_node', 'tof_node', 'fusion_node', 'msm_node',
                     'stages', 'recorder_node'):
            if name in procs:
                procs[name].stop(timeout=20.0)
        consumer.stop(timeout=20.0)
        intake.close()
    recv, pub, stamp = probe.arrays()
    lat_ms = (recv - stamp) / 1e6
    out['fused_received'] = int(recv.size)
    try:
        rep = json.loads(report_path.read_text())
        out['device_sent'] = int(rep.get('frames_sent', -1))
    except (OSError, ValueError):
        out['device_sent'] = None
    sent = out['device_sent'] if out['device_sent'] is not None else count
    out['lost'] = int(sent - recv.size)
    counts = bag_counts(record)
    out['recorded'] = {t: counts.get(t) for t in (RAW, '/dmdsm/tof/points', FUSED)}
    out['recorded_all_topics'] = counts
    out['stage_latency_ms'] = stage_latency(record)
    out['latency_ms'] = _percentiles(lat_ms)
    out['publish_latency_ms'] = _percentiles((pub - stamp) / 1e6)  # fusion_node's publication
    try:
        times = np.load(consumer_path)
    except (OSError, ValueError) as exc:
        out['consumer_error'] = f'{exc!r}: {consumer.output(800)}'
        times = np.zeros((0, 3), np.int64)
    out['consumer_received'] = int(len(times))
    out['consumer_latency_ms'] = _percentiles((times[:, 0] - times[:, 2]) / 1e6)
    out['consumer_priority'] = ('realtime' if 'ready at realtime' in consumer.output()
                                else 'normal')
    k = max(1, lat_ms.size // 20)
    out['latency_ms_last_5pct_median'] = float(np.median(lat_ms[-k:])) if lat_ms.size else None
    if recv.size > 1:
        out['achieved_rate_hz'] = float((recv.size - 1) / ((recv[-1] - recv[0]) / 1e9))
    rec_ok = all(v == sent for v in out['recorded'].values())
    out['zero_loss'] = bool(out['lost'] == 0 and rec_ok and 'died' not in out)
    out['keeps_up'] = bool(out['zero_loss'] and (out['latency_ms_last_5pct_median'] or 1e9)
                           < 500.0)
    if not keep_bag:
        shutil.rmtree(record, ignore_errors=True)
    return out


def _wakeup_text(w: dict[str, Any]) -> str:
    if not w.get('n'):
        return 'n/a'
    return f"{w['p99']:.2f} / {w['p999']:.2f} / {w['max']:.1f}"


def main() -> int:
    ap = arg_parser(__doc__)
    ap.add_argument('--duration', type=float, default=None,
                    help='seconds of streaming per rate (default 60; --quick 10)')
    ap.add_argument('--rates', default='500,1000,2000,5000', help='pulse rates [1/s]')
    ap.add_argument('--all-rates', action='store_true',
                    help='run every rate even after one lost pulses')
    ap.add_argument('--fallback-rate', type=float, default=100.0,
                    help='rate tried when no rate of --rates is lossless (0: none)')
    ap.add_argument('--contour-off', action='store_true',
                    help='run every rate with fusion_node contour_rate:=0')
    ap.add_argument('--no-peer', action='store_true',
                    help='skip the peer runs (contour off, real-time priority, 100/s)')
    ap.add_argument('--publish-period', type=float, default=None,
                    help="driver_node's publish_period_s (default: the driver's own)")
    ap.add_argument('--no-reset', action='store_true',
                    help='never reset fusion / msm (contour and map keep growing)')
    ap.add_argument('--keep-bags', action='store_true',
                    help='keep the recorded bags (out/bench/live/rec_<rate>)')
    ap.add_argument('--composed', action='store_true',
                    help='tof, fusion and msm in one process (dmdsm run --composed)')
    ap.add_argument('--param', action='append', default=[], metavar='NODE.NAME=VALUE',
                    help='a parameter override for every run (repeatable), e.g. '
                         'msm_node.classify_batch=128; the value is read as YAML')
    args = ap.parse_args()
    duration = args.duration or (10.0 if args.quick else 60.0)
    rates = [float(r) for r in args.rates.split(',') if r.strip()]
    scene_path = scene_file(ring_scene(SCENE_POINTS, rings=10))
    work = CACHE / 'live'
    work.mkdir(parents=True, exist_ok=True)
    runs = []
    base: dict[str, dict[str, Any]] = {}
    if args.publish_period is not None:
        base['driver_node'] = {'publish_period_s': args.publish_period}
    if args.contour_off:
        base['fusion_node'] = {'contour_rate': 0.0}
    for item in args.param:
        node, _, rest = item.partition('.')
        name, eq, value = rest.partition('=')
        if not (node and name and eq):
            ap.error(f'--param {item!r}: expected NODE.NAME=VALUE')
        base.setdefault(node, {})[name] = yaml.safe_load(value)

    def with_params(**extra: dict[str, Any]) -> dict[str, dict[str, Any]]:
        return {n: {**base.get(n, {}), **extra.get(n, {})} for n in {*base, *extra}}
    for rate in rates:
        say(f'live: {rate:.0f} pulses/s for {duration:.0f} s ...')
        r = run_rate(rate, duration, scene_path, None if args.no_reset else SCENE_POINTS, work,
                     params=base, keep_bag=args.keep_bags, composed=args.composed)
        lat = r['latency_ms']
        say(f"  sent {r['device_sent']}  driver {r['driver_published']}  tof "
            f"{r['tof_published']}  fused {r['fused_received']}  recorded {r['recorded']}  "
            f"lost {r['lost']}  p50 {lat['p50']} p99 {lat['p99']} ms  last "
            f"{r['latency_ms_last_5pct_median']} ms  cpu {r['cpu_cores']}")
        say(f"  machine while streaming: {r['machine_cpu']} (speed: a fixed loop "
            f"{r['machine_speed_ms']} ms before the run)")
        pl, cl = r['publish_latency_ms'], r['consumer_latency_ms']
        say(f"  consumer process ({r['consumer_priority']}, {r['consumer_received']} received):"
            f" p50 {cl['p50']} p99 {cl['p99']} ms")
        say(f"  at fusion_node's publication: p50 {pl['p50']} p99 {pl['p99']} ms; "
            'per stage (p50 / p99 ms): ' + ', '.join(
            f"{k} {v['p50']:.1f} / {v['p99']:.1f}" for k, v in r['stage_latency_ms'].items()))
        say(f"  OS wake-up latency of a 1 ms sleeper (p99 / p99.9 / max ms): idle "
            f"{_wakeup_text(r['wakeup_idle_ms'])}, while streaming "
            f"{_wakeup_text(r['wakeup_streaming_ms'])}")
        runs.append(r)
        if not r['zero_loss'] and not args.all_rates and rate >= TARGET_RATE:
            say('  pulses lost: stopping the escalation')
            break
    if args.fallback_rate > 0 and not any(r['zero_loss'] for r in runs):
        say(f'live: no tested rate was lossless; trying {args.fallback_rate:.0f} pulses/s ...')
        r = run_rate(args.fallback_rate, duration, scene_path,
                     None if args.no_reset else SCENE_POINTS, work, params=base)
        r['fallback'] = True
        say(f"  sent {r['device_sent']} fused {r['fused_received']} lost {r['lost']} p99 "
            f"{r['latency_ms']['p99']} ms")
        runs.append(r)
    peer = low = rt = None
    if not args.no_peer:
        d_peer = min(duration, 30.0)
        reset = None if args.no_reset else SCENE_POINTS
        say(f'live peer: 1000 pulses/s for {d_peer:.0f} s with the contour off '
            '(fusion_node contour_rate:=0) ...')
        peer = run_rate(1000.0, d_peer, scene_path, reset, work, tag='_peer',
                        params=with_params(fusion_node={'contour_rate': 0.0}))
        say(f"  peer: sent {peer['device_sent']} fused {peer['fused_received']} lost "
            f"{peer['lost']} p99 {peer['latency_ms']['p99']} ms cpu {peer['cpu_cores']}")
        say(f'live peer: 1000 pulses/s for {d_peer:.0f} s with the per-pulse path at real-time '
            'priority (driver, tof, fusion cpu_priority:=realtime; the probe too) ...')
        rt = run_rate(1000.0, d_peer, scene_path, reset, work, tag='_realtime',
                      params=with_params(**REALTIME_PATH))
        pl = rt['publish_latency_ms']
        say(f"  peer: sent {rt['device_sent']} fused {rt['fused_received']} lost "
            f"{rt['lost']} p50 {rt['latency_ms']['p50']} p99 {rt['latency_ms']['p99']} ms "
            f"(probe at {rt['probe_priority']}); at fusion_node's publication p50 {pl['p50']} "
            f"p99 {pl['p99']} ms; per stage (p50 / p99 ms): " + ', '.join(
                f"{k} {v['p50']:.1f} / {v['p99']:.1f}"
                for k, v in rt['stage_latency_ms'].items()))
        say(f'live peer: {LOW_RATE:.0f} pulses/s for {d_peer:.0f} s, default parameters (the '
            'latency of the same graph at a tenth of the load) ...')
        low = run_rate(LOW_RATE, d_peer, scene_path, reset, work, params=base)
        say(f"  peer: sent {low['device_sent']} fused {low['fused_received']} lost "
            f"{low['lost']} p50 {low['latency_ms']['p50']} p99 {low['latency_ms']['p99']} ms, "
            f"wake-up while streaming {_wakeup_text(low['wakeup_streaming_ms'])} ms")
    ok = [r['rate'] for r in runs if r['zero_loss']]
    up = [r['rate'] for r in runs if r['keeps_up']]
    at_1k = next((r for r in runs if r['rate'] == 1000), None)
    res = {'runs': runs, 'peer_contour_off_1k': peer, 'peer_low_rate': low,
           'peer_realtime_1k': rt,
           'scene': str(scene_path), 'scene_points': SCENE_POINTS,
           'reset_every': None if args.no_reset else SCENE_POINTS,
           'live_max_rate_zero_loss': max(ok) if ok else 0,
           'live_max_rate_keeps_up': max(up) if up else 0,
           'live_p99_ms': at_1k['latency_ms']['p99'] if at_1k else None,
           'targets': {'live_max_rate_zero_loss': f'>= {TARGET_RATE}',
                       'live_p99_ms': f'<= {TARGET_P99_MS} (at 1000/s)'}}
    if at_1k:
        res['live_cpu_cores_1k'] = at_1k['cpu_cores']
        res['live_machine_cpu_1k'] = at_1k['machine_cpu']
        res['live_machine_speed_ms_1k'] = at_1k['machine_speed_ms']
        res['live_rss_mb_1k'] = at_1k['rss_mb']
    write_fragment(args.json, res)
    return 0


if __name__ == '__main__':
    sys.exit(main())
