"""
The colcon-installed executables, run as a user runs them (issue 2, 'Checked by').

``make test`` builds with colcon first, so ``install/cd_control/lib/cd_control`` must hold the
scripts; a missing one fails here with the path it looked for.
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys

from cd_core.ros import codec
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray, String

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parent.parent
LIB = ROOT / 'install' / 'cd_control' / 'lib' / 'cd_control'
# colcon installs into lib/pythonX.Y of the interpreter that built it: this one.
SITE = (ROOT / 'install' / 'cd_control' / 'lib'
        / f'python{sys.version_info.major}.{sys.version_info.minor}' / 'site-packages')


def installed(name: str) -> str:
    """Return the path of an installed executable, failing the test when it is missing."""
    path = LIB / name
    assert path.is_file() and os.access(path, os.X_OK), f'{path} missing: run make build'
    return str(path)


def installed_env() -> dict:
    """Return the environment ``source install/setup.bash`` would give (PYTHONPATH)."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(SITE), env.get('PYTHONPATH', '')])
    env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(ROOT / 'install' / 'cd_control'),
                                                env.get('AMENT_PREFIX_PATH', '')])
    return env


HELPED = ['plant_sim', 'design', 'svd_controller', 'mpc_controller', 'bringup', 'demo', 'record',
          'analyze', 'cd_monitor', 'bump_test', 'identify']


@pytest.fixture(scope='module')
def helps():
    """Start every installed executable's ``--help`` at once (the imports take seconds each)."""
    procs = {name: subprocess.Popen([str(LIB / name), '--help'], stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True, env=installed_env())
             for name in HELPED if os.access(LIB / name, os.X_OK)}
    yield procs
    for proc in procs.values():
        if proc.poll() is None:
            proc.kill()
        proc.communicate()


@pytest.mark.parametrize('name', HELPED)
def test_installed_executable_answers_help(name, helps):
    """Each declared executable is in lib/cd_control and answers --help with exit 0."""
    installed(name)
    out, err = helps[name].communicate(timeout=60)
    assert helps[name].returncode == 0, err
    assert 'usage' in out.lower()


def test_installed_plant_sim_publishes_while_refusing_bad_setpoints():
    """Realtime plant_sim from install/ publishes 650-lane profiles and counts bad setpoints."""
    proc = subprocess.Popen(
        [installed('plant_sim'), '--ros-args', '--params-file',
         str(ROOT / 'config' / 'paper_machine.yaml'), '-p', 'mode:=realtime',
         '-p', 'time_scale:=200.0'],
        env=installed_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    node = Node('installed_probe', context=context)
    executor.add_node(node)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    profiles, enough, rejected = [], Future(executor=executor), Future(executor=executor)

    def on_profile(msg: Float64MultiArray) -> None:
        profiles.append(codec.from_msg(msg, expected_shape=650, label='sensor'))
        if len(profiles) >= 5 and not enough.done():
            enough.set_result(True)

    def on_status(msg: String) -> None:
        if json.loads(msg.data)['rejected_setpoints'] >= 2 and not rejected.done():
            rejected.set_result(True)

    node.create_subscription(Float64MultiArray, 'profile', on_profile, qos)
    node.create_subscription(String, 'plant_sim/status', on_status, qos)
    bad = node.create_publisher(Float64MultiArray, 'actuator_setpoints', qos)
    short, nan = codec.to_msg(np.zeros(129), 'actuator'), codec.to_msg(np.full(130, np.nan),
                                                                       'actuator')
    node.create_timer(0.05, lambda: (bad.publish(short), bad.publish(nan)))
    try:
        executor.spin_until_future_complete(enough, timeout_sec=30.0)
        executor.spin_until_future_complete(rejected, timeout_sec=30.0)
        assert enough.done(), 'no 5 profiles from the installed plant_sim within 30 s'
        assert rejected.done(), 'plant_sim did not report the rejected setpoints'
        assert proc.poll() is None, 'plant_sim died of bad setpoints'
    finally:
        proc.send_signal(signal.SIGINT)
        output = proc.communicate(timeout=30)[0]
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert proc.returncode == 0, output
    assert all(p.shape == (650,) for p in profiles)
