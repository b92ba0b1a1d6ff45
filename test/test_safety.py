"""
Safety of the loop (issue 7, item 5): limits on both sides, disabling, parameter hygiene.

In-process tests run design, svd_controller and plant_sim (lockstep) in one executor of the
private harness and judge the actuator trajectories the probe collects. The last test checks
what DDS security does on this build: the PyPI Fast DDS has no security plugins, so a node
asked to run secured must refuse to start rather than run unprotected (docs/reliability.md).
"""

import os
from pathlib import Path
import subprocess
import sys

from cd_control.nodes.svd_controller import PARAMETERS as CONTROLLER_PARAMETERS
from cd_control.nodes.svd_controller import SvdControllerNode
from cd_control.svd.controller import SvdController
from cd_core.limits import ActuatorLimits
from cd_core.metrics import two_sigma
from cd_core.model import load_model
from cd_core.ros import codec
from cd_design.design import compute_design
from cd_design.node import DesignNode
from cd_design.node import PARAMETERS as DESIGN_PARAMETERS
from cd_plant_sim.node import DATA_QOS, PlantSimNode
from cd_plant_sim.plant_params import PARAMETERS as PLANT_PARAMETERS
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_msgs.msg import Float64MultiArray, String

from ros_harness import json_of, RosHarness  # noqa: I100 - the test folder's own helper

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parent.parent
#: Best achievable 2-sigma of the default streak (test_controller), with a margin.
NEAR_BEST = 0.011  # lbs: 5.2 % above the best 0.01045 (reference_values.streak_best_two_sigma)
#: Parameters every rclpy node declares itself; not ours to describe.
RCLPY_OWN = {'use_sim_time', 'start_type_description_service'}
TOL = 1e-9


def params(**values):
    """Return parameter overrides from keyword arguments."""
    return [Parameter(name, value=value) for name, value in values.items()]


def start_loop(controller=None, plant=None):
    """Return a harness running design, svd_controller and a lockstep plant_sim."""
    world = RosHarness()
    world.design = world.add(DesignNode(context=world.context))
    world.controller = world.add(SvdControllerNode(
        context=world.context, parameter_overrides=params(**(controller or {}))))
    world.plant = world.add(PlantSimNode(context=world.context, parameter_overrides=params(
        lockstep_timeout=1.0, **(plant or {}))))
    world.setpoints = world.collect(Float64MultiArray, 'actuator_setpoints', DATA_QOS)
    world.positions = world.collect(Float64MultiArray, 'actuator_positions', DATA_QOS)
    world.profiles = world.collect(Float64MultiArray, 'profile', DATA_QOS)
    world.status = world.collect(String, 'controller/status', DATA_QOS)
    return world


def run_to(world, step):
    """Spin until plant_sim reached a step."""
    world.spin_until(lambda: world.plant.sim.step_index >= step)


def arrays(messages, n):
    """Return the messages' arrays stacked, one row per message."""
    return np.array([codec.from_msg(m, expected_shape=n) for m in messages])


@pytest.fixture
def worlds():
    """Yield a list that tests append harnesses to; every one is closed afterwards."""
    made = []
    yield made
    for world in made:
        world.close()


def known_limits_two_sigma(samples):
    """
    Return the profile 2-sigma after ``samples`` samples with the limits known to the controller.

    The pure core's loop (simulator, the design node's default design, SvdController) with plant
    and controller limits both range +-0.4 and move 0.02: the reference of "as good as". The
    controller clips: limits it does not know are the plant's, which clip too (the mode-space
    projection with the limits known ends lower, 0.133 against 0.156 here).
    """
    model = load_model('paper_machine')
    design = compute_design(model, {})
    limits = ActuatorLimits.single(minimum=-0.4, maximum=0.4, max_move=0.02)
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=20.0, limits=limits))
    controller = SvdController(design.u, design.v, design.new_mode_bank(), design.controlled,
                               limits=limits, constraint_handling='clipping')
    controller.start(sim.actuator_positions)
    for _ in range(samples):
        sim.step(controller.update(sim.profile()).setpoints)
    return two_sigma(sim.profile())


def test_controller_limits_tighter_than_the_plant(worlds):
    """Controller range +-0.5 and move 0.02 inside the plant's +-0.7: both hold at once."""
    world = start_loop(controller={'actuator_min': -0.5, 'actuator_max': 0.5,
                                   'max_move': 0.02},
                       plant={'actuator_min': -0.7, 'actuator_max': 0.7})
    worlds.append(world)
    run_to(world, 120)
    u, y = arrays(world.setpoints, 130), arrays(world.positions, 130)
    assert np.all(np.isfinite(u)) and u.min() >= -0.5 - TOL and u.max() <= 0.5 + TOL
    assert np.max(np.abs(np.diff(u, axis=0))) <= 0.02 + TOL
    assert y.min() >= -0.5 - TOL  # the plant only ever got setpoints inside -0.5
    assert u.min() == pytest.approx(-0.5)  # the streak wants -0.86: the limit really bound
    assert max(json_of(s)['saturated'] for s in world.status) > 0


def test_plant_limits_tighter_than_the_controller(worlds):
    """Plant range +-0.4 and move 0.02 inside the controller's +-0.7: no windup beyond them."""
    world = start_loop(controller={'actuator_min': -0.7, 'actuator_max': 0.7},
                       plant={'actuator_min': -0.4, 'actuator_max': 0.4,
                              'actuator_max_move': 0.02})
    worlds.append(world)
    run_to(world, 200)
    u, y = arrays(world.setpoints, 130), arrays(world.positions, 130)
    assert np.all(np.isfinite(u)) and u.min() >= -0.7 - TOL and u.max() <= 0.7 + TOL
    assert y.min() >= -0.4 - TOL and y.max() <= 0.4 + TOL
    assert np.max(np.abs(np.diff(y, axis=0))) <= 0.02 + TOL
    assert y.min() == pytest.approx(-0.4)
    # The controller re-anchors on what the plant did: its setpoints stay by the plant's
    # range instead of integrating towards its own -0.7 (or the -0.86 the streak wants), and
    # the profile is as good (1 %) as with the limits known to the controller, which the
    # pure core computes here for the same number of samples.
    assert json_of(world.status[-1])['re_anchored'] > 0
    assert u.min() >= -0.4 - 0.05, u.min()
    reference = known_limits_two_sigma(len(world.profiles) - 1)
    assert two_sigma(codec.from_msg(world.profiles[-1], 650)) <= 1.01 * reference


def test_plant_move_limit_alone_still_reaches_best(worlds):
    """Plant moves of at most 0.02 per sample, unknown to the controller: near best (5.2 %)."""
    world = start_loop(plant={'actuator_max_move': 0.02})
    worlds.append(world)
    run_to(world, 185)
    y = arrays(world.positions, 130)
    assert np.max(np.abs(np.diff(y, axis=0))) <= 0.02 + TOL
    assert two_sigma(codec.from_msg(world.profiles[-1], 650)) < NEAR_BEST


def test_disabled_holds_and_reenabling_is_bumpless(worlds):
    """enabled:=false holds every setpoint; true resumes from them; near best again (5.2 %)."""
    world = start_loop()
    worlds.append(world)
    run_to(world, 30)
    assert world.controller.set_parameters(params(enabled=False))[0].successful
    held, disabled_at = world.controller.controller.setpoints, world.plant.sim.step_index
    run_to(world, 60)
    assert world.controller.set_parameters(params(enabled=True))[0].successful
    disabled = world.plant.sim.step_index - disabled_at
    run_to(world, 250)
    u = arrays(world.setpoints, 130)
    same = np.flatnonzero(np.all(u == held, axis=1))
    first, last = same[0], same[-1]
    # Every sample answered while disabled (plus the bumpless first after), one unbroken run.
    assert last - first + 1 == same.size >= disabled >= 20
    assert np.abs(held).max() > 0.1  # it was moving when it was disabled
    moving = np.max(np.abs(np.diff(u[:first + 1], axis=0)))
    resumed = np.max(np.abs(np.diff(u[last:last + 10], axis=0)))
    assert 0 < resumed <= moving  # no bump: no bigger step than in ordinary running
    states = [json_of(s)['state'] for s in world.status]
    assert 'disabled: holding the actuators' in states and states[-1] == 'running'
    assert two_sigma(codec.from_msg(world.profiles[-1], 650)) < NEAR_BEST


def nodes_with_specs():
    """Return (node, its ParamSpecs) for the three nodes on a fresh harness."""
    world = RosHarness()
    pairs = [(world.add(DesignNode(context=world.context)), DESIGN_PARAMETERS),
             (world.add(SvdControllerNode(context=world.context)), CONTROLLER_PARAMETERS),
             (world.add(PlantSimNode(context=world.context)), PLANT_PARAMETERS)]
    return world, pairs


def test_every_parameter_has_a_description_and_numbers_a_range(worlds):
    """Describe every declared parameter: a description; for numbers, a range."""
    world, pairs = nodes_with_specs()
    worlds.append(world)
    for node, specs in pairs:
        declared = set(node._parameters) - RCLPY_OWN
        assert declared == {s.name for s in specs}, node.get_name()
        for descriptor in node.describe_parameters(sorted(declared)):
            where = f'{node.get_name()}.{descriptor.name}'
            assert len(descriptor.description) > 10, where
            if descriptor.type == Parameter.Type.DOUBLE.value:
                assert len(descriptor.floating_point_range) == 1, where
            elif descriptor.type == Parameter.Type.INTEGER.value:
                assert len(descriptor.integer_range) == 1, where


def test_structural_parameters_are_read_only(worlds):
    """Setting model, sample_time or n_frequencies is refused, also through the service."""
    world, pairs = nodes_with_specs()
    worlds.append(world)
    attempts = {'model': 'film_extruder_50', 'sample_time': 10.0, 'n_frequencies': 100}
    for node, specs in pairs:
        for spec in specs:
            if spec.name not in attempts:
                continue
            assert spec.read_only, f'{node.get_name()}.{spec.name}'
            result = node.set_parameters(params(**{spec.name: attempts[spec.name]}))[0]
            assert not result.successful and 'read-only' in result.reason
            assert node.get_parameter(spec.name).value == spec.default
    client = AsyncParameterClient(world.probe, 'svd_controller')
    assert client.wait_for_services(timeout_sec=10.0)
    response = world.spin_for(client.set_parameters(params(sample_time=10.0)))
    assert not response.results[0].successful and response.results[0].reason


def test_security_requested_on_this_build_refuses_to_start(tmp_path):
    """ROS_SECURITY_ENABLE with a keystore: the PyPI Fast DDS cannot, and the node won't run."""
    enclave = tmp_path / 'keystore' / 'enclaves' / 'cd_control' / 'svd_controller'
    enclave.mkdir(parents=True)
    for name in ('identity_ca.cert.pem', 'cert.pem', 'key.pem', 'permissions_ca.cert.pem',
                 'governance.p7s', 'permissions.p7s'):
        (enclave / name).write_text('placeholder: this build cannot read it anyway\n')
    env = dict(os.environ, ROS_SECURITY_ENABLE='true', ROS_SECURITY_STRATEGY='Enforce',
               ROS_SECURITY_KEYSTORE=str(tmp_path / 'keystore'),
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get('PYTHONPATH', '')]))
    done = subprocess.run(
        [sys.executable, '-m', 'cd_control.nodes.svd_controller', '--ros-args', '--enclave',
         '/cd_control/svd_controller'], env=env, cwd=ROOT, capture_output=True, text=True,
        timeout=60)
    assert done.returncode != 0
    # If this fails because the node started, the build gained DDS security: replace this
    # test by one that an unauthorized publisher cannot publish actuator_setpoints.
    assert "doesn't have the security libraries" in done.stderr, done.stderr[-2000:]
    last = done.stderr.strip().splitlines()[-1]
    assert 'Traceback' not in done.stderr and last.startswith('svd_controller: cannot start'), \
        done.stderr[-2000:]


def test_constraint_handling_retunes_live_and_bumplessly(worlds):
    """constraint_handling clipping then back: accepted, in the status, no jump; bad refused."""
    limits = {'actuator_min': -0.5, 'actuator_max': 0.5, 'max_move': 0.05, 'max_bending': 0.1}
    world = start_loop(controller=limits, plant={'actuator_min': -0.5, 'actuator_max': 0.5})
    worlds.append(world)
    node = world.controller
    assert node.get_parameter('constraint_handling').value == 'mode_space'  # the default
    run_to(world, 30)
    for handling in ('clipping', 'mode_space'):
        before = node.controller.setpoints
        assert node.set_parameters(params(constraint_handling=handling))[0].successful
        assert node.controller.constraint_handling == handling
        np.testing.assert_array_equal(node.controller.setpoints, before)  # re-anchored there
        start = world.plant.sim.step_index
        run_to(world, start + 5)
        assert json_of(world.status[-1])['constraint_handling'] == handling
    result = node.set_parameters(params(constraint_handling='dykstra'))[0]
    assert not result.successful and node.controller.constraint_handling == 'mode_space'
    u = arrays(world.setpoints, 130)
    assert np.max(np.abs(np.diff(u, axis=0))) <= 0.05 + TOL  # no jump at either switch
