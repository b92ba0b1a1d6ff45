"""
The ``beam_plant_sim`` node: a multi-beam machine in lockstep, one topic per beam and property.

A thin wrapper around :class:`cd_plant_sim.beam_plant.BeamPlant` for a multi-beam model file
(:mod:`cd_core.model`). Subscribes ``actuator_setpoints/<beam>`` (Float64MultiArray, the beam's
zones); publishes ``actuator_positions/<beam>`` and ``profile/<measurement>`` (the bins of one
property) and ``beam_plant_sim/status`` (JSON). Lockstep: the first sample is published once
every profile topic has a subscriber; after that the plant advances one sample when a setpoint
of every beam has arrived, then publishes the positions of every beam before the profiles.
While the answer is overdue it sends the positions again every ``RESEND_POSITIONS_S`` (as
plant_sim does): a controller whose positions subscription matched after a sample went out
waits for them before it answers, and would otherwise stall the lockstep. After
``lockstep_timeout`` wall seconds (0 = wait forever; live) without a complete set, it advances
anyway, as plant_sim does: the beams whose setpoints came are applied, the others hold their
positions, and each held beam is counted (``held_steps`` per beam in the status). A setpoint of
the wrong length or with NaN/Inf is refused and counted; the plant keeps waiting.
"""

import argparse
import json
import sys
import time
from typing import Any, Dict, FrozenSet, List, Optional

from cd_core import codec
from cd_core.model import load_model, ModelError, zone_positions
from cd_core.qos import DATA_QOS
from cd_core.ros_main import run_node
from cd_core.ros_params import (declare_specs, describe_specs, ParameterSpecError, ParamSpec,
                                register_callbacks, RejectionCounter)
from cd_plant_sim.beam_plant import BeamPlant
from cd_plant_sim.lockstep import (LOCKSTEP_TIMEOUT, LockstepTimeout, RESEND_POSITIONS_S,
                                   START_POLL_S)
import numpy as np
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, String

__all__ = ['BeamPlantNode', 'PARAMETERS', 'main', 'read_values']

NODE_NAME = 'beam_plant_sim'

PARAMETERS = (
    ParamSpec('model', 'moisture_two_beams', 'Multi-beam model file or shipped name',
              read_only=True),
    ParamSpec('sample_time', 30.0, 'Sample time T', 's', minimum=0.0, exclusive_minimum=True,
              read_only=True),
    ParamSpec('disturbance_file', '', 'Output disturbance d, all measurements stacked (.npy '
              'or text); empty = none', read_only=True),
    ParamSpec('positions_file', '', 'Actuator positions at the start, all beams stacked; '
              'empty = mid-range', read_only=True),
    ParamSpec('noise_std', 0.0, 'Standard deviation of the measurement noise per bin',
              'measurement units', minimum=0.0, read_only=True),
    ParamSpec('seed', 0, 'Seed of the noise', minimum=0, read_only=True),
    LOCKSTEP_TIMEOUT,
)


def read_values(path: str, size: int, what: str) -> np.ndarray:
    """Return ``size`` finite values from a .npy or text file; ParameterSpecError if not."""
    try:
        values = (np.load(path, allow_pickle=False) if path.endswith('.npy')
                  else np.loadtxt(path, delimiter=',' if path.endswith('.csv') else None))
    except (OSError, ValueError) as err:
        raise ParameterSpecError(f'{what} {path}: {err}') from err
    values = np.asarray(values, dtype=float).ravel()
    if values.size != size or not np.all(np.isfinite(values)):
        raise ParameterSpecError(f'{what} {path}: needs {size} finite values, has '
                                 f'{values.size}')
    return values


class BeamPlantNode(Node):
    """The multi-beam plant node (name ``beam_plant_sim``); ``**kwargs`` go to Node."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        values = declare_specs(self, PARAMETERS)
        try:
            model = load_model(values['model'])
        except ModelError as err:
            raise ParameterSpecError(f"model {values['model']}: {err}") from err
        disturbance = (read_values(values['disturbance_file'], model.n_bins, 'disturbance_file')
                       if values['disturbance_file'] else np.zeros(model.n_bins))
        positions = zone_positions(model, read_values(
            values['positions_file'], model.n_zones, 'positions_file')
            if values['positions_file'] else None)
        self.model = model
        self.plant = BeamPlant(model, values['sample_time'], disturbance, positions,
                               values['noise_std'], values['seed'])
        self._rejections = RejectionCounter(self.get_logger(), 'setpoint')
        self._slices = dict(zip((b.name for b in model.beams), model.beam_slices()))
        self._pending: Dict[str, np.ndarray] = {}
        self.held_steps = dict.fromkeys(self._slices, 0)
        self._positions_pubs = {b.name: self.create_publisher(
            Float64MultiArray, f'actuator_positions/{b.name}', DATA_QOS) for b in model.beams}
        self._profile_pubs = {m.name: self.create_publisher(
            Float64MultiArray, f'profile/{m.name}', DATA_QOS) for m in model.measurements}
        self._status_pub = self.create_publisher(String, f'{node_name}/status', DATA_QOS)
        for beam in model.beams:
            self.create_subscription(Float64MultiArray, f'actuator_setpoints/{beam.name}',
                                     lambda msg, name=beam.name: self._on_setpoints(name, msg),
                                     DATA_QOS)
        self._started = False
        self._published_at = time.monotonic()
        self._timeout = LockstepTimeout(self, self._on_timeout)
        self._timeout.configure(values['lockstep_timeout'], running=False)
        register_callbacks(self, PARAMETERS, self._apply)
        self._start_timer = self.create_timer(START_POLL_S, self._start_when_heard)
        self.create_timer(RESEND_POSITIONS_S, self._on_resend)

    def _apply(self, values: Dict[str, Any], changed: FrozenSet[str]) -> None:
        """Apply an accepted set (checked by the specs): only lockstep_timeout is live."""
        if LOCKSTEP_TIMEOUT.name in changed:
            self._timeout.configure(values[LOCKSTEP_TIMEOUT.name], running=self._started)

    def _start_when_heard(self) -> None:
        if all(p.get_subscription_count() > 0 for p in self._profile_pubs.values()):
            self.destroy_timer(self._start_timer)
            self._started = True
            self._publish()

    def _on_resend(self) -> None:
        """Send every beam's positions again while the answer to a sample is overdue."""
        if (self._started and len(self._pending) < len(self._slices)
                and time.monotonic() - self._published_at >= RESEND_POSITIONS_S):
            self._publish_positions()

    def _publish_positions(self) -> None:
        positions = self.plant.positions
        for name, part in self._slices.items():
            self._positions_pubs[name].publish(codec.to_msg(positions[part], 'actuator'))

    def _on_setpoints(self, beam: str, msg: Float64MultiArray) -> None:
        try:
            values = codec.finite_or_raise(codec.from_msg(
                msg, (self._slices[beam].stop - self._slices[beam].start,),
                what=f'actuator_setpoints/{beam}'), f'actuator_setpoints/{beam}')
        except codec.CodecError as err:
            self._rejections.reject(str(err))
            return
        self._pending[beam] = values
        if self._started and len(self._pending) == len(self._slices):
            self._advance()

    def _on_timeout(self) -> None:
        """Advance without a complete set: the beams that answered move, the others hold."""
        if not self._started:
            return
        missing = sorted(set(self._slices) - set(self._pending))
        for name in missing:
            self.held_steps[name] += 1
        names = ', '.join(missing)
        self.get_logger().warning(
            f'no setpoints of {names} within {self._timeout.timeout_s:g} s at step '
            f'{self.plant.samples}: holding them', throttle_duration_sec=10.0)
        self._advance()

    def _advance(self) -> None:
        """Step with the pending setpoints, each missing beam at its positions; publish."""
        setpoints = self.plant.positions.copy()
        for name, values in self._pending.items():
            setpoints[self._slices[name]] = values
        self._pending = {}
        self.plant.step(setpoints)
        self._publish()

    def _publish(self) -> None:
        self._publish_positions()
        profile = self.plant.profile()
        self._published_at = time.monotonic()
        self._timeout.restart()  # the countdown of this sample starts now
        for meas, part in zip(self.model.measurements, self.model.measurement_slices()):
            self._profile_pubs[meas.name].publish(codec.to_msg(profile[part], 'sensor'))
        self._status_pub.publish(String(data=json.dumps(self.status())))

    def status(self) -> Dict[str, Any]:
        """Return what ``beam_plant_sim/status`` publishes."""
        return {'step': self.plant.samples, 'model': self.model.name,
                'waiting_for': sorted(set(self._slices) - set(self._pending)),
                'rejected_setpoints': self._rejections.count,
                'held_steps': dict(self.held_steps)}


def _parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog=NODE_NAME, formatter_class=argparse.RawDescriptionHelpFormatter,
        description='A multi-beam CD machine in lockstep (beam_plant_sim). Parameters '
                    '(--ros-args -p name:=value or --params-file):\n'
                    + describe_specs(PARAMETERS))


def main(args: Optional[List[str]] = None) -> int:
    """Run the beam_plant_sim node until SIGINT or SIGTERM; 2 for bad parameters or files."""
    return run_node(NODE_NAME, _parser(), lambda options: BeamPlantNode(),
                    (ParameterSpecError, ModelError), args)


if __name__ == '__main__':
    sys.exit(main())
