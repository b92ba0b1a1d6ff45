"""
Everything in the loop, in the sampled analysis: a fractional dead time and the scanner's filter.

The reference values are computed here without the modified z-transform: the sampled plant
P(e^{j w T}) = (1 / T) sum_j h_j p_j over 4001 aliases (h the hold, p the continuous FOPDT; the
omitted aliases move the limits by about 4e-6 of their value: rtol 2e-5), and the nominal
stability limit of the IMC-PI loop k(z) F(z) P(z) is where the Nyquist curve passes through -1: for
k(z) = (tau / lambda) (1 + T / (tau (z - 1))) (eq. 31, step-invariant), lambda =
-(tau + T / (z - 1)) F(z) P(z) where that is real, the largest such lambda. The scanner figure
95.4 s (alpha 0.5) is issue 23's independent analysis.
"""

from pathlib import Path

from cd_core.model import model_from_dict
from cd_core.weights import Weights
from cd_design.design import compute_design, robust_stability_mu_peak
from cd_design.generalized_plant import discrete_fopdt
from cd_design.sampled import SampledPlant, siso_response
from cd_design.sampled_tuning import sampled_nominal_lambda_limit
import numpy as np
import pytest
from scipy.optimize import brentq
import yaml

TAU, T_S = 31.98, 20.0


def _alias_limit(theta_s: float, alpha: float = 1.0) -> float:
    """Return the nominal limit of the module docstring (rad/s grid up to Nyquist)."""
    def crossing(omega: float) -> complex:
        s = 1j * (omega + np.arange(-2000, 2001) * 2.0 * np.pi / T_S)
        plant = np.sum((1.0 - np.exp(-s * T_S)) / s * np.exp(-theta_s * s) / (TAU * s + 1.0))
        z = np.exp(1j * omega * T_S)
        return complex(-(TAU + T_S / (z - 1.0)) * alpha * z / (z - (1.0 - alpha)) * plant / T_S)

    grid = np.linspace(1e-4, 0.999 * np.pi / T_S, 800)
    imag = np.array([crossing(w).imag for w in grid])
    found = []
    for i in np.flatnonzero(np.sign(imag[:-1]) != np.sign(imag[1:])):
        omega = brentq(lambda w: crossing(w).imag, grid[i], grid[i + 1], xtol=1e-12)
        found.append(crossing(omega).real)
    return max(found)


def test_fractional_dead_time_is_designed_and_its_limit_agrees():
    """A dead time of 130 s at T = 20 s (6.5 samples) is designed; its limit agrees to 2e-5."""
    spec = _paper_spec()
    spec['dynamics']['theta_s'] = 130.0
    spec['name'] = 'paper_machine_theta_130'
    design = compute_design(model_from_dict(spec), {'sample_time': T_S})
    reference = _alias_limit(130.0)
    assert design.sampled.nominal_lambda_limit_s == pytest.approx(reference, rel=2e-5)
    assert design.sampled.spectral_radius < 1.0
    assert design.sampled.mu_rs_peak < 1.0 < design.sampled.mu_peak
    # The whole-sample limit is not the fractional one (the rounding the design used to need).
    assert abs(reference / _alias_limit(120.0) - 1.0) > 0.03


def _paper_spec() -> dict:
    """Return the shipped paper machine's model file as a mapping."""
    path = Path(__file__).resolve().parent.parent / 'config' / 'models' / 'paper_machine.yaml'
    return yaml.safe_load(path.read_text())


def test_scanner_estimator_is_in_the_loop():
    """With the MD/CD filter (alpha 0.5) the nominal limit is 95.4 s (issue 23), not 86.3 s."""
    reference = _alias_limit(120.0, alpha=0.5)
    limit = sampled_nominal_lambda_limit(120.0, TAU, T_S, estimator_alpha=0.5)
    assert limit == pytest.approx(reference, rel=2e-5)
    assert limit == pytest.approx(95.4, abs=0.05)
    assert sampled_nominal_lambda_limit(120.0, TAU, T_S) == pytest.approx(_alias_limit(120.0),
                                                                          rel=2e-5)
    # The live gate takes the estimator too: 90 s is nominally stable only without it.
    weights = Weights()
    assert robust_stability_mu_peak(90.0, 120.0, TAU, weights, 'pi', T_S, 0.5) == np.inf
    assert np.isfinite(robust_stability_mu_peak(90.0, 120.0, TAU, weights, 'pi', T_S))


def test_one_modified_z_transform():
    """The DK design model, the loop's lag and the alias sum give one sampled FOPDT."""
    omega = np.array([1e-3, 0.01, 0.1])
    plant = SampledPlant(130.0, TAU, T_S)
    lag = siso_response(plant.discrete_lag(), omega) * np.exp(-1j * omega * T_S * 6)
    fopdt = siso_response(discrete_fopdt(130.0, TAU, T_S), omega)
    np.testing.assert_allclose(lag, fopdt, rtol=1e-12)
    s = 1j * (omega[:, None] + np.arange(-20000, 20001) * 2.0 * np.pi / T_S)
    alias = np.sum((1.0 - np.exp(-s * T_S)) / s * np.exp(-130.0 * s) / (TAU * s + 1.0),
                   axis=1) / T_S
    np.testing.assert_allclose(lag, alias, rtol=1e-4)  # the alias sum's truncation, about 1e-5
