"""
Benchmark of the SVD/IMC robust design (run as ``python bench/bench_design.py``).

Times the whole IMC-PI design (economy SVD, epsilon mask, the continuous lambda search and the
exact sampled-data one, the robust-stability limits of the exact and the constant-hold analyses,
mu and robust-stability curves, discrete mode bank, hash) of the 650 x 130 paper machine and of a
10,000-lane x 1,000-actuator machine, its lambda searches alone (continuous, exact sampled,
constant-hold), the exact robust-stability limit alone, and one live-gate decision (the exact
sampled robust-stability bound the svd_controller computes for a live lambda retune,
:func:`cd_design.design.robust_stability_mu_peak`), against a baseline measured in the same
process: one plain
``numpy.linalg.svd(P, full_matrices=False)`` of the same matrix. Reports medians, the ratio to
the baseline, the target beside each figure (the whole design at 650 x 130 within 0.3 s, at
10,000 x 1,000 within 1.5 SVDs; a live-gate decision within 50 ms; the searches have none of
their own: they are parts of the design), the design's median process time beside its wall
time (the machine is shared: the CPU time says what waiting added), and peak memory
(tracemalloc peak of one separate run, and the process's maximum resident set size). Set
OPENBLAS_NUM_THREADS=1 in the environment for single-thread figures (the shared anchors in
docs/measured_anchors.md are single-threaded).
"""

import argparse
import os
from pathlib import Path
import platform
import resource
import sys
import time
import tracemalloc

from benchlib import median_seconds

ROOT = Path(__file__).resolve().parent.parent


def _import_project():
    """Import the project from the source tree (the script is run without installing)."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import numpy
    from cd_design.design import compute_design, robust_stability_mu_peak
    from cd_design.harmonic_tuning import exact_fastest_robust_lambda, exact_mu_optimal_lambda
    from cd_design.sampled_tuning import sampled_mu_optimal_lambda
    from cd_design.tuning import mu_optimal_lambda
    from cd_core.weights import Weights
    from cd_core.model import load_model, model_from_dict
    return (numpy, compute_design, robust_stability_mu_peak, sampled_mu_optimal_lambda,
            mu_optimal_lambda, Weights, load_model, model_from_dict, exact_mu_optimal_lambda,
            exact_fastest_robust_lambda)


def _peak_mb(func) -> float:
    tracemalloc.start()
    try:
        func()
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def _wide_machine(model_from_dict):
    """Return the 10,000-lane, 1,000-actuator machine: paper response, 10 lanes per actuator."""
    return model_from_dict({
        'name': 'wide_10000x1000', 'n_lanes': 10000, 'n_actuators': 1000,
        'actuator_centres': {'rule': 'uniform', 'spacing_lanes': 10.0,
                             'first_centre_lane': 4.5},
        'response': {'shape': 'vanantwerp2001'},
        'gain_profile': {'shape': 'uniform', 'value': 1.0},
        'dynamics': {'theta_s': 120.0, 'tau_s': 31.98},
    })


def main(argv=None) -> int:
    """Run the benchmark and print a markdown table; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--repeats', type=int, default=5, help='runs per paper-machine figure')
    parser.add_argument('--big-repeats', type=int, default=3, help='runs per 10k x 1k figure')
    parser.add_argument('--skip-big', action='store_true', help='only the paper machine')
    args = parser.parse_args(argv)
    (numpy, compute_design, robust_stability_mu_peak, sampled_mu_optimal_lambda,
     mu_optimal_lambda, weights_cls, load_model, model_from_dict, exact_mu_optimal_lambda,
     exact_fastest_robust_lambda) = _import_project()
    params = {'method': 'imc_pi', 'lambda': 'auto', 'epsilon': 0.12, 'sample_time': 20.0}
    period = params['sample_time']
    rows = []
    cases = [('paper machine 650 x 130', load_model('paper_machine'), args.repeats, 0.3)]
    if not args.skip_big:
        cases.append(('10,000 x 1,000', _wide_machine(model_from_dict), args.big_repeats, None))
    for label, model, repeats, design_target_s in cases:
        p_cd = numpy.array(model.interaction_matrix())
        model.fingerprint()  # build and cache P_CD outside the timings
        theta, tau, weights = model.theta_s, model.tau_s, weights_cls()
        baseline = median_seconds(lambda: numpy.linalg.svd(p_cd, full_matrices=False), repeats)
        design_time = median_seconds(lambda: compute_design(model, params), repeats)
        design_cpu = median_seconds(lambda: compute_design(model, params), repeats,
                                    clock=time.process_time)
        peak = _peak_mb(lambda: compute_design(model, params))
        design = compute_design(model, params)
        design_target = (f'<= {design_target_s / baseline:.1f} ({design_target_s} s)'
                         if design_target_s else f'<= 1.5 ({1.5 * baseline:.2f} s)')
        rows.append((label, 'numpy economy SVD (baseline)', baseline, 1.0, 'baseline',
                     float('nan'), ''))
        if design_target_s is not None:  # the searches and the gate do not depend on the size
            part = f"none of its own (in the design's {design_target_s} s)"
            search_time = median_seconds(
                lambda: mu_optimal_lambda(theta, tau, weights, 'pi'), repeats)
            sampled_time = median_seconds(
                lambda: sampled_mu_optimal_lambda(theta, tau, period, weights, 'pi'), repeats)
            guess = design.sampled.continuous_lambda_star_s
            exact_time = median_seconds(lambda: exact_mu_optimal_lambda(
                theta, tau, period, weights, 'pi', guess_s=guess), repeats)
            limit_time = median_seconds(lambda: exact_fastest_robust_lambda(
                theta, tau, period, weights, 'pi',
                start_s=design.sampled.constant_hold_lambda_rs_limit_s), repeats)
            # The live gate on a lambda retune (240 s: robustly stable on the paper machine).
            gate_time = median_seconds(lambda: robust_stability_mu_peak(
                240.0, theta, tau, weights, 'pi', sample_time_s=period), max(repeats, 20))
            rows.append((label, 'continuous mu-optimal lambda search (400 freq.)', search_time,
                         search_time / baseline, part, float('nan'), ''))
            rows.append((label, 'constant-hold mu-optimal lambda search (400 freq.; not in the '
                         'design)', sampled_time, sampled_time / baseline, 'none of its own',
                         float('nan'), ''))
            rows.append((label, 'exact sampled-data mu-optimal lambda search', exact_time,
                         exact_time / baseline, part, float('nan'), ''))
            rows.append((label, 'exact sampled-data robust-stability limit', limit_time,
                         limit_time / baseline, part, float('nan'), ''))
            rows.append((label, 'live-gate decision (exact RS bound, one lambda)', gate_time,
                         gate_time / baseline, f'<= {0.05 / baseline:.1f} (50 ms)',
                         float('nan'), ''))
        rows.append((label, 'whole IMC-PI design', design_time, design_time / baseline,
                     design_target, peak,
                     f'CPU {design_cpu:.3f} s; lambda {design.lambda_s:.1f} s, sampled mu '
                     f'{design.sampled.mu_peak:.4f}, {design.n_controlled} modes'))
    print(f'Python {platform.python_version()}, numpy {numpy.__version__}, '
          f'OPENBLAS_NUM_THREADS={os.environ.get("OPENBLAS_NUM_THREADS", "unset")}, '
          f'{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; medians of wall '
          'time (CPU: of process time); peak = tracemalloc peak of one design run\n')
    print('| machine | stage | median (s) | ratio to SVD | target ratio | peak (MB) | result |')
    print('| --- | --- | --- | --- | --- | --- | --- |')
    for label, stage, seconds, ratio, target, peak, note in rows:
        peak_text = '' if peak != peak else f'{peak:.0f}'
        print(f'| {label} | {stage} | {seconds:.4f} | {ratio:.2f} | {target} | {peak_text} '
              f'| {note} |')
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f'\nprocess max RSS: {rss_mb:.0f} MB')
    return 0


if __name__ == '__main__':
    sys.exit(main())
