"""
The ``plant_sim`` node: the paper-machine simulator on ROS 2 topics.

A thin wrapper around :class:`cd_plant_sim.simulator.PlantSimulator`; all the arithmetic is in
the simulator core. Topics (relative names, so ``__ns:=/pm1`` separates machines):

- publishes ``profile`` (m values, dim label ``sensor``), ``actuator_positions`` (n values,
  ``actuator``: what the actuators did after the limits), ``disturbance`` (m values, the true
  output disturbance) and ``~/status`` (std_msgs/String, JSON: step, time_s, mode,
  waiting, rejected_setpoints, last_rejection, held_steps), all reliable, keep last 10, and,
  for a perturbed plant, ``~/true_gain`` (m x n, latched: its steady-state gain);
- subscribes ``actuator_setpoints`` (n values);
- publishes ``scanner/raw`` with ``measurement: scanner`` (3 x m: the values, lanes and times
  of the scan in the order measured; ``profile`` is then the MD/CD separation's estimate);
- serves ``~/reset`` (std_srvs/Trigger): back to k = 0 with the same configuration.

Modes. ``lockstep``: the run starts when ``profile`` has a subscriber; the plant publishes
profile k, applies the first valid setpoints that arrive after it, advances and publishes
k + 1 at once. After ``lockstep_timeout`` wall seconds without valid setpoints it holds the
actuators and advances (0 waits forever). ``realtime``: a timer every sample_time /
time_scale wall seconds applies the latest valid setpoints (held if none came yet).

Setpoints of the wrong length, holding NaN/Inf or beyond the physical bound of
:mod:`cd_core.input_bounds` (10 x the actuator span) are refused with a throttled warning and
counted (:attr:`PlantSimNode.rejected_setpoints`, and ``rejected_setpoints`` in the status);
the actuators hold and the node keeps running.

Parameters: ``sample_time``, ``model`` are read-only. ``mode``, ``time_scale`` and
``lockstep_timeout`` change the timing live. A change of any simulation parameter
(disturbance*, noise_std, seed, uncertainty, actuator_*) is checked by building the new
simulator, then swaps it in one step: the run restarts at k = 0 with the new configuration,
as after ``~/reset`` (setting a value it already has changes nothing).
"""

import argparse
import json
import sys
import time
from typing import Any, Dict, FrozenSet, List, Optional

from cd_core import codec
from cd_core.diagnostics import NodeDiagnostics
from cd_core.health import plant_health
from cd_core.input_bounds import check_bound, setpoint_bound
from cd_core.model import load_model, ModelError
from cd_core.qos import DATA_QOS, LATCHED_QOS
from cd_core.ros_main import node_for_model, run_node
from cd_core.ros_params import (declare_specs, describe_specs, ParameterSpecError,
                                register_callbacks, RejectionCounter)
from cd_plant_sim.lockstep import LockstepTimeout, RESEND_POSITIONS_S, START_POLL_S
from cd_plant_sim.plant_params import (build_simulator, PARAMETERS, simulator_config, TIMING,
                                       timing_problem)
from cd_plant_sim.simulator import PlantSimulator, SimulatorError
import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

__all__ = ['PlantSimNode', 'main']

NODE_NAME = 'plant_sim'


class PlantSimNode(Node):
    """
    The paper-machine simulator node (name ``plant_sim``).

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``namespace``,
        ``parameter_overrides``, ...).

    Raises
    ------
    ParameterSpecError, ModelError, SimulatorError
        When the parameters, the model or their combination cannot run.

    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = declare_specs(self, PARAMETERS)
        if timing_problem(values):
            raise ParameterSpecError(timing_problem(values))
        self.model = load_model(values['model'])
        self.sim = build_simulator(self.model, values)
        self._values = values
        self._pending: Optional[PlantSimulator] = None
        self._rejections = RejectionCounter(self.get_logger(), 'actuator_setpoints')
        self._latest: Optional[np.ndarray] = None
        self._published_at = time.monotonic()
        self.waiting = False
        self.held_steps = 0
        self._tick_timer = self._start_timer = self._resend_timer = None
        self._timeout = LockstepTimeout(self, self._on_timeout)
        self._pub_profile = self.create_publisher(Float64MultiArray, 'profile', DATA_QOS)
        self._pub_positions = self.create_publisher(Float64MultiArray, 'actuator_positions',
                                                    DATA_QOS)
        self._pub_disturbance = self.create_publisher(Float64MultiArray, 'disturbance',
                                                      DATA_QOS)
        self._pub_status = self.create_publisher(String, '~/status', DATA_QOS)
        self._pub_scan = self.create_publisher(Float64MultiArray, 'scanner/raw', DATA_QOS)
        # Latched, perturbed plants only: the true steady-state gain, for analyze's bound.
        self._pub_true_gain = self.create_publisher(Float64MultiArray, '~/true_gain', LATCHED_QOS)
        self.create_subscription(Float64MultiArray, 'actuator_setpoints', self._on_setpoints,
                                 DATA_QOS)
        self.create_service(Trigger, '~/reset', self._on_reset)
        register_callbacks(self, PARAMETERS, self._apply, self._check)
        self.diagnostics = NodeDiagnostics(self, 'simulation', self.status, plant_health,
                                           hardware_id=self.model.name)
        self._start(publish=True)
        self.get_logger().info(
            f'model {self.model.name} ({self.model.n_lanes} lanes, {self.model.n_actuators} '
            f"actuators), T = {values['sample_time']:g} s, mode {values['mode']}, "
            f"disturbance {values['disturbance']}, uncertainty {values['uncertainty']}")

    @property
    def rejected_setpoints(self) -> int:
        """Return how many setpoint messages were refused so far."""
        return self._rejections.count

    # -- parameters -------------------------------------------------------------------------

    def _check(self, values: Dict[str, Any]) -> Optional[str]:
        """Return why a merged set of values cannot run, building the simulator to find out."""
        self._pending = None
        if timing_problem(values):
            return timing_problem(values)
        if simulator_config(values) == self.sim.config:
            return None
        try:
            self._pending = build_simulator(self.model, values)
        except SimulatorError as err:
            return str(err)
        return None

    def _apply(self, values: Dict[str, Any], changed: FrozenSet[str]) -> None:
        """Apply accepted values in one step: swap the simulator, or retime."""
        old_mode, self._values = self._values['mode'], values
        pending, self._pending = self._pending, None
        if changed - TIMING and simulator_config(values) != self.sim.config:
            try:
                if pending is None or pending.config != simulator_config(values):
                    pending = build_simulator(self.model, values)
            except SimulatorError as err:  # checked in _check: only if the files changed since
                self.get_logger().error(f'kept the old simulator: {err}')
                return
            self.sim = pending
            self._latest = None
            self.get_logger().info(f"restarted at k = 0 after {', '.join(sorted(changed))} "
                                   'changed')
            self._start(publish=True)
        elif values['mode'] != old_mode:
            # Into lockstep: publish the current profile and wait for its answer.
            self._start(publish=values['mode'] == 'lockstep')
        elif values['mode'] == 'realtime' and 'time_scale' in changed:
            self._start(publish=False)
        elif values['mode'] == 'lockstep' and 'lockstep_timeout' in changed:
            self._timeout.configure(values['lockstep_timeout'], running=self.waiting)

    # -- timing -----------------------------------------------------------------------------

    def _destroy_timers(self) -> None:
        for timer in (self._tick_timer, self._start_timer, self._resend_timer):
            if timer is not None:
                self.destroy_timer(timer)
        self._tick_timer = self._start_timer = self._resend_timer = None
        self._timeout.destroy()

    def _start(self, publish: bool) -> None:
        """Create the timers of the current mode; publish the current profile if asked."""
        if publish and self._values['uncertainty'] != 'none':  # else it is the model's
            self._pub_true_gain.publish(codec.to_msg(self.sim.true_gain()))
        self._destroy_timers()
        self.waiting = False
        if self._values['mode'] == 'realtime':
            period = self._values['sample_time'] / self._values['time_scale']
            self._tick_timer = self.create_timer(period, self._on_tick)
            if publish:
                self._publish()
            return
        self._timeout.configure(self._values['lockstep_timeout'], running=False)
        self._resend_timer = self.create_timer(RESEND_POSITIONS_S, self._on_resend)
        if publish:
            self._start_timer = self.create_timer(START_POLL_S, self._on_start_poll)

    def _on_resend(self) -> None:
        """
        Send the positions again while a lockstep answer is overdue.

        A subscriber matched just after a sample went out (DDS discovery is not
        instantaneous) would otherwise wait for them until the lockstep timeout. Positions are
        a state, so a repeat is harmless; a profile is never repeated (a controller that
        answered both copies would fall a sample behind).
        """
        if self.waiting and time.monotonic() - self._published_at >= RESEND_POSITIONS_S:
            self._pub_positions.publish(codec.to_msg(self.sim.actuator_positions,
                                                     ('actuator',)))

    def _on_start_poll(self) -> None:
        """Publish the first lockstep profile once ``profile`` has a subscriber."""
        if self._pub_profile.get_subscription_count() > 0:
            self.destroy_timer(self._start_timer)
            self._start_timer = None
            self._publish()

    def _on_tick(self) -> None:
        """Advance one sample in realtime mode with the latest valid setpoints."""
        self._advance(self._latest)

    def _on_timeout(self) -> None:
        """Hold the actuators and advance when lockstep setpoints did not come in time."""
        if self.waiting:
            self.held_steps += 1
            self.get_logger().warning(
                f"no valid actuator_setpoints within {self._values['lockstep_timeout']:g} s at "
                f'step {self.sim.step_index}: holding the actuators', throttle_duration_sec=10.0)
            self._advance(None)

    # -- data -------------------------------------------------------------------------------

    def _on_setpoints(self, msg: Float64MultiArray) -> None:
        """Take a setpoint message: refuse and count a bad one, else use it."""
        try:
            setpoints = check_bound(codec.finite_or_raise(
                codec.from_msg(msg, self.model.n_actuators, what='actuator_setpoints'),
                what='actuator_setpoints'), setpoint_bound(self.sim.config.limits),
                'actuator_setpoints')
        except codec.CodecError as err:
            self._rejections.reject(str(err))
            return
        self._latest = setpoints
        if self._values['mode'] == 'lockstep' and self.waiting:
            self._advance(setpoints)

    def _advance(self, setpoints: Optional[np.ndarray]) -> None:
        """Step the simulator (holding the actuators if no setpoints) and publish."""
        if setpoints is None:
            self.sim.hold()
        else:
            self.sim.step(setpoints)
        self._publish()

    def _publish(self) -> None:
        """Publish the current positions, profile, disturbance and status, in that order."""
        # Positions first: a controller that has them answers the profile when it arrives.
        self._pub_positions.publish(codec.to_msg(self.sim.actuator_positions, ('actuator',)))
        self._pub_profile.publish(codec.to_msg(self.sim.profile(), ('sensor',)))
        self._pub_disturbance.publish(codec.to_msg(self.sim.disturbance_profile, ('sensor',)))
        scan = self.sim.last_scan
        if scan is not None:  # rows: values, lanes (0-based), times (s), in the order measured
            self._pub_scan.publish(codec.to_msg(np.stack(
                [scan['values'], scan['lanes'].astype(float), scan['times_s']]),
                ('field', 'point')))
        self._published_at = time.monotonic()
        if self._values['mode'] == 'lockstep':
            self.waiting = True
            self._timeout.restart()  # the countdown of this step starts now
        self._pub_status.publish(String(data=json.dumps(self.status())))

    def status(self) -> Dict[str, Any]:
        """Return the status that ``~/status`` publishes."""
        return {'step': self.sim.step_index, 'time_s': self.sim.time_s,
                'mode': self._values['mode'], 'waiting': self.waiting,
                'rejected_setpoints': self.rejected_setpoints,
                'last_rejection': self._rejections.last_reason, 'held_steps': self.held_steps,
                'model': self.model.name, 'n_lanes': self.model.n_lanes,
                'n_actuators': self.model.n_actuators,
                'uncertainty': self._values['uncertainty']}

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        """Serve ``~/reset``: back to k = 0 with the same configuration."""
        self.sim.reset()
        self._latest = None
        self._start(publish=True)
        response.success = True
        response.message = f'plant_sim reset to k = 0 (model {self.model.name})'
        return response


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=NODE_NAME, formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The cd_control paper-machine simulator node (plant_sim).',
        epilog='usage with ROS arguments:\n  plant_sim --ros-args --params-file '
               'config/paper_machine.yaml -p mode:=realtime -r __ns:=/pm1\n\n'
               'parameters:\n' + describe_specs(PARAMETERS))
    parser.add_argument('--managed', action='store_true', help='a lifecycle node: simulates '
                        'only once configured and activated (ros2 lifecycle set)')
    return parser


def _make_node(options: argparse.Namespace) -> Node:
    return node_for_model(NODE_NAME, 'paper_machine', lambda: _single_beam_node(options),
                          _multi_beam_node)


def _single_beam_node(options: argparse.Namespace) -> PlantSimNode:
    if options.managed:
        from cd_plant_sim.managed import ManagedPlantSimNode  # it subclasses this module's node
        return ManagedPlantSimNode()
    return PlantSimNode()


def _multi_beam_node(node_name: str) -> Node:
    from cd_plant_sim.beam_node import BeamPlantNode  # only for such models
    return BeamPlantNode(node_name=node_name)


def main(args: Optional[List[str]] = None) -> int:
    """
    Run the plant_sim node until SIGINT or SIGTERM.

    Returns
    -------
    int
        0 after a clean shutdown, 2 for bad arguments, parameters or model.

    """
    return run_node(NODE_NAME, _parser(), _make_node,
                    (ParameterSpecError, ModelError, SimulatorError), args)


if __name__ == '__main__':
    sys.exit(main())
