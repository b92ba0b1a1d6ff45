"""
Full-block uncertainty (section 5.4) and the full-MIMO reference plant (45).

Modules: cd_design.full_block (Theorem 1, Corollary 5: scales shared by all modes), its scale
table cd_design.full_block_scales, the sweep cd_design.full_block_sweep, and
cd_design.mimo_benchmark.

Reference values: the seed reports d1 = 0.15, d2 = 1, mu = 0.99 for tau_p = 8 min (section 5.4);
an independent check by the project lead's colleague, with the reconstructed gain profile and the
118 modes above epsilon = 0.12, found the best shared constant scales give a peak near 2 (the
controlled singular values span a factor of 30). ``measured_anchors.md``: the plant (45) of a
square n x n CD plant has 7n states and 4n inputs and outputs. Theorem 1 with D = I: the MIMO
H-inf optimum is an SVD controller, so its gamma is the largest per-mode SISO gamma.

Speed: the scale table here is coarser than the default (4 points per decade in e over
1e-3..1e2, five d2 values over 0.3..3, 200 frequencies): about 2 s instead of 9 s. It changes
the optimum by about 0.1 % (mu 2.069 here, 2.066 with the default table and 400 frequencies).
"""

from cd_core.model import load_model, model_from_dict
from cd_core.weights import Weights
from cd_design.dk_discrete import discrete_mode_loop
from cd_design.full_block import full_block_design, full_block_mode_bank
from cd_design.full_block_scales import scale_table
from cd_design.full_block_sweep import mu_against_epsilon
from cd_design.generalized_plant import generalized_plant, lft_response
from cd_design.generalized_plant import siso_generalized_plant
from cd_design.mimo_benchmark import mimo_hinf
from cd_design.mu import default_frequency_grid, mode_closed_loop
from cd_design.plots import plot_mu_against_epsilon
from cd_design.sigma3 import invariants, scaled_sigma_max
from cd_design.siso import controller_response, imc_parameters
from cd_design.svd import plant_svd
import control as ct
import numpy as np
import pytest

THETA_S, TAU_S = 120.0, 31.98
EPSILON = 0.12


@pytest.fixture(scope='module')
def paper_sigma():
    """Return the singular values of the paper machine's P_CD (reconstructed gains)."""
    return plant_svd(load_model('paper_machine').interaction_matrix()).sigma


@pytest.fixture(scope='module')
def omega():
    """Return a 200-point grid over 1e-4..1e2 rad/min (rad/s)."""
    return default_frequency_grid(200)


@pytest.fixture(scope='module')
def weights8():
    """Return the weights of section 5.4: tau_p relaxed to 8 min."""
    return Weights(tau_p_s=480.0)


@pytest.fixture(scope='module')
def table(weights8, omega):
    """Return a coarse IMC-PI scale table g(e, d2) (see the module docstring)."""
    return scale_table(THETA_S, TAU_S, weights8, 'imc_pi', log_e=np.log(np.logspace(-3, 2, 21)),
                       log_d2=np.log(np.logspace(-0.5, 0.5, 5)), omega_rad_s=omega)


@pytest.fixture(scope='module')
def design(paper_sigma, weights8, table, omega):
    """Return the low-order full-block design of the paper machine (118 modes)."""
    return full_block_design(paper_sigma, EPSILON, THETA_S, TAU_S, weights8, 'imc_pi',
                             table=table, omega_rad_s=omega)


def test_scaled_sigma_max_matches_svd():
    """Check the invariant-based sigma_max(D M D^-1) against numpy's SVD (1e-10)."""
    rng = np.random.default_rng(1)
    m = rng.normal(size=(50, 3, 3)) + 1j * rng.normal(size=(50, 3, 3))
    x = rng.normal(scale=2.0, size=(50, 2))
    d = np.exp(np.concatenate([x, np.zeros((50, 1))], axis=1))
    expected = np.linalg.svd(m * d[:, :, None] / d[:, None, :], compute_uv=False)[:, 0]
    np.testing.assert_allclose(scaled_sigma_max(*invariants(m), x), expected, rtol=1e-10)


def test_effective_scale_of_a_mode(weights8, omega):
    """Check the derivation: mode sigma_i with k / sigma_i under d1 sees d1 / sigma_i (1e-12)."""
    k = controller_response(imc_parameters('pi', 600.0, THETA_S, TAU_S), omega)
    m1 = mode_closed_loop(omega, k, 1.0, THETA_S, TAU_S, weights8)
    for sigma in (0.12, 3.6):
        mi = mode_closed_loop(omega, k / sigma, sigma, THETA_S, TAU_S, weights8)
        d, e = np.array([0.7, 1.3, 1.0]), np.array([0.7 / sigma, 1.3, 1.0])
        lhs = np.linalg.svd(mi * d[:, None] / d[None, :], compute_uv=False)[:, 0]
        rhs = np.linalg.svd(m1 * e[:, None] / e[None, :], compute_uv=False)[:, 0]
        np.testing.assert_allclose(lhs, rhs, rtol=1e-12)


def test_reported_mu_equals_independent_evaluation(design, paper_sigma, weights8, omega):
    """Check the reported mu is max_i sup_w sigma_max(D M_i D^-1) at the returned scales."""
    sig = paper_sigma[paper_sigma > EPSILON]
    assert sig.size == design.lambda_s.size == 118
    dvec = np.array([design.d1, design.d2, 1.0])
    peaks = []
    for sigma, lam in zip(sig, design.lambda_s):
        k = controller_response(imc_parameters('pi', lam, THETA_S, TAU_S), omega, sigma)
        m = mode_closed_loop(omega, k, sigma, THETA_S, TAU_S, weights8)
        peaks.append(np.linalg.svd(m * dvec[:, None] / dvec[None, :], compute_uv=False).max())
    # The uncontrolled modes' term is small here (about 0.05), so the controlled modes decide.
    assert design.uncontrolled_peak < 0.2
    assert design.mu == pytest.approx(max(peaks), rel=1e-10)
    assert design.mu_curve.shape == omega.shape
    assert design.mu_curve.max() == pytest.approx(design.mu, rel=1e-12)
    # The table's prediction at the same scales agrees to the interpolation accuracy.
    predicted = design.table(np.log(design.d1 / sig), np.log(design.d2)).max()
    assert predicted == pytest.approx(design.mu, rel=0.02)


def test_full_block_peak_is_near_two_not_the_seed(design, table, paper_sigma):
    """Check the honest result: best shared constant scales give mu near 2 (seed: 0.99)."""
    assert 1.8 < design.mu < 2.3
    assert 0.8 < design.d2 < 1.3  # the seed's d2 = 1 is reproduced
    assert 1.0 < design.d1 < 2.5  # the seed's d1 = 0.15 is not
    # At the seed's scales (0.15, 1) the best per-mode lambdas give mu far above 1.
    sig = paper_sigma[paper_sigma > EPSILON]
    assert table(np.log(0.15 / sig), 0.0).max() > 5.0


def test_mu_against_epsilon(paper_sigma, weights8, table, design, tmp_path):
    """Check the epsilon sweep: thresholds, monotone mu, agreement with the design, the PNG."""
    sweep = mu_against_epsilon(paper_sigma, THETA_S, TAU_S, weights8, table=table)
    sig = np.sort(paper_sigma)[::-1]
    assert sweep.n_controlled.tolist() == list(range(1, sig.size + 1))
    for j in (0, 50, 117, sig.size - 1):
        assert np.count_nonzero(sig > sweep.epsilon[j]) == sweep.n_controlled[j]
    assert np.all(np.diff(sweep.mu) > -1e-3 * sweep.mu[1:])  # more modes never help
    assert sweep.mu[117] == pytest.approx(design.mu, rel=0.01)
    assert sweep.mu[0] < 1.0 < sweep.mu[-1]
    path = plot_mu_against_epsilon(sweep, tmp_path / 'mu_eps.png')
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_full_block_mode_bank(design, paper_sigma):
    """Check the per-mode bank: each controlled mode's IMC-PI / sigma_i, stable sampled loops."""
    bank = full_block_mode_bank(design, 20.0)
    assert bank.channels == paper_sigma.size and bank.order == 1
    controlled = np.flatnonzero(design.controlled)
    for row, lam in ((controlled[0], design.lambda_s[0]), (controlled[-1], design.lambda_s[-1])):
        sigma = paper_sigma[row]
        assert bank.d[row] == pytest.approx(TAU_S / (lam * sigma), rel=1e-12)   # eq. (31)
        assert bank.c[row, 0] == pytest.approx(1.0 / (lam * sigma), rel=1e-12)
        kd = bank.system(row)
        assert np.abs(discrete_mode_loop(kd, sigma, THETA_S, TAU_S, 20.0)).max() < 1.0
    assert np.all(bank.d[~design.controlled] == 0) and np.all(bank.a[~design.controlled] == 0)


def _square(n: int) -> np.ndarray:
    """Return the n x n banded symmetric Toeplitz P_CD of the benchmark."""
    return np.array(model_from_dict({
        'name': 'sq', 'n_lanes': n, 'n_actuators': n,
        'actuator_centres': {'rule': 'uniform', 'spacing_lanes': 1.0, 'first_centre_lane': 0.0},
        'response': {'shape': 'table', 'coefficients': [1.0, 0.5, 0.2]},
        'dynamics': {'theta_s': THETA_S, 'tau_s': TAU_S}}).interaction_matrix())


def test_mimo_reference_dimensions_and_theorem1():
    """Check plant (45) for n = 2: 7n states, 4n inputs/outputs, gamma = max per-mode gamma."""
    weights = Weights()
    p_cd = _square(2)
    g = generalized_plant(p_cd, THETA_S, TAU_S, weights)
    assert (g.nstates, g.ninputs, g.noutputs) == (14, 8, 8)
    k, gamma, _ = mimo_hinf(p_cd, THETA_S, TAU_S, weights)
    assert np.isfinite(gamma) and 1.0 < gamma < 3.0
    svd = plant_svd(p_cd)
    per_mode = [ct.hinfsyn(siso_generalized_plant(THETA_S, TAU_S, weights, s), 1, 1)[2]
                for s in svd.sigma]
    assert gamma == pytest.approx(max(per_mode), rel=1e-6)


def test_mimo_plant_decouples_into_mode_plants():
    """Check F_l(G, V diag(k_i) U^T) = blockdiag(V, U, U) diag(M_i) blockdiag(V, U, U)^T."""
    weights = Weights()
    p_cd = _square(3)
    svd = plant_svd(p_cd)
    lam = 600.0
    k = ct.ss(np.zeros((3, 3)), svd.u.T, svd.v @ np.diag(1.0 / (lam * svd.sigma)),
              svd.v @ np.diag(TAU_S / (lam * svd.sigma)) @ svd.u.T)
    s = 1j * np.array([1e-4, 5e-3, 0.05])
    g = generalized_plant(p_cd, THETA_S, TAU_S, weights)
    m = lft_response(g, (k.A, k.B, k.C, k.D), s)
    q = np.zeros((9, 9))
    q[:3, :3], q[3:6, 3:6], q[6:, 6:] = svd.v, svd.u, svd.u
    rotated = np.einsum('ji,wjk,kl->wil', q, m, q)
    for i, sigma in enumerate(svd.sigma):
        gi = siso_generalized_plant(THETA_S, TAU_S, weights, sigma)
        ki = (np.zeros((1, 1)), np.ones((1, 1)), np.array([[1.0 / (lam * sigma)]]),
              np.array([[TAU_S / (lam * sigma)]]))
        mi = lft_response(gi, ki, s)
        idx = [i, 3 + i, 6 + i]
        np.testing.assert_allclose(rotated[:, idx][:, :, idx], mi, atol=1e-10)
        mask = np.ones(9, dtype=bool)
        mask[idx] = False
        assert np.abs(rotated[:, idx][:, :, mask]).max() < 1e-10
