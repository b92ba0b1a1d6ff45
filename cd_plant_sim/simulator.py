"""
The sampled CD-process simulator of every model: FOPDT pairs, limits, disturbances, noise.

A model of B beams and M measurements (a single-beam machine is the 1 x 1 case) is simulated
pair by pair: measurement p sees beam b through the block G_pb with the pair's own dynamics
p_pb(s) = exp(-theta_pb s) / (tau_pb s + 1) (seed eq. 28, 40), perturbed as
(I + w_O Delta_O) p(s) G (I + w_I Delta_I) (eq. 46-47). The actuators hold their positions
between samples (zero-order hold), so the discretization is exact: with a_pb = exp(-T /
tau_pb) and the dead time theta_pb = D_pb T a whole number of samples,

    x_pb[k+1] = a_pb x_pb[k] + (1 - a_pb) (u_b[k - D_pb] - u0_b),
    y_p[k] = d_p[k] + sum_b G_pb x_pb[k] + noise,

so the disturbance d is the profile the sheet has with the actuators held at their start
positions u0 (where the process is taken as settled). Pairs that share (theta, tau) are one
filter bank over the actuators (:mod:`cd_plant_sim.exact_plant`) with the embedded blocks:
one m x n product per sample for a model whose pairs share their dynamics. One delay line of
past positions serves every pair. A dead time that is not a whole number of samples is refused
with a message naming the sample times that would work. Nothing here imports rclpy.
"""

from collections import deque
from dataclasses import dataclass, field
import math
from typing import Any, Deque, Dict, List, Optional, Tuple

from cd_core.fopdt import SampledFopdt
from cd_core.limits import ActuatorLimits
from cd_core.mdcd import ExponentialFilter, ZigzagLeastSquares
from cd_core.model import CdModel, read_vector, zone_positions
from cd_core.weights import Weights
from cd_plant_sim.disturbances import DISTURBANCES, make_disturbance
from cd_plant_sim.exact_plant import make_plant_dynamics, PlantDynamics, SIMULATOR_UNCERTAINTIES
from cd_plant_sim.perturbations import UNCERTAINTIES
from cd_plant_sim.scanner import ScannerConfig, ScanningGauge
import numpy as np

__all__ = ['DISTURBANCES', 'ESTIMATORS', 'MEASUREMENTS', 'PlantSimulator',
           'SIMULATOR_UNCERTAINTIES', 'SimulatorConfig', 'SimulatorError', 'UNCERTAINTIES',
           'dead_time_samples']

MEASUREMENTS = ('full_profile', 'scanner')
ESTIMATORS = ('exponential', 'zigzag')


class SimulatorError(ValueError):
    """A simulator configuration that cannot run, with the reason."""


def dead_time_samples(theta_s: float, sample_time_s: float) -> int:
    """
    Return D = theta / T (:class:`cd_core.fopdt.SampledFopdt`), refusing a fractional one.

    Raises
    ------
    SimulatorError
        When theta / T is not a whole number (to 1e-9 of a sample) or T is not positive.

    """
    try:
        sampled = SampledFopdt.from_continuous(theta_s, 1.0, sample_time_s)  # tau: any
    except ValueError as err:
        raise SimulatorError(f'cannot sample the dynamics: {err}') from err
    if sampled.fraction:
        whole = round(theta_s / sample_time_s)
        options = ', '.join(f'{theta_s / d:g}' for d in range(max(1, whole), whole + 3)
                            if d > 0)
        raise SimulatorError(f'dead time {theta_s:g} s is not a whole number of samples of '
                             f'{sample_time_s:g} s; sample times that divide it: {options} s')
    return sampled.delay


@dataclass
class SimulatorConfig:
    """
    Everything but the model that fixes a simulation run.

    Attributes
    ----------
    sample_time_s : float
        Sample time T (s); every pair's dead time must be a whole number of samples.
    disturbance : str
        One of :data:`DISTURBANCES`, drawn on every measurement; ``disturbance_params`` as in
        :func:`cd_plant_sim.disturbances.make_disturbance` (``file`` or ``values`` of
        step_profile: all measurements' bins stacked). It is the profile with the actuators
        at their start positions.
    noise_std : float
        Standard deviation of the white measurement noise per on-sheet bin (output units).
    seed : int
        Seed of every random draw (noise, random walk, random perturbation matrices).
    uncertainty : str
        One of :data:`SIMULATOR_UNCERTAINTIES` (the node offers :data:`UNCERTAINTIES`);
        ``uncertainty_params`` holds Delta_I and Delta_O of ``scalar_dynamic``, see
        :func:`cd_plant_sim.exact_plant.make_plant_dynamics`.
    limits : ActuatorLimits, optional
        What the actuators can physically do: the model's own limits (None), or the stacked
        limits of every beam (``sizes`` one per beam; without, a single-beam machine's).
    start_positions : tuple of float, optional
        The positions u0 at k = 0, all beams stacked; None: mid-range, or 0 where unbounded.
    weights : Weights
        w_I and w_O of the perturbations: the design's (the paper's eq. 46 by default).
    stuck_zones, dead_zones : tuple of int
        Zones (0-based, all beams stacked) that from sample ``faults_from_step`` on stay where
        they are (stuck) or fall back to 0, clipped to the range (dead).
    measurement : str
        'full_profile' (every bin every sample) or 'scanner' (one zigzag scan of every
        measurement per sample, with MD variation, see ``scanner``; each profile is then the
        MD/CD separation's estimate: ``estimator`` 'exponential' or 'zigzag', weight
        ``estimator_alpha``, ``estimator_window`` scans for the zigzag fit).

    """

    sample_time_s: float = 20.0
    disturbance: str = 'streak'
    disturbance_params: Dict[str, Any] = field(default_factory=dict)
    noise_std: float = 0.0
    seed: int = 0
    uncertainty: str = 'none'
    uncertainty_params: Dict[str, Any] = field(default_factory=dict)
    limits: Optional[ActuatorLimits] = None
    start_positions: Optional[Tuple[float, ...]] = None
    weights: Weights = field(default_factory=Weights)
    stuck_zones: Tuple[int, ...] = ()
    dead_zones: Tuple[int, ...] = ()
    faults_from_step: int = 0
    measurement: str = 'full_profile'
    scanner: ScannerConfig = field(default_factory=ScannerConfig)
    estimator: str = 'exponential'
    estimator_alpha: float = 0.5
    estimator_window: int = 4


def _plant_limits(model: CdModel, spec: Optional[ActuatorLimits]) -> ActuatorLimits:
    """Return the plant's stacked limits: the model's (None), else the given ones, checked."""
    if spec is None:
        return model.limits()
    sizes = tuple(b.n_zones for b in model.beams)
    given = len(spec.sizes) if spec.sizes is not None else 1
    try:
        if spec.sizes not in (None, sizes) or (spec.sizes is None and len(sizes) > 1):
            raise ValueError(f'the plant has {len(sizes)} beams but {given} sets of actuator '
                             f'limits were given (one per beam, sizes {sizes})')
        spec.validate(model.n_zones)
    except ValueError as err:
        raise SimulatorError(f'actuator limits of {model.name}: {err}') from err
    return spec


class PlantSimulator:
    """
    A CD process sampled at T, stepped one sample per :meth:`step`.

    Parameters
    ----------
    model : CdModel
        The nominal process, beams x measurements (a single-beam model is taken as 1 x 1).
    config : SimulatorConfig
        Disturbance, noise, perturbation, limits and start positions.

    Raises
    ------
    SimulatorError
        When the configuration cannot run (the message says why).

    """

    def __init__(self, model: Any, config: SimulatorConfig) -> None:
        self.model = model
        self.config = config
        # A response: none pair (zero block, its dynamics NaN when the file gives none) has
        # nothing to simulate.
        self._with_dynamics = [p for p in model.pairs if p.active] or list(model.pairs)
        self.delays = {(p.measurement, p.beam): dead_time_samples(p.theta_s,
                                                                  config.sample_time_s)
                       for p in self._with_dynamics}
        if not (math.isfinite(config.noise_std) and config.noise_std >= 0):
            raise SimulatorError(f'noise_std must be finite and >= 0, got {config.noise_std}')
        self.limits = _plant_limits(model, config.limits)
        zones = list(config.stuck_zones) + list(config.dead_zones)
        if any(not 0 <= int(z) < model.n_zones for z in zones):
            raise SimulatorError(f'stuck/dead zones {zones} must lie in 0 .. '
                                 f'{model.n_zones - 1} (all beams stacked)')
        self.start_positions = self._start_positions(config.start_positions)
        self._check_measurement(config)
        self._sheet = model.on_sheet().astype(float)
        self._rows = model.measurement_slices()
        self._classes = self._group_pairs()
        self.reset()

    def _start_positions(self, given: Optional[Tuple[float, ...]]) -> np.ndarray:
        """Return u0: the given positions, checked, or mid-range (0 where unbounded)."""
        if given is None:
            return zone_positions(self.model, limits=self.limits)
        u0 = np.asarray(given, dtype=float)
        if u0.shape != (self.model.n_zones,) or not np.all(np.isfinite(u0)):
            raise SimulatorError(f'start positions must be {self.model.n_zones} finite values '
                                 f'(all beams stacked), got shape {u0.shape}')
        outside = np.flatnonzero((u0 < self.limits.lower) | (u0 > self.limits.upper))
        if outside.size:
            raise SimulatorError(f'start positions outside the actuator range at zones '
                                 f'{outside[:5].tolist()} (all beams stacked, 0-based)')
        return u0

    def _group_pairs(self) -> List[Tuple[int, float, np.ndarray]]:
        """Return (dead time D, tau, embedded m x n matrix) per distinct pair dynamics."""
        model = self.model
        if len(model.pairs) == 1:  # a single-beam machine: its matrix as it is, no copy
            pair = model.pairs[0]
            return [(self.delays[(pair.measurement, pair.beam)], float(pair.tau_s), pair.block)]
        cols = dict(zip((b.name for b in model.beams), model.beam_slices()))
        rows = dict(zip((m.name for m in model.measurements), self._rows))
        classes: Dict[Tuple[int, float], np.ndarray] = {}
        for pair in self._with_dynamics:
            key = (self.delays[(pair.measurement, pair.beam)], float(pair.tau_s))
            matrix = classes.setdefault(key, np.zeros((model.n_bins, model.n_zones)))
            matrix[rows[pair.measurement], cols[pair.beam]] += pair.block
        return [(delay, tau, matrix) for (delay, tau), matrix in classes.items()]

    @staticmethod
    def _check_measurement(config: SimulatorConfig) -> None:
        if config.measurement not in MEASUREMENTS or config.estimator not in ESTIMATORS:
            raise SimulatorError(f'measurement must be one of {MEASUREMENTS} and estimator one '
                                 f'of {ESTIMATORS}')
        if config.measurement == 'scanner' and not math.isclose(
                config.scanner.scan_time_s, config.sample_time_s, rel_tol=1e-9):
            raise SimulatorError(f'scan time {config.scanner.scan_time_s:g} s must equal the '
                                 f'sample time {config.sample_time_s:g} s (one scan per sample)')
        try:
            config.scanner.validate()
            ExponentialFilter(1, config.estimator_alpha)
            ZigzagLeastSquares(1, config.estimator_window)
        except ValueError as err:
            raise SimulatorError(str(err)) from err

    def reset(self) -> None:
        """Return to k = 0: actuators at the start positions, settled, the same seed."""
        cfg, model = self.config, self.model
        n_meas = len(model.measurements)
        seeds = np.random.SeedSequence(cfg.seed).spawn(3 + n_meas)
        self.gauges = [ScanningGauge(m.n_bins, cfg.scanner, cfg.seed if i == 0 else int(
            np.random.SeedSequence([cfg.seed, i]).generate_state(1)[0]))
            for i, m in enumerate(model.measurements)]
        self.estimators = [ZigzagLeastSquares(m.n_bins, cfg.estimator_window,
                                              cfg.estimator_alpha) if cfg.estimator == 'zigzag'
                           else ExponentialFilter(m.n_bins, cfg.estimator_alpha)
                           for m in model.measurements]
        self.last_scans: Optional[List[Dict[str, np.ndarray]]] = None
        self._noise_rng = np.random.default_rng(seeds[0])
        params = dict(cfg.disturbance_params)
        files = self._split_file(params)
        try:
            self._disturbances = [make_disturbance(
                cfg.disturbance, dict(params, **files[i]), meas.n_bins, cfg.sample_time_s,
                np.random.default_rng(seeds[1] if i == 0 else seeds[2 + i]))
                for i, meas in enumerate(model.measurements)]
            # One generator per class from the same seed: every class draws the same Deltas.
            self.dynamics: List[Tuple[int, PlantDynamics]] = [(delay, make_plant_dynamics(
                cfg.uncertainty, cfg.uncertainty_params, matrix, tau, cfg.sample_time_s,
                np.random.default_rng(seeds[2]), cfg.weights))
                for delay, tau, matrix in self._classes]
        except ValueError as err:
            raise SimulatorError(str(err)) from err
        self.step_index = 0
        self.actuator_positions = self.start_positions.copy()
        longest = max(delay for delay, _ in self.dynamics)
        # Newest first: entry D is the deviation u - u0 realized D samples ago.
        self._history: Deque[np.ndarray] = deque([np.zeros(model.n_zones)] * (longest + 1),
                                                 maxlen=longest + 1)
        self._output = self._dynamics_output()
        self._measure()

    def _split_file(self, params: Dict[str, Any]) -> List[Dict[str, Any]]:
        """Return each measurement's part of the step profile (``file`` or ``values``)."""
        file, values = params.pop('file', ''), params.pop('values', None)
        if (file or values is not None) and self.config.disturbance != 'step_profile':
            raise SimulatorError(f'disturbance_file {file} applies to disturbance step_profile '
                                 f'only, not {self.config.disturbance}')
        if not file and values is None:
            return [{}] * len(self.model.measurements)
        if values is None:
            try:
                values = read_vector(str(file), self.model.n_bins, 'disturbance profile')
            except ValueError as err:
                raise SimulatorError(f'{err} (all measurements stacked)') from err
        stacked = np.asarray(values, dtype=float)
        if stacked.shape != (self.model.n_bins,) or not np.all(np.isfinite(stacked)):
            raise SimulatorError(f'the step profile needs {self.model.n_bins} finite values '
                                 f'(all measurements stacked), got shape {stacked.shape}')
        return [{'values': stacked[part]} for part in self._rows]

    def _dynamics_output(self) -> np.ndarray:
        out = self.dynamics[0][1].output()
        for _, dynamics in self.dynamics[1:]:
            out += dynamics.output()
        return out

    @property
    def perturbation_matrices(self) -> Optional[Tuple[np.ndarray, np.ndarray]]:
        """Return (Delta_I, Delta_O) of ``full_block_random``, else None."""
        return self.dynamics[0][1].deltas

    @property
    def time_s(self) -> float:
        """Return the simulated time k T in seconds."""
        return self.step_index * self.config.sample_time_s

    @property
    def disturbance_profile(self) -> np.ndarray:
        """Return the true output disturbance d_k (m,): the profile at the start positions."""
        return np.concatenate([d.at(self.step_index) for d in self._disturbances])

    @property
    def true_profile(self) -> np.ndarray:
        """Return the noise-free profile y_k (m,)."""
        return self._output + self.disturbance_profile

    def profile(self) -> np.ndarray:
        """Return the measured profile y_k + noise_k (m,); the same until the next step."""
        return self._measured.copy()

    def settled_profile(self) -> np.ndarray:
        """Return where the noise-free profile settles with the actuators where they are."""
        moved = self.actuator_positions - self.start_positions
        return self.disturbance_profile + self.true_gain() @ moved

    def _measure(self) -> None:
        noise = (self.config.noise_std * self._sheet
                 * self._noise_rng.standard_normal(self.model.n_bins)
                 if self.config.noise_std > 0 else 0.0)
        self._measured = self.true_profile + noise
        if self.config.measurement == 'scanner':
            self.last_scans = []
            for part, gauge, estimator in zip(self._rows, self.gauges, self.estimators):
                scan = gauge.scan(self._measured[part], self.time_s)
                self.last_scans.append(scan)
                self._measured[part] = estimator.update(scan['values'], scan['lanes'],
                                                        scan['times_s'])

    def step(self, setpoints: np.ndarray) -> np.ndarray:
        """
        Apply the actuator setpoints for sample k and advance to k + 1.

        Parameters
        ----------
        setpoints : numpy.ndarray
            Requested actuator positions (n,), all beams stacked, finite.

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
        if setpoints.shape != (self.model.n_zones,):
            raise ValueError(f'setpoints have shape {setpoints.shape}, expected '
                             f'({self.model.n_zones},)')
        if not np.all(np.isfinite(setpoints)):
            raise ValueError('setpoints contain NaN or Inf')
        realized = self._faulted(self.limits.apply(setpoints, self.actuator_positions))
        self.actuator_positions = realized
        self._history.appendleft(realized - self.start_positions)
        for delay, dynamics in self.dynamics:
            dynamics.advance(self._history[delay])
        self._output = self._dynamics_output()
        self.step_index += 1
        self._measure()
        return realized.copy()

    def true_gain(self) -> np.ndarray:
        """Return the steady-state gain (m x n) of the plant simulated, perturbation included."""
        return sum((d.steady_state_gain() for _, d in self.dynamics),
                   np.zeros((self.model.n_bins, self.model.n_zones)))

    def _faulted(self, realized: np.ndarray) -> np.ndarray:
        cfg = self.config
        if self.step_index < cfg.faults_from_step or not (cfg.stuck_zones or cfg.dead_zones):
            return realized
        stuck, dead = list(cfg.stuck_zones), list(cfg.dead_zones)
        realized[stuck] = self.actuator_positions[stuck]
        realized[dead] = self.limits.clip_range(np.zeros(self.model.n_zones))[dead]
        return realized

    def hold(self) -> np.ndarray:
        """Advance one sample with the actuators where they are."""
        return self.step(self.actuator_positions)
