"""
mpc_controller on a multi-beam model (the beam topics) with the plant of that model.

Reference values: the steady-state QP of ``predict --controller mpc``
(cd_control.predict.steady_state,
the minimiser of q s1 ||G_s x - b||^2 + p ||D2 x||^2 over the limits) and the issue's 2 %.
"""

import json

from beam_loop import start_beam_plant  # noqa: I100 - the test folder's helper
from cd_control.launch.predict import main as predict_main
from cd_control.nodes.mpc_controller import MpcControllerNode
from cd_control.predict.steady_state import predict
from cd_core.health import WARN
from cd_core.ros import codec
from cd_core.ros.qos import DATA_QOS
from cd_design.stacked import stacked_problem
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

pytestmark = pytest.mark.ros


def _loop(harness, tmp_path, **mpc_parameters):
    model, profile, u0, plant = start_beam_plant(harness, tmp_path)
    ctl = harness.add(MpcControllerNode(context=harness.context, parameter_overrides=[
        Parameter(name, value=value) for name, value in
        {'model': 'moisture_two_beams', **mpc_parameters}.items()]))
    return model, profile, u0, plant, ctl


@pytest.mark.parametrize('picketing', [0.0, 0.05])
def test_mpc_node_settles_where_predicted(harness, tmp_path, picketing):
    """Two beams in lockstep: the MPC's loop ends within 2 % of predict --controller mpc."""
    model, profile, u0, plant, ctl = _loop(harness, tmp_path, picketing_weight=picketing)
    profiles = harness.collect(Float64MultiArray, 'profile/moisture', DATA_QOS)
    harness.spin_until(lambda: ctl.samples >= 60, timeout_s=120.0)
    predicted = predict(stacked_problem(model), profile, u0, 'mpc', picketing=picketing)
    sheet = model.on_sheet()
    final = codec.from_msg(profiles[-1])
    # The figure of the predict executable itself, from the same files.
    np.savetxt(tmp_path / 'profile.txt', profile)
    assert predict_main(['moisture_two_beams', '--profile', str(tmp_path / 'profile.txt'),
                         '--positions', str(tmp_path / 'u0.txt'), '--controller', 'mpc',
                         '--picketing', str(picketing), '--out', str(tmp_path / 'out'),
                         '--no-plots']) == 0
    summary = json.loads((tmp_path / 'out' / 'prediction.json').read_text())
    expected = summary['measurements'][0]['two_sigma_after']
    assert expected == pytest.approx(2 * np.std(predicted.profile[sheet]), rel=1e-9)
    assert 2 * np.std(final[sheet]) == pytest.approx(expected, rel=0.02)
    # The limits decide: about a third of the zones end at one, as the prediction says.
    at_limit = sum(ctl.status()['zones_at_limit'].values())
    assert at_limit == pytest.approx(np.count_nonzero(predicted.at_limit), abs=3)
    assert at_limit > model.n_zones / 5
    assert ctl.status()['rejected_inputs'] == 0 and plant.status()['rejected_setpoints'] == 0


def test_mpc_node_disabled_holds_the_beams(harness, tmp_path, capfd):
    """Disabled holds the beams at their positions; true again (logged) reaches the prediction."""
    arrays = harness.collect(DiagnosticArray, '/diagnostics', 10)
    model, profile, u0, plant, ctl = _loop(harness, tmp_path, enabled=False)
    harness.spin_until(lambda: ctl.samples >= 5)
    # /diagnostics: the loop's entry, at WARN while it holds the beams.
    harness.spin_until(lambda: any(s.name == 'mpc_controller: control loop'
                                   for a in arrays for s in a.status), timeout_s=30.0)
    entry = [s for a in arrays for s in a.status if s.name == 'mpc_controller: control loop'][-1]
    assert entry.level == bytes([WARN]) and 'disabled' in entry.message
    np.testing.assert_allclose(plant.sim.actuator_positions, u0, rtol=0, atol=1e-12)
    assert ctl.status()['state'].startswith('disabled')
    result = ctl.set_parameters([Parameter('enabled', value=True)])[0]
    assert result.successful
    assert 'enabled: False -> True' in capfd.readouterr().err  # the retune at INFO
    start = ctl.samples
    harness.spin_until(lambda: ctl.samples >= start + 40, timeout_s=60.0)
    # Back on control from where the beams were held: the profile goes where predicted (the
    # setpoints' weak directions, damped by the move weight, converge more slowly).
    predicted = predict(stacked_problem(model), profile, u0, 'mpc')
    sheet = model.on_sheet()
    after = plant.sim.settled_profile()
    assert 2 * np.std(after[sheet]) == pytest.approx(2 * np.std(predicted.profile[sheet]),
                                                     rel=0.02)


def test_mpc_node_refuses_a_bad_weight(harness):
    """A negative move weight is refused at start with the parameter's name."""
    with pytest.raises(Exception, match='move_weight'):
        MpcControllerNode(context=harness.context,
                          parameter_overrides=[Parameter('model', value='moisture_two_beams'),
                                               Parameter('move_weight', value=-1.0)])


def test_mpc_node_refuses_single_beam_limits_on_a_multi_beam_model(harness):
    """The limit parameters do not apply to a multi-beam model (its file has them): refused."""
    with pytest.raises(Exception, match='max_bending'):
        MpcControllerNode(context=harness.context,
                          parameter_overrides=[Parameter('model', value='moisture_two_beams'),
                                               Parameter('max_bending', value=1.0)])
