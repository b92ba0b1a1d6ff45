"""
The one simulator on multi-beam models: per-pair dynamics, per-beam limits, start positions.

Reference values are computed here independently: the sampled first-order step response
1 - exp(-(k - D) T / tau) of each pair (seed eq. 28 with a zero-order hold), the move and range
limits of moisture_two_beams (0..100 %, 20 % per sample), and the model's own blocks.
"""

from beam_cases import one_beam_cfg, shared_beam_cfg  # noqa: I100 - the test folder's helper
from cd_core.limits import ActuatorLimits
from cd_core.model import load_model, model_from_dict
from cd_plant_sim.scanner import ScannerConfig
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig, SimulatorError
import numpy as np
import pytest

T_S = 30.0


def step_fraction(k: int, delay: int, tau_s: float) -> float:
    """Return the sampled FOPDT step response after k samples (0 before the dead time)."""
    return 0.0 if k <= delay else 1.0 - np.exp(-(k - delay) * T_S / tau_s)


def test_a_pair_with_dead_time_starts_settled_at_its_positions():
    """One pair (tau 60 s, dead time 60 s): zero for 2 samples, then 1 - exp(-(k - 2) T / tau)."""
    cfg = one_beam_cfg()
    cfg['responses'][0]['dynamics'] = {'theta_s': 60.0, 'tau_s': 60.0}
    model = model_from_dict(cfg)
    gain = model.interaction_matrix()
    u0, u1 = np.full(91, 50.0), np.full(91, 60.0)
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, disturbance='none',
                                                start_positions=tuple(u0)))
    np.testing.assert_array_equal(sim.profile(), np.zeros(model.n_bins))  # settled at u0
    for k in range(1, 6):
        sim.step(u1)
        np.testing.assert_allclose(sim.profile(), step_fraction(k, 2, 60.0) * gain @ (u1 - u0),
                                   rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match='NaN or Inf'):
        sim.step(np.full(91, np.nan))


def test_each_pair_has_its_own_dead_time_and_time_constant():
    """Two beams acting on one measurement, (0 s, 30 s) and (60 s, 90 s): two FOPDTs summed."""
    cfg = shared_beam_cfg()
    cfg['responses'] = [r for r in cfg['responses'] if r['measurement'] == 'weight']
    cfg['measurements'] = [m for m in cfg['measurements'] if m['name'] == 'weight']
    dynamics = {'steambox': (0.0, 30.0), 'dilution': (60.0, 90.0)}
    for response in cfg['responses']:
        theta, tau = dynamics[response['beam']]
        response['dynamics'] = {'theta_s': theta, 'tau_s': tau}
    model = model_from_dict(cfg)
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, disturbance='none'))
    np.testing.assert_array_equal(sim.start_positions, np.full(100, 50.0))  # mid-range
    assert sim.delays == {('weight', 'steambox'): 0, ('weight', 'dilution'): 2}
    step = np.concatenate([np.full(60, 5.0), np.full(40, -3.0)])
    blocks = {p.beam: p.block for p in model.pairs}
    for k in range(1, 8):
        sim.step(sim.start_positions + step)
        expected = (step_fraction(k, 0, 30.0) * blocks['steambox'] @ step[:60]
                    + step_fraction(k, 2, 90.0) * blocks['dilution'] @ step[60:])
        np.testing.assert_allclose(sim.profile(), expected, rtol=0, atol=1e-11)


def test_every_beam_keeps_its_limits_and_its_start_positions():
    """moisture_two_beams: 0..100 %, 20 % per sample, per beam; settled_profile agrees."""
    model = load_model('moisture_two_beams')
    u0 = np.concatenate([np.full(91, 30.0), np.full(14, 90.0)])
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, start_positions=tuple(u0)))
    first = sim.step(np.full(105, 200.0))
    np.testing.assert_array_equal(first, np.concatenate([np.full(91, 50.0), np.full(14, 100.0)]))
    np.testing.assert_array_equal(sim.step(np.full(105, -1e3)),
                                  np.concatenate([np.full(91, 30.0), np.full(14, 80.0)]))
    for _ in range(20):  # tau 1 s at T = 30 s: settled to exp(-30)
        sim.hold()
    expected = sim.disturbance_profile + model.interaction_matrix() @ (sim.actuator_positions
                                                                       - u0)
    np.testing.assert_allclose(sim.profile(), expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sim.settled_profile(), expected, rtol=0, atol=1e-12)


def test_limits_that_do_not_fit_the_model_are_refused():
    """One ActuatorLimits for two beams, start positions outside the range; per-zone ranges."""
    model = load_model('moisture_two_beams')
    with pytest.raises(SimulatorError, match='2 beams but 1 sets'):
        PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, limits=ActuatorLimits()))
    with pytest.raises(SimulatorError, match='outside the actuator range at zones'):
        PlantSimulator(model, SimulatorConfig(sample_time_s=T_S,
                                              start_positions=(120.0,) * 105))
    with pytest.raises(SimulatorError, match='105 finite values'):
        PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, start_positions=(50.0,) * 9))
    cfg = one_beam_cfg()
    cfg['beams'][0]['maximum'] = list(np.linspace(60.0, 100.0, 91))
    cfg['beams'][0]['max_bending'] = 5.0
    # Per-zone ranges with a bending limit: both hold after the projection (an invariant).
    bent = PlantSimulator(model_from_dict(cfg), SimulatorConfig(sample_time_s=T_S))
    realized = bent.step(np.full(91, 1e3))
    assert np.all(realized <= np.linspace(60.0, 100.0, 91) + 1e-9)
    assert np.max(np.abs(np.diff(realized, 2))) <= 5.0 + 1e-9
    del cfg['beams'][0]['max_bending']  # per-zone ranges alone: the box, zone by zone
    sim = PlantSimulator(model_from_dict(cfg), SimulatorConfig(sample_time_s=T_S))
    np.testing.assert_allclose(sim.step(np.full(91, 1e3)), np.linspace(60.0, 100.0, 91),
                               rtol=0, atol=1e-12)


def test_two_measurements_disturbance_noise_and_scanner():
    """A stacked step profile splits per measurement; noise stays on the sheet; two scans."""
    model = model_from_dict(shared_beam_cfg())
    stacked = np.arange(model.n_bins, dtype=float)
    sim = PlantSimulator(model, SimulatorConfig(
        sample_time_s=T_S, disturbance='step_profile', disturbance_params={'values': stacked},
        noise_std=0.1, seed=4))
    off = ~model.on_sheet()
    np.testing.assert_array_equal(sim.profile()[off], stacked[off])
    assert np.std(sim.profile()[~off] - stacked[~off]) == pytest.approx(0.1, rel=0.1)
    with pytest.raises(SimulatorError, match='step_profile only'):
        PlantSimulator(model, SimulatorConfig(sample_time_s=T_S,
                                              disturbance_params={'values': stacked}))
    scanning = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, measurement='scanner',
                                                     scanner=ScannerConfig(scan_time_s=T_S)))
    assert [scan['values'].size for scan in scanning.last_scans] == [466, 300]


def test_default_run_starts_mid_range_on_the_streak():
    """No files: the zones start at 50 % and the profile is the streak, not G u0 (parked at 0)."""
    model = load_model('moisture_two_beams')
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S))
    np.testing.assert_array_equal(sim.start_positions, np.full(105, 50.0))
    # The streak of seed Fig. 6: amplitude 1, 7.5 bins standard deviation, on bin 466 // 2.
    streak = np.exp(-0.5 * ((np.arange(466) - 233) / 7.5) ** 2)
    np.testing.assert_allclose(sim.profile(), streak, rtol=0, atol=1e-15)
