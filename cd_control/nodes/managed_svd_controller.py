"""
svd_controller as a managed (lifecycle) node: ``svd_controller --managed``, any model.

Built at once (parameters checked, design topics subscribed, a design taken when it comes), it
controls only while ``active``. ``inactive`` (configured, or deactivated) holds the actuators:
every profile is answered with the last setpoints unchanged, the mode states frozen, so a
lockstep plant goes on with the actuators where they are. ``unconfigured`` and ``finalized``
publish no setpoints. Activate restarts bumplessly from the reported actuator positions (as
``enabled`` false -> true does).

:class:`ControllerLifecycle` is that behaviour as a mixin over the node class, and
:func:`managed_controller` makes the managed class of a node class with it; the node module
builds ``ManagedSvdControllerNode`` from them on first use (so that this module does not import
it, and a node that is not managed never loads rclpy.lifecycle).
"""

from typing import Any, Dict, Type

from cd_core.ros.lifecycle import managed
import numpy as np
from rclpy.node import Node

__all__ = ['ControllerLifecycle', 'managed_controller']


class ControllerLifecycle:
    """The lifecycle hooks of :mod:`cd_core.ros.lifecycle` for the svd_controller node."""

    lifecycle = 'unconfigured'

    def _lifecycle_pause(self) -> None:
        """Stop nothing: :meth:`_control` holds while not active."""

    def _lifecycle_resume(self) -> None:
        self._anchor(self._positions)  # and the command delay line: where the actuators are

    def _lifecycle_reset(self) -> None:
        """Keep the design and the tuning; the next activation re-anchors."""

    def _control(self, profile: np.ndarray) -> None:
        if self.lifecycle == 'active':
            super()._control(profile)
            return
        self.state = f'{self.lifecycle}: holding the actuators'
        self.compensation.profiles.push(profile)  # the sheet's history goes on
        if self.lifecycle == 'inactive' and self.controller.started:
            step = self.controller.hold(self.state)
            self.last_step = step
            held = self._held_commands()  # the last published: the commands in flight wait
            self._recent.append(held)
            self._positions_explained = None
            self._publish_setpoints(held)
        self._publish_status()

    def _on_watchdog(self) -> None:
        """Hold on a stale profile only where setpoints are published (active, inactive)."""
        if self.lifecycle in ('active', 'inactive'):
            super()._on_watchdog()

    def status(self) -> Dict[str, Any]:
        """Return the node's status with the lifecycle state."""
        return dict(super().status(), lifecycle=self.lifecycle)


def managed_controller(node_class: Type[Node]) -> Type[Node]:
    """Return the managed (lifecycle) class of the svd_controller node class."""
    lifecycle = type(f'{node_class.__name__}Lifecycle', (ControllerLifecycle, node_class), {
        '__doc__': f'{node_class.__name__} with the lifecycle hooks.'})
    managed_class = managed(lifecycle)
    managed_class.__name__ = managed_class.__qualname__ = f'Managed{node_class.__name__}'
    return managed_class
