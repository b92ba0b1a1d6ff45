"""
Tests of the recorder (core, node, executable) and of the bag analysis and its report.

Bags are written into tmp_path, with rosbags' Writer for the analysis (so the analysis is
checked against bags that are not ours) and with our recorder for the round trips. In-process
ROS tests build a private Context and executor and wait on futures; the child-process tests wait
with bounded polling loops on the recorder's ``~/status`` messages.
"""

import json
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
from typing import Any, Callable, Dict, List

from cd_control.bags.analysis import analyze, BagError, read_bag
from cd_control.bags.recorder import BagRecorder, RecorderConfig
from cd_control.bags.reindex import reindex, repair_mcap
from cd_control.launch import analyze as analyze_cli
from cd_control.nodes import record as record_node
from cd_control.nodes.record import RecorderNode
from cd_core.ros.codec import from_msg, to_msg
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rclpy.task import Future
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores
from std_msgs.msg import Float64MultiArray, String
import yaml

ROOT = Path(__file__).resolve().parent.parent
JAZZY = get_typestore(Stores.ROS2_JAZZY)
FLOAT_ARRAY = 'std_msgs/msg/Float64MultiArray'
STRING = 'std_msgs/msg/String'
EVENT = 'rcl_interfaces/msg/ParameterEvent'
T0_NS = 1_700_000_000_000_000_000
TIMEOUT_S = 15.0
RELIABLE_50 = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _event(node: str, name: str, value: float) -> bytes:
    """Return a CDR ParameterEvent changing one double (serialized by rosbags)."""
    t = JAZZY.types
    value_msg = t['rcl_interfaces/msg/ParameterValue'](
        type=3, bool_value=False, integer_value=0, double_value=value, string_value='',
        byte_array_value=np.zeros(0, np.uint8), bool_array_value=np.zeros(0, bool),
        integer_array_value=np.zeros(0, np.int64), double_array_value=np.zeros(0),
        string_array_value=[])
    changed = [t['rcl_interfaces/msg/Parameter'](name=name, value=value_msg)]
    event = t[EVENT](stamp=t['builtin_interfaces/msg/Time'](sec=0, nanosec=0), node=node,
                     new_parameters=[], deleted_parameters=[], changed_parameters=changed)
    return bytes(JAZZY.serialize_cdr(event, EVENT))


def write_run_bag(path: Path, storage: str, ns: str = '/pm1', m: int = 24, n: int = 8,
                  k: int = 30) -> Dict[str, Any]:
    """Write a synthetic closed-loop run with rosbags' Writer; return what went in."""
    rng = np.random.default_rng(7)
    u_mat, sigma, _ = np.linalg.svd(rng.normal(size=(m, n)), full_matrices=False)
    epsilon = float(np.median(sigma))
    d = rng.normal(size=m)
    times = T0_NS + 5_000_000 + np.arange(k) * 20_000_000_000
    profiles = np.array([d * np.exp(-i / 6.0) + 0.02 * rng.normal(size=m) for i in range(k)])
    setpoints = rng.normal(size=(k, n))
    saturated = [int(i % 4 == 0) * 2 for i in range(k)]
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    writer = Writer(path, version=9, storage_plugin=plugin)
    writer.open()
    types = {'profile': FLOAT_ARRAY, 'disturbance': FLOAT_ARRAY, 'actuator_setpoints':
             FLOAT_ARRAY, 'design/U': FLOAT_ARRAY, 'design/sigma': FLOAT_ARRAY,
             'design/summary': STRING, 'controller/status': STRING}
    conn = {r: writer.add_connection(f'{ns}/{r}', t, typestore=JAZZY) for r, t in types.items()}
    conn['events'] = writer.add_connection('/parameter_events', EVENT, typestore=JAZZY)
    writer.write(conn['design/U'], T0_NS, serialize_message(to_msg(u_mat)))
    writer.write(conn['design/sigma'], T0_NS, serialize_message(to_msg(sigma)))
    summary = {'epsilon': epsilon, 'lambda_s': 40.0,
               'mu_curve': {'omega_rad_s': np.logspace(-4, -1, 20).tolist(),
                            'mu': np.linspace(0.4, 0.8, 20).tolist()}}
    writer.write(conn['design/summary'], T0_NS, serialize_message(String(data=json.dumps(
        summary))))
    for i, t in enumerate(times):
        t = int(t)
        writer.write(conn['profile'], t, serialize_message(to_msg(profiles[i])))
        writer.write(conn['disturbance'], t, serialize_message(to_msg(d)))
        writer.write(conn['actuator_setpoints'], t + 1000,
                     serialize_message(to_msg(setpoints[i], 'actuator')))
        writer.write(conn['controller/status'], t + 2000, serialize_message(String(
            data=json.dumps({'saturated': saturated[i], 'lambda': 40.0}))))
    changes = [(int(times[10]) + 3000, f'{ns}/svd_controller', 'lambda', 80.0),
               (int(times[20]) + 3000, f'{ns}/svd_controller', 'epsilon', epsilon),
               (int(times[21]) + 3000, '/other/svd_controller', 'lambda', 1.0)]
    for t, node, name, value in changes:
        writer.write(conn['events'], t, _event(node, name, value))
    writer.close()
    return {'times': times, 'profiles': profiles, 'd': d, 'u': u_mat, 'sigma': sigma,
            'epsilon': epsilon, 'setpoints': setpoints, 'saturated': saturated,
            'changes': changes[:2]}


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_metrics_equal_an_independent_numpy_computation(tmp_path: Path, storage: str) -> None:
    """Check every metric of a rosbags-written bag against numpy, to 1e-12."""
    run = write_run_bag(tmp_path / 'bag', storage)
    metrics = analyze(tmp_path / 'bag').metrics
    t = (run['times'] - T0_NS) * 1e-9
    sig = np.array([2.0 * np.std(p) for p in run['profiles']])
    close = {'rtol': 1e-12, 'atol': 0.0}
    np.testing.assert_allclose(metrics['open_loop_2sigma'], sig[0], **close)
    np.testing.assert_allclose(metrics['final_2sigma'], sig[-1], **close)
    np.testing.assert_allclose(np.array(metrics['two_sigma_over_time']),
                               np.column_stack([t, sig]), **close)
    inside = np.abs(sig - sig[-1]) <= 0.05 * sig[-1]
    first = next(i for i in range(len(sig)) if inside[i:].all())
    np.testing.assert_allclose(metrics['settling_time_s'], t[first] - t[0], **close)
    keep = run['sigma'] > run['epsilon']
    u_c = run['u'][:, keep]
    residual = run['d'] - u_c @ np.linalg.solve(u_c.T @ u_c, u_c.T @ run['d'])
    np.testing.assert_allclose(metrics['best_achievable_2sigma'], 2.0 * np.std(residual),
                               **close)
    assert metrics['best_achievable']['n_controlled'] == int(keep.sum()) < keep.size
    u = run['setpoints']
    np.testing.assert_allclose(metrics['max_actuator_excursion'], np.max(np.abs(u)), **close)
    np.testing.assert_allclose(metrics['max_bending'], np.max(np.abs(np.diff(u, 2, axis=1))),
                               **close)
    sat = run['saturated']
    assert metrics['saturation'] == {'samples': len(sat), 'max_saturated': max(sat),
                                     'samples_saturated': sum(1 for s in sat if s),
                                     'final_saturated': sat[-1], 'total_saturated': sum(sat)}
    seen = [(c['t_s'], c['node'], c['name'], c['value']) for c in metrics['parameter_changes']]
    assert [s[1:] for s in seen] == [c[1:] for c in run['changes']]  # /other filtered out
    np.testing.assert_allclose([s[0] for s in seen],
                               [(c[0] - T0_NS) * 1e-9 for c in run['changes']], **close)
    assert metrics['topics']['profile'] == '/pm1/profile'
    # The monitor's figures over the same 30 scans (its window): numpy's two-way split.
    monitor = metrics['monitor']
    np.testing.assert_allclose(np.array(monitor['series']['scan_2sigma']),
                               np.column_stack([t, sig]), **close)
    scans = run['profiles']
    cd_profile = scans.mean(axis=0) - scans.mean()
    np.testing.assert_allclose(monitor['final']['cd_2sigma'],
                               2.0 * np.sqrt(np.mean(cd_profile ** 2)), **close)
    np.testing.assert_allclose(monitor['final']['md_variance'], np.var(scans.mean(axis=1)),
                               **close)
    # No V and no positions in this bag: the monitor says what it could not compute.
    assert all(note.startswith('monitor') for note in metrics['notes']), metrics['notes']
    assert len(metrics['notes']) == 2
    assert metrics['best_achievable']['plant'].startswith('nominal model')


def test_analyze_writes_metrics_and_readable_plots(tmp_path: Path, capsys: Any) -> None:
    """Run the analyze CLI on a bag and check metrics.json and the nine PNG plots."""
    write_run_bag(tmp_path / 'bag', 'mcap')
    out = tmp_path / 'report'
    assert analyze_cli.main([str(tmp_path / 'bag'), '--out', str(out), '--epsilon', '0']) == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['best_achievable']['epsilon_source'] == 'option --epsilon'
    assert metrics['best_achievable']['n_controlled'] == 8
    # No model named in this bag's design/summary: generic unit labels, never a guessed 'lbs'.
    assert metrics['units'] == {'profile': 'profile units', 'actuator': 'actuator units',
                                'time': 's'}
    names = sorted(p.name for p in out.glob('*.png'))
    # No positions in this bag: no monitor_actuators.png (picketing, mismatch).
    assert names == ['actuators.png', 'monitor_cusum.png', 'monitor_spectrum.png',
                     'monitor_variance.png', 'mu.png', 'profile_map.png', 'profiles.png',
                     'singular_values.png', 'two_sigma.png']
    for png in out.glob('*.png'):
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
        assert png.stat().st_size > 8000, png.name
    assert 'report:' in capsys.readouterr().out


def _corrupt(path: Path) -> None:
    write_run_bag(path, 'mcap')
    data = bytearray((path / 'bag.mcap').read_bytes())
    data[8:len(data) - 40] = bytes(len(data) - 48)  # keep magic and footer, zero the rest
    (path / 'bag.mcap').write_bytes(bytes(data))


def _no_profile(path: Path) -> None:
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    writer.write(writer.add_connection('/pm1/disturbance', FLOAT_ARRAY, typestore=JAZZY), T0_NS,
                 serialize_message(to_msg(np.ones(3))))
    writer.close()


@pytest.mark.parametrize('make, words', [
    (lambda p: None, 'no such bag'),
    (lambda p: p.mkdir(), 'empty folder'),
    (_corrupt, 'cannot read the bag'),
    (lambda p: (write_run_bag(p, 'sqlite3'), (p / 'metadata.yaml').unlink()), 'reindex'),
    (_no_profile, 'no profile topic'),
])
def test_analyze_refuses_bad_bags_in_one_line(tmp_path: Path, capsys: Any,
                                              make: Callable, words: str) -> None:
    """Check that a missing, empty, corrupt, unindexed or profile-less bag exits 1 in a line."""
    bag = tmp_path / 'bag'
    make(bag)
    assert analyze_cli.main([str(bag), '--out', str(tmp_path / 'out')]) == 1
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and words in err and str(bag) in err, err
    with pytest.raises(BagError):
        read_bag(bag)


def test_namespace_chooses_among_machines(tmp_path: Path) -> None:
    """Check that two machines in one bag need --namespace, which picks one."""
    writer = Writer(tmp_path / 'bag', version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    for k, ns in enumerate(('/pm1', '/pm2')):
        conn = writer.add_connection(f'{ns}/profile', FLOAT_ARRAY, typestore=JAZZY)
        writer.write(conn, T0_NS + k, serialize_message(to_msg(np.arange(4.0) * (k + 1))))
    writer.close()
    with pytest.raises(BagError, match='--namespace'):
        read_bag(tmp_path / 'bag')
    metrics = analyze(tmp_path / 'bag', namespace='pm2').metrics
    assert metrics['topics'] == {'profile': '/pm2/profile'}
    assert metrics['final_2sigma'] == pytest.approx(2.0 * np.std(np.arange(4.0) * 2))


def _read_all(bag: Path) -> List[tuple]:
    with AnyReader([bag]) as reader:
        return [(c.topic, t, from_msg(reader.deserialize(raw, c.msgtype)))
                for c, t, raw in reader.messages()]


def _metadata(bag: Path) -> Dict[str, Any]:
    text = (bag / 'metadata.yaml').read_text()
    return yaml.safe_load(text)['rosbag2_bagfile_information']


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_size_splits_stay_one_bag_and_reindex_rebuilds_it(tmp_path: Path, storage: str) -> None:
    """Split a bag by size, read it whole, then rebuild its metadata.yaml from the files."""
    bag = tmp_path / 'bag'
    with BagRecorder(RecorderConfig(bag, storage, max_bag_size=40_000)) as recorder:
        recorder.add_topic('/profile', FLOAT_ARRAY)
        for i in range(40):
            assert recorder.write('/profile', T0_NS + i, serialize_message(to_msg(
                np.full(200, float(i)))))
    assert len(recorder.files) > 1
    messages = _read_all(bag)
    assert [float(v[0]) for _, _, v in messages] == [float(i) for i in range(40)]
    before = _metadata(bag)
    (bag / 'metadata.yaml').unlink()
    assert reindex(bag)['message_count'] == 40
    after = _metadata(bag)
    assert after['relative_file_paths'] == before['relative_file_paths']
    assert after['topics_with_message_count'] == before['topics_with_message_count']
    assert [float(v[0]) for _, _, v in _read_all(bag)] == [float(i) for i in range(40)]


def test_repair_keeps_the_complete_chunks_of_a_cut_mcap(tmp_path: Path) -> None:
    """Cut an open MCAP inside its second chunk; the repaired file gives the first chunk."""
    bag = tmp_path / 'bag'
    recorder = BagRecorder(RecorderConfig(bag, flush_interval_s=0.0))
    recorder.start()
    recorder.add_topic('/profile', FLOAT_ARRAY)
    open_file = bag / 'bag_0' / 'bag_0.mcap'
    sizes = []
    for batch in range(2):
        for i in range(5):
            recorder.write('/profile', T0_NS + 10 * batch + i,
                           serialize_message(to_msg(np.full(50, 10.0 * batch + i))))
        recorder.flush()
        sizes.append(open_file.stat().st_size)
    crashed = tmp_path / 'crashed'
    shutil.copytree(bag, crashed)  # what a SIGKILL would leave
    recorder.close()
    cut = crashed / 'bag_0' / 'bag_0.mcap'
    os.truncate(cut, (sizes[0] + sizes[1]) // 2)
    assert repair_mcap(cut) > 0
    assert repair_mcap(cut) == 0
    summary = reindex(crashed)
    assert summary['recovered'] == ['bag_0.mcap'] and summary['message_count'] == 5
    assert [float(v[0]) for _, _, v in _read_all(crashed)] == [0.0, 1.0, 2.0, 3.0, 4.0]


class Ros:
    """A private context, an executor and a helper node; waits spin on futures."""

    def __init__(self, namespace: str) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.node = Node('probe', namespace=namespace, context=self.context)
        self.executor.add_node(self.node)
        self.status: List[Dict[str, Any]] = []
        self.node.create_subscription(String, 'recorder/status',
                                      lambda m: self.status.append(json.loads(m.data)), 10)

    def spin_until(self, predicate: Callable[[], bool], timeout_s: float = TIMEOUT_S) -> None:
        """Spin until a predicate holds, polled by a timer that completes a future."""
        future = Future()

        def poll() -> None:
            if not future.done() and predicate():
                future.set_result(True)
        timer = self.node.create_timer(0.01, poll)
        try:
            self.executor.spin_until_future_complete(future, timeout_sec=timeout_s)
        finally:
            self.node.destroy_timer(timer)
        assert future.done(), f'timed out after {timeout_s} s'

    def close(self) -> None:
        """Destroy the nodes and shut the executor and the context down."""
        for node in list(self.executor.get_nodes()):
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)


@pytest.mark.ros
def test_recorder_node_records_raw_messages_and_latched_qos(tmp_path: Path) -> None:
    """Record a latched topic published before the recorder started, and a few profiles."""
    ros = Ros('/pm9')
    bag = tmp_path / 'bag'
    recorder = BagRecorder(RecorderConfig(bag))
    try:
        latched = ros.node.create_publisher(Float64MultiArray, 'design/U', LATCHED)
        latched.publish(to_msg(np.eye(3)))
        profile = ros.node.create_publisher(Float64MultiArray, 'profile', RELIABLE_50)
        recorder.start()
        node = RecorderNode(recorder, ['profile', 'design/U'], scan_period_s=0.05,
                            namespace='/pm9', context=ros.context)
        ros.executor.add_node(node)
        ros.spin_until(lambda: node.recorded_topics == ['/pm9/design/U', '/pm9/profile']
                       and profile.get_subscription_count() == 1
                       and recorder.counts()['/pm9/design/U'].written == 1)
        for i in range(8):
            profile.publish(to_msg(np.full(5, float(i))))
        ros.spin_until(lambda: recorder.counts()['/pm9/profile'].written == 8
                       and bool(ros.status) and ros.status[-1]['written'] == 9)
    finally:
        recorder.close()
        ros.close()
    assert ros.status[-1]['lost'] == 0 and ros.status[-1]['waiting_for'] == []
    messages = _read_all(bag)
    assert [(t, v.shape) for t, _, v in messages if t == '/pm9/design/U'] == [
        ('/pm9/design/U', (3, 3))]
    assert [float(v[0]) for t, _, v in messages if t == '/pm9/profile'] == list(range(8))
    topics = {e['topic_metadata']['name']: e for e in _metadata(bag)['topics_with_message_count']}
    design = topics['/pm9/design/U']
    assert design['topic_metadata']['offered_qos_profiles'][0]['durability'] == 'transient_local'
    assert design['topic_metadata']['type_description_hash'] == JAZZY.hash_rihs01(FLOAT_ARRAY)
    assert topics['/pm9/profile']['message_count'] == 8


@pytest.mark.ros
@pytest.mark.parametrize('storage, signum', [('mcap', signal.SIGKILL),
                                             ('sqlite3', signal.SIGKILL),
                                             ('mcap', signal.SIGTERM)])
def test_child_recorder_survives_kill_and_term(tmp_path: Path, storage: str,
                                               signum: int) -> None:
    """Kill a recording child after a flush: all flushed messages come back (SIGTERM: all)."""
    bag = tmp_path / 'bag'
    child = subprocess.Popen(
        [sys.executable, '-m', 'cd_control.nodes.record', '-o', str(bag), '--storage', storage,
         '--flush-interval', '0.2', 'profile', '--ros-args', '-r', '__ns:=/pmk'],
        env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    ros = Ros('/pmk')
    try:
        profile = ros.node.create_publisher(Float64MultiArray, 'profile', RELIABLE_50)
        ros.spin_until(lambda: profile.get_subscription_count() == 1)
        for i in range(10):
            profile.publish(to_msg(np.full(4, float(i))))
        ros.spin_until(lambda: bool(ros.status) and ros.status[-1]['topics'].get(
            '/pmk/profile', {}).get('flushed') == 10)
        child.send_signal(signum)
        out, err = child.communicate(timeout=TIMEOUT_S)
    finally:
        ros.close()
        if child.poll() is None:
            child.kill()
            child.wait()
    if signum == signal.SIGKILL:
        assert child.returncode == -signal.SIGKILL
        assert not (bag / 'metadata.yaml').exists()  # its only file was still open
        assert record_node.main(['--reindex', str(bag)]) == 0
    else:
        assert child.returncode == 0, err
        assert any(line.split() == ['/pmk/profile', '10', '10'] for line in out.splitlines())
    assert [float(v[0]) for _, _, v in _read_all(bag)] == [float(i) for i in range(10)]


@pytest.mark.parametrize('argv, code, words', [
    (['-o', 'x'], 2, 'topics to record or --all'),
    (['--all', 'profile'], 2, 'not both'),
    (['--storage', 'zip', '--all'], 2, 'invalid choice'),
    (['foo bar'], 2, 'Invalid topic name'),
    (['--all', '--flush-interval', '-1'], 2, 'flush_interval_s'),
    (['--reindex', '/nonexistent/bag'], 1, 'not a bag folder'),
    (['--help'], 0, ''),
])
def test_record_refuses_bad_arguments_in_one_line(capsys: Any, argv: List[str], code: int,
                                                  words: str) -> None:
    """Check exit status and one-line reason of bad record command lines."""
    assert record_node.main(argv) == code
    err = capsys.readouterr().err
    assert words in err and err.count('\n') == (1 if code else 0), err
