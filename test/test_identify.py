"""
Identification from simulated bump tests on known plants.

The plants are simulated exactly (cd_plant_sim), so the true parameters are known: the paper
machine (eq. 40-44 of the seed; its response is not a damped cosine) and a damped-cosine plant
with sheet shrinkage that no shipped model file describes. Noise is 5 % of the bump response
peak. Tolerances are about 5x the error achieved (noted in each test), never looser than the
asked ones: tau, width and gains within 5 %, centres within 0.5 lane RMS, the design from the
identified model, run on the true plant, within 5 % of the 2-sigma the true model's design
reaches. Data no project code simulated: test_identify_independent.py.
"""

import math

from cd_control.svd.controller import SvdController
from cd_core.limits import ActuatorLimits
from cd_core.metrics import two_sigma
from cd_core.model import load_model, model_from_dict
from cd_core.model_forms import damped_cosine, mapping_basis, shrinkage_centres
from cd_design.design import compute_design
from cd_identify.data import Excitation, ExperimentData, IdentifyError
from cd_identify.experiment import check_limits, ExperimentError, make_plan, one_after_another
from cd_identify.identify import identify, IdentifyOptions
from cd_identify.report import compare_with
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest

T_S = 20.0
#: Dead time, unrounded, of the open-loop tests (measured: at most 0.04 s off, 0.002 T).
THETA_ATOL_S = 0.2
#: eq. (43): c_k = 1 - 0.1322 k crosses zero at k = 1 / 0.1322 lanes.
PAPER_ZERO_CROSSING = 1.0 / 0.1322
#: A plant none of the shipped files describe: damped cosine, shrinkage, uneven gains.
SHRUNK = {'name': 'shrunk_test_plant', 'n_actuators': 60, 'n_lanes': 400,
          'actuator_centres': {'rule': 'shrinkage', 'first_centre_lane': 6.0,
                               'last_centre_lane': 392.0, 'bow': 1.5, 'shrinkage': 4.0},
          'response': {'shape': 'damped_cosine', 'gain': 0.8, 'width_lanes': 13.0,
                       'attenuation': 1.2, 'divergence': 0.3},
          'gain_profile': {'shape': 'list',
                           'values': (1.0 + 0.25 * np.cos(np.linspace(0, 3, 60))).tolist()},
          'dynamics': {'theta_s': 80.0, 'tau_s': 50.0},
          'units': {'actuator': 'percent', 'measurement': 'g/m2'}}


def simulate(model, plan, amplitude, noise_fraction=0.05, walk_std=0.0, seed=1):
    """Run a plan on the exact simulator; noise is a fraction of the bump response peak."""
    peak = abs(amplitude) * float(np.max(np.abs(model.interaction_matrix())))
    config = SimulatorConfig(sample_time_s=T_S, noise_std=noise_fraction * peak, seed=seed,
                             disturbance='random_walk' if walk_std else 'none',
                             disturbance_params={'step_std': walk_std, 'width_lanes': 20.0})
    sim = PlantSimulator(model, config)
    start = sim.actuator_positions.copy()
    profiles, inputs = [], []
    for k in range(plan.n_samples):
        profiles.append(sim.profile())
        inputs.append(start + plan.offsets(k))
        sim.step(inputs[-1])
    return ExperimentData(np.array(profiles), np.array(inputs), T_S)


def closed_loop_2sigma(design_model, true_model, samples=90):
    """Return the final 2-sigma of the design for ``design_model`` run on ``true_model``."""
    design = compute_design(design_model, {'sample_time': T_S})
    sim = PlantSimulator(true_model, SimulatorConfig(sample_time_s=T_S))
    controller = SvdController(design.u, design.v, design.modes, design.controlled)
    controller.start(sim.actuator_positions)
    for _ in range(samples):
        sim.step(controller.update(sim.profile()).setpoints)
    return two_sigma(sim.profile())


@pytest.fixture(scope='module')
def paper():
    """Return the paper machine and its identification from a PRBS test on 16 combs."""
    model = load_model('paper_machine')
    plan = make_plan('prbs', 130, 1.0, 240, spacing=16, bit_samples=3, seed=3)
    return model, identify(simulate(model, plan, 1.0), IdentifyOptions(response='table'))


@pytest.fixture(scope='module', params=[0.0, 0.01], ids=['no_drift', 'random_walk'])
def shrunk(request):
    """Return the shrinkage plant and its identification (with/without a random walk)."""
    model = model_from_dict(SHRUNK)
    plan = make_plan('prbs', 60, 1.0, 240, spacing=10, bit_samples=3, seed=5)
    data = simulate(model, plan, 1.0, walk_std=request.param)
    return model, identify(data), request.param


def test_damped_cosine_and_mapping_forms():
    """b(x) of the formula at hand-computed points; the mapping's edge, bow and cubic terms."""
    # b = 0: g exp(-a (x/xi)^2) cos(pi x / xi); at x = xi/2 the cosine is 0.
    assert damped_cosine(0.0, 10.0, 1.0, 0.0, 2.0) == pytest.approx(2.0, rel=1e-15)
    assert damped_cosine(5.0, 10.0, 1.0, 0.0) == pytest.approx(0.0, abs=1e-15)
    # b = 0.5, x = 0: both lobes at u = +/-0.5: cos(pi/2) = 0.
    assert damped_cosine(0.0, 10.0, 1.0, 0.5) == pytest.approx(0.0, abs=1e-15)
    x = 3.0
    by_hand = 0.5 * (math.exp(-0.8 * 0.6 ** 2) * math.cos(math.pi * 0.6)
                     + math.exp(-0.8 * 0.0 ** 2) * math.cos(0.0))
    assert damped_cosine(x, 10.0, 0.8, 0.3) == pytest.approx(by_hand, rel=1e-14)
    cfg = {'first_centre_lane': 6.0, 'last_centre_lane': 392.0, 'bow': 1.5, 'shrinkage': 4.0}
    c = shrinkage_centres(cfg, 61, 400)
    assert c[0] == pytest.approx(6.0, abs=1e-12) and c[-1] == pytest.approx(392.0, abs=1e-12)
    linear = 6.0 + 386.0 * np.arange(61) / 60
    # At s = 0.5 the cubic vanishes and 4 s (1 - s) = 1: the bow alone.
    assert c[30] - linear[30] == pytest.approx(1.5, abs=1e-12)
    cubic = mapping_basis(100001)[:, 3]
    assert cubic.max() == pytest.approx(1.0, abs=1e-8)  # normalised: shrinkage in lanes


def test_new_forms_load_in_simulator_design_and_controller(tmp_path):
    """A damped-cosine, shrinkage, units model file runs in plant_sim's core, design, control."""
    path = tmp_path / 'shrunk.yaml'
    import yaml
    path.write_text(yaml.safe_dump(SHRUNK))
    model = load_model(path)
    assert model.units.measurement == 'g/m2' and model.units.actuator == 'percent'
    lanes = np.arange(400.0)
    column = 0.8 * SHRUNK['gain_profile']['values'][7] * damped_cosine(
        lanes - model.actuator_centres[7], 13.0, 1.2, 0.3)
    np.testing.assert_allclose(model.interaction_matrix()[:, 7], column, rtol=0, atol=1e-14)
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S))
    design = compute_design(model, {'sample_time': T_S})
    controller = SvdController(design.u, design.v, design.modes, design.controlled)
    controller.start(sim.actuator_positions)
    assert np.all(np.isfinite(controller.update(sim.profile()).setpoints))


def test_paper_machine_identified_within_tolerances(paper):
    """
    Dead time, tau, the zero crossing of eq. (43), centres and gains of the paper machine.

    Measured: dead time 0.004 s off, tau 0.094 %, zero crossing 0.035 %, centres 0.002 lane
    RMS, gains 1.7 %. Tolerances 5x, the gains the 5 % asked (5x would be looser).
    """
    model, ident = paper
    result = compare_with(ident, model)
    assert ident.dynamics.theta_s == pytest.approx(120.0, abs=THETA_ATOL_S)
    assert abs(result['tau_relative_error']) < 0.005
    table = ident.spatial.table
    k = int(np.flatnonzero(table < 0)[0])
    zero = (k - 1) + table[k - 1] / (table[k - 1] - table[k])
    assert zero == pytest.approx(PAPER_ZERO_CROSSING, rel=0.002)
    assert result['centres_rms_lanes'] < 0.01
    assert result['gain_max_relative_error'] < 0.05
    assert ident.gains_identified.all()


def test_paper_machine_design_from_identified_model(paper):
    """The loop designed on the identified model reaches the true design's 2-sigma (0.02 %)."""
    model, ident = paper
    reached = closed_loop_2sigma(model_from_dict(ident.model_dict()), model)
    reference = closed_loop_2sigma(model, model)
    assert reached == pytest.approx(reference, rel=0.002)  # measured 0.021 %


def test_shrinkage_plant_identified_within_tolerances(shrunk):
    """
    The damped cosine's width, the shrinkage mapping and the gains of an unshipped plant.

    Measured (no drift / random walk): tau 0.10 / 0.12 %, width 0.043 / 0.044 %, centres
    0.0024 / 0.0037 lane RMS, gains 0.53 / 2.2 %. Tolerances 5x of the larger, the gains 5x
    without drift and the 5 % asked with it.
    """
    model, ident, walk = shrunk
    result = compare_with(ident, model)
    assert ident.dynamics.theta_s == pytest.approx(80.0, abs=THETA_ATOL_S)
    assert abs(result['tau_relative_error']) < 0.006
    assert ident.spatial.width_lanes == pytest.approx(13.0, rel=0.0025)
    assert result['centres_rms_lanes'] < 0.02
    assert result['gain_max_relative_error'] < (0.05 if walk else 0.027)
    assert ident.mapping.kind == 'shrinkage'
    assert ident.drift == ('difference' if walk else 'constant')


def test_shrinkage_plant_design_from_identified_model(shrunk):
    """
    Closed loop on the true plant against the true design's 2-sigma.

    Measured: -0.38 % (no drift), +2.2 % (random walk); tolerances 5x, and the 5 % asked.
    """
    model, ident, walk = shrunk
    reached = closed_loop_2sigma(model_from_dict(ident.model_dict()), model)
    assert reached == pytest.approx(closed_loop_2sigma(model, model),
                                    rel=0.05 if walk else 0.02)


def test_no_excitation_is_a_clear_error():
    """Inputs that never move: IdentifyError naming it."""
    model = model_from_dict(SHRUNK)
    plan = make_plan('single', 60, 1.0, 5, settle=20)
    data = simulate(model, plan, 1.0)
    still = ExperimentData(data.profiles, np.zeros_like(data.inputs), T_S)
    with pytest.raises(IdentifyError, match='no excitation'):
        identify(still)


def test_bump_lost_in_noise_is_not_fitted():
    """A bump far below the noise: no response above the noise, nothing fitted."""
    model = model_from_dict(SHRUNK)
    plan = make_plan('spaced', 60, 1.0, 10, settle=10, spacing=10)
    data = simulate(model, plan, 1.0, noise_fraction=50.0)
    with pytest.raises(IdentifyError, match='no response above the noise'):
        identify(data)


def test_wrong_sign_excitation_is_a_clear_error():
    """Half the bumps recorded with the wrong sign: responses of both signs, an error."""
    model = model_from_dict(SHRUNK)
    plan = make_plan('prbs', 60, 1.0, 120, spacing=10, bit_samples=3, seed=2)
    data = simulate(model, plan, 1.0)
    flipped = data.inputs.copy()
    flipped[:, 30:] *= -1.0
    with pytest.raises(IdentifyError, match='both signs'):
        identify(ExperimentData(data.profiles, flipped, T_S))


def test_one_bump_keeps_the_prior_mapping_and_says_so():
    """One actuator cannot determine a mapping: the prior is kept, with a note."""
    model = model_from_dict(SHRUNK)
    plan = make_plan('single', 60, 1.0, 30, settle=30, first=30)
    ident = identify(simulate(model, plan, 1.0))
    assert ident.mapping.kind == 'prior'
    assert any('mapping not fitted' in note for note in ident.notes)
    assert any('interpolated' in note for note in ident.notes)


def test_bad_data_is_refused():
    """Profiles with NaN and mismatched sizes are refused with the reason."""
    profiles = np.zeros((20, 10))
    profiles[3, 2] = np.nan
    with pytest.raises(IdentifyError, match='NaN'):
        ExperimentData(profiles, np.zeros((20, 4)), T_S)
    with pytest.raises(IdentifyError, match='20 profiles but 19'):
        ExperimentData(np.zeros((20, 10)), np.zeros((19, 4)), T_S)


def test_plan_returns_and_respects_limits():
    """Every plan ends where it started; one that would leave the range is refused."""
    plan = make_plan('spaced', 130, 2.0, 10, settle=5, spacing=16, sequence=2)
    assert np.all(plan.offsets(plan.n_samples - 1) == 0.0)
    assert [g[0] for g in plan.groups] == [0, 8]
    check_limits(plan, np.zeros(130), ActuatorLimits(-5.0, 5.0))
    with pytest.raises(ExperimentError, match='outside'):
        check_limits(plan, np.full(130, 4.0), ActuatorLimits(-5.0, 5.0))
    with pytest.raises(ExperimentError, match='bending'):
        check_limits(plan, np.zeros(130), ActuatorLimits(max_bending=1.0))


def test_closed_loop_dither_recovers_the_model():
    """
    Closed loop: a dither on the running controller's setpoints identifies the model.

    A PRBS of 0.2 (a fifth of the open-loop bump) rides on the setpoints; identification
    regresses the controller's moves out.

    What it recovers (measured): dead time exact, tau within 5 %, centres within 0.5 lane RMS,
    gains within 10 % (not the open-loop 5 %: the dither is five times smaller), and a design
    within 5 % of the true design's 2-sigma.
    """
    model = load_model('paper_machine')
    design = compute_design(model, {'sample_time': T_S})
    plan = make_plan('dither', 130, 0.2, 360, spacing=16, bit_samples=3, seed=7)
    peak = 0.2 * float(np.max(np.abs(model.interaction_matrix())))
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, noise_std=0.05 * peak,
                                                seed=3))
    controller = SvdController(design.u, design.v, design.modes, design.controlled)
    controller.start(sim.actuator_positions)
    profiles, inputs = [], []
    for k in range(plan.n_samples):
        profiles.append(sim.profile())
        inputs.append(controller.update(profiles[-1]).setpoints + plan.offsets(k))
        sim.step(inputs[-1])
    data = ExperimentData(np.array(profiles), np.array(inputs), T_S)
    with pytest.raises(IdentifyError, match='no response above the noise'):
        identify(data)  # without the dither known, 130 collinear controller moves
    ident = identify(data, IdentifyOptions(response='table',
                                           known_excitation=Excitation(plan.signals,
                                                                       plan.groups)))
    result = compare_with(ident, model)
    assert ident.dynamics.theta_s == pytest.approx(120.0, abs=0.7)  # measured 0.13 s off
    assert abs(result['tau_relative_error']) < 0.05
    assert result['centres_rms_lanes'] < 0.5
    assert result['gain_max_relative_error'] < 0.10
    assert closed_loop_2sigma(model_from_dict(ident.model_dict()), model) == pytest.approx(
        closed_loop_2sigma(model, model), rel=0.05)


def test_standard_errors_match_the_scatter_over_seeds():
    """
    Reported standard errors against the spread of 12 noise realisations.

    With 12 runs the sample standard deviation is itself uncertain by about 20 %, so the
    reported se must lie within a factor of 1.6 of it (theta, tau, xi, one actuator's centre).
    Gains' se are conditional on the shared shape and not held to this (measured 0.6 times).
    """
    model = model_from_dict(SHRUNK)
    plan = make_plan('prbs', 60, 1.0, 240, spacing=10, bit_samples=3, seed=5)
    values, errors = [], []
    for seed in range(12):
        ident = identify(simulate(model, plan, 1.0, seed=seed + 10))
        dyn, sp = ident.dynamics, ident.spatial
        values.append([dyn.theta_s, dyn.tau_s, sp.width_lanes, sp.centres[20]])
        errors.append([dyn.theta_se_s, dyn.tau_se_s, sp.shape_se[0], sp.centres_se[20]])
    ratio = np.mean(errors, axis=0) / np.std(values, axis=0, ddof=1)
    assert np.all((ratio > 1 / 1.6) & (ratio < 1.6)), ratio


def test_units_and_geometry_reach_the_model_file_and_report():
    """Units and lane width go into the model file; the report gives the width in mm."""
    from cd_core.model_forms import ModelUnits
    from cd_identify.report import report_dict
    model = model_from_dict(SHRUNK)
    plan = make_plan('prbs', 60, 1.0, 120, spacing=10, bit_samples=3, seed=5)
    units = ModelUnits('percent', 'g/m2', lane_width_mm=10.0, actuator_spacing_mm=65.0)
    ident = identify(simulate(model, plan, 1.0), IdentifyOptions(units=units))
    content = ident.model_dict()
    assert content['units'] == {'actuator': 'percent', 'measurement': 'g/m2'}
    assert content['geometry'] == {'lane_width_mm': 10.0, 'actuator_spacing_mm': 65.0}
    assert ident.model().units == units
    report = report_dict(ident, {'actuator': 'percent', 'measurement': 'g/m2'})
    assert report['geometry']['width_mm'] == pytest.approx(10.0 * ident.spatial.width_lanes,
                                                           rel=1e-12)


def test_beams_one_after_another():
    """Two beams' plans in turn: the zones side by side, one beam moving at a time."""
    first = make_plan('spaced', 6, 1.0, 4, pre=1, settle=2, spacing=3)
    second = make_plan('single', 4, -2.0, 3, pre=0, settle=1, first=2)
    both = one_after_another([first, second])
    assert both.n_actuators == 10 and both.n_samples == first.n_samples + second.n_samples
    assert [g.tolist() for g in both.groups] == [[0, 3], [8]]
    np.testing.assert_array_equal(both.offsets(1), [1, 0, 0, 1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(both.offsets(first.n_samples), [0] * 8 + [-2, 0])
    moving = [np.flatnonzero(both.offsets(k)) for k in range(both.n_samples)]
    assert all(np.all(m < 6) or np.all(m >= 6) for m in moving)
