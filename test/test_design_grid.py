"""
The frequency grid follows the plant (issue 11, item 7): designs of fast and slow processes.

Reference: mu is invariant under a time scaling t -> c t of the plant (theta, tau), the sample
time, the weights' time constants and lambda together (every transfer function of M is then
evaluated at c s, so mu at omega / c equals mu at omega, and the sampled loop at T c is the same
discrete system). So a plant with theta = 1 s or 2 h, designed with its own time scale, must
give the paper machine's lambda* (in units of the plant's time scale) and the same mu, with no
end-of-grid flag. That is independent of the grid code: a grid fixed in rad/min gives each
process a different resolution, or misses its peak. The paper machine itself is anchored to the
seed (section 5.3: lambda* = 8.26 min, mu = 1.028; the model note: mu = 1.027 with the exact
delay).
"""

from pathlib import Path
import warnings

from cd_core.model import load_model, model_from_dict
from cd_core.weights import Weights
import cd_design.design as design_module
from cd_design.design import compute_design
from cd_design.frequency_grid import plant_frequency_grid, seed_scaled_grid
from cd_design.stacked import stacked_design
from cd_design.tuning import imc_peaks
import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
THETA_S, TAU_S = 120.0, 31.98  # seed eq. (40)
W_IO_TIME_CONSTANT_S, TAU_P_S = 60.0, 300.0  # seed eq. (46)-(48) in seconds


def scaled_design(scale, sample_time_s):
    """Return the IMC-PI design of the paper machine with every time multiplied by ``scale``."""
    cfg = yaml.safe_load((ROOT / 'config' / 'models' / 'paper_machine.yaml').read_text())
    cfg['dynamics'] = {'theta_s': THETA_S * scale, 'tau_s': TAU_S * scale}
    cfg['name'] = f'paper_machine_x{scale:g}'
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        design = compute_design(model_from_dict(cfg), {
            'sample_time': sample_time_s * scale, 'tau_p': TAU_P_S * scale,
            'w_io_time_constant_s': W_IO_TIME_CONSTANT_S * scale})
    grid_warnings = [str(w.message) for w in caught if 'grid' in str(w.message)]
    return design, grid_warnings


@pytest.fixture(scope='module')
def paper_t20():
    """Return the paper machine's design at T = 20 s (scale 1)."""
    return scaled_design(1.0, 20.0)


def assert_same_in_plant_units(design, reference, scale):
    """Lambdas scale with the plant's time, mu does not, the flags stay down."""
    got, ref = design.sampled, reference.sampled
    # lambda*: Brent on log lambda to xatol 1e-5; the limits: brentq to 1e-9 in log lambda.
    assert got.lambda_star_s / scale == pytest.approx(ref.lambda_star_s, rel=3e-5)
    assert got.continuous_lambda_star_s / scale == pytest.approx(
        ref.continuous_lambda_star_s, rel=3e-5)
    assert design.lambda_s / scale == pytest.approx(reference.lambda_s, rel=3e-5)
    assert got.nominal_lambda_limit_s / scale == pytest.approx(ref.nominal_lambda_limit_s,
                                                               rel=1e-8)
    assert got.lambda_rs_limit_s / scale == pytest.approx(ref.lambda_rs_limit_s, rel=1e-8)
    assert design.lambda_rs_limit_s / scale == pytest.approx(reference.lambda_rs_limit_s,
                                                             rel=1e-8)
    # mu is flat at lambda*: a lambda within 3e-5 moves it by far less than 1e-6.
    assert design.mu_peak == pytest.approx(reference.mu_peak, rel=1e-6)
    assert design.mu_rs_peak == pytest.approx(reference.mu_rs_peak, rel=1e-6)
    assert got.mu_peak == pytest.approx(ref.mu_peak, rel=1e-6)
    assert got.mu_rs_peak == pytest.approx(ref.mu_rs_peak, rel=1e-6)
    assert design.mu_peak_omega_rad_s * scale == pytest.approx(reference.mu_peak_omega_rad_s,
                                                               rel=1e-3)
    summary = design.summary().to_dict()
    assert summary['peak_at_grid_end'] is False and summary['sampled']['peak_at_grid_end'] is False
    assert 'mu_peak_at_grid_end' not in summary['flags']


def test_paper_machine_reference(paper_t20):
    """The unscaled reference reproduces seed section 5.3 and has no grid-end flag."""
    design, grid_warnings = paper_t20
    assert design.sampled.continuous_lambda_star_s / 60 == pytest.approx(8.26, abs=0.01)
    assert grid_warnings == [] and not design.peak_at_grid_end


def test_slow_process_theta_two_hours(paper_t20):
    """A slow process, theta = 2 h (scale 60, T = 20 min): the paper machine's lambda* and mu."""
    reference, _ = paper_t20
    design, grid_warnings = scaled_design(60.0, 20.0)
    assert design.theta_s == 7200.0
    assert_same_in_plant_units(design, reference, 60.0)
    assert grid_warnings == []


def test_fast_process_theta_one_second():
    """
    A fast process, theta = 1 s, T = 0.5 s (scale 1/120): the paper machine at T = 60 s, scaled.

    The dead time is 2 samples here as in the reference (the sampled loop depends on theta / T).
    """
    reference, reference_warnings = scaled_design(1.0, 60.0)
    design, grid_warnings = scaled_design(1.0 / 120.0, 60.0)
    assert design.theta_s == pytest.approx(1.0, rel=1e-15)
    assert design.sample_time_s == pytest.approx(0.5, rel=1e-15)
    assert_same_in_plant_units(design, reference, 1.0 / 120.0)
    assert grid_warnings == [] and reference_warnings == []
    # The continuous choice is the paper's whatever T: 8.26 min, scaled to the 1 s dead time.
    assert design.sampled.continuous_lambda_star_s * 120.0 / 60 == pytest.approx(8.26, abs=0.01)


def test_peak_at_a_grid_end_is_flagged(monkeypatch):
    """
    A grid that starts above the peak flags it, in the design, its summary and a warning.

    The continuous grid is made to start at 10 / (theta + tau) = 0.066 rad/s, above the peaks at
    lambda = 600 s (1.5e-4 rad/s and 3e-3 rad/s, mu falling towards w_P(j inf) = 0.5 above): the
    peak found is then the grid's first point, below the true one.
    """
    true_peak = imc_peaks(600.0, THETA_S, TAU_S, Weights(), 'pi')[0]
    late = plant_frequency_grid(THETA_S, TAU_S, decades_below=-1.0)
    cut = imc_peaks(600.0, THETA_S, TAU_S, Weights(), 'pi', late)[0]
    assert not true_peak.at_grid_end and cut.at_grid_end
    assert cut.value < true_peak.value and cut.omega_rad_s == pytest.approx(late[0])

    def late_grid(theta, tau, sample_time_s=None, n_points=400, low_period_s=0.0):
        if sample_time_s is not None:
            return plant_frequency_grid(theta, tau, sample_time_s, n_points)
        return plant_frequency_grid(theta, tau, n_points=n_points, decades_below=-1.0)

    monkeypatch.setattr(design_module, 'plant_frequency_grid', late_grid)
    cfg = yaml.safe_load((ROOT / 'config' / 'models' / 'paper_machine.yaml').read_text())
    with pytest.warns(RuntimeWarning, match='continuous mu peak lies at an end'):
        design = compute_design(model_from_dict(cfg), {'lambda': 600.0})
    summary = design.summary().to_dict()
    assert design.peak_at_grid_end and summary['peak_at_grid_end'] is True
    assert 'mu_peak_at_grid_end' in design.flags and 'mu_peak_at_grid_end' in summary['flags']
    assert design.mu_peak == pytest.approx(cut.value, rel=1e-9)
    assert not design.sampled.peak_at_grid_end  # the sampled grid is the plant's own


@pytest.mark.parametrize('period', [None, 20.0])
def test_full_order_grid_is_the_seeds_on_the_paper_machine_and_scales(period):
    """DK/full_block grid: 1e-4..1e2 rad/min (seed section 5.2) and omega / c under t -> c t."""
    omega = seed_scaled_grid(120.0, 31.98, period)
    top = 1e2 / 60.0 if period is None else 0.999 * np.pi / period
    seed = np.logspace(np.log10(1e-4 / 60.0), np.log10(top), 400)
    np.testing.assert_allclose(omega, seed, rtol=1e-12)
    scale = 360.0  # theta 2 h
    scaled = seed_scaled_grid(120.0 * scale, 31.98 * scale,
                              None if period is None else period * scale)
    np.testing.assert_allclose(scaled, omega / scale, rtol=1e-12)


def test_a_nearly_static_plant_keeps_its_continuous_peak_on_the_grid():
    """
    A nearly static plant (the two-beam moisture machine): the continuous grid counts T.

    theta 0, tau 1 s, T 30 s: the exact sampled lambda* (about 460 s) puts the continuous peak
    near 1.5e-4 rad/s, below 1e-3 / (theta + tau); the design's grid starts at
    1e-3 / (theta + tau + T) = 3.2e-5 rad/s.
    Reference: the peak over 1e-7 .. 1e2 rad/s (2,000 points), computed here; refined peaks
    agree to 1e-9 (rtol 1e-7).
    """
    design, _ = stacked_design(load_model('moisture_two_beams'),
                               {'sample_time': 30.0, 'epsilon': 0.0})
    wide = imc_peaks(design.lambda_s, 0.0, 1.0, Weights(), 'pi', np.geomspace(1e-7, 1e2, 2000))
    assert not design.peak_at_grid_end and not wide[0].at_grid_end
    assert design.mu_peak == pytest.approx(wide[0].value, rel=1e-7)
    assert wide[0].omega_rad_s < 1e-3  # below the grid without T: the case this guards
