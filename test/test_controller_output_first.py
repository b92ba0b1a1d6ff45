"""
Output first, state update after (issue 10 item 5): ``output`` + ``complete`` is ``update``.

Reference: :meth:`SvdController.update` itself. Splitting the sample changes no arithmetic, only
when the mode states advance (after the setpoints went out, as Astrom and Wittenmark advise for
the computational delay), so the setpoints, saturation masks and holds must be bit for bit the
update's, whatever comes between the two halves.
"""

import dataclasses

from cd_control.svd.controller import SvdController
from cd_core.limits import ActuatorLimits
from cd_core.model import load_model
from cd_design.siso import imc_mode_bank, imc_parameters
from cd_design.svd import plant_svd
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest

T_S = 20.0
LAMBDA_S = 495.6
#: bench_controller's limits: bending 0.2 binds at every settled sample (the fused path runs).
BINDING = ActuatorLimits.single(minimum=-10.0, maximum=10.0, max_move=0.5, max_bending=0.2)
LOOSE = dataclasses.replace(BINDING, max_bending=5.0)


@pytest.fixture(scope='module')
def paper():
    model = load_model('paper_machine')
    svd = plant_svd(model.interaction_matrix())

    def controller(limits, epsilon=0.12, lam=LAMBDA_S):
        params = imc_parameters('pi', lam, model.theta_s, model.tau_s)
        bank = imc_mode_bank(params, svd.sigma, svd.controlled(epsilon), T_S)
        return SvdController(svd.u, svd.v, bank, svd.controlled(epsilon),
                             dataclasses.replace(limits), sigma=svd.sigma)
    return model, svd, controller


def run_pair(model, make, limits, samples, between=None):
    """Drive the plant with ``update``; a twin runs ``output`` + ``complete`` on the profiles."""
    sim = PlantSimulator(model, SimulatorConfig(noise_std=0.005, seed=2))
    whole, split = make(limits), make(limits)
    for controller in (whole, split):
        controller.start(sim.actuator_positions)
    saturated = 0
    for k in range(samples):
        profile = sim.profile()
        a = whole.update(profile)
        b = split.output(profile)
        assert split.pending
        np.testing.assert_array_equal(b.setpoints, a.setpoints)
        np.testing.assert_array_equal(b.saturated, a.saturated)
        assert (b.held, b.reason) == (a.held, a.reason)
        if between is not None:
            between(k, whole, split)
        assert split.complete() is None and not split.pending
        np.testing.assert_array_equal(split._modes.state, whole._modes.state)
        saturated += bool(np.any(a.saturated))
        sim.step(a.setpoints)
    return saturated


@pytest.mark.parametrize('limits', [LOOSE, BINDING], ids=['loose', 'bending binds'])
def test_output_then_complete_is_update(paper, limits):
    model, _, make = paper
    saturated = run_pair(model, make, limits, 120)
    assert (saturated > 60) == (limits is BINDING)  # the binding run did bind


def test_what_comes_between_the_halves_sees_the_completed_sample(paper):
    """set_modes, set_target, start and a second output complete the pending sample first."""
    model, svd, make = paper
    params = imc_parameters('pi', 300.0, model.theta_s, model.tau_s)
    target = np.full(model.n_lanes, 0.002)

    def between(k, whole, split):
        if k == 20:
            for controller in (whole, split):  # each its own bank: a bank holds the states
                controller.set_modes(imc_mode_bank(params, svd.sigma, svd.controlled(0.12), T_S),
                                     svd.controlled(0.12))
        elif k == 40:
            for controller in (whole, split):
                controller.set_target(target)
        elif k == 60:
            moved = whole.setpoints + 0.01  # the actuators found elsewhere: both re-anchor
            for controller in (whole, split):
                controller.start(moved)
    run_pair(model, make, BINDING, 80, between)


def started_pair(model, make, y=None):
    """Return two controllers started at zero (loose limits), each updated on ``y`` if given."""
    pair = make(LOOSE), make(LOOSE)
    for controller in pair:
        controller.start(np.zeros(model.n_actuators))
        if y is not None:
            controller.update(y)
    return pair


def test_two_outputs_in_a_row_complete_the_first(paper):
    model, _, make = paper
    whole, split = started_pair(model, make)
    for y in 0.01 * np.random.default_rng(5).standard_normal((3, model.n_lanes)):
        np.testing.assert_array_equal(split.output(y).setpoints, whole.update(y).setpoints)
    split.complete()
    np.testing.assert_array_equal(split._modes.state, whole._modes.state)


def test_an_overflowing_profile_holds_in_output(paper):
    """1e308 lanes: output holds before anything goes out; nothing is left pending."""
    model, _, make = paper
    y = 0.01 * np.ones(model.n_lanes)
    whole, split = started_pair(model, make, y)
    a, b = whole.update(np.full(model.n_lanes, 1e308)), split.output(np.full(model.n_lanes, 1e308))
    assert a.held and b.held and b.reason == a.reason and 'overflows' in b.reason
    assert not split.pending and split.complete() is None
    np.testing.assert_array_equal(split.output(y).setpoints, whole.update(y).setpoints)


def test_modes_that_overflow_in_complete_undo_the_sample(paper):
    """The states overflow (a stand-in advance gives Inf): complete says so and undoes it all."""
    model, _, make = paper
    ys = 0.01 * np.random.default_rng(7).standard_normal((5, model.n_lanes))
    whole, split = started_pair(model, make, ys[0])
    before, states = split.setpoints, split._modes.state.copy()
    for controller in (whole, split):
        bank = controller._modes
        bank.advance = lambda u, bank=bank: setattr(bank, 'state', np.full_like(bank.state,
                                                                                np.inf))
    held = whole.update(ys[1])
    assert held.held and 'overflows' in held.reason
    np.testing.assert_array_equal(held.setpoints, before)
    out = split.output(ys[1])
    assert not out.held and np.all(np.isfinite(out.setpoints))  # these went out
    assert 'overflows' in split.complete()
    np.testing.assert_array_equal(split.setpoints, before)
    np.testing.assert_array_equal(split._modes.state, states)
    for controller in (whole, split):
        del controller._modes.advance  # the bank's own advance again
    for y in ys[2:]:
        np.testing.assert_array_equal(split.update(y).setpoints, whole.update(y).setpoints)
