"""
Benchmark of the SVD controller: compute per sample, and DDS latency against a bare relay.

Run as ``python bench/bench_controller.py [--quick] [--part compute|latency]`` (``make bench``).

1. Compute per sample of :meth:`SvdController.update` (error projection, mode update, limits,
   realized-mode feedback) for the 650 x 130 paper machine and a 10,000 x 1,000 machine, as a
   ratio against the two bare matrix-vector products U^T e and V v of the same sizes, measured
   in the same process.
   Three loads: the closed loop on the simulator after settling with a bending limit that
   binds nowhere (5) and with one that binds at every sample (0.2: the QP projection runs,
   in both constraint handlings), and independent random profiles. The same closed loop also
   times float32 products and the setpoints' relative error against float64, and the update
   with U^T e factored through the sparse interaction matrix (cd_core.mode_projection; as
   svd_controller runs it where it pays: at 10,000 x 1,000, not at 650 x 130) with its
   deviation from the dense one.
   Then the constrained update under the bench_mpc limits (range +-0.5, move 0.05, bending
   0.1) on bench_mpc's random 0.3-lbs profiles, mode_space and clipping, against the MPC on
   OSQP built as bench_mpc builds it, in the same process (targets: no slower than the MPC at
   10,000 x 1,000, under 1 ms at 650 x 130).
2. End-to-end latency profile -> actuator_setpoints through DDS between two processes: this
   process publishes a profile and times the answer; the other runs either the svd_controller
   node (with an offline design file) or a bare relay node that answers each profile with an
   n-value message (bench/relay_node.py). Same message sizes, same QoS, same run: the ratio of
   the medians is the controller's cost over the transport (target <= 1.3 for 650 x 130; at
   10,000 x 1,000 at most the relay plus 1.2 x the products' time). The positions go out
   when the answer arrives, a sample before the next profile, as a plant sends them. The
   node warms up 3 ms before each profile is due (``prewarm_lead``, cd_control.svd.prewarm); at
   650 x 130 a third kind runs it with ``prewarm_lead:=0`` (its cold cost), at
   10,000 x 1,000 one with float32 products.
"""

import argparse
import dataclasses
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

from cd_control.svd.controller import SvdController  # noqa: E402
from cd_core.limits import ActuatorLimits  # noqa: E402
from cd_core.model import load_model, model_from_dict  # noqa: E402
from cd_core.ros import codec  # noqa: E402
from cd_design.design import compute_design  # noqa: E402
from cd_design.design_files import save_design  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402

BIG_MODEL = {'name': 'big_10000x1000', 'n_actuators': 1000, 'n_lanes': 10000,
             'actuator_centres': {'rule': 'uniform', 'spacing_lanes': 10.0,
                                  'first_centre_lane': 4.5},
             'response': {'shape': 'vanantwerp2001'}, 'gain_profile': {'shape': 'uniform'},
             'dynamics': {'theta_s': 120.0, 'tau_s': 31.98}}


#: Limits of the compute runs (mils). Settled on the streak, the unconstrained paper machine
#: needs a bending of 0.27 (the 10,000 x 1,000 machine, whose streak is narrower than an
#: actuator spacing, more than 0.5): 0.2 binds at every sample, 5 nowhere.
LIMITS = ActuatorLimits.single(minimum=-10.0, maximum=10.0, max_move=0.5, max_bending=0.2)
LOOSE_BENDING = 5.0
#: Time between profiles in the latency runs (s): 20 Hz, like the transport anchors.
PROFILE_PERIOD_S = 0.05
#: Measurement noise of the closed-loop scenario (lbs per lane; the settled 2-sigma is 0.0105).
NOISE_STD = 0.005


def percentile(values, q):
    """Return the q-th percentile of a list of numbers, q in 0..100."""
    return float(np.percentile(np.asarray(values), q))


def _controller(design, limits=LIMITS, product_dtype='float64', interaction=None,
                handling='mode_space'):
    return SvdController(design.u, design.v, design.new_mode_bank(), design.controlled, limits,
                         product_dtype=product_dtype, interaction=interaction, sigma=design.sigma,
                         constraint_handling=handling)


def _timed(func, *args):
    start = time.perf_counter()
    result = func(*args)
    return time.perf_counter() - start, result


def closed_loop_compute(model, design, limits, settle: int, samples: int,
                        handling: str = 'mode_space') -> dict:
    """
    Time update on the paper machine's closed loop (streak, noise), interleaved with products.

    The simulator closes the loop (untimed); after ``settle`` samples each sample times
    U^T e + V v, the float64 update, the float32 products and the float32-product update on
    the same profile. The float32 controller sees the same profiles (it does not drive the
    plant), so its setpoints compare with the float64 ones sample by sample.
    """
    from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig  # the bench's plant

    sim = PlantSimulator(model, SimulatorConfig(noise_std=NOISE_STD, seed=1))
    # Each its own limits (warm start and counters); the table reports the float64 ones.
    c64 = _controller(design, limits, handling=handling)
    c32 = _controller(design, dataclasses.replace(limits), 'float32', handling=handling)
    cfac = _controller(design, dataclasses.replace(limits),
                       interaction=model.interaction_matrix(), handling=handling)
    for controller in (c64, c32, cfac):
        controller.start(sim.actuator_positions)
    u, v = design.u, design.v
    u32, v32 = u.astype(np.float32), v.astype(np.float32)
    times = {key: [] for key in ('bare', 'update', 'bare32', 'update32', 'update_factored')}
    bound, errors, deviations = 0, [], []
    for k in range(settle + samples):
        profile = sim.profile()
        e32 = profile.astype(np.float32)
        t_bare, _ = _timed(lambda e: v @ (u.T @ e), profile)
        t_update, step = _timed(c64.update, profile)
        t_bare32, _ = _timed(lambda e: v32 @ (u32.T @ e), e32)
        t_update32, step32 = _timed(c32.update, profile)
        t_factored, step_factored = _timed(cfac.update, profile)
        sim.step(step.setpoints)
        if k < settle:
            continue
        for key, value in zip(times, (t_bare, t_update, t_bare32, t_update32, t_factored)):
            times[key].append(value)
        bound += bool(np.any(step.saturated))
        scale = max(np.linalg.norm(step.setpoints), 1e-300)
        errors.append(np.linalg.norm(step32.setpoints - step.setpoints) / scale)
        deviations.append(np.linalg.norm(step_factored.setpoints - step.setpoints) / scale)
    row = {key: statistics.median(value) * 1e6 for key, value in times.items()}
    row.update(size=f'{model.n_lanes} x {model.n_actuators}', bound=bound / samples,
               max_bending=limits.max_bending,
               ratio=row['update'] / row['bare'], ratio32=row['update32'] / row['bare'],
               max_rel_error32=float(np.max(errors)), max_rel_factored=float(np.max(deviations)),
               factored=cfac.mode_projection.factored, solver=c64.qp_solver_name,
               stats=c64.limits.stats)
    return row


def constrained_compute(model, design, samples_svd: int, samples_mpc: int) -> dict:
    """
    Time one constrained sample of each controller under the bench_mpc limits (ms, medians).

    The profiles are bench_mpc's (random, 0.3 lbs: many constraints active every sample); the
    SVD controller in both constraint handlings (built as svd_controller builds it) and the
    MPC on OSQP run here, each on its own closed loop of ideal actuators (positions =
    setpoints).
    """
    from bench_mpc import mpc_controller, TIGHT  # bench_mpc imports this module: not at the top
    profiles = 0.3 * np.random.default_rng(0).standard_normal((8, model.n_lanes))
    out = {}
    # As svd_controller builds it: with the interaction matrix, which it factors U^T e
    # through where that pays (cd_core.mode_projection).
    gain = model.interaction_matrix()
    makers = {'mode_space': lambda: _controller(design, dataclasses.replace(TIGHT),
                                                interaction=gain, handling='mode_space'),
              'clipping': lambda: _controller(design, dataclasses.replace(TIGHT),
                                              interaction=gain, handling='clipping'),
              'mpc_osqp': lambda: mpc_controller(model, dataclasses.replace(TIGHT), 'osqp')[0]}
    for name, make in makers.items():
        controller = make()
        controller.start(np.zeros(model.n_actuators))
        mpc = name.startswith('mpc')
        times, positions, held = [], np.zeros(model.n_actuators), 0
        for k in range(samples_mpc if mpc else samples_svd):
            start = time.perf_counter()
            step = controller.update(profiles[k % 8], positions) if mpc else \
                controller.update(profiles[k % 8])
            times.append(time.perf_counter() - start)
            positions = step.setpoints
            held += bool(step.held)
        out[name] = statistics.median(times) * 1e3
        out[name + '_held'] = held
        if not mpc:
            out[name + '_solver'] = controller.qp_solver_name
    return out


def random_profile_compute(model, design, samples: int) -> dict:
    """Time update on independent random profiles (0.01 std), where the bending limit binds."""
    controller = _controller(design)
    controller.start(np.zeros(model.n_actuators))
    profiles = 0.01 * np.random.default_rng(0).standard_normal((16, model.n_lanes))
    u, v = design.u, design.v
    bare, full, bound = [], [], 0
    for k in range(samples):
        t_bare, _ = _timed(lambda e: v @ (u.T @ e), profiles[k % 16])
        t_update, step = _timed(controller.update, profiles[k % 16])
        bare.append(t_bare)
        full.append(t_update)
        bound += bool(np.any(step.saturated))
    bare_us, full_us = statistics.median(bare) * 1e6, statistics.median(full) * 1e6
    return {'size': f'{model.n_lanes} x {model.n_actuators}', 'update': full_us,
            'bare': bare_us, 'ratio': full_us / bare_us, 'bound': bound / samples}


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
        precision = 'float32' if kind == 'controller_float32' else 'float64'
        lead = ['-p', 'prewarm_lead:=0.0'] if kind == 'controller_no_prewarm' else []
        cmd = [sys.executable, '-m', 'cd_control.nodes.svd_controller', '--ros-args',
               '-p', f'model:={model_path}', '-p', f'design_file:={design_dir}',
               '-p', 'stale_timeout:=1000.0', '-p', f'product_precision:={precision}', *lead]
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
        if state['future'] is not None and not state['future'].done():
            state['future'].set_result(time.perf_counter() - state['sent'])
        # An ideal plant: the actuators go where they are told and report it at once, long
        # before the next profile (a scan later), as plant_sim sends positions first.
        positions.publish(msg)
    node.create_subscription(Float64MultiArray, 'actuator_setpoints', on_answer, qos)
    rng = np.random.default_rng(1)
    times = []
    try:
        deadline = time.monotonic() + 60.0
        while (pub.get_subscription_count() == 0 or positions.get_subscription_count() == 0
               and kind != 'relay' or node.count_publishers('actuator_setpoints') == 0) \
                and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        positions.publish(state['last'])
        executor.spin_once(timeout_sec=0.05)
        for k in range(samples + 10):
            msg = codec.to_msg(0.01 * rng.standard_normal(n_lanes), 'sensor')
            state['future'] = Future()
            state['sent'] = time.perf_counter()
            pub.publish(msg)
            executor.spin_until_future_complete(state['future'], timeout_sec=5.0)
            if state['future'].done() and k >= 10:  # the first answers warm up
                times.append(state['future'].result() * 1e3)
            executor.spin_once(timeout_sec=max(0.0, PROFILE_PERIOD_S - (
                time.perf_counter() - state['sent'])))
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
    return times


def latency_rounds(rounds: int, *args, kinds=('relay', 'controller')) -> dict:
    """Alternate the kinds' runs, so that a change of machine load hits all of them."""
    pooled = {kind: [] for kind in kinds}
    for _ in range(rounds):
        for kind, times in pooled.items():
            times.extend(latency(kind, *args))
    return {kind: {'median_ms': statistics.median(times), 'p99_ms': percentile(times, 99)}
            for kind, times in pooled.items()}


def compute_part(models, quick: bool, designs: dict, products_us: dict) -> None:
    """Print the compute tables (closed loop with loose and binding bending, random)."""
    print('### Compute per sample, closed loop on the simulator after settling (median, us)\n')
    print('| size | max_bending | update | U^T e + V v | ratio | samples a limit bound | '
          'float32 products | update with float32 products | '
          'max rel. error of float32 setpoints | QP projections / failed (solver) | '
          'update with factored U^T e (max rel. deviation) |')
    print('| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |')
    for model in models:
        for bending, handling in ((LOOSE_BENDING, 'mode_space'),
                                  (LIMITS.max_bending, 'mode_space'),
                                  (LIMITS.max_bending, 'clipping')):
            limits = dataclasses.replace(LIMITS, max_bending=bending)
            row = closed_loop_compute(model, designs[model.name], limits, 200,
                                      100 if quick else 300, handling)
            if bending == LOOSE_BENDING:
                products_us[model.name] = row['bare']
            stats = row['stats']
            print(f"| {row['size']} | {bending:g} ({handling}) | {row['update']:.0f} | "
                  f"{row['bare']:.0f} | "
                  f"{row['ratio']:.2f} | {100 * row['bound']:.0f} % | {row['bare32']:.0f} | "
                  f"{row['update32']:.0f} | {row['max_rel_error32']:.1e} | "
                  f"{stats.projections} / {stats.failed} ({row['solver']}) | " + (
                      f"{row['update_factored']:.0f} ({row['max_rel_factored']:.0e})"
                      if row['factored'] else 'dense: not sparse enough') + ' |', flush=True)
    print('\n### Compute per sample, independent random profiles: bending binds (median, us)\n')
    print('| size | update | U^T e + V v | ratio | samples a limit bound |')
    print('| --- | --- | --- | --- | --- |')
    for model in models:
        row = random_profile_compute(model, designs[model.name], 100 if quick else 300)
        print(f"| {row['size']} | {row['update']:.0f} | {row['bare']:.0f} | "
              f"{row['ratio']:.2f} | {100 * row['bound']:.0f} % |", flush=True)
    print('\n### Constrained update under the bench_mpc limits (range +-0.5, move 0.05, '
          'bending 0.1), random 0.3-lbs profiles, against the MPC on OSQP (median, ms)\n')
    print('| size | SVD mode_space (QP solver) | SVD clipping (QP solver) | MPC osqp | '
          'mode_space / MPC | holds (mode_space / clipping / MPC) |')
    print('| --- | --- | --- | --- | --- | --- |')
    for model in models:
        big = model.name == BIG_MODEL['name']
        row = constrained_compute(model, designs[model.name], 30 if quick else 100,
                                  5 if big else (30 if quick else 100))
        print(f"| {model.n_lanes} x {model.n_actuators} | {row['mode_space']:.2f} "
              f"({row['mode_space_solver']}) | {row['clipping']:.2f} ({row['clipping_solver']}) "
              f"| {row['mpc_osqp']:.2f} | {row['mode_space'] / row['mpc_osqp']:.2f} | "
              f"{row['mode_space_held']} / {row['clipping_held']} / {row['mpc_osqp_held']} |",
              flush=True)


def products_time_us(design, samples: int = 200, idle_s: float = 0.0) -> float:
    """
    Return the median time of U^T e + V v (us) for a design.

    With ``idle_s`` > 0 each product follows that long an idle (a sleep), as in a node that
    waits for its next profile: the caches are then cold (on a shared virtual machine other
    tenants use them meanwhile) and the same products take longer than back to back.
    """
    e = 0.01 * np.random.default_rng(0).standard_normal(design.u.shape[0])
    times = []
    for _ in range(samples):
        if idle_s > 0:
            time.sleep(idle_s)
        times.append(_timed(lambda x: design.v @ (design.u.T @ x), e)[0])
    return statistics.median(times) * 1e6


def latency_part(models, quick: bool, designs: dict, products_us: dict) -> None:
    """Print the DDS latency table: the controller node against a bare relay."""
    print('\n### Latency profile -> actuator_setpoints through DDS, two processes (ms)\n')
    print('| size | relay median / p99 | controller median / p99 | ratio of medians | '
          'controller - relay | 1.2 x U^T e + V v back to back / after the idle between '
          'profiles |')
    print('| --- | --- | --- | --- | --- | --- |')
    domain = 150 + os.getpid() % 50
    with tempfile.TemporaryDirectory() as tmp:
        for model in models:
            model_path, big = 'paper_machine', model.name == BIG_MODEL['name']
            if big:
                model_path = str(Path(tmp) / 'big.yaml')
                Path(model_path).write_text(yaml.safe_dump(BIG_MODEL))
            design_dir = str(Path(tmp) / model.name)
            save_design(designs[model.name], design_dir)
            kinds = ('relay', 'controller') + (('controller_float32',) if big
                                               else ('controller_no_prewarm',))
            # The machine's load drifts between runs a few seconds apart: more, shorter
            # alternating rounds where the ratio is close to its target (650 x 130).
            rounds, samples = (3, 100) if big else (8, 50)
            found = latency_rounds(2 if quick else rounds, model_path, design_dir,
                                   model.n_lanes, model.n_actuators, 30 if quick else samples,
                                   domain, kinds=kinds)
            relay = found['relay']
            products = products_us.get(model.name) or products_time_us(designs[model.name])
            idle_products = products_time_us(designs[model.name], 40, PROFILE_PERIOD_S)
            for kind in kinds[1:]:
                ctrl = found[kind]
                label = {'controller_float32': ' (float32 products)',
                         'controller_no_prewarm': ' (prewarm_lead 0: no warm-up)'}.get(kind, '')
                print(f'| {model.n_lanes} x {model.n_actuators}{label} | '
                      f'{relay["median_ms"]:.2f} / {relay["p99_ms"]:.2f} | '
                      f'{ctrl["median_ms"]:.2f} / {ctrl["p99_ms"]:.2f} | '
                      f'{ctrl["median_ms"] / relay["median_ms"]:.2f} | '
                      f'{ctrl["median_ms"] - relay["median_ms"]:.2f} | '
                      f'{1.2e-3 * products:.2f} / {1.2e-3 * idle_products:.2f} |', flush=True)


def main(argv=None) -> int:
    """Run both parts (or one, ``--part``) and print markdown tables."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='fewer samples, paper size only')
    parser.add_argument('--part', choices=('all', 'compute', 'latency'), default='all',
                        help='run only the compute or only the DDS latency part')
    parser.add_argument('--paper-only', action='store_true', help='650 x 130 only')
    args = parser.parse_args(argv)
    models = [load_model('paper_machine')]
    if not (args.quick or args.paper_only):
        models.append(model_from_dict(BIG_MODEL))
    designs = {model.name: compute_design(model, {'lambda': 495.6}) for model in models}
    products_us: dict = {}
    if args.part in ('all', 'compute'):
        compute_part(models, args.quick, designs, products_us)
    if args.part in ('all', 'latency'):
        latency_part(models, args.quick, designs, products_us)
    return 0


if __name__ == '__main__':
    sys.exit(main())
