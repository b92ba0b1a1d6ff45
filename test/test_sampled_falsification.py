"""
The sampled robust-stability verdicts falsified in the time domain (issue 11, item 3b).

For a lambda whose sampled robust-stability mu exceeds 1, the worst-case perturbation at the peak
frequency (the smallest diag(delta_I, delta_O) with det(I - M Delta) = 0, found here by a direct
root search on the determinant, not by the mu code) is realized as stable first-order all-pass
filters of H-infinity norm 1 with that phase at that frequency, put into the plant simulator
(``scalar_dynamic``, discretized exactly with the plant), and the loop must diverge. For a lambda
with mu < 1, 50 random admissible all-pass perturbations must all leave the loop stable.
"""

from cd_control.svd.controller import SvdController
from cd_core.metrics import two_sigma
from cd_core.model import load_model
from cd_core.weights import Weights
from cd_design.sampled import sampled_closed_loop, SampledPlant
from cd_design.sampled_tuning import (imc_discrete_controller, robust_stability_peak,
                                      sampled_fastest_robust_lambda)
from cd_design.siso import imc_mode_bank, imc_parameters
from cd_design.svd import plant_svd
from cd_design.tuning import robust_stability_peak as continuous_rs_peak
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest
from scipy.optimize import brentq

T_S, EPSILON = 20.0, 0.12


@pytest.fixture(scope='module')
def paper():
    """Return the paper machine, its SVD and its sampled mode plant."""
    model = load_model('paper_machine')
    plant = SampledPlant(model.theta_s, model.tau_s, T_S)
    return model, plant_svd(model.interaction_matrix()), plant


def smallest_destabilizing(m: np.ndarray):
    """
    Return (r, delta_1, delta_2): the smallest common |delta| with det(I - M diag(delta)) = 0.

    For each phase of delta_1 the determinant is linear in delta_2, so delta_2 follows in closed
    form and |delta_2| = |delta_1| = r is a scalar root; the least r over a fine phase grid.
    """
    m11, m12, m21, m22 = m[0, 0], m[0, 1], m[1, 0], m[1, 1]
    det = m11 * m22 - m12 * m21
    best = (np.inf, 0j, 0j)
    for phase in np.linspace(-np.pi, np.pi, 4001):
        def delta_2(r: float) -> complex:
            d1 = r * np.exp(1j * phase)
            return (1.0 - m11 * d1) / (m22 - det * d1)

        def gap(log_r: float) -> float:
            return float(np.log(abs(delta_2(np.exp(log_r)))) - log_r)

        if gap(-10.0) * gap(10.0) > 0:
            continue
        r = float(np.exp(brentq(gap, -10.0, 10.0, xtol=1e-12)))
        if r < best[0]:
            best = (r, r * np.exp(1j * phase), delta_2(r))
    return best


def all_pass(value: complex, omega_rad_s: float, gain: float = 1.0) -> dict:
    """Return {num, den} of a stable first-order all-pass of gain ``gain`` and value's phase."""
    phase = float(np.angle(value))
    if phase <= 0.0:  # (a - s) / (a + s): phase -2 atan(omega / a) in (-pi, 0]
        a = omega_rad_s / np.tan(-phase / 2.0) if phase < 0.0 else 1e9
        return {'num': [-gain, gain * a], 'den': [1.0, a]}
    a = omega_rad_s / np.tan((np.pi - phase) / 2.0)  # -(a - s) / (a + s)
    return {'num': [gain, -gain * a], 'den': [1.0, a]}


def two_sigma_run(paper, lambda_s, deltas, steps):
    """Run the closed loop of the IMC-PI design at ``lambda_s`` on the perturbed plant; 2-sigma."""
    model, svd, _ = paper
    controlled = svd.controlled(EPSILON)
    bank = imc_mode_bank(imc_parameters('pi', lambda_s, model.theta_s, model.tau_s),
                         svd.sigma, controlled, T_S)
    controller = SvdController(svd.u, svd.v, bank, controlled)
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, uncertainty='scalar_dynamic',
                                                uncertainty_params=deltas))
    controller.start(sim.actuator_positions)
    out = np.empty(steps)
    for k in range(steps):
        profile = sim.profile()
        out[k] = two_sigma(profile)
        sim.step(controller.update(profile).setpoints)
    return out


def test_worst_case_perturbation_destabilizes_lambda_218(paper):
    """
    At lambda = 218.5 s: continuous RS mu 0.987 (< 1), sampled 1.05; the sampled verdict holds.

    The worst-case Delta of norm 1 makes the loop diverge: 2-sigma grows tenfold from 4 h to 8 h.
    """
    model, _, plant = paper
    weights = Weights()
    assert continuous_rs_peak(218.5, model.theta_s, model.tau_s, weights) < 1.0
    controller = imc_discrete_controller('pi', 218.5, model.theta_s, model.tau_s, T_S)
    peak = robust_stability_peak(plant, controller, weights)
    assert peak.value > 1.0
    m = sampled_closed_loop(plant, controller, weights, np.array([peak.omega_rad_s]))[0]
    radius, delta_i, delta_o = smallest_destabilizing(m[:2, :2])
    assert 1.0 / radius == pytest.approx(peak.value, rel=1e-6)  # the lower bound meets mu
    deltas = {'input': all_pass(delta_i, peak.omega_rad_s),
              'output': all_pass(delta_o, peak.omega_rad_s)}
    sigmas = two_sigma_run(paper, 218.5, deltas, 1441)
    assert sigmas[1440] > 10.0 * sigmas[720] and sigmas[1440] > sigmas[0]


def test_random_admissible_perturbations_leave_lambda_600_stable(paper):
    """At lambda = 600 s (sampled RS mu 0.35): 50 random all-pass Delta, norm <= 1, all stable."""
    model, _, plant = paper
    controller = imc_discrete_controller('pi', 600.0, model.theta_s, model.tau_s, T_S)
    assert robust_stability_peak(plant, controller, Weights()).value < 1.0
    rng = np.random.default_rng(2026)

    def random_all_pass() -> dict:
        gain = rng.uniform(0.2, 1.0)
        sign = rng.choice([-1.0, 1.0])
        a = 10.0 ** rng.uniform(-4.0, 0.0)  # the pole, rad/s: 1e-4 .. 1 (Nyquist 0.157)
        return {'num': [-sign * gain, sign * gain * a], 'den': [1.0, a]}

    for _ in range(50):
        sigmas = two_sigma_run(paper, 600.0, {'input': random_all_pass(),
                                              'output': random_all_pass()}, 721)
        assert sigmas[-1] < 0.1 * sigmas[0]
        assert sigmas[-180:].max() <= 1.001 * sigmas[-360:-180].max()  # the last hour settles


def test_fastest_robust_lambda_is_where_the_determinant_meets_norm_one(paper):
    """At the sampled fastest robust lambda the smallest destabilizing Delta has norm 1."""
    model, _, plant = paper
    weights = Weights()
    fastest = sampled_fastest_robust_lambda(model.theta_s, model.tau_s, T_S, weights)
    controller = imc_discrete_controller('pi', fastest, model.theta_s, model.tau_s, T_S)
    omega = robust_stability_peak(plant, controller, weights).omega_rad_s
    m = sampled_closed_loop(plant, controller, weights, np.array([omega]))[0]
    assert smallest_destabilizing(m[:2, :2])[0] == pytest.approx(1.0, rel=1e-6)
