"""
Parameter and input-rejection glue shared by the package's nodes.

A node lists its parameters once as :class:`ParamSpec` values. From that list this module
declares them with full descriptors (description with units, inclusive ranges, read-only),
checks the values given at start-up, and registers the two run-time stages of rclpy:

1. an on-set callback that starts from success, looks only at the node's own names (others,
   such as ``use_sim_time``, pass untouched), checks type, range, finiteness and each spec's
   validator, then an optional whole-state check, and returns every reason at once;
2. a post-set callback that hands all accepted values to the node in one call, so the node
   rebuilds whatever depends on them in one step.

:class:`RejectionCounter` counts rejected inputs and warns at most once per interval. Nothing
here is specific to one node.
"""

import array
import math
import time
from typing import (Any, Callable, Dict, FrozenSet, Iterable, List, Mapping, Optional, Sequence,
                    Tuple)

from cd_core.param_spec import ParamSpec
import numpy as np
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.node import Node
from rclpy.parameter import Parameter

__all__ = ['ParamSpec', 'ParameterSpecError', 'RejectionCounter', 'actuator_limit_specs',
           'SETPOINT_LIMITS', 'check_value', 'integer_list', 'log_retune', 'plain_value',
           'declare_specs', 'describe_specs', 'get_values', 'make_descriptor',
           'make_on_set_callback', 'register_callbacks']

#: The names of the actuator setpoint limits of the controllers, in actuator_limit_specs' order.
SETPOINT_LIMITS = ('actuator_min', 'actuator_max', 'max_move', 'max_bending', 'max_bend1',
                   'average_min', 'average_max')
#: A whole-state check: gets every own value (current merged with the new ones).
StateCheck = Callable[[Dict[str, Any]], Optional[str]]

_TYPES = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER,
          float: Parameter.Type.DOUBLE, str: Parameter.Type.STRING}
_TYPE_NAMES = {Parameter.Type.BOOL: 'bool', Parameter.Type.INTEGER: 'integer',
               Parameter.Type.DOUBLE: 'double', Parameter.Type.STRING: 'string',
               Parameter.Type.NOT_SET: 'list'}


class ParameterSpecError(ValueError):
    """Parameter values (from a params file or the command line) that a node cannot use."""


def _rclpy_type(spec: ParamSpec) -> Parameter.Type:
    """Return the rclpy parameter type of a spec, from its default's Python type (lists: any)."""
    return _TYPES.get(type(spec.default), Parameter.Type.NOT_SET)


def make_descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """Return the ParameterDescriptor of a spec (units in the description, inclusive range)."""
    description = f'{spec.description} [{spec.units}]' if spec.units else spec.description
    kind = _rclpy_type(spec)
    descriptor = ParameterDescriptor(name=spec.name, type=kind.value, description=description,
                                     additional_constraints=spec.constraints(),
                                     read_only=spec.read_only, dynamic_typing=spec.dynamic)
    if spec.minimum is None and spec.maximum is None:
        return descriptor
    if kind == Parameter.Type.DOUBLE:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=-math.inf if spec.minimum is None else float(spec.minimum),
            to_value=math.inf if spec.maximum is None else float(spec.maximum), step=0.0)]
    elif kind == Parameter.Type.INTEGER:
        descriptor.integer_range = [IntegerRange(
            from_value=-2 ** 63 if spec.minimum is None else int(spec.minimum),
            to_value=2 ** 63 - 1 if spec.maximum is None else int(spec.maximum), step=0)]
    return descriptor


def check_value(spec: ParamSpec, value: Any) -> Optional[str]:
    """
    Return why a value is not acceptable for a spec, or None when it is.

    Checks the type (rclpy's: an integer is no double), then :meth:`ParamSpec.value_reason`.
    """
    got = _TYPES.get(type(value))
    if spec.dynamic:
        if got is None and not isinstance(value, (list, tuple, array.array)):
            return f'{spec.name} must be a bool, integer, double or string, got {value!r}'
        return spec.validator(value) if spec.validator is not None else None
    kind = _rclpy_type(spec)
    if got != kind:
        got_name = _TYPE_NAMES.get(got, type(value).__name__) if got is not None else \
            type(value).__name__
        return f'{spec.name} must be a {_TYPE_NAMES[kind]}, got {got_name} {value!r}'
    return spec.value_reason(value)


def get_values(node: Node, specs: Iterable[ParamSpec]) -> Dict[str, Any]:
    """Return the current values of the specs' parameters on a node, by name."""
    return {s.name: node.get_parameter(s.name).value for s in specs}


def declare_specs(node: Node, specs: Sequence[ParamSpec]) -> Dict[str, Any]:
    """
    Declare every spec on a node and check the values it starts with.

    Parameters
    ----------
    node : rclpy.node.Node
        The node; overrides from ``--params-file`` and ``-p`` apply as usual.
    specs : sequence of ParamSpec
        The node's parameters.

    Returns
    -------
    dict
        The values, by name.

    Raises
    ------
    ParameterSpecError
        When a value breaks its spec (every problem in one line), including the type and
        range errors rclpy raises while declaring.

    """
    try:
        node.declare_parameters('', [(s.name, s.default, make_descriptor(s)) for s in specs])
    except Exception as err:  # noqa: B902 - rclpy raises several unrelated types here
        raise ParameterSpecError(str(err).replace('\n', ' ')) from err
    values = get_values(node, specs)
    reasons = [r for r in (check_value(s, values[s.name]) for s in specs) if r]
    if reasons:
        raise ParameterSpecError('; '.join(reasons))
    return values


def make_on_set_callback(specs: Sequence[ParamSpec], current: Callable[[], Dict[str, Any]],
                         check_state: Optional[StateCheck] = None
                         ) -> Callable[[List[Parameter]], SetParametersResult]:
    """
    Return an on-set-parameters callback that validates the specs' parameters.

    Parameters
    ----------
    specs : sequence of ParamSpec
        The node's own parameters; any other name passes unchecked.
    current : callable
        Returns the current values of the specs, by name.
    check_state : callable, optional
        Called with the current values merged with the new ones when every new value passed
        its own checks; returns a reason to refuse the set, or None.

    Returns
    -------
    callable
        ``callback(parameters) -> SetParametersResult``, successful unless a reason was found;
        ``reason`` joins every reason with '; '.

    """
    by_name = {s.name: s for s in specs}

    def on_set(parameters: List[Parameter]) -> SetParametersResult:
        result = SetParametersResult(successful=True)
        own = [p for p in parameters if p.name in by_name]
        reasons = [r for r in (check_value(by_name[p.name], p.value) for p in own) if r]
        if own and not reasons and check_state is not None:
            merged = dict(current())
            merged.update({p.name: p.value for p in own})
            reason = check_state(merged)
            if reason:
                reasons.append(reason)
        if reasons:
            result.successful = False
            result.reason = '; '.join(reasons)
        return result

    return on_set


def register_callbacks(node: Node, specs: Sequence[ParamSpec],
                       apply: Callable[[Dict[str, Any], FrozenSet[str]], None],
                       check_state: Optional[StateCheck] = None) -> None:
    """
    Register the on-set check and the post-set apply step of a node's parameters.

    Parameters
    ----------
    node : rclpy.node.Node
        Node whose parameters were declared with :func:`declare_specs`.
    specs : sequence of ParamSpec
        The node's parameters.
    apply : callable
        ``apply(values, changed)`` runs once per accepted set that touched an own parameter,
        with every own value and the names that changed.
    check_state : callable, optional
        Whole-state check, see :func:`make_on_set_callback`.

    """
    names = frozenset(s.name for s in specs)
    node.add_on_set_parameters_callback(
        make_on_set_callback(specs, lambda: get_values(node, specs), check_state))

    def post_set(parameters: List[Parameter]) -> None:
        changed = frozenset(p.name for p in parameters) & names
        if changed:
            apply(get_values(node, specs), changed)

    node.add_post_set_parameters_callback(post_set)


class RejectionCounter:
    """
    Count rejected inputs and warn about them, at most once per interval.

    Parameters
    ----------
    logger : rclpy logger
        Where warnings go (``node.get_logger()``).
    what : str
        Name of the input, used in the warning.
    interval_s : float
        Least wall time between two warnings (steady clock); 0 warns every time.
    clock : callable
        Monotonic time source in seconds (for tests).

    """

    def __init__(self, logger: Any, what: str = 'input', interval_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._logger = logger
        self._what = what
        self._interval_s = interval_s
        self._clock = clock
        self._last_warned: Optional[float] = None
        self._count = 0
        self.last_reason = ''

    @property
    def count(self) -> int:
        """Return how many inputs were rejected so far."""
        return self._count

    def reject(self, reason: str) -> bool:
        """
        Count one rejected input and warn unless a warning went out within the interval.

        Returns
        -------
        bool
            True when a warning was logged.

        """
        self._count += 1
        self.last_reason = reason
        now = self._clock()
        if self._last_warned is not None and now - self._last_warned < self._interval_s:
            return False
        self._last_warned = now
        self._logger.warning(f'rejected {self._what}: {reason} '
                             f'({self._count} rejected so far)')
        return True

    def reset(self) -> None:
        """Set the count back to zero."""
        self._count = 0
        self._last_warned = None
        self.last_reason = ''


def plain_value(value: Any, number_format: str = '') -> str:
    """
    Return a parameter value as people write it: 0.5, [3, 4], streak (no numpy types).

    Parameters
    ----------
    value : any
        A parameter value: a string, a number (numpy's too) or a sequence of them.
    number_format : str, optional
        Format spec of the floats (``''``: Python's shortest repr, 600.0; ``'g'``: 600).

    """
    if isinstance(value, str):
        return value
    if np.ndim(value):
        return '[' + ', '.join(plain_value(v, number_format) for v in value) + ']'
    if isinstance(value, (float, np.floating)):
        return format(float(value), number_format)
    return str(int(value)) if isinstance(value, np.integer) else str(value)


def log_retune(logger: Any, old: Mapping[str, Any], new: Mapping[str, Any],
               changed: Iterable[str], number_format: str = '') -> None:
    """Log ``name: old -> new`` at INFO for each changed name, sorted (floats: plain_value)."""
    for name in sorted(changed):
        logger.info(f'{name}: {plain_value(old[name], number_format)} -> '
                    f'{plain_value(new[name], number_format)}')


def describe_specs(specs: Iterable[ParamSpec]) -> str:
    """Return a plain-text table of the specs (name, type, default, units, constraints)."""
    lines = []
    for s in specs:
        units = f' [{s.units}]' if s.units else ''
        lines.append(f'  {s.name} ({_TYPE_NAMES[_rclpy_type(s)]}, default {s.default!r}){units}: '
                     f'{s.description}' + (f' ({s.constraints()})' if s.constraints() else ''))
    return '\n'.join(lines)


def integer_list(value: Any, name: str) -> Optional[str]:
    """Return why a value is not a list of integers (an empty list is one), or None."""
    if isinstance(value, (list, tuple, array.array)) and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value):
        return None
    return f'{name} must be a list of integers, got {value!r}'


def _not_infinite(value: float, refused: float, name: str) -> Optional[str]:
    """Return why a limit at the wrong infinity (a minimum of +inf) is refused, or None."""
    return f'{name} must not be {refused}: no actuator can sit there' if value == refused \
        else None


def actuator_limit_specs(names: Sequence[str], subject: str, note: str = '',
                         read_only: bool = False) -> Tuple[ParamSpec, ...]:
    """
    Return the ParamSpecs of the actuator limits (range, move, bending, bend, average band).

    Parameters
    ----------
    names : sequence of str
        The names of the minimum, maximum, move and bending limits, in that order; with three
        more, the first-order bend limit and the lower and upper bound of the mean, in that
        order (4 or 7 names).
    subject : str
        What is limited, for the descriptions (``actuator position``, ``actuator setpoint``).
    note : str, optional
        Added to every description, inside its parentheses (``single-beam``).
    read_only : bool, optional
        Whether the limits are fixed at start-up.

    """
    if len(names) not in (4, 7):
        raise ValueError(f'actuator_limit_specs takes 4 or 7 names, got {len(names)}')
    more = f'; {note}' if note else ''

    def limit(name: str, default: float, text: str, signed: bool,
              validator: Optional[Callable[[Any], Optional[str]]] = None) -> ParamSpec:
        # A signed limit is a position (any value); the others are sizes (above 0).
        bounds: Dict[str, Any] = {'minimum': -math.inf, 'maximum': math.inf} if signed \
            else {'minimum': 0.0, 'exclusive_minimum': True}
        return ParamSpec(name, default, f'{text} ({"-" if default < 0 else ""}inf = none{more})',
                         'actuator units', allow_infinite=True, read_only=read_only,
                         validator=validator, **bounds)

    low, high, move, bend = names[:4]
    specs = (
        limit(low, -math.inf, f'Lowest {subject}', True,
              lambda value: _not_infinite(value, math.inf, low)),
        limit(high, math.inf, f'Highest {subject}', True,
              lambda value: _not_infinite(value, -math.inf, high)),
        limit(move, math.inf, f'Largest change of an {subject} per sample', False),
        limit(bend, math.inf, 'Largest |u[j-1] - 2 u[j] + u[j+1]| across the machine', False),
    )
    if len(names) == 4:
        return specs
    bend1, average_min, average_max = names[4:]
    return specs + (
        limit(bend1, math.inf, 'Largest |u[j+1] - u[j]|', False),
        limit(average_min, -math.inf, f'Lowest mean {subject}', True),
        limit(average_max, math.inf, f'Highest mean {subject}', True),
    )
