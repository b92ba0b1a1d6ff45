"""
CD performance monitoring figures (pure numpy, no rclpy): used by ``cd_monitor`` and ``analyze``.

- :func:`variance_split`: the variance of a window of scans (scans x lanes) split into MD (the
  scan averages), CD (the lane averages over the window) and residual, in the manner of TAPPI
  TIP 1101 (two-way analysis of variance: total = MD + CD + residual, exactly, population
  variances about the grand mean); CD 2-sigma = 2 sqrt(CD variance).
- :func:`spatial_spectrum` and :func:`controllable_cutoff`: the one-sided power spectrum of a
  profile across the sheet (cycles per lane; the powers sum to the profile's variance,
  Parseval) split at the controllable cut-off, the highest spatial frequency at which a
  controlled U column (sigma_i > epsilon) has its peak; :func:`reachable_split` gives the exact
  split by projection on the controlled U columns (what an integrating SVD controller removes).
- :func:`picketing_index`: sum (u_{j-1} - 2 u_j + u_{j+1})^2 / (16 sum (u_j - mean u)^2), in
  [0, 1): 0 for a straight profile, (n - 2)/n for a pure alternating (picket-fence) one.
- :class:`Cusum`: one-sided upper CUSUM of the per-scan CD 2-sigma against a baseline (mean and
  standard deviation of the first settled window of ``baseline_samples`` scans), alarm when
  S > h.
- :class:`ModelMismatch`: per controlled mode, the measured profile change U_i^T (y_k - y_k-1)
  against the change the model predicts from the actuator moves (sigma_i V_i^T u through the
  sampled first-order-plus-dead-time response of :mod:`cd_core.fopdt`); the gain ratio per mode
  and the relative residual over a window.
"""

from collections import deque
from dataclasses import dataclass
import math
from typing import Deque, Dict, Optional, Tuple

from cd_core.fopdt import DelayLine, SampledFopdt
from cd_core.limits import bending
import numpy as np

__all__ = ['Cusum', 'ModelMismatch', 'VarianceSplit', 'controllable_cutoff',
           'picketing_index', 'reachable_split', 'spatial_spectrum', 'spectrum_split',
           'variance_split']


@dataclass(frozen=True)
class VarianceSplit:
    """Variances (profile units squared) of a window of scans; total = md + cd + residual."""

    total: float
    md: float
    cd: float
    residual: float

    @property
    def cd_2sigma(self) -> float:
        """Return 2 sqrt(CD variance): the 2-sigma of the window's average CD profile."""
        return 2.0 * math.sqrt(self.cd)


def variance_split(scans: np.ndarray) -> VarianceSplit:
    """
    Split the variance of scans (k scans x m lanes, finite) into MD, CD and residual.

    MD profile: each scan's mean minus the grand mean; CD profile: each lane's mean over the
    scans minus the grand mean; residual: what is left. The three are orthogonal, so their
    mean squares add up to the total variance.
    """
    y = np.atleast_2d(np.asarray(scans, dtype=float))
    grand = y.mean()
    md = y.mean(axis=1) - grand
    cd = y.mean(axis=0) - grand
    residual = y - grand - md[:, None] - cd[None, :]
    return VarianceSplit(total=float(np.mean((y - grand) ** 2)), md=float(np.mean(md ** 2)),
                         cd=float(np.mean(cd ** 2)), residual=float(np.mean(residual ** 2)))


def spatial_spectrum(profile: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (frequencies in cycles per lane, one-sided power) of a profile about its mean.

    The powers sum to the profile's variance across the lanes (np.var), so a cosine of
    amplitude a at a frequency k/m (0 < k < m/2) has power a^2/2.
    """
    y = np.asarray(profile, dtype=float)
    m = y.size
    coefficients = np.fft.rfft(y - y.mean())
    power = np.abs(coefficients) ** 2 / m ** 2
    power[1:(m + 1) // 2] *= 2.0  # one-sided: the negative frequencies folded in
    return np.fft.rfftfreq(m), power


def controllable_cutoff(u_matrix: np.ndarray, controlled: np.ndarray) -> float:
    """
    Return the controllable cut-off (cycles per lane) of the controlled U columns.

    The highest of the frequencies at which each controlled column's spectrum peaks; NaN
    when no mode is controlled.
    """
    columns = np.asarray(u_matrix, dtype=float)[:, np.asarray(controlled, dtype=bool)]
    if columns.shape[1] == 0:
        return math.nan
    centred = columns - columns.mean(axis=0)
    power = np.abs(np.fft.rfft(centred, axis=0)) ** 2
    freqs = np.fft.rfftfreq(columns.shape[0])
    return float(freqs[np.argmax(power, axis=0)].max())


def spectrum_split(profile: np.ndarray, cutoff: float) -> Tuple[float, float]:
    """Return (power at or below the cut-off, power above it) of a profile's spectrum."""
    freqs, power = spatial_spectrum(profile)
    below = freqs <= cutoff * (1.0 + 1e-12)
    return float(power[below].sum()), float(power[~below].sum())


def reachable_split(profile: np.ndarray, controlled_u: np.ndarray) -> Tuple[float, float]:
    """
    Return the variances of the parts of a profile inside and outside span(U_c).

    Inside is U_c U_c^T y, what the controlled modes can reach; outside is (I - U_c U_c^T) y,
    the best achievable profile (:func:`cd_core.metrics.best_achievable`). Variances about
    each part's mean, as 2-sigma uses.
    """
    y = np.asarray(profile, dtype=float)
    inside = controlled_u @ (controlled_u.T @ y)
    return float(np.var(inside)), float(np.var(y - inside))


def picketing_index(positions: np.ndarray) -> float:
    """Return the picketing index of an actuator profile (0 if it is constant)."""
    u = np.asarray(positions, dtype=float)
    spread = float(np.sum((u - u.mean()) ** 2))
    if u.size < 3 or spread == 0.0:
        return 0.0
    return float(np.sum(bending(u) ** 2) / (16.0 * spread))


class Cusum:
    """
    One-sided upper CUSUM of a figure against its baseline: S_k = max(0, S_k-1 + x_k - mu - K).

    Parameters
    ----------
    baseline_samples : int
        The samples that set the baseline mean mu and deviation s: the first window of this
        many consecutive samples (after a reset) that has settled.
    settle_t : float
        A window has settled when the means of its two halves differ by at most ``settle_t``
        standard errors (a two-sample t statistic, |m2 - m1| / (s sqrt(4 / n)); 2 by default:
        a stationary figure passes about 95 % of windows, a miss only delays the baseline).
        Why: a baseline taken during the start-up transient (a streak being removed) has an
        inflated mean and deviation, and the CUSUM would miss a later real loss of
        performance. ``math.inf`` takes the first window, settled or not.
    k_sigma, h_sigma : float
        Allowance K = k_sigma s and alarm threshold h = h_sigma s (0.5 and 5: a shift of one
        deviation is found in about 10 samples, Montgomery's rule of thumb).
    min_relative_sigma : float
        Floor of s relative to mu: a noise-free simulation has s = 0 and would alarm on
        rounding.

    """

    def __init__(self, baseline_samples: int = 30, k_sigma: float = 0.5, h_sigma: float = 5.0,
                 min_relative_sigma: float = 0.01, settle_t: float = 2.0) -> None:
        if baseline_samples < 2:
            raise ValueError(f'baseline_samples must be >= 2, got {baseline_samples}')
        if not settle_t > 0:
            raise ValueError(f'settle_t must be > 0, got {settle_t}')
        self.baseline_samples = int(baseline_samples)
        self.settle_t = float(settle_t)
        self.k_sigma, self.h_sigma = float(k_sigma), float(h_sigma)
        self.min_relative_sigma = float(min_relative_sigma)
        self.reset()

    def reset(self) -> None:
        """Forget the baseline and the sum: the next samples set a new baseline."""
        self._baseline: Deque[float] = deque(maxlen=self.baseline_samples)
        self.settled = False
        self.mean = self.sigma = math.nan
        self.statistic = 0.0
        self.alarm = False

    def update(self, value: float) -> bool:
        """Take one sample; return whether the alarm is on (it stays on until reset)."""
        if not self.settled:
            self._baseline.append(float(value))
            if len(self._baseline) == self.baseline_samples:
                self._try_baseline(np.array(self._baseline))
            return self.alarm
        self.statistic = max(0.0, self.statistic + value - self.mean - self.k_sigma * self.sigma)
        self.alarm = self.alarm or self.statistic > self.h_sigma * self.sigma
        return self.alarm

    def _try_baseline(self, window: np.ndarray) -> None:
        """Take ``window`` as the baseline if its two halves agree (see ``settle_t``)."""
        mean = float(np.mean(window))
        sigma = max(float(np.std(window, ddof=1)), self.min_relative_sigma * abs(mean))
        half = window.size // 2
        shift = abs(float(np.mean(window[-half:]) - np.mean(window[:half])))
        if shift <= self.settle_t * sigma * math.sqrt(2.0 / half):
            self.mean, self.sigma, self.settled = mean, sigma, True


class ModelMismatch:
    """
    Measured against predicted profile change per mode, over a sliding window.

    Parameters
    ----------
    u_matrix, v_matrix : numpy.ndarray
        The design's U (m x r) and V (n x r).
    sigma : numpy.ndarray
        Singular values (r,).
    controlled : numpy.ndarray
        Mask of the controlled modes (r,); only they are compared.
    dynamics : SampledFopdt
        The design's p(s) sampled at T (:mod:`cd_core.fopdt`, a fractional dead time too).
    window : int
        Samples in the sliding window.

    """

    def __init__(self, u_matrix: np.ndarray, v_matrix: np.ndarray, sigma: np.ndarray,
                 controlled: np.ndarray, dynamics: SampledFopdt,
                 window: int = 30) -> None:
        mask = np.asarray(controlled, dtype=bool)
        self._u = np.asarray(u_matrix, dtype=float)[:, mask]
        self._gain_v = (np.asarray(v_matrix, dtype=float)[:, mask]
                        * np.asarray(sigma, dtype=float)[mask])
        self.dynamics = dynamics
        self._window: Deque[Tuple[np.ndarray, np.ndarray]] = deque(maxlen=int(window))
        self._line: Optional[DelayLine] = None
        self._last_modes: Optional[np.ndarray] = None

    def update(self, positions: np.ndarray, profile: Optional[np.ndarray]) -> None:
        """
        Take the positions applied over the last sample and the profile at its end.

        The first call only sets the predictor at steady state on those positions (the
        history before is unknown) and the reference profile. A profile of None (one that
        could not be used) advances the predictor and compares nothing until the next two.
        """
        drive = self._gain_v.T @ np.asarray(positions, dtype=float)
        modes = None if profile is None else self._u.T @ np.asarray(profile, dtype=float)
        if self._line is None:
            self._line = DelayLine(self.dynamics, drive)
            self._last_modes = modes
            return
        previous = self._line.state
        state = self._line.advance(drive)
        if modes is not None and self._last_modes is not None:
            self._window.append((modes - self._last_modes, state - previous))
        self._last_modes = modes

    def figures(self) -> Dict[str, object]:
        """
        Return the window's relative residual and the gain ratio per controlled mode.

        ``mismatch`` = ||measured - predicted|| / ||predicted|| over the window and the modes
        (0 for a perfect model without disturbance changes or noise; NaN while nothing was
        predicted to move); ``gain_ratio``: per mode sum(measured x predicted) /
        sum(predicted^2), 1 for a perfect model (NaN for a mode predicted not to move).
        """
        if not self._window:
            return {'mismatch': math.nan, 'gain_ratio': [], 'samples': 0}
        measured = np.array([m for m, _ in self._window])
        predicted = np.array([p for _, p in self._window])
        energy = np.sum(predicted ** 2, axis=0)
        scale = max(float(energy.max()), 1e-300)
        moved = energy > 1e-18 * scale
        ratio = np.full(energy.shape, math.nan)
        ratio[moved] = np.sum(measured * predicted, axis=0)[moved] / energy[moved]
        total = float(energy.sum())
        mismatch = (float(np.sqrt(np.sum((measured - predicted) ** 2) / total))
                    if total > 0 else math.nan)
        return {'mismatch': mismatch, 'gain_ratio': ratio.tolist(), 'samples': len(measured)}
