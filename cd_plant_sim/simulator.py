"""
The sampled paper-machine simulator: FOPDT dynamics, limits, disturbances, noise, perturbations.

y(s) = (I + w_O Delta_O) p(s) P_CD (I + w_I Delta_I) u(s) + d(s) + noise (seed eq. 40, 28),
with p(s) = exp(-theta s) / (tau s + 1). The actuators hold their positions between samples
(zero-order hold), so the discretization is exact: with a = exp(-T / tau) and the dead time
theta = D T a whole number D of samples,

    x[k+1] = a x[k] + (1 - a) u[k - D],   y[k] = P_CD x[k]

with the filter state x in actuator coordinates (n values, not m), so a sample costs one
m x n matrix-vector product. A dead time that is not a whole number of samples is refused with
a message naming the nearest sample times that would work. Nothing here imports rclpy.
"""

from collections import deque
from dataclasses import dataclass, field
import math
from typing import Any, Dict, Optional, Tuple

from cd_core.limits import ActuatorLimits
from cd_core.model import CdModel
from cd_core.weights import Weights
from cd_plant_sim.disturbances import DISTURBANCES, make_disturbance
from cd_plant_sim.exact_plant import make_plant_dynamics, SIMULATOR_UNCERTAINTIES
from cd_plant_sim.perturbations import UNCERTAINTIES
import numpy as np

__all__ = ['DISTURBANCES', 'PlantSimulator', 'SIMULATOR_UNCERTAINTIES', 'SimulatorConfig',
           'SimulatorError', 'UNCERTAINTIES', 'dead_time_samples']


class SimulatorError(ValueError):
    """A simulator configuration that cannot run, with the reason."""


def dead_time_samples(theta_s: float, sample_time_s: float) -> int:
    """
    Return D = theta / T, refusing a dead time that is not a whole number of samples.

    Raises
    ------
    SimulatorError
        When theta / T is not an integer to 1e-9 relative.

    """
    if not (math.isfinite(sample_time_s) and sample_time_s > 0):
        raise SimulatorError(f'sample_time must be positive and finite, got {sample_time_s}')
    ratio = theta_s / sample_time_s
    whole = round(ratio)
    if abs(ratio - whole) > 1e-9 * max(1.0, ratio):
        options = ', '.join(f'{theta_s / d:g}' for d in range(max(1, whole), whole + 3)
                            if d > 0)
        raise SimulatorError(f'dead time {theta_s:g} s is not a whole number of samples of '
                             f'{sample_time_s:g} s; sample times that divide it: {options} s')
    return int(whole)


@dataclass
class SimulatorConfig:
    """
    Everything but the model that fixes a simulation run.

    Attributes
    ----------
    sample_time_s : float
        Sample time T (s); the dead time must be a whole number of samples.
    disturbance : str
        One of :data:`DISTURBANCES`; ``disturbance_params`` as in
        :func:`cd_plant_sim.disturbances.make_disturbance`.
    noise_std : float
        Standard deviation of the white measurement noise per lane (output units).
    seed : int
        Seed of every random draw (noise, random walk, random perturbation matrices).
    uncertainty : str
        One of :data:`SIMULATOR_UNCERTAINTIES` (the node offers :data:`UNCERTAINTIES`);
        ``uncertainty_params`` holds Delta_I and Delta_O of ``scalar_dynamic``, see
        :func:`cd_plant_sim.exact_plant.make_plant_dynamics`.
    limits : ActuatorLimits
        What the actuators can physically do.
    weights : Weights
        w_I and w_O of the perturbations: the design's (the paper's eq. 46 by default).

    """

    sample_time_s: float = 20.0
    disturbance: str = 'streak'
    disturbance_params: Dict[str, Any] = field(default_factory=dict)
    noise_std: float = 0.0
    seed: int = 0
    uncertainty: str = 'none'
    uncertainty_params: Dict[str, Any] = field(default_factory=dict)
    limits: ActuatorLimits = field(default_factory=ActuatorLimits)
    weights: Weights = field(default_factory=Weights)


class PlantSimulator:
    """
    A CD process sampled at T, stepped one sample per :meth:`step`.

    Parameters
    ----------
    model : CdModel
        The nominal process.
    config : SimulatorConfig
        Disturbance, noise, perturbation and limits.

    Raises
    ------
    SimulatorError
        When the configuration cannot run (the message says why).

    """

    def __init__(self, model: CdModel, config: SimulatorConfig) -> None:
        self.model = model
        self.config = config
        self.delay_samples = dead_time_samples(model.theta_s, config.sample_time_s)
        if not (math.isfinite(config.noise_std) and config.noise_std >= 0):
            raise SimulatorError(f'noise_std must be finite and >= 0, got {config.noise_std}')
        try:
            config.limits.validate()
        except ValueError as err:
            raise SimulatorError(str(err)) from err
        self._matrix = model.interaction_matrix()
        self.reset()

    def reset(self) -> None:
        """Return to k = 0: actuators at 0 (inside the range), all states zero, same seed."""
        cfg, model = self.config, self.model
        seeds = np.random.SeedSequence(cfg.seed).spawn(3)
        self._noise_rng = np.random.default_rng(seeds[0])
        try:
            self._disturbance = make_disturbance(cfg.disturbance, cfg.disturbance_params,
                                                 model.n_lanes, cfg.sample_time_s,
                                                 np.random.default_rng(seeds[1]))
            self._dynamics = make_plant_dynamics(cfg.uncertainty, cfg.uncertainty_params,
                                                 self._matrix, model.tau_s, cfg.sample_time_s,
                                                 np.random.default_rng(seeds[2]), cfg.weights)
        except ValueError as err:
            raise SimulatorError(str(err)) from err
        self.step_index = 0
        self.actuator_positions = cfg.limits.clip_range(np.zeros(model.n_actuators))
        self._delay_line = deque([np.zeros(model.n_actuators)] * self.delay_samples)
        self._output = self._dynamics.output()
        self._measure()

    @property
    def perturbation_matrices(self) -> Optional[Tuple[np.ndarray, np.ndarray]]:
        """Return (Delta_I, Delta_O) of ``full_block_random``, else None."""
        return self._dynamics.deltas

    @property
    def time_s(self) -> float:
        """Return the simulated time k T in seconds."""
        return self.step_index * self.config.sample_time_s

    @property
    def disturbance_profile(self) -> np.ndarray:
        """Return the true output disturbance d_k (m,)."""
        return self._disturbance.at(self.step_index)

    @property
    def true_profile(self) -> np.ndarray:
        """Return the noise-free profile y_k (m,)."""
        return self._output + self.disturbance_profile

    def profile(self) -> np.ndarray:
        """Return the measured profile y_k + noise_k (m,); the same until the next step."""
        return self._measured.copy()

    def _measure(self) -> None:
        noise = (self.config.noise_std * self._noise_rng.standard_normal(self.model.n_lanes)
                 if self.config.noise_std > 0 else 0.0)
        self._measured = self.true_profile + noise

    def step(self, setpoints: np.ndarray) -> np.ndarray:
        """
        Apply the actuator setpoints for sample k and advance to k + 1.

        Parameters
        ----------
        setpoints : numpy.ndarray
            Requested actuator positions (n,), finite.

        Returns
        -------
        numpy.ndarray
            The realized actuator positions after the plant's limits (n,).

        Raises
        ------
        ValueError
            For a wrong length or non-finite values; the plant is then unchanged.

        """
        setpoints = np.asarray(setpoints, dtype=float)
        if setpoints.shape != (self.model.n_actuators,):
            raise ValueError(f'setpoints have shape {setpoints.shape}, expected '
                             f'({self.model.n_actuators},)')
        if not np.all(np.isfinite(setpoints)):
            raise ValueError('setpoints contain NaN or Inf')
        realized = self.config.limits.apply(setpoints, self.actuator_positions)
        self.actuator_positions = realized
        self._delay_line.append(realized)
        self._dynamics.advance(self._delay_line.popleft())
        self._output = self._dynamics.output()
        self.step_index += 1
        self._measure()
        return realized.copy()

    def true_gain(self) -> np.ndarray:
        """Return the steady-state gain (m x n) of the plant simulated, perturbation included."""
        return self._dynamics.steady_state_gain()

    def hold(self) -> np.ndarray:
        """Advance one sample with the actuators where they are."""
        return self.step(self.actuator_positions)
