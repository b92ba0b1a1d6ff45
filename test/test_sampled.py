"""
The sampled-loop analysis (issue 11): ZOH pieces, closed-loop poles, mu up to Nyquist, the limits.

Reference values come from independent computations (scipy's cont2discrete, the characteristic
polynomial, the continuous analysis as T -> 0, closed-loop simulations of the plant simulator)
or from the issue's own figures where cited.
"""

from cd_control.svd.controller import SvdController
from cd_core.lti import Lti
from cd_core.metrics import two_sigma
from cd_core.model import load_model
from cd_core.weights import Weights
from cd_design.mu import mu_upper_bound
from cd_design.sampled import (closed_loop_poles, sampled_closed_loop, SampledPlant, siso_response,
                               zoh)
from cd_design.sampled_tuning import (analyse_sampled_loop, imc_discrete_controller,
                                      sampled_fastest_robust_lambda, sampled_mu_optimal_lambda,
                                      sampled_nominal_lambda_limit, sampled_rs_peak)
from cd_design.siso import imc_mode_bank, imc_parameters
from cd_design.svd import plant_svd
from cd_design.tuning import imc_peaks, nominal_lambda_limit, robust_stability_peak
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest
from scipy import signal

T_S, THETA_S, TAU_S = 20.0, 120.0, 31.98  # the paper machine (seed section 5.1)
WEIGHTS = Weights()


@pytest.mark.parametrize('num, den', [([1.0], [TAU_S, 1.0]),
                                      ([60.0, 0.1], [60.0 * TAU_S, 60.0 + TAU_S, 1.0]),
                                      ([3.0, 2.0, 1.0], [4.0, 5.0, 1.0])])
def test_zoh_matches_scipy(num, den):
    """Our ZOH equals scipy.signal.cont2discrete's up to Nyquist (1e-9)."""
    omega = np.linspace(1e-4, 0.999 * np.pi / T_S, 300)
    z = np.exp(1j * omega * T_S)
    n_d, d_d, _ = signal.cont2discrete((num, den), T_S, method='zoh')
    expected = np.polyval(np.ravel(n_d), z) / np.polyval(np.ravel(d_d), z)
    assert siso_response(zoh(num, den, T_S), omega) == pytest.approx(expected, rel=1e-9,
                                                                     abs=1e-12)


def test_continuous_controller_is_refused():
    """The sampled loop takes the discrete controller the node runs, never a continuous one."""
    continuous = Lti([[0.0]], [[1.0]], [[0.002]], [[0.06]])  # an IMC-PI k(s), dt = 0
    plant = SampledPlant(THETA_S, TAU_S, T_S)
    with pytest.raises(ValueError, match='continuous'):
        closed_loop_poles(plant, continuous)
    with pytest.raises(ValueError, match='continuous'):
        sampled_closed_loop(plant, continuous, WEIGHTS, np.array([1e-3]))


def test_dead_time_in_whole_samples_and_a_fraction():
    """120 s is 6 samples of 20 s; of 7 s it is 17 samples and 1/7 (the modified z-transform)."""
    assert SampledPlant(THETA_S, TAU_S, T_S).delay_samples == 6
    plant = SampledPlant(THETA_S, TAU_S, 7.0)
    assert plant.delay_samples == 17 and plant.fraction == pytest.approx(1.0 / 7.0, rel=1e-9)
    with pytest.raises(ValueError, match='more than'):
        SampledPlant(1e6, TAU_S, 1.0)


@pytest.mark.parametrize('form, lambda_s', [('pi', 100.0), ('pi', 495.9), ('pid', 367.5)])
def test_poles_equal_the_characteristic_polynomial(form, lambda_s):
    """State-space poles = roots of den_k den_p z^N + num_k num_p (independent assembly)."""
    plant = SampledPlant(THETA_S, TAU_S, T_S)
    ctrl = imc_discrete_controller(form, lambda_s, THETA_S, TAU_S, T_S)
    n_k, d_k = signal.ss2tf(ctrl.a, ctrl.b, ctrl.c, ctrl.d)
    n_p, d_p, _ = signal.cont2discrete(([1.0], [TAU_S, 1.0]), T_S, method='zoh')
    shift = np.zeros(plant.delay_samples + 1)
    shift[0] = 1.0
    char = np.polyadd(np.polymul(np.polymul(d_k, np.ravel(d_p)), shift),
                      np.polymul(np.ravel(n_k), np.ravel(n_p)))
    expected = np.sort_complex(np.roots(np.trim_zeros(char, 'f')))
    got = np.sort_complex(closed_loop_poles(plant, ctrl))
    got = got[np.abs(got) > 1e-12] if got.size > expected.size else got
    assert got == pytest.approx(expected, abs=1e-7)


def test_sampled_analysis_tends_to_the_continuous_one():
    """As T -> 0 the sampled mu tends to the paper's continuous mu (lambda 495.9 s: 1.0272)."""
    continuous_rp = imc_peaks(495.9, THETA_S, TAU_S, WEIGHTS)[0].value  # refined, as sampled
    continuous_rs = robust_stability_peak(495.9, THETA_S, TAU_S, WEIGHTS)
    fine = analyse_sampled_loop(SampledPlant(THETA_S, TAU_S, 0.5),
                                imc_discrete_controller('pi', 495.9, THETA_S, TAU_S, 0.5),
                                WEIGHTS)
    assert fine.rp.value == pytest.approx(continuous_rp, rel=2e-3)
    assert fine.rs.value == pytest.approx(continuous_rs, rel=2e-3)
    assert not (fine.rp.at_grid_end or fine.rs.at_grid_end)


def test_paper_machine_sampled_robustness():
    """
    T = 20 s: RP mu at the paper's lambda* is about 1.08 (issue 11), not the continuous 1.027.

    And lambda = 218.5 s, robustly stable for the continuous analysis (0.987), is not for the
    sampled loop (issue 11: about 1.06), while 600 s is.
    """
    analysis = analyse_sampled_loop(SampledPlant(THETA_S, TAU_S, T_S),
                                    imc_discrete_controller('pi', 495.9, THETA_S, TAU_S, T_S),
                                    WEIGHTS)
    assert analysis.nominally_stable
    assert analysis.rp.value == pytest.approx(1.08, rel=1e-2)
    assert robust_stability_peak(218.5, THETA_S, TAU_S, WEIGHTS) < 1.0
    assert sampled_rs_peak(218.5, THETA_S, TAU_S, T_S, WEIGHTS) > 1.0
    assert sampled_rs_peak(600.0, THETA_S, TAU_S, T_S, WEIGHTS) < 1.0
    assert 218.5 < sampled_fastest_robust_lambda(THETA_S, TAU_S, T_S, WEIGHTS) < 600.0


@pytest.fixture(scope='module')
def paper():
    """Return the paper machine and its SVD."""
    model = load_model('paper_machine')
    return model, plant_svd(model.interaction_matrix())


def streak_two_sigma(paper, lambda_s, steps):
    """Run the nominal simulator closed loop with all modes at ``lambda_s``; 2-sigma per sample."""
    model, svd = paper
    controlled = svd.controlled(0.12)
    bank = imc_mode_bank(imc_parameters('pi', lambda_s, model.theta_s, model.tau_s),
                         svd.sigma, controlled, T_S)
    controller = SvdController(svd.u, svd.v, bank, controlled)
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S))
    controller.start(sim.actuator_positions)
    out = []
    for _ in range(steps):
        profile = sim.profile()
        out.append(two_sigma(profile))
        sim.step(controller.update(profile).setpoints)
    return np.array(out)


def test_nominal_limit_falsified_in_the_time_domain(paper):
    """
    5 % below the sampled limit the nominal loop diverges; 5 % above it converges (item 3a).

    The continuous limit 2 theta / pi = 76.4 s is not the sampled one: lambda = 80 s diverges.
    """
    limit = sampled_nominal_lambda_limit(THETA_S, TAU_S, T_S)
    assert limit > nominal_lambda_limit(THETA_S, TAU_S) * 1.05
    assert 80.0 < limit
    steps = 720  # 4 h
    below = streak_two_sigma(paper, 0.95 * limit, steps)
    above = streak_two_sigma(paper, 1.05 * limit, steps)
    at_80 = streak_two_sigma(paper, 80.0, steps)
    assert below[-1] > 10 * below[0] and at_80[-1] > 10 * at_80[0]
    assert above[-1] < 0.2 * above[0]


@pytest.mark.parametrize('theta_s, tau_s, sample_time_s, tau_p_s', [
    (1.0, 0.5, 0.5, 2.5),              # a fast coating line: theta 1 s, T 0.5 s
    (7200.0, 1800.0, 600.0, 18000.0)])  # a slow process: theta 2 h
def test_grid_follows_the_plant(theta_s, tau_s, sample_time_s, tau_p_s):
    """
    The grid scales with theta, tau and pi / T: the refined peak is interior and is the true one.

    Reference: the same M on a dense 20,000-point grid over the same band (the refined peak may
    only exceed it, by the resolution of that grid).
    """
    weights = Weights(tau_p_s=tau_p_s)
    choice = sampled_mu_optimal_lambda(theta_s, tau_s, sample_time_s, weights)
    assert not choice.at_bound and not choice.analysis.rp.at_grid_end
    omega = choice.analysis.omega_rad_s
    assert omega[-1] == pytest.approx(0.9999 * np.pi / sample_time_s, rel=1e-12)
    plant = SampledPlant(theta_s, tau_s, sample_time_s)
    ctrl = imc_discrete_controller('pi', choice.lambda_s, theta_s, tau_s, sample_time_s)
    dense = np.logspace(np.log10(omega[0]), np.log10(omega[-1]), 20000)
    dense_peak = mu_upper_bound(sampled_closed_loop(plant, ctrl, weights, dense)).mu.max()
    assert dense_peak <= choice.analysis.rp.value * (1 + 1e-7)
    assert choice.analysis.rp.value == pytest.approx(dense_peak, rel=1e-5)
