"""CPU priority and the background worker process (dmdsm_common.threads): real child
processes and real scheduling policies (Linux), read back from the kernel."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from dmdsm_common.testing import expected_policy, realtime_permitted
from dmdsm_common.threads import CPU_PRIORITIES, BackgroundProcess, set_process_priority

linux_idle = pytest.mark.skipif(not hasattr(os, 'SCHED_IDLE'), reason='Linux scheduling only')

#: a fresh interpreter: a thread started before and one started after set_process_priority;
#: prints the policies of all threads (before the call, the returned count, after)
PRIORITY_PROBE = """
import os, sys, threading, time, json
from dmdsm_common.threads import set_process_priority
ev = threading.Event()
def policy_of_self(out):
    out.append(os.sched_getscheduler(0)); ev.wait(5)
early = []
t1 = threading.Thread(target=policy_of_self, args=(early,)); t1.start()
time.sleep(0.1)
tids = [int(t) for t in os.listdir('/proc/self/task')]
before = sorted({os.sched_getscheduler(t) for t in tids})
try:
    n = set_process_priority(sys.argv[1])
except PermissionError as exc:
    n = str(exc)
after = sorted({os.sched_getscheduler(t) for t in os.listdir('/proc/self/task') and
                [int(t) for t in os.listdir('/proc/self/task')]})
late = []
t2 = threading.Thread(target=policy_of_self, args=(late,)); t2.start()
time.sleep(0.1); ev.set(); t1.join(); t2.join()
print(json.dumps({'before': before, 'changed': n, 'threads': len(tids), 'after': after,
                  'late': late}))
"""


@linux_idle
@pytest.mark.parametrize('priority', ['idle', 'realtime'])
def test_priority_reaches_every_thread_and_new_ones(priority: str) -> None:
    """Every thread, and one started afterwards, runs at the policy; 'realtime' where this
    user may not: a PermissionError that says how to allow it, and nothing changed."""
    import json

    out = subprocess.run([sys.executable, '-c', PRIORITY_PROBE, priority], capture_output=True,
                         text=True, timeout=60, check=True)
    r = json.loads(out.stdout)
    assert r['before'] == [os.SCHED_OTHER]
    want = expected_policy(priority)
    if want == os.SCHED_OTHER:  # realtime refused here
        assert 'rtprio' in r['changed'] and 'limits.conf' in r['changed'], r['changed']
        assert r['after'] == r['late'] == [os.SCHED_OTHER]
        return
    assert r['changed'] == r['threads'] >= 2  # the main thread and the early one
    assert r['after'] == [want]
    assert r['late'] == [want]  # a thread started afterwards inherits the policy
    if priority == 'realtime':
        assert os.sched_getparam(0).sched_priority == 0  # this process was never touched


def _without_realtime_privilege() -> None:
    """preexec_fn: no rtprio limit and (root) no CAP_SYS_NICE after the exec, so that
    SCHED_RR is refused for real."""
    import ctypes
    import resource

    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    if os.geteuid() == 0:
        libc = ctypes.CDLL(None, use_errno=True)
        pr_capbset_drop, cap_sys_nice = 24, 23
        if libc.prctl(pr_capbset_drop, cap_sys_nice, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), 'prctl(PR_CAPBSET_DROP, CAP_SYS_NICE)')


@linux_idle
def test_realtime_refused_says_how_to_allow_it_and_changes_nothing() -> None:
    import json

    out = subprocess.run([sys.executable, '-c', PRIORITY_PROBE, 'realtime'],
                         capture_output=True, text=True, timeout=60, check=True,
                         preexec_fn=_without_realtime_privilege)
    r = json.loads(out.stdout)
    assert isinstance(r['changed'], str), r  # the PermissionError's text
    assert 'CAP_SYS_NICE' in r['changed'] and 'ulimit -r is 0' in r['changed']
    assert 'limits.conf' in r['changed']
    assert r['after'] == r['late'] == [os.SCHED_OTHER]


#: a fresh interpreter at 'realtime' starts a BackgroundProcess: the child begins at normal
#: priority (then applies its own), the calling thread keeps SCHED_RR
CHILD_OF_REALTIME = """
import json, os
from dmdsm_common.threads import BackgroundProcess, set_process_priority
set_process_priority('realtime')
bg = BackgroundProcess('normal')
child = bg.run(os.sched_getscheduler, 0)
idle = BackgroundProcess('idle')
child_idle = idle.run(os.sched_getscheduler, 0)
print(json.dumps({'child': child, 'child_idle': child_idle, 'self': os.sched_getscheduler(0),
                  'prio': os.sched_getparam(0).sched_priority}))
bg.close(); idle.close()
"""


@linux_idle
def test_background_child_of_a_realtime_thread_starts_at_normal_priority() -> None:
    import json

    from dmdsm_common.threads import REALTIME_PRIORITY

    if not realtime_permitted():
        with pytest.raises(subprocess.CalledProcessError) as info:
            subprocess.run([sys.executable, '-c', CHILD_OF_REALTIME], capture_output=True,
                           text=True, timeout=120, check=True)
        assert 'PermissionError' in info.value.stderr
        return
    out = subprocess.run([sys.executable, '-c', CHILD_OF_REALTIME], capture_output=True,
                         text=True, timeout=120, check=True)
    r = json.loads(out.stdout)
    assert r['child'] == os.SCHED_OTHER
    assert r['child_idle'] == os.SCHED_IDLE
    assert r['self'] == os.SCHED_RR and r['prio'] == REALTIME_PRIORITY


class _Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def warning(self, text: str) -> None:
        self.lines.append(('warning', text))

    def info(self, text: str) -> None:
        self.lines.append(('info', text))


class _FakeNode:
    def __init__(self) -> None:
        self.log = _Log()

    def get_logger(self) -> _Log:
        return self.log


def _refuse_scheduling(monkeypatch, threads) -> list[tuple]:
    """Make the OS refuse every policy change; returns the list of attempted changes."""
    tried: list[tuple] = []

    def refuse(*args: object) -> None:
        tried.append(args)
        raise PermissionError(1, 'Operation not permitted')

    monkeypatch.setattr(threads.os, 'sched_setscheduler', refuse)
    monkeypatch.setattr(threads.os, 'sched_getscheduler', lambda _tid: os.SCHED_OTHER)
    return tried


def test_refused_priority_is_logged_and_the_node_goes_on_at_normal(monkeypatch) -> None:
    """apply_cpu_priority (unit, the OS call mocked to refuse): a warning that names the
    priority and the reason, 'normal' returned; shared processes are not touched at all."""
    from dmdsm_common import threads
    from dmdsm_common.params import apply_cpu_priority

    _refuse_scheduling(monkeypatch, threads)
    node = _FakeNode()
    assert apply_cpu_priority(node, 'realtime') == 'normal'
    level, text = node.log.lines[-1]
    assert level == 'warning' and "'realtime' not applied" in text and 'rtprio' in text
    assert apply_cpu_priority(node, 'realtime', shares_process=True) == 'normal'
    assert node.log.lines[-1][0] == 'info' and 'other nodes' in node.log.lines[-1][1]
    assert apply_cpu_priority(node, 'normal') == 'normal' and len(node.log.lines) == 2


def test_normal_priority_changes_nothing_and_bad_names_are_refused() -> None:
    assert CPU_PRIORITIES == ('normal', 'idle', 'realtime')
    before = os.sched_getscheduler(0) if hasattr(os, 'sched_getscheduler') else None
    assert set_process_priority('normal') == 0
    if before is not None:
        assert os.sched_getscheduler(0) == before
    with pytest.raises(ValueError, match='must be one of'):
        set_process_priority('high')
    with pytest.raises(ValueError, match='must be one of'):
        BackgroundProcess('high')


@linux_idle
def test_background_runs_in_an_idle_child_and_returns_identical_results() -> None:
    rng = np.random.default_rng(3)
    a = rng.normal(size=(60, 60))
    spd = a @ a.T + 60 * np.eye(60)
    bg = BackgroundProcess('idle', name='test_bg')
    try:
        assert bg.pid is None  # started at the first call
        pid = bg.run(os.getpid)
        assert pid != os.getpid() and bg.pid == pid
        assert bg.run(os.sched_getscheduler, 0) == os.SCHED_IDLE
        # the parent's value, else the one-BLAS-thread default (setdefault)
        want = os.environ.get('OPENBLAS_NUM_THREADS', '1')
        assert bg.run(os.getenv, 'OPENBLAS_NUM_THREADS') == want
        # bit for bit what this process computes (a 60 x 60 Cholesky: one BLAS block)
        assert np.array_equal(bg.run(np.linalg.cholesky, spd), np.linalg.cholesky(spd))
        assert bg.run(os.getpid) == pid  # the child is kept between calls
    finally:
        bg.close()
    assert bg.pid is None
    assert not os.path.exists(f'/proc/{pid}')  # stopped and reaped


def test_an_exception_in_the_child_is_raised_here_and_the_child_goes_on() -> None:
    bg = BackgroundProcess('normal')
    try:
        with pytest.raises(ValueError, match='math domain error'):
            bg.run(math.sqrt, -1.0)
        assert bg.run(math.fsum, [0.1] * 10) == 1.0
    finally:
        bg.close()


def test_a_child_that_dies_is_reported_and_replaced_at_the_next_call() -> None:
    bg = BackgroundProcess('normal')
    try:
        first = bg.run(os.getpid)
        with pytest.raises(ChildProcessError, match='died'):
            bg.run(os._exit, 3)
        second = bg.run(os.getpid)
        assert second != first
    finally:
        bg.close()


def test_stop_while_waiting_ends_the_child() -> None:
    bg = BackgroundProcess('normal')
    stop = threading.Event()
    pid = bg.run(os.getpid)
    timer = threading.Timer(0.3, stop.set)
    timer.start()
    with pytest.raises(InterruptedError):
        bg.run(time.sleep, 60.0, stop=stop, poll=0.05)
    timer.join()
    # the child was ended, not waited for (it would have slept 60 s)
    assert bg.pid is None and not os.path.exists(f'/proc/{pid}')


def test_intake_priority_sets_that_thread_only_and_a_refusal_is_logged(monkeypatch) -> None:
    """apply_intake_priority (unit, the OS call mocked): 'realtime' asks for SCHED_RR on the
    intake's thread id and nothing else; refused, a warning naming it and 'normal'
    returned; 'normal' touches nothing."""
    from dmdsm_common import threads
    from dmdsm_common.params import apply_intake_priority

    class Intake:
        native_id = 4242

    tried = _refuse_scheduling(monkeypatch, threads)
    node = _FakeNode()
    assert apply_intake_priority(node, Intake(), 'realtime') == 'normal'
    assert [a[0] for a in tried] == [4242] and tried[0][1] == os.SCHED_RR
    level, text = node.log.lines[-1]
    assert level == 'warning' and "intake_priority 'realtime' not applied" in text
    assert 'rtprio' in text
    assert apply_intake_priority(node, Intake(), 'normal') == 'normal'
    assert len(tried) == 1 and len(node.log.lines) == 1
    granted: list[tuple] = []
    monkeypatch.setattr(threads.os, 'sched_setscheduler', lambda *a: granted.append(a))
    assert apply_intake_priority(node, Intake(), 'realtime') == 'realtime'
    assert granted == [(4242, os.SCHED_RR, os.sched_param(threads.REALTIME_PRIORITY))]
