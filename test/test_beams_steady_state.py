"""
Steady-state prediction against closed loops, constraint-aware SVD against CD-MPC (issue 15).

Cases (test/beam_cases.py): one beam, two beams of very different resolution (91 + 14 zones on
466 bins, the issue's structure) and two measurements sharing a beam, each with a profile that
drives about a third of the zones to a limit. References: closed loops simulated sample by
sample (plant and controller, no prediction code), the existing constrained CD-MPC core
(cd_control.mpc.controller.CdMpc, Hp = 20, Hu = 1) run closed loop, and scipy's bounded least
squares
(lsq_linear, BVLS), an independent solver of the constrained least squares.
"""

from beam_cases import (case_model, case_profile, closed_loop, controller, one_beam_cfg,
                        two_sigma_on_sheet)
from cd_control.mpc.controller import model_mpc, MpcConfig
from cd_control.predict.steady_state import best_epsilon, epsilon_candidates, predict
from cd_control.svd.controller import SvdController
from cd_control.svd.mode_metric import request_gains
from cd_core.limits import ActuatorLimits
from cd_core.model import model_from_dict
from cd_design.siso import imc_mode_bank, imc_parameters
from cd_design.stacked import stacked_problem
from cd_design.svd import plant_svd
import numpy as np
import pytest
from scipy.optimize import lsq_linear

CASES = ['one_beam', 'two_beams', 'shared_beam']
#: Samples of the closed loops: the slowest case settles to 1e-9 within about 300.
SAMPLES = 400


def _case(name):
    model = case_model(name)
    problem = stacked_problem(model)
    profile, u0 = case_profile(model)
    return model, problem, profile, u0


def _mpc_closed_loop(model, problem, profile, u0, samples=300):
    """Run the MPC of the model (its limits, T = 30 s); return the last profile."""
    mpc = model_mpc(model, 30.0, MpcConfig(horizon=20), problem=problem)
    disturbance = profile - problem.gain @ u0
    mpc.start(u0)
    x = u0.copy()
    for _ in range(samples):
        step = mpc.update(disturbance + problem.gain @ x)
        assert not step.held, step.reason
        x = step.setpoints
    return disturbance + problem.gain @ x, x


@pytest.mark.parametrize('name', CASES)
def test_a_third_of_the_zones_end_at_a_limit(name):
    """The premise of the cases: 25 % to 40 % of the zones at a limit under the MPC."""
    _, problem, profile, u0 = _case(name)
    at_limit = predict(problem, profile, u0, 'mpc').at_limit
    assert 0.25 <= np.mean(at_limit) <= 0.40


@pytest.mark.parametrize('metric,strategy', [('clipping', 'svd_clipping'),
                                             ('mode_space', 'svd_constrained')])
@pytest.mark.parametrize('name', CASES)
def test_prediction_agrees_with_the_closed_loop(name, metric, strategy):
    """The QP's steady state is where the loop settles: 2-sigma within 2 % (the issue)."""
    model, problem, profile, u0 = _case(name)
    predicted = predict(problem, profile, u0, strategy)
    final, setpoints = closed_loop(problem, controller(problem, metric), profile, u0, SAMPLES)
    np.testing.assert_allclose(two_sigma_on_sheet(model, predicted.profile),
                               two_sigma_on_sheet(model, final), rtol=0.02)
    # All modes controlled: the fixed point is unique, so the setpoints agree too (% units).
    np.testing.assert_allclose(predicted.setpoints, setpoints, rtol=0, atol=1e-3)


#: Samples the loops with epsilon > 0 get (lambda 60 s, T 30 s). The uncontrolled modes move
#: only through the projection, so at 20 % of sigma_max the loop creeps to its limit: measured
#: by bench/epsilon_convergence.py, it stays within 2 % of the prediction after 1,119 samples
#: (mode space) and 6,299 (clipping); at 5 % and 10 % after under 10.
EPSILON_SAMPLES = {0.05: 400, 0.10: 400}


@pytest.mark.parametrize('metric,strategy,samples_20', [('clipping', 'svd_clipping', 8000),
                                                        ('mode_space', 'svd_constrained', 1500)])
@pytest.mark.parametrize('fraction', [0.05, 0.10, 0.20])
def test_prediction_with_epsilon_agrees_with_the_closed_loop(fraction, metric, strategy,
                                                             samples_20):
    """Epsilon 5, 10, 20 % of sigma_max: the loop ends within 2 % of the prediction (issue)."""
    model, problem, profile, u0 = _case('two_beams')
    epsilon = fraction * problem.svd.sigma[0]
    predicted = predict(problem, profile, u0, strategy, epsilon=epsilon)
    assert predicted.n_controlled == np.count_nonzero(problem.svd.sigma > epsilon) < 105
    samples = samples_20 if fraction == 0.20 else EPSILON_SAMPLES[fraction]
    final, _ = closed_loop(problem, controller(problem, metric, epsilon), profile, u0, samples)
    np.testing.assert_allclose(two_sigma_on_sheet(model, predicted.profile),
                               two_sigma_on_sheet(model, final), rtol=0.02)


def test_prediction_with_bend_limits_agrees_with_the_closed_loop():
    """Second-order bend limits (rows of the QP) active: prediction and loop agree."""
    cfg = one_beam_cfg()
    cfg['beams'][0].update(max_bending=8.0, max_move=20.0)
    model = model_from_dict(cfg)
    problem = stacked_problem(model)
    profile, u0 = case_profile(model)
    for metric, strategy in (('clipping', 'svd_clipping'), ('mode_space', 'svd_constrained')):
        predicted = predict(problem, profile, u0, strategy)
        assert np.max(np.abs(np.diff(predicted.setpoints, 2))) == pytest.approx(8.0, rel=1e-6)
        final, setpoints = closed_loop(problem, controller(problem, metric), profile, u0,
                                       SAMPLES)
        np.testing.assert_allclose(two_sigma_on_sheet(model, predicted.profile),
                                   two_sigma_on_sheet(model, final), rtol=0.02)
        np.testing.assert_allclose(predicted.setpoints, setpoints, rtol=0, atol=1e-3)


@pytest.mark.parametrize('name', CASES)
def test_mpc_prediction_is_the_bounded_least_squares(name):
    """The MPC's steady state is the weighted bounded least squares (scipy BVLS)."""
    _, problem, profile, u0 = _case(name)
    predicted = predict(problem, profile, u0, 'mpc')
    weighted = problem.output_scale[:, None] * problem.gain
    rhs = problem.output_scale * (problem.target - profile + problem.gain @ u0)
    reference = lsq_linear(weighted, rhs, bounds=(0.0, 100.0), method='bvls', tol=1e-12).x
    np.testing.assert_allclose(predicted.setpoints, reference, rtol=0, atol=1e-3)


@pytest.mark.parametrize('name', CASES)
def test_constraint_aware_svd_within_ten_percent_of_mpc(name):
    """Constraint-aware SVD's closed loop within 10 % of the CdMpc closed loop's 2-sigma."""
    model, problem, profile, u0 = _case(name)
    svd_final, _ = closed_loop(problem, controller(problem, 'mode_space'), profile, u0, SAMPLES)
    mpc_final, _ = _mpc_closed_loop(model, problem, profile, u0)
    svd_2s, mpc_2s = two_sigma_on_sheet(model, svd_final), two_sigma_on_sheet(model, mpc_final)
    assert np.all(svd_2s <= 1.10 * mpc_2s)
    # The MPC's closed loop settles where the prediction says (its move weight is tiny).
    np.testing.assert_allclose(two_sigma_on_sheet(model, predict(problem, profile, u0,
                                                                 'mpc').profile), mpc_2s,
                               rtol=0.02)


def test_clipping_svd_is_worse_on_two_beams():
    """Two beams, cond ~180: clipping ends 1.5 x the MPC's 2-sigma, constraint-aware at it."""
    model, problem, profile, u0 = _case('two_beams')
    before = two_sigma_on_sheet(model, profile)[0]
    clipped = two_sigma_on_sheet(model, predict(problem, profile, u0, 'svd_clipping').profile)
    aware = two_sigma_on_sheet(model, predict(problem, profile, u0, 'svd_constrained').profile)
    mpc = two_sigma_on_sheet(model, predict(problem, profile, u0, 'mpc').profile)
    assert clipped[0] > 1.4 * mpc[0]
    assert aware[0] <= 1.001 * mpc[0] < 0.5 * before


def test_bumpless_start_and_no_limit_is_todays_controller():
    """Started at u0 the first setpoints are u0; with no limit active it is SvdController."""
    _, problem, profile, _ = _case('two_beams')
    u0 = np.full(105, 50.0)  # mid-range: a small correction binds no limit
    w_y, w_u, svd = problem.output_scale, problem.input_scale, problem.svd
    aware = controller(problem, 'mode_space')
    plain = SvdController(svd.u, svd.v, imc_mode_bank(imc_parameters('pi', 60.0, 0.0, 1.0),
                                                      svd.sigma, aware.controlled, 30.0),
                          aware.controlled, sigma=svd.sigma)
    for ctl in (aware, plain):
        ctl.set_target(w_y * problem.target)
        ctl.start(w_u * u0)
    on_target = aware.update(w_y * problem.target)  # no error: the actuators stay put
    np.testing.assert_allclose(on_target.setpoints, w_u * u0, rtol=0, atol=1e-13)
    plain.update(w_y * problem.target)
    small = 0.02 * profile  # a correction well inside the limits
    for _ in range(5):
        a, p = aware.update(w_y * small), plain.update(w_y * small)
        assert not a.saturated.any()
        np.testing.assert_allclose(a.setpoints, p.setpoints, rtol=0, atol=1e-12)


def _recovery(anti_windup):
    """Saturate 300 samples on 3 x the profile, then a reachable one: 2-sigma per sample."""
    model, problem, profile, u0 = _case('two_beams')
    w_y, w_u, gain = problem.output_scale, problem.input_scale, problem.gain
    ctl = controller(problem, 'mode_space')
    ctl.anti_windup = anti_windup
    ctl.set_target(w_y * problem.target)
    ctl.start(w_u * u0)
    x, history = u0.copy(), []
    for k in range(330):
        disturbance = (3.0 if k < 300 else 0.02) * profile - gain @ u0
        x = ctl.update(w_y * (disturbance + gain @ x)).setpoints / w_u
        history.append(two_sigma_on_sheet(model, disturbance + gain @ x)[0])
    return np.array(history[300:]), 2 * np.std(0.02 * profile[model.on_sheet()])


def test_windup_free_recovery_after_long_saturation():
    """After 300 saturated samples the loop recovers at once; without anti-windup it does not."""
    with_aw, start = _recovery(True)
    without, _ = _recovery(False)
    # Measured: 0.013 % (with) against 0.60 % (without) ten samples after the switch, from
    # 1.05 % on the first; the reachable profile is corrected to under a tenth of its 2-sigma.
    assert with_aw[10] < 0.05 * with_aw[0] and with_aw[-1] < 0.1 * start
    assert without[10] > 0.5 * without[0]


def test_best_epsilon_is_the_exhaustive_best():
    """The coarse-to-fine search finds the mode count an exhaustive search over all k finds."""
    model, problem, profile, u0 = _case('two_beams')
    epsilon, result, table = best_epsilon(model, problem, profile, u0, 'svd_clipping')
    scores = [two_sigma_on_sheet(model, predict(problem, profile, u0, 'svd_clipping',
                                                epsilon=e).profile)[0]
              for e in epsilon_candidates(problem.svd.sigma)]
    assert result.n_controlled == int(np.argmin(scores)) + 1
    assert two_sigma_on_sheet(model, result.profile)[0] == pytest.approx(min(scores), rel=1e-9)
    assert len(table) < 30 and problem.svd.controlled(epsilon).sum() == result.n_controlled
    # With the best epsilon the clipping controller nearly reaches the MPC (issue: 0.43 %
    # against 0.42 % at epsilon ~20 % of sigma_max); here 0.2325 % against 0.2257 %.
    mpc = two_sigma_on_sheet(model, predict(problem, profile, u0, 'mpc').profile)[0]
    assert two_sigma_on_sheet(model, result.profile)[0] < 1.05 * mpc


@pytest.mark.parametrize('tau_s', [60.0, 1.0])
def test_todays_controller_settles_at_the_clipping_prediction(tau_s):
    """Today's SvdController (observer anti-windup, ActuatorLimits) settles where predicted."""
    # tau 1 s at T 30 s is the near-static moisture case, where the Hanus conditioning
    # that main had before the observer form diverged (its zero at -29).
    model, problem, profile, u0 = _case('two_beams')
    svd = problem.svd
    controlled = svd.controlled(0.0)
    bank = imc_mode_bank(imc_parameters('pi', 60.0, 0.0, tau_s), svd.sigma, controlled, 30.0)
    # Both beams range over 0..100 %: in scaled units (w_u = 1 / 100) the box is 0..1.
    today = SvdController(svd.u, svd.v, bank, controlled, ActuatorLimits(0.0, 1.0),
                          constraint_handling='clipping')
    final, setpoints = closed_loop(problem, today, profile, u0, SAMPLES, tau_s=tau_s)
    predicted = predict(problem, profile, u0, 'svd_clipping')
    np.testing.assert_allclose(two_sigma_on_sheet(model, final),
                               two_sigma_on_sheet(model, predicted.profile), rtol=0.02)
    np.testing.assert_allclose(setpoints, predicted.setpoints, rtol=0, atol=1e-3)


def test_retune_is_bumpless_and_the_metric_follows():
    """A new lambda restarts every mode at its realized position: no jump; metric re-formed."""
    _, problem, profile, u0 = _case('two_beams')
    w_y, w_u, svd = problem.output_scale, problem.input_scale, problem.svd
    ctl = controller(problem, 'mode_space')
    ctl.set_target(w_y * problem.target)
    ctl.start(w_u * u0)
    for _ in range(5):
        before = ctl.update(w_y * profile).setpoints
    old_metric = ctl.projection.metric
    faster = imc_mode_bank(imc_parameters('pi', 45.0, 0.0, 1.0), svd.sigma, ctl.controlled,
                           30.0)
    ctl.set_modes(faster, ctl.controlled)
    after = ctl.update(w_y * profile).setpoints
    # Scaled units (1 = a beam's range): 1e-9 is the round-off of V V^T and the QP's tolerance.
    np.testing.assert_allclose(after, before, rtol=0, atol=1e-9)
    # IMC scales every mode's gain alike: the normalised metric is unchanged by lambda.
    np.testing.assert_allclose(ctl.projection.metric, old_metric, rtol=0, atol=1e-12)


def _simulated_request_gain(bank, mode, steps=400):
    """Run the tracking rule on one cut mode, e = 1 and realized 0: the settled request."""
    a, b, c, d = bank.a[mode], bank.b[mode], bank.c[mode], float(bank.d[mode])
    x = np.zeros(b.size)
    for _ in range(steps):
        x = x + (0.0 - (c @ x + d)) / (c @ c) * c  # output shifted onto the realized 0
        x = a @ x + b  # advanced with the error 1
    return float(c @ x + d)


@pytest.mark.parametrize('form,theta_s', [('pi', 30.0), ('pid', 30.0), ('pid', 120.0)])
def test_request_gains_are_those_of_the_tracking_loop(form, theta_s):
    """k_i, in closed form, equals the request of a cut mode run sample by sample."""
    sigma = np.array([0.2, 0.05, 0.01])
    on = np.ones(3, bool)
    bank = imc_mode_bank(imc_parameters(form, 120.0, theta_s, 60.0), sigma, on, 30.0)
    gains = request_gains(bank, on)
    np.testing.assert_allclose(gains, [_simulated_request_gain(bank, i) for i in range(3)],
                               rtol=1e-9)
    if form == 'pi':  # a first-order integrator: C B (the feedthrough cancels)
        np.testing.assert_allclose(gains, bank.c[:, 0] * bank.b[:, 0], rtol=1e-12)


@pytest.mark.parametrize('theta_s', [30.0, 120.0])
def test_pid_bank_settles_at_the_constrained_prediction(theta_s):
    """IMC-PID modes on a plant with dead time: the loop ends where svd_constrained says."""
    model, problem, profile, u0 = _case('two_beams')
    svd = problem.svd
    on = svd.controlled(0.0)
    bank = imc_mode_bank(imc_parameters('pid', 120.0, theta_s, 60.0), svd.sigma, on, 30.0)
    assert bank.order == 2
    ctl = controller_cls(svd, bank, on, problem)
    final, setpoints = _delayed_loop(problem, ctl, profile, u0, 300, theta_s, 60.0)
    predicted = predict(problem, profile, u0, 'svd_constrained')
    np.testing.assert_allclose(two_sigma_on_sheet(model, final),
                               two_sigma_on_sheet(model, predicted.profile), rtol=0.02)
    # All modes controlled: the fixed point is unique, the setpoints agree too (% units).
    np.testing.assert_allclose(setpoints, predicted.setpoints, rtol=0, atol=1e-3)


def _delayed_loop(problem, ctl, profile, u0, samples, theta_s, tau_s):
    """Run a plant with dead time (whole samples) and a first-order lag; return (y, u)."""
    w_y, w_u, gain = problem.output_scale, problem.input_scale, problem.gain
    disturbance = profile - gain @ u0
    ctl.set_target(w_y * problem.target)
    ctl.start(w_u * u0)
    pole = np.exp(-30.0 / tau_s)
    line = [u0.copy()] * int(round(theta_s / 30.0))
    x = u0.copy()
    for _ in range(samples):
        step = ctl.update(w_y * (disturbance + gain @ x))
        assert not step.held, step.reason
        line.append(step.setpoints / w_u)
        x = pole * x + (1.0 - pole) * line.pop(0)
    return disturbance + gain @ x, step.setpoints / w_u


def test_constraint_aware_refuses_what_it_cannot_do():
    """A mode controller without integrator and new decouplers are refused with the reason."""
    _, problem, _, _ = _case('one_beam')
    svd = problem.svd
    on = svd.controlled(0.0)
    leaky = imc_mode_bank(imc_parameters('pi', 600.0, 0.0, 1.0), svd.sigma, on, 30.0)
    leaky.a[:] = 0.9  # a first-order lag: no integrator, the request depends on the position
    with pytest.raises(ValueError, match='integrating mode controllers'):
        controller_cls(svd, leaky, on, problem)
    ctl = controller(problem, 'mode_space')
    with pytest.raises(ValueError, match='singular values'):
        ctl.set_decoupling(svd.u, svd.v, ctl._modes, on, np.zeros(91, bool))


@pytest.mark.parametrize('metric,strategy', [('mode_space', 'svd_constrained'),
                                             ('clipping', 'svd_clipping')])
def test_zones_off_control_switch_bumplessly_and_end_where_predicted(metric, strategy):
    """Ten zones taken off control mid-run: no bump, they hold, the loop ends as predicted."""
    model, problem, profile, u0 = _case('two_beams')
    held = np.zeros(model.n_zones, bool)
    held[[3, 17, 40, 41, 42, 60, 88, 92, 97, 101]] = True  # both beams, at and off limits
    reduced = plant_svd(problem.scaled_gain * ~held[None, :])  # the plant without them
    on = reduced.controlled(0.0)
    assert np.count_nonzero(on) == model.n_zones - held.sum()
    bank = imc_mode_bank(imc_parameters('pi', 60.0, 0.0, 1.0), reduced.sigma, on, 30.0)
    ctl = controller(problem, metric)
    w_y, w_u, gain = problem.output_scale, problem.input_scale, problem.gain
    disturbance = profile - gain @ u0
    ctl.set_target(w_y * problem.target)
    ctl.start(w_u * u0)
    u = u0.copy()
    for _ in range(3):  # still moving when the zones go off control
        u = ctl.update(w_y * (disturbance + gain @ u)).setpoints / w_u
    ctl.set_decoupling(reduced.u, reduced.v, bank, on, held, sigma=reduced.sigma)
    first = ctl.update(w_y * (disturbance + gain @ u)).setpoints / w_u
    np.testing.assert_allclose(first, u, rtol=0, atol=1e-9)
    positions_at_switch = u.copy()
    for _ in range(SAMPLES):
        step = ctl.update(w_y * (disturbance + gain @ u))
        assert not step.held, step.reason
        u = step.setpoints / w_u
    np.testing.assert_allclose(u[held], positions_at_switch[held], rtol=0, atol=1e-9)
    # The prediction from the switch on: held zones stay where they were then.
    measured = disturbance + gain @ positions_at_switch
    predicted = predict(problem, measured, positions_at_switch, strategy, held=held)
    np.testing.assert_allclose(two_sigma_on_sheet(model, disturbance + gain @ u),
                               two_sigma_on_sheet(model, predicted.profile), rtol=0.02)
    if strategy == 'svd_constrained':  # all modes: the MPC's QP on the full G, held as bounds
        mpc = predict(problem, measured, positions_at_switch, 'mpc', held=held)
        np.testing.assert_allclose(two_sigma_on_sheet(model, predicted.profile),
                                   two_sigma_on_sheet(model, mpc.profile), rtol=1e-6)


def controller_cls(svd, bank, on, problem):
    """Build a constraint-aware controller from a given bank."""
    return SvdController(svd.u, svd.v, bank, on, problem.scaled_limits(), sigma=svd.sigma)
