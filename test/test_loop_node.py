"""
The three nodes in one executor (issue 4, item 6): the loop closes, retuning, bad input.

plant_sim runs in lockstep, so the run advances exactly as fast as the controller answers.
Every test runs under both rclpy executors (issue 10, item 6): the single-threaded one, and the
multi-threaded one that bringup uses, where the three nodes' callbacks run in parallel.
"""

from cd_core.ros import codec
from cd_core.ros.qos import DATA_QOS, LATCHED_QOS
import numpy as np
import pytest
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from std_msgs.msg import Float64MultiArray

from ros_harness import closed_loop, json_of, set_param  # noqa: I100 - the test folder's

pytestmark = pytest.mark.ros
MAX_MOVE = 0.05  # mils per sample


@pytest.fixture(params=[SingleThreadedExecutor, MultiThreadedExecutor],
                ids=['single_threaded', 'multi_threaded'])
def loop(request):
    """Yield a harness running design, svd_controller (with a move limit) and plant_sim."""
    world = closed_loop(request.param, {'max_move': MAX_MOVE})
    yield world
    world.close()


def run_to(world, step):
    """Spin until plant_sim reached a step (a time-out, not a sleep: generous on a loaded CI)."""
    world.spin_until(lambda: world.plant.sim.step_index >= step, timeout_s=90.0)


def test_loop_closes_and_retunes(loop):
    """2-sigma falls to near best (5.2 %); lambda retunes live; bad lambdas are refused."""
    run_to(loop, 30)
    first = next(s for s in map(json_of, loop.status) if s['state'] == 'running')
    assert first['modes_controlled'] == 118
    assert first['lambda_s'] == pytest.approx(loop.design.design.lambda_s)
    result = set_param(loop, 'lambda', 600.0)
    assert result.successful, result.reason
    run_to(loop, 185)
    last = json_of(loop.status[-1])
    assert last['lambda_s'] == 600.0 and last['state'] == 'running'
    assert 0 < last['mu_rs'] < 1 and last['mu_rs_analysis'] == 'exact_lti_upper'
    assert last['profile_2sigma'] < 0.011  # 5.2 % above the best 0.01045 (reference_values)
    limit = loop.design.design.lambda_rs_limit_s
    for bad in (-1.0, float('nan'), 'fast', 0.9 * limit):
        outcome = set_param(loop, 'lambda', bad)
        assert not outcome.successful and outcome.reason, bad
    assert 'mu' in set_param(loop, 'lambda', 0.9 * limit).reason
    assert loop.controller.get_parameter('lambda').value == 600.0
    # allow_nonrobust lets an engineer force it, knowingly.
    assert set_param(loop, 'allow_nonrobust', True).successful
    assert set_param(loop, 'lambda', 0.9 * limit).successful


def test_epsilon_change_mid_run_moves_at_most_max_move(loop):
    """Epsilon 0.12 -> 0 -> 0.5 mid-run: no setpoint jump beyond max_move, never NaN."""
    run_to(loop, 20)
    assert set_param(loop, 'epsilon', 0.0).successful
    run_to(loop, 40)
    assert set_param(loop, 'epsilon', 0.5).successful
    run_to(loop, 60)
    assert json_of(loop.status[-1])['modes_controlled'] == int(
        np.sum(loop.design.design.sigma > 0.5))
    u = np.array([codec.from_msg(m, expected_shape=130) for m in loop.setpoints])
    assert np.all(np.isfinite(u))
    assert np.max(np.abs(np.diff(u, axis=0))) <= MAX_MOVE + 1e-12
    np.testing.assert_allclose(u[0], 0.0, atol=1e-12)  # bumpless start from positions 0


def test_garbage_changes_nothing_but_counters(loop):
    """Bad profiles and a design of the wrong shape are counted; the loop runs on."""
    run_to(loop, 5)
    garbage = loop.probe.create_publisher(Float64MultiArray, 'profile', DATA_QOS)
    bad_design = loop.probe.create_publisher(Float64MultiArray, 'design/U', LATCHED_QOS)
    for msg in (codec.to_msg(np.zeros(649)), codec.to_msg(np.zeros((2, 3)))):
        garbage.publish(msg)
    bad_design.publish(codec.to_msg(np.eye(7)))
    loop.spin_until(lambda: json_of(loop.status[-1])['rejected_profiles'] >= 2)
    hash_before = loop.controller.design.design_hash
    run_to(loop, 40)
    status = json_of(loop.status[-1])
    assert status['state'] == 'running' and status['rejected_profiles'] == 2
    assert loop.controller.design.design_hash == hash_before
    assert loop.plant.rejected_setpoints == 0
