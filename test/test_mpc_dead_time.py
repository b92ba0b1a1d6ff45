"""
mpc_controller on the coater whose beams differ in dead time: the prediction and the loop.

The coater (config/models/coater_two_dead_times.yaml): blade 30 s, steam box 60 s, tau 40 s;
at T = 15 s the blade's commands wait 2 samples and the MPC predicts every pair with p_0(s),
theta_0 = 60 s = 4 samples. References: the per-pair plant stepped here from the model
file's dead times (y_mb[j+1] = a y_mb[j] + (1 - a) G_mb u_b[j - theta_mb / T], the exact
zero-order-hold sampling of a whole-sample FOPDT); the ``mpc`` steady-state ``predict``
(cd_control.predict), where the MPC settles once its moves stop.
"""

import json

from cd_control.mpc.controller import model_mpc, MpcConfig
from cd_control.nodes.mpc_controller import MpcControllerNode
from cd_control.predict.steady_state import predict
from cd_control.svd.dead_time import DeadTimeCompensation
from cd_core.model import load_model
from cd_core.ros.qos import DATA_QOS
from cd_design.stacked import stacked_problem
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import String
from test_dead_time_nodes import disable_then_enable, start_coater_plant  # noqa: I100 - helpers

T_S = 15.0
TAU_S = 40.0
#: The model file's dead times per beam (both of a beam's pairs share it), seconds.
THETA_S = {'blade': 30.0, 'steam_box': 60.0}
P0_SAMPLES = 4  # theta_0 = 60 s at T = 15 s


def per_pair_response(model, published, u0, samples):
    """Return y[j], j = 0 .. samples, of the per-pair plant settled at u0 (published: u[j])."""
    pole = np.exp(-T_S / TAU_S)
    gain = model.interaction_matrix()
    out = np.zeros((samples + 1, model.n_bins))
    for beam, cols in zip(model.beams, model.beam_slices()):
        delay = int(THETA_S[beam.name] / T_S)
        state = u0[cols].copy()  # the lagged input of every pair of this beam
        out[0] += gain[:, cols] @ state
        for j in range(samples):
            applied = published[j - delay][cols] if j >= delay else u0[cols]
            state = pole * state + (1 - pole) * applied
            out[j + 1] += gain[:, cols] @ state
    return out


def test_the_mpc_prediction_with_the_delays_is_the_per_pair_plant():
    """
    The MPC's p_0 prediction of its commands equals the plant the delayed commands drive.

    Random commands for 12 samples, then one held over the horizon: the MPC's predicted
    profiles at k + 4 + i, i = 1 .. 8, equal the per-pair plant's response to the published
    (delayed) vectors within 1e-13 of the profile's scale (round-off: 5e-16 seen; the margin
    is for other summation orders). The same commands published without the delay miss it
    by more than 1 % (the check can fail).
    """
    model = load_model('coater_two_dead_times')
    mpc = model_mpc(model, T_S, MpcConfig())
    comp = DeadTimeCompensation.of(model, T_S)
    assert comp.delays == ((2, 0), (0, 0))
    assert mpc.dynamics.delay == P0_SAMPLES and mpc.dynamics.fraction == 0.0
    rng = np.random.default_rng(3)
    u0 = np.concatenate([np.zeros(30), np.full(20, 50.0)])
    commands = [u0 + rng.normal(0.0, [5.0] * 30 + [10.0] * 20) for _ in range(13)]
    mpc.start(u0)
    comp.commands.fill(u0)
    published = []
    for k, command in enumerate(commands):
        mpc.update(np.zeros(model.n_bins), commands[k - 1] if k else u0)
        if k < len(commands) - 1:
            published.append(comp.commands.push(command))
    last, horizon = len(commands) - 1, mpc.config.horizon
    predicted = mpc.prediction(commands[-1])
    for _ in range(P0_SAMPLES + horizon):  # the last command held from sample `last` on
        published.append(comp.commands.push(commands[-1]))
    truth = per_pair_response(model, published, u0, last + P0_SAMPLES + horizon)
    on = model.on_sheet()
    want = truth[last + P0_SAMPLES + 1:][:, on]
    scale = np.max(np.abs(want))
    np.testing.assert_allclose(predicted[:, on], want, rtol=0, atol=1e-13 * scale)
    assert np.all(np.isnan(predicted[:, ~on]))
    undelayed = per_pair_response(model, commands[:-1] + [commands[-1]] * (P0_SAMPLES + horizon),
                                  u0, last + P0_SAMPLES + horizon)
    assert np.max(np.abs(undelayed[last + P0_SAMPLES + 1:][:, on] - want)) > 0.01 * scale


COATER = Parameter('model', value='coater_two_dead_times')
PERIOD = Parameter('sample_time', value=T_S)
SAMPLES = 40


def sheet_two_sigmas(model, profile):
    """Return each measurement's 2-sigma on its sheet of a stacked profile."""
    return [2 * np.std(profile[part][meas.on_sheet])
            for meas, part in zip(model.measurements, model.measurement_slices())]


@pytest.mark.ros
def test_the_compensated_coater_mpc_loop_settles_at_the_prediction(harness, tmp_path):
    """
    plant_sim and mpc_controller on the coater at T = 15 s end at the ``mpc`` ``predict``.

    No limit binds (coater_case), so with its moves stopped the loop sits at the minimiser
    the prediction computes. From sample 40 on every status's 2-sigma per measurement is
    within 2e-9 of the predicted one (2.8e-10 seen at 40, falling to a floor of 7.5e-12 by
    50: round-off of the QP and the 2-sigma); the last within 5e-11. The status and
    /diagnostics show the delays applied, and no setpoint was refused by the plant.
    """
    model, profile, u0, plant, _ = start_coater_plant(harness, tmp_path)
    diagnostics = harness.collect(DiagnosticArray, '/diagnostics', 10)
    statuses = harness.collect(String, 'mpc_controller/status', DATA_QOS)
    ctl = harness.add(MpcControllerNode(context=harness.context,
                                        parameter_overrides=[COATER, PERIOD]))
    wanted = {'mpc_controller: control loop', 'plant_sim: simulation'}
    harness.spin_until(lambda: ctl.samples >= SAMPLES + 20 and wanted <= {
        s.name for a in diagnostics for s in a.status}, timeout_s=90.0)
    expected = sheet_two_sigmas(model, predict(stacked_problem(model), profile, u0,
                                               strategy='mpc').profile)
    starts = sheet_two_sigmas(model, profile)
    assert all(want < 0.3 * start for want, start in zip(expected, starts))  # it acts
    reports = [json.loads(msg.data) for msg in statuses]
    settled = [r for r in reports if r['state'] == 'running' and r['samples'] >= SAMPLES]
    assert len(settled) >= 10
    for report in settled:
        assert report['two_sigma'] == pytest.approx(expected, rel=2e-9), report['samples']
    status = reports[-1]
    assert status['two_sigma'] == pytest.approx(expected, rel=5e-11)
    assert status['rejected_inputs'] == 0 and status['saturated'] == 0
    delays = {'blade': 2, 'steam_box': 0}  # the blade's 30 s to the steam box's 60 s, T 15 s
    assert status['dead_time_compensation'] == {
        'theta_s': 60.0, 'tau_s': TAU_S, 'beam_delay_samples': delays,
        'measurement_delay_samples': {'coat_weight': 0, 'moisture': 0},
        'added_delay_s': {'coat_weight/blade': 30.0, 'moisture/blade': 30.0,
                          'moisture/steam_box': 0.0}}
    values = {kv.key: kv.value for kv in next(
        s for a in reversed(diagnostics) for s in a.status
        if s.name == 'mpc_controller: control loop').values}
    assert (values['compensation_theta_s'], values['compensation_beam_delay_samples']) == (
        '60', str(delays))
    assert plant.status()['rejected_setpoints'] == 0


@pytest.mark.ros
def test_disable_holds_at_once_and_enable_restarts_from_the_positions(harness, tmp_path):
    """
    Disabled mid-move the actuators stop at once (the blade's commands in flight wait).

    Enabled again, the blade's first two setpoints are the positions (its command line
    refilled with them): the realized positions repeat exactly (the node publishes the
    positions themselves), the steam box's moves start from them (inside max_move, the plant
    refuses none). 50 samples after enabling the loop is at ``predict``'s MPC optimum within
    2e-10 (3.3e-11 seen).
    """
    model, profile, u0, plant, realized = start_coater_plant(harness, tmp_path)
    ctl = harness.add(MpcControllerNode(context=harness.context,
                                        parameter_overrides=[COATER, PERIOD]))
    harness.spin_until(lambda: len(realized) >= 6, timeout_s=60.0)
    held, on = disable_then_enable(harness, ctl, realized, u0, atol=0.0)
    harness.spin_until(lambda: len(realized) >= on + SAMPLES + 10, timeout_s=90.0)
    blade = slice(0, model.beams[0].n_zones)
    # A disabled answer may still have been on its way at the switch: the blade's first two
    # enabled setpoints are the positions either way (its delay of 2 samples, refilled).
    for positions in realized[on:on + 2]:
        np.testing.assert_array_equal(positions[blade], held[blade])
    assert np.max(np.abs(realized[on + 3] - held)) > 1e-3  # and it moves on
    expected = sheet_two_sigmas(model, predict(stacked_problem(model), profile, u0,
                                               strategy='mpc').profile)
    status = ctl.status()
    assert status['two_sigma'] == pytest.approx(expected, rel=2e-10)
    assert status['rejected_inputs'] == 0 and plant.status()['rejected_setpoints'] == 0
