"""
The industrial constraint set (issue 13, item 4): first-order bend, average, held zones, picketing.

Reference values: the exact Euclidean projection onto the constraint polytope computed by an
independent QP solver (daqp, dense, on matrices built here from the definitions), the normal
equations of the picketing penalty as a dense solve, and the definitions of the constraints.
"""

from cd_core.limits import ActuatorLimits, bending, first_difference
import daqp
import numpy as np
import pytest

TIGHT = {'minimum': -1.0, 'maximum': 1.0, 'max_move': 0.3, 'max_bending': 0.05,
         'max_bend1': 0.08, 'average_min': -0.02, 'average_max': 0.03}


def feasible(limits, x, previous, held=None, atol=3e-9):
    """Return whether x meets every constraint (to the 1e-9 relative tolerance of the limits)."""
    ok = (np.all(x >= limits.minimum - atol) and np.all(x <= limits.maximum + atol)
          and np.all(np.abs(x - previous) <= limits.max_move + atol)
          and np.all(np.abs(first_difference(x)) <= limits.max_bend1 + atol)
          and np.all(np.abs(bending(x)) <= limits.max_bending + atol)
          and limits.average_min - atol <= x.mean() <= limits.average_max + atol)
    if held is not None:
        ok = ok and np.array_equal(x[held], previous[held])
    return bool(ok)


def exact_projection(limits, request, previous):
    """Return argmin ||x - request|| over the constraint set, by daqp on explicit matrices."""
    n = request.size
    d1 = np.eye(n)[1:] - np.eye(n)[:-1]
    d2 = np.eye(n)[:-2] - 2 * np.eye(n)[1:-1] + np.eye(n)[2:]
    rows = np.vstack([d1, d2, np.full((1, n), 1.0 / n)])
    upper = np.concatenate([np.minimum(limits.maximum, previous + limits.max_move),
                            np.full(n - 1, limits.max_bend1), np.full(n - 2, limits.max_bending),
                            [limits.average_max]])
    lower = np.concatenate([np.maximum(limits.minimum, previous - limits.max_move),
                            np.full(n - 1, -limits.max_bend1),
                            np.full(n - 2, -limits.max_bending), [limits.average_min]])
    x, _, flag, _ = daqp.solve(np.eye(n), -request, rows, upper, lower,
                               np.zeros(upper.size, dtype=np.int32), primal_tol=1e-12)
    assert flag == 1
    return np.asarray(x)


def feasible_previous(rng, n, limits):
    """Return a smooth profile inside every limit."""
    x = 0.02 * np.sin(np.linspace(0, 3 * np.pi, n) + rng.uniform(0, 6))
    assert feasible(limits, x, x)
    return x


@pytest.mark.parametrize('seed', range(5))
def test_projection_is_the_exact_projection(seed):
    """The limits return the exact projection (daqp on explicit matrices) to 1e-9."""
    rng = np.random.default_rng(seed)
    limits = ActuatorLimits(**TIGHT, iterations=20000)
    previous = feasible_previous(rng, 40, limits)
    request = previous + rng.normal(0.0, 0.2, 40)
    report = limits.report(request, previous)
    assert report.exact and report.method == 'active_set'
    assert feasible(limits, report.realized, previous)
    np.testing.assert_allclose(report.realized, exact_projection(limits, request, previous),
                               atol=1e-9)


@pytest.mark.parametrize('seed', range(2))
def test_always_feasible_at_1000_actuators(seed):
    """At n = 1,000 with hundreds of active constraints every constraint holds, exactly."""
    rng = np.random.default_rng(100 + seed)
    limits = ActuatorLimits(**TIGHT)
    previous = feasible_previous(rng, 1000, limits)
    request = previous + rng.normal(0.0, 1.0, 1000) * rng.uniform(0.01, 3.0)
    report = limits.report(request, previous)
    assert report.exact
    assert feasible(limits, report.realized, previous)
    assert np.any(report.saturated)
    # Warm-started from that active set, a nearby request takes the active-set path.
    nearby = limits.report(request + 1e-6 * rng.normal(size=1000), previous)
    assert nearby.method == 'active_set' and feasible(limits, nearby.realized, previous)


def test_feasible_request_passes_unchanged():
    """A request inside every limit comes back exactly, and nothing is reported saturated."""
    limits = ActuatorLimits(**TIGHT)
    previous = np.zeros(200)
    request = 0.01 * np.sin(np.linspace(0, 2 * np.pi, 200))
    report = limits.report(request, previous)
    np.testing.assert_array_equal(report.realized, request)
    assert not np.any(report.saturated) and not report.at_average


def test_average_held_at_a_value():
    """average_min = average_max holds the mean exactly there; at_average says so."""
    limits = ActuatorLimits(max_move=1.0, average_min=0.1, average_max=0.1)
    previous = np.full(130, 0.1)
    report = limits.report(previous + np.linspace(0.0, 0.5, 130), previous)
    assert report.realized.mean() == pytest.approx(0.1, abs=1e-12)
    assert report.at_average
    # The exact projection onto {mean = 0.1} is a shift by the mean excess (closed form).
    np.testing.assert_allclose(report.realized, previous + np.linspace(0, 0.5, 130) - 0.25,
                               atol=1e-12)


def test_first_order_bend_limit_alone():
    """A step of 1 between neighbours with max_bend1 = 0.1 becomes differences <= 0.1."""
    request = np.r_[np.zeros(20), np.ones(20)]
    for iterations in (1, 50, 20000):  # daqp, then the active set, finishes it
        x = ActuatorLimits(max_bend1=0.1, iterations=iterations).apply(request, np.zeros(40))
        assert np.max(np.abs(np.diff(x))) <= 0.1 + 1e-9 * (1 + np.max(np.abs(x)))
        # The projection keeps the mean: the step's symmetry (x_j + x_{39-j} = 1).
        assert x.mean() == pytest.approx(0.5, abs=1e-12)


def test_held_zones_do_not_move():
    """Zones held off control stay exactly where they were; the rest obey every limit."""
    rng = np.random.default_rng(7)
    limits = ActuatorLimits(**TIGHT)
    previous = feasible_previous(rng, 130, limits)
    held = np.zeros(130, dtype=bool)
    held[[12, 57, 58]] = True
    x = limits.apply(previous + rng.normal(0, 0.5, 130), previous, held)
    assert feasible(limits, x, previous, held)


def test_picketing_penalty_solves_its_normal_equations():
    """smooth(r) solves (I + rho D2^T D2) x = r (dense reference) for n = 3 and 50."""
    for n in (3, 50):
        r = np.random.default_rng(n).normal(size=n)
        d2 = np.eye(n)[:-2] - 2 * np.eye(n)[1:-1] + np.eye(n)[2:]
        reference = np.linalg.solve(np.eye(n) + 2.5 * d2.T @ d2, r)
        np.testing.assert_allclose(ActuatorLimits(picketing_weight=2.5).smooth(r), reference,
                                   rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('bad, reason', [
    ({'max_bend1': 0.0}, 'positive'), ({'average_min': 1.0, 'average_max': 0.0}, 'exceeds'),
    ({'minimum': 0.0, 'maximum': 1.0, 'average_min': 2.0}, 'outside'),
    ({'picketing_weight': -1.0}, 'picketing'), ({'average_max': float('nan')}, 'NaN')])
def test_bad_limits_are_refused_with_a_reason(bad, reason):
    """An empty or meaningless constraint set raises ValueError naming the problem."""
    with pytest.raises(ValueError, match=reason):
        ActuatorLimits(**bad).validate()
