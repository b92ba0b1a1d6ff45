"""
One parameter written down once: name, default, documentation, constraints (pure, no rclpy).

A :class:`ParamSpec` row serves both sides: the nodes declare their ROS parameters from it with
full descriptors (:mod:`cd_core.ros.params`), and pure code checks a mapping of values against
the same rows (the design's table, :mod:`cd_design.params`), so a name, a range or a unit is
written once and both refuse the same values with the same reasons.
"""

from dataclasses import dataclass
import math
from typing import Any, Callable, Optional, Sequence

__all__ = ['ParamSpec', 'Validator']

#: A per-parameter validator: return None when the value is fine, else the reason.
Validator = Callable[[Any], Optional[str]]


@dataclass(frozen=True)
class ParamSpec:
    """
    One parameter of a node: name, default, documentation and constraints.

    Attributes
    ----------
    name : str
        Parameter name.
    default : bool, int, float or str
        Default value; its Python type is the parameter's type.
    description : str
        What it means, for ``ros2 param describe``.
    units : str
        Units (SI, REP 103), appended to the description as ``[units]``.
    minimum, maximum : float or int, optional
        Inclusive range for numbers (a FloatingPointRange or IntegerRange, step 0).
    exclusive_minimum : bool
        Refuse a value equal to ``minimum`` (the descriptor range stays inclusive).
    allow_infinite : bool
        Accept +/-Inf for a double (e.g. 'no limit'); NaN is always refused.
    choices : sequence of str
        Accepted values of a string parameter.
    read_only : bool
        Settable only at start-up (params file, ``-p``).
    dynamic : bool
        Accept any type (descriptor ``dynamic_typing``); the validator then checks the value,
        e.g. a parameter that is either the string ``auto`` or a number.
    validator : callable, optional
        Extra check ``validator(value) -> reason or None``.

    """

    name: str
    default: Any
    description: str
    units: str = ''
    minimum: Optional[float] = None
    maximum: Optional[float] = None
    exclusive_minimum: bool = False
    allow_infinite: bool = False
    choices: Sequence[str] = ()
    read_only: bool = False
    dynamic: bool = False
    validator: Optional[Validator] = None

    @property
    def is_double(self) -> bool:
        """Return whether the parameter is a double (its default a float)."""
        return type(self.default) is float

    def constraints(self) -> str:
        """Return the constraints in words, for the descriptor."""
        words = []
        if self.choices:
            words.append('one of: ' + ', '.join(self.choices))
        if self.minimum is not None:
            words.append(('> ' if self.exclusive_minimum else '>= ') + str(self.minimum))
        if self.maximum is not None:
            words.append('<= ' + str(self.maximum))
        if self.is_double:
            words.append('NaN refused' if self.allow_infinite else 'finite')
        if self.read_only:
            words.append('read-only')
        return '; '.join(words)

    def value_reason(self, value: Any) -> Optional[str]:
        """
        Return why a value of the parameter's type is not acceptable, or None when it is.

        Checks, in order: finiteness (doubles), range (numbers), choices, the validator.
        """
        if self.is_double and (math.isnan(value) or (math.isinf(value)
                                                     and not self.allow_infinite)):
            return f"{self.name} must be {'a number' if self.allow_infinite else 'finite'}, " \
                   f'got {value}'
        if isinstance(self.default, (int, float)) and not isinstance(self.default, bool):
            if self.minimum is not None and (value < self.minimum or (
                    self.exclusive_minimum and value == self.minimum)):
                relation = '>' if self.exclusive_minimum else '>='
                return f'{self.name} must be {relation} {self.minimum}, got {value}'
            if self.maximum is not None and value > self.maximum:
                return f'{self.name} must be <= {self.maximum}, got {value}'
        if self.choices and value not in self.choices:
            return f"{self.name} must be one of {', '.join(self.choices)}, got {value!r}"
        return self.validator(value) if self.validator is not None else None
