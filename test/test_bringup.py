"""
Tests of ``bringup``: arguments, one process and child processes, signals, dead nodes, namespaces.

In-process parts build a private Context and wait on futures completed by subscription
callbacks (``spin_until_future_complete`` with a timeout). Subprocess parts run bringup as a user
does (the installed executable when ``make build`` put it in install/, else ``python -m``), wait
for plant steps through a probe node, and poll the process with bounded waits. Child processes
are found in /proc (their parent pid), so the test can check that none is left.
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Dict, List

from cd_control.launch import bringup, cli
from cd_control.launch.bringup import build_nodes, Plan
from cd_control.launch.scenarios import find_config
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.task import Future
from reference_values import streak_open_loop_two_sigma  # noqa: I100 - test folder helper
from rosbags.highlevel import AnyReader
from std_msgs.msg import String

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parent.parent
INSTALLED = ROOT / 'install' / 'cd_control' / 'lib' / 'cd_control' / 'bringup'
SITE = (ROOT / 'install' / 'cd_control' / 'lib'
        / f'python{sys.version_info.major}.{sys.version_info.minor}' / 'site-packages')
TIMEOUT_S = 60.0
QUIET = ['--ros-args', '--log-level', 'warn']


def bringup_command() -> List[str]:
    """Return how to run bringup: the installed executable, else the source module."""
    if INSTALLED.is_file() and os.access(INSTALLED, os.X_OK):
        return [str(INSTALLED)]
    return [sys.executable, '-m', 'cd_control.launch.bringup']


def bringup_env() -> Dict[str, str]:
    """Return the environment of a user who sourced install/setup.bash (or the source tree)."""
    env = dict(os.environ)
    paths = [str(SITE)] if INSTALLED.is_file() else [str(ROOT)]
    env['PYTHONPATH'] = os.pathsep.join(paths + [env.get('PYTHONPATH', '')])
    env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(ROOT / 'install' / 'cd_control'),
                                                env.get('AMENT_PREFIX_PATH', '')])
    return env


def children_of(pid: int) -> Dict[int, str]:
    """Return the live child processes of pid (from /proc), with their command lines."""
    found = {}
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / 'stat').read_text()
            cmdline = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
        except OSError:
            continue
        if int(stat.rsplit(')', 1)[1].split()[1]) == pid:
            found[int(entry.name)] = cmdline
    return found


def exists(pid: int) -> bool:
    """Return whether a process (or an unreaped zombie) with this pid exists."""
    return Path(f'/proc/{pid}').exists()


class StepProbe:
    """A node in its own context that waits for ``<ns>/plant_sim/status`` to reach a step."""

    def __init__(self, namespace: str) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node('step_probe', namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.step, self._want = -1, None
        self.written, self._want_written = 0, None
        self.node.create_subscription(String, 'plant_sim/status', self._on_status, 10)
        self.node.create_subscription(String, 'recorder/status', self._on_recorder, 10)

    def _on_recorder(self, msg: String) -> None:
        self.written = json.loads(msg.data)['written']
        if self._want_written is not None and self.written > 0 \
                and not self._want_written.done():
            self._want_written.set_result(self.written)

    def wait_for_recording(self, timeout_s: float = TIMEOUT_S) -> bool:
        """Spin until the recorder reports written messages; return whether it did in time."""
        self._want_written = Future(executor=self.executor)
        self.executor.spin_until_future_complete(self._want_written, timeout_sec=timeout_s)
        return self._want_written.done()

    def _on_status(self, msg: String) -> None:
        self.step = json.loads(msg.data)['step']
        if self._want is not None and self.step >= self._want[0] and not self._want[1].done():
            self._want[1].set_result(self.step)

    def wait_for_step(self, step: int, timeout_s: float = TIMEOUT_S) -> bool:
        """Spin until the plant reports this step; return whether it did in time."""
        self._want = (step, Future(executor=self.executor))
        self.executor.spin_until_future_complete(self._want[1], timeout_sec=timeout_s)
        return self._want[1].done()

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def start_bringup(args: List[str], log: Path) -> subprocess.Popen:
    """Start bringup with stderr into a file (read after it ends)."""
    return subprocess.Popen(bringup_command() + args, stdout=subprocess.DEVNULL,
                            stderr=log.open('w'), env=bringup_env(), text=True)


def kill(proc: subprocess.Popen) -> None:
    """SIGKILL bringup and its children; reap it."""
    for pid in children_of(proc.pid):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:  # it ended meanwhile
            pass
    proc.kill()
    proc.wait()


def finish(proc: subprocess.Popen, timeout_s: float = 40.0) -> int:
    """Wait for bringup to end (kill it and its children if it hangs); return its exit code."""
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        kill(proc)
        raise


def test_help_and_bad_arguments(capsys, tmp_path: Path) -> None:
    """Check --help (exit 0) and a one-line reason with exit 2 for each bad input."""
    assert bringup.main(['--help']) == 0
    assert 'usage' in capsys.readouterr().out.lower()
    (tmp_path / 'exists').mkdir()
    cases = ((['--namespace', 'bad name'], 'bad --namespace'),
             (['--params-file', str(tmp_path / 'none.yaml')], 'cannot read params file'),
             (['--steps', '0'], '--steps must be at least 1'),
             (['--time-scale', '-2'], '--time-scale must be positive'),
             (['--mode', 'fast'], "invalid choice: 'fast'"),
             (['--record', str(tmp_path / 'exists')], 'exists already'),
             (['--ros-args', '-p'], 'bad ROS arguments'))
    for argv, words in cases:
        assert bringup.main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert words in err and len(err.splitlines()) == 1, err


def test_bad_parameter_fails_the_start_naming_the_node(capsys) -> None:
    """A parameter a node refuses stops bringup at once with exit 2 and the node's name."""
    assert bringup.main(['--steps', '1', '--ros-args', '-p', 'uncertainty:=wobbly']) == 2
    err = capsys.readouterr().err
    assert 'plant_sim: ' in err and 'uncertainty must be one of' in err


def test_node_arguments() -> None:
    """Every node gets the params file, the namespace and the extra ROS arguments, in order."""
    plan = Plan(Path('/p.yaml'), '/pm1', 'realtime', 50.0, ['-p', 'seed:=3'],
                {'design': ['-p', 'epsilon:=0.0']})
    assert plan.node_args('plant_sim') == [
        '--ros-args', '--params-file', '/p.yaml', '-r', '__ns:=/pm1', '-p', 'mode:=realtime',
        '-p', 'time_scale:=50.0', '-p', 'seed:=3']
    assert plan.node_args('design') == [
        '--ros-args', '--params-file', '/p.yaml', '-r', '__ns:=/pm1', '-p', 'epsilon:=0.0',
        '-p', 'seed:=3']
    assert cli.split_argv(['--steps', '3', '--ros-args', '-p', 'a:=1', '--', '--mode',
                           'realtime']) == (['--steps', '3', '--mode', 'realtime'],
                                            ['-p', 'a:=1'])


def test_in_process_runs_the_steps_and_records(tmp_path: Path) -> None:
    """One process: stops by itself after --steps with exit 0, the bag readable."""
    bag = tmp_path / 'bag'
    assert bringup.main(['--steps', '30', '--namespace', 'inproc', '--record', str(bag),
                         '--storage', 'sqlite3', *QUIET]) == 0
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    # As with ros2 bag record, what is still in flight at the stop may be missing.
    assert {'/inproc/design/summary', '/parameter_events'} <= set(counts)
    assert counts['/inproc/profile'] > 0 and counts['/inproc/actuator_setpoints'] > 0


def test_in_process_realtime_stops_after_the_duration() -> None:
    """Realtime mode with --duration: a clean exit 0 once the wall time is up."""
    started = time.monotonic()
    assert bringup.main(['--duration', '1.0', '--mode', 'realtime', '--time-scale', '100',
                         '--namespace', 'realtime', *QUIET]) == 0
    assert 1.0 <= time.monotonic() - started < 30.0


def test_processes_stop_by_themselves_after_the_steps(tmp_path: Path) -> None:
    """``--processes --steps 3`` ends with exit 0 once the plant reports step 3."""
    log = tmp_path / 'stderr.txt'
    proc = start_bringup(['--processes', '--steps', '3', '--namespace', f'/steps{os.getpid()}',
                          *QUIET], log)
    assert finish(proc) == 0, log.read_text()
    assert log.read_text().count('bringup: started') == 3


def test_two_namespaces_side_by_side_do_not_hear_each_other() -> None:
    """Two machines on one domain: each loop runs on its own topics only."""
    context = rclpy.Context()
    rclpy.init(context=context)
    params = find_config('paper_machine.yaml')
    plans = {'/pmA': Plan(params, '/pmA', ros_args=['--log-level', 'warn']),
             '/pmB': Plan(params, '/pmB', ros_args=['--log-level', 'warn'],
                          node_params={'plant_sim': ['-p', 'disturbance_amplitude:=2.0']})}
    nodes = [n for p in plans.values() for n in build_nodes(context, p).values()]
    probe = Node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    for node in nodes + [probe]:
        executor.add_node(node)
    first: Dict[str, float] = {}
    steps: Dict[str, int] = {}
    both = Future(executor=executor)

    def watcher(ns: str):
        def on_status(msg: String) -> None:
            status = json.loads(msg.data)
            if status['profile_2sigma'] is not None:
                first.setdefault(ns, status['profile_2sigma'])
                steps[ns] = steps.get(ns, 0) + 1
            if len(steps) == 2 and min(steps.values()) >= 10 and not both.done():
                both.set_result(True)
        return on_status

    for ns in plans:
        probe.create_subscription(String, f'{ns}/controller/status', watcher(ns), 10)
    try:
        executor.spin_until_future_complete(both, timeout_sec=TIMEOUT_S)
        assert both.done(), f'both loops did not run 10 steps: {steps}'
        assert first['/pmA'] == pytest.approx(streak_open_loop_two_sigma(), rel=1e-9)
        assert first['/pmB'] == pytest.approx(2 * first['/pmA'], rel=1e-9)
        topics = dict(probe.get_topic_names_and_types())
        assert '/profile' not in topics and '/actuator_setpoints' not in topics
        for ns in plans:
            for topic in ('profile', 'actuator_setpoints', 'actuator_positions'):
                ends = (probe.get_publishers_info_by_topic(f'{ns}/{topic}')
                        + probe.get_subscriptions_info_by_topic(f'{ns}/{topic}'))
                assert {e.node_namespace for e in ends} == {ns}, (ns, topic)
                assert len(probe.get_publishers_info_by_topic(f'{ns}/{topic}')) == 1
    finally:
        executor.shutdown()
        for node in nodes + [probe]:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize('processes, signum', [
    (False, signal.SIGINT), (False, signal.SIGTERM), (True, signal.SIGINT),
    (True, signal.SIGTERM)])
def test_signal_stops_cleanly_and_leaves_no_child(tmp_path: Path, processes: bool,
                                                  signum: int) -> None:
    """After a few lockstep steps, SIGINT or SIGTERM: exit 0, every child reaped, bag closed."""
    ns = f'/sig{os.getpid()}_{int(processes)}_{signum}'
    args = ['--namespace', ns] + (['--processes'] if processes else [])
    if processes and signum == signal.SIGINT:
        args += ['--record', str(tmp_path / 'bag'), '--storage', 'sqlite3']
    log = tmp_path / 'stderr.txt'
    probe = StepProbe(ns)
    proc = start_bringup(args + QUIET, log)
    try:
        assert probe.wait_for_step(3), f'no plant step 3: {log.read_text()}'
        children = children_of(proc.pid)
        names = ' '.join(children.values())
        if processes:
            assert len(children) == 3 + ('--record' in args), children
            assert 'plant_sim' in names and 'controller' in names and 'design' in names
        else:
            assert children == {}
        if '--record' in args:
            # The recorder finds the topics by a graph scan once a second: wait until it wrote.
            assert probe.wait_for_recording(), f'nothing recorded: {log.read_text()}'
        proc.send_signal(signum)
        code = finish(proc)
    finally:
        probe.close()
        if proc.poll() is None:  # a check above failed: keep its message, stop the run
            kill(proc)
    assert code == 0, log.read_text()
    assert 'Traceback' not in log.read_text() and 'died' not in log.read_text()
    assert not [pid for pid in children if exists(pid)], 'children left behind'
    if '--record' in args:
        with AnyReader([tmp_path / 'bag']) as reader:
            assert reader.message_count > 0


def test_dead_child_ends_bringup_naming_it(tmp_path: Path) -> None:
    """Kill -9 the svd_controller child: bringup exits 1 naming it, the others reaped."""
    ns = f'/dead{os.getpid()}'
    log = tmp_path / 'stderr.txt'
    probe = StepProbe(ns)
    proc = start_bringup(['--processes', '--namespace', ns] + QUIET, log)
    try:
        assert probe.wait_for_step(3), f'no plant step 3: {log.read_text()}'
        children = children_of(proc.pid)
        (victim,) = [pid for pid, cmd in children.items()
                     if 'svd_controller' in cmd or 'controller_node' in cmd]
        os.kill(victim, signal.SIGKILL)
        code = finish(proc)
    finally:
        probe.close()
        if proc.poll() is None:  # a check above failed: keep its message, stop the run
            kill(proc)
    last = [line for line in log.read_text().splitlines() if line.startswith('bringup: ')][-1]
    assert code == 1
    assert last.startswith(f'bringup: svd_controller (pid {victim}) died: killed by SIGKILL')
    assert 'last stderr line' in last or 'no stderr' in last
    assert not [pid for pid in children if exists(pid)], 'children left behind'
