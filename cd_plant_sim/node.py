"""
The ``plant_sim`` node: the CD-process simulator of every model on ROS 2 topics.

A thin wrapper around :class:`cd_plant_sim.simulator.PlantSimulator`; all the arithmetic is in
the simulator core. One node for single- and multi-beam models. Topics (relative names, so
``__ns:=/pm1`` separates machines); a single-beam machine (one beam, one measurement) uses the
names without a suffix, a multi-beam one a topic per measurement ``/<measurement>`` and per beam
``/<beam>``:

- publishes ``profile[/<measurement>]`` (dim label ``sensor``), ``actuator_positions[/<beam>]``
  (``actuator``: what the actuators did after the limits), ``disturbance[/<measurement>]`` (the
  true output disturbance: the profile with the actuators at their start positions) and
  ``~/status`` (std_msgs/String, JSON: step, time_s, mode, waiting, waiting_for,
  rejected_setpoints, last_rejection, held_steps, held_beams, ...), all reliable, keep last 10,
  /diagnostics, and, for a perturbed plant, ``~/true_gain`` (m x n, latched);
- subscribes ``actuator_setpoints[/<beam>]``;
- publishes ``scanner/raw[/<measurement>]`` with ``measurement: scanner`` (3 x bins: the values,
  bins and times of the scan in the order measured; the profile is then the MD/CD estimate);
- serves ``~/reset`` (std_srvs/Trigger): back to k = 0 with the same configuration.

Modes. ``lockstep``: the run starts when every profile topic has a subscriber; the plant
publishes sample k, applies the first valid setpoints of every beam that arrive after it,
advances and publishes k + 1 at once. After ``lockstep_timeout`` wall seconds without setpoints
of every beam it advances anyway: the beams that answered move, the others hold (counted in
``held_steps`` and per beam in ``held_beams``; 0 waits forever). ``realtime``: a timer every
sample_time / time_scale wall seconds applies the latest valid setpoints of each beam (a beam
without any holds).

Setpoints of the wrong length, holding NaN/Inf or beyond the physical bound of
:mod:`cd_core.input_bounds` (10 x the beam's span) are refused with a throttled warning and
counted (``rejected_setpoints`` in the status); the actuators hold and the node keeps running.

Parameters: ``sample_time``, ``model`` are read-only. ``mode``, ``time_scale`` and
``lockstep_timeout`` change the timing live. A change of any simulation parameter
(disturbance*, positions_file, noise_std, seed, uncertainty, actuator_*, ...) is checked by
building the new simulator, then swaps it in one step: the run restarts at k = 0 with the new
configuration, as after ``~/reset`` (setting a value it already has changes nothing). The
``actuator_*`` limits apply to a single-beam machine only: for a multi-beam model they are
refused (its file gives each beam's limits).
"""

import argparse
import json
import sys
import time
from typing import Any, Dict, FrozenSet, List, Optional

from cd_core.health import plant_health
from cd_core.input_bounds import check_bound, setpoint_bound
from cd_core.model import load_model
from cd_core.model import ModelError
from cd_core.qp import PROJECTION_SOLVERS
from cd_core.ros import codec
from cd_core.ros.diagnostics import NodeDiagnostics
from cd_core.ros.main import run_node
from cd_core.ros.params import (declare_specs, describe_specs, log_retune, ParameterSpecError,
                                register_callbacks, RejectionCounter)
from cd_core.ros.qos import DATA_QOS, LATCHED_QOS
from cd_plant_sim.lockstep import LockstepTimeout, RESEND_POSITIONS_S, START_POLL_S
from cd_plant_sim.plant_params import (build_simulator, not_applicable, PARAMETERS,
                                       simulator_config, TIMING, timing_problem)
from cd_plant_sim.simulator import PlantSimulator, SimulatorError
import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

__all__ = ['PlantSimNode', 'main']

NODE_NAME = 'plant_sim'


class PlantSimNode(Node):
    """
    The CD-process simulator node (name ``plant_sim``) of any model.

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
        self.model = model = load_model(values['model'])
        problem = not_applicable(model, values)
        if problem:
            raise ParameterSpecError(problem)
        self.sim = build_simulator(model, values)
        self._values = values
        self._pending_sim: Optional[PlantSimulator] = None
        self._rejections = RejectionCounter(self.get_logger(), 'actuator_setpoints')
        self._latest: Dict[str, np.ndarray] = {}  # the last valid setpoints of each beam
        self._answered: Dict[str, np.ndarray] = {}  # lockstep: this sample's answers
        self._published_at = time.monotonic()
        self.waiting = False
        self.held_steps = 0
        self._tick_timer = self._start_timer = self._resend_timer = None
        self._timeout = LockstepTimeout(self, self._on_timeout)
        single = len(model.beams) == 1 and len(model.measurements) == 1
        beams = {b.name: ('' if single else f'/{b.name}') for b in model.beams}
        bins = {m.name: ('' if single else f'/{m.name}') for m in model.measurements}
        self._slices = dict(zip(beams, model.beam_slices()))
        self._rows = dict(zip(bins, model.measurement_slices()))
        self.held_beams = dict.fromkeys(beams, 0)

        def publishers(stem: str, names: Dict[str, str]) -> Dict[str, Any]:
            return {name: self.create_publisher(Float64MultiArray, stem + suffix, DATA_QOS)
                    for name, suffix in names.items()}
        self._pub_profile = publishers('profile', bins)
        self._pub_positions = publishers('actuator_positions', beams)
        self._pub_disturbance = publishers('disturbance', bins)
        self._pub_scan = publishers('scanner/raw', bins)
        self._pub_status = self.create_publisher(String, '~/status', DATA_QOS)
        # Latched, perturbed plants only: the true steady-state gain, for analyze's bound.
        self._pub_true_gain = self.create_publisher(Float64MultiArray, '~/true_gain', LATCHED_QOS)
        self._topics = {name: 'actuator_setpoints' + suffix for name, suffix in beams.items()}
        for name, topic in self._topics.items():
            self.create_subscription(Float64MultiArray, topic,
                                     lambda msg, beam=name: self._on_setpoints(beam, msg),
                                     DATA_QOS)
        self.create_service(Trigger, '~/reset', self._on_reset)
        register_callbacks(self, PARAMETERS, self._apply, self._check)
        self.diagnostics = NodeDiagnostics(self, 'simulation', self.status, plant_health,
                                           hardware_id=model.name)
        self._start(publish=True)
        shape = ', '.join(f'{b.name} {b.n_zones} zones' for b in model.beams) + '; ' + \
            ', '.join(f'{m.name} {m.n_bins} bins' for m in model.measurements)
        self.get_logger().info(
            f"model {model.name} ({shape}), T = {values['sample_time']:g} s, mode "
            f"{values['mode']}, disturbance {values['disturbance']}, uncertainty "
            f"{values['uncertainty']}")

    @property
    def rejected_setpoints(self) -> int:
        """Return how many setpoint messages were refused so far."""
        return self._rejections.count

    # -- parameters -------------------------------------------------------------------------

    def _check(self, values: Dict[str, Any]) -> Optional[str]:
        """Return why a merged set of values cannot run, building the simulator to find out."""
        self._pending_sim = None
        if timing_problem(values):
            return timing_problem(values)
        try:
            if not_applicable(self.model, values) is None and \
                    simulator_config(self.model, values) == self.sim.config:
                return None
            self._pending_sim = build_simulator(self.model, values)
        except SimulatorError as err:
            return str(err)
        return None

    def _apply(self, values: Dict[str, Any], changed: FrozenSet[str]) -> None:
        """Apply accepted values in one step: swap the simulator, or retime."""
        old, self._values = self._values, values
        old_mode = old['mode']
        log_retune(self.get_logger(), old, values, changed, number_format='g')
        pending, self._pending_sim = self._pending_sim, None
        if pending is not None and changed - TIMING:
            self.sim = pending
            self._latest = {}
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
        self._answered = {}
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
            self._publish_positions()

    def _on_start_poll(self) -> None:
        """Publish the first lockstep sample once every profile topic has a subscriber."""
        if all(p.get_subscription_count() > 0 for p in self._pub_profile.values()):
            self.destroy_timer(self._start_timer)
            self._start_timer = None
            self._publish()

    def _on_tick(self) -> None:
        """Advance one sample in realtime mode with the latest valid setpoints of each beam."""
        self._advance(self._merged(self._latest))

    def _on_timeout(self) -> None:
        """Advance without every beam's setpoints: those that answered move, the others hold."""
        if not self.waiting:
            return
        missing = sorted(set(self._slices) - set(self._answered))
        self.held_steps += 1
        for name in missing:
            self.held_beams[name] += 1
        self.get_logger().warning(
            f"no valid {', '.join(self._topics[n] for n in missing)} within "
            f"{self._values['lockstep_timeout']:g} s at step {self.sim.step_index}: holding "
            'the actuators', throttle_duration_sec=10.0)
        self._advance(self._merged(self._answered))

    # -- data -------------------------------------------------------------------------------

    def _merged(self, setpoints: Dict[str, np.ndarray]) -> Optional[np.ndarray]:
        """Return the stacked setpoints, each beam without any at its positions (None: all)."""
        if not setpoints:
            return None
        stacked = self.sim.actuator_positions.copy()
        for name, values in setpoints.items():
            stacked[self._slices[name]] = values
        return stacked

    def _on_setpoints(self, beam: str, msg: Float64MultiArray) -> None:
        """Take a beam's setpoint message: refuse and count a bad one, else use it."""
        topic, part = self._topics[beam], self._slices[beam]
        try:
            setpoints = check_bound(codec.finite_or_raise(
                codec.from_msg(msg, (part.stop - part.start,), what=topic), what=topic),
                setpoint_bound(self.sim.limits, part), topic)
        except codec.CodecError as err:
            self._rejections.reject(str(err))
            return
        self._latest[beam] = setpoints
        if self._values['mode'] == 'lockstep' and self.waiting:
            self._answered[beam] = setpoints
            if len(self._answered) == len(self._slices):
                self._advance(self._merged(self._answered))

    def _advance(self, setpoints: Optional[np.ndarray]) -> None:
        """Step the simulator (holding the actuators if no setpoints) and publish."""
        if setpoints is None:
            self.sim.hold()
        else:
            self.sim.step(setpoints)
        self._publish()

    def _publish_positions(self) -> None:
        positions = self.sim.actuator_positions
        for name, part in self._slices.items():
            self._pub_positions[name].publish(codec.to_msg(positions[part], ('actuator',)))

    def _publish(self) -> None:
        """Publish the current positions, profiles, disturbances and status, in that order."""
        # Positions first: a controller that has them answers the profile when it arrives.
        self._answered = {}
        self._publish_positions()
        profile, disturbance = self.sim.profile(), self.sim.disturbance_profile
        scans = self.sim.last_scans
        for index, (name, part) in enumerate(self._rows.items()):
            self._pub_profile[name].publish(codec.to_msg(profile[part], ('sensor',)))
            self._pub_disturbance[name].publish(codec.to_msg(disturbance[part], ('sensor',)))
            if scans is not None:  # rows: values, bins (0-based), times (s), in scan order
                scan = scans[index]
                self._pub_scan[name].publish(codec.to_msg(np.stack(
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
                'waiting_for': sorted(set(self._slices) - set(self._answered))
                if self.waiting else [],
                'rejected_setpoints': self.rejected_setpoints,
                'last_rejection': self._rejections.last_reason, 'held_steps': self.held_steps,
                'held_beams': dict(self.held_beams), 'model': self.model.name,
                'n_lanes': self.model.n_bins, 'n_actuators': self.model.n_zones,
                'beams': list(self._slices), 'measurements': list(self._rows),
                'uncertainty': self._values['uncertainty']}

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        """Serve ``~/reset``: back to k = 0 with the same configuration."""
        self.sim.reset()
        self._latest = {}
        self._start(publish=True)
        response.success = True
        response.message = f'plant_sim reset to k = 0 (model {self.model.name})'
        return response


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=NODE_NAME, formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The cd_control CD-process simulator node (plant_sim), for single- and '
                    'multi-beam models.',
        epilog='usage with ROS arguments:\n  plant_sim --ros-args --params-file '
               'config/paper_machine.yaml -p mode:=realtime -r __ns:=/pm1\n\n'
               'parameters:\n' + describe_specs(PARAMETERS))
    parser.add_argument('--managed', action='store_true', help='a lifecycle node: simulates '
                        'only once configured and activated (ros2 lifecycle set)')
    return parser


def _make_node(options: argparse.Namespace) -> Node:
    if options.managed:
        from cd_plant_sim.managed import ManagedPlantSimNode  # it subclasses this module's node
        return ManagedPlantSimNode()
    return PlantSimNode()


def main(args: Optional[List[str]] = None) -> int:
    """
    Run the plant_sim node until SIGINT or SIGTERM.

    Returns
    -------
    int
        0 after a clean shutdown, 2 for bad arguments, parameters or model.

    """
    return run_node(NODE_NAME, _parser(), _make_node,
                    (ParameterSpecError, ModelError, SimulatorError), args,
                    qp_solvers=PROJECTION_SOLVERS)


if __name__ == '__main__':
    sys.exit(main())
