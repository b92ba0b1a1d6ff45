"""
svd_controller on the coater whose beams differ in dead time: plant_sim and the controller.

The coater (config/models/coater_two_dead_times.yaml): blade 30 s, steam box 60 s, tau 40 s;
at T = 15 s the controller holds the blade's commands 2 samples so that every pair is p_0(s),
theta_0 = 60 s. References: the default steady-state ``predict`` (cd_control.predict), the
issue's 2 %; the nominal loop of one mode of the p_0 design (test_dead_time.py, written there
from eq. 25, 31); the exact sampled robust-stability limit of p_0 (cd_design.harmonic_tuning,
theta 60 s written here from the model file, not read from the code under test).
"""

from dataclasses import replace
import json

from cd_control.nodes.mpc_controller import MpcControllerNode
from cd_control.nodes.svd_controller import SvdControllerNode
from cd_control.predict.steady_state import predict
from cd_core.model import load_model
from cd_core.ros.params import ParameterSpecError
from cd_core.ros.qos import DATA_QOS
from cd_core.weights import Weights
from cd_design.design_files import save_design
from cd_design.design_types import design_hash, read_only
from cd_design.harmonic_tuning import exact_fastest_robust_lambda
from cd_design.sampled_tuning import sampled_fastest_robust_lambda
from cd_design.stacked import model_design, stacked_problem
from cd_plant_sim.node import PlantSimNode
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import String
from test_dead_time import LAMBDA_S, nominal_mode_response, T_S  # noqa: I100 - test helper

pytestmark = pytest.mark.ros

COATER = Parameter('model', value='coater_two_dead_times')
PERIOD = Parameter('sample_time', value=T_S)
SAMPLES = 60


def coater_case(folder):
    """Return (model, profile, u0) and write them as plant_sim's files: no limit binds."""
    model = load_model('coater_two_dead_times')
    limits = model.limits()
    rng = np.random.default_rng(7)
    z = [np.linspace(0.0, 1.0, b.n_zones) for b in model.beams]
    u0 = np.concatenate([0.2 * np.sin(2 * np.pi * z[0]) * 40.0,
                         50.0 + 20.0 * np.cos(2 * np.pi * 1.5 * z[1])])
    delta = np.concatenate([4.0 * np.sin(2 * np.pi * (1.2 * z[0] + 0.2)),
                            6.0 * np.sin(2 * np.pi * (0.7 * z[1] + 0.5))])
    assert np.all(u0 + delta < limits.upper) and np.all(u0 + delta > limits.lower)
    profile = -model.interaction_matrix() @ delta + 0.02 * rng.standard_normal(model.n_bins)
    np.save(folder / 'profile.npy', profile)
    np.savetxt(folder / 'u0.txt', u0)
    return model, profile, u0


def test_done_when_the_compensated_coater_loop_settles_at_the_prediction(harness, tmp_path):
    """
    plant_sim and svd_controller with the coater's per-pair dynamics, T = 15 s, 60 samples.

    The controller (its own start-up design of p_0, lambda 170 s, epsilon 0) ends at the
    default ``predict`` within 2 %, and settles as p_0's nominal loop does: with no limit
    binding the reachable error falls as s[k] of one mode's nominal loop, so at sample k the
    2-sigma of measurement p is within 2 |s[k]| ||U^T W_y e_0|| / weight_p of the predicted
    one (|std(a + b) - std(a)| <= rms(b); W_y weighs on-sheet bins by weight_p / sqrt(N_p)),
    checked at every sample the status reports. At sample 60 that bound is 0.3 % (coat
    weight) and 0.15 % (moisture) of the predicted 2-sigma, inside the 2 %; the loop is
    within 2.3e-6 and 5e-7 of it there (seen; 1.2e-5 asserted). The status and /diagnostics
    of both nodes show the delays applied.
    """
    model, profile, u0 = coater_case(tmp_path)
    plant = harness.add(PlantSimNode(context=harness.context, parameter_overrides=[
        COATER, PERIOD, Parameter('disturbance', value='step_profile'),
        Parameter('disturbance_file', value=str(tmp_path / 'profile.npy')),
        Parameter('positions_file', value=str(tmp_path / 'u0.txt'))]))
    diagnostics = harness.collect(DiagnosticArray, '/diagnostics', 10)
    statuses = harness.collect(String, 'svd_controller/status', DATA_QOS)
    ctl = harness.add(SvdControllerNode(context=harness.context, parameter_overrides=[
        COATER, PERIOD, Parameter('use_design_tuning', value=False),
        Parameter('lambda', value=LAMBDA_S), Parameter('epsilon', value=0.0)]))
    wanted = {'svd_controller: control loop', 'plant_sim: simulation'}
    harness.spin_until(lambda: ctl.samples >= SAMPLES + 1 and wanted <= {
        s.name for a in diagnostics for s in a.status}, timeout_s=90.0)
    problem = stacked_problem(model)
    predicted = predict(problem, profile, u0)
    reach = np.linalg.norm(problem.svd.u.T @ (problem.output_scale * (problem.target - profile)))
    s = nominal_mode_response(ctl.samples + 1)
    expected = [2 * np.std(predicted.profile[part][meas.on_sheet])
                for meas, part in zip(model.measurements, model.measurement_slices())]
    weights = [meas.weight for meas in model.measurements]
    checked = 0
    for report in (json.loads(msg.data) for msg in statuses):
        if report['state'] != 'running':
            continue
        k = report['samples'] - 1  # the status of the profile of sample k
        for got, want, weight in zip(report['two_sigma'], expected, weights):
            # 1e-12 of it: the round-off of two 2-sigmas once the bound is far below it.
            assert abs(got - want) <= 2 * abs(s[k]) * reach / weight + 1e-12 * want, k
        if k >= SAMPLES:  # the claim is 2 %: 2.3e-6 (coat weight) reached at 60 (seen)
            checked += 1
            assert report['two_sigma'] == pytest.approx(expected, rel=1.2e-5), k
    assert checked >= 1 and len(statuses) >= SAMPLES / 2
    for want, weight, start in zip(expected, weights, [2 * np.std(profile[p][m.on_sheet])
                                   for m, p in zip(model.measurements,
                                                   model.measurement_slices())]):
        assert 2 * abs(s[SAMPLES]) * reach / weight < 0.02 * want < 0.1 * start
    status = json.loads(statuses[-1].data)
    assert status['state'] == 'running' and status['rejected_profiles'] == 0
    assert status['saturated'] == 0 and status['mu_rs'] < 1.0
    applied = status['dead_time_compensation']
    assert applied['beam_delay_samples'] == {'blade': 2, 'steam_box': 0}
    assert applied['measurement_delay_samples'] == {'coat_weight': 0, 'moisture': 0}
    assert applied['theta_s'] == 60.0 and applied['added_delay_s']['moisture/blade'] == 30.0
    entry = next(s for a in reversed(diagnostics) for s in a.status
                 if s.name == 'svd_controller: control loop')
    values = {kv.key: kv.value for kv in entry.values}
    assert values['compensation_theta_s'] == '60'
    assert values['compensation_beam_delay_samples'] == str({'blade': 2, 'steam_box': 0})
    assert plant.status()['rejected_setpoints'] == 0


def p0_limit_s() -> float:
    """Return the exact robust-stability lambda limit of p_0: theta 60 s, tau 40 s, T 15 s."""
    start = sampled_fastest_robust_lambda(60.0, 40.0, T_S, Weights(), 'pi')
    return exact_fastest_robust_lambda(60.0, 40.0, T_S, Weights(), 'pi', start_s=start)


def test_the_live_gate_uses_p0_on_the_coater(harness):
    """
    Below p_0's exact limit (167.1 s) lambda is refused, naming it; 2 % above it is taken.

    150 s is above the blade's own limit (theta 30 s: 127.2 s): a gate on the pairs' faster
    dynamics would take it.
    """
    limit = p0_limit_s()
    blade = exact_fastest_robust_lambda(30.0, 40.0, T_S, Weights(), 'pi', start_s=100.0)
    assert blade < 150.0 < 0.98 * limit
    ctl = harness.add(SvdControllerNode(context=harness.context,
                                        parameter_overrides=[COATER, PERIOD]))
    before = ctl.get_parameter('lambda').value
    for value in (150.0, 0.98 * limit):
        (result,) = ctl.set_parameters([Parameter('lambda', value=value)])
        assert not result.successful, value
        assert f'robust-stability limit {limit:.1f} s' in result.reason
        assert ctl.get_parameter('lambda').value == before
    (result,) = ctl.set_parameters([Parameter('lambda', value=1.02 * limit)])
    assert result.successful, result.reason
    assert ctl.status()['mu_rs'] < 1.0


def test_a_design_of_other_delays_is_refused(harness, tmp_path):
    """A coater design whose blade is not delayed: refused live with both delays named."""
    model = load_model('coater_two_dead_times')
    design = model_design(model, {'sample_time': T_S, 'epsilon': 0.0, 'method': 'imc_pi',
                                  'lambda': 200.0})
    other = replace(design, extras={**design.extras,
                                    'beam_delay_samples': read_only(np.zeros(2))})
    object.__setattr__(other, 'design_hash', design_hash(other))
    save_design(other, tmp_path / 'other')
    save_design(design, tmp_path / 'own')
    ctl = harness.add(SvdControllerNode(context=harness.context,
                                        parameter_overrides=[COATER, PERIOD]))
    (result,) = ctl.set_parameters([Parameter('design_file', value=str(tmp_path / 'other'))])
    assert not result.successful
    assert 'beam blade 0' in result.reason and 'beam blade 2' in result.reason
    (result,) = ctl.set_parameters([Parameter('design_file', value=str(tmp_path / 'own'))])
    assert result.successful, result.reason
    assert ctl.design.design_hash == design.design_hash


def test_a_period_that_cannot_compensate_is_refused_at_start(harness):
    """T = 20 s cannot delay the blade 30 s by whole samples: the reason, no node; MPC too."""
    for node_class in (SvdControllerNode, MpcControllerNode):
        with pytest.raises(ParameterSpecError, match='cannot be compensated to one p.s.: beam '
                                                     'blade needs a delay of 30 s = 1.5 samples'):
            node_class(context=harness.context,
                       parameter_overrides=[COATER, Parameter('sample_time', value=20.0)])


def start_coater_plant(harness, folder, extra=()):
    """Start plant_sim on coater_case's step and positions; return it and its recorded steps."""
    model, profile, u0 = coater_case(folder)
    plant = harness.add(PlantSimNode(context=harness.context, parameter_overrides=[
        COATER, PERIOD, Parameter('disturbance', value='step_profile'),
        Parameter('disturbance_file', value=str(folder / 'profile.npy')),
        Parameter('positions_file', value=str(folder / 'u0.txt')), *extra]))
    realized = []
    step = plant.sim.step
    plant.sim.step = lambda setpoints: realized.append(step(setpoints)) or realized[-1]
    return model, profile, u0, plant, realized


def start_coater_loop(harness, folder, node_class=SvdControllerNode, plant=(), controller=()):
    """Start plant_sim and svd_controller (lambda 170 s) on the coater case; record each step."""
    model, profile, u0, sim, realized = start_coater_plant(harness, folder, plant)
    ctl = harness.add(node_class(context=harness.context, parameter_overrides=[
        COATER, PERIOD, Parameter('use_design_tuning', value=False),
        Parameter('lambda', value=LAMBDA_S), Parameter('epsilon', value=0.0), *controller]))
    return model, profile, u0, sim, ctl, realized


def disable_then_enable(harness, ctl, realized, u0, atol):
    """
    Disable ``ctl`` mid-move, check the actuators hold (to ``atol``), enable it again.

    Return (the held positions, the index in ``realized`` of the first sample enabled). An
    answer already on its way at the switch is still applied: the hold starts with the next.
    """
    (result,) = ctl.set_parameters([Parameter('enabled', value=False)])
    assert result.successful
    off = len(realized)
    harness.spin_until(lambda: len(realized) >= off + 5, timeout_s=60.0)
    held = realized[off]
    assert np.max(np.abs(held - u0)) > 0.1  # it was moving
    for positions in realized[off + 1:]:
        np.testing.assert_allclose(positions, held, rtol=0, atol=atol)
    (result,) = ctl.set_parameters([Parameter('enabled', value=True)])
    assert result.successful
    return held, len(realized)


def test_disable_holds_at_once_and_enable_restarts_from_the_positions(harness, tmp_path):
    """
    Disabled mid-move the actuators stop at once (the blade's commands in flight wait).

    Enabled again, the first setpoints are the positions (the blade's delay refilled with
    them, the steam box's command bumpless): the realized positions repeat exactly (up to
    the scaling's round trip u -> W_u u -> u, 1e-12). The lagging positions are never taken
    for a plant reset (``re_anchored`` 0), and the loop still ends at ``predict`` (1.2e-5,
    as above).
    """
    model, profile, u0, plant, ctl, realized = start_coater_loop(harness, tmp_path)
    harness.spin_until(lambda: len(realized) >= 8, timeout_s=60.0)
    held, on = disable_then_enable(harness, ctl, realized, u0, atol=1e-12)
    harness.spin_until(lambda: len(realized) >= on + 80, timeout_s=90.0)
    np.testing.assert_allclose(realized[on], held, rtol=0, atol=1e-12)
    # A disabled answer may still have been on its way at the switch: the blade's first two
    # enabled setpoints are the positions either way (its delay of 2 samples, refilled).
    blade = slice(0, model.beams[0].n_zones)
    np.testing.assert_allclose(realized[on + 1][blade], held[blade], rtol=0, atol=1e-12)
    assert np.max(np.abs(realized[on + 3] - held)) > 1e-3  # and it moves on
    status = ctl.status()
    assert status['re_anchored'] == 0 and status['rejected_profiles'] == 0
    predicted = predict(stacked_problem(model), profile, u0)
    assert status['two_sigma'] == pytest.approx(
        [2 * np.std(predicted.profile[part][meas.on_sheet])
         for meas, part in zip(model.measurements, model.measurement_slices())], rel=1.2e-5)
