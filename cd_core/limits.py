"""
Actuator constraints of a CD array: the industrial constraint set (seed section 4.4).

The constraint set for the next actuator profile u, given the previous one u_prev, is

    minimum <= u_j <= maximum,  |u_j - u_prev,j| <= max_move,
    |u_{j+1} - u_j| <= max_bend1  (first-order bend limit, neighbour differences),
    |u_{j-1} - 2 u_j + u_{j+1}| <= max_bending  (second-order bend limit, interior j),
    average_min <= mean(u) <= average_max  (the average held at a value or in a band),
    u_j = u_prev,j  for zones held off control.

:meth:`ActuatorLimits.apply` returns a point of that set close to the request: Dykstra's
alternating projections onto sets whose projections are closed-form (the box of range, move
and held zones; the second-difference slabs split into three groups j = 1, 2, 0 mod 3 and the
first-difference slabs into two groups of disjoint pairs, so the stencils of a group do not
overlap; the average slab, a shift of every zone), followed by an exact safety step that moves
from u_prev towards the Dykstra point only as far as every constraint allows. Each iteration is
O(n), so 1,000 actuators cost a few tens of microseconds per iteration; the result is always
feasible when u_prev is (otherwise no bend limit gets worse than u_prev had it). Dykstra aims
a relative ``margin`` (1e-5) inside the bend and average limits, so that its last iterate is
feasible: an infeasible one would make the safety step stop the whole profile. An optional
picketing penalty (``picketing_weight`` rho) first replaces the request r by the minimizer of
||x - r||^2 + rho ||D2 x||^2, one banded solve.
Used by both the plant (what the actuators can really do) and the controllers.
"""

from dataclasses import dataclass, replace
import math
from typing import Optional

import numpy as np
from scipy.linalg import solveh_banded

__all__ = ['ActuatorLimits', 'bending', 'first_difference', 'LimitReport']

_STENCIL_NORM2 = 6.0  # ||(1, -2, 1)||^2
_PAIR_NORM2 = 2.0  # ||(-1, 1)||^2


def bending(u: np.ndarray) -> np.ndarray:
    """Return the second difference u_{j-1} - 2 u_j + u_{j+1} (interior j), shape (n-2,)."""
    u = np.asarray(u, dtype=float)
    return u[:-2] - 2.0 * u[1:-1] + u[2:]


def first_difference(u: np.ndarray) -> np.ndarray:
    """Return the neighbour differences u_{j+1} - u_j, shape (n-1,)."""
    return np.diff(np.asarray(u, dtype=float))


@dataclass(frozen=True)
class LimitReport:
    """What the limits did to one request: the realized profile and which limits bound it."""

    realized: np.ndarray
    at_range: np.ndarray
    at_move: np.ndarray
    at_bending: np.ndarray
    at_average: bool = False

    @property
    def saturated(self) -> np.ndarray:
        """Return a mask of the actuators held by any limit."""
        return self.at_range | self.at_move | self.at_bending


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
    max_bend1 : float
        Largest |first difference| between neighbours (> 0).
    average_min, average_max : float
        Band for the mean of the profile (equal values hold the mean at that value).
    picketing_weight : float
        rho >= 0 of the optional picketing penalty rho ||D2 u||^2 (0: none).

    """

    minimum: float = -math.inf
    maximum: float = math.inf
    max_move: float = math.inf
    max_bending: float = math.inf
    iterations: int = 50
    tolerance: float = 1e-9
    max_bend1: float = math.inf
    average_min: float = -math.inf
    average_max: float = math.inf
    picketing_weight: float = 0.0
    #: Dykstra aims at bend and average limits this much (relative) inside the real ones, so
    #: that its last iterate is feasible and the safety step is rarely needed.
    margin: float = 1e-5

    def validate(self) -> None:
        """Raise ValueError, saying why, unless the limits describe a non-empty set."""
        values = (self.minimum, self.maximum, self.max_move, self.max_bending, self.max_bend1,
                  self.average_min, self.average_max, self.picketing_weight)
        if any(math.isnan(v) for v in values):
            raise ValueError('actuator limits must not be NaN')
        if not self.minimum <= self.maximum:
            raise ValueError(f'actuator minimum {self.minimum} exceeds maximum {self.maximum}')
        if not (self.max_move > 0 and self.max_bending > 0 and self.max_bend1 > 0):
            raise ValueError('max_move, max_bending and max_bend1 must be positive')
        if not self.average_min <= self.average_max:
            raise ValueError(f'average_min {self.average_min} exceeds average_max '
                             f'{self.average_max}')
        if self.average_max < self.minimum or self.average_min > self.maximum:
            raise ValueError(f'the average band [{self.average_min}, {self.average_max}] lies '
                             f'outside the range [{self.minimum}, {self.maximum}]')
        if not (0.0 <= self.picketing_weight < math.inf):
            raise ValueError('picketing_weight must be finite and >= 0')

    @property
    def _has_average(self) -> bool:
        return math.isfinite(self.average_min) or math.isfinite(self.average_max)

    def clip_range(self, u: np.ndarray) -> np.ndarray:
        """Return u clipped to [minimum, maximum]."""
        return np.clip(u, self.minimum, self.maximum)

    def box(self, previous: np.ndarray, held: Optional[np.ndarray] = None) -> tuple:
        """Return (lower, upper) per zone of range, move and held zones given ``previous``."""
        return self._box(np.asarray(previous, dtype=float), held)

    def _box(self, previous: np.ndarray, held: Optional[np.ndarray] = None) -> tuple:
        lower = np.maximum(self.minimum, previous - self.max_move)
        upper = np.minimum(self.maximum, previous + self.max_move)
        # A previous profile outside the range: move towards the range as fast as allowed.
        upper = np.maximum(upper, lower)
        if held is not None:
            lower = np.where(held, previous, lower)
            upper = np.where(held, previous, upper)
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

    def _project_bend1_group(self, x: np.ndarray, start: int) -> np.ndarray:
        # Pairs (start, start+1), (start+2, start+3), ... are disjoint: exact projection.
        left = np.arange(start, x.size - 1, 2)
        diff = x[left + 1] - x[left]
        excess = (diff - np.clip(diff, -self.max_bend1, self.max_bend1)) / _PAIR_NORM2
        y = x.copy()
        y[left] += excess
        y[left + 1] -= excess
        return y

    def _project_average(self, x: np.ndarray) -> np.ndarray:
        mean = float(np.mean(x))
        return x + (min(max(mean, self.average_min), self.average_max) - mean)

    def _feasible(self, x: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
        tol = self.tolerance * (1.0 + np.max(np.abs(x), initial=0.0))
        if np.any(x < lower - tol) or np.any(x > upper + tol):
            return False
        if self._has_average and not (self.average_min - tol <= np.mean(x)
                                      <= self.average_max + tol):
            return False
        if x.size >= 2 and not np.all(np.abs(first_difference(x)) <= self.max_bend1 + tol):
            return False
        return x.size < 3 or bool(np.all(np.abs(bending(x)) <= self.max_bending + tol))

    @staticmethod
    def _largest_step(value: np.ndarray, rate: np.ndarray, limit: float) -> float:
        # Largest t >= 0 with |value + t rate| <= limit for every entry; an entry already
        # beyond the limit (a previous profile a fault left infeasible) may not get worse.
        limit = np.maximum(limit, np.abs(value))
        with np.errstate(divide='ignore', invalid='ignore'):
            up = np.where(rate > 0, (limit - value) / rate, np.inf)
            down = np.where(rate < 0, (-limit - value) / rate, np.inf)
        return float(np.min(np.minimum(up, down), initial=np.inf))

    def _safety_step(self, target: np.ndarray, previous: np.ndarray, lower: np.ndarray,
                     upper: np.ndarray) -> np.ndarray:
        # Largest t in [0, 1] with previous + t (target - previous) inside every constraint.
        delta = target - previous
        t = 1.0
        if previous.size >= 3 and math.isfinite(self.max_bending):
            t = min(t, self._largest_step(bending(previous), bending(delta), self.max_bending))
        if previous.size >= 2 and math.isfinite(self.max_bend1):
            t = min(t, self._largest_step(first_difference(previous), first_difference(delta),
                                          self.max_bend1))
        if self._has_average:
            mean_prev, mean_delta = float(np.mean(previous)), float(np.mean(delta))
            if mean_delta > 0 and math.isfinite(self.average_max):
                t = min(t, (self.average_max - mean_prev) / mean_delta)
            elif mean_delta < 0 and math.isfinite(self.average_min):
                t = min(t, (self.average_min - mean_prev) / mean_delta)
        t = max(t, 0.0)
        return np.clip(previous + t * delta, lower, upper)

    def smooth(self, requested: np.ndarray) -> np.ndarray:
        """
        Return argmin ||x - r||^2 + rho ||D2 x||^2 (the picketing penalty), or r if rho = 0.

        (I + rho D2^T D2) x = r is pentadiagonal and positive definite: one O(n) banded solve.
        """
        n, rho = requested.size, self.picketing_weight
        if rho == 0.0 or n < 3:
            return requested
        # Upper banded form of D2^T D2 (rows (1, -2, 1) of D2 summed where they overlap).
        bands = np.zeros((3, n))
        bands[2, :-2] += 1.0
        bands[2, 1:-1] += 4.0
        bands[2, 2:] += 1.0
        bands[1, 1:-1] -= 2.0
        bands[1, 2:] -= 2.0
        bands[0, 2:] = 1.0
        bands *= rho
        bands[2] += 1.0
        return solveh_banded(bands, requested)

    def apply(self, requested: np.ndarray, previous: np.ndarray,
              held: Optional[np.ndarray] = None) -> np.ndarray:
        """
        Return the realized actuator profile for a request.

        Parameters
        ----------
        requested : numpy.ndarray
            Wanted profile, shape (n,); must be finite.
        previous : numpy.ndarray
            Profile realized one sample before, shape (n,).
        held : numpy.ndarray, optional
            Boolean mask (n,) of zones that must stay at ``previous`` (off control).

        Returns
        -------
        numpy.ndarray
            A profile inside every limit (when ``previous`` satisfies the bend and average
            limits), equal to ``requested`` when that already is (and rho = 0).

        """
        return self.report(requested, previous, held).realized

    def report(self, requested: np.ndarray, previous: np.ndarray,
               held: Optional[np.ndarray] = None) -> LimitReport:
        """Return the realized profile with the masks of the limits that bound it."""
        requested = np.asarray(requested, dtype=float)
        previous = np.asarray(previous, dtype=float)
        if requested.shape != previous.shape or requested.ndim != 1:
            raise ValueError(f'requested shape {requested.shape} differs from previous '
                             f'{previous.shape}')
        if held is not None:
            held = np.asarray(held, dtype=bool)
            if held.shape != previous.shape:
                raise ValueError(f'held mask shape {held.shape} differs from {previous.shape}')
        lower, upper = self._box(previous, held)
        wanted = self.smooth(requested)
        x = np.clip(wanted, lower, upper)
        if not self._feasible(x, lower, upper):
            x = self._dykstra(wanted, lower, upper)
            if not self._feasible(x, lower, upper):
                x = self._safety_step(x, previous, lower, upper)
        return self._classify(requested, previous, x)

    def _classify(self, requested: np.ndarray, previous: np.ndarray,
                  x: np.ndarray) -> LimitReport:
        tol = 1e-12 * (1.0 + np.abs(requested))
        moved = np.abs(x - requested) > tol
        at_range = moved & ((x <= self.minimum + tol) | (x >= self.maximum - tol))
        at_move = moved & ~at_range & (np.abs(x - previous) >= self.max_move - tol)
        at_bending = moved & ~at_range & ~at_move
        mean = float(np.mean(x)) if x.size else 0.0
        band_tol = 1e-9 * (1.0 + abs(mean))
        at_average = bool(self._has_average and np.any(moved) and (
            mean <= self.average_min + band_tol or mean >= self.average_max - band_tol))
        return LimitReport(realized=x, at_range=at_range, at_move=at_move,
                           at_bending=at_bending, at_average=at_average)

    def _projections(self, lower: np.ndarray, upper: np.ndarray) -> list:
        inner = self._shrunk()
        projections = [lambda v: np.clip(v, lower, upper)]
        if math.isfinite(self.max_bending):
            projections += [lambda v, s=s: inner._project_bending_group(v, s) for s in (1, 2, 3)]
        if math.isfinite(self.max_bend1):
            projections += [lambda v, s=s: inner._project_bend1_group(v, s) for s in (0, 1)]
        if self._has_average:
            projections.append(inner._project_average)
        return projections

    def _shrunk(self) -> 'ActuatorLimits':
        # The bend limits and the average band, each a relative margin inside.
        keep = 1.0 - self.margin
        centre = 0.5 * (self.average_min + self.average_max)
        half = 0.5 * (self.average_max - self.average_min)
        if math.isfinite(centre) and math.isfinite(half):
            average = (centre - keep * half, centre + keep * half)
        else:
            average = (self.average_min, self.average_max)
        return replace(self, max_bending=keep * self.max_bending, max_bend1=keep * self.max_bend1,
                       average_min=average[0], average_max=average[1])

    def _dykstra(self, requested: np.ndarray, lower: np.ndarray,
                 upper: np.ndarray) -> np.ndarray:
        projections = self._projections(lower, upper)
        x = requested.copy()
        increments = [np.zeros_like(x) for _ in projections]
        for _ in range(self.iterations):
            for i, project in enumerate(projections):
                y = project(x + increments[i])
                increments[i] = x + increments[i] - y
                x = y
            if self._feasible(x, lower, upper):
                break
        return np.clip(x, lower, upper)
