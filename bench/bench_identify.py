"""
Benchmark of the bump-test identification (run as ``python bench/bench_identify.py``).

Times :func:`cd_identify.identify.identify` (dynamics by separable least squares, the
nonparametric responses, the damped-cosine/gain/centre fit, the mapping) on simulated PRBS bump
tests of the 650 x 130 paper machine and of a 10,000-lane x 1,000-actuator machine (damped
cosine, 10 lanes per actuator), 16 interleaved combs, 263 samples, noise 5 % of the response
peak. Baseline, in the same process: one ``numpy.linalg.lstsq`` of the same profiles on the same
q excitation signals filtered with the true dynamics (the linear solve the identification is
built around). Also :func:`cd_identify.multi.identify_beams` on a 2-beam x 2-measurement
machine of 300 bins and 100 zones each (one pair absent, per-pair dynamics, each beam's PRBS in
turn: 2 x 263 samples), baseline one lstsq per (measurement, beam) segment. Reports medians
and the ratio. Targets: the 10,000 x 1,000 and the 2 x 2 identifications each under 10 s.
``--quick``: one repetition. Set OPENBLAS_NUM_THREADS=1 for single-thread figures.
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
    from cd_identify.multi import identify_beams
    return (numpy, load_model, model_from_dict, ExperimentData, find_excitation, fopdt_state,
            make_plan, identify, PlantSimulator, SimulatorConfig, identify_beams)


def _wide(model_from_dict):
    return model_from_dict({
        'name': 'wide_10000x1000', 'n_lanes': 10000, 'n_actuators': 1000,
        'actuator_centres': {'rule': 'shrinkage', 'first_centre_lane': 5.0,
                             'last_centre_lane': 9994.0, 'shrinkage': 6.0},
        'response': {'shape': 'damped_cosine', 'width_lanes': 28.0, 'attenuation': 1.5,
                     'divergence': 0.2},
        'dynamics': {'theta_s': 120.0, 'tau_s': 32.0}})


#: (measurement, beam): theta, tau (s) of the 2 x 2 machine; the absent pair is not listed.
TWO_BY_TWO = {('moisture', 'steam'): (60.0, 40.0), ('moisture', 'water'): (40.0, 25.0),
              ('caliper', 'steam'): (80.0, 60.0)}


def _two_by_two(tools):
    """Return the 2 x 2 machine's model and a one-beam-at-a-time PRBS record (inputs, profiles)."""
    np, model_from_dict, fopdt_state, make_plan = tools[0], tools[2], tools[5], tools[6]
    beams, names = ('steam', 'water'), ('moisture', 'caliper')
    responses = []
    for meas in names:
        for beam in beams:
            if (meas, beam) not in TWO_BY_TWO:
                responses.append({'measurement': meas, 'beam': beam, 'response': 'none',
                                  'dynamics': {'tau_s': 20.0}})
                continue
            theta, tau = TWO_BY_TWO[meas, beam]
            responses.append({'measurement': meas, 'beam': beam, 'edge_padding': 'none',
                              'response': {'shape': 'damped_cosine', 'gain': 0.5,
                                           'width_lanes': 9.0, 'attenuation': 1.5,
                                           'divergence': 0.2},
                              'mapping': {'rule': 'shrinkage', 'first_centre_bin': 2.0,
                                          'last_centre_bin': 297.0, 'shrinkage': 2.0},
                              'dynamics': {'theta_s': theta, 'tau_s': tau}})
    model = model_from_dict({
        'name': 'two_by_two', 'beams': [{'name': b, 'n_zones': 100} for b in beams],
        'measurements': [{'name': m, 'n_bins': 300} for m in names], 'responses': responses})
    plan = make_plan('prbs', 100, 1.0, 240, spacing=16, bit_samples=3, seed=3)
    steps = np.array([plan.offsets(k) for k in range(plan.n_samples)])
    n = steps.shape[0]
    inputs = {b: np.zeros((2 * n, 100)) for b in beams}
    inputs['steam'][:n], inputs['water'][n:] = steps, steps
    rng = np.random.default_rng(1)
    profiles = {}
    for meas in names:
        y = rng.normal(0.0, 0.05 * 0.5, (2 * n, 300))
        for beam in beams:
            pair = model.pair(meas, beam)
            if pair.response is not None:
                y += fopdt_state(inputs[beam], pair.theta_s, pair.tau_s, 20.0) @ pair.block.T
        profiles[meas] = y
    return model, inputs, profiles


def _two_by_two_row(tools, repeats):
    """Time identify_beams on the 2 x 2 machine; return the table row."""
    np, fopdt_state, identify_beams = tools[0], tools[5], tools[10]
    model, inputs, profiles = _two_by_two(tools)
    n = inputs['steam'].shape[0] // 2
    segments = {'steam': slice(0, n), 'water': slice(n, None)}
    filtered = {(m, b): fopdt_state(inputs[b][seg], *TWO_BY_TWO.get((m, b), (0.0, 20.0)), 20.0)
                for m in profiles for b, seg in segments.items()}

    def baseline():
        for (m, b), z in filtered.items():
            np.linalg.lstsq(z, profiles[m][segments[b]], rcond=None)
    t_base = median_seconds(baseline, max(repeats, 3))
    result = {}
    t_ident = median_seconds(lambda: result.setdefault('fit', identify_beams(
        profiles, inputs, 20.0)), repeats)
    fit = result['fit']
    errors = []
    for (m, b), (theta, tau) in TWO_BY_TWO.items():
        ident = fit.pair(m, b).ident
        errors.append(abs(ident.dynamics.theta_s - theta))
    absent = fit.pair('caliper', 'water').ident is None
    return (f'| two_by_two (3 pairs + 1 none: {absent}) | {2 * n} x 2 x 300 x 2 x 100 | '
            f'{t_ident:.2f} | {t_base:.3f} | {t_ident / t_base:.0f} | max error '
            f'{max(errors):.3f} s | | |')


def _experiment(tools, model):
    np, _, _, ExperimentData, _, _, make_plan, _, PlantSimulator, SimulatorConfig, _ = tools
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
    print(_two_by_two_row(tools, repeats), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
