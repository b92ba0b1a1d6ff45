"""
Start-up benchmark: process start to first published message, against ``import rclpy``.

Run as ``python bench/bench_startup.py [--runs N]`` (``make bench``). Each run, in turn:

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
"""

import argparse
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
import time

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


def executable(name: str, module: str) -> list:
    """Return the command of an installed executable, or ``python -m module``."""
    path = INSTALLED / name
    return [str(path)] if path.is_file() else [sys.executable, '-m', module]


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


def import_rclpy_s(domain: int) -> float:
    """Return the wall time of ``python -c 'import rclpy'``."""
    start = time.perf_counter()
    subprocess.run([sys.executable, '-c', 'import rclpy'], env=child_env(domain), check=True)
    return time.perf_counter() - start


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
    cmd = executable('design', 'cd_design.node') + [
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


def main(argv=None) -> int:
    """Run the start-up benchmark and print a markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--runs', type=int, default=5, help='runs of each (median)')
    args = parser.parse_args(argv)
    if os.environ.get(RERUN_VARIABLE) != '1':
        return rerun_with_probe_profile(args.runs)
    base_domain = 100 + os.getpid() % 50
    with tempfile.TemporaryDirectory() as tmp:
        design = write_design(tmp)
        cases = {
            'bare node (bench/relay_node.py), first answer': (
                [sys.executable, str(ROOT / 'bench' / 'relay_node.py'), '130'],
                'actuator_setpoints', True),
            'svd_controller with a design file, first actuator_setpoints': (
                executable('svd_controller', 'cd_control.nodes.svd_controller') + [
                    '--ros-args', '-p', f'design_file:={design}'],
                'actuator_setpoints', True),
            'plant_sim, first profile': (
                executable('plant_sim', 'cd_plant_sim.node'), 'profile', False),
        }
        times = {'baseline': []}
        times.update({name: [] for name in cases})
        for run in range(args.runs):
            domain = base_domain + run
            times['baseline'].append(import_rclpy_s(domain))
            for name, (cmd, listen, feed) in cases.items():
                times[name].append(first_message_s(cmd, domain, listen, feed))
    base = statistics.median(times['baseline'])
    print(f'### Start-up: process start to first published message, median of {args.runs} '
          'runs\n')
    print('| process | median (s) | min / max (s) | minus import rclpy (s) | '
          'ratio to import rclpy |')
    print('| --- | --- | --- | --- | --- |')
    for name, values in times.items():
        label = "python -c 'import rclpy' (baseline, to exit)" if name == 'baseline' else name
        median = statistics.median(values)
        print(f'| {label} | {median:.2f} | {min(values):.2f} / {max(values):.2f} | '
              f'{median - base:+.2f} | {median / base:.2f} |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
