"""
The full-order methods through the design pipeline: compute_design, design files, closed loop.

``dk_full_order`` (seed section 5.2) and ``full_block`` (section 5.4) as
:func:`cd_design.design.compute_design` runs them, against the standalone modules and against
independent evaluations (Theorem 5, eq. 25; the shared-scale mu of Corollary 5, eq. 32).
"""

from cd_control.svd.controller import SvdController
from cd_core.lti import Lti, ss_response
from cd_core.metrics import best_achievable, two_sigma
from cd_core.model import load_model
from cd_design.design import compute_design, parse_design_params
from cd_design.design_files import load_design, save_design
from cd_design.dk import dk_full_order
from cd_design.generalized_plant import discrete_fopdt
from cd_design.methods import dk_frequency_grid
from cd_design.mu import closed_loop_from_responses, mu_upper_bound
from cd_design.sampled import sampled_closed_loop, SampledPlant
from cd_design.siso import controller_response, imc_parameters
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest

pytestmark = pytest.mark.slow  # DK-iteration and full-block syntheses (not in make test-fast)

T_S = 20.0


@pytest.fixture(scope='module')
def model():
    """Return the paper machine."""
    return load_model('paper_machine')


@pytest.fixture(scope='module')
def dk(model):
    """Return the default dk_full_order design (the seed's Pade design model, full order)."""
    return compute_design(model, {'method': 'dk_full_order'})


@pytest.fixture(scope='module')
def full_block(model):
    """Return the default full_block design (tau_p 480 s, IMC-PI per mode)."""
    return compute_design(model, {'method': 'full_block'})


def test_dk_design_agrees_with_the_module(model, dk):
    """The summary's mu and the per-step history are those of dk_full_order itself."""
    res = dk_full_order(model.theta_s, model.tau_s, dk.weights, T_S, design_model='pade',
                        omega_rad_s=dk_frequency_grid('pade', 400, T_S, model.theta_s,
                                                      model.tau_s))
    summary = dk.summary().to_dict()
    assert summary['mu_peak'] == pytest.approx(res.peak_mu, rel=1e-9)
    assert summary['details']['mu_per_step'] == pytest.approx(list(res.mu_per_step), rel=1e-9)
    assert summary['details']['order'] == res.order
    assert 'lambda_s' not in summary and summary['lambda_rs_limit_s'] is None
    assert summary['form'] == '' and 'not used' in summary['lambda_note']
    steps = dk.extras['mu_per_step']
    kept = dk.info['kept_step']
    assert np.all(np.diff(steps[:kept + 1]) <= 0) and steps[kept] == pytest.approx(dk.mu_peak)
    assert dk.mu_peak <= 0.97  # seed section 5.2: 0.96 after six steps


def _row_response(design, row, z):
    """Return the frequency response (N,) of one row of the design's mode bank."""
    bank = design.modes
    return ss_response(bank.a[row], bank.b[row][:, None], bank.c[row][None, :],
                       np.array([[bank.d[row]]]), z)[:, 0, 0]


def test_dk_every_mode_has_the_same_mu(model, dk):
    """Theorem 5, eq. (25): k_i = k / sigma_i gives every mode the sigma = 1 mu (1e-6)."""
    omega = dk_frequency_grid('sampled', 400, T_S, model.theta_s, model.tau_s)  # below Nyquist
    z = np.exp(1j * omega * T_S)
    pd = ss_response(*discrete_fopdt(model.theta_s, model.tau_s, T_S), z)[:, 0, 0]
    weights = dk.weights.evaluate(1j * omega)
    rows = np.flatnonzero(dk.controlled)[[0, 40, -1]]
    curves = []
    for row in rows:
        sigma = dk.sigma[row]
        k_i = _row_response(dk, row, z)
        mode = mu_upper_bound(closed_loop_from_responses(pd, k_i, sigma, *weights)).mu
        unit = mu_upper_bound(closed_loop_from_responses(pd, k_i * sigma, 1.0, *weights)).mu
        np.testing.assert_allclose(mode, unit, rtol=1e-6, atol=1e-9)
        curves.append(unit)
    np.testing.assert_allclose(curves[1], curves[0], rtol=1e-6)
    np.testing.assert_allclose(curves[2], curves[0], rtol=1e-6)
    # The reported sampled-loop mu (cd_design.sampled: weighted plants discretized whole) of a
    # bank row scaled back to sigma = 1: the bank realizes eq. (25) and the report is its mu.
    row, bank = rows[0], dk.modes
    unit = Lti(bank.a[row], bank.b[row][:, None], dk.sigma[row] * bank.c[row][None, :],
               np.array([[dk.sigma[row] * bank.d[row]]]), T_S)
    sampled = mu_upper_bound(sampled_closed_loop(SampledPlant(model.theta_s, model.tau_s, T_S),
                                                 unit, dk.weights, omega)).mu
    assert np.max(sampled) == pytest.approx(dk.info['peak_mu_discrete'], rel=2e-3)
    assert not np.any(dk.modes.to_rows()[~dk.controlled])


def test_dk_design_files_round_trip(dk, tmp_path):
    """The DK design saves and loads with its extras, info and hash."""
    save_design(dk, tmp_path)
    loaded = load_design(tmp_path)
    assert loaded.design_hash == dk.design_hash and loaded.method == 'dk_full_order'
    assert loaded.info == dk.info
    assert sorted(loaded.extras) == sorted(dk.extras)
    for key, value in dk.extras.items():
        np.testing.assert_array_equal(loaded.extras[key], value)
    np.testing.assert_array_equal(loaded.modes.to_rows(), dk.modes.to_rows())
    assert np.isnan(loaded.lambda_s) and loaded.summary() == dk.summary()


def test_full_block_tau_p_default():
    """tau_p defaults to 480 s for full_block only, and a given tau_p wins."""
    assert parse_design_params({'method': 'full_block'}).weights.tau_p_s == 480.0
    assert parse_design_params({'method': 'dk_full_order'}).weights.tau_p_s == 300.0
    given = parse_design_params({'method': 'full_block', 'tau_p': 300.0})
    assert given.weights.tau_p_s == 300.0


def test_full_block_mu_is_the_shared_scale_peak(model, full_block):
    """The reported mu equals max_i sup_omega sigma_max(D M_i D^-1) at the returned scales."""
    design = full_block
    assert design.weights.tau_p_s == 480.0
    d = np.array([design.info['d1'], design.info['d2'], 1.0])
    omega = design.omega_rad_s
    s = 1j * omega
    p = np.exp(-model.theta_s * s) / (model.tau_s * s + 1.0)
    sigma = design.sigma[design.controlled]
    lambdas = design.extras['lambda_per_mode_s']
    peaks = []
    for lam, sig in zip(lambdas, sigma):
        k = controller_response(imc_parameters('pi', lam, model.theta_s, model.tau_s), omega,
                                sig)
        m = closed_loop_from_responses(p, k, sig, *design.weights.evaluate(s))
        scaled = d[:, None] * m / d[None, :]
        peaks.append(np.linalg.svd(scaled, compute_uv=False)[:, 0].max())
    expected = max(max(peaks), design.info['uncontrolled_peak'])
    assert design.mu_peak == pytest.approx(expected, rel=1e-9)
    rows = np.flatnonzero(design.controlled)
    np.testing.assert_allclose(design.modes.d[rows], model.tau_s / (lambdas * sigma),
                               rtol=1e-12)                                     # eq. (31)
    assert design.extras['sweep_mu'][design.n_controlled - 1] == pytest.approx(
        design.mu_peak, rel=0.01)


def test_full_block_design_files_round_trip(full_block, tmp_path):
    """The full_block design saves and loads with its sweep and per-mode lambdas."""
    save_design(full_block, tmp_path)
    loaded = load_design(tmp_path / 'design.yaml')
    assert loaded.design_hash == full_block.design_hash
    for key, value in full_block.extras.items():
        np.testing.assert_array_equal(loaded.extras[key], value)
    assert loaded.summary().to_dict()['details']['d1'] == full_block.info['d1']


@pytest.mark.parametrize('design_model', ['sampled', 'pade'])
def test_dk_closed_loop_on_the_pade_delay_plant(model, dk, design_model):
    """
    DK controller, Pade-delay plant: stable, the streak removed to the best achievable in 2 h.

    The sampled-model design used to oscillate on the simulator's plant: the perturbation
    filters were discretized apart from the plant, which made its loop marginal. On the plant
    discretized in one piece (issue 11, item 4) it settles, more slowly than the Pade design.
    """
    if design_model != dk.info['design_model']:
        dk = compute_design(model, {'method': 'dk_full_order', 'dk_design_model': design_model})
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, uncertainty='pade_delay'))
    controller = SvdController(dk.u, dk.v, dk.new_mode_bank(), dk.controlled)
    controller.start(sim.actuator_positions)
    sigmas, setpoints = [], []
    for _ in range(361):  # 2 h
        profile = sim.profile()
        sigmas.append(two_sigma(profile))
        step = controller.update(profile)
        assert np.all(np.isfinite(step.setpoints))
        setpoints.append(step.setpoints)
        sim.step(step.setpoints)
    sigmas, setpoints = np.array(sigmas), np.array(setpoints)
    best = two_sigma(best_achievable(sim.disturbance_profile, dk.u[:, dk.controlled]))
    assert sigmas[-1] <= 1.01 * best
    last = sigmas[-30:]  # the last 10 minutes barely move
    assert np.ptp(last) <= 0.01 * sigmas[0]
    moves = np.abs(np.diff(setpoints[-30:], axis=0)).max()
    assert moves <= 1e-3 * np.abs(setpoints[-1]).max()
