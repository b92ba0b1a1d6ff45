"""Dead-time compensation of a multi-beam model (cd_core.compensation): invariants, refusals."""

import copy

from cd_core.compensation import dynamics_compensation
from cd_core.model import model_from_dict, ModelError, read_model_file
from cd_core.model_file import find_model_file
import pytest

COATER = read_model_file(find_model_file('coater_two_dead_times'))


def _with_dynamics(dynamics: dict) -> object:
    """Return the coater with (theta, tau) per pair name replaced."""
    cfg = copy.deepcopy(COATER)
    for pair in cfg['responses']:
        name = f"{pair['measurement']}/{pair['beam']}"
        if name in dynamics:
            pair['dynamics'] = {'theta_s': dynamics[name][0], 'tau_s': dynamics[name][1]}
    return model_from_dict(cfg)


def _check_equalised(model, comp) -> None:
    """Every acting pair's dead time plus its two delays is theta_0 (the module's claim)."""
    beams = [b.name for b in model.beams]
    meas = [m.name for m in model.measurements]
    for pair in model.pairs:
        if pair.active:
            total = (pair.theta_s + comp.sample_time_s
                     * (comp.beam_delay_samples[beams.index(pair.beam)]
                        + comp.measurement_delay_samples[meas.index(pair.measurement)]))
            assert total == pytest.approx(comp.theta_s, abs=1e-9)


def test_the_coater_delays_the_blade_two_samples_of_15_s():
    model = model_from_dict(COATER)
    comp = dynamics_compensation(model, 15.0)
    # The file: blade pairs 30 s, steam box 60 s; 30 s / 15 s = 2 samples on the blade.
    assert (comp.theta_s, comp.tau_s) == (60.0, 40.0)
    assert comp.beam_delay_samples == (2, 0) and comp.measurement_delay_samples == (0, 0)
    assert comp.added_delay_s['moisture/blade'] == 30.0 and not comp.is_identity
    _check_equalised(model, comp)


def test_a_measurement_part_and_a_beam_part_are_both_compensated():
    # theta_mb = x_m + y_b with x = (0, 20) s and y = (30, 60) s; the absent pair is ignored.
    model = _with_dynamics({'coat_weight/blade': (30.0, 40.0), 'moisture/blade': (50.0, 40.0),
                            'moisture/steam_box': (80.0, 40.0)})
    comp = dynamics_compensation(model, 10.0)
    assert comp.theta_s == 80.0
    _check_equalised(model, comp)


def test_shared_dynamics_need_no_delay():
    model = _with_dynamics({'coat_weight/blade': (60.0, 40.0), 'moisture/blade': (60.0, 40.0)})
    comp = dynamics_compensation(model, 20.0)
    assert comp.is_identity and comp.theta_s == 60.0


@pytest.mark.parametrize('dynamics, period, words', [
    ({'moisture/blade': (30.0, 20.0)}, 15.0, 'different time constants'),
    ({'coat_weight/blade': (30.0, 40.0), 'moisture/blade': (45.0, 40.0),
      'moisture/steam_box': (60.0, 40.0)}, 15.0, None),
    ({}, 20.0, '1.5 samples'),
])
def test_what_cannot_be_compensated_is_refused_with_its_reason(dynamics, period, words):
    model = _with_dynamics(dynamics)
    if words is None:  # 30, 45, 60 s is x = (0, 15) s plus y = (30, 45) s: compensable
        _check_equalised(model, dynamics_compensation(model, period))
        return
    with pytest.raises(ModelError, match=words):
        dynamics_compensation(model, period)


def test_dead_times_that_are_not_a_sum_are_refused():
    cfg = copy.deepcopy(COATER)
    cfg['responses'][2]['response'] = copy.deepcopy(cfg['responses'][0]['response'])
    cfg['responses'][2].update(mapping={'rule': 'uniform'}, edge_padding='reflect',
                               dynamics={'theta_s': 30.0, 'tau_s': 40.0})
    # coat_weight: blade 30, steam 30; moisture: blade 30, steam 60: 30 - 30 != 60 - 30.
    with pytest.raises(ModelError, match='not a measurement part plus a beam part'):
        dynamics_compensation(model_from_dict(cfg), 15.0)
