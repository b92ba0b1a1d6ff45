"""
The lockstep timing of plant_sim (:mod:`cd_plant_sim.node`).

In lockstep the plant publishes a sample and waits for the controller's answer. The pieces are
the timer periods (the first-subscriber poll, the re-send of the positions while an answer is
overdue), the longest period a ROS timer holds, the ``lockstep_timeout`` parameter (wall s,
0 = wait forever, <= :data:`MAX_TIMER_S`, changeable live) and :class:`LockstepTimeout`, the
countdown that starts when a sample goes out and, when it runs out before the answer, calls the
plant's hold step (again every ``lockstep_timeout`` while no answer comes).
"""

from typing import Callable, Optional

from cd_core.ros.params import ParamSpec
from rclpy.node import Node
from rclpy.timer import Timer

__all__ = ['LOCKSTEP_TIMEOUT', 'LockstepTimeout', 'MAX_TIMER_S', 'RESEND_POSITIONS_S',
           'START_POLL_S']

#: Wall period (s) of the check for a first profile subscriber in lockstep mode.
START_POLL_S = 0.05
#: Wall period (s) of re-sending the actuator positions while a lockstep answer is overdue.
RESEND_POSITIONS_S = 0.5
#: Longest timer period (s) that a ROS timer holds (int64 nanoseconds, with a margin).
MAX_TIMER_S = 1e9
#: The ``lockstep_timeout`` parameter (checked in the node's on-set callback).
LOCKSTEP_TIMEOUT = ParamSpec(
    'lockstep_timeout', 5.0, 'Wall time to wait for setpoints before holding the actuators '
    'and advancing (0 = wait forever)', 's', minimum=0.0, maximum=MAX_TIMER_S)


class LockstepTimeout:
    """
    The wall-clock countdown of one lockstep sample, on a node's timer.

    Parameters
    ----------
    node : rclpy.node.Node
        The plant node whose executor runs the timer.
    on_expired : callable
        Called (no arguments) each time ``timeout_s`` wall seconds pass after
        :meth:`restart` without another :meth:`restart`: the plant holds and advances.

    """

    def __init__(self, node: Node, on_expired: Callable[[], None]) -> None:
        self._node = node
        self._on_expired = on_expired
        self._timer: Optional[Timer] = None
        self.timeout_s = 0.0

    def configure(self, timeout_s: float, running: bool) -> None:
        """
        (Re)create the countdown for a timeout; 0 removes it (the plant waits forever).

        Parameters
        ----------
        timeout_s : float
            Wall seconds, 0 or in (0, MAX_TIMER_S] (the parameter's range).
        running : bool
            Start counting now (a sample is out and unanswered); else at the next restart.

        """
        self.destroy()
        self.timeout_s = float(timeout_s)
        if self.timeout_s > 0:
            self._timer = self._node.create_timer(self.timeout_s, self._on_expired,
                                                  autostart=running)

    def restart(self) -> None:
        """Start the countdown of a sample that just went out (no-op without a timeout)."""
        if self._timer is not None:
            self._timer.reset()

    def destroy(self) -> None:
        """Remove the timer (the plant waits forever until :meth:`configure`)."""
        if self._timer is not None:
            self._node.destroy_timer(self._timer)
            self._timer = None
