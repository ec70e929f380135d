"""Bags the player cannot play give a clear error and exit code 2, never a traceback:
player_node processes and the `dmdsm play` / `dmdsm recover` / `--help` CLI."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from std_msgs.msg import String

from dmdsm_common.testing import Graph
from dmdsm_driver.bag import BagReader, BagWriter

STRING = 'std_msgs/msg/String'


def string_bag(path: Path, n: int) -> Path:
    with BagWriter(path) as w:
        w.add_topic('/chatter', STRING)
        for i in range(n):
            w.write('/chatter', 1_000 + i, serialize_message(String(data=f'm{i}')))
    return path


def truncated_bag(path: Path) -> Path:
    """A closed bag whose last 100 bytes (summary + footer) are gone."""
    string_bag(path, 30)
    mcap = next(path.glob('*.mcap'))
    with mcap.open('r+b') as f:
        f.truncate(mcap.stat().st_size - 100)
    return path


def alien_bag(path: Path) -> Path:
    """A bag of a type that is not installed (nosuch_msgs/msg/Thing)."""
    msgtype, msgdef = 'nosuch_msgs/msg/Thing', 'int32 a\n'
    store = get_typestore(Stores.ROS2_KILTED)
    store.register(get_types_from_msg(msgdef, msgtype))
    with BagWriter(path) as w:
        w.add_topic('/x', msgtype, msgdef=msgdef, rihs01=store.hash_rihs01(msgtype))
        w.write('/x', 1, bytes(store.serialize_cdr(store.types[msgtype](a=7), msgtype)))
    return path


def test_player_node_bad_bags_exit_2(tmp_path):
    """... and exit 1 when the awaited subscribers never come."""
    (tmp_path / 'file').write_text('not a bag')
    cases = {
        'file': (tmp_path / 'file', [], 'is a file'),
        'truncated': (truncated_bag(tmp_path / 'trunc'), [], 'no MCAP footer'),
        'alien': (alien_bag(tmp_path / 'alien'), [],
                  'nosuch_msgs/msg/Thing is not installed'),
        'topic': (string_bag(tmp_path / 'good', 5), ['-p', "topics:=['/nothere']"],
                  '/nothere are not in bag'),
        'nobody': (tmp_path / 'good', ['-p', 'wait_for_subscribers:=1', '-p',
                                       'wait_timeout_s:=0.5'], 'subscriber(s) on /chatter'),
    }
    with Graph() as g:
        procs = {name: g.start('dmdsm_driver', 'player_node', name=name,
                               params={'bag': str(bag)}, ros_args=extra)
                 for name, (bag, extra, _) in cases.items()}
        for name, proc in procs.items():
            code = proc.wait_exit(60)
            out = proc.output()
            assert code == (1 if name == 'nobody' else 2), f'{name}: exit {code}\n{out}'
            assert cases[name][2] in out, f'{name}: {out}'
            assert 'Traceback' not in out, f'{name}: {out}'


def test_cli_help(capsys):
    from dmdsm_bringup.cli import build_parser

    for verb in ('record', 'play', 'recover'):
        with pytest.raises(SystemExit) as exc:
            build_parser().parse_args([verb, '--help'])
        assert exc.value.code == 0
        assert f'usage: dmdsm {verb}' in capsys.readouterr().out


def test_cli_play_bad_bags_and_recover(tmp_path, capsys):
    from dmdsm_bringup.cli import main

    (tmp_path / 'nomcap').mkdir()
    nometa = string_bag(tmp_path / 'nometa', 10)
    (nometa / 'metadata.yaml').unlink()
    trunc = truncated_bag(tmp_path / 'trunc')
    for bag, text in ((tmp_path / 'missing', 'no bag at'), (tmp_path / 'nomcap', 'no .mcap'),
                      (nometa, 'metadata.yaml is missing'), (trunc, 'dmdsm recover')):
        assert main(['play', str(bag)]) == 2
        err = capsys.readouterr().err
        assert text in err and 'Traceback' not in err, err
    assert main(['recover', str(trunc)]) == 0
    assert 'repaired' in capsys.readouterr().out
    with BagReader(trunc) as b:                  # only the summary was lost: all 30 kept
        assert b.topics['/chatter'].count == 30
    assert main(['recover', str(nometa)]) == 0
    assert 'regenerated metadata.yaml' in capsys.readouterr().out
    with BagReader(nometa) as b:
        assert b.topics['/chatter'].count == 10
    assert main(['recover', str(tmp_path / 'missing')]) == 2
    assert 'no bag at' in capsys.readouterr().err


@pytest.fixture(autouse=True)
def _loopback():
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
