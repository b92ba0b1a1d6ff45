"""
The ``svd_controller`` node: the SVD controller of seed eq. (14) on ROS 2 topics, any model.

A thin wrapper around :class:`cd_control.svd.controller.SvdController`. Topics (relative names)
of a single-beam model (a file without ``beams:``):

- subscribes ``profile`` (m values; NaN/Inf lanes are missing), ``actuator_positions``
  (n values, what the actuators really did), and the latched design topics ``design/U``,
  ``design/V``, ``design/sigma``, ``design/modes``, ``design/summary`` (reliable,
  transient-local, keep last 1) unless ``design_file`` names a design file;
- publishes ``actuator_setpoints`` (n values, ``actuator``), ``controller/status``
  (std_msgs/String JSON, once a sample and when stale) and ``profile_2sigma``
  (std_msgs/Float64).

A multi-beam model file has ``profile/<measurement>``, ``actuator_positions/<beam>`` and
``actuator_setpoints/<beam>`` instead (:class:`cd_control.nodes.beam_topics.BeamTopics`) and
its status on ``svd_controller/status`` (with ``two_sigma`` per measurement and
``zones_at_limit`` per beam); the controller runs in the scaled stacked coordinates of
:mod:`cd_design.stacked` (:class:`cd_control.svd.scaling.ModelScaling`) with the model file's
limits, and starts on the model's own design unless ``design_file`` is given (it follows the
design topics as well). The limit and clean-up parameters do not apply there: refused, at
start and live. When the pairs differ in dead time the node delays each beam's setpoints and
each measurement's profile whole samples so that every pair is p_0(s)
(:mod:`cd_control.svd.dead_time`); a model whose pairs cannot be so compensated at
``sample_time`` is refused at start. Both kinds publish /diagnostics and run ``--managed``.

The controller starts bumplessly from the first positions and re-anchors on them whenever they
match none of its recent setpoints (a plant reset, tighter plant limits, a restart of this
node), so it never winds up against the real actuators. ``lambda``, ``epsilon``,
``controller_form``, the limits, ``constraint_handling`` (mode_space: the projection in the
scaled mode metric, the default; clipping: the Euclidean projection) and ``enabled`` retune it
live through the standard parameter services, bumplessly, each change logged at INFO
(:mod:`cd_control.nodes.svd_controller_retune`). A profile with more missing lanes than
``max_missing_fraction`` is counted as rejected (a throttled warning) and answered by a hold.
"""

import argparse
from collections import deque
import functools
import json
import math
import sys
import time
from types import MappingProxyType
from typing import Any, Dict, Mapping, Optional

from cd_control.nodes.beam_topics import BeamTopics
from cd_control.nodes.design_receiver import DesignParts
from cd_control.nodes.svd_controller_design import DesignTaking
from cd_control.nodes.svd_controller_input import Inputs
from cd_control.nodes.svd_controller_params import (limits_of, PARAMETERS, parameters_for,
                                                    refused_for_beams)
from cd_control.nodes.svd_controller_retune import Retuning
from cd_control.nodes.svd_controller_status import controller_status, LimitFailures
from cd_control.svd.controller import SvdController
from cd_control.svd.dead_time import DeadTimeCompensation
from cd_control.svd.design_input import ControllerDesign, DesignRejected
from cd_control.svd.off_control import StuckZoneDetector
from cd_control.svd.prewarm import ArrivalClock
from cd_control.svd.scaling import ModelScaling
from cd_core.health import controller_health
from cd_core.input_bounds import profile_bound
from cd_core.limits import ActuatorLimits
from cd_core.model import load_model, ModelError
from cd_core.model_file import has_beams
from cd_core.qp import PROJECTION_SOLVERS
from cd_core.ros import codec
from cd_core.ros.diagnostics import NodeDiagnostics
from cd_core.ros.main import run_node
from cd_core.ros.params import (declare_specs, describe_specs, ParameterSpecError,
                                register_callbacks, RejectionCounter)
from cd_core.ros.qos import DATA_QOS, LATCHED_QOS
from cd_core.ros.qos_watch import QosWatch
import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Float64, Float64MultiArray, String

# The QoS: for tests; ManagedSvdControllerNode too (module __getattr__, built on first use).
__all__ = ['LATCHED_QOS', 'PARAMETERS', 'SvdControllerNode', 'main']

NODE_NAME = 'svd_controller'
DESIGN_TOPICS = ('U', 'V', 'sigma', 'modes')
#: Recent setpoints that reported actuator positions may still answer (topics interleave).
SETPOINT_HISTORY = 4


class SvdControllerNode(DesignTaking, Retuning, Inputs, Node):
    """The SVD controller node (name ``svd_controller``), any model; ``**kwargs`` to Node."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        given = declare_specs(self, PARAMETERS[:1])  # the model picks the table
        #: Whether the model file lists beams: the per-beam topics and the file's limits.
        self.multi_beam = has_beams(given['model'])
        specs = parameters_for(self.multi_beam)
        self._values = {**given, **declare_specs(self, specs[1:])}
        self.model = load_model(self._values['model'])
        reason = refused_for_beams(self._values, {s.name: s.default for s in specs}) \
            if self.multi_beam else ''
        if reason:
            raise ParameterSpecError(reason)
        try:
            self.scaling = ModelScaling.of(self.model, self.multi_beam)
            self._cleanup = self._cleanup_of(self._values)
        except (ModelError, ValueError) as err:
            raise ParameterSpecError(f"model {self._values['model']}: {err}") from err
        try:
            #: The delays that make every pair p_0(s) (cd_control.svd.dead_time).
            self.compensation = DeadTimeCompensation.of(self.model, self._values['sample_time'])
        except ModelError as err:
            raise ParameterSpecError(
                f"model {self._values['model']} at sample_time {self._values['sample_time']:g}"
                f' s: its pairs cannot be compensated to one p(s): {err}') from err
        self._profile_bound = profile_bound(
            self.model, None if self.multi_beam else limits_of(self._values))
        self.design: Optional[ControllerDesign] = None
        self.running_design: Optional[ControllerDesign] = None  # without the off zones
        self._watched: Optional[np.ndarray] = None  # positions the detector saw last
        self.detector = StuckZoneDetector(self.model.n_actuators,
                                          self._values['stuck_tolerance'],
                                          self._values['stuck_samples'])
        self.weights = self._weights_of(None)
        self.controller: Optional[SvdController] = None
        self._rs_cache: tuple = (None, math.nan)
        self._last_2sigma = math.nan
        self._unmeasured: Optional[np.ndarray] = None  # latest profile, 2-sigma not yet taken
        self._measured: Optional[np.ndarray] = None  # latest profile, measurement units
        self.beam_figures: Dict[str, Any] = {}  # two_sigma, zones_at_limit (multi-beam)
        self._positions: Optional[np.ndarray] = None  # in the controller's coordinates
        self._recent = deque(maxlen=SETPOINT_HISTORY)
        # Whether the current positions match a recent setpoint: judged when they arrive,
        # before the profile, and judged again if the recent setpoints changed since.
        self._positions_explained: Optional[bool] = None
        self._pending_profile: Optional[np.ndarray] = None
        self._fresh_positions = False  # positions came after the last answer
        self._last_profile_time = time.monotonic()
        self.state = 'no design yet'
        self.re_anchored = 0
        self.last_step = None
        self.samples = 0  # profiles answered, for the rate in /diagnostics
        self.arrivals, self.prewarms = ArrivalClock(self._values['prewarm_lead']), 0
        self._prewarm_timer = self.create_timer(3600.0, self._on_prewarm)  # set per profile
        self._prewarm_timer.cancel()
        self.limit_failures = LimitFailures(self.get_logger())
        self._profiles = RejectionCounter(self.get_logger(), 'profile')
        self._designs = RejectionCounter(self.get_logger(), 'design')
        self._make_topics()
        self._design_parts = DesignParts(self, self._on_design_part, DESIGN_TOPICS,
                                         follow=not self._values['design_file'])
        register_callbacks(self, specs, self._apply, self._check)
        if self._values['design_file']:
            self._take_design(self._load_file(self._values['design_file']))
        elif self.multi_beam:
            self._take_design(self._startup_design())
        if self.design is not None or not self._values['use_design_tuning']:
            reason = self.lambda_refusal(self._values)  # the lambda it runs with
            if reason is not None:
                raise ParameterSpecError(reason)
        self.create_timer(min(1.0, self._values['stale_timeout'] / 2), self._on_watchdog)
        self.diagnostics = NodeDiagnostics(self, 'control loop', self.status, controller_health,
                                           hardware_id=self.model.name, watch=self.qos_watch)

    def _make_topics(self) -> None:
        """Create the data topics of the model's kind (module docstring)."""
        # No per-endpoint event handlers: the executor visits each at every wake-up (latency).
        self.qos_watch = watch = QosWatch(self)
        self.topics: Optional[BeamTopics] = None
        if self.multi_beam:
            self.topics = BeamTopics(self, self.model, self._positions_arrived,
                                     self._on_stacked_profile)
            self._profiles = self.topics.rejections
            self._beam_limits = self.model.limits()  # actuator units, for zones_at_limit
            return
        self._pub_setpoints = watch.publisher(Float64MultiArray, 'actuator_setpoints', DATA_QOS)
        self._pub_status = watch.publisher(String, 'controller/status', DATA_QOS)
        self._pub_2sigma = watch.publisher(Float64, 'profile_2sigma', DATA_QOS)
        watch.subscription(Float64MultiArray, 'profile', self._on_profile, DATA_QOS)
        watch.subscription(Float64MultiArray, 'actuator_positions', self._on_positions, DATA_QOS)

    # -- what the status reads ----------------------------------------------------------------

    @property
    def values(self) -> Mapping[str, Any]:
        """Return the running parameter set (a read-only mapping)."""
        return MappingProxyType(self._values)

    @property
    def profile_rejections(self) -> RejectionCounter:
        """Return the counter of rejected profiles and positions."""
        return self._profiles

    @property
    def design_rejections(self) -> RejectionCounter:
        """Return the counter of rejected designs."""
        return self._designs

    def _limits_of(self, values: Mapping[str, Any]) -> ActuatorLimits:
        """Return the controller's limits: the parameters', or the model file's (scaled)."""
        return self.scaling.limits if self.scaling.limits is not None else limits_of(values)

    # -- data -------------------------------------------------------------------------------

    def _anchor(self, positions: Optional[np.ndarray], refill: bool = True) -> None:
        """
        Start the controller at ``positions``; ``refill``: the published commands too.

        Positions the actuators report refill the command delay line (what goes out next is
        where they are); the controller's own command (a retune, an undone sample) keeps the
        commands in flight (cd_control.svd.dead_time).
        """
        if self.controller is not None and positions is not None:
            self.controller.start(positions)
            line = self.compensation.commands
            if refill or not line.filled:
                line.fill(self.controller.setpoints)
            self._recent.clear()
            self._recent.append(line.last)
            self._positions_explained = None

    def _try_control(self, overdue: bool = False) -> None:
        """
        Answer the latest unanswered profile once a design and the positions are there.

        plant_sim publishes a sample's positions just before its profile, so the profile is
        answered the moment it arrives. A plant that sends them the other way round makes
        the profile wait for its positions: judged against the previous ones, a move the
        plant's own limits cut would be found one sample late and undone by the
        re-anchoring. A profile still waiting when the next one arrives (``overdue``:
        positions lost) is not held up.
        """
        if self._pending_profile is None:
            return
        if self.controller is None:
            self.state = 'no design yet'
        elif self._positions is None:
            self.state = 'waiting for actuator_positions'  # a bumpless start needs them
        elif self._fresh_positions or overdue:
            profile, self._pending_profile = self._pending_profile, None
            self._fresh_positions = False
            self._control(profile)
            return
        else:
            return  # this sample's positions are on their way
        self._publish_status()

    def _watch_zones(self, last: Optional[np.ndarray]) -> None:
        """Compare the last setpoints with the positions; take stuck zones off if asked."""
        if self._positions is None or last is None:
            return
        previous, self._watched = self._watched, self._positions
        actuators = self.scaling.actuators  # the tolerance is in actuator units
        flagged = self.detector.update(actuators(last), actuators(self._positions),
                                       None if previous is None else actuators(previous))
        off = {int(z) for z in self._values['actuators_off_control']}
        new = sorted({int(z) for z in np.flatnonzero(flagged)} - off)
        if new and self._values['auto_off_control']:
            result = self.set_parameters([Parameter('actuators_off_control',
                                                    value=sorted(off | set(new)))])[0]
            if not result.successful:
                self._designs.reject(f'could not take zones {new} off control: '
                                     f'{result.reason}')

    def _control(self, profile: np.ndarray) -> None:
        last = self._recent[-1] if self._recent else None  # what the positions answer
        # Zones taken off automatically must be off before this sample's update; if they are
        # only reported, the comparison waits until the setpoints are out (latency).
        auto_off = self._values['auto_off_control']
        if auto_off:
            self._watch_zones(last)
        controller = self.controller
        explained = self._positions_explained
        if explained is None and self._positions is not None:
            explained = self._explained(self._positions)
        if self._positions is not None and not explained:
            self.re_anchored += 1
            self._anchor(self._positions)
        delayed = self.compensation.profiles.push(profile)  # every sample: time goes on
        if not self._values['enabled']:
            self.state = 'disabled: holding the actuators'
            step = controller.hold(self.state)
            published = self._held_commands()
        else:
            step = controller.output(delayed)  # the modes advance after the publish
            self.state = f'holding: {step.reason}' if step.held else 'running'
            published = self.compensation.commands.push(step.setpoints)
        self.last_step = step
        self.samples += 1
        self._recent.append(published)
        self._positions_explained = None
        self._publish_setpoints(published)
        undone = controller.complete()
        if undone is not None:  # its command entered the line: go on bumplessly from it
            self._profiles.reject(undone)
            self._anchor(step.setpoints, refill=False)
        if not auto_off:
            self._watch_zones(last)
        self.limit_failures.check(controller.limits)  # after the setpoints went out
        self._publish_status()

    def _held_commands(self) -> np.ndarray:
        """Return the last published setpoints: the actuators hold, the line does not advance."""
        line = self.compensation.commands
        if not line.filled:
            line.fill(self.controller.setpoints)
        return line.last

    def _publish_setpoints(self, setpoints: np.ndarray) -> None:
        """Publish setpoints (controller coordinates) on the model's setpoint topics."""
        if self.topics is None:
            self._pub_setpoints.publish(codec.to_msg(setpoints, ('actuator',)))
            return
        measured = self._measured if self._measured is not None else np.full(
            self.model.n_lanes, np.nan)
        self.beam_figures = self.topics.publish_setpoints(
            self.scaling.actuators(setpoints), self._beam_limits, measured)

    def _on_watchdog(self) -> None:
        """Hold and say so when no profile came within stale_timeout."""
        age = time.monotonic() - self._last_profile_time
        if age > self._values['stale_timeout']:
            self.state = f'stale: no profile for {age:.0f} s, holding'
            if self.controller is not None and self.controller.started:
                self._publish_setpoints(self._held_commands())
            self._publish_status()

    def status(self) -> Dict[str, Any]:
        """Return the status that ``controller/status`` (``svd_controller/status``) carries."""
        return controller_status(self)

    def _publish_status(self) -> None:
        if self.topics is not None:
            self.topics.publish_status(self.status())
        else:
            self._pub_status.publish(String(data=json.dumps(self.status())))


@functools.lru_cache(maxsize=None)
def _managed_class() -> type:
    """Return the managed node class, built on first use (rclpy.lifecycle loads only then)."""
    from cd_control.nodes.managed_svd_controller import managed_controller
    return managed_controller(SvdControllerNode)


def __getattr__(name: str) -> Any:
    """Return ``ManagedSvdControllerNode`` (svd_controller --managed), built on first use."""
    if name == 'ManagedSvdControllerNode':
        return _managed_class()
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=NODE_NAME, formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The SVD controller node, single- and multi-beam models. Parameters '
                    '(--ros-args -p name:=value or --params-file):\n' + describe_specs(PARAMETERS))
    parser.add_argument('--managed', action='store_true', help='a lifecycle node: controls '
                        'only while active, holds the actuators while inactive')
    return parser


def main(args=None) -> int:
    """Run the svd_controller node until SIGINT or SIGTERM; 2 for bad parameters or files."""
    return run_node(NODE_NAME, _parser(),
                    lambda options: (_managed_class() if options.managed
                                     else SvdControllerNode)(),
                    (ParameterSpecError, ModelError, DesignRejected), args,
                    qp_solvers=PROJECTION_SOLVERS)


if __name__ == '__main__':
    sys.exit(main())
