"""
The constrained CD-MPC of the industrial kind, for every model (beams x measurements).

It runs on the scaled stacked problem of :mod:`cd_design.stacked`: G_s = W_y G W_u^-1,
x = W_u u, y_s = W_y y (a single-beam machine is one beam and one measurement). The prediction
model is y = p(s) G u + d with one FOPDT p(s), sampled exactly (:mod:`cd_core.fopdt`: pole a,
dead time D + f samples): for a model whose pairs differ in dead time, p_0(s) of its dead-time
compensation (:mod:`cd_core.compensation`), u then being the MPC's commands, which the node
delays k_b samples per beam (and the profile k_m per measurement) so that every pair is p_0(s)
from command to the profile the MPC acts on (:mod:`cd_control.svd.dead_time`). The output
disturbance d is estimated as the last measurement minus the model output and held over the
horizon (DMC, offset-free).

With a control horizon Hu = 1 the next setpoint x is held over the prediction horizon, the Hp
samples k + D + i, i = 1 .. Hp, after the dead time, so x[k+D+i] = x_free,i + c_i x with
c_i = 1 - a^(i - f), and the cost (quadratic on the predicted profile, the move and the
picketing inside each beam)

    J = q sum_i ||C (G_s x[k+D+i] + d - t)||^2 + r ||x - x_prev||^2 + p ||D2 x||^2

is 0.5 x^T H x + f^T x with the constant H = 2 (q s2 G_s^T C G_s + r I + p D2^T D2),
s2 = sum c_i^2, D2 = blockdiag of each beam's second differences. C is the identity, or with
``mean_free`` the removal of each measurement's on-sheet mean (the 2-sigma's own measure: the
mean is the MD controls' job). The weights are relative, so that they mean the same on any
scaling: q = 1, r = ``move_weight`` s2 sigma_max(G_s)^2, p = ``picketing_weight`` s1
(s1 = sum c_i). Once x = x_prev the move term vanishes and the loop settles at the minimiser over
the limits of ||C (G_s x - b)||^2 + ``picketing_weight`` ||D2 x||^2: the ``mpc`` prediction of
:func:`cd_control.predict.steady_state.predict` (with the same ``mean_free``).

Every limit of the model (range, move and held zones as bounds; each beam's first- and
second-order bend limits and average as rows) is a QP constraint, solved through
:func:`cd_core.qp.make_qp_solver` with its status checked (a QP not solved holds the
actuators). The result is clipped to the box; what the solver's tolerance leaves of a row
limit exceeded is reported (:attr:`MpcStep.row_excess`), and the plant's limits have the last
word. Nothing here imports rclpy.
"""

from dataclasses import dataclass, replace
import math
from typing import Any, Mapping, Optional, Sequence

from cd_core.compensation import dynamics_compensation
from cd_core.fopdt import DelayLine, SampledFopdt
from cd_core.limits import ActuatorLimits, block_differences
from cd_core.qp import make_qp_solver, QpError
from cd_design.stacked import stacked_problem, StackedProblem
import numpy as np
from scipy import sparse

__all__ = ['CdMpc', 'MpcConfig', 'MpcStep', 'model_mpc', 'DEFAULT_MOVE_WEIGHT',
           'centred_on_sheets', 'single_beam_limits']

#: The relative move weight that gives the paper machine (Hp 8, T 20 s) its r = 0.0144.
DEFAULT_MOVE_WEIGHT = 1.75e-4
_DENSE_ABOVE = 0.1  # a scaled gain with more non-zeros than this fraction stays dense


@dataclass(frozen=True)
class MpcConfig:
    """
    Tuning of the CD-MPC (relative weights, module docstring).

    Attributes
    ----------
    horizon : int
        Hp, prediction samples after the dead time (industry: about 8).
    control_horizon : int
        Hu; only 1 (the setpoint held over the horizon) is implemented.
    move_weight : float
        r relative to s2 sigma_max(G_s)^2, >= 0.
    picketing_weight : float
        p relative to s1, >= 0: the ``picketing`` of the steady-state prediction.
    mean_free : bool
        Weigh each measurement's profile about its on-sheet mean (the 2-sigma), not the mean.
    solver : str
        'daqp', 'osqp' or 'proxsuite'.
    tolerance : float
        The QP solver's tolerance.

    """

    horizon: int = 8
    control_horizon: int = 1
    move_weight: float = DEFAULT_MOVE_WEIGHT
    picketing_weight: float = 0.0
    mean_free: bool = False
    solver: str = 'daqp'
    tolerance: float = 1e-8

    def validate(self) -> None:
        """Raise ValueError, saying why, for a tuning the MPC cannot run."""
        if self.control_horizon != 1:
            raise ValueError(f'control_horizon {self.control_horizon}: only 1 is implemented')
        if self.horizon < 1:
            raise ValueError(f'horizon must be >= 1, got {self.horizon}')
        weights = (self.move_weight, self.picketing_weight)
        if not all(math.isfinite(w) and w >= 0 for w in weights):
            raise ValueError(f'move_weight and picketing_weight must be finite and >= 0, got '
                             f'{weights}')
        if not (math.isfinite(self.tolerance) and self.tolerance > 0):
            raise ValueError(f'tolerance must be > 0, got {self.tolerance}')


@dataclass(frozen=True)
class MpcStep:
    """
    One MPC sample: setpoints (n, actuator units), QP iterations, hold reason, saturation.

    ``saturated`` counts the zones at a range or move bound (held zones excluded);
    ``row_excess`` is the largest amount by which the setpoints exceed a bend or average limit
    (scaled units, 0 when all hold): the solver's tolerance (daqp: 1e-13; OSQP: up to 3e-7).
    """

    setpoints: np.ndarray
    iterations: int
    held: bool
    reason: str
    saturated: int = 0
    row_excess: float = 0.0


class CdMpc:
    """
    CD-MPC with Hu = 1 on a scaled stacked problem; profiles and setpoints in their own units.

    Parameters
    ----------
    problem : StackedProblem
        G, the scalings W_y and W_u, the scaled SVD (its sigma_max sets r) and the target.
    dynamics : SampledFopdt
        The pairs' common p(s) sampled at the controller's sample time.
    config : MpcConfig
        Horizon, relative weights, mean handling and QP solver.
    limits : ActuatorLimits, optional
        The constraint set in actuator units (default: the problem's, from the model).
    sheets : sequence of numpy.ndarray, optional
        Each measurement's on-sheet bins (indices into the stacked profile); needed by
        ``mean_free`` (default: all bins with W_y > 0 as one measurement).

    """

    def __init__(self, problem: StackedProblem, dynamics: SampledFopdt,
                 config: MpcConfig = MpcConfig(), limits: Optional[ActuatorLimits] = None,
                 sheets: Optional[Sequence[np.ndarray]] = None) -> None:
        config.validate()
        limits = problem.limits if limits is None else limits
        limits.validate()
        self.config, self.limits, self.dynamics = config, limits, dynamics
        self._w_y = np.asarray(problem.output_scale, dtype=float)
        self._w_u = np.asarray(problem.input_scale, dtype=float)
        self._scaled_limits = limits.scaled(self._w_u)
        dense = problem.scaled_gain
        self.gain: Any = (sparse.csr_matrix(dense) if np.count_nonzero(dense)
                          < _DENSE_ABOVE * dense.size else dense)
        m, n = dense.shape
        on = self._w_y > 0
        given = [np.flatnonzero(on)] if sheets is None else sheets
        self._sheets = [np.asarray(sheet) for sheet in given]
        self.coeffs = dynamics.step_response(config.horizon)
        s1, s2 = float(np.sum(self.coeffs)), float(np.sum(self.coeffs ** 2))
        # The cost divided by sigma_max^2 (same minimiser): H of order s2 on any scaling, which
        # the solvers' absolute tolerances and infeasibility tests assume.
        sigma_max = float(problem.svd.sigma[0])
        self.gain = self.gain / sigma_max
        self._r = config.move_weight * s2
        p = config.picketing_weight * s1 / sigma_max ** 2
        gram = self.gain.T @ self.gain
        if config.mean_free:
            means = np.stack([np.asarray(self.gain[s].sum(axis=0)).ravel() / np.sqrt(s.size)
                              for s in self._sheets])
            gram = (gram.toarray() if sparse.issparse(gram) else gram) - means.T @ means
        self._gram = gram
        d2 = block_differences(limits.sizes)
        hessian = (2.0 * (s2 * sparse.csr_matrix(gram) + self._r * sparse.identity(n)
                          + p * (d2.T @ d2))).tocsr()
        self._rows, self._row_low, self._row_high = self._scaled_limits.rows()
        self._solver = make_qp_solver(config.solver, hessian, self._rows, config.tolerance)
        self._gt_target = self.gain.T @ self._centred(self._w_y * problem.target / sigma_max)
        self._profile_scale = 1.0 / sigma_max
        self._line: Optional[DelayLine] = None
        self._setpoints: Optional[np.ndarray] = None
        self._advanced = False
        self.held = np.zeros(n, dtype=bool)
        self.max_missing_fraction = 0.25
        self._last_profile = np.zeros(m)

    @property
    def n_actuators(self) -> int:
        """Return the number of actuator zones n (all beams)."""
        return int(self._w_u.size)

    @property
    def setpoints(self) -> Optional[np.ndarray]:
        """Return the last setpoint profile in actuator units (n,), or None before start."""
        return None if self._setpoints is None else self._setpoints / self._w_u

    def _centred(self, scaled: np.ndarray) -> np.ndarray:
        return centred_on_sheets(scaled, self._sheets if self.config.mean_free else None)

    def set_target(self, target: np.ndarray) -> None:
        """Set the target profile (m, measurement units), finite on the sheet."""
        target = np.asarray(target, dtype=float)
        if target.shape != self._w_y.shape or not np.all(np.isfinite(target[self._w_y > 0])):
            raise ValueError(f'target must be {self._w_y.size} values, finite on the sheet')
        self._gt_target = self.gain.T @ self._centred(self._w_y * self._profile_scale
                                                      * np.nan_to_num(target))

    def start(self, positions: np.ndarray) -> None:
        """Anchor on the actuators' positions (actuator units), the process settled there."""
        positions = np.asarray(positions, dtype=float)
        if positions.shape != (self.n_actuators,) or not np.all(np.isfinite(positions)):
            raise ValueError(f'actuator positions must be {self.n_actuators} finite values')
        x = self._w_u * positions
        self._line = DelayLine(self.dynamics, x)
        self._setpoints = x.copy()
        self._advanced = True

    def _hold(self, previous: np.ndarray, reason: str) -> MpcStep:
        return MpcStep(previous / self._w_u, 0, True, reason)

    def update(self, profile: np.ndarray, realized: Optional[np.ndarray] = None) -> MpcStep:
        """
        Run one sample: advance the model with the last realized move, solve the QP.

        Parameters
        ----------
        profile : numpy.ndarray
            Measured profile (m,), measurement units. Off-sheet bins are ignored; NaN or Inf
            on-sheet bins are missing and keep their last value. More than
            ``max_missing_fraction`` of the on-sheet bins missing: hold.
        realized : numpy.ndarray, optional
            Where the actuators went for the last setpoints (default: the setpoints).

        """
        if self._setpoints is None or self._line is None:
            return MpcStep(np.zeros(self.n_actuators), 0, True, 'not started')
        previous = (self._setpoints if realized is None
                    else self._w_u * np.asarray(realized, dtype=float))
        profile = np.asarray(profile, dtype=float)
        if profile.shape != self._w_y.shape:
            return self._hold(previous, f'profile has {profile.size} values, expected '
                                        f'{self._w_y.size}')
        if previous.shape != (self.n_actuators,) or not np.all(np.isfinite(previous)):
            return self._hold(self._setpoints, 'realized positions not finite or wrong size')
        on = self._w_y > 0
        missing = ~np.isfinite(profile) & on
        count = int(np.count_nonzero(missing))
        if count > self.max_missing_fraction * np.count_nonzero(on):
            return self._hold(previous, f'{count} of {int(np.count_nonzero(on))} on-sheet '
                                        'bins missing')
        scaled = np.where(on, self._w_y * self._profile_scale
                          * np.where(np.isfinite(profile), profile, 0.0), 0.0)
        scaled = np.where(missing, self._last_profile, scaled)
        self._last_profile = scaled
        if not self._advanced:
            self._line.advance(previous)
        self._advanced = False
        s1 = float(np.sum(self.coeffs))
        free = self.coeffs @ self._line.free_response(self.config.horizon)
        gt_error = self.gain.T @ self._centred(scaled - self.gain @ self._line.state)
        f = 2.0 * (self._gram @ free + s1 * (gt_error - self._gt_target) - self._r * previous)
        lower, upper = self._scaled_limits.box(previous, self.held)
        try:
            x, iterations = self._solver.solve(f, lower, upper, self._row_low, self._row_high,
                                               previous)
        except QpError as err:
            self._setpoints = previous.copy()
            return self._hold(previous, str(err))
        if not np.all(np.isfinite(x)):
            self._setpoints = previous.copy()
            return self._hold(previous, f'{self.config.solver} returned non-finite setpoints')
        self._setpoints = np.clip(x, lower, upper)
        tol = 1e-9 * (1.0 + np.abs(self._setpoints))
        at_bound = ((np.abs(self._setpoints - lower) <= tol)
                    | (np.abs(self._setpoints - upper) <= tol))
        saturated = int(np.count_nonzero(at_bound & ~self.held))
        excess = 0.0
        if self._rows.shape[0]:
            values = self._rows @ self._setpoints
            excess = max(0.0, float(np.max(np.maximum(values - self._row_high,
                                                      self._row_low - values))))
        return MpcStep(self._setpoints / self._w_u, iterations, False, '', saturated, excess)

    def prediction(self, setpoints: np.ndarray) -> np.ndarray:
        """
        Return the model's profiles at k + D + i, i = 1 .. Hp, for ``setpoints`` held from now.

        The state is the one the last :meth:`update` predicted from (advanced with the last
        realized move); ``setpoints`` (n,) in actuator units. Returns (Hp, m) in measurement
        units, p(s) G u without the disturbance estimate d; NaN off the sheet (W_y = 0).
        """
        if self._line is None:
            raise ValueError('the MPC is not started')
        x = self._w_u * np.asarray(setpoints, dtype=float)
        states = self._line.free_response(self.config.horizon) + self.coeffs[:, None] * x
        scaled = np.asarray(self.gain @ states.T).T
        on = self._w_y > 0
        out = np.full(scaled.shape, np.nan)
        out[:, on] = scaled[:, on] / (self._w_y[on] * self._profile_scale)
        return out


def centred_on_sheets(values: np.ndarray,
                      sheets: Optional[Sequence[np.ndarray]]) -> np.ndarray:
    """Return values (or the rows of a matrix) less each sheet's mean; unchanged without sheets."""
    if sheets is None:
        return values
    out = np.array(values, dtype=float)
    for sheet in sheets:
        out[sheet] -= np.mean(out[sheet], axis=0)
    return out


def model_mpc(model: Any, sample_time_s: float, config: MpcConfig = MpcConfig(),
              limits: Optional[ActuatorLimits] = None,
              problem: Optional[StackedProblem] = None) -> CdMpc:
    """
    Return the MPC of a model (beams x measurements) at a sample time.

    ``problem`` defaults to :func:`cd_design.stacked.stacked_problem` of the model (give one to
    predict with another G, e.g. a design's); ``limits`` to the model's. The dynamics are
    p_0(s) of the model's dead-time compensation at T (the pairs' common (theta, tau) when
    they share it), sampled exactly, a fractional dead time included.

    Raises
    ------
    cd_core.model.ModelError
        When the pairs cannot be compensated to one p(s) at T, with the reason.

    """
    p0 = dynamics_compensation(model, sample_time_s)
    theta_s, tau_s = p0.theta_s, p0.tau_s
    problem = stacked_problem(model) if problem is None else problem
    sheets = [np.flatnonzero(on) + part.start for on, part in
              zip((m.on_sheet for m in model.measurements), model.measurement_slices())]
    mpc = CdMpc(problem, SampledFopdt.from_continuous(theta_s, tau_s, sample_time_s), config,
                limits, sheets)
    return mpc


def single_beam_limits(values: Mapping[str, Any], n: int) -> ActuatorLimits:
    """
    Return the one-beam limits of svd_controller's and mpc_controller's parameters (n zones).

    ``values`` holds ``actuator_min``, ``actuator_max``, ``max_move``, ``max_bend1``,
    ``max_bending``, ``average_min`` and ``average_max`` (actuator units, +-inf: none).

    Raises
    ------
    ValueError
        When they describe an empty set (the reason names the limit).

    """
    limits = replace(ActuatorLimits.single(*(float(values[k]) for k in (
        'actuator_min', 'actuator_max', 'max_move', 'max_bending', 'max_bend1', 'average_min',
        'average_max'))), sizes=(n,))
    limits.validate()
    return limits
