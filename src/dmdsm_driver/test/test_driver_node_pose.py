"""driver_node as a process in pose-topic mode, and its parameters (start-up and run time).

virtual_device -> pty -> driver_node (``pose_source: topic``) -> /dmdsm/raw; the probe
publishes ``PoseWithCovarianceStamped`` poses live on the pose topic, stamped with the wall
clock (CLOCK_REALTIME), the clock of the device's trigger stamps. Every process is started by
the :class:`~dmdsm_common.testing.Graph` harness and ended by pid. Rig mode is in
``test_driver_node.py``.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.task import Future

from dmdsm_common.testing import Collector, Graph, NodeProcess

SCENE = 'aluminum_slot'
SEED = 4
DRIVER = '/driver_node'
POSE_TOPIC = '/test/sensor_pose'
BEAM_AXIS = (0.0, 1.0, 0.0)
AXIS = np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)  # rotation axis of the test trajectory
OMEGA = 20.0  # rad/s: >= 0.2 rad between poses 10 ms apart, so slerp is a true slerp


# ----------------------------------------------------------------------------- helpers
def start_driver(g: Graph, link: Path, **params: Any) -> NodeProcess:
    """driver_node on ``link`` in pose-topic mode with a short reconnect backoff."""
    p = {'port': str(link), 'frame_id': 'world', 'reconnect_max_s': 0.05, 'timeout_s': 0.02,
         'pose_source': 'topic', 'pose_topic': POSE_TOPIC, 'beam_axis': list(BEAM_AXIS),
         'pose_buffer': 20000}
    p.update(params)
    return g.start('dmdsm_driver', 'driver_node', params=p)


def start_device(g: Graph, tmp: Path, link: Path, *args: str) -> NodeProcess:
    """virtual_device serving the scene on ``link`` with report and truth files in ``tmp``,
    at normal CPU priority: these tests compare its trigger times with the poses this test
    process publishes, so both run under the same scheduling (a real-time device is punctual
    while the test's 10 ms pose publisher is not, which turns interpolated pulses into held
    ones on a loaded machine)."""
    return g.start('dmdsm_driver', 'virtual_device',
                   args=['--scene', SCENE, '--seed', str(SEED), '--link', str(link),
                         '--report', str(tmp / 'report.json'),
                         '--truth-out', str(tmp / 'truth.jsonl'), '--cpu-priority', 'normal',
                         *args])



def read_truth(tmp: Path) -> list[dict]:
    """The device's truth lines (seq, stamp_ns, ...)."""
    return [json.loads(s) for s in (tmp / 'truth.jsonl').read_text().splitlines()]


def driver_values(diag: Collector) -> dict[str, str] | None:
    """Key/values of the driver's status in the newest /diagnostics message holding it."""
    from dmdsm_common.diagnostics import status_values

    for msg in reversed(diag.snapshot()):
        vals = status_values(msg, DRIVER)
        if vals is not None:
            return vals
    return None


def wait_diag(g: Graph, diag: Collector, want: dict[str, int], procs: list[NodeProcess],
              timeout: float = 8.0) -> dict[str, str]:
    """Wait until the driver's diagnostics show the counters ``want``; returns the values."""
    def ok() -> bool:
        vals = driver_values(diag)
        return vals is not None and all(vals.get(k) == str(v) for k, v in want.items())

    try:
        g.wait_until(ok, timeout, f'driver diagnostics {want}', processes=procs)
    except Exception as exc:  # noqa: BLE001 - show the difference, not only the timeout
        vals = driver_values(diag) or {}
        raise AssertionError(f'diagnostics differ: want {want}, '
                             f'got {({k: vals.get(k) for k in want})}') from exc
    return driver_values(diag)


def setup_graph(g: Graph, tmp: Path, **params: Any) -> tuple[NodeProcess, Collector,
                                                               Collector, Any, Path]:
    """Driver started; /dmdsm/raw, /diagnostics collected and the pose publisher matched."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from dmdsm_msgs.msg import RawScan

    link = tmp / 'dmdsm0'
    raw = g.collect('/dmdsm/raw', RawScan)
    diag = g.collect('/diagnostics', DiagnosticArray)
    pose_pub = g.publisher(POSE_TOPIC, PoseWithCovarianceStamped)
    driver = start_driver(g, link, **params)
    g.wait_for_publishers(raw, 1, timeout=30, processes=[driver])
    g.wait_for_subscribers(pose_pub, 1, timeout=30, processes=[driver])
    g.wait_until(lambda: driver_values(diag) is not None, 30, 'driver diagnostics',
                 processes=[driver])
    return driver, raw, diag, pose_pub, link


def stamp_ns(msg: Any) -> int:
    """header.stamp in integer nanoseconds."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def quat_about_axis(angle: float) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation by ``angle`` about AXIS."""
    return np.array([*(np.sin(angle / 2) * AXIS), np.cos(angle / 2)])


def rotation(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of the unit quaternion (x, y, z, w) (Hamilton convention)."""
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]])


def cross_matrix(v: np.ndarray) -> np.ndarray:
    """[v]x: [v]x u = v x u."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class PoseStream:
    """Publishes the test trajectory live (stamp = wall clock now) every ``period`` s in a
    thread, records what it sent, and leaves one gap of ``gap_s`` once ``gap_when()``."""

    def __init__(self, pub: Any, period: float, gap_s: float = 0.0,
                 gap_when: Any = None) -> None:
        self.pub, self.period, self.gap_s, self.gap_when = pub, period, gap_s, gap_when
        self.sent: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        self.gap_done = gap_when is None
        self._stop = threading.Event()
        self._t0 = time.time_ns()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def pose(self, t_ns: int, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, orientation (sign alternating: q and -q are the same rotation) and 6x6
        covariance of the j-th pose at wall time ``t_ns``."""
        tau = (t_ns - self._t0) * 1e-9
        pos = np.array([0.1 + 0.05 * np.sin(4.4 * tau), 0.02 * tau, 0.3 * np.cos(tau)])
        q = quat_about_axis(OMEGA * tau) * (-1.0 if j % 2 else 1.0)
        cov = np.diag(np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]) * 1e-6 * (1 + 0.1 * (j % 7)))
        cov[3, 4] = cov[4, 3] = 0.5e-6 * (j % 5)
        cov[0, 5] = cov[5, 0] = 0.2e-6 * (j % 3)
        return pos, q, cov

    def _run(self) -> None:
        j = 0
        while not self._stop.is_set():
            if not self.gap_done and self.gap_when():
                self.gap_done = True
                if self._stop.wait(self.gap_s):
                    break
            self.publish_one(j)
            j += 1
            self._stop.wait(self.period)

    def publish_one(self, j: int) -> None:
        """Publish the j-th pose, stamped now."""
        from geometry_msgs.msg import PoseWithCovarianceStamped

        t = time.time_ns()
        pos, q, cov = self.pose(t, j)
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = 'world'
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 1_000_000_000)
        msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = (
            float(v) for v in pos)
        o = msg.pose.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        msg.pose.covariance = cov.reshape(36)
        self.pub.publish(msg)
        self.sent.append((t, pos, q, cov))

    def start(self) -> PoseStream:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


def expected_pose(sent: list, t: int, tol_ns: int) -> tuple[str, Any]:
    """What a correct driver makes of trigger ``t`` given the poses ``sent`` (computed by hand:
    linear position and covariance, slerp on the shortest arc, v = R(q) beam_axis,
    Sigma_v = [v]x Sigma_rot [v]x^T). Returns (kind, (p, cov_p, v, cov_v) or None), kind
    'interpolated', 'held' (the pose before a gap, within the tolerance: a later pose came too
    late to be waited for) or 'dropped'."""
    stamps = [s[0] for s in sent]
    j = int(np.searchsorted(stamps, t))  # first pose at or after t
    assert 0 < j < len(sent), 'the pose stream must cover every trigger'
    (ta, pa, qa, ca), (tb, pb, qb, cb) = sent[j - 1], sent[j]
    if tb == t:
        alpha, kind = 1.0, 'interpolated'
    elif t - ta <= tol_ns and tb - t <= tol_ns:
        alpha, kind = (t - ta) / (tb - ta), 'interpolated'
    elif t - ta <= tol_ns:
        alpha, kind = 0.0, 'held'
    else:
        return 'dropped', None
    p = (1 - alpha) * pa + alpha * pb
    if np.dot(qa, qb) < 0:
        qb = -qb
    theta = np.arccos(min(1.0, float(np.dot(qa, qb))))
    q = qa if alpha == 0 else (np.sin((1 - alpha) * theta) * qa
                               + np.sin(alpha * theta) * qb) / np.sin(theta)
    cov = (1 - alpha) * ca + alpha * cb
    v = rotation(q) @ np.array(BEAM_AXIS)
    s = cross_matrix(v)
    return kind, (p, cov[:3, :3], v, s @ cov[3:, 3:] @ s.T)


def call(future: Future, timeout: float = 10.0) -> Any:
    """Result of a service future (the probe node is spun by the harness)."""
    deadline = time.monotonic() + timeout
    while not future.done():
        assert time.monotonic() < deadline, 'service call timed out'
        time.sleep(0.01)
    return future.result()


# ----------------------------------------------------------------------------- tests
def test_pose_topic_interpolated_at_trigger_and_gap_dropped(tmp_path):
    """Live poses every 10 ms lag the triggers: each pulse waits for the next pose and is
    interpolated between the two around it; a 0.8 s gap in the pose stream drops the pulses
    farther than the tolerance from the last pose (counted) and holds that pose for the
    others."""
    tol_s, n_pulses = 0.25, 300
    with Graph() as g:
        driver, raw, diag, pose_pub, link = setup_graph(g, tmp_path, pose_tolerance_s=tol_s)
        poses = PoseStream(pose_pub, 0.01, gap_s=0.8, gap_when=lambda: len(raw) >= 60).start()
        try:
            g.wait_until(lambda: int((driver_values(diag) or {}).get('poses', 0)) > 0, 10,
                         'poses received by the driver', processes=[driver])
            dev = start_device(g, tmp_path, link, '--count', str(n_pulses), '--rate', '100')
            assert dev.wait_exit(30) == 0
            truth = read_truth(tmp_path)
            # the last pulses wait for the next pose: keep the stream going until they are out
            g.wait_until(lambda: int((driver_values(diag) or {}).get('published', 0))
                         + int((driver_values(diag) or {}).get('dropped.no_pose', 0))
                         >= n_pulses, 10, 'every pulse published or dropped',
                         processes=[driver])
        finally:
            poses.stop()
        assert poses.gap_done
        expected = {t['seq']: (t['stamp_ns'], *expected_pose(poses.sent, t['stamp_ns'],
                                                             int(tol_s * 1e9)))
                    for t in truth}
        kinds = [e[1] for e in expected.values()]
        n_dropped = kinds.count('dropped')
        n_out = n_pulses - n_dropped
        got = g.wait_for_count(raw, n_out, timeout=10, processes=[driver])
        vals = wait_diag(g, diag, {'published': n_out, 'dropped.no_pose': n_dropped,
                                   'serial.frames': n_pulses}, [driver])
        time.sleep(0.2)
        assert len(raw) == n_out
    assert len(truth) == n_pulses
    assert n_dropped >= 30 and kinds.count('held') >= 10  # the gap was inside the stream
    # many pulses were interpolated (about 220 of 300 on a quiet machine). The kinds follow
    # from the poses this test sent, not from the driver: a loaded machine delays the test's
    # own 10 ms pose publisher, and every delay > pose_tolerance_s turns pulses into 'held' or
    # 'dropped' (171 interpolated seen in one CI run, 76 in a rehearsal on a slow stretch).
    # Every published pulse is still checked against the hand computation below.
    assert kinds.count('interpolated') >= 50
    assert [m.seq for m in got] == [s for s, e in expected.items() if e[1] != 'dropped']
    assert vals.get('pending') == '0'
    assert all(m.header.frame_id == 'world' for m in got)
    check_published(got, expected)


def test_run_time_parameters_checked_and_applied(tmp_path):
    """Out-of-range / wrong-type / read-only changes are rejected and the node keeps running;
    an in-range ``pose_tolerance_s`` takes effect at once: pulses between two poses seconds
    apart, dropped with the 0.05 s default, wait for the second pose and are interpolated
    between the two once the tolerance is 10 s."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    n_pulses = 40
    with Graph() as g:
        driver, raw, diag, pose_pub, link = setup_graph(g, tmp_path)
        client = AsyncParameterClient(g.node, 'driver_node')
        assert client.wait_for_services(timeout_sec=20)
        bad = [Parameter('pose_tolerance_s', value=20.0),
               Parameter('pose_tolerance_s', value=-0.5),
               Parameter('pose_tolerance_s', value='wide'),
               Parameter('pose_max_ahead_s', value=0.0),
               Parameter('pose_max_ahead_s', value=1e5),
               Parameter('port', value='/dev/null')]
        for prm in bad:
            res = call(client.set_parameters([prm])).results[0]
            assert not res.successful, prm.value
            assert res.reason, prm.value
        driver.check_alive()
        got = call(client.get_parameters(['pose_tolerance_s', 'port'])).values
        assert got[0].double_value == 0.05 and got[1].string_value == str(link)
        res = call(client.set_parameters([Parameter('pose_tolerance_s', value=10.0)]))
        assert res.results[0].successful
        assert call(client.get_parameters(['pose_tolerance_s'])).values[0].double_value == 10.0
        poses = PoseStream(pose_pub, 1e6)
        poses.publish_one(0)  # pose a, then the pulses, then pose b
        g.wait_until(lambda: (driver_values(diag) or {}).get('poses') == '1', 10,
                     'pose a received', processes=[driver])
        dev = start_device(g, tmp_path, link, '--count', str(n_pulses), '--rate', '100')
        assert dev.wait_exit(30) == 0
        wait_diag(g, diag, {'serial.frames': n_pulses, 'pending': n_pulses}, [driver])
        assert len(raw) == 0  # every pulse waits for a pose after its trigger
        poses.publish_one(1)
        msgs = g.wait_for_count(raw, n_pulses, timeout=10, processes=[driver])
        vals = wait_diag(g, diag, {'published': n_pulses, 'pending': 0, 'poses': 2}, [driver])
        assert vals.get('dropped.no_pose', '0') == '0'
        driver.check_alive()
    assert [m.seq for m in msgs] == list(range(n_pulses))
    ta, tb = poses.sent[0][0], poses.sent[1][0]
    for m in msgs:
        t = stamp_ns(m)
        assert ta < t < tb and tb - ta < 10e9
        kind, (p, cov_p, v, cov_v) = expected_pose(poses.sent, t, 10_000_000_000)
        assert kind == 'interpolated'
        np.testing.assert_allclose([m.position.x, m.position.y, m.position.z], p,
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose([m.direction.x, m.direction.y, m.direction.z], v,
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(m.direction_covariance).reshape(3, 3), cov_v,
                                   rtol=0, atol=1e-17)


def pose_msg(t_ns: int, cov: np.ndarray) -> Any:
    """A PoseWithCovarianceStamped at ``t_ns`` (identity orientation) with covariance ``cov``."""
    from geometry_msgs.msg import PoseWithCovarianceStamped

    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = 'world'
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    msg.pose.pose.orientation.w = 1.0
    msg.pose.covariance = np.asarray(cov, np.float64).reshape(36)
    return msg


def check_published(got: list, expected: dict) -> None:
    """Every published pulse as the hand computation from the poses sent says."""
    for m in got:
        t, kind, (p, cov_p, v, cov_v) = expected[m.seq]
        assert stamp_ns(m) == t
        np.testing.assert_allclose([m.position.x, m.position.y, m.position.z], p,
                                   rtol=0, atol=1e-12, err_msg=f'seq {m.seq} ({kind})')
        np.testing.assert_allclose([m.direction.x, m.direction.y, m.direction.z], v,
                                   rtol=0, atol=1e-12, err_msg=f'seq {m.seq} ({kind})')
        np.testing.assert_allclose(np.asarray(m.position_covariance).reshape(3, 3), cov_p,
                                   rtol=0, atol=1e-18)
        np.testing.assert_allclose(np.asarray(m.direction_covariance).reshape(3, 3), cov_v,
                                   rtol=0, atol=1e-17)


def run_pulses(g: Graph, tmp: Path, driver: NodeProcess, raw: Collector, diag: Collector,
               poses: PoseStream, n_pulses: int, tol_s: float, during: Any = None
               ) -> tuple[list, dict, dict[str, str]]:
    """Serve ``n_pulses`` at 100 Hz while ``poses`` streams (``during()`` once 20 are out);
    returns the RawScans, the expected outcome per seq and the driver's diagnostics."""
    def out() -> int:  # pulses published or dropped so far
        vals = driver_values(diag) or {}
        return int(vals.get('published', 0)) + int(vals.get('dropped.no_pose', 0))

    try:
        g.wait_until(lambda: int((driver_values(diag) or {}).get('poses', 0)) > 0, 10,
                     'poses received by the driver', processes=[driver])
        dev = start_device(g, tmp, tmp / 'dmdsm0', '--count', str(n_pulses), '--rate', '100')
        if during is not None:
            g.wait_until(lambda: out() >= 20, 20, '20 pulses out', processes=[driver])
            during()
        assert dev.wait_exit(30) == 0
        g.wait_until(lambda: out() >= n_pulses, 10, 'every pulse published or dropped',
                     processes=[driver])
    finally:
        poses.stop()
    truth = read_truth(tmp)
    assert len(truth) == n_pulses
    expected = {t['seq']: (t['stamp_ns'], *expected_pose(poses.sent, t['stamp_ns'],
                                                         int(tol_s * 1e9)))
                for t in truth}
    n_dropped = [e[1] for e in expected.values()].count('dropped')
    got = g.wait_for_count(raw, n_pulses - n_dropped, timeout=10, processes=[driver])
    want = {'published': n_pulses - n_dropped, 'pending': 0}
    if n_dropped:  # a counter never counted is not shown
        want['dropped.no_pose'] = n_dropped
    vals = wait_diag(g, diag, want, [driver])
    time.sleep(0.2)
    assert len(raw) == n_pulses - n_dropped
    assert (driver_values(diag) or {}).get('dropped.no_pose', '0') == str(n_dropped)
    assert [m.seq for m in got] == [s for s, e in expected.items() if e[1] != 'dropped']
    return got, expected, vals


def test_pose_stamped_far_ahead_rejected_and_cannot_poison_the_buffer(tmp_path):
    """A pose stamped an hour ahead stayed the newest pose for good (eviction drops the
    oldest) and every later pulse was dropped (``dropped.no_pose``). With pulses flowing it
    is rejected against the trigger clock (``rejected.pose_ahead``); before the first pulse
    (no trigger clock yet) it is kept, and the next real pose, an hour older, starts the
    buffer over (``pose_restarts``). Either way every pulse is served as without it."""
    tol_s, n_pulses, hour = 0.25, 120, 3600 * 1_000_000_000
    cov = np.diag([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4])
    with Graph() as g:
        driver, raw, diag, pose_pub, link = setup_graph(g, tmp_path, pose_tolerance_s=tol_s)
        poses = PoseStream(pose_pub, 0.01).start()
        g.wait_until(lambda: int((driver_values(diag) or {}).get('poses', 0)) > 0, 10,
                     'poses received by the driver', processes=[driver])
        n0 = int(driver_values(diag).get('poses', 0))
        pose_pub.publish(pose_msg(time.time_ns() + hour, cov))  # before any pulse
        g.wait_until(lambda: int((driver_values(diag) or {}).get('poses', 0)) >= n0 + 5, 10,
                     'poses after the bogus one received', processes=[driver])
        got, expected, vals = run_pulses(
            g, tmp_path, driver, raw, diag, poses, n_pulses, tol_s,
            during=lambda: pose_pub.publish(pose_msg(time.time_ns() + hour, cov)))
        vals = wait_diag(g, diag, {'rejected.pose_ahead': 1, 'pose_restarts': 1}, [driver])
        driver.check_alive()
    kinds = [e[1] for e in expected.values()]
    assert kinds.count('interpolated') >= 30  # see the first test: a loaded machine holds more
    assert vals.get('rejected.bad_pose', '0') == '0'
    check_published(got, expected)


class BadCovariancePoseStream(PoseStream):
    """Every third pose carries a covariance tof would reject (not symmetric, not PSD, or a
    position block not PSD on its own scale); these are not in ``sent``."""

    BAD = [np.diag([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4]) + np.triu(np.full((6, 6), 1e-6), 1),
           np.diag([1e-6, -1e-6, 1e-6, 1e-4, 1e-4, 1e-4]),
           np.diag([1e-15, 1e-15, 1e-15, 1.0, 1.0, 1.0]) + 2e-15 * (np.eye(6, k=1)
                                                                  + np.eye(6, k=-1))]

    def __init__(self, pub: Any, period: float) -> None:
        super().__init__(pub, period)
        self.bad_sent = 0

    def publish_one(self, j: int) -> None:
        if j % 3 != 2:
            super().publish_one(j)
            return
        self.pub.publish(pose_msg(time.time_ns(), self.BAD[self.bad_sent % len(self.BAD)]))
        self.bad_sent += 1


def test_pose_with_bad_covariance_rejected_and_pulses_pass_tof(tmp_path):
    """A non-symmetric / non-PSD pose covariance was copied into position_covariance (tof then
    rejected the pulses, the pose itself never was): rejected at the driver with its reason
    (``rejected.bad_pose``); the pulses are interpolated between the good poses and pass
    tof's validation."""
    from dmdsm_tof.estimator import validate_raw_batch

    tol_s, n_pulses = 0.25, 60
    with Graph() as g:
        driver, raw, diag, pose_pub, link = setup_graph(g, tmp_path, pose_tolerance_s=tol_s)
        poses = BadCovariancePoseStream(pose_pub, 0.01).start()
        got, expected, _ = run_pulses(g, tmp_path, driver, raw, diag, poses, n_pulses, tol_s)
        wait_diag(g, diag, {'rejected.bad_pose': poses.bad_sent, 'poses': len(poses.sent)},
                  [driver])
        driver.check_alive()
    assert poses.bad_sent >= 20
    check_published(got, expected)
    reasons = validate_raw_batch([np.asarray(m.voltage) for m in got],
                                 np.array([m.sample_rate for m in got]),
                                 np.array([[m.direction.x, m.direction.y, m.direction.z]
                                           for m in got]),
                                 np.array([m.position_covariance for m in got]),
                                 np.array([m.direction_covariance for m in got]))
    assert reasons == [None] * len(got)


BAD_START = [
    ('rig.beam', '[0.0,0.0,0.0]'),
    ('rig.axis', '[0.1,0.2]'),
    ('rig.sigma_xyz', '[1.0e-5,-1.0e-5,1.0e-5]'),
    ('rig.mount', "[0.0,'x',0.0]"),
    ('beam_axis', '[0.0,0.0,0.0]'),
    ('pose_tolerance_s', '-1.0'),
    ('pose_source', 'gps'),
    ('baudrate', 'fast'),
]


def test_bad_start_parameters_are_refused_with_a_clear_message(tmp_path):
    """A bad read-only start-up parameter: the node refuses to start, exit code 2, one error
    line naming the parameter, no traceback (all cases started at once, to save time).

    Each in a domain of its own: eight participants appearing and vanishing together once
    deadlocked one of them still creating its endpoints inside Fast DDS 3.2 (gdb: the reception
    thread removing a vanished peer's writer waits in ResourceEvent::unregister_timer for the
    event thread, which waits for the PDP mutex; eProsima/Fast-DDS#6502). Discovery is not
    what this test is about."""
    from dmdsm_common.testing import ISOLATED_DOMAINS, executable

    exe = str(executable('dmdsm_driver', 'driver_node'))
    with Graph() as g:
        procs = [g.start_command([exe, '--ros-args', '-p', f'port:={tmp_path / "none"}',
                                  '-p', f'{name}:={value}'], f'driver_{i}',
                                 domain_id=ISOLATED_DOMAINS[i])
                 for i, (name, value) in enumerate(BAD_START)]
        for (name, _), proc in zip(BAD_START, procs):
            rc = proc.wait_exit(180)  # bounds a hang; 8 starts at once on 2 loaded cores
            out = proc.output(20000)
            assert rc == 2, f'{name}: {out}'
            assert 'Traceback' not in out, out
            # ours: one line; rcl adds its own "[ERROR] ... [rcl]: Failed to parse global
            # arguments" before it for a -p rule it cannot parse (a mixed-type list); Fast
            # DDS's transport lines (RTPS_...) are not the node's
            lines = [ln for ln in out.splitlines() if ln.strip() and 'RTPS_' not in ln
                     and not ln.endswith('[rcl]: Failed to parse global arguments')]
            assert len(lines) == 1, out
            assert lines[0].startswith('[driver_node] refusing to start: '), out
            assert name in lines[0], out


def test_best_effort_pose_publisher_is_named_and_pose_qos_sensor_data_takes_it(tmp_path):
    """A RELIABLE pose subscription never matches a BEST_EFFORT publisher (many robot drivers
    publish poses with sensor-data QoS): the driver says so (log, pose_qos_incompatible) instead
    of silently dropping every pulse for want of a pose; with pose_qos:=sensor_data it takes
    that publisher's poses."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.qos import qos_profile_sensor_data

    cov = np.diag([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4])
    with Graph() as g:
        diag = g.collect('/diagnostics', DiagnosticArray)
        pub = g.publisher(POSE_TOPIC, PoseWithCovarianceStamped, qos=qos_profile_sensor_data)
        strict = start_driver(g, tmp_path / 'a')
        g.wait_until(lambda: int((driver_values(diag) or {}).get('pose_qos_incompatible', 0))
                     >= 1, 30, 'the incompatible pose publisher counted', processes=[strict])
        g.wait_until(lambda: 'pose_qos:=sensor_data' in strict.output(), 10,
                     'the advice in the log', processes=[strict])
        assert int(driver_values(diag).get('poses', 0)) == 0
        strict.stop()
        taker = start_driver(g, tmp_path / 'b', pose_qos='sensor_data')
        g.wait_for_subscribers(pub, 1, timeout=30, processes=[taker])

        def received() -> bool:
            pub.publish(pose_msg(time.time_ns(), cov))
            return int((driver_values(diag) or {}).get('poses', 0)) > 0

        g.wait_until(received, 30, 'poses taken with pose_qos sensor_data', processes=[taker])
        assert int(driver_values(diag).get('pose_qos_incompatible', 0)) == 0
