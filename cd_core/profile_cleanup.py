"""
Profile clean-up before the controller: edge trim, spike removal, missing lanes, edge padding.

A measured CD profile (m lanes) has lanes off the sheet at the edges (the head measures
beyond the sheet edge, or the edge is unreliable), single-lane spikes (holes, dirt, a gauge
glitch) and missing lanes (NaN or Inf). :class:`ProfileCleanup` returns a profile the
controller can use:

1. the ``trim`` lanes at each edge are off the sheet;
2. spikes: a valid lane further than ``spike_threshold`` robust noise standard deviations
   (1.4826 x the median absolute deviation of neighbour differences / sqrt 2) from the
   running median of ``spike_window`` lanes is replaced by that median;
3. missing interior lanes are filled by linear interpolation (``missing: fill``) or left NaN
   (``missing: mask``, the controller treats them as zero error);
4. the trimmed edge lanes are padded as the vendors' manuals offer: ``none`` (left NaN: the
   outermost actuators see no error there), ``average`` (the mean of the ``edge_window``
   lanes next to the edge), ``linear`` (the least-squares line through them, extrapolated)
   or ``reflection`` (the profile mirrored about the edge lane).

Everything is vectorized (one running median, one interpolation). Nothing here imports rclpy.
"""

from dataclasses import dataclass

import numpy as np

__all__ = ['CleanedProfile', 'EDGE_PADDINGS', 'ProfileCleanup']

EDGE_PADDINGS = ('none', 'average', 'linear', 'reflection')
_MAD_TO_STD = 1.4826  # standard deviation of a normal distribution per median absolute dev.


@dataclass(frozen=True)
class CleanedProfile:
    """The cleaned profile (m,) and masks of the lanes trimmed, de-spiked and filled."""

    profile: np.ndarray
    trimmed: np.ndarray
    spikes: np.ndarray
    filled: np.ndarray


@dataclass(frozen=True)
class ProfileCleanup:
    """
    Clean-up settings.

    Attributes
    ----------
    trim : int
        Lanes off the sheet at each edge (>= 0).
    spike_window : int
        Running-median width in lanes (odd, >= 3); 0 switches spike removal off.
    spike_threshold : float
        Robust standard deviations beyond which a lane is a spike (> 0).
    missing : str
        'fill' (linear interpolation) or 'mask' (left NaN).
    edge_padding : str
        One of :data:`EDGE_PADDINGS`.
    edge_window : int
        Lanes next to each edge used by 'average' and 'linear' (>= 2).

    """

    trim: int = 0
    spike_window: int = 7
    spike_threshold: float = 5.0
    missing: str = 'fill'
    edge_padding: str = 'none'
    edge_window: int = 10

    def validate(self, n_lanes: int) -> None:
        """Raise ValueError, saying why, for settings that do not fit m lanes."""
        if self.trim < 0 or 2 * self.trim + self.edge_window > n_lanes:
            raise ValueError(f'trim {self.trim} and edge_window {self.edge_window} leave too '
                             f'few of {n_lanes} lanes')
        if self.spike_window and (self.spike_window < 3 or self.spike_window % 2 == 0):
            raise ValueError(f'spike_window must be 0 or odd >= 3, got {self.spike_window}')
        if not self.spike_threshold > 0:
            raise ValueError('spike_threshold must be > 0')
        if self.missing not in ('fill', 'mask'):
            raise ValueError(f"missing must be 'fill' or 'mask', got {self.missing!r}")
        if self.edge_padding not in EDGE_PADDINGS:
            raise ValueError(f'edge_padding must be one of {EDGE_PADDINGS}, got '
                             f'{self.edge_padding!r}')
        if self.edge_window < 2:
            raise ValueError('edge_window must be >= 2')

    def apply(self, profile: np.ndarray) -> CleanedProfile:
        """
        Return the cleaned profile.

        Raises
        ------
        ValueError
            For a profile that is not 1-D, or with no valid lane on the sheet.

        """
        y = np.array(profile, dtype=float)
        if y.ndim != 1:
            raise ValueError(f'profile must be 1-D, got shape {y.shape}')
        m = y.size
        self.validate(m)
        trimmed = np.zeros(m, dtype=bool)
        trimmed[:self.trim] = trimmed[m - self.trim:] = True
        y[trimmed] = np.nan
        sheet = slice(self.trim, m - self.trim)
        inner = y[sheet]
        valid = np.isfinite(inner)
        if not np.any(valid):
            raise ValueError('no valid lane on the sheet')
        lanes = np.arange(inner.size)
        filled_inner = np.interp(lanes, lanes[valid], inner[valid])
        spikes = np.zeros(m, dtype=bool)
        if self.spike_window:
            from scipy.ndimage import median_filter  # only with spike removal on
            median = median_filter(filled_inner, size=self.spike_window, mode='nearest')
            deviation = filled_inner - median
            # Noise level from neighbour differences (a running median's residual is 0 on
            # monotone stretches, so its MAD would be 0): std = 1.4826 MAD(diff) / sqrt(2).
            steps = np.diff(filled_inner)
            scale = _MAD_TO_STD * np.median(np.abs(steps - np.median(steps))) / np.sqrt(2.0)
            spike = valid & (np.abs(deviation) > self.spike_threshold * max(scale, 1e-300))
            inner = np.where(spike, median, inner)
            filled_inner = np.where(spike, median, filled_inner)
            spikes[sheet] = spike
        filled = np.zeros(m, dtype=bool)
        if self.missing == 'fill':
            filled[sheet] = ~valid
            inner = filled_inner
        y[sheet] = inner
        self._pad(y, filled_inner)
        return CleanedProfile(profile=y, trimmed=trimmed, spikes=spikes, filled=filled)

    def _pad(self, y: np.ndarray, sheet_values: np.ndarray) -> None:
        t, w = self.trim, self.edge_window
        if t == 0 or self.edge_padding == 'none':
            return
        for side in (1, -1):  # left edge, then the right edge mirrored to look the same
            values = sheet_values if side == 1 else sheet_values[::-1]
            near = values[:w]
            if self.edge_padding == 'average':
                pad = np.full(t, near.mean())
            elif self.edge_padding == 'linear':
                slope, intercept = np.polyfit(np.arange(w), near, 1)
                pad = intercept + slope * np.arange(-t, 0)
            else:  # reflection about the edge lane: lane -k mirrors lane +k
                pad = values[1:t + 1][::-1]
            if side == 1:
                y[:t] = pad
            else:
                y[y.size - t:] = pad[::-1]
