"""
The SVD controller core: u = V diag(k_i(z)) U^T e with limits and no windup (seed eq. 14).

One sample costs two matrix-vector products with U and V (m r + 2 n r), the per-mode SISO
update (vectorized over modes) and the actuator limits; nothing is decomposed per sample.

Each mode i is a discrete SISO controller (A_i, B_i, C_i, D_i) acting on the mode error
e_i = (U^T (target - y))_i, plus an offset b_i:

    v_i[k] = b_i + C_i x_i[k] + D_i e_i[k],      u[k] = u_perp + V v[k].

The offsets make every switch bumpless: at start-up, when a mode is switched on (epsilon
lowered), when a mode's controller changes (lambda retuned) or when the actuators are found
somewhere else than commanded, the state is reset and b_i chosen so that v_i equals the
realized mode position at that instant. Uncontrolled modes hold their realized position.

Anti-windup (section 4.4) is the observer form of Astrom and Wittenmark in SVD coordinates
(:mod:`cd_core.anti_windup`): after the limits, the realized modes v_r = V^T (u_real - u_perp)
correct every state, x_i[k+1] = A_i x_i + B_i e_i + L_i (v_r,i - v_i), with L_i computed once
when the modes are set. For the IMC-PI/PID banks (D_i != 0, zeros inside the unit circle)
L_i = B_i / D_i: the conditioning technique of Hanus, the realized move fed back as the error that
would have produced it. For the full-order controllers (D_i = 0, or a zero outside the unit
circle) L_i is the steady-state Kalman predictor gain of the mode controller's own (balanced)
realization, so the states, the near-integrator first, follow the realized move.

The limits: ``constraint_handling`` 'mode_space' (the default: the projection in the scaled
mode metric with tracking anti-windup) or 'clipping' (the Euclidean projection with the
observer form above); see :mod:`cd_control.svd.constraints`. A sample where no limit
binds (:meth:`ActuatorLimits.admits`, a few O(n) reductions) skips the projection and the
product V^T u_real: then v_r is the command itself and nothing is conditioned, so such a sample
costs the two products plus O(n + m) (at most 3 x the products at 650 x 130, 1.3 x at
10,000 x 1,000; ``bench/bench_controller.py``). At n = 130 numpy calls, not flops, are the cost
of a sample (about 0.3-1 us each), so the per-mode masks and the anti-windup gains of the
uncontrolled modes (zero) are made when the modes change, not per sample.
"""

import math
from typing import Optional, Tuple

from cd_control.svd.constraints import ConstraintHandling
from cd_control.svd.control_step import acted, ControlStep
from cd_control.svd.switching import BumplessSwitching
from cd_core.anti_windup import checked_gains
from cd_core.limits import ActuatorLimits
from cd_core.lti_bank import SisoBank
from cd_core.mode_projection import ModeProjection
from cd_core.qp import QpError
import numpy as np

__all__ = ['request', 'SvdController']


def request(command: np.ndarray, v_product: np.ndarray, u_perp: np.ndarray) -> np.ndarray:
    """Return the requested setpoints V c + u_perp (n,), float64, for a mode command c."""
    requested: np.ndarray
    if v_product.dtype == command.dtype:
        requested = np.dot(v_product, command)  # matmul's product, a little cheaper
    else:
        requested = (v_product @ command.astype(v_product.dtype)).astype(float)
    requested += u_perp
    return requested


class SvdController(ConstraintHandling, BumplessSwitching):
    """
    SVD controller with per-mode SISO controllers, bumpless switching and anti-windup.

    Parameters
    ----------
    u_matrix : numpy.ndarray
        U (m x r), orthonormal columns: the output directions.
    v_matrix : numpy.ndarray
        V (n x r), orthonormal columns: the actuator directions.
    modes : SisoBank
        r discrete SISO controllers, one per mode, at the controller's sample time.
    controlled : numpy.ndarray
        Boolean mask (r,): modes with sigma_i > epsilon.
    limits : ActuatorLimits
        Range, move, bend and average limits enforced on every setpoint.
    anti_windup : bool
        Feed the realized moves back into the mode states (switch off only to compare).
    max_missing_fraction : float
        Largest fraction of missing (NaN/Inf) lanes the controller acts on; above it, it holds.
    product_dtype : str
        ``float64`` (default) or ``float32``: the precision of the two per-sample products
        U^T e and V v (mode states, limits and setpoints stay float64). float32 halves the
        memory traffic of the products; ``bench/bench_controller.py`` measures what it costs
        in accuracy.
    interaction : numpy.ndarray, optional
        The interaction matrix P_CD (m x n) of which U and V are the SVD: U^T e then runs as
        S^-1 V^T (P_CD^T e) through its sparse form where that reads far fewer bytes (see
        :mod:`cd_core.mode_projection`; ``mode_projection.reason`` says why not otherwise).
    constraint_handling : str
        'mode_space' (default) or 'clipping' (:mod:`cd_control.svd.constraints`).
    sigma : numpy.ndarray, optional
        The singular values (r,) of the plant U and V decouple; mode_space needs them (its
        metric) unless the limits limit nothing.
    qp_solver : str
        The projection's QP solver: 'auto' (:mod:`cd_core.limit_projection`), 'daqp', 'osqp'
        or 'proxsuite'.

    Raises
    ------
    ValueError
        For shapes that do not fit, limits that describe an empty set, or a constraint
        handling that cannot be formed (mode_space without sigma or with mode controllers that
        do not integrate).

    """

    def __init__(self, u_matrix: np.ndarray, v_matrix: np.ndarray, modes: SisoBank,
                 controlled: np.ndarray, limits: ActuatorLimits = ActuatorLimits(),
                 anti_windup: bool = True, max_missing_fraction: float = 0.25,
                 product_dtype: str = 'float64',
                 interaction: Optional[np.ndarray] = None,
                 constraint_handling: str = 'mode_space', sigma: Optional[np.ndarray] = None,
                 qp_solver: str = 'auto') -> None:
        self.u_matrix = np.asarray(u_matrix, dtype=float)
        self.v_matrix = np.asarray(v_matrix, dtype=float)
        if product_dtype not in ('float64', 'float32'):
            raise ValueError("product_dtype must be 'float64' or 'float32', not "
                             f'{product_dtype!r}')
        self._u_product = self.u_matrix.astype(product_dtype, copy=False)
        self._v_product = self.v_matrix.astype(product_dtype, copy=False)
        m, r = self.u_matrix.shape
        n = self.v_matrix.shape[0]
        if self.v_matrix.shape != (n, r):
            raise ValueError(f'U is {self.u_matrix.shape} and V is {self.v_matrix.shape}: '
                             'they need the same number of columns r')
        self.sigma = self._checked_sigma(sigma, r)
        self._handling, self.qp_solver = constraint_handling, qp_solver
        self.anti_windup = anti_windup
        self.max_missing_fraction = float(max_missing_fraction)
        self.target = np.zeros(m)
        self._modes = self._check_modes(modes, controlled)
        self._set_controlled(controlled, checked_gains(self._modes))
        self._offset = np.zeros(r)
        self._anchor_pending = np.zeros(r, dtype=bool)
        self._any_pending = False
        self._u_perp = np.zeros(n)
        self._setpoints: Optional[np.ndarray] = None
        # V^T (setpoints - u_perp), kept from the last sample instead of recomputed.
        self._realized_modes = np.zeros(r)
        self._lane_error = np.zeros(m, product_dtype)  # preallocated: target - profile
        #: U^T e, factored through the sparse interaction matrix where that pays.
        self.mode_projection = ModeProjection(self._u_product, self.v_matrix, interaction)
        self.held = np.zeros(n, dtype=bool)  # zones off control (see set_decoupling)
        self._pending: Optional[Tuple] = None  # the sample whose modes are not advanced yet
        self.limits = limits  # forms the projection of the constraint handling

    @property
    def n_lanes(self) -> int:
        """Return the number of sensor lanes m."""
        return self.u_matrix.shape[0]

    @property
    def n_actuators(self) -> int:
        """Return the number of actuators n."""
        return self.v_matrix.shape[0]

    @property
    def controlled(self) -> np.ndarray:
        """Return a copy of the controlled-mode mask (r,)."""
        return self._controlled.copy()

    @property
    def held(self) -> np.ndarray:
        """Return the mask of zones off control (n,): their setpoints stay where they are."""
        return self._held

    @held.setter
    def held(self, mask: np.ndarray) -> None:
        self._held = np.asarray(mask, dtype=bool)
        self._zones_held = self._held if np.any(self._held) else None  # None: no mask per sample

    @property
    def started(self) -> bool:
        """Return whether :meth:`start` has anchored the controller on actuator positions."""
        return self._setpoints is not None

    @property
    def setpoints(self) -> Optional[np.ndarray]:
        """Return the last setpoints, shape (n,), or None before start."""
        return None if self._setpoints is None else self._setpoints.copy()

    def _check_modes(self, modes: SisoBank, controlled: np.ndarray) -> SisoBank:
        r = self.u_matrix.shape[1]
        if modes.channels != r or np.asarray(controlled).shape != (r,):
            raise ValueError(f'{modes.channels} mode controllers and a mask of shape '
                             f'{np.asarray(controlled).shape} for {r} modes')
        for name in ('a', 'b', 'c', 'd'):
            if not np.all(np.isfinite(getattr(modes, name))):
                raise ValueError(f'mode controllers have non-finite {name.upper()}')
        return modes

    def _set_controlled(self, controlled: np.ndarray, gains: np.ndarray) -> None:
        """Set the controlled mask and what a sample needs of it, with the modes' gains L."""
        self._controlled = on = np.asarray(controlled, dtype=bool).copy()
        self._off = ~on
        self._masked = np.zeros(on.size)  # zero in the uncontrolled modes, never written there
        self._aw_gains = gains * on[:, None]  # L, zero in the uncontrolled modes

    def _mode_positions(self, actuators: np.ndarray) -> np.ndarray:
        return np.dot(self.v_matrix.T, actuators - self._u_perp)  # matmul's, cheaper

    def hold(self, reason: str, missing: int = 0) -> ControlStep:
        """Return the last setpoints unchanged, states frozen."""
        self.complete()
        setpoints = self._setpoints if self._setpoints is not None else np.zeros(
            self.n_actuators)
        return ControlStep(setpoints.copy(), np.zeros(self.n_actuators, bool), True, reason,
                           missing)

    def update(self, profile: np.ndarray) -> ControlStep:
        """
        Run one sample on a measured profile and return the actuator setpoints.

        :meth:`output` and :meth:`complete` in one call (and under one error state).

        Parameters
        ----------
        profile : numpy.ndarray
            The measured profile (m,); NaN or Inf lanes are missing (zero error).

        Returns
        -------
        ControlStep
            Setpoints inside the limits, always finite; a hold when not started, when too
            many lanes are missing, or when absurd values would overflow the update.

        """
        return self._sample(profile, True)

    def output(self, profile: np.ndarray) -> ControlStep:
        """
        Return the setpoints of a profile (as :meth:`update`); the modes advance in complete.

        Output first, state update after (Astrom and Wittenmark's way to shorten the
        computational delay): a node publishes the setpoints, then calls :meth:`complete`.
        Every other method completes a pending sample first, so none sees it half done.
        """
        return self._sample(profile, False)

    @np.errstate(over='ignore', invalid='ignore')
    def complete(self) -> Optional[str]:
        """
        Advance the modes of the sample :meth:`output` answered (nothing if none is pending).

        Returns
        -------
        str or None
            None; or why the sample was undone: the mode states overflowed (absurd profile
            values), so states, offsets and setpoints are back where they were before it.

        """
        return None if self._pending is None else self._complete()

    @np.errstate(over='ignore', invalid='ignore')
    def rehearse(self) -> None:
        """
        Run a sample's products and command on the last lane error, changing nothing.

        Called just before a profile is due (cd_control.svd.prewarm), so that the sample meets
        warm caches: the finiteness sum, U^T e, the mode outputs, the command and V c + u_perp
        of :meth:`output`, on new arrays (the limits, which keep a QP's warm start and
        statistics, are left out).
        """
        if self._setpoints is None:
            return
        lane_error = self._lane_error
        math.isfinite(np.add.reduce(lane_error))
        command = self._command(self._modes.output(self.mode_projection(lane_error)))
        request(command, self._v_product, self._u_perp)

    @property
    def pending(self) -> bool:
        """Return whether a sample's setpoints went out and its modes are not advanced yet."""
        return self._pending is not None

    # NaN and Inf are handled below (missing lanes, the overflow hold): no warnings. The
    # decorator form costs half of a ``with np.errstate`` block per sample; with each ufunc's
    # extra cost under it, about 3 us of a binding sample at 650 x 130 (measured without it).
    @np.errstate(over='ignore', invalid='ignore')
    def _sample(self, profile: np.ndarray, complete: bool) -> ControlStep:
        """Run one sample (the body of :meth:`update` and :meth:`output`)."""
        if self._pending is not None:
            self._complete()
        profile = np.asarray(profile, dtype=float)
        if self._setpoints is None:
            return self.hold('not started: no actuator positions yet')
        if profile.shape != self._lane_error.shape:  # (m,)
            return self.hold(f'profile has {profile.size} values, expected {self.n_lanes}')
        lane_error = np.subtract(self.target, profile, out=self._lane_error)
        n_missing = 0
        if not math.isfinite(np.add.reduce(lane_error)):  # one sum finds any NaN/Inf lane
            missing = ~np.isfinite(profile)
            n_missing = int(np.count_nonzero(missing))
            if n_missing > self.max_missing_fraction * self.n_lanes:
                return self.hold(f'{n_missing} of {self.n_lanes} lanes missing', n_missing)
            lane_error[missing] = 0.0
        step = self._act(self.mode_projection(lane_error), n_missing)
        if complete and self._pending is not None:
            reason = self._complete()
            if reason is not None:
                return self.hold(reason, n_missing)
        return step

    def _act(self, error: np.ndarray, n_missing: int) -> ControlStep:
        """Run the mode controllers on a mode error and apply the limits; advance pending."""
        # Every update below makes new arrays, so these references undo an overflowed sample.
        saved = (self._offset, self._anchor_pending, self._any_pending, self._modes.state)
        modes, on = self._modes, self._controlled
        command = modes.output(error)  # a new array: the command is made in it
        new_offset = self._any_pending
        if new_offset:  # anchor modes that (re)started, so they start where they are
            self._offset = self._offset - np.where(self._anchor_pending & on, command, 0.0)
            self._anchor_pending = np.zeros_like(on)
            self._any_pending = False
        self._command(command)
        requested = request(command, self._v_product, self._u_perp)
        held = self._zones_held
        admitted = (self._limits.admits(requested, self._setpoints) if held is None
                    else self._limits.admits(requested, self._setpoints, held))
        if admitted:
            realized, saturated, realized_modes = requested, np.zeros(requested.size, bool), \
                command
        elif self._overflowed(requested):
            realized = requested  # the overflow hold below; no projection of NaN
        else:
            try:
                realized, saturated = self._limited(requested, self._setpoints, held)
            except QpError as err:  # not solved: hold, states as they were, say why
                self._offset, self._anchor_pending, self._any_pending = saved[:3]
                return self.hold(f'limits projection: {err}', n_missing)
            realized_modes = None  # V^T u_realized in complete
        # The offset is finite unless just changed; the request unless the limits refused it.
        if (not admitted or new_offset) and self._overflowed(
                *(() if admitted else (realized,)), *((self._offset,) if new_offset else ())):
            self._offset, self._anchor_pending, self._any_pending = saved[:3]
            return self.hold('profile values so large that the update overflows', n_missing)
        self._pending = (error, command, realized_modes, admitted, saved, self._setpoints,
                         self._realized_modes)
        self._setpoints = realized
        return acted(realized.copy(), saturated, n_missing)

    def _command(self, output: np.ndarray) -> np.ndarray:
        """Make the mode outputs the command, in place: b + output where controlled, else v_r."""
        np.add(self._offset, output, out=output)
        np.copyto(output, self._realized_modes, where=self._off)  # half np.where's cost
        return output

    def _complete(self) -> Optional[str]:
        """Advance the pending sample's modes (the body of :meth:`complete`)."""
        error, command, realized_modes, admitted, saved, setpoints, modes_before = self._pending
        self._pending = None
        if realized_modes is None:
            realized_modes = self._mode_positions(self._setpoints)
        if admitted:
            self._modes.advance(self._on_modes(error))  # nothing cut: no anti-windup correction
        else:
            self._advance(error, command, realized_modes)
        self._realized_modes = realized_modes
        if math.isfinite(np.add.reduce(self._modes.state, axis=None)) or not self._overflowed(
                self._modes.state):
            return None
        self._offset, self._anchor_pending, self._any_pending, self._modes.state = saved
        self._setpoints, self._realized_modes = setpoints, modes_before
        return 'profile values so large that the update overflows'

    @staticmethod
    def _overflowed(*arrays: np.ndarray) -> bool:
        """Return whether some entry of the arrays is NaN or Inf."""
        # One sum per array is finite unless some entry is not (or huge ones overflow the sum).
        total = 0.0
        for values in arrays:
            total += np.add.reduce(values, axis=None)
        return not math.isfinite(total) and not all(np.all(np.isfinite(x)) for x in arrays)

    def _on_modes(self, values: np.ndarray) -> np.ndarray:
        """Return ``values`` in the controlled modes, zero in the others (reused per call)."""
        np.copyto(self._masked, values, where=self._controlled)  # half the cost of np.where
        return self._masked

    def _advance(self, error: np.ndarray, command: np.ndarray, realized: np.ndarray) -> None:
        """Advance the modes and correct every state from the realized moves."""
        modes = self._modes
        if self._handling == 'mode_space' and self.anti_windup:
            self._track(error, command, realized, self._controlled)
            return
        modes.advance(self._on_modes(error))  # and the observer form of the module docstring
        if self.anti_windup:  # L is zero in the uncontrolled modes: no mask of the excess
            modes.state += self._aw_gains * np.subtract(realized, command)[:, None]
