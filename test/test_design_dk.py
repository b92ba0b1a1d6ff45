"""
DK-iteration on the SISO problem (49), seed section 5.2, and the D-scale fit (cd_design.dk, dfit).

Reference values: the seed reports mu = 0.96 after six DK steps with D-scales up to 3rd order
(section 5.2); constant D-scales alone reach about 0.97 (the brief's anchor), so the DK design
must do at least that well. M_i is the model note's matrix (``paper_machine_model.md``), as
implemented by ``cd_design.mu``; Theorem 5 / eq. (25): k_i = k_1 sigma_1 / sigma_i gives every
mode the same mu. The mu of the full-order design is computed with the design model's Pade
(the seed's mu-toolbox); the exact-delay and sampled figures are reported, not asserted below 1,
except for the ``sampled`` design, whose loop uses the exact sampled plant.
"""

from cd_core.lti import Lti, ss_response
from cd_core.weights import Weights
from cd_design.dfit import DFit, fit_d_scale
from cd_design.dk import dk_full_order, dk_mode_bank
from cd_design.dk_discrete import discrete_mode_loop, discrete_mu
from cd_design.generalized_plant import lft_response, plant_dynamics, siso_generalized_plant
from cd_design.mu import closed_loop_from_responses, mode_closed_loop, mu_upper_bound
from cd_design.siso import controller_response, imc_parameters
import numpy as np
import pytest

pytestmark = pytest.mark.slow  # DK-iteration syntheses (not in make test-fast)

THETA_S, TAU_S, T_S = 120.0, 31.98, 20.0
#: IMC-PI lambda of seed section 5.3 (8.26 min).
LAMBDA_S = 495.6
OMEGA_CHECK = np.array([1e-5, 3e-4, 2e-3, 1e-2, 5e-2, 0.3, 2.0])  # rad/s


# -- SLICOT SB10YD, the fit the package does not use (the comparison of cd_design.dfit) -----

def minimum_phase_phase(omega_rad_s: np.ndarray, magnitude: np.ndarray) -> np.ndarray:
    """
    Return the minimum-phase phase (rad) of a magnitude by Bode's gain-phase integral.

    phi(w0) = -(1/pi) int d ln|d| / du  ln coth(|u| / 2) du, u = ln(w / w0), evaluated by the
    trapezoid rule on the (log-spaced) grid; the magnitude is taken flat beyond the grid ends.
    Used only to feed :func:`fit_with_sb10yd`, which needs complex data.
    """
    omega = np.asarray(omega_rad_s, dtype=float)
    logm = np.log(np.asarray(magnitude, dtype=float))
    u_all = np.log(omega)
    slope = np.gradient(logm, u_all)
    phase = np.empty_like(omega)
    for i, w0 in enumerate(omega):
        u = u_all - np.log(w0)
        with np.errstate(divide='ignore'):
            kernel = np.log(1.0 / np.tanh(np.abs(u) / 2.0))
        finite = np.isfinite(kernel)
        kernel[~finite] = 0.0  # the integrable log singularity at u = 0: dropped
        phase[i] = np.trapezoid(slope * kernel, u) / np.pi
    return phase


def fit_with_sb10yd(omega_rad_s: np.ndarray, magnitude: np.ndarray, order: int = 3) -> DFit:
    """
    Fit with SLICOT SB10YD (slycot ``sb10yd``, stable minimum-phase) on min-phase complex data.

    The comparison method of ``cd_design.dfit``'s docstring; the error fields are unweighted.
    """
    from slycot import sb10yd

    omega = np.asarray(omega_rad_s, dtype=float)
    mag = np.asarray(magnitude, dtype=float)
    data = mag * np.exp(1j * minimum_phase_phase(omega, mag))
    n_fit, a, b, c, d = sb10yd(0, 1, omega.size, data.real.copy(), data.imag.copy(),
                               omega.copy(), int(order), 0.0)
    a, b, c, d = a[:n_fit, :n_fit], b[:n_fit], c[:, :n_fit], d
    den = np.poly(a) if n_fit else np.array([1.0])
    num = (np.poly(a - b @ c / d[0, 0]) * d[0, 0]) if n_fit else d[0].copy()
    fitted = np.abs(np.polyval(num, 1j * omega) / np.polyval(den, 1j * omega))
    err = np.log(fitted) - np.log(mag)
    return DFit(num=np.real(num), den=np.real(den),
                rms_log_error=float(np.sqrt(np.mean(err ** 2))),
                max_log_error=float(np.max(np.abs(err))))


@pytest.fixture(scope='module')
def weights():
    """Return the paper's weights, eq. (46)-(48), tau_p = 5 min."""
    return Weights()


@pytest.fixture(scope='module')
def design(weights):
    """Return the DK design of section 5.2 (Pade model, default 400-point grid; about 3 s)."""
    return dk_full_order(THETA_S, TAU_S, weights, T_S)


def _imc_pi(sigma: float = 1.0):
    """Return the IMC-PI (31) of lambda = 8.26 min for mode sigma as (A, B, C, D)."""
    gain = TAU_S / (LAMBDA_S * sigma)
    return (np.zeros((1, 1)), np.ones((1, 1)), np.array([[gain / TAU_S]]),
            np.array([[gain]]))


@pytest.mark.parametrize('sigma', [1.0, 0.15, 3.6])
def test_interconnection_equals_mode_closed_loop(weights, sigma):
    """Check F_l(G, K) of the generalized plant (49) equals mu.py's M_i (same Pade) to 1e-8."""
    g = siso_generalized_plant(THETA_S, TAU_S, weights, sigma)
    assert (g.nstates, g.ninputs, g.noutputs) == (7, 4, 4)
    s = 1j * OMEGA_CHECK
    k = _imc_pi(sigma)
    dyn = plant_dynamics(THETA_S, TAU_S, 3)
    p_pade = ss_response(dyn.A, dyn.B, dyn.C, dyn.D, s)[:, 0, 0]
    expected = closed_loop_from_responses(p_pade, ss_response(*k, s)[:, 0, 0], sigma,
                                          *weights.evaluate(s))
    got = lft_response(g, k, s)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-8 * np.abs(expected).max())
    # The controller response of siso.py is the same IMC-PI.
    params = imc_parameters('pi', LAMBDA_S, THETA_S, TAU_S)
    np.testing.assert_allclose(ss_response(*k, s)[:, 0, 0],
                               controller_response(params, OMEGA_CHECK, sigma), rtol=1e-12)


def test_interconnection_without_delay_equals_mode_closed_loop(weights):
    """Check that with theta = 0 (no Pade needed) F_l(G, K) is mode_closed_loop itself."""
    g = siso_generalized_plant(0.0, TAU_S, weights, 0.7)
    k = _imc_pi(0.7)
    expected = mode_closed_loop(OMEGA_CHECK, ss_response(*k, 1j * OMEGA_CHECK)[:, 0, 0], 0.7,
                                0.0, TAU_S, weights)
    got = lft_response(g, k, 1j * OMEGA_CHECK)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-8 * np.abs(expected).max())


def test_dk_reaches_the_seed_mu(design):
    """Check peak mu <= 0.97 (seed 0.96; constant D-scales alone ~0.97) and the iteration."""
    assert design.peak_mu <= 0.97
    assert design.peak_mu == pytest.approx(design.mu_per_step.min(), rel=1e-12)
    assert design.mu_per_step[0] > 1.1  # step 0: D = I, plain H-inf (about 1.18)
    assert 2 <= design.mu_per_step.size <= 10
    # gamma of each K-step bounds its mu from above (scaled norm >= mu), within the grid.
    assert np.all(design.mu_per_step <= design.gamma_per_step * (1 + 1e-6))
    assert design.omega_rad_s.size >= 400
    assert design.omega_rad_s[0] * 60 == pytest.approx(1e-4)
    assert design.omega_rad_s[-1] * 60 == pytest.approx(1e2)
    # Order: 7 plant/weight states plus d and 1/d of both scales (orders <= 3) of its step.
    best = int(np.argmin(design.mu_per_step))
    scales = design.d_fits[best - 1] if best else ()
    assert design.order == 7 + 2 * sum(fit.order for fit in scales) <= 19
    assert design.reduced_order < design.order
    assert design.reduced_peak_mu <= 1.01 * design.peak_mu


@pytest.mark.parametrize('sigma', [0.13, 1.0, 3.6])
def test_eq25_gives_every_mode_the_same_mu(design, weights, sigma):
    """Check Theorem 5: k_i = k / sigma_i gives mode sigma_i the mu of sigma = 1 (to 1e-6)."""
    s = 1j * design.omega_rad_s
    a, b, c, d = design.controller
    dyn = plant_dynamics(THETA_S, TAU_S, 3)
    p = ss_response(dyn.A, dyn.B, dyn.C, dyn.D, s)[:, 0, 0]
    k_i = ss_response(a, b, c / sigma, d / sigma, s)[:, 0, 0]
    m_i = closed_loop_from_responses(p, k_i, sigma, *weights.evaluate(s))
    mu_i = mu_upper_bound(m_i).mu
    np.testing.assert_allclose(mu_i, design.mu, rtol=1e-6, atol=0)


def test_mode_bank_follows_eq25(design):
    """Check dk_mode_bank: C / sigma_i, D / sigma_i, zero rows for uncontrolled modes."""
    sigma = np.array([3.6, 1.0, 0.2, 0.05])
    controlled = sigma > 0.12
    bank = dk_mode_bank(design, sigma, controlled)
    ad, bd, cd, dd = design.discrete
    assert bank.channels == 4 and bank.order == design.discrete.order < design.order
    np.testing.assert_allclose(bank.c[1], cd[0], rtol=1e-14)
    np.testing.assert_allclose(bank.c[0], cd[0] / 3.6, rtol=1e-14)
    np.testing.assert_allclose(bank.d[2], dd[0, 0] / 0.2, rtol=1e-14)
    assert np.all(bank.a[3] == 0) and np.all(bank.c[3] == 0) and bank.d[3] == 0
    # Stepping the bank equals stepping the sigma = 1 controller and dividing by sigma_i.
    e = np.sin(np.arange(30.0))
    x = np.zeros(design.discrete.order)
    for value in e:
        y = cd[0] @ x + dd[0, 0] * value
        x = ad @ x + bd[:, 0] * value
        out = bank.step(np.full(4, value))
        np.testing.assert_allclose(out[:3], y / sigma[:3], rtol=1e-9, atol=1e-12)
        assert out[3] == 0.0


@pytest.mark.parametrize('sigma', [0.13, 1.0, 3.6])
def test_discrete_mode_loop_is_stable(design, sigma):
    """Check one mode's loop: discrete k/sigma with the exact sampled plant, all |z| < 1."""
    for ad, bd, cd, dd in (design.discrete, design.reduced_discrete):
        mode = Lti(ad, bd, cd / sigma, dd / sigma, dt=T_S)
        poles = discrete_mode_loop(mode, sigma, THETA_S, TAU_S, T_S)
        assert poles.size == ad.shape[0] + 7  # plant: the lag and u[k-1] .. u[k-6] (theta = 6 T)
        assert np.abs(poles).max() < 1.0


def test_sampled_design_is_robust_on_the_sampled_plant(weights):
    """Check design_model='sampled': discrete mu with the exact delay (theta = 6 T) below 1."""
    result = dk_full_order(THETA_S, TAU_S, weights, T_S, design_model='sampled')
    assert result.discretization == 'tustin'
    assert result.peak_mu_discrete < 1.0
    # The w-plane design mu equals the sampled-loop mu (weights at nu vs omega: ~1e-3).
    assert result.peak_mu_discrete == pytest.approx(result.peak_mu, rel=5e-3)
    omega, mu = discrete_mu(result.discrete, THETA_S, TAU_S, weights, T_S,
                            np.logspace(-6, np.log10(0.15), 300), sigma=0.4)
    assert mu.max() == pytest.approx(result.peak_mu_discrete, rel=2e-2)
    assert np.abs(discrete_mode_loop(result.discrete, 1.0, THETA_S, TAU_S, T_S)).max() < 1.0


def test_dfit_recovers_a_known_scale():
    """Check the fit recovers a stable minimum-phase 3rd-order d(s) from |d(j omega)| (1e-6)."""
    omega = np.logspace(-6, 0.3, 400)
    num = 2.0 * np.polymul([100.0, 1.0], [100.0, 6.0, 1.0])   # zeros 0.01, 0.1 (zeta 0.3)
    den = np.polymul([1000.0, 1.0], [1.0, 1.0, 1.0])          # poles 0.001, 1 (zeta 0.5)
    mag = np.abs(np.polyval(num, 1j * omega) / np.polyval(den, 1j * omega))
    fit = fit_d_scale(omega, mag, 3)
    assert fit.order == 3
    assert fit.max_log_error < 1e-6
    np.testing.assert_allclose(np.sort_complex(fit.poles), np.sort_complex(np.roots(den)),
                               rtol=1e-5)
    np.testing.assert_allclose(np.sort_complex(fit.zeros), np.sort_complex(np.roots(num)),
                               rtol=1e-5)


def test_dfit_of_the_dk_scales_is_stable_min_phase_and_close(design, weights):
    """Check the fit of real D-scales: stable, minimum phase, RMS log error < 0.1, beats SB10YD."""
    s = 1j * design.omega_rad_s
    dyn = plant_dynamics(THETA_S, TAU_S, 3)
    p = ss_response(dyn.A, dyn.B, dyn.C, dyn.D, s)[:, 0, 0]
    m = closed_loop_from_responses(p, ss_response(*design.controller, s)[:, 0, 0], 1.0,
                                   *weights.evaluate(s))
    bound = mu_upper_bound(m)
    weight = (bound.mu / bound.mu.max()) ** 4 + 1e-3
    for j in range(2):
        target = bound.d_scales[:, j]
        fit = fit_d_scale(design.omega_rad_s, target, 3, weight)
        assert np.all(fit.poles.real < 0) and np.all(fit.zeros.real < 0)
        a, _, _, _ = fit.state_space()
        ai, _, _, _ = fit.state_space(inverse=True)
        assert np.all(np.linalg.eigvals(a).real < 0) and np.all(np.linalg.eigvals(ai).real < 0)
        err = np.log(np.abs(fit(s)) / target)
        assert fit.rms_log_error < 0.1  # weighted RMS: about 10 % in magnitude
        assert np.sqrt(np.mean(err ** 2)) < 0.15  # unweighted, over the whole grid
        other = fit_with_sb10yd(design.omega_rad_s, target, 3)
        assert np.sqrt(np.mean(err ** 2)) <= np.sqrt(
            np.mean(np.log(np.abs(other(s)) / target) ** 2))
