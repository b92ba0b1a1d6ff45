"""Tests of the IMC controllers, their discretization and the choice of lambda (seed 4.1-5.3)."""

from cd_core.model import load_model
from cd_core.weights import Weights
from cd_design.design import compute_design, robust_stability_mu_peak
from cd_design.frequency_grid import plant_frequency_grid
from cd_design.mu import mu_upper_bound, robust_stability_mu
from cd_design.sampled_tuning import sampled_nominal_lambda_limit
from cd_design.siso import controller_response, discretize_imc, imc_mode_bank, imc_parameters
from cd_design.siso import loop_response
from cd_design.tuning import fastest_robust_lambda, imc_closed_loop, mu_optimal_lambda
from cd_design.tuning import nominal_lambda_limit
import numpy as np
import pytest
from scipy import signal
from scipy.optimize import minimize_scalar

THETA, TAU = 120.0, 31.98  # seed eq. (40) in seconds
T_SAMPLE = 20.0


def test_paper_mu_optimal_lambda():
    """Check section 5.3: IMC-PI mu-optimal lambda = 8.26 min, mu = 1.028 (timing: bench)."""
    result = mu_optimal_lambda(THETA, TAU, Weights(), 'pi')
    # Reference: seed section 5.3 (lambda = 8.26 min, mu = 1.028: to their last digit); the
    # model note computes mu = 1.027 at 8.26 min with the exact delay.
    assert result.lambda_s / 60 == pytest.approx(8.26, abs=0.005)
    assert result.mu_peak == pytest.approx(1.028, abs=0.001)
    assert result.mu_peak == pytest.approx(1.027, abs=0.0005)
    assert not result.at_bound and not result.peak.at_grid_end


def test_paper_weights_in_seconds():
    """Check eq. (46)-(47) converted to seconds: w(s_sec) equals the minute form at s_min/60."""
    w = Weights()
    s_min = 1j * np.logspace(-4, 2, 7)  # rad/min
    paper_io = 0.1 * (10 * s_min + 1) / (s_min + 1)
    paper_p = 0.5 * (5 * s_min + 1) / (5 * s_min + 0.002)
    wi, wo, wp = w.evaluate(s_min / 60.0)
    np.testing.assert_allclose(wi, paper_io, rtol=1e-14)
    np.testing.assert_allclose(wo, paper_io, rtol=1e-14)
    np.testing.assert_allclose(wp, paper_p, rtol=1e-14)
    assert Weights.from_dict(w.to_dict()) == w
    with pytest.raises(ValueError, match='unknown weight'):
        Weights.from_dict({'w_io_gian': 0.2})


def test_corollary8_mode_independence():
    """Check M_i(sigma) = D M_1 D^-1: same mu for sigma = 1 and 0.2, d_1 scaled by sigma."""
    omega = plant_frequency_grid(THETA, TAU)
    w = Weights()
    one = mu_upper_bound(imc_closed_loop(495.6, THETA, TAU, w, 'pi', omega, sigma=1.0))
    low = mu_upper_bound(imc_closed_loop(495.6, THETA, TAU, w, 'pi', omega, sigma=0.2))
    np.testing.assert_allclose(low.mu, one.mu, rtol=1e-9)
    np.testing.assert_allclose(low.d_scales[:, 0], 0.2 * one.d_scales[:, 0], rtol=1e-5)
    # The loop gain of every controlled mode is exp(-theta s)/(lambda s) for IMC-PI.
    params = imc_parameters('pi', 495.6, THETA, TAU)
    s = 1j * omega
    np.testing.assert_allclose(loop_response(params, omega), np.exp(-THETA * s) / (495.6 * s),
                               rtol=1e-12)


def plain_rs_peak(lambda_s, form):
    """
    Return the robust-stability mu peak of the IMC loop, computed apart from cd_design.

    The loop from eq. (28)-(31) written out (sigma = 1), w_I = w_O of eq. (46) in seconds; mu of
    the 2 x 2 block [[-w T, -w k S], [w p S, -w T]] with two complex scalar blocks is its
    D-scaled bound, minimized over log d by scipy's bounded Brent; the peak over a 300-point log
    grid of 1e-4..1 rad/s is refined by a bounded search around the best point.
    """
    th, ta = THETA, TAU
    if form == 'pi':  # eq. (31)
        gain, tau_i, tau_d, tau_f = ta / lambda_s, ta, 0.0, 0.0
    else:  # eq. (29)-(30)
        gain, tau_i = (2 * ta + th) / (2 * (lambda_s + th)), ta + th / 2
        tau_d, tau_f = ta * th / (2 * ta + th), lambda_s * th / (2 * (lambda_s + th))

    def mu_at(w):
        s = 1j * w
        p = np.exp(-th * s) / (ta * s + 1)
        k = gain * (tau_i * tau_d * s * s + tau_i * s + 1) / (tau_i * s * (tau_f * s + 1))
        wio = 0.1 * (600.0 * s + 1) / (60.0 * s + 1)
        sens = 1 / (1 + p * k)
        comp = p * k * sens

        def scaled(x):
            m = np.array([[-wio * comp, -wio * k * sens * np.exp(x)],
                          [wio * p * sens * np.exp(-x), -wio * comp]])
            return np.linalg.norm(m, 2)
        return minimize_scalar(scaled, bounds=(-20, 20), method='bounded',
                               options={'xatol': 1e-10}).fun

    grid = np.logspace(-4, 0, 300)
    best = int(np.argmax([mu_at(w) for w in grid]))
    found = minimize_scalar(lambda x: -mu_at(np.exp(x)), method='bounded',
                            bounds=(np.log(grid[best - 1]), np.log(grid[best + 1])),
                            options={'xatol': 1e-9})
    return -found.fun


@pytest.mark.parametrize('form', ['pi', 'pid'])
def test_fastest_robustly_stable_lambda(form):
    """
    Eq. (35): the fastest robustly stable lambda, checked by a computation apart from cd_design.

    The plain robust-stability mu peak (:func:`plain_rs_peak`) is 1 there within 1e-4, above 1
    at 0.998 lambda and below 1 at 1.002 lambda.
    """
    w = Weights()
    lam = fastest_robust_lambda(THETA, TAU, w, form)
    assert lam > nominal_lambda_limit(THETA, TAU, form)
    assert plain_rs_peak(lam, form) == pytest.approx(1.0, abs=1e-4)
    assert plain_rs_peak(lam * 0.998, form) > 1.0 > plain_rs_peak(lam * 1.002, form)


def test_nominal_stability_limit_pi():
    """
    The IMC-PI loop exp(-theta s)/(lambda s) is stable iff lambda > 2 theta / pi.

    Reference apart from the formula the code returns: the sampled loop's limit from its closed-
    loop eigenvalues at T = 2 s and 4 s (60 and 30 samples of dead time) lies above 2 theta / pi
    by an excess linear in T (the hold's delay); their Richardson extrapolation to T = 0 is the
    continuous limit.
    """
    limit = nominal_lambda_limit(THETA, TAU, 'pi')
    at_2, at_4 = (sampled_nominal_lambda_limit(THETA, TAU, t) for t in (2.0, 4.0))
    assert limit < at_2 < at_4
    assert 2.0 * at_2 - at_4 == pytest.approx(limit, rel=1e-3)
    assert robust_stability_mu_peak(0.99 * limit, THETA, TAU, Weights()) == np.inf


def test_robust_stability_check_finds_the_peak():
    """
    The controller node's live (continuous) check is the true peak over frequency.

    Reference: the same closed-form mu (checked against Nelder-Mead in test_design_mu) on a dense
    20,000-point grid over the plant's band; the refined peak may exceed it only by that grid's
    resolution, and is never below it. The independent value is :func:`plain_rs_peak`.
    """
    w = Weights()
    value = robust_stability_mu_peak(495.9, THETA, TAU, w, 'pi')
    dense = np.logspace(-4, 0, 20000)
    scan = robust_stability_mu(imc_closed_loop(495.9, THETA, TAU, w, 'pi', dense)).max()
    assert scan <= value * (1 + 1e-12)
    assert value == pytest.approx(scan, rel=1e-6)
    assert value == pytest.approx(plain_rs_peak(495.9, 'pi'), rel=1e-7)
    assert 0 < value < 1


def test_imc_parameters_eq29_30():
    """Check the PID tuning of eq. (29)-(30) and the PI gain of eq. (31)."""
    lam = 400.0
    pid = imc_parameters('pid', lam, THETA, TAU)
    assert pid.gain == pytest.approx((2 * TAU + THETA) / (2 * (lam + THETA)))
    assert pid.tau_i_s == pytest.approx(TAU + THETA / 2)
    assert pid.tau_d_s == pytest.approx(TAU * THETA / (2 * TAU + THETA))
    assert pid.tau_f_s == pytest.approx(lam * THETA / (2 * (lam + THETA)))
    pi = imc_parameters('pi', lam, THETA, TAU)
    k = controller_response(pi, np.array([1e-3]), np.array([0.5, 0.1]), epsilon=0.12)
    np.testing.assert_allclose(k[0, 0], TAU / (lam * 0.5) * (1 + 1 / (TAU * 1e-3j)))
    assert k[1, 0] == 0  # sigma <= epsilon: uncontrolled


def _discrete_response(a, b, c, d, omega):
    z = np.exp(1j * omega * T_SAMPLE)
    return np.array([c @ np.linalg.solve(zk * np.eye(a.shape[0]) - a, b) + d for zk in z])


@pytest.mark.parametrize('form', ['pi', 'pid'])
def test_discretization_low_frequency_and_dc(form):
    """Check the discrete controller matches k(j omega) at low frequency and has infinite DC."""
    params = imc_parameters(form, 495.6, THETA, TAU)
    a, b, c, d = discretize_imc(params, T_SAMPLE)
    omega = np.array([1e-6, 1e-5, 1e-4])
    rel = np.abs(_discrete_response(a, b, c, d, omega) / controller_response(params, omega) - 1)
    # The step-invariant integrator T/(z - 1) is 1/(j omega) times (1 - j omega T/2 + ...):
    # the relative error is omega T / 2 (half a sample of hold), vanishing at low frequency.
    np.testing.assert_allclose(rel, omega * T_SAMPLE / 2, rtol=0.01)
    bank = imc_mode_bank(params, np.array([2.0, 0.5, 0.05]), np.array([True, True, False]),
                         T_SAMPLE)
    dc = bank.dc_gain()
    assert np.isinf(dc[0]) and np.isinf(dc[1]) and dc[2] == 0.0
    assert a[0, 0] == 1.0  # the integrator is an exact sum


@pytest.mark.parametrize('form', ['pi', 'pid'])
def test_discrete_step_response_is_step_invariant(form):
    """Check the bank's unit-step response at t = kT equals the continuous one (ZOH-exact)."""
    params = imc_parameters(form, 495.6, THETA, TAU)
    sigma = np.array([2.0])
    bank = imc_mode_bank(params, sigma, np.array([True]), T_SAMPLE)
    steps = 40
    discrete = np.array([bank.step(np.ones(1))[0] for _ in range(steps)])
    # Reference: scipy's continuous step response of k(s)/sigma (matrix exponential).
    s_num = np.polymul([params.tau_i_s * params.tau_d_s, params.tau_i_s, 1.0],
                       [params.gain / sigma[0]])
    s_den = np.polymul([params.tau_i_s, 0.0], [params.tau_f_s, 1.0])
    s_den = np.trim_zeros(s_den, 'f')
    s_num = np.trim_zeros(s_num, 'f')
    times = T_SAMPLE * np.arange(steps)
    _, continuous = signal.step(signal.lti(s_num, s_den), T=times)
    if form == 'pi':
        np.testing.assert_allclose(continuous, params.gain / 2 * (1 + times / TAU), rtol=1e-9)
    np.testing.assert_allclose(discrete, continuous, rtol=1e-9, atol=1e-12)


def test_bank_rows_zero_for_uncontrolled():
    """Check uncontrolled modes have all-zero rows and gains scale as 1/sigma (eq. 37)."""
    params = imc_parameters('pid', 400.0, THETA, TAU)
    sigma = np.array([3.0, 1.5, 0.1])
    bank = imc_mode_bank(params, sigma, sigma > 0.12, T_SAMPLE)
    rows = bank.to_rows()
    assert rows.shape == (3, 9) and np.all(rows[2] == 0)
    np.testing.assert_allclose(bank.d[0] * 3.0, bank.d[1] * 1.5)
    np.testing.assert_allclose(bank.c[0] * 3.0, bank.c[1] * 1.5)


def test_compute_design_paper_machine():
    """Check the paper's choice end to end: 118 modes, lambda 8.26 min, mu 1.027 (continuous)."""
    model = load_model('paper_machine')
    design = compute_design(model, {'method': 'imc_pi', 'lambda': 'auto', 'epsilon': 0.12,
                                    'lambda_choice': 'continuous'})
    assert design.n_controlled == 118
    assert design.lambda_s / 60 == pytest.approx(8.26, abs=0.005)
    assert design.mu_peak == pytest.approx(1.028, abs=0.005)
    assert design.mu_rs_peak < 1
    assert design.modes.channels == 130 and design.modes.order == 1
    assert design.u.shape == (650, 130) and design.v.shape == (130, 130)


def test_compute_design_rejects_bad_params():
    """Check clear errors: bad DK model, unknown methods and keys, unstable lambda."""
    model = load_model('paper_machine')
    with pytest.raises(ValueError, match='dk_design_model'):
        compute_design(model, {'method': 'dk_full_order', 'dk_design_model': 'euler'})
    with pytest.raises(ValueError, match='unknown'):
        compute_design(model, {'method': 'lqr'})
    with pytest.raises(ValueError, match='unknown design parameter'):
        compute_design(model, {'lamda': 300})
    with pytest.raises(ValueError, match='nominally unstable'):
        compute_design(model, {'lambda': 60.0})
    with pytest.raises(ValueError, match='no controlled mode'):
        compute_design(model, {'lambda': 300.0, 'epsilon': 10.0})
    with pytest.raises(ValueError, match='disagrees'):
        compute_design(model, {'tau_p': 300.0, 'weights': {'tau_p_s': 480.0}})


def test_default_design_chooses_lambda_on_the_sampled_loop():
    """
    The default 'auto' lambda minimizes the sampled loop's mu; both lambda* are reported.

    The paper's continuous lambda* (8.26 min, seed section 5.3) is in the report; the sampled
    choice has the lower sampled mu, and the sampled mu at the paper's lambda* is about 1.08
    (issue 11), above the continuous 1.027.
    """
    model = load_model('paper_machine')
    design = compute_design(model)
    paper = compute_design(model, {'lambda_choice': 'continuous'})
    sampled, at_paper = design.sampled, paper.sampled
    assert design.lambda_s == sampled.lambda_star_s
    assert sampled.continuous_lambda_star_s / 60 == pytest.approx(8.26, abs=0.005)
    assert paper.lambda_s == pytest.approx(sampled.continuous_lambda_star_s, rel=1e-12)
    assert at_paper.mu_peak == pytest.approx(1.08, rel=0.01)
    assert sampled.mu_peak < at_paper.mu_peak
    assert sampled.spectral_radius < 1.0 and sampled.mu_rs_peak < 1.0
    assert sampled.nominal_lambda_limit_s > nominal_lambda_limit(THETA, TAU, 'pi')
    summary = design.summary().to_dict()
    assert summary['sampled']['lambda_star_s'] == design.lambda_s
    assert 'sampled' in summary['analysis'] and 'continuous' in summary['analysis']


def test_lambda_whose_sampled_loop_is_unstable_is_refused():
    """Issue 11: lambda = 80 s is above the continuous limit (76.4 s) but not the sampled one."""
    model = load_model('paper_machine')
    assert nominal_lambda_limit(THETA, TAU, 'pi') < 80.0
    with pytest.raises(ValueError, match='sampled IMC-PI loop .* nominally unstable'):
        compute_design(model, {'lambda': 80.0})
