"""
plant_sim on a multi-beam model: realtime, --managed, /diagnostics, parameters that do not apply.

Reference: the contract of plant_sim in docs/interfaces.md (one executable for every model;
``mode: realtime`` advances on a timer of sample_time / time_scale wall seconds; the
``actuator_*`` limits apply to single-beam machines only and are refused, naming themselves,
for a multi-beam model, whose file gives each beam's limits) and moisture_two_beams (0..100 %:
the start positions default to mid-range, 50 %).
"""

import json

from cd_core.ros import codec
from cd_core.ros.lifecycle import LifecycleDriver
from cd_core.ros.params import ParameterSpecError
from cd_core.ros.qos import DATA_QOS
from cd_plant_sim.managed import ManagedPlantSimNode
from cd_plant_sim.node import PlantSimNode
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray, String

pytestmark = pytest.mark.ros

TWO_BEAMS = Parameter('model', value='moisture_two_beams')


def test_realtime_mode_runs_a_multi_beam_model_on_a_timer(harness):
    """realtime, time_scale 300 (0.1 s a sample): samples come without any setpoints."""
    plant = harness.add(PlantSimNode(context=harness.context, parameter_overrides=[
        TWO_BEAMS, Parameter('sample_time', value=30.0), Parameter('mode', value='realtime'),
        Parameter('time_scale', value=300.0)]))
    statuses = harness.collect(String, 'plant_sim/status', DATA_QOS)
    hoods = harness.collect(Float64MultiArray, 'actuator_positions/hood_dampers', DATA_QOS)
    harness.spin_until(lambda: len(statuses) >= 3 and hoods, timeout_s=30.0)
    steps = [json.loads(s.data)['step'] for s in statuses]
    assert steps == sorted(steps) and steps[-1] >= 2
    assert json.loads(statuses[-1].data)['mode'] == 'realtime'
    np.testing.assert_array_equal(codec.from_msg(hoods[-1]), np.full(14, 50.0))
    assert plant.status()['held_steps'] == 0  # realtime holds without counting a timeout


def test_diagnostics_of_a_multi_beam_plant(harness):
    """The plant publishes 'plant_sim: simulation' with the model as hardware id."""
    arrays = harness.collect(DiagnosticArray, '/diagnostics', 10)
    harness.add(PlantSimNode(context=harness.context, parameter_overrides=[TWO_BEAMS]))
    harness.spin_until(lambda: any(s.name == 'plant_sim: simulation'
                                   for a in arrays for s in a.status), timeout_s=30.0)
    status = next(s for a in arrays for s in a.status if s.name == 'plant_sim: simulation')
    assert status.hardware_id == 'moisture_two_beams'
    assert {'mode', 'step', 'held_steps', 'rejected_setpoints'} <= {kv.key for kv in
                                                                    status.values}


def test_single_beam_limits_are_refused_for_a_multi_beam_model(harness):
    """At start (ParameterSpecError) and live (refused, nothing changes), naming the parameter."""
    with pytest.raises(ParameterSpecError, match='actuator_max does not apply to the '
                                                 'multi-beam model moisture_two_beams'):
        PlantSimNode(context=harness.context, parameter_overrides=[
            TWO_BEAMS, Parameter('actuator_max', value=80.0)])
    plant = harness.add(PlantSimNode(context=harness.context, parameter_overrides=[TWO_BEAMS]))
    sim = plant.sim
    (result,) = plant.set_parameters([Parameter('actuator_max_bending', value=1.0)])
    assert not result.successful and 'actuator_max_bending does not apply' in result.reason
    assert plant.sim is sim and plant.get_parameter('actuator_max_bending').value == np.inf
    (result,) = plant.set_parameters([Parameter('disturbance_file', value='/no/such.npy')])
    assert not result.successful and 'step_profile only' in result.reason


def test_managed_multi_beam_plant_simulates_only_once_active(harness):
    """--managed: no sample before activation; configured and activated, it runs in realtime."""
    plant = harness.add(ManagedPlantSimNode(context=harness.context, parameter_overrides=[
        TWO_BEAMS, Parameter('mode', value='realtime'), Parameter('time_scale', value=300.0)]))
    profiles = harness.collect(Float64MultiArray, 'profile/moisture', DATA_QOS)
    assert plant.lifecycle == 'unconfigured' and plant.sim.step_index == 0
    driver = LifecycleDriver(harness.probe, ['plant_sim'], response_timeout_s=5.0)
    harness.spin_until(lambda: driver.done or driver.failure is not None, timeout_s=30.0)
    assert driver.failure is None and plant.lifecycle == 'active'
    harness.spin_until(lambda: plant.sim.step_index >= 2 and len(profiles) >= 2, timeout_s=30.0)
    assert plant.status()['lifecycle'] == 'active'
