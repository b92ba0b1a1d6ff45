"""
Exact Euclidean projection onto the actuator constraint polytope (seed section 4.4).

The set is a box lo <= x <= hi (range, move and held zones, lo = hi for a held zone), the
first-difference slabs |x_{j+1} - x_j| <= b1, the second-difference slabs
|x_{j-1} - 2 x_j + x_{j+1}| <= b2 and the average slab a_lo <= mean(x) <= a_hi. The projection
argmin ||x - r||^2 is a QP with identity Hessian whose constraint rows are stencils of at most
three neighbouring zones (plus the average row).

For a set W of active constraints (box bounds fixed by elimination, active slab rows held at
their bound) the equality-constrained projection is x = z - C^T lambda with
(C C^T) lambda = C z - b, where z is r with the fixed zones at their bounds. C C^T is banded in
the order of the stencils (bandwidth <= 6): solved densely when few rows are active and by a
banded Cholesky otherwise, O(n); the average row is a border (one more right-hand side). x is
the projection when it violates no constraint and every multiplier has the sign of its side
(the KKT conditions, checked to the tolerance).

Three ways, cheapest first (:func:`project`):

1. the warm start's W again: its rows and the inverse of their normal matrix are cached
   (:class:`ActiveSet` ``cache``, up to 160 active rows), so one sample costs three small
   products and the checks;
2. the dual active-set method of Goldfarb and Idnani (Math. Programming 27, 1983) from W,
   after dropping its wrong-sign rows: the most violated constraint joins, blocking ones leave
   on the way (one linear solve per step, finite, exact);
3. daqp (an exact dual active-set solver, dense: O(n^2) memory), when (2) has used its step
   budget or meets dependent rows.

If daqp fails too (the set is empty: a previous profile that a fault left outside the bend
limits) the result is not the projection and says so (``exact`` False); the caller then takes
a safe step.
"""

from dataclasses import dataclass, field
import math
from typing import Optional, Tuple

from cd_core.stencil_rows import (dense_constraints, multipliers, stencil_values,
                                  transpose_product)
import numpy as np

__all__ = ['ActiveSet', 'feasible', 'Polytope', 'ProjectionResult', 'project']

_D1 = np.array([-1.0, 1.0, 0.0])  # first difference, padded to the three-zone stencil
_D2 = np.array([1.0, -2.0, 1.0])  # second difference
_STENCILS = np.array([_D2, _D1])  # indexed by "is a first difference"
_THREE = np.arange(3)
#: Up to this many active rows the warm start keeps its dense rows and inverse (one solve).
_CACHE_ROWS = 160


@dataclass(frozen=True)
class Polytope:
    """The constraint set: box bounds per zone, slab half-widths and the average band."""

    lower: np.ndarray
    upper: np.ndarray
    max_bend1: float = math.inf
    max_bending: float = math.inf
    average_min: float = -math.inf
    average_max: float = math.inf

    @property
    def has_average(self) -> bool:
        """Return whether the average band limits anything."""
        return math.isfinite(self.average_min) or math.isfinite(self.average_max)


@dataclass(frozen=True)
class ActiveSet:
    """
    The side of every constraint: -1 at its lower bound, +1 at its upper, 0 inactive.

    ``sides`` is one int8 vector over the constraints in the order box (n zones),
    first differences (n - 1 rows), second differences (n - 2) and the average (1).
    """

    n: int
    sides: np.ndarray
    #: The dense rows and inverse normal matrix of this set, once computed (few rows only).
    cache: Optional['_Dense'] = field(default=None, compare=False, repr=False)

    @classmethod
    def empty(cls, n: int) -> 'ActiveSet':
        """Return the empty active set for n zones."""
        return cls(n, np.zeros(_count(n), np.int8))

    def count(self) -> int:
        """Return the number of active constraints."""
        return int(np.count_nonzero(self.sides))


@dataclass(frozen=True)
class ProjectionResult:
    """
    The projection of one request.

    Attributes
    ----------
    x : numpy.ndarray
        The point found (n,); inside the box always, inside the slabs when ``exact``.
    exact : bool
        True when x is the projection (KKT conditions met to the tolerance).
    method : str
        ``active_set`` (the warm-started dual active set converged), ``daqp`` (it ran out of
        steps or met dependent rows, and daqp solved the QP), or ``failed`` (neither: the set
        may be empty).
    steps : int
        Active-set steps used (one linear solve each).
    active : ActiveSet
        The active set at x (the warm start of the next projection).

    """

    x: np.ndarray
    exact: bool
    method: str
    steps: int
    active: ActiveSet


def _count(n: int) -> int:
    return n + max(n - 1, 0) + max(n - 2, 0) + 1


class _Guess:
    """The equality-constrained projection for one active set (box zones eliminated)."""

    def __init__(self, poly: Polytope, sides: np.ndarray, held: np.ndarray) -> None:
        n = held.size
        self.n, self.poly, self.sides = n, poly, sides
        n1 = max(n - 1, 0)
        box = sides[:n]
        self.fixed = (box != 0) | held
        self.free = ~self.fixed
        i1 = np.flatnonzero(sides[n:n + n1])
        i2 = np.flatnonzero(sides[n + n1:-1])
        starts = np.concatenate([i1, i2])
        order = np.argsort(starts, kind='stable')
        self.starts = starts[order]
        self.flat = np.concatenate([n + i1, n + n1 + i2])[order]
        is_bend1 = order < i1.size
        self.stencils = _STENCILS[is_bend1.view(np.int8)]
        self.limits = np.where(is_bend1, poly.max_bend1, poly.max_bending)
        padded_free = np.concatenate([self.free, np.zeros(2, bool)])
        self.coef = self.stencils * padded_free[self.starts[:, None] + _THREE]
        self.average = int(sides[-1])

    def _solve(self, rows_rhs: np.ndarray, avg_rhs: float) -> Tuple[np.ndarray, float]:
        return multipliers(self.starts, self.coef, rows_rhs, self.free, self.n,
                           avg_rhs if self.average else None)

    def _pull(self, lam: np.ndarray, eta: float) -> np.ndarray:
        return transpose_product(self.starts, self.stencils, lam, self.n) + eta / self.n

    def point(self, r: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Return x and the oriented multipliers (>= 0 when dual feasible), flat."""
        poly, box = self.poly, self.sides[:self.n]
        z = np.where(box > 0, poly.upper, np.where(box < 0, poly.lower, r))
        z = np.where(self.fixed & (box == 0), poly.lower, z)  # held zones
        bound = self.limits * self.sides[self.flat]
        avg_rhs = 0.0
        if self.average:
            avg_rhs = float(np.mean(z)) - (poly.average_max if self.average > 0
                                           else poly.average_min)
        lam, eta = self._solve(stencil_values(self.starts, self.stencils, z) - bound, avg_rhs)
        pull = self._pull(lam, eta)
        raw = np.zeros(self.sides.size)
        raw[:self.n] = np.where(self.fixed, r - z - pull, 0.0)
        raw[self.flat] = lam
        raw[-1] = eta
        return np.where(self.free, z - pull, z), self.sides * raw

    def direction(self, normal: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Return the primal step d (orthogonal to the active rows) and the dual step rho."""
        rho_rows, rho_avg = self._solve(stencil_values(self.starts, self.coef, normal),
                                        float(normal @ self.free) / self.n)
        rest = normal - self._pull(rho_rows, rho_avg)
        raw = np.zeros(self.sides.size)
        raw[:self.n] = np.where(self.fixed, rest, 0.0)
        raw[self.flat] = rho_rows
        raw[-1] = rho_avg
        return np.where(self.free, -rest, 0.0), self.sides * raw


class _Dense:
    """The active rows of a set as a dense matrix with the inverse of their normal matrix."""

    def __init__(self, rows: np.ndarray, inverse: np.ndarray, bound: np.ndarray,
                 row_sides: np.ndarray, guess: '_Guess', held: np.ndarray) -> None:
        self.rows, self.inverse, self.bound, self.row_sides = rows, inverse, bound, row_sides
        self.box = guess.sides[:held.size].copy()
        self.fixed, self.held = guess.fixed, held
        self.any_fixed, self.any_held = bool(guess.fixed.any()), bool(held.any())
        # The stencil rows' first zones and coefficients (the first rows), and whether the
        # last row is the average: C V in O(k r) (cd_core.fused_limits).
        self.starts, self.stencils = guess.starts, guess.stencils
        self.average = bool(guess.average)
        poly = guess.poly
        self.key = (poly.max_bend1, poly.max_bending, poly.average_min, poly.average_max)

    @classmethod
    def of(cls, poly: Polytope, sides: np.ndarray, held: np.ndarray) -> Optional['_Dense']:
        """Return the dense form of a set of few rows (None for many, or singular)."""
        guess = _Guess(poly, sides, held)
        k = guess.starts.size
        if k + 1 > _CACHE_ROWS:
            return None
        n = held.size
        full = np.zeros((k + 1, n + 2))
        full[np.arange(k)[:, None], guess.starts[:, None] + np.arange(3)] = guess.stencils
        full[-1, :n] = 1.0 / n
        full = full[:, :n] if guess.average else full[:k, :n]
        masked = full * guess.free
        try:
            inverse = np.linalg.inv(masked @ masked.T)
        except np.linalg.LinAlgError:
            return None
        row_sides = sides[guess.flat].astype(float)
        bound = guess.limits * row_sides
        if guess.average:
            row_sides = np.append(row_sides, float(guess.average))
            bound = np.append(bound, poly.average_max if guess.average > 0 else poly.average_min)
        return cls(full, inverse, bound, row_sides, guess, held)

    def solve(self, r: np.ndarray, lower: np.ndarray, upper: np.ndarray, held: np.ndarray,
              dual_tol: float) -> Optional[np.ndarray]:
        """
        Return this set's equality-constrained projection of r, or None.

        None when a multiplier (row or box bound) has the wrong sign beyond ``dual_tol``; the
        other constraints are not tested here (the caller's feasibility test does that).
        """
        z = r
        if self.any_fixed:
            z = np.where(self.box > 0, upper, np.where(self.box < 0, lower, r))
            z = np.where(held, lower, z)
        lam = self.inverse @ (self.rows @ z - self.bound)
        if np.minimum.reduce(lam * self.row_sides, initial=0.0) < -dual_tol:
            return None
        pull = lam @ self.rows
        x: np.ndarray = z - pull
        if self.any_fixed:
            x = np.where(self.fixed, z, x)
            box_mult = (r - z - pull) * self.box
            if np.min(box_mult, initial=0.0) < -dual_tol:
                return None
        return x

    def kkt_point(self, r: np.ndarray, poly: Polytope, held: np.ndarray,
                  tolerance: float) -> Optional[np.ndarray]:
        """Return the projection if this set is still the active one at it, else None."""
        key = (poly.max_bend1, poly.max_bending, poly.average_min, poly.average_max)
        if r.size != self.held.size or key != self.key:
            return None
        if (self.any_held or held.any()) and not np.array_equal(held, self.held):
            return None
        dual_tol = tolerance * (1.0 + float(np.maximum.reduce(np.abs(r), initial=0.0)))
        x = self.solve(r, poly.lower, poly.upper, held, dual_tol)
        return x if x is not None and _feasible(x, poly, tolerance) else None


def feasible(x: np.ndarray, lower: np.ndarray, upper: np.ndarray, tolerance: float,
             max_bend1: float = math.inf, max_bending: float = math.inf,
             average_min: float = -math.inf, average_max: float = math.inf) -> bool:
    """
    Return whether x meets every constraint to the tolerance (a few O(n) reductions).

    The tolerance is relative (times 1 + max |x|); an x with NaN or Inf meets none.
    """
    tol = tolerance * (1.0 + np.maximum.reduce(np.abs(x), initial=0.0))
    if not math.isfinite(tol):
        return False
    if np.maximum.reduce(lower - x, initial=-math.inf) > tol or np.maximum.reduce(
            x - upper, initial=-math.inf) > tol:
        return False
    if (math.isfinite(average_min) or math.isfinite(average_max)) and not (
            average_min - tol <= np.mean(x) <= average_max + tol):
        return False
    if x.size >= 2 and math.isfinite(max_bend1) and np.maximum.reduce(
            np.abs(np.diff(x))) > max_bend1 + tol:
        return False
    return x.size < 3 or not math.isfinite(max_bending) or bool(np.maximum.reduce(
        np.abs(np.correlate(x, _D2, 'valid'))) <= max_bending + tol)


def _feasible(x: np.ndarray, poly: Polytope, tolerance: float) -> bool:
    """Return whether x is in the polytope to the tolerance (:func:`feasible`)."""
    return feasible(x, poly.lower, poly.upper, tolerance, poly.max_bend1, poly.max_bending,
                    poly.average_min, poly.average_max)


def _violation(x: np.ndarray, poly: Polytope, sides: np.ndarray, held: np.ndarray,
               tol: float) -> Optional[Tuple[int, int, np.ndarray, float]]:
    """Return (constraint, side, oriented normal, oriented bound) of the most violated one."""
    n = x.size
    over = [np.maximum(poly.lower - x, x - poly.upper)]
    scale = [np.ones(n)]
    d1, d2 = np.diff(x), x[:-2] - 2.0 * x[1:-1] + x[2:]
    over += [np.abs(d1) - poly.max_bend1, np.abs(d2) - poly.max_bending]
    scale += [np.full(d1.size, 2.0 ** -0.5), np.full(d2.size, 6.0 ** -0.5)]
    mean = float(np.mean(x))
    over.append(np.array([max(mean - poly.average_max, poly.average_min - mean)]))
    scale.append(np.array([math.sqrt(n)]))
    excess = np.concatenate(over)
    excess[:n][held] = -math.inf
    excess[sides != 0] = -math.inf
    if not excess.max(initial=-math.inf) > tol:
        return None
    which = int(np.argmax(np.where(excess > tol, excess * np.concatenate(scale), -math.inf)))
    normal = np.zeros(n)
    if which < n:
        side = 1 if x[which] > poly.upper[which] else -1
        normal[which] = side
        return which, side, normal, float(poly.upper[which] if side > 0 else -poly.lower[which])
    if which < n + d1.size:
        j = which - n
        side = 1 if d1[j] > 0 else -1
        normal[j:j + 2] = side * _D1[:2]
        return which, side, normal, poly.max_bend1
    if which < n + d1.size + d2.size:
        j = which - n - d1.size
        side = 1 if d2[j] > 0 else -1
        normal[j:j + 3] = side * _D2
        return which, side, normal, poly.max_bending
    side = 1 if mean > poly.average_max else -1
    normal[:] = side / n
    return which, side, normal, poly.average_max if side > 0 else -poly.average_min


def _dual_feasible(r: np.ndarray, poly: Polytope, sides: np.ndarray, held: np.ndarray,
                   dual_tol: float) -> Tuple[np.ndarray, np.ndarray, int]:
    """Drop wrong-sign constraints from a warm start until its multipliers are >= 0."""
    steps = 0
    while True:
        steps += 1
        try:
            x, u = _Guess(poly, sides, held).point(r)
        except np.linalg.LinAlgError:  # dependent rows in the warm start: start cold
            sides[:] = 0
            continue
        wrong = u < -dual_tol
        if not wrong.any() or not np.all(np.isfinite(x)):
            return x, u, steps
        sides[wrong] = 0  # all at once: a subset of a dual-feasible start need not be one


def _add(r: np.ndarray, poly: Polytope, sides: np.ndarray, held: np.ndarray, x: np.ndarray,
         u: np.ndarray, found: Tuple[int, int, np.ndarray, float],
         budget: int) -> Tuple[np.ndarray, np.ndarray, int, bool]:
    """Goldfarb-Idnani step: make constraint ``found`` active, dropping blocking ones."""
    which, side, normal, bound = found
    slack = float(normal @ x) - bound
    u_new, steps = 0.0, 0
    while steps < budget:
        steps += 1
        d, rho = _Guess(poly, sides, held).direction(normal)
        dd = float(d @ d)
        blocking = rho > 1e-12 * float(np.max(np.abs(rho), initial=1.0))
        ratio = np.where(blocking, u / np.where(blocking, rho, 1.0), math.inf)
        k = int(np.argmin(ratio)) if ratio.size else 0
        t1 = float(ratio[k]) if ratio.size else math.inf
        if dd <= 1e-13 * float(normal @ normal):
            if not math.isfinite(t1):
                return x, u, steps, False  # no step exists: the set is empty
            t = t1
        else:
            t = min(t1, slack / dd)
        x, u, u_new, slack = x + t * d, u - t * rho, u_new + t, slack - t * dd
        if t < t1 or not math.isfinite(t1):
            sides[which] = side
            x, u = _Guess(poly, sides, held).point(r)  # re-solve: no drift
            return x, u, steps + 1, True
        sides[k], u[k] = 0, 0.0
    return x, u, steps, False


def project(r: np.ndarray, poly: Polytope, warm: Optional[ActiveSet] = None,
            max_steps: int = 2000, tolerance: float = 1e-9, fast: bool = True) -> ProjectionResult:
    """
    Return the Euclidean projection of r onto the polytope.

    Parameters
    ----------
    r : numpy.ndarray
        The request (n,), finite.
    poly : Polytope
        The set, lower <= upper zone by zone.
    warm : ActiveSet, optional
        The active set of a previous, similar projection (ignored if of another size).
    max_steps : int
        Active-set steps (linear solves) before daqp takes over (0: daqp at once).
    tolerance : float
        Relative tolerance of feasibility (times 1 + max |x|) and of the multipliers' signs
        (times 1 + max |r|).
    fast : bool
        Try the warm start's cached dense solve first (False: the caller just did).

    Returns
    -------
    ProjectionResult
        The point, whether it is the exact projection and how it was found.

    """
    n = r.size
    held = poly.lower == poly.upper
    if max_steps <= 0:
        return _by_daqp(r, poly, tolerance, 0)
    if fast and warm is not None and warm.n == n and warm.cache is not None:
        x = warm.cache.kkt_point(r, poly, held, tolerance)
        if x is not None:  # the same active set again: one dense solve, KKT checked
            return ProjectionResult(x, True, 'active_set', 1, warm)
    sides = np.zeros(_count(n), np.int8) if warm is None or warm.n != n else warm.sides.copy()
    sides[:n][held] = 0
    if not math.isfinite(poly.max_bend1):
        sides[n:2 * n - 1] = 0
    if not math.isfinite(poly.max_bending):
        sides[2 * n - 1:-1] = 0
    if not poly.has_average:
        sides[-1] = 0
    dual_tol = tolerance * (1.0 + float(np.max(np.abs(r), initial=0.0)))
    x, u, steps = _dual_feasible(r, poly, sides, held, dual_tol)
    while steps < max_steps:
        tol = tolerance * (1.0 + float(np.max(np.abs(x), initial=0.0)))
        found = _violation(x, poly, sides, held, tol)
        if found is None:
            return ProjectionResult(np.clip(x, poly.lower, poly.upper), True, 'active_set',
                                    steps, ActiveSet(n, sides, _Dense.of(poly, sides, held)))
        x, u, used, added = _add(r, poly, sides, held, x, u, found, max_steps - steps)
        steps += used
        if not added:
            break
    return _by_daqp(r, poly, tolerance, steps)


def _by_daqp(r: np.ndarray, poly: Polytope, tolerance: float, steps: int) -> ProjectionResult:
    """Solve the projection QP with daqp (dense); exact when daqp reports success."""
    import daqp  # only when the active-set steps did not finish
    n = r.size
    eye, rows, upper, lower, places = dense_constraints(
        n, poly.max_bend1, poly.max_bending, poly.average_min, poly.average_max)
    bu, bl = np.concatenate([poly.upper, upper]), np.concatenate([poly.lower, lower])
    sense = np.where(bu == bl, 5, 0).astype(np.int32)
    x, _, flag, info = daqp.solve(eye, -r, rows, bu, bl, sense, primal_tol=tolerance * 1e-3)
    x = np.clip(np.asarray(x, dtype=float), poly.lower, poly.upper)
    if flag != 1 or not np.all(np.isfinite(x)):
        return ProjectionResult(np.clip(r, poly.lower, poly.upper), False, 'failed', steps,
                                ActiveSet.empty(n))
    # daqp's multipliers: > 0 at an upper bound, < 0 at a lower one, on independent rows.
    sides = np.zeros(_count(n), np.int8)
    sides[places] = np.sign(np.asarray(info['lam'])) * (sense != 5)
    held = poly.lower == poly.upper
    return ProjectionResult(x, True, 'daqp', steps,
                            ActiveSet(n, sides, _Dense.of(poly, sides, held)))
