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
import sys
from typing import Any, Dict, List, Optional

from cd_control.beam_mpc import StackedMpc
from cd_control.beam_topics import BeamTopics
from cd_control.mpc import MpcConfig
from cd_core.beams import load_beam_model
from cd_core.model import ModelError
from cd_core.qp import QP_SOLVERS
from cd_core.ros_main import run_node
from cd_core.ros_params import (declare_specs, describe_specs, ParameterSpecError, ParamSpec,
                                register_callbacks)
from cd_design.stacked import stacked_problem
import numpy as np
from rclpy.node import Node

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

    def __init__(self, node_name: str = NODE_NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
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
        self.samples = 0
        self._last: Dict[str, Any] = {}
        self.topics = BeamTopics(self, self.model, self._on_positions, self._on_profile)

    def _apply(self, values: Dict[str, Any], changed: frozenset) -> None:
        # Back on control: re-anchor on the positions of the next sample (bumpless).
        self._reanchor = self._reanchor or (values['enabled'] and not self.enabled)
        self.enabled = values['enabled']

    def _on_positions(self, stacked: np.ndarray) -> None:
        if self.mpc.setpoints is None:
            self.mpc.start(self.problem.input_scale * stacked)

    def _on_profile(self, profile: np.ndarray) -> None:
        if self.mpc.setpoints is None:
            return
        w_y, w_u = self.problem.output_scale, self.problem.input_scale
        realized = w_u * self.topics.stacked_positions()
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
        figures = self.topics.publish_setpoints(setpoints, self.problem.limits, profile)
        self.samples += 1
        self._last = {'held': held, 'reason': reason, 'iterations': iterations, **figures}
        self.topics.publish_status(self.status())

    def status(self) -> Dict[str, Any]:
        """Return what ``beam_mpc_controller/status`` publishes."""
        return {'samples': self.samples, 'model': self.model.name, 'enabled': self.enabled,
                'horizon': self.mpc.config.horizon, 'started': self.mpc.setpoints is not None,
                'rejected_inputs': self.topics.rejections.count, **self._last}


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
