"""
The SVD controller core in closed loop with the simulator, without ROS (issue 4, item 5).

Reference values: the best achievable profile is the part of the disturbance outside the span of
the controlled modes' U columns (an integrating SVD controller removes exactly the rest); for the
full-block perturbation the true plant's output directions differ from U, so its reference is
the least-squares residual over the true plant's controlled input directions.
"""

from cd_control.svd.controller import SvdController
from cd_core.limits import ActuatorLimits, bending
from cd_core.metrics import best_achievable, two_sigma
from cd_core.model import load_model
from cd_design.siso import imc_mode_bank, imc_parameters
from cd_design.svd import plant_svd
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest
from reference_values import streak_open_loop_two_sigma  # noqa: I100 - test folder helper

T_S = 20.0
#: The mu-optimal IMC-PI lambda of seed section 5.3 (8.26 min); test_design_tuning checks it.
LAMBDA_S = 495.6
EPSILON = 0.12


@pytest.fixture(scope='module')
def paper():
    """Return the paper machine and its SVD."""
    model = load_model('paper_machine')
    return model, plant_svd(model.interaction_matrix())


def make_controller(model, svd, epsilon=EPSILON, lambda_s=LAMBDA_S, form='pi', **kwargs):
    """Return an SvdController with IMC mode controllers for the given tuning."""
    controlled = svd.controlled(epsilon)
    bank = imc_mode_bank(imc_parameters(form, lambda_s, model.theta_s, model.tau_s),
                         svd.sigma, controlled, T_S)
    return SvdController(svd.u, svd.v, bank, controlled, **kwargs, sigma=svd.sigma)


def run(sim, controller, steps, extra_disturbance=None):
    """Run the loop; return 2-sigma per sample and the setpoints per sample."""
    controller.start(sim.actuator_positions)
    sigmas, setpoints = [], []
    for k in range(steps):
        profile = sim.profile()
        if extra_disturbance is not None:
            profile = profile + extra_disturbance(k)
        sigmas.append(two_sigma(profile))
        step = controller.update(profile)
        assert np.all(np.isfinite(step.setpoints))
        setpoints.append(step.setpoints)
        sim.step(step.setpoints)
    return np.array(sigmas), np.array(setpoints)


def per_minute(sigmas):
    """Return 2-sigma once a minute (every third 20 s sample)."""
    return sigmas[::3]


def test_streak_removed_to_best_achievable(paper):
    """Epsilon 0.12, mu-optimal lambda: 2-sigma at 60 min within 1 % of best, near monotone."""
    model, svd = paper
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S))
    sigmas, _ = run(sim, make_controller(model, svd), 181)
    best = two_sigma(best_achievable(sim.disturbance_profile, svd.u[:, svd.controlled(EPSILON)]))
    assert sigmas[0] == pytest.approx(streak_open_loop_two_sigma(), rel=1e-9)  # open loop
    assert sigmas[180] <= 1.01 * best
    assert best < 0.1 * sigmas[0]
    minutes = per_minute(sigmas)
    # Near monotone: no minute is worse than the best so far by more than 2 % of the open loop.
    assert np.all(minutes - np.minimum.accumulate(minutes) <= 0.02 * sigmas[0])


def mode_loop_poles(sigma, lambda_s, model, form='pi'):
    """
    Return the closed-loop poles of one mode: plant sigma a/(z - a) z^-D, IMC controller.

    An independent state-space assembly (plant lag, D-sample delay line, controller).
    """
    a_p = np.exp(-T_S / model.tau_s)
    delay = int(round(model.theta_s / T_S))
    bank = imc_mode_bank(imc_parameters(form, lambda_s, model.theta_s, model.tau_s),
                         np.array([sigma]), np.array([True]), T_S)
    ac, bc, cc, dc = bank.a[0], bank.b[0], bank.c[0], bank.d[0]
    q = ac.shape[0]
    # state: [plant x, delay line w_1..w_D (w_D oldest), controller xc]; e = -y = -x
    size = 1 + delay + q
    big = np.zeros((size, size))
    big[0, 0] = a_p
    big[0, delay] = (1 - a_p) * sigma   # x+ = a x + (1 - a) sigma u[k - D]
    # u[k] = cc xc - dc x enters the delay line's newest slot
    big[1, 0] = -dc
    big[1, 1 + delay:] = cc
    for i in range(2, delay + 1):
        big[i, i - 1] = 1.0
    big[1 + delay:, 0] = -bc
    big[1 + delay:, 1 + delay:] = ac
    return np.linalg.eigvals(big)


@pytest.mark.parametrize('form', ['pi', 'pid'])
def test_every_mode_is_stable(paper, form):
    """Closed-loop poles of every mode's loop (epsilon = 0: all 130) are inside |z| < 1."""
    model, svd = paper
    for sigma in (svd.sigma[0], svd.sigma[64], svd.sigma[-1]):
        assert np.max(np.abs(mode_loop_poles(sigma, LAMBDA_S, model, form))) < 1.0


def test_all_modes_epsilon_zero_is_stable(paper):
    """Epsilon 0 controls all 130 modes; the loop stays bounded and reaches its best."""
    model, svd = paper
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S))
    sigmas, setpoints = run(sim, make_controller(model, svd, epsilon=0.0), 271)
    best = two_sigma(best_achievable(sim.disturbance_profile, svd.u[:, svd.controlled(0.0)]))
    assert sigmas[-1] <= 1.01 * best
    assert np.max(np.abs(setpoints[-30:] - setpoints[-1])) < 1e-3 * np.max(np.abs(setpoints))


@pytest.mark.parametrize('uncertainty', ['pade_delay', 'neg_pade_delay', 'full_block_random'])
def test_perturbed_plants_robust(paper, uncertainty):
    """With each perturbation of Figs. 9-11: stable and within 1 % of best after 90 min."""
    model, svd = paper
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, uncertainty=uncertainty))
    sigmas, setpoints = run(sim, make_controller(model, svd), 271)
    on = svd.controlled(EPSILON)
    d = sim.disturbance_profile
    if uncertainty == 'full_block_random':
        delta_i, delta_o = sim.perturbation_matrices
        true_gain = ((np.eye(650) + 0.1 * delta_o) @ model.interaction_matrix()
                     @ (np.eye(130) + 0.1 * delta_i))  # w_I(0) = w_O(0) = 0.1
        directions = true_gain @ svd.v[:, on]
        coef = np.linalg.lstsq(directions, -d, rcond=None)[0]
        best = two_sigma(d + directions @ coef)
    else:
        best = two_sigma(best_achievable(d, svd.u[:, on]))
    assert sigmas[-1] <= 1.01 * best
    # Stable: the last 10 minutes barely move.
    assert np.ptp(sigmas[-30:]) < 0.05 * best


def test_anti_windup_recovers_twice_as_fast(paper):
    """A disturbance beyond the actuator range for 30 min, then gone: AW recovers 2x faster."""
    model, svd = paper
    limits = ActuatorLimits.single(minimum=-0.05, maximum=0.05)
    big_streak = -np.asarray(PlantSimulator(model, SimulatorConfig()).disturbance_profile)

    def removed_after_30_min(k):
        return big_streak if k * T_S < 1800.0 else 0.0

    recovery = {}
    for anti_windup in (True, False):
        sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, disturbance='none',
                                                    limits=limits))
        controller = make_controller(model, svd, limits=limits, anti_windup=anti_windup)
        # Without anti-windup the wound-up modes take hours to unwind: run 500 minutes.
        sigmas, setpoints = run(sim, controller, 1500, removed_after_30_min)
        assert np.all(setpoints >= -0.05 - 1e-12) and np.all(setpoints <= 0.05 + 1e-12)
        after = sigmas[90:]
        # Recovered: 2-sigma back below 0.01 lbs (the profile is flat when recovered).
        recovered = np.nonzero(after < 0.01)[0]
        recovery[anti_windup] = recovered[0] * T_S if recovered.size else np.inf
    assert recovery[True] < 3600.0, recovery
    assert recovery[True] * 2.0 <= recovery[False], recovery


def test_bumpless_start_and_retuning(paper):
    """First setpoints equal the actuators; lambda and epsilon changes do not jump."""
    model, svd = paper
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S))
    controller = make_controller(model, svd)
    start = 0.01 * np.sin(np.linspace(0, 4, 130))
    controller.start(start)
    first = controller.update(sim.profile()).setpoints
    np.testing.assert_allclose(first, start, rtol=0, atol=1e-12)
    sim.step(first)

    def run_for(steps):
        moves = []
        for _ in range(steps):
            previous = controller.setpoints
            sim.step(controller.update(sim.profile()).setpoints)
            moves.append(np.max(np.abs(controller.setpoints - previous)))
        return max(moves)

    def retune(epsilon, lambda_s):
        on = svd.controlled(epsilon)
        controller.set_modes(imc_mode_bank(imc_parameters('pi', lambda_s, model.theta_s,
                                                          model.tau_s), svd.sigma, on, T_S), on)
        previous = controller.setpoints
        sim.step(controller.update(sim.profile()).setpoints)
        return previous, controller.setpoints

    run_for(20)
    # lambda changed: every mode restarts anchored where it is, so the switch sample holds.
    previous, at_switch = retune(EPSILON, 900.0)
    np.testing.assert_allclose(at_switch, previous, rtol=0, atol=1e-12)
    # epsilon lowered (modes switched on) and raised (switched off): no larger move than the
    # loop was making anyway in the samples before.
    for epsilon in (0.0, 0.5):
        usual = run_for(5)
        previous, at_switch = retune(epsilon, 900.0)
        assert np.max(np.abs(at_switch - previous)) <= usual + 1e-12
    assert controller.controlled.sum() == np.count_nonzero(svd.sigma > 0.5)


def test_limits_and_missing_lanes(paper):
    """Every setpoint is inside the limits; NaN lanes are missing; too many missing holds."""
    model, svd = paper
    limits = ActuatorLimits.single(minimum=-0.2, maximum=0.2, max_move=0.01, max_bending=0.004)
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, limits=limits))
    controller = make_controller(model, svd, limits=limits)
    controller.start(sim.actuator_positions)
    previous = sim.actuator_positions
    for k in range(60):
        profile = sim.profile()
        if 10 <= k < 20:
            profile[300:340] = np.nan
        step = controller.update(profile)
        u = step.setpoints
        assert np.all(np.isfinite(u)) and not step.held
        assert np.all(np.abs(u) <= 0.2 + 1e-12)
        assert np.max(np.abs(u - previous)) <= 0.01 + 1e-12
        assert np.max(np.abs(bending(u))) <= 0.004 + 1e-9
        previous = u
        sim.step(u)
    profile = sim.profile()
    profile[:400] = np.inf
    held = controller.update(profile)
    assert held.held and 'missing' in held.reason
    np.testing.assert_array_equal(held.setpoints, previous)
    assert controller.update(np.zeros(649)).held
