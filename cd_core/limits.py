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
from typing import Optional, Tuple

import numpy as np

__all__ = ['ActuatorLimits', 'bending', 'LimitReport']

_STENCIL = np.array([1.0, -2.0, 1.0])  # the second difference
_STENCIL_NORM2 = 6.0  # ||(1, -2, 1)||^2


def bending(u: np.ndarray) -> np.ndarray:
    """Return the second difference u_{j-1} - 2 u_j + u_{j+1} (interior j), shape (n-2,)."""
    u = np.asarray(u, dtype=float)
    return u[:-2] - 2.0 * u[1:-1] + u[2:]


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
        return np.clip(u, self.minimum, self.maximum)

    def _box(self, previous: np.ndarray) -> tuple:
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
        return np.clip(previous + t * delta, lower, upper)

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
            x = self._active_set(requested, lower, upper)
            if x is None:  # the active set did not settle: the alternating projections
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

    def _active_set(self, requested: np.ndarray, lower: np.ndarray,
                    upper: np.ndarray, steps: int = 30) -> Optional[np.ndarray]:
        """
        Return the exact projection of ``requested`` onto the limits, or None.

        A primal-dual active-set method: the constraints held with equality (box bounds,
        bending slabs at +-max_bending) give x = r - G^T lambda with (G G^T) lambda =
        G r - h; a constraint leaves the set when its multiplier is negative and joins when
        it is violated. When a few actuators bind, as in a settled loop, it ends in two or
        three steps of O(n k) for k active constraints, where Dykstra needs tens of
        iterations. The answer is returned only when it meets every limit, its active
        constraints and nonnegative multipliers (the optimality conditions, so it is the
        projection); else None (it did not settle within ``steps``) and Dykstra runs.
        """
        n = requested.size
        tol = self.tolerance * (1.0 + np.maximum.reduce(np.abs(requested)))
        x = np.minimum(np.maximum(requested, lower), upper)
        box = np.sign(x - requested).astype(int)  # -1 at the upper bound, +1 at the lower
        bend = np.zeros(n - 2, int)  # +1: curve held at +max_bending, -1 at -max_bending
        curve = np.correlate(x, _STENCIL, 'valid')
        bend[curve > self.max_bending] = 1
        bend[curve < -self.max_bending] = -1
        for _ in range(steps):
            rows, h = self._active_rows(box, bend, lower, upper)
            # Least squares, not solve: dependent active constraints (a triplet held by its
            # bounds and its bending) still give the one x, with minimum-norm multipliers.
            lam = np.linalg.lstsq(rows @ rows.T, rows @ requested - h, rcond=None)[0]
            x = requested - rows.T @ lam
            curve = np.correlate(x, _STENCIL, 'valid')
            at_box, at_bend = np.nonzero(box)[0], np.nonzero(bend)[0]
            keep = lam > -tol
            new_box = np.zeros_like(box)
            new_box[at_box[keep[:at_box.size]]] = box[at_box[keep[:at_box.size]]]
            new_box[x > upper + tol] = -1
            new_box[x < lower - tol] = 1
            new_bend = np.zeros_like(bend)
            new_bend[at_bend[keep[at_box.size:]]] = bend[at_bend[keep[at_box.size:]]]
            new_bend[curve > self.max_bending + tol] = 1
            new_bend[curve < -self.max_bending - tol] = -1
            if np.array_equal(new_box, box) and np.array_equal(new_bend, bend):
                holds = np.all(np.abs(rows @ x - h) <= tol) and np.all(lam > -tol)
                return np.minimum(np.maximum(x, lower), upper) if holds else None
            box, bend = new_box, new_bend
        return None

    def _active_rows(self, box: np.ndarray, bend: np.ndarray, lower: np.ndarray,
                     upper: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Return G and h of the active constraints g . x = h, signed so that lambda >= 0."""
        at_box, at_bend = np.nonzero(box)[0], np.nonzero(bend)[0]
        rows = np.zeros((at_box.size + at_bend.size, box.size))
        rows[np.arange(at_box.size), at_box] = -box[at_box]
        for offset in range(3):
            rows[at_box.size + np.arange(at_bend.size), at_bend + offset] = \
                bend[at_bend] * _STENCIL[offset]
        bound = np.where(box[at_box] > 0, lower[at_box], upper[at_box])
        h = np.concatenate([-box[at_box] * bound, np.full(at_bend.size, self.max_bending)])
        return rows, h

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
        return np.clip(x, lower, upper)
