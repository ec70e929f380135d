"""recorder_node and player_node refuse a bad start-up parameter as every other dmdsm node
does (``dmdsm_common.node.run_node``): exit code 2 and one line naming the parameter, no
traceback, no bag created. rclpy raises its ParameterException family for out-of-range and
mistyped overrides, which the two nodes' own start-up did not catch (traceback, exit 1: for
the player also the code of "no subscribers")."""

from __future__ import annotations

from pathlib import Path

import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from dmdsm_common.testing import ISOLATED_DOMAINS, Graph, executable
from dmdsm_driver.bag import BagWriter

#: domains of their own: these processes must discover no one (see
#: test_driver_node_pose.test_bad_start_parameters_are_refused_with_a_clear_message); the
#: first eight are that test's
DOMAINS = ISOLATED_DOMAINS[8:]


def string_bag(path: Path) -> Path:
    with BagWriter(path) as w:
        w.add_topic('/chatter', 'std_msgs/msg/String')
        w.write('/chatter', 1_000, serialize_message(String(data='m')))
    return path


def test_bad_start_parameters_exit_2_with_one_line(tmp_path):
    bag = string_bag(tmp_path / 'good')
    cases = [  # (node, parameter, value, text the line holds)
        ('player_node', 'rate', '-1.0', 'out of range'),
        ('player_node', 'rate', 'fast', "expecting type 'DOUBLE'"),
        ('player_node', 'wait_for_subscribers', '-3', 'out of range'),
        ('player_node', 'ack_timeout_s', '1.0e9', 'out of range'),
        ('recorder_node', 'flush_period_s', '100.0', 'out of range'),
        ('recorder_node', 'compress', 'maybe', "expecting type 'BOOL'"),
        ('recorder_node', 'discovery_period_s', '0.0', 'out of range'),
        ('recorder_node', 'cpu_priority', 'turbo', 'must be one of'),
    ]
    assert len(cases) <= len(DOMAINS)
    with Graph() as g:
        procs = []
        for i, (node, name, value, _) in enumerate(cases):
            base = (['-p', f'bag:={bag}'] if node == 'player_node'
                    else ['-p', f'output:={tmp_path / f"rec{i}"}'])
            procs.append(g.start_command(
                [str(executable('dmdsm_driver', node)), '--ros-args', *base,
                 '-p', f'{name}:={value}'], f'{node}_{i}', domain_id=DOMAINS[i]))
        for i, ((node, name, value, text), proc) in enumerate(zip(cases, procs)):
            rc = proc.wait_exit(180)  # bounds a hang; 8 starts at once on 2 loaded cores
            out = proc.output(20000)
            what = f'{node} {name}:={value}'
            assert rc == 2, f'{what}: exit {rc}\n{out}'
            assert 'Traceback' not in out, f'{what}: {out}'
            lines = [s for s in out.splitlines() if s.strip()]
            assert len(lines) == 1, f'{what}: {out}'
            assert lines[0].startswith(f'[{node}] refusing to start: bad parameter:'), out
            assert name in lines[0] and text in lines[0], f'{what}: {out}'
            if node == 'recorder_node':
                assert not (tmp_path / f'rec{i}').exists(), f'{what}: a bag was created'


def test_bad_overrides_in_process_return_2(tmp_path, capfd, monkeypatch):
    """The in-process entry points (``dmdsm record`` / ``dmdsm play`` call ``run(overrides)``)
    return 2 with the same line."""
    from dmdsm_driver import player_node, recorder_node

    monkeypatch.setenv('ROS_DOMAIN_ID', str(DOMAINS[-1]))
    out = tmp_path / 'rec'
    assert recorder_node.run({'output': str(out), 'flush_period_s': 100.0}) == 2
    err = capfd.readouterr().err
    assert '[recorder_node] refusing to start: bad parameter:' in err and 'flush_period_s' in err
    assert 'Traceback' not in err and not out.exists()
    assert player_node.run({'bag': str(string_bag(tmp_path / 'b')), 'rate': -1.0}) == 2
    err = capfd.readouterr().err
    assert '[player_node] refusing to start: bad parameter:' in err and 'rate' in err
    assert recorder_node.run({'output': str(out), 'topics': object()}) == 2
    assert 'bad parameter' in capfd.readouterr().err


@pytest.fixture(autouse=True)
def _loopback(monkeypatch):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
