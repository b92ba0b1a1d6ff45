"""
The ``mpc_controller`` node: the CD-MPC of :mod:`cd_control.mpc` on the svd_controller's topics.

A drop-in for ``svd_controller`` to measure against (run one or the other): it subscribes
``profile``, ``actuator_positions`` and the latched design topics (or reads ``design_file``),
and publishes ``actuator_setpoints``, ``controller/status`` (JSON) and ``profile_2sigma``.
The prediction model is the design's own P_CD = U diag(sigma) V^T (same design files) with the
dead time and time constant of the ``model``. Each profile is answered once the positions of
the same sample have come (the plant publishes them right after the profile), so the model
advances with what the actuators really did. Zones in ``actuators_off_control`` get no move
(a held zone is a QP bound). Every limit of :class:`cd_core.limits.ActuatorLimits` is a QP
constraint; weights, horizon and solver are read-only (the QP is set up once).
"""

import argparse
import json
import math
import sys
from typing import Any, Dict, FrozenSet, Optional

from cd_control.controller_params import limits_of as _limits_with_picketing
from cd_control.design_input import ControllerDesign, DesignRejected
from cd_control.design_receiver import checked_summary, DesignParts, read_design_file
from cd_control.mpc import CdMpc, MpcConfig
from cd_control.off_control import off_mask
from cd_core import codec
from cd_core.limits import ActuatorLimits
from cd_core.metrics import two_sigma
from cd_core.model import load_model, ModelError
from cd_core.qos import DATA_QOS
from cd_core.qp import QP_SOLVERS
from cd_core.ros_main import node_for_model, run_node
from cd_core.ros_params import (actuator_limit_specs, declare_specs, describe_specs,
                                integer_list, ParameterSpecError, ParamSpec, register_callbacks,
                                RejectionCounter)
import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64, Float64MultiArray, String

__all__ = ['MpcControllerNode', 'PARAMETERS', 'main']

NODE_NAME = 'mpc_controller'
INF = math.inf

PARAMETERS = (
    ParamSpec('model', 'paper_machine', 'Model YAML path or shipped model name (dead time, '
              'time constant, sizes)', read_only=True),
    ParamSpec('sample_time', 20.0, 'Controller sample time T', 's', minimum=0.0,
              exclusive_minimum=True, read_only=True),
    ParamSpec('design_file', '', 'design.npz or its folder; empty = the latched design topics',
              read_only=True),
    ParamSpec('horizon', 8, 'Prediction samples after the dead time (Hp)', minimum=1,
              maximum=1000, read_only=True),
    ParamSpec('output_weight', 1.0, 'Weight q of the predicted profile', minimum=0.0,
              exclusive_minimum=True, read_only=True),
    ParamSpec('move_weight', 0.0144, 'Weight r of the move', minimum=0.0, read_only=True),
    ParamSpec('picketing_weight', 0.0, 'Weight p of the second difference of the setpoints',
              minimum=0.0, read_only=True),
    ParamSpec('qp_solver', 'daqp', 'QP solver', choices=QP_SOLVERS, read_only=True),
    ParamSpec('enabled', True, 'False holds the actuators where they are'),
    ParamSpec('actuators_off_control', [], 'Zones (0-based) that get no move', dynamic=True,
              validator=lambda value: integer_list(value, 'actuators_off_control')),
    ParamSpec('max_bend1', INF, 'Largest |u[j+1] - u[j]| (inf = none)', 'actuator units',
              minimum=0.0, exclusive_minimum=True, allow_infinite=True, read_only=True),
    ParamSpec('average_min', -INF, 'Lowest mean setpoint (-inf = none)', 'actuator units',
              minimum=-INF, maximum=INF, allow_infinite=True, read_only=True),
    ParamSpec('average_max', INF, 'Highest mean setpoint (inf = none)', 'actuator units',
              minimum=-INF, maximum=INF, allow_infinite=True, read_only=True),
) + tuple(ParamSpec(**{**s.__dict__, 'read_only': True}) for s in actuator_limit_specs(
    ('actuator_min', 'actuator_max', 'max_move', 'max_bending'), 'actuator setpoint'))


def limits_of(values: Dict[str, Any]) -> ActuatorLimits:
    """Return the constraint set of a parameter set (``picketing_weight`` is a cost here)."""
    return _limits_with_picketing(values, picketing=False)


class MpcControllerNode(Node):
    """The CD-MPC node (name ``mpc_controller``); ``**kwargs`` go to Node."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._values = declare_specs(self, PARAMETERS)
        self.model = load_model(self._values['model'])
        try:
            limits_of(self._values).validate()
            off_mask(self._values['actuators_off_control'], self.model.n_actuators)
        except ValueError as err:
            raise ParameterSpecError(str(err)) from err
        self.mpc: Optional[CdMpc] = None
        self.design_hash = ''
        self.state = 'no design yet'
        self._positions: Optional[np.ndarray] = None
        self._pending: Optional[np.ndarray] = None
        self._last_2sigma = math.nan
        self.last_iterations = 0
        self.last_saturated = 0
        self._rejections = RejectionCounter(self.get_logger(), 'input')
        self._pub_setpoints = self.create_publisher(Float64MultiArray, 'actuator_setpoints',
                                                    DATA_QOS)
        self._pub_status = self.create_publisher(String, 'controller/status', DATA_QOS)
        self._pub_2sigma = self.create_publisher(Float64, 'profile_2sigma', DATA_QOS)
        self.create_subscription(Float64MultiArray, 'profile', self._on_profile, DATA_QOS)
        self.create_subscription(Float64MultiArray, 'actuator_positions', self._on_positions,
                                 DATA_QOS)
        self._design_parts = DesignParts(self, self._on_design_part,
                                         follow=not self._values['design_file'])
        register_callbacks(self, PARAMETERS, self._apply, self._check)
        if self._values['design_file']:
            self._take(self._load_file(self._values['design_file']))

    # -- parameters and design --------------------------------------------------------------

    def _check(self, values: Dict[str, Any]) -> Optional[str]:
        try:
            off_mask(values['actuators_off_control'], self.model.n_actuators)
        except ValueError as err:
            return f'actuators_off_control: {err}'
        return None

    def _apply(self, values: Dict[str, Any], changed: FrozenSet[str]) -> None:
        self._values = values
        if self.mpc is not None and 'actuators_off_control' in changed:
            self.mpc.held = off_mask(values['actuators_off_control'], self.model.n_actuators)

    def _load_file(self, path: str) -> ControllerDesign:
        return read_design_file(
            path, lambda design: ControllerDesign.from_design(design, self.model))

    def _on_design_part(self, key: str, msg: Any) -> None:
        if self._values['design_file']:
            return
        try:
            if not self._design_parts.offer(key, msg, checked_summary):
                return
        except (DesignRejected, codec.CodecError) as err:
            self._rejections.reject(str(err))
            return
        u, v, sigma, summary = self._design_parts.arrays()
        if u.ndim != 2 or v.ndim != 2 or u.shape[1] != sigma.size or v.shape[1] != sigma.size:
            return  # parts of two designs in flight
        if summary.get('design_hash') == self.design_hash:
            return
        summary = dict(summary, method='imc_pi')  # the MPC uses U, sigma, V only
        try:
            self._take(ControllerDesign.from_arrays(u, v, sigma, None, summary, self.model))
        except DesignRejected as err:
            self._rejections.reject(str(err))

    def _take(self, design: ControllerDesign) -> None:
        """Build the MPC on the design's P_CD; continue from the last setpoints if any."""
        v = self._values
        gain = (design.u * design.sigma) @ design.v.T
        delay = self.model.theta_s / v['sample_time']
        if abs(delay - round(delay)) > 1e-9 * max(1.0, delay):
            raise DesignRejected(f'dead time {self.model.theta_s:g} s is not a whole number of '
                                 f"samples of {v['sample_time']:g} s")
        config = MpcConfig(horizon=v['horizon'], output_weight=v['output_weight'],
                           move_weight=v['move_weight'], picketing_weight=v['picketing_weight'],
                           solver=v['qp_solver'])
        previous = self.mpc.setpoints if self.mpc is not None else None
        self.mpc = CdMpc(gain, self.model.tau_s, v['sample_time'], int(round(delay)),
                         limits_of(v), config)
        self.mpc.held = off_mask(v['actuators_off_control'], self.model.n_actuators)
        self.design_hash = design.design_hash
        start = previous if previous is not None else self._positions
        if start is not None:
            self.mpc.start(start)
        self.state = 'design received'
        self.get_logger().info(f"MPC on design {self.design_hash[:12]}, Hp = {v['horizon']}, "
                               f"solver {v['qp_solver']}")

    # -- data -------------------------------------------------------------------------------

    def _on_positions(self, msg: Float64MultiArray) -> None:
        try:
            positions = codec.finite_or_raise(codec.from_msg(
                msg, self.model.n_actuators, what='actuator_positions'), 'actuator_positions')
        except codec.CodecError as err:
            self._rejections.reject(str(err))
            return
        self._positions = positions
        if self.mpc is not None and self.mpc.setpoints is None:
            self.mpc.start(positions)
        if self._pending is not None:
            profile, self._pending = self._pending, None
            self._control(profile)

    def _on_profile(self, msg: Float64MultiArray) -> None:
        try:
            profile = codec.from_msg(msg, self.model.n_lanes, what='profile')  # NaN: missing
        except codec.CodecError as err:
            self._rejections.reject(str(err))
            self._publish_status()
            return
        self._last_2sigma = two_sigma(profile)
        if self._pending is not None:  # its positions never came: answer it now
            self._control(self._pending)
        self._pending = profile
        self._pub_2sigma.publish(Float64(data=self._last_2sigma))

    def _control(self, profile: np.ndarray) -> None:
        if self.mpc is None or self.mpc.setpoints is None:
            self.state = 'no design yet' if self.mpc is None else 'waiting for positions'
            self._publish_status()
            return
        if not self._values['enabled']:
            self.state = 'disabled: holding the actuators'
            setpoints = self.mpc.setpoints
        else:
            step = self.mpc.update(profile, self._positions)
            self.last_iterations, self.last_saturated = step.iterations, step.saturated
            self.state = f'holding: {step.reason}' if step.held else 'running'
            setpoints = step.setpoints
        self._pub_setpoints.publish(codec.to_msg(setpoints, ('actuator',)))
        self._publish_status()

    def status(self) -> Dict[str, Any]:
        """Return the status that ``controller/status`` publishes."""
        return {'state': self.state, 'controller': 'mpc',
                'profile_2sigma': None if math.isnan(self._last_2sigma) else self._last_2sigma,
                'qp_solver': self._values['qp_solver'], 'qp_iterations': self.last_iterations,
                'saturated': self.last_saturated,
                'horizon': self._values['horizon'], 'enabled': self._values['enabled'],
                'off_control': [int(z) for z in self._values['actuators_off_control']],
                'rejected_inputs': self._rejections.count,
                'last_rejection': self._rejections.last_reason,
                'design_hash': self.design_hash or None}

    def _publish_status(self) -> None:
        self._pub_status.publish(String(data=json.dumps(self.status())))


def _parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog=NODE_NAME, formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The CD-MPC node (same topics and design files as svd_controller). '
                    'Parameters:\n' + describe_specs(PARAMETERS))


def _multi_beam_node(node_name: str) -> Node:
    from cd_control.beam_mpc_node import BeamMpcNode  # the multi-beam machine's MPC
    return BeamMpcNode(node_name=node_name)


def main(args=None) -> int:
    """Run the mpc_controller node until SIGINT or SIGTERM; 2 for bad parameters or files."""
    return run_node(NODE_NAME, _parser(),
                    lambda options: node_for_model(NODE_NAME, 'paper_machine',
                                                   MpcControllerNode, _multi_beam_node),
                    (ParameterSpecError, ModelError, DesignRejected), args)


if __name__ == '__main__':
    sys.exit(main())
