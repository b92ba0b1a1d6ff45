"""
The ``demo --scenario identify_chain`` run: identify an unknown machine, design, close the loop.

1. A machine nobody wrote down: a damped-cosine response with sheet shrinkage, its own dynamics
   and the paper's gain profile (:data:`TRUE_MODEL`, written to ``DIR/true_model.yaml``; the
   design and the controller never read it). plant_sim runs it in lockstep with measurement
   noise 5 % of the bump response peak.
2. ``bump_test`` (PRBS on interleaved combs) excites it and records ``DIR/bump_bag``.
3. ``identify`` fits ``DIR/identified.yaml`` and its report ``DIR/identified_report``.
4. The design (IMC-PI, mu-optimal lambda) is computed from the identified model; the loop with
   that design is closed on the true plant (the simulator core, streak disturbance) and
   compared with the loop the design from the true model gives. identify writes the dead
   time it estimated (a fraction of a sample off the truth), and the design takes it.

It prints identified against true parameters and the 2-sigma of both loops.
"""

import argparse
from pathlib import Path
import shutil
from typing import Any, Dict, List, Optional, TextIO

from cd_control.launch.identify import build_parser, run_identify
from cd_control.nodes.bump_test import BumpTestNode
from cd_control.svd.controller import SvdController
from cd_core.metrics import two_sigma
from cd_core.model import load_model
from cd_design.design import compute_design
from cd_identify.data import IdentifyError
from cd_identify.report import compare_with
from cd_plant_sim.node import PlantSimNode
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
import yaml

__all__ = ['NAME', 'TRUE_MODEL', 'run_identify_chain']

NAME = 'identify_chain'
DESCRIPTION = ('bump test, identification, design and closed loop on a machine whose model '
               'the controller is not given (damped cosine with shrinkage)')
T_S = 20.0
TRUE_MODEL: Dict[str, Any] = {
    'name': 'unknown_machine', 'n_actuators': 130, 'n_lanes': 650,
    'actuator_centres': {'rule': 'shrinkage', 'first_centre_lane': 3.0,
                         'last_centre_lane': 646.0, 'bow': 1.0, 'shrinkage': 4.0},
    'response': {'shape': 'damped_cosine', 'gain': 1.0, 'width_lanes': 14.0,
                 'attenuation': 1.5, 'divergence': 0.2},
    'gain_profile': {'shape': 'paper_reconstruction'},
    'dynamics': {'theta_s': 100.0, 'tau_s': 45.0},
    'units': {'actuator': 'mils', 'measurement': 'lbs'},
    'geometry': {'lane_width_mm': 12.0, 'actuator_spacing_mm': 60.0}}
#: Bump test: PRBS of +/-1 on 16 interleaved combs, 80 min, 1 min bits.
BUMP = {'mode': 'prbs', 'amplitude': 1.0, 'duration': 4800.0, 'bit_period': 60.0,
        'spacing': 16, 'pre': 60.0, 'settle': 400.0}


def _bump_test(model_path: Path, bag: Path, noise: float, timeout_s: float = 120.0) -> str:
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    nodes = []
    try:
        nodes.append(PlantSimNode(context=context, parameter_overrides=[
            Parameter('model', value=str(model_path)), Parameter('noise_std', value=noise),
            Parameter('disturbance', value='none'), Parameter('lockstep_timeout', value=0.0)]))
        nodes.append(BumpTestNode(context=context, parameter_overrides=[
            Parameter('bag', value=str(bag)), Parameter('sample_time', value=T_S),
            Parameter('actuator_units', value='mils'), Parameter('profile_units', value='lbs'),
            *[Parameter(k, value=v) for k, v in BUMP.items()]]))
        for node in nodes:
            executor.add_node(node)
        executor.spin_until_future_complete(nodes[1].done, timeout_sec=timeout_s)
        return nodes[1].done.result() if nodes[1].done.done() else 'timed out'
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)


def _closed_loop(design_model: Any, true_model: Any, samples: int) -> List[float]:
    design = compute_design(design_model, {'sample_time': T_S})
    sim = PlantSimulator(true_model, SimulatorConfig(sample_time_s=T_S))
    controller = SvdController(design.u, design.v, design.modes, design.controlled)
    controller.start(sim.actuator_positions)
    sigmas = [two_sigma(sim.profile())]
    for _ in range(samples):
        sim.step(controller.update(sim.profile()).setpoints)
        sigmas.append(two_sigma(sim.profile()))
    return sigmas


def _table(true: Any, ident: Any, report: Dict[str, Any], result: Dict[str, float]) -> List[str]:
    dc, dyn = report['response']['damped_cosine'], report['dynamics']
    coeff = report['mapping']['coefficients']
    truth = TRUE_MODEL['actuator_centres']
    rows = [('dead time [s]', true.theta_s, f"{dyn['theta_s']:.2f} +/- {dyn['theta_se_s']:.2f}"),
            ('time constant [s]', true.tau_s, f"{dyn['tau_s']:.2f} +/- {dyn['tau_se_s']:.2f}"),
            ('width xi [lanes]', 14.0, f"{dc['width_lanes']:.3f}"),
            ('attenuation a', 1.5, f"{dc['attenuation']:.3f}"),
            ('divergence b', 0.2, f"{dc['divergence']:.3f}"),
            ('first centre [lane]', truth['first_centre_lane'],
             f"{coeff['first_centre_lane']:.3f}"),
            ('last centre [lane]', truth['last_centre_lane'], f"{coeff['last_centre_lane']:.3f}"),
            ('bow [lanes]', truth['bow'], f"{coeff['bow']:.3f}"),
            ('shrinkage [lanes]', truth['shrinkage'], f"{coeff['shrinkage']:.3f}")]
    lines = [f'  {"parameter":22s} {"true":>10s}   identified']
    lines += [f'  {name:22s} {value:10.3f}   {got}' for name, value, got in rows]
    lines.append(f"  centres: RMS {result['centres_rms_lanes']:.3f} lanes from the true ones; "
                 f"gains: largest error {result['gain_max_relative_error']:.1%}")
    return lines


def run_identify_chain(out_dir: Path, minutes: Optional[float], stream: TextIO) -> Dict:
    """Run the chain into ``out_dir``; print to ``stream``; return the figures."""
    out_dir = Path(out_dir)
    for name in ('bump_bag', 'identified_report'):
        if (out_dir / name).exists():
            shutil.rmtree(out_dir / name)
    out_dir.mkdir(parents=True, exist_ok=True)
    true_path = out_dir / 'true_model.yaml'
    true_path.write_text(yaml.safe_dump(TRUE_MODEL, sort_keys=False))
    true = load_model(true_path)
    noise = 0.05 * BUMP['amplitude'] * float(np.max(np.abs(true.interaction_matrix())))
    print(f'demo {NAME}: {DESCRIPTION}', file=stream)
    outcome = _bump_test(true_path, out_dir / 'bump_bag', noise)
    if outcome != 'done':
        raise RuntimeError(f'bump_test: {outcome}')
    args = build_parser().parse_args([str(out_dir / 'bump_bag'), '--out',
                                      str(out_dir / 'identified.yaml')])
    report, fit = run_identify(args)
    ident = load_model(out_dir / 'identified.yaml')  # the file, as the design reads it
    result = compare_with(fit, true)
    samples = int(round((minutes or 60.0) * 60.0 / T_S))
    with_fit = _closed_loop(ident, true, samples)
    with_truth = _closed_loop(true, true, samples)
    unit = true.units.measurement
    lines = [f"  bump test: {report['data']['n_samples']} samples of {T_S:g} s recorded in "
             f"{out_dir / 'bump_bag'}; noise std {noise:.4f} {unit} (identified "
             f"{report['noise_std']:.4f})"]
    lines += _table(true, ident, report, result)
    lines += [f'  closed loop on the true plant, streak, {samples} samples: 2-sigma '
              f'{with_fit[0]:.4f} -> {with_fit[-1]:.5f} {unit} with the identified design, '
              f'{with_truth[-1]:.5f} {unit} with the true one '
              f'({with_fit[-1] / with_truth[-1] - 1.0:+.1%})',
              f"  model: {out_dir / 'identified.yaml'}, report: {report['report_dir']}"]
    print('\n'.join(lines))
    return {'compare': result, 'two_sigma_identified': with_fit[-1],
            'two_sigma_true': with_truth[-1], 'report': report}


def main_from_args(args: argparse.Namespace, stream: TextIO) -> int:
    """Run the chain for ``demo --scenario identify_chain``; 0 when done, 1 when it failed."""
    try:
        run_identify_chain(args.out or Path('out') / 'demo' / NAME, args.minutes, stream)
    except (RuntimeError, IdentifyError, OSError) as err:
        print(f'demo: {err}'.replace('\n', ' '), file=stream)
        return 1
    return 0
