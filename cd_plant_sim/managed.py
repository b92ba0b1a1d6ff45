"""
plant_sim as a managed (lifecycle) node: ``plant_sim --managed``.

Built and parameter-checked at once, it simulates only while ``active``: configure keeps it
paused (no timers, no profile), activate starts the run where it is (publishing the current
profile, as after a change of mode), deactivate stops it (the actuators and the sheet hold
still: no sample is simulated), cleanup resets it to k = 0, shutdown stops it for good.
Setpoints that arrive while paused are checked and kept as usual (the latest is applied once
active again in realtime mode).
"""

from typing import Any, Dict, Optional

from cd_core.ros.lifecycle import managed
from cd_plant_sim.node import PlantSimNode
import numpy as np

__all__ = ['ManagedPlantSimNode']


class _PlantSimLifecycle(PlantSimNode):
    """PlantSimNode with the lifecycle hooks of :mod:`cd_core.ros.lifecycle`."""

    lifecycle = 'unconfigured'

    def _lifecycle_pause(self) -> None:
        self._destroy_timers()
        self.waiting = False

    def _lifecycle_resume(self) -> None:
        PlantSimNode._start(self, publish=True)

    def _lifecycle_reset(self) -> None:
        self.sim.reset()
        self._latest = {}

    def _start(self, publish: bool) -> None:
        """Create the timers only while active (parameter changes call this too)."""
        if self.lifecycle == 'active':
            super()._start(publish)
        else:
            self._lifecycle_pause()

    def _advance(self, setpoints: Optional[np.ndarray]) -> None:
        if self.lifecycle == 'active':
            super()._advance(setpoints)

    def status(self) -> Dict[str, Any]:
        """Return the status of ``~/status`` with the lifecycle state."""
        return dict(super().status(), lifecycle=self.lifecycle)


ManagedPlantSimNode = managed(_PlantSimLifecycle)
