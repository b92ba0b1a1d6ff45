"""
The exact sampled-data robustness bound for LTI perturbations, checked independently.

Reference values: issue 23's independent analysis of the paper machine (T = 20 s, theta 120 s,
tau 31.98 s, the paper's weights): the fastest robustly stable lambda for LTI Delta is
230.6-231.0 s, sampled mu at the mu-optimal lambda about 1.075. The bound at one frequency is
recomputed here by a brute force (bisection in r, a grid of directions, the support of each
alias's set by a dense grid of its phase), the worst perturbation is simulated by a loop written
here (the perturbed plant discretized by ``scipy.signal.cont2discrete``).
"""

from cd_core.model import load_model
from cd_core.weights import Weights
from cd_design.design import compute_design, robust_stability_mu_peak
from cd_design.harmonic import harmonic_peaks
from cd_design.harmonic_worst import perturbed_radius, worst_perturbation
from cd_design.sampled import SampledPlant
from cd_design.sampled_tuning import imc_discrete_controller, robust_stability_peak
import numpy as np
import pytest
from scipy import signal

THETA, TAU, T_S = 120.0, 31.98, 20.0


@pytest.fixture(scope='session')
def paper_design():
    """Return the paper machine's default IMC-PI design (lambda auto, T = 20 s)."""
    return compute_design(load_model('paper_machine'), {'sample_time': T_S})


def test_live_gate_refuses_229_and_accepts_240():
    """The gate's bound is 1 between 229 s and 240 s (the exact limit: 230.6-231.0 s)."""
    weights = Weights()
    assert robust_stability_mu_peak(229.0, THETA, TAU, weights, 'pi', sample_time_s=T_S) > 1.0
    assert robust_stability_mu_peak(240.0, THETA, TAU, weights, 'pi', sample_time_s=T_S) < 1.0
    # The constant-hold analysis accepted 229 s: the exact bound is the stricter one.
    plant = SampledPlant(THETA, TAU, T_S)
    hold = robust_stability_peak(plant, imc_discrete_controller('pi', 229.0, THETA, TAU, T_S),
                                 weights)
    assert hold.value < 1.0


def test_design_reports_the_exact_limit_and_mu(paper_design):
    """lambda_rs_limit_s in the independent band; mu at lambda* 1.075 (issue 23, 3 digits)."""
    sampled = paper_design.sampled
    assert 230.6 - 0.1 < sampled.lambda_rs_limit_s < 231.0 + 0.1
    assert sampled.mu_peak == pytest.approx(1.075, abs=1e-3)
    assert paper_design.lambda_s == sampled.lambda_star_s
    assert sampled.bound == 'exact_lti_upper'
    # The constant-hold analysis is a lower bound of the same mu, reported beside it.
    assert sampled.constant_hold_mu_peak < sampled.mu_peak
    assert sampled.mu_gap == pytest.approx(sampled.mu_peak - sampled.constant_hold_mu_peak)
    assert sampled.constant_hold_lambda_rs_limit_s < sampled.lambda_rs_limit_s
    assert paper_design.summary().to_dict()['sampled']['bound'] == 'exact_lti_upper'


def _brute_force_mu(lambda_s: float, omega: float, aliases: int = 40) -> float:
    """Return 1 / r of the convex-hull test at one frequency by bisection on a direction grid."""
    weights = Weights()
    controller = imc_discrete_controller('pi', lambda_s, THETA, TAU, T_S)
    z = np.exp(1j * omega * T_S)
    k = complex(controller.c[0, 0] * controller.b[0, 0] / (z - 1.0) + controller.d[0, 0])
    a = np.exp(-T_S / TAU)
    nominal = (1.0 - a) / (z - a) * z ** -round(THETA / T_S)  # ZOH of the lag, whole delay
    target = -(1.0 + k * nominal)
    s = 1j * (omega + np.arange(-aliases, aliases + 1) * 2.0 * np.pi / T_S)  # the aliases
    u = k * (1.0 - np.exp(-s * T_S)) / s * np.exp(-THETA * s) / (TAU * s + 1.0) / T_S
    w_i, w_o = np.abs(weights.w_i(s)), np.abs(weights.w_o(s))
    phases = np.exp(1j * np.linspace(-np.pi, np.pi, 256, endpoint=False))
    directions = np.angle(target) + np.linspace(-0.3, 0.3, 41)
    low, high = np.zeros(directions.size), np.full(directions.size, 4.0)
    for _ in range(32):
        r = 0.5 * (low + high)
        # Support of u_j ((1 + w_I d_I)(1 + w_O d_O) - 1): d_O's best phase in closed form.
        v = (u[None, :] * np.exp(-1j * directions)[:, None])[:, :, None]
        first = v * (1.0 + r[:, None, None] * w_i[None, :, None] * phases[None, None, :])
        support = (np.real(first) + r[:, None, None] * w_o[None, :, None] * np.abs(first)
                   - np.real(v)).max(axis=2).sum(axis=1)
        outside = np.real(np.exp(-1j * directions) * target) > support
        low, high = np.where(outside, r, low), np.where(outside, high, r)
    return float(1.0 / low.max())


def test_bound_holds_against_a_brute_force_at_the_peak():
    """
    At 229 s the bound (4 aliases and the tail bound) is at least the brute force of 40 aliases.

    And above it by less than 2e-3 (achieved 3.5e-4: the aliases beyond 40 and the tail
    bound's slack; 5x).
    """
    plant = SampledPlant(THETA, TAU, T_S)
    controller = imc_discrete_controller('pi', 229.0, THETA, TAU, T_S)
    value = harmonic_peaks(plant, [controller], Weights(), np.array([0.0086]), False)[0].value
    reference = _brute_force_mu(229.0, 0.0086)
    assert reference * (1.0 - 1e-6) <= value <= reference * (1.0 + 2e-3)


def _simulate(lambda_s: float, deltas: dict, steps: int = 20000) -> np.ndarray:
    """Return |y| of the sampled loop on the perturbed plant from an initial offset."""
    weights = Weights()
    num, den = np.array([1.0]), np.array([TAU, 1.0])
    for key, weight in (('input', weights.w_i), ('output', weights.w_o)):
        w_num, w_den = weight.num_den()
        d_den = np.polymul(w_den, deltas[key]['den'])
        num = np.polymul(num, np.polyadd(d_den, np.polymul(w_num, deltas[key]['num'])))
        den = np.polymul(den, d_den)
    a, b, c, _ = signal.tf2ss(num, den)
    ad, bd, cd, _, _ = signal.cont2discrete((a, b, c, np.zeros((1, 1))), T_S, method='zoh')
    gain = TAU / lambda_s  # IMC-PI, eq. (31): K_c = tau / lambda, tau_I = tau, step-invariant
    x, integral = np.zeros(ad.shape[0]), 0.0
    pending = [0.0] * round(THETA / T_S)
    x[-1] = 1.0
    out = np.empty(steps)
    for k in range(steps):
        y = float(cd[0] @ x)
        out[k] = abs(y)
        u = gain * (-y) + gain / TAU * integral
        integral += T_S * (-y)
        pending.append(u)
        x = ad @ x + bd[:, 0] * pending.pop(0)
    return out


def test_worst_perturbation_destabilizes_227_and_not_the_limit_plus_2_percent(paper_design):
    """
    A stable Delta of norm 0.9999 built at 227 s makes the loop diverge; at limit + 2 % not.

    The exact pole magnitudes (:func:`perturbed_radius`) and a loop simulated here agree.
    """
    plant = SampledPlant(THETA, TAU, T_S)
    weights = Weights()
    grid = np.geomspace(1e-4, 0.157, 400)
    above = 1.02 * paper_design.sampled.lambda_rs_limit_s
    for lambda_s, unstable in ((227.0, True), (above, False)):
        controller = imc_discrete_controller('pi', lambda_s, THETA, TAU, T_S)
        deltas, _ = worst_perturbation(plant, controller, weights, grid)
        for key in ('input', 'output'):  # stable and of norm 0.9999
            num, den = deltas[key]['num'], deltas[key]['den']
            assert np.all(np.real(np.roots(den)) < 0)
            w = np.geomspace(1e-6, 1e2, 20001)
            assert np.max(np.abs(np.polyval(num, 1j * w) / np.polyval(den, 1j * w))) < 1.0
        radius = perturbed_radius(plant, controller, weights, deltas)
        y = _simulate(lambda_s, deltas)
        growth = y[-1000:].max() / y[1000:2000].max()
        if unstable:
            assert radius > 1.0 and growth > 10.0
        else:
            assert radius < 1.0 and growth < 0.1
