"""
The limits' warm path (cd_core.warm_limits) and the admits order: the same numbers, bit for bit.

When a limit bound the last sample, the SVD controller runs the cached active set's solve
through :class:`WarmLimits` instead of ``ActuatorLimits.report``, and ``admits`` tests first
the limit that refused last. Neither may change a result: these tests compare with the plain
path (a subclass of ActuatorLimits, which the controller sends through ``admits`` and
``report`` as before), with the original ``Dense.kkt_point`` and with an independent test of
every limit, exactly (array_equal), and check that the warm path really ran.
"""

from dataclasses import dataclass, replace

from cd_control.controller import SvdController
from cd_core import warm_limits
from cd_core.limits import ActuatorLimits
from cd_core.model import load_model
from cd_core.polytope import Polytope
from cd_core.warm_limits import WarmLimits
from cd_design.siso import imc_mode_bank, imc_parameters
from cd_design.svd import plant_svd
from cd_plant_sim.simulator import PlantSimulator, SimulatorConfig
import numpy as np
import pytest

T_S = 20.0
LAMBDA_S = 495.6
#: The compute benchmark's binding case (bench/bench_controller.py LIMITS): bending 0.2 binds
#: at every settled sample on the paper machine's streak.
BINDING = ActuatorLimits(minimum=-10.0, maximum=10.0, max_move=0.5, max_bending=0.2)
#: Constraint sets of the random-request test: each kind of limit bound in turn.
CASES = {
    'bending': ActuatorLimits(max_move=0.5, max_bending=0.05),
    'bend1_average': ActuatorLimits(max_move=0.5, max_bend1=0.08, max_bending=0.1,
                                    average_min=-0.02, average_max=0.02),
    'range_move': ActuatorLimits(minimum=-0.3, maximum=0.3, max_move=0.05, max_bending=0.1),
    'picketing': ActuatorLimits(max_move=0.5, max_bending=0.05, picketing_weight=0.5),
}


@dataclass(frozen=True)
class Plain(ActuatorLimits):
    """The same limits, not ActuatorLimits itself: the controller takes the plain path."""


def plain(limits):
    """Return a Plain copy of ``limits`` (its own stats)."""
    return Plain(**{name: getattr(limits, name) for name in (
        'minimum', 'maximum', 'max_move', 'max_bending', 'max_bend1', 'average_min',
        'average_max', 'picketing_weight')})


def meets_every_limit(limits, requested, previous):
    """Return whether ``requested`` meets every limit strictly (admits' contract, written out)."""
    r = requested
    second = r[:-2] - 2.0 * r[1:-1] + r[2:]
    return bool(np.all(np.isfinite(r)) and np.all(r >= limits.minimum)
                and np.all(r <= limits.maximum)
                and np.all(np.abs(r - previous) <= limits.max_move * (1.0 - 1e-12))
                and limits.average_min <= np.mean(r) <= limits.average_max
                and np.all(np.abs(np.diff(r)) <= limits.max_bend1)
                and np.all(np.abs(second) <= limits.max_bending))


@pytest.mark.parametrize('name', sorted(CASES))
def test_admits_answers_the_same_whatever_limit_refused_last(name):
    """Requests inside and outside each limit: admits agrees with the written-out test."""
    limits = replace(CASES[name], picketing_weight=0.0)
    rng = np.random.default_rng(7)
    n = 40
    previous = 0.02 * np.sin(np.linspace(0.0, 3.0, n))
    answers = []
    for scale in np.geomspace(1e-4, 0.3, 40):
        request = previous + scale * rng.standard_normal(n)
        expected = meets_every_limit(limits, request, previous)
        for first in ('', 'range', 'move', 'average', 'bend1', 'bending'):
            limits.stats.refused_by = first
            assert limits.admits(request, previous) is expected, (scale, first)
        answers.append(expected)
    assert any(answers) and not all(answers)  # both answers were asked for
    nan_request = previous.copy()
    nan_request[5] = np.nan
    limits.stats.refused_by = 'bending'
    assert not limits.admits(nan_request, previous)


@pytest.mark.parametrize('name', sorted(CASES))
def test_warm_path_returns_what_report_returns(name):
    """A random walk of requests: realized and saturated equal report's, bit for bit."""
    reference, limits = CASES[name], replace(CASES[name])
    n = 130
    rng = np.random.default_rng(11)
    held = None
    warm = WarmLimits(limits, n)
    previous = 0.01 * np.sin(np.linspace(0.0, 6.0, n))
    zones = np.arange(n)
    target = previous + 0.3 * np.exp(-0.5 * ((zones - 60) / 1.5) ** 2) - 0.2 * np.exp(
        -0.5 * ((zones - 100) / 2.0) ** 2)  # two streaks the limits cut
    hits = refused = 0
    for k in range(300):
        if k == 150:  # three zones off control from here
            held = np.zeros(n, bool)
            held[[10, 11, 90]] = True
        request = previous + 0.5 * (target - previous) + 0.0003 * rng.standard_normal(n)
        if held is not None:
            request[held] = previous[held]
        if reference.admits(request, previous, held):
            previous = request
            continue
        refused += 1
        limits.stats.active = reference.stats.active  # the same warm start for both
        cache = reference.stats.active.cache if reference.stats.active else None
        expected = reference.report(request, previous, held)
        found = warm.report(request, previous, held)
        if found is None:  # then the original cached solve does not hold either
            lower, upper = reference.box(previous, held)
            poly = Polytope(lower, upper, reference.max_bend1, reference.max_bending,
                            reference.average_min, reference.average_max)
            assert cache is None or cache.kkt_point(
                reference.smooth(request), poly, lower == upper, reference.tolerance) is None
        else:
            hits += 1
            assert expected.method == 'active_set'
            np.testing.assert_array_equal(found[0], expected.realized)
            np.testing.assert_array_equal(found[1], expected.saturated)
        previous = expected.realized
    assert refused > 250 and hits > 0.8 * refused  # the warm path ran on most samples
    assert limits.stats.projections == hits


def paper_loop(limits, samples, seed=1):
    """Yield (sample, warm controller, plain controller, profile) on the paper machine's loop."""
    model = load_model('paper_machine')
    svd = plant_svd(model.interaction_matrix())
    controlled = svd.controlled(0.12)
    params = imc_parameters('pi', LAMBDA_S, model.theta_s, model.tau_s)

    def controller(lim):
        bank = imc_mode_bank(params, svd.sigma, controlled, T_S)
        return SvdController(svd.u, svd.v, bank, controlled, lim)
    sim = PlantSimulator(model, SimulatorConfig(noise_std=0.005, seed=seed))
    fast, slow = controller(replace(limits)), controller(plain(limits))
    for c in (fast, slow):
        c.start(sim.actuator_positions)
    for k in range(samples):
        profile = sim.profile()
        yield k, fast, slow, profile
        sim.step(fast.setpoints)


def test_closed_loop_is_bit_for_bit_the_plain_path(monkeypatch):
    """The paper machine's loop, bending binding: every step and mode state equal the plain one."""
    found = []
    original = WarmLimits.report

    def counted(self, *args):
        result = original(self, *args)
        found.append(result is not None)
        return result
    monkeypatch.setattr(warm_limits.WarmLimits, 'report', counted)
    binding = 0
    for k, fast, slow, profile in paper_loop(BINDING, 360):
        if k == 0:  # the warm path itself (the fused one is rounding-equal: test_fused_limits)
            fast.fuse_limits = False
        if k == 200:  # zones off control
            held = np.zeros(fast.n_actuators, bool)
            held[[10, 11, 60]] = True
            fast.held, slow.held = held, held.copy()
        if k == 260:  # new limits (the node's parameter change): a new warm path
            fast.limits = replace(BINDING, max_bending=0.25, max_bend1=0.3)
            slow.limits = plain(fast.limits)
        if k == 300:
            profile = np.full(profile.size, 1e308)  # the update overflows: both hold
        a, b = fast.update(profile), slow.update(profile)
        assert (a.held, a.reason, a.missing_lanes) == (b.held, b.reason, b.missing_lanes)
        np.testing.assert_array_equal(a.setpoints, b.setpoints)
        np.testing.assert_array_equal(a.saturated, b.saturated)
        # The anti-windup state (private: no public view of it) equals too.
        np.testing.assert_array_equal(fast._modes.state, slow._modes.state)
        binding += bool(np.any(a.saturated))
        if k == 300:
            assert a.held and 'overflows' in a.reason
    assert binding > 300
    assert len(found) > 300 and sum(found) > len(found) // 2  # the warm path ran mostly
    assert fast.limits.stats.projections == slow.limits.stats.projections
