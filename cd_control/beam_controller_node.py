"""
The ``beam_svd_controller`` node: the SVD controller of a multi-beam model, one topic each.

A thin wrapper around :class:`cd_control.constrained_svd.ConstraintAwareSvdController` on the
scaled stacked problem of a multi-beam model file (:mod:`cd_design.stacked`; the node designs
it at start-up: IMC-PI, lambda ``auto`` = mu-optimal or given, epsilon). Subscribes
``profile/<measurement>`` and ``actuator_positions/<beam>``; publishes
``actuator_setpoints/<beam>`` (every beam, actuator units) and ``beam_svd_controller/status``
(JSON: samples, the 2-sigma of each measurement on the sheet, zones at a limit per beam,
rejected inputs). It starts bumplessly on the first positions of every beam and acts once a
profile of every measurement has arrived. ``projection``: ``modes`` (constraint-aware) or
``clipping`` (today's Euclidean limits, both with the tracking anti-windup). A profile of the
wrong length is refused and counted; NaN bins are missing (zero error).
"""

import argparse
import json
import sys
from typing import Any, Dict, List, Optional

from cd_control.constrained_svd import ConstraintAwareSvdController
from cd_control.qp_solvers import QpError
from cd_control.steady_state import weighted_two_sigma
from cd_core import codec
from cd_core.beams import load_beam_model
from cd_core.model import ModelError
from cd_core.qos import DATA_QOS
from cd_core.ros_main import run_node
from cd_core.ros_params import (declare_specs, describe_specs, ParameterSpecError, ParamSpec,
                                RejectionCounter)
from cd_design.stacked import stacked_design
import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String

__all__ = ['BeamControllerNode', 'PARAMETERS', 'main']

NODE_NAME = 'beam_svd_controller'

PARAMETERS = (
    ParamSpec('model', 'moisture_two_beams', 'Multi-beam model file or shipped name',
              read_only=True),
    ParamSpec('sample_time', 30.0, 'Controller sample time T', 's', minimum=0.0,
              exclusive_minimum=True, read_only=True),
    ParamSpec('lambda', 0.0, 'IMC time constant; 0 = mu-optimal (auto)', 's', minimum=0.0,
              read_only=True),
    ParamSpec('epsilon', 0.0, 'Modes with singular value <= epsilon (scaled plant) are not '
              'controlled', minimum=0.0, read_only=True),
    ParamSpec('projection', 'modes', 'Limits: modes (constraint-aware) or clipping',
              choices=('modes', 'clipping'), read_only=True),
)


class BeamControllerNode(Node):
    """The multi-beam SVD controller node; ``**kwargs`` go to Node."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = declare_specs(self, PARAMETERS)
        try:
            self.model = load_beam_model(values['model'])
            params = {'sample_time': values['sample_time'], 'epsilon': values['epsilon']}
            if values['lambda'] > 0:
                params['lambda'] = values['lambda']
            self.design, self.problem = stacked_design(self.model, params)
        except (ModelError, ValueError) as err:
            raise ParameterSpecError(f"model {values['model']}: {err}") from err
        design = self.design
        metric = 'modes' if values['projection'] == 'modes' else 'euclidean'
        self.controller = ConstraintAwareSvdController(
            design.u, design.v, design.new_mode_bank(), design.controlled, design.sigma,
            self.problem.scaled_limits(), metric=metric)
        self.controller.set_target(self.problem.output_scale * self.problem.target)
        model = self.model
        self._beams = dict(zip((b.name for b in model.beams), model.beam_slices()))
        self._bins = dict(zip((m.name for m in model.measurements), model.measurement_slices()))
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

    def _size(self, part: slice) -> int:
        return part.stop - part.start

    def _on_positions(self, beam: str, msg: Float64MultiArray) -> None:
        try:
            values = codec.finite_or_raise(codec.from_msg(
                msg, (self._size(self._beams[beam]),), what=f'actuator_positions/{beam}'),
                f'actuator_positions/{beam}')
        except codec.CodecError as err:
            self._rejections.reject(str(err))
            return
        self._positions[beam] = values
        if not self.controller.started and len(self._positions) == len(self._beams):
            stacked = np.concatenate([self._positions[b] for b in self._beams])
            self.controller.start(self.problem.input_scale * stacked)

    def _on_profile(self, measurement: str, msg: Float64MultiArray) -> None:
        try:
            values = codec.from_msg(msg, (self._size(self._bins[measurement]),),
                                    what=f'profile/{measurement}')
        except codec.CodecError as err:
            self._rejections.reject(str(err))
            return
        self._profiles[measurement] = values
        if len(self._profiles) < len(self._bins) or not self.controller.started:
            return
        profile = np.concatenate([self._profiles[m] for m in self._bins])
        self._profiles = {}
        try:
            step = self.controller.update(self.problem.output_scale * profile)
        except QpError as err:  # the projection was not solved: hold, say why, count it
            self._rejections.reject(f'limits projection: {err}')
            step = self.controller.hold(f'limits projection: {err}')
        setpoints = step.setpoints / self.problem.input_scale
        for name, part in self._beams.items():
            self._pubs[name].publish(codec.to_msg(setpoints[part], 'actuator'))
        self.samples += 1
        self._last = {'held': step.held, 'reason': step.reason,
                      'two_sigma': weighted_two_sigma(self.model, profile)[0].tolist(),
                      'zones_at_limit': {n: int(np.count_nonzero(step.saturated[p]))
                                         for n, p in self._beams.items()}}
        self._status_pub.publish(String(data=json.dumps(self.status())))

    def status(self) -> Dict[str, Any]:
        """Return what ``beam_svd_controller/status`` publishes."""
        return {'samples': self.samples, 'model': self.model.name,
                'lambda_s': self.design.lambda_s, 'modes_controlled': self.design.n_controlled,
                'projection': self.controller.metric_name, 'started': self.controller.started,
                'rejected_inputs': self._rejections.count, **self._last}


def _parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog=NODE_NAME, formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The SVD controller of a multi-beam model (beam_svd_controller). '
                    'Parameters (--ros-args -p name:=value or --params-file):\n'
                    + describe_specs(PARAMETERS))


def main(args: Optional[List[str]] = None) -> int:
    """Run the beam_svd_controller node until SIGINT or SIGTERM; 2 for bad parameters."""
    return run_node(NODE_NAME, _parser(), lambda options: BeamControllerNode(),
                    (ParameterSpecError,), args)


if __name__ == '__main__':
    sys.exit(main())
