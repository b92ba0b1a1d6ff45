"""
How :class:`cd_control.svd.controller.SvdController` meets its actuator limits (a base class).

``constraint_handling``:

- ``mode_space`` (the default): the request w = V c + u_perp is projected onto the limits in
  the metric H = V_c diag(s_i / k_i) V_c^T + mu (I - V_c V_c^T) of
  :mod:`cd_control.svd.mode_metric`,
  and the anti-windup is tracking: each cut mode's state is shifted along C_i so that its
  output, with this sample's error, equals the realized position, then integrates the plain
  error (Hanus' conditioning e + (v_r - v) / D would be unstable for a near-static plant
  sampled slowly: C B / D = T / tau = 30 > 2 for tau 1 s, T 30 s). Its fixed point is the
  constrained least squares of the profile, where the CD-MPC settles too. It needs the
  plant's singular values (``sigma``) and integrating mode controllers (IMC-PI, IMC-PID).
- ``clipping``: the Euclidean projection (a clip for a box), with the observer-form
  anti-windup of :mod:`cd_core.anti_windup` (any mode controller).

A request inside the limits is realized as it is either way (:meth:`ActuatorLimits.admits`),
so without an active limit both are the plain SVD controller. Each projection is one QP of
:mod:`cd_core.limit_projection` with H fixed (set up once, warm-started); a QP not solved makes
the sample a hold (the controller says why; the limits count it in ``stats.failed``).
"""

from typing import Any, Optional, Tuple

from cd_control.svd.mode_metric import mode_metric, request_gains
from cd_core.limit_projection import LimitProjection
from cd_core.limits import ActuatorLimits
from cd_core.lti_bank import SisoBank
import numpy as np

__all__ = ['CONSTRAINT_HANDLINGS', 'ConstraintHandling']

CONSTRAINT_HANDLINGS = ('mode_space', 'clipping')


def _limits_nothing(limits: ActuatorLimits, n: int) -> bool:
    """Return whether the limits admit every finite profile (no projection ever needed)."""
    bounded = any(np.any(np.isfinite(getattr(limits, k))) for k in ('lower', 'upper',
                                                                    'max_move'))
    return not bounded and limits.rows(n)[0].shape[0] == 0 and limits.picketing_weight == 0


class ConstraintHandling:
    """The limits, their projection and the constraint handling of the SVD controller."""

    # Set by SvdController (declared here for the type checker).
    v_matrix: np.ndarray
    sigma: Optional[np.ndarray]
    started: bool
    setpoints: Optional[np.ndarray]
    complete: Any
    start: Any
    _modes: SisoBank
    _controlled: np.ndarray
    _projection: LimitProjection
    _limits: ActuatorLimits
    _handling: str
    qp_solver: str

    @property
    def limits(self) -> ActuatorLimits:
        """Return the limits; setting new ones re-forms the projection (ValueError: unchanged)."""
        return self._limits

    @limits.setter
    def limits(self, limits: ActuatorLimits) -> None:
        self._projection = self._projection_of(limits, self._handling, self.v_matrix,
                                               self._modes, self._controlled, self.sigma)
        self._limits = limits
        setpoints = self.setpoints
        if setpoints is not None and not np.array_equal(limits.clip_range(setpoints), setpoints):
            self.start(setpoints)  # re-anchored inside the new range (start clips to it)

    @property
    def constraint_handling(self) -> str:
        """Return 'mode_space' or 'clipping'."""
        return self._handling

    @property
    def projection(self) -> LimitProjection:
        """Return the projection in use (its ``metric`` None for clipping)."""
        return self._projection

    @property
    def qp_solver_name(self) -> str:
        """Return the QP solver of the projection ('none': a clip)."""
        return self._projection.solver_name

    def check_constraint_handling(self, handling: str, limits: Optional[ActuatorLimits] = None,
                                  v_matrix: Optional[np.ndarray] = None,
                                  modes: Optional[SisoBank] = None,
                                  controlled: Optional[np.ndarray] = None,
                                  sigma: Optional[np.ndarray] = None) -> Optional[str]:
        """Return why ``handling`` cannot run (with new limits, decouplers, modes), or None."""
        try:
            self._projection_of(
                self._limits if limits is None else limits, handling,
                self.v_matrix if v_matrix is None else v_matrix,
                self._modes if modes is None else modes,
                self._controlled if controlled is None else np.asarray(controlled, bool),
                self.sigma if sigma is None else sigma)
        except ValueError as err:
            return f'constraint_handling {handling}: {err}'
        return None

    def set_constraint_handling(self, handling: str) -> None:
        """
        Switch between 'mode_space' and 'clipping' bumplessly (ValueError: nothing changes).

        The controller re-anchors at its last setpoints (every mode restarts from where it
        is), so the first setpoints after the switch equal the last ones before it.
        """
        self.complete()
        self._projection = self._projection_of(self._limits, handling, self.v_matrix,
                                               self._modes, self._controlled, self.sigma)
        self._handling = handling
        if self.started:
            self.start(self.setpoints)

    def _projection_of(self, limits: ActuatorLimits, handling: str, v_matrix: np.ndarray,
                       modes: SisoBank, controlled: np.ndarray,
                       sigma: Optional[np.ndarray]) -> LimitProjection:
        """Return the projection of a handling (ValueError when it cannot be formed)."""
        if handling not in CONSTRAINT_HANDLINGS:
            raise ValueError(f'constraint_handling {handling!r} is unknown (mode_space or '
                             'clipping)')
        n = v_matrix.shape[0]
        limits.validate(n)
        if handling == 'clipping' or _limits_nothing(limits, n):
            return LimitProjection(limits, n, None, self.qp_solver)
        if sigma is None:
            raise ValueError("constraint_handling 'mode_space' needs the plant's singular values "
                             "(sigma) to form its metric; give them or use 'clipping'")
        metric = mode_metric(v_matrix, sigma, request_gains(modes, controlled), controlled)
        return LimitProjection(limits, n, metric, self.qp_solver)

    def _checked_sigma(self, sigma: Optional[np.ndarray], r: int) -> Optional[np.ndarray]:
        if sigma is None:
            return None
        sigma = np.asarray(sigma, dtype=float)
        if sigma.shape != (r,) or not np.all(np.isfinite(sigma)) or np.any(sigma <= 0):
            raise ValueError(f'sigma must be {r} finite positive singular values')
        return sigma

    def _track(self, error: np.ndarray, command: np.ndarray, realized: np.ndarray,
               on: np.ndarray) -> None:
        """Advance the modes with the tracking anti-windup of mode_space (module docstring)."""
        modes = self._modes
        excess = np.where(on, realized - command, 0.0)
        c = modes.c
        norm2 = np.einsum('cq,cq->c', c, c)
        scale = np.where(on & (norm2 > 0), excess / np.where(norm2 > 0, norm2, 1.0), 0.0)
        modes.state = modes.state + scale[:, None] * c
        modes.advance(np.where(on, error, 0.0))

    def _limited(self, requested: np.ndarray, previous: np.ndarray,
                 held: Optional[np.ndarray]) -> Tuple[np.ndarray, np.ndarray]:
        """Return the projection of a refused request and its saturated mask (QpError)."""
        realized = self._projection.project(requested, previous, held)
        tol = 1e-9 * (1.0 + np.abs(requested))
        return realized, np.abs(realized - requested) > tol

    def set_modes(self, modes: SisoBank, controlled: np.ndarray) -> None:
        """Replace the mode controllers bumplessly and re-form the metric they define."""
        self.complete()
        projection = self._projection_of(self._limits, self._handling, self.v_matrix, modes,
                                         np.asarray(controlled, dtype=bool), self.sigma)
        super().set_modes(modes, controlled)  # type: ignore[misc]
        self._projection = projection

    def set_decoupling(self, u_matrix: np.ndarray, v_matrix: np.ndarray, modes: SisoBank,
                       controlled: np.ndarray, held: np.ndarray,
                       sigma: Optional[np.ndarray] = None) -> None:
        """
        Switch to new decouplers (zones off control) bumplessly, with their singular values.

        As :meth:`cd_control.svd.switching.BumplessSwitching.set_decoupling` (the held
        zones are bounds of the projection, every mode restarts at the current setpoints);
        ``sigma`` (r,) are the singular values of the new decouplers (the plant without the
        held zones' columns): mode_space needs them for its metric.

        Raises
        ------
        ValueError
            For shapes that do not fit, or a metric that cannot be formed; nothing changes.

        """
        self.complete()
        v_matrix = np.asarray(v_matrix, dtype=float)
        sigma = self._checked_sigma(sigma, v_matrix.shape[1] if v_matrix.ndim == 2 else -1)
        projection = self._projection_of(self._limits, self._handling, v_matrix, modes,
                                         np.asarray(controlled, dtype=bool), sigma)
        super().set_decoupling(u_matrix, v_matrix, modes, controlled, held)  # type: ignore
        self.sigma, self._projection = sigma, projection
