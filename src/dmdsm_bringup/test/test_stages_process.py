"""`stages` (three nodes in one process): refuses a bad parameter of any node with exit 2,
rejects unknown arguments, and ends cleanly on SIGTERM."""

import os
import signal
import subprocess
import time

from dmdsm_common.testing import Graph, assert_intake_realtime, executable, loopback_env


def _run(argv, timeout=60):
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout,
                          env=loopback_env(), check=False)


def test_bad_parameter_of_one_node_refuses_the_process():
    exe = str(executable('dmdsm_bringup', 'stages'))
    proc = _run([exe, '--no-msm', '--ros-args', '-p', 'gate_chi2:=-1.0'])
    assert proc.returncode == 2
    assert 'refusing to start' in proc.stderr and 'gate_chi2' in proc.stderr


def test_unknown_argument_is_refused():
    proc = _run([str(executable('dmdsm_bringup', 'stages')), '--bogus'])
    assert proc.returncode == 2 and '--bogus' in proc.stderr


def test_all_nodes_appear_and_sigterm_ends_cleanly(tmp_path):
    with Graph(name='stages_probe', log_dir=tmp_path) as g:
        p = g.start('dmdsm_bringup', 'stages', args=['--no-msm'])
        g.wait_until(lambda: {'tof_node', 'fusion_node'} <= set(g.node.get_node_names()), 60.0,
                     'tof_node and fusion_node in the graph', [p])
        os.killpg(p.popen.pid, signal.SIGTERM)
        t = time.monotonic()
        while p.popen.poll() is None and time.monotonic() - t < 30:
            time.sleep(0.1)
        assert p.popen.returncode == 0


def test_composed_msm_leaves_the_process_at_normal_priority(tmp_path):
    """msm_node's cpu_priority:=idle is not applied when it shares the process with tof_node
    and fusion_node: every thread of ``stages`` stays SCHED_OTHER but msm's intake thread,
    whose own intake_priority (realtime by default) is a thread's, not the process's."""
    with Graph(name='stages_prio', log_dir=tmp_path) as g:
        p = g.start('dmdsm_bringup', 'stages',
                    params={'model': 'water_bottle', 'cpu_priority': 'idle'})
        g.wait_until(lambda: {'tof_node', 'fusion_node', 'msm_node'}
                     <= set(g.node.get_node_names()), 60.0, 'the three nodes', [p])
        g.wait_until(lambda: "cpu_priority 'idle' not applied: this process hosts"
                     in p.output(), 60.0, "msm_node's priority decision", [p])
        # (checking every thread at SCHED_OTHER raced msm's intake thread being made
        # real-time and lost in a CI rehearsal: {SCHED_OTHER, SCHED_RR})
        assert_intake_realtime(g, p, os.SCHED_OTHER)
