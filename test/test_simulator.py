"""The sampled plant against the analytic FOPDT response, limits, disturbances, perturbations."""

from cd_core.limits import ActuatorLimits, bending
from cd_core.model import load_model
from cd_core.weights import LeadLagWeight, Weights
from cd_plant_sim.perturbations import pade3
from cd_plant_sim.simulator import dead_time_samples, PlantSimulator, SimulatorConfig
from cd_plant_sim.simulator import SimulatorError
import numpy as np
import pytest
from scipy import signal


@pytest.fixture(scope='module')
def paper():
    """Return the default paper machine."""
    return load_model('paper_machine')


@pytest.mark.parametrize('sample_time', [20.0, 10.0, 4.0])
def test_step_response_is_exact_fopdt(paper, sample_time):
    """y(kT) = P u (1 - exp(-(kT - theta)/tau)) for kT >= theta, else 0 (eq. 28), to 1e-9."""
    sim = PlantSimulator(paper, SimulatorConfig(sample_time_s=sample_time, disturbance='none'))
    u = np.zeros(130)
    u[40], u[41] = 1.0, -0.5
    response = [sim.profile()]
    for _ in range(40):
        sim.step(u)
        response.append(sim.profile())
    t = sample_time * np.arange(41)
    shape = np.where(t >= paper.theta_s, 1.0 - np.exp(-(t - paper.theta_s) / paper.tau_s), 0.0)
    expected = shape[:, None] * (paper.interaction_matrix() @ u)[None, :]
    np.testing.assert_allclose(np.array(response), expected, rtol=0, atol=1e-9)


def test_zero_in_zero_out(paper):
    """Zero input and zero disturbance stay exactly zero, with every perturbation."""
    for unc in ('none', 'pade_delay', 'neg_pade_delay', 'full_block_random'):
        sim = PlantSimulator(paper, SimulatorConfig(disturbance='none', uncertainty=unc))
        for _ in range(10):
            sim.hold()
        assert np.all(sim.profile() == 0.0)


def test_dead_time_must_be_whole_samples():
    """A dead time that is not a whole number of samples is refused with the options."""
    assert dead_time_samples(120.0, 20.0) == 6
    with pytest.raises(SimulatorError, match='not a whole number of samples'):
        dead_time_samples(120.0, 7.0)


def test_limits_hold_under_extreme_setpoints(paper):
    """Range, move and bending limits hold whatever is asked (the plant enforces them)."""
    limits = ActuatorLimits.single(minimum=-2.0, maximum=3.0, max_move=0.5, max_bending=0.2)
    sim = PlantSimulator(paper, SimulatorConfig(limits=limits))
    rng = np.random.default_rng(3)
    previous = sim.actuator_positions
    for scale in (1e3, -1e6, 1e9, 5.0):
        realized = sim.step(scale * rng.standard_normal(130))
        assert realized.min() >= -2.0 - 1e-12 and realized.max() <= 3.0 + 1e-12
        assert np.max(np.abs(realized - previous)) <= 0.5 + 1e-12
        assert np.max(np.abs(bending(realized))) <= 0.2 + 1e-9
        previous = realized
    with pytest.raises(ValueError, match='NaN or Inf'):
        sim.step(np.full(130, np.nan))
    with pytest.raises(ValueError, match='expected'):
        sim.step(np.zeros(129))


def test_limits_pass_a_feasible_request():
    """A request inside every limit is returned unchanged and flagged as unsaturated."""
    limits = ActuatorLimits.single(minimum=-1, maximum=1, max_move=1, max_bending=1)
    request = 0.1 * np.sin(np.linspace(0, 3, 1000))
    report = limits.report(request, np.zeros(1000))
    np.testing.assert_array_equal(report.realized, request)
    assert not report.saturated.any()


def test_streak_and_determinism(paper):
    """The streak is centred on lane 325; two runs with one seed are identical, noise included."""
    cfg = SimulatorConfig(noise_std=0.01, seed=7, uncertainty='full_block_random')
    a, b = PlantSimulator(paper, cfg), PlantSimulator(paper, cfg)
    assert np.argmax(a.disturbance_profile) == 325
    u = np.linspace(-1, 1, 130)
    for _ in range(12):
        a.step(u)
        b.step(u)
    np.testing.assert_array_equal(a.profile(), b.profile())
    other = PlantSimulator(paper, SimulatorConfig(noise_std=0.01, seed=8))
    assert not np.array_equal(other.profile(), a.profile())


def test_other_disturbances(paper, tmp_path):
    """step_profile reads a file, sinusoid has its wavelength, random_walk moves."""
    shape = np.linspace(0, 1, 650)
    np.save(tmp_path / 'd.npy', shape)
    sim = PlantSimulator(paper, SimulatorConfig(disturbance='step_profile', disturbance_params={
        'file': str(tmp_path / 'd.npy'), 'amplitude': 2.0}))
    np.testing.assert_allclose(sim.disturbance_profile, 2 * shape)
    sim = PlantSimulator(paper, SimulatorConfig(disturbance='sinusoid', disturbance_params={
        'wavelength_lanes': 65.0}))
    np.testing.assert_allclose(sim.disturbance_profile[65], 0.0, atol=1e-12)
    sim = PlantSimulator(paper, SimulatorConfig(disturbance='random_walk'))
    sim.hold()
    sim.hold()
    assert np.std(sim.disturbance_profile) > 0
    with pytest.raises(SimulatorError, match='has 10 values, the model needs 650'):
        np.save(tmp_path / 'short.npy', shape[:10])
        PlantSimulator(paper, SimulatorConfig(disturbance='step_profile',
                                              disturbance_params={'file': str(tmp_path /
                                                                              'short.npy')}))


def whole_zoh_step(num, den, sample_time_s, delay_samples, steps):
    """Return the step response of z^-N ZOH{num/den} at k = 0..steps (scipy, independent)."""
    n_d, d_d, _ = signal.cont2discrete((num, den), sample_time_s, method='zoh')
    _, (y,) = signal.dstep((np.ravel(n_d), np.ravel(d_d), sample_time_s), n=steps + 1)
    return np.concatenate([np.zeros(delay_samples), y.ravel()])[:steps + 1]


def io_factor(sign):
    """Return (num, den) of 1 + w(s) sign Pade3(s) (w of eq. 46, 2 min Pade)."""
    w_num, w_den = Weights().w_i.num_den()
    p_num, p_den = pade3(120.0)
    den = np.polymul(w_den, p_den)
    return np.polyadd(den, sign * np.polymul(w_num, p_num)), den


def simulated_step(sim, actuator, steps):
    """Return the profile after a unit step of one actuator, k = 0..steps, shape (steps+1, m)."""
    u = np.zeros(sim.model.n_zones)
    u[actuator] = 1.0
    out = [sim.profile()]
    for _ in range(steps):
        sim.step(u)
        out.append(sim.profile())
    return np.array(out)


@pytest.mark.parametrize('name,sign', [('pade_delay', 1.0), ('neg_pade_delay', -1.0)])
def test_scalar_perturbation_is_the_zoh_of_the_whole_product(paper, name, sign):
    """
    Step response = P_CD column x the ZOH of (1 + w Delta)^2 p as one piece (issue 11, item 4).

    The independent reference multiplies the polynomials and discretizes with scipy's
    cont2discrete; 1e-9 relative to the response peak.
    """
    sim = PlantSimulator(paper, SimulatorConfig(disturbance='none', uncertainty=name))
    f_num, f_den = io_factor(sign)
    num = np.polymul(f_num, f_num)
    den = np.polymul(np.polymul(f_den, f_den), [paper.tau_s, 1.0])
    shape = whole_zoh_step(num, den, 20.0, 6, 60)
    column = paper.interaction_matrix()[:, 60]
    expected = shape[:, None] * column[None, :]
    got = simulated_step(sim, 60, 60)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9 * np.abs(expected).max())
    # Delta(0) = +-1 (a Pade delay): the steady-state gain is (1 +- w(0))^2 P = (1 +- 0.1)^2 P.
    np.testing.assert_allclose(sim.true_gain(), (1 + 0.1 * sign) ** 2 * paper.interaction_matrix(),
                               rtol=1e-9, atol=1e-12)


def test_pade_perturbation_gain_at_one_rad_per_min(paper):
    """
    The perturbed plant's sampled gain at 1 rad/min follows the continuous (1 + w Pade)^2 p.

    Below Nyquist (9.4 rad/min) the ZOH of the whole product is close to the continuous
    frequency response times the hold's half-sample lag; the old chained filters were not.
    """
    sim = PlantSimulator(paper, SimulatorConfig(disturbance='none', uncertainty='pade_delay'))
    (term,) = sim.dynamics[0][1].terms
    omega = np.array([1.0 / 60.0])
    z = np.exp(1j * omega * 20.0)
    bank = term.bank
    a, b, c = bank.a[0], bank.b[0], bank.c[0]
    discrete = c @ np.linalg.solve(z[0] * np.eye(bank.order) - a, b)
    f_num, f_den = io_factor(1.0)
    s = 1j * omega[0]
    continuous = (np.polyval(f_num, s) / np.polyval(f_den, s)) ** 2 / (paper.tau_s * s + 1.0)
    hold = np.exp(-s * 10.0) * np.sinc(omega[0] * 10.0 / np.pi)
    assert abs(discrete) == pytest.approx(abs(continuous * hold), rel=0.03)


def test_scalar_dynamic_perturbation_checks_its_input(paper):
    """A custom Delta must be a stable proper rational function; the message says so."""
    for bad in ({'input': {'num': [1.0, 0.0, 0.0], 'den': [1.0, 1.0]}},
                {'input': {'num': [1.0], 'den': [1.0, -1.0]}},
                {'output': {'num': 'x'}}):
        with pytest.raises(SimulatorError, match='scalar_dynamic'):
            PlantSimulator(paper, SimulatorConfig(uncertainty='scalar_dynamic',
                                                  uncertainty_params=bad))


def test_full_block_plant_is_the_zoh_of_each_product(paper):
    """
    (I + w D_O) P p (I + w D_I): every term discretized whole (scipy reference), 1e-9.

    y = P f0 + (D_O P + P D_I) f1 + D_O P D_I f2 with f0 = ZOH{p}, f1 = ZOH{w p}, f2 = ZOH{w^2 p}.
    """
    sim = PlantSimulator(paper, SimulatorConfig(disturbance='none',
                                                uncertainty='full_block_random', seed=3))
    delta_i, delta_o = sim.perturbation_matrices
    w_num, w_den = Weights().w_i.num_den()
    lag = ([1.0], [paper.tau_s, 1.0])
    f0 = whole_zoh_step(*lag, 20.0, 6, 40)
    f1 = whole_zoh_step(w_num, np.polymul(w_den, lag[1]), 20.0, 6, 40)
    f2 = whole_zoh_step(np.polymul(w_num, w_num), np.polymul(np.polymul(w_den, w_den), lag[1]),
                        20.0, 6, 40)
    p = paper.interaction_matrix()
    e = np.zeros(130)
    e[70] = 1.0
    expected = (np.outer(f0, p @ e) + np.outer(f1, delta_o @ p @ e + p @ delta_i @ e)
                + np.outer(f2, delta_o @ p @ delta_i @ e))
    got = simulated_step(sim, 70, 40)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9 * np.abs(expected).max())


def test_full_block_perturbation_has_unit_norm(paper):
    """Delta_I and Delta_O of full_block_random have spectral norm 1 (Fig. 11)."""
    sim = PlantSimulator(paper, SimulatorConfig(uncertainty='full_block_random', seed=1))
    delta_i, delta_o = sim.perturbation_matrices
    assert delta_i.shape == (130, 130) and delta_o.shape == (650, 650)
    true_gain = ((np.eye(650) + 0.1 * delta_o) @ paper.interaction_matrix()
                 @ (np.eye(130) + 0.1 * delta_i))  # w(0) = 0.1, eq. (46)
    np.testing.assert_allclose(sim.true_gain(), true_gain, rtol=1e-9, atol=1e-12)
    assert np.linalg.norm(delta_i, 2) == pytest.approx(1.0, rel=1e-12)
    assert np.linalg.norm(delta_o, 2) == pytest.approx(1.0, rel=1e-12)


def test_perturbation_weights_follow_the_design_weights(paper):
    """w_I and w_O of the perturbed plant are the design's Weights: (I + w_O(0) D_O) P (...)."""
    weights = Weights(w_i=LeadLagWeight(0.2, 1.0, 60.0), w_o=LeadLagWeight(0.05, 0.5, 30.0))
    sim = PlantSimulator(paper, SimulatorConfig(uncertainty='full_block_random', seed=1,
                                                weights=weights))
    delta_i, delta_o = sim.perturbation_matrices
    expected = ((np.eye(650) + 0.05 * delta_o) @ paper.interaction_matrix()
                @ (np.eye(130) + 0.2 * delta_i))
    np.testing.assert_allclose(sim.true_gain(), expected, rtol=1e-9, atol=1e-12)
