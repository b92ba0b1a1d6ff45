"""
The design's lambda and mu for other weights and tau_p, against an independent computation.

The reference builds M_i(j w) from the formula of the model note (not from cd_design.mu), finds
mu at each frequency by Nelder-Mead over log D-scales (scipy), and the mu-optimal lambda by a
bounded scalar search: slow and plain, so it checks the fast vectorized design.
"""

from cd_core.model import load_model
from cd_design.design import compute_design
import numpy as np
import pytest
from scipy.optimize import minimize, minimize_scalar

pytestmark = pytest.mark.slow  # the brute-force Nelder-Mead reference (not in make test-fast)

THETA, TAU = 120.0, 31.98
OMEGA = np.logspace(-3, 1, 60) / 60.0  # rad/min -> rad/s, around the peak of Fig. 5


def reference_peak_mu(lambda_s, w_io_gain, tau_p_s):
    """Return max over OMEGA of mu of M_i for IMC-PI (sigma = 1), by brute force."""
    peak = 0.0
    for w in OMEGA:
        s = 1j * w
        p = np.exp(-THETA * s) / (TAU * s + 1)
        k = (TAU * s + 1) / (lambda_s * s)                       # eq. (31), sigma = 1
        # eq. (46) in seconds: w(0) = w_io_gain, w(inf) = 1, pole 1/60 rad/s; the paper's
        # 0.1 (600 s + 1)/(60 s + 1) for w_io_gain = 0.1.
        w_io = (60.0 * s + w_io_gain) / (60.0 * s + 1)
        w_p = 0.5 * (tau_p_s * s + 1) / (tau_p_s * s + 0.002)    # eq. (47)-(48)
        loop = p * k
        sens, comp = 1 / (1 + loop), loop / (1 + loop)
        m = np.array([[-w_io * comp, -w_io * k * sens, w_io * k * sens],
                      [w_io * p * sens, -w_io * comp, w_io * comp],
                      [w_p * p * sens, w_p * sens, -w_p * sens]])

        def scaled(x):
            d = np.array([np.exp(x[0]), np.exp(x[1]), 1.0])
            return np.linalg.norm(d[:, None] * m / d[None, :], 2)
        # sigma_max(D M D^-1) is convex in log D: one Nelder-Mead start finds its minimum.
        peak = max(peak, minimize(scaled, [0.0, 0.0], method='Nelder-Mead',
                                  options={'xatol': 1e-6, 'fatol': 1e-9}).fun)
    return peak


@pytest.mark.parametrize('w_io_gain,tau_p_s', [(0.1, 480.0), (0.2, 300.0)])
def test_lambda_and_mu_match_a_brute_force_reference(w_io_gain, tau_p_s):
    """Other weights and tau_p: the design's lambda within 2 % and mu within 0.5 %."""
    design = compute_design(load_model('paper_machine'), {  # the paper's continuous choice
        'tau_p': tau_p_s, 'weights': {'w_io_gain': w_io_gain}, 'lambda_choice': 'continuous'})
    search = minimize_scalar(lambda x: reference_peak_mu(np.exp(x), w_io_gain, tau_p_s),
                             bounds=(np.log(150.0), np.log(3000.0)), method='bounded',
                             options={'xatol': 2e-3})
    assert design.lambda_s == pytest.approx(np.exp(search.x), rel=0.02)
    assert design.mu_peak == pytest.approx(search.fun, rel=5e-3)
