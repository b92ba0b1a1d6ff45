"""
MD/CD separation: the CD profile estimate from a scanning gauge's zigzag measurements.

A scan gives z_s,i = c_i + md(t_s,i) + noise at lane i and time t_s,i; MD (time) and CD
(space) variation are mixed. Two estimators of c, both run by a mill on a real scanner's data:

* :class:`ExponentialFilter`, the classic one: the scan's mean is its MD estimate; the scan
  minus its mean is filtered over scans, c <- alpha (z_s - mean z_s) + (1 - alpha) c. MD that
  varies within a scan (drift during a 20 s traverse) stays in, as a tilt that alternates with
  the scan direction; alpha < 1 averages it down at the cost of lag.
* :class:`ZigzagLeastSquares`: least squares over the last W scans with md(t) piecewise linear
  in time, knots at the scan turnarounds (W + 1 values), and c constant over the window:

      min_{c, b} sum_s,i (z_s,i - c_i - sum_k b_k h_k(t_s,i))^2,   h_k the hat functions.

  For fixed b the optimal c_i is the mean over scans of z - H b at lane i; eliminating c
  leaves a least-squares problem in the W + 1 knot values only (a forward and a backward scan
  see each lane at different times, which is what identifies the MD ramp). Cost per scan:
  O(W m) plus a (W + 1)-column least squares. The newest scan minus its fitted MD is then
  filtered over scans like the classic one. A CD tilt and an MD triangle wave at the scan
  rate are the same data (the one ambiguity of the zigzag): a light penalty on the knots'
  second differences takes the smooth reading. MD linear in time is removed exactly; MD
  faster than a scan and the noise remain, filtered.

Both return a zero-mean CD profile: a constant is MD or CD alike (MD control takes it).
Nothing here imports rclpy.
"""

from collections import deque
from typing import Deque, Optional, Tuple

import numpy as np

__all__ = ['ExponentialFilter', 'ZigzagLeastSquares']

#: Weight of the knots' second differences against m data points of weight 1 per scan.
_SMOOTHING = 1.0


def _in_lane_order(values: np.ndarray, lanes: np.ndarray, n_lanes: int) -> np.ndarray:
    values, lanes = np.asarray(values, dtype=float), np.asarray(lanes, dtype=int)
    if values.shape != lanes.shape or values.ndim != 1:
        raise ValueError(f'values {values.shape} and lanes {lanes.shape} must be equal 1-D')
    if lanes.size != n_lanes or np.any(np.sort(lanes) != np.arange(n_lanes)):
        raise ValueError(f'a scan must visit each of the {n_lanes} lanes once')
    if not np.all(np.isfinite(values)):
        raise ValueError('scan values must be finite')
    ordered = np.empty(n_lanes)
    ordered[lanes] = values
    return ordered


class ExponentialFilter:
    """
    The standard MD/CD separation: scan mean removed, exponential filter over scans.

    Parameters
    ----------
    n_lanes : int
        Lanes m.
    alpha : float
        Filter weight of the newest scan, 0 < alpha <= 1 (1: no filtering).

    """

    def __init__(self, n_lanes: int, alpha: float = 0.5) -> None:
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f'alpha must be in (0, 1], got {alpha}')
        self.n_lanes, self.alpha = int(n_lanes), float(alpha)
        self.estimate: Optional[np.ndarray] = None

    def update(self, values: np.ndarray, lanes: np.ndarray,
               times_s: Optional[np.ndarray] = None) -> np.ndarray:
        """Take one scan (values and lanes in the order measured); return the CD estimate."""
        scan = _in_lane_order(values, lanes, self.n_lanes)
        scan = scan - scan.mean()
        if self.estimate is None:
            self.estimate = scan
        else:
            self.estimate = self.alpha * scan + (1.0 - self.alpha) * self.estimate
        return self.estimate.copy()


class ZigzagLeastSquares:
    """
    MD/CD separation by least squares over the zigzag of the last ``window`` scans.

    The fit gives the MD knots; the newest scan minus its fitted MD (and its mean) is then
    filtered over scans as in :class:`ExponentialFilter` with the same ``alpha``, so the two
    differ only in what is taken for MD.

    Parameters
    ----------
    n_lanes : int
        Lanes m.
    window : int
        Scans W >= 2 in the fit (a forward and a backward one at least).
    alpha : float
        Filter weight of the newest corrected scan, 0 < alpha <= 1.

    """

    def __init__(self, n_lanes: int, window: int = 4, alpha: float = 0.5) -> None:
        if window < 2:
            raise ValueError(f'window must be >= 2 scans, got {window}')
        self.n_lanes, self.window = int(n_lanes), int(window)
        self._scans: Deque[Tuple[np.ndarray, np.ndarray]] = deque(maxlen=self.window)
        self._filter = ExponentialFilter(n_lanes, alpha)
        self.md_knots: Optional[np.ndarray] = None

    @property
    def estimate(self) -> Optional[np.ndarray]:
        """Return the last CD profile found, shape (m,); None before the first scan."""
        return self._filter.estimate

    def update(self, values: np.ndarray, lanes: np.ndarray, times_s: np.ndarray) -> np.ndarray:
        """Take one scan with its measurement times (s); return the CD estimate (m,)."""
        scan = _in_lane_order(values, lanes, self.n_lanes)
        times = _in_lane_order(times_s, lanes, self.n_lanes)
        self._scans.append((scan, times))
        if len(self._scans) == 1:  # one scan cannot separate: as the classic filter
            return self._filter.update(scan, np.arange(self.n_lanes))
        corrected = self._md_corrected()
        return self._filter.update(corrected, np.arange(self.n_lanes))

    def _md_corrected(self) -> np.ndarray:
        z = np.stack([s for s, _ in self._scans])  # (W, m) in lane order
        t = np.stack([tt for _, tt in self._scans])
        # Knots at the turnarounds: halfway between one scan's last point and the next's first.
        ends, starts = t.max(axis=1), t.min(axis=1)
        knots = np.concatenate([[starts[0]], 0.5 * (ends[:-1] + starts[1:]), [ends[-1]]])
        identity = np.eye(knots.size)
        basis = np.stack([np.interp(t, knots, identity[k]) for k in range(knots.size)],
                         axis=-1)  # (W, m, K)
        # Eliminate c: remove the per-lane mean over scans from data and basis.
        z_c = z - z.mean(axis=0)
        h_c = basis - basis.mean(axis=0)
        # A CD tilt and an MD triangle wave at the scan rate make the same data; second
        # differences of the knots, weighted lightly, pick the smooth MD (the tilt stays CD).
        k = knots.size
        spans = np.diff(knots) / np.mean(np.diff(knots))  # divided differences: 0 on ramps
        smooth = _SMOOTHING * (identity[:-2] / spans[:-1, None] + identity[2:] / spans[1:, None]
                               - identity[1:-1] * (1 / spans[:-1] + 1 / spans[1:])[:, None])
        lhs = np.vstack([h_c.reshape(-1, k), smooth])
        rhs = np.concatenate([z_c.ravel(), np.zeros(k - 2)])
        b = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
        self.md_knots = b
        return np.asarray(z[-1] - basis[-1] @ b)
