"""
How the ``svd_controller`` node takes its inputs: positions and profiles, checked and counted.

:class:`Inputs` is the input half of :class:`cd_control.nodes.svd_controller.SvdControllerNode`
(a mixin on the node's state). A message that cannot be used (wrong length, NaN positions, a
profile value beyond the physical bound) is refused and counted; a profile with more missing
lanes than ``max_missing_fraction`` is counted as rejected with that reason (the controller
holds on it); the profile clean-up runs next; then both go into the controller's coordinates
(:class:`cd_control.svd.scaling.ModelScaling`) and the profile is answered once its positions
are there. Nothing here computes on a profile with no valid lane, so no numpy warning is
raised by one.
"""

import math
import time

from cd_control.nodes.beam_topics import finite_two_sigma
from cd_core.input_bounds import check_bound
from cd_core.ros import codec
import numpy as np
from std_msgs.msg import Float64, Float64MultiArray

__all__ = ['Inputs', 'MATCH_TOLERANCE']

#: Positions within this of a recent setpoint (relative to the profile's size) match it.
MATCH_TOLERANCE = 1e-9


class Inputs:
    """The input handling of the svd_controller node (mixed into the node class)."""

    def _on_positions(self, msg: Float64MultiArray) -> None:
        try:
            positions = codec.finite_or_raise(codec.from_msg(
                msg, self.model.n_actuators, what='actuator_positions'), 'actuator_positions')
        except codec.CodecError as err:
            self._profiles.reject(str(err))
            return
        self._positions_arrived(positions)

    def _positions_arrived(self, actuators: np.ndarray) -> None:
        """Take a sample's positions (all zones, actuator units)."""
        positions = self._positions = self.scaling.positions(actuators)
        self._fresh_positions = True
        if self.controller is not None and not self.controller.started:
            self._anchor(positions)
        self._positions_explained = self._explained(positions)  # off the profile's path
        self._try_control()

    def _on_profile(self, msg: Float64MultiArray) -> None:
        try:
            # A read-only view, no copy: the controller never writes into a profile.
            profile = check_bound(codec.from_msg(msg, self.model.n_lanes, what='profile',
                                                 copy=False), self._profile_bound, 'profile')
        except codec.CodecError as err:
            self._profiles.reject(str(err))
            self._publish_status()
            return
        self._profile_arrived(profile)
        self._pub_2sigma.publish(Float64(data=self.profile_2sigma))

    def _on_stacked_profile(self, profile: np.ndarray) -> None:
        """Take a complete multi-beam profile (every measurement, stacked)."""
        try:
            profile = check_bound(profile, self._profile_bound, 'profile')
        except codec.CodecError as err:
            self._profiles.reject(str(err))
            self._publish_status()
            return
        self._profile_arrived(profile)

    def _profile_arrived(self, profile: np.ndarray) -> None:
        """Answer a checked profile (measurement units), setpoints first."""
        self._last_profile_time = time.monotonic()
        self.arrivals.arrived(self._last_profile_time)
        self._unmeasured = self._measured = profile  # 2-sigma after the setpoints went out
        if self._few_missing(profile) and self._cleanup is not None:  # else counted, held
            try:
                profile = self._cleanup.apply(profile).profile
            except ValueError as err:  # nothing valid on the sheet: the controller holds
                self._profiles.reject(f'profile clean-up: {err}')
                profile = np.full(profile.size, np.nan)
        overdue = self._pending_profile is not None  # its positions never came: go on
        self._pending_profile = self.scaling.profile(profile)
        self._try_control(overdue)  # setpoints first, then status and 2-sigma
        delay = self.arrivals.warm_up_in(time.monotonic())
        if delay is not None:  # wake up just before the next profile (cd_control.svd.prewarm)
            self._prewarm_timer.timer_period_ns = int(delay * 1e9)
            self._prewarm_timer.reset()

    def _few_missing(self, profile: np.ndarray) -> bool:
        """Return whether a profile has few enough missing lanes; count it rejected if not."""
        if math.isfinite(np.add.reduce(profile)):  # one sum finds any NaN (Inf: refused)
            return True
        missing = int(np.count_nonzero(~np.isfinite(profile)))
        allowed = self._values['max_missing_fraction']
        if missing <= allowed * profile.size:
            return True
        self._profiles.reject(f'profile: {missing} of {profile.size} lanes missing, more than '
                              f'max_missing_fraction {allowed:g}: the controller holds')
        return False

    def _on_prewarm(self) -> None:
        self._prewarm_timer.cancel()  # once per profile: the next one sets it again
        if self.controller is not None:
            start = time.monotonic()
            self.controller.rehearse()
            self.arrivals.rehearsal_s = time.monotonic() - start
            self.prewarms += 1

    @property
    def profile_2sigma(self) -> float:
        """Return the 2-sigma of the latest profile's valid lanes (NaN before, or none)."""
        if self._unmeasured is not None:
            value = finite_two_sigma(self._unmeasured)
            self._last_2sigma = math.nan if value is None else value
            self._unmeasured = None
        return self._last_2sigma

    def _explained(self, positions: np.ndarray) -> bool:
        scale = MATCH_TOLERANCE * (1.0 + float(np.max(np.abs(positions))))
        # Newest first: in a running loop the positions are the last setpoints.
        return any(np.max(np.abs(positions - s)) <= scale for s in reversed(self._recent))
