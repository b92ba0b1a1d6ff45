"""
The ``bump_test`` executable: node ``bump_test`` runs an identification experiment on a plant.

It drives ``actuator_setpoints`` sample by sample (one setpoint message per ``profile``, so it
works with plant_sim in lockstep and in realtime, and with a real machine's I/O) through the plan
of :mod:`cd_identify.experiment` (``mode``: single, spaced, prbs, dither), records ``profile``,
``actuator_positions``, its own ``actuator_setpoints`` and ``bump_test/experiment`` (String
JSON: the plan, sample time, start positions, units; latched) into a bag with
:class:`cd_control.bags.recorder.BagRecorder`, returns the actuators to where they were and stops.

Safety. The plan is checked against the actuator limits (range, move per sample, bending) at
the start positions before anything moves; a plan that breaks one is refused. In dither mode
every setpoint also passes :meth:`cd_core.limits.ActuatorLimits.apply`.

A controller. bump_test refuses to start while another node publishes ``actuator_setpoints``
(it names it): two writers on one actuator array is never safe. To test under a running
controller, remap the controller's output and its positions input into bump_test
(``svd_controller --ros-args -r actuator_setpoints:=controller/actuator_setpoints -r
actuator_positions:=controller/actuator_positions``; on a multi-beam machine per beam,
``-r actuator_setpoints/<beam>:=controller/actuator_setpoints/<beam>`` and the same for
``actuator_positions/<beam>``): bump_test then relays the setpoints to the plant and the
positions to the controller (:mod:`cd_control.nodes.bump_relay`; in dither mode without the
dither, so that the controller does not re-anchor on, and integrate, each dither step). In
the bump modes it takes over only with ``takeover:=true``: it sets the controller's
``enabled:=false`` (the controller holds), runs the bumps, returns the actuators to where they
were, and sets ``enabled:=true``; the controller re-anchors on the actuator positions when
enabled, so the hand-back is bumpless. In ``dither`` mode the controller keeps running and
the PRBS is added on top of its setpoints (closed-loop identification). After the experiment
it keeps relaying while the controller publishes, and exits 0 once nothing is left to relay
(or on SIGINT/SIGTERM); a refusal exits 1 with one line.

Several beams. With ``beams:=steam,water`` and ``measurements:=moisture,caliper`` it drives a
multi-beam machine (plant_sim's ``actuator_setpoints/<beam>``, ``actuator_positions/<beam>``,
``profile/<measurement>``): the plan runs on each beam in turn, one beam at a time, the others
held at their start positions; it answers a sample once every measurement's profile has come,
records every topic, and checks each beam's plan against the limits on its own zones. A relayed
controller is taken over and handed back as above (``takeover:=true``). In dither mode every
beam is dithered at once, each with its own PRBS (seed ``seed`` + the beam's index),
on top of the relayed controller's setpoints of that beam; the plan recorded holds every
beam's sequences (groups numbered over the beams' zones stacked in order).
"""

import argparse
import json
import sys
from typing import Any, List, Optional

from cd_control.bags.recorder import BagRecorder, RecorderConfig, RecorderError, STORAGES
from cd_control.launch.cli import OneLineParser
from cd_control.nodes.bump_relay import ControllerRelay
from cd_core.limits import ActuatorLimits
from cd_core.ros import codec
from cd_core.ros.main import run_node
from cd_core.ros.params import (actuator_limit_specs, declare_specs, describe_specs,
                                ParameterSpecError, ParamSpec)
from cd_core.ros.qos import DATA_QOS, LATCHED_QOS
from cd_identify.experiment import (BumpPlan, check_limits, ExperimentError, make_plan, MODES,
                                    one_after_another, side_by_side)
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.serialization import serialize_message
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray, String

__all__ = ['BumpTestNode', 'PARAMETERS', 'main']

NODE_NAME = 'bump_test'
ARRAY, STRING = 'std_msgs/msg/Float64MultiArray', 'std_msgs/msg/String'

PARAMETERS = (
    ParamSpec('mode', 'spaced', 'single, spaced (a comb at once), prbs (on interleaved '
              'combs) or dither (prbs on top of a relayed controller)', choices=MODES,
              read_only=True),
    ParamSpec('amplitude', 1.0, 'Bump or PRBS amplitude', 'actuator units', minimum=-1e9,
              maximum=1e9, read_only=True),
    ParamSpec('duration', 600.0, 'Bump length (single/spaced) or PRBS length', 's',
              minimum=0.0, exclusive_minimum=True, read_only=True),
    ParamSpec('pre', 60.0, 'Time at rest recorded before the first bump', 's', minimum=0.0,
              read_only=True),
    ParamSpec('settle', 600.0, 'Time back at the start after each bump', 's', minimum=0.0,
              read_only=True),
    ParamSpec('first_actuator', 0, 'First actuator bumped (0-based)', minimum=0,
              read_only=True),
    ParamSpec('spacing', 16, 'Actuators between simultaneously bumped ones', minimum=1,
              read_only=True),
    ParamSpec('sequence', 1, 'spaced: combs bumped one after the other, shifted', minimum=1,
              read_only=True),
    ParamSpec('bit_period', 60.0, 'PRBS bit length', 's', minimum=0.0, exclusive_minimum=True,
              read_only=True),
    ParamSpec('seed', 0, 'Seed of the PRBS', minimum=0, maximum=2 ** 32 - 1, read_only=True),
    ParamSpec('sample_time', 20.0, 'Plant sample time', 's', minimum=0.0,
              exclusive_minimum=True, read_only=True),
    ParamSpec('bag', '', 'Bag folder to record the experiment into (must not exist)',
              read_only=True),
    ParamSpec('storage', 'mcap', 'Bag storage', choices=STORAGES, read_only=True),
    ParamSpec('takeover', False, 'Disable a relayed controller during bumps and hand back',
              read_only=True),
    ParamSpec('controller', 'svd_controller', 'Node name of the relayed controller',
              read_only=True),
    ParamSpec('input_topic', 'controller/actuator_setpoints', 'Relayed controller setpoints '
              '(multi-beam: INPUT_TOPIC/<beam>)', read_only=True),
    ParamSpec('positions_topic', 'controller/actuator_positions', 'Positions relayed to the '
              'controller, in dither mode without the dither (multi-beam: POSITIONS_TOPIC/'
              '<beam>)', read_only=True),
    ParamSpec('actuator_units', '', 'Actuator units, recorded with the plan', read_only=True),
    ParamSpec('profile_units', '', 'Profile units, recorded with the plan', read_only=True),
    ParamSpec('beams', '', 'Multi-beam machine: its beams, comma-separated, bumped in this '
              'order (empty: one beam, topics without a suffix)', read_only=True),
    ParamSpec('measurements', '', 'Multi-beam machine: its measurements, comma-separated',
              read_only=True),
) + actuator_limit_specs(('actuator_min', 'actuator_max', 'max_move', 'max_bending'),
                         'actuator setpoint')


def _samples(seconds: float, sample_time: float) -> int:
    return int(round(seconds / sample_time))


class BumpTestNode(Node):
    """
    The bump-test node (name ``bump_test``); see the module docstring.

    Attributes
    ----------
    done : rclpy.task.Future
        Completed with ``'done'`` after the experiment, or with ``'refused: reason'``.
    state : str
        waiting, running, relaying (after the test, a controller is relayed), done, refused.

    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.values = v = declare_specs(self, PARAMETERS)
        if not v['bag']:
            raise ParameterSpecError('needs bag:=DIR, the folder to record the experiment into')
        self.limits = ActuatorLimits.single(v['actuator_min'], v['actuator_max'], v['max_move'],
                                            v['max_bending'])
        try:
            self.limits.validate()
        except ValueError as err:
            raise ParameterSpecError(str(err)) from err
        self.beams = [b.strip() for b in v['beams'].split(',') if b.strip()]
        self.measurements = [m.strip() for m in v['measurements'].split(',') if m.strip()]
        if bool(self.beams) != bool(self.measurements):
            raise ParameterSpecError('a multi-beam machine needs both beams:= and '
                                     'measurements:= (comma-separated names)')
        self._beam_positions: dict = {}
        self._profiles: dict = {}
        self._zones: List[int] = []
        self.done, self.state = Future(), 'waiting'
        self.plan: Optional[BumpPlan] = None
        self.start_positions: Optional[np.ndarray] = None
        self._positions: Optional[np.ndarray] = None
        self._pending: Optional[dict] = None  # the profile of each measurement
        self._k = 0
        self._took_over = False
        self._recorder: Optional[BagRecorder] = None
        self._pub_plan = self.create_publisher(String, '~/experiment', LATCHED_QOS)
        self._names = {'experiment': self.resolve_topic_name('~/experiment')}
        beam_suffixes = [f'/{b}' for b in self.beams] or ['']
        self._pubs = []
        for suffix in beam_suffixes:
            for role in ('actuator_positions', 'actuator_setpoints'):
                self._names[role + suffix] = self.resolve_topic_name(role + suffix)
            self._pubs.append(self.create_publisher(Float64MultiArray,
                                                    'actuator_setpoints' + suffix, DATA_QOS))
            self.create_subscription(Float64MultiArray, 'actuator_positions' + suffix,
                                     lambda msg, b=suffix: self._on_positions(msg, b),
                                     DATA_QOS)
        self._suffixes = beam_suffixes
        for suffix in [f'/{m}' for m in self.measurements] or ['']:
            self._names['profile' + suffix] = self.resolve_topic_name('profile' + suffix)
            self.create_subscription(Float64MultiArray, 'profile' + suffix,
                                     lambda msg, m=suffix: self._on_profile(msg, m), DATA_QOS)
        self._params = AsyncParameterClient(self, v['controller'])
        self.relay = ControllerRelay(self, beam_suffixes, v['input_topic'], v['positions_topic'],
                                     self._on_relayed)

    # -- inputs -----------------------------------------------------------------------------

    def _record(self, role: str, msg: Any) -> None:
        if self._recorder is not None:
            self._recorder.write(self._names[role], self.get_clock().now().nanoseconds,
                                 serialize_message(msg))
            self._recorder.tick()

    def _on_positions(self, msg: Float64MultiArray, suffix: str = '') -> None:
        try:
            positions = codec.finite_or_raise(codec.from_msg(msg), 'actuator_positions' + suffix)
        except codec.CodecError as err:
            self.get_logger().warning(str(err), throttle_duration_sec=5.0)
            return
        self._record('actuator_positions' + suffix, msg)
        self.relay.positions(suffix, positions)
        self._beam_positions[suffix] = positions
        if len(self._beam_positions) < max(len(self.beams), 1):
            return
        ordered = [self._beam_positions[s] for s in [f'/{b}' for b in self.beams] or ['']]
        self._zones = [p.size for p in ordered]
        self._positions = np.concatenate(ordered)
        if self.state == 'waiting':
            self._advance()  # a profile may be waiting for the first positions

    def _on_relayed(self, suffix: str, msg: Float64MultiArray) -> None:
        if self.state in ('relaying', 'waiting'):  # outside the experiment: the controller drives
            self._pubs[self._suffixes.index(suffix)].publish(msg)

    def _on_profile(self, msg: Float64MultiArray, suffix: str = '') -> None:
        self._profiles[suffix] = msg
        if len(self._profiles) < max(len(self.measurements), 1):
            return  # a sample is answered once every measurement's profile has come
        self._pending, self._profiles = self._profiles, {}
        self._advance()

    def _advance(self) -> None:
        """Answer the pending profile: start the test once positions are known, then step."""
        if self._pending is None:
            return
        if self.state == 'waiting':
            if self._positions is None:
                return  # the start positions come with the profile; the answer waits for them
            self._begin()
        if self.state == 'running':
            for suffix, msg in self._pending.items():
                self._record('profile' + suffix, msg)
            self._step()
        self._pending = None

    # -- the experiment ---------------------------------------------------------------------

    def _refuse(self, reason: str) -> None:
        self.state = 'refused'
        self.get_logger().error(f'refused: {reason}')
        if not self.done.done():
            self.done.set_result(f'refused: {reason}')

    def _other_writers(self) -> List[str]:
        infos = [i for role, topic in self._names.items() if role.startswith('actuator_setp')
                 for i in self.get_publishers_info_by_topic(topic)]
        return sorted({f'{i.node_namespace.rstrip("/")}/{i.node_name}' for i in infos
                       if i.node_name != self.get_name()
                       or i.node_namespace != self.get_namespace()})

    def _make_plan(self) -> BumpPlan:
        """Return the plan (one beam after another on a multi-beam machine), checked."""
        v, t_s = self.values, self.values['sample_time']
        assert self._positions is not None

        def plan_for(n: int, seed: int) -> BumpPlan:
            return make_plan(v['mode'], n, v['amplitude'], max(_samples(v['duration'], t_s), 1),
                             _samples(v['pre'], t_s), _samples(v['settle'], t_s),
                             v['first_actuator'], v['spacing'], v['sequence'],
                             max(_samples(v['bit_period'], t_s), 1), seed)
        plans = [plan_for(n, v['seed'] + i) for i, n in enumerate(self._zones)]
        if v['mode'] == 'dither':  # on top of the controller: limited sample by sample
            return side_by_side(plans)
        if not self.beams:
            check_limits(plans[0], self._positions, self.limits)
            return plans[0]
        for beam, plan, start in zip(self.beams, plans, np.split(
                self._positions, np.cumsum(self._zones)[:-1])):
            try:
                check_limits(plan, start, self.limits)
            except ExperimentError as err:
                raise ExperimentError(f'beam {beam}: {err}') from err
        return one_after_another(plans)

    def _begin(self) -> None:
        v = self.values
        writers = self._other_writers()
        if writers:
            return self._refuse(f"{', '.join(writers)} publish(es) actuator_setpoints; remap "
                                f"the controller's output to {v['input_topic']} (see --help)")
        relayed = self.relay.controller_publishes()
        if relayed and v['mode'] != 'dither' and not v['takeover']:
            return self._refuse(f"a controller publishes {', '.join(self.relay.input_topics)};"
                                ' set takeover:=true to disable it during the bumps')
        t_s = v['sample_time']
        try:
            plan = self._make_plan()
            self._recorder = BagRecorder(RecorderConfig(v['bag'], storage=v['storage']))
            self._recorder.start()
            for role, topic in self._names.items():
                if role != 'experiment':
                    self._recorder.add_topic(topic, ARRAY)
            self._recorder.add_topic(self._names['experiment'], STRING)
        except (ExperimentError, RecorderError) as err:
            self._recorder = None
            return self._refuse(str(err))
        self.plan, self.start_positions = plan, self._positions.copy()
        experiment = String(data=json.dumps({
            'plan': plan.describe(), 'sample_time_s': t_s, 'mode': v['mode'],
            'start_positions': self.start_positions.tolist(),
            'beams': dict(zip(self.beams, self._zones)), 'measurements': self.measurements,
            'units': {'actuator': v['actuator_units'], 'measurement': v['profile_units']}}))
        self._pub_plan.publish(experiment)
        self._record('experiment', experiment)
        if relayed and v['mode'] != 'dither':
            self._took_over = True
            self._params.set_parameters([Parameter('enabled', value=False)])
        self.state = 'running'
        self.get_logger().info(f"{v['mode']} test: {plan.n_samples} samples, groups "
                               f'{[g.tolist()[:4] for g in plan.groups][:4]}...')

    def _base(self) -> np.ndarray:
        """Return the setpoints the plan adds to: the controller's in dither mode, else u0."""
        assert self.start_positions is not None
        relayed = self.relay.setpoints()
        return self.start_positions if self.values['mode'] != 'dither' or relayed is None or \
            relayed.shape != self.start_positions.shape else relayed

    def _publish(self, target: np.ndarray, offsets: Optional[np.ndarray] = None) -> None:
        previous = self._positions if self._positions is not None else target
        cuts = np.cumsum(self._zones)[:-1] if self.beams else []
        # Each beam's limits on its own zones (the bending does not cross from beam to beam).
        setpoints = np.concatenate([self.limits.apply(t, p) for t, p in zip(
            np.split(target, cuts), np.split(previous, cuts))])
        dither = np.split(np.zeros_like(setpoints) if offsets is None else offsets, cuts)
        for suffix, pub, piece, part in zip(self._suffixes, self._pubs,
                                            np.split(setpoints, cuts), dither):
            if self.values['mode'] == 'dither':
                self.relay.sent(suffix, piece, part)
            msg = codec.to_msg(piece, ('actuator',))
            pub.publish(msg)
            self._record('actuator_setpoints' + suffix, msg)

    def _step(self) -> None:
        assert self.plan is not None and self.start_positions is not None
        if self._k >= self.plan.n_samples:
            return self._finish()
        offsets = self.plan.offsets(self._k)
        self._publish(self._base() + offsets, offsets)
        self._k += 1

    def _finish(self) -> None:
        self._publish(self._base())
        if self._recorder is not None:
            self._recorder.close()
        if self._took_over:
            self._params.set_parameters([Parameter('enabled', value=True)])
        self.state = 'relaying' if self.relay.controller_publishes() else 'done'
        self.get_logger().info(f"experiment recorded into {self.values['bag']}")
        if not self.done.done():
            self.done.set_result('done')

    def destroy_node(self) -> None:
        """Close the bag if the experiment was interrupted."""
        if self._recorder is not None:
            self._recorder.close()
        super().destroy_node()


def _parser() -> argparse.ArgumentParser:
    return OneLineParser(prog=NODE_NAME, formatter_class=argparse.RawDescriptionHelpFormatter,
                         description=__doc__.split('\n\n')[0].strip(),
                         epilog='usage: bump_test --ros-args -p bag:=bump1 -p mode:=spaced '
                         '-p amplitude:=1.0\n\nparameters:\n' + describe_specs(PARAMETERS))


def _run_experiment(executor: SingleThreadedExecutor, node: 'BumpTestNode') -> int:
    """Spin until the experiment ends (then while relaying); 1 when it was refused."""
    executor.spin_until_future_complete(node.done)
    outcome = node.done.result() if node.done.done() else ''
    code = 0
    if outcome.startswith('refused'):
        print(f'{NODE_NAME}: {outcome}', file=sys.stderr)
        code = 1
    while rclpy.ok() and node.state == 'relaying':
        executor.spin_once(timeout_sec=0.5)
        if not node.relay.controller_publishes():
            break
    return code


def main(args: Optional[List[str]] = None) -> int:
    """Run one experiment; 0 when recorded (or on SIGINT/SIGTERM), 1 refused, 2 bad params."""
    return run_node(NODE_NAME, _parser(), lambda options: BumpTestNode(),
                    (ParameterSpecError, RecorderError), args, spin=_run_experiment)


if __name__ == '__main__':
    sys.exit(main())
