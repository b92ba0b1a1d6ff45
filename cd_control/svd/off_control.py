"""
Actuators off control, live: the decoupling without the off zones, and a stuck-zone detector.

A zone taken off control (dead, stuck, or set off by the operator) holds its position; the
controller goes on with the rest. With P_CD = U diag(sigma) V^T (economy, seed eq. 2), the
plant seen by the remaining zones is the column subset

    P_on = P_CD[:, on] = U (diag(sigma) V[on, :]^T) = U M,

so its economy SVD comes from the SVD of the small r x n_on matrix M = W S Z^T:
P_on = (U W) S Z^T. That costs one r x n_on SVD and one m x r x n_on product (no m x n
decomposition), a few milliseconds at 650 x 130. The new V is Z on the remaining zones and
zero on the off ones, so u = u_perp + V v never moves an off zone. For IMC designs the mode
controllers follow from the new singular values (k_i = k / sigma_i, eq. 25) and by Corollary 8
the robust-performance mu of every mode is unchanged; the epsilon mask is re-applied to the
new singular values. Nothing here imports rclpy.
"""

from dataclasses import replace
from typing import Optional, Sequence, Tuple

from cd_control.svd.design_input import ControllerDesign, DesignRejected, IMC_METHODS
import numpy as np

__all__ = ['off_mask', 'reduced_design', 'reduced_svd', 'StuckZoneDetector']


def off_mask(zones: Sequence[int], n_actuators: int) -> np.ndarray:
    """
    Return the boolean mask (n,) of the zone indices ``zones`` (0-based).

    Raises
    ------
    ValueError
        For an index outside 0 .. n - 1, a repeated index, or all zones off.

    """
    zones = [int(z) for z in zones]
    bad = [z for z in zones if not 0 <= z < n_actuators]
    if bad:
        raise ValueError(f'zones {bad} are outside 0 .. {n_actuators - 1}')
    if len(set(zones)) != len(zones):
        raise ValueError(f'zones {zones} repeat an index')
    if len(zones) >= n_actuators:
        raise ValueError('every zone off control: nothing left to control')
    mask = np.zeros(n_actuators, dtype=bool)
    mask[zones] = True
    return mask


def reduced_svd(u: np.ndarray, sigma: np.ndarray, v: np.ndarray,
                off: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return the economy SVD (U', sigma', V') of P_CD without the columns of the off zones.

    Parameters
    ----------
    u, sigma, v : numpy.ndarray
        The full design's U (m x r), sigma (r,), V (n x r), P_CD = U diag(sigma) V^T.
    off : numpy.ndarray
        Boolean mask (n,) of zones off control.

    Returns
    -------
    tuple of numpy.ndarray
        U' (m x k), sigma' (k,) non-increasing, V' (n x k) with zero rows at the off zones,
        k = min(r, n_on); the largest entry of each V' column is positive (the design's sign
        convention, so the result is deterministic).

    """
    on = ~np.asarray(off, dtype=bool)
    small = sigma[:, None] * v[on].T  # M = diag(sigma) V_on^T, r x n_on
    w, s, zt = np.linalg.svd(small, full_matrices=False)
    u_new = u @ w
    v_new = np.zeros((v.shape[0], s.size))
    v_new[on] = zt.T
    peak = np.argmax(np.abs(v_new), axis=0)
    signs = np.where(v_new[peak, np.arange(s.size)] < 0, -1.0, 1.0)
    return u_new * signs, s, v_new * signs


def reduced_design(design: ControllerDesign, off: np.ndarray) -> ControllerDesign:
    """
    Return the design for the zones left on control (the full design when none is off).

    Raises
    ------
    DesignRejected
        For a design whose mode controllers cannot be rebuilt from new singular values (the
        full-order and full-block methods carry their own per-mode controllers).

    """
    off = np.asarray(off, dtype=bool)
    if not np.any(off):
        return design
    if design.method not in IMC_METHODS:
        raise DesignRejected(f"zones off control need an IMC design ({', '.join(IMC_METHODS)}); "
                             f"'{design.method}' carries fixed per-mode controllers")
    u, sigma, v = reduced_svd(design.u, design.sigma, design.v, off)
    summary = dict(design.summary, off_control=[int(z) for z in np.flatnonzero(off)])
    return replace(design, u=u, v=v, sigma=sigma, modes=None, summary=summary)


class StuckZoneDetector:
    """
    Flag zones whose positions do not follow their setpoints.

    A zone is flagged after ``samples`` samples in which its reported position differs from
    the setpoint sent for it by more than ``tolerance`` while most zones follow theirs (so a
    plant that holds every actuator, e.g. one not yet stepping, flags nothing). A sample in
    which the zone was asked to move and did resets its count; a sample in which it was not
    asked to move (setpoint within ``tolerance`` of the previous position, e.g. right after
    the controller re-anchored on the positions) leaves the count as it is. A zone at a limit
    of the plant that the controller does not know is flagged too: it does not follow either.
    A flagged zone stays flagged until :meth:`clear`.

    Parameters
    ----------
    n_actuators : int
        Number of zones n.
    tolerance : float
        Largest |position - setpoint| of a working zone (actuator units, > 0).
    samples : int
        Consecutive mismatching samples before a zone is flagged (>= 1).

    """

    def __init__(self, n_actuators: int, tolerance: float = 1e-3, samples: int = 3) -> None:
        if not (tolerance > 0 and samples >= 1):
            raise ValueError('tolerance must be > 0 and samples >= 1')
        self.tolerance, self.samples = float(tolerance), int(samples)
        self._count = np.zeros(n_actuators, dtype=int)
        self.flagged = np.zeros(n_actuators, dtype=bool)

    def update(self, setpoints: np.ndarray, positions: np.ndarray,
               previous: Optional[np.ndarray] = None) -> np.ndarray:
        """
        Compare one sample's setpoints with the positions they produced; return the flags.

        ``previous`` are the positions before those setpoints (None: every zone counts as
        asked to move).
        """
        setpoints, positions = np.asarray(setpoints), np.asarray(positions)
        miss = np.abs(positions - setpoints) > self.tolerance
        if np.count_nonzero(miss) > miss.size // 2:
            return self.flagged.copy()  # most zones off their setpoints: not a zone fault
        asked = (np.ones(miss.size, dtype=bool) if previous is None
                 else np.abs(setpoints - np.asarray(previous)) > self.tolerance)
        self._count = np.where(miss, self._count + 1, np.where(asked, 0, self._count))
        self.flagged |= self._count >= self.samples
        return self.flagged.copy()

    def clear(self, zones=None) -> None:
        """Forget the flags (of ``zones``, or all)."""
        index = slice(None) if zones is None else np.asarray(zones, dtype=int)
        self.flagged[index] = False
        self._count[index] = 0
