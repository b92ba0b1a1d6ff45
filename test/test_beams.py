"""
Multi-beam model files: stacking, per-zone limits, unknown keys and bad files refused.

Reference values: the damped cosine of Gorinevsky and Gheorghe (2003) written out here by hand
(not through cd_core.model_forms), the paper's C Lambda_G of eq. (41)-(44) built here from
cd_core.model_forms' c_k and gains for the single-beam file, and the definitions of the
mapping (zones spread evenly over the sheet) and of reflection padding (image centred at
2 e - c, e half a bin outside the edge bin).
"""

import copy

from cd_core.model import load_model, model_from_dict, ModelError
from cd_core.model_forms import paper_gain_profile, paper_response
from cd_design.stacked import stacked_design, stacked_problem
import numpy as np
import pytest

from beam_cases import one_beam_cfg, pair, shared_beam_cfg  # noqa: I100 - test folder helper


def hand_damped_cosine(x, g, xi, a, b):
    """Return the damped cosine of Gorinevsky and Gheorghe (2003), eq. (8), written out."""
    return 0.5 * g * (np.exp(-a * ((x + b * xi) / xi) ** 2) * np.cos(np.pi * (x + b * xi) / xi)
                      + np.exp(-a * ((x - b * xi) / xi) ** 2) * np.cos(np.pi * (x - b * xi) / xi))


def test_single_beam_file_is_the_1_by_1_model():
    """paper_machine: one beam, one measurement, G = C Lambda_G of eq. (41)-(44), its view."""
    model = load_model('paper_machine')
    assert [b.n_zones for b in model.beams] == [130] and model.n_actuators == 130
    assert [m.n_bins for m in model.measurements] == [650] and model.n_lanes == 650
    centres = 5.0 * np.arange(130) + 2.0  # the file's uniform rule: 5 j + 2
    expected = paper_response(np.arange(650.0)[:, None] - centres) * paper_gain_profile()
    np.testing.assert_array_equal(model.interaction_matrix(), expected)
    np.testing.assert_array_equal(model.actuator_centres, centres)
    np.testing.assert_array_equal(model.pair('profile', 'actuators').centres, centres)
    assert model.common_dynamics() == (model.theta_s, model.tau_s) == (120.0, 31.98)
    assert (model.units.actuator, model.units.measurement) == ('mils', 'lbs')
    assert model.beams[0].units == 'mils' and model.measurements[0].units == 'lbs'
    assert model.limits().admits(np.full(130, 1e6), np.zeros(130))  # unbounded


def test_the_1_by_1_view_of_a_multi_beam_model():
    """Stacked sizes and the common p(s) for every model; one pair's fields name the pairs."""
    model = load_model('moisture_two_beams')
    assert (model.n_actuators, model.n_lanes) == (105, 466)
    assert (model.theta_s, model.tau_s) == (0.0, 1.0)
    np.testing.assert_allclose(model.dynamics(np.array([1j])), 1.0 / (1.0 + 1j), rtol=1e-15)
    for field in ('actuator_centres', 'gains', 'units', 'damped_cosine'):
        with pytest.raises(ModelError, match='moisture/devronizer, moisture/hood_dampers'):
            getattr(model, field)
    assert model.pair('moisture', 'hood_dampers').response.damped.width_lanes == 13.8
    assert model.fingerprint() != load_model('paper_machine').fingerprint()
    cfg = shared_beam_cfg()
    cfg['responses'][2]['dynamics'] = {'theta_s': 30.0, 'tau_s': 60.0}
    with pytest.raises(ModelError, match='weight/steambox: theta 30 s'):
        model_from_dict(cfg).theta_s


UNKNOWN_KEYS = [
    ('top level', lambda c: c.update(actuators=3), "unknown key\\(s\\) \\['actuators'\\]"),
    ('beam', lambda c: c['beams'][0].update(mean_max=50.0), "beam 1: unknown.*'mean_max'"),
    ('measurement', lambda c: c['measurements'][1].update(bins=300), "'bins'.*known.*'n_bins'"),
    ('response entry', lambda c: c['responses'][0].update(delay=3), "response entry.*'delay'"),
    ('response', lambda c: c['responses'][0]['response'].update(width=3.0), "'width'"),
    ('mapping', lambda c: c['responses'][0].update(mapping={'rule': 'uniform', 'bow': 1.0}),
     "mapping \\(rule uniform\\): unknown key\\(s\\) \\['bow'\\]"),
    ('dynamics', lambda c: c['responses'][0].update(dynamics={'tau_s': 1.0, 'theta': 1.0}),
     "dynamics: unknown.*'theta'"),
]


@pytest.mark.parametrize('label,change,reason', UNKNOWN_KEYS, ids=[u[0] for u in UNKNOWN_KEYS])
def test_unknown_keys_are_refused_with_their_name(label, change, reason):
    """A key the loader does not know is refused, named, with the known keys."""
    cfg = copy.deepcopy(shared_beam_cfg())
    change(cfg)
    with pytest.raises(ModelError, match=reason):
        model_from_dict(cfg)


def test_unknown_keys_of_a_single_beam_file_are_refused():
    """The same for a single-beam file: top level, response, gain profile, geometry."""
    import yaml
    from cd_core.model_file import find_model_file
    base = yaml.safe_load(find_model_file('paper_machine').read_text())
    for change, reason in ((lambda c: c.update(n_actuator=130), "'n_actuator'"),
                           (lambda c: c['response'].update(coefficients=[1.0]),
                            "response: unknown.*'coefficients'"),
                           (lambda c: c['gain_profile'].update(value=2.0), "'value'"),
                           (lambda c: c.update(geometry={'lane_mm': 5.0}), "'lane_mm'")):
        cfg = copy.deepcopy(base)
        change(cfg)
        with pytest.raises(ModelError, match=reason):
            model_from_dict(cfg)


def test_average_limits_are_read_into_the_limits():
    """Per-beam average_min/average_max: the band of mean(u_b) in the limits, rows and admits."""
    cfg = shared_beam_cfg()
    cfg['beams'][1].update(average_min=20.0, average_max=30.0)
    limits = model_from_dict(cfg).limits()
    assert limits.average_min == (-np.inf, 20.0) and limits.average_max == (np.inf, 30.0)
    rows, low, high = limits.rows()
    # One row, the mean of the dilution beam's 40 zones (stacked after the steambox's 60).
    np.testing.assert_array_equal(rows.toarray(), np.r_[np.zeros(60), np.full(40, 1 / 40)][None])
    assert (low.tolist(), high.tolist()) == ([20.0], [30.0])
    previous = np.full(100, 25.0)
    assert limits.admits(previous + np.r_[np.zeros(60), np.full(40, 4.0)], previous)
    assert not limits.admits(previous + np.r_[np.zeros(60), np.full(40, 6.0)], previous)
    assert limits.scaled(np.full(100, 0.5)).average_max == (np.inf, 15.0)
    for band, reason in (({'average_min': 40.0, 'average_max': 30.0}, 'exceeds average_max'),
                         ({'average_min': 120.0}, 'outside the mean range')):
        cfg['beams'][1] = {**cfg['beams'][1], 'average_min': None, 'average_max': None, **band}
        with pytest.raises(ModelError, match=reason):
            model_from_dict(cfg)


def test_two_beam_file_stacks_the_pairs():
    """466 x 105: each zone's column is the hand-written damped cosine at its mapped centre."""
    model = load_model('moisture_two_beams')
    gain = model.interaction_matrix()
    assert gain.shape == (466, 105)
    bins = np.arange(466.0)
    for column, n_zones, zone in ((45, 91, 45), (91 + 7, 14, 7)):
        spacing = 450.0 / n_zones  # the sheet is bins 9..458: 450 bins
        centre = 8.5 + spacing * (zone + 0.5)
        expected = hand_damped_cosine(bins - centre, -0.01335, 13.8, 7.0, 0.15)
        expected[:9] = expected[459:] = 0.0
        # Far from the edges the reflected images are below 1e-30 of the peak.
        np.testing.assert_allclose(gain[:, column], expected, rtol=0, atol=1e-15)
    # The condition number the issue reports for its case is 'near 200'.
    assert 100 < np.linalg.cond(gain) < 300


def test_reflection_padding_at_the_edge():
    """The first zone's response is its own plus its mirror image; nothing off the sheet."""
    model = load_model('moisture_two_beams')
    column = model.interaction_matrix()[:, 0]
    bins = np.arange(466.0)
    centre = 8.5 + 450.0 / 91 * 0.5
    shape = (-0.01335, 13.8, 7.0, 0.15)
    expected = (hand_damped_cosine(bins - centre, *shape)
                + hand_damped_cosine(bins - (2 * 8.5 - centre), *shape)
                + hand_damped_cosine(bins - (2 * 458.5 - centre), *shape))
    expected[:9] = expected[459:] = 0.0
    np.testing.assert_allclose(column, expected, rtol=0, atol=1e-15)
    assert np.all(column[:9] == 0.0)
    cfg = one_beam_cfg()
    cfg['responses'][0]['edge_padding'] = 'none'
    cut = model_from_dict(cfg).interaction_matrix()[:, 0]
    np.testing.assert_allclose(cut[9:459], hand_damped_cosine(bins - centre, *shape)[9:459],
                               rtol=0, atol=1e-15)


def test_per_zone_limits_and_bends_per_beam():
    """Per-zone arrays reach the stacked limits; bend rows never join two beams."""
    cfg = shared_beam_cfg()
    cfg['beams'][0]['maximum'] = list(np.linspace(80.0, 100.0, 60))
    cfg['beams'][0]['max_bending'] = 5.0
    cfg['beams'][1]['max_bend1'] = 7.0
    limits = model_from_dict(cfg).limits()
    np.testing.assert_array_equal(limits.upper[:60], np.linspace(80.0, 100.0, 60))
    assert np.all(limits.upper[60:] == 100.0) and np.all(limits.lower == 0.0)
    rows, low, high = limits.rows()
    assert rows.shape == (58 + 39, 100)
    dense = rows.toarray()
    np.testing.assert_array_equal(dense[0, :3], [1.0, -2.0, 1.0])
    np.testing.assert_array_equal(dense[58, 60:62], [-1.0, 1.0])
    assert not np.any((dense[:, :60] != 0).any(axis=1) & (dense[:, 60:] != 0).any(axis=1))
    np.testing.assert_array_equal(high, np.r_[np.full(58, 5.0), np.full(39, 7.0)])
    np.testing.assert_array_equal(low, -high)


def test_shared_beam_blocks():
    """A measurement a beam does not act on has a zero block; the others are filled."""
    model = model_from_dict(shared_beam_cfg())
    gain = model.interaction_matrix()
    assert gain.shape == (766, 100)
    assert np.all(gain[:466, 60:] == 0.0) and np.any(gain[:466, :60])
    assert np.any(gain[466:, 60:]) and np.any(gain[466:, :60])


def test_predict_keeps_a_beam_average_band_from_the_file():
    """The constrained steady state (predict) keeps a beam's mean in its band (invariant)."""
    from cd_control.predict.steady_state import predict
    import yaml
    from cd_core.model_file import find_model_file
    cfg = yaml.safe_load(find_model_file('moisture_two_beams').read_text())
    profile = np.random.default_rng(3).normal(0.0, 0.3, 466)
    means = []
    for band in ({}, {'average_min': 35.0}):
        cfg['beams'][1].update(band)
        result = predict(stacked_problem(model_from_dict(cfg)), profile, np.full(105, 50.0))
        means.append(float(np.mean(result.setpoints[91:])))
    assert means[0] < 34.0  # without the band the optimum lies below it: the band binds
    assert means[1] == pytest.approx(35.0, abs=1e-6)


def _broken(change):
    cfg = copy.deepcopy(shared_beam_cfg())
    change(cfg)
    return cfg


BAD_FILES = [
    ('zones disagree', lambda c: c['beams'][0].update(minimum=[0.0] * 59), '60 numbers'),
    ('mapping count', lambda c: c['responses'][0].update(
        mapping={'rule': 'list', 'centres': list(range(20, 79))}), '59 centres for 60 zones'),
    ('off the sheet', lambda c: c['responses'][0].update(
        mapping={'first_centre_bin': 2.0}), 'mapped off the sheet'),
    ('off the far edge', lambda c: c['responses'][2].update(
        mapping={'spacing_bins': 6.0}), 'mapped off the sheet'),
    ('missing pair', lambda c: c['responses'].pop(1), 'missing'),
    ('missing response', lambda c: c['responses'][0].pop('response'), 'missing response'),
    ('repeated pair', lambda c: c['responses'].append(pair('weight', 'dilution')), 'repeated'),
    ('unknown beam', lambda c: c['responses'][0].update(beam='devronizer'), 'unknown'),
    ('sheet outside', lambda c: c['measurements'][1].update(sheet=[5, 300]), 'inside bins'),
    ('min above max', lambda c: c['beams'][1].update(minimum=120.0), 'minimum exceeds'),
    ('bad padding', lambda c: c['responses'][0].update(edge_padding='mirror'), 'edge_padding'),
    ('bad dynamics', lambda c: c['responses'][0].update(dynamics={'tau_s': 0.0}), 'tau_s > 0'),
    ('double beam', lambda c: c['beams'].append(dict(c['beams'][0])), 'unique'),
]


@pytest.mark.parametrize('label,change,reason', BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_model_files_refused_with_reason(label, change, reason):
    """Each broken file is refused by a ModelError naming what is wrong."""
    with pytest.raises(ModelError, match=reason):
        model_from_dict(_broken(change))


def test_unreadable_file_refused(tmp_path):
    """A file that is not YAML or not a mapping, or a name that is not shipped, is refused."""
    bad = tmp_path / 'bad.yaml'
    bad.write_text('beams: [\n')
    with pytest.raises(ModelError, match='cannot read'):
        load_model(bad)
    bad.write_text('- 1\n- 2\n')
    with pytest.raises(ModelError, match='mapping'):
        load_model(bad)
    with pytest.raises(ModelError, match='neither a file nor a shipped model'):
        load_model('no_such_machine')


def test_scaling_of_the_stacked_problem():
    """w_y = weight / sqrt(on-sheet bins), 0 off the sheet; w_u = 1 / range."""
    cfg = shared_beam_cfg()
    cfg['beams'][1]['maximum'] = 50.0
    model = model_from_dict(cfg)
    problem = stacked_problem(model)
    np.testing.assert_allclose(problem.output_scale[9:459], 1.0 / np.sqrt(450.0), rtol=1e-15)
    np.testing.assert_allclose(problem.output_scale[466 + 5:466 + 295], 0.5 / np.sqrt(290.0),
                               rtol=1e-15)
    assert np.all(problem.output_scale[:9] == 0) and np.all(problem.output_scale[459:466] == 0)
    np.testing.assert_allclose(problem.input_scale, np.r_[np.full(60, 0.01), np.full(40, 0.02)])
    scaled = problem.scaled_gain
    np.testing.assert_allclose(scaled, problem.output_scale[:, None] * model.interaction_matrix()
                               / problem.input_scale[None, :], rtol=1e-15)
    np.testing.assert_allclose(problem.svd.reconstruct(), scaled, rtol=0, atol=1e-14)


def test_stacked_design_and_differing_dynamics():
    """Common dynamics: the per-mode design of G_s; a lag that differs is refused, named."""
    model = load_model('moisture_two_beams')
    design, problem = stacked_design(model, {'sample_time': 30.0, 'epsilon': 0.0,
                                             'lambda': 60.0})
    np.testing.assert_array_equal(design.sigma, problem.svd.sigma)
    assert design.n_controlled == 105 and design.tau_s == 1.0
    cfg = shared_beam_cfg()
    cfg['responses'][2]['dynamics'] = {'theta_s': 30.0, 'tau_s': 60.0}
    with pytest.raises(ModelError, match='different time constants.*weight/steambox: tau 60 s'):
        stacked_design(model_from_dict(cfg))
