"""
Quick tests and reports of a request against the actuator limits of :mod:`cd_core.limits`.

:func:`admit_tests` builds the O(n) tests behind :meth:`ActuatorLimits.admits` (a request that
meets every limit as it is needs no QP); :class:`LimitReport` says what a projection did to a
request. Pure numpy: no scipy, no solver, nothing that imports rclpy.
"""

from __future__ import annotations

import math
from typing import Callable, List, TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from cd_core.limits import ActuatorLimits

__all__ = ['LimitReport', 'admit_tests']

_Test = Callable[[np.ndarray, np.ndarray], bool]
_STENCIL = np.array([1.0, -2.0, 1.0])  # the second difference


def admit_tests(limits: ActuatorLimits, n: int) -> List[_Test]:
    """Return the quick tests of :meth:`ActuatorLimits.admits` for n zones (NaN fails one)."""
    if limits.picketing_weight > 0:
        return [lambda r, p: False]  # the request is always smoothed
    tests: List[_Test] = []
    finite_tests = 0  # tests that refuse NaN and Inf (the range's, the bending's)
    lower, upper, move = limits.lower, limits.upper, limits.max_move
    low, high = np.minimum.reduce, np.maximum.reduce
    if isinstance(lower, float) and isinstance(upper, float):
        if lower > -math.inf and upper < math.inf:
            finite_tests += 1
        if lower > -math.inf or upper < math.inf:
            tests.append(lambda r, p: bool(low(r) >= lower and high(r) <= upper))
    else:
        tests.append(lambda r, p: bool(np.all(r >= lower) and np.all(r <= upper)))
    strict = move * (1.0 - 1e-12)  # a move at its limit binds
    if isinstance(strict, float):
        if strict < math.inf:
            tests.append(lambda r, p: bool(high(np.abs(r - p)) <= strict))
    else:
        tests.append(lambda r, p: bool(np.all(np.abs(r - p) <= strict)))
    sizes = limits.beam_sizes(n)
    if len(sizes) == 1:
        bend1, bend2 = limits.per_beam('max_bend1', n)[0], limits.per_beam('max_bending', n)[0]
        if bend2 < math.inf and n >= 3:
            finite_tests += 1
            tests.append(lambda r, p: bool(high(np.abs(np.correlate(r, _STENCIL, 'valid')))
                                           <= bend2))
        if bend1 < math.inf and n >= 2:
            tests.append(lambda r, p: bool(high(np.abs(np.diff(r))) <= bend1))
        avg_low, avg_high = (limits.per_beam('average_min', n)[0],
                             limits.per_beam('average_max', n)[0])
        if avg_low > -math.inf or avg_high < math.inf:
            tests.append(lambda r, p: bool(avg_low <= np.add.reduce(r) / n <= avg_high))
    else:
        rows, row_low, row_high = limits.rows(n)
        if rows.shape[0]:
            tests.append(lambda r, p: bool(np.all(rows @ r >= row_low)
                                           and np.all(rows @ r <= row_high)))
    if not finite_tests:  # NaN or Inf: never admitted
        tests.append(lambda r, p: math.isfinite(np.add.reduce(r)))
    return tests


class LimitReport:
    """
    What the limits did to one request: the realized profile and which limits bound it.

    The masks are computed when asked for (a controller needs only ``saturated``).
    """

    __slots__ = ('realized', 'requested', 'previous', 'limits')

    def __init__(self, realized: np.ndarray, requested: np.ndarray, previous: np.ndarray,
                 limits: ActuatorLimits) -> None:
        self.realized, self.requested, self.previous = realized, requested, previous
        self.limits = limits

    @property
    def saturated(self) -> np.ndarray:
        """Return a mask of the zones moved from the request by any limit."""
        tol = 1e-9 * (1.0 + np.abs(self.requested))
        return np.asarray(np.abs(self.realized - self.requested) > tol)

    @property
    def at_average(self) -> bool:
        """Return whether some beam's average band bound the profile."""
        x, limits = self.realized, self.limits
        if not (x.size and np.any(self.saturated)):
            return False
        start = 0
        for size, low, high in zip(limits.beam_sizes(x.size), limits.per_beam(
                'average_min', x.size), limits.per_beam('average_max', x.size)):
            mean = float(np.mean(x[start:start + size])) if size else 0.0
            tol = 1e-9 * (1.0 + abs(mean))
            if size and (mean <= low + tol or mean >= high - tol):
                return True
            start += size
        return False
