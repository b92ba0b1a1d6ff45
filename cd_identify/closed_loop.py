"""
Every (measurement, beam) pair of a closed-loop test: every beam dithered under a controller.

Each beam carries its own known PRBS on top of the controller's moves. A measurement sees every
beam, each through its own dynamics, and the controller's moves on one beam answer the dither of
the others (a dither on one beam moves the profile, the controller moves every beam), so no beam
can be fitted alone. Per measurement:

1. a first fit of each beam in turn (:func:`cd_identify.identify.identify`, its dither the known
   excitation, its controller moves nuisance inputs) on the profiles less the effect of the
   beams fitted before it;
2. the dynamics (theta, tau) of every beam fitted, refined together: the least squares of the
   profiles on every zone's whole input (dither and controller) through its beam's dynamics,
   with a free response per zone and bin, minimised over the beams' dynamics (Nelder-Mead,
   each dead time within a sample of its first fit); free responses, so that what a spatial
   model misses (a zone at the sheet's edge) is not left in another beam's data, where it
   would correlate with that beam's dither through the controller;
3. each beam fitted again on the profiles less the other beams' effect at those dynamics; a
   beam whose fit changes between none and a response sends the measurement back to 2 (at
   most :data:`MAX_ROUNDS` times; the notes say so).

A pair is ``response: none`` by the test of :mod:`cd_identify.multi`. The inputs before the
first sample are taken at rest at the first inputs less the dither's first offsets
(:func:`cd_identify.identify.rest_inputs`). Nothing here imports rclpy.
"""

from dataclasses import replace
import math
from typing import Any, Dict, List, Mapping, Optional, Tuple

from cd_identify.data import Excitation, ExperimentData, IdentifyError, NoResponse
from cd_identify.dynamics import fopdt_state
from cd_identify.identify import Identification, identify, IdentifyOptions, rest_inputs
from cd_identify.multi import MultiIdentification, PairResult
import numpy as np
from scipy import optimize

__all__ = ['MAX_ROUNDS', 'identify_closed_loop']

#: Most refinements of a measurement's dynamics (step 2 of the module docstring).
MAX_ROUNDS = 3
#: Dead time (samples) and log time-constant tolerance of the joint refinement.
_XTOL = 1e-4

Dynamics = Dict[str, Tuple[float, float]]


def _states(deviations: Mapping[str, np.ndarray], dynamics: Dynamics,
            sample_time_s: float) -> List[np.ndarray]:
    """Return each beam's zones' inputs through its dynamics, centred over time."""
    out = []
    for beam, (theta_s, tau_s) in dynamics.items():
        x = fopdt_state(deviations[beam], theta_s, tau_s, sample_time_s)
        out.append(x - x.mean(axis=0))
    return out


def _explained(z: np.ndarray, y: np.ndarray) -> float:
    """Return ||P_Z y||^2, the energy of y in the span of Z's columns (rank-revealing)."""
    left, values, _ = np.linalg.svd(z, full_matrices=False)
    rank = int(np.sum(values > 1e-10 * max(float(values[0]), 1e-300)))
    return float(np.sum((left[:, :rank].T @ y) ** 2))


def _joint_dynamics(y: np.ndarray, deviations: Mapping[str, np.ndarray], start: Dynamics,
                    sample_time_s: float) -> Dynamics:
    """Return every beam's (theta, tau) minimising the joint free-response residual."""
    beams, t_s = list(start), sample_time_s
    p0 = np.array([v for b in beams for v in (start[b][0] / t_s, math.log(start[b][1]))])

    def unpack(p: np.ndarray) -> Dynamics:
        return {b: (float(p[2 * i]) * t_s, math.exp(p[2 * i + 1])) for i, b in enumerate(beams)}

    def residual(p: np.ndarray) -> float:
        return -_explained(np.hstack(_states(deviations, unpack(p), t_s)), y)

    bounds = [pair for b in beams for pair in (
        (max(start[b][0] / t_s - 1.0, 0.0), start[b][0] / t_s + 1.0),
        (math.log(start[b][1]) - math.log(3.0), math.log(start[b][1]) + math.log(3.0)))]
    total = float(np.sum(y ** 2))
    res = optimize.minimize(residual, p0, method='Nelder-Mead', bounds=bounds,
                            options={'xatol': _XTOL, 'fatol': 1e-12 * max(total, 1e-300),
                                     'maxiter': 400 * p0.size})
    return unpack(res.x if res.fun <= residual(p0) else p0)


def _effects(y: np.ndarray, deviations: Mapping[str, np.ndarray], dynamics: Dynamics,
             sample_time_s: float) -> Dict[str, np.ndarray]:
    """Return each beam's effect (N x bins) at the dynamics: all zones' responses at once."""
    if not dynamics:
        return {}
    states = _states(deviations, dynamics, sample_time_s)
    responses, *_ = np.linalg.lstsq(np.hstack(states), y - y.mean(axis=0), rcond=None)
    cuts = np.cumsum([s.shape[1] for s in states])[:-1]
    return {b: z @ h for b, z, h in zip(dynamics, states, np.split(responses, cuts, axis=0))}


def _fit(y: np.ndarray, inputs: Mapping[str, np.ndarray], beam: str,
         effects: Mapping[str, np.ndarray], sample_time_s: float, options: IdentifyOptions,
         dither: Excitation) -> Any:
    """Return the beam's identification on y less the other beams' effects, or the error."""
    others = sum((e for b, e in effects.items() if b != beam), np.zeros_like(y))
    try:
        return identify(ExperimentData(y - others, inputs[beam], sample_time_s),
                        replace(options, known_excitation=dither))
    except IdentifyError as err:  # none, or not yet: decided after the last round
        return err


def _measurement(measurement: str, y: np.ndarray, inputs: Mapping[str, np.ndarray],
                 dither: Mapping[str, Excitation], sample_time_s: float,
                 options: IdentifyOptions) -> List[PairResult]:
    """Return the pairs of one measurement (the module docstring's steps)."""
    deviations = {b: u - rest_inputs(u, dither[b]) for b, u in inputs.items()}
    zones = sum(u.shape[1] for u in inputs.values())
    if 2 * zones > y.shape[0]:
        raise IdentifyError(f'{y.shape[0]} samples are too few for a closed-loop fit of '
                            f'{zones} zones on {measurement} (at least twice as many)')
    found: Dict[str, Any] = {}
    effects: Dict[str, np.ndarray] = {}
    for beam in inputs:  # step 1
        found[beam] = _fit(y, inputs, beam, effects, sample_time_s, options, dither[beam])
        if isinstance(found[beam], Identification):
            dyn = found[beam].dynamics
            effects[beam] = _effects(y, deviations, {beam: (dyn.theta_s, dyn.tau_s)},
                                     sample_time_s)[beam]
    for rounds in range(1, MAX_ROUNDS + 1):
        acting = {b: (f.dynamics.theta_s, f.dynamics.tau_s) for b, f in found.items()
                  if isinstance(f, Identification)}
        joint = _joint_dynamics(y, deviations, acting, sample_time_s) if acting else {}
        effects = _effects(y, deviations, joint, sample_time_s)
        before = {b: isinstance(f, Identification) for b, f in found.items()}
        found = {b: _fit(y, inputs, b, effects, sample_time_s, options, dither[b])
                 for b in inputs}
        if before == {b: isinstance(f, Identification) for b, f in found.items()}:
            break
    else:
        rounds = -MAX_ROUNDS
    listed = ', '.join(f'{b} theta {t:.3f} s tau {tau:.3f} s' for b, (t, tau) in joint.items())
    note = (f'closed loop: the dynamics of the beams acting on {measurement} refined together '
            f'({listed or "none"}), this beam then fitted on the profiles less the others\' '
            + (f'effect; {rounds} round(s)' if rounds > 0 else
               f'effect; the beams with a response still changed after {MAX_ROUNDS} rounds'))
    pairs = []
    for beam, result in found.items():
        if isinstance(result, NoResponse):
            pairs.append(PairResult(measurement, beam, (0, len(y)), None, f'{result}; {note}'))
        elif isinstance(result, IdentifyError):
            raise IdentifyError(f'pair {measurement}/{beam}: {result}') from result
        else:
            result.notes.append(note)
            pairs.append(PairResult(measurement, beam, (0, len(y)), result))
    return pairs


def identify_closed_loop(profiles: Mapping[str, np.ndarray], inputs: Mapping[str, np.ndarray],
                         dither: Mapping[str, Excitation], sample_time_s: float,
                         options: Optional[IdentifyOptions] = None,
                         name: str = 'identified') -> MultiIdentification:
    """
    Identify every (measurement, beam) pair of a closed-loop test, every beam dithered at once.

    Parameters
    ----------
    profiles : mapping of str to numpy.ndarray
        Per measurement, its profiles (N x bins).
    inputs : mapping of str to numpy.ndarray
        Per beam, the inputs its zones held (N x zones): the controller's moves plus the dither.
    dither : mapping of str to Excitation
        Per beam, its known dither (groups on the beam's own zones, signals N x q).
    sample_time_s : float
        T (s).
    options : IdentifyOptions or None
        Used for every pair (``known_excitation`` is each beam's dither).
    name : str
        Model name.

    Raises
    ------
    IdentifyError
        When a beam has no dither, drift is ``difference``, the samples are fewer than twice
        the zones, or a pair cannot be identified for another reason than no response (the
        message names the pair).

    """
    options = options or IdentifyOptions()
    if options.drift == 'difference':  # the joint dynamics step fits mean-removed profiles
        raise IdentifyError("drift 'difference' is not supported for a closed-loop test of "
                            'several beams (its joint dynamics fit removes the mean only): use '
                            "'auto' or 'none'")
    missing = [b for b in inputs if b not in dither or not dither[b].groups]
    if missing:
        raise IdentifyError(f'beams {missing} carry no dither: nothing tells their effect from '
                            "the controller's moves")
    pairs = [p for meas, y in profiles.items() for p in _measurement(
        meas, y, inputs, dither, sample_time_s, options)]
    return MultiIdentification(name, sample_time_s, {b: u.shape[1] for b, u in inputs.items()},
                               {m: y.shape[1] for m, y in profiles.items()}, pairs)
