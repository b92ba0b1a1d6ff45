"""
The ``beam_svd_controller`` node: the SVD controller of a multi-beam model, one topic each.

A thin wrapper around :class:`cd_control.svd.controller.SvdController` on the
scaled stacked problem of a multi-beam model file (:mod:`cd_design.stacked`; the node designs
it at start-up: IMC-PI, lambda ``auto`` = mu-optimal or given, epsilon). Subscribes
``profile/<measurement>`` and ``actuator_positions/<beam>``; publishes
``actuator_setpoints/<beam>`` (every beam, actuator units) and ``beam_svd_controller/status``
(JSON: samples, the 2-sigma of each measurement on the sheet, zones at a limit per beam,
rejected inputs). It starts bumplessly on the first positions of every beam and acts once a
profile of every measurement has arrived. Live parameters, checked in the on-set callback and
applied in one step, each change bumpless: ``lambda`` (s; 0 = the mu-optimal lambda of the
start-up design) and ``epsilon`` retune the mode controllers (every mode re-anchors at the
last setpoints); a lambda whose sampled robust-stability mu (eq. 35) is >= 1 is refused unless
``allow_nonrobust``; an epsilon that leaves no mode is refused. ``constraint_handling``:
``mode_space`` (the projection in the scaled modes, :mod:`cd_control.svd.constraints`) or
``clipping`` (the Euclidean projection), each with its anti-windup; a switch re-anchors
at the last setpoints. ``enabled`` false holds the beams where they are; true again re-anchors
on their positions. ``actuators_off_control`` (zones of all beams stacked) holds those zones at
their last setpoints and switches to the decouplers of the plant without them. A profile of the
wrong length is refused and counted; NaN bins are missing (zero error).
"""

import argparse
import sys
from typing import Any, Dict, FrozenSet, List, Optional, Tuple

from cd_control.nodes.beam_topics import BeamTopics
from cd_control.svd.constraints import CONSTRAINT_HANDLINGS
from cd_control.svd.controller import SvdController
from cd_control.svd.off_control import off_mask
from cd_core.lti_bank import SisoBank
from cd_core.model import load_model, ModelError
from cd_core.qp import PROJECTION_SOLVERS, QpError
from cd_core.ros.main import run_node
from cd_core.ros.params import (declare_specs, describe_specs, integer_list, ParameterSpecError,
                                ParamSpec, register_callbacks)
from cd_design.design import robust_stability_mu_peak
from cd_design.siso import imc_mode_bank, imc_parameters
from cd_design.stacked import stacked_design
from cd_design.svd import plant_svd, PlantSvd
import numpy as np
from rclpy.node import Node

__all__ = ['BeamControllerNode', 'PARAMETERS', 'main']

NODE_NAME = 'beam_svd_controller'

PARAMETERS = (
    ParamSpec('model', 'moisture_two_beams', 'Multi-beam model file or shipped name',
              read_only=True),
    ParamSpec('sample_time', 30.0, 'Controller sample time T', 's', minimum=0.0,
              exclusive_minimum=True, read_only=True),
    ParamSpec('lambda', 0.0, 'IMC closed-loop time constant of every controlled mode; 0 = '
              'the mu-optimal lambda of the start-up design', 's', minimum=0.0),
    ParamSpec('epsilon', 0.0, 'Modes with singular value <= epsilon (scaled plant) are not '
              'controlled', minimum=0.0),
    ParamSpec('allow_nonrobust', False, 'Accept a lambda whose sampled robust-stability mu '
              'is >= 1'),
    ParamSpec('constraint_handling', 'mode_space', 'Limits: mode_space (projection in the '
              'scaled modes) or clipping (Euclidean projection)',
              choices=CONSTRAINT_HANDLINGS),
    ParamSpec('enabled', True, 'False holds the beams where they are'),
    ParamSpec('actuators_off_control', [], 'Zones (0-based, all beams stacked) that hold and '
              'are left out of the decouplers', dynamic=True,
              validator=lambda value: integer_list(value, 'actuators_off_control')),
)


class BeamControllerNode(Node):
    """The multi-beam SVD controller node; ``**kwargs`` go to Node."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        values = declare_specs(self, PARAMETERS)
        try:
            self.model = load_model(values['model'])
            self._dynamics = self.model.common_dynamics()
            params = {'sample_time': values['sample_time'], 'epsilon': values['epsilon']}
            if values['lambda'] > 0:
                params['lambda'] = values['lambda']
            self.design, self.problem = stacked_design(self.model, params)
        except (ModelError, ValueError) as err:
            raise ParameterSpecError(f"model {values['model']}: {err}") from err
        # The mu-optimal lambda exists only when the start-up design searched for it.
        self._auto_lambda = None if values['lambda'] > 0 else self.design.lambda_s
        self._reduced: Tuple[Tuple[int, ...], Optional[PlantSvd]] = ((), None)
        reason = self._check(values)
        if reason:
            raise ParameterSpecError(reason)
        self._values = values
        svd, held = self._decoupling(values)
        self.controller = SvdController(
            svd.u, svd.v, self._bank(values), self._controlled(values),
            self.problem.scaled_limits(), sigma=svd.sigma,
            constraint_handling=values['constraint_handling'])
        self.controller.held = held
        self.controller.set_target(self.problem.output_scale * self.problem.target)
        self._reanchor = False
        register_callbacks(self, PARAMETERS, self._apply, self._check)
        self.samples = 0
        self._last: Dict[str, Any] = {}
        self.topics = BeamTopics(self, self.model, self._on_positions, self._on_profile)

    def _lambda_of(self, values: Dict[str, Any]) -> Optional[float]:
        return values['lambda'] if values['lambda'] > 0 else self._auto_lambda

    def _decoupling(self, values: Dict[str, Any]) -> Tuple[PlantSvd, np.ndarray]:
        """Return (SVD, held mask): the decouplers of the plant without the zones off control."""
        held = off_mask(values['actuators_off_control'], self.model.n_zones)
        if not np.any(held):
            return self.problem.svd, held
        key = tuple(np.flatnonzero(held))
        if self._reduced[0] != key:  # one SVD per set of zones, not per parameter event
            self._reduced = (key, plant_svd(self.problem.scaled_gain * ~held[None, :]))
        return self._reduced[1], held

    def _controlled(self, values: Dict[str, Any]) -> np.ndarray:
        return self._decoupling(values)[0].controlled(values['epsilon'])

    def _bank(self, values: Dict[str, Any]) -> SisoBank:
        theta_s, tau_s = self._dynamics
        params = imc_parameters('pi', self._lambda_of(values), theta_s, tau_s)
        return imc_mode_bank(params, self._decoupling(values)[0].sigma, self._controlled(values),
                             values['sample_time'])

    def _check(self, values: Dict[str, Any]) -> Optional[str]:
        """Return why a merged parameter set cannot run, or None."""
        lambda_s = self._lambda_of(values)
        if lambda_s is None:
            return ('lambda 0 (mu-optimal) is only known when the node started with lambda 0; '
                    'give lambda in s')
        try:
            self._decoupling(values)
        except ValueError as err:
            return f'actuators_off_control: {err}'
        if not np.any(self._controlled(values)):
            return (f"epsilon {values['epsilon']:g} leaves no mode controlled (sigma_max "
                    f'{float(self.design.sigma[0]):.4g})')
        theta_s, tau_s = self._dynamics
        mu = robust_stability_mu_peak(lambda_s, theta_s, tau_s, self.design.weights, 'pi',
                                      sample_time_s=values['sample_time'])
        if not mu < 1.0 and not values['allow_nonrobust']:  # NaN is not < 1 either
            return (f'lambda {lambda_s:g} s is not robustly stable on the sampled loop (T = '
                    f"{values['sample_time']:g} s): mu = {mu:.3g} >= 1 (eq. 35); set "
                    'allow_nonrobust to force it')
        return None

    def _apply(self, values: Dict[str, Any], changed: FrozenSet[str]) -> None:
        """Apply an accepted parameter set in one step (each change bumpless)."""
        old, self._values = self._values, values
        if 'actuators_off_control' in changed:
            self._switch_off_control(values)
        elif {'lambda', 'epsilon'} & changed:
            self.controller.set_modes(self._bank(values), self._controlled(values))
            if self.controller.started:
                # Re-anchor every mode at the last setpoints: under an active limit the modes
                # switched off stop pushing, which would otherwise move the projection at once.
                self.controller.start(self.controller.setpoints)
        if 'constraint_handling' in changed:
            self.controller.set_constraint_handling(values['constraint_handling'])
        if values['enabled'] and not old['enabled']:
            self._reanchor = True  # on the positions of the next sample

    def _switch_off_control(self, values: Dict[str, Any]) -> None:
        """
        Switch to the decouplers without the off zones, bumplessly (checked in _check).

        The off zones hold at their last setpoints (the beams realize them: no stuck-zone
        detection here, unlike svd_controller).
        """
        svd, held = self._decoupling(values)
        self.controller.set_decoupling(svd.u, svd.v, self._bank(values),
                                       self._controlled(values), held, sigma=svd.sigma)

    def _on_positions(self, stacked: np.ndarray) -> None:
        if not self.controller.started:
            self.controller.start(self.problem.input_scale * stacked)

    def _on_profile(self, profile: np.ndarray) -> None:
        if not self.controller.started:
            return
        if not self._values['enabled']:
            self._publish(self.controller.hold('disabled'), profile)
            return
        if self._reanchor:
            self.controller.start(self.problem.input_scale * self.topics.stacked_positions())
            self._reanchor = False
        try:
            step = self.controller.update(self.problem.output_scale * profile)
        except QpError as err:  # the projection was not solved: hold, say why, count it
            self.topics.rejections.reject(f'limits projection: {err}')
            step = self.controller.hold(f'limits projection: {err}')
        self._publish(step, profile)

    def _publish(self, step: Any, profile: np.ndarray) -> None:
        setpoints = step.setpoints / self.problem.input_scale
        figures = self.topics.publish_setpoints(setpoints, self.problem.limits, profile)
        self.samples += 1
        self._last = {'held': step.held, 'reason': step.reason, **figures}
        self.topics.publish_status(self.status())

    def status(self) -> Dict[str, Any]:
        """Return what ``beam_svd_controller/status`` publishes."""
        return {'samples': self.samples, 'model': self.model.name,
                'lambda_s': self._lambda_of(self._values), 'epsilon': self._values['epsilon'],
                'modes_controlled': int(np.count_nonzero(self.controller.controlled)),
                'constraint_handling': self._values['constraint_handling'],
                'enabled': self._values['enabled'], 'started': self.controller.started,
                'zones_off_control': [int(z) for z in self._values['actuators_off_control']],
                'rejected_inputs': self.topics.rejections.count, **self._last}


def _parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog=NODE_NAME, formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The SVD controller of a multi-beam model (beam_svd_controller). '
                    'Parameters (--ros-args -p name:=value or --params-file):\n'
                    + describe_specs(PARAMETERS))


def main(args: Optional[List[str]] = None) -> int:
    """Run the beam_svd_controller node until SIGINT or SIGTERM; 2 for bad parameters."""
    return run_node(NODE_NAME, _parser(), lambda options: BeamControllerNode(),
                    (ParameterSpecError,), args, qp_solvers=PROJECTION_SOLVERS)


if __name__ == '__main__':
    sys.exit(main())
