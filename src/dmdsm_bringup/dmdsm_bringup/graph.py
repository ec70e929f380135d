"""`dmdsm run`: the live graph, each node its own process (or, with ``composed``, the three
stages in one process: ``dmdsm_bringup stages``), fed by a source.

Sources:

* ``sim``: the simulator serves a scene as a virtual device on a pseudo-terminal; the real
  ``driver_node`` reads it byte for byte as it would read hardware. The runner publishes the
  scene's ground truth (/dmdsm/sim/truth, /dmdsm/sim/scene, /dmdsm/sim/classes) so the
  recording can be scored.
* ``port``: a real serial device (runs until Ctrl-C).
* ``play``: a recorded bag replayed by ``player_node`` with its timing.

With ``record`` the ``recorder_node`` writes every dmdsm topic to a bag, which is closed
cleanly on Ctrl-C too. When a finite source is done (every pulse has its fused point, and the
last contour and map include them all), the graph is stopped in pipeline order and, if asked,
metrics and the figure are computed from the recording by the offline pipeline — whose
numbers equal the live graph's; the runner checks that and says so.

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (loopback only).
"""

from __future__ import annotations

import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dmdsm_common.pointcloud import to_array
from dmdsm_common.testing import Graph, HarnessError

RAW, FUSED, CONTOUR, MAP = ('/dmdsm/raw', '/dmdsm/fusion/points', '/dmdsm/fusion/contour',
                            '/dmdsm/msm/map')
TOF = '/dmdsm/tof/points'
RECORDER_SETTLE_S = 1.0  # [s] after the recorder's readers are seen, before any pulse flows
STAGES = (('dmdsm_tof', 'tof_node'), ('dmdsm_fusion', 'fusion_node'),
          ('dmdsm_msm', 'msm_node'))


@dataclass
class RunOptions:
    """What `dmdsm run` was asked to do."""

    source: str                      # 'sim' | 'port' | 'play'
    scene: Path | None = None        # sim
    port: str | None = None          # port
    bag: Path | None = None          # play
    record: Path | None = None
    params_file: Path | None = None
    rate: float | None = None        # sim: pulses/s (default the scene's); play: rate factor
    seed: int | None = None
    model: str | None = None
    log_dir: Path | None = None
    timeout_s: float = 600.0
    extra_params: dict[str, dict[str, Any]] = field(default_factory=dict)
    composed: bool = False           # tof/fusion/msm in one process (dmdsm_bringup stages)


@dataclass
class RunReport:
    pulses_expected: int | None
    fused_messages: int
    record: Path | None
    log_dir: Path
    seconds: float
    msm: bool
    interrupted: bool = False  # stopped by SIGINT / SIGTERM (Ctrl-C), not by the source's end


def _ros_args(opts: RunOptions) -> list[str]:
    return ['--params-file', str(opts.params_file)] if opts.params_file else []


def _truth_publishers(g: Graph, scene_path: Path, seed: int | None) -> tuple[list, int, Any]:
    """Publishers of the sim truth topics and the messages to publish on them."""
    from std_msgs.msg import String

    from dmdsm_common.messages import batch_to_truth
    from dmdsm_common.qos import latched, reliable_keep_all
    from dmdsm_driver.scene import load_scene
    from dmdsm_driver.simulator import Simulator
    from dmdsm_msgs.msg import ClassSet, GroundTruth

    scene = load_scene(scene_path)
    batch = Simulator(scene, seed=seed).run()
    classes = ClassSet(names=list(batch.class_names))
    classes.header.frame_id = batch.frame_id
    plan = [
        (g.node.create_publisher(String, '/dmdsm/sim/scene', latched()),
         [String(data=scene_path.read_text())]),
        (g.node.create_publisher(ClassSet, '/dmdsm/sim/classes', latched()), [classes]),
        (g.node.create_publisher(GroundTruth, '/dmdsm/sim/truth', reliable_keep_all()),
         batch_to_truth(batch)),
    ]
    return plan, len(batch), scene


def _count_scan(rows: np.ndarray) -> int:
    return int((rows['modality'] > 0).sum()) if rows.size else 0


def run(opts: RunOptions, say=print) -> RunReport:
    """Start the graph for ``opts``, run it until the source is done (or Ctrl-C), stop it."""
    t0 = time.monotonic()
    stop = {'requested': False}

    def on_signal(signum: int, frame: Any) -> None:
        stop['requested'] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    log_dir = opts.log_dir or (opts.record.parent / 'logs' if opts.record else None)
    expected: int | None = None
    msm_on = True
    # the user's domain (ROS_DOMAIN_ID, else ROS's default 0): `ros2 topic echo`, RViz or
    # `dmdsm record` in another shell see the graph (the tests set a domain of their own)
    domain = int(os.environ.get('ROS_DOMAIN_ID') or 0)
    with Graph(name='dmdsm_run', log_dir=log_dir, domain_id=domain) as g:
        try:
            fused = g.collect(FUSED, _cloud_type())
            contour = g.collect(CONTOUR, _cloud_type(), qos=_throttled())
            maps = g.collect(MAP, _cloud_type(), qos=_throttled())
            procs = []
            scene = None
            truth_plan = []
            if opts.source == 'sim':
                truth_plan, expected, scene = _truth_publishers(g, opts.scene, opts.seed)
            model = opts.model
            classes = list(scene.class_names) if scene is not None else \
                _bag_classes(opts.bag) if opts.bag is not None else None
            if model is None and classes:
                from dmdsm_msm.stage import model_for_classes

                found = model_for_classes(classes)  # as dmdsm process chooses it
                model = str(found) if found else None
            per_node: dict[str, dict[str, Any]] = {}
            for _, exe in STAGES:
                params = dict(opts.extra_params.get(exe, {}))
                if exe == 'msm_node':
                    if model is None and not opts.params_file:
                        say(f'msm_node not started: no shipped model for the classes '
                            f'{classes}; pass --model')
                        msm_on = False
                        continue
                    if model is not None:
                        params['model'] = model
                per_node[exe] = params
            if opts.composed:
                procs.append(_start_composed(g, opts, per_node))
            else:
                for pkg, exe in STAGES:
                    if exe in per_node:
                        procs.append(g.start(pkg, exe, params=per_node[exe],
                                             ros_args=_ros_args(opts)))
            n_stage_subs = 2 if msm_on else 1  # tof_node (+ msm_node)
            g.wait_until(lambda: g.node.count_subscribers(RAW) >= n_stage_subs, 60.0,
                         f'{n_stage_subs} stage subscriber(s) on {RAW}', procs)
            g.wait_until(lambda: g.node.count_publishers(FUSED) >= 1, 60.0,
                         'fusion_node', procs)
            _warm_up(g, opts, scene, [fused, contour, maps], maps if msm_on else fused, procs)
            if opts.record:
                procs.append(g.start('dmdsm_driver', 'recorder_node',
                                     params={'output': str(opts.record)},
                                     ros_args=_ros_args(opts)))
            # The recorder subscribes to what it sees published: start the driver (which
            # waits for its port) and let the recorder join before any pulse flows.
            link = g.log_dir / 'dmdsm_sensor.pty'
            if opts.source in ('sim', 'port'):
                n_raw = n_stage_subs + (1 if opts.record else 0)
                procs.append(_start_driver(g, opts, scene, link, n_raw))
                g.wait_until(lambda: g.node.count_subscribers(RAW) >= n_raw, 60.0,
                             f'{n_raw} subscribers on {RAW} (stages + recorder)', procs)
            if opts.record:
                for pub, _ in truth_plan:
                    g.wait_for_subscribers(pub, 1, timeout=60.0, processes=procs)
                n_fused_subs = 2 + (1 if msm_on else 0)  # probe, recorder, msm_node
                g.wait_until(lambda: g.node.count_subscribers(FUSED) >= n_fused_subs
                             and g.node.count_subscribers(TOF) >= 2, 60.0,  # fusion, recorder
                             'the recorder on the stage topics', procs)
                # Seeing the recorder's readers in the graph does not mean the stages' writers
                # have matched them yet (discovery is asymmetric; a VOLATILE sample sent before
                # the match never reaches it): give the matching a moment (seen once in a CI
                # rehearsal: 8 of 20 /dmdsm/tof/points recorded).
                time.sleep(RECORDER_SETTLE_S)
            for pub, msgs in truth_plan:
                for m in msgs:
                    pub.publish(m)
            source = _start_source(g, opts, scene, link, n_stage_subs + (1 if opts.record
                                                                        else 0))
            if opts.source == 'play':
                # done when every RawScan of the bag is fused, whether or not the player has
                # exited yet (its final acknowledgement wait can linger)
                expected = _bag_count(opts.bag, RAW)
            say(f'graph up in {time.monotonic() - t0:.1f} s; logs in {g.log_dir}')
            _wait_done(g, opts, expected, source, fused, contour, maps if msm_on else None,
                       procs, stop, say)
        finally:
            _stop_in_order(g)
    for s, handler in old.items():
        signal.signal(s, handler)
    return RunReport(expected, len(fused), opts.record, log_dir or Path('.'),
                     time.monotonic() - t0, msm_on, interrupted=stop['requested'])


WARM_SEQ = 0xFFFFFFFF


def _first_raw(opts: RunOptions, scene: Any) -> Any:
    """A sample RawScan of the source (None for a serial port)."""
    from rclpy.serialization import deserialize_message

    from dmdsm_msgs.msg import RawScan

    if opts.source == 'sim':
        from dmdsm_common.messages import batch_to_raw
        from dmdsm_driver.simulator import Simulator

        return batch_to_raw(Simulator(scene, seed=opts.seed).pulses(0, 1))[0]
    if opts.source == 'play':
        from dmdsm_driver.bag import BagReader

        with BagReader(opts.bag) as reader:
            for rec in reader.records([RAW]):
                return deserialize_message(rec.data, RawScan)
    return None


def _warm_up(g: Graph, opts: RunOptions, scene: Any, collectors: list, last: Any,
             procs: list, timeout: float = 120.0) -> None:
    """Prove the stage chain before anything is recorded or sent.

    A subscriber seen in the graph may not yet be matched by the publisher that feeds it
    (discovery is asymmetric), and a VOLATILE sample published before the match is never
    delivered: a fresh graph could lose the first pulses between two stages. So one sample
    pulse (seq WARM_SEQ) is sent repeatedly until it comes out of the last stage (the map,
    or the fused points without msm_node); then, once the last copy sent has come out too
    (a copy still in flight when the reset is served would enter the new object's contour:
    a CI run hung with 21 scan points in the contour for the bag's 20), fusion and msm are
    reset and the probe's collectors cleared. The recorder starts only after this, so it
    records none of it.
    """
    import numpy as np
    from std_srvs.srv import Trigger

    from dmdsm_msgs.msg import RawScan

    msg = _first_raw(opts, scene)
    if msg is None:
        return
    msg.seq = WARM_SEQ
    pub = g.publisher(RAW, RawScan)
    sent = 0  # copies published; copy i is stamped nanosec i, so the copies are told apart
    outputs = [collectors[0]] if last is collectors[0] else [collectors[0], last]

    def came_out() -> bool:
        for m in last.snapshot()[-3:]:
            rows = to_array(m)
            if rows.size and np.any(rows['seq'] == WARM_SEQ):
                return True
        return False

    def drained() -> bool:
        """The last copy sent has come out of fusion (and, with msm_node, joined its map):
        none is left in flight to enter the contour or map after the reset. Copies sent
        before a reader matched are never delivered; after one came out, every later copy
        is (RELIABLE, in order), so waiting for the last one is waiting for all."""
        return all(any(m.header.stamp.nanosec == sent - 1 for m in c.snapshot())
                   for c in outputs)

    deadline = time.monotonic() + timeout
    while not came_out():
        msg.header.stamp.nanosec = sent
        pub.publish(msg)
        sent += 1
        try:
            g.wait_until(came_out, 0.5, 'the warm-up pulse', procs)
        except HarnessError:
            if time.monotonic() > deadline:
                raise
    g.wait_until(drained, max(deadline - time.monotonic(), 30.0), 'the last warm-up copy',
                 procs)
    # The publisher and clients stay alive with the probe node: destroying an entity while
    # the probe's executor thread waits on it can kill that thread (rclpy InvalidHandle in
    # add_to_wait_set), after which no collector receives anything.
    clients = [g.node.create_client(Trigger, s) for s in ('/dmdsm/fusion/reset',
                                                          '/dmdsm/msm/reset')]
    whole_state = collectors[1:]  # contour and map: after the reset their last message is empty

    def reset_graph() -> bool:
        return all(not c.snapshot() or to_array(c.snapshot()[-1]).size == 0
                   for c in whole_state)

    # Reset again until both publish empty (a reset is a service call: one may be lost to a
    # client that has not matched the service yet).
    deadline = time.monotonic() + 30.0
    while True:
        for client in clients:
            if client.wait_for_service(timeout_sec=2.0):
                g.call(client, Trigger.Request())
        try:
            g.wait_until(reset_graph, 3.0, 'the reset graph', procs)
            break
        except HarnessError:
            if time.monotonic() > deadline:
                raise
    for c in collectors:
        with c.lock:
            c.messages.clear()


def _bag_count(bag: Path, topic: str) -> int | None:
    """Messages of ``topic`` in a bag (None if it has none)."""
    from dmdsm_driver.bag import BagReader

    with BagReader(bag) as reader:
        info = reader.topics.get(topic)
    return info.count if info is not None else None


def _bag_classes(bag: Path) -> list[str] | None:
    """The class names a simulated bag carries (/dmdsm/sim/classes), if any."""
    from dmdsm_driver.bag import BagReader

    with BagReader(bag) as reader:
        return reader.class_names()


def _cloud_type() -> Any:
    from sensor_msgs.msg import PointCloud2

    return PointCloud2


def _throttled() -> Any:
    from dmdsm_common.qos import throttled

    return throttled()


def _start_driver(g: Graph, opts: RunOptions, scene: Any, link: Path, n_raw: int) -> Any:
    """driver_node on the simulated device's pty link (it retries until the link exists) or
    on the real port; it holds its first pulse until its publisher matched the ``n_raw``
    subscribers of /dmdsm/raw (stages + recorder)."""
    from dmdsm_driver.driver_node import rig_parameters

    params: dict[str, Any] = {'wait_for_subscribers': n_raw}
    if opts.source == 'sim':
        params.update({'port': str(link), 'frame_id': scene.frame_id, 'reconnect_max_s': 0.2,
                       **rig_parameters(scene.rig)})
    else:
        params['port'] = opts.port
    return g.start('dmdsm_driver', 'driver_node', params=params, ros_args=_ros_args(opts))


def _bag_inputs(bag: Path) -> tuple[list[str], list[str]]:
    """The topics of a bag `dmdsm run --play` plays: the graph's inputs (what the driver or
    the simulator would publish), never a stage's output; and of them the per-pulse streams,
    published RELIABLE + KEEP_ALL whatever the bag recorded."""
    from dmdsm_driver import bag as bagmod

    with bagmod.BagReader(bag) as reader:
        played = [t for t in (RAW, bagmod.TRUTH_TOPIC, bagmod.SCENE_TOPIC, bagmod.CLASSES_TOPIC)
                  if t in reader.topics]
    return played, [t for t in played if t in (RAW, bagmod.TRUTH_TOPIC)]


def _start_source(g: Graph, opts: RunOptions, scene: Any, link: Path, n_raw: int) -> Any:
    """The process whose end means the input is complete (None for a serial port)."""
    if opts.source == 'sim':
        argv = [str(_exe('dmdsm_driver', 'virtual_device')), '--scene', str(opts.scene),
                '--count', str(scene.n_points), '--link', str(link)]
        if opts.rate is not None:
            argv += ['--rate', str(opts.rate)]
        if opts.seed is not None:
            argv += ['--seed', str(opts.seed)]
        return g.start_command(argv, 'virtual_device')
    if opts.source == 'port':
        return None
    # the graph's inputs only: a bag recorded from a live graph (or written by dmdsm
    # process) also holds every stage's output, which the nodes started here publish anew
    inputs, per_pulse = _bag_inputs(opts.bag)
    params = {'bag': str(opts.bag), 'wait_for_subscribers': n_raw, 'wait_topics': [RAW],
              'topics': inputs, 'reliable_topics': per_pulse}
    if opts.rate is not None:
        params['rate'] = float(opts.rate)
    return g.start('dmdsm_driver', 'player_node', params=params, ros_args=_ros_args(opts))


def _start_composed(g: Graph, opts: RunOptions, per_node: dict[str, dict[str, Any]]) -> Any:
    """The three stages in one process; per-node overrides in a parameter file (a ``-p``
    on the command line would reach every node of the process)."""
    import yaml

    ros_args = _ros_args(opts)
    overrides = {exe: {'ros__parameters': params} for exe, params in per_node.items() if params}
    if overrides:
        path = g.log_dir / 'stages_overrides.yaml'
        path.write_text(yaml.safe_dump(overrides))
        ros_args = [*ros_args, '--params-file', str(path)]
    args = [] if 'msm_node' in per_node else ['--no-msm']
    return g.start('dmdsm_bringup', 'stages', args=args, ros_args=ros_args)


def _exe(pkg: str, name: str) -> Path:
    from dmdsm_common.testing import executable

    return executable(pkg, name)


def _wait_done(g: Graph, opts: RunOptions, expected: int | None, source: Any, fused, contour,
               maps, procs: list, stop: dict, say) -> None:
    """Until every pulse went through and the last contour/map include all scan points."""
    deadline = time.monotonic() + opts.timeout_s
    last_report = 0.0
    quiet_since = None
    last_count = -1
    while not stop['requested']:
        for p in procs:
            p.check_alive()
        n = len(fused)
        now = time.monotonic()
        if now - last_report > 5.0:
            say(f'  {n}' + (f'/{expected}' if expected else '') + ' pulses fused')
            last_report = now
        source_done = source is not None and not source.alive()
        if n != last_count:
            last_count, quiet_since = n, now
        done_pulses = (expected is not None and n >= expected) or \
            (source_done and now - (quiet_since or now) > 3.0)
        if done_pulses:
            n_scan = sum(_count_scan(to_array(m)) for m in fused.snapshot())
            if _final(contour, n_scan) and (maps is None or (_final(maps, n_scan)
                                                          and _map_has_contour(maps, contour))):
                say(f'  done: {n} pulses, {n_scan} scan points in the final contour and map')
                return
        if now > deadline:
            n_scan = sum(_count_scan(to_array(m)) for m in fused.snapshot())
            state = (f'{n} pulses fused ({n_scan} scan points); last contour holds '
                     f'{_last_scan(contour)}, last map {_last_scan(maps)} scan points')
            logs = '\n'.join(f'--- {p.name}:\n{p.output(1500)}' for p in procs
                             if p.name in ('fusion_node', 'msm_node'))
            raise HarnessError(f'dmdsm run: not done after {opts.timeout_s:.0f} s: {state}\n'
                               f'{logs}')
        time.sleep(0.05)
    say('  interrupted: stopping the graph')


def _last_scan(collector) -> str:
    if collector is None:
        return 'n/a'
    msgs = collector.snapshot()
    return str(_count_scan(to_array(msgs[-1]))) if msgs else 'none'


def _final(collector, n_scan: int) -> bool:
    msgs = collector.snapshot()
    return bool(msgs) and _count_scan(to_array(msgs[-1])) >= n_scan


def _map_has_contour(maps, contour) -> bool:
    """The last map was built on the last contour: it labels every contour point (scan +
    interpolated), so both have the same number of rows. A map with all scan points can still
    predate the final contour (its interpolated points are then the previous contour's)."""
    m, c = maps.snapshot(), contour.snapshot()
    return bool(m and c) and to_array(m[-1]).size == to_array(c[-1]).size


def _stop_in_order(g: Graph) -> None:
    """Source first, then the stages, the recorder last (so it records everything)."""
    order = ['virtual_device', 'player_node', 'driver_node', 'tof_node', 'fusion_node',
             'msm_node', 'recorder_node']
    for name in order:
        for p in g.processes:
            if p.name == name:
                p.stop(timeout=10.0)
    g.close()


def main_exit_code(report: RunReport) -> int:
    return 0 if (report.pulses_expected is None
                 or report.fused_messages >= report.pulses_expected) else 1


if __name__ == '__main__':
    sys.exit('use `dmdsm run`')
