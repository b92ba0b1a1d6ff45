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
||x - r||^2 + rho ||D2 x||^2, one banded solve. :meth:`ActuatorLimits.admits` is the quick
test for the common case that no limit binds. Used by both the plant (what the actuators can
really do) and the controllers.
"""

from dataclasses import dataclass
import math
from typing import List, Optional, Tuple

import numpy as np

__all__ = ['ActuatorLimits', 'bending', 'first_difference', 'LimitReport']

_STENCIL = np.array([1.0, -2.0, 1.0])  # the second difference
_STENCIL_NORM2 = 6.0  # ||(1, -2, 1)||^2
_PAIR = np.array([-1.0, 1.0])  # the first difference
_PAIR_NORM2 = 2.0  # ||(-1, 1)||^2


def bending(u: np.ndarray) -> np.ndarray:
    """Return the second difference u_{j-1} - 2 u_j + u_{j+1} (interior j), shape (n-2,)."""
    u = np.asarray(u, dtype=float)
    return np.asarray(u[:-2] - 2.0 * u[1:-1] + u[2:])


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
    max_bend1 : float
        Largest |first difference| between neighbours (> 0).
    average_min, average_max : float
        Band for the mean of the profile (equal values hold the mean at that value).
    picketing_weight : float
        rho >= 0 of the optional picketing penalty rho ||D2 u||^2 (0: none).
    margin : float
        Dykstra aims this much (relative) inside the bend and average limits.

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
        return np.asarray(np.clip(u, self.minimum, self.maximum))

    def box(self, previous: np.ndarray,
            held: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
        """Return (lower, upper) per zone of range, move and held zones given ``previous``."""
        return self._box(np.asarray(previous, dtype=float), held)

    def _box(self, previous: np.ndarray,
             held: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
        lower = np.maximum(self.minimum, previous - self.max_move)
        upper = np.minimum(self.maximum, previous + self.max_move)
        # A previous profile outside the range: move towards the range as fast as allowed.
        upper = np.maximum(upper, lower)
        if held is not None:
            lower = np.where(held, previous, lower)
            upper = np.where(held, previous, upper)
        return lower, upper

    def _feasible(self, x: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
        # Reductions rather than masks: this runs once per Dykstra iteration.
        tol = self.tolerance * (1.0 + np.maximum.reduce(np.abs(x), initial=0.0))
        if np.maximum.reduce(lower - x, initial=-math.inf) > tol or np.maximum.reduce(
                x - upper, initial=-math.inf) > tol:
            return False
        if self._has_average and not (self.average_min - tol <= np.mean(x)
                                      <= self.average_max + tol):
            return False
        if x.size >= 2 and self.max_bend1 < math.inf and np.maximum.reduce(
                np.abs(np.diff(x))) > self.max_bend1 + tol:
            return False
        return x.size < 3 or bool(np.maximum.reduce(np.abs(np.correlate(
            x, _STENCIL, 'valid'))) <= self.max_bending + tol)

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
        return np.asarray(np.clip(previous + t * delta, lower, upper))

    def admits(self, requested: np.ndarray, previous: np.ndarray,
               held: Optional[np.ndarray] = None) -> bool:
        """
        Return True when ``requested`` already meets every limit, so it is realized unchanged.

        A quick test for the common sample where no limit binds (a few O(n) reductions, no
        projection); False sends the request to :meth:`report`. It is strict (no tolerance,
        a move within 1e-12 of ``max_move`` counts as binding, NaN is never admitted), so it
        admits only requests that :meth:`report` would also return as they are. With a
        picketing penalty nothing is admitted (the request is always smoothed).
        """
        if requested.size == 0:
            return True
        if self.picketing_weight > 0:
            return False
        if held is not None and np.any(held) and not np.array_equal(
                requested[held], previous[held]):
            return False
        if (self.minimum > -math.inf or self.maximum < math.inf) and not (
                requested.min() >= self.minimum and requested.max() <= self.maximum):
            return False
        if self.max_move < math.inf and not (np.maximum.reduce(np.abs(
                requested - previous)) <= self.max_move * (1.0 - 1e-12)):
            return False
        if self._has_average and not (self.average_min <= np.mean(requested)
                                      <= self.average_max):
            return False
        if requested.size >= 2 and self.max_bend1 < math.inf and not (np.maximum.reduce(
                np.abs(np.diff(requested))) <= self.max_bend1):
            return False
        if requested.size >= 3 and self.max_bending < math.inf:
            return bool(np.maximum.reduce(np.abs(np.correlate(requested, _STENCIL, 'valid')))
                        <= self.max_bending)
        return bool(np.all(np.isfinite(requested)))

    def smooth(self, requested: np.ndarray) -> np.ndarray:
        """
        Return argmin ||x - r||^2 + rho ||D2 x||^2 (the picketing penalty), or r if rho = 0.

        (I + rho D2^T D2) x = r is pentadiagonal and positive definite: one O(n) banded solve.
        """
        n, rho = requested.size, self.picketing_weight
        if rho == 0.0 or n < 3:
            return requested
        from scipy.linalg import solveh_banded  # only with picketing: the plant needs no scipy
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
        return np.asarray(solveh_banded(bands, requested))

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

    def _inner_average(self) -> Tuple[float, float]:
        # The average band a relative margin inside (as it is when one side is infinite).
        centre = 0.5 * (self.average_min + self.average_max)
        half = 0.5 * (self.average_max - self.average_min)
        if math.isfinite(centre) and math.isfinite(half):
            keep = 1.0 - self.margin
            return centre - keep * half, centre + keep * half
        return self.average_min, self.average_max

    @staticmethod
    def _groups(n: int, starts: Tuple[int, ...], width: int,
                step: int) -> List[Tuple[slice, int, np.ndarray]]:
        # Disjoint stencils of ``width`` zones: a contiguous (count, width) view of x each.
        groups = []
        for start in starts:
            count = len(range(start, n - width + 1, step))
            if count:
                groups.append((slice(start, start + width * count), count,
                               np.zeros((count, width))))
        return groups

    def _dykstra(self, requested: np.ndarray, lower: np.ndarray,
                 upper: np.ndarray) -> np.ndarray:
        x = requested.copy()
        box_increment = np.zeros_like(x)
        shifted = np.empty_like(x)
        keep = 1.0 - self.margin
        # Slab families: (groups of disjoint stencils, the stencil / its norm^2, the limit).
        # Bending group g (g = 1, 2, 3) holds the stencils centred on g, g + 3, ...; the
        # first-difference groups the pairs from 0 and from 1. Each group's Dykstra increment
        # lives on its stencils only, kept as a (count, width) array.
        families = []
        if math.isfinite(self.max_bending):
            families.append((self._groups(x.size, (0, 1, 2), 3, 3), _STENCIL / _STENCIL_NORM2,
                             _STENCIL, keep * self.max_bending))
        if math.isfinite(self.max_bend1):
            families.append((self._groups(x.size, (0, 1), 2, 2), _PAIR / _PAIR_NORM2, _PAIR,
                             keep * self.max_bend1))
        average_low, average_high = self._inner_average()
        average_increment = 0.0
        # maximum/minimum rather than np.clip: the same result at a third of the call overhead.
        for _ in range(self.iterations):
            np.add(x, box_increment, out=shifted)
            np.minimum(np.maximum(shifted, lower, out=x), upper, out=x)
            np.subtract(shifted, x, out=box_increment)
            for groups, scaled, stencil, limit in families:
                for span, count, increment in groups:
                    cells = x[span].reshape(count, stencil.size)  # a view: updated in place
                    cells += increment
                    curve = cells @ stencil
                    excess = curve - np.minimum(np.maximum(curve, -limit), limit)
                    np.multiply.outer(excess, scaled, out=increment)
                    cells -= increment
            if self._has_average:
                x += average_increment
                mean = float(np.mean(x))
                average_increment = mean - min(max(mean, average_low), average_high)
                x -= average_increment
            if self._feasible(x, lower, upper):
                break
        return np.asarray(np.clip(x, lower, upper))
