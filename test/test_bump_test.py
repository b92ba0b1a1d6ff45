"""
The ``bump_test`` node and the ``identify`` command on bags.

plant_sim runs a model file written here (not shipped) in lockstep with noise; bump_test
excites it and records the bag; ``identify`` fits it. Reference values are the true model's
(test_identify.SHRUNK). Errors: another writer on actuator_setpoints, a plan beyond the limits,
bags without inputs, with NaN, with profiles of different sizes: a clear message, no file.
"""

import json

from cd_control.bags.identify_bag import read_experiment
from cd_control.bags.recorder import BagRecorder, RecorderConfig
from cd_control.launch.identify import main as identify_main
from cd_control.nodes.bump_test import BumpTestNode
from cd_core.model import load_model
from cd_core.ros.codec import to_msg
from cd_plant_sim.node import DATA_QOS, PlantSimNode
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from ros_harness import json_of, RosHarness
from std_msgs.msg import Float64MultiArray
from test_identify import SHRUNK
import yaml

pytestmark = pytest.mark.ros
ARRAY = 'std_msgs/msg/Float64MultiArray'


@pytest.fixture
def model_file(tmp_path):
    """Write the unshipped shrinkage plant to a model file."""
    path = tmp_path / 'shrunk.yaml'
    path.write_text(yaml.safe_dump(SHRUNK))
    return path


def run_bump_test(model_file, bag, extra=(), probe_writer=False):
    """Run plant_sim (lockstep, noise 0.05) and bump_test; return the outcome and positions."""
    harness = RosHarness()
    try:
        harness.add(PlantSimNode(context=harness.context, parameter_overrides=[
            Parameter('model', value=str(model_file)), Parameter('noise_std', value=0.05),
            Parameter('disturbance', value='none'), Parameter('lockstep_timeout', value=0.0)]))
        if probe_writer:
            harness.probe.create_publisher(Float64MultiArray, 'actuator_setpoints', DATA_QOS)
            harness.spin_until(lambda: harness.probe.count_subscribers('actuator_setpoints'))
        node = harness.add(BumpTestNode(context=harness.context, parameter_overrides=[
            Parameter('bag', value=str(bag)), Parameter('mode', value='prbs'),
            Parameter('duration', value=4800.0), Parameter('bit_period', value=60.0),
            Parameter('spacing', value=10), Parameter('pre', value=60.0),
            Parameter('settle', value=400.0), Parameter('actuator_units', value='percent'),
            Parameter('profile_units', value='g/m2'), *extra]))
        return harness.spin_for(node.done, 60.0), node
    finally:
        harness.close()


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_bump_test_then_identify(model_file, tmp_path, storage, capsys):
    """The chain of executables identifies the unshipped plant within the issue's tolerances."""
    bag = tmp_path / 'bump'
    outcome, node = run_bump_test(model_file, bag, [Parameter('storage', value=storage)])
    assert outcome == 'done'
    experiment = read_experiment(bag)
    inputs = experiment.data.inputs
    np.testing.assert_array_equal(inputs[-1], node.start_positions)  # back where they were
    assert np.max(np.abs(inputs - node.start_positions)) == pytest.approx(1.0, abs=1e-12)
    out = tmp_path / 'model.yaml'
    assert identify_main([str(bag), '--out', str(out)]) == 0
    true, identified = load_model(model_file), load_model(out)
    # The estimated dead time, unrounded (measured 0.012 s off).
    assert identified.theta_s == pytest.approx(true.theta_s, abs=0.1)
    assert identified.tau_s == pytest.approx(true.tau_s, rel=0.05)
    assert identified.damped_cosine.width_lanes == pytest.approx(13.0, rel=0.05)
    rms = np.sqrt(np.mean((identified.actuator_centres - true.actuator_centres) ** 2))
    assert rms < 0.5
    peak_true = np.max(true.interaction_matrix(), axis=0)
    peak_ident = np.max(identified.interaction_matrix(), axis=0)
    np.testing.assert_allclose(peak_ident, peak_true, rtol=0.05)
    assert identified.units.measurement == 'g/m2'
    report = json.loads((tmp_path / 'model_report' / 'identification.json').read_text())
    assert report['units'] == {'actuator': 'percent', 'measurement': 'g/m2'}
    assert sorted(report['plots']) == ['mapping.png', 'residuals.png', 'responses.png',
                                       'step_response.png']
    assert 'g/m2' in capsys.readouterr().out


def test_bump_test_refuses_a_second_writer(model_file, tmp_path):
    """Another publisher of actuator_setpoints: bump_test refuses and records nothing."""
    outcome, _ = run_bump_test(model_file, tmp_path / 'bag', probe_writer=True)
    assert outcome.startswith('refused') and 'test_probe' in outcome
    assert not (tmp_path / 'bag').exists()


def test_bump_test_refuses_a_plan_beyond_the_limits(model_file, tmp_path):
    """A bump that would leave the actuator range is refused before anything moves."""
    outcome, _ = run_bump_test(model_file, tmp_path / 'bag',
                               [Parameter('actuator_max', value=0.5)])
    assert outcome.startswith('refused') and 'outside' in outcome


def write_bag(path, profiles, setpoints=None, experiment=None):
    """Write a bag of profile (and setpoint) messages, one per 20 s, and an experiment record."""
    recorder = BagRecorder(RecorderConfig(path))
    recorder.start()
    recorder.add_topic('/profile', ARRAY)
    if experiment is not None:
        from std_msgs.msg import String
        recorder.add_topic('/bump_test/experiment', 'std_msgs/msg/String')
        recorder.write('/bump_test/experiment', 0, serialize_message(String(data=experiment)))
    if setpoints is not None:
        recorder.add_topic('/actuator_setpoints', ARRAY)
    for k, profile in enumerate(profiles):
        recorder.write('/profile', k * 20 * 10 ** 9, serialize_message(to_msg(profile)))
        if setpoints is not None:
            recorder.write('/actuator_setpoints', k * 20 * 10 ** 9 + 1,
                           serialize_message(to_msg(setpoints[k], 'actuator')))
    recorder.close()


@pytest.mark.parametrize('case, reason', [
    ('no_inputs', 'neither actuator_positions nor actuator_setpoints'),
    ('nan', 'NaN'),
    ('sizes', 'different sizes'),
    ('missing', 'no such bag'),
    ('still', 'no excitation'),
    ('record', 'cannot be decoded'),
    ('no_dither', 'holds no dither plan')])
def test_identify_refuses_bad_bags(tmp_path, capsys, case, reason):
    """A bag identify cannot use: exit 1, the reason on one line, no model file."""
    bag = tmp_path / 'bag'
    profiles = [np.zeros(40) for _ in range(30)]
    setpoints = [np.zeros(8) for _ in range(30)]
    if case == 'nan':
        profiles[5][3] = np.nan
    if case == 'sizes':
        profiles[7] = np.zeros(41)
    if case != 'missing':
        records = {'record': '{"mode": "dither", "plan": ',
                   'no_dither': '{"mode": "dither", "plan": {"groups": [[0]]}}'}
        write_bag(bag, profiles, None if case == 'no_inputs' else setpoints, records.get(case))
    out = tmp_path / 'model.yaml'
    assert identify_main([str(bag), '--out', str(out)]) == 1
    err = capsys.readouterr().err
    assert reason in err and err.count('\n') == 1
    assert not out.exists() and not (tmp_path / 'model_report').exists()


def test_demo_identify_chain(tmp_path, capsys):
    """The demo scenario: identified against true within tolerances, loop within 5 %."""
    from cd_control.launch.demo_identify import run_identify_chain, TRUE_MODEL
    import sys
    result = run_identify_chain(tmp_path, 20.0, sys.stderr)
    compare = result['compare']
    assert compare['theta_s'] == pytest.approx(compare['true_theta_s'], abs=1.0)  # 1/20 sample
    assert abs(compare['tau_relative_error']) < 0.05
    assert compare['centres_rms_lanes'] < 0.5
    assert compare['gain_max_relative_error'] < 0.05
    width = result['report']['response']['damped_cosine']['width_lanes']
    assert width == pytest.approx(TRUE_MODEL['response']['width_lanes'], rel=0.05)
    assert result['two_sigma_identified'] == pytest.approx(result['two_sigma_true'], rel=0.05)
    assert 'identified' in capsys.readouterr().out


def relayed_loop(bump_parameters, seconds_after=200.0):
    """Run design, svd_controller (relayed), bump_test and plant_sim; return what happened."""
    from cd_control.nodes.svd_controller import SvdControllerNode
    from cd_design.node import DesignNode
    from rclpy.parameter_client import AsyncParameterClient
    from std_msgs.msg import String
    world = RosHarness()
    try:
        world.add(DesignNode(context=world.context))
        controller = world.add(SvdControllerNode(context=world.context, cli_args=[
            '--ros-args', '-r', 'actuator_setpoints:=controller/actuator_setpoints',
            '-r', 'actuator_positions:=controller/actuator_positions']))
        status = world.collect(String, 'controller/status', DATA_QOS)
        client = AsyncParameterClient(world.probe, 'svd_controller')
        assert client.wait_for_services(timeout_sec=10.0)
        bump = world.add(BumpTestNode(context=world.context,
                                      parameter_overrides=bump_parameters))
        # plant_sim last: in lockstep its first profile must find bump_test listening.
        plant = world.add(PlantSimNode(context=world.context, parameter_overrides=[
            Parameter('lockstep_timeout', value=0.0), Parameter('noise_std', value=0.01)]))
        outcome = world.spin_for(bump.done, 120.0)
        end = plant.sim.step_index
        world.spin_until(lambda: plant.sim.step_index >= end + seconds_after / 20.0)
        states = [json_of(s)['state'] for s in status]
        return outcome, bump, states, controller.get_parameter('enabled').value
    finally:
        world.close()


def test_takeover_disables_the_controller_and_hands_back(tmp_path):
    """A relayed controller is disabled during the bumps and enabled again afterwards."""
    outcome, bump, states, enabled = relayed_loop([
        Parameter('bag', value=str(tmp_path / 'bag')), Parameter('mode', value='spaced'),
        Parameter('amplitude', value=0.5), Parameter('duration', value=200.0),
        Parameter('settle', value=200.0), Parameter('pre', value=40.0),
        Parameter('takeover', value=True)])
    assert outcome == 'done' and bump.state == 'relaying'
    assert any(s.startswith('disabled') for s in states)
    assert states[-1] == 'running' and enabled
    experiment = read_experiment(tmp_path / 'bag')
    deviation = experiment.data.inputs - bump.start_positions
    np.testing.assert_allclose(np.abs(deviation).max(), 0.5, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(experiment.data.inputs[-1], bump.start_positions)


def test_dither_under_the_running_controller_then_identify(tmp_path):
    """Closed loop through the nodes: dither on the relayed controller, then identify."""
    bag, out = tmp_path / 'bag', tmp_path / 'model.yaml'
    outcome, bump, states, enabled = relayed_loop([
        Parameter('bag', value=str(bag)), Parameter('mode', value='dither'),
        Parameter('amplitude', value=0.2), Parameter('duration', value=7200.0),
        Parameter('bit_period', value=60.0), Parameter('settle', value=0.0),
        Parameter('pre', value=0.0)], seconds_after=0.0)
    assert outcome == 'done' and enabled
    assert 'disabled: holding the actuators' not in states  # the controller kept running
    assert identify_main([str(bag), '--out', str(out), '--response', 'table']) == 0
    identified, true = load_model(out), load_model('paper_machine')
    # Measured: 0.07 s off, tau 1.6 %, centres 0.012 lane RMS; the dead time held at 5x.
    assert identified.theta_s == pytest.approx(true.theta_s, abs=0.35)
    assert identified.tau_s == pytest.approx(true.tau_s, rel=0.05)
    rms = np.sqrt(np.mean((identified.actuator_centres - true.actuator_centres) ** 2))
    assert rms < 0.5


def test_executables_chain_on_an_unshipped_model(model_file, tmp_path):
    """plant_sim and bump_test as processes, then identify: the issue's 'checked by' run."""
    import subprocess
    from test_installed import installed, installed_env
    env = installed_env()
    plant = subprocess.Popen([installed('plant_sim'), '--ros-args', '-p',
                              f'model:={model_file}', '-p', 'noise_std:=0.05', '-p',
                              'disturbance:=none', '-p', 'lockstep_timeout:=0.0'],
                             env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        bump = subprocess.run([installed('bump_test'), '--ros-args', '-p',
                               f'bag:={tmp_path / "bag"}', '-p', 'mode:=prbs', '-p',
                               'duration:=4800.0', '-p', 'bit_period:=60.0', '-p',
                               'spacing:=10', '-p', 'settle:=400.0'],
                              env=env, capture_output=True, text=True, timeout=120)
    finally:
        plant.terminate()
        plant.wait(timeout=30)
    assert bump.returncode == 0, bump.stderr
    out = tmp_path / 'model.yaml'
    done = subprocess.run([installed('identify'), str(tmp_path / 'bag'), '--out', str(out)],
                          env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    true, identified = load_model(model_file), load_model(out)
    assert identified.theta_s == pytest.approx(true.theta_s, abs=0.1)  # measured 0.012 s off
    assert identified.tau_s == pytest.approx(true.tau_s, rel=0.05)
    assert identified.damped_cosine.width_lanes == pytest.approx(13.0, rel=0.05)
    rms = np.sqrt(np.mean((identified.actuator_centres - true.actuator_centres) ** 2))
    assert rms < 0.5
    np.testing.assert_allclose(np.max(identified.interaction_matrix(), axis=0),
                               np.max(true.interaction_matrix(), axis=0), rtol=0.05)


def damped_cosine_pairs(rows):
    """Return response entries of (measurement, beam, gain, width, theta_s, tau_s) rows."""
    return [{'measurement': m, 'beam': b, 'edge_padding': 'none',
             'response': {'shape': 'damped_cosine', 'gain': g, 'width_lanes': w,
                          'attenuation': 1.5, 'divergence': 0.2},
             'mapping': {'rule': 'shrinkage', 'shrinkage': 1.0},
             'dynamics': {'theta_s': theta, 'tau_s': tau}} for m, b, g, w, theta, tau in rows]


#: A two-beam, two-measurement machine no shipped file describes; caliper ignores the water.
TWO_BEAMS = {
    'name': 'two_beam_test_plant',
    'beams': [{'name': 'steam', 'n_zones': 20}, {'name': 'water', 'n_zones': 12}],
    'measurements': [{'name': 'moisture', 'n_bins': 120}, {'name': 'caliper', 'n_bins': 80}],
    'responses': damped_cosine_pairs((('moisture', 'steam', -0.8, 10.0, 60.0, 40.0),
                                      ('moisture', 'water', 0.6, 16.0, 40.0, 30.0),
                                      ('caliper', 'steam', 0.5, 8.0, 80.0, 50.0)))
    + [{'measurement': 'caliper', 'beam': 'water', 'response': 'none',
        'dynamics': {'tau_s': 20.0}}]}


def test_bump_test_on_a_multi_beam_machine(tmp_path):
    """
    bump_test drives each beam in turn on plant_sim; identify finds every pair from the bag.

    Reference: the plant's own model file (plant_sim simulates it exactly, whole-sample dead
    times). Measured: blocks within 1.02 %, dead times within 0.19 s, tau within 0.91 %; the
    absent pair none. Tolerances 5x (the blocks' is the 5 % asked).
    """
    model_file = tmp_path / 'two_beams.yaml'
    model_file.write_text(yaml.safe_dump(TWO_BEAMS))
    bag = tmp_path / 'bag'
    outcome, _ = run_bump_test(model_file, bag, [
        Parameter('beams', value='steam,water'),
        Parameter('measurements', value='moisture,caliper'),
        Parameter('duration', value=3600.0)])
    assert outcome == 'done'
    out = tmp_path / 'model.yaml'
    assert identify_main([str(bag), '--out', str(out)]) == 0
    true, identified = load_model(model_file), load_model(out)
    assert identified.pair('caliper', 'water').response is None
    assert_pairs(true, identified, 0.05, 1.0, 0.045)


def assert_pairs(true, identified, block_rtol, theta_atol_s, tau_rtol):
    """Assert every acting pair's block (2-norm, relative; a number or one per pair name)."""
    for pair in true.pairs:
        if pair.response is None:
            continue
        found = identified.pair(pair.measurement, pair.beam)
        error = np.linalg.norm(found.block - pair.block) / np.linalg.norm(pair.block)
        limit = block_rtol[pair.name] if isinstance(block_rtol, dict) else block_rtol
        assert error < limit, f'{pair.name}: block {error:.4f} off'
        assert found.theta_s == pytest.approx(pair.theta_s, abs=theta_atol_s)
        assert found.tau_s == pytest.approx(pair.tau_s, rel=tau_rtol)
