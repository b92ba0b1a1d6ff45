"""
Actuator constraints of a CD array: the industrial constraint set (seed section 4.4).

The constraint set for the next actuator profile u, given the previous one u_prev, is

    minimum <= u_j <= maximum,  |u_j - u_prev,j| <= max_move,
    |u_{j+1} - u_j| <= max_bend1  (first-order bend limit, neighbour differences),
    |u_{j-1} - 2 u_j + u_{j+1}| <= max_bending  (second-order bend limit, interior j),
    average_min <= mean(u) <= average_max  (the average held at a value or in a band),
    u_j = u_prev,j  for zones held off control.

:meth:`ActuatorLimits.apply` returns the Euclidean projection of the request onto that set,
computed exactly: when the constraints that bound the previous projection still bound this one,
one dense solve of their normal equations, checked against every KKT condition; otherwise the
dual active set of :mod:`cd_core.projection` (one banded O(n) solve per step, warm-started from
the previous active set) for at most ``iterations`` steps, then daqp on the same QP. All are
exact to ``tolerance`` (1e-9 relative). If none succeeds (the set is empty: a previous profile
that a fault left outside the bend limits) the report says so (``exact`` False, ``method``
'failed') and the profile is a safe step that moves from u_prev towards the request only as
far as every constraint allows, so no bend limit gets worse than u_prev had it;
:attr:`ActuatorLimits.stats` counts projections, daqp solves and failures. An optional
picketing penalty
(``picketing_weight`` rho) first replaces the request r by the minimizer of
||x - r||^2 + rho ||D2 x||^2, one banded solve. :meth:`ActuatorLimits.admits` is the quick
test for the common case that no limit binds. Used by both the plant (what the actuators can
really do) and the controllers.
"""

from dataclasses import dataclass, field
import math
from typing import Callable, Dict, Optional, Tuple

from cd_core.limit_report import LimitReport
from cd_core.polytope import feasible, Polytope
from cd_core.projection import ActiveSet, project
import numpy as np

__all__ = ['ActuatorLimits', 'bending', 'first_difference', 'LimitReport', 'ProjectionStats']

_STENCIL = np.array([1.0, -2.0, 1.0])  # the second difference


def bending(u: np.ndarray) -> np.ndarray:
    """Return the second difference u_{j-1} - 2 u_j + u_{j+1} (interior j), shape (n-2,)."""
    u = np.asarray(u, dtype=float)
    return np.asarray(u[:-2] - 2.0 * u[1:-1] + u[2:])


def first_difference(u: np.ndarray) -> np.ndarray:
    """Return the neighbour differences u_{j+1} - u_j, shape (n-1,)."""
    return np.diff(np.asarray(u, dtype=float))


@dataclass
class ProjectionStats:
    """
    Counts of the projections one :class:`ActuatorLimits` ran, and its warm start.

    Attributes
    ----------
    projections : int
        Requests that needed a projection (some limit beyond the box bound).
    by_daqp : int
        Projections the active-set steps did not finish within ``iterations``: daqp solved them
        (still exact).
    failed : int
        Projections neither finished (``exact`` False): a safe step was returned instead.
    active : ActiveSet or None
        The last active set, the warm start of the next projection.
    refused_by : str
        The limit that refused the last request :meth:`ActuatorLimits.admits` refused
        ('range', 'move', 'average', 'bend1' or 'bending'; '' before any), tested first next.

    """

    projections: int = 0
    by_daqp: int = 0
    failed: int = 0
    active: Optional[ActiveSet] = None
    refused_by: str = ''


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
        Active-set steps (linear solves) of one projection, after the warm start's one solve
        failed, before daqp takes over. 0 (the default) picks none below 200 actuators and
        2 (n / 130)^2 steps, at most 200, from there: about as long as daqp takes (dense: 0.1-
        0.2 ms at n = 130, 7 ms at 1,000 with few active rows) at ~0.1 ms per step.
    tolerance : float
        Relative feasibility and multiplier-sign tolerance of the projection (times 1 + max |x|).
    max_bend1 : float
        Largest |first difference| between neighbours (> 0).
    average_min, average_max : float
        Band for the mean of the profile (equal values hold the mean at that value).
    picketing_weight : float
        rho >= 0 of the optional picketing penalty rho ||D2 u||^2 (0: none).
    stats : ProjectionStats
        Counters and the warm start (mutable; not part of equality or hashing).

    """

    minimum: float = -math.inf
    maximum: float = math.inf
    max_move: float = math.inf
    max_bending: float = math.inf
    iterations: int = 0
    tolerance: float = 1e-9
    max_bend1: float = math.inf
    average_min: float = -math.inf
    average_max: float = math.inf
    picketing_weight: float = 0.0
    stats: ProjectionStats = field(default_factory=ProjectionStats, init=False, compare=False,
                                   repr=False)
    _tests: Dict[str, '_Meets'] = field(default_factory=dict, init=False, compare=False,
                                        repr=False)

    def __post_init__(self) -> None:
        # The quick tests of the limits that limit anything, fixed with the (frozen) fields:
        # a sample without limits then pays no call per absent limit.
        limited = {'range': self.minimum > -math.inf or self.maximum < math.inf,
                   'move': self.max_move < math.inf, 'average': self._has_average,
                   'bend1': self.max_bend1 < math.inf, 'bending': self.max_bending < math.inf}
        object.__setattr__(self, '_tests', {name: meets for name, meets in _MEETS.items()
                                            if limited[name]})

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
        return feasible(x, lower, upper, self.tolerance, self.max_bend1, self.max_bending,
                        self.average_min, self.average_max)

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
        picketing penalty nothing is admitted (the request is always smoothed). The limit that
        refused the last request is tested first (a limit that binds mostly binds again), so a
        refusal costs one test; the order changes no answer.
        """
        if requested.size == 0:
            return True
        if self.picketing_weight > 0:
            return False
        if held is not None and np.any(held) and not np.array_equal(
                requested[held], previous[held]):
            return False
        tests = self._tests
        if tests:
            stats = self.stats
            first = tests.get(stats.refused_by) if stats.refused_by else None
            if first is not None and not first(self, requested, previous):
                return False
            for name, meets in tests.items():
                if meets is not first and not meets(self, requested, previous):
                    stats.refused_by = name
                    return False
        # The bending test passes only for finite values; without it NaN is refused here.
        return requested.size >= 3 and self.max_bending < math.inf or bool(
            np.all(np.isfinite(requested)))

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
        poly = Polytope(lower, upper, self.max_bend1, self.max_bending, self.average_min,
                        self.average_max)
        warm = self.stats.active
        if warm is not None and warm.cache is not None:
            # A limit bound the last sample: most likely the same ones bind now (one solve).
            x = warm.cache.kkt_point(wanted, poly, lower == upper, self.tolerance)
            if x is not None:
                self.stats.projections += 1
                return LimitReport(x, exact=True, method='active_set', requested=requested,
                                   previous=previous, limits=self)
        x = np.clip(wanted, lower, upper)
        exact, method = True, 'none'
        if not self._feasible(x, lower, upper):
            x, exact, method = self._project(wanted, previous, poly)
        return LimitReport(x, exact=exact, method=method, requested=requested,
                           previous=previous, limits=self)

    def _project(self, wanted: np.ndarray, previous: np.ndarray,
                 poly: Polytope) -> Tuple[np.ndarray, bool, str]:
        stats = self.stats
        lower, upper = poly.lower, poly.upper
        steps = self.iterations
        if steps == 0:  # about as long as daqp would take (see ``iterations``)
            steps = 0 if wanted.size < 200 else min(200, round(2.0 * (wanted.size / 130) ** 2))
        result = project(wanted, poly, stats.active, steps, self.tolerance, fast=False)
        stats.projections += 1
        stats.by_daqp += result.method == 'daqp'
        x = result.x
        # The active-set result is checked inside (KKT); daqp's is checked here.
        if result.exact and (result.method == 'active_set' or self._feasible(x, lower, upper)):
            stats.active = result.active
            return x, True, result.method
        stats.failed += 1
        stats.active = None
        return self._safety_step(x, previous, lower, upper), False, 'failed'


# The tests of ActuatorLimits.admits, one per limit: True when the request meets that limit.
def _meets_range(limits: ActuatorLimits, requested: np.ndarray, previous: np.ndarray) -> bool:
    return not (limits.minimum > -math.inf or limits.maximum < math.inf) or bool(
        requested.min() >= limits.minimum and requested.max() <= limits.maximum)


def _meets_move(limits: ActuatorLimits, requested: np.ndarray, previous: np.ndarray) -> bool:
    return not limits.max_move < math.inf or bool(np.maximum.reduce(np.abs(
        requested - previous)) <= limits.max_move * (1.0 - 1e-12))


def _meets_average(limits: ActuatorLimits, requested: np.ndarray,
                   previous: np.ndarray) -> bool:
    return not limits._has_average or bool(limits.average_min <= np.mean(requested)
                                           <= limits.average_max)


def _meets_bend1(limits: ActuatorLimits, requested: np.ndarray, previous: np.ndarray) -> bool:
    return requested.size < 2 or not limits.max_bend1 < math.inf or bool(np.maximum.reduce(
        np.abs(np.diff(requested))) <= limits.max_bend1)


def _meets_bending(limits: ActuatorLimits, requested: np.ndarray,
                   previous: np.ndarray) -> bool:
    return requested.size < 3 or not limits.max_bending < math.inf or bool(np.maximum.reduce(
        np.abs(np.correlate(requested, _STENCIL, 'valid'))) <= limits.max_bending)


_Meets = Callable[[ActuatorLimits, np.ndarray, np.ndarray], bool]
_MEETS: Dict[str, _Meets] = {
    'range': _meets_range, 'move': _meets_move, 'average': _meets_average,
    'bend1': _meets_bend1, 'bending': _meets_bending}
