"""`dmdsm record OUT [TOPICS...]`, `dmdsm play BAG [--rate R] [--loop]`, `dmdsm recover BAG`.

``record`` and ``play`` run the recorder / player node in this process (loopback-only DDS,
set by the CLI) until Ctrl-C (record) or the end of the bag (play). ``recover`` repairs, in
place, a bag whose recorder was killed (see :mod:`dmdsm_driver.bag`); reading a bag never
repairs it silently, ``play --recover`` does it explicitly first.

Register the verbs with :func:`add_record_parser`, :func:`add_play_parser` and
:func:`add_recover_parser`; each sets ``func`` to a function taking the parsed namespace and
returning the exit code (0 ok, 1 failed, 2 bad input).
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def _loopback() -> None:
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


def cmd_record(args: argparse.Namespace) -> int:
    """Record until Ctrl-C / SIGTERM; the bag is closed cleanly either way."""
    _loopback()
    from dmdsm_driver.recorder_node import run

    overrides: dict[str, Any] = {'output': str(args.output),
                                 'flush_period_s': float(args.flush_period),
                                 'compress': bool(args.compress),
                                 'max_file_size_mb': float(args.max_file_size),
                                 'max_file_duration_s': float(args.max_file_duration),
                                 'all': bool(args.all)}
    if args.topics:
        overrides['topics'] = list(args.topics)
    if os.path.exists(args.output):
        print(f'dmdsm record: error: output {args.output} exists; remove it or choose '
              'another path', file=sys.stderr)
        return EXIT_USAGE
    code = run(overrides)
    if code == EXIT_OK:
        print(f'{args.output}: bag closed')
    return code


def cmd_play(args: argparse.Namespace) -> int:
    """Play a bag; returns when it is done (0), or 1 / 2 on failure (see player_node)."""
    _loopback()
    from dmdsm_driver.bag import BagError, bag_problems
    from dmdsm_driver.player_node import run

    try:  # check up front for a clear message without a ROS context
        problems = bag_problems(args.bag)
    except BagError as exc:
        print(f'dmdsm play: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    if problems and not args.recover:
        print(f"dmdsm play: error: bag {args.bag} was not closed cleanly: "
              f"{'; '.join(problems)}. Recover it with `dmdsm recover {args.bag}` or pass "
              '--recover', file=sys.stderr)
        return EXIT_USAGE
    overrides: dict[str, Any] = {'bag': str(args.bag), 'rate': float(args.rate),
                                 'loop': bool(args.loop), 'recover': bool(args.recover),
                                 'wait_for_subscribers': int(args.wait),
                                 'wait_timeout_s': float(args.wait_timeout)}
    if args.topics:
        overrides['topics'] = list(args.topics)
    if args.wait_topics:
        overrides['wait_topics'] = list(args.wait_topics)
    return run(overrides)


def cmd_recover(args: argparse.Namespace) -> int:
    """Recover a bag in place and print what was done."""
    from dmdsm_driver.bag import BagError, recover

    try:
        report = recover(args.bag)
    except BagError as exc:
        print(f'dmdsm recover: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    print(report)
    return EXIT_OK


def _rate(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1000.0:
        raise argparse.ArgumentTypeError('rate must be in [0, 1000] (0 = as fast as possible)')
    return value


def add_record_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``dmdsm record``."""
    p = subparsers.add_parser(
        'record', help='record topics into a rosbag2 MCAP bag until Ctrl-C',
        description='Record TOPICS (default: every dmdsm topic of SPEC §3 plus '
        '/dmdsm/sim/classes and /dmdsm/sim/scene) into the new bag directory OUT until Ctrl-C '
        'or SIGTERM, which '
        'close the bag cleanly. Topics are subscribed when a publisher appears, with the QoS '
        'it offers (reliable, keep-all: nothing lost); the offered QoS is recorded. The bag '
        'is flushed every --flush-period seconds: if the recorder is killed, `dmdsm recover '
        'OUT` makes the bag readable, missing at most about that much.')
    p.add_argument('output', metavar='OUT', help='new bag directory (must not exist)')
    p.add_argument('topics', metavar='TOPIC', nargs='*', help='topics to record')
    p.add_argument('--all', action='store_true',
                   help='record every topic of the graph (except /rosout, /parameter_events)')
    p.add_argument('--flush-period', type=float, default=0.5, metavar='S',
                   help='seconds between flushes to disk (default 0.5)')
    p.add_argument('--compress', action='store_true',
                   help='zstd-compress the chunks (off by default, as in rosbag2: RawScans '
                        'compress by ~8 %% and it costs CPU a live graph needs)')
    p.add_argument('--max-file-size', type=float, default=1024.0, metavar='MIB',
                   help='start a new .mcap file of the bag once the current one holds MIB '
                        'MiB (default 1024; 0: never). Keeps the recorder\'s memory flat '
                        'in long recordings')
    p.add_argument('--max-file-duration', type=float, default=0.0, metavar='S',
                   help='start a new .mcap file once the current one spans S seconds '
                        '(default 0: never)')
    p.set_defaults(func=cmd_record)
    return p


def add_play_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``dmdsm play``."""
    p = subparsers.add_parser(
        'play', help='play a rosbag2 MCAP bag into the graph',
        description='Publish the messages of BAG (any rosbag2 MCAP bag whose message types '
        'are installed) unchanged, with the recorded QoS and timing scaled by --rate, then '
        'exit (unless --loop). Exit codes: 0 done, 1 subscribers did not appear in time, 2 '
        'the bag cannot be read or holds a type that is not installed.')
    p.add_argument('bag', metavar='BAG', help='bag directory')
    p.add_argument('--rate', type=_rate, default=1.0, metavar='R',
                   help='speed factor (default 1; 0 = as fast as possible, flow-controlled)')
    p.add_argument('--loop', action='store_true', help='repeat until Ctrl-C')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', help='play only these topics')
    p.add_argument('--wait', type=int, default=0, metavar='N',
                   help='wait until every waited-on topic has N subscribers (default 0)')
    p.add_argument('--wait-topics', nargs='+', metavar='TOPIC',
                   help='topics whose subscribers --wait counts (default: all played)')
    p.add_argument('--wait-timeout', type=float, default=30.0, metavar='S',
                   help='longest wait for subscribers in seconds (default 30)')
    p.add_argument('--recover', action='store_true',
                   help='recover the bag in place first if its recorder was killed')
    p.set_defaults(func=cmd_play)
    return p


def add_recover_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``dmdsm recover``."""
    p = subparsers.add_parser(
        'recover', help='make a bag whose recorder was killed readable again',
        description='Repair BAG in place: cut the MCAP file after its last complete chunk, '
        'append the index, summary and footer, and regenerate metadata.yaml. An intact bag '
        'is left untouched.')
    p.add_argument('bag', metavar='BAG', help='bag directory')
    p.set_defaults(func=cmd_recover)
    return p
