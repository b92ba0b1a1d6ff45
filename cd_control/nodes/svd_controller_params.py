"""
The parameters of the ``svd_controller`` node (docs/interfaces.md), and what they build.

One table (:data:`PARAMETERS`) declares, describes and validates every parameter
(:mod:`cd_core.ros.params`); :func:`parameters_for` is the table of a model's kind (a multi-beam
model's epsilon is 0 by default: its scaled singular values are small). :func:`cleanup_of` and
:func:`limits_of` turn a checked parameter set into the profile clean-up and the actuator
limits. :data:`TUNING` and :data:`LIMITS` name the parameters that retune the mode controllers
and that rebuild the limits; :data:`SINGLE_BEAM_ONLY` those a multi-beam model refuses (its
limits are in its file, the clean-up works on one measurement's lanes).
"""

from dataclasses import replace
from typing import Any, Dict, Mapping, Tuple

from cd_control.svd.constraints import CONSTRAINT_HANDLINGS
from cd_core.limits import ActuatorLimits
from cd_core.profile_cleanup import EDGE_PADDINGS, ProfileCleanup
from cd_core.ros.params import actuator_limit_specs, integer_list, ParamSpec, SETPOINT_LIMITS

__all__ = ['cleanup_of', 'limits_of', 'LIMITS', 'parameters_for', 'PARAMETERS',
           'refused_for_beams', 'SINGLE_BEAM_ONLY', 'TUNING']


PARAMETERS = (
    ParamSpec('model', 'paper_machine', 'Model YAML path or shipped model name; designs for '
              'another model are refused', read_only=True),
    ParamSpec('sample_time', 20.0, 'Controller sample time T', 's', minimum=0.0,
              exclusive_minimum=True, read_only=True),
    ParamSpec('lambda', 495.6, 'IMC closed-loop time constant of every controlled mode '
              "(eq. 29-31); default the seed's 8.26 min (section 5.3); the mu-optimal value "
              "for the model and weights is the design's lambda_s (design/summary), which "
              'use_design_tuning takes', 's', minimum=0.0, maximum=1e7,
              exclusive_minimum=True),
    ParamSpec('epsilon', 0.12, 'Modes with singular value <= epsilon are left uncontrolled',
              'units of P_CD', minimum=0.0, maximum=1e6),
    ParamSpec('controller_form', 'pi', 'IMC-PI (eq. 31) or IMC-PID (eq. 29-30)',
              choices=('pi', 'pid')),
    ParamSpec('use_design_tuning', True, 'Take lambda, epsilon and the form from each new '
              'design (parameters still retune it afterwards)'),
    ParamSpec('enabled', True, 'False holds the actuators where they are'),
    ParamSpec('design_file', '', 'design.npz or its folder; empty = the latched design topics'),
    ParamSpec('allow_nonrobust', False, 'Accept a lambda whose robust-stability mu is >= 1'),
    ParamSpec('stale_timeout', 60.0, 'Wall time without a profile before holding', 's',
              minimum=0.0, exclusive_minimum=True),
    ParamSpec('prewarm_lead', 0.003, 'Run the sample path on the last data this long before '
              'the next profile is due (the median of the last intervals), so it meets warm '
              'caches (0 = off)', 's', minimum=0.0, maximum=10.0),
    ParamSpec('max_missing_fraction', 0.25, 'Largest fraction of NaN lanes acted on',
              minimum=0.0, maximum=1.0),
    ParamSpec('actuators_off_control', [], 'Zones (0-based) off control: they hold and the '
              'decoupling is redesigned without them (IMC designs)', dynamic=True,
              validator=lambda value: integer_list(value, 'actuators_off_control')),
    ParamSpec('auto_off_control', False, 'Take zones whose positions do not follow their '
              'setpoints off control (they are reported in the status either way)'),
    ParamSpec('stuck_tolerance', 1e-3, 'Largest |position - setpoint| of a working zone',
              'actuator units', minimum=0.0, exclusive_minimum=True),
    ParamSpec('stuck_samples', 3, 'Consecutive samples off its setpoint before a zone is '
              'reported stuck', minimum=1, maximum=10000),
    ParamSpec('cleanup_trim', 0, 'Lanes off the sheet at each edge, trimmed before control',
              'lanes', minimum=0),
    ParamSpec('cleanup_spike_window', 0, 'Running-median width for spike removal (odd; 0 = '
              'off)', 'lanes', minimum=0, maximum=1001),
    ParamSpec('cleanup_spike_threshold', 5.0, 'Robust noise deviations that make a spike',
              minimum=0.0, exclusive_minimum=True),
    ParamSpec('cleanup_missing', 'mask', 'Missing lanes: mask (zero error) or fill (linear '
              'interpolation)', choices=('mask', 'fill')),
    ParamSpec('cleanup_edge_padding', 'none', 'Trimmed edge lanes: none (zero error), average, '
              'linear or reflection padding', choices=EDGE_PADDINGS),
    ParamSpec('cleanup_edge_window', 10, 'Lanes next to an edge used by average and linear '
              'padding', 'lanes', minimum=2),
    ParamSpec('product_precision', 'float64', 'Precision of the two per-sample products '
              'U^T e and V v (mode states, limits and setpoints stay float64); float32 halves '
              'their memory traffic, for machines of thousands of lanes', read_only=True,
              choices=('float64', 'float32')),
    ParamSpec('picketing_weight', 0.0, 'Picketing penalty rho ||D2 u||^2 on each request '
              '(0 = none)', minimum=0.0, maximum=1e6),
    ParamSpec('constraint_handling', 'mode_space', 'Limits: mode_space (projection in the '
              'scaled mode metric, tracking anti-windup) or clipping (Euclidean projection); '
              'a change re-anchors bumplessly', choices=CONSTRAINT_HANDLINGS),
) + actuator_limit_specs(SETPOINT_LIMITS, 'actuator setpoint')

TUNING = frozenset({'lambda', 'epsilon', 'controller_form'})
LIMITS = frozenset(SETPOINT_LIMITS + ('picketing_weight',))
SINGLE_BEAM_ONLY = LIMITS | frozenset(
    {'cleanup_trim', 'cleanup_spike_window', 'cleanup_spike_threshold', 'cleanup_missing',
     'cleanup_edge_padding', 'cleanup_edge_window'})
#: The defaults that differ for a multi-beam model.
_MULTI_BEAM_DEFAULTS = {'epsilon': 0.0}


def parameters_for(multi_beam: bool) -> Tuple[Any, ...]:
    """Return the parameter table of a single-beam or a multi-beam model."""
    if not multi_beam:
        return PARAMETERS
    return tuple(replace(s, default=_MULTI_BEAM_DEFAULTS[s.name])
                 if s.name in _MULTI_BEAM_DEFAULTS else s for s in PARAMETERS)


def refused_for_beams(values: Mapping[str, Any], reference: Mapping[str, Any]) -> str:
    """Return why a multi-beam model refuses ``values`` ('' if it does not)."""
    refused = sorted(k for k in SINGLE_BEAM_ONLY if values[k] != reference[k])
    if not refused:
        return ''
    return (', '.join(refused) + ': not for a multi-beam model (its limits are in the model '
            'file; the profile clean-up is for a single measurement)')


def cleanup_of(values: Dict[str, Any]) -> ProfileCleanup:
    """Return the profile clean-up of a parameter set."""
    return ProfileCleanup(trim=values['cleanup_trim'],
                          spike_window=values['cleanup_spike_window'],
                          spike_threshold=values['cleanup_spike_threshold'],
                          missing=values['cleanup_missing'],
                          edge_padding=values['cleanup_edge_padding'],
                          edge_window=values['cleanup_edge_window'])


def limits_of(values: Mapping[str, Any], picketing: bool = True) -> ActuatorLimits:
    """
    Return the actuator limits of a parameter set (svd_controller's, mpc_controller's).

    ``picketing`` False leaves the picketing penalty out (the MPC's ``picketing_weight`` is
    its own cost term, not a limit).
    """
    return ActuatorLimits.single(
        minimum=values['actuator_min'], maximum=values['actuator_max'],
        max_move=values['max_move'], max_bending=values['max_bending'],
        max_bend1=values['max_bend1'], average_min=values['average_min'],
        average_max=values['average_max'],
        picketing_weight=values['picketing_weight'] if picketing else 0.0)
