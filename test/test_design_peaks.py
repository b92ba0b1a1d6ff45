"""
The vectorized mu peaks: pruned grid maxima, batched refinement, the frequency-response evaluator.

References: the full curve of :func:`cd_design.mu.mu_upper_bound` (the pruned maximum must be
exactly its maximum), a Nelder-Mead search over the D-scales and the lower bound of
:mod:`cd_design.mu_lower` (the upper bound must hold and meet them), numpy's SVD of the scaled
matrix (the reported D must attain the reported bound), a dense 20,000-point scan (the refined
peaks), and a plain per-point linear solve (the Schur evaluator).
"""

from cd_core.lti import Lti, ss_response
from cd_core.weights import Weights
from cd_design.frequency_grid import mu_peaks, plant_frequency_grid, refined_peaks
from cd_design.mu import curve_start, grid_maximum, mu_upper_bound, robust_stability_mu
from cd_design.mu_lower import mu_lower_bound
from cd_design.sampled import sampled_closed_loop, SampledPlant, spectral_radii, spectral_radius
from cd_design.sampled_tuning import imc_discrete_controller, sampled_loops, sampled_rs_peak
from cd_design.tuning import imc_closed_loop, imc_closed_loops
import numpy as np
import pytest
from scipy.optimize import minimize

THETA_S, TAU_S, T_S = 120.0, 31.98, 20.0  # seed eq. (40); the paper machine's scanner
WEIGHTS = Weights()
PLANT = SampledPlant(THETA_S, TAU_S, T_S)
#: The sampled and the continuous lambda* of the paper machine (issue 23), seconds.
LAMBDA_SAMPLED_S, LAMBDA_CONTINUOUS_S = 515.3, 495.9


def sampled_m(lambda_s, omega):
    """Return the sampled loop's M (N, 3, 3) of the IMC-PI controller at ``lambda_s``."""
    ctrl = imc_discrete_controller('pi', lambda_s, THETA_S, TAU_S, T_S)
    return sampled_closed_loop(PLANT, ctrl, WEIGHTS, omega)


def nelder_mead_mu(m):
    """Brute-force oracle: min over log d of sigma_max(D M D^-1), from three starts."""
    def cost(x):
        d = np.exp(np.append(x, 0.0))
        return np.linalg.norm(d[:, None] * m / d[None, :], 2)

    return min(minimize(cost, x0, method='Nelder-Mead',
                        options={'xatol': 1e-10, 'fatol': 1e-14, 'maxiter': 8000}).fun
               for x0 in (np.zeros(2), np.full(2, -3.0), np.full(2, 3.0)))


@pytest.mark.parametrize('analysis', ['sampled', 'continuous'])
def test_pruned_grid_maximum_is_the_full_curves(analysis):
    """The pruned maximum and its index equal the full curve's, from a cold and a warm start."""
    if analysis == 'sampled':
        omega = plant_frequency_grid(THETA_S, TAU_S, T_S)
        m, neighbour = sampled_m(LAMBDA_SAMPLED_S, omega), sampled_m(700.0, omega)
    else:
        omega = plant_frequency_grid(THETA_S, TAU_S)
        m = imc_closed_loop(LAMBDA_CONTINUOUS_S, THETA_S, TAU_S, WEIGHTS, 'pi', omega)
        neighbour = imc_closed_loop(700.0, THETA_S, TAU_S, WEIGHTS, 'pi', omega)
    full = mu_upper_bound(m).mu
    warm = np.log(mu_upper_bound(neighbour).d_scales[:, :2])  # a neighbouring lambda's D
    for start in (curve_start(m), warm):
        values, log_d, _ = grid_maximum(m[None], start[None])
        values, log_d = values[0], log_d[0]
        done = np.isfinite(values)
        assert np.argmax(values) == np.argmax(full)
        assert values.max() == pytest.approx(full.max(), rel=1e-12)  # Newton to ~1e-13
        np.testing.assert_allclose(values[done], full[done], rtol=1e-11)
        assert np.all(full[~done] < full.max())
        assert done.sum() < omega.size / 4  # the point of pruning: few points iterated
        assert log_d.shape == (omega.size, 2)


def test_upper_bound_holds_and_meets_the_lower_bound_on_the_sampled_grid():
    """
    On the sampled loop at lambda* the bound is attained by its D, above every lower bound.

    25 frequencies across the band and around the peak (2.76e-3 rad/s): the bound equals
    sigma_max(D M D^-1) of its own D (numpy SVD, so it is an upper bound of mu, eq. 10), is
    within 1e-7 of a Nelder-Mead search (it is the minimum over D) and within 1e-6 of the lower
    bound max rho(Q M), which never exceeds mu: mu is certified between them.
    """
    omega = np.sort(np.concatenate([np.logspace(-5, np.log10(0.999 * np.pi / T_S), 17),
                                    np.linspace(2.5e-3, 3.0e-3, 8)]))
    m = sampled_m(LAMBDA_SAMPLED_S, omega)
    bound = mu_upper_bound(m, curve_start(m))
    d = bound.d_scales
    attained = np.linalg.svd(d[:, :, None] * m / d[:, None, :], compute_uv=False)[:, 0]
    np.testing.assert_allclose(bound.mu, attained, rtol=1e-13)
    np.testing.assert_allclose(bound.mu, [nelder_mead_mu(mj) for mj in m], rtol=1e-7)
    lower = mu_lower_bound(m, d)
    assert np.all(lower <= bound.mu * (1 + 1e-12))
    np.testing.assert_allclose(lower, bound.mu, rtol=1e-6)


def test_batched_refinement_equals_one_curve_at_a_time():
    """refined_peaks of three curves at once gives each curve refined alone."""
    omega = plant_frequency_grid(THETA_S, TAU_S)
    lambdas = [300.0, 495.9, 2000.0]
    loops = imc_closed_loops(lambdas, THETA_S, TAU_S, WEIGHTS, 'pi')

    def rs_at(w):
        return robust_stability_mu(loops(w))

    together = refined_peaks(rs_at(np.broadcast_to(omega, (3, omega.size))), omega, rs_at)
    for k, lam in enumerate(lambdas):
        one = imc_closed_loops([lam], THETA_S, TAU_S, WEIGHTS, 'pi')

        def at(w, one=one):
            return robust_stability_mu(one(w))

        alone = refined_peaks(at(omega[None]), omega, at)[0]
        assert together[k].value == pytest.approx(alone.value, rel=1e-14)
        assert together[k].omega_rad_s == pytest.approx(alone.omega_rad_s, rel=1e-12)
    rp, log_d = mu_peaks(loops, omega, 3)
    assert log_d.shape == (3, omega.size, 2)
    for k, lam in enumerate(lambdas):
        dense = np.logspace(np.log10(omega[0]), np.log10(omega[-1]), 20000)
        scan = mu_upper_bound(imc_closed_loop(lam, THETA_S, TAU_S, WEIGHTS, 'pi', dense)).mu
        # The refined peak may only exceed a dense scan, by that scan's resolution.
        assert scan.max() <= rp[k].value * (1 + 1e-9)
        assert rp[k].value == pytest.approx(scan.max(), rel=1e-6)


def test_live_gate_peak_against_a_dense_scan():
    """The live gate's sampled RS peak (240 s) is a dense scan's maximum, never below it."""
    ctrl = imc_discrete_controller('pi', 240.0, THETA_S, TAU_S, T_S)
    dense = np.logspace(np.log10(1e-3 / (THETA_S + TAU_S + T_S)),
                        np.log10(0.9999 * np.pi / T_S), 20000)
    scan = robust_stability_mu(sampled_loops(PLANT, [ctrl], WEIGHTS)(dense[None]))[0]
    gate = sampled_rs_peak(240.0, THETA_S, TAU_S, T_S, WEIGHTS)
    assert scan.max() <= gate * (1 + 1e-9)
    assert gate == pytest.approx(scan.max(), rel=1e-6)


@pytest.mark.parametrize('kind', ['dense', 'defective', 'diagonal'])
def test_schur_frequency_response_equals_a_plain_solve(kind):
    """ss_response equals C (x I - A)^-1 B + D by one linear solve per point."""
    rng = np.random.default_rng(5)
    n = 4
    a = {'dense': rng.standard_normal((n, n)),
         'defective': np.eye(n) * 0.7 + np.eye(n, k=1),  # one Jordan block
         'diagonal': np.diag(rng.uniform(-0.9, 0.9, n))}[kind]
    b, c, d = rng.standard_normal((n, 2)), rng.standard_normal((3, n)), rng.standard_normal((3, 2))
    x = np.exp(1j * np.linspace(0.01, 3.1, 50)) * 1.3
    plain = np.array([c @ np.linalg.solve(xi * np.eye(n) - a, b) + d for xi in x])
    np.testing.assert_allclose(ss_response(a, b, c, d, x), plain, rtol=1e-11, atol=1e-13)
    system = Lti(a, b, c, d, 20.0)
    np.testing.assert_allclose(system.response(np.angle(x) / 20.0),
                               [c @ np.linalg.solve(np.exp(1j * np.angle(xi)) * np.eye(n) - a, b)
                                + d for xi in x], rtol=1e-11, atol=1e-13)


def test_spectral_radii_equal_one_at_a_time():
    """The batched radii (shared and distinct controllers) equal spectral_radius of each."""
    ctrls = [imc_discrete_controller(form, lam, THETA_S, TAU_S, T_S)
             for form, lam in (('pi', 100.0), ('pi', 515.3), ('pid', 367.5), ('pi', 100.0))]
    expected = [spectral_radius(PLANT, c) for c in ctrls]
    np.testing.assert_allclose(spectral_radii(PLANT, ctrls), expected, rtol=1e-14)
