"""The sampled plant against the analytic FOPDT response, limits, disturbances, perturbations."""

from cd_core.limits import ActuatorLimits, bending
from cd_core.model import load_model
from cd_core.weights import LeadLagWeight, Weights
from cd_plant_sim.perturbations import make_perturbation, pade3
from cd_plant_sim.simulator import dead_time_samples, PlantSimulator, SimulatorConfig
from cd_plant_sim.simulator import SimulatorError
import numpy as np
import pytest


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
    limits = ActuatorLimits(minimum=-2.0, maximum=3.0, max_move=0.5, max_bending=0.2)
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
    limits = ActuatorLimits(minimum=-1, maximum=1, max_move=1, max_bending=1)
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
    with pytest.raises(SimulatorError, match='expected 650'):
        np.save(tmp_path / 'short.npy', shape[:10])
        PlantSimulator(paper, SimulatorConfig(disturbance='step_profile',
                                              disturbance_params={'file': str(tmp_path /
                                                                              'short.npy')}))


@pytest.mark.parametrize('name,sign', [('pade_delay', 1.0), ('neg_pade_delay', -1.0)])
def test_pade_perturbation_frequency_response(name, sign):
    """The discrete input multiplier equals 1 + w_I(jw) Delta(jw) well below Nyquist."""
    pert = make_perturbation(name, 3, 4, 2.0, np.random.default_rng(0))
    omega = np.array([1e-4, 1e-3, 5e-3])  # rad/s; Nyquist is pi / 2 rad/s
    s = 1j * omega
    num, den = pade3(120.0)
    w_i = 0.1 * (600.0 * s + 1.0) / (60.0 * s + 1.0)  # eq. (46) in seconds
    expected = w_i * sign * np.polyval(num, s) / np.polyval(den, s)
    # A zero-order-hold equivalent delays the strictly proper part by about half a sample:
    # H(e^{jwT}) ~ D + (G(jw) - D) exp(-j w T / 2), D = G(inf) = sign w_I(inf) (-1) = -sign.
    feedthrough = -sign
    np.testing.assert_allclose(pert.input_bank.frequency_response(omega),
                               feedthrough + (expected - feedthrough) * np.exp(-s * 1.0),
                               rtol=2e-3)
    np.testing.assert_allclose(np.abs(np.polyval(num, s) / np.polyval(den, s)), 1.0,
                               rtol=1e-12)


def test_full_block_perturbation_has_unit_norm():
    """Delta_I and Delta_O of full_block_random have spectral norm 1 (Fig. 11)."""
    pert = make_perturbation('full_block_random', 13, 40, 20.0, np.random.default_rng(1))
    assert np.linalg.norm(pert.input_matrix, 2) == pytest.approx(1.0, rel=1e-12)
    assert np.linalg.norm(pert.output_matrix, 2) == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(pert.output_bank.frequency_response(np.array([1e-6])),
                               0.1, rtol=1e-3)  # w_O(0) = 0.1, eq. (47)


def test_perturbation_weights_follow_the_design_weights():
    """w_I and w_O of the perturbed plant are the design's Weights (one weight class)."""
    weights = Weights(w_i=LeadLagWeight(0.2, 1.0, 60.0), w_o=LeadLagWeight(0.05, 0.5, 30.0))
    pert = make_perturbation('full_block_random', 3, 4, 20.0, np.random.default_rng(1), weights)
    low = np.array([1e-9])  # rad/s: the DC gains w(0)
    np.testing.assert_allclose(pert.input_bank.frequency_response(low), 0.2, rtol=1e-5)
    np.testing.assert_allclose(pert.output_bank.frequency_response(low), 0.05, rtol=1e-5)
    # w = hf + (dc - hf)/(T s + 1); the ZOH equivalent of the lag at h = 20 s is the textbook
    # (1 - a)/(z - a), a = exp(-h/T): exact at every frequency.
    omega = np.array([1e-4, 1e-3, 0.1])
    z, a = np.exp(1j * omega * 20.0), np.exp(-20.0 / 30.0)
    np.testing.assert_allclose(pert.output_bank.frequency_response(omega),
                               0.5 + (0.05 - 0.5) * (1.0 - a) / (z - a), rtol=1e-12)
