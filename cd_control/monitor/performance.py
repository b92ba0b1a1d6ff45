"""
The running performance monitor of one machine (pure, no rclpy): ``cd_monitor`` and ``analyze``.

:class:`PerformanceMonitor` takes the profiles and actuator positions as plant_sim publishes
them (a profile, then the positions applied over the sample that ended with it) and the design
(U, V, sigma, and from its summary epsilon, theta, tau and the sample time), and returns the
figures of :mod:`cd_control.monitor.figures` after each message. Profiles with NaN/Inf lanes are
not
used (the window's split needs every lane) and counted.
"""

from collections import deque
import math
from typing import Any, Deque, Dict, Mapping, Optional

from cd_control.monitor.figures import (controllable_cutoff, Cusum, ModelMismatch, picketing_index,
                                        reachable_split, spatial_spectrum, spectrum_split,
                                        variance_split)
from cd_core.fopdt import SampledFopdt
from cd_core.metrics import two_sigma
from cd_design.svd import controlled_modes
import numpy as np

__all__ = ['MonitorDesign', 'PerformanceMonitor']


class MonitorDesign:
    """
    What the monitor takes from a design: U, V, sigma and the summary's numbers.

    Raises
    ------
    ValueError
        When the shapes disagree or the summary lacks epsilon, theta_s, tau_s or
        sample_time_s.

    """

    def __init__(self, u: np.ndarray, v: np.ndarray, sigma: np.ndarray,
                 summary: Mapping[str, Any]) -> None:
        self.u, self.v = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
        self.sigma = np.asarray(sigma, dtype=float).ravel()
        r = self.sigma.size
        if self.u.ndim != 2 or self.v.ndim != 2 or self.u.shape[1] != r \
                or self.v.shape[1] != r:
            raise ValueError(f'design shapes U {self.u.shape}, V {self.v.shape} and sigma '
                             f'({r},) do not fit together')
        try:
            self.epsilon = float(summary['epsilon'])
            keys = ('theta_s', 'tau_s', 'sample_time_s')
            theta, tau, period = (float(summary[k]) for k in keys)
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f'design summary lacks a number: {err}') from err
        if not (tau > 0 and period > 0 and theta >= 0):
            raise ValueError(f'design summary has theta {theta}, tau {tau}, T {period}')
        self.dynamics = SampledFopdt.from_continuous(theta, tau, period)
        self.controlled = controlled_modes(self.sigma, self.epsilon,
                                           (self.u.shape[0], self.v.shape[0]))
        self.cutoff = controllable_cutoff(self.u, self.controlled)
        self.design_hash = str(summary.get('design_hash', ''))


class PerformanceMonitor:
    """
    The monitor's state over a run.

    Parameters
    ----------
    window : int
        Scans in the MD/CD/residual window and in the model-mismatch window.
    cusum : Cusum, optional
        The alarm on the per-scan 2-sigma (a default :class:`Cusum` if not given).

    """

    def __init__(self, window: int = 30, cusum: Optional[Cusum] = None) -> None:
        self.window = int(window)
        self.cusum = cusum if cusum is not None else Cusum()
        self.design: Optional[MonitorDesign] = None
        self._scans: Deque[np.ndarray] = deque(maxlen=self.window)
        self._mismatch: Optional[ModelMismatch] = None
        self._pending: Optional[np.ndarray] = None
        self._skipped_pending = False
        self.profiles = 0
        self.skipped_profiles = 0
        self.figures: Dict[str, Any] = {}

    def set_design(self, design: MonitorDesign) -> None:
        """Take a (new) design: the cut-off changes and the mismatch predictor restarts."""
        self.design = design
        self._mismatch = ModelMismatch(design.u, design.v, design.sigma, design.controlled,
                                       design.dynamics, self.window)

    def on_profile(self, profile: np.ndarray) -> Dict[str, Any]:
        """Take a profile; return the updated figures (unchanged if it has NaN/Inf lanes)."""
        y = np.asarray(profile, dtype=float)
        if not np.all(np.isfinite(y)):
            self.skipped_profiles += 1
            self._pending = None  # its positions still advance the mismatch predictor
            self._skipped_pending = True
            return self.figures
        if self._scans and self._scans[-1].shape != y.shape:
            self._scans.clear()
        self.profiles += 1
        self._scans.append(y)
        self._pending, self._skipped_pending = y, False
        split = variance_split(np.array(self._scans))
        scan_2sigma = two_sigma(y)
        self.cusum.update(scan_2sigma)
        figures = {'scan_2sigma': scan_2sigma, 'cd_2sigma': split.cd_2sigma,
                   'md_variance': split.md, 'cd_variance': split.cd,
                   'residual_variance': split.residual, 'total_variance': split.total,
                   'window_scans': len(self._scans), 'cusum': self.cusum.statistic,
                   'cusum_alarm': self.cusum.alarm, 'cusum_baseline': self.cusum.mean}
        design = self.design
        if design is not None and design.u.shape[0] == y.size:
            below, above = spectrum_split(y, design.cutoff)
            inside, outside = reachable_split(y, design.u[:, design.controlled])
            figures.update(cutoff_cycles_per_lane=design.cutoff, controllable_power=below,
                           uncontrollable_power=above, reachable_variance=inside,
                           best_achievable_2sigma=2.0 * math.sqrt(outside))
        self.figures.update(figures)
        return self.figures

    def spectrum(self) -> Dict[str, Any]:
        """Return the last profile's spectrum and the cut-off, JSON-ready."""
        if not self._scans:
            return {}
        freqs, power = spatial_spectrum(self._scans[-1])
        cutoff = None if self.design is None else self.design.cutoff
        return {'cycles_per_lane': freqs.tolist(), 'power': power.tolist(), 'cutoff': cutoff}

    def on_positions(self, positions: np.ndarray) -> Dict[str, Any]:
        """Take the positions that followed a profile: picketing and model mismatch."""
        u = np.asarray(positions, dtype=float)
        self.figures['picketing_index'] = picketing_index(u)
        design, mismatch, profile = self.design, self._mismatch, self._pending
        usable = profile is not None or self._skipped_pending
        if mismatch is not None and usable and design.v.shape[0] == u.size \
                and (profile is None or design.u.shape[0] == profile.size):
            mismatch.update(u, profile)
            result = mismatch.figures()
            self.figures['mismatch'] = result['mismatch']
            self.figures['gain_ratio'] = result['gain_ratio']
        self._pending, self._skipped_pending = None, False
        return self.figures


#: Figures kept as time series by :func:`replay` (after each profile, or each positions).
SERIES = ('scan_2sigma', 'cd_2sigma', 'md_variance', 'cd_variance', 'residual_variance',
          'controllable_power', 'uncontrollable_power', 'cusum', 'picketing_index', 'mismatch')


def replay(profile_t: np.ndarray, profiles: np.ndarray, positions_t: np.ndarray,
           positions: np.ndarray, design: Optional[MonitorDesign], window: int = 30,
           cusum: Optional[Cusum] = None) -> Dict[str, Any]:
    """
    Run the monitor over a recorded run, in time order (a profile before positions of its time).

    Returns
    -------
    dict
        ``final`` (the last figures), ``series`` (per figure ``[t_s, value]`` pairs),
        ``cusum_alarm_t_s`` (first alarm, or None), ``cusum_threshold``, ``spectrum``.

    """
    monitor = PerformanceMonitor(window, cusum)
    if design is not None:
        monitor.set_design(design)
    events = sorted([(float(t), 0, i) for i, t in enumerate(profile_t)]
                    + [(float(t), 1, i) for i, t in enumerate(positions_t)])
    series: Dict[str, list] = {name: [] for name in SERIES}
    alarm_at = None
    for t_s, kind, index in events:
        figures = (monitor.on_profile(profiles[index]) if kind == 0
                   else monitor.on_positions(positions[index]))
        for name in (SERIES[:-2] if kind == 0 else SERIES[-2:]):
            value = figures.get(name)
            if isinstance(value, float) and math.isfinite(value):
                series[name].append([t_s, value])
        if alarm_at is None and figures.get('cusum_alarm'):
            alarm_at = t_s
    final = {k: v for k, v in monitor.figures.items()
             if not (isinstance(v, float) and not math.isfinite(v))}
    return {'final': final, 'series': series, 'cusum_alarm_t_s': alarm_at,
            'cusum_threshold': monitor.cusum.h_sigma * monitor.cusum.sigma
            if math.isfinite(monitor.cusum.sigma) else None,
            'profiles_skipped': monitor.skipped_profiles, 'spectrum': monitor.spectrum()}
