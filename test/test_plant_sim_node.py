"""
Tests of the plant_sim node, in process and as a subprocess.

Each in-process test builds its own rclpy Context, the plant and a probe node on it and one
SingleThreadedExecutor; subscription callbacks complete futures that the test spins on (no
sleeps). Teardown destroys the nodes and shuts the executor and the context down. The ROS
environment (loopback discovery, a private domain, ROS_LOG_DIR) comes from conftest.py.
"""

import json
import math
import os
from pathlib import Path
import selectors
import signal
import subprocess
import sys
import time
from typing import Callable, List

from cd_core.ros import codec
from cd_core.ros.params import make_on_set_callback, ParamSpec, RejectionCounter
from cd_plant_sim.node import DATA_QOS, PlantSimNode
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parent.parent
TIMEOUT_S = 15.0


class Probe:
    """
    A test node on the plant's topics; its callbacks complete futures.

    Messages carry no step number, so a test waits for a message with a property (a status
    of step k, positions of given values) rather than for 'the next one', which could be an
    older message still in flight. One writer per topic keeps its messages in order.
    """

    TOPICS = {'profile': Float64MultiArray, 'actuator_positions': Float64MultiArray,
              'disturbance': Float64MultiArray, 'plant_sim/status': String}

    def __init__(self, context: rclpy.Context) -> None:
        self.node = Node('probe', context=context)
        self._waiting: List[tuple] = []
        for topic, kind in self.TOPICS.items():
            self.node.create_subscription(kind, topic, self._callback(topic), DATA_QOS)
        self.setpoints = self.node.create_publisher(Float64MultiArray, 'actuator_setpoints',
                                                    DATA_QOS)

    def _callback(self, topic: str) -> Callable:
        def on_msg(msg) -> None:
            for entry in list(self._waiting):
                if entry[0] == topic and entry[1](msg):
                    self._waiting.remove(entry)
                    entry[2].set_result(msg)
        return on_msg

    def wait_for(self, topic: str, predicate: Callable = lambda msg: True) -> Future:
        """Return a future for the first later message on a topic that satisfies a predicate."""
        future = Future()
        self._waiting.append((topic, predicate, future))
        return future

    def step(self, k: int) -> Future:
        """Return a future for the status of step k (a dict)."""
        return self.wait_for('plant_sim/status', lambda msg: json.loads(msg.data)['step'] == k)

    def positions(self, expected: np.ndarray) -> Future:
        """Return a future for actuator positions equal to the expected ones."""
        return self.wait_for('actuator_positions', lambda msg: np.allclose(
            codec.from_msg(msg), expected, rtol=0.0, atol=1e-12))


class Harness:
    """The context, the executor, the probe and the plant of one test."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.probe = Probe(self.context)
        self.executor.add_node(self.probe.node)
        self.plant = None

    def start_plant(self, **overrides) -> PlantSimNode:
        """Create the plant with parameter overrides and add it to the executor."""
        self.plant = PlantSimNode(context=self.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()])
        self.executor.add_node(self.plant)
        return self.plant

    def spin_for(self, future: Future, timeout_s: float = TIMEOUT_S):
        """Spin until a future completes; fail the test if it does not in time."""
        self.executor.spin_until_future_complete(future, timeout_sec=timeout_s)
        assert future.done(), f'timed out after {timeout_s} s'
        result = future.result()
        return json.loads(result.data) if isinstance(result, String) else result

    def spin_until(self, predicate: Callable[[], bool], timeout_s: float = TIMEOUT_S) -> None:
        """Spin until a predicate holds, polled by a timer that completes a future."""
        future = Future()

        def poll() -> None:
            if predicate() and not future.done():
                future.set_result(True)
        timer = self.probe.node.create_timer(0.01, poll)
        try:
            self.spin_for(future, timeout_s)
        finally:
            self.probe.node.destroy_timer(timer)

    def connected(self) -> None:
        """Wait until the plant and the probe are matched on every topic used."""
        plant = self.plant
        publishers = [*plant._pub_positions.values(), *plant._pub_disturbance.values(),
                      plant._pub_status]
        self.spin_until(lambda: (self.probe.setpoints.get_subscription_count() > 0
                                 and all(p.get_subscription_count() > 0 for p in publishers)))

    def send(self, values) -> None:
        """Publish a setpoint message (an array, or a ready message)."""
        msg = values if isinstance(values, Float64MultiArray) else codec.to_msg(
            np.asarray(values, dtype=float), 'actuator')
        self.probe.setpoints.publish(msg)

    def close(self) -> None:
        """Destroy the nodes and shut the executor and the context down."""
        for node in (self.plant, self.probe.node):
            if node is not None:
                self.executor.remove_node(node)
                node.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def ros():
    """Yield a fresh Harness per test and shut it down afterwards."""
    harness = Harness()
    yield harness
    harness.close()


def test_lockstep_publishes_a_650_lane_profile(ros):
    """Publish profile 0 with layout ('sensor', 650, 650) once someone subscribes."""
    first = ros.probe.wait_for('profile')
    ros.start_plant(lockstep_timeout=60.0)
    msg = ros.spin_for(first)
    assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == [('sensor', 650, 650)]
    assert msg.layout.data_offset == 0
    profile = codec.from_msg(msg, 650, label='sensor')
    assert np.argmax(profile) == 325  # the default streak, on the middle lane
    assert ros.plant.waiting and ros.plant.sim.step_index == 0


def test_topics_are_relative_so_a_namespace_works(ros):
    """Publish under the node's namespace: /pm1/profile."""
    first = Future()
    ros.probe.node.create_subscription(Float64MultiArray, '/pm1/profile',
                                       lambda msg: first.done() or first.set_result(msg),
                                       DATA_QOS)
    ros.plant = PlantSimNode(context=ros.context, namespace='/pm1')
    ros.executor.add_node(ros.plant)
    assert codec.from_msg(ros.spin_for(first), 650) is not None
    assert ros.plant.get_fully_qualified_name() == '/pm1/plant_sim'


def _started(ros, **overrides) -> PlantSimNode:
    """Start the plant, wait for profile 0 and for every topic to connect."""
    first = ros.probe.wait_for('profile')
    plant = ros.start_plant(**overrides)
    ros.spin_for(first)
    ros.connected()
    return plant


def test_setpoint_advances_and_positions_follow_the_limits(ros):
    """Answer profile k with setpoints: profile k + 1 follows, positions are the limited ones."""
    plant = _started(ros, lockstep_timeout=60.0, actuator_max=0.5)
    wanted = np.linspace(-1.0, 1.0, 130)
    limited = np.minimum(wanted, 0.5)
    profile, step1, positions = (ros.probe.wait_for('profile'), ros.probe.step(1),
                                 ros.probe.positions(limited))
    ros.send(wanted)
    ros.spin_for(profile)
    assert ros.spin_for(step1)['waiting']
    msg = ros.spin_for(positions)
    assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == [('actuator', 130, 130)]
    np.testing.assert_allclose(plant.sim.actuator_positions, limited)
    assert plant.sim.step_index == 1


def test_bad_setpoints_are_rejected_counted_and_held(ros):
    """Refuse a 129-value and a NaN setpoint (count 2); the actuators hold, the node goes on."""
    plant = _started(ros, lockstep_timeout=60.0)
    nan_setpoints = np.ones(130)
    nan_setpoints[7] = math.nan
    step1 = ros.probe.step(1)
    ros.send(np.ones(129))
    ros.send(nan_setpoints)
    ros.send(np.full(130, 0.25))  # delivered after the two bad ones (one reliable writer)
    state = ros.spin_for(step1)
    assert plant.rejected_setpoints == 2
    assert state['rejected_setpoints'] == 2
    assert 'non-finite' in state['last_rejection']
    np.testing.assert_allclose(plant.sim.actuator_positions, 0.25)


def test_flat_setpoints_from_a_plain_publisher_are_accepted(ros):
    """Accept a setpoint message with an empty layout (as `ros2 topic pub` sends)."""
    plant = _started(ros, lockstep_timeout=60.0)
    step1 = ros.probe.step(1)
    ros.send(Float64MultiArray(data=[0.1] * 130))
    ros.spin_for(step1)
    assert plant.rejected_setpoints == 0
    np.testing.assert_allclose(plant.sim.actuator_positions, 0.1)


def test_lockstep_timeout_holds_and_advances(ros):
    """Hold the actuators and advance when no setpoints come within lockstep_timeout."""
    step1 = ros.probe.step(1)
    plant = ros.start_plant(lockstep_timeout=0.2)
    assert ros.spin_for(step1)['held_steps'] == 1
    np.testing.assert_array_equal(plant.sim.actuator_positions, 0.0)


def test_realtime_mode_runs_on_a_timer(ros):
    """Advance on a timer in realtime mode (T / time_scale = 20 ms); switch modes live."""
    plant = ros.start_plant(mode='realtime', time_scale=1000.0, lockstep_timeout=60.0)
    ros.spin_until(lambda: plant.sim.step_index >= 3)
    assert not plant.waiting
    (result,) = plant.set_parameters([Parameter('mode', value='lockstep')])
    assert result.successful, result.reason
    ros.spin_until(lambda: plant.waiting)  # the current profile again, then it waits
    (result,) = plant.set_parameters([Parameter('mode', value='realtime')])
    assert result.successful and not plant.waiting
    step = plant.sim.step_index
    ros.spin_until(lambda: plant.sim.step_index >= step + 2)


def test_bad_parameter_values_are_refused_with_a_reason(ros):
    """Refuse mode='foo', time_scale=-1, NaN noise_std, min > max and read-only sets."""
    plant = ros.start_plant(lockstep_timeout=60.0)
    cases = {'mode': 'foo', 'time_scale': -1.0, 'noise_std': math.nan,
             'actuator_max_move': 0.0, 'disturbance_centre_lane': 650, 'sample_time': 10.0,
             'model': 'film_extruder_50'}
    for name, value in cases.items():
        (result,) = plant.set_parameters([Parameter(name, value=value)])
        assert not result.successful, name
        assert name in result.reason, result.reason
    (result,) = plant.set_parameters([Parameter('actuator_min', value=1.0)])
    assert result.successful
    (result,) = plant.set_parameters([Parameter('actuator_max', value=0.5)])
    assert not result.successful and 'exceeds maximum' in result.reason
    assert plant.get_parameter('mode').value == 'lockstep'
    assert plant.get_parameter('actuator_max').value == math.inf


def test_parameters_through_the_parameter_service(ros):
    """Set through AsyncParameterClient: bad values refused, use_sim_time passes."""
    plant = ros.start_plant(lockstep_timeout=60.0)
    client = AsyncParameterClient(ros.probe.node, 'plant_sim')
    assert client.wait_for_services(timeout_sec=TIMEOUT_S)
    response = ros.spin_for(client.set_parameters([
        Parameter('mode', value='foo'), Parameter('time_scale', value=-1.0),
        Parameter('noise_std', value=math.nan), Parameter('use_sim_time', value=False),
        Parameter('noise_std', value=0.5)]))
    ok = [r.successful for r in response.results]
    assert ok == [False, False, False, True, True], [r.reason for r in response.results]
    assert 'mode must be one of lockstep, realtime' in response.results[0].reason
    assert plant.sim.config.noise_std == 0.5


class _Lines:
    """A logger that keeps the INFO lines (and passes the rest to the node's own)."""

    def __init__(self, logger):
        self.logger, self.info_lines = logger, []

    def info(self, text, **kwargs):
        self.info_lines.append(text)

    def __getattr__(self, name):
        return getattr(self.logger, name)


def test_live_change_rebuilds_the_simulator(ros, monkeypatch):
    """Rebuild the simulator in one step when disturbance parameters change; restart at k=0."""
    plant = _started(ros, lockstep_timeout=60.0)
    lines = _Lines(plant.get_logger())
    monkeypatch.setattr(plant, 'get_logger', lambda: lines)
    step1 = ros.probe.step(1)
    ros.send(np.zeros(130))
    ros.spin_for(step1)
    (result,) = plant.set_parameters([Parameter('noise_std', value=0.0)])  # same value
    assert result.successful and plant.sim.step_index == 1
    moved = ros.probe.wait_for('disturbance', lambda msg: np.argmax(codec.from_msg(msg)) == 100)
    step0 = ros.probe.step(0)
    result = plant.set_parameters_atomically([
        Parameter('disturbance_centre_lane', value=100),
        Parameter('disturbance_amplitude', value=2.0)])
    assert result.successful, result.reason
    # Every accepted retune at INFO, old -> new, as plain numbers.
    assert 'disturbance_amplitude: 1 -> 2' in lines.info_lines
    assert 'disturbance_centre_lane: -1 -> 100' in lines.info_lines
    assert codec.from_msg(ros.spin_for(moved), 650).max() == pytest.approx(2.0)
    ros.spin_for(step0)
    assert plant.sim.step_index == 0


def test_reset_service(ros):
    """Serve ~/reset: back to step 0 and publish profile 0 again."""
    plant = _started(ros, lockstep_timeout=60.0)
    step1 = ros.probe.step(1)
    ros.send(np.ones(130))
    ros.spin_for(step1)
    client = ros.probe.node.create_client(Trigger, 'plant_sim/reset')
    assert client.wait_for_service(timeout_sec=TIMEOUT_S)
    step0 = ros.probe.step(0)  # later than the first status of step 0, which already came
    response = ros.spin_for(client.call_async(Trigger.Request()))
    assert response.success
    assert ros.spin_for(step0)['waiting']
    assert plant.sim.step_index == 0
    np.testing.assert_array_equal(plant.sim.actuator_positions, 0.0)


def test_on_set_callback_lets_other_names_pass_and_joins_reasons():
    """Check only own names; report every failing one in one reason."""
    specs = [ParamSpec('gain', 1.0, 'A gain', minimum=0.0),
             ParamSpec('form', 'pi', 'Form', choices=('pi', 'pid'))]
    callback = make_on_set_callback(specs, lambda: {'gain': 1.0, 'form': 'pi'})
    assert callback([Parameter('use_sim_time', value=True)]).successful
    result = callback([Parameter('gain', value=-2.0), Parameter('form', value='p'),
                       Parameter('gain', value=math.inf)])
    assert not result.successful
    assert result.reason.count(';') == 2 and 'finite' in result.reason


def test_rejection_counter_throttles():
    """Count every rejection but warn once per interval."""
    class Logger:
        def __init__(self) -> None:
            self.lines = []

        def warning(self, text: str) -> None:
            self.lines.append(text)
    now = [0.0]
    logger = Logger()
    counter = RejectionCounter(logger, 'x', interval_s=5.0, clock=lambda: now[0])
    assert counter.reject('a') and not counter.reject('b')
    now[0] = 6.0
    assert counter.reject('c')
    assert counter.count == 3 and len(logger.lines) == 2
    assert '3 rejected so far' in logger.lines[-1]


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'cd_plant_sim.node', *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)


def test_help_exits_zero():
    """Print usage with the parameter list and exit 0."""
    done = _run('--help')
    assert done.returncode == 0, done.stderr
    assert 'usage: plant_sim' in done.stdout and 'lockstep_timeout' in done.stdout


def test_bad_model_exits_non_zero_with_one_line():
    """Exit non-zero with a one-line reason for a model that does not exist."""
    done = _run('--ros-args', '-p', 'model:=no_such_machine')
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and 'no_such_machine' in lines[0], done.stderr


def test_bad_parameter_value_exits_non_zero_with_one_line():
    """Exit non-zero with a one-line reason for a bad value in the params."""
    done = _run('--ros-args', '-p', 'mode:=foo')
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and 'mode must be one of' in lines[0], done.stderr


@pytest.mark.parametrize('signum', [signal.SIGTERM, signal.SIGINT])
def test_signal_gives_a_clean_exit(signum):
    """Exit 0 after SIGTERM or SIGINT once running with the shipped params file."""
    env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_LOGGING_BUFFERED_STREAM='0')
    proc = subprocess.Popen([sys.executable, '-m', 'cd_plant_sim.node', '--ros-args',
                             '--params-file', str(ROOT / 'config' / 'paper_machine.yaml')],
                            cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    try:
        with selectors.DefaultSelector() as selector:
            selector.register(proc.stderr, selectors.EVENT_READ)
            deadline = time.monotonic() + 30.0
            line = ''
            while 'model paper_machine' not in line and time.monotonic() < deadline:
                if selector.select(timeout=1.0):
                    line = proc.stderr.readline()
                    assert line or proc.poll() is None, 'plant_sim ended early'
        assert 'model paper_machine' in line, 'plant_sim did not start'
        proc.send_signal(signum)
        code = proc.wait(timeout=20)
        assert code == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
