"""
The fused warm path (cd_core.fused_limits): the plain path's results up to rounding, and it runs.

While the cached active set of the limits holds and fixes no zone, the SVD controller takes the
projection as one affine map of its mode command (:class:`FusedLimits`) and skips ``admits``.
The reference is the plain path: a controller with ``fuse_limits`` False (``admits``, the
warm path and ``report``, which test_warm_limits.py checks bit for bit against ``report``), and
``ActuatorLimits.report`` itself on random walks. The values differ by rounding only (another
order of the same sums): setpoints within rtol 1e-12, atol 1e-12 max |setpoint|; the masks, the
holds and their reasons equal; and the fused path ran on most samples a limit bound.
"""

from dataclasses import replace

from cd_core import fused_limits, warm_limits
from cd_core.fused_limits import FusedLimits
from cd_core.limits import ActuatorLimits
from cd_core.polytope import feasible, Polytope
from cd_core.warm_limits import WarmLimits
import numpy as np
import pytest
from test_warm_limits import BINDING, CASES, paper_loop, plain

RTOL = 1e-12  # rounding of a few hundred samples of sums of 130 terms, far below the limits'
#: Closed-loop cases: bending binding (the benchmark's), the move limit binding too (box-active
#: zones: the plain path), an average band with bend1.
LOOPS = {
    'bending': BINDING,
    'move': replace(BINDING, max_move=0.004),
    'bend1_average': replace(BINDING, max_bend1=0.25, average_min=-0.01, average_max=0.01),
}


@pytest.fixture
def counts(monkeypatch):
    """Count FusedLimits.project's results and failures, WarmLimits.report's and its sets."""
    found = {'fused': 0, 'fused_failed': 0, 'warm': 0, 'sets': 0}
    caches = []  # the active sets the warm path took (kept: no id reused)
    fused_project, warm_report = FusedLimits.project, WarmLimits.report

    def fused(self, *args):
        result = fused_project(self, *args)
        found['fused' if result is not None else 'fused_failed'] += 1
        return result

    def warm(self, *args):
        cache = self.limits.stats.active.cache if self.limits.stats.active else None
        result = warm_report(self, *args)
        if result is not None:
            found['warm'] += 1
            if not any(cache is seen for seen in caches):
                caches.append(cache)
                found['sets'] += 1
        return result
    monkeypatch.setattr(fused_limits.FusedLimits, 'project', fused)
    monkeypatch.setattr(warm_limits.WarmLimits, 'report', warm)
    return found


def assert_same_step(a, b):
    """Assert two ControlSteps equal up to rounding (masks, holds and reasons exactly)."""
    assert (a.held, a.reason, a.missing_lanes) == (b.held, b.reason, b.missing_lanes)
    scale = float(np.max(np.abs(b.setpoints)))
    np.testing.assert_allclose(a.setpoints, b.setpoints, rtol=RTOL, atol=RTOL * scale)
    np.testing.assert_array_equal(a.saturated, b.saturated)


@pytest.mark.parametrize('name', sorted(LOOPS))
def test_closed_loop_equals_the_plain_path(name, counts):
    """The paper machine's loop: a limits change, a re-anchor and an overflow on the way."""
    limits = LOOPS[name]
    binding = 0
    for k, fast, slow, profile in paper_loop(limits, 400):
        if k == 0:
            slow.fuse_limits = False
        if k == 200:  # new limits (the node's parameter change): a new fused path
            fast.limits = replace(limits, max_bending=0.18)
            slow.limits = plain(fast.limits)
        if k == 260:  # the actuators found elsewhere: both re-anchor there
            positions = fast.setpoints + 0.01 * np.sin(np.arange(fast.n_actuators) / 7.0)
            fast.start(positions)
            slow.start(positions)
        if k == 300:
            profile = np.full(profile.size, 1e308)  # the update overflows: both hold
        a, b = fast.update(profile), slow.update(profile)
        assert_same_step(a, b)
        # The anti-windup states sum the realized moves: the rounding of each sample adds up
        # (to ~1e-12 of the largest state over these samples).
        np.testing.assert_allclose(fast._modes.state, slow._modes.state, rtol=0.0,
                                   atol=1e-10 * float(np.max(np.abs(slow._modes.state))))
        binding += bool(np.any(b.saturated))
        if k == 300:
            assert a.held and 'overflows' in a.reason
    assert binding > 300
    assert fast.limits.stats.projections == slow.limits.stats.projections
    # The warm path ran once per active set (the fused path builds on its second use) and
    # after the fused path declined (a box-active zone, a multiplier in [-tolerance, 0)).
    assert counts['warm'] <= counts['sets'] + counts['fused_failed']
    if name == 'move':  # box-active zones: the fused path does not apply
        assert counts['fused'] < binding // 2
    else:
        assert counts['fused'] > binding // 2


def test_held_zones_take_the_plain_path(counts):
    """Zones off control: the plain path, the same steps."""
    for k, fast, slow, profile in paper_loop(BINDING, 120):
        if k == 0:
            slow.fuse_limits = False
        if k == 60:
            held = np.zeros(fast.n_actuators, bool)
            held[[10, 11, 60]] = True
            fast.held, slow.held = held, held.copy()
            before = counts['fused']
        assert_same_step(fast.update(profile), slow.update(profile))
    assert before > 20 and counts['fused'] == before and counts['warm'] > 30


def random_modes(n, r, seed):
    """Return V (n x r, orthonormal columns) and u_perp (n,) orthogonal to it."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return q[:, :r], 0.002 * q[:, r:] @ rng.standard_normal(n - r)


@pytest.mark.parametrize('name', sorted(set(CASES) - {'picketing'}))
def test_random_walk_equals_report(name):
    """Random walks of mode commands: the fused path returns what report returns."""
    reference, limits = CASES[name], replace(CASES[name])
    n, r = 130, 100
    v, u_perp = random_modes(n, r, 3)
    rng = np.random.default_rng(5)
    fused = FusedLimits(limits, n)
    previous = u_perp.copy()
    zones = np.arange(n)
    target = v.T @ (0.3 * np.exp(-0.5 * ((zones - 60) / 1.5) ** 2)
                    - 0.2 * np.exp(-0.5 * ((zones - 100) / 2.0) ** 2))
    command = np.zeros(r)
    hits = refused = admitted = eligible = 0
    for k in range(400):
        # A walk towards the streaks, pulled back inside the limits now and then.
        aim = target * (0.02 if k % 50 > 40 else 1.0)
        command = command + 0.5 * (aim - command) + 3e-4 * rng.standard_normal(r)
        request = v @ command + u_perp
        limits.stats.active = reference.stats.active  # the same warm start for both
        found = fused.project(command, previous, v, u_perp)
        if reference.admits(request, previous):
            admitted += 1
            assert found is None  # a request inside every limit is left to admits
            previous = request
            continue
        refused += 1
        cache = reference.stats.active.cache if reference.stats.active else None
        if cache is not None and not cache.any_fixed:  # does the cached set hold (plainly)?
            lower, upper = reference.box(previous)
            poly = Polytope(lower, upper, reference.max_bend1, reference.max_bending,
                            reference.average_min, reference.average_max)
            eligible += cache.kkt_point(request, poly, lower == upper,
                                        reference.tolerance) is not None
        expected = reference.report(request, previous)
        if found is not None:
            hits += 1
            assert expected.method == 'active_set'
            scale = float(np.max(np.abs(expected.realized)))
            np.testing.assert_allclose(found[0], expected.realized, rtol=RTOL,
                                       atol=RTOL * scale)
            np.testing.assert_array_equal(found[1], expected.saturated)
            np.testing.assert_allclose(found[2], v.T @ (expected.realized - u_perp),
                                       rtol=RTOL, atol=RTOL * scale)
        previous = expected.realized
    assert admitted > 10 and refused > 200
    # It ran wherever the cached set held and fixed no zone (its stricter multiplier test
    # aside); the box binds in range_move, so few of those there.
    assert 0.9 * eligible <= hits <= eligible and fused.samples == hits
    assert eligible > (10 if name == 'range_move' else refused // 3)


def test_inverse_of_the_build_is_the_kkt_solve():
    """The stack's multipliers equal the cached set's solve G^-1 (C r - b) at a request."""
    limits = ActuatorLimits(max_bend1=0.08, max_bending=0.05, average_min=-0.01,
                            average_max=0.01)
    n, r = 60, 40
    v, u_perp = random_modes(n, r, 9)
    command = v.T @ (0.4 * np.exp(-0.5 * ((np.arange(n) - 30) / 1.5) ** 2) + 0.02)
    previous = np.zeros(n)
    first = limits.report(v @ command + u_perp, previous)  # makes the active set
    assert first.method in ('active_set', 'daqp') and limits.stats.active.cache is not None
    cache = limits.stats.active.cache
    assert cache.average and cache.rows.shape[0] > 2  # stencil rows and the average row
    fused = FusedLimits(limits, n)
    found = fused.project(command, previous, v, u_perp)
    assert found is not None
    request = v @ command + u_perp
    # Independent: the normal equations solved afresh (not the cached inverse).
    rows = cache.rows
    lam = np.linalg.solve(rows @ rows.T, rows @ request - cache.bound)
    np.testing.assert_allclose(found[0], request - rows.T @ lam, rtol=1e-12, atol=1e-13)


def test_picketing_takes_the_plain_path():
    """With a picketing penalty the request is smoothed first: the fused path declines."""
    limits = CASES['picketing']
    n = 40
    v, u_perp = random_modes(n, n, 2)
    command = v.T @ (0.3 * np.exp(-0.5 * ((np.arange(n) - 20) / 1.5) ** 2))
    limits.report(v @ command, np.zeros(n))
    assert limits.stats.active.cache is not None
    assert FusedLimits(limits, n).project(command, np.zeros(n), v, u_perp) is None


def test_checks_decide_as_the_polytope_test():
    """The fused checks (their maxima in one reduction) accept the x that feasible accepts."""
    # An asymmetric range: |x| beyond the narrow side (0.05) takes the two exact range tests.
    limits = ActuatorLimits(minimum=-0.05, maximum=0.3, max_move=0.05, max_bend1=0.04,
                            max_bending=0.05, average_min=-0.01, average_max=0.2)
    n, r = 40, 40
    v, u_perp = random_modes(n, r, 4)
    fused = FusedLimits(limits, n)
    previous = np.zeros(n)
    request = np.zeros(n)
    request[20] = 0.04  # the bending limit binds at the spike alone: no zone fixed
    limits.report(request, previous)
    assert fused.project(v.T @ (request - u_perp), previous, v, u_perp) is not None
    rng = np.random.default_rng(8)
    decided = {True: 0, False: 0}
    for k in range(600):
        previous = np.full(n, 0.2 if k % 2 else 0.0)  # inside the range
        walk = np.cumsum(rng.standard_normal(n)) * 10.0 ** rng.uniform(-3.5, -1.5)
        x = previous + walk - walk.mean() * (k % 3 == 0) + rng.uniform(-0.04, 0.04)
        fused._checks[-1] = 0.0  # the multipliers' row: none of the wrong sign here
        expected = feasible(x, *limits.box(previous), limits.tolerance, limits.max_bend1,
                            limits.max_bending, limits.average_min, limits.average_max)
        assert fused._feasible(x, previous) == expected
        decided[expected] += 1
    assert min(decided.values()) > 100  # both answers, many times
    x = np.full(n, 0.2)
    fused._checks[-1] = 0.0
    assert fused._feasible(x, x)  # inside the wide side only
    fused._checks[-1, 3] = 1e-300  # one multiplier of the wrong sign
    assert not fused._feasible(x, x)
    fused._checks[-1] = 0.0
    x[5] = np.nan
    assert not fused._feasible(x, np.full(n, 0.2))
