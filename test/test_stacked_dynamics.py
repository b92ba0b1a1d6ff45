"""
The stacked loop of pairs that differ in dead time, built here from the true per-pair plant.

The coater (``coater_two_dead_times``: blade pairs 30 s, steam box 60 s, tau 40 s) is designed at
T = 15 s for p_0(s) = exp(-60 s) / (40 s + 1) with the blade's commands delayed 2 samples (and a
variant with moisture/blade at 45 s, whose coat-weight profiles wait a sample too). This file
builds, with numpy and scipy alone, the sampled closed loop the controller closes on the TRUE
plant: every pair (m, b) its own block G_mb, whole-sample dead time theta_mb / T and lag
discretized exactly by its hold, the controller K(z) = W_u^-1 V diag(k_i(z)) U^T W_y of the
design's matrices behind the beam delay line z^-k_b and the measurement delay line z^-k_m. A
whole-sample delay on one pair's path commutes with everything else on that path, so each path
carries its total delay k_b + theta_mb / T + k_m in one shift register.

The falsification puts the worst perturbation of :mod:`cd_design.harmonic_worst` into this loop
as a rank-one input and output perturbation of one mode of the compensated plant, in the scaled
coordinates: Delta_u = W_u^-1 v_i w_I delta_I v_i^T W_u at the input and
Delta_y = W_y^+ u_i w_O delta_O u_i^T W_y at the output (W_y^+: 1 / w_y on the sheet, 0 off it;
u_i is 0 off the sheet). They are continuous and act through the hold, so every path
(1 + Delta_y) E_m G E_b (1 + Delta_u) is discretized with its rational part in one piece:
lag, lag w_I delta_I, w_O delta_O lag and w_O delta_O lag w_I delta_I, each realized by factors
in cascade and held and sampled by one matrix exponential, each with its path's delay.
"""

import copy
from functools import lru_cache

from cd_core.model import model_from_dict, read_model_file
from cd_core.model_file import find_model_file
from cd_core.weights import Weights
from cd_design.harmonic_tuning import exact_fastest_robust_lambda
from cd_design.harmonic_worst import perturbed_radius, worst_perturbation
from cd_design.sampled import SampledPlant, spectral_radius
from cd_design.sampled_tuning import imc_discrete_controller
from cd_design.siso import imc_mode_bank, imc_parameters
from cd_design.stacked import stacked_design
import numpy as np
import pytest
from scipy import signal
from scipy.linalg import block_diag, expm

T_S, THETA_0, TAU = 15.0, 60.0, 40.0


#: Dead times that differ from the coater's file (s) and the delays they need, in samples of
#: 15 s, worked out by hand: the coater's blade pairs (30 s) wait 30 s on the blade; with
#: moisture/blade at 45 s, theta = x_m + y_b with x = (0, 15) s, y = (30, 45) s, so the blade
#: waits 15 s and coat weight 15 s (every pair then 60 s).
MACHINES = {'coater': ({}, [2.0, 0.0], [0.0, 0.0]),
            'coat_weight_later': ({('moisture', 'blade'): 45.0}, [1.0, 0.0], [1.0, 0.0])}


@lru_cache(maxsize=None)
def _designed(name):
    """Return a machine of :data:`MACHINES` and its IMC-PI design at T = 15 s (lambda auto)."""
    cfg = copy.deepcopy(read_model_file(find_model_file('coater_two_dead_times')))
    for pair in cfg['responses']:
        theta = MACHINES[name][0].get((pair['measurement'], pair['beam']))
        if theta is not None:
            pair['dynamics'] = {'theta_s': theta, 'tau_s': TAU}
    model = model_from_dict(cfg)
    design, _ = stacked_design(model, {'sample_time': T_S})
    return model, design


@pytest.fixture(params=sorted(MACHINES))
def machine(request):
    """Return (name, model, design) of each machine."""
    return (request.param, *_designed(request.param))


@pytest.fixture()
def coater():
    """Return the coater of the model file and its design."""
    return _designed('coater')


def _realize(num, den):
    """Return a continuous (A, B, C) of a strictly proper num(s) / den(s) (scipy)."""
    a, b, c, d = signal.tf2ss(num, den)
    assert np.all(np.abs(d) == 0.0)
    return np.atleast_2d(a), np.reshape(b, (-1, 1)), np.reshape(c, (1, -1))


def _cascade(factors):
    """Return (A, B, C) of SISO factors in series, the input entering the first (d = 0 last)."""
    a, b, c = factors[0]
    d_total = None
    for num, den in factors[1:]:  # proper factors after the strictly proper first one
        fa, fb, fc, fd = signal.tf2ss(num, den)
        fa, fb, fc = np.atleast_2d(fa), np.reshape(fb, (-1, 1)), np.reshape(fc, (1, -1))
        d_total = float(np.squeeze(fd))
        n1, n2 = a.shape[0], fa.shape[0]
        a = np.block([[a, np.zeros((n1, n2))], [fb @ c, fa]])
        b = np.vstack([b, np.zeros((n2, 1))])
        c = np.hstack([d_total * c, fc])
    return a, b, c


def _held(system):
    """Return the exact zero-order-hold discretization (Phi, Gamma, C) at T_S."""
    a, b, c = system
    n = a.shape[0]
    block = np.zeros((n + 1, n + 1))
    block[:n, :n], block[:n, n:] = a, b
    phi = expm(block * T_S)
    return phi[:n, :n], phi[:n, n:], c


def _branch(b_in, delay, siso, c_out):
    """
    Return (A, B, C) of u -> b_in u -> z^-delay -> w copies of the held siso -> c_out.

    ``b_in`` (w x n) picks the branch's w channels, ``c_out`` (m x w) maps them to the outputs.
    """
    w, n = b_in.shape
    phi, gamma, c = siso
    q = phi.shape[0]
    size = w * delay + w * q
    a_br, b_br = np.zeros((size, size)), np.zeros((size, n))
    x0 = w * delay
    bank_in = np.kron(np.eye(w), gamma)
    if delay:
        b_br[:w] = b_in
        for k in range(1, delay):  # the shift register, oldest sample last
            a_br[k * w:(k + 1) * w, (k - 1) * w:k * w] = np.eye(w)
        a_br[x0:, (delay - 1) * w:x0] = bank_in
    else:
        b_br[x0:] = bank_in @ b_in
    a_br[x0:, x0:] = np.kron(np.eye(w), phi)
    c_br = np.zeros((c_out.shape[0], size))
    c_br[:, x0:] = c_out @ np.kron(np.eye(w), c)
    return a_br, b_br, c_br


def _paths(model, design, beam_delay, measurement_delay):
    """Yield (rows, cols, G_mb, total delay in samples) of every acting pair of the true plant."""
    beams = [b.name for b in model.beams]
    measurements = [m.name for m in model.measurements]
    for pair in model.pairs:
        if not pair.active:
            continue
        b, m = beams.index(pair.beam), measurements.index(pair.measurement)
        own = pair.theta_s / T_S
        assert own == round(own) and pair.tau_s == TAU  # whole samples, the coater's lag
        yield (model.measurement_slices()[m], model.beam_slices()[b], pair.block,
               int(beam_delay[b] + round(own) + measurement_delay[m]))


def _plant(model, design, beam_delay, measurement_delay, mode=None, deltas=None):
    """
    Return (A, B, C) from the controller's output u_c (n) to its delayed measurement (m).

    With ``mode`` and ``deltas`` (:func:`worst_perturbation`) the compensated plant carries the
    rank-one perturbations of the module docstring in that mode's directions.
    """
    weights = design.weights
    w_u, w_y = design.extras['input_scale'], design.extras['output_scale']
    n, m = w_u.size, w_y.size
    lag = _realize([1.0], [TAU, 1.0])
    held_lag = _held(lag)
    branches = []
    for rows, cols, block, delay in _paths(model, design, beam_delay, measurement_delay):
        pick, out = np.zeros((block.shape[1], n)), np.zeros((m, block.shape[1]))
        pick[:, cols] = np.eye(block.shape[1])
        out[rows] = block
        branches.append(_branch(pick, delay, held_lag, out))
    if mode is not None:
        v, u = design.v[:, mode], design.u[:, mode]
        into = (v * w_u)[None, :]  # the scalar v^T W_u u_c the input perturbation acts on
        f_u = v / w_u  # W_u^-1 v: where it acts, actuator units
        h_y = u * w_y  # u^T W_y: what the output perturbation reads
        back = np.divide(u, w_y, out=np.zeros(m), where=w_y > 0)[:, None]  # W_y^+ u
        w_d = {key: (np.polymul(weight.num_den()[0], deltas[key]['num']),
                     np.polymul(weight.num_den()[1], deltas[key]['den']))
               for key, weight in (('input', weights.w_i), ('output', weights.w_o))}
        lag_i = _held(_cascade([lag, w_d['input']]))
        o_lag = _held(_cascade([lag, w_d['output']]))
        o_lag_i = _held(_cascade([lag, w_d['input'], w_d['output']]))
        for rows, cols, block, delay in _paths(model, design, beam_delay, measurement_delay):
            gain_in = np.zeros((m, 1))
            gain_in[rows, 0] = block @ f_u[cols]
            reads = np.zeros((1, n))
            reads[0, cols] = h_y[rows] @ block
            branches += [_branch(into, delay, lag_i, gain_in),
                         _branch(reads, delay, o_lag, back),
                         _branch(into, delay, o_lag_i, back * float(h_y @ gain_in[:, 0]))]
    a = block_diag(*[br[0] for br in branches])
    return a, np.vstack([br[1] for br in branches]), np.hstack([br[2] for br in branches])


def _closed_loop_radius(design, plant, bank):
    """Return max |pole| of u_c = W_u^-1 V k(z) U^T W_y (-y) on the plant (A, B, C)."""
    return float(np.max(np.abs(np.linalg.eigvals(_closed_loop(design, plant, bank)))))


def _closed_loop(design, plant, bank):
    """Return the state matrix of that loop (plant states first, then the controller's)."""
    a_p, b_p, c_p = plant
    w_u, w_y = design.extras['input_scale'], design.extras['output_scale']
    f = design.v / w_u[:, None]  # W_u^-1 V
    h = design.u.T * w_y[None, :]  # U^T W_y
    a_k = block_diag(*bank.a)
    b_k = block_diag(*[row[:, None] for row in bank.b])
    c_k = block_diag(*[row[None, :] for row in bank.c])
    d_k = np.diag(bank.d)
    top = np.hstack([a_p - b_p @ f @ d_k @ h @ c_p, b_p @ f @ c_k])
    bottom = np.hstack([-b_k @ h @ c_p, a_k])
    return np.vstack([top, bottom])


def _delays(design):
    return design.extras['beam_delay_samples'], design.extras['measurement_delay_samples']


def test_the_stacked_loop_on_the_true_plant_is_the_loop_of_p0_g(machine):
    """Its spectral radius is the design's; without the controller's delays it is not."""
    name, model, design = machine
    assert (design.theta_s, design.tau_s) == (THETA_0, TAU)
    np.testing.assert_array_equal(design.extras['beam_delay_samples'], MACHINES[name][1])
    np.testing.assert_array_equal(design.extras['measurement_delay_samples'], MACHINES[name][2])
    beam_delay, measurement_delay = _delays(design)
    radius = _closed_loop_radius(design, _plant(model, design, beam_delay, measurement_delay),
                                 design.modes)
    # An invariant: the loop decouples into the design's identical mode loops (and the open-loop
    # lag, exp(-T / tau) = 0.687). Error achieved 1e-14 (50 repeated mode poles): atol 1e-13.
    assert radius == pytest.approx(design.sampled.spectral_radius, rel=0, abs=1e-13)
    assert design.sampled.spectral_radius < 1.0
    # The same loop without the delay lines is another loop: the invariant can fail.
    bare = _closed_loop_radius(design, _plant(model, design, [0, 0], [0, 0]), design.modes)
    assert abs(bare - design.sampled.spectral_radius) > 1e-3


@pytest.mark.parametrize('mode', [0, -1])
def test_the_worst_perturbation_falsifies_the_exact_limit_in_the_stacked_loop(machine, mode):
    """
    2 % below lambda_rs the worst Delta in mode ``mode`` destabilizes; 2 % above it does not.

    lambda_rs is the design's exact robust-stability limit (bound ``exact_lti_upper``). The
    stacked loop holds the perturbed mode's own loop, whose radius is the SISO one of
    :func:`perturbed_radius`, beside the other modes' nominal loops and the open-loop lag
    (error achieved 1.4e-14: atol 1e-13).
    """
    _, model, design = machine
    assert design.sampled.bound == 'exact_lti_upper'
    limit = design.sampled.lambda_rs_limit_s
    weights = design.weights
    plant = SampledPlant(THETA_0, TAU, T_S)
    grid = np.geomspace(1e-4, np.pi / T_S, 400)
    beam_delay, measurement_delay = _delays(design)
    index = int(np.flatnonzero(design.controlled)[mode])
    for lambda_s, unstable in ((0.98 * limit, True), (1.02 * limit, False)):
        controller = imc_discrete_controller('pi', lambda_s, THETA_0, TAU, T_S)
        deltas, _ = worst_perturbation(plant, controller, weights, grid)
        bank = imc_mode_bank(imc_parameters('pi', lambda_s, THETA_0, TAU), design.sigma,
                             design.controlled, T_S)
        radius = _closed_loop_radius(
            design, _plant(model, design, beam_delay, measurement_delay, index, deltas), bank)
        # The perturbed mode's loop, the other modes' nominal loops, the open-loop lag.
        expected = max(perturbed_radius(plant, controller, weights, deltas),
                       spectral_radius(plant, controller), np.exp(-T_S / TAU))
        assert radius == pytest.approx(expected, rel=0, abs=1e-13)
        if unstable:
            assert radius > 1.0
        else:
            assert radius < 1.0


def _nominal_limit(theta_s):
    """
    Return the smallest lambda of a stable sampled IMC-PI loop on exp(-theta s) / (tau s + 1).

    Independent of the package: with a = exp(-T / tau), N = theta / T, P(z) = z^-N (1 - a) /
    (z - a) and k(z) = (tau (z - 1) + T) / (lambda (z - 1)) (the hold-equivalent PI of eq. 29),
    the characteristic polynomial is lambda (z - 1)(z - a) z^N + (1 - a)(tau (z - 1) + T);
    bisection on the largest root magnitude.
    """
    a, n = np.exp(-T_S / TAU), int(round(theta_s / T_S))

    def radius(lam):
        poly = np.polyadd(lam * np.polymul(np.polymul([1.0, -1.0], [1.0, -a]),
                                           np.r_[1.0, np.zeros(n)]),
                          (1.0 - a) * np.array([TAU, T_S - TAU]))
        return np.max(np.abs(np.roots(poly)))

    low, high = 1.0, 10.0 * (theta_s + TAU)
    assert radius(low) > 1.0 > radius(high)
    for _ in range(60):
        mid = np.sqrt(low * high)
        low, high = (mid, high) if radius(mid) > 1.0 else (low, mid)
    return high


def test_the_certificate_is_the_one_of_p0_not_of_the_fast_pairs(coater):
    """
    The price of slowing the blade to 60 s: a slower nominal and robust limit than its own.

    The design's nominal limit is the independent one of theta = 60 s (42.54 s; error achieved
    7e-15 relative, rtol 1e-10 for Brent's tolerance), not the blade's 30 s one (22.31 s); the
    exact robust-stability limit of the blade alone (the package's SISO search on theta = 30 s,
    127.2 s) is below the design's (167.1 s).
    """
    model, design = coater
    sampled = design.sampled
    compensated, fast = _nominal_limit(THETA_0), _nominal_limit(30.0)
    assert sampled.nominal_lambda_limit_s == pytest.approx(compensated, rel=1e-10)
    assert fast < 0.6 * compensated
    fast_rs = exact_fastest_robust_lambda(30.0, TAU, T_S, Weights(), 'pi')
    assert fast_rs < 0.8 * sampled.lambda_rs_limit_s


def test_the_worst_perturbation_in_the_time_domain():
    """
    The coater's loop, sample by sample: 2 % under lambda_rs the profile grows, 2 % over it dies.

    The same construction as above (mode 0, the worst Delta built at each lambda), run from a
    disturbed start (a random plant state, seeded) for 6,000 samples (25 h of a 15 s scanner).
    With pole magnitudes 1.0011 and 0.9984 the profile's norm over the last 3,000 samples
    changes by about 1.0011^3000 = 27 and 0.9984^3000 = 0.008 (achieved 16.3 and 0.0026): asserted
    > 5 and < 0.1.
    """
    model, design = _designed('coater')
    limit = design.sampled.lambda_rs_limit_s
    plant = SampledPlant(THETA_0, TAU, T_S)
    grid = np.geomspace(1e-4, np.pi / T_S, 400)
    index = int(np.flatnonzero(design.controlled)[0])
    growth = {}
    for lambda_s in (0.98 * limit, 1.02 * limit):
        controller = imc_discrete_controller('pi', lambda_s, THETA_0, TAU, T_S)
        deltas, _ = worst_perturbation(plant, controller, design.weights, grid)
        bank = imc_mode_bank(imc_parameters('pi', lambda_s, THETA_0, TAU), design.sigma,
                             design.controlled, T_S)
        true_plant = _plant(model, design, *_delays(design), index, deltas)
        loop = _closed_loop(design, true_plant, bank)
        c_p = true_plant[2]
        state = np.zeros(loop.shape[0])
        state[:c_p.shape[1]] = np.random.default_rng(5).standard_normal(c_p.shape[1])
        norms = []
        for _ in range(6000):
            state = loop @ state
            norms.append(np.linalg.norm(c_p @ state[:c_p.shape[1]]))
        growth[lambda_s] = norms[-1] / norms[2999]
    assert growth[0.98 * limit] > 5.0
    assert growth[1.02 * limit] < 0.1
