"""
The limits' warm path for a caller that knows its shapes: a controller sample while limits bind.

When a limit bound the last projection, :class:`cd_core.limits.ActuatorLimits` keeps that active
set with the dense inverse of its normal matrix (``ActiveSet.cache``, :mod:`cd_core.projection`)
and tries it first: one small solve, checked against every KKT condition. At n = 130 with a few
active rows that solve is a dozen numpy calls of 130 values, each about 1 us in the loop, and
``report`` spends about as much around it (shape checks, a Polytope, a LimitReport, the
saturated mask on demand, array-scalar ufuncs). :class:`WarmLimits` runs the same solve without
that: no objects, the limits' scalars as arrays of n (an array-array ufunc call costs about half
an array-scalar one), |r| computed once for the dual tolerance and the mask. A fused box check (one
reduction over a 2 x n array) was tried and dropped: broadcasting made each call slower.

It returns exactly what ``report`` returns on its cached path (the same arithmetic for every
value and every decision: test/test_warm_limits.py compares them bit for bit), or None when the
cached set is not the active one at the new request; the caller then calls ``report`` (the full
path: the dual active set, daqp). Call it only for a request that
:meth:`~cd_core.limits.ActuatorLimits.admits` refused, as ``report`` is called.
"""

import math
from typing import Optional, Tuple

from cd_core.limits import ActuatorLimits
from cd_core.polytope import Dense, feasible
import numpy as np

__all__ = ['WarmLimits']


class WarmLimits:
    """
    ``ActuatorLimits.report`` on its warm-start path, for requests of n zones.

    Parameters
    ----------
    limits : ActuatorLimits
        The limits; their ``stats`` (the warm active set, the projection count) are shared.
    n : int
        The number of zones of every request.

    """

    def __init__(self, limits: ActuatorLimits, n: int) -> None:
        self.limits, self.n = limits, n
        self._key = (limits.max_bend1, limits.max_bending, limits.average_min,
                     limits.average_max)
        # The scalars of the box and the mask as arrays: an array-array ufunc call costs about
        # half an array-scalar one at n = 130, and the values are the same.
        self._move, self._ones, self._relative = (np.full(n, limits.max_move), np.ones(n),
                                                  np.full(n, 1e-12))
        self._minimum = np.full(n, limits.minimum) if limits.minimum > -math.inf else None
        self._maximum = np.full(n, limits.maximum) if limits.maximum < math.inf else None
        self._lower = self._upper = self._magnitude = np.empty(0)  # of the request at hand
        self._tolerance = limits.tolerance

    def report(self, requested: np.ndarray, previous: np.ndarray,
               held: Optional[np.ndarray] = None) -> Optional[Tuple[np.ndarray, np.ndarray]]:
        """
        Return (realized, saturated) as ``report`` would, if the warm active set still holds.

        Parameters
        ----------
        requested, previous : numpy.ndarray
            The request and the previous profile, float (n,) each (not checked).
        held : numpy.ndarray, optional
            Boolean mask (n,) of the zones held at ``previous``.

        Returns
        -------
        tuple of numpy.ndarray or None
            The projection (n,), finite, and the mask of the zones it moved from the request
            (the report's ``saturated``), new arrays; None when there is no cached active set,
            it is not the active one at this request or the point is not finite (nothing
            counted then).

        """
        limits = self.limits
        warm = limits.stats.active
        if warm is None or warm.cache is None:
            return None
        self._box(previous, held)
        wanted = requested if limits.picketing_weight == 0.0 else limits.smooth(requested)
        x = self._kkt_point(warm.cache, wanted, self._lower == self._upper)
        if x is None:
            return None
        limits.stats.projections += 1
        # LimitReport.saturated: |x - r| > 1e-12 (1 + |r|), r the request (not smoothed).
        magnitude = self._magnitude if wanted is requested else np.abs(requested)
        moved = np.subtract(x, requested)
        np.abs(moved, out=moved)
        slack = np.add(self._ones, magnitude, out=magnitude)
        return x, np.greater(moved, np.multiply(self._relative, slack, out=slack))

    def _box(self, previous: np.ndarray, held: Optional[np.ndarray]) -> None:
        # limits._box: the same values (max(-inf, v) and min(inf, v) are v: skipped).
        lower = np.subtract(previous, self._move)
        if self._minimum is not None:
            np.maximum(self._minimum, lower, out=lower)
        upper = np.add(previous, self._move)
        if self._maximum is not None:
            np.minimum(self._maximum, upper, out=upper)
        np.maximum(upper, lower, out=upper)  # a previous profile outside the range
        if held is not None:
            held = np.asarray(held, dtype=bool)
            lower = np.where(held, previous, lower)
            upper = np.where(held, previous, upper)
        self._lower, self._upper = lower, upper

    def _kkt_point(self, cache: Dense, r: np.ndarray,
                   held: np.ndarray) -> Optional[np.ndarray]:
        # Dense.kkt_point on this request's box: its checks, its solve, the same feasibility.
        if r.size != self.n or cache.held.size != self.n or self._key != cache.key:
            return None
        if (cache.any_held or np.count_nonzero(held)) and not np.array_equal(held, cache.held):
            return None
        self._magnitude = magnitude = np.abs(r)  # kept for the saturated mask
        dual_tol = self._tolerance * (1.0 + float(np.maximum.reduce(magnitude, initial=0.0)))
        x = cache.solve(r, self._lower, self._upper, held, dual_tol)
        return x if x is not None and self._feasible(x) else None

    def _feasible(self, x: np.ndarray) -> bool:
        # polytope.feasible on this request's box (NaN or Inf: left to report, the same x
        # and the caller's overflow guard, so what this returns is finite).
        limits = self.limits
        return feasible(x, self._lower, self._upper, self._tolerance, limits.max_bend1,
                        limits.max_bending, limits.average_min, limits.average_max)
