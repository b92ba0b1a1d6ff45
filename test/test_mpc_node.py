"""
The mpc_controller node in the loop: design topics, limits, no NaN.

References: the limits as set (no setpoint beyond them), the move limit as the largest jump
(also when zones are taken off mid-run), the open-loop 2-sigma of the streak (0.2801 lbs,
from the streak formula in reference_values) that the loop must reduce.
"""

from cd_control.nodes.mpc_controller import MpcControllerNode
from cd_core.limits import bending
from cd_core.ros import codec
from cd_design.node import DesignNode
from cd_plant_sim.node import DATA_QOS, PlantSimNode
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_msgs.msg import Float64MultiArray, String

from reference_values import streak_open_loop_two_sigma  # noqa: I100 - test folder helpers
from ros_harness import json_of, RosHarness

pytestmark = pytest.mark.ros
LIMITS = {'actuator_min': -0.5, 'actuator_max': 0.5, 'max_move': 0.05, 'max_bending': 0.1,
          'max_bend1': 0.15}


def test_mpc_node_closes_the_loop_inside_every_limit():
    """The MPC answers every profile; setpoints stay inside; off zones mid-run hold."""
    world = RosHarness()
    try:
        world.add(DesignNode(context=world.context))
        mpc = world.add(MpcControllerNode(context=world.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in LIMITS.items()]))
        plant = world.add(PlantSimNode(context=world.context))
        status = world.collect(String, 'controller/status', DATA_QOS)
        setpoints = world.collect(Float64MultiArray, 'actuator_setpoints', DATA_QOS)
        client = AsyncParameterClient(world.probe, 'mpc_controller')
        assert client.wait_for_services(timeout_sec=10.0)
        world.spin_until(lambda: plant.sim.step_index >= 30)
        switch = len(setpoints)
        result = world.spin_for(client.set_parameters(
            [Parameter('actuators_off_control', value=[12, 57])])).results[0]
        assert result.successful, result.reason
        bad = world.spin_for(client.set_parameters(
            [Parameter('actuators_off_control', value=[200])])).results[0]
        assert not bad.successful and 'outside' in bad.reason
        world.spin_until(lambda: plant.sim.step_index >= 90)
        u = np.array([codec.from_msg(m, expected_shape=130) for m in setpoints])
        assert np.all(np.isfinite(u))
        tol = 1e-8
        assert np.all(np.abs(u) <= 0.5 + tol)
        assert np.max(np.abs(np.diff(u, axis=0))) <= 0.05 + tol
        assert np.max(np.abs(np.diff(u, axis=1))) <= 0.15 + tol
        assert max(np.max(np.abs(bending(x))) for x in u) <= 0.1 + tol
        held = u[switch + 2:, [12, 57]]  # messages in flight: from two samples after the set
        np.testing.assert_array_equal(held, np.broadcast_to(held[0], held.shape))
        last = json_of(status[-1])
        assert last['state'] == 'running' and last['off_control'] == [12, 57]
        assert last['profile_2sigma'] < 0.5 * streak_open_loop_two_sigma()
        assert mpc.mpc is not None
    finally:
        world.close()


def test_mpc_node_counts_garbage_and_runs_on():
    """Wrong-length and all-NaN profiles, NaN positions are counted; the loop runs on, no NaN."""
    world = RosHarness()
    try:
        world.add(DesignNode(context=world.context))
        world.add(MpcControllerNode(context=world.context))
        plant = world.add(PlantSimNode(context=world.context))
        status = world.collect(String, 'controller/status', DATA_QOS)
        setpoints = world.collect(Float64MultiArray, 'actuator_setpoints', DATA_QOS)
        world.spin_until(lambda: plant.sim.step_index >= 5)
        profile = world.probe.create_publisher(Float64MultiArray, 'profile', DATA_QOS)
        positions = world.probe.create_publisher(Float64MultiArray, 'actuator_positions',
                                                 DATA_QOS)
        profile.publish(codec.to_msg(np.zeros(649)))
        positions.publish(codec.to_msg(np.full(130, np.nan)))
        world.spin_until(lambda: status and json_of(status[-1])['rejected_inputs'] >= 2)
        profile.publish(codec.to_msg(np.full(650, np.nan)))  # held, counted when answered
        world.spin_until(lambda: json_of(status[-1])['rejected_inputs'] >= 3)
        nan_reason = json_of(status[-1])['last_rejection']
        world.spin_until(lambda: plant.sim.step_index >= 40)
        u = np.array([codec.from_msg(m, expected_shape=130) for m in setpoints])
        assert np.all(np.isfinite(u))
        last = json_of(status[-1])
        assert last['state'] == 'running' and last['rejected_inputs'] == 3
        assert nan_reason.startswith('profile: 650 of 650 values NaN/Inf'), nan_reason
        assert plant.rejected_setpoints == 0
    finally:
        world.close()
