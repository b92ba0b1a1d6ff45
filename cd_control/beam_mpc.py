"""
The constrained CD-MPC of a multi-beam model, on its scaled stacked problem (issue 15, item 2).

:class:`StackedMpc` is :class:`cd_control.mpc.CdMpc` (Hu = 1, the cost of the predicted profile,
the move and the picketing, DMC disturbance estimate) applied to the scaled stacked plant of
:mod:`cd_design.stacked`: G_s = W_y G W_u^-1, x = W_u u, y_s = W_y y, with the common dynamics
of the pairs. Only the constraint set differs from the single-beam MPC: the per-zone ranges and
moves of :class:`cd_core.limits.ActuatorLimits` are the QP's bounds, the bend limits of each
beam its rows, and the picketing term p ||D2_b x_b||^2 is summed inside each beam (never across
the joint of two beams). The Hessian is

    H = 2 (q s2 G_s^T G_s + r I + p D2^T D2),   D2 = blockdiag(D2_1, ..., D2_B).

Once u = u_prev the move term vanishes and the loop settles at the minimiser over C of
q s1 ||G_s x - b||^2 + p ||D2 x||^2, which is the ``mpc`` prediction of
:mod:`cd_control.steady_state` with ``picketing = p / (q s1)`` (:meth:`StackedMpc.picketing`).
Nothing here imports rclpy.
"""

from typing import Optional

from cd_control.mpc import CdMpc, MpcConfig
from cd_core.limits import ActuatorLimits as ZoneLimits, block_differences
from cd_core.qp import make_qp_solver
import numpy as np
from scipy import sparse

__all__ = ['StackedMpc']


class _BoxOnly:
    """The exact-feasibility step after the QP: the range, move and held bounds (a clip)."""

    def __init__(self, limits: ZoneLimits) -> None:
        self._limits = limits

    def apply(self, requested: np.ndarray, previous: np.ndarray,
              held: Optional[np.ndarray] = None) -> np.ndarray:
        low, high = self._limits.box(previous, held)
        return np.clip(requested, low, high)


class StackedMpc(CdMpc):
    """
    CD-MPC on a scaled stacked plant with per-beam limits (everything in scaled units).

    Parameters
    ----------
    scaled_gain : numpy.ndarray
        G_s (m x n).
    tau_s, sample_time_s : float
        The pairs' common time constant and the sample time (s).
    delay_samples : int
        Dead time in whole samples.
    limits : ZoneLimits
        The limits of x = W_u u (:meth:`cd_design.stacked.StackedProblem.scaled_limits`).
    config : MpcConfig
        Horizon, weights (scaled units) and QP solver.

    """

    def __init__(self, scaled_gain: np.ndarray, tau_s: float, sample_time_s: float,
                 delay_samples: int, limits: ZoneLimits,
                 config: MpcConfig = MpcConfig()) -> None:
        limits.validate()
        # The single-beam set-up with no limits and no picketing, then this problem's
        # constraint set and per-beam picketing in its place.
        super().__init__(scaled_gain, tau_s, sample_time_s, delay_samples,
                         config=MpcConfig(horizon=config.horizon,
                                          control_horizon=config.control_horizon,
                                          output_weight=config.output_weight,
                                          move_weight=config.move_weight,
                                          picketing_weight=0.0, solver=config.solver,
                                          tolerance=config.tolerance))
        self.config = config
        self.limits = limits
        self._exact = _BoxOnly(limits)
        n = self.n_actuators
        q, r, p = config.output_weight, config.move_weight, config.picketing_weight
        d2 = block_differences(limits.sizes)
        hessian = 2.0 * (q * float(np.sum(self.coeffs ** 2)) * sparse.csr_matrix(self._gram)
                         + r * sparse.identity(n) + p * (d2.T @ d2))
        self._rows, self._row_lower, self._row_upper = limits.rows()
        self._solver = make_qp_solver(config.solver, hessian, self._rows, config.tolerance)

    def picketing(self) -> float:
        """Return p / (q s1): the picketing weight of the equivalent steady-state prediction."""
        return self.config.picketing_weight / (self.config.output_weight
                                               * float(np.sum(self.coeffs)))
