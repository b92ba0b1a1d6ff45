"""
Benchmark of the steady-state prediction (run as ``python bench/bench_predict.py [--quick]``).

Times the pieces of ``predict`` on the two-beam moisture machine of issue 15
(``config/models/moisture_two_beams.yaml``: 466 bins x 91 + 14 zones, limits 0..100 %) with a
synthetic profile that drives about a third of the zones to a limit: loading the model and
forming the scaled stacked problem (its SVD), one steady-state QP per strategy, the best-epsilon
search, and everything ``predict`` computes before it writes (``run_predict``: all of the above,
with the MPC reference). Baseline, in the same process: one unconstrained least squares
(``numpy.linalg.lstsq``) of the same 466 x 105 problem. Reports medians and the ratio. Target
(issue 15): the prediction under 0.1 s. Set OPENBLAS_NUM_THREADS=1 for single-thread figures.
"""

import argparse
from pathlib import Path
import sys
import tempfile
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

from benchlib import median_seconds  # noqa: E402
from cd_control.launch.predict import run_predict  # noqa: E402
from cd_control.predict.steady_state import best_epsilon, predict  # noqa: E402
from cd_core.model import load_model  # noqa: E402
from cd_design.stacked import stacked_problem  # noqa: E402
import numpy as np  # noqa: E402

MODEL = 'moisture_two_beams'


def two_beam_case(model):
    """Return the profile and positions of test/beam_cases.py's two-beam case (seed 3)."""
    rng = np.random.default_rng(3)
    z = np.concatenate([np.linspace(0.0, 1.0, b.n_zones) for b in model.beams])
    u0 = np.clip(50.0 + 48.0 * np.sin(2 * np.pi * (2.1 * z + 0.1)), 0.0, 100.0)
    delta = 20.0 * np.sin(2 * np.pi * (0.7 * z + 0.3)) + 20.0 / 3 * rng.standard_normal(z.size)
    noise = 0.03 * rng.standard_normal(model.n_bins) * model.on_sheet()
    return -model.interaction_matrix() @ delta + noise, u0


def main(argv: list) -> int:
    """Run the benchmark and print a markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--quick', action='store_true', help='fewer repetitions')
    args = parser.parse_args(argv)
    repeats = 5 if args.quick else 21
    model = load_model(MODEL)
    problem = stacked_problem(model)
    profile, u0 = two_beam_case(model)
    folder = Path(tempfile.mkdtemp(prefix='bench_predict_'))
    np.save(folder / 'bench_predict_profile.npy', profile)
    np.savetxt(folder / 'bench_predict_positions.txt', u0)
    scaled = problem.scaled_gain
    rhs = problem.output_scale * (problem.target - profile + problem.gain @ u0)
    base = median_seconds(lambda: np.linalg.lstsq(scaled, rhs, rcond=None), max(repeats, 11))
    options = SimpleNamespace(model=MODEL, profile=folder / 'bench_predict_profile.npy',
                              positions=folder / 'bench_predict_positions.txt',
                              controller='svd', projection='mode_space', epsilon=0.0,
                              epsilon_fraction=None, picketing=0.0, mean_free=False)
    sheets = [np.flatnonzero(m.on_sheet) + part.start
              for m, part in zip(model.measurements, model.measurement_slices())]
    rows = [('load model + scaled SVD', lambda: stacked_problem(load_model(MODEL)))]
    for strategy in ('svd_clipping', 'svd_constrained', 'mpc'):
        rows.append((f'steady state {strategy}',
                     lambda s=strategy: predict(problem, profile, u0, s)))
    rows.append(('steady state mpc, mean-free',
                 lambda: predict(problem, profile, u0, 'mpc', sheets=sheets)))
    rows.append(('best epsilon (mode_space)',
                 lambda: best_epsilon(model, problem, profile, u0, 'svd_constrained')))
    rows.append(('run_predict (all of predict but writing)', lambda: run_predict(options)))
    print(f'{MODEL}: {model.n_bins} bins x {model.n_zones} zones; baseline one lstsq '
          f'{base * 1e3:.2f} ms (median of {max(repeats, 11)})\n')
    print('| step | median [ms] | ratio to lstsq |')
    print('| --- | --- | --- |')
    for label, func in rows:
        func()  # warm: imports, daqp
        spent = median_seconds(func, repeats)
        print(f'| {label} | {spent * 1e3:.1f} | {spent / base:.2g} |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
