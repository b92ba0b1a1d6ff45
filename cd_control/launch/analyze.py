"""
The ``analyze`` executable: a recorded run's metrics (``metrics.json``) and plots (PNG).

``analyze BAG --out DIR [--epsilon E] [--namespace NS]`` reads a rosbag2 bag (a folder from
``record`` or ``ros2 bag record``, MCAP or sqlite3, or a single storage file), computes the
metrics of :mod:`cd_control.bags.analysis` and draws the plots of :mod:`cd_control.bags.plots`
into DIR
(created if needed). A bag that cannot be analyzed gives exit status 1 and one line on stderr
naming the bag and the problem; bad arguments give 2. No node is started: ``--ros-args`` are
accepted and ignored. SIGINT and SIGTERM stop it with status 0 (the report may be partial).
"""

import argparse
import math
from pathlib import Path
import signal
import sys
import threading
from typing import Any, List, Optional

from cd_control.bags.analysis import analyze, BagError
from cd_control.bags.plots import write_plots
from cd_control.launch.cli import OneLineParser, parse_program_args, write_json
from cd_core.model import model_units

__all__ = ['main']


def _parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog='analyze', description='Write metrics.json and PNG plots of '
                           'a recorded CD control run.')
    parser.add_argument('bag', type=Path, help='bag folder (or .mcap/.db3 file)')
    parser.add_argument('--out', type=Path, required=True, metavar='DIR',
                        help='report folder (created if needed)')
    parser.add_argument('--epsilon', type=float, metavar='E', help='controlled modes have '
                        'sigma_i > E (default: epsilon in design/summary)')
    parser.add_argument('--namespace', metavar='NS', help='machine namespace, e.g. /pm1, '
                        'when the bag holds several')
    parser.add_argument('--profile-units', help='profile units (default: the units of the '
                        "design's model file, e.g. lbs for the paper machine)")
    parser.add_argument('--actuator-units', help="actuator units (default: the model file's)")
    return parser


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(argv: Optional[List[str]] = None) -> int:
    """
    Analyze a bag and write the report; ``argv`` without the program name (``sys.argv[1:]``).

    Returns 0 when the report is written (or on SIGINT/SIGTERM), 1 for a bag that cannot be
    analyzed or a report that cannot be written, 2 for bad arguments.
    """
    args = parse_program_args(_parser(), argv)
    if isinstance(args, int):
        return args
    if args.epsilon is not None and not (math.isfinite(args.epsilon) and args.epsilon >= 0):
        print(f'analyze: error: --epsilon must be finite and >= 0, got {args.epsilon}',
              file=sys.stderr)
        return 2
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_interrupt) if in_main else None
    try:
        result = analyze(args.bag, args.namespace, args.epsilon)
        args.profile_units, args.actuator_units = model_units(
            result.data.design.summary.get('model_name'), args.profile_units, args.actuator_units)
        args.out.mkdir(parents=True, exist_ok=True)
        result.metrics['units'] = {'profile': args.profile_units,
                                   'actuator': args.actuator_units, 'time': 's'}
        write_json(args.out / 'metrics.json', result.metrics)
        plots = write_plots(result, args.out, args.profile_units, args.actuator_units)
    except BagError as err:
        print(f'analyze: {err}', file=sys.stderr)
        return 1
    except OSError as err:
        print(f'analyze: cannot write the report to {args.out}: {err}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('analyze: interrupted; the report may be incomplete', file=sys.stderr)
        return 0
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, previous)
    m = result.metrics
    best = m['best_achievable_2sigma']
    print(f"analyzed {args.bag}: {m['n_profiles']} profiles over {m['duration_s']:.1f} s; "
          f"2-sigma {m['open_loop_2sigma']:.4g} -> {m['final_2sigma']:.4g} "
          f'{args.profile_units}' + ('' if best is None else f' (best achievable {best:.4g})'))
    print(f"report: {args.out / 'metrics.json'} and {len(plots)} plots in {args.out}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
