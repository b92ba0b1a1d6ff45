"""
Benchmark: the SVD controller against the CD-MPC, side by side in one run (issue 13, item 5).

Run as ``python bench/bench_mpc.py [--quick]`` (``make bench``).

1. Closed loop on the 650 x 130 paper machine (streak disturbance, 60 simulated minutes)
   under tight range and bending limits, the plant enforcing the same limits: the 2-sigma
   reached (mean of the last 10 minutes), the unconstrained best (least-squares residual over
   the controlled modes), the constraint activity (actuators at a range or bending limit,
   mean over the run and at the end) and the compute per sample (median), for the SVD
   controller (IMC-PI, mu-optimal lambda, epsilon 0.12, Dykstra limits) and the MPC (Hp = 8
   after the dead time, Hu = 1, each QP solver).
   Then the off-control redesign (the SVD without two columns) against a full SVD.
2. Compute per sample at 10,000 x 1,000 under the same tight limits on random 0.3-lbs
   profiles (many constraints active; the SVD controller over 100 samples, the MPC over a
   few: 5), as the ratio MPC / SVD, both measured here.
"""

import argparse
from pathlib import Path
import statistics
import sys
import time

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

from bench_controller import BIG_MODEL  # noqa: E402
from benchlib import median_seconds  # noqa: E402
from cd_control.mpc.controller import model_mpc, MpcConfig  # noqa: E402
from cd_control.predict.steady_state import predict  # noqa: E402
from cd_control.svd.controller import SvdController  # noqa: E402
from cd_control.svd.off_control import off_mask, reduced_svd  # noqa: E402
from cd_core.limits import ActuatorLimits, bending  # noqa: E402
from cd_core.metrics import two_sigma  # noqa: E402
from cd_core.model import load_model, model_from_dict  # noqa: E402
from cd_design.design import compute_design  # noqa: E402
from cd_design.stacked import stacked_problem  # noqa: E402
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig  # noqa: E402
import numpy as np  # noqa: E402

T_S = 20.0
TIGHT = ActuatorLimits.single(minimum=-0.5, maximum=0.5, max_move=0.05, max_bending=0.1)


def activity(positions: np.ndarray, limits: ActuatorLimits) -> float:
    """Return the fraction of actuators at a range limit or touching a bending limit."""
    tol = 1e-6
    at_range = np.abs(positions) >= limits.maximum - tol
    curve = np.abs(bending(positions)) >= limits.max_bending - tol
    at_bend = np.zeros(positions.size, dtype=bool)
    at_bend[1:-1] = curve
    return float(np.mean(at_range | at_bend))


def svd_controller(model, limits):
    """Return an SVD controller at the mu-optimal IMC-PI lambda and its step function."""
    design = compute_design(model, {'lambda': 495.6})
    controller = SvdController(design.u, design.v, design.new_mode_bank(), design.controlled,
                               limits, sigma=design.sigma)
    return controller, lambda profile, positions: controller.update(profile).setpoints


def zone_limits(limits: ActuatorLimits, n: int) -> ActuatorLimits:
    """Return the one-beam ActuatorLimits of single-beam ActuatorLimits."""
    return ActuatorLimits(lower=np.full(n, limits.minimum), upper=np.full(n, limits.maximum),
                          max_move=np.full(n, limits.max_move), sizes=(n,),
                          max_bend1=(limits.max_bend1,), max_bending=(limits.max_bending,))


def mpc_controller(beams, limits, solver, mean_free=False, problem=None):
    """Return a CD-MPC of a (one-beam) model and its step function."""
    mpc = model_mpc(beams, T_S, MpcConfig(solver=solver, mean_free=mean_free),
                    zone_limits(limits, beams.n_zones), problem)
    return mpc, lambda profile, positions: mpc.update(profile, positions).setpoints


def predicted(beams, limits, disturbance, mean_free):
    """Return predict's 2-sigma of the MPC's constrained steady state (one QP)."""
    problem = stacked_problem(beams)
    problem = type(problem)(problem.gain, problem.output_scale, problem.input_scale,
                            problem.svd, zone_limits(limits, beams.n_zones), problem.target)
    sheets = [np.arange(beams.n_bins)] if mean_free else None
    return two_sigma(predict(problem, disturbance, np.zeros(beams.n_zones), 'mpc',
                             sheets=sheets).profile)


def closed_loop(model, limits, make, steps):
    """Run one controller against the simulator; return the figures of part 1."""
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, limits=limits))
    controller, step = make()
    controller.start(sim.actuator_positions)
    sigmas, active, times = [], [], []
    for _ in range(steps):
        profile = sim.profile()
        sigmas.append(two_sigma(profile))
        start = time.perf_counter()
        setpoints = step(profile, sim.actuator_positions)
        times.append(time.perf_counter() - start)
        assert np.all(np.isfinite(setpoints))
        active.append(activity(sim.step(setpoints), limits))
    return {'two_sigma': float(np.mean(sigmas[-30:])), 'active_mean': float(np.mean(active)),
            'active_end': active[-1], 'ms': statistics.median(times) * 1e3}


def best_unconstrained(model):
    """Return the 2-sigma left by the controlled modes (epsilon 0.12) on the streak."""
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S))
    design = compute_design(model, {'lambda': 495.6})
    u_c = design.u[:, design.controlled]
    d = sim.disturbance_profile
    return two_sigma(d - u_c @ (u_c.T @ d))


def big_compute(samples_svd: int, samples_mpc: int) -> dict:
    """Time one sample of each controller at 10,000 x 1,000 (ms, medians)."""
    model = model_from_dict(BIG_MODEL)
    limits = TIGHT  # with 0.3-lbs profiles many constraints are active, as in part 1
    rng = np.random.default_rng(0)
    profiles = 0.3 * rng.standard_normal((8, model.n_lanes))
    controller, svd_step = svd_controller(model, limits)
    controller.start(np.zeros(model.n_actuators))
    beams = model_from_dict(BIG_MODEL)
    problem = stacked_problem(beams)
    out = {}
    for name, (obj, step), samples in (
            ('svd', (controller, svd_step), samples_svd),
            ('mpc_osqp', mpc_controller(beams, limits, 'osqp', problem=problem), samples_mpc),
            ('mpc_daqp', mpc_controller(beams, limits, 'daqp', problem=problem), samples_mpc)):
        if name != 'svd':
            obj.start(np.zeros(model.n_actuators))
        times, positions = [], np.zeros(model.n_actuators)
        for k in range(samples):
            start = time.perf_counter()
            positions = step(profiles[k % 8], positions)
            times.append(time.perf_counter() - start)
        out[name] = statistics.median(times) * 1e3
    return out


def main(argv=None) -> int:
    """Run both parts and print markdown tables."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='30 min, paper size only')
    parser.add_argument('--big-only', action='store_true', help='only part 2')
    args = parser.parse_args(argv)
    if args.big_only:
        print_big()
        return 0
    paper = load_model('paper_machine')
    steps = 90 if args.quick else 180
    print(f'### Closed loop, 650 x 130, streak, {steps * T_S / 60:.0f} min, limits: range '
          f'+-{TIGHT.maximum}, move {TIGHT.max_move}, bending {TIGHT.max_bending}\n')
    print(f'unconstrained best (controlled modes): {best_unconstrained(paper):.4f}\n')
    print('| controller | 2-sigma reached | actuators at a limit, mean / end | ms per sample |')
    print('| --- | --- | --- | --- |')
    beams = load_model('paper_machine')
    rows = {'svd': lambda: svd_controller(paper, TIGHT)}
    for solver in ('daqp', 'osqp', 'proxsuite'):
        rows[f'mpc {solver}'] = lambda s=solver: mpc_controller(beams, TIGHT, s)
    rows['mpc daqp mean-free'] = lambda: mpc_controller(beams, TIGHT, 'daqp', True)
    results = {}
    for name, make in rows.items():
        results[name] = row = closed_loop(paper, TIGHT, make, steps)
        print(f"| {name} | {row['two_sigma']:.4f} | {row['active_mean']:.2f} / "
              f"{row['active_end']:.2f} | {row['ms']:.2f} |", flush=True)
    disturbance = PlantSimulator(paper, SimulatorConfig(sample_time_s=T_S)).disturbance_profile
    for mean_free, name in ((False, 'mpc daqp'), (True, 'mpc daqp mean-free')):
        best = predicted(beams, TIGHT, disturbance, mean_free)
        print(f"\npredict's MPC optimum{' (mean-free)' if mean_free else ''}: {best:.4f}; "
              f"{name} ends at {results[name]['two_sigma'] / best:.4f} x it")
    svd, mpc = results['svd'], results['mpc daqp']
    print(f"\nSVD 2-sigma / MPC (daqp) 2-sigma: {svd['two_sigma'] / mpc['two_sigma']:.3f} "
          f"(goal <= 1.10); MPC / SVD compute: {mpc['ms'] / svd['ms']:.1f} (goal >= 100)")
    timing = redesign_timing()
    print(f"\nOff-control redesign (zones 12, 57 off, 650 x 130): {timing['reduced_ms']:.2f} ms; "
          f"economy SVD of P_CD[:, on] {timing['full_ms']:.2f} ms (ratio "
          f"{timing['reduced_ms'] / timing['full_ms']:.2f}; goal < 10 ms)")
    if not args.quick:
        print_big()
    return 0


def redesign_timing(repeats: int = 30) -> dict:
    """Time the off-control redesign (two zones off) against a full SVD of P_CD (ms)."""
    paper = load_model('paper_machine')
    gain = paper.interaction_matrix()
    design = compute_design(paper, {'lambda': 495.6})
    off = off_mask([12, 57], 130)

    def median(func):
        return median_seconds(func, repeats) * 1e3
    reduced = median(lambda: reduced_svd(design.u, design.sigma, design.v, off))
    full = median(lambda: np.linalg.svd(gain[:, ~off], full_matrices=False))
    return {'reduced_ms': reduced, 'full_ms': full}


def print_big() -> None:
    """Run part 2 and print its table."""
    big = big_compute(100, 5)
    print('\n### Compute per sample, 10,000 x 1,000 (ms, median)\n')
    print('| SVD controller | MPC osqp | MPC daqp | MPC osqp / SVD | MPC daqp / SVD |')
    print('| --- | --- | --- | --- | --- |')
    print(f"| {big['svd']:.2f} | {big['mpc_osqp']:.1f} | {big['mpc_daqp']:.1f} | "
          f"{big['mpc_osqp'] / big['svd']:.2f} | {big['mpc_daqp'] / big['svd']:.2f} |")


if __name__ == '__main__':
    sys.exit(main())
