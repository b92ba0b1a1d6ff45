"""Tests of the per-mode closed loop M_i and its mu bounds (seed eq. 10, 27, 45-50, 53-54)."""


from cd_core.weights import Weights
import cd_design.mu as mu_module
from cd_design.mu import closed_loop_from_responses, default_frequency_grid, mode_closed_loop
from cd_design.mu import mu_curve, mu_upper_bound, robust_stability_mu
from cd_design.mu_lower import mu_lower_bound
from cd_design.siso import controller_response, imc_parameters
import numpy as np
import pytest
from scipy.optimize import minimize

THETA, TAU = 120.0, 31.98  # seed eq. (40): 2 min and 0.533 min in seconds
LAMBDA_PAPER = 8.26 * 60.0  # seed section 5.3


def _imc_m(form='pi', lambda_s=LAMBDA_PAPER, omega=None, sigma=1.0):
    omega = default_frequency_grid() if omega is None else omega
    k = controller_response(imc_parameters(form, lambda_s, THETA, TAU), omega, sigma)
    return omega, mode_closed_loop(omega, k, sigma, THETA, TAU, Weights())


def _nelder_mead_mu(m):
    """Brute-force test oracle: min over log d of sigma_max(D M D^-1), several starts."""
    b = m.shape[0]

    def cost(x):
        d = np.exp(np.append(x, 0.0))
        return np.linalg.norm(d[:, None] * m / d[None, :], 2)

    starts = [np.zeros(b - 1)] + [np.full(b - 1, v) for v in (-3.0, 3.0)]
    return min(minimize(cost, x0, method='Nelder-Mead',
                        options={'xatol': 1e-10, 'fatol': 1e-14, 'maxiter': 8000}).fun
               for x0 in starts)


def test_grid_covers_paper_range():
    """Check the default grid: 400 log points over 1e-4..1e2 rad/min, in rad/s."""
    omega = default_frequency_grid()
    assert omega.size >= 400
    np.testing.assert_allclose([omega[0] * 60, omega[-1] * 60], [1e-4, 1e2], rtol=1e-12)


def test_closed_loop_is_the_lft_of_eq45():
    """Check M_i against F_l(G_i, k_i) of the SISO version of eq. (45), row 2 corrected."""
    omega = np.array([1e-4, 3e-3, 2e-2])
    w = Weights()
    s = 1j * omega
    p = np.exp(-THETA * s) / (TAU * s + 1)
    sigma = 0.7
    k = controller_response(imc_parameters('pi', LAMBDA_PAPER, THETA, TAU), omega, sigma)
    wi, wo, wp = w.evaluate(s)
    m = closed_loop_from_responses(p, k, sigma, wi, wo, wp)
    for j in range(omega.size):
        gp = sigma * p[j]
        g = np.array([[0, 0, 0, -wi[j]], [wo[j] * gp, 0, 0, -wo[j] * gp],
                      [wp[j] * gp, wp[j], -wp[j], -wp[j] * gp], [gp, 1, -1, -gp]])
        lft = g[:3, :3] + np.outer(g[:3, 3], g[3, :3]) * k[j] / (1 - g[3, 3] * k[j])
        np.testing.assert_allclose(m[j], lft, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize('form', ['pi', 'pid'])
def test_bounds_agree_on_whole_grid(form):
    """Check upper and lower bounds agree within 1e-3 relative at all 400 frequencies."""
    omega, m = _imc_m(form)
    upper = mu_upper_bound(m)
    lower = mu_lower_bound(m, upper.d_scales)
    assert np.all(lower <= upper.mu * (1 + 1e-12))
    # Three complex scalar blocks: mu equals its upper bound (seed, after eq. 50).
    np.testing.assert_allclose(lower, upper.mu, rtol=1e-3)
    assert np.max(np.abs(lower / upper.mu - 1)) < 1e-9


def test_lower_bound_without_the_upper_bound_hint():
    """Check the phase-grid lower bound alone reaches the upper bound at a few frequencies."""
    omega, m = _imc_m('pi', omega=np.array([1e-5, 3e-4, 3e-3, 3e-2, 0.5]))
    upper = mu_upper_bound(m).mu
    np.testing.assert_allclose(mu_lower_bound(m, grid=12), upper, rtol=1e-3)


def test_upper_bound_against_nelder_mead():
    """Check the vectorized D-scale optimum against a brute-force Nelder-Mead oracle."""
    omega, m = _imc_m('pi', omega=np.array([1e-5, 1e-4, 2.95e-3, 1e-2, 0.1, 1.0]))
    ours = mu_upper_bound(m).mu
    oracle = np.array([_nelder_mead_mu(mj) for mj in m])
    np.testing.assert_allclose(ours, oracle, rtol=1e-7)


def test_random_matrices_against_nelder_mead():
    """Check random complex and real 3 x 3 matrices (real ones have non-smooth optima)."""
    rng = np.random.default_rng(7)
    complex_m = rng.standard_normal((6, 3, 3)) + 1j * rng.standard_normal((6, 3, 3))
    real_m = rng.standard_normal((6, 3, 3))
    for m in (complex_m, real_m):
        oracle = np.array([_nelder_mead_mu(mj) for mj in m])
        np.testing.assert_allclose(mu_upper_bound(m).mu, oracle, rtol=1e-6)


def test_robust_stability_closed_form():
    """Check the 2 x 2 robust-stability mu against Nelder-Mead and the direct 2 x 2 bound."""
    omega, m = _imc_m('pi', omega=np.array([1e-4, 3e-3, 1e-2, 0.3]))
    rs = robust_stability_mu(m)
    np.testing.assert_allclose(rs, [_nelder_mead_mu(mj[:2, :2]) for mj in m], rtol=1e-7)
    np.testing.assert_allclose(rs, mu_upper_bound(m[:, :2, :2]).mu, rtol=1e-14)
    np.testing.assert_allclose(rs, mu_lower_bound(m[:, :2, :2]), rtol=1e-6)


def test_paper_peak_value():
    """Check the IMC-PI peak mu at lambda = 8.26 min is 1.027 (model note; paper: 1.028)."""
    omega, m = _imc_m('pi')
    curve = mu_curve(omega, m)
    assert curve.peak == pytest.approx(1.0272, abs=5e-4)
    assert curve.d_scales.shape == (omega.size, 3) and np.all(curve.d_scales[:, 2] == 1)


def _mimo_closed_loop(p, k_modes, svd_u, svd_v, sigma, wi, wo, wp, project=False):
    """Return F_l(G, K) of eq. (45) (row 2 corrected) for K = V diag(k_i) U^T at one omega."""
    m, n = p.shape
    in_n, in_m = np.eye(n), np.eye(m)
    k = svd_v @ np.diag(k_modes) @ svd_u.T
    perf = svd_u @ svd_u.T if project else in_m  # performance on the controllable outputs
    zero_nm, zero_mm = np.zeros((n, m)), np.zeros((m, m))
    g11 = np.block([[np.zeros((n, n)), zero_nm, zero_nm], [wo * p, zero_mm, zero_mm],
                    [wp * perf @ p, wp * perf, -wp * perf]])
    g12 = np.vstack([-wi * in_n, -wo * p, -wp * perf @ p])
    g21 = np.hstack([p, in_m, -in_m])
    g22 = -p
    return g11 + g12 @ k @ np.linalg.solve(in_m - g22 @ k, g21)


def test_svd_decoupling_corollary4():
    """Check eq. (53)-(54): U_w^T F_l(G, K) V_w is the permuted block diagonal of the M_i."""
    rng = np.random.default_rng(3)
    m_lanes, n_act = 12, 5
    p_cd = rng.standard_normal((m_lanes, n_act))
    u_full, sigma, vt = np.linalg.svd(p_cd)
    assert np.min(np.diff(-sigma)) > 1e-3  # distinct singular values
    u, v = u_full[:, :n_act], vt.T
    params = imc_parameters('pi', LAMBDA_PAPER, THETA, TAU)
    w = Weights()
    for omega in (1e-4, 2.95e-3, 3e-2):
        s = 1j * omega
        dyn = np.exp(-THETA * s) / (TAU * s + 1)
        wi, wo, wp = (x[()] for x in w.evaluate(np.array(s)))
        k_modes = controller_response(params, np.array([omega]), sigma)[:, 0]
        big = _mimo_closed_loop(dyn * p_cd, k_modes, u, v, sigma, wi, wo, wp)
        rot = np.zeros((n_act + 2 * m_lanes,) * 2)
        rot[:n_act, :n_act] = v
        rot[n_act:n_act + m_lanes, n_act:n_act + m_lanes] = u_full
        rot[n_act + m_lanes:, n_act + m_lanes:] = u_full
        tilde = rot.T @ big @ rot
        perm = [j for i in range(n_act) for j in (i, n_act + i, n_act + m_lanes + i)]
        perm += [j for i in range(n_act, m_lanes) for j in (n_act + i, n_act + m_lanes + i)]
        expected = np.zeros_like(tilde)
        modes = closed_loop_from_responses(dyn, k_modes, sigma, wi, wo, wp)
        for i in range(n_act):
            expected[3 * i:3 * i + 3, 3 * i:3 * i + 3] = modes[i]
        for j in range(m_lanes - n_act):  # padded output directions: sigma = 0, k = 0
            base = 3 * n_act + 2 * j
            expected[base + 1, base:base + 2] = [wp, -wp]
        np.testing.assert_allclose(tilde[np.ix_(perm, perm)], expected, rtol=0,
                                   atol=1e-10 * np.abs(expected).max())


def test_multivariable_mu_is_the_largest_mode_mu():
    """Check mu of F_l(G, K) (performance on range(U)) equals max_i mu(M_i), eq. (27)."""
    rng = np.random.default_rng(4)
    p_cd = rng.standard_normal((12, 5))
    u_full, sigma, vt = np.linalg.svd(p_cd)
    u, v = u_full[:, :5], vt.T
    params = imc_parameters('pi', LAMBDA_PAPER, THETA, TAU)
    w = Weights()
    omega = 2.95e-3  # near the peak of the paper's mu curve
    s = 1j * omega
    dyn = np.exp(-THETA * s) / (TAU * s + 1)
    wi, wo, wp = (x[()] for x in w.evaluate(np.array(s)))
    k_modes = controller_response(params, np.array([omega]), sigma)[:, 0]
    big = _mimo_closed_loop(dyn * p_cd, k_modes, u, v, sigma, wi, wo, wp, project=True)
    modes = closed_loop_from_responses(dyn, k_modes, sigma, wi, wo, wp)
    bound = mu_upper_bound(modes)
    worst = int(np.argmax(bound.mu))
    # Upper bound: D = diag(V diag(d1) V^T, U diag(d2) U^T, I) commutes with
    # diag(delta_I I, delta_O I, Delta_P full) and sigma_max(D M D^-1) = max_i mu_i.
    d1 = v @ np.diag(bound.d_scales[:, 0]) @ v.T
    d2 = u_full @ np.diag(np.r_[bound.d_scales[:, 1], np.ones(7)]) @ u_full.T
    dd = np.block([[d1, np.zeros((5, 24))], [np.zeros((12, 5)), d2, np.zeros((12, 12))],
                   [np.zeros((12, 17)), np.eye(12)]])
    upper = np.linalg.norm(dd @ big @ np.linalg.inv(dd), 2)
    # Lower bound: the worst mode's aligned phases Q_i = diag(v_j / u_j) of its optimally
    # scaled top singular pair, as Q = diag(q1 I, q2 I, q3 I) (a unitary of the structure).
    d = bound.d_scales[worst]
    left, _, right_h = np.linalg.svd(d[:, None] * modes[worst] / d[None, :])
    phases = np.conj(right_h[0]) / left[:, 0]
    phases /= np.abs(phases)
    q = np.r_[np.full(5, phases[0]), np.full(12, phases[1]), np.full(12, phases[2])]
    lower = np.max(np.abs(np.linalg.eigvals(q[:, None] * big)))
    assert upper == pytest.approx(bound.mu.max(), rel=1e-9)
    assert lower == pytest.approx(bound.mu.max(), rel=1e-9)


@pytest.mark.parametrize('failure', ['non-finite step', 'ascent direction', 'no decrease'])
def test_failed_newton_step_is_flagged_not_converged(monkeypatch, failure):
    """
    A Newton step that fails is flagged (field + warning) and finished by the golden section.

    Forced three ways: the step made NaN; the step reversed (an ascent direction); the gradient
    reversed, so the step looks like descent but the line search finds no decrease far above
    round-off. Reference: the Nelder-Mead oracle, since the golden-section finish must still
    reach mu; and the unforced run flags nothing.
    """
    rng = np.random.default_rng(11)
    m = rng.standard_normal((5, 3, 3)) + 1j * rng.standard_normal((5, 3, 3))
    clean = mu_upper_bound(m)
    assert not np.any(clean.newton_failed)
    direction, objective = mu_module._newton_direction, mu_module._objective

    def broken_direction(grad, hess):
        step = direction(grad, hess)
        return np.full_like(step, np.nan) if failure == 'non-finite step' else -step

    def broken_objective(x, a1, a2, c3, frobenius):
        f, grad, hess = objective(x, a1, a2, c3, frobenius)
        return f, (grad if frobenius else -grad), hess

    if failure == 'no decrease':
        monkeypatch.setattr(mu_module, '_objective', broken_objective)
    else:
        monkeypatch.setattr(mu_module, '_newton_direction', broken_direction)
    with pytest.warns(RuntimeWarning, match='Newton step on the D-scales failed at 5 of 5'):
        forced = mu_upper_bound(m)
    assert np.all(forced.newton_failed) and np.all(forced.refined)
    oracle = np.array([_nelder_mead_mu(mj) for mj in m])
    np.testing.assert_allclose(forced.mu, oracle, rtol=1e-6)
