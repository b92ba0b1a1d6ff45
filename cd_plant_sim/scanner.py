"""
A scanning gauge: one head crossing the sheet along a zigzag while the sheet moves.

One scan takes ``scan_time_s`` (one scan per controller sample by default) and measures the
m lanes one at a time, forward on even scans and backward on odd ones, lane i at the time
t0 + (i' + 1/2) T_scan / m of its place i' in the traverse. Every point sees the CD profile of
the sample plus the machine-direction (MD) variation at that instant, the same for all lanes:

    z(t_i) = y_i + md(t_i) + noise_i,   md = drift + white,

with a slow drift of spectrum 4 s_d^2 T_d / (1 + omega^2 T_d^2)^2 (white noise through two
first-order lags of time constant T_d; standard deviation s_d) and a white part of standard
deviation s_w per point, all parameters. The lags are sampled at the measurement instants
(phi = exp(-dt / T_d) per point, dt = T_scan / m), so the statistics hardly depend on m.
The CD profile is held over the scan (the process output at the sample instant): the
process moves little in one scan once the loop has settled.
"""

from dataclasses import dataclass
import math
from typing import Tuple

import numpy as np

__all__ = ['ScannerConfig', 'ScanningGauge']


@dataclass(frozen=True)
class ScannerConfig:
    """
    The head and the MD variation (output units, seconds).

    Attributes
    ----------
    scan_time_s : float
        Time for one traverse of the sheet (default 20 s).
    md_drift_std, md_drift_time_constant_s : float
        Standard deviation and time constant of the slow MD drift.
    md_white_std : float
        Standard deviation of the white MD variation per point.
    noise_std : float
        Gauge noise per point, independent of MD.

    """

    scan_time_s: float = 20.0
    md_drift_std: float = 0.05
    md_drift_time_constant_s: float = 120.0
    md_white_std: float = 0.01
    noise_std: float = 0.0

    def validate(self) -> None:
        """Raise ValueError, saying why, for a scanner that cannot run."""
        if not (math.isfinite(self.scan_time_s) and self.scan_time_s > 0):
            raise ValueError(f'scan_time_s must be positive, got {self.scan_time_s}')
        if not (math.isfinite(self.md_drift_time_constant_s)
                and self.md_drift_time_constant_s > 0):
            raise ValueError('md_drift_time_constant_s must be positive')
        for name in ('md_drift_std', 'md_white_std', 'noise_std'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f'{name} must be finite and >= 0, got {value}')


class ScanningGauge:
    """
    The scanning head of one machine, deterministic for a seed.

    Parameters
    ----------
    n_lanes : int
        Measurement lanes m across the sheet.
    config : ScannerConfig
        Scan time and MD variation.
    seed : int
        Seed of the MD variation and noise.

    """

    def __init__(self, n_lanes: int, config: ScannerConfig = ScannerConfig(),
                 seed: int = 0) -> None:
        config.validate()
        self.n_lanes, self.config = int(n_lanes), config
        self._rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(4)[3])
        # Two lag states; the inner one has std sqrt(2) s_d so that the outer one has s_d.
        self._lags = config.md_drift_std * np.array([math.sqrt(2.0), 1.0]) * \
            self._rng.standard_normal(2)
        self.scan_index = 0
        self._dt = config.scan_time_s / self.n_lanes
        self._phi = math.exp(-self._dt / config.md_drift_time_constant_s)

    def traverse(self, scan_index: int) -> Tuple[np.ndarray, np.ndarray]:
        """Return (lanes in the order measured, time of each from the scan's start, s)."""
        lanes = np.arange(self.n_lanes)
        if scan_index % 2:
            lanes = lanes[::-1]
        return lanes, (np.arange(self.n_lanes) + 0.5) * self._dt

    def md_variation(self) -> np.ndarray:
        """Advance the MD variation over one scan; return it at the m measurement instants."""
        from scipy.signal import lfilter  # 0.7 s of imports: only when a scanner runs
        cfg, rng = self.config, self._rng
        phi = self._phi
        shocks = math.sqrt(2.0) * cfg.md_drift_std * math.sqrt(1.0 - phi ** 2) * \
            rng.standard_normal(self.n_lanes)
        inner, _ = lfilter([1.0], [1.0, -phi], shocks, zi=[phi * self._lags[0]])
        drift, _ = lfilter([1.0 - phi], [1.0, -phi], inner, zi=[phi * self._lags[1]])
        self._lags = np.array([inner[-1], drift[-1]])
        return drift + cfg.md_white_std * rng.standard_normal(self.n_lanes)

    def scan(self, profile: np.ndarray, start_time_s: float) -> dict:
        """
        Measure one scan of a CD profile (m,) starting at ``start_time_s``.

        Returns
        -------
        dict
            ``values`` and ``lanes`` (m,) in the order measured, ``times_s`` (m,) absolute,
            ``md`` (m,) the true MD variation at those points (for evaluation only).

        """
        profile = np.asarray(profile, dtype=float)
        if profile.shape != (self.n_lanes,):
            raise ValueError(f'profile has shape {profile.shape}, expected ({self.n_lanes},)')
        lanes, offsets = self.traverse(self.scan_index)
        md = self.md_variation()
        noise = (self.config.noise_std * self._rng.standard_normal(self.n_lanes)
                 if self.config.noise_std > 0 else 0.0)
        self.scan_index += 1
        return {'values': profile[lanes] + md + noise, 'lanes': lanes,
                'times_s': start_time_s + offsets, 'md': md}
