"""
Benchmark of the SVD controller: compute per sample, and DDS latency against a bare relay.

Run as ``python bench/bench_controller.py [--quick]`` (``make bench``).

1. Compute per sample of :meth:`SvdController.update` (error projection, mode update, limits,
   realized-mode feedback) for the 650 x 130 paper machine and a 10,000 x 1,000 machine, as a
   ratio against the two bare matrix-vector products U^T e and V v of the same sizes, measured
   in the same process.
2. End-to-end latency profile -> actuator_setpoints through DDS between two processes: this
   process publishes a profile and times the answer; the other runs either the svd_controller
   node (with an offline design file) or a bare relay node that answers each profile with an
   n-value message (bench/relay_node.py). Same message sizes, same QoS, same run: the ratio of
   the medians is the controller's cost over the transport (target <= 1.3 for 650 x 130).
"""

import argparse
import os
from pathlib import Path
import signal
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from cd_control.controller import SvdController  # noqa: E402
from cd_core import codec  # noqa: E402
from cd_core.limits import ActuatorLimits  # noqa: E402
from cd_core.model import load_model, model_from_dict  # noqa: E402
from cd_design.design import compute_design  # noqa: E402
from cd_design.design_files import save_design  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402

BIG_MODEL = {'name': 'big_10000x1000', 'n_actuators': 1000, 'n_lanes': 10000,
             'actuator_centres': {'rule': 'uniform', 'spacing_lanes': 10.0,
                                  'first_centre_lane': 4.5},
             'response': {'shape': 'vanantwerp2001'}, 'gain_profile': {'shape': 'uniform'},
             'dynamics': {'theta_s': 120.0, 'tau_s': 31.98}}


def percentile(values, q):
    """Return the q-th percentile of a list of numbers, q in 0..100."""
    return float(np.percentile(np.asarray(values), q))


def compute_per_sample(model, repeats: int) -> dict:
    """Time SvdController.update against U^T e + V v on the same sizes (microseconds)."""
    design = compute_design(model, {'lambda': 495.6})
    limits = ActuatorLimits(minimum=-10.0, maximum=10.0, max_move=0.5, max_bending=0.2)
    controller = SvdController(design.u, design.v, design.new_mode_bank(), design.controlled,
                               limits)
    controller.start(np.zeros(model.n_actuators))
    rng = np.random.default_rng(0)
    profiles = 0.01 * rng.standard_normal((16, model.n_lanes))

    def timed(func):
        times = []
        for k in range(repeats):
            start = time.perf_counter()
            func(profiles[k % 16])
            times.append(time.perf_counter() - start)
        return statistics.median(times) * 1e6

    u, v = design.u, design.v
    bare = timed(lambda e: v @ (u.T @ e))
    full = timed(controller.update)
    return {'size': f'{model.n_lanes} x {model.n_actuators}', 'update_us': full,
            'matvec_us': bare, 'ratio': full / bare}


def _env(domain: int) -> dict:
    env = dict(os.environ)
    env.update({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': str(domain),
                'PYTHONPATH': os.pathsep.join([str(ROOT), env.get('PYTHONPATH', '')])})
    env.setdefault('ROS_LOG_DIR', str(ROOT / 'build' / 'ros_log'))
    return env


def latency(kind: str, model_path: str, design_dir: str, n_lanes: int, n_actuators: int,
            samples: int, domain: int) -> dict:
    """Run the controller or the relay in a child process; time profile -> setpoints (ms)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.task import Future
    from std_msgs.msg import Float64MultiArray

    os.environ.update(_env(domain))
    if kind == 'relay':
        cmd = [sys.executable, str(ROOT / 'bench' / 'relay_node.py'), str(n_actuators)]
    else:
        cmd = [sys.executable, '-m', 'cd_control.controller_node', '--ros-args',
               '-p', f'model:={model_path}', '-p', f'design_file:={design_dir}',
               '-p', 'stale_timeout:=1000.0']
    child = subprocess.Popen(cmd, env=_env(domain), stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node('latency_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Float64MultiArray, 'profile', qos)
    positions = node.create_publisher(Float64MultiArray, 'actuator_positions', qos)
    state = {'future': None, 'sent': 0.0, 'last': codec.to_msg(np.zeros(n_actuators),
                                                               'actuator')}

    def on_answer(msg):
        state['last'] = msg  # an ideal plant: the actuators go where they are told
        if state['future'] is not None and not state['future'].done():
            state['future'].set_result(time.perf_counter() - state['sent'])
    node.create_subscription(Float64MultiArray, 'actuator_setpoints', on_answer, qos)
    rng = np.random.default_rng(1)
    times = []
    try:
        deadline = time.monotonic() + 60.0
        while (pub.get_subscription_count() == 0 or positions.get_subscription_count() == 0
               and kind != 'relay' or node.count_publishers('actuator_setpoints') == 0) \
                and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for k in range(samples + 10):
            positions.publish(state['last'])
            msg = codec.to_msg(0.01 * rng.standard_normal(n_lanes), 'sensor')
            state['future'] = Future()
            state['sent'] = time.perf_counter()
            pub.publish(msg)
            executor.spin_until_future_complete(state['future'], timeout_sec=5.0)
            if state['future'].done() and k >= 10:  # the first answers warm up
                times.append(state['future'].result() * 1e3)
            # 20 Hz, like the transport anchors
            executor.spin_once(timeout_sec=max(0.0, 0.05 - (time.perf_counter()
                                                            - state['sent'])))
    finally:
        child.send_signal(signal.SIGINT)
        try:
            child.wait(timeout=30)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    if not times:
        raise RuntimeError(f'{kind} never answered: {child.stderr.read().decode()[-500:]}')
    return {'median_ms': statistics.median(times), 'p99_ms': percentile(times, 99),
            'answered': len(times), 'sent': samples}


def main(argv=None) -> int:
    """Run both parts and print markdown tables."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='fewer samples, paper size only')
    args = parser.parse_args(argv)
    paper = load_model('paper_machine')
    big = model_from_dict(BIG_MODEL)
    print('### Compute per sample (median, microseconds)\n')
    print('| size | update | U^T e + V v | ratio |')
    print('| --- | --- | --- | --- |')
    for model in ([paper] if args.quick else [paper, big]):
        row = compute_per_sample(model, 50 if args.quick else 300)
        print(f"| {row['size']} | {row['update_us']:.0f} | {row['matvec_us']:.0f} | "
              f"{row['ratio']:.2f} |", flush=True)
    print('\n### Latency profile -> actuator_setpoints through DDS, two processes (ms)\n')
    print('| size | relay median / p99 | controller median / p99 | ratio of medians |')
    print('| --- | --- | --- | --- |')
    domain = 150 + os.getpid() % 50
    with tempfile.TemporaryDirectory() as tmp:
        for model, cfg in ([(paper, None)] if args.quick else [(paper, None), (big, BIG_MODEL)]):
            model_path = 'paper_machine'
            if cfg is not None:
                model_path = str(Path(tmp) / 'big.yaml')
                Path(model_path).write_text(yaml.safe_dump(cfg))
            design_dir = str(Path(tmp) / model.name)
            save_design(compute_design(model, {'lambda': 495.6}), design_dir)
            samples = 60 if args.quick else 300
            relay = latency('relay', model_path, design_dir, model.n_lanes, model.n_actuators,
                            samples, domain)
            ctrl = latency('controller', model_path, design_dir, model.n_lanes,
                           model.n_actuators, samples, domain)
            print(f'| {model.n_lanes} x {model.n_actuators} | {relay["median_ms"]:.2f} / '
                  f'{relay["p99_ms"]:.2f} | {ctrl["median_ms"]:.2f} / {ctrl["p99_ms"]:.2f} | '
                  f'{ctrl["median_ms"] / relay["median_ms"]:.2f} |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
