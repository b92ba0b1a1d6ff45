"""
Anti-windup for every controller the node runs, full-order ones included (issue 11, item 5).

The test of the issue, on the pure simulator (no ROS): actuator range +-0.05 mils; the paper
machine runs with a small streak (amplitude 0.02, whose steady moves stay inside the range) until
settled, then a streak beyond the range (the default, amplitude 1: steady moves of 0.86 mils)
is added for 30 min and removed. "Recovered" (defined here): the profile 2-sigma is back within
1 % of the removed streak's open-loop 2-sigma (0.2801 lbs, from the streak formula in
``reference_values``) above its pre-streak value and stays there to the end of the run, 3 h after
the removal. The IMC-PI time is measured in the same test, on the same scenario.
"""

import warnings

from cd_control.svd.controller import SvdController
from cd_core.anti_windup import anti_windup_gains
from cd_core.limits import ActuatorLimits
from cd_core.lti import Lti
from cd_core.lti_bank import SisoBank
from cd_core.metrics import two_sigma
from cd_core.model import load_model
from cd_core.weights import Weights
from cd_design.design import compute_design
from cd_design.dk import dk_full_order
from cd_design.dk_discrete import discretize_controller
from cd_design.siso import imc_mode_bank, imc_parameters, scaled_mode_bank
from cd_plant_sim.disturbances import streak_profile
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest
from reference_values import streak_open_loop_two_sigma  # noqa: I100 - test folder helper

T_S = 20.0
RANGE = 0.05  # mils, the actuator range
BASE_AMPLITUDE = 0.02  # the small streak the loop holds before and after
ON, OFF, END = 180, 270, 270 + 540  # samples: settled 60 min, streak 30 min, then 3 h
#: Recovered: within this fraction of the removed streak's open-loop 2-sigma of the pre value.
RECOVERED_FRACTION = 0.01


@pytest.fixture(scope='module')
def model():
    """Return the paper machine."""
    return load_model('paper_machine')


#: The controllers of the recovery test, by the design parameters that make them.
CONTROLLERS = {'imc_pi': {}, 'dk_full_order': {'method': 'dk_full_order'},
               'dk_sampled': {'method': 'dk_full_order', 'dk_design_model': 'sampled'},
               'dk_reduced': {'method': 'dk_full_order', 'dk_reduced': True},
               'imc_pid': {'method': 'imc_pid'}}


@pytest.fixture(scope='module')
def designs(model):
    """Return a cache of designs by CONTROLLERS name, computed on first use (3-13 s each)."""
    class Designs(dict):
        def __missing__(self, name):
            self[name] = compute_design(model, CONTROLLERS[name])
            return self[name]
    return Designs()


@pytest.fixture(scope='module')
def imc_pi_recovery_s(model, designs):
    """Return the IMC-PI recovery time of the scenario, measured here (s)."""
    return _recovery(model, designs['imc_pi'], anti_windup=True)


def _recovery(model, design, anti_windup):
    """Run the scenario, check the limits bind only during the big streak; return the time."""
    sigmas, setpoints = _windup_run(model, design, anti_windup)
    assert np.all(np.abs(setpoints) <= RANGE + 1e-12)
    # Before the big streak nothing is saturated; during it the range binds.
    assert np.max(np.abs(setpoints[ON - 30:ON])) < RANGE
    assert np.max(np.abs(setpoints[OFF - 1])) == pytest.approx(RANGE)
    return recovery_time_s(sigmas)


def _windup_run(model, design, anti_windup):
    """Run the scenario of the module notes; return 2-sigma per sample and the setpoints."""
    limits = ActuatorLimits.single(minimum=-RANGE, maximum=RANGE)
    sim = PlantSimulator(model, SimulatorConfig(
        sample_time_s=T_S, disturbance='streak', limits=limits,
        disturbance_params={'amplitude': BASE_AMPLITUDE}))
    controller = SvdController(design.u, design.v, design.new_mode_bank(), design.controlled,
                               limits=limits, anti_windup=anti_windup,
                               constraint_handling='clipping')  # the observer form
    big = streak_profile(model.n_lanes)
    controller.start(sim.actuator_positions)
    sigmas, setpoints = np.empty(END), np.empty((END, model.n_actuators))
    for k in range(END):
        profile = sim.profile() + (big if ON <= k < OFF else 0.0)
        sigmas[k] = two_sigma(profile)
        setpoints[k] = controller.update(profile).setpoints
        sim.step(setpoints[k])
    return sigmas, setpoints


def recovery_time_s(sigmas):
    """Return seconds after the removal until 2-sigma is recovered for good (inf: never)."""
    threshold = sigmas[ON - 1] + RECOVERED_FRACTION * streak_open_loop_two_sigma()
    late = np.flatnonzero(sigmas[OFF:] > threshold)
    if late.size == 0:
        return 0.0
    return np.inf if late[-1] == END - OFF - 1 else float((late[-1] + 1) * T_S)


@pytest.mark.parametrize('name', ['dk_full_order', 'dk_sampled', 'dk_reduced', 'imc_pid'])
def test_recovers_within_twice_imc_pi_and_twice_as_fast(model, designs, imc_pi_recovery_s,
                                                        name):
    """The issue's test: <= 2 x the IMC-PI recovery time and <= half of that without AW."""
    assert 0.0 < imc_pi_recovery_s < 3600.0
    with_aw = _recovery(model, designs[name], anti_windup=True)
    without = _recovery(model, designs[name], anti_windup=False)
    # dk_sampled has D != 0 but a zero at |z| = 1.05: Hanus's form would be unstable.
    assert with_aw <= 2.0 * imc_pi_recovery_s, (with_aw, imc_pi_recovery_s)
    assert 2.0 * with_aw <= without, (with_aw, without)


def test_pi_and_pid_banks_keep_hanus_conditioning(model):
    """IMC banks: L = B / D exactly, so one saturated sample gives Hanus's e + (v_r - v) / D."""
    sigma = np.array([2.0, 0.5, 0.1])
    controlled = np.array([True, True, False])
    for form in ('pi', 'pid'):
        params = imc_parameters(form, 515.6, model.theta_s, model.tau_s)
        bank = imc_mode_bank(params, sigma, controlled, T_S)
        aw = anti_windup_gains(bank)
        assert aw.forms == ('hanus', 'hanus', 'none')
        np.testing.assert_array_equal(aw.gains[:2], bank.b[:2] / bank.d[:2, None])
        assert np.all(aw.gains[2] == 0.0)
    # One sample through SvdController with a binding range, against the formula by hand.
    u = np.eye(3)
    limits = ActuatorLimits.single(minimum=-0.01, maximum=0.01)
    bank = imc_mode_bank(imc_parameters('pi', 515.6, model.theta_s, model.tau_s), sigma,
                         controlled, T_S)
    controller = SvdController(u, u, bank, controlled, limits=limits,
                               constraint_handling='clipping')
    controller.start(np.zeros(3))
    controller.update(np.zeros(3))  # the bumpless first sample: state and offsets stay 0
    error = np.array([1.0, -0.3, 0.2])
    step = controller.update(-error)  # target 0: the error is -profile
    v = bank.d * error  # zero state: v = D e
    realized = np.clip(np.where(controlled, v, 0.0), -0.01, 0.01)
    np.testing.assert_allclose(step.setpoints, realized, rtol=0, atol=1e-15)
    hanus = np.where(controlled, error + (realized - v) / np.where(controlled, bank.d, 1.0), 0)
    np.testing.assert_allclose(controller._modes.state[:, 0], bank.b[:, 0] * hanus,
                               rtol=1e-12, atol=1e-15)


def test_full_order_banks_get_a_stable_observer(designs):
    """DK (D = 0) and a zero outside the unit circle: L from the Kalman predictor, stable."""
    design = designs['dk_full_order']
    aw = anti_windup_gains(design.modes)
    on = np.asarray(design.controlled)
    assert set(np.array(aw.forms)[on]) == {'observer'}
    slow = np.max(np.abs(np.linalg.eigvals(design.modes.a[on])), axis=1)
    assert np.all(slow > 0.9998)  # the near-integrator (w_P's pole, 6.7e-6 rad/s)
    closed = design.modes.a[on] - aw.gains[on][:, :, None] * design.modes.c[on][:, None, :]
    poles = np.max(np.abs(np.linalg.eigvals(closed)), axis=1)
    np.testing.assert_allclose(poles, aw.max_pole, rtol=1e-9)
    assert aw.max_pole < 0.96  # the near-integrator is moved (0.99987 -> below 0.96)
    assert design.info['anti_windup'] == 'observer'
    # A controller with D != 0 and a zero at z = 2 (Hanus would make A - B C / D = 2).
    a, b, c, d = np.array([[0.5]]), np.array([1.0]), np.array([-1.5]), 1.0
    assert np.linalg.eigvals(a - np.outer(b, c) / d)[0] == pytest.approx(2.0)
    bank = scaled_mode_bank(a, b, c, d, np.array([1.0, 4.0]), np.array([True, True]), T_S)
    aw = anti_windup_gains(bank)
    assert aw.forms == ('observer', 'observer') and aw.max_pole < 0.5
    # Channels that share A and the direction of C: A - L_i C_i is the same for each.
    np.testing.assert_allclose(aw.gains[1] * bank.c[1], aw.gains[0] * bank.c[0], rtol=1e-12)


def test_an_unseen_mode_on_the_unit_circle_is_refused():
    """No gain can move a pole the output does not see: an error with its reason."""
    bank = SisoBank(np.diag([1.0, 0.5])[None], np.array([[1.0, 1.0]]), np.array([[0.0, 1.0]]),
                    np.zeros(1), T_S)
    with pytest.raises(ValueError, match='anti-windup'):
        anti_windup_gains(bank)
    with pytest.raises(ValueError, match='anti-windup'):
        SvdController(np.eye(1), np.eye(1), bank, np.array([True]))


def test_observer_form_changes_nothing_while_no_limit_binds(designs):
    """Unsaturated, the DK loop runs A x + B e exactly: states equal a plain simulation."""
    design = designs['dk_full_order']
    k = Lti(design.modes.a[0], design.modes.b[0], design.modes.c[0], design.modes.d[0],
            dt=T_S)
    n = design.v.shape[0]
    controller = SvdController(design.u, design.v, design.new_mode_bank(), design.controlled)
    controller.start(np.zeros(n))
    rng = np.random.default_rng(3)
    x = np.zeros(k.order)
    for _ in range(5):
        profile = 1e-3 * rng.standard_normal(design.u.shape[0])
        controller.update(profile)
        e0 = float(design.u[:, 0] @ -profile)
        x = k.a @ x + k.b[:, 0] * e0
    np.testing.assert_allclose(controller._modes.state[0], x, rtol=1e-9, atol=1e-15)


def test_an_unconditioned_dk_controller_is_warned_about(designs):
    """The raw ZOH of sb10ad's controller (cond(A) 1e19) keeps its near-integrator: a warning."""
    result = dk_full_order(120.0, 31.98, Weights(), T_S, max_steps=2)
    design = designs['dk_full_order']

    def bank_of(k):
        return scaled_mode_bank(k.a, k.b[:, 0], k.c[0], float(k.d[0, 0]), design.sigma,
                                design.controlled, T_S)
    raw = bank_of(discretize_controller(result.controller, T_S))
    assert anti_windup_gains(raw).observer_max_pole > 0.999
    with pytest.warns(RuntimeWarning, match='compute the design again'):
        SvdController(design.u, design.v, raw, design.controlled, sigma=design.sigma)
    stored = bank_of(result.discrete)  # conditioned: no warning
    assert anti_windup_gains(stored).max_pole < 0.99
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        SvdController(design.u, design.v, stored, design.controlled, sigma=design.sigma)
