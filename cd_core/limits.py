"""
Actuator constraints of a CD array: range, move per sample and bending (seed section 4.4).

The constraint set for the next actuator profile u, given the previous one u_prev, is

    minimum <= u_j <= maximum,  |u_j - u_prev,j| <= max_move,
    |u_{j-1} - 2 u_j + u_{j+1}| <= max_bending  (interior j).

:meth:`ActuatorLimits.apply` returns a point of that set close to the request: Dykstra's
alternating projections onto four sets whose projections are closed-form (the box of range
and move, and the bending slabs split into three groups j = 1, 2, 0 mod 3 whose stencils do
not overlap), followed by an exact safety step that moves from u_prev towards the Dykstra
point only as far as every constraint allows. Each iteration is O(n), so 1,000 actuators cost
a few tens of microseconds per iteration; the result is always feasible when u_prev is.
:meth:`ActuatorLimits.admits` is the quick test for the common case that no limit binds.
Used by both the plant (what the actuators can really do) and the controller.
"""

from dataclasses import dataclass
import math
from typing import Tuple

import numpy as np

__all__ = ['ActuatorLimits', 'bending', 'LimitReport']

_STENCIL = np.array([1.0, -2.0, 1.0])  # the second difference
_STENCIL_NORM2 = 6.0  # ||(1, -2, 1)||^2


def bending(u: np.ndarray) -> np.ndarray:
    """Return the second difference u_{j-1} - 2 u_j + u_{j+1} (interior j), shape (n-2,)."""
    u = np.asarray(u, dtype=float)
    return np.asarray(u[:-2] - 2.0 * u[1:-1] + u[2:])


@dataclass(frozen=True)
class LimitReport:
    """What the limits did to one request: the realized profile and which limits bound it."""

    realized: np.ndarray
    at_range: np.ndarray
    at_move: np.ndarray
    at_bending: np.ndarray

    @property
    def saturated(self) -> np.ndarray:
        """Return a mask of the actuators held by any limit."""
        return np.asarray(self.at_range | self.at_move | self.at_bending)


@dataclass(frozen=True)
class ActuatorLimits:
    """
    Limits on the actuator profile, in the actuators' units (mils for the paper machine).

    Attributes
    ----------
    minimum, maximum : float
        Range of every actuator.
    max_move : float
        Largest change of any actuator in one sample (> 0).
    max_bending : float
        Largest |second difference| across the machine (> 0).
    iterations : int
        Dykstra iterations at most; the safety step makes any count feasible.

    """

    minimum: float = -math.inf
    maximum: float = math.inf
    max_move: float = math.inf
    max_bending: float = math.inf
    iterations: int = 50
    tolerance: float = 1e-9

    def validate(self) -> None:
        """Raise ValueError, saying why, unless the limits describe a non-empty set."""
        values = (self.minimum, self.maximum, self.max_move, self.max_bending)
        if any(math.isnan(v) for v in values):
            raise ValueError('actuator limits must not be NaN')
        if not self.minimum <= self.maximum:
            raise ValueError(f'actuator minimum {self.minimum} exceeds maximum {self.maximum}')
        if not (self.max_move > 0 and self.max_bending > 0):
            raise ValueError('max_move and max_bending must be positive')

    def clip_range(self, u: np.ndarray) -> np.ndarray:
        """Return u clipped to [minimum, maximum]."""
        return np.asarray(np.clip(u, self.minimum, self.maximum))

    def _box(self, previous: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        lower = np.maximum(self.minimum, previous - self.max_move)
        upper = np.minimum(self.maximum, previous + self.max_move)
        # A previous profile outside the range: move towards the range as fast as allowed.
        upper = np.maximum(upper, lower)
        return lower, upper

    def _feasible(self, x: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
        # Reductions rather than masks: this runs once per Dykstra iteration.
        tol = self.tolerance * (1.0 + np.maximum.reduce(np.abs(x), initial=0.0))
        if np.maximum.reduce(lower - x, initial=-math.inf) > tol or np.maximum.reduce(
                x - upper, initial=-math.inf) > tol:
            return False
        return x.size < 3 or bool(np.maximum.reduce(np.abs(np.correlate(
            x, _STENCIL, 'valid'))) <= self.max_bending + tol)

    def _safety_step(self, target: np.ndarray, previous: np.ndarray, lower: np.ndarray,
                     upper: np.ndarray) -> np.ndarray:
        # Largest t in [0, 1] with previous + t (target - previous) inside every constraint.
        delta = target - previous
        t = 1.0
        if previous.size >= 3 and math.isfinite(self.max_bending):
            b0, db = bending(previous), bending(delta)
            with np.errstate(divide='ignore', invalid='ignore'):
                up = np.where(db > 0, (self.max_bending - b0) / db, np.inf)
                down = np.where(db < 0, (-self.max_bending - b0) / db, np.inf)
            t = min(t, float(np.min(np.minimum(up, down), initial=np.inf)))
        t = max(t, 0.0)
        return np.asarray(np.clip(previous + t * delta, lower, upper))

    def admits(self, requested: np.ndarray, previous: np.ndarray) -> bool:
        """
        Return True when ``requested`` already meets every limit, so it is realized unchanged.

        A quick test for the common sample where no limit binds (a few O(n) reductions, no
        projection); False sends the request to :meth:`report`. It is strict (no tolerance,
        a move within 1e-12 of ``max_move`` counts as binding, NaN is never admitted), so it
        admits only requests that :meth:`report` would also return as they are.
        """
        if requested.size == 0:
            return True
        if (self.minimum > -math.inf or self.maximum < math.inf) and not (
                requested.min() >= self.minimum and requested.max() <= self.maximum):
            return False
        if self.max_move < math.inf and not (np.maximum.reduce(np.abs(
                requested - previous)) <= self.max_move * (1.0 - 1e-12)):
            return False
        if requested.size >= 3 and self.max_bending < math.inf:
            return bool(np.maximum.reduce(np.abs(np.correlate(requested, _STENCIL, 'valid')))
                        <= self.max_bending)
        return bool(np.all(np.isfinite(requested)))

    def apply(self, requested: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """
        Return the realized actuator profile for a request.

        Parameters
        ----------
        requested : numpy.ndarray
            Wanted profile, shape (n,); must be finite.
        previous : numpy.ndarray
            Profile realized one sample before, shape (n,).

        Returns
        -------
        numpy.ndarray
            A profile inside every limit (when ``previous`` satisfies the bending limit),
            equal to ``requested`` when that already is.

        """
        return self.report(requested, previous).realized

    def report(self, requested: np.ndarray, previous: np.ndarray) -> LimitReport:
        """Return the realized profile with the masks of the limits that bound it."""
        requested = np.asarray(requested, dtype=float)
        previous = np.asarray(previous, dtype=float)
        if requested.shape != previous.shape or requested.ndim != 1:
            raise ValueError(f'requested shape {requested.shape} differs from previous '
                             f'{previous.shape}')
        lower, upper = self._box(previous)
        x = np.clip(requested, lower, upper)
        if x.size >= 3 and math.isfinite(self.max_bending) and not self._feasible(
                x, lower, upper):
            x = self._dykstra(requested, lower, upper)
            if not self._feasible(x, lower, upper):
                x = self._safety_step(x, previous, lower, upper)
        tol = 1e-12 * (1.0 + np.abs(requested))
        moved = np.abs(x - requested) > tol
        at_range = moved & ((x <= self.minimum + tol) | (x >= self.maximum - tol))
        at_move = moved & ~at_range & (np.abs(x - previous) >= self.max_move - tol)
        at_bending = moved & ~at_range & ~at_move
        return LimitReport(realized=x, at_range=at_range, at_move=at_move,
                           at_bending=at_bending)

    def _dykstra(self, requested: np.ndarray, lower: np.ndarray,
                 upper: np.ndarray) -> np.ndarray:
        x = requested.copy()
        box_increment = np.zeros_like(x)
        shifted = np.empty_like(x)
        # Bending group g (g = 1, 2, 3) holds the stencils centred on g, g + 3, ...: disjoint
        # triplets, a contiguous (k, 3) view of x from g - 1. Its Dykstra increment lives on
        # those triplets only, so it is kept as a (k, 3) array.
        groups = []
        for start in (1, 2, 3):
            count = len(range(start, x.size - 1, 3))
            groups.append((slice(start - 1, start - 1 + 3 * count), count,
                           np.zeros((count, 3))))
        scaled_stencil = _STENCIL / _STENCIL_NORM2
        limit = self.max_bending
        # maximum/minimum rather than np.clip: the same result at a third of the call overhead.
        for _ in range(self.iterations):
            np.add(x, box_increment, out=shifted)
            np.minimum(np.maximum(shifted, lower, out=x), upper, out=x)
            np.subtract(shifted, x, out=box_increment)
            for span, count, increment in groups:
                triplets = x[span].reshape(count, 3)  # a view: updated in place
                triplets += increment
                curve = triplets @ _STENCIL
                excess = curve - np.minimum(np.maximum(curve, -limit), limit)
                np.multiply.outer(excess, scaled_stencil, out=increment)
                triplets -= increment
            if self._feasible(x, lower, upper):
                break
        return np.asarray(np.clip(x, lower, upper))
