"""
The ``mpc_controller`` node: the CD-MPC of :mod:`cd_control.mpc.controller` for every model.

A drop-in for ``svd_controller`` to measure against (run one or the other). A single-beam model
(a file without ``beams:``) keeps svd_controller's topics: it subscribes ``profile``,
``actuator_positions`` and the latched design topics (or reads ``design_file``), publishes
``actuator_setpoints``, ``controller/status`` (JSON) and ``profile_2sigma``; the prediction
model is the design's own P_CD = U diag(sigma) V^T with the model's dead time and time
constant. A multi-beam model file uses ``profile/<measurement>``,
``actuator_positions/<beam>`` and ``actuator_setpoints/<beam>``
(:class:`cd_control.nodes.beam_topics.BeamTopics`), its status on
``mpc_controller/status``; the prediction model is the model file's stacked G and limits.
When the pairs differ in dead time the node applies svd_controller's compensation
(:mod:`cd_control.svd.dead_time`): each beam's commands wait k_b samples before they are
published and each measurement's profile k_m samples before the MPC acts on it, so every pair
is the MPC's p_0(s); a model that cannot be so compensated at ``sample_time`` is refused at
start. The range, move and bend limits hold for the published vectors as for the commands
(each published vector is a past command, consecutive ones are consecutive commands). The
positions of a delayed beam answer a command k_b samples old, so the MPC advances its model of
such a beam with its own commands (the plant's cut of them shows in the disturbance estimate);
a beam without delay advances with its positions.
Both publish ``/diagnostics``. Each profile is answered once the positions of the same sample
have come, so the model advances with what the actuators really did. Zones in
``actuators_off_control`` (stacked over the beams) get no move. Weights, horizon and solver are
read-only (the QP is set up once); ``enabled`` and ``actuators_off_control`` are live, every
accepted change logged at INFO (old -> new). A parameter that does not apply to the model (the
limit parameters and ``design_file`` on a multi-beam model, whose limits are in its file) is
refused at start, naming it, as is a ``qp_solver`` that is not installed. A profile with more
than a quarter of its values NaN or Inf (the MPC's ``max_missing_fraction``: it holds the
actuators) is counted in ``rejected_inputs`` and warned about, throttled.
"""

import argparse
from dataclasses import replace
import json
import math
import sys
from typing import Any, Dict, FrozenSet, Optional

from cd_control.mpc.controller import DEFAULT_MOVE_WEIGHT, model_mpc, MpcConfig, single_beam_limits
from cd_control.nodes.beam_topics import BeamTopics
from cd_control.nodes.design_receiver import checked_summary, DesignParts, read_design_file
from cd_control.svd.dead_time import DeadTimeCompensation
from cd_control.svd.design_input import ControllerDesign, DesignRejected
from cd_control.svd.off_control import off_mask
from cd_core.health import controller_health
from cd_core.metrics import two_sigma
from cd_core.model import load_model, ModelError
from cd_core.model_file import has_beams
from cd_core.qp import QP_SOLVERS, QpSolverMissing, require_qp_solvers
from cd_core.ros import codec
from cd_core.ros.diagnostics import NodeDiagnostics
from cd_core.ros.main import run_node
from cd_core.ros.params import (actuator_limit_specs, declare_specs, describe_specs, integer_list,
                                log_retune, ParameterSpecError, ParamSpec, register_callbacks,
                                RejectionCounter, SETPOINT_LIMITS)
from cd_core.ros.qos import DATA_QOS
from cd_design.stacked import stacked_problem
from cd_design.svd import PlantSvd
import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64, Float64MultiArray, String

__all__ = ['MpcControllerNode', 'PARAMETERS', 'main']

NODE_NAME = 'mpc_controller'

PARAMETERS = (
    ParamSpec('model', 'paper_machine', 'Model YAML path or shipped model name (single- or '
              'multi-beam)', read_only=True),
    ParamSpec('sample_time', 20.0, 'Controller sample time T', 's', minimum=0.0,
              exclusive_minimum=True, read_only=True),
    ParamSpec('design_file', '', 'design.npz or its folder; empty = the latched design topics '
              '(single-beam models)', read_only=True),
    ParamSpec('horizon', 8, 'Prediction samples after the dead time (Hp)', minimum=1,
              maximum=1000, read_only=True),
    ParamSpec('move_weight', DEFAULT_MOVE_WEIGHT, 'Move weight r relative to s2 sigma_max^2 of '
              'the scaled plant', minimum=0.0, read_only=True),
    ParamSpec('picketing_weight', 0.0, 'Weight of the second differences inside each beam, '
              'relative to s1 (as predict --picketing)', minimum=0.0, read_only=True),
    ParamSpec('mean_free', False, 'Weigh each profile about its mean (the 2-sigma), leaving '
              'the mean to the MD controls', read_only=True),
    ParamSpec('qp_solver', 'daqp', 'QP solver', choices=QP_SOLVERS, read_only=True),
    ParamSpec('enabled', True, 'False holds the actuators where they are'),
    ParamSpec('actuators_off_control', [], 'Zones (0-based, all beams stacked) that get no '
              'move', dynamic=True,
              validator=lambda value: integer_list(value, 'actuators_off_control')),
) + actuator_limit_specs(SETPOINT_LIMITS, 'actuator setpoint', note='single-beam',
                         read_only=True)
_DEFAULTS = {s.name: s.default for s in PARAMETERS}


class MpcControllerNode(Node):
    """The CD-MPC node (name ``mpc_controller``) for any model; ``**kwargs`` go to Node."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._values = declare_specs(self, PARAMETERS)
        v = self._values
        try:
            self.model = load_model(v['model'])
            # The topics follow the file, as plant_sim's and svd_controller's do: a file with
            # beams: (even one beam) gets the beam topics and predicts with its own G.
            self.multi_beam = has_beams(v['model'])
            self.problem = stacked_problem(self.model)
            self._config = MpcConfig(horizon=v['horizon'], move_weight=v['move_weight'],
                                     picketing_weight=v['picketing_weight'],
                                     mean_free=v['mean_free'], solver=v['qp_solver'])
            self._config.validate()
            require_qp_solvers((self._config.solver,))
            if self.multi_beam:
                refused = [k for k in SETPOINT_LIMITS + ('design_file',)
                           if v[k] != _DEFAULTS[k]]
                if refused:
                    raise ValueError(', '.join(refused) + ': not for a multi-beam model (its '
                                     'limits are in the model file, its G is the file G)')
                self.limits = self.model.limits()
            else:
                self.limits = single_beam_limits(v, self.model.n_zones)
            off_mask(v['actuators_off_control'], self.model.n_zones)
        except (ModelError, ValueError, QpSolverMissing) as err:
            raise ParameterSpecError(f"mpc_controller ({v['model']}): {err}") from err
        try:
            #: The delays that make every pair p_0(s) (cd_control.svd.dead_time).
            self.compensation = DeadTimeCompensation.of(self.model, v['sample_time'])
        except ModelError as err:
            raise ParameterSpecError(
                f"mpc_controller ({v['model']}) at sample_time {v['sample_time']:g} s: its "
                f'pairs cannot be compensated to one p(s): {err}') from err
        delayed_beams = [k > 0 for k in self.compensation.delays[0]]
        #: Zones whose positions lag the MPC's commands (a delayed beam's).
        self._lagging = np.repeat(delayed_beams, [b.n_zones for b in self.model.beams])
        self.mpc: Any = None
        self._design_model: Any = None
        self.design_hash = ''
        self.state = 'no design yet'
        self.samples = 0
        self._positions: Optional[np.ndarray] = None
        self._pending: Optional[np.ndarray] = None
        self._last_2sigma = math.nan
        self._last: Dict[str, Any] = {}
        self.last_iterations = 0
        self.last_saturated = 0
        self._rejections = RejectionCounter(self.get_logger(), 'input')
        if self.multi_beam:
            self.topics: Optional[BeamTopics] = BeamTopics(self, self.model, self._on_stacked,
                                                           self._on_stacked_profile)
            self._rejections = self.topics.rejections
            self._build(self.problem, 'the model file')
        else:
            self.topics = None
            self._pub_setpoints = self.create_publisher(Float64MultiArray, 'actuator_setpoints',
                                                        DATA_QOS)
            self._pub_status = self.create_publisher(String, 'controller/status', DATA_QOS)
            self._pub_2sigma = self.create_publisher(Float64, 'profile_2sigma', DATA_QOS)
            self.create_subscription(Float64MultiArray, 'profile', self._on_profile, DATA_QOS)
            self.create_subscription(Float64MultiArray, 'actuator_positions',
                                     self._on_positions, DATA_QOS)
            self._design_parts = DesignParts(self, self._on_design_part,
                                             follow=not v['design_file'])
        register_callbacks(self, PARAMETERS, self._apply, self._check)
        self.diagnostics = NodeDiagnostics(self, 'control loop', self.status, controller_health,
                                           hardware_id=self.model.name)
        if not self.multi_beam and v['design_file']:
            self._take(self._load_file(v['design_file']))

    # -- parameters and design --------------------------------------------------------------

    def _check(self, values: Dict[str, Any]) -> Optional[str]:
        try:
            off_mask(values['actuators_off_control'], self.model.n_zones)
        except ValueError as err:
            return f'actuators_off_control: {err}'
        return None

    def _apply(self, values: Dict[str, Any], changed: FrozenSet[str]) -> None:
        old, self._values = self._values, values
        log_retune(self.get_logger(), old, values, changed)
        if self.mpc is not None and 'actuators_off_control' in changed:
            self.mpc.held = off_mask(values['actuators_off_control'], self.model.n_zones)
        if 'enabled' in changed and values['enabled'] and self._positions is not None \
                and self.mpc is not None:
            self._start(self._positions)  # back on control: bumpless from where they are

    def _load_file(self, path: str) -> ControllerDesign:
        return read_design_file(
            path, lambda design: ControllerDesign.from_design(design, self._single_model()))

    def _single_model(self) -> Any:
        if self._design_model is None:
            from cd_core.model import load_model  # the design intake's single-beam model
            self._design_model = load_model(self._values['model'])
        return self._design_model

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
            self._take(ControllerDesign.from_arrays(u, v, sigma, None, summary,
                                                    self._single_model()))
        except DesignRejected as err:
            self._rejections.reject(str(err))

    def _take(self, design: ControllerDesign) -> None:
        """Predict with the design's P_CD (a 1 x 1 problem, uniformly scaled)."""
        gain = (design.u * design.sigma) @ design.v.T
        ratio = float(self.problem.output_scale[0] / self.problem.input_scale[0])
        problem = replace(self.problem, gain=gain,
                          svd=PlantSvd(design.u, design.sigma * ratio, design.v))
        self.design_hash = design.design_hash
        self._build(problem, f'design {self.design_hash[:12]}')

    def _start(self, positions: np.ndarray) -> None:
        """Start the MPC at the positions; the next k_b published vectors are them too."""
        self.mpc.start(positions)
        self.compensation.commands.fill(positions)

    def _build(self, problem: Any, source: str) -> None:
        """Build the MPC; continue from the last setpoints (or positions) if any."""
        previous = self.mpc.setpoints if self.mpc is not None else None
        try:
            mpc = model_mpc(self.model, self._values['sample_time'], self._config, self.limits,
                            problem)
        except (ModelError, ValueError) as err:
            raise DesignRejected(str(err)) from err
        mpc.held = off_mask(self._values['actuators_off_control'], self.model.n_zones)
        self.mpc = mpc
        start = previous if previous is not None else self._positions
        if previous is not None:
            self.mpc.start(previous)  # its commands in flight still go out
        elif start is not None:
            self._start(start)
        self.state = 'design received' if start is None else 'running'
        self.get_logger().info(f'MPC on {source}, Hp = {self._config.horizon}, solver '
                               f'{self._config.solver}')

    # -- data -------------------------------------------------------------------------------

    def _on_positions(self, msg: Float64MultiArray) -> None:
        try:
            positions = codec.finite_or_raise(codec.from_msg(
                msg, self.model.n_zones, what='actuator_positions'), 'actuator_positions')
        except codec.CodecError as err:
            self._rejections.reject(str(err))
            return
        self._on_stacked(positions)
        if self._pending is not None:
            profile, self._pending = self._pending, None
            self._control(profile)

    def _on_stacked(self, positions: np.ndarray) -> None:
        self._positions = positions
        if self.mpc is not None and self.mpc.setpoints is None:
            self._start(positions)

    def _on_profile(self, msg: Float64MultiArray) -> None:
        try:
            profile = codec.from_msg(msg, self.model.n_bins, what='profile')  # NaN: missing
        except codec.CodecError as err:
            self._rejections.reject(str(err))
            self._publish_status()
            return
        # No finite value has no 2-sigma (and np.std of nothing warns): NaN, published as such.
        self._last_2sigma = two_sigma(profile) if np.isfinite(profile).any() else math.nan
        if self._pending is not None:  # its positions never came: answer it now
            self._control(self._pending)
        self._pending = profile
        self._pub_2sigma.publish(Float64(data=self._last_2sigma))

    def _on_stacked_profile(self, profile: np.ndarray) -> None:
        assert self.topics is not None  # the multi-beam callback
        self._positions = self.topics.stacked_positions()
        self._control(profile)

    def _count_missing(self, profile: np.ndarray) -> None:
        """Count and warn (throttled) about a profile too incomplete for the MPC to act on."""
        if self.mpc is None:
            return  # no design yet: no profile is acted on
        fraction = self.mpc.max_missing_fraction
        missing = int(np.count_nonzero(~np.isfinite(profile)))
        if missing > fraction * profile.size:
            self._rejections.reject(f'profile: {missing} of {profile.size} values NaN/Inf '
                                    f'(more than {fraction:.0%} missing): the actuators hold')

    def _control(self, profile: np.ndarray) -> None:
        if self.mpc is None or self.mpc.setpoints is None:
            self._count_missing(profile)
            self.state = 'no design yet' if self.mpc is None else 'waiting for positions'
            self._publish_status()
            return
        acted = self.compensation.profiles.push(profile)  # every sample: time goes on
        self._count_missing(acted)
        setpoints: np.ndarray
        if not self._values['enabled']:
            # The actuators hold at once; the command line does not advance.
            self.state = 'disabled: holding the actuators'
            held = self._positions if self.multi_beam else self.mpc.setpoints
            setpoints = self.mpc.setpoints if held is None else held
        else:
            realized = self._positions
            if realized is not None and self._lagging.any():
                realized = np.where(self._lagging, self.mpc.setpoints, realized)
            step = self.mpc.update(acted, realized)
            self.last_iterations, self.last_saturated = step.iterations, step.saturated
            self.state = f'holding: {step.reason}' if step.held else 'running'
            setpoints = self.compensation.commands.push(step.setpoints)
        self.samples += 1
        if self.topics is not None:
            self._last = self.topics.publish_setpoints(setpoints, self.limits, profile)
        else:
            self._pub_setpoints.publish(codec.to_msg(setpoints, ('actuator',)))
        self._publish_status()

    def status(self) -> Dict[str, Any]:
        """Return the status that ``controller/status`` (``mpc_controller/status``) carries."""
        return {'state': self.state, 'controller': 'mpc', 'model': self.model.name,
                'samples': self.samples,
                'profile_2sigma': None if math.isnan(self._last_2sigma) else self._last_2sigma,
                'qp_solver': self._values['qp_solver'], 'qp_iterations': self.last_iterations,
                'saturated': self.last_saturated, 'horizon': self._values['horizon'],
                'mean_free': self._values['mean_free'], 'enabled': self._values['enabled'],
                'off_control': [int(z) for z in self._values['actuators_off_control']],
                'rejected_inputs': self._rejections.count,
                'last_rejection': self._rejections.last_reason,
                'design_hash': self.design_hash or None,
                'dead_time_compensation': self.compensation.summary(), **self._last}

    def _publish_status(self) -> None:
        if self.topics is not None:
            self.topics.publish_status(self.status())
        else:
            self._pub_status.publish(String(data=json.dumps(self.status())))


def _parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog=NODE_NAME, formatter_class=argparse.RawDescriptionHelpFormatter,
        description='The CD-MPC node for single- and multi-beam models (same topics and '
                    'design files as svd_controller). Parameters:\n' + describe_specs(PARAMETERS))


def main(args=None) -> int:
    """Run the mpc_controller node until SIGINT or SIGTERM; 2 for bad parameters or files."""
    return run_node(NODE_NAME, _parser(), lambda options: MpcControllerNode(),
                    (ParameterSpecError, ModelError, DesignRejected), args)


if __name__ == '__main__':
    sys.exit(main())
