"""
How a sample of the SVD controller meets its actuator limits, the cheapest way first.

1. fused (:mod:`cd_core.fused_limits`): the last sample's active set again, as one affine map
   of the mode command; tried before anything else after a sample whose warm path found its
   active set reused;
2. the quick test :meth:`~cd_core.limits.ActuatorLimits.admits`: no limit binds, the request
   is realized as it is (the controller's own path);
3. warm (:mod:`cd_core.warm_limits`): the cached active set's KKT solve on the request;
4. :meth:`~cd_core.limits.ActuatorLimits.report`: the exact projection (dual active set, daqp).

Paths 1 and 3 run for plain :class:`~cd_core.limits.ActuatorLimits` only: a subclass (the
mode-space projection of :mod:`cd_control.constrained_svd`) has its own report.
"""

from typing import Optional, Tuple

from cd_core.fused_limits import FusedLimits
from cd_core.limits import ActuatorLimits
from cd_core.warm_limits import WarmLimits
import numpy as np

__all__ = ['LimitPaths', 'request']


def request(command: np.ndarray, v_product: np.ndarray, u_perp: np.ndarray) -> np.ndarray:
    """Return the requested setpoints V c + u_perp (n,), float64, for a mode command c."""
    requested: np.ndarray
    if v_product.dtype == command.dtype:
        requested = np.dot(v_product, command)  # matmul's product, a little cheaper
    else:
        requested = (v_product @ command.astype(v_product.dtype)).astype(float)
    requested += u_perp
    return requested


class LimitPaths:
    """
    The fused and warm forms of a controller's limits, made when first used.

    Parameters
    ----------
    n : int
        The number of actuator zones.

    """

    def __init__(self, n: int) -> None:
        self.n = n
        self._warm: Optional[WarmLimits] = None
        self._fused: Optional[FusedLimits] = None
        #: The last sample's active set was found reused (finite, float64, no zone held).
        self.fuse_next = False

    def fused(self, limits: ActuatorLimits, command: np.ndarray, previous: np.ndarray,
              v_product: np.ndarray, u_perp: np.ndarray,
              held: Optional[np.ndarray]) -> Optional[Tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Return the fused path's (realized, saturated, realized modes), or None."""
        if type(limits) is not ActuatorLimits or held is not None:
            return None
        if self._fused is None or self._fused.limits is not limits:
            self._fused = FusedLimits(limits, self.n)
        return self._fused.project(command, previous, v_product, u_perp)

    def plain(self, limits: ActuatorLimits, command: np.ndarray, previous: np.ndarray,
              v_product: np.ndarray, u_perp: np.ndarray,
              held: Optional[np.ndarray]) -> Tuple[np.ndarray, np.ndarray, bool, bool]:
        """
        Return the request V c + u_perp met by the limits: paths 2 to 4.

        ``held`` is the mask of the zones off control, None when there are none.

        Returns
        -------
        realized, saturated : numpy.ndarray
            The profile (n,) and the mask of the zones the limits moved.
        finite : bool
            Whether the profile is known finite (else the caller checks it).
        admitted : bool
            Whether the request met every limit as it was (realized is the request).

        """
        requested = request(command, v_product, u_perp)
        if (limits.admits(requested, previous) if held is None
                else limits.admits(requested, previous, held)):
            self.fuse_next = False
            # ActuatorLimits admits finite requests only.
            return requested, np.zeros(requested.size, bool), type(limits) is ActuatorLimits, True
        realized, saturated, finite = self.limited(limits, requested, previous, held)
        # The fused path next, once the warm path found the set reused (a set that changes
        # every sample is not worth its build): float64, no zone held.
        self.fuse_next = finite and held is None and v_product.dtype == command.dtype
        return realized, saturated, finite, False

    def limited(self, limits: ActuatorLimits, requested: np.ndarray, previous: np.ndarray,
                held: Optional[np.ndarray]) -> Tuple[np.ndarray, np.ndarray, bool]:
        """Return the realized profile, saturated mask and whether the profile is finite."""
        if type(limits) is ActuatorLimits:  # its warm path, if the last active set holds
            if self._warm is None or self._warm.limits is not limits:
                self._warm = WarmLimits(limits, self.n)
            found = self._warm.report(requested, previous, held)
            if found is not None:
                return found + (True,)  # the warm path returns finite profiles only
        report = (limits.report(requested, previous) if held is None
                  else limits.report(requested, previous, held))
        return report.realized, report.saturated, False
