"""
Zones taken off control by a parameter set mid-run (issue 13, items 3 and 6), through ROS.

The loop of test_loop_node (design, svd_controller with a move limit, plant_sim in lockstep):
``actuators_off_control`` set to [12, 57] at sample 30 redesigns the decoupling without those
columns; the reference for "no jump" is the move limit itself, for the held zones their value
at the switch, for the mode count the number of singular values of P_CD[:, on] above epsilon
(np.linalg.svd of the column subset, computed here).
"""

from cd_core.ros import codec
from cd_core.ros.qos import DATA_QOS
import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray

from ros_harness import closed_loop, json_of, set_param  # noqa: I100 - the test folder's

pytestmark = pytest.mark.ros
MAX_MOVE = 0.05


@pytest.fixture
def loop():
    """Yield a harness running design, svd_controller (with a move limit) and plant_sim."""
    world = closed_loop(controller_params={'max_move': MAX_MOVE})
    yield world
    world.close()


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
    held = u[switch + 2:, [12, 57]]  # messages in flight: from two samples after the set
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


def make_loop(controller_params, plant_params):
    """Return a harness with design, svd_controller and plant_sim with the given overrides."""
    return closed_loop(controller_params=controller_params, plant_params=plant_params,
                       client=False)


def test_zone_sticking_mid_run_is_found_and_taken_off():
    """Zone 60 sticks at sample 10: reported, taken off (auto_off_control), no jump, no NaN."""
    world = make_loop({'max_move': MAX_MOVE, 'auto_off_control': True, 'stuck_tolerance': 1e-4},
                      {'stuck_zones': [60], 'faults_from_step': 10})
    try:
        world.spin_until(lambda: world.plant.sim.step_index >= 90)
        status = json_of(world.status[-1])
        assert status['off_control'] == [60] and status['state'] == 'running'
        u = np.array([codec.from_msg(m, expected_shape=130) for m in world.setpoints])
        assert np.all(np.isfinite(u))
        assert np.max(np.abs(np.diff(u, axis=0))) <= MAX_MOVE + 1e-12
        stuck_at = world.plant.sim.actuator_positions[60]
        np.testing.assert_array_equal(u[-20:, 60], stuck_at)  # it holds where it stuck
        assert status['profile_2sigma'] < 0.03
    finally:
        world.close()


def test_scanner_measurement_publishes_raw_scans_and_the_estimate():
    """measurement: scanner: scanner/raw is 3 x 650 zigzag; the loop runs on the estimate."""
    world = make_loop({'max_move': MAX_MOVE}, {'measurement': 'scanner'})
    try:
        raw = world.collect(Float64MultiArray, 'scanner/raw', DATA_QOS)
        world.spin_until(lambda: world.plant.sim.step_index >= 60 and len(raw) >= 2)
        scans = [codec.from_msg(m, expected_shape=(3, 650)) for m in raw[-2:]]
        lanes = [s[1] for s in scans]
        assert {tuple(lanes[0][:2]), tuple(lanes[1][:2])} == {(0.0, 1.0), (649.0, 648.0)}
        status = json_of(world.status[-1])
        assert status['state'] == 'running'
        assert status['profile_2sigma'] < 0.05  # from 0.28 open loop
    finally:
        world.close()


def test_profile_cleanup_before_the_controller(loop):
    """Edge trim with reflection padding and spike removal run live; bad settings refused."""
    loop.spin_until(lambda: loop.plant.sim.step_index >= 3)
    refused = set_param(loop, 'cleanup_trim', 400)
    assert not refused.successful and 'too few' in refused.reason
    for name, value in (('cleanup_trim', 3), ('cleanup_edge_padding', 'reflection'),
                        ('cleanup_spike_window', 7), ('cleanup_missing', 'fill')):
        assert set_param(loop, name, value).successful
    loop.spin_until(lambda: loop.plant.sim.step_index >= 150)
    status = json_of(loop.status[-1])
    assert status['state'] == 'running' and status['rejected_profiles'] == 0
    # The streak is in the middle: trimming 3 edge lanes costs little (best 0.01045, as
    # reference_values.streak_best_two_sigma derives).
    assert status['profile_2sigma'] < 0.012
