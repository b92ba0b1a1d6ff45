"""
The controller's binding-limit sample as one affine map of its mode command (a fused warm path).

While the cached active set of :class:`cd_core.limits.ActuatorLimits` (``stats.active.cache``,
:class:`cd_core.polytope.Dense`: rows C, k x n, with G^-1 = (C C^T)^-1) still holds and fixes
no zone (no box-active or held zone: bending, bend1 and average rows only), the projection of
the request r = V c + u_perp, c the mode command, is

    x = r - C^T lambda,   lambda = G^-1 (C r - b) = K c + k0,
    K = G^-1 (C V),  k0 = G^-1 (C u_perp - b),

and the realized modes are V^T (x - u_perp) = c - (C V)^T lambda (V^T V = I, V^T u_perp = 0).
:class:`FusedLimits` forms -diag(s) K and -diag(s) k0 once per (active set, V, u_perp), s the
rows' sides, in O(k^2 r + k n) from the stencils (the controller builds them once the warm path
has reused the set: not for sets that change every sample), so a sample is the request
r = V c + u_perp (the plain path's own product, bit for bit, on the controller's V: a stacked
copy [V; diag(s) K] saves a call but was read cold, 3-4 us a sample in the benchmark's loop,
whose other products keep that V in the cache), one product of k x r for the oriented
multipliers, one of k x (n + r) for C^T lambda and (C V)^T lambda, and the checks. It holds
about k (n + 2 r) + 5 n floats.

The checks are :meth:`Dense.kkt_point`'s, one of them stricter: every oriented multiplier
>= 0 (``kkt_point`` allows -tolerance (1 + max |r|)), and x inside every limit to the same
tolerance (range and move as max |x| and max |x - previous|, bend1, bending, average). Their
maxima come from one reduction over a buffer with a row per check (numpy calls, not flops,
are the cost at n = 130), with the same values, so the same decisions, as one per check. A
request inside every limit has some multiplier < 0 (lambda^T G lambda = lambda^T (C r - b) <= 0
when all are >= 0, so lambda = 0), so it is never taken here: the caller's plain path then runs
``admits`` and returns it unchanged, as before. On any failure the caller runs its plain path
(``admits``, :class:`cd_core.warm_limits.WarmLimits`, ``report``): the decisions are those of
``report`` except at exact ties, the values the same up to rounding
(test/test_fused_limits.py).
"""

import math
from typing import Optional, Tuple

from cd_core.limits import ActuatorLimits
from cd_core.polytope import D2, Dense
import numpy as np

__all__ = ['FusedLimits']

#: Relative threshold of the saturated mask (LimitReport.saturated: |x - r| > 1e-12 (1 + |r|)).
_MOVED = 1e-12


class FusedLimits:
    """
    The limits' cached active set as an affine map of a controller's mode command.

    Parameters
    ----------
    limits : ActuatorLimits
        The limits (no picketing penalty); their ``stats`` are shared (``projections`` counted).
    n : int
        The number of zones.

    Attributes
    ----------
    samples : int
        Samples this path returned (a count for tests and benchmarks).

    """

    def __init__(self, limits: ActuatorLimits, n: int) -> None:
        self.limits, self.n, self.samples = limits, n, 0
        self._key = (limits.max_bend1, limits.max_bending, limits.average_min,
                     limits.average_max)
        self._built: Tuple[object, ...] = ()  # (cache, V, u_perp) of the maps below
        self._gain = self._offset = self._pull = np.empty((0, 0))
        self._tolerance = limits.tolerance
        self._range = limits.minimum > -math.inf or limits.maximum < math.inf
        self._move = limits.max_move < math.inf
        self._average = math.isfinite(limits.average_min) or math.isfinite(limits.average_max)
        self._bend1 = n >= 2 and math.isfinite(limits.max_bend1)
        self._bending = n >= 3 and math.isfinite(limits.max_bending)
        self._ones, self._relative = np.ones(n), np.full(n, _MOVED)
        # With range limits, an x with max |x| <= min(maximum, -minimum) meets them: one test.
        self._radius = min(limits.maximum, -limits.minimum)
        self._checks = np.zeros((0, n))  # rows of the checks, reduced in one call (_build)

    def _fits(self, cache: Dense) -> bool:
        """Return whether the cached set fixes no zone and belongs to these limits."""
        return (not cache.any_fixed and not cache.any_held and cache.key == self._key
                and cache.held.size == self.n and cache.rows.shape[0] > 0
                and self.limits.picketing_weight == 0.0)

    def _build(self, cache: Dense, v: np.ndarray, u_perp: np.ndarray) -> None:
        """Form -diag(s) K, -s k0 and -diag(s) [C, C V] (s the sides; negated: see project)."""
        n, r = v.shape
        rows, sides = cache.rows, cache.row_sides[:, None]
        k_stencil = cache.starts.size
        cv = np.empty((rows.shape[0], r))
        # C V from the stencils (three zones each; a padded bend1 stencil ends in a zero).
        places = np.minimum(cache.starts[:, None] + np.arange(3), n - 1)
        cv[:k_stencil] = np.einsum('ij,ijr->ir', cache.stencils, v[places])
        if cache.average:
            cv[-1] = rows[-1] @ v
        self._gain = -sides * (cache.inverse @ cv)
        self._offset = -cache.row_sides * (cache.inverse @ (rows @ u_perp - cache.bound))
        self._pull = -sides * np.hstack([rows, cv])
        # One row per check, zero-padded (a padding 0 changes no maximum of these rows): |x|,
        # |x - previous|, |first differences|, |second differences|, -oriented multipliers.
        checks = 2 + self._move + self._bend1 + self._bending
        self._checks = np.zeros((checks, max(n, rows.shape[0])))
        self._built = (cache, v, u_perp)

    def project(self, command: np.ndarray, previous: np.ndarray, v: np.ndarray,
                u_perp: np.ndarray) -> Optional[Tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """
        Return (realized, saturated, realized modes) if the cached active set still holds.

        Parameters
        ----------
        command : numpy.ndarray
            The mode command c (r,); the request is V c + u_perp.
        previous : numpy.ndarray
            The previous profile (n,), no zone held.
        v, u_perp : numpy.ndarray
            V (n x r, orthonormal columns) and u_perp (n,); the maps are rebuilt when either
            is another object than last time (they are replaced, never changed in place).

        Returns
        -------
        tuple of numpy.ndarray or None
            The projection x (n,), finite; the mask of the zones it moved from the request;
            V^T (x - u_perp) (r,). None when there is no usable cached set or it does not
            hold at this request (nothing counted then).

        """
        warm = self.limits.stats.active
        cache = None if warm is None else warm.cache
        built = self._built
        if not built or built[0] is not cache or built[1] is not v or built[2] is not u_perp:
            if cache is None or not self._fits(cache):
                return None
            self._build(cache, v, u_perp)
        n, gain = self.n, self._gain
        # np.dot: the BLAS products of matmul, bit for bit, at 0.1-0.3 us less per call.
        requested = np.dot(v, command)  # the request as the plain path makes it, bit for bit
        requested += u_perp
        # The negated oriented multipliers, right into the row of their check (-lambda > 0 is
        # a wrong sign); (-lambda) (-diag(s) [C, C V]) is exactly C^T lambda, (C V)^T lambda.
        negated = np.dot(gain, command, out=self._checks[-1, :gain.shape[0]])
        negated += self._offset
        pull = np.dot(negated, self._pull)
        moved = pull[:n]
        x = np.subtract(requested, moved)
        if not self._feasible(x, previous):
            return None
        self.limits.stats.projections += 1
        self.samples += 1
        np.abs(moved, out=moved)
        slack = np.abs(requested)  # |r|, for the mask only: the mask's tolerance
        np.add(self._ones, slack, out=slack)
        saturated = np.greater(moved, np.multiply(self._relative, slack, out=slack))
        return x, saturated, np.subtract(command, pull[n:])

    def _feasible(self, x: np.ndarray, previous: np.ndarray) -> bool:
        """Return whether x meets every limit to the tolerance and every multiplier >= 0."""
        # The rows of the checks, then their maxima in one reduction (about the cost of one
        # per check): the values of polytope._feasible's tests, so the same decisions.
        limits, n, checks = self.limits, self.n, self._checks
        np.abs(x, out=checks[0])
        row = 1
        if self._move:
            step = np.subtract(x, previous, out=checks[1])
            np.abs(step, out=step)
            row = 2
        if self._bend1:
            step = np.subtract(x[1:], x[:-1], out=checks[row, :n - 1])
            np.abs(step, out=step)
            row += 1
        if self._bending:
            np.abs(np.correlate(x, D2, 'valid'), out=checks[row, :n - 2])
        peaks = np.maximum.reduce(checks, axis=1).tolist()
        # Some oriented multiplier < 0 (stricter than kkt_point's test); a NaN one makes x NaN,
        # which the tolerance's test below finds.
        if peaks[-1] > 0.0:
            return False
        tol = self._tolerance * (1.0 + peaks[0])
        if not math.isfinite(tol):  # a NaN or Inf: left to the plain path
            return False
        # Range: |x| within the narrower side admits x; otherwise the two exact tests.
        if self._range and not peaks[0] <= self._radius + tol and (
                np.minimum.reduce(x) < limits.minimum - tol
                or np.maximum.reduce(x) > limits.maximum + tol):
            return False
        if self._move and peaks[1] > limits.max_move + tol:
            return False
        if self._average and not (limits.average_min - tol <= np.add.reduce(x) / n
                                  <= limits.average_max + tol):
            return False
        if self._bend1 and peaks[1 + self._move] > limits.max_bend1 + tol:
            return False
        return not self._bending or peaks[-2] <= limits.max_bending + tol
