"""
Actuator constraints of one or several CD beams: the industrial constraint set (seed 4.4).

The actuator vector u stacks the zones of B beams (sizes n_1, ..., n_B; one beam: B = 1). The
constraint set for the next profile u, given the previous one u_prev, is

    lower_j <= u_j <= upper_j,   |u_j - u_prev,j| <= max_move_j,   u_j = u_prev,j (held zones),
    |u_{j+1} - u_j| <= max_bend1_b        (first-order bend, neighbours inside beam b),
    |u_{j-1} - 2 u_j + u_{j+1}| <= max_bending_b   (second-order bend, inside beam b),
    average_min_b <= mean(u_b) <= average_max_b    (the average of beam b in a band),

with per-zone range and move (scalars apply to every zone) and per-beam bend and average limits
(a scalar applies to every beam) that never couple the last zone of one beam with the first of
the next. Range, move and held zones are a box (:meth:`ActuatorLimits.box`); the bend and
average limits are rows A u (:meth:`ActuatorLimits.rows`). An optional picketing penalty
(``picketing_weight`` rho) first replaces the request r by argmin ||x - r||^2 + rho ||D2 x||^2.

:meth:`ActuatorLimits.report` is the Euclidean projection onto the set (a QP of
:mod:`cd_core.limit_projection`; one not solved raises :class:`cd_core.qp.QpError`, counted);
the plant's :meth:`ActuatorLimits.apply` takes :meth:`ActuatorLimits.safe_step` on an empty set.
:meth:`ActuatorLimits.admits` is the quick test that no limit binds (:mod:`cd_core.limit_checks`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any, Callable, Dict, Optional, Sequence, Tuple, TYPE_CHECKING, Union

from cd_core.limit_checks import admit_tests, LimitReport
import numpy as np

if TYPE_CHECKING:  # scipy and the solvers load on first use: a node's start stays light
    from cd_core.limit_projection import LimitProjection
    from scipy import sparse

__all__ = ['ActuatorLimits', 'bending', 'block_differences', 'first_difference',
           'LimitReport', 'ProjectionStats']

Zones = Union[float, np.ndarray]  # one value for every zone, or one per zone
Beams = Union[float, Tuple[float, ...]]  # one value for every beam, or one per beam


def bending(u: np.ndarray) -> np.ndarray:
    """Return the second difference u_{j-1} - 2 u_j + u_{j+1} (interior j), shape (n-2,)."""
    u = np.asarray(u, dtype=float)
    return np.asarray(u[:-2] - 2.0 * u[1:-1] + u[2:])


def first_difference(u: np.ndarray) -> np.ndarray:
    """Return the neighbour differences u_{j+1} - u_j, shape (n-1,)."""
    return np.diff(np.asarray(u, dtype=float))


def _difference(n: int, order: int) -> sparse.csr_matrix:
    from scipy import sparse
    if n <= order:
        return sparse.csr_matrix((0, n))
    stencil = [[-1.0, 1.0], [1.0, -2.0, 1.0]][order - 1]
    return sparse.diags([np.full(n - order, c) for c in stencil], list(range(order + 1)),
                        (n - order, n)).tocsr()


def block_differences(sizes: Sequence[int], order: int = 2) -> sparse.csr_matrix:
    """Return blockdiag(D_1, ..., D_B): first (order 1) or second differences inside each beam."""
    from scipy import sparse
    return sparse.block_diag([_difference(int(n), order) for n in sizes], format='csr')


@dataclass
class ProjectionStats:
    """
    Counts of the projections one :class:`ActuatorLimits` ran.

    Attributes
    ----------
    projections : int
        Requests that needed a QP (some limit beyond the box bound).
    failed : int
        QPs not solved (:class:`cd_core.qp.QpError`).

    """

    projections: int = 0
    failed: int = 0


@dataclass(frozen=True, eq=False)
class ActuatorLimits:
    """
    Limits on a stacked actuator profile, in the actuators' units (mils, %, ...).

    Attributes
    ----------
    lower, upper : float or numpy.ndarray
        Range of every zone, or of each zone (n,) (+-inf: unbounded).
    max_move : float or numpy.ndarray
        Largest change per sample of every (or each) zone, > 0 (inf: none).
    sizes : tuple of int, optional
        Zones of each beam in stacking order (they sum to n); None: one beam of any size.
    max_bend1, max_bending : float or tuple of float
        Largest |first| and |second| difference inside every (or each) beam, > 0.
    average_min, average_max : float or tuple of float
        Band of the mean of every (or each) beam (equal values hold the mean there).
    picketing_weight : float
        rho >= 0 of the optional picketing penalty rho ||D2 u||^2 (0: none).
    stats : ProjectionStats
        Counters (mutable; not part of the constructor).

    """

    lower: Zones = -math.inf
    upper: Zones = math.inf
    max_move: Zones = math.inf
    sizes: Optional[Tuple[int, ...]] = None
    max_bend1: Beams = math.inf
    max_bending: Beams = math.inf
    average_min: Beams = -math.inf
    average_max: Beams = math.inf
    picketing_weight: float = 0.0
    stats: ProjectionStats = field(default_factory=ProjectionStats, init=False, repr=False)
    _cache: Dict[Any, Any] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ('lower', 'upper', 'max_move'):
            value = getattr(self, name)
            object.__setattr__(self, name, float(value) if np.ndim(value) == 0
                               else np.array(value, dtype=float))
        for name in ('max_bend1', 'max_bending', 'average_min', 'average_max'):
            value = getattr(self, name)
            object.__setattr__(self, name, float(value) if np.ndim(value) == 0 else tuple(
                float(v) for v in value))
        if self.sizes is not None:
            object.__setattr__(self, 'sizes', tuple(int(s) for s in self.sizes))

    def __eq__(self, other: object) -> bool:
        """Return whether two limits describe the same set (arrays compared entry by entry)."""
        if not isinstance(other, ActuatorLimits):
            return NotImplemented
        return all(np.array_equal(getattr(self, k), getattr(other, k)) for k in _FIELDS)

    __hash__ = None  # type: ignore[assignment]  # mutable arrays inside

    @classmethod
    def single(cls, minimum: float = -math.inf, maximum: float = math.inf,
               max_move: float = math.inf, max_bending: float = math.inf,
               max_bend1: float = math.inf, average_min: float = -math.inf,
               average_max: float = math.inf, picketing_weight: float = 0.0) -> 'ActuatorLimits':
        """Return the limits of one beam from scalars (the plant's and the nodes' parameters)."""
        return cls(lower=minimum, upper=maximum, max_move=max_move, max_bend1=max_bend1,
                   max_bending=max_bending, average_min=average_min, average_max=average_max,
                   picketing_weight=picketing_weight)

    @property
    def minimum(self) -> float:
        """Return the lowest minimum of any zone."""
        return float(np.min(self.lower))

    @property
    def maximum(self) -> float:
        """Return the highest maximum of any zone."""
        return float(np.max(self.upper))

    def beam_sizes(self, n: int) -> Tuple[int, ...]:
        """Return the beams' sizes for a profile of n zones (one beam of n without ``sizes``)."""
        return (n,) if self.sizes is None else self.sizes

    def per_beam(self, name: str, n: int) -> Tuple[float, ...]:
        """Return a bend or average limit (by field name) per beam for n zones."""
        value = getattr(self, name)
        return (value,) * len(self.beam_sizes(n)) if isinstance(value, float) else value

    def validate(self, n: Optional[int] = None) -> None:
        """Raise ValueError, saying why, unless the limits describe a non-empty set."""
        arrays = [np.atleast_1d(getattr(self, k)) for k in ('lower', 'upper', 'max_move')]
        sized = {a.size for a in arrays if a.size > 1} | ({n} if n is not None else set())
        if self.sizes is not None:
            sized.add(sum(self.sizes))
            if any(s < 0 for s in self.sizes):
                raise ValueError(f'beam sizes {self.sizes} must be >= 0')
        if len(sized) > 1:
            raise ValueError(f'actuator limits: per-zone arrays and beam sizes disagree on the '
                             f'number of zones ({sorted(sized)})')
        beams = None if self.sizes is None else len(self.sizes)
        for name in ('max_bend1', 'max_bending', 'average_min', 'average_max'):
            value = getattr(self, name)
            if isinstance(value, tuple) and len(value) != (beams or 1):
                raise ValueError(f'{name} has {len(value)} values for {beams or 1} beam(s)')
        values = [v for a in arrays for v in a] + [self.picketing_weight] + [
            v for k in ('max_bend1', 'max_bending', 'average_min', 'average_max')
            for v in np.atleast_1d(getattr(self, k))]
        if any(math.isnan(v) for v in values):
            raise ValueError('actuator limits must not be NaN')
        if np.any(arrays[0] > arrays[1]):
            raise ValueError(f'actuator minimum {self.minimum} exceeds maximum {self.maximum}'
                             if arrays[0].size == 1 == arrays[1].size
                             else 'actuator limits: a zone minimum exceeds its maximum')
        bends = np.concatenate([np.atleast_1d(self.max_bend1), np.atleast_1d(self.max_bending)])
        if not (np.all(arrays[2] > 0) and np.all(bends > 0)):
            raise ValueError('max_move, max_bending and max_bend1 must be positive')
        low, high = np.atleast_1d(self.average_min), np.atleast_1d(self.average_max)
        if np.any(low > high):
            raise ValueError(f'average_min {self.average_min} exceeds average_max '
                             f'{self.average_max}')
        if np.any(high < self.minimum) or np.any(low > self.maximum):
            raise ValueError(f'the average band [{self.average_min}, {self.average_max}] lies '
                             f'outside the range [{self.minimum}, {self.maximum}]')
        if not (0.0 <= self.picketing_weight < math.inf):
            raise ValueError('picketing_weight must be finite and >= 0')

    def scaled(self, scale: np.ndarray) -> 'ActuatorLimits':
        """
        Return the limits of x = scale * u (scale > 0, constant inside each beam).

        Raises
        ------
        ValueError
            When a scale is not positive or varies inside a beam (bend limits would not scale).

        """
        scale = np.asarray(scale, dtype=float)
        sizes = self.beam_sizes(scale.size)
        edges = np.cumsum((0,) + sizes)
        parts = [scale[a:b] for a, b in zip(edges[:-1], edges[1:])]
        if np.any(scale <= 0) or any(np.ptp(s) > 1e-12 * s[0] for s in parts if s.size):
            raise ValueError('a zone scaling must be > 0 and the same inside each beam')
        first = [float(s[0]) if s.size else 1.0 for s in parts]

        def beams(name: str) -> Tuple[float, ...]:
            return tuple(b * f for b, f in zip(self.per_beam(name, scale.size), first))
        return ActuatorLimits(lower=self.lower * scale, upper=self.upper * scale,
                              max_move=self.max_move * scale, sizes=sizes,
                              max_bend1=beams('max_bend1'), max_bending=beams('max_bending'),
                              average_min=beams('average_min'),
                              average_max=beams('average_max'),
                              picketing_weight=self.picketing_weight)  # both terms scale

    def clip_range(self, u: np.ndarray) -> np.ndarray:
        """Return u clipped to the zones' ranges."""
        return np.asarray(np.clip(u, self.lower, self.upper))

    def at_range(self, u: np.ndarray, rtol: float = 1e-7) -> np.ndarray:
        """Return the mask of zones at their minimum or maximum (within rtol (1 + |u|))."""
        u = np.asarray(u, dtype=float)
        tol = rtol * (1.0 + np.abs(u))
        at: np.ndarray = (np.abs(u - self.lower) <= tol) | (np.abs(u - self.upper) <= tol)
        return at

    def box(self, previous: np.ndarray,
            held: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
        """Return (lower, upper) per zone of range, move and held zones given ``previous``."""
        previous = np.asarray(previous, dtype=float)
        low = np.maximum(self.lower, previous - self.max_move)
        high = np.minimum(self.upper, previous + self.max_move)
        high = np.maximum(high, low)  # outside the range: move towards it as fast as allowed
        if held is not None:
            low, high = np.where(held, previous, low), np.where(held, previous, high)
        return low, high

    def rows(self, n: Optional[int] = None) -> Tuple[sparse.csr_matrix, np.ndarray, np.ndarray]:
        """Return (A, low, high) of the finite bend and average limits, as low <= A u <= high."""
        n = self._size(n)
        rows: Tuple[sparse.csr_matrix, np.ndarray, np.ndarray] = self._cached(
            ('rows', n), lambda: self._make_rows(n))
        return rows

    def _cached(self, key: Any, make: Callable[[], Any]) -> Any:
        """Return what ``make()`` built for ``key`` (built once: the limits never change)."""
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    def _size(self, n: Optional[int]) -> int:
        if n is not None:
            return int(n)
        for value in (self.lower, self.upper, self.max_move):
            if isinstance(value, np.ndarray):
                return int(value.size)
        if self.sizes is None:
            raise ValueError('scalar limits of one beam: give the number of zones n')
        return sum(self.sizes)

    def _make_rows(self, n: int) -> Tuple[sparse.csr_matrix, np.ndarray, np.ndarray]:
        from scipy import sparse
        blocks, lows, highs = [], [], []
        start = 0
        sizes = self.beam_sizes(n)
        limits = zip(sizes, self.per_beam('max_bend1', n), self.per_beam('max_bending', n),
                     self.per_beam('average_min', n), self.per_beam('average_max', n))
        for size, bend1, bend2, avg_low, avg_high in limits:
            local = []
            for order, limit in ((1, bend1), (2, bend2)):
                if math.isfinite(limit) and size > order:
                    local.append((_difference(size, order), -limit, limit))
            if size and (math.isfinite(avg_low) or math.isfinite(avg_high)):
                local.append((sparse.csr_matrix(np.full((1, size), 1.0 / size)), avg_low,
                              avg_high))
            for matrix, low, high in local:
                blocks.append(sparse.hstack([sparse.csr_matrix((matrix.shape[0], start)),
                                             matrix, sparse.csr_matrix(
                                                 (matrix.shape[0], n - start - size))]))
                lows.append(np.full(matrix.shape[0], low))
                highs.append(np.full(matrix.shape[0], high))
            start += size
        if not blocks:
            return sparse.csr_matrix((0, n)), np.zeros(0), np.zeros(0)
        return sparse.vstack(blocks).tocsr(), np.concatenate(lows), np.concatenate(highs)

    def admits(self, requested: np.ndarray, previous: np.ndarray,
               held: Optional[np.ndarray] = None) -> bool:
        """
        Return True when ``requested`` meets every limit as it is (realized unchanged).

        Strict: a move within 1e-12 of ``max_move`` counts as binding, NaN is never admitted;
        with a picketing penalty nothing is (the request is always smoothed).
        """
        if requested.size == 0:
            return True
        if held is not None and not np.array_equal(requested[held], previous[held]):
            return False
        tests = self._cached(('admits', requested.size), lambda: admit_tests(self, requested.size))
        # One O(n) test per limit that limits anything.
        return all(meets(requested, previous) for meets in tests)

    def smooth(self, requested: np.ndarray) -> np.ndarray:
        """Return argmin ||x - r||^2 + rho ||D2 x||^2 inside each beam (r itself if rho = 0)."""
        n, rho = requested.size, self.picketing_weight
        if rho == 0.0 or n < 3:
            return requested

        def factor() -> Any:
            from scipy import sparse
            from scipy.sparse.linalg import factorized
            d2 = block_differences(self.beam_sizes(n), 2)
            return factorized((sparse.identity(n) + rho * (d2.T @ d2)).tocsc())
        return np.asarray(self._cached(('smooth', n), factor)(requested))

    def projection(self, n: int, metric: Optional[np.ndarray] = None,
                   solver: str = 'auto') -> LimitProjection:
        """Return the projection onto these limits for n zones, in metric H (None: Euclidean)."""
        from cd_core.limit_projection import LimitProjection
        return LimitProjection(self, n, metric, solver)

    def report(self, requested: np.ndarray, previous: np.ndarray,
               held: Optional[np.ndarray] = None) -> 'LimitReport':
        """
        Return the Euclidean projection of ``requested`` with what bound it.

        Raises
        ------
        cd_core.qp.QpError
            When the QP was not solved (an empty set, a solver failure); counted.

        """
        requested, previous = np.asarray(requested, float), np.asarray(previous, float)
        held = None if held is None else np.asarray(held, dtype=bool)
        for what, shape in (('previous', previous.shape), ('held mask', requested.shape if held
                                                           is None else held.shape)):
            if requested.ndim != 1 or shape != requested.shape:
                raise ValueError(f'requested shape {requested.shape} differs from {what} {shape}')
        realized = self._cached(('euclidean', requested.size), lambda: self.projection(
            requested.size)).project(requested, previous, held)
        return LimitReport(realized, requested, previous, self)

    def apply(self, requested: np.ndarray, previous: np.ndarray,
              held: Optional[np.ndarray] = None) -> np.ndarray:
        """
        Return the profile the actuators realize for a request (the plant's limits).

        The projection of :meth:`report`; where that set is empty (a previous profile outside
        the bend or average limits), :meth:`safe_step` (counted in ``stats.failed``).
        """
        from cd_core.qp import QpError
        try:
            return self.report(requested, previous, held).realized
        except QpError:
            return self.safe_step(np.asarray(requested, float), np.asarray(previous, float),
                                  held)

    def safe_step(self, target: np.ndarray, previous: np.ndarray,
                  held: Optional[np.ndarray] = None) -> np.ndarray:
        """Return previous + t (target - previous), the largest t in [0, 1] no limit forbids."""
        low, high = self.box(previous, held)
        delta = target - previous
        rows, row_low, row_high = self.rows(target.size)
        t = 1.0
        if rows.shape[0]:
            value, rate = rows @ previous, rows @ delta
            # A row already beyond its bound (the fault) may not get worse.
            upper, lower = np.maximum(row_high, value), np.minimum(row_low, value)
            with np.errstate(divide='ignore', invalid='ignore'):
                up = np.where(rate > 0, (upper - value) / rate, np.inf)
                down = np.where(rate < 0, (lower - value) / rate, np.inf)
            t = min(t, float(np.min(np.minimum(up, down), initial=np.inf)))
        return np.asarray(np.clip(previous + max(t, 0.0) * delta, low, high))


_FIELDS = ('lower', 'upper', 'max_move', 'sizes', 'max_bend1', 'max_bending', 'average_min',
           'average_max', 'picketing_weight')
