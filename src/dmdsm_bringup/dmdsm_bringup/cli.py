"""The ``dmdsm`` command line (SPEC §7).

Exit codes: 0 success, 1 the work failed (a stage error, a failed check), 2 bad usage or bad
input (unknown scene, unreadable bag, invalid parameters), 130 interrupted.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """Bad input from the user: printed without a traceback, exit code 2."""


def _cmd_simulate(args: argparse.Namespace) -> int:
    from dmdsm_bringup.simulate import resolve_scene, simulate_to_bag
    from dmdsm_driver.scene import SceneError, load_scene

    try:
        scene = load_scene(resolve_scene(args.scene))
    except (SceneError, FileNotFoundError, OSError) as exc:
        raise UsageError(f'scene {args.scene}: {exc}') from exc
    out = Path(args.output)
    if out.exists():
        raise UsageError(f'output {out} exists; remove it or pass another -o')
    n = simulate_to_bag(scene, out, seed=args.seed)
    print(f'{out}: {n} pulses of scene {scene.name!r}')
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='dmdsm', description='DMDSM pretouch sensor: simulate, process, run, record, '
        'play, train, plot. Every ROS process it starts is loopback-only.')
    sub = parser.add_subparsers(dest='verb', required=True, metavar='VERB')

    p = sub.add_parser('simulate', help='write a bag of RawScan + GroundTruth for a scene',
                       description='Simulate every pulse of SCENE (a YAML file or the name of '
                       'a shipped scene such as water_bottle) into a rosbag2 MCAP bag: '
                       '/dmdsm/raw, /dmdsm/sim/truth, /dmdsm/sim/classes. No DDS involved.')
    p.add_argument('scene', metavar='SCENE')
    p.add_argument('-o', '--output', required=True, metavar='BAG', help='new bag directory')
    p.add_argument('--seed', type=int, default=None, help="noise seed (default: the scene's)")
    p.set_defaults(func=_cmd_simulate)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except UsageError as exc:
        print(f'dmdsm {args.verb}: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f'dmdsm {args.verb}: interrupted', file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == '__main__':
    sys.exit(main())
