"""
Start-up benchmark: first published message, ``--help`` and imports, against ``import rclpy``.

Run as ``python bench/bench_startup.py [--runs N]`` (``make bench``); medians of N runs
(default 5). Two tables. First, process start to first published message; each run, in turn:

- baseline: the wall time of ``python -c 'import rclpy'`` (process start to exit);
- a bare node (bench/relay_node.py): start to its first answer to a profile, the floor that
  rclpy init, node creation and DDS discovery set for any Python node;
- ``svd_controller`` with a design file written by ``design --offline``: start to its first
  ``actuator_setpoints``, while this process publishes ``actuator_positions`` and ``profile``
  every 10 ms (a controller answers only once it has both);
- ``plant_sim`` (lockstep): start to its first ``profile``.

The installed executables (``install/cd_control/lib/cd_control``, what ``ros2 run`` starts)
are used when built, else ``python -m``. Each run gets a ROS domain of its own, so no
participant of an earlier run is discovered. Medians of the runs; target: at most 1.0 s more
than the baseline.

Discovery: a Fast DDS participant announces itself 5 times in its first 0.5 s, then every 3 s.
A child that starts after the probe's first announcements may learn of the probe only at the
next one, which adds 0 to 3 s at random to any node's start (seen here: 0.5 s or 3.7 s for the
bare node). So the probe, and only the probe, announces every 0.1 s (a Fast DDS XML profile
for this process; the benchmark re-runs itself with it): what is measured is the child's start.

Second, for each node executable, in a fresh interpreter each time:

- ``--help``: the wall time of ``python -m MODULE --help`` (process start to exit), the time a
  user waits for the help and the floor of a node's start before rclpy init;
- import: the module's cumulative import time as ``python -X importtime -c 'import MODULE'``
  reports it, and which of the heavy packages (scipy's submodules, matplotlib, python-control)
  that import loads.

Both as ratios to the same measures of ``import rclpy`` (every node imports it), run in
turn with the others so that the shared machine's load falls on all alike.
"""

import argparse
import os
from pathlib import Path
import re
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, Tuple

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchlib import stop_child  # noqa: E402
from cd_core.ros import codec  # noqa: E402
import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

INSTALLED = ROOT / 'install' / 'cd_control' / 'lib' / 'cd_control'
QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
TIMEOUT_S = 60.0
#: The probe's participant: announce every 0.1 s (Fast DDS 2.x XML profile).
PROBE_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="startup_probe" is_default_profile="true">
    <rtps><builtin><discovery_config>
      <leaseAnnouncement><sec>0</sec><nanosec>100000000</nanosec></leaseAnnouncement>
    </discovery_config></builtin></rtps>
  </participant>
</profiles>
"""
PROFILE_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'
#: Set in the re-run: the probe profile is active, and the caller's own profile (if any).
RERUN_VARIABLE, CALLER_PROFILE_VARIABLE = 'CD_STARTUP_PROBE', 'CD_STARTUP_CALLER_PROFILE'
#: executable name -> module (the console scripts of setup.py).
EXECUTABLES = {
    'svd_controller': 'cd_control.nodes.svd_controller',
    'mpc_controller': 'cd_control.nodes.mpc_controller',
    'plant_sim': 'cd_plant_sim.node',
    'design': 'cd_design.node',
    'cd_monitor': 'cd_control.nodes.cd_monitor',
    'record': 'cd_control.nodes.record',
    'bump_test': 'cd_control.nodes.bump_test',
    'bringup': 'cd_control.launch.bringup',
}
#: Packages whose import at start is worth naming (top-level or the scipy parts).
HEAVY = ('scipy.linalg', 'scipy.sparse', 'scipy.signal', 'scipy.optimize', 'matplotlib',
         'control', 'slycot')
_LINE = re.compile(r'import time:\s+\d+ \|\s+(\d+) \|(\s*)(\S+)')


def executable(name: str) -> list:
    """Return the command of an installed executable, or ``python -m`` its module."""
    path = INSTALLED / name
    return [str(path)] if path.is_file() else [sys.executable, '-m', EXECUTABLES[name]]


def child_env(domain: int) -> dict:
    """Return the environment of a child: loopback DDS, its own domain, the project path."""
    env = dict(os.environ)
    env.pop(PROFILE_VARIABLE, None)  # the probe's profile is the probe's alone
    if env.pop(CALLER_PROFILE_VARIABLE, ''):
        env[PROFILE_VARIABLE] = os.environ[CALLER_PROFILE_VARIABLE]
    env.pop(RERUN_VARIABLE, None)
    env.update({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': str(domain),
                'PYTHONPATH': os.pathsep.join([str(ROOT), env.get('PYTHONPATH', '')])})
    env.setdefault('ROS_LOG_DIR', str(ROOT / 'build' / 'ros_log'))
    return env


def wall_s(module: str, domain: int) -> float:
    """Return the wall time of ``python -m module --help`` (``import rclpy`` for 'rclpy')."""
    cmd = ([sys.executable, '-c', 'import rclpy'] if module == 'rclpy'
           else [sys.executable, '-m', module, '--help'])
    start = time.perf_counter()
    subprocess.run(cmd, env=child_env(domain), check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def import_profile(module: str) -> Tuple[float, List[str]]:
    """Return (cumulative import time of ``module`` in s, the HEAVY packages it loaded)."""
    done = subprocess.run([sys.executable, '-X', 'importtime', '-c', f'import {module}'],
                          env=child_env(1), check=True, capture_output=True, text=True)
    total, loaded = 0.0, []
    for line in done.stderr.splitlines():
        found = _LINE.match(line)
        if found is None:
            continue
        cumulative_us, name = int(found.group(1)), found.group(3)
        if name in HEAVY and name not in loaded:
            loaded.append(name)
        if name == module:
            total = cumulative_us * 1e-6
    return total, loaded


def first_message_s(cmd: list, domain: int, listen: str, feed: bool) -> float:
    """
    Start ``cmd`` and return the seconds until its first message on ``listen``.

    With ``feed``, this process publishes zero actuator positions and a small profile every
    10 ms (positions first), as a plant would.
    """
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node('startup_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    got = []
    node.create_subscription(Float64MultiArray, listen,
                             lambda msg: got.append(time.perf_counter()), QOS)
    if feed:
        positions = node.create_publisher(Float64MultiArray, 'actuator_positions', QOS)
        profile = node.create_publisher(Float64MultiArray, 'profile', QOS)
        messages = (codec.to_msg(np.zeros(130), 'actuator'),
                    codec.to_msg(0.01 * np.ones(650), 'sensor'))
        node.create_timer(0.01, lambda: (positions.publish(messages[0]),
                                         profile.publish(messages[1])))
    start = time.perf_counter()
    child = subprocess.Popen(cmd, env=child_env(domain), stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
    try:
        while not got and time.perf_counter() - start < TIMEOUT_S and child.poll() is None:
            executor.spin_once(timeout_sec=0.01)
    finally:
        stop_child(child)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    if not got:
        raise RuntimeError(f'{cmd[0]} published nothing on {listen}: '
                           f'{child.stderr.read().decode()[-500:]}')
    return got[0] - start


def write_design(folder: str) -> str:
    """Write the paper machine's design with ``design --offline``; return its folder."""
    out = str(Path(folder) / 'design')
    cmd = executable('design') + [
        '--offline', str(ROOT / 'config' / 'paper_machine.yaml'), '--out', out]
    subprocess.run(cmd, env=child_env(1), check=True, stdout=subprocess.DEVNULL)
    return out


def rerun_with_probe_profile(runs: int) -> int:
    """Run this benchmark in a fresh interpreter whose DDS participants use PROBE_PROFILE."""
    with tempfile.TemporaryDirectory() as tmp:
        profile = Path(tmp) / 'probe_profile.xml'
        profile.write_text(PROBE_PROFILE)
        env = dict(os.environ)
        env.update({PROFILE_VARIABLE: str(profile), RERUN_VARIABLE: '1',
                    CALLER_PROFILE_VARIABLE: os.environ.get(PROFILE_VARIABLE, '')})
        return subprocess.run([sys.executable, str(Path(__file__).resolve()), '--runs',
                               str(runs)], env=env).returncode


def first_messages(runs: int) -> None:
    """Print the table of the seconds from process start to first published message."""
    base_domain = 100 + os.getpid() % 50
    with tempfile.TemporaryDirectory() as tmp:
        design = write_design(tmp)
        cases = {
            'bare node (bench/relay_node.py), first answer': (
                [sys.executable, str(ROOT / 'bench' / 'relay_node.py'), '130'],
                'actuator_setpoints', True),
            'svd_controller with a design file, first actuator_setpoints': (
                executable('svd_controller') + [
                    '--ros-args', '-p', f'design_file:={design}'],
                'actuator_setpoints', True),
            'plant_sim, first profile': (
                executable('plant_sim'), 'profile', False),
        }
        times = {'baseline': []}
        times.update({name: [] for name in cases})
        for run in range(runs):
            domain = base_domain + run
            times['baseline'].append(wall_s('rclpy', domain))
            for name, (cmd, listen, feed) in cases.items():
                times[name].append(first_message_s(cmd, domain, listen, feed))
    base = statistics.median(times['baseline'])
    print(f'### Start-up: process start to first published message, median of {runs} runs\n')
    print('| process | median (s) | min / max (s) | minus import rclpy (s) | '
          'ratio to import rclpy |')
    print('| --- | --- | --- | --- | --- |')
    for name, values in times.items():
        label = "python -c 'import rclpy' (baseline, to exit)" if name == 'baseline' else name
        median = statistics.median(values)
        print(f'| {label} | {median:.2f} | {min(values):.2f} / {max(values):.2f} | '
              f'{median - base:+.2f} | {median / base:.2f} |', flush=True)


def helps_and_imports(runs: int) -> None:
    """Print the table of each executable's ``--help`` and import, ratios to import rclpy."""
    names = ['rclpy'] + list(EXECUTABLES)
    helps: Dict[str, List[float]] = {name: [] for name in names}
    imports: Dict[str, List[float]] = {name: [] for name in names}
    heavy: Dict[str, List[str]] = {}
    for _ in range(runs):
        for name in names:
            module = EXECUTABLES.get(name, 'rclpy')
            helps[name].append(wall_s(module, 1))
            seconds, heavy[name] = import_profile(module)
            imports[name].append(seconds)
    base_help, base_import = (statistics.median(helps['rclpy']),
                              statistics.median(imports['rclpy']))
    print(f'\n### Start-up imports: median of {runs} runs, ratios to import rclpy\n')
    print('| executable | `--help` (s) | ratio | import (s) | ratio | heavy packages loaded |')
    print('| --- | --- | --- | --- | --- | --- |')
    for name in names:
        label = '`import rclpy` (baseline)' if name == 'rclpy' else f'`{name}`'
        h, i = statistics.median(helps[name]), statistics.median(imports[name])
        loaded = ', '.join(heavy[name]) or 'none'
        print(f'| {label} | {h:.2f} | {h / base_help:.1f} | {i:.2f} | {i / base_import:.1f} | '
              f'{loaded} |', flush=True)


def main(argv=None) -> int:
    """Run the start-up benchmark and print its two markdown tables."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--runs', type=int, default=5, help='runs of each (median)')
    args = parser.parse_args(argv)
    if os.environ.get(RERUN_VARIABLE) != '1':
        return rerun_with_probe_profile(args.runs)
    first_messages(args.runs)
    helps_and_imports(args.runs)
    return 0


if __name__ == '__main__':
    sys.exit(main())
