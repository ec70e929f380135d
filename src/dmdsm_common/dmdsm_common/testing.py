"""Multi-process test harness for graph-level tests.

Starts nodes as separate processes from the installed console scripts
(``install/<pkg>/lib/<pkg>/<exe>``, what ``ros2 run`` would start), waits for discovery by
publisher / subscriber counts with timeouts (never fixed sleeps), collects messages in a probe
node spun in a background thread, and ends only the processes it started, by pid, also when a
test fails. A process that exits while the harness waits on it raises :class:`ProcessDied`
with the tail of its output, so a crashed node is reported instead of hung on.

Every process runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the harness's
``ROS_DOMAIN_ID``: traffic stays on 127.0.0.1.
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

LOCALHOST_ENV = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}


class HarnessError(RuntimeError):
    """The harness could not do what a test asked (timeout, missing executable)."""


class ProcessDied(HarnessError):
    """A process started by the harness exited while it was expected to run."""


def relayout(rows: Any, name: str, typ: Any, count: int = 1) -> Any:
    """Structured ``rows`` in a layout where field ``name`` has type ``typ`` and PointField
    count ``count`` (the other fields as they are; the values converted, a count-``count``
    field repeating the value): a cloud some other publisher might send."""
    import numpy as np

    from dmdsm_common.pointcloud import make_dtype

    spec = [(n, rows.dtype[n]) if n != name else (n, typ, count) for n in rows.dtype.names]
    out = np.zeros(rows.size, make_dtype(spec))
    for n in rows.dtype.names:
        out[n] = rows[n][:, None] if (n == name and count > 1) else rows[n]
    return out


def loopback_env(domain_id: int | None = None) -> dict[str, str]:
    """Environment for a ROS process: this one's, loopback-only discovery, a domain id."""
    env = dict(os.environ)
    env.update(LOCALHOST_ENV)
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


#: domain ids above pick_domain_id's range, for processes that must discover no one
ISOLATED_DOMAINS = range(201, 233)


def pick_domain_id() -> int:
    """A domain id for this test session: $ROS_DOMAIN_ID if set, else one derived from the pid
    (1..200), so that concurrent test sessions on one machine do not see each other."""
    if os.environ.get('ROS_DOMAIN_ID'):
        return int(os.environ['ROS_DOMAIN_ID'])
    return 1 + os.getpid() % 200


def executable(package: str, name: str) -> Path:
    """Path of an installed console script of ``package`` (ament index lookup)."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = Path(get_package_prefix(package))
    except PackageNotFoundError as exc:
        raise HarnessError(f'package {package!r} is not installed; run `make setup`') from exc
    path = prefix / 'lib' / package / name
    if not path.exists():
        raise HarnessError(f'no executable {name!r} in {path.parent}; rebuild with `make setup`')
    return path


@dataclass
class NodeProcess:
    """One process started by the harness; output goes to a temp file."""

    name: str
    argv: list[str]
    popen: subprocess.Popen
    log_path: Path

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def output(self, tail: int = 4000) -> str:
        """The last ``tail`` characters of the process's stdout + stderr."""
        try:
            text = self.log_path.read_text(errors='replace')
        except OSError:
            return ''
        return text[-tail:]

    def check_alive(self) -> None:
        """Raise ProcessDied (with its output) if the process has exited."""
        rc = self.popen.poll()
        if rc is not None:
            raise ProcessDied(f'{self.name} (pid {self.pid}) exited with code {rc}:\n'
                              f'{self.output()}')

    def wait_exit(self, timeout: float) -> int:
        """Wait for the process to end; its exit code. If it is still running after
        ``timeout`` s it is asked for its threads' stacks (SIGUSR1, which dmdsm's node
        processes answer on stderr), stopped, and an AssertionError carries its log."""
        try:
            return self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pass
        threads = thread_states(self.pid)
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, signal.SIGUSR1)
        time.sleep(1.0)
        self.stop(timeout=2.0)
        raise AssertionError(f'{self.name} (pid {self.pid}) still running after {timeout} s; '
                             f'its threads (name state wchan): {threads}; its log, with the '
                             f'stacks it dumped:\n{self.output(16000)}')

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL, each after ``timeout``; returns the exit code.

        Signals go to this pid only (and its own process group, which the harness created
        for it with ``start_new_session``), never to anything else.
        """
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.popen.poll() is not None:
                break
            try:
                os.killpg(self.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                continue
        return self.popen.poll()


def thread_states(pid: int) -> list[tuple[str, str, str]]:
    """(name, state, kernel wait channel) of each thread of a process, from /proc: where a
    process that does not answer sits (e.g. ``futex_wait_queue`` in a lock)."""
    out = []
    for task in sorted(Path(f'/proc/{pid}/task').glob('*')):
        try:
            stat = (task / 'stat').read_text()
            wchan = (task / 'wchan').read_text().strip() or '-'
        except OSError:
            continue
        name = stat[stat.index('(') + 1:stat.rindex(')')]
        out.append((name, stat[stat.rindex(')') + 2], wchan))
    return out


@dataclass
class Collector:
    """Messages received on one topic by the probe node."""

    topic: str
    messages: list[Any] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    event: threading.Condition = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.event = threading.Condition(self.lock)

    def add(self, msg: Any) -> None:
        with self.event:
            self.messages.append(msg)
            self.event.notify_all()

    def snapshot(self) -> list[Any]:
        with self.lock:
            return list(self.messages)

    def __len__(self) -> int:
        with self.lock:
            return len(self.messages)


class Graph:
    """A probe node plus the node processes of one test (or of ``dmdsm run``). Use as a
    context manager. Process output goes to ``log_dir`` (default: a temporary directory).

    Example::

        with Graph() as g:
            tof = g.start('dmdsm_tof', 'tof_node', params={'debug_echo': True})
            pub = g.publisher('/dmdsm/raw', RawScan)
            out = g.collect('/dmdsm/tof/debug/raw', RawScan)
            g.wait_for_subscribers(pub, 1, processes=[tof])
            ...
            g.wait_for_count(out, 200, timeout=30)
    """

    def __init__(self, domain_id: int | None = None, name: str = 'dmdsm_test_probe',
                 log_dir: Path | None = None) -> None:
        self.domain_id = pick_domain_id() if domain_id is None else domain_id
        self._name = name
        self.processes: list[NodeProcess] = []
        self._tmp = tempfile.TemporaryDirectory(prefix='dmdsm_graph_')
        self.log_dir = Path(log_dir) if log_dir is not None else Path(self._tmp.name)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._context = None
        self.node = None
        self._executor = None
        self._thread: threading.Thread | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    def __enter__(self) -> Graph:
        import rclpy
        from rclpy.executors import MultiThreadedExecutor

        os.environ.update(LOCALHOST_ENV)
        os.environ['ROS_DOMAIN_ID'] = str(self.domain_id)
        self._context = rclpy.Context()
        rclpy.init(context=self._context, domain_id=self.domain_id)
        self.node = rclpy.create_node(self._name, context=self._context)
        self._executor = MultiThreadedExecutor(num_threads=2, context=self._context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        return self

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        with contextlib.suppress(ExternalShutdownException):
            self._executor.spin()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Stop every process this harness started (by pid), then the probe node."""
        for proc in reversed(self.processes):
            proc.stop()
        if self._executor is not None:
            self._executor.shutdown(timeout_sec=2.0)
            self._executor = None
        if self.node is not None:
            self.node.destroy_node()
            self.node = None
        if self._context is not None:
            import rclpy

            if self._context.ok():
                rclpy.shutdown(context=self._context)
            self._context = None
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._tmp.cleanup()

    # -- processes ---------------------------------------------------------------------------
    def start(self, package: str, exe: str, args: Sequence[str] = (),
              params: dict[str, Any] | None = None, name: str | None = None,
              ros_args: Sequence[str] = ()) -> NodeProcess:
        """Start an installed console script as a separate process.

        Args:
            package, exe: what ``ros2 run package exe`` would start.
            args: plain arguments before ``--ros-args``.
            params: parameter overrides (``-p name:=value``, values YAML-formatted).
            name: label for error messages (default ``exe``).
            ros_args: further ROS arguments (remaps, ``--params-file``...).
        """
        argv = [str(executable(package, exe)), *args]
        extra = list(ros_args)
        for key, value in (params or {}).items():
            extra += ['-p', f'{key}:={_yaml_value(value)}']
        if extra:
            argv += ['--ros-args', *extra]
        return self.start_command(argv, name or exe)

    def start_command(self, argv: Sequence[str], name: str,
                      domain_id: int | None = None) -> NodeProcess:
        """Start any command as a separate process with the loopback ROS environment, in the
        graph's domain unless ``domain_id`` names another (a process that must see no one)."""
        log_path = self.log_dir / f'{name}-{len(self.processes)}.log'
        log = open(log_path, 'wb')  # noqa: SIM115 - handed to the child, closed below
        try:
            popen = subprocess.Popen(list(argv), stdout=log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL,
                                     env=loopback_env(self.domain_id if domain_id is None
                                                      else domain_id),
                                     start_new_session=True)
        finally:
            log.close()
        proc = NodeProcess(name=name, argv=list(argv), popen=popen, log_path=log_path)
        self.processes.append(proc)
        return proc

    # -- probe endpoints ---------------------------------------------------------------------
    def publisher(self, topic: str, msg_type: Any, qos: Any = None) -> Any:
        from dmdsm_common.qos import reliable_keep_all

        return self.node.create_publisher(msg_type, topic, qos or reliable_keep_all())

    def collect(self, topic: str, msg_type: Any, qos: Any = None, raw: bool = False) -> Collector:
        """Subscribe the probe node to ``topic`` and collect every message."""
        from dmdsm_common.qos import reliable_keep_all

        col = Collector(topic)
        sub = self.node.create_subscription(msg_type, topic, col.add, qos or reliable_keep_all(),
                                            raw=raw)
        col.subscription = sub  # type: ignore[attr-defined]
        return col

    # -- waiting -----------------------------------------------------------------------------
    def _wait(self, predicate: Callable[[], bool], timeout: float, what: str,
              processes: Sequence[NodeProcess] | None) -> None:
        deadline = time.monotonic() + timeout
        watched = self.processes if processes is None else processes
        while True:
            if predicate():
                return
            for proc in watched:
                proc.check_alive()
            if time.monotonic() > deadline:
                logs = '\n'.join(f'--- {p.name}:\n{p.output(1500)}' for p in watched)
                raise HarnessError(f'timed out after {timeout:.1f} s waiting for {what}\n{logs}')
            time.sleep(0.01)

    def wait_for_subscribers(self, publisher: Any, count: int = 1, timeout: float = 20.0,
                             processes: Sequence[NodeProcess] | None = None) -> None:
        """Wait until ``publisher`` has at least ``count`` matched subscriptions."""
        self._wait(lambda: publisher.get_subscription_count() >= count, timeout,
                   f'{count} subscriber(s) on {publisher.topic_name}', processes)

    def wait_for_publishers(self, collector: Collector, count: int = 1, timeout: float = 20.0,
                            processes: Sequence[NodeProcess] | None = None) -> None:
        """Wait until the collector's topic has at least ``count`` matched publishers."""
        sub = collector.subscription  # type: ignore[attr-defined]
        self._wait(lambda: sub.get_publisher_count() >= count, timeout,
                   f'{count} publisher(s) on {collector.topic}', processes)

    def wait_for_count(self, collector: Collector, count: int, timeout: float = 30.0,
                       processes: Sequence[NodeProcess] | None = None) -> list[Any]:
        """Wait until ``count`` messages arrived on the collector; returns a snapshot."""
        self._wait(lambda: len(collector) >= count, timeout,
                   f'{count} messages on {collector.topic} (have {len(collector)})', processes)
        return collector.snapshot()

    def publish_until(self, publisher: Any, msg: Any, collector: Collector, count: int = 1,
                      timeout: float = 30.0, period: float = 0.1,
                      processes: Sequence[NodeProcess] | None = None) -> list[Any]:
        """Publish ``msg`` every ``period`` [s] until ``collector`` holds ``count`` messages.

        Seeing a remote publisher in the graph does not mean it has matched our subscription
        (discovery is asymmetric); a volatile message sent before the match is dropped. For a
        request/echo check, repeat the request until the answer comes.
        """
        deadline = time.monotonic() + timeout
        while len(collector) < count:
            publisher.publish(msg)
            time.sleep(period)
            for proc in (self.processes if processes is None else processes):
                proc.check_alive()
            if time.monotonic() > deadline:
                raise HarnessError(f'no {count} answers on {collector.topic} after '
                                   f'{timeout:.0f} s of publishing')
        return collector.snapshot()

    def call(self, client: Any, request: Any, timeout: float = 30.0,
             processes: Sequence[NodeProcess] | None = None) -> Any:
        """Call a service from the probe node and wait for the response, failing early if a
        watched process dies (default: every process of the graph)."""
        self._wait(client.service_is_ready, timeout, f'service {client.srv_name}', processes)
        future = client.call_async(request)
        self._wait(future.done, timeout, f'response of {client.srv_name}', processes)
        return future.result()

    def set_parameter(self, client: Any, name: str, value: Any,
                      timeout: float = 30.0) -> Any:
        """SetParameters with one parameter through ``client`` (a
        ``rcl_interfaces/srv/SetParameters`` client); returns its SetParametersResult."""
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters

        pv = ParameterValue()
        if isinstance(value, bool):
            pv.type, pv.bool_value = ParameterType.PARAMETER_BOOL, value
        elif isinstance(value, int):
            pv.type, pv.integer_value = ParameterType.PARAMETER_INTEGER, value
        elif isinstance(value, float):
            pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, value
        else:
            pv.type, pv.string_value = ParameterType.PARAMETER_STRING, str(value)
        res = self.call(client, SetParameters.Request(
            parameters=[Parameter(name=name, value=pv)]), timeout)
        assert len(res.results) == 1
        return res.results[0]

    def wait_until(self, predicate: Callable[[], bool], timeout: float, what: str,
                   processes: Sequence[NodeProcess] | None = None) -> None:
        """Wait for any condition, failing early if a watched process dies."""
        self._wait(predicate, timeout, what, processes)


def assert_refuses_parameter(package: str, exe: str, override: str, name: str,
                             timeout: float = 30.0) -> None:
    """Start ``exe`` with the bad parameter ``override`` (``key:=value``): it must exit with
    code 2 and print exactly one line naming ``name``, no traceback (dmdsm_common.node).
    Fast DDS's own transport log lines (``RTPS_...``, e.g. a shared-memory port still locked
    by a killed process, seen once in a CI rehearsal) are not the node's and are left out."""
    argv = [str(executable(package, exe)), '--ros-args', '-p', override]
    res = subprocess.run(argv, env=loopback_env(pick_domain_id()), capture_output=True,
                         text=True, timeout=timeout, check=False)
    assert res.returncode == 2, res.stdout + res.stderr
    lines = [ln for ln in (res.stdout + res.stderr).splitlines()
             if ln.strip() and 'RTPS_' not in ln]
    assert len(lines) == 1 and 'refusing to start' in lines[0] and name in lines[0], lines
    assert 'Traceback' not in res.stderr


def thread_policies(pid: int) -> set[int]:
    """The scheduling policies (``os.SCHED_*``, without the reset-on-fork flag) of every
    thread of process ``pid``."""
    return set(thread_policy_counts(pid))


def thread_policy_counts(pid: int) -> dict[int, int]:
    """How many threads of process ``pid`` run under each scheduling policy
    (``os.SCHED_*``, without the reset-on-fork flag)."""
    out: dict[int, int] = {}
    for task in os.listdir(f'/proc/{pid}/task'):
        try:
            policy = os.sched_getscheduler(int(task)) & ~getattr(os, 'SCHED_RESET_ON_FORK', 0)
        except ProcessLookupError:  # the thread ended meanwhile
            continue
        out[policy] = out.get(policy, 0) + 1
    return out


def child_pids(pid: int) -> list[int]:
    """Live child processes of ``pid`` (every thread's children, from /proc)."""
    out: list[int] = []
    for task in Path(f'/proc/{pid}/task').iterdir():
        try:
            out += [int(c) for c in (task / 'children').read_text().split()]
        except OSError:
            continue
    return [c for c in out if Path(f'/proc/{c}').exists()]


def spawned_children(pid: int) -> list[int]:
    """The live ``multiprocessing`` spawn children of process ``pid`` (a node's
    :class:`~dmdsm_common.threads.BackgroundProcess` workers; not its resource tracker)."""
    alive = []
    for c in child_pids(pid):
        try:
            cmdline = Path(f'/proc/{c}/cmdline').read_bytes().decode(errors='replace')
        except OSError:  # ended meanwhile
            continue
        if 'spawn_main' in cmdline:
            alive.append(c)
    return alive


_REALTIME_PROBE = """
from dmdsm_common.threads import set_process_priority
try:
    set_process_priority('realtime')
except PermissionError:
    raise SystemExit(3)
"""


@functools.cache
def realtime_permitted() -> bool:
    """Whether this user may put a process at ``cpu_priority`` ``realtime`` (tried in a
    child interpreter, so this process keeps its policy): the nodes' expected policy."""
    r = subprocess.run([sys.executable, '-c', _REALTIME_PROBE], capture_output=True,
                       text=True, timeout=60, check=False)
    if r.returncode not in (0, 3):
        raise HarnessError(f'realtime probe failed: {r.stderr.strip()}')
    return r.returncode == 0


def expected_policy(priority: str) -> int:
    """The ``os.SCHED_*`` a node started with ``cpu_priority`` ``priority`` runs at here."""
    if priority == 'realtime':
        return os.SCHED_RR if realtime_permitted() else os.SCHED_OTHER
    return os.SCHED_IDLE if priority == 'idle' else os.SCHED_OTHER


def assert_intake_realtime(graph: Graph, proc: NodeProcess, rest: int,
                           timeout: float = 30.0) -> None:
    """A node started with ``intake_priority:=realtime``: where this user may, exactly one
    thread (the intake) reaches ``SCHED_RR`` and every other one keeps policy ``rest``;
    where not, all keep ``rest`` and the node's log says why."""
    if expected_policy('realtime') == os.SCHED_RR:
        graph.wait_until(lambda: thread_policy_counts(proc.pid).get(os.SCHED_RR, 0) >= 1,
                         timeout, 'the intake thread at SCHED_RR', [proc])
        counts = thread_policy_counts(proc.pid)
        assert counts[os.SCHED_RR] == 1 and set(counts) == {rest, os.SCHED_RR}, counts
    else:
        graph.wait_until(lambda: "intake_priority 'realtime' not applied" in proc.output(),
                         timeout, 'the intake priority refusal logged', [proc])
        assert thread_policies(proc.pid) == {rest}


def assert_sigterm_exits_0(proc: NodeProcess, timeout: float = 30.0) -> None:
    """SIGTERM (what a process manager sends) must end the node with exit code 0 (its
    destroy_node ran), not 143."""
    proc.check_alive()
    proc.popen.send_signal(signal.SIGTERM)
    assert proc.wait_exit(timeout) == 0, proc.output()


def _yaml_value(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(_yaml_value(v) for v in value) + ']'
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    return repr(value)
