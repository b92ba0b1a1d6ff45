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
Used by both the plant (what the actuators can really do) and the controller.
"""

from dataclasses import dataclass
import math
from typing import Callable, List, Tuple

import numpy as np

__all__ = ['ActuatorLimits', 'bending', 'LimitReport']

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

    def _project_bending_group(self, x: np.ndarray, start: int) -> np.ndarray:
        # Stencils centred on start, start+3, ... touch disjoint triplets: exact projection.
        centres = np.arange(start, x.size - 1, 3)
        centres = centres[centres >= 1]
        if centres.size == 0:
            return x
        curve = x[centres - 1] - 2.0 * x[centres] + x[centres + 1]
        excess = (curve - np.clip(curve, -self.max_bending, self.max_bending)) / _STENCIL_NORM2
        y = x.copy()
        y[centres - 1] -= excess
        y[centres] += 2.0 * excess
        y[centres + 1] -= excess
        return y

    def _feasible(self, x: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
        tol = self.tolerance * (1.0 + np.max(np.abs(x), initial=0.0))
        if np.any(x < lower - tol) or np.any(x > upper + tol):
            return False
        return x.size < 3 or bool(np.all(np.abs(bending(x)) <= self.max_bending + tol))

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
        projections: List[Callable[[np.ndarray], np.ndarray]] = [
            lambda v: np.clip(v, lower, upper),
            lambda v: self._project_bending_group(v, 1),
            lambda v: self._project_bending_group(v, 2),
            lambda v: self._project_bending_group(v, 3)]
        x = requested.copy()
        increments = [np.zeros_like(x) for _ in projections]
        for _ in range(self.iterations):
            for i, project in enumerate(projections):
                y = project(x + increments[i])
                increments[i] = x + increments[i] - y
                x = y
            if self._feasible(x, lower, upper):
                break
        return np.asarray(np.clip(x, lower, upper))
