"""
svd_controller as a managed (lifecycle) node: ``svd_controller --managed``.

Built at once (parameters checked, design topics subscribed, a design taken when it comes), it
controls only while ``active``. ``inactive`` (configured, or deactivated) holds the actuators:
every profile is answered with the last setpoints unchanged, the mode states frozen, so a
lockstep plant goes on with the actuators where they are. ``unconfigured`` and ``finalized``
publish no setpoints. Activate restarts bumplessly from the reported actuator positions (as
``enabled`` false -> true does).
"""

from typing import Any, Dict

from cd_control.nodes.svd_controller import SvdControllerNode
from cd_core.ros import codec
from cd_core.ros.lifecycle import managed
import numpy as np

__all__ = ['ManagedSvdControllerNode']


class _ControllerLifecycle(SvdControllerNode):
    """SvdControllerNode with the lifecycle hooks of :mod:`cd_core.ros.lifecycle`."""

    lifecycle = 'unconfigured'

    def _lifecycle_pause(self) -> None:
        """Stop nothing: :meth:`_control` holds while not active."""

    def _lifecycle_resume(self) -> None:
        self._anchor(self._positions)

    def _lifecycle_reset(self) -> None:
        """Keep the design and the tuning; the next activation re-anchors."""

    def _control(self, profile: np.ndarray) -> None:
        if self.lifecycle == 'active':
            super()._control(profile)
            return
        self.state = f'{self.lifecycle}: holding the actuators'
        if self.lifecycle == 'inactive' and self.controller.started:
            step = self.controller.hold(self.state)
            self.last_step = step
            self._recent.append(step.setpoints)
            self._positions_explained = None
            self._pub_setpoints.publish(codec.to_msg(step.setpoints, ('actuator',)))
        self._publish_status()

    def _on_watchdog(self) -> None:
        """Hold on a stale profile only where setpoints are published (active, inactive)."""
        if self.lifecycle in ('active', 'inactive'):
            super()._on_watchdog()

    def status(self) -> Dict[str, Any]:
        """Return the status of ``controller/status`` with the lifecycle state."""
        return dict(super().status(), lifecycle=self.lifecycle)


ManagedSvdControllerNode = managed(_ControllerLifecycle)
