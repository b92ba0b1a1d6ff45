"""
Zones taken off control by a parameter set mid-run (issue 13, items 3 and 6), through ROS.

The loop of test_loop_node (design, svd_controller with a move limit, plant_sim in lockstep):
``actuators_off_control`` set to [12, 57] at sample 30 redesigns the decoupling without those
columns; the reference for "no jump" is the move limit itself, for the held zones their value
at the switch, for the mode count the number of singular values of P_CD[:, on] above epsilon
(np.linalg.svd of the column subset, computed here).
"""

from cd_control.controller_node import SvdControllerNode
from cd_core import codec
from cd_design.node import DesignNode
from cd_plant_sim.node import DATA_QOS, PlantSimNode
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_msgs.msg import Float64MultiArray, String

from ros_harness import json_of, RosHarness  # noqa: I100 - the test folder's own helper

pytestmark = pytest.mark.ros
MAX_MOVE = 0.05


@pytest.fixture
def loop():
    """Yield a harness running design, svd_controller (with a move limit) and plant_sim."""
    world = RosHarness()
    world.design = world.add(DesignNode(context=world.context))
    world.controller = world.add(SvdControllerNode(
        context=world.context, parameter_overrides=[Parameter('max_move', value=MAX_MOVE)]))
    world.plant = world.add(PlantSimNode(context=world.context))
    world.status = world.collect(String, 'controller/status', DATA_QOS)
    world.setpoints = world.collect(Float64MultiArray, 'actuator_setpoints', DATA_QOS)
    world.client = AsyncParameterClient(world.probe, 'svd_controller')
    assert world.client.wait_for_services(timeout_sec=10.0)
    yield world
    world.close()


def set_param(world, name, value):
    """Set one svd_controller parameter through the parameter service; return the result."""
    return world.spin_for(world.client.set_parameters([Parameter(name, value=value)]))\
        .results[0]


def test_zones_off_control_mid_run_switch_without_a_jump(loop):
    """[12, 57] off at sample 30: they hold, the rest goes on, no move beyond max_move."""
    loop.spin_until(lambda: loop.plant.sim.step_index >= 30)
    switch = len(loop.setpoints)
    result = set_param(loop, 'actuators_off_control', [12, 57])
    assert result.successful, result.reason
    loop.spin_until(lambda: loop.plant.sim.step_index >= 120)
    u = np.array([codec.from_msg(m, expected_shape=130) for m in loop.setpoints])
    assert np.all(np.isfinite(u))
    assert np.max(np.abs(np.diff(u, axis=0))) <= MAX_MOVE + 1e-12
    held = u[switch + 1:, [12, 57]]
    np.testing.assert_array_equal(held, np.broadcast_to(held[0], held.shape))
    assert np.max(np.abs(u[-1] - u[switch])) > 0.01  # the others kept moving
    status = json_of(loop.status[-1])
    assert status['off_control'] == [12, 57] and status['state'] == 'running'
    gain = loop.controller.model.interaction_matrix()
    on = np.ones(130, dtype=bool)
    on[[12, 57]] = False
    expected = int(np.sum(np.linalg.svd(gain[:, on], compute_uv=False) > 0.12))
    assert status['modes_controlled'] == expected
    assert status['profile_2sigma'] < 0.03  # the streak is far from zones 12 and 57
    # Back on control: bumpless again.
    assert set_param(loop, 'actuators_off_control', []).successful
    loop.spin_until(lambda: loop.plant.sim.step_index >= 140)
    u = np.array([codec.from_msg(m, expected_shape=130) for m in loop.setpoints])
    assert np.max(np.abs(np.diff(u, axis=0))) <= MAX_MOVE + 1e-12
    assert json_of(loop.status[-1])['modes_controlled'] == 118


@pytest.mark.parametrize('bad, reason', [([130], 'outside'), ([3, 3], 'repeat'),
                                         ('twelve', 'list of integers'),
                                         ([1.5], 'list of integers')])
def test_bad_zone_lists_are_refused_with_the_reason(loop, bad, reason):
    """Out-of-range, repeated or non-integer zones are refused; the old value stays."""
    loop.spin_until(lambda: loop.plant.sim.step_index >= 3)
    result = set_param(loop, 'actuators_off_control', bad)
    assert not result.successful and reason in result.reason
    assert list(loop.controller.get_parameter('actuators_off_control').value) == []
