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
        path = resolve_scene(args.scene)
        scene = load_scene(path)
        text = path.read_text()
    except (SceneError, FileNotFoundError, OSError) as exc:
        raise UsageError(f'scene {args.scene}: {exc}') from exc
    out = Path(args.output)
    if out.exists():
        raise UsageError(f'output {out} exists; remove it or pass another -o')
    n = simulate_to_bag(scene, out, seed=args.seed, scene_text=text)
    print(f'{out}: {n} pulses of scene {scene.name!r}')
    return EXIT_OK


def _cmd_process(args: argparse.Namespace) -> int:
    from dmdsm_bringup import pipeline
    from dmdsm_bringup.progress import Progress
    from dmdsm_driver.bag import BagError

    out = Path(args.output)
    if out.exists():
        raise UsageError(f'output {out} exists; remove it or pass another -o')
    if args.params and not Path(args.params).is_file():
        raise UsageError(f'no parameter file {args.params}')
    try:
        from dmdsm_driver.bag import BagReader

        with BagReader(args.bag) as reader:
            total = reader.topics.get('/dmdsm/raw').count if '/dmdsm/raw' in reader.topics \
                else 0
        with Progress(total, 'process') as prog:
            result = pipeline.run(Path(args.bag), args.params, progress=prog.advance)
        pipeline.write_bag(result, Path(args.bag), out)
    except (BagError, pipeline.PipelineError) as exc:
        raise UsageError(str(exc)) from exc
    print(f'{out}: {len(result.pulses)} pulses, {result.metrics["n_scan_points"]} scan points, '
          f'{result.metrics["n_contour_points"]} contour points')
    if args.metrics:
        pipeline.write_metrics(result, Path(args.metrics))
        print(f'metrics: {args.metrics}')
    if args.figure:
        from dmdsm_bringup.plot import plot_result

        plot_result(result, Path(args.figure))
        print(f'figure: {args.figure}')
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

    p = sub.add_parser('process', help='run the whole pipeline offline on a bag',
                       description='Run ToF, fusion, contour and MSM over the RawScans of BAG '
                       'with the same code and parameters as the live nodes; OUT holds the '
                       'input topics and every stage topic.')
    p.add_argument('bag', metavar='BAG')
    p.add_argument('-o', '--output', required=True, metavar='OUT', help='new bag directory')
    p.add_argument('--params', metavar='FILE', help='ROS 2 parameter file (as for the nodes)')
    p.add_argument('--figure', metavar='PNG', help='also draw the MSM figure')
    p.add_argument('--metrics', metavar='JSON', help='write metrics (needs truth in the bag)')
    p.set_defaults(func=_cmd_process)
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
