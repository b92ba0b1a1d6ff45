"""
The ``identify`` executable: a model file from a bump-test bag, and its report.

``identify BAG --out MODEL.yaml [--report DIR] [options]`` reads the experiment
(:mod:`cd_control.bags.identify_bag`), identifies the model (:mod:`cd_identify.identify`) and
writes MODEL.yaml (loadable by plant_sim, design and svd_controller unchanged) and a report
folder (default ``MODEL_report/`` beside it) with ``identification.json`` and the plots of
:mod:`cd_control.bags.identify_plots`. A multi-beam bag (``profile/<measurement>``,
``actuator_setpoints/<beam>``, one beam bumped at a time) gives the multi-beam model file of
every (measurement, beam) pair (:mod:`cd_identify.multi`; ``response: none`` where a beam does
not move a measurement; a closed-loop dither record, every beam dithered at once, is fitted by
:func:`cd_identify.closed_loop.identify_closed_loop`) and a report of every pair, with the plots of
:func:`cd_control.bags.identify_plots.write_multi_plots`. Everything is computed
before anything is written; a bag that cannot be identified from (missing topics, NaN, wrong
sizes, no excitation, no response above the noise, an experiment record that cannot be
decoded) gives exit status 1, one line on stderr, and no file. Bad arguments give 2.
``--ros-args`` are accepted and ignored: no node is started.
"""

import argparse
import math
import os
from pathlib import Path
import sys
from typing import Any, Dict, List, Optional, Tuple

from cd_control.bags.identify_bag import BagExperiment, INPUT_SOURCES, read_experiment
from cd_control.launch.cli import OneLineParser, parse_program_args, write_json
from cd_core.model import load_model, model_from_dict, ModelError
from cd_core.model_forms import ModelUnits
from cd_identify.closed_loop import identify_closed_loop
from cd_identify.data import Excitation, IdentifyError
from cd_identify.experiment import recorded_dither
from cd_identify.identify import (DRIFT_MODELS, Identification, identify, IdentifyOptions,
                                  RESPONSE_FORMS)
from cd_identify.multi import identify_beams
from cd_identify.report import report_dict
import yaml

__all__ = ['build_parser', 'main', 'run_identify']


def build_parser() -> argparse.ArgumentParser:
    """Return the parser of ``identify``'s arguments."""
    parser = OneLineParser(prog='identify', description='Identify a CD process model '
                           '(dynamics, spatial response, mapping, gains) from a bump-test bag.')
    parser.add_argument('bag', type=Path, help='bag folder (or .mcap/.db3 file)')
    parser.add_argument('--out', type=Path, required=True, metavar='MODEL.yaml',
                        help='model file to write')
    parser.add_argument('--report', type=Path, metavar='DIR',
                        help='report folder (default: MODEL_report beside the model)')
    parser.add_argument('--namespace', metavar='NS', help='machine namespace, e.g. /pm1')
    parser.add_argument('--input', choices=INPUT_SOURCES, default='auto',
                        help='actuator topic to use (default: setpoints when recorded)')
    parser.add_argument('--sample-time', type=float, metavar='S',
                        help='sample time in s (default: from plant_sim/status or the plan)')
    parser.add_argument('--response', choices=RESPONSE_FORMS, default='damped_cosine',
                        help='response form written to the model file')
    parser.add_argument('--drift', choices=DRIFT_MODELS, default='auto',
                        help='disturbance model: constant per lane, differences (random '
                        'walk), or auto (decided from the residual)')
    parser.add_argument('--prior', metavar='MODEL', help='model whose mapping assigns the '
                        'responses found to actuators and whose units and geometry are copied '
                        '(default: the centres are found from the bumps alone)')
    parser.add_argument('--sheet-edges', type=float, nargs=2, metavar=('FIRST', 'LAST'),
                        help='first and last lane the sheet covers (default: the centres are '
                        'found from the bumps alone)')
    parser.add_argument('--reach-lanes', type=int, metavar='L',
                        help='half-width of a response window (default 8 actuator spacings)')
    parser.add_argument('--max-delay-samples', type=int, metavar='D',
                        help='largest dead time searched (default N/4, at most 30)')
    parser.add_argument('--name', default='identified', help='model name')
    parser.add_argument('--profile-units', help='measurement units (default: from the prior '
                        'or the experiment)')
    parser.add_argument('--actuator-units', help='actuator units (default as above)')
    parser.add_argument('--no-plots', action='store_true', help='write identification.json only')
    return parser


def _units(args: argparse.Namespace, prior_units: ModelUnits, experiment: Dict) -> ModelUnits:
    stated = experiment.get('units', {}) if isinstance(experiment.get('units'), dict) else {}
    return ModelUnits(args.actuator_units or prior_units.actuator or stated.get('actuator', ''),
                      args.profile_units or prior_units.measurement or
                      stated.get('measurement', ''),
                      prior_units.lane_width_mm, prior_units.actuator_spacing_mm)


def _dither(experiment: BagExperiment) -> Optional[Dict[str, Excitation]]:
    """
    Return the recorded dither of a closed-loop test per beam (None for bump tests).

    One beam's is under ''; a multi-beam record numbers the zones over its ``beams`` in the
    order listed there, which must name the bag's beams with their zone counts.
    """
    record = experiment.experiment
    if record.get('mode') != 'dither':
        return None
    if experiment.data is not None:
        n, beams = experiment.data.n_samples, {'': experiment.data.n_actuators}
    else:
        n = len(next(iter(experiment.inputs.values())))
        beams = record.get('beams') if isinstance(record.get('beams'), dict) else {}
        found = {b: u.shape[1] for b, u in experiment.inputs.items()}
        if sorted(beams.items()) != sorted(found.items()):
            raise IdentifyError(f"bump_test/experiment: its beams {beams} are not the bag's "
                                f'{found} (name: zones)')
    try:
        return dict(zip(beams, recorded_dither(record, n, list(beams.values()))))
    except IdentifyError as err:
        raise IdentifyError(f'bump_test/experiment: {err}') from err


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(text, encoding='utf8')
    os.replace(tmp, path)


def run_identify(args: argparse.Namespace) -> Tuple[Dict, Identification]:
    """
    Identify from ``args.bag``, write the model and the report; return the report and the fit.

    Raises
    ------
    IdentifyError, ModelError
        When nothing can be identified (nothing is written then).
    OSError
        When the files cannot be written.

    """
    experiment = read_experiment(args.bag, args.namespace, args.input, args.sample_time)
    if experiment.data is None:
        return _run_multi(args, experiment)
    prior = load_model(args.prior) if args.prior else None
    if prior is not None and (prior.n_actuators, prior.n_lanes) != (
            experiment.data.n_actuators, experiment.data.n_lanes):
        raise IdentifyError(f'prior {args.prior} has {prior.n_actuators} actuators and '
                            f'{prior.n_lanes} lanes; the bag {experiment.data.n_actuators} and '
                            f'{experiment.data.n_lanes}')
    units = _units(args, prior.units if prior else ModelUnits(), experiment.experiment)
    options = IdentifyOptions(max_delay_samples=args.max_delay_samples,
                              reach_lanes=args.reach_lanes, drift=args.drift,
                              response=args.response, units=units, name=args.name,
                              prior_centres=None if prior is None else prior.actuator_centres,
                              sheet_edges_lanes=args.sheet_edges,
                              known_excitation=(_dither(experiment) or {}).get(''))
    ident = identify(experiment.data, options)
    model_text = yaml.safe_dump(ident.model_dict(), sort_keys=False)
    ident.model()  # the file must load: raises ModelError before anything is written
    shown = {'actuator': units.actuator or 'actuator units',
             'measurement': units.measurement or 'profile units'}
    report = report_dict(ident, shown)
    report['bag'] = {'path': str(args.bag), 'topics': experiment.topics,
                     'input_source': experiment.input_source,
                     'sample_time_source': experiment.sample_time_source,
                     'experiment': experiment.experiment}
    report['notes'] = experiment.notes + report['notes']
    report_dir = _report_dir(args)
    if not args.no_plots:
        from cd_control.bags.identify_plots import write_identification_plots
        report['plots'] = write_identification_plots(ident, report_dir, shown)
    _write(args, report_dir, report, model_text)
    return report, ident


def _report_dir(args: argparse.Namespace) -> Path:
    report_dir = args.report or args.out.with_name(args.out.stem + '_report')
    args.out.parent.mkdir(parents=True, exist_ok=True)
    report_dir.mkdir(parents=True, exist_ok=True)
    return report_dir


def _write(args: argparse.Namespace, report_dir: Path, report: Dict, model_text: str) -> None:
    write_json(report_dir / 'identification.json', report)
    _write_atomically(args.out, '# Identified by cd_control identify from ' + str(args.bag) +
                      '\n' + model_text)
    report['report_dir'] = str(report_dir)


def _run_multi(args: argparse.Namespace, experiment: BagExperiment) -> Tuple[Dict, Any]:
    """Identify every (measurement, beam) pair of a multi-beam bag; write the model file."""
    given = {'--prior': args.prior, '--sheet-edges': args.sheet_edges}
    refused = [flag for flag, value in given.items() if value is not None]
    if refused:
        raise IdentifyError(f"{', '.join(refused)}: not supported for a multi-beam bag (the "
                            'centres of every pair are found from its bumps)')
    options = IdentifyOptions(max_delay_samples=args.max_delay_samples,
                              reach_lanes=args.reach_lanes, drift=args.drift,
                              response=args.response)
    dither = _dither(experiment)
    if dither is None:
        result = identify_beams(experiment.profiles, experiment.inputs,
                                experiment.sample_time_s, options, args.name)
    else:
        result = identify_closed_loop(experiment.profiles, experiment.inputs, dither,
                                      experiment.sample_time_s, options, args.name)
    content = result.model_dict()
    model_from_dict(content)  # the file must load: raises ModelError before anything is written
    stated = _units(args, ModelUnits(), experiment.experiment)

    def units(measurement: str, beam: str) -> Dict[str, str]:
        return {'actuator': stated.actuator or f'{beam} units',
                'measurement': stated.measurement or f'{measurement} units'}
    pairs = []
    for pair in result.pairs:
        entry = {'measurement': pair.measurement, 'beam': pair.beam,
                 'samples': list(pair.samples), 'response': 'none' if pair.ident is None
                 else 'identified', 'reason': pair.reason}
        if pair.ident is not None:
            entry.update(report_dict(pair.ident, units(pair.measurement, pair.beam)))
        pairs.append(entry)
    report = {'pairs': pairs, 'sample_time_s': result.sample_time_s,
              'bag': {'path': str(args.bag), 'topics': experiment.topics,
                      'input_source': experiment.input_source,
                      'sample_time_source': experiment.sample_time_source,
                      'experiment': experiment.experiment},
              'notes': list(experiment.notes)}
    report_dir = _report_dir(args)
    if not args.no_plots:
        from cd_control.bags.identify_plots import write_multi_plots
        report['plots'] = write_multi_plots(result, report_dir, units)
    _write(args, report_dir, report, yaml.safe_dump(content, sort_keys=False))
    return report, result


def summary_lines(report: Dict) -> List[str]:
    """Return what ``identify`` prints: the parameters and their standard errors."""
    if 'pairs' in report:
        lines = []
        for pair in report['pairs']:
            name = f"{pair['measurement']}/{pair['beam']}"
            if pair['response'] == 'none':
                lines.append(f"{name}: response none ({pair['reason']})")
            else:
                lines += [f'{name}: {line}' for line in summary_lines(pair)]
        return lines + [f'note: {n}' for n in report['notes']]
    dyn, resp = report['dynamics'], report['response']['damped_cosine']
    se = [s if s is not None else math.nan for s in resp['standard_errors']]
    mapping = report['mapping']
    lines = [f"dead time {dyn['theta_s']:.2f} +/- {dyn['theta_se_s']:.2f} s "
             f"({dyn['theta_samples']:.3f} samples), tau "
             f"{dyn['tau_s']:.2f} +/- {dyn['tau_se_s']:.2f} s",
             f"damped cosine: width {resp['width_lanes']:.3f} +/- {se[0]:.3f} lanes, "
             f"attenuation {resp['attenuation']:.3f} +/- {se[1]:.3f}, divergence "
             f"{resp['divergence']:.3f} +/- {se[2]:.3f}",
             f"mapping {mapping['kind']}: " + ', '.join(
                 f'{k} {v:.3f}' for k, v in mapping['coefficients'].items() if v is not None),
             f"gains of {len(report['gains']['actuators'])} actuators identified; noise std "
             f"{report['noise_std']:.4g} {report['units']['measurement']}; R^2 "
             f"{report['quality']['r_squared']:.4f}, residual 2-sigma "
             f"{report['quality']['residual_2sigma']:.4g}"]
    return lines + [f'note: {n}' for n in report['notes']]


def main(argv: Optional[List[str]] = None) -> int:
    """Run ``identify``; 0 when the model is written, 1 when it cannot be, 2 for bad args."""
    args = parse_program_args(build_parser(), argv)
    if isinstance(args, int):
        return args
    if args.sample_time is not None and not (math.isfinite(args.sample_time)
                                             and args.sample_time > 0):
        print('identify: error: --sample-time must be positive', file=sys.stderr)
        return 2
    try:
        report, _ = run_identify(args)
    except (IdentifyError, ModelError) as err:
        print(f'identify: {err}'.replace('\n', ' '), file=sys.stderr)
        return 1
    except OSError as err:
        print(f'identify: cannot write {args.out}: {err}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('identify: interrupted; nothing written', file=sys.stderr)
        return 0
    print('\n'.join(summary_lines(report)))
    print(f"model: {args.out}\nreport: {report['report_dir']}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
