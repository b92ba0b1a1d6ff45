"""
The bumpless switches of :class:`cd_control.svd.controller.SvdController` (its base class).

Start-up on the actuators' real positions, new mode controllers (lambda retuned, epsilon
moved), new decouplers (zones taken off or put back on control) and a new target: each keeps
the setpoints continuous, by resetting the affected mode states and choosing the offsets b_i so
that every mode starts where it really is (the module docstring of ``cd_control.svd.controller``).
A sample whose modes have not advanced yet (``SvdController.output``) is completed first.
"""

from typing import Any

from cd_core.anti_windup import checked_gains
from cd_core.lti_bank import SisoBank
from cd_core.mode_projection import ModeProjection
import numpy as np

__all__ = ['BumplessSwitching']


class BumplessSwitching:
    """start, set_modes, set_decoupling and set_target of the SVD controller."""

    # Set by SvdController (declared here for the type checker).
    complete: Any
    limits: Any
    mode_projection: ModeProjection

    def start(self, actuator_positions: np.ndarray) -> None:
        """
        Anchor on the actuators' real positions: the next setpoints continue from there.

        Called at start-up (bumpless start) and whenever the actuators are found somewhere
        else than commanded (a plant reset, a restart of this node).
        """
        self.complete()
        positions = np.asarray(actuator_positions, dtype=float)
        if positions.shape != (self.n_actuators,) or not np.all(np.isfinite(positions)):
            raise ValueError(f'actuator positions must be {self.n_actuators} finite values')
        positions = self.limits.clip_range(positions)
        self._u_perp = positions - self.v_matrix @ (self.v_matrix.T @ positions)
        self._modes.reset()
        self._offset = self._mode_positions(positions)
        self._realized_modes = self._offset.copy()
        self._anchor_pending = np.ones_like(self._controlled)
        self._any_pending = True
        self._setpoints = positions

    def set_modes(self, modes: SisoBank, controlled: np.ndarray) -> None:
        """
        Replace the mode controllers and the controlled mask, bumplessly.

        Modes whose controller changed, or that were switched on, restart from a zero state
        anchored at their realized position; modes switched off drop their state and hold.
        """
        self.complete()
        modes = self._check_modes(modes, controlled)
        controlled = np.asarray(controlled, dtype=bool).copy()
        if self._modes.order != modes.order:
            changed = np.ones_like(controlled)
        else:
            changed = np.any(modes.to_rows() != self._modes.to_rows(), axis=1)
        restart = controlled & (changed | ~self._controlled)
        if modes.order != self._modes.order:
            old_state = np.zeros((modes.channels, modes.order))
        else:
            old_state = self._modes.state
        modes.reset(np.where(restart[:, None] | ~controlled[:, None], 0.0, old_state))
        self._modes = modes
        self._set_controlled(controlled, checked_gains(modes))
        if self._setpoints is not None:
            self._offset = np.where(controlled & ~restart, self._offset, self._realized_modes)
            self._anchor_pending = self._anchor_pending | restart
            self._any_pending = bool(np.any(self._anchor_pending))

    def set_decoupling(self, u_matrix: np.ndarray, v_matrix: np.ndarray, modes: SisoBank,
                       controlled: np.ndarray, held: np.ndarray) -> None:
        """
        Switch to new decouplers (zones taken off or back on control), bumplessly.

        ``held`` marks the zones off control (their rows of V are zero); every mode restarts
        anchored at the current setpoints, so the first setpoints after the switch equal
        the last ones before it.
        """
        self.complete()
        u_matrix, v_matrix = np.asarray(u_matrix, float), np.asarray(v_matrix, float)
        held = np.asarray(held, dtype=bool)
        if (u_matrix.shape[0] != self.n_lanes or v_matrix.shape[0] != self.n_actuators
                or u_matrix.shape[1] != v_matrix.shape[1] or held.shape != (self.n_actuators,)):
            raise ValueError(f'U {u_matrix.shape}, V {v_matrix.shape} and held {held.shape} do '
                             f'not fit {self.n_lanes} lanes and {self.n_actuators} actuators')
        old = (self.u_matrix, self.v_matrix)
        self.u_matrix, self.v_matrix = u_matrix, v_matrix
        try:
            new_modes = self._check_modes(modes, controlled)
            gains = checked_gains(new_modes)
        except ValueError:
            self.u_matrix, self.v_matrix = old
            raise
        self._modes = new_modes
        dtype = self._u_product.dtype
        self._u_product = u_matrix.astype(dtype, copy=False)
        self._v_product = v_matrix.astype(dtype, copy=False)
        self.mode_projection = ModeProjection(self._u_product, v_matrix,
                                              self.mode_projection.interaction)
        self._set_controlled(controlled, gains)
        self.held = held.copy()
        r = u_matrix.shape[1]
        if self._setpoints is not None:
            self.start(self._setpoints)
        else:
            self._offset, self._realized_modes = np.zeros(r), np.zeros(r)
            self._anchor_pending = np.zeros(r, dtype=bool)
            self._any_pending = False

    def set_target(self, target: np.ndarray) -> None:
        """Set the target profile (m,), finite; the default is flat (zero deviation)."""
        self.complete()
        target = np.asarray(target, dtype=float)
        if target.shape != (self.n_lanes,) or not np.all(np.isfinite(target)):
            raise ValueError(f'target must be {self.n_lanes} finite values')
        self.target = target
