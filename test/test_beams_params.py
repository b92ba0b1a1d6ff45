"""
Live parameters of svd_controller on a multi-beam model: validated on set, applied in one step.

Reference values: bumpless means the first setpoints after a change equal the last ones before
(the controller re-anchors, cd_control.svd.controller.SvdController.start / set_modes); the loop's
end is the steady-state QP of cd_control.predict.steady_state (independent of lambda, module
docstring): the issue asks 2 %; after 80 samples at lambda 60 s the loops are within 2e-13 of
it (seen), so 1e-10; the refusals' reasons are the node's own checks (robust-stability mu of
cd_design.design, eq. 35).
"""

import math

from beam_loop import start_beam_plant  # noqa: I100 - the test folder's helper
from cd_control.nodes.svd_controller import SvdControllerNode
from cd_control.predict.steady_state import predict
from cd_core.model import load_model
from cd_core.ros import codec
from cd_core.ros.qos import DATA_QOS
from cd_design.stacked import stacked_problem
import numpy as np
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray
from ros_harness import RosHarness  # noqa: I100 - test folder helper

pytestmark = pytest.mark.ros
#: The two-beam machine at the node's own lambda of 60 s (sampled mu about 2: forced).
TWO_BEAMS = (Parameter('model', value='moisture_two_beams'),
             Parameter('use_design_tuning', value=False), Parameter('lambda', value=60.0),
             Parameter('allow_nonrobust', value=True))


def recording(ctl):
    """Return the list that gets the controller's setpoints (actuator units) every sample."""
    recorded = []
    publish = ctl._publish_setpoints

    def record(setpoints):
        recorded.append(ctl.scaling.actuators(setpoints))
        publish(setpoints)
    ctl._publish_setpoints = record
    return recorded


@pytest.fixture(name='loop')
def fixture_loop(tmp_path):
    """Yield (harness, model, profile, u0, plant, controller, setpoints recorded per sample)."""
    harness = RosHarness()
    model, profile, u0, plant = start_beam_plant(harness, tmp_path)
    ctl = harness.add(SvdControllerNode(context=harness.context, parameter_overrides=[
        *TWO_BEAMS, Parameter('constraint_handling', value='clipping')]))
    recorded = recording(ctl)
    yield harness, model, profile, u0, plant, ctl, recorded
    harness.close()


def _run(harness, ctl, samples):
    target = ctl.samples + samples
    harness.spin_until(lambda: ctl.samples >= target, timeout_s=120.0)


def _set(ctl, **values):
    results = ctl.set_parameters([Parameter(k, value=v) for k, v in values.items()])
    return results[0] if len(results) == 1 else results


def _two_sigma(model, profile):
    return 2 * np.std(profile[model.on_sheet()])


def test_switches_are_bumpless_and_end_where_predicted(loop):
    """constraint_handling, lambda, epsilon changed while moving: no bump, then the prediction."""
    harness, model, profile, u0, plant, ctl, recorded = loop
    _run(harness, ctl, 2)
    for change in ({'constraint_handling': 'mode_space'}, {'lambda': 600.0},
                   {'lambda': 60.0, 'epsilon': 0.0}):
        before = len(recorded)
        moving = np.max(np.abs(recorded[before - 1] - recorded[before - 2]))
        # % of a zone's range: the loop is still moving (after two samples at lambda 600 s
        # the move was 0.024 in one run, above 0.1 in others), 2e6 x the bump tolerance.
        assert moving > 0.01
        result = ctl.set_parameters_atomically([Parameter(k, value=v)
                                                for k, v in change.items()])
        assert result.successful, result.reason
        _run(harness, ctl, 2)
        # The re-anchored request lies on the limits to rounding: the projection's QP gives
        # them back to its tolerance (1.1e-9 % seen at 100 %: 5x that).
        np.testing.assert_allclose(recorded[before], recorded[before - 1], rtol=0, atol=5e-9)
    assert ctl.status()['constraint_handling'] == 'mode_space'
    _run(harness, ctl, 80)
    predicted = predict(stacked_problem(model), profile, u0, 'svd_constrained')
    assert _two_sigma(model, plant.sim.settled_profile()) == pytest.approx(
        _two_sigma(model, predicted.profile), rel=1e-10)


def test_disabled_holds_the_beams_and_resumes_bumplessly(loop):
    """Disabled: the setpoints stay where the beams are; true again starts from there."""
    harness, model, profile, u0, plant, ctl, recorded = loop
    _run(harness, ctl, 10)
    assert _set(ctl, enabled=False).successful
    before = len(recorded)
    held_at = recorded[before - 1]  # the last setpoints (the plant may not have them yet)
    _run(harness, ctl, 10)
    for setpoints in recorded[before:]:
        np.testing.assert_allclose(setpoints, held_at, rtol=0, atol=1e-9)
    np.testing.assert_allclose(plant.sim.actuator_positions, held_at, rtol=0, atol=1e-9)
    assert ctl.status()['state'] == 'disabled: holding the actuators'
    assert not ctl.status()['enabled']
    assert _set(ctl, enabled=True).successful
    before = len(recorded)
    _run(harness, ctl, 80)
    np.testing.assert_allclose(recorded[before], held_at, rtol=0, atol=1e-9)
    predicted = predict(stacked_problem(model), profile, u0, 'svd_clipping')
    assert _two_sigma(model, plant.sim.settled_profile()) == pytest.approx(
        _two_sigma(model, predicted.profile), rel=1e-10)


def test_epsilon_retunes_the_modes_live(loop):
    """Epsilon switches modes off and on live, without a jump; the count follows sigma."""
    harness, model, profile, u0, plant, ctl, recorded = loop
    sigma = ctl.design.sigma
    _run(harness, ctl, 100)  # settled, against the limits: the moves are tiny
    assert np.max(np.abs(recorded[-1] - recorded[-2])) < 1e-6
    for epsilon in (0.2 * float(sigma[0]), 0.0):  # and back while moving
        before = len(recorded)
        assert _set(ctl, epsilon=epsilon).successful
        _run(harness, ctl, 2)
        # The modes switched off stop pushing against the limits: re-anchored, no jump.
        np.testing.assert_allclose(recorded[before], recorded[before - 1], rtol=0, atol=1e-9)
        assert ctl.status()['modes_controlled'] == int(np.count_nonzero(sigma > epsilon))
    assert ctl.status()['modes_controlled'] == sigma.size


def test_zones_off_control_switch_bumplessly_and_hold(loop):
    """actuators_off_control mid-run: no bump, the zones hold, the loop ends as predicted."""
    harness, model, profile, u0, plant, ctl, recorded = loop
    off = [3, 17, 40, 41, 42, 60, 88, 92, 97, 101]  # both beams
    _run(harness, ctl, 3)
    before = len(recorded)
    assert _set(ctl, actuators_off_control=off).successful
    at_switch = recorded[before - 1]  # the last setpoints: where the beams go and hold
    _run(harness, ctl, 80)
    np.testing.assert_allclose(recorded[before], recorded[before - 1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(plant.sim.actuator_positions[off], at_switch[off], rtol=0,
                               atol=1e-9)
    assert ctl.status()['modes_controlled'] == model.n_zones - len(off)
    assert ctl.status()['off_control'] == off
    held = np.isin(np.arange(model.n_zones), off)
    disturbance = profile - model.interaction_matrix() @ u0
    measured = disturbance + model.interaction_matrix() @ at_switch
    predicted = predict(stacked_problem(model), measured, at_switch, 'svd_clipping', held=held)
    assert _two_sigma(model, plant.sim.settled_profile()) == pytest.approx(
        _two_sigma(model, predicted.profile), rel=1e-10)
    assert _set(ctl, actuators_off_control=[]).successful
    _run(harness, ctl, 2)
    assert ctl.status()['modes_controlled'] == model.n_zones


#: Refused sets and a word of each reason (the node's own checks, and the specs' ranges).
REFUSED = [
    ({'actuators_off_control': [105]}, 'outside 0 .. 104'),
    ({'actuators_off_control': [4, 4]}, 'repeat'),
    ({'actuators_off_control': 'all'}, 'list of integers'),
    ({'lambda': 30.0, 'allow_nonrobust': False}, 'below the robust-stability limit'),
    ({'lambda': 0.0}, 'lambda'),
    ({'max_move': 1.0}, 'max_move: not for a multi-beam model'),
    ({'cleanup_trim': 3}, 'cleanup_trim: not for a multi-beam model'),
    ({'epsilon': 1.0}, 'leaves no mode controlled'),
    ({'constraint_handling': 'projection'}, 'constraint_handling'),
    ({'lambda': -5.0}, 'lambda'),
]


def test_bad_values_are_refused_with_a_reason(loop):
    """A refused set changes nothing and says why (one loop for every case: none changes it)."""
    harness, model, profile, u0, plant, ctl, recorded = loop
    for values, reason in REFUSED:
        before = {k: ctl.get_parameter(k).value for k in values}
        result = ctl.set_parameters_atomically([Parameter(k, value=v)
                                                for k, v in values.items()])
        assert not result.successful and reason in result.reason, (values, result.reason)
        assert {k: ctl.get_parameter(k).value for k in values} == before
        assert ctl.status()['modes_controlled'] == ctl.design.sigma.size


def test_a_nonrobust_lambda_is_refused_at_start(harness):
    """Starting with lambda 60 s (sampled mu about 2 on this plant) needs allow_nonrobust."""
    with pytest.raises(ValueError, match='not robustly stable'):
        SvdControllerNode(context=harness.context, parameter_overrides=list(TWO_BEAMS[:3]))


@pytest.mark.parametrize('name,value', [('actuator_max', 50.0), ('cleanup_missing', 'fill')])
def test_a_parameter_that_does_not_apply_is_refused_at_start(harness, name, value):
    """The limits are the model file's, the clean-up a single measurement's: named, refused."""
    with pytest.raises(ValueError, match=f'{name}: not for a multi-beam model'):
        SvdControllerNode(context=harness.context, parameter_overrides=[
            TWO_BEAMS[0], Parameter(name, value=value)])


def test_a_stuck_zone_of_either_beam_is_found_and_taken_off(harness, tmp_path):
    """Zones 20 (devronizer) and 93 (hood_dampers) stick at sample 5: found, taken off, held."""
    stuck = [20, 93]  # both still moving at sample 5
    model, profile, u0, plant = start_beam_plant(
        harness, tmp_path, 'two_beams', Parameter('stuck_zones', value=stuck),
        Parameter('faults_from_step', value=5))
    ctl = harness.add(SvdControllerNode(context=harness.context, parameter_overrides=[
        *TWO_BEAMS, Parameter('auto_off_control', value=True)]))
    recorded = recording(ctl)
    _run(harness, ctl, 40)
    status = ctl.status()
    # The detector compares in actuator units (stuck_tolerance 1e-3 of a % or of a kW).
    assert status['off_control'] == stuck and status['state'] == 'running'
    assert status['modes_controlled'] == model.n_zones - len(stuck)
    # Off control, they are held where they stuck (to the scaling's rounding).
    np.testing.assert_allclose(np.array(recorded[-10:])[:, stuck],
                               np.tile(plant.sim.actuator_positions[stuck], (10, 1)),
                               rtol=0, atol=1e-9)


def test_the_stale_watchdog_holds_every_beam(harness):
    """No profile within stale_timeout: every beam gets its held setpoints, the state says so."""
    model = load_model('moisture_two_beams')
    ctl = harness.add(SvdControllerNode(context=harness.context, parameter_overrides=list(
        TWO_BEAMS)))
    received = {b.name: harness.collect(Float64MultiArray, f'actuator_setpoints/{b.name}',
                                        DATA_QOS) for b in model.beams}
    u0 = np.linspace(10.0, 90.0, model.n_zones)  # inside every range
    for beam, part in zip(model.beams, model.beam_slices()):
        ctl.topics._on_positions(beam.name, codec.to_msg(u0[part], 'actuator'))
    assert ctl.controller.started
    ctl._last_profile_time = -math.inf
    ctl._on_watchdog()
    harness.spin_until(lambda: all(received.values()))
    assert ctl.status()['state'].startswith('stale')
    for beam, part in zip(model.beams, model.beam_slices()):
        # The positions it started on, through the scaling and back (rounding only).
        np.testing.assert_allclose(codec.from_msg(received[beam.name][-1]), u0[part], rtol=0,
                                   atol=1e-12)
