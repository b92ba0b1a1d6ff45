"""
A multi-beam plant for simulation: every (measurement, beam) pair with its own dynamics.

y_p[k] = d_p + sum_b G_pb x_pb[k] + noise,   x_pb[k+1] = a_pb x_pb[k] + (1 - a_pb) u_b[k - D_pb],

a_pb = exp(-T / tau_pb) and D_pb = round(theta_pb / T) whole samples (zero-order hold, the
sampling of :mod:`cd_plant_sim.simulator`), per pair of a :class:`cd_core.model.CdModel`.
The actuators realize their setpoints clipped to the beam's range. Pure: no rclpy.
"""

from collections import deque
from typing import List, Optional

from cd_core.model import CdModel
import numpy as np

__all__ = ['BeamPlant']


class BeamPlant:
    """
    The plant of a multi-beam model, stepped one sample at a time.

    Parameters
    ----------
    model : CdModel
        Beams, measurements and pairs.
    sample_time_s : float
        T in seconds, > 0.
    disturbance : numpy.ndarray
        The output disturbance d (all measurements stacked, m,).
    positions : numpy.ndarray
        Actuator positions at the start (n,); the process is taken as settled there.
    noise_std : float
        Standard deviation of white measurement noise on the on-sheet bins.
    seed : int, optional
        Seed of the noise.

    """

    def __init__(self, model: CdModel, sample_time_s: float, disturbance: np.ndarray,
                 positions: np.ndarray, noise_std: float = 0.0,
                 seed: Optional[int] = None) -> None:
        if not sample_time_s > 0:
            raise ValueError(f'sample_time_s must be > 0, got {sample_time_s}')
        disturbance = np.asarray(disturbance, dtype=float)
        positions = np.asarray(positions, dtype=float)
        if disturbance.shape != (model.n_bins,) or positions.shape != (model.n_zones,):
            raise ValueError(f'disturbance needs {model.n_bins} and positions '
                             f'{model.n_zones} values')
        self.model, self.disturbance = model, disturbance
        self._limits = model.limits()
        self._noise_std = float(noise_std)
        self._rng = np.random.default_rng(seed)
        self._sheet = model.on_sheet()
        beams = dict(zip((b.name for b in model.beams), model.beam_slices()))
        rows = dict(zip((m.name for m in model.measurements), model.measurement_slices()))
        self._pairs = []
        start = self._limits.clip_range(positions)
        for pair in model.pairs:
            delay = int(round(pair.theta_s / sample_time_s))
            line: deque = deque([start[beams[pair.beam]].copy()] * delay)
            self._pairs.append({'rows': rows[pair.measurement], 'cols': beams[pair.beam],
                                'block': pair.block, 'pole': float(np.exp(-sample_time_s
                                                                          / pair.tau_s)),
                                'state': start[beams[pair.beam]].copy(), 'line': line})
        self.positions = start
        self.samples = 0

    def profile(self) -> np.ndarray:
        """Return the measured profile now (m,), measurement units."""
        y = self.disturbance.copy()
        for pair in self._pairs:
            y[pair['rows']] += pair['block'] @ pair['state']
        if self._noise_std > 0:
            y += self._noise_std * self._rng.standard_normal(y.size) * self._sheet
        return y

    def step(self, setpoints: np.ndarray) -> np.ndarray:
        """Realize the setpoints (clipped to the range), advance one sample; return them."""
        setpoints = np.asarray(setpoints, dtype=float)
        if setpoints.shape != self.positions.shape or not np.all(np.isfinite(setpoints)):
            raise ValueError(f'setpoints must be {self.positions.size} finite values')
        self.positions = self._limits.clip_range(setpoints)
        for pair in self._pairs:
            line: deque = pair['line']
            line.append(self.positions[pair['cols']].copy())
            applied = line.popleft()
            pair['state'] = pair['pole'] * pair['state'] + (1.0 - pair['pole']) * applied
        self.samples += 1
        return self.positions.copy()

    def settled_profile(self) -> np.ndarray:
        """Return d + G u at the current positions (no noise): where the profile settles."""
        return self.disturbance + self.model.interaction_matrix() @ self.positions

    def pair_poles(self) -> List[float]:
        """Return each pair's discrete pole a_pb, in the model's pair order."""
        return [p['pole'] for p in self._pairs]
