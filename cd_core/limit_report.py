"""
What the actuator limits did to one request (:class:`LimitReport`, seed section 4.4).

:meth:`cd_core.limits.ActuatorLimits.report` returns one per request; other constraint sets
(``cd_control.constrained_svd``) build it with their own masks.
"""

from typing import Optional, TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the limits import this module
    from cd_core.limits import ActuatorLimits

__all__ = ['LimitReport']


class LimitReport:
    """
    What the limits did to one request: the realized profile and which limits bound it.

    Built either with the masks (``at_range``, ``at_move``, ``at_bending``, ``at_average``),
    as other constraint sets do, or, by :class:`ActuatorLimits`, with the request, the previous
    profile and the limits, from which the masks are computed when asked for (the controller
    needs only ``saturated``: moved from the request). ``method`` says how the profile was
    found: 'none' (the request clipped to the box met every limit), 'active_set' or 'daqp'
    (the exact projection), 'failed' (no projection: a safe step, ``exact`` False).
    """

    __slots__ = ('realized', 'exact', 'method', '_masks', '_requested', '_previous', '_limits')

    def __init__(self, realized: np.ndarray, at_range: Optional[np.ndarray] = None,
                 at_move: Optional[np.ndarray] = None, at_bending: Optional[np.ndarray] = None,
                 at_average: bool = False, exact: bool = True, method: str = 'none', *,
                 requested: Optional[np.ndarray] = None, previous: Optional[np.ndarray] = None,
                 limits: Optional['ActuatorLimits'] = None) -> None:
        self.realized, self.exact, self.method = realized, exact, method
        self._masks = None if at_range is None or at_move is None or at_bending is None \
            else (at_range, at_move, at_bending, bool(at_average))
        self._requested, self._previous, self._limits = requested, previous, limits
        if self._masks is None and (requested is None or previous is None or limits is None):
            raise ValueError('LimitReport needs the masks, or the request, previous and limits')

    def _moved(self) -> np.ndarray:
        requested = self._requested
        assert requested is not None
        tol = 1e-12 * (1.0 + np.abs(requested))
        return np.asarray(np.abs(self.realized - requested) > tol)

    @property
    def saturated(self) -> np.ndarray:
        """Return a mask of the actuators held by any limit."""
        if self._masks is not None:
            return np.asarray(self._masks[0] | self._masks[1] | self._masks[2])
        return self._moved()

    @property
    def at_range(self) -> np.ndarray:
        """Return a mask of the actuators held at the range."""
        if self._masks is not None:
            return self._masks[0]
        limits = self._limits
        assert limits is not None and self._requested is not None
        x, tol = self.realized, 1e-12 * (1.0 + np.abs(self._requested))
        return np.asarray(self._moved() & ((x <= limits.minimum + tol)
                                           | (x >= limits.maximum - tol)))

    @property
    def at_move(self) -> np.ndarray:
        """Return a mask of the actuators held at the move limit (and not at the range)."""
        if self._masks is not None:
            return self._masks[1]
        limits = self._limits
        assert limits is not None and self._requested is not None and self._previous is not None
        tol = 1e-12 * (1.0 + np.abs(self._requested))
        return np.asarray(self._moved() & ~self.at_range & (
            np.abs(self.realized - self._previous) >= limits.max_move - tol))

    @property
    def at_bending(self) -> np.ndarray:
        """Return a mask of the actuators moved by the bend or average limits only."""
        if self._masks is not None:
            return self._masks[2]
        return np.asarray(self._moved() & ~self.at_range & ~self.at_move)

    @property
    def at_average(self) -> bool:
        """Return whether the average band bound the profile."""
        if self._masks is not None:
            return self._masks[3]
        x, limits = self.realized, self._limits
        assert limits is not None
        if not (x.size and limits._has_average and np.any(self._moved())):
            return False
        mean = float(np.mean(x))
        band_tol = 1e-9 * (1.0 + abs(mean))
        return mean <= limits.average_min + band_tol or mean >= limits.average_max - band_tol
