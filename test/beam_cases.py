"""
Synthetic multi-beam cases with the structure of issue 15, and a pure closed loop to run them.

The cases: one beam (91 zones on 466 bins), two beams of very different resolution (91 + 14
zones on 466 bins, ``config/models/moisture_two_beams.yaml``) and two measurements sharing a
beam. The profiles are made here: the actuators start at spread-out positions u0 inside 0..100
and the disturbance asks for a correction that would take about a third of the zones past a
limit, plus white measurement noise. The closed loop is independent of the prediction: a plant
x[k+1] = a x[k] + (1 - a) u[k], y = G x + d (zero-order hold, a = exp(-T / tau)) and the
controller under test, sample by sample.
"""

from typing import Any, Dict, Optional, Tuple

from cd_control.svd.controller import SvdController
from cd_core.model import CdModel, load_model, model_from_dict
from cd_design.siso import imc_mode_bank, imc_parameters
from cd_design.stacked import StackedProblem
import numpy as np

SAMPLE_TIME_S = 30.0
DAMPED_COSINE = {'shape': 'damped_cosine', 'gain': -0.01335, 'width_lanes': 13.8,
                 'attenuation': 7.0, 'divergence': 0.15}


def pair(measurement: str, beam: str, response: Any = None, **extra: Any) -> Dict[str, Any]:
    """Return a response entry of a model file (the issue's damped cosine by default)."""
    entry = {'measurement': measurement, 'beam': beam,
             'response': DAMPED_COSINE if response is None else response,
             'edge_padding': 'reflect', 'dynamics': {'theta_s': 0.0, 'tau_s': 1.0}}
    entry.update(extra)
    return entry


def one_beam_cfg() -> Dict[str, Any]:
    """Return a model file of one 91-zone beam on 466 bins (sheet on bins 9..458)."""
    return {'name': 'one_beam',
            'beams': [{'name': 'devronizer', 'n_zones': 91, 'units': '%', 'minimum': 0.0,
                       'maximum': 100.0}],
            'measurements': [{'name': 'moisture', 'n_bins': 466, 'units': '%',
                              'sheet': [9, 458]}],
            'responses': [pair('moisture', 'devronizer')]}


def shared_beam_cfg() -> Dict[str, Any]:
    """
    Return two measurements sharing a beam: moisture (466 bins) and weight (300 bins).

    The steambox (60 zones) acts on both; the dilution beam (40 zones) on weight only.
    """
    weight_response = dict(DAMPED_COSINE, gain=0.004, width_lanes=9.0)
    return {'name': 'shared_beam',
            'beams': [{'name': 'steambox', 'n_zones': 60, 'units': '%', 'minimum': 0.0,
                       'maximum': 100.0},
                      {'name': 'dilution', 'n_zones': 40, 'units': '%', 'minimum': 0.0,
                       'maximum': 100.0}],
            'measurements': [{'name': 'moisture', 'n_bins': 466, 'units': '%',
                              'sheet': [9, 458]},
                             {'name': 'weight', 'n_bins': 300, 'units': 'g/m2',
                              'sheet': [5, 294], 'weight': 0.5}],
            'responses': [pair('moisture', 'steambox'), pair('moisture', 'dilution', 'none'),
                          pair('weight', 'steambox', weight_response),
                          pair('weight', 'dilution', dict(DAMPED_COSINE, gain=0.02,
                                                          width_lanes=7.0))]}


def case_model(name: str) -> CdModel:
    """Return the model of a case: ``one_beam``, ``two_beams`` or ``shared_beam``."""
    if name == 'two_beams':
        return load_model('moisture_two_beams')
    return model_from_dict(one_beam_cfg() if name == 'one_beam' else shared_beam_cfg())


#: The correction's amplitude (%) of each case: about a third of the zones end at a limit.
AMPLITUDES = {'one_beam': 20.0, 'moisture_two_beams': 20.0, 'shared_beam': 30.0}


def case_profile(model: CdModel, seed: int = 3, amplitude: Optional[float] = None,
                 noise: float = 0.03) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (profile, u0): a measured profile and the actuator positions it was measured at.

    u0 is a wave within 0..100; the profile is -G delta + noise, delta a smooth wave of
    ``amplitude`` % plus zone noise: the least-squares fix is u0 + delta, past a limit in
    about a third of the zones.
    """
    amplitude = AMPLITUDES[model.name] if amplitude is None else amplitude
    rng = np.random.default_rng(seed)
    z = np.concatenate([np.linspace(0.0, 1.0, b.n_zones) for b in model.beams])
    u0 = np.clip(50.0 + 48.0 * np.sin(2 * np.pi * (2.1 * z + 0.1)), 0.0, 100.0)
    delta = amplitude * np.sin(2 * np.pi * (0.7 * z + 0.3)) + amplitude / 3 * rng.standard_normal(
        z.size)
    gain = model.interaction_matrix()
    measured = noise * rng.standard_normal(model.n_bins) * model.on_sheet()
    return -gain @ delta + measured, u0


def two_sigma_on_sheet(model: CdModel, profile: np.ndarray) -> np.ndarray:
    """Return each measurement's 2-sigma over its on-sheet bins."""
    return np.array([2.0 * np.std(profile[s][m.on_sheet])
                     for s, m in zip(model.measurement_slices(), model.measurements)])


def controller(problem: StackedProblem, handling: str, epsilon: float = 0.0,
               lambda_s: float = 60.0) -> SvdController:
    """Return an IMC-PI SVD controller of the scaled problem (scaled coordinates)."""
    svd = problem.svd
    controlled = svd.controlled(epsilon)
    bank = imc_mode_bank(imc_parameters('pi', lambda_s, 0.0, 1.0), svd.sigma, controlled,
                         SAMPLE_TIME_S)
    return SvdController(svd.u, svd.v, bank, controlled, problem.scaled_limits(),
                         sigma=svd.sigma, constraint_handling=handling)


def closed_loop(problem: StackedProblem, ctl: Any, profile: np.ndarray, u0: np.ndarray,
                samples: int, tau_s: float = 1.0) -> Tuple[np.ndarray, np.ndarray]:
    """Run the loop from ``u0``; return (final profile, final setpoints), actuator units."""
    w_y, w_u, gain = problem.output_scale, problem.input_scale, problem.gain
    disturbance = profile - gain @ u0
    ctl.set_target(w_y * problem.target)
    ctl.start(w_u * u0)
    pole = np.exp(-SAMPLE_TIME_S / tau_s)
    x, u = u0.copy(), u0.copy()
    for _ in range(samples):
        step = ctl.update(w_y * (disturbance + gain @ x))
        assert not step.held, step.reason
        u = step.setpoints / w_u
        x = pole * x + (1.0 - pole) * u
    return disturbance + gain @ x, u
