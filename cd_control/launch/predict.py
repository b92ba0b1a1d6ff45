"""
The ``predict`` executable: the steady state a controller will reach, before it goes live.

``predict MODEL --profile P [--positions U0] [--controller svd|mpc] [--constraint-handling
mode_space|clipping] [--epsilon E | --epsilon-fraction F] [--picketing P] [--mean-free]
[--actuator-min A] [--actuator-max B] [--max-bending C] [--max-bend1 E] [--out DIR]``

MODEL is a model file or a shipped name (single- or multi-beam, :mod:`cd_core.model`); P the
measured profile (all measurements stacked in the model's order, one value per bin; NaN only
off the sheet) and U0 the actuator positions it was measured at (all beams stacked; default:
mid-range), each a ``.npy`` file or text with one value per line (or comma separated). It prints,
and writes to ``DIR/prediction.json`` with ``DIR/setpoints.csv``, ``DIR/profile_after.csv`` and
the before/after plots: per measurement the 2-sigma before and after (on the sheet), per beam
the zones at a limit, the predicted setpoints and profile, the constrained MPC's 2-sigma for
reference, and the epsilon that gives the best predicted 2-sigma under the limits (offered to
the design). The steady state is one QP (:mod:`cd_control.predict.steady_state`), not a simulation.

``--constraint-handling mode_space`` (default, as svd_controller's) is the projection in the
scaled mode space, which lands where the constrained MPC lands; ``clipping`` the Euclidean
limits (``--projection`` and ``modes`` are the same options under their older names).
``--mean-free`` (MPC) weighs each profile about its mean, as the 2-sigma does. A single-beam
model file holds no limits: the ``--actuator-*`` and ``--max-*`` flags give them (the
controllers' parameters of the same names). The prediction
assumes the loop settles (a stable anti-windup; see the README on slowly sampled static
plants). Bad arguments or files: exit 2 with one line on stderr, nothing written.
``--ros-args`` are accepted and ignored: no node is started.
"""

import argparse
from dataclasses import replace
import os
from pathlib import Path
import sys
from typing import Any, Dict, List, Optional

from cd_control.launch.cli import OneLineParser, parse_program_args, write_json
from cd_control.mpc.controller import single_beam_limits
from cd_control.predict.steady_state import best_epsilon, predict, Prediction, weighted_two_sigma
from cd_core.model import CdModel, load_model, ModelError, read_vector, zone_positions
from cd_core.qp import QpError
from cd_design.stacked import stacked_problem, StackedProblem
import numpy as np

__all__ = ['build_parser', 'main', 'run_predict']

_STRATEGY = {('svd', 'clipping'): 'svd_clipping', ('svd', 'mode_space'): 'svd_constrained',
             ('mpc', 'clipping'): 'mpc', ('mpc', 'mode_space'): 'mpc'}


def build_parser() -> argparse.ArgumentParser:
    """Return the parser of ``predict``'s arguments."""
    parser = OneLineParser(prog='predict', description='Predict the steady state a CD '
                           'controller reaches from a measured profile within the limits.')
    parser.add_argument('model', help='model file or shipped model name')
    parser.add_argument('--profile', type=Path, required=True, metavar='P',
                        help='measured profile (.npy or text), all measurements stacked')
    parser.add_argument('--positions', type=Path, metavar='U0',
                        help='actuator positions at the profile (default: mid-range)')
    parser.add_argument('--controller', choices=('svd', 'mpc'), default='svd')
    parser.add_argument('--constraint-handling', '--projection', dest='projection',
                        choices=('mode_space', 'modes', 'clipping'), default='mode_space',
                        help='SVD: project in the scaled modes (default) or clip to the limits')
    group = parser.add_mutually_exclusive_group()
    group.add_argument('--epsilon', type=float, default=0.0,
                       help='SVD: modes with sigma > epsilon (scaled plant) are controlled')
    group.add_argument('--epsilon-fraction', type=float, metavar='F',
                       help='SVD: epsilon as a fraction of the largest singular value')
    parser.add_argument('--picketing', type=float, default=0.0,
                        help='MPC: weight of the second differences (scaled units)')
    for flag, what in (('--actuator-min', 'lowest setpoint'),
                       ('--actuator-max', 'highest setpoint'),
                       ('--max-bending', 'largest |second difference|'),
                       ('--max-bend1', 'largest |first difference|')):
        parser.add_argument(flag, type=float, help=f'single-beam model: {what} (actuator units; '
                            'a multi-beam file has its limits)')
    parser.add_argument('--mean-free', action='store_true',
                        help='MPC: weigh each profile about its mean (the 2-sigma)')
    parser.add_argument('--out', type=Path, metavar='DIR', help='folder for JSON, CSV, plots')
    parser.add_argument('--no-plots', action='store_true', help='write no plots')
    return parser


_LIMIT_FLAGS = {'actuator_min': -np.inf, 'actuator_max': np.inf, 'max_bending': np.inf,
                'max_bend1': np.inf}


def _with_limits(model: CdModel, problem: StackedProblem,
                 options: argparse.Namespace) -> StackedProblem:
    """Return the problem under the limit flags of a single-beam model (none: unchanged)."""
    given = {k: getattr(options, k, None) for k in _LIMIT_FLAGS}
    if all(v is None for v in given.values()):
        return problem
    if len(model.beams) > 1 or len(model.measurements) > 1:
        raise ValueError('--actuator-min/--actuator-max/--max-bending/--max-bend1 apply to '
                         'single-beam models; a multi-beam file has its limits')
    values = {k: _LIMIT_FLAGS[k] if v is None else v for k, v in given.items()}
    values.update(max_move=np.inf, average_min=-np.inf, average_max=np.inf)
    return replace(problem, limits=single_beam_limits(values, problem.gain.shape[1]))


def _sheets(model: CdModel, mean_free: bool) -> Optional[List[np.ndarray]]:
    if not mean_free:
        return None
    return [np.flatnonzero(m.on_sheet) + part.start
            for m, part in zip(model.measurements, model.measurement_slices())]


def _per_beam(model: CdModel, mask: np.ndarray) -> Dict[str, int]:
    slices = model.beam_slices()
    return {b.name: int(np.count_nonzero(mask[s])) for s, b in zip(slices, model.beams)}


def _summary(model: CdModel, problem: StackedProblem, profile: np.ndarray,
             result: Prediction, epsilon: float, reference: Prediction,
             offer: Dict[str, Any], mean_free: bool = False) -> Dict[str, Any]:
    before, before_all = weighted_two_sigma(model, profile)
    after, after_all = weighted_two_sigma(model, result.profile)
    mpc_after = weighted_two_sigma(model, reference.profile)[0]
    return {
        'model': model.name, 'strategy': result.strategy, 'epsilon': epsilon,
        'mean_free': mean_free,
        'epsilon_fraction': epsilon / float(problem.svd.sigma[0]),
        'modes_controlled': result.n_controlled, 'modes': int(problem.svd.sigma.size),
        'measurements': [{'name': m.name, 'units': m.units, 'two_sigma_before': float(b),
                          'two_sigma_after': float(a), 'two_sigma_mpc': float(c)}
                         for m, b, a, c in zip(model.measurements, before, after, mpc_after)],
        'combined_two_sigma_before': before_all, 'combined_two_sigma_after': after_all,
        'zones_at_limit': _per_beam(model, result.at_limit),
        # Uncontrolled modes with a limit active: other setpoints give the same 2-sigma, and
        # the loop may end at those (cd_control.predict.steady_state).
        'setpoints_unique': bool(result.n_controlled == problem.svd.sigma.size
                                 or not np.any(result.at_limit)),
        'zones': {b.name: b.n_zones for b in model.beams},
        'best_epsilon': offer,
    }


def run_predict(options: argparse.Namespace) -> Dict[str, Any]:
    """Compute the prediction of parsed options; ValueError / ModelError / QpError if bad."""
    model = load_model(options.model)
    problem = _with_limits(model, stacked_problem(model), options)
    profile = read_vector(options.profile, model.n_bins, 'profile', finite=False)
    positions = zone_positions(model, None if options.positions is None else read_vector(
        options.positions, model.n_zones, 'positions'))
    if np.any(positions < problem.limits.lower) or np.any(positions > problem.limits.upper):
        raise ValueError('positions lie outside the actuator limits of the model')
    handling = 'mode_space' if options.projection == 'modes' else options.projection
    strategy = _STRATEGY[(options.controller, handling)]
    if options.mean_free and options.controller != 'mpc':
        raise ValueError('--mean-free applies to --controller mpc only')
    epsilon = (options.epsilon if options.epsilon_fraction is None
               else options.epsilon_fraction * float(problem.svd.sigma[0]))
    result = predict(problem, profile, positions, strategy, epsilon=epsilon,
                     picketing=options.picketing, sheets=_sheets(model, options.mean_free))
    reference = (result if strategy == 'mpc' else
                 predict(problem, profile, positions, 'mpc', picketing=options.picketing,
                         sheets=_sheets(model, options.mean_free)))
    offer: Dict[str, Any] = {}
    if strategy != 'mpc':
        best, best_result, table = best_epsilon(model, problem, profile, positions, strategy)
        offer = {'epsilon': best, 'epsilon_fraction': best / float(problem.svd.sigma[0]),
                 'modes_controlled': best_result.n_controlled,
                 'combined_two_sigma_after': weighted_two_sigma(model, best_result.profile)[1],
                 'searched': [{'modes': int(k), 'epsilon': float(e), 'two_sigma': float(s)}
                              for k, e, s in table]}
    summary = _summary(model, problem, profile, result, epsilon, reference, offer,
                       options.mean_free)
    return {'summary': summary, 'model': model, 'profile': profile, 'positions': positions,
            'result': result}


def _print(summary: Dict[str, Any]) -> None:
    modes = ('' if summary['strategy'] == 'mpc' else
             f", {summary['modes_controlled']} of {summary['modes']} modes (epsilon "
             f"{summary['epsilon']:.4g}, {summary['epsilon_fraction']:.1%} of sigma_max)")
    print(f"predict: {summary['model']}, {summary['strategy']}{modes}")
    for m in summary['measurements']:
        print(f"  {m['name']}: 2-sigma {m['two_sigma_before']:.4g} -> {m['two_sigma_after']:.4g} "
              f"{m['units']} (constrained MPC: {m['two_sigma_mpc']:.4g})")
    for name, count in summary['zones_at_limit'].items():
        print(f"  {name}: {count} of {summary['zones'][name]} zones at a limit")
    if not summary['setpoints_unique']:
        print('  setpoints not unique (uncontrolled modes, limits active): the loop may end at '
              'other setpoints with the same 2-sigma, slowly')
    offer = summary['best_epsilon']
    if offer:
        print(f"  best epsilon {offer['epsilon']:.4g} ({offer['epsilon_fraction']:.1%} of "
              f"sigma_max, {offer['modes_controlled']} modes): combined 2-sigma "
              f"{offer['combined_two_sigma_after']:.4g}")


def _write(out: Path, computed: Dict[str, Any], plots: bool) -> None:
    out.mkdir(parents=True, exist_ok=True)
    result = computed['result']
    write_json(out / 'prediction.json', computed['summary'])
    np.savetxt(out / 'setpoints.csv', result.setpoints, delimiter=',')
    np.savetxt(out / 'profile_after.csv', result.profile, delimiter=',')
    if plots:
        from cd_control.predict.plots import plot_prediction  # matplotlib only when plotting
        plot_prediction(out, computed['model'], computed['profile'], computed['positions'],
                        result)


def main(argv: Optional[List[str]] = None) -> int:
    """Run ``predict``; return the exit status (0 ok, 2 bad arguments or files)."""
    options = parse_program_args(build_parser(), argv)
    if isinstance(options, int):  # --help, or a bad argument already reported
        return options
    os.environ.setdefault('MPLBACKEND', 'Agg')
    try:
        computed = run_predict(options)
    except (ValueError, ModelError, QpError) as err:
        print(f'predict: {err}', file=sys.stderr)
        return 2
    _print(computed['summary'])
    if options.out is not None:
        _write(options.out, computed, not options.no_plots)
        print(f'  written to {options.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
