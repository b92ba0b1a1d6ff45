"""
The loop across two hosts (issue 7, item 3): plant_sim and svd_controller apart.

The test makes two network namespaces joined by a veth pair (10.231.0.1/24 and 10.231.0.2/24,
loopback up in each): host A runs plant_sim and the design node, host B svd_controller and a
probe. Discovery stays limited to the two test hosts: ``ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST`` with ``ROS_STATIC_PEERS`` naming the other host (Jazzy; it works with the PyPI
Fast DDS build), so nothing is multicast and no traffic leaves the namespaces. The veth byte
counters show that profiles and setpoints really crossed the link (not shared memory).

It needs root and ``ip``. Where it cannot make the namespaces it is skipped with a one-line
reason (``make test`` prints it in the summary), except when ``CI`` is set: the CI runs as
root, so there the test is required and fails instead. The namespaces are deleted afterwards,
also on failure.
"""

import json
import os
from pathlib import Path
import selectors
import shutil
import signal
import subprocess
import sys
import time

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.multihost]
ROOT = Path(__file__).resolve().parent.parent
NEAR_BEST = 0.011  # lbs: 5.2 % above the best 0.01045 (reference_values.streak_best_two_sigma)
ADDRESSES = {'a': '10.231.0.1', 'b': '10.231.0.2'}
PROFILE_BYTES = 650 * 8
SETPOINT_BYTES = 130 * 8

#: Host B's probe: 2-sigma of the profiles arriving from host A, and the controller's status.
PROBE = r"""
import json, sys, time
from cd_core.ros import codec
from cd_core.metrics import two_sigma
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, String

wanted, near_best, deadline = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
rclpy.init()
node = Node('netns_probe')
qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
sigmas, status = [], {}


def on_profile(msg):
    sigmas.append(two_sigma(codec.from_msg(msg, 650)))
    if len(sigmas) == 1:
        print(json.dumps({'first': sigmas[0]}), flush=True)


node.create_subscription(Float64MultiArray, 'profile', on_profile, qos)
node.create_subscription(String, 'controller/status',
                         lambda m: status.update(json.loads(m.data)), qos)
end = time.monotonic() + deadline
# Also wait for a controller status: its publisher may be discovered after the profile's.
while time.monotonic() < end and not (len(sigmas) >= wanted and sigmas[-1] < near_best
                                      and status):
    rclpy.spin_once(node, timeout_sec=0.1)
print(json.dumps({'profiles': len(sigmas), 'first': sigmas[0] if sigmas else None,
                  'last': sigmas[-1] if sigmas else None, 'status': status}), flush=True)
node.destroy_node()
rclpy.try_shutdown()
"""


def ip(*args, check=True):
    """Run ``ip ARGS``; return the completed process."""
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=30,
                          check=check)


def _cannot_run(reason: str) -> None:
    """Skip with the reason; on CI (``CI`` set), where the test is required, fail instead."""
    if os.environ.get('CI', '').lower() not in ('', '0', 'false'):
        pytest.fail(f'the two-host test is required on CI and cannot run: {reason}')
    pytest.skip(f'two hosts need root and network namespaces: {reason}')


@pytest.fixture
def hosts():
    """
    Yield the two namespaces and their veth names; delete them afterwards.

    Without root, iproute2 or network namespaces the test is skipped, or fails on CI.
    """
    if os.geteuid() != 0:
        _cannot_run(f'running as uid {os.geteuid()}, not root')
    if shutil.which('ip') is None:
        _cannot_run('the ip command (iproute2) is not installed')
    tag = f'{os.getpid() % 100000}'
    ns = {h: f'cdtest{tag}{h}' for h in 'ab'}
    veth = {h: f'cdv{tag}{h}' for h in 'ab'}
    made = []
    try:
        for h in 'ab':
            added = ip('netns', 'add', ns[h], check=False)
            if added.returncode != 0:
                _cannot_run('ip netns add failed: ' + ' '.join(added.stderr.split()))
            made.append(ns[h])
        ip('link', 'add', veth['a'], 'type', 'veth', 'peer', 'name', veth['b'])
        for h in 'ab':
            ip('link', 'set', veth[h], 'netns', ns[h])
            ip('-n', ns[h], 'addr', 'add', f'{ADDRESSES[h]}/24', 'dev', veth[h])
            ip('-n', ns[h], 'link', 'set', veth[h], 'up')
            ip('-n', ns[h], 'link', 'set', 'lo', 'up')
        yield ns, veth
    finally:
        for name in made:  # deleting a namespace deletes its end of the veth pair too
            ip('netns', 'del', name, check=False)
        ip('link', 'del', veth['a'], check=False)  # if it never moved into a namespace


def host_env(peer):
    """Return the environment of a process on one test host: DDS sees itself and the peer."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_STATIC_PEERS=peer,
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get('PYTHONPATH', '')]))
    return env


def start(ns, host, args, log=None):
    """Start ``python ARGS`` inside a namespace, output to a log file (else a pipe)."""
    peer = ADDRESSES['b' if host == 'a' else 'a']
    command = ['ip', 'netns', 'exec', ns[host], sys.executable, *args]
    if log is None:
        return subprocess.Popen(command, cwd=ROOT, env=host_env(peer), bufsize=0,
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    with open(log, 'w') as out:
        return subprocess.Popen(command, cwd=ROOT, env=host_env(peer), stdout=out,
                                stderr=subprocess.STDOUT)


def read_line(proc, timeout_s):
    """Return the next line a child prints (b'' at its end or after timeout_s)."""
    with selectors.DefaultSelector() as selector:
        selector.register(proc.stdout, selectors.EVENT_READ)
        line, end = b'', time.monotonic() + timeout_s
        while not line.endswith(b'\n') and selector.select(max(0.0, end - time.monotonic())):
            byte = proc.stdout.read(1)
            if not byte:
                break
            line += byte
    return line


def veth_bytes(ns, veth, host):
    """Return the bytes received so far on a host's end of the veth pair."""
    done = subprocess.run(['ip', 'netns', 'exec', ns[host], 'cat',
                           f'/sys/class/net/{veth[host]}/statistics/rx_bytes'],
                          capture_output=True, text=True, timeout=30, check=True)
    return int(done.stdout)


def stop(procs):
    """Stop child processes: SIGINT, then SIGKILL after 15 s."""
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in procs:
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_loop_closes_across_two_hosts(hosts, tmp_path):
    """plant_sim + design on host A, svd_controller on host B: 2-sigma falls to near best."""
    ns, veth = hosts
    rx = {h: veth_bytes(ns, veth, h) for h in 'ab'}
    procs = []
    try:
        # The plant starts when its first subscriber (the probe, across the link) appears;
        # it holds the actuators each second until the controller, started then, answers.
        procs.append(start(ns, 'a', ['-m', 'cd_design.node'], tmp_path / 'design.log'))
        procs.append(start(ns, 'a', ['-m', 'cd_plant_sim.node', '--ros-args', '-p',
                                     'lockstep_timeout:=1.0'], tmp_path / 'plant.log'))
        probe = start(ns, 'b', ['-c', PROBE, '185', str(NEAR_BEST), '45'])
        procs.append(probe)
        first = read_line(probe, 30.0)
        logs = {p.name: p.read_text()[-1500:] for p in tmp_path.glob('*.log')}
        assert first, f'no profile reached host B within 30 s: {logs}'
        procs.append(start(ns, 'b', ['-m', 'cd_control.nodes.svd_controller'],
                           tmp_path / 'controller.log'))
        last = read_line(probe, 50.0)
        logs = {p.name: p.read_text()[-1500:] for p in tmp_path.glob('*.log')}
        assert last, f'the probe on host B did not finish: {logs}'
        result = json.loads(last)
    finally:
        stop(procs)
    why = (result, logs)
    assert result['profiles'] >= 185, why
    assert result['first'] > 0.2, why  # open loop (0.28 lbs)
    assert result['last'] < NEAR_BEST, why
    assert result['status']['state'] == 'running' and result['status']['design_hash'], why
    # Each profile came over the veth from A to B, each setpoint from B to A.
    received = {h: veth_bytes(ns, veth, h) - rx[h] for h in 'ab'}
    assert received['b'] >= result['profiles'] * PROFILE_BYTES, (received, why)
    assert received['a'] >= result['profiles'] * SETPOINT_BYTES, (received, why)
