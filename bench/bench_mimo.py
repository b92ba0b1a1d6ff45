"""
Benchmark: the standard full-MIMO H-inf design against the decoupled design (seed section 5.1.1).

Run as ``python bench/bench_mimo.py [--quick] [--budget SECONDS]`` with OPENBLAS_NUM_THREADS=1.

For square n x n CD plants (banded symmetric Toeplitz, response table [1.0, 0.5, 0.2], uniform
gains, delay as a 3rd-order Pade) it times:

- MIMO: one ``control.hinfsyn`` on the generalized plant (45) (7n states, 4n inputs and outputs),
  python-control's own gamma search, as in ``measured_anchors.md``; n grows (2, 4, 8, 12, 16,
  20, 24, ...) while the predicted time of the next size fits in the budget;
- decoupled H-inf: SVD + one SISO ``control.hinfsyn`` per mode; by Theorem 1 (D = I) its largest
  gamma equals the MIMO gamma, which the table checks;
- decoupled mu-synthesis: SVD + ONE SISO DK-iteration (``cd_design.dk``) + eq. (25) for every mode
  (the package's ``dk_full_order``).

and then the decoupled mu-synthesis for the 650 x 130 paper machine and a 10,000 x 1,000 machine.
Compared where both finish: gamma (the H-inf norm both minimize, D = I) and the repeated-scalar
robust-performance mu (Pade plant) of each controller; the MIMO controller's mu is evaluated mode
by mode after checking that V^T K U is diagonal (``mimo_benchmark.mode_mu``). Peak memory is the
tracemalloc peak of one run (numpy and slycot work arrays are allocated through numpy), times
from a separate untraced run except for the MIMO synthesis. Growth
exponents: log-log least squares of time and peak memory against n.
"""

import argparse
import os
from pathlib import Path
import platform
import sys
import time
import tracemalloc

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from cd_core.model import load_model, model_from_dict  # noqa: E402
from cd_core.weights import Weights  # noqa: E402
from cd_design.dk import dk_full_order, dk_mode_bank  # noqa: E402
from cd_design.generalized_plant import siso_generalized_plant  # noqa: E402
from cd_design.mimo_benchmark import mimo_hinf, mode_mu  # noqa: E402
from cd_design.mu import default_frequency_grid  # noqa: E402
from cd_design.svd import plant_svd  # noqa: E402
import control as ct  # noqa: E402
import numpy as np  # noqa: E402

THETA_S, TAU_S = 120.0, 31.98


def square_model(n: int):
    """Return the n x n banded symmetric Toeplitz CD model of the benchmark."""
    return model_from_dict({
        'name': f'square_{n}', 'n_lanes': n, 'n_actuators': n,
        'actuator_centres': {'rule': 'uniform', 'spacing_lanes': 1.0, 'first_centre_lane': 0.0},
        'response': {'shape': 'table', 'coefficients': [1.0, 0.5, 0.2]},
        'gain_profile': {'shape': 'uniform', 'value': 1.0},
        'dynamics': {'theta_s': THETA_S, 'tau_s': TAU_S}})


def wide_model():
    """Return the 10,000-lane, 1,000-actuator machine (paper response, 10 lanes per actuator)."""
    return model_from_dict({
        'name': 'wide_10000x1000', 'n_lanes': 10000, 'n_actuators': 1000,
        'actuator_centres': {'rule': 'uniform', 'spacing_lanes': 10.0, 'first_centre_lane': 4.5},
        'response': {'shape': 'vanantwerp2001'},
        'gain_profile': {'shape': 'uniform', 'value': 1.0},
        'dynamics': {'theta_s': THETA_S, 'tau_s': TAU_S}})


def measured(func, separate_memory_run: bool = True):
    """
    Return (result, seconds, tracemalloc peak MB) of ``func``.

    tracemalloc slows Python-heavy code (the DK-iteration's fits: about 4x), so by default the
    time comes from a plain run and the peak from a second, traced run; the MIMO synthesis
    (Fortran) is timed and traced in one run.
    """
    if separate_memory_run:
        start = time.perf_counter()
        func()
        seconds = time.perf_counter() - start
    tracemalloc.start()
    start = time.perf_counter()
    try:
        out = func()
        if not separate_memory_run:
            seconds = time.perf_counter() - start
        return out, seconds, tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def exponent(n, values) -> float:
    """Return the slope of log(values) against log(n) (least squares), NaN below 2 points."""
    n, values = np.asarray(n, float), np.asarray(values, float)
    keep = np.isfinite(values) & (values > 0)
    if np.count_nonzero(keep) < 2:
        return float('nan')
    return float(np.polyfit(np.log(n[keep]), np.log(values[keep]), 1)[0])


def decoupled_hinf(p_cd, weights):
    """Return the largest per-mode gamma of SVD + one SISO hinfsyn per mode (Theorem 1)."""
    svd = plant_svd(p_cd)
    gammas = [ct.hinfsyn(siso_generalized_plant(THETA_S, TAU_S, weights, s), 1, 1)[2]
              for s in svd.sigma]
    return max(gammas)


def decoupled_dk(p_cd, weights, epsilon: float = 0.0, result=None):
    """
    Return (DkResult, SisoBank): SVD + one SISO DK-iteration + eq. (25) for every mode.

    With ``result`` given, the DK-iteration (independent of the plant's size: the same SISO
    problem for every n) is not repeated: only the size-dependent part is run.
    """
    svd = plant_svd(p_cd)
    result = dk_full_order(THETA_S, TAU_S, weights, 20.0) if result is None else result
    return result, dk_mode_bank(result, svd.sigma, svd.controlled(epsilon), 20.0)


def main(argv=None) -> int:
    """Run the benchmark and print markdown tables; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true', help='n up to 8, no large machines')
    parser.add_argument('--budget', type=float, default=180.0,
                        help='seconds for the MIMO syntheses (default 180)')
    args = parser.parse_args(argv)
    weights = Weights()
    omega = default_frequency_grid()
    sizes = [2, 4, 8] if args.quick else [2, 4, 8, 12, 16, 20, 24, 32, 48, 64]
    # The SISO DK-iteration is the same for every n: time it once, then add SVD + eq. (25).
    (dk, _), dk_once_s, dk_once_mb = measured(lambda: decoupled_dk(np.eye(1), weights))
    rows, spent = [], 0.0
    for n in sizes:
        if len(rows) >= 2 and not args.quick:
            slope = exponent([r['n'] for r in rows], [r['mimo_s'] for r in rows])
            predicted = rows[-1]['mimo_s'] * (n / rows[-1]['n']) ** slope
            if spent + predicted > args.budget:
                break
        p_cd = np.array(square_model(n).interaction_matrix())
        (k, gamma, _), mimo_s, mimo_mb = measured(
            lambda: mimo_hinf(p_cd, THETA_S, TAU_S, weights), separate_memory_run=False)
        spent += mimo_s
        svd = plant_svd(p_cd)
        peaks, off = mode_mu(k, svd.u, svd.sigma, svd.v, THETA_S, TAU_S, weights, omega)
        gamma_dec, hinf_s, hinf_mb = measured(lambda: decoupled_hinf(p_cd, weights))
        _, rest_s, rest_mb = measured(lambda: decoupled_dk(p_cd, weights, result=dk))
        rows.append({'n': n, 'states': k.nstates, 'mimo_s': mimo_s, 'mimo_mb': mimo_mb,
                     'gamma': gamma, 'mimo_mu': float(peaks.max()), 'off': off,
                     'hinf_s': hinf_s, 'hinf_mb': hinf_mb, 'gamma_dec': gamma_dec,
                     'dk_s': dk_once_s + rest_s, 'dk_mb': max(dk_once_mb, rest_mb),
                     'rest_s': rest_s, 'dk_mu': dk.peak_mu})
        print(f'n = {n}: MIMO {mimo_s:.2f} s', file=sys.stderr, flush=True)
    print(f'Python {platform.python_version()}, numpy {np.__version__}, control {ct.__version__}, '
          f'OPENBLAS_NUM_THREADS={os.environ.get("OPENBLAS_NUM_THREADS", "unset")}, '
          f'{os.cpu_count()} CPUs; one run each; peak = tracemalloc peak\n')
    print(f'The SISO DK-iteration (once, any n): {dk_once_s:.2f} s, {dk_once_mb:.1f} MB peak, '
          f'{dk.mu_per_step.size} K-steps, mu {dk.peak_mu:.4f} (Pade), order {dk.order}.\n')
    print('| n | MIMO hinfsyn (s) | MIMO peak (MB) | MIMO gamma | decoupled H-inf (s) | '
          'decoupled max gamma | MIMO mu (off-diag.) | decoupled DK (s) | of which SVD + '
          'eq. 25 (s) | DK peak (MB) | DK mu |')
    print('| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |')
    for r in rows:
        print(f"| {r['n']} | {r['mimo_s']:.2f} | {r['mimo_mb']:.1f} | {r['gamma']:.5f} | "
              f"{r['hinf_s']:.2f} | {r['gamma_dec']:.5f} | {r['mimo_mu']:.4f} ({r['off']:.0e}) | "
              f"{r['dk_s']:.2f} | {r['rest_s']:.4f} | {r['dk_mb']:.1f} | {r['dk_mu']:.4f} |")
    ns = [r['n'] for r in rows]
    print('\n| growth exponent (log-log fit over n) | time | peak memory |')
    print('| --- | --- | --- |')
    for label, t_key, m_key in (('MIMO hinfsyn', 'mimo_s', 'mimo_mb'),
                                ('decoupled H-inf (n SISO syntheses)', 'hinf_s', 'hinf_mb'),
                                ('decoupled DK (one SISO DK-iteration + SVD)', 'dk_s', 'dk_mb')):
        print(f'| {label} | {exponent(ns, [r[t_key] for r in rows]):.2f} | '
              f'{exponent(ns, [r[m_key] for r in rows]):.2f} |')
    if args.quick:
        return 0
    print('\n| machine | SVD (s) | SVD peak (MB) | SISO DK (s) | eq. (25) bank (s) | '
          'whole decoupled (s) | whole peak (MB) | DK mu | controlled modes |')
    print('| --- | --- | --- | --- | --- | --- | --- | --- | --- |')
    for label, model in (('paper 650 x 130', load_model('paper_machine')),
                         ('10,000 x 1,000', wide_model())):
        p_cd = np.array(model.interaction_matrix())
        svd, svd_s, svd_mb = measured(lambda: plant_svd(p_cd))
        controlled = svd.controlled(0.12)
        _, bank_s, bank_mb = measured(lambda: dk_mode_bank(dk, svd.sigma, controlled, 20.0))
        whole_s = svd_s + dk_once_s + bank_s
        whole_mb = max(svd_mb, dk_once_mb, bank_mb)
        print(f'| {label} | {svd_s:.3f} | {svd_mb:.0f} | {dk_once_s:.2f} | {bank_s:.4f} | '
              f'{whole_s:.2f} | {whole_mb:.0f} | {dk.peak_mu:.4f} | '
              f'{int(np.count_nonzero(controlled))} |')
    print('\n(whole decoupled = SVD + the one SISO DK-iteration above + the bank; peaks are '
          'of separate traced runs of each part, the largest shown)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
