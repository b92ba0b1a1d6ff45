"""
Faults of the closed loop (issue 7, item 1): kills, restarts, resets, lost and bad data.

plant_sim runs in lockstep in the test's own executor (with a short ``lockstep_timeout``, so
that it holds the actuators and goes on when no answer comes); svd_controller and the design
node run in process, or as child processes (``python -m ...``) where a fault needs a kill.
Between the plant and the controller, a relay node of the test can lose, delay, reorder or NaN
the profiles (the controller's ``profile`` is remapped to ``profile_lossy``).

Every test judges the actuator trajectory the probe collected (finite, inside the
controller's range, no step beyond ``max_move`` except a re-anchoring onto positions the plant
really reported) and the recovery of the profile's 2-sigma to near the best achievable
(0.01045 lbs for the default streak, derived in reference_values.streak_best_two_sigma) within
the usual settling time: 'near' is below 0.011 lbs, 5.2 % above it (the claim is recovery, not
the best itself, which test_controller checks to 1 %).
"""

import os
from pathlib import Path
import signal
import subprocess
import sys

from cd_control.nodes.svd_controller import SvdControllerNode
from cd_core.metrics import two_sigma
from cd_core.ros import codec
from cd_design.node import DesignNode
from cd_plant_sim.node import DATA_QOS, PlantSimNode
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from ros_harness import json_of, RosHarness  # noqa: I100 - the test folder's own helper

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parent.parent
MAX_MOVE = 0.05  # mils per sample
LIMIT = 1.0  # controller range +-1 mils (the streak needs -0.86)
NEAR_BEST = 0.011  # lbs: within 5.2 % of the best achievable 0.01045 (module docstring)
SETTLE = 185  # samples (about 60 min) from open loop to near best, as in test_loop_node
TOL = 1e-9
CONTROLLER_ARGS = {'max_move': MAX_MOVE, 'actuator_min': -LIMIT, 'actuator_max': LIMIT}


class Relay(Node):
    """
    Relay ``profile`` to ``profile_lossy``, losing, holding back or NaN-ing on demand.

    Faults are counted in profiles, not seconds, so a loaded machine does not change them: a
    lost profile is never sent; a late one is held back until the next profile comes and sent
    after it (overtaken: it arrives late and out of order).
    """

    def __init__(self, context, seed: int = 7) -> None:
        super().__init__('relay', context=context)
        self.rng = np.random.default_rng(seed)
        self.loss = self.late = 0.0  # probabilities per profile
        self.nan_lanes = np.zeros(0, dtype=int)
        self.dropped = self.relayed = self.overtaken = self.nan_profiles = 0
        self._held = None
        self._pub = self.create_publisher(Float64MultiArray, 'profile_lossy', DATA_QOS)
        self.create_subscription(Float64MultiArray, 'profile', self._on_profile, DATA_QOS)

    def _on_profile(self, msg: Float64MultiArray) -> None:
        if self.rng.random() < self.loss:
            self.dropped += 1
            return
        values = codec.from_msg(msg, expected_shape=650)
        if self.nan_lanes.size:
            values[self.nan_lanes] = np.nan
            self.nan_profiles += 1
        held, self._held = self._held, None
        if self.rng.random() < self.late:
            self._held = codec.to_msg(values, 'sensor')
        else:
            self._send(codec.to_msg(values, 'sensor'))
        if held is not None:
            self._send(held)
            self.overtaken += 1

    def _send(self, msg: Float64MultiArray) -> None:
        self._pub.publish(msg)
        self.relayed += 1

    def heal(self) -> None:
        """Lose and hold back nothing from now on; send a profile still held back."""
        self.loss = self.late = 0.0
        held, self._held = self._held, None
        if held is not None:
            self._send(held)


def params(**values):
    """Return parameter overrides from keyword arguments."""
    return [Parameter(name, value=value) for name, value in values.items()]


def make_world(design=True, plant=True, timeout_s=0.3):
    """Return a harness with the probe's collections, the design node and plant_sim."""
    world = RosHarness()
    world.setpoints = world.collect(Float64MultiArray, 'actuator_setpoints', DATA_QOS)
    world.positions = world.collect(Float64MultiArray, 'actuator_positions', DATA_QOS)
    world.profiles = world.collect(Float64MultiArray, 'profile', DATA_QOS)
    world.status = world.collect(String, 'controller/status', DATA_QOS)
    world.design = world.add(DesignNode(context=world.context)) if design else None
    world.plant = start_plant(world, timeout_s) if plant else None
    return world


def start_plant(world, timeout_s=0.3):
    """Add a lockstep plant_sim that holds and advances after timeout_s without setpoints."""
    return world.add(PlantSimNode(context=world.context,
                                  parameter_overrides=params(lockstep_timeout=timeout_s)))


def stop_plant(world):
    """Destroy plant_sim (as a crash would take it away) and forget it."""
    world.executor.remove_node(world.plant)
    world.nodes.remove(world.plant)
    world.plant.destroy_node()
    world.plant = None


def add_controller(world, remap=False, **overrides):
    """Add an in-process svd_controller with the test's limits (profile remapped if asked)."""
    cli = ['--ros-args', '-r', 'profile:=profile_lossy'] if remap else None
    return world.add(SvdControllerNode(context=world.context, cli_args=cli,
                                       parameter_overrides=params(**{**CONTROLLER_ARGS,
                                                                     **overrides})))


def run_to(world, step, timeout_s=30.0):
    """Spin until plant_sim reached a step."""
    world.spin_until(lambda: world.plant.sim.step_index >= step, timeout_s)


def arrays(messages, n):
    """Return the messages' arrays stacked, one row per message."""
    return np.array([codec.from_msg(m, expected_shape=n) for m in messages])


def last_2sigma(world):
    """Return the 2-sigma of the last true profile plant_sim published."""
    return two_sigma(codec.from_msg(world.profiles[-1], expected_shape=650))


def check_trajectory(world, re_anchorings=0):
    """
    Assert the setpoints are finite, in range and never jump beyond max_move.

    A larger step is allowed only onto positions the plant really reported (a re-anchoring
    after a reset or a restart), and at most ``re_anchorings`` times.
    """
    u, y = arrays(world.setpoints, 130), arrays(world.positions, 130)
    assert u.shape[0] > 0 and np.all(np.isfinite(u))
    assert u.min() >= -LIMIT - TOL and u.max() <= LIMIT + TOL
    steps = np.max(np.abs(np.diff(u, axis=0)), axis=1)
    jumps = np.flatnonzero(steps > MAX_MOVE + TOL)
    for j in jumps:
        assert np.min(np.max(np.abs(y - u[j + 1]), axis=1)) <= MAX_MOVE + TOL, j
    assert jumps.size <= re_anchorings, steps[jumps]
    return u


def spawn(module, log_path, *ros_args):
    """
    Start ``python -m module --ros-args ...`` as a child with its output in a file.

    The children are SIGKILLed, and a process that restarts after a SIGKILL can stay deaf on
    Fast DDS's shared-memory transport (eProsima/Fast-DDS#5053, #5469): they talk UDP on
    loopback, the workaround docs/operations.md gives for a mill.
    """
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT),
                                                       os.environ.get('PYTHONPATH', '')]),
               FASTDDS_BUILTIN_TRANSPORTS='UDPv4')
    log = open(log_path, 'w')
    try:
        return subprocess.Popen([sys.executable, '-m', module, '--ros-args', *ros_args],
                                cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    finally:
        log.close()


def controller_args():
    """Return the ``-p`` arguments of the test's controller limits."""
    return [arg for name, value in CONTROLLER_ARGS.items()
            for arg in ('-p', f'{name}:={value!r}')]


@pytest.fixture
def children():
    """Yield a list for child processes; each is stopped (SIGINT, then SIGKILL) afterwards."""
    procs = []
    yield procs
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def world():
    """Yield a harness with design and plant_sim; closed afterwards."""
    made = make_world()
    yield made
    made.close()


@pytest.fixture
def quick_world():
    """Yield a harness whose plant_sim holds after 0.1 s without setpoints; closed after."""
    made = make_world(timeout_s=0.1)
    yield made
    made.close()


def statuses_since(world, index):
    """Return the controller status dicts received after the first ``index`` ones."""
    return [json_of(s) for s in world.status[index:]]


def test_controller_killed_and_restarted_resumes_bumplessly(world, children, tmp_path):
    """SIGKILL svd_controller mid-run; a new one takes the latched design and resumes."""
    children.append(spawn('cd_control.nodes.svd_controller', tmp_path / 'c1.log',
                          *controller_args()))
    world.spin_until(lambda: any(s['state'] == 'running'
                                 for s in statuses_since(world, 0)), 30.0)
    start = world.plant.sim.step_index
    run_to(world, start + 40)
    children[0].kill()
    children[0].wait(timeout=10)
    held = world.plant.held_steps
    world.spin_until(lambda: world.plant.held_steps >= held + 3)  # the plant holds and goes on
    before, seen = len(world.setpoints), len(world.status)
    last_old = codec.from_msg(world.setpoints[-1], expected_shape=130)
    children.append(spawn('cd_control.nodes.svd_controller', tmp_path / 'c2.log',
                          *controller_args()))
    try:
        world.spin_until(lambda: any(s['state'] == 'running'
                                     for s in statuses_since(world, seen)), 30.0)
    except AssertionError as error:  # say what the new controller printed
        raise AssertionError(f'{error}; c2.log:\n{(tmp_path / "c2.log").read_text()}') from None
    fresh = statuses_since(world, seen)
    assert fresh[-1]['design_hash'] == world.design.design.design_hash
    assert fresh[-1]['rejected_designs'] == 0
    first_new = codec.from_msg(world.setpoints[before], expected_shape=130)
    assert np.max(np.abs(first_new - last_old)) <= TOL  # bumpless: from where they were
    run_to(world, world.plant.sim.step_index + SETTLE)
    check_trajectory(world)
    assert last_2sigma(world) < NEAR_BEST


def test_design_node_killed_the_controller_keeps_its_design(children, tmp_path):
    """SIGKILL the design node mid-run: svd_controller keeps the design and keeps control."""
    world = make_world(design=False)
    try:
        children.append(spawn('cd_design.node', tmp_path / 'design.log'))
        controller = add_controller(world)
        world.spin_until(lambda: controller.design is not None, 30.0)
        run_to(world, world.plant.sim.step_index + 40)
        design_hash = controller.design.design_hash
        profiles, answers = len(world.profiles), len(world.setpoints)
        children[0].kill()
        children[0].wait(timeout=10)
        run_to(world, world.plant.sim.step_index + SETTLE)
        status = json_of(world.status[-1])
        assert status['state'] == 'running' and status['design_hash'] == design_hash
        assert status['rejected_designs'] == 0
        # Every profile answered (a count, not the plant's 0.3 s: a loaded CI may miss that);
        # the answer to the last one may still be on its way.
        assert len(world.setpoints) - answers >= len(world.profiles) - profiles - 1
        check_trajectory(world)
        assert last_2sigma(world) < NEAR_BEST
    finally:
        world.close()


def test_plant_reset_re_anchors_without_windup(world):
    """~/reset puts the actuators back at 0: the controller re-anchors and settles again."""
    controller = add_controller(world)
    run_to(world, SETTLE)
    assert last_2sigma(world) < NEAR_BEST
    client = world.probe.create_client(Trigger, 'plant_sim/reset')
    assert client.wait_for_service(timeout_sec=10.0)
    assert world.spin_for(client.call_async(Trigger.Request())).success
    anchored = controller.re_anchored
    run_to(world, SETTLE)  # k counts from 0 again
    # Once, or twice when an answer to the last profile before the reset was in flight.
    assert anchored + 1 <= controller.re_anchored <= anchored + 2
    check_trajectory(world, re_anchorings=2)
    assert last_2sigma(world) < NEAR_BEST


def test_lost_delayed_and_reordered_profiles(quick_world):
    """
    30 % of the profiles lost, a third of the rest overtaken: control goes on; near best.

    The plant holds after 0.1 s without an answer, so on a loaded machine slow answers add
    holds; nothing asserted depends on how many. The recovery runs with a 2 s timeout: the
    loop is in lockstep then, each profile answered, however loaded the machine.
    """
    world = quick_world
    relay = world.add(Relay(world.context))
    relay.loss, relay.late = 0.3, 1.0 / 3.0
    controller = add_controller(world, remap=True)
    run_to(world, 150, timeout_s=60.0)
    assert 0.2 < relay.dropped / (relay.dropped + relay.relayed) < 0.4
    assert relay.overtaken > 20  # late and out of order, the next profile first
    assert world.plant.held_steps > 20  # the plant had to hold and go on
    assert last_2sigma(world) < 0.5 * two_sigma(codec.from_msg(world.profiles[0], 650))
    assert world.plant.set_parameters(params(lockstep_timeout=2.0))[0].successful
    relay.heal()
    run_to(world, 150 + SETTLE)
    check_trajectory(world)
    assert last_2sigma(world) < NEAR_BEST
    assert controller.status()['rejected_profiles'] == 0


def test_nan_lanes_for_minutes_then_too_many(world):
    """60 NaN lanes over the streak for 20 min; then 200 (over 25 %): holds; then near best."""
    relay = world.add(Relay(world.context))
    controller = add_controller(world, remap=True)
    run_to(world, 30)
    relay.nan_lanes = np.arange(300, 360)
    run_to(world, 90)  # 60 samples = 20 simulated minutes
    missing = [json_of(s)['missing_lanes'] for s in world.status]
    assert max(missing) == 60
    relay.nan_lanes = np.arange(0, 200)
    run_to(world, 110)
    assert controller.state == 'holding: 200 of 650 lanes missing'
    held = world.setpoints[-1]
    run_to(world, 115)
    assert codec.from_msg(world.setpoints[-1], 130).tolist() == codec.from_msg(
        held, 130).tolist()
    relay.nan_lanes = np.zeros(0, dtype=int)
    run_to(world, 115 + SETTLE)
    check_trajectory(world)
    assert controller.state == 'running' and last_2sigma(world) < NEAR_BEST


def test_no_profile_holds_and_says_stale():
    """No plant: stale; plant dies mid-run: stale and held; a new plant_sim: re-anchored."""
    world = make_world(plant=False)
    try:
        controller = add_controller(world, stale_timeout=0.5)
        world.spin_until(lambda: controller.state.startswith('stale'), 10.0)
        assert not world.setpoints  # nothing to hold yet: never started
        world.plant = start_plant(world)
        run_to(world, 60)
        stop_plant(world)
        world.spin_until(lambda: controller.state.startswith('stale'), 10.0)
        stale_from = len(world.setpoints)
        seen = len(world.status)
        world.spin_until(lambda: sum(s['state'].startswith('stale')
                                     for s in statuses_since(world, seen)) >= 3, 10.0)
        held = arrays(world.setpoints[stale_from - 1:], 130)
        assert held.shape[0] >= 3 and np.all(held == held[0])  # republished, unchanged
        world.plant = start_plant(world)  # a new plant_sim: k = 0, actuators at 0
        run_to(world, SETTLE)
        assert controller.state == 'running' and controller.re_anchored == 1
        check_trajectory(world, re_anchorings=1)
        assert last_2sigma(world) < NEAR_BEST
    finally:
        world.close()
