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

from dmdsm_common.threads import CPU_PRIORITIES, BackgroundProcess, set_process_priority

linux_idle = pytest.mark.skipif(not hasattr(os, 'SCHED_IDLE'), reason='Linux scheduling only')

#: a fresh interpreter: a thread started before and one started after set_process_priority;
#: prints the policies of all threads (before the call, the returned count, after)
PRIORITY_PROBE = """
import os, threading, time, json
from dmdsm_common.threads import set_process_priority
ev = threading.Event()
def policy_of_self(out):
    out.append(os.sched_getscheduler(0)); ev.wait(5)
early = []
t1 = threading.Thread(target=policy_of_self, args=(early,)); t1.start()
time.sleep(0.1)
tids = [int(t) for t in os.listdir('/proc/self/task')]
before = sorted({os.sched_getscheduler(t) for t in tids})
n = set_process_priority('idle')
after = sorted({os.sched_getscheduler(t) for t in os.listdir('/proc/self/task') and
                [int(t) for t in os.listdir('/proc/self/task')]})
late = []
t2 = threading.Thread(target=policy_of_self, args=(late,)); t2.start()
time.sleep(0.1); ev.set(); t1.join(); t2.join()
print(json.dumps({'before': before, 'changed': n, 'threads': len(tids), 'after': after,
                  'late': late, 'idle': os.SCHED_IDLE, 'other': os.SCHED_OTHER}))
"""


@linux_idle
def test_idle_priority_reaches_every_thread_and_new_ones() -> None:
    import json

    out = subprocess.run([sys.executable, '-c', PRIORITY_PROBE], capture_output=True,
                         text=True, timeout=60, check=True)
    r = json.loads(out.stdout)
    assert r['before'] == [r['other']]
    assert r['changed'] == r['threads'] >= 2  # the main thread and the early one
    assert r['after'] == [r['idle']]
    assert r['late'] == [r['idle']]  # a thread started afterwards inherits the policy


def test_normal_priority_changes_nothing_and_bad_names_are_refused() -> None:
    assert CPU_PRIORITIES == ('normal', 'idle')
    before = os.sched_getscheduler(0) if hasattr(os, 'sched_getscheduler') else None
    assert set_process_priority('normal') == 0
    if before is not None:
        assert os.sched_getscheduler(0) == before
    with pytest.raises(ValueError, match='must be one of'):
        set_process_priority('realtime')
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
