"""
Benchmark of the bump-test identification (run as ``python bench/bench_identify.py``).

Times :func:`cd_identify.identify.identify` (dynamics by separable least squares, the
nonparametric responses, the damped-cosine/gain/centre fit, the mapping) on simulated PRBS bump
tests of the 650 x 130 paper machine and of a 10,000-lane x 1,000-actuator machine (damped
cosine, 10 lanes per actuator), 16 interleaved combs, 263 samples, noise 5 % of the response
peak. Baseline, in the same process: one ``numpy.linalg.lstsq`` of the same profiles on the same
q excitation signals filtered with the true dynamics (the linear solve the identification is
built around). Reports medians and the ratio. Target: the 10,000 x 1,000 identification under
10 s. ``--quick``: one repetition. Set OPENBLAS_NUM_THREADS=1 for single-thread figures.
"""

import argparse
from pathlib import Path
import sys

from benchlib import median_seconds

ROOT = Path(__file__).resolve().parent.parent


def _import_project():
    """Import the project from the source tree (the script is run without installing)."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import numpy
    from cd_core.model import load_model, model_from_dict
    from cd_identify.data import ExperimentData, find_excitation
    from cd_identify.dynamics import fopdt_state
    from cd_identify.experiment import make_plan
    from cd_identify.identify import identify
    from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
    return (numpy, load_model, model_from_dict, ExperimentData, find_excitation, fopdt_state,
            make_plan, identify, PlantSimulator, SimulatorConfig)


def _wide(model_from_dict):
    return model_from_dict({
        'name': 'wide_10000x1000', 'n_lanes': 10000, 'n_actuators': 1000,
        'actuator_centres': {'rule': 'shrinkage', 'first_centre_lane': 5.0,
                             'last_centre_lane': 9994.0, 'shrinkage': 6.0},
        'response': {'shape': 'damped_cosine', 'width_lanes': 28.0, 'attenuation': 1.5,
                     'divergence': 0.2},
        'dynamics': {'theta_s': 120.0, 'tau_s': 32.0}})


def _experiment(tools, model):
    np, _, _, ExperimentData, _, _, make_plan, _, PlantSimulator, SimulatorConfig = tools
    plan = make_plan('prbs', model.n_actuators, 1.0, 240, spacing=16, bit_samples=3, seed=3)
    peak = float(np.max(np.abs(model.interaction_matrix())))
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=20.0, disturbance='none',
                                                noise_std=0.05 * peak, seed=1))
    profiles, inputs = [], []
    for k in range(plan.n_samples):
        profiles.append(sim.profile())
        inputs.append(plan.offsets(k))
        sim.step(inputs[-1])
    return ExperimentData(np.array(profiles), np.array(inputs), 20.0)


def _baseline(tools, data, model):
    np, _, _, _, find_excitation, fopdt_state, *_ = tools
    signals = find_excitation(data).signals
    z = fopdt_state(signals, model.theta_s, model.tau_s, data.sample_time_s)
    z = np.column_stack([z, np.ones(z.shape[0])])
    return lambda: np.linalg.lstsq(z, data.profiles, rcond=None)


def main(argv: list) -> int:
    """Run the benchmark and print a markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--quick', action='store_true', help='one repetition')
    args = parser.parse_args(argv)
    tools = _import_project()
    identify = tools[7]
    repeats = 1 if args.quick else 3
    print('| machine | samples x lanes x actuators | identify [s] | one lstsq [s] | ratio |'
          ' theta [s] | tau [s] | centres RMS [lanes] |')
    print('| --- | --- | --- | --- | --- | --- | --- | --- |')
    for model in (tools[1]('paper_machine'), _wide(tools[2])):
        data = _experiment(tools, model)
        solve = _baseline(tools, data, model)
        t_base = median_seconds(solve, max(repeats, 3))
        result = {}
        t_ident = median_seconds(lambda: result.setdefault('fit', identify(data)), repeats)
        fit = identify(data) if repeats > 1 else result['fit']
        rms = float(tools[0].sqrt(tools[0].mean(
            (fit.mapping.centres - model.actuator_centres) ** 2)))
        print(f'| {model.name} | {data.n_samples} x {data.n_lanes} x {data.n_actuators} | '
              f'{t_ident:.2f} | {t_base:.3f} | {t_ident / t_base:.0f} | '
              f'{fit.dynamics.theta_s:.2f} | {fit.dynamics.tau_s:.2f} | {rms:.3f} |',
              flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
