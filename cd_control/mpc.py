"""
A constrained CD-MPC of the industrial kind, to measure the SVD controller against.

The prediction model is the separable process of the design, y = p(s) G u + d, sampled exactly
as the simulator does (zero-order hold, dead time D whole samples, pole a = exp(-T / tau)):
x[k+1] = a x[k] + (1 - a) u[k - D], y[k] = G x[k]. The output disturbance d is estimated as
the last measurement minus the model output and held over the horizon (DMC, offset-free).

With a control horizon Hu = 1 the next setpoint u is held over the prediction horizon, the Hp
samples j = D + 1 ... D + Hp after the dead time (the earlier ones do not depend on u), so

    x[k+j] = x_free[k+j] + c_j u,   c_j = 1 - a^(j - D),

and the cost (quadratic on the predicted profile, the move and the picketing)

    J = q sum_j ||G x[k+j] + d - t||^2 + r ||u - u[k-1]||^2 + p ||D2 u||^2

is 0.5 u^T H u + f^T u with the constant H = 2 (q s2 G^T G + r I + p D2^T D2), s2 = sum c_j^2.
Every constraint of :class:`cd_core.limits.ActuatorLimits` (range, move, held zones as bounds;
first- and second-order bend limits and the average as rows) is a QP constraint. The QP result
then passes through the same limits (exact feasibility whatever the solver's tolerance).
"""

from collections import deque
from dataclasses import dataclass, replace
import math
from typing import Optional

from cd_core.limits import ActuatorLimits
from cd_core.qp import make_qp_solver, QpError
import numpy as np
from scipy import sparse

__all__ = ['CdMpc', 'MpcConfig', 'MpcStep', 'constraint_rows']


@dataclass(frozen=True)
class MpcConfig:
    """
    Tuning of the CD-MPC.

    Attributes
    ----------
    horizon : int
        Hp, prediction samples after the dead time (industry: about 8).
    control_horizon : int
        Hu; only 1 (the setpoint held over the horizon) is implemented.
    output_weight, move_weight, picketing_weight : float
        q, r, p of the cost (q > 0, r >= 0, p >= 0).
    solver : str
        'daqp', 'osqp' or 'proxsuite'.

    """

    horizon: int = 8
    control_horizon: int = 1
    output_weight: float = 1.0
    move_weight: float = 0.0144
    picketing_weight: float = 0.0
    solver: str = 'daqp'
    tolerance: float = 1e-8

    def validate(self) -> None:
        """Raise ValueError, saying why, for a tuning the MPC cannot run."""
        if self.control_horizon != 1:
            raise ValueError(f'control_horizon {self.control_horizon}: only 1 is implemented')
        if self.horizon < 1:
            raise ValueError(f'horizon must be >= 1, got {self.horizon}')
        weights = (self.output_weight, self.move_weight, self.picketing_weight)
        if not all(math.isfinite(w) and w >= 0 for w in weights) or self.output_weight <= 0:
            raise ValueError('output_weight must be > 0, move and picketing weights >= 0')


@dataclass(frozen=True)
class MpcStep:
    """
    One MPC sample: setpoints (n,), QP iterations, hold reason ('' = acted), saturation.

    ``saturated`` counts the zones at a range or move bound (held zones excluded).
    """

    setpoints: np.ndarray
    iterations: int
    held: bool
    reason: str
    saturated: int = 0


def constraint_rows(n: int, limits: ActuatorLimits) -> tuple:
    """
    Return (A, lower, upper): the bend and average limits as rows bl <= A u <= bu.

    Rows: the first differences (n - 1) if ``max_bend1`` is finite, the second differences
    (n - 2) if ``max_bending`` is, and the mean (1) if an average bound is.
    """
    blocks, lower, upper = [], [], []
    if math.isfinite(limits.max_bend1) and n >= 2:
        blocks.append(sparse.diags([-np.ones(n - 1), np.ones(n - 1)], [0, 1], (n - 1, n)))
        lower.append(np.full(n - 1, -limits.max_bend1))
        upper.append(np.full(n - 1, limits.max_bend1))
    if math.isfinite(limits.max_bending) and n >= 3:
        ones = np.ones(n - 2)
        blocks.append(sparse.diags([ones, -2 * ones, ones], [0, 1, 2], (n - 2, n)))
        lower.append(np.full(n - 2, -limits.max_bending))
        upper.append(np.full(n - 2, limits.max_bending))
    if math.isfinite(limits.average_min) or math.isfinite(limits.average_max):
        blocks.append(sparse.csr_matrix(np.full((1, n), 1.0 / n)))
        lower.append(np.array([limits.average_min]))
        upper.append(np.array([limits.average_max]))
    if not blocks:
        return sparse.csr_matrix((0, n)), np.zeros(0), np.zeros(0)
    return sparse.vstack(blocks).tocsr(), np.concatenate(lower), np.concatenate(upper)


def _second_difference(n: int) -> sparse.csr_matrix:
    if n < 3:
        return sparse.csr_matrix((0, n))
    ones = np.ones(n - 2)
    return sparse.diags([ones, -2 * ones, ones], [0, 1, 2], (n - 2, n)).tocsr()


class CdMpc:
    """
    CD-MPC with Hu = 1 on the separable FOPDT model, constraints as QP constraints.

    Parameters
    ----------
    gain_matrix : numpy.ndarray or scipy.sparse matrix
        G = P_CD (m x n), the steady-state gains.
    tau_s, sample_time_s : float
        Time constant and sample time (s).
    delay_samples : int
        Dead time in whole samples D.
    limits : ActuatorLimits
        The constraint set (its ``picketing_weight`` smoothing is not used: picketing is in
        the cost here).
    config : MpcConfig
        Horizons, weights and the QP solver.

    """

    def __init__(self, gain_matrix, tau_s: float, sample_time_s: float, delay_samples: int,
                 limits: ActuatorLimits = ActuatorLimits(),
                 config: MpcConfig = MpcConfig()) -> None:
        config.validate()
        limits.validate()
        self.config, self.limits = config, limits
        self.gain = gain_matrix.tocsr() if sparse.issparse(gain_matrix) else np.asarray(
            gain_matrix, dtype=float)
        m, n = self.gain.shape
        self.delay = int(delay_samples)
        self.pole = math.exp(-sample_time_s / tau_s)
        self.coeffs = 1.0 - self.pole ** np.arange(1, config.horizon + 1)
        gram = self.gain.T @ self.gain  # sparse for a sparse G: banded for a CD array
        self._gram = gram.tocsr() if sparse.issparse(gram) else np.asarray(gram)
        q, r, p = config.output_weight, config.move_weight, config.picketing_weight
        d2 = _second_difference(n)
        hessian = 2.0 * (q * float(np.sum(self.coeffs ** 2)) * sparse.csr_matrix(self._gram)
                         + r * sparse.identity(n) + p * (d2.T @ d2))
        self._rows, self._row_lower, self._row_upper = constraint_rows(n, limits)
        self._solver = make_qp_solver(config.solver, hessian, self._rows, config.tolerance)
        self._gt_target = np.zeros(n)
        self._state: Optional[np.ndarray] = None
        self._line: deque = deque()
        self._setpoints: Optional[np.ndarray] = None
        self.held = np.zeros(n, dtype=bool)
        self._exact = replace(limits, picketing_weight=0.0)
        self.max_missing_fraction = 0.25
        self._last_profile: Optional[np.ndarray] = None

    @property
    def n_actuators(self) -> int:
        """Return the number of actuators n."""
        return self.gain.shape[1]

    @property
    def setpoints(self) -> Optional[np.ndarray]:
        """Return the last setpoint profile (n,), or None before :meth:`start`."""
        return None if self._setpoints is None else self._setpoints.copy()

    def set_target(self, target: np.ndarray) -> None:
        """Set the target profile (m,), finite."""
        target = np.asarray(target, dtype=float)
        if target.shape != (self.gain.shape[0],) or not np.all(np.isfinite(target)):
            raise ValueError(f'target must be {self.gain.shape[0]} finite values')
        self._gt_target = self.gain.T @ target

    def start(self, positions: np.ndarray) -> None:
        """Anchor on the actuators' positions, the process taken as settled there."""
        positions = np.asarray(positions, dtype=float)
        if positions.shape != (self.n_actuators,) or not np.all(np.isfinite(positions)):
            raise ValueError(f'actuator positions must be {self.n_actuators} finite values')
        self._state = positions.copy()
        self._line = deque([positions.copy()] * self.delay)
        self._setpoints = positions.copy()
        self._advanced = True

    def _advance_model(self, realized: np.ndarray) -> None:
        self._line.append(realized)
        delayed = self._line.popleft()
        self._state = self.pole * self._state + (1.0 - self.pole) * delayed

    def _free_response_sum(self) -> np.ndarray:
        # sum_j c_j x_free[k+j], j = D+1 .. D+Hp: the delay line's known inputs bring the state
        # to x[k+D]; afterwards the free part decays as a^(j-D) (u enters through c_j).
        x = self._state.copy()
        for delayed in self._line:
            x = self.pole * x + (1.0 - self.pole) * delayed
        decay = self.pole ** np.arange(1, self.config.horizon + 1)
        return float(np.sum(self.coeffs * decay)) * x

    def update(self, profile: np.ndarray, realized: Optional[np.ndarray] = None) -> MpcStep:
        """
        Run one sample: advance the model with the last realized move, solve the QP.

        Parameters
        ----------
        profile : numpy.ndarray
            Measured profile (m,); NaN or Inf lanes are missing: they keep their last value
            (no news from them). More than ``max_missing_fraction`` missing: hold.
        realized : numpy.ndarray, optional
            Where the actuators went for the last setpoints (default: the setpoints).

        """
        if self._setpoints is None:
            return MpcStep(np.zeros(self.n_actuators), 0, True, 'not started')
        profile = np.asarray(profile, dtype=float)
        m = self.gain.shape[0]
        if profile.shape != (m,):
            return MpcStep(self._setpoints.copy(), 0, True,
                           f'profile has {profile.size} values, expected {m}')
        missing = ~np.isfinite(profile)
        if np.count_nonzero(missing) > self.max_missing_fraction * m:
            return MpcStep(self._setpoints.copy(), 0, True,
                           f'{int(np.count_nonzero(missing))} of {m} lanes missing')
        if np.any(missing):
            last = self._last_profile if self._last_profile is not None else np.zeros(m)
            profile = np.where(missing, last, profile)
        self._last_profile = profile
        previous = self._setpoints if realized is None else np.asarray(realized, dtype=float)
        if not self._advanced:
            self._advance_model(previous)
        self._advanced = False
        q, r = self.config.output_weight, self.config.move_weight
        s1 = float(np.sum(self.coeffs))
        gt_disturbance = self.gain.T @ profile - self._gram @ self._state
        f = 2.0 * (q * (self._gram @ self._free_response_sum()
                        + s1 * (gt_disturbance - self._gt_target)) - r * previous)
        lower, upper = self.limits.box(previous, self.held)
        try:
            u, iterations = self._solver.solve(f, lower, upper, self._row_lower,
                                               self._row_upper, previous)
        except QpError as err:
            self._setpoints = previous.copy()
            return MpcStep(previous.copy(), 0, True, str(err))
        self._setpoints = self._exact.apply(u, previous, self.held)
        tol = 1e-9 * (1.0 + np.abs(self._setpoints))
        at_bound = (np.abs(self._setpoints - lower) <= tol) | (np.abs(self._setpoints - upper)
                                                               <= tol)
        saturated = int(np.count_nonzero(at_bound & ~self.held))
        return MpcStep(self._setpoints.copy(), iterations, False, '', saturated)
