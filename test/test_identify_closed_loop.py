"""
Closed-loop identification of a multi-beam machine: the dither on top of a running controller.

plant_sim runs a 2 x 2 machine written here (not shipped; one pair absent, shrinkage mappings)
in lockstep with noise; the multi-beam svd_controller runs on it, its output and positions
remapped per beam into bump_test, which dithers every beam at once (each its own PRBS) on top of
the controller's setpoints; ``identify`` fits every pair from the bag. Reference values: the
plant's own model file. The pairs share their dynamics because svd_controller's per-mode design
needs one p(s) for the whole machine (a machine whose pairs' dead times differ needs the
controller's dead-time compensation).
"""

import json

from cd_control.bags.identify_bag import read_experiment
from cd_control.bags.recorder import BagRecorder, RecorderConfig
from cd_control.launch.identify import main as identify_main
from cd_control.nodes.bump_test import BumpTestNode
from cd_control.nodes.svd_controller import SvdControllerNode
from cd_core.model import load_model
from cd_core.ros.codec import from_msg, to_msg
from cd_core.ros.qos import DATA_QOS
from cd_identify.closed_loop import identify_closed_loop
from cd_identify.data import IdentifyError
from cd_identify.identify import IdentifyOptions
from cd_plant_sim.node import PlantSimNode
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from ros_harness import RosHarness
from std_msgs.msg import Float64MultiArray, String
from test_bump_test import assert_pairs, damped_cosine_pairs
import yaml

BEAMS, MEASUREMENTS = ('steam', 'water'), ('moisture', 'caliper')
THETA_S, TAU_S, T_S = 40.0, 40.0, 20.0
#: A 2 x 2 machine no shipped file describes; caliper ignores the water.
MACHINE = {
    'name': 'closed_loop_two_beams',
    'beams': [{'name': 'steam', 'n_zones': 20, 'minimum': -10.0, 'maximum': 10.0},
              {'name': 'water', 'n_zones': 12, 'minimum': -10.0, 'maximum': 10.0}],
    'measurements': [{'name': 'moisture', 'n_bins': 80}, {'name': 'caliper', 'n_bins': 60}],
    'responses': damped_cosine_pairs((m, b, g, w, THETA_S, TAU_S) for m, b, g, w in (
        ('moisture', 'steam', -0.8, 8.0), ('moisture', 'water', 0.6, 12.0),
        ('caliper', 'steam', 0.5, 8.0)))
    + [{'measurement': 'caliper', 'beam': 'water', 'response': 'none'}]}  # no dynamics: none


#: bump_test's dither on top of the controller: +/-1 on 10 combs per beam, 3 samples at rest first.
DITHER = {'mode': 'dither', 'amplitude': 1.0, 'duration': 4000.0, 'bit_period': 60.0,
          'spacing': 10, 'pre': 60.0, 'settle': 0.0}


def under_the_controller(model_file, bag, bump_parameters):
    """
    Run plant_sim, the remapped svd_controller and bump_test; return what happened.

    Returns the outcome, bump_test (with ``relayed_steam``, the steam positions it sent the
    controller), the controller's states (its status) and ``enabled``.
    """
    remaps = ['--ros-args']
    for beam in BEAMS:
        for role in ('actuator_setpoints', 'actuator_positions'):
            remaps += ['-r', f'{role}/{beam}:=controller/{role}/{beam}']
    world = RosHarness()
    try:
        controller = world.add(SvdControllerNode(
            context=world.context, cli_args=remaps, parameter_overrides=[
                Parameter('model', value=str(model_file)),
                Parameter('sample_time', value=T_S)]))
        status = world.collect(String, 'svd_controller/status', DATA_QOS)
        relayed = world.collect(Float64MultiArray, 'controller/actuator_positions/steam',
                                DATA_QOS)
        bump = world.add(BumpTestNode(context=world.context, parameter_overrides=[
            Parameter('bag', value=str(bag)), Parameter('sample_time', value=T_S),
            Parameter('beams', value=','.join(BEAMS)),
            Parameter('measurements', value=','.join(MEASUREMENTS))] + [
            Parameter(name, value=value) for name, value in bump_parameters.items()]))
        # plant_sim last: in lockstep its first profile must find bump_test listening.
        world.add(PlantSimNode(context=world.context, parameter_overrides=[
            Parameter('model', value=str(model_file)), Parameter('sample_time', value=T_S),
            Parameter('lockstep_timeout', value=0.0), Parameter('noise_std', value=0.01),
            Parameter('disturbance', value='none')]))
        outcome = world.spin_for(bump.done, 120.0)
        if bump_parameters.get('takeover'):  # until the hand-back is served and running
            world.spin_until(lambda: controller.get_parameter('enabled').value and json.loads(
                status[-1].data)['state'] == 'running')
        states = [json.loads(m.data)['state'] for m in status]
        bump.relayed_steam = [from_msg(m) for m in relayed]
        return outcome, bump, states, controller.get_parameter('enabled').value
    finally:
        world.close()


@pytest.mark.ros
def test_closed_loop_dither_identifies_every_pair(tmp_path):
    """
    Every beam dithered at once under the running controller; identify finds every pair.

    203 samples of 20 s, dither +/-1 on 10 combs per beam, noise 0.01 (a bump's peak response
    is 0.5 to 0.8). Measured: blocks within 0.14 %, 0.19 %, 0.28 % of the truth, dead times
    within 0.037 s, tau within 0.15 %; the absent pair none. Tolerances 5x: blocks 1.4 %, dead
    time 0.19 s, tau 0.75 %. The controller's own moves are 28 % of the dither's (RMS).
    """
    model_file = tmp_path / 'machine.yaml'
    model_file.write_text(yaml.safe_dump(MACHINE))
    bag, out = tmp_path / 'bag', tmp_path / 'model.yaml'
    outcome, bump, states, _ = under_the_controller(model_file, bag, DITHER)
    assert outcome == 'done' and not any(s.startswith('disabled') for s in states)
    # The controller ran through the test (its status of the last sample may come too late).
    assert states.count('running') >= bump.plan.n_samples - 1
    experiment = read_experiment(bag)
    record = experiment.experiment
    assert record['beams'] == {'steam': 20, 'water': 12} and record['mode'] == 'dither'
    signals = np.asarray(record['plan']['signals'])
    assert signals.shape == (203, 20)  # 10 combs on each beam, one PRBS each
    # Independent sequences per beam: no comb of one beam repeats one of the other.
    assert np.max(np.abs(np.corrcoef(signals[3:].T)[:10, 10:])) < 0.5
    # The controller saw its own setpoints, without the dither: each positions message it got
    # is the start or a setpoint sent less that sample's dither (to rounding).
    steam = MACHINE['beams'][0]['n_zones']
    without = [bump.start_positions[:steam]] + [
        experiment.inputs['steam'][k] - bump.plan.offsets(k)[:steam]
        for k in range(len(experiment.inputs['steam']))]
    assert len(bump.relayed_steam) >= bump.plan.n_samples - 1
    assert max(min(np.max(np.abs(r - w)) for w in without) for r in bump.relayed_steam) < 1e-9
    assert identify_main([str(bag), '--out', str(out), '--max-delay-samples', '5']) == 0
    true, identified = load_model(model_file), load_model(out)
    assert identified.pair('caliper', 'water').response is None
    # Written without dynamics (none invented); the file loads (above) with theta, tau NaN.
    written = yaml.safe_load(out.read_text())['responses']
    assert {'measurement': 'caliper', 'beam': 'water', 'response': 'none'} in written
    assert np.isnan(identified.pair('caliper', 'water').tau_s)
    assert_pairs(true, identified, 0.014, 0.19, 0.0075)
    report = json.loads((tmp_path / 'model_report' / 'identification.json').read_text())
    none = next(p for p in report['pairs'] if p['response'] == 'none')
    assert 'no response above the noise' in none['reason']
    # The report draws every identified pair's plots and the grid of pairs (none marked).
    acting = [f'{p.measurement}_{p.beam}_' for p in true.pairs if p.response is not None]
    assert sorted(report['plots']) == sorted(['pairs.png'] + [
        a + n for a in acting for n in ('responses.png', 'mapping.png', 'step_response.png')])
    for name in report['plots']:
        assert (tmp_path / 'model_report' / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    steam = next(p for p in report['pairs'] if (p['measurement'], p['beam']) == (
        'moisture', 'steam'))
    assert steam['units'] == {'actuator': 'steam units', 'measurement': 'moisture units'}


@pytest.mark.ros
def test_bumps_on_a_multi_beam_machine_take_the_controller_over(tmp_path):
    """
    takeover:=true on a multi-beam machine: the controller holds, each beam bumped, handed back.

    The setpoints sent are the start positions plus the plan exactly (the controller held), the
    last ones the start positions, and the controller is enabled again afterwards.
    """
    model_file = tmp_path / 'machine.yaml'
    model_file.write_text(yaml.safe_dump(MACHINE))
    outcome, bump, states, enabled = under_the_controller(model_file, tmp_path / 'bag', {
        'mode': 'spaced', 'amplitude': 0.5, 'duration': 100.0, 'settle': 100.0, 'pre': 40.0,
        'spacing': 6, 'takeover': True})
    assert outcome == 'done' and enabled
    assert any(s.startswith('disabled') for s in states) and states[-1] == 'running'
    experiment = read_experiment(tmp_path / 'bag')
    sent = np.hstack([experiment.inputs[b] for b in BEAMS])
    planned = np.array([bump.plan.offsets(k) for k in range(sent.shape[0])])
    np.testing.assert_allclose(sent - bump.start_positions, planned, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(sent[-1], bump.start_positions)
    assert np.abs(planned).max() == 0.5


def write_multi_bag(path, record):
    """Write a two-beam bag with a dither record (``record``: its JSON text), 30 samples."""
    rng = np.random.default_rng(1)
    recorder = BagRecorder(RecorderConfig(path))
    recorder.start()
    topics = [f'/profile/{m}' for m in MEASUREMENTS] + [
        f'/actuator_setpoints/{b}' for b in BEAMS]
    for topic in topics:
        recorder.add_topic(topic, 'std_msgs/msg/Float64MultiArray')
    recorder.add_topic('/bump_test/experiment', 'std_msgs/msg/String')
    recorder.write('/bump_test/experiment', 0, serialize_message(String(data=record)))
    for k in range(30):
        for i, topic in enumerate(topics):
            size = (8, 6, 4, 3)[i]
            recorder.write(topic, k * 20 * 10 ** 9 + i,
                           serialize_message(to_msg(rng.standard_normal(size))))
    recorder.close()


@pytest.mark.parametrize('record, reason', [
    ('{"mode": "dither", "plan": ', 'cannot be decoded'),
    (json.dumps({'mode': 'dither', 'beams': {'steam': 4, 'water': 3},
                 'plan': {'groups': [[0, 4]], 'signals': [[1.0]] * 30}}),
     'do not lie each on one beam'),
    (json.dumps({'mode': 'dither', 'beams': {'steam': 4},
                 'plan': {'groups': [[0]], 'signals': [[1.0]] * 30}}), 'are not the bag'),
    (json.dumps({'mode': 'dither', 'beams': {'steam': 4, 'water': 3},
                 'plan': {'groups': [[0], [4]], 'signals': [[1.0]] * 30}}),
     'do not match its groups')])
def test_a_multi_beam_dither_record_that_cannot_be_used_is_an_error(tmp_path, capsys, record,
                                                                    reason):
    """A broken or mismatched dither record: exit 1, the reason on one line, no model file."""
    bag, out = tmp_path / 'bag', tmp_path / 'model.yaml'
    write_multi_bag(bag, record)
    assert identify_main([str(bag), '--out', str(out)]) == 1
    err = capsys.readouterr().err
    assert reason in err and err.count('\n') == 1
    assert not out.exists()


def test_two_dead_times_in_closed_loop():
    """
    The coater's pairs, dead times 30 s and 60 s, under an integral controller, fitted together.

    config/models/coater_two_dead_times.yaml with every measurement on all its bins and the
    responses not reflected at the edge (the identified file knows no sheet, and a zone's
    response cut at the sheet's edge is no damped cosine), simulated by the package's
    simulator at T = 15 s (whole-sample dead times 2 and 4) with noise 0.002 on both
    measurements; the controller is u <- u - 0.2 G^+ y on the stacked profile, written here;
    the blade dithered +/-5 um and the steam box +/-2 %, 300 samples, the positions the
    plant realized recorded (its move limits clip some). Reference: the file. Measured: blocks
    within 0.21 % (coat weight/blade), 0.87 % (moisture/blade, the weakest: a bump's peak is
    10 times the noise), 0.68 % (moisture/steam box); dead times within 0.063 s, tau within
    0.12 %; coat weight/steam box none. Tolerances 5x.
    """
    from cd_core.model import model_from_dict
    from cd_core.model_file import find_model_file, read_model_file
    from cd_identify.closed_loop import identify_closed_loop
    from cd_identify.data import Excitation
    from cd_identify.experiment import make_plan
    from cd_identify.identify import IdentifyOptions
    from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
    cfg = read_model_file(find_model_file('coater_two_dead_times'))
    for measurement in cfg['measurements']:
        measurement.pop('sheet')
    for response in cfg['responses']:
        if response['response'] != 'none':
            response['edge_padding'] = 'none'
    model = model_from_dict(cfg)
    plans = [make_plan('dither', beam.n_zones, amplitude, 300, pre=3, settle=0, spacing=10,
                       bit_samples=3, seed=i)
             for i, (beam, amplitude) in enumerate(zip(model.beams, (5.0, 2.0)))]
    offsets = np.hstack([[p.offsets(k) for k in range(p.n_samples)] for p in plans])
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=15.0, noise_std=0.002,
                                                disturbance='none', seed=2))
    gain = 0.2 * np.linalg.pinv(model.interaction_matrix())
    commanded = sim.actuator_positions.copy()
    profiles, positions = [], []
    for k in range(offsets.shape[0]):
        profiles.append(sim.profile())
        commanded = commanded - gain @ profiles[-1]  # integral action towards a flat profile
        positions.append(sim.step(commanded + offsets[k]))
    y, u = np.array(profiles), np.array(positions)
    result = identify_closed_loop(
        {m.name: y[:, s] for m, s in zip(model.measurements, model.measurement_slices())},
        {b.name: u[:, s] for b, s in zip(model.beams, model.beam_slices())},
        {b.name: Excitation(p.signals, p.groups) for b, p in zip(model.beams, plans)}, 15.0,
        IdentifyOptions(max_delay_samples=8))
    identified = model_from_dict(result.model_dict())
    measured = {'coat_weight/blade': 0.0021, 'moisture/blade': 0.0087,
                'moisture/steam_box': 0.0068}
    assert identified.pair('coat_weight', 'steam_box').response is None
    assert_pairs(model, identified, {k: 5 * v for k, v in measured.items()}, 0.32, 0.006)


def test_drift_difference_is_refused_for_several_beams():
    """The joint dynamics step removes the mean only: drift 'difference' is refused, named."""
    with pytest.raises(IdentifyError, match="drift 'difference' is not supported"):
        identify_closed_loop({}, {}, {}, 15.0, IdentifyOptions(drift='difference'))
