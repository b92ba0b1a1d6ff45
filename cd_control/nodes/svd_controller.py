"""
The ``svd_controller`` node: the SVD controller of seed eq. (14) on ROS 2 topics.

A thin wrapper around :class:`cd_control.svd.controller.SvdController`. Topics (relative names):

- subscribes ``profile`` (m values; NaN/Inf lanes are missing), ``actuator_positions``
  (n values, what the actuators really did), and the latched design topics ``design/U``,
  ``design/V``, ``design/sigma``, ``design/modes``, ``design/summary`` (reliable,
  transient-local, keep last 1) unless ``design_file`` names a design file;
- publishes ``actuator_setpoints`` (n values, ``actuator``), ``controller/status``
  (std_msgs/String JSON, once a sample and when stale) and ``profile_2sigma``
  (std_msgs/Float64).

The controller starts bumplessly from the first ``actuator_positions`` and re-anchors on them
whenever they match none of its recent setpoints (a plant reset, tighter plant limits, a restart
of this node), so it never winds up against the real actuators. Parameters ``lambda``,
``epsilon``, ``controller_form``, the limits, ``constraint_handling`` (mode_space: the
projection in the scaled mode metric, the default; clipping: the Euclidean projection) and
``enabled`` retune it live through the standard parameter services, bumplessly; a lambda
whose sampled-loop robust-stability mu (seed eq. 35, for the design's weights, up to Nyquist)
is not below 1 is refused with that mu unless ``allow_nonrobust`` is true.
"""

import argparse
from collections import deque
import json
import math
import sys
import time
from typing import Any, Dict, FrozenSet, Optional

from cd_control.nodes.design_receiver import DesignParts
from cd_control.nodes.svd_controller_design import DesignTaking
from cd_control.nodes.svd_controller_params import (cleanup_of, LIMITS, limits_of, PARAMETERS,
                                                    TUNING)
from cd_control.nodes.svd_controller_status import controller_status, LimitFailures
from cd_control.svd.controller import SvdController
from cd_control.svd.design_input import ControllerDesign, DesignRejected, IMC_METHODS
from cd_control.svd.off_control import off_mask, reduced_design, StuckZoneDetector
from cd_control.svd.prewarm import ArrivalClock
from cd_core.health import controller_health
from cd_core.input_bounds import check_bound, profile_bound
from cd_core.metrics import two_sigma
from cd_core.model import load_model, ModelError
from cd_core.profile_cleanup import ProfileCleanup
from cd_core.qp import PROJECTION_SOLVERS
from cd_core.ros import codec
from cd_core.ros.diagnostics import NodeDiagnostics
from cd_core.ros.main import node_for_model, run_node
from cd_core.ros.params import (declare_specs, describe_specs, ParameterSpecError,
                                register_callbacks, RejectionCounter)
from cd_core.ros.qos import DATA_QOS, LATCHED_QOS
from cd_core.ros.qos_watch import QosWatch
import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Float64, Float64MultiArray, String

__all__ = ['LATCHED_QOS', 'PARAMETERS', 'SvdControllerNode', 'main']  # the QoS: for tests

NODE_NAME = 'svd_controller'
DESIGN_TOPICS = ('U', 'V', 'sigma', 'modes')
#: Recent setpoints that reported actuator positions may still answer (topics interleave).
SETPOINT_HISTORY = 4
#: Positions within this of a recent setpoint (relative to the profile's size) match it.
MATCH_TOLERANCE = 1e-9


class SvdControllerNode(DesignTaking, Node):
    """The SVD controller node (name ``svd_controller``); ``**kwargs`` go to Node."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._values = declare_specs(self, PARAMETERS)
        self.model = load_model(self._values['model'])
        self._profile_bound = profile_bound(self.model, limits_of(self._values))
        try:
            self._cleanup = self._cleanup_of(self._values)
        except ValueError as err:
            raise ParameterSpecError(str(err)) from err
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
        self._positions: Optional[np.ndarray] = None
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
        # No per-endpoint event handlers: the executor visits each at every wake-up (latency).
        self.qos_watch = watch = QosWatch(self)
        self._pub_setpoints = watch.publisher(Float64MultiArray, 'actuator_setpoints', DATA_QOS)
        self._pub_status = watch.publisher(String, 'controller/status', DATA_QOS)
        self._pub_2sigma = watch.publisher(Float64, 'profile_2sigma', DATA_QOS)
        watch.subscription(Float64MultiArray, 'profile', self._on_profile, DATA_QOS)
        watch.subscription(Float64MultiArray, 'actuator_positions', self._on_positions, DATA_QOS)
        self._design_parts = DesignParts(self, self._on_design_part, DESIGN_TOPICS,
                                         follow=not self._values['design_file'])
        register_callbacks(self, PARAMETERS, self._apply, self._check)
        if self._values['design_file']:
            self._take_design(self._load_file(self._values['design_file']))
        self.create_timer(min(1.0, self._values['stale_timeout'] / 2), self._on_watchdog)
        self.diagnostics = NodeDiagnostics(self, 'control loop', self.status, controller_health,
                                           hardware_id=self.model.name, watch=watch)

    # -- parameters -------------------------------------------------------------------------

    def _imc_running(self) -> bool:
        """Return whether lambda means anything: no design yet, or an IMC design."""
        return self.design is None or self.design.method in IMC_METHODS

    def _check(self, values: Dict[str, Any]) -> Optional[str]:
        """Return why a merged parameter set cannot run, or None."""
        try:
            limits_of(values).validate()
            cleanup_of(values).validate(self.model.n_lanes)
        except ValueError as err:
            return str(err)
        mu = self.rs_mu(values['lambda'], values['controller_form']) if self._imc_running() \
            else 0.0
        if not mu < 1.0 and not values['allow_nonrobust']:  # NaN (absurd weights) is not < 1
            what = ('its sampled loop is nominally unstable' if mu == math.inf else
                    f'sampled robust-stability mu = {mu:.3f} >= 1 (eq. 35)')
            return (f"lambda {values['lambda']:g} s is not robustly stable on the sampled loop "
                    f"(T = {values['sample_time']:g} s): {what}; set allow_nonrobust to "
                    'force it')
        if values['design_file'] != self._values['design_file'] and values['design_file']:
            try:
                self._load_file(values['design_file'])
            except DesignRejected as err:
                return str(err)
        if self.design is not None:
            try:
                design = self._reduced(self.design, values['actuators_off_control'])
                bank = design.mode_bank(values['lambda'], values['epsilon'],
                                        values['controller_form'], self.model,
                                        values['sample_time'])
            except (DesignRejected, ValueError) as err:
                return str(err)
            if self.controller is not None:  # the limits' projection of the new set forms
                reason = self.controller.check_constraint_handling(
                    values['constraint_handling'], limits_of(values), design.v, bank,
                    design.controlled(values['epsilon']), design.sigma)
                if reason is not None:
                    return reason
        else:
            try:
                off_mask(values['actuators_off_control'], self.model.n_actuators)
            except ValueError as err:
                return f'actuators_off_control: {err}'
        return None

    def _cleanup_of(self, values: Dict[str, Any]) -> Optional[ProfileCleanup]:
        """Return the checked profile clean-up of a parameter set, None when it does nothing."""
        cleanup = cleanup_of(values)
        cleanup.validate(self.model.n_lanes)
        return None if cleanup == ProfileCleanup(missing='mask', spike_window=0) else cleanup

    def _reduced(self, design: ControllerDesign, zones) -> ControllerDesign:
        """Return the design without the zones off control (ValueError, DesignRejected)."""
        try:
            off = off_mask(zones, self.model.n_actuators)
        except ValueError as err:
            raise ValueError(f'actuators_off_control: {err}') from err
        return reduced_design(design, off)

    def _apply(self, values: Dict[str, Any], changed: FrozenSet[str]) -> None:
        """Apply an accepted parameter set in one step."""
        old, self._values = self._values, values
        self._cleanup = self._cleanup_of(values)  # checked in _check
        self.arrivals.lead_s = values['prewarm_lead']
        if 'design_file' in changed and values['design_file']:
            self._design_parts.unfollow()
            try:
                self._take_design(self._load_file(values['design_file']))
            except DesignRejected as err:  # checked in _check: only if the file changed since
                self._designs.reject(str(err))
            return
        if 'design_file' in changed:
            self._design_parts.follow()  # back to the topics: their latched design comes again
        if self.controller is None:
            return
        if changed & LIMITS:
            self.controller.limits = limits_of(values)
        if 'constraint_handling' in changed:
            self.controller.set_constraint_handling(values['constraint_handling'])
            self.get_logger().info(f"constraint_handling: {old['constraint_handling']} -> "
                                   f"{values['constraint_handling']}")
        if {'stuck_tolerance', 'stuck_samples'} & changed:
            self.detector = StuckZoneDetector(self.model.n_actuators, values['stuck_tolerance'],
                                              values['stuck_samples'])
        if 'actuators_off_control' in changed:
            self._switch_off_control(values['actuators_off_control'])
        elif changed & TUNING:
            self.controller.set_modes(self._bank(),
                                      self.running_design.controlled(values['epsilon']))
        if 'enabled' in changed and values['enabled'] and not old['enabled']:
            self._anchor(self._positions)
        self.controller.max_missing_fraction = values['max_missing_fraction']

    def _bank(self):
        v = self._values
        return self.running_design.mode_bank(v['lambda'], v['epsilon'], v['controller_form'],
                                             self.model, v['sample_time'])

    def _switch_off_control(self, zones) -> None:
        """Redesign without the off zones and switch bumplessly (checked in _check)."""
        self.running_design = self._reduced(self.design, zones)
        held = off_mask(zones, self.model.n_actuators)
        if self._positions is not None and self.controller.started:
            # An off zone holds where it really is, not where it was told to go.
            self.controller.start(np.where(held, self._positions, self.controller.setpoints))
            self._recent.append(self.controller.setpoints)
            self._positions_explained = None
        self.controller.set_decoupling(self.running_design.u, self.running_design.v,
                                       self._bank(),
                                       self.running_design.controlled(self._values['epsilon']),
                                       held, sigma=self.running_design.sigma)
        self.detector.clear(np.flatnonzero(held))
        self.get_logger().info(f'zones off control: {list(np.flatnonzero(held))}; '
                               f'{int(np.count_nonzero(self.controller.controlled))} modes')

    # -- data -------------------------------------------------------------------------------

    def _anchor(self, positions: Optional[np.ndarray]) -> None:
        if self.controller is not None and positions is not None:
            self.controller.start(positions)
            self._recent.clear()
            self._recent.append(self.controller.setpoints)
            self._positions_explained = None

    def _on_positions(self, msg: Float64MultiArray) -> None:
        try:
            positions = codec.finite_or_raise(codec.from_msg(
                msg, self.model.n_actuators, what='actuator_positions'), 'actuator_positions')
        except codec.CodecError as err:
            self._profiles.reject(str(err))
            return
        self._positions = positions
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
        self._last_profile_time = time.monotonic()
        self.arrivals.arrived(self._last_profile_time)
        self._unmeasured = profile  # its 2-sigma is taken after the setpoints went out
        if self._cleanup is not None:
            try:
                profile = self._cleanup.apply(profile).profile
            except ValueError as err:  # nothing valid on the sheet: the controller holds
                self._profiles.reject(f'profile clean-up: {err}')
                profile = np.full(profile.size, np.nan)
        overdue = self._pending_profile is not None  # its positions never came: go on
        self._pending_profile = profile
        self._try_control(overdue)  # setpoints first, then status and 2-sigma
        self._pub_2sigma.publish(Float64(data=self._profile_2sigma()))
        delay = self.arrivals.warm_up_in(time.monotonic())
        if delay is not None:  # wake up just before the next profile (cd_control.svd.prewarm)
            self._prewarm_timer.timer_period_ns = int(delay * 1e9)
            self._prewarm_timer.reset()

    def _on_prewarm(self) -> None:
        self._prewarm_timer.cancel()  # once per profile: the next one sets it again
        if self.controller is not None:
            start = time.monotonic()
            self.controller.rehearse()
            self.arrivals.rehearsal_s = time.monotonic() - start
            self.prewarms += 1

    def _profile_2sigma(self) -> float:
        """Return the 2-sigma of the latest valid profile (NaN before the first)."""
        if self._unmeasured is not None:
            self._last_2sigma, self._unmeasured = two_sigma(self._unmeasured), None
        return self._last_2sigma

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

    def _explained(self, positions: np.ndarray) -> bool:
        scale = MATCH_TOLERANCE * (1.0 + float(np.max(np.abs(positions))))
        # Newest first: in a running loop the positions are the last setpoints.
        return any(np.max(np.abs(positions - s)) <= scale for s in reversed(self._recent))

    def _watch_zones(self, last: Optional[np.ndarray]) -> None:
        """Compare the last setpoints with the positions; take stuck zones off if asked."""
        if self._positions is None or last is None:
            return
        previous, self._watched = self._watched, self._positions
        flagged = self.detector.update(last, self._positions, previous)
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
        if not self._values['enabled']:
            self.state = 'disabled: holding the actuators'
            step = controller.hold(self.state)
        else:
            step = controller.output(profile)  # the modes advance after the publish
            self.state = f'holding: {step.reason}' if step.held else 'running'
        self.last_step = step
        self.samples += 1
        self._recent.append(step.setpoints)
        self._positions_explained = None
        self._pub_setpoints.publish(codec.to_msg(step.setpoints, ('actuator',)))
        undone = controller.complete()
        if undone is not None:  # the setpoints went out: go on bumplessly from them
            self._profiles.reject(undone)
            self._anchor(step.setpoints)
        if not auto_off:
            self._watch_zones(last)
        self.limit_failures.check(controller.limits)  # after the setpoints went out
        self._publish_status()

    def _on_watchdog(self) -> None:
        """Hold and say so when no profile came within stale_timeout."""
        age = time.monotonic() - self._last_profile_time
        if age > self._values['stale_timeout']:
            self.state = f'stale: no profile for {age:.0f} s, holding'
            if self.controller is not None and self.controller.started:
                self._pub_setpoints.publish(codec.to_msg(self.controller.setpoints,
                                                         ('actuator',)))
            self._publish_status()

    def status(self) -> Dict[str, Any]:
        """Return the status that ``controller/status`` publishes."""
        return controller_status(self)

    def _publish_status(self) -> None:
        self._pub_status.publish(String(data=json.dumps(self.status())))


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=NODE_NAME, formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The SVD controller node. Parameters (--ros-args -p name:=value or '
                    '--params-file):\n' + describe_specs(PARAMETERS))
    parser.add_argument('--managed', action='store_true', help='a lifecycle node: controls '
                        'only while active, holds the actuators while inactive')
    return parser


def _make_node(options: argparse.Namespace) -> Node:
    return node_for_model(NODE_NAME, 'paper_machine', lambda: _single_beam_node(options),
                          _multi_beam_node)


def _single_beam_node(options: argparse.Namespace) -> SvdControllerNode:
    if options.managed:
        # Imported here: the managed node subclasses this one.
        from cd_control.nodes.managed_svd_controller import ManagedSvdControllerNode
        return ManagedSvdControllerNode()
    return SvdControllerNode()


def _multi_beam_node(node_name: str) -> Node:
    from cd_control.nodes.beam_svd_controller import BeamControllerNode  # only for such models
    return BeamControllerNode(node_name=node_name)


def main(args=None) -> int:
    """Run the svd_controller node until SIGINT or SIGTERM; 2 for bad parameters or files."""
    return run_node(NODE_NAME, _parser(), _make_node,
                    (ParameterSpecError, ModelError, DesignRejected), args,
                    qp_solvers=PROJECTION_SOLVERS)


if __name__ == '__main__':
    sys.exit(main())
