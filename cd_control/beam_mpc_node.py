"""
The ``beam_mpc_controller`` node: the constrained CD-MPC of a multi-beam model, one topic each.

A thin wrapper around :class:`cd_control.beam_mpc.StackedMpc` on the scaled stacked problem of
a multi-beam model file (:mod:`cd_design.stacked`), on the topics of ``beam_svd_controller``
(run one or the other): subscribes ``profile/<measurement>`` and ``actuator_positions/<beam>``;
publishes ``actuator_setpoints/<beam>`` (actuator units) and ``beam_mpc_controller/status``
(JSON: samples, the 2-sigma of each measurement on the sheet, zones at a limit per beam,
rejected inputs, QP iterations). It anchors on the first positions of every beam and answers
once a profile of every measurement has come; the model advances with the positions the plant
published for that sample. Weights are relative, so that they mean the same on any scaling:
the move weight r = ``move_weight`` q s2 sigma_max^2 and the picketing p = ``picketing`` q s1,
``picketing`` the number ``predict --controller mpc --picketing`` takes. ``enabled`` false
holds the beams. A profile of the wrong length is refused and counted; off-sheet bins may be
NaN, on-sheet NaN bins keep their last value (CdMpc's rule).
"""

import argparse
import json
import sys
from typing import Any, Dict, List, Optional

from cd_control.beam_mpc import StackedMpc
from cd_control.mpc import MpcConfig
from cd_control.qp_solvers import QP_SOLVERS
from cd_control.steady_state import weighted_two_sigma
from cd_core import codec
from cd_core.beams import load_beam_model
from cd_core.model import ModelError
from cd_core.qos import DATA_QOS
from cd_core.ros_main import run_node
from cd_core.ros_params import (declare_specs, describe_specs, ParameterSpecError, ParamSpec,
                                register_callbacks, RejectionCounter)
from cd_design.stacked import stacked_problem
import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String

__all__ = ['BeamMpcNode', 'PARAMETERS', 'main']

NODE_NAME = 'beam_mpc_controller'

PARAMETERS = (
    ParamSpec('model', 'moisture_two_beams', 'Multi-beam model file or shipped name',
              read_only=True),
    ParamSpec('sample_time', 30.0, 'Controller sample time T', 's', minimum=0.0,
              exclusive_minimum=True, read_only=True),
    ParamSpec('horizon', 20, 'Prediction samples after the dead time (Hp)', minimum=1,
              maximum=1000, read_only=True),
    ParamSpec('move_weight', 0.01, 'Move weight r relative to q s2 sigma_max^2 (scaled plant)',
              minimum=0.0, read_only=True),
    ParamSpec('picketing', 0.0, 'Weight of the second differences inside each beam, relative '
              'to q s1 (as predict --picketing)', minimum=0.0, read_only=True),
    ParamSpec('qp_solver', 'daqp', 'QP solver', choices=QP_SOLVERS, read_only=True),
    ParamSpec('enabled', True, 'False holds the beams where they are'),
)


def _mpc_of(problem: Any, theta_s: float, tau_s: float, values: Dict[str, Any]) -> StackedMpc:
    sample_time = values['sample_time']
    horizon = values['horizon']
    delay = int(round(theta_s / sample_time))
    coeffs = 1.0 - np.exp(-sample_time / tau_s) ** np.arange(1, horizon + 1)
    sigma_max = float(problem.svd.sigma[0])
    config = MpcConfig(horizon=horizon, output_weight=1.0,
                       move_weight=values['move_weight'] * float(np.sum(coeffs ** 2))
                       * sigma_max ** 2,
                       picketing_weight=values['picketing'] * float(np.sum(coeffs)),
                       solver=values['qp_solver'])
    return StackedMpc(problem.scaled_gain, tau_s, sample_time, delay, problem.scaled_limits(),
                      config)


class BeamMpcNode(Node):
    """The multi-beam CD-MPC node (name ``beam_mpc_controller``); ``**kwargs`` go to Node."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = declare_specs(self, PARAMETERS)
        try:
            self.model = load_beam_model(values['model'])
            theta_s, tau_s = self.model.common_dynamics()
            self.problem = stacked_problem(self.model)
            self.mpc = _mpc_of(self.problem, theta_s, tau_s, values)
        except (ModelError, ValueError) as err:
            raise ParameterSpecError(f"model {values['model']}: {err}") from err
        self.mpc.set_target(self.problem.output_scale * self.problem.target)
        self.enabled, self._reanchor = values['enabled'], False
        register_callbacks(self, PARAMETERS, self._apply)
        self._beams = dict(zip((b.name for b in self.model.beams), self.model.beam_slices()))
        self._bins = dict(zip((m.name for m in self.model.measurements),
                              self.model.measurement_slices()))
        self._positions: Dict[str, np.ndarray] = {}
        self._profiles: Dict[str, np.ndarray] = {}
        self._rejections = RejectionCounter(self.get_logger(), 'controller input')
        self.samples = 0
        self._last: Dict[str, Any] = {}
        self._pubs = {name: self.create_publisher(Float64MultiArray,
                                                  f'actuator_setpoints/{name}', DATA_QOS)
                      for name in self._beams}
        self._status_pub = self.create_publisher(String, f'{NODE_NAME}/status', DATA_QOS)
        for name in self._beams:
            self.create_subscription(Float64MultiArray, f'actuator_positions/{name}',
                                     lambda msg, n=name: self._on_positions(n, msg), DATA_QOS)
        for name in self._bins:
            self.create_subscription(Float64MultiArray, f'profile/{name}',
                                     lambda msg, n=name: self._on_profile(n, msg), DATA_QOS)

    def _apply(self, values: Dict[str, Any], changed: frozenset) -> None:
        # Back on control: re-anchor on the positions of the next sample (bumpless).
        self._reanchor = self._reanchor or (values['enabled'] and not self.enabled)
        self.enabled = values['enabled']

    def _on_positions(self, beam: str, msg: Float64MultiArray) -> None:
        part = self._beams[beam]
        try:
            values = codec.finite_or_raise(codec.from_msg(
                msg, (part.stop - part.start,), what=f'actuator_positions/{beam}'),
                f'actuator_positions/{beam}')
        except codec.CodecError as err:
            self._rejections.reject(str(err))
            return
        self._positions[beam] = values
        if self.mpc.setpoints is None and len(self._positions) == len(self._beams):
            self.mpc.start(self.problem.input_scale * self._stacked_positions())

    def _stacked_positions(self) -> np.ndarray:
        return np.concatenate([self._positions[b] for b in self._beams])

    def _on_profile(self, measurement: str, msg: Float64MultiArray) -> None:
        part = self._bins[measurement]
        try:
            values = codec.from_msg(msg, (part.stop - part.start,),
                                    what=f'profile/{measurement}')
        except codec.CodecError as err:
            self._rejections.reject(str(err))
            return
        self._profiles[measurement] = values
        if len(self._profiles) < len(self._bins) or self.mpc.setpoints is None:
            return
        profile = np.concatenate([self._profiles[m] for m in self._bins])
        self._profiles = {}
        w_y, w_u = self.problem.output_scale, self.problem.input_scale
        realized = w_u * self._stacked_positions()
        if self.enabled and self._reanchor:
            self.mpc.start(realized)
            self._reanchor = False
        if self.enabled:
            # Off-sheet bins weigh zero (w_y = 0): a NaN there is no missing on-sheet bin.
            step = self.mpc.update(w_y * np.where(w_y > 0, profile, 0.0), realized)
            setpoints, held, reason = step.setpoints / w_u, step.held, step.reason
            iterations = step.iterations
        else:
            setpoints, held, reason, iterations = realized / w_u, True, 'disabled', 0
        for name, beam_part in self._beams.items():
            self._pubs[name].publish(codec.to_msg(setpoints[beam_part], 'actuator'))
        self.samples += 1
        at_limit = self.problem.limits.at_range(setpoints)
        self._last = {'held': held, 'reason': reason, 'iterations': iterations,
                      'two_sigma': weighted_two_sigma(self.model, profile)[0].tolist(),
                      'zones_at_limit': {n: int(np.count_nonzero(at_limit[p]))
                                         for n, p in self._beams.items()}}
        self._status_pub.publish(String(data=json.dumps(self.status())))

    def status(self) -> Dict[str, Any]:
        """Return what ``beam_mpc_controller/status`` publishes."""
        return {'samples': self.samples, 'model': self.model.name, 'enabled': self.enabled,
                'horizon': self.mpc.config.horizon, 'started': self.mpc.setpoints is not None,
                'rejected_inputs': self._rejections.count, **self._last}


def _parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog=NODE_NAME, formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The constrained CD-MPC of a multi-beam model (beam_mpc_controller). '
                    'Parameters (--ros-args -p name:=value or --params-file):\n'
                    + describe_specs(PARAMETERS))


def main(args: Optional[List[str]] = None) -> int:
    """Run the beam_mpc_controller node until SIGINT or SIGTERM; 2 for bad parameters."""
    return run_node(NODE_NAME, _parser(), lambda options: BeamMpcNode(),
                    (ParameterSpecError,), args)


if __name__ == '__main__':
    sys.exit(main())
