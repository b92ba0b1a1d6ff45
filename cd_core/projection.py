"""
Exact Euclidean projection onto the actuator constraint polytope (seed section 4.4).

The projection argmin ||x - r||^2 over the set of :class:`cd_core.polytope.Polytope` is a QP
with identity Hessian whose constraint rows are stencils of at most three neighbouring zones
(plus the average row); for a guess W of its active set, :mod:`cd_core.polytope` gives the
equality-constrained projection and its multipliers (the KKT conditions).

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

from cd_core.polytope import D1, D2, Dense, Guess, Polytope
from cd_core.stencil_rows import dense_constraints
import numpy as np

__all__ = ['ActiveSet', 'ProjectionResult', 'project']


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
    cache: Optional[Dense] = field(default=None, compare=False, repr=False)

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
        normal[j:j + 2] = side * D1[:2]
        return which, side, normal, poly.max_bend1
    if which < n + d1.size + d2.size:
        j = which - n - d1.size
        side = 1 if d2[j] > 0 else -1
        normal[j:j + 3] = side * D2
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
            x, u = Guess(poly, sides, held).point(r)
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
        d, rho = Guess(poly, sides, held).direction(normal)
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
            x, u = Guess(poly, sides, held).point(r)  # re-solve: no drift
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
                                    steps, ActiveSet(n, sides, Dense.of(poly, sides, held)))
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
                            ActiveSet(n, sides, Dense.of(poly, sides, held)))
