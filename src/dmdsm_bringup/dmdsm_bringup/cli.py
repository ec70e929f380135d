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


def _check_figure_path(arg: str | None) -> None:
    """Refuse a --figure / -o PNG whose format matplotlib cannot write, before any work."""
    if not arg:
        return
    from matplotlib.backend_bases import FigureCanvasBase

    kinds = FigureCanvasBase.get_supported_filetypes()
    suffix = Path(arg).suffix.lower().lstrip('.')
    if suffix not in kinds:
        raise UsageError(f'figure {arg}: unknown image format {suffix!r}; use one of '
                         f"{', '.join(sorted(kinds))} (e.g. {Path(arg).stem or 'figure'}.png)")


def _check_new_file(arg: str | None, what: str) -> None:
    """Refuse an output file path that is a directory, before any work (its parent
    directories are created when it is written)."""
    if arg and Path(arg).is_dir():
        raise UsageError(f'{what} {arg} is a directory; give a file name')


def _note_msm(result) -> None:
    """Say on stderr when the MSM stage did not run (the output then has no /dmdsm/msm/*)."""
    if result.msm is None and result.msm_note:
        print(f'note: no material/structure map: {result.msm_note}', file=sys.stderr)


def _scene_file(arg: str) -> Path:
    """The scene file of a --sim / SCENE argument (a YAML path or a shipped scene name)."""
    from dmdsm_bringup.simulate import resolve_scene
    from dmdsm_driver.scene import SCENE_NAMES

    path = resolve_scene(arg)
    if not path.is_file():
        raise UsageError(f'no scene {arg}: give a scene YAML file or a shipped scene name '
                         f"({', '.join(SCENE_NAMES)})")
    return path


def _cmd_simulate(args: argparse.Namespace) -> int:
    from dmdsm_bringup.simulate import simulate_to_bag
    from dmdsm_driver.scene import SceneError, load_scene

    path = _scene_file(args.scene)
    try:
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
    _check_figure_path(args.figure)
    _check_new_file(args.metrics, '--metrics')
    try:
        from dmdsm_driver.bag import BagReader

        with BagReader(args.bag) as reader:
            total = reader.topics.get('/dmdsm/raw').count if '/dmdsm/raw' in reader.topics \
                else 0
        with Progress(total, 'process') as prog:
            # the scores (contour errors, TPR ablation) only when --metrics asks for them
            result = pipeline.process(Path(args.bag), out, args.params, progress=prog.advance,
                                      scores=bool(args.metrics), model=args.model)
    except (BagError, pipeline.PipelineError) as exc:
        raise UsageError(str(exc)) from exc
    _note_msm(result)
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


def _cmd_run(args: argparse.Namespace) -> int:
    from dmdsm_bringup import graph
    from dmdsm_common.testing import HarnessError

    sources = [s for s in ('sim', 'port', 'play') if getattr(args, s) is not None]
    if len(sources) != 1:
        raise UsageError('give exactly one source: --sim SCENE, --port DEV or --play BAG')
    opts = graph.RunOptions(source=sources[0], rate=args.rate, seed=args.seed,
                            model=args.model, timeout_s=args.timeout,
                            params_file=Path(args.params) if args.params else None,
                            record=Path(args.record) if args.record else None,
                            composed=args.composed)
    if opts.record is not None and opts.record.exists():
        raise UsageError(f'record output {opts.record} exists; remove it or choose another')
    if opts.params_file is not None and not opts.params_file.is_file():
        raise UsageError(f'no parameter file {opts.params_file}')
    if args.sim is not None:
        opts.scene = _scene_file(args.sim)
    elif args.play is not None:
        opts.bag = Path(args.play)
        if not opts.bag.is_dir():
            raise UsageError(f'no bag directory {opts.bag}')
    else:
        opts.port = args.port
    if (args.figure or args.metrics) and opts.record is None:
        raise UsageError('--figure and --metrics are computed from the recording: add --record')
    _check_figure_path(args.figure)
    _check_new_file(args.metrics, '--metrics')
    try:
        report = graph.run(opts)
    except HarnessError as exc:
        print(f'dmdsm run: {exc}', file=sys.stderr)
        return EXIT_FAILED
    print(f'live graph: {report.fused_messages} pulses in {report.seconds:.1f} s'
          + (f'; bag {report.record}' if report.record else ''))
    if report.interrupted and report.pulses_expected is not None:
        # a finite source stopped before its end: the recording is closed and readable,
        # but it is not the scan the figure and metrics would claim to be
        if args.figure or args.metrics:
            print(f'dmdsm run: interrupted before the end of the source; no figure or '
                  f'metrics (`dmdsm process {report.record} -o OUT --figure ... --metrics ...` '
                  f'scores the partial recording)', file=sys.stderr)
        return EXIT_INTERRUPTED
    if opts.record is not None and (args.figure or args.metrics):
        return _score_recording(opts.record, args)
    return graph.main_exit_code(report)


def _score_recording(bag: Path, args: argparse.Namespace) -> int:
    """Metrics and figure of a recording, by the offline pipeline; checks it agrees with
    what the live graph published."""
    from dmdsm_bringup import pipeline
    from dmdsm_bringup.compare import compare_live_offline

    result = pipeline.run(bag, args.params, model=args.model)
    _note_msm(result)
    same = compare_live_offline(bag, result)
    result.metrics['live_equals_offline'] = same.ok
    result.metrics['live_vs_offline'] = same.summary
    print(f'live graph == offline pipeline: {"yes" if same.ok else "NO"} ({same.summary})')
    if args.metrics:
        pipeline.write_metrics(result, Path(args.metrics))
        print(f'metrics: {args.metrics}')
    if args.figure:
        from dmdsm_bringup.plot import plot_result

        plot_result(result, Path(args.figure))
        print(f'figure: {args.figure}')
    return EXIT_OK if same.ok else EXIT_FAILED


def _cmd_plot(args: argparse.Namespace) -> int:
    from dmdsm_bringup import pipeline
    from dmdsm_bringup.plot import plot_result
    from dmdsm_driver.bag import BagError

    if args.params and not Path(args.params).is_file():
        raise UsageError(f'no parameter file {args.params}')
    _check_figure_path(args.output)
    try:
        result = pipeline.run(Path(args.bag), args.params, model=args.model)
    except (BagError, pipeline.PipelineError) as exc:
        raise UsageError(str(exc)) from exc
    _note_msm(result)
    plot_result(result, Path(args.output))
    print(f'figure: {args.output}')
    return EXIT_OK


def _cmd_train(args: argparse.Namespace) -> int:
    from dmdsm_bringup.train import train_from_bags
    from dmdsm_driver.bag import BagError

    out = Path(args.output)
    _check_new_file(args.output, 'model')
    windows = None  # None: the shipped models' ensemble windows
    if args.windows is not None:
        try:
            windows = tuple(int(w) for w in args.windows.split(',') if w.strip())
        except ValueError as exc:
            raise UsageError(f'--windows: comma-separated integers expected, got '
                             f'{args.windows!r}') from exc
    try:
        clf, n = train_from_bags([Path(b) for b in args.bags], out, window_sizes=windows)
    except (BagError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    ws = getattr(clf, 'window_sizes', None)
    print(f'{out}: {n} pulses, classes {clf.class_names_}, '
          + (f'BOSS ensemble over windows {list(ws)}' if ws else 'one BOSS model'))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='dmdsm', description='DMDSM pretouch sensor: simulate, process, run, record, '
        'play, train, plot. Every ROS process it starts is loopback-only.')
    sub = parser.add_subparsers(dest='verb', required=True, metavar='VERB')

    p = sub.add_parser('simulate', help='write a bag of RawScan + GroundTruth for a scene',
                       description='Simulate every pulse of SCENE (a YAML file or the name of '
                       'a shipped scene such as water_bottle) into a rosbag2 MCAP bag: '
                       '/dmdsm/raw, /dmdsm/sim/truth, /dmdsm/sim/classes and /dmdsm/sim/scene '
                       '(the scene YAML). No DDS involved.')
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
    p.add_argument('--model', help="classifier model file or shipped model name (default: "
                   "msm_node's model parameter, else the shipped model of the bag's classes)")
    p.add_argument('--figure', metavar='PNG', help='also draw the MSM figure')
    p.add_argument('--metrics', metavar='JSON', help='write metrics (needs truth in the bag)')
    p.set_defaults(func=_cmd_process)

    p = sub.add_parser('run', help='the live graph (simulated sensor, serial port or bag)',
                       description='Start driver/player, tof_node, fusion_node and msm_node as '
                       'separate processes (loopback-only DDS; --composed: the three stages in '
                       'one process). A finite source (--sim, --play) '
                       'runs to its end; Ctrl-C stops everything and closes the bag.')
    p.add_argument('--sim', metavar='SCENE', help='simulated sensor on a pty (scene file/name)')
    p.add_argument('--port', metavar='DEV', help='sensor DAQ serial port (runs until Ctrl-C)')
    p.add_argument('--play', metavar='BAG', help='replay the RawScans of a bag')
    p.add_argument('--record', metavar='OUT', help='record every dmdsm topic to a new bag')
    p.add_argument('--params', metavar='FILE', help='ROS 2 parameter file for all nodes')
    p.add_argument('--model', help='classifier model file or shipped model name')
    p.add_argument('--rate', type=float, help='--sim: pulses/s; --play: rate factor')
    p.add_argument('--seed', type=int, help='--sim: noise seed (default the scene\'s)')
    p.add_argument('--figure', metavar='PNG', help='MSM figure of the recording')
    p.add_argument('--metrics', metavar='JSON', help='metrics of the recording')
    p.add_argument('--timeout', type=float, default=600.0, help='give up after S seconds')
    p.add_argument('--composed', action='store_true',
                   help='tof_node, fusion_node and msm_node in one process (same topics, '
                   'same results)')
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser('plot', help='the MSM figure of a bag',
                       description='Points, contour with its 95 % band, labels with class '
                       'names, detected and true boundaries; 3-D for multi-scan objects.')
    p.add_argument('bag', metavar='BAG')
    p.add_argument('-o', '--output', required=True, metavar='PNG')
    p.add_argument('--params', metavar='FILE', help='ROS 2 parameter file (as for the nodes)')
    p.add_argument('--model', help='classifier model file or shipped model name (as for '
                   'process)')
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser('train', help='fit the material/structure classifier from bags',
                       description='Fit a BOSS classifier on the RawScans of the bags, labelled '
                       'by their GroundTruth, and write a model file (no pickle).')
    p.add_argument('bags', nargs='+', metavar='BAG')
    p.add_argument('-o', '--output', required=True, metavar='MODEL')
    p.add_argument('--windows', default=None, metavar='W,W,...',
                   help='window lengths of the BOSS ensemble [spectrum bins] (default: the '
                   "shipped models', 24,32,48); \"\" fits one BOSS model (window 32)")
    p.set_defaults(func=_cmd_train)

    from dmdsm_bringup.recordplay import add_play_parser, add_record_parser, add_recover_parser

    add_record_parser(sub)
    add_play_parser(sub)
    add_recover_parser(sub)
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
