"""
The multi-beam nodes: plant_sim on a multi-beam model and svd_controller in lockstep.

Reference values: the steady-state QPs of cd_control.predict.steady_state (checked against
independent
closed loops in test_beams_steady_state.py) and the issue's 2 % agreement.
"""

import json
import subprocess

from beam_cases import shared_beam_cfg  # noqa: I100
from beam_loop import start_beam_plant  # noqa: I100 - the test folder's helper
from cd_control.nodes.svd_controller import ManagedSvdControllerNode, SvdControllerNode
from cd_control.predict.steady_state import predict
from cd_core.ros import codec
from cd_core.ros.qos import DATA_QOS
from cd_design.stacked import stacked_problem
from cd_plant_sim.node import PlantSimNode
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray, String
from test_installed import installed, installed_env  # noqa: I100 - test folder helper
import yaml

pytestmark = pytest.mark.ros


def test_done_when_the_two_beam_loop_ends_at_the_default_prediction(harness, tmp_path):
    """
    plant_sim + svd_controller on moisture_two_beams, as the contract starts them.

    The plant starts from a measured profile and positions given as files; the controller is
    started with the model and the plant's sample time alone (its own start-up design, the
    mu-optimal lambda, epsilon 0, mode_space) and ends at the default ``predict``
    (svd_constrained, every mode). The claim is 2 %; after 60 samples the loop is within
    2.5e-4 .. 2.7e-4 of it (seen): 1.5e-3 (5x).
    Both nodes report on /diagnostics.
    """
    model, profile, u0, plant = start_beam_plant(harness, tmp_path)
    diagnostics = harness.collect(DiagnosticArray, '/diagnostics', 10)
    ctl = harness.add(SvdControllerNode(context=harness.context, parameter_overrides=[
        Parameter('model', value='moisture_two_beams'), Parameter('sample_time', value=30.0)]))
    statuses = harness.collect(String, 'svd_controller/status', DATA_QOS)
    wanted = {'svd_controller: control loop', 'plant_sim: simulation'}
    harness.spin_until(lambda: ctl.samples >= 60 and wanted <= {
        s.name for a in diagnostics for s in a.status}, timeout_s=60.0)
    predicted = predict(stacked_problem(model), profile, u0)  # the defaults
    sheet = model.on_sheet()
    settled = plant.sim.settled_profile()
    assert 2 * np.std(settled[sheet]) == pytest.approx(2 * np.std(predicted.profile[sheet]),
                                                       rel=1.5e-3)
    status = json.loads(statuses[-1].data)
    assert status['state'] == 'running' and status['rejected_profiles'] == 0
    assert status['constraint_handling'] == 'mode_space' and status['epsilon'] == 0.0
    assert status['modes_controlled'] == model.n_zones
    assert status['mu_rs'] < 1.0  # the start-up design's lambda is robustly stable
    assert set(status['zones_at_limit']) == {'devronizer', 'hood_dampers'}
    # Zones at their range, as the prediction counts them (a third of them, the premise).
    assert sum(status['zones_at_limit'].values()) == pytest.approx(
        np.count_nonzero(predicted.at_limit), abs=3)
    assert plant.status()['rejected_setpoints'] == 0


def test_managed_on_two_beams_holds_until_active(harness, tmp_path):
    """--managed on a multi-beam model: inactive holds every beam where it is, active runs."""
    model, profile, u0, plant = start_beam_plant(harness, tmp_path)
    ctl = harness.add(ManagedSvdControllerNode(context=harness.context, parameter_overrides=[
        Parameter('model', value='moisture_two_beams'), Parameter('sample_time', value=30.0)]))
    ctl.trigger_configure()
    harness.spin_until(lambda: plant.sim.step_index >= 5, timeout_s=60.0)
    assert ctl.status()['lifecycle'] == 'inactive' and ctl.status()['samples'] == 0
    # Held: no move but the rounding of the scaling's round trip u -> W_u u -> u (7e-15 seen).
    np.testing.assert_allclose(plant.sim.actuator_positions, u0, rtol=0, atol=1e-12)
    ctl.trigger_activate()
    harness.spin_until(lambda: ctl.samples >= 60, timeout_s=60.0)
    predicted = predict(stacked_problem(model), profile, u0)
    sheet = model.on_sheet()
    # From the held start, as from the first sample (the test above): 1.5e-3.
    assert 2 * np.std(plant.sim.settled_profile()[sheet]) == pytest.approx(
        2 * np.std(predicted.profile[sheet]), rel=1.5e-3)


def test_two_measurements_one_topic_each(harness, tmp_path):
    """
    Moisture and weight sharing a beam: two profile topics, both at the QP's 2-sigma.

    At lambda 60 s the loop is within 3e-11 of it after 40 samples and 4e-9 after 30 (seen):
    1e-8 allows a sample of lag between the count and the profile received.
    """
    cfg_path = tmp_path / 'shared.yaml'
    cfg_path.write_text(yaml.safe_dump(shared_beam_cfg()))
    model_parameter = Parameter('model', value=str(cfg_path))
    model, profile, u0, _ = start_beam_plant(harness, tmp_path, 'shared_beam', model_parameter)
    ctl = harness.add(SvdControllerNode(context=harness.context, parameter_overrides=[
        model_parameter, Parameter('use_design_tuning', value=False),
        Parameter('lambda', value=60.0), Parameter('allow_nonrobust', value=True)]))
    received = {name: harness.collect(Float64MultiArray, f'profile/{name}', DATA_QOS)
                for name in ('moisture', 'weight')}
    harness.spin_until(lambda: ctl.samples >= 40, timeout_s=120.0)
    predicted = predict(stacked_problem(model), profile, u0, 'svd_constrained', epsilon=0.0)
    for meas, part in zip(model.measurements, model.measurement_slices()):
        final = codec.from_msg(received[meas.name][-1])
        assert final.size == meas.n_bins
        expected = 2 * np.std(predicted.profile[part][meas.on_sheet])
        assert 2 * np.std(final[meas.on_sheet]) == pytest.approx(expected, rel=1e-8)


def test_bad_setpoints_are_refused_and_counted(harness):
    """A setpoint of the wrong length or with NaN is counted; the plant does not step."""
    plant = harness.add(PlantSimNode(context=harness.context, parameter_overrides=[
        Parameter('model', value='moisture_two_beams')]))
    publisher = harness.probe.create_publisher(Float64MultiArray,
                                               'actuator_setpoints/devronizer', DATA_QOS)
    harness.spin_until(lambda: publisher.get_subscription_count() > 0)
    publisher.publish(codec.to_msg(np.zeros(90), 'actuator'))
    publisher.publish(codec.to_msg(np.full(91, np.nan), 'actuator'))
    harness.spin_until(lambda: plant.status()['rejected_setpoints'] == 2)
    assert plant.sim.step_index == 0


@pytest.mark.parametrize('name', ['svd_controller'])
def test_installed_executables_answer_help_and_refuse_bad_models(name):
    """Each executable answers --help (exit 0) and refuse a bad model with exit 2, one line."""
    done = subprocess.run([installed(name), '--help'], capture_output=True, text=True,
                          timeout=60, env=installed_env())
    assert done.returncode == 0 and 'usage' in done.stdout.lower()
    done = subprocess.run([installed(name), '--ros-args', '-p', 'model:=no_such_machine'],
                          capture_output=True, text=True, timeout=60, env=installed_env())
    assert done.returncode == 2 and 'no_such_machine' in done.stderr
    assert done.stderr.strip().count('\n') == 0


def test_positions_sent_again_while_the_answer_is_overdue(harness, tmp_path):
    """
    A positions subscriber matched after a sample went out still gets that sample's positions.

    A controller waits for its first positions before it answers; without the repeat the
    lockstep stalls when its positions subscription matched late. The profile is not repeated.
    """
    model, _, _, plant = start_beam_plant(harness, tmp_path)
    profiles = harness.collect(Float64MultiArray, 'profile/moisture', DATA_QOS)  # starts it
    harness.spin_until(lambda: len(profiles) >= 1)
    late = {beam.name: harness.collect(Float64MultiArray, f'actuator_positions/{beam.name}',
                                       DATA_QOS) for beam in model.beams}
    harness.spin_until(lambda: all(late.values()), timeout_s=30.0)
    for beam, part in zip(model.beams, model.beam_slices()):
        np.testing.assert_array_equal(codec.from_msg(late[beam.name][-1]),
                                      plant.sim.actuator_positions[part])
    assert len(profiles) == 1 and plant.sim.step_index == 0
