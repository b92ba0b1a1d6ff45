"""
The demo of a multi-beam scenario (``demo --scenario moisture_two_beams``): predicted, simulated.

The synthetic two-beam moisture machine of ``config/models/moisture_two_beams.yaml`` (91
devronizer zones and 14 hood dampers on 466 bins, limits 0..100 %, T = 30 s) starts from
actuators spread over their range and a measured profile whose least-squares fix would take
about a third of the zones past a limit. The demo

1. designs the stacked problem (scaling, SVD, IMC-PI at the mu-optimal lambda; all modes);
2. predicts the steady state (one QP each) of the clipping SVD controller, the constraint-aware
   one and the constrained CD-MPC, and the epsilon that is best for the clipping controller;
3. closes the three loops on the multi-beam plant core (:class:`cd_plant_sim.simulator
   .PlantSimulator`), sample by sample, and compares where they end with the prediction;
4. writes ``DIR/metrics.json`` and the before/after plots ``DIR/profiles.png``,
   ``DIR/setpoints.png`` (:mod:`cd_control.predict.plots`) and ``DIR/two_sigma.png``.

The scenario (``config/scenarios/moisture_two_beams.yaml``) names the plant's model; the loops
run in the simulator core, not through the ROS nodes.
"""

import argparse
from pathlib import Path
import sys
from typing import Any, Dict, List, TextIO

from cd_control.launch.cli import write_json
from cd_control.launch.scenarios import Scenario
from cd_control.mpc.controller import model_mpc, MpcConfig
from cd_control.predict.steady_state import best_epsilon, predict, weighted_two_sigma
from cd_control.svd.controller import SvdController
from cd_core.model import CdModel, load_model, ModelError
from cd_design.stacked import stacked_design, StackedProblem
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np

__all__ = ['main_from_args', 'moisture_case', 'run_two_beams']

T_S = 30.0
LOOPS = ('svd_clipping', 'svd_constrained', 'mpc')


def moisture_case(model: CdModel, seed: int = 3) -> Dict[str, np.ndarray]:
    """
    Return the demo's start: positions u0 and the measured profile there.

    u0 is a wave over 0..100 %; the profile asks for a correction delta (a wave of 20 % plus
    zone noise) and carries 0.03 % of bin noise: its least-squares fix u0 + delta lies past a
    limit in about a third of the zones.
    """
    rng = np.random.default_rng(seed)
    z = np.concatenate([np.linspace(0.0, 1.0, b.n_zones) for b in model.beams])
    u0 = np.clip(50.0 + 48.0 * np.sin(2 * np.pi * (2.1 * z + 0.1)), 0.0, 100.0)
    delta = 20.0 * np.sin(2 * np.pi * (0.7 * z + 0.3)) + 20.0 / 3 * rng.standard_normal(z.size)
    noise = 0.03 * rng.standard_normal(model.n_bins) * model.on_sheet()
    return {'positions': u0, 'profile': -model.interaction_matrix() @ delta + noise}


def _controller(name: str, design: Any, problem: StackedProblem, model: CdModel):
    if name == 'mpc':  # the model's limits, profiles and setpoints in their own units
        return model_mpc(model, T_S, MpcConfig(horizon=20), problem=problem)
    handling = 'clipping' if name == 'svd_clipping' else 'mode_space'
    return SvdController(design.u, design.v, design.new_mode_bank(), design.controlled,
                         problem.scaled_limits(), sigma=design.sigma,
                         constraint_handling=handling)


def _closed_loop(name: str, model: CdModel, design: Any, problem: StackedProblem,
                 start: Dict[str, np.ndarray], samples: int) -> Dict[str, Any]:
    """Run one loop on the plant core; return its 2-sigma history and where it ended."""
    w_y, w_u = problem.output_scale, problem.input_scale
    u0 = start['positions']
    plant = PlantSimulator(model, SimulatorConfig(
        sample_time_s=T_S, disturbance='step_profile',
        disturbance_params={'values': start['profile']}, start_positions=tuple(u0)))
    ctl = _controller(name, design, problem, model)
    if name == 'mpc':
        ctl.start(u0)
    else:
        ctl.set_target(w_y * problem.target)
        ctl.start(w_u * u0)
    history: List[float] = []
    for _ in range(samples):
        y = plant.profile()
        history.append(weighted_two_sigma(model, y)[1])
        step = ctl.update(y if name == 'mpc' else w_y * y)
        if step.held:
            raise RuntimeError(f'{name} held: {step.reason}')
        plant.step(step.setpoints if name == 'mpc' else step.setpoints / w_u)
    final = plant.profile()
    return {'history': history, 'profile': final, 'setpoints': plant.actuator_positions.copy(),
            'two_sigma': weighted_two_sigma(model, final)[0]}


def run_two_beams(scenario: Scenario, out_dir: Path, minutes: float, stream: TextIO,
                  plots: bool = True) -> Dict[str, Any]:
    """Run the demo into ``out_dir``; print to ``stream``; return the metrics."""
    model = load_model(scenario.model)
    design, problem = stacked_design(model, {'sample_time': T_S, 'epsilon': 0.0})
    start = moisture_case(model)
    samples = int(round(minutes * 60.0 / T_S))
    predicted = {name: predict(problem, start['profile'], start['positions'], name)
                 for name in LOOPS}
    epsilon, at_best, _ = best_epsilon(model, problem, start['profile'], start['positions'])
    loops = {name: _closed_loop(name, model, design, problem, start, samples) for name in LOOPS}
    before = weighted_two_sigma(model, start['profile'])[0]
    metrics = {'model': model.name, 'samples': samples, 'sample_time_s': T_S,
               'lambda_s': design.lambda_s, 'two_sigma_before': before.tolist(),
               'best_epsilon': {'epsilon': epsilon, 'modes_controlled': at_best.n_controlled,
                                'two_sigma': weighted_two_sigma(model, at_best.profile)[0]
                                .tolist()},
               'loops': {name: {'two_sigma_predicted':
                                weighted_two_sigma(model, predicted[name].profile)[0].tolist(),
                                'two_sigma_simulated': loops[name]['two_sigma'].tolist(),
                                'zones_at_limit_predicted':
                                    int(np.count_nonzero(predicted[name].at_limit))}
                         for name in LOOPS}}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / 'metrics.json', metrics)
    if plots:
        _write_plots(out_dir, model, start, predicted, loops)
    for line in summary_lines(scenario, metrics):
        print(line, file=stream)
    return metrics


def _write_plots(out: Path, model: CdModel, start: Dict[str, np.ndarray],
                 predicted: Dict[str, Any], loops: Dict[str, Dict[str, Any]]) -> None:
    """Write profiles.png and setpoints.png (where each loop ends), two_sigma.png (predicted)."""
    from cd_control.predict import plots  # matplotlib only when plotting
    from matplotlib.figure import Figure
    plots.plot_profiles(out / 'profiles.png', model, start['profile'],
                        {name: loop['profile'] for name, loop in loops.items()})
    plots.plot_setpoints(out / 'setpoints.png', model, start['positions'],
                         {name: loop['setpoints'] for name, loop in loops.items()})
    fig = Figure(figsize=(8, 4))
    ax = fig.subplots()
    for name, loop in loops.items():
        line, = ax.plot(np.arange(len(loop['history'])) * T_S / 60.0, loop['history'], lw=1.0,
                        label=f'{name} (simulated)')
        ax.axhline(weighted_two_sigma(model, predicted[name].profile)[1], ls='--', lw=0.8,
                   color=line.get_color(), label=f'{name} (predicted)')
    ax.set(xlabel='time [min]', ylabel='2-sigma, weighted over the measurements')
    ax.legend(fontsize=7)
    plots.save(fig, out / 'two_sigma.png')


def summary_lines(scenario: Scenario, metrics: Dict[str, Any]) -> List[str]:
    """Return the printed summary of a run's metrics."""
    lines = [f'demo {scenario.name}: {scenario.description}',
             f"  {metrics['samples']} samples of {metrics['sample_time_s']:g} s, IMC-PI lambda "
             f"{metrics['lambda_s']:.0f} s, all modes; 2-sigma before "
             f"{metrics['two_sigma_before'][0]:.4f} %"]
    for name, loop in metrics['loops'].items():
        lines.append(f"  {name:16s} predicted {loop['two_sigma_predicted'][0]:.4f} %, simulated "
                     f"{loop['two_sigma_simulated'][0]:.4f} %, "
                     f"{loop['zones_at_limit_predicted']} zones at a limit")
    best = metrics['best_epsilon']
    lines.append(f"  clipping SVD at its best epsilon {best['epsilon']:.4g} "
                 f"({best['modes_controlled']} modes): predicted {best['two_sigma'][0]:.4f} %")
    return lines


def main_from_args(args: argparse.Namespace, scenario: Scenario, stream: TextIO) -> int:
    """Run it for ``demo --scenario moisture_two_beams``; 0 when done, 1 when it failed."""
    try:
        run_two_beams(scenario, args.out or Path('out') / 'demo' / scenario.name,
                      args.minutes or scenario.minutes, stream, not args.no_plots)
    except (RuntimeError, ModelError, OSError, ValueError) as err:
        print(f'demo: {err}'.replace('\n', ' '), file=sys.stderr)
        return 1
    return 0
