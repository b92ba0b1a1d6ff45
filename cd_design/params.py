"""
The design parameters in one table: names, types, defaults, ranges, units (seed sections 4-5).

:data:`DESIGN_PARAMETERS` is the one source of the design's parameters: the ``design`` node
declares its ROS parameters from it (:mod:`cd_design.node`) and :func:`parse_design_params`
checks the parameters of :func:`cd_design.design.compute_design` against it, so a name, a range
or a unit is written once. Nothing here imports rclpy.

``lambda`` is either the string ``auto`` (mu-optimal) or seconds > 0, given as a number or as a
numeric string (``'80'``, ``'80.0'``: a ROS parameter of dynamic type, e.g. from a scenario
file, may arrive as a string). ``tau_p`` 0 (or None) is the method's default. Besides the table,
:func:`parse_design_params` accepts ``weights`` (a mapping of :meth:`Weights.from_dict` keys) and
ignores ``model`` and ``use_sim_time``.
"""

from dataclasses import dataclass
import math
from typing import Any, Dict, Mapping, Optional, Tuple

from cd_core.param_spec import ParamSpec
from cd_core.weights import Weights
from cd_design.method_names import DEFAULT_TAU_P_S, DESIGN_METHODS, DESIGN_MODELS
import numpy as np

__all__ = ['DESIGN_PARAMETERS', 'DesignConfig', 'LAMBDA_CHOICES',
           'WEIGHT_KEYS', 'lambda_reason', 'parse_design_params', 'parse_lambda']

#: The measurements the sampled analysis knows (as plant_sim's ``measurement``).
MEASUREMENTS = ('full_profile', 'scanner')
#: Which analysis chooses the mu-optimal lambda: the sampled loop (default) or the paper's.
LAMBDA_CHOICES = ('sampled', 'continuous')


def _reason(spec: ParamSpec, value: Any) -> Optional[str]:
    """Return why ``value`` is not acceptable (type, then :meth:`ParamSpec.value_reason`)."""
    if spec.dynamic:  # only lambda: 'auto' or seconds, its validator's to check
        return spec.validator(value) if spec.validator is not None else None
    kind = type(spec.default)
    typed = _as_type(value, kind)
    if typed is None:
        return f'{spec.name} must be a {kind.__name__}, got {value!r}'
    return spec.value_reason(typed)


def _as_type(value: Any, kind: type) -> Any:
    """Return ``value`` as ``kind`` (an int also as a float; numpy scalars count), else None."""
    if kind is bool:
        return bool(value) if isinstance(value, (bool, np.bool_)) else None
    if isinstance(value, (bool, np.bool_)):
        return None
    if kind is str:
        return value if isinstance(value, str) else None
    if isinstance(value, (int, np.integer)):
        return kind(value)
    if kind is float and isinstance(value, (float, np.floating)):
        return float(value)
    return None


def parse_lambda(value: Any) -> Optional[float]:
    """
    Return lambda in seconds, or None for ``auto`` (mu-optimal).

    Accepts ``auto`` (any case, surrounding blanks), an int or float, or a numeric string such
    as ``'80'`` or ``'8e1'``; the number must be finite and > 0.

    Raises
    ------
    ValueError
        For anything else (a bool, ``'fast'``, NaN, 0, a negative number).

    """
    if isinstance(value, str) and value.strip().lower() == 'auto':
        return None
    number = math.nan
    if isinstance(value, (int, float, str)) and not isinstance(value, bool):
        try:
            number = float(value)
        except ValueError:
            pass
    if not (math.isfinite(number) and number > 0):
        raise ValueError(f"lambda must be 'auto' or a finite number of seconds > 0 (a number "
                         f'or a numeric string), got {value!r}')
    return number


def lambda_reason(value: Any) -> Optional[str]:
    """Return why ``value`` is not a lambda (see :func:`parse_lambda`), or None."""
    try:
        parse_lambda(value)
    except ValueError as err:
        return str(err)
    return None


DESIGN_PARAMETERS: Tuple[ParamSpec, ...] = (
    ParamSpec('model', 'paper_machine', 'Model YAML path or shipped model name',
              read_only=True),
    ParamSpec('sample_time', 20.0, 'Controller sample time T', 's', minimum=0.0,
              exclusive_minimum=True, read_only=True),
    ParamSpec('n_frequencies', 400, 'Points of the log frequency grids of mu; they '
              'follow the plant: from 1e-3 / (theta + tau + T) to 100 / min(theta, tau) '
              '(continuous IMC) or to the Nyquist frequency pi / T (sampled), in rad/s; '
              'dk_full_order and full_block: 1e-4..1e2 rad/min',
              minimum=50, maximum=100000, read_only=True),
    ParamSpec('method', 'imc_pi', 'Design method', choices=DESIGN_METHODS),
    ParamSpec('lambda', 'auto', "IMC time constant: 'auto' (mu-optimal) or seconds > 0 "
              '(a number or a numeric string)', 's', dynamic=True, validator=lambda_reason),
    ParamSpec('lambda_choice', 'sampled', "Which mu-optimal lambda 'auto' takes: the "
              "sampled loop's (the loop that runs) or the paper's continuous analysis",
              choices=LAMBDA_CHOICES),
    ParamSpec('measurement', 'full_profile', "The loop's measurement: full_profile (every "
              'lane every sample) or scanner (the MD/CD exponential filter of md_cd_alpha '
              'in the loop, in every sampled analysis)', choices=MEASUREMENTS),
    ParamSpec('md_cd_alpha', 0.5, 'measurement scanner: weight of the newest scan in the '
              'MD/CD filter', '', minimum=0.0, exclusive_minimum=True, maximum=1.0),
    ParamSpec('epsilon', 0.12, 'Modes with singular value <= epsilon are not controlled',
              'units of P_CD', minimum=0.0, maximum=1e6),
    ParamSpec('tau_p', 0.0, 'Desired closed-loop time constant of w_P, eq. (48); 0 = '
              "the method's default (300 s; 480 s for full_block)", 's', minimum=0.0,
              maximum=1e7),
    ParamSpec('dk_design_model', 'pade', "dk_full_order: design on the seed's 3rd-order "
              'Pade (settles on every test plant) or on the exact sampled plant',
              choices=DESIGN_MODELS),
    ParamSpec('dk_reduced', False, 'dk_full_order: run the balanced-truncation '
              'controller'),
    ParamSpec('w_io_gain', 0.1, 'Steady-state gain of w_I and w_O, eq. (46)',
              'relative error', minimum=0.0, exclusive_minimum=True, maximum=10.0),
    ParamSpec('w_io_high_gain', 1.0, 'High-frequency gain of w_I and w_O',
              'relative error', minimum=0.0, exclusive_minimum=True, maximum=100.0),
    ParamSpec('w_io_time_constant_s', 60.0, 'Denominator time constant of w_I and w_O',
              's', minimum=0.0, exclusive_minimum=True, maximum=1e7),
    ParamSpec('w_p_gain', 0.5, 'High-frequency gain b of w_P, eq. (5)', '', minimum=0.0,
              exclusive_minimum=True, maximum=100.0),
    ParamSpec('w_p_steady_state_error', 0.004, 'Allowed steady-state error 1 / w_P(0)',
              '', minimum=0.0, exclusive_minimum=True, maximum=1.0),
)
#: The weight parameters of the table (the flat keys of :meth:`Weights.from_dict`).
WEIGHT_KEYS = ('w_io_gain', 'w_io_high_gain', 'w_io_time_constant_s', 'w_p_gain',
               'w_p_steady_state_error')
_BY_NAME = {p.name: p for p in DESIGN_PARAMETERS}
_IGNORED = ('model', 'use_sim_time')


@dataclass(frozen=True)
class DesignConfig:
    """
    The checked design parameters (:func:`parse_design_params`), seconds everywhere.

    Attributes
    ----------
    method, form : str
        One of :data:`DESIGN_METHODS`; ``pi``/``pid`` for the IMC methods (else the suffix).
    lambda_s : float or None
        The IMC lambda in seconds; None: mu-optimal (``auto``).
    lambda_choice : str
        ``sampled`` (mu-optimal for the sampled loop) or ``continuous`` (the paper's choice).
    epsilon, sample_time_s : float
        Controllability threshold (units of P_CD) and sample time T (s).
    weights : Weights
        w_I, w_O, w_P with tau_p resolved (the method's default when none was given).
    n_frequencies : int
        Points of the frequency grids (continuous and sampled; both follow the plant).
    dk_design_model : str
        ``pade`` or ``sampled``.
    dk_reduced : bool
        Run the balanced truncation of the DK controller.
    estimator_alpha : float
        The MD/CD filter weight in the loop (``measurement: scanner``); 1: none.

    """

    method: str
    form: str
    lambda_s: Optional[float]
    epsilon: float
    sample_time_s: float
    weights: Weights
    n_frequencies: int
    dk_design_model: str
    dk_reduced: bool
    lambda_choice: str = 'sampled'
    estimator_alpha: float = 1.0


def _checked(params: Mapping[str, Any]) -> Dict[str, Any]:
    """Return the table's values (defaults filled in, ints made floats) or raise ValueError."""
    unknown = sorted(set(params) - set(_BY_NAME) - {'weights'} - set(_IGNORED))
    if unknown:
        raise ValueError(f'unknown design parameter(s) {unknown}; known: '
                         f"{sorted(set(_BY_NAME) - set(_IGNORED)) + ['weights']}")
    values = {name: p.default for name, p in _BY_NAME.items()}
    values.update({k: v for k, v in params.items() if k in _BY_NAME})
    if values['tau_p'] is None:
        values['tau_p'] = 0.0
    if values['method'] not in DESIGN_METHODS:
        raise ValueError(f"design method {values['method']!r} is unknown; use one of "
                         f'{DESIGN_METHODS}')
    reasons = [r for r in (_reason(p, values[p.name]) for p in DESIGN_PARAMETERS
                           if p.name not in _IGNORED) if r]
    if reasons:
        raise ValueError('; '.join(reasons))
    for name, p in _BY_NAME.items():
        if not p.dynamic and name not in _IGNORED:
            values[name] = _as_type(values[name], type(p.default))
    return values


def _weights(values: Mapping[str, Any], given: Mapping[str, Any]) -> Weights:
    """Return the weights of the flat table keys, a ``weights`` mapping and tau_p."""
    weight_params = dict(given or {})
    for key in WEIGHT_KEYS:
        weight_params.setdefault(key, values[key])
    tau_p = values['tau_p'] or None
    named = weight_params.get('tau_p_s', weight_params.get('tau_p'))
    if tau_p is None and named is None:
        tau_p = DEFAULT_TAU_P_S.get(values['method'])
    if tau_p is not None:
        if named is not None and float(named) != tau_p:
            raise ValueError(f'tau_p {tau_p} s disagrees with weights tau_p {named} s')
        weight_params.pop('tau_p', None)
        weight_params['tau_p_s'] = tau_p
    return Weights.from_dict(weight_params)


def parse_design_params(params: Optional[Mapping[str, Any]] = None) -> DesignConfig:
    """
    Return the checked design parameters with defaults filled in (module docstring).

    Raises
    ------
    ValueError
        Naming the offending key: unknown keys, an unknown method, a lambda that is neither
        ``auto`` nor seconds > 0, a value outside its range, weights that disagree with tau_p.

    """
    params = dict(params or {})
    values = _checked(params)
    method = str(values['method'])
    return DesignConfig(method=method, form=method.split('_', 1)[1],
                        lambda_s=parse_lambda(values['lambda']), epsilon=values['epsilon'],
                        sample_time_s=values['sample_time'],
                        weights=_weights(values, params.get('weights') or {}),
                        n_frequencies=int(values['n_frequencies']),
                        dk_design_model=str(values['dk_design_model']),
                        dk_reduced=bool(values['dk_reduced']),
                        lambda_choice=str(values['lambda_choice']),
                        estimator_alpha=(float(values['md_cd_alpha'])
                                         if values['measurement'] == 'scanner' else 1.0))
