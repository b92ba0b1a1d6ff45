"""
The outcome of one sample of :class:`cd_control.svd.controller.SvdController`.

:func:`acted` builds the step of a sample that acted without the frozen dataclass' __init__
(a third of its cost per sample; the step is the same frozen ControlStep).
"""

from dataclasses import dataclass

import numpy as np

__all__ = ['acted', 'ControlStep']


@dataclass(frozen=True)
class ControlStep:
    """
    The outcome of one controller sample.

    Attributes
    ----------
    setpoints : numpy.ndarray
        Actuator setpoints (n,), finite and inside the limits.
    saturated : numpy.ndarray
        Mask of actuators held by a limit (n,).
    held : bool
        True when the controller held the actuators instead of acting (see ``reason``).
    reason : str
        Why it held ('' when it acted).
    missing_lanes : int
        Lanes of the profile that were NaN or Inf, treated as missing.

    """

    setpoints: np.ndarray
    saturated: np.ndarray
    held: bool
    reason: str
    missing_lanes: int


def acted(setpoints: np.ndarray, saturated: np.ndarray, missing: int) -> ControlStep:
    """Return the frozen ControlStep of a sample that acted, at a third of its __init__ cost."""
    step = object.__new__(ControlStep)
    step.__dict__.update(setpoints=setpoints, saturated=saturated, held=False, reason='',
                         missing_lanes=missing)
    return step
