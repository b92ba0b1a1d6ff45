"""
Managed plant_sim and svd_controller (issue 14, item 3), driven through the lifecycle services.

Everything goes through lifecycle_msgs/ChangeState and GetState service calls from a probe node
of a private Context (what ``ros2 lifecycle set`` does), waited on with futures. References:
the lifecycle states of the ROS 2 design (unconfigured -> inactive -> active -> inactive ->
unconfigured -> finalized); 'holds the actuators' = positions bit-identical while inactive.
"""

import json
import math
import os
from pathlib import Path
import subprocess
import sys

from cd_control.launch import bringup
from cd_control.nodes.svd_controller import ManagedSvdControllerNode
from cd_core.ros import codec
from cd_core.ros.lifecycle import change_state_request, LifecycleDriver
from cd_design.node import DesignNode
from cd_plant_sim.managed import ManagedPlantSimNode
from cd_plant_sim.node import DATA_QOS
from lifecycle_msgs.srv import ChangeState, GetState
import numpy as np
import pytest
from rclpy.task import Future
from rosbags.highlevel import AnyReader
from std_msgs.msg import Float64MultiArray

from reference_values import streak_open_loop_two_sigma  # noqa: I100 - test folder helpers
from ros_harness import RosHarness

pytestmark = pytest.mark.ros


class Lifecycle:
    """ChangeState / GetState clients of one node, on the probe."""

    def __init__(self, world: RosHarness, node: str) -> None:
        self.world = world
        self.change = world.probe.create_client(ChangeState, f'/{node}/change_state')
        self.get = world.probe.create_client(GetState, f'/{node}/get_state')
        assert self.change.wait_for_service(timeout_sec=10.0)
        assert self.get.wait_for_service(timeout_sec=10.0)

    def request(self, label: str) -> bool:
        """Request a transition; return whether it succeeded."""
        return self.world.spin_for(self.change.call_async(change_state_request(label))).success

    def state(self) -> str:
        """Return the node's current state label."""
        return self.world.spin_for(self.get.call_async(GetState.Request())).current_state.label


def idle(world: RosHarness, seconds: float) -> None:
    """Spin for a while with nothing to wait for (to see that nothing happens)."""
    world.executor.spin_until_future_complete(Future(), timeout_sec=seconds)


def test_managed_nodes_through_the_lifecycle_services():
    """Quiet until active; deactivated controller holds; deactivated plant stops; cleanup."""
    world = RosHarness()
    try:
        world.add(DesignNode(context=world.context))
        controller = world.add(ManagedSvdControllerNode(context=world.context))
        plant = world.add(ManagedPlantSimNode(context=world.context))
        positions = world.collect(Float64MultiArray, 'actuator_positions', DATA_QOS)
        setpoints = world.collect(Float64MultiArray, 'actuator_setpoints', DATA_QOS)
        plant_lc, controller_lc = Lifecycle(world, 'plant_sim'), Lifecycle(world, 'svd_controller')
        assert plant_lc.state() == 'unconfigured' == controller_lc.state()
        idle(world, 0.5)
        assert plant.sim.step_index == 0 and not positions  # nothing before activation
        assert plant_lc.request('configure') and controller_lc.request('configure')
        assert plant_lc.state() == 'inactive' == controller_lc.state()
        assert controller_lc.request('activate') and plant_lc.request('activate')
        assert plant_lc.state() == 'active' == controller_lc.state()
        world.spin_until(lambda: plant.sim.step_index >= 30, timeout_s=60.0)
        # Deactivated controller: the plant runs on, the actuators do not move.
        assert controller_lc.request('deactivate')
        held_from = plant.sim.step_index + 1
        world.spin_until(lambda: plant.sim.step_index >= held_from + 10, timeout_s=60.0)
        assert controller.status()['lifecycle'] == 'inactive'
        assert controller.status()['state'] == 'inactive: holding the actuators'
        held = [codec.from_msg(m, expected_shape=130) for m in positions[held_from + 1:]]
        assert len(held) >= 9 and all(np.array_equal(h, held[0]) for h in held)
        assert np.max(np.abs(held[0])) > 0.1  # they hold where the control had put them
        # Active again: control resumes from where the actuators are.
        assert controller_lc.request('activate')
        world.spin_until(lambda: plant.sim.step_index >= held_from + 40, timeout_s=60.0)
        assert not np.array_equal(codec.from_msg(positions[-1], expected_shape=130), held[0])
        # Deactivated plant: no sample is simulated.
        assert plant_lc.request('deactivate')
        stopped = plant.sim.step_index
        idle(world, 0.5)
        assert plant.sim.step_index == stopped and plant.status()['lifecycle'] == 'inactive'
        assert plant_lc.request('cleanup') and plant_lc.state() == 'unconfigured'
        assert plant.sim.step_index == 0  # cleanup resets the run
        assert not controller_lc.request('cleanup')  # active: no cleanup transition from there
        assert controller_lc.request('deactivate') and controller_lc.request('cleanup')
        # Unconfigured: a stale profile does not make the watchdog republish setpoints.
        sent = len(setpoints)
        controller._last_profile_time = -math.inf
        controller._on_watchdog()
        idle(world, 0.3)
        assert len(setpoints) == sent
        assert plant_lc.request('shutdown') and controller_lc.request('shutdown')
        assert plant_lc.state() == 'finalized' == controller_lc.state()
    finally:
        world.close()


def test_driver_asks_the_state_after_a_lost_reply():
    """
    A configure whose reply never comes (DDS lost it) is found done by get_state; on to active.

    CI once saw svd_controller's 'failed to send response (timeout)' and bringup waiting for the
    reply for good. Here the driver's first change_state call is sent but its future is replaced
    by one that never completes, as a lost reply looks to the client.
    """
    world = RosHarness()
    try:
        plant = world.add(ManagedPlantSimNode(context=world.context))
        driver = LifecycleDriver(world.probe, ['plant_sim'], response_timeout_s=0.5)
        client = driver._clients['plant_sim']
        real_call, lost = client.call_async, []

        def call_losing_the_first_reply(request):
            future = real_call(request)
            if lost:
                return future
            lost.append(future)
            return Future()  # the reply is lost: this future never completes
        client.call_async = call_losing_the_first_reply
        world.spin_until(lambda: driver.done or driver.failure is not None, timeout_s=30.0)
        assert driver.failure is None and driver.lost_replies == 1
        assert plant.lifecycle == 'active'
        assert Lifecycle(world, 'plant_sim').state() == 'active'
    finally:
        world.close()


def _statuses(bag) -> list:
    """Return the controller/status JSON dicts of a bag, in order."""
    with AnyReader([bag]) as reader:
        wanted = [c for c in reader.connections if c.topic.endswith('controller/status')]
        return [json.loads(reader.deserialize(raw, c.msgtype).data)
                for c, _, raw in reader.messages(connections=wanted)]


def test_bringup_managed_in_process_configures_and_activates(tmp_path: Path) -> None:
    """``bringup --managed --monitor --steps 30``: both nodes go active; the loop runs."""
    bag = tmp_path / 'bag'
    assert bringup.main(['--managed', '--monitor', '--steps', '30', '--namespace', 'managed',
                         '--record', str(bag), '--ros-args', '--log-level', 'warn']) == 0
    running = [s for s in _statuses(bag) if s.get('state') == 'running']
    assert running and all(s['lifecycle'] == 'active' for s in running)
    assert running[-1]['profile_2sigma'] < streak_open_loop_two_sigma()  # being removed


def test_bringup_managed_processes_reach_the_steps(tmp_path: Path) -> None:
    """``--processes --managed``: the children are lifecycle nodes that bringup activates."""
    log = tmp_path / 'stderr.txt'
    done = subprocess.run([sys.executable, '-m', 'cd_control.launch.bringup', '--processes',
                           '--managed', '--steps', '5', '--namespace', f'/lc{os.getpid()}',
                           '--ros-args', '--log-level', 'warn'], stdout=subprocess.DEVNULL,
                          stderr=log.open('w'), timeout=90)
    text = log.read_text()
    assert done.returncode == 0, text
    assert text.count('--managed') == 2  # plant_sim's and svd_controller's command lines
