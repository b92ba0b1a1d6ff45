"""
The ``demo`` executable: a scenario closed loop, recorded, analyzed, summarized.

``demo [--scenario NAME] [--minutes M] [--out DIR] [--processes]`` runs a scenario of
:mod:`cd_control.launch.scenarios` (default ``fig8_epsilon``; ``--list`` lists them) with the
nodes of ``bringup`` (in this process by default; ``--processes``: one child process each) and
plant_sim in lockstep, so the loop runs as fast as the machine allows
(:mod:`cd_control.launch.demo_loop`). It
shows a progress bar in simulated minutes on stderr (redrawn in place on a terminal, five lines
otherwise), records the topics of ``bringup --record`` into ``DIR/bag`` (MCAP, in simulated
time), writes the report of ``analyze`` (``metrics.json`` plus PNG plots) into ``DIR/report``
and prints a summary. DIR defaults to ``out/demo/<scenario>`` under the current folder; its
``bag`` and ``report`` folders are replaced.

``demo --open-loop --minutes M`` runs the plant alone, open loop (no ROS, no recording).
"""

import argparse
import math
from pathlib import Path
import shutil
import sys
import threading
import time
from typing import Any, Dict, List, Optional, Sequence, TextIO

from cd_control.bags.analysis import analyze, BagError
from cd_control.bags.plots import write_plots
from cd_control.bags.recorder import RecorderError
from cd_control.launch import demo_beams, demo_identify
from cd_control.launch.cli import OneLineParser, parse_program_args, write_json
from cd_control.launch.demo_loop import DemoError, record_loop
from cd_control.launch.scenarios import list_scenarios, load_scenario, Scenario, ScenarioError
from cd_control.launch.supervise import StopSignals
from cd_core.metrics import two_sigma
from cd_core.model import load_model, ModelError
from cd_core.model_file import has_beams
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig, SimulatorError

__all__ = ['DEFAULT_SCENARIO', 'main', 'run_demo', 'run_open_loop', 'summary_lines']

DEFAULT_SCENARIO = 'fig8_epsilon'


def _fresh(path: Path) -> Path:
    """Remove a previous run's folder (the demo's own bag or report) and return the path."""
    if path.is_dir():
        shutil.rmtree(path)
    elif path.exists():
        raise DemoError(f'{path} exists and is not a folder')
    return path


def run_demo(scenario: Scenario, out_dir: Path, minutes: Optional[float] = None,
             processes: bool = False, plots: bool = True, stream: TextIO = sys.stderr,
             stop: Optional[threading.Event] = None, storage: str = 'mcap',
             ros_args: Sequence[str] = ()) -> Dict[str, Any]:
    """
    Run a scenario closed loop, record it into out_dir/bag and report into out_dir/report.

    Parameters
    ----------
    scenario : Scenario
        What to run.
    out_dir : pathlib.Path
        Output folder; its ``bag`` and ``report`` folders are replaced.
    minutes : float, optional
        Simulated minutes; the scenario's by default.
    processes : bool
        One child process per node instead of this process.
    plots : bool
        Draw the PNG plots (metrics.json is always written).
    stream : file
        Where the progress bar goes.
    stop : threading.Event, optional
        Set it to interrupt the run (the bag is closed; no report).
    storage : str
        Bag storage, ``mcap`` or ``sqlite3``.
    ros_args : sequence of str
        Extra ROS arguments for every node.

    Returns
    -------
    dict
        ``metrics`` (as written to metrics.json, None when interrupted), ``design`` (the design
        summary), ``bag``, ``report``, ``plots`` (paths), ``timing``.

    Raises
    ------
    DemoError
        When a node cannot start or dies, the loop stalls, or the bag cannot be analyzed.

    """
    minutes = scenario.minutes if minutes is None else minutes
    if not 0 < minutes < math.inf:
        raise DemoError(f'minutes must be positive, got {minutes}')
    out_dir = Path(out_dir)
    bag, report = _fresh(out_dir / 'bag'), _fresh(out_dir / 'report')
    stop = stop or threading.Event()
    started = time.monotonic()
    try:
        timing = record_loop(scenario, bag, minutes, processes, stream, stop, storage,
                             ros_args)
    except RecorderError as err:
        raise DemoError(str(err)) from err
    result: Dict[str, Any] = {'bag': bag, 'report': report, 'plots': [], 'timing': timing,
                              'metrics': None, 'design': {}}
    if not timing['interrupted']:
        result.update(_write_report(scenario, bag, report, timing, processes, plots,
                                    {'minutes': minutes, 'started': started}))
    return result


def _write_report(scenario: Scenario, bag: Path, report: Path, timing: Dict[str, Any],
                  processes: bool, plots: bool, run: Dict[str, float]) -> Dict[str, Any]:
    """Analyze the bag into report/metrics.json (and the plots); return the result's entries."""
    try:
        analysis = analyze(bag)
    except BagError as err:
        raise DemoError(str(err)) from err
    metrics = analysis.metrics
    design = {k: v for k, v in analysis.data.design.summary.items()
              if k not in ('mu_curve', 'sigma')}
    metrics['scenario'] = {'name': scenario.name, 'description': scenario.description,
                           'minutes': run['minutes'], 'parameters': scenario.parameters,
                           'actions': timing['actions'], 'processes': processes}
    metrics['design'] = design
    profile_units, actuator_units = scenario.units()
    metrics['units'] = {'profile': profile_units, 'actuator': actuator_units, 'time': 's'}
    report.mkdir(parents=True)
    written = write_plots(analysis, report, profile_units, actuator_units) if plots else []
    timing['total_wall_s'] = time.monotonic() - run['started']
    metrics['timing'] = {k: v for k, v in timing.items() if k != 'actions'}
    write_json(report / 'metrics.json', metrics)
    return {'metrics': metrics, 'design': design, 'plots': written}


def _mu_words(design: Dict[str, Any]) -> str:
    """Return the design's mu for people: the sampled loop's, the paper's continuous beside."""
    sampled = design.get('sampled') or {}
    continuous = (f"continuous mu {design.get('mu_peak', float('nan')):.3f} (robust stability "
                  f"{design.get('mu_rs_peak', float('nan')):.3f})")
    if sampled.get('mu_peak') is None:
        return continuous
    return (f"sampled-loop mu {sampled['mu_peak']:.3f} (robust stability "
            f"{sampled.get('mu_rs_peak', float('nan')):.3f}); {continuous}")


def summary_lines(scenario: Scenario, result: Dict[str, Any]) -> List[str]:
    """Return the printed summary of a finished demo."""
    m, d, t = result['metrics'], result['design'], result['timing']
    unit = m.get('units', {}).get('profile', 'profile units')
    minutes = t['steps'] * t['sample_time_s'] / 60.0
    best = m['best_achievable_2sigma']
    ratio = '' if not best else f", {100.0 * m['final_2sigma'] / best:.1f} % of best"
    perturbed = m['best_achievable'].get('plant_uncertainty')
    if ratio and isinstance(perturbed, str) and perturbed != 'none':
        # Whose bound: the true plant's when the bag has its gain, else the nominal model's.
        whose = 'the true' if m['best_achievable'].get('plant', '').startswith('true') \
            else 'the nominal model of the'
        ratio += f' of {whose} {perturbed} plant'
    settle = m['settling_time_s']
    lines = [f'demo {scenario.name}: {scenario.description}',
             f"  {minutes:g} simulated min ({t['samples']} samples) closed loop in "
             f"{t['loop_wall_s']:.2f} s wall; {t['total_wall_s']:.1f} s with design, "
             'recording and report',
             f"  profile 2-sigma: open loop {m['open_loop_2sigma']:.4g} {unit} -> final "
             f"{m['final_2sigma']:.4g} {unit} (best achievable "
             f"{'n/a' if best is None else format(best, '.4g')} {unit}{ratio})",
             '  settling time (within 5 % of final): '
             + ('n/a' if settle is None else f'{settle / 60.0:.1f} min')]
    if d:
        lines.append(f"  design: {d.get('method')}, lambda {d.get('lambda_s', 0):.1f} s "
                     f"({d.get('lambda_min', 0):.2f} min), epsilon {d.get('epsilon')}, "
                     f"{d.get('n_controlled')} of {d.get('n_modes')} modes, "
                     + _mu_words(d))
    for action in t['actions']:
        state = 'done' if action['successful'] else f"refused: {action['reason']}"
        lines.append(f"  at {action['sent_at_s'] / 60.0:.1f} min: {action['node']} "
                     f"{', '.join(f'{k} = {v}' for k, v in action['set'].items())} ({state})")
    plots = f", {len(result['plots'])} plots" if result['plots'] else ''
    lines += [f"  bag: {result['bag']}",
              f"  report: {result['report']} (metrics.json{plots})"]
    return lines


def run_open_loop(minutes: float, model_name: str = 'paper_machine',
                  sample_time_s: float = 20.0) -> List[tuple]:
    """
    Run the plant open loop (actuators at 0) with the streak disturbance.

    Returns
    -------
    list of (float, float)
        (simulated time in minutes, profile 2-sigma in the model's units), one pair per sample.

    """
    sim = PlantSimulator(load_model(model_name), SimulatorConfig(sample_time_s=sample_time_s))
    history = [(0.0, two_sigma(sim.profile()))]
    while sim.time_s < minutes * 60.0 - 1e-9:
        sim.hold()
        history.append((sim.time_s / 60.0, two_sigma(sim.profile())))
    return history


def _open_loop(args: argparse.Namespace) -> int:
    try:
        history = run_open_loop(args.minutes or 10.0, args.model)
        unit = load_model(args.model).units.measurement or 'profile units'
    except (ModelError, SimulatorError) as err:
        print(f'demo: {err}', file=sys.stderr)
        return 2
    print(f'{args.model}, open loop, streak disturbance, {args.minutes or 10.0:g} simulated '
          f'minutes\n t [min]   2-sigma [{unit}]')
    for t_min, sigma2 in history:
        if abs(t_min - round(t_min)) < 1e-9:
            print(f'{t_min:8.1f}   {sigma2:.4f}')
    print(f'open-loop profile 2-sigma: {history[-1][1]:.4f} {unit}')
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog='demo', description='Run a scenario closed loop, record it, analyze it.',
        epilog='scenarios: config/scenarios/*.yaml (see --list)')
    parser.add_argument('--scenario', default=DEFAULT_SCENARIO,
                        help=f'scenario name or YAML path (default {DEFAULT_SCENARIO})')
    parser.add_argument('--minutes', type=float, help='simulated minutes (default: the '
                        "scenario's)")
    parser.add_argument('--out', type=Path, metavar='DIR',
                        help='output folder (default out/demo/<scenario>)')
    parser.add_argument('--processes', action='store_true', help='one process per node')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap',
                        help='bag storage (default mcap)')
    parser.add_argument('--no-plots', action='store_true', help='metrics.json only')
    parser.add_argument('--list', action='store_true', help='list the scenarios and exit')
    parser.add_argument('--open-loop', action='store_true',
                        help='the plant alone, open loop, without ROS (no recording)')
    parser.add_argument('--model', default='paper_machine', help='model of --open-loop')
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """
    Run the demo and print its summary.

    Returns
    -------
    int
        0 when done (or interrupted by SIGINT/SIGTERM), 1 when the run failed, 2 for bad
        arguments or scenario files.

    """
    args = parse_program_args(_parser(), argv)
    if isinstance(args, int):
        return args
    if args.minutes is not None and not 0 < args.minutes < math.inf:
        print(f'demo: --minutes must be positive, got {args.minutes}', file=sys.stderr)
        return 2
    if args.open_loop:
        return _open_loop(args)
    if args.list:
        for name in list_scenarios():
            print(f'{name:20s} {load_scenario(name).description}')
        print(f'{demo_identify.NAME:20s} {demo_identify.DESCRIPTION}')
        return 0
    if args.scenario == demo_identify.NAME:
        return demo_identify.main_from_args(args, sys.stderr)
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as err:
        print(f'demo: {err}', file=sys.stderr)
        return 2
    if has_beams(scenario.model):  # a multi-beam plant: the loops in the simulator core
        return demo_beams.main_from_args(args, scenario, sys.stdout)
    out = args.out or Path('out') / 'demo' / scenario.name
    with StopSignals() as signals:
        try:
            result = run_demo(scenario, out, args.minutes, args.processes, not args.no_plots,
                              sys.stderr, signals.event, args.storage, args.ros_args)
        except DemoError as err:
            print(f'demo: {err}'.replace('\n', ' '), file=sys.stderr)
            return 1
    if result['metrics'] is None:
        print(f"demo: interrupted after {result['timing']['samples']} samples; the bag is "
              f"{result['bag']} (no report)", file=sys.stderr)
        return 0
    print('\n'.join(summary_lines(scenario, result)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
