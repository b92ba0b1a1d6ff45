"""
The parameters of the ``plant_sim`` node and the simulator they describe, for every model.

Pure of the node itself: the :class:`~cd_core.ros.params.ParamSpec` list of plant_sim
(:data:`PARAMETERS`), the check of the realtime timer period (:func:`timing_problem`), the
refusal of parameters that do not apply to the model (:func:`not_applicable`: the
``actuator_*`` limits of a multi-beam model come from its file, one set per beam) and the
translation of a set of parameter values into a
:class:`~cd_plant_sim.simulator.SimulatorConfig` and a simulator (:func:`simulator_config`,
:func:`build_simulator`). :mod:`cd_plant_sim.node` declares and applies them; tests and tools
that only need the specs or the configuration import them from here.
"""

from typing import Any, Dict, Optional

from cd_core.limits import ActuatorLimits
from cd_core.model import CdModel, read_vector
from cd_core.ros.params import actuator_limit_specs, integer_list, ParamSpec
from cd_plant_sim.lockstep import LOCKSTEP_TIMEOUT, MAX_TIMER_S
from cd_plant_sim.scanner import ScannerConfig
from cd_plant_sim.simulator import (DISTURBANCES, ESTIMATORS, MEASUREMENTS, PlantSimulator,
                                    SimulatorConfig, SimulatorError, UNCERTAINTIES)

__all__ = ['LIMIT_PARAMETERS', 'MODES', 'PARAMETERS', 'TIMING', 'build_simulator',
           'not_applicable', 'simulator_config', 'timing_problem']

MODES = ('lockstep', 'realtime')
#: Parameters that only change the timing, applied without rebuilding the simulator.
TIMING = frozenset({'mode', 'time_scale', LOCKSTEP_TIMEOUT.name})


def timing_problem(values: Dict[str, Any]) -> Optional[str]:
    """Return why the timer periods of a set of values cannot be made, or None."""
    period = values['sample_time'] / values['time_scale']
    if not period <= MAX_TIMER_S:
        return (f"time_scale {values['time_scale']:g} makes a realtime period of {period:g} s, "
                f'beyond the {MAX_TIMER_S:g} s a ROS timer holds')
    return None


PARAMETERS = (
    ParamSpec('sample_time', 20.0, 'Sample time T; the dead time must be a whole number of '
              'samples', 's', minimum=0.0, exclusive_minimum=True, read_only=True),
    ParamSpec('model', 'paper_machine', 'Model YAML path, or the name of a shipped model '
              '(single- or multi-beam)', read_only=True),
    ParamSpec('mode', 'lockstep', 'lockstep waits for each setpoint; realtime runs on a timer',
              choices=MODES),
    ParamSpec('time_scale', 1.0, 'Simulated seconds per wall second (realtime mode)', 's/s',
              minimum=0.0, exclusive_minimum=True),
    LOCKSTEP_TIMEOUT,
    ParamSpec('disturbance', 'streak', 'Output disturbance', choices=DISTURBANCES),
    ParamSpec('disturbance_amplitude', 1.0, 'Disturbance amplitude', 'output units',
              minimum=-1e6, maximum=1e6),
    ParamSpec('disturbance_width_lanes', 7.5, 'Streak standard deviation; random_walk '
              'spatial smoothing', 'lanes', minimum=0.0, exclusive_minimum=True),
    ParamSpec('disturbance_centre_lane', -1, 'Streak centre bin of every measurement, 0-based '
              '(-1 = middle)', 'lane', minimum=-1),
    ParamSpec('disturbance_file', '', 'Profile of step_profile (.npy, .yaml, .csv, text): '
              'every bin, all measurements stacked, with the actuators at their start '
              'positions'),
    ParamSpec('positions_file', '', 'Actuator positions at the start (.npy, .yaml, .csv, '
              'text), all beams stacked; empty = mid-range (0 where unbounded)'),
    ParamSpec('disturbance_wavelength_lanes', 50.0, 'Sinusoid wavelength across the sheet',
              'lanes', minimum=0.0, exclusive_minimum=True),
    ParamSpec('disturbance_period_s', 0.0, 'Sinusoid period in time (0 = constant)', 's',
              minimum=0.0),
    ParamSpec('disturbance_step_std', 0.01, 'Random-walk increment per sample',
              'output units', minimum=0.0),
    ParamSpec('noise_std', 0.0, 'Measurement noise standard deviation per on-sheet bin',
              'output units', minimum=0.0),
    ParamSpec('seed', 0, 'Seed of every random draw (noise, random walk, perturbations)',
              minimum=0, maximum=2 ** 32 - 1),
    ParamSpec('uncertainty', 'none', 'Plant perturbation against the nominal model',
              choices=UNCERTAINTIES),
    ParamSpec('measurement', 'full_profile', 'full_profile: every lane every sample; scanner: '
              'one zigzag scan per sample with MD variation, profile = MD/CD estimate',
              choices=MEASUREMENTS),
    ParamSpec('scan_time', 20.0, 'Time of one traverse (equal to sample_time: one scan per '
              'sample)', 's', minimum=0.0, exclusive_minimum=True),
    ParamSpec('md_drift_std', 0.05, 'Standard deviation of the slow MD drift', 'output units',
              minimum=0.0),
    ParamSpec('md_drift_time_constant', 120.0, 'Time constant of the MD drift (two lags)', 's',
              minimum=0.0, exclusive_minimum=True),
    ParamSpec('md_white_std', 0.01, 'Standard deviation of the white MD variation per point',
              'output units', minimum=0.0),
    ParamSpec('md_cd_estimator', 'exponential', 'MD/CD separation: exponential filter or '
              'zigzag least squares', choices=ESTIMATORS),
    ParamSpec('md_cd_alpha', 0.5, 'Weight of the newest scan in the filter', minimum=0.0,
              maximum=1.0, exclusive_minimum=True),
    ParamSpec('md_cd_window', 4, 'Scans in the zigzag least-squares fit', minimum=2,
              maximum=100),
    ParamSpec('stuck_zones', [], 'Zones (0-based, all beams stacked) that stick from '
              'faults_from_step on',
              dynamic=True, validator=lambda value: integer_list(value, 'stuck_zones')),
    ParamSpec('dead_zones', [], 'Zones (0-based) that go dead (to 0) from faults_from_step on',
              dynamic=True, validator=lambda value: integer_list(value, 'dead_zones')),
    ParamSpec('faults_from_step', 0, 'Sample from which the stuck and dead zones fail',
              minimum=0),
)

#: The limits of a single-beam machine; a multi-beam model's come from its file, per beam.
LIMIT_PARAMETERS = actuator_limit_specs(
    ('actuator_min', 'actuator_max', 'actuator_max_move', 'actuator_max_bending',
     'actuator_max_bend1', 'actuator_average_min', 'actuator_average_max'), 'actuator position')
PARAMETERS = PARAMETERS + LIMIT_PARAMETERS


def _limits_given(values: Dict[str, Any]) -> Dict[str, Any]:
    return {spec.name: values[spec.name] for spec in LIMIT_PARAMETERS
            if values[spec.name] != spec.default}


def not_applicable(model: CdModel, values: Dict[str, Any]) -> Optional[str]:
    """Return why a set of values does not apply to a model, or None."""
    given = _limits_given(values)
    if given and len(model.beams) > 1:
        return (f"{', '.join(sorted(given))} {'does' if len(given) == 1 else 'do'} not apply to "
                f'the multi-beam model {model.name}: '
                'its actuator limits come from the model file, one set per beam')
    smallest = min(m.n_bins for m in model.measurements)
    if values['disturbance_centre_lane'] >= smallest:
        return (f"disturbance_centre_lane {values['disturbance_centre_lane']} is beyond the "
                f'{smallest} bins of a measurement of {model.name}')
    return None


def simulator_config(model: CdModel, values: Dict[str, Any]) -> SimulatorConfig:
    """
    Return the SimulatorConfig that a set of plant_sim parameter values describes.

    The ``actuator_*`` values, when any is set, are the limits of a single-beam machine (they
    replace its file's); else the model's own limits hold.

    Raises
    ------
    SimulatorError
        When ``positions_file`` cannot be read or has the wrong size.

    """
    centre = values['disturbance_centre_lane']
    positions = None
    if values['positions_file']:
        try:
            positions = tuple(read_vector(values['positions_file'], model.n_zones,
                                          'positions_file').tolist())
        except ValueError as err:
            raise SimulatorError(f'{err} (all beams stacked)') from err
    limits = None
    if _limits_given(values):
        limits = ActuatorLimits.single(minimum=values['actuator_min'],
                                       maximum=values['actuator_max'],
                                       max_move=values['actuator_max_move'],
                                       max_bending=values['actuator_max_bending'],
                                       max_bend1=values['actuator_max_bend1'],
                                       average_min=values['actuator_average_min'],
                                       average_max=values['actuator_average_max'])
    return SimulatorConfig(
        sample_time_s=values['sample_time'], disturbance=values['disturbance'],
        disturbance_params={'amplitude': values['disturbance_amplitude'],
                            'width_lanes': values['disturbance_width_lanes'],
                            'centre_lane': float(centre),
                            'file': values['disturbance_file'],
                            'wavelength_lanes': values['disturbance_wavelength_lanes'],
                            'period_s': values['disturbance_period_s'],
                            'step_std': values['disturbance_step_std']},
        noise_std=values['noise_std'], seed=values['seed'], uncertainty=values['uncertainty'],
        limits=limits, start_positions=positions,
        stuck_zones=tuple(int(z) for z in values['stuck_zones']),
        dead_zones=tuple(int(z) for z in values['dead_zones']),
        faults_from_step=values['faults_from_step'], measurement=values['measurement'],
        scanner=ScannerConfig(scan_time_s=values['scan_time'],
                              md_drift_std=values['md_drift_std'],
                              md_drift_time_constant_s=values['md_drift_time_constant'],
                              md_white_std=values['md_white_std']),
        estimator=values['md_cd_estimator'], estimator_alpha=values['md_cd_alpha'],
        estimator_window=values['md_cd_window'])


def build_simulator(model: CdModel, values: Dict[str, Any]) -> PlantSimulator:
    """
    Return a simulator for a model and parameter values.

    Raises
    ------
    SimulatorError
        When the values do not make a runnable simulation or do not apply to the model (the
        message says why).

    """
    problem = not_applicable(model, values)
    if problem:
        raise SimulatorError(problem)
    return PlantSimulator(model, simulator_config(model, values))
