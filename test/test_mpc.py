"""
The CD-MPC core (issue 13, item 5) against independent computations.

Reference values: the QP's unconstrained minimizer against a least-squares solve of the cost
built here by simulating the sampled FOPDT model forward for each actuator; the nominal
closed loop's steady state against the least-squares residual of the disturbance over all
actuators (np.linalg.lstsq); three independent QP solvers against each other.
"""

from cd_control.mpc.controller import model_mpc, MpcConfig
from cd_control.predict.steady_state import predict
from cd_core.limits import ActuatorLimits, bending
from cd_core.metrics import two_sigma
from cd_core.model import load_model
from cd_design.stacked import stacked_problem
from cd_plant_sim.simulator import dead_time_samples, PlantSimulator, SimulatorConfig
import numpy as np
import pytest
from test_line_scenarios import constrained_best  # noqa: I100 - test folder helper

T_S = 20.0
TIGHT = ActuatorLimits.single(minimum=-0.3, maximum=0.3, max_move=0.05, max_bending=0.02,
                              max_bend1=0.06)
NONE = ActuatorLimits()


def zone_limits(limits):
    """Return the per-zone limits of a single-beam ActuatorLimits (130 zones)."""
    n = 130
    return ActuatorLimits(lower=np.full(n, limits.minimum), upper=np.full(n, limits.maximum),
                          max_move=np.full(n, limits.max_move), sizes=(n,),
                          max_bend1=(limits.max_bend1,), max_bending=(limits.max_bending,))


def make_mpc(limits, config=MpcConfig()):
    """Return the paper machine's MPC at T_S under single-beam limits."""
    return model_mpc(load_model('paper_machine'), T_S, config, zone_limits(limits))


@pytest.fixture(scope='module')
def paper():
    """Return the paper machine, its gain matrix and dead time in samples."""
    model = load_model('paper_machine')
    return model, model.interaction_matrix(), dead_time_samples(model.theta_s, T_S)


def simulate_prediction(model, gain, delay, state, line, u, horizon):
    """Return the stacked predictions y[k+D+1 .. k+D+Hp] (without d) for u held, by stepping."""
    pole = np.exp(-T_S / model.tau_s)
    inputs, x, out = list(line) + [u] * horizon, state.copy(), []
    for j in range(delay + horizon):
        x = pole * x + (1 - pole) * inputs[j]
        if j >= delay:
            out.append(gain @ x)
    return np.concatenate(out)


def test_unconstrained_step_is_the_least_squares_minimizer(paper):
    """One MPC step without limits equals the minimizer of the cost built by simulation."""
    model, gain, delay = paper
    rng = np.random.default_rng(3)
    config = MpcConfig(move_weight=0.02, picketing_weight=0.5)
    mpc = make_mpc(NONE, config)
    previous = 0.05 * rng.normal(size=130)
    mpc.start(previous)
    profile = gain @ previous + 0.1 * rng.normal(size=650)
    u = mpc.update(profile).setpoints
    # Reference: predictions are affine in u; columns by simulating unit inputs.
    line = [previous] * delay
    base = simulate_prediction(model, gain, delay, previous, line, np.zeros(130), 8)
    columns = np.stack([simulate_prediction(model, gain, delay, previous, line, e, 8) - base
                        for e in np.eye(130)], axis=1)
    disturbance = np.tile(profile - gain @ previous, 8)
    d2 = np.eye(130)[:-2] - 2 * np.eye(130)[1:-1] + np.eye(130)[2:]
    # The documented relative weights on the scaled plant G / sqrt(650) (one measurement of
    # 650 bins, weight 1; unbounded actuators, scale 1): q = 1, r = 0.02 s2 sigma_max^2,
    # p = 0.5 s1, c_i = 1 - a^i.
    c = 1 - np.exp(-T_S / model.tau_s) ** np.arange(1, 9)
    sigma_max = np.linalg.norm(gain / np.sqrt(650), 2)
    r, p = 0.02 * np.sum(c ** 2) * sigma_max ** 2, 0.5 * np.sum(c)
    lhs = np.vstack([columns / np.sqrt(650), np.sqrt(r) * np.eye(130), np.sqrt(p) * d2])
    rhs = np.concatenate([-(base + disturbance) / np.sqrt(650), np.sqrt(r) * previous,
                          np.zeros(128)])
    reference = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    np.testing.assert_allclose(u, reference, rtol=0, atol=1e-7 * np.max(np.abs(reference)))


def run_loop(model, mpc, limits, steps, **sim_kwargs):
    """Run MPC and the simulator; return 2-sigma per sample and the realized positions."""
    sim = PlantSimulator(model, SimulatorConfig(sample_time_s=T_S, limits=limits, **sim_kwargs))
    mpc.start(sim.actuator_positions)
    sigmas, positions = [], []
    for _ in range(steps):
        sigmas.append(two_sigma(sim.profile()))
        step = mpc.update(sim.profile(), sim.actuator_positions)
        assert not step.held, step.reason
        assert np.all(np.isfinite(step.setpoints))
        positions.append(sim.step(step.setpoints))
    return np.array(sigmas), np.array(positions), sim


def test_nominal_loop_reaches_the_least_squares_residual(paper):
    """Without limits the loop settles at the LS residual of the streak over all actuators."""
    model, gain, delay = paper
    mpc = make_mpc(NONE)
    sigmas, _, sim = run_loop(model, mpc, ActuatorLimits(), 120)
    disturbance = sim.disturbance_profile
    residual = disturbance - gain @ np.linalg.lstsq(gain, disturbance, rcond=None)[0]
    assert sigmas[-1] == pytest.approx(two_sigma(residual), rel=1e-3)
    assert sigmas[-1] < 0.1 * sigmas[0]


def test_solvers_agree_and_limits_hold_under_tight_constraints(paper):
    """daqp, OSQP and ProxQP give the same loop; no setpoint leaves the constraint set."""
    model, gain, delay = paper
    results = {}
    for solver in ('daqp', 'osqp', 'proxsuite'):
        mpc = make_mpc(TIGHT, MpcConfig(solver=solver))
        results[solver] = run_loop(model, mpc, TIGHT, 30)
    for sigmas, positions, _ in results.values():
        np.testing.assert_allclose(sigmas, results['daqp'][0], rtol=1e-4)
        tol = 3e-9
        assert np.all(np.abs(positions) <= 0.3 + tol)
        assert np.all(np.abs(np.diff(positions, axis=0)) <= 0.05 + tol)
        assert np.all(np.abs(np.diff(positions, axis=1)) <= 0.06 + tol)
        assert all(np.all(np.abs(bending(p)) <= 0.02 + tol) for p in positions)
    # The constraints bind: the tight loop ends well above the unconstrained LS residual.
    assert np.any(np.abs(results['daqp'][1][-1]) >= 0.3 - 1e-9)


def test_held_zones_stay_put(paper):
    """Zones in ``held`` keep their positions while the rest move."""
    model, gain, delay = paper
    mpc = make_mpc(TIGHT)
    mpc.held[[12, 57]] = True
    _, positions, _ = run_loop(model, mpc, TIGHT, 15)
    # The MPC requests them where they are; the plant's projection may move them by its
    # tolerance (1e-9 relative; seen: 5e-14) when the request exceeds a bend row by daqp's 1e-13.
    np.testing.assert_allclose(positions[:, [12, 57]], 0.0, rtol=0, atol=1e-12)
    assert np.max(np.abs(positions[-1])) > 0.01


@pytest.mark.parametrize('bad, reason', [
    ({'control_horizon': 2}, 'only 1'), ({'horizon': 0}, 'horizon'),
    ({'move_weight': -1.0}, 'weight'), ({'solver': 'cplex'}, 'unknown QP solver')])
def test_bad_tuning_is_refused(paper, bad, reason):
    """A tuning the MPC cannot run raises ValueError with the reason."""
    model, gain, delay = paper
    with pytest.raises(ValueError, match=reason):
        make_mpc(TIGHT, MpcConfig(**bad))


def test_missing_lanes_keep_their_last_value_and_too_many_hold(paper):
    """Missing lanes give the step of their last values; more than 25 % missing holds."""
    model, gain, delay = paper
    rng = np.random.default_rng(4)
    first, second = 0.1 * rng.normal(size=650), 0.1 * rng.normal(size=650)
    holed = second.copy()
    holed[100:140] = np.nan
    filled = np.where(np.isnan(holed), first, second)
    steps = []
    for profile in (holed, filled):
        mpc = make_mpc(TIGHT)
        mpc.start(np.zeros(130))
        mpc.update(first)
        steps.append(mpc.update(profile).setpoints)
    np.testing.assert_array_equal(steps[0], steps[1])
    too_many = np.where(np.arange(650) < 200, np.nan, second)
    step = mpc.update(too_many)
    assert step.held and 'missing' in step.reason
    np.testing.assert_array_equal(step.setpoints, steps[1])


PAPER_TIGHT = ActuatorLimits.single(minimum=-0.5, maximum=0.5, max_move=0.05, max_bending=0.1)


@pytest.mark.parametrize('mean_free', [False, True])
def test_tight_loop_ends_at_the_steady_state_prediction(paper, mean_free):
    """
    Range 0.5, move 0.05, bending 0.1 (the tight demo scenarios): the loop ends at its optimum.

    References: with the mean weighed, predict's ``mpc`` QP (one daqp solve, no simulation);
    mean-free, scipy's SLSQP minimum of the centred 2-sigma (test_line_scenarios, 0.05749
    lbs, itself to about 1e-6). Achieved: 1e-11 against predict, 9e-7 against SLSQP.
    """
    model, gain, _ = paper
    mpc = make_mpc(PAPER_TIGHT, MpcConfig(mean_free=mean_free))
    sigmas, positions, sim = run_loop(model, mpc, PAPER_TIGHT, 120)
    if mean_free:
        expected = constrained_best()
    else:
        beams = load_model('paper_machine')
        problem = stacked_problem(beams)
        problem = type(problem)(problem.gain, problem.output_scale, problem.input_scale,
                                problem.svd, zone_limits(PAPER_TIGHT), problem.target)
        expected = two_sigma(predict(problem, sim.disturbance_profile, np.zeros(130),
                                     'mpc').profile)
    assert sigmas[-1] == pytest.approx(expected, rel=1e-6 if not mean_free else 1e-5)
    assert np.max(np.abs(positions)) <= 0.5 + 1e-9
