"""
The actuator constraint polytope, its membership test and the projection onto one of its faces.

The set (seed section 4.4) is a box lo <= x <= hi (range, move and held zones, lo = hi for a
held zone), the first-difference slabs |x_{j+1} - x_j| <= b1, the second-difference slabs
|x_{j-1} - 2 x_j + x_{j+1}| <= b2 and the average slab a_lo <= mean(x) <= a_hi; its constraint
rows are stencils of at most three neighbouring zones (plus the average row).

For a set W of active constraints (box bounds fixed by elimination, active slab rows held at
their bound) the equality-constrained projection is x = z - C^T lambda with
(C C^T) lambda = C z - b, where z is r with the fixed zones at their bounds. C C^T is banded in
the order of the stencils (bandwidth <= 6): :class:`Guess` solves it densely when few rows are
active and by a banded Cholesky otherwise, O(n) (:mod:`cd_core.stencil_rows`); the average row
is a border (one more right-hand side). :class:`Dense` keeps the rows of a set of few rows with
the inverse of their normal matrix, for the warm start. x is the projection when it violates no
constraint (:func:`feasible`) and every multiplier has the sign of its side (the KKT
conditions, checked to the tolerance). The search for W is :mod:`cd_core.projection`.
"""

from dataclasses import dataclass
import math
from typing import Optional, Tuple

from cd_core.stencil_rows import multipliers, stencil_values, transpose_product
import numpy as np

__all__ = ['D1', 'D2', 'Dense', 'feasible', 'Guess', 'Polytope']

D1 = np.array([-1.0, 1.0, 0.0])  # first difference, padded to the three-zone stencil
D2 = np.array([1.0, -2.0, 1.0])  # second difference
_STENCILS = np.array([D2, D1])  # indexed by "is a first difference"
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


class Guess:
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


class Dense:
    """The active rows of a set as a dense matrix with the inverse of their normal matrix."""

    def __init__(self, rows: np.ndarray, inverse: np.ndarray, bound: np.ndarray,
                 row_sides: np.ndarray, guess: Guess, held: np.ndarray) -> None:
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
    def of(cls, poly: Polytope, sides: np.ndarray, held: np.ndarray) -> Optional['Dense']:
        """Return the dense form of a set of few rows (None for many, or singular)."""
        guess = Guess(poly, sides, held)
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
        np.abs(np.correlate(x, D2, 'valid'))) <= max_bending + tol)


def _feasible(x: np.ndarray, poly: Polytope, tolerance: float) -> bool:
    """Return whether x is in the polytope to the tolerance (:func:`feasible`)."""
    return feasible(x, poly.lower, poly.upper, tolerance, poly.max_bend1, poly.max_bending,
                    poly.average_min, poly.average_max)
