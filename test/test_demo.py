"""
Tests of the demo: scenario files, the simulated-time recorder, the progress bar, and runs.

The closed-loop runs go through :func:`cd_control.launch.demo.run_demo` in this process (a private
Context each; about a second of compute per scenario) and are checked against the closed-loop
bounds of the controller issue, with the reference values computed here from the model (see
test_controller.py). One short run goes through ``main`` and is read back with rosbags'
AnyReader; one runs with child processes; one is interrupted with SIGINT as a subprocess.
"""

import io
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from cd_control.bags.recorder import RecorderConfig
from cd_control.launch import demo
from cd_control.launch.demo_loop import Progress, SimTimeRecorder
from cd_control.launch.scenarios import (list_scenarios, load_scenario, parse_scenario, ros_value,
                                         Scenario, ScenarioError)
from cd_core.metrics import best_achievable, two_sigma
from cd_core.model import load_model
from cd_design.svd import plant_svd
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
from mcap.reader import make_reader
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from reference_values import streak_open_loop_two_sigma  # noqa: I100 - test folder helper
from rosbags.highlevel import AnyReader
from std_msgs.msg import String

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ['fig10_neg_pade', 'fig11_full_block', 'fig7_all_modes', 'fig8_epsilon', 'fig9_pade',
           'retune']
T_S = 20.0


@pytest.fixture(scope='module')
def paper():
    """Return the paper machine and its SVD."""
    model = load_model('paper_machine')
    return model, plant_svd(model.interaction_matrix())


def test_shipped_scenarios_load() -> None:
    """Every shipped scenario parses, with the settings its figure needs."""
    assert set(SHIPPED) <= set(list_scenarios())
    scenarios = {name: load_scenario(name) for name in SHIPPED}
    assert scenarios['fig7_all_modes'].parameters['design']['epsilon'] == 0.0
    assert scenarios['fig8_epsilon'].parameters['design']['epsilon'] == 0.12
    for name, kind in (('fig9_pade', 'pade_delay'), ('fig10_neg_pade', 'neg_pade_delay'),
                       ('fig11_full_block', 'full_block_random')):
        assert scenarios[name].parameters['plant_sim']['uncertainty'] == kind
        assert scenarios[name].minutes == 90.0
    (action,) = scenarios['retune'].actions
    assert (action.at_s, action.node, action.parameters) == (900.0, 'svd_controller',
                                                             {'lambda': 495.6})
    assert scenarios['fig7_all_modes'].node_args('design') == ['-p', 'lambda:=auto',
                                                               '-p', 'epsilon:=0.0']
    assert all(s.description for s in scenarios.values())


@pytest.mark.parametrize('content, words', [
    ({'minutes': 0}, 'minutes must be a positive'),
    ({'minutes': 10, 'colour': 'red'}, "unknown key(s) ['colour']"),
    ({'parameters': {'plant': {'seed': 1}}}, "unknown node 'plant'"),
    ({'parameters': {'plant_sim': {'seed': {'a': 1}}}},
     'seed must be a bool, number, string or list of integers'),
    ({'parameters': {'plant_sim': {'stuck_zones': [1.5]}}}, 'cannot pass'),
    ({'minutes': 10, 'actions': [{'at_min': 10, 'node': 'svd_controller',
                                  'set': {'lambda': 1.0}}]}, 'at_min must be in [0, 10)'),
    ({'actions': [{'at_min': 1, 'node': 'svd_controller'}]}, 'needs exactly the keys'),
    ({'actions': [{'at_min': 1, 'node': 'svd_controller', 'set': {}}]}, 'sets nothing'),
    ([1, 2], 'a scenario is a mapping'),
])
def test_bad_scenarios_are_refused_with_a_reason(content, words) -> None:
    """A scenario that makes no sense is refused, naming the file and the problem."""
    with pytest.raises(ScenarioError) as info:
        parse_scenario(content, 'bad', Path('bad.yaml'))
    assert words in str(info.value) and 'bad.yaml' in str(info.value)


def test_unknown_scenario_lists_the_known_ones() -> None:
    """An unknown name is refused with the list of shipped scenarios."""
    with pytest.raises(ScenarioError, match='fig8_epsilon'):
        load_scenario('no_such_scenario')


def test_ros_values_are_yaml_of_the_same_type() -> None:
    """Values become -p text that ROS reads back with the same type."""
    assert [ros_value(v) for v in (True, 3, 0.0, 495.6, float('inf'), 'auto', '1.5', 'a b')] \
        == ['true', '3', '0.0', '495.6', '.inf', 'auto', "'1.5'", 'a b']


def test_sim_time_recorder_stamps_by_sample_and_stops(tmp_path: Path) -> None:
    """Per-sample topics are stamped k T by their own count, others by the latest sample."""
    topics = ['/profile', '/plant_sim/status']
    recorder = SimTimeRecorder(RecorderConfig(tmp_path / 'bag'), 20.0, 3, topics)
    recorder.start()
    for name in topics + ['/controller/status']:
        recorder.add_topic(name, 'std_msgs/msg/String')

    def put(name: str, text: str) -> bool:
        return recorder.write(name, 0, serialize_message(String(data=text)))

    # Status k may arrive before profile k; the controller answers after the profile.
    for k in range(4):
        put('/plant_sim/status', f's{k}')
        put('/profile', f'p{k}')
        put('/controller/status', f'c{k}')
    assert recorder.sample == 2
    recorder.close()
    with AnyReader([tmp_path / 'bag']) as reader:
        got = [(c.topic, (t - recorder.start_ns) / 1e9, reader.deserialize(raw, c.msgtype).data)
               for c, t, raw in reader.messages()]
    by_topic = {}
    for topic, t_s, text in got:
        by_topic.setdefault(topic, []).append((t_s, text))
    assert by_topic['/profile'] == [(0.0, 'p0'), (20.0, 'p1'), (40.0, 'p2')]
    assert by_topic['/plant_sim/status'] == [(0.0, 's0'), (20.0, 's1'), (40.0, 's2')]
    assert by_topic['/controller/status'] == [(0.0, 'c0'), (20.0, 'c1'), (40.0, 'c2'),
                                              (40.0, 'c3')]


class _Terminal(io.StringIO):
    """A StringIO that says it is a terminal."""

    def isatty(self) -> bool:
        """Return True."""
        return True


def test_progress_bar_in_place_on_a_tty_and_few_lines_otherwise() -> None:
    """On a pipe five lines for a whole run; on a terminal one line redrawn with CR."""
    pipe, tty = io.StringIO(), _Terminal()
    for stream in (pipe, tty):
        bar = Progress(stream, 60.0, 'lbs')
        for k in range(181):
            bar.update(k / 3.0, 0.28 * 0.98 ** k)
        bar.close()
    lines = pipe.getvalue().splitlines()
    assert lines[0] == '[....................] 0/60 min, 2-sigma 0.28 lbs'
    assert lines[2] == f'[##########..........] 30/60 min, 2-sigma {0.28 * 0.98 ** 90:.3g} lbs'
    assert len(lines) == 5 and lines[-1].startswith('[####################] 60/60 min')
    assert tty.getvalue().count('\n') == 1 and tty.getvalue().startswith('\r[')
    assert '60/60 min' in tty.getvalue().rsplit('\r', 1)[-1]


@pytest.mark.ros
def test_demo_short_run_writes_a_bag_and_a_report(tmp_path: Path, capsys) -> None:
    """Check that ``demo --minutes 10`` writes an MCAP bag in simulated time and the report."""
    assert demo.main(['--minutes', '10', '--out', str(tmp_path), '--ros-args',
                      '--log-level', 'warn']) == 0
    out, err = capsys.readouterr()
    assert f'profile 2-sigma: open loop {streak_open_loop_two_sigma():.4f} lbs' in out
    assert f"report: {tmp_path / 'report'}" in out
    progress = [line for line in err.splitlines() if '/10 min' in line]
    assert 2 <= len(progress) <= 6 and progress[-1].startswith('[####################] 10/10')
    assert list((tmp_path / 'bag').glob('*.mcap'))
    with AnyReader([tmp_path / 'bag']) as reader:
        topics = {c.topic for c in reader.connections}
        profiles = [t for c, t, _ in reader.messages() if c.topic == '/profile']
    assert {'/profile', '/actuator_setpoints', '/disturbance', '/design/U', '/design/summary',
            '/controller/status', '/parameter_events'} <= topics
    assert len(profiles) == 31
    np.testing.assert_allclose(np.diff(profiles), 20e9)
    metrics = json.loads((tmp_path / 'report' / 'metrics.json').read_text())
    assert metrics['n_profiles'] == 31 and metrics['duration_s'] == pytest.approx(600.0)
    assert metrics['scenario']['name'] == 'fig8_epsilon'
    assert metrics['final_2sigma'] < 0.5 * metrics['open_loop_2sigma']
    pngs = sorted(p.name for p in (tmp_path / 'report').glob('*.png'))
    assert pngs == ['actuators.png', 'monitor_actuators.png', 'monitor_cusum.png',
                    'monitor_spectrum.png', 'monitor_variance.png', 'mu.png', 'profile_map.png',
                    'profiles.png', 'singular_values.png', 'two_sigma.png']
    # An independent reader (the mcap package, not rosbags) sees the same run: ROS 2 schemas,
    # CDR messages, 31 profiles at the same stamps.
    mcap_file = next((tmp_path / 'bag').glob('*.mcap'))
    with open(mcap_file, 'rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        stamps = [m.log_time for _, c, m in reader.iter_messages(topics=['/profile'])]
    assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
    assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
    assert stamps == profiles


def _run(name: str, tmp_path: Path) -> dict:
    """Run a scenario in this process without plots; return its metrics."""
    result = demo.run_demo(load_scenario(name), tmp_path / name, plots=False,
                           stream=io.StringIO(), ros_args=['--log-level', 'warn'])
    metrics = json.loads((tmp_path / name / 'report' / 'metrics.json').read_text())
    assert metrics['final_2sigma'] == pytest.approx(result['metrics']['final_2sigma'])
    return metrics


def _last_minutes(metrics: dict, minutes: float) -> np.ndarray:
    series = np.array(metrics['two_sigma_over_time'])
    return series[series[:, 0] >= series[-1, 0] - minutes * 60.0, 1]


@pytest.mark.ros
@pytest.mark.parametrize('name, epsilon, bound, minutes', [
    ('fig8_epsilon', 0.12, 1.01, 60.0), ('fig7_all_modes', 0.0, 1.01, 90.0),
    ('fig9_pade', 0.12, 1.01, 90.0), ('fig10_neg_pade', 0.12, 1.01, 90.0)])
def test_scenarios_meet_the_closed_loop_bounds(paper, tmp_path, name, epsilon, bound,
                                               minutes) -> None:
    """Final 2-sigma within 1 % of the best achievable, and settled."""
    model, svd = paper
    metrics = _run(name, tmp_path)
    assert metrics['duration_s'] == pytest.approx(minutes * 60.0)
    d = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S)).disturbance_profile
    best = two_sigma(best_achievable(d, svd.u[:, svd.controlled(epsilon)]))
    assert metrics['best_achievable_2sigma'] == pytest.approx(best, rel=1e-9)
    open_loop = streak_open_loop_two_sigma()
    assert metrics['open_loop_2sigma'] == pytest.approx(open_loop, rel=1e-9)
    assert metrics['final_2sigma'] <= bound * best
    assert np.ptp(_last_minutes(metrics, 10.0)) < 0.05 * best  # stable: barely moves


@pytest.mark.ros
def test_full_block_scenario_reaches_the_true_plants_best(paper, tmp_path):
    """Fig. 11: within 1 % of the least-squares best over the true plant's directions."""
    model, svd = paper
    metrics = _run('fig11_full_block', tmp_path)
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S,
                                                uncertainty='full_block_random', seed=0))
    (delta_i, delta_o), d = sim.perturbation_matrices, sim.disturbance_profile
    true_gain = ((np.eye(650) + 0.1 * delta_o) @ model.interaction_matrix()
                 @ (np.eye(130) + 0.1 * delta_i))  # w_I(0) = w_O(0) = 0.1
    directions = true_gain @ svd.v[:, svd.controlled(0.12)]
    coef = np.linalg.lstsq(directions, -d, rcond=None)[0]
    true_best = two_sigma(d + directions @ coef)
    assert metrics['final_2sigma'] <= 1.01 * true_best
    # analyze's bound is the true plant's (the bag carries plant_sim/true_gain): the steady
    # state of the integrating loop, at least the least-squares residual and within 0.1 % of
    # it here; the simulated loop settles on it.
    assert metrics['best_achievable']['plant'].startswith('true plant')
    assert true_best <= metrics['best_achievable_2sigma'] <= 1.001 * true_best
    assert metrics['final_2sigma'] == pytest.approx(metrics['best_achievable_2sigma'], rel=1e-4)
    assert np.ptp(_last_minutes(metrics, 10.0)) < 0.05 * true_best


@pytest.mark.ros
def test_retune_shows_the_lambda_change(paper, tmp_path) -> None:
    """The retune scenario's lambda set is in parameter_changes at 15 min, and it still settles."""
    metrics = _run('retune', tmp_path)
    (action,) = metrics['scenario']['actions']
    assert action['successful'] and action['set'] == {'lambda': 495.6}
    retunes = [c for c in metrics['parameter_changes']
               if c['node'] == '/svd_controller' and c['name'] == 'lambda' and c['t_s'] > 0]
    assert [c['value'] for c in retunes] == [495.6]
    assert 900.0 <= retunes[0]['t_s'] <= 960.0  # sent at 15 min, lands within 3 samples
    assert metrics['design']['lambda_s'] == 1500.0
    assert metrics['final_2sigma'] <= 1.01 * metrics['best_achievable_2sigma']  # settled
    at_15 = np.array(metrics['two_sigma_over_time'])[45, 1]
    assert at_15 > 0.5 * metrics['open_loop_2sigma']  # sluggish before the retune


@pytest.mark.ros
def test_demo_with_child_processes_matches_one_process(tmp_path) -> None:
    """
    Check ``--processes`` runs the same loop: the same profiles, to rounding.

    A child that subscribes a moment after the plant's first lockstep profile went out (DDS
    discovery is not instantaneous) misses it; the plant then holds for one lockstep timeout
    and the whole run starts that many samples later. So the series must agree exactly after a
    start delay of at most two samples.
    """
    scenario = load_scenario('fig8_epsilon')
    results = [demo.run_demo(scenario, tmp_path / str(p), 6.0, processes=p, plots=False,
                             stream=io.StringIO(), ros_args=['--log-level', 'warn'])
               for p in (False, True)]
    one, children = (np.array(r['metrics']['two_sigma_over_time'])[:, 1] for r in results)
    assert one.shape == children.shape == (19,)
    delays = [d for d in range(3)
              if np.allclose(children[d:], one[:one.size - d], rtol=1e-9, atol=1e-12)
              and np.all(children[:d] == one[0])]
    assert delays, f'--processes ran another loop: {children} against {one}'


def test_demo_help_and_bad_arguments(capsys) -> None:
    """Check --help (exit 0) and one-line reasons with exit 2 for bad input."""
    assert demo.main(['--help']) == 0
    assert 'usage' in capsys.readouterr().out.lower()
    for argv, words in ((['--scenario', 'nope'], "unknown scenario 'nope'"),
                        (['--minutes', '-1'], '--minutes must be positive'),
                        (['--ros-args', '-p'], 'bad ROS arguments')):
        assert demo.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert words in err and len(err.splitlines()) == 1, err


def test_open_loop_option_still_works(capsys) -> None:
    """``demo --open-loop --minutes 10`` prints the open-loop 2-sigma as before."""
    assert demo.main(['--open-loop', '--minutes', '10']) == 0
    expected = f'open-loop profile 2-sigma: {streak_open_loop_two_sigma():.4f} lbs'
    assert expected in capsys.readouterr().out


@pytest.mark.ros
def test_demo_exits_0_on_sigint_with_the_bag_closed(tmp_path: Path) -> None:
    """A SIGINT during the run closes the bag and exits 0 (no report)."""
    log = tmp_path / 'stderr.txt'
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT),
                                                       os.environ.get('PYTHONPATH', '')]))
    with log.open('w') as stderr:
        proc = subprocess.Popen([sys.executable, '-m', 'cd_control.launch.demo',
                                 '--minutes', '1e6', '--out', str(tmp_path / 'run')],
                                stdout=subprocess.PIPE, stderr=stderr, env=env, text=True)
        try:
            deadline = time.monotonic() + 60.0
            while '/1e+06 min' not in log.read_text() and time.monotonic() < deadline:
                assert proc.poll() is None, log.read_text()
                time.sleep(0.05)  # bounded polling of the log file
            assert '/1e+06 min' in log.read_text(), 'no progress within 60 s'
            proc.send_signal(signal.SIGINT)
            out = proc.communicate(timeout=30)[0]
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == 0, log.read_text()
    assert 'interrupted after' in log.read_text() and 'Traceback' not in log.read_text()
    assert out == ''
    with AnyReader([tmp_path / 'run' / 'bag']) as reader:
        assert reader.message_count > 0


def test_report_units_come_from_the_model_file() -> None:
    """Issue 12: no 'lbs' hard-coded: the paper machine's file says lbs and mils, others not."""
    assert Scenario('a', 'b', 1.0, {'plant_sim': {'model': 'paper_machine'}}).units() == (
        'lbs', 'mils')
    assert Scenario('a', 'b', 1.0, {'plant_sim': {'model': 'film_extruder_50'}}).units() == (
        'profile units', 'actuator units')
