"""
Constraint-aware SVD control: the limits projected in the scaled mode space (issue 15, item 4).

Today's SVD controller clips its request to the limits (a Euclidean projection). Its fixed point
under active limits minimises the ACTUATOR-space distance ||V_c^T x - S_c^-1 U_c^T b|| over
the limits (see :mod:`cd_control.steady_state`): the huge least-squares solution of an
ill-conditioned plant clipped, 2-sigma worse than doing nothing on a two-beam moisture machine.

Here the request w is projected in the metric of the modes,

    x = argmin_{x in C} (x - w)^T H (x - w),
    H = V_c diag(s_i / k_i) V_c^T + mu (I - V_c V_c^T),

k_i the step a settled, cut mode i requests per unit of error (:func:`request_gains`: C_i B_i
for IMC-PI, from the settled tracked state for IMC-PID; IMC gains scale as 1 / s_i, eq. 25, so
then H is proportional to G_c^T G_c), mu the smallest controlled s_i / k_i. The anti-windup
(tracking, :meth:`ConstraintAwareSvdController._advance`) feeds the realized modes
V^T u_real back, so the states integrate only what the actuators did
(windup-free), and a request inside the limits is returned as it is (bumpless: with no active
limit the controller is today's). Its fixed point minimises the PROFILE-space error
||U_c^T (b - G_s x)|| over C, the constrained least squares that the CD-MPC settles at too.

:class:`MetricProjection` has the interface of the limits the controller calls (``validate``,
``clip_range``, ``admits``, ``report``), so the hook is the ``limits`` argument: no change to
the controller's sample. Each projection is one QP with the constant Hessian H (daqp); a
sample whose request meets every limit does no QP.
"""

from typing import Optional

from cd_control.controller import SvdController
from cd_control.qp_solvers import make_qp_solver
from cd_core.beam_limits import ZoneLimits
from cd_core.limits import LimitReport
from cd_core.lti_bank import SisoBank
import numpy as np

__all__ = ['ConstraintAwareSvdController', 'MetricProjection', 'mode_metric', 'request_gains']


def _tracking_response(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: float,
                       error: float, level: float) -> float:
    """Return the settled request minus the realized position of one cut mode (see below)."""
    norm2 = float(c @ c)
    shift = np.eye(c.size) - np.outer(c, c) / norm2
    # The tracked state x_s (output shifted onto the realized level t = r - offset) settles at
    # x_s = P (A x_s + B e) + c (t - D e) / |c|^2; the next request is C (A x_s + B e) + D e.
    settled = np.linalg.solve(np.eye(c.size) - shift @ a,
                              shift @ b * error + c * (level - d * error) / norm2)
    return float(c @ (a @ settled + b * error) + d * error - level)


def request_gains(modes: SisoBank, controlled: np.ndarray) -> np.ndarray:
    """
    Return k_i, the step a settled, cut mode requests per unit of steady error (r,).

    With the tracking anti-windup of :class:`ConstraintAwareSvdController` the state of a mode
    whose output was cut is shifted along C_i so that its output is the realized position r,
    then advanced with the error e: x_s <- P_i (A_i x_s + B_i e) + c_i (r - D_i e) / |c_i|^2,
    P_i = I - c_i c_i^T / |c_i|^2. When that map settles (spectral radius of P_i A_i < 1) the
    request is r + k_i e. For a first-order integrator (IMC-PI) k_i = C_i B_i; for higher
    orders (IMC-PID with its derivative filter) k_i comes from the settled tracked state.

    Raises
    ------
    ValueError
        When a controlled mode's tracking does not settle, its request depends on the position
        itself (no integrator: the fixed point is not the one of the metric), or k_i <= 0.

    """
    controlled = np.asarray(controlled, dtype=bool)
    gains = np.zeros(modes.channels)
    for i in np.flatnonzero(controlled):
        a, b, c, d = modes.a[i], modes.b[i], modes.c[i], float(modes.d[i])
        if not float(c @ c) > 0:
            raise ValueError(f'mode {i}: C = 0, the mode controller has no state to track')
        if np.max(np.abs(np.linalg.eigvals((np.eye(c.size) - np.outer(c, c) / (c @ c)) @ a))) \
                >= 1.0 - 1e-9:
            raise ValueError(f'mode {i}: the tracking anti-windup does not settle for this '
                             'mode controller (spectral radius of P A >= 1)')
        gains[i] = _tracking_response(a, b, c, d, 1.0, 0.0)
        drift = _tracking_response(a, b, c, d, 0.0, 1.0)
        if abs(drift) > 1e-9 or not gains[i] > 0:
            raise ValueError(f'mode {i}: the scaled-mode projection needs integrating mode '
                             f'controllers (IMC-PI or IMC-PID); this one requests {drift:+.3g} '
                             f'per unit of position and {gains[i]:+.3g} per unit of error')
    return gains


def mode_metric(v_matrix: np.ndarray, sigma: np.ndarray, gains: np.ndarray,
                controlled: np.ndarray) -> np.ndarray:
    """
    Return H = V_c diag(s_i / k_i) V_c^T + mu (I - V_c V_c^T), mu = min s_i / k_i (n x n).

    H is divided by its largest weight (the projection does not change, the QP is better
    scaled).
    """
    controlled = np.asarray(controlled, dtype=bool)
    v_c = np.asarray(v_matrix, dtype=float)[:, controlled]
    weights = np.asarray(sigma, dtype=float)[controlled] / np.asarray(gains)[controlled]
    weights = weights / float(np.max(weights))
    mu = float(np.min(weights)) if weights.size else 1.0
    metric = (v_c * (weights - mu)) @ v_c.T + mu * np.eye(v_c.shape[0])
    return 0.5 * (metric + metric.T)


class MetricProjection:
    """
    The limits of a stacked actuator vector, projected onto in a metric H (identity: clipping).

    Parameters
    ----------
    limits : ZoneLimits
        The constraint set, in the controller's coordinates.
    metric : numpy.ndarray, optional
        H (n x n), symmetric positive definite; None for the Euclidean projection (a clip when
        there are no bend limits).

    """

    def __init__(self, limits: ZoneLimits, metric: Optional[np.ndarray] = None) -> None:
        limits.validate()
        self.zone_limits = limits
        self.metric = None if metric is None else np.asarray(metric, dtype=float)
        rows, self._row_low, self._row_high = limits.rows()
        self._rows = rows
        self._solver = None
        if self.metric is not None or rows.shape[0] > 0:
            hessian = np.eye(limits.n) if self.metric is None else self.metric
            self._solver = make_qp_solver('daqp', hessian, rows, 1e-10)

    def validate(self) -> None:
        """Raise ValueError for limits that describe an empty set."""
        self.zone_limits.validate()

    def clip_range(self, u: np.ndarray) -> np.ndarray:
        """Return u clipped to the zones' ranges."""
        return self.zone_limits.clip_range(u)

    def box(self, previous: np.ndarray, held: Optional[np.ndarray] = None):
        """Return (lower, upper) of range, move and held zones given ``previous``."""
        return self.zone_limits.box(previous, held)

    def admits(self, requested: np.ndarray, previous: np.ndarray,
               held: Optional[np.ndarray] = None) -> bool:
        """Return True when the request meets every limit (then it is realized as it is)."""
        return self.zone_limits.admits(requested, previous, held)

    def report(self, requested: np.ndarray, previous: np.ndarray,
               held: Optional[np.ndarray] = None) -> LimitReport:
        """
        Return the projection of ``requested`` onto the limits with the masks of what bound.

        Raises
        ------
        cd_control.qp_solvers.QpError
            When the QP is not solved (the controller then holds; nothing falls back).

        """
        requested = np.asarray(requested, dtype=float)
        previous = np.asarray(previous, dtype=float)
        low, high = self.zone_limits.box(previous, held)
        if self._solver is None:
            x = np.clip(requested, low, high)
        else:
            hessian = np.eye(requested.size) if self.metric is None else self.metric
            x, _ = self._solver.solve(-(hessian @ requested), low, high, self._row_low,
                                      self._row_high, previous)
            x = np.clip(x, low, high)
        return self._classify(requested, previous, x)

    def _classify(self, requested: np.ndarray, previous: np.ndarray,
                  x: np.ndarray) -> LimitReport:
        limits = self.zone_limits
        tol = 1e-9 * (1.0 + np.abs(requested))
        moved = np.abs(x - requested) > tol
        at_range = (np.abs(x - limits.lower) <= tol) | (np.abs(x - limits.upper) <= tol)
        at_move = ~at_range & (np.abs(x - previous) >= limits.max_move - tol)
        at_bending = moved & ~at_range & ~at_move
        return LimitReport(realized=x, at_range=at_range & (moved | (x != previous)),
                           at_move=at_move, at_bending=at_bending)


class ConstraintAwareSvdController(SvdController):
    """
    The SVD controller with its limits projected in the scaled mode space.

    Parameters
    ----------
    u_matrix, v_matrix, modes, controlled
        As for :class:`cd_control.controller.SvdController` (scaled coordinates).
    sigma : numpy.ndarray
        The singular values (r,) of the scaled plant.
    limits : ZoneLimits
        The limits in the controller's (scaled) coordinates.
    metric : str
        ``modes`` (H of :func:`mode_metric`) or ``euclidean`` (today's clipping, for comparison).
    **kwargs
        Passed to :class:`SvdController` (anti_windup, max_missing_fraction, ...).

    """

    def __init__(self, u_matrix: np.ndarray, v_matrix: np.ndarray, modes: SisoBank,
                 controlled: np.ndarray, sigma: np.ndarray, limits: ZoneLimits,
                 metric: str = 'modes', **kwargs) -> None:
        if metric not in ('modes', 'euclidean'):
            raise ValueError(f"metric '{metric}' is unknown (modes or euclidean)")
        self.sigma = np.asarray(sigma, dtype=float)
        self.metric_name, self.zone_limits = metric, limits
        super().__init__(u_matrix, v_matrix, modes, controlled,
                         self._projection(v_matrix, modes, controlled), **kwargs)

    def _projection(self, v_matrix: np.ndarray, modes: SisoBank,
                    controlled: np.ndarray) -> MetricProjection:
        if self.metric_name == 'euclidean':
            return MetricProjection(self.zone_limits)
        return MetricProjection(self.zone_limits, mode_metric(
            v_matrix, self.sigma, request_gains(modes, controlled), controlled))

    def _advance(self, error: np.ndarray, command: np.ndarray, realized: np.ndarray) -> None:
        # Tracking anti-windup: shift each cut mode's state along C so that its output, with
        # this sample's error, equals the realized position; then integrate the plain error.
        # Hanus' conditioning e + (v_r - v) / D moves the state by (C B / D) (v_r - v): for a
        # near-static plant sampled slowly (tau 1 s, T 30 s) C B / D = T / tau = 30 > 2, and
        # the conditioned controller A - B C / D = -29 is unstable (its zero is outside |z| = 1).
        modes, on = self._modes, self._controlled
        if not self.anti_windup:  # only to show what windup does
            modes.advance(np.where(on, error, 0.0))
            return
        excess = np.where(on, realized - command, 0.0)
        c = modes.c
        norm2 = np.einsum('cq,cq->c', c, c)
        scale = np.where(on & (norm2 > 0), excess / np.where(norm2 > 0, norm2, 1.0), 0.0)
        modes.state = modes.state + scale[:, None] * c
        modes.advance(np.where(on, error, 0.0))

    def set_modes(self, modes: SisoBank, controlled: np.ndarray) -> None:
        """Replace the mode controllers bumplessly and re-form the metric they define."""
        projection = self._projection(self.v_matrix, modes, controlled)
        super().set_modes(modes, controlled)
        self.limits = projection

    def set_metric(self, metric: str) -> None:
        """
        Switch the projection (``modes`` or ``euclidean``) bumplessly.

        The controller re-anchors at its last setpoints (every mode restarts from where it
        is), so the first setpoints after the switch equal the last ones before it.
        """
        if metric not in ('modes', 'euclidean'):
            raise ValueError(f"metric '{metric}' is unknown (modes or euclidean)")
        self.metric_name = metric
        self.limits = self._projection(self.v_matrix, self._modes, self._controlled)
        if self.started:
            self.start(self.setpoints)

    def set_decoupling(self, u_matrix: np.ndarray, v_matrix: np.ndarray, modes: SisoBank,
                       controlled: np.ndarray, held: np.ndarray,
                       sigma: Optional[np.ndarray] = None) -> None:
        """
        Switch to new decouplers (zones off control) bumplessly, with their singular values.

        As :meth:`cd_control.controller.SvdController.set_decoupling` (the held zones are
        bounds of the projection, every mode restarts at the current setpoints); ``sigma``
        (r,) are the singular values of the new decouplers (the plant without the held
        zones' columns), which define the metric.

        Raises
        ------
        NotImplementedError
            Without ``sigma``: the metric cannot be formed.
        ValueError
            For shapes that do not fit or mode controllers the metric cannot take; nothing
            changes then.

        """
        if sigma is None:
            raise NotImplementedError('ConstraintAwareSvdController: new decouplers need their '
                                      'singular values (sigma=...) to form the metric; or build '
                                      'a new controller')
        sigma = np.asarray(sigma, dtype=float)
        if sigma.shape != (np.shape(u_matrix)[1],) or not np.all(np.isfinite(sigma)):
            raise ValueError(f'sigma must be {np.shape(u_matrix)[1]} finite singular values')
        old_sigma, self.sigma = self.sigma, sigma
        try:
            projection = self._projection(np.asarray(v_matrix, dtype=float), modes, controlled)
            super().set_decoupling(u_matrix, v_matrix, modes, controlled, held)
        except ValueError:
            self.sigma = old_sigma
            raise
        self.limits = projection
